"""Small array helpers of the core: the read-only copies its frozen data types hold, and the
median and robust noise estimate that perception takes on short arrays every tick."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["frozen_float64", "median", "robust_sigma"]


def frozen_float64(a: np.ndarray) -> np.ndarray:
    """A read-only float64 copy of ``a`` (any shape): what the core's frozen data types (a
    homography's matrix, a kbar curve's points, a track's positions) hold, so that no caller
    changes them in place.

    >>> m = frozen_float64([1, 2])
    >>> m.dtype, m.flags.writeable
    (dtype('float64'), False)
    """
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


def median(x: np.ndarray) -> float:
    """``np.median`` of a 1-D array without NaNs: the same number, by one partition and
    without np.median's overhead (the per-tick perception takes a few on short arrays).

    >>> median(np.array([3.0, 1.0, 2.0, 10.0]))
    2.5
    """
    k = x.size // 2
    if x.size % 2:
        return float(np.partition(x, k)[k])
    part = np.partition(x, (k - 1, k))
    return float(0.5 * (part[k - 1] + part[k]))


def robust_sigma(x: np.ndarray) -> float:
    """The standard deviation of Gaussian noise estimated from the finite values of ``x``
    (any shape) robustly: 1.4826 x their median absolute deviation (NaN when none is finite).

    >>> robust_sigma(np.array([0.0, 1.0, -1.0, 100.0, np.nan]))
    1.4826
    """
    x = x[np.isfinite(x)]
    if x.size == 0:
        return math.nan
    return 1.4826 * median(np.abs(x - median(x)))
