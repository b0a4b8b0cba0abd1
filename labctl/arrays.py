"""Small array helpers of the core: the read-only copies its frozen data types hold, the
median and robust noise estimate that perception takes on short arrays every tick, and
linear interpolation in a uniformly sampled table (the in-band radiance and its inverse)."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["frozen_float64", "median", "robust_sigma", "interp_uniform"]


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


def interp_uniform(x, x0: float, inv_dx: float, table: np.ndarray, steps: np.ndarray, dtype=None) -> np.ndarray:
    """Linear interpolation in a table sampled at x0 + k / inv_dx (k = 0 .. m - 1), clamped
    to its ends: table[k] + f steps[k] at the fractional index k + f, where steps[k] =
    table[k + 1] - table[k] (0 at the end). x: any shape; computed in the table's dtype and
    returned as ``dtype`` (default: the table's), x's shape. A non-finite x gives NaN.

    >>> tab = np.array([0.0, 10.0, 30.0])
    >>> interp_uniform(np.array([-1.0, 0.5, 1.5, 9.0, np.nan]), 0.0, 1.0, tab, np.append(np.diff(tab), 0.0))
    array([ 0.,  5., 20., 30., nan])
    """
    x = np.asarray(x)
    shape = x.shape
    scalar = table.dtype.type
    pos = np.subtract(np.atleast_1d(x), scalar(x0), dtype=table.dtype)
    pos *= scalar(inv_dx)
    bad = None
    if not math.isfinite(float(pos.sum())):  # a NaN or infinite x (or a sum beyond the dtype's range)
        bad = ~np.isfinite(pos)
        pos[bad] = 0.0
    np.clip(pos, 0.0, table.size - 1.0, out=pos)
    k = pos.astype(np.intp)
    pos -= k
    # np.take for the two gathers: half the cost of fancy indexing
    frac = np.take(steps, k)
    frac *= pos
    out = np.empty(pos.shape, dtype=table.dtype if dtype is None else dtype)
    np.add(np.take(table, k), frac, out=out)
    if bad is not None:
        out[bad] = np.nan
    return out.reshape(shape)
