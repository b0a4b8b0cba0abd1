"""Cubic Hermite interpolation: the one evaluation every curve in labctl and sim uses.

A cubic Hermite segment joins p0 to p1 with derivatives m0, m1 (with respect to the
segment's own parameter t in [0, 1]):

    p(t) = h00(t) p0 + h10(t) m0 + h01(t) p1 + h11(t) m1,
    h00 = 2t^3 - 3t^2 + 1,  h10 = t^3 - 2t^2 + t,  h01 = -2t^3 + 3t^2,  h11 = t^3 - t^2.

What differs between the curves that use it is only how the knot derivatives are chosen:
the tracker's chord-length curve takes Bessel tangents (:mod:`labctl.perception.curve`),
the simulator's centreline a not-a-knot spline's (:mod:`sim.centreline`), the world's shape
the model's own derivative on a uniform grid (:mod:`sim.shape_state`).

>>> import numpy as np
>>> knots = np.array([[0.0, 0.0], [1.0, 1.0]])
>>> deriv = np.array([[1.0, 1.0], [1.0, 1.0]])      # a straight line, unit speed
>>> values, slopes = evaluate(knots, deriv, np.array([0, 0]), np.array([0.25, 0.5]))
>>> values.tolist(), slopes.tolist()
([[0.25, 0.25], [0.5, 0.5]], [[1.0, 1.0], [1.0, 1.0]])
"""

from __future__ import annotations

import numpy as np

__all__ = ["basis", "basis_derivative", "evaluate", "uniform_segments"]


def basis(t: np.ndarray) -> np.ndarray:
    """The four Hermite basis functions (h00, h10, h01, h11) at t, shape (4,) + t.shape."""
    t = np.asarray(t, dtype=np.float64)
    t2 = t * t
    t3 = t2 * t
    return np.stack([2 * t3 - 3 * t2 + 1, t3 - 2 * t2 + t, -2 * t3 + 3 * t2, t3 - t2])


def basis_derivative(t: np.ndarray) -> np.ndarray:
    """d/dt of :func:`basis` at t, shape (4,) + t.shape."""
    t = np.asarray(t, dtype=np.float64)
    t2 = t * t
    return np.stack([6 * t2 - 6 * t, 3 * t2 - 4 * t + 1, -6 * t2 + 6 * t, 3 * t2 - 2 * t])


def evaluate(knots: np.ndarray, derivatives: np.ndarray, segment: np.ndarray, t: np.ndarray,
             scale: np.ndarray | float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Values and d/dt of the Hermite curve at points t of the given segments.

    Parameters
    ----------
    knots : (n, ...) float64
        Values at the knots (any trailing shape: (n,) for a function, (n, 2) for a curve).
    derivatives : (n, ...) float64
        Derivatives at the knots with respect to the curve's parameter u.
    segment : (j,) int
        Segment index k of each point, 0 <= k <= n - 2 (segment k joins knots k and k + 1).
    t : (j,) float64
        Position in the segment, in [0, 1].
    scale : float or (n - 1,) float64
        du / dt of each segment (the parameter length of a segment: 1 for knots at the
        integers, h for a uniform grid of step h, the chord length for chord-length curves).

    Returns
    -------
    values, slopes : (j, ...) float64
        The curve and its derivative with respect to u (not t) at the points.
    """
    k = np.asarray(segment, dtype=np.intp)
    t = np.asarray(t, dtype=np.float64)
    p = np.asarray(knots, dtype=np.float64)
    m = np.asarray(derivatives, dtype=np.float64)
    h = np.asarray(scale, dtype=np.float64)
    hk = h[k] if h.ndim else h
    extra = (1,) * (p.ndim - 1)
    hk = np.reshape(hk, np.shape(hk) + extra) if np.ndim(hk) else hk
    w = basis(t).reshape((4,) + t.shape + extra)
    dw = basis_derivative(t).reshape((4,) + t.shape + extra)
    m0, m1 = m[k] * hk, m[k + 1] * hk
    values = w[0] * p[k] + w[1] * m0 + w[2] * p[k + 1] + w[3] * m1
    slopes = (dw[0] * p[k] + dw[1] * m0 + dw[2] * p[k + 1] + dw[3] * m1) / hk
    return values, slopes


def uniform_segments(grid_start: float, grid_step: float, n: int, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(segment index (j,), t (j,)) of points u on the uniform grid grid_start + i grid_step,
    i = 0 .. n - 1 (n >= 2); points outside the grid are clipped to its ends."""
    pos = np.clip((np.asarray(u, dtype=np.float64) - grid_start) / grid_step, 0.0, n - 1.0)
    k = np.minimum(pos.astype(np.intp), n - 2)
    return k, pos - k
