"""Small helpers for the arrays the core's data types hold."""

from __future__ import annotations

import numpy as np

__all__ = ["frozen_float64"]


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
