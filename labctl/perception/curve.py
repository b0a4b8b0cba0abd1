"""A smooth curve through ordered points, and points at arc lengths on it.

:class:`HermiteCurve` is the C1 piecewise cubic Hermite curve in the chord-length parameter
with Bessel tangents (the derivative of the parabola through each knot and its neighbours;
the ends prescribed, e.g. a clamp's direction, or one-sided), with its arc length by
3-point Gauss-Legendre quadrature, so that stations can be placed on it by arc length. The
tracker joins its measured centreline points with it (:mod:`labctl.perception.tracking`),
and the kbar calibration its cantilever's (:mod:`calibration.kbar_curve`). The cubic is
:mod:`labctl.hermite`'s, in powers of the segment's parameter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl import hermite

__all__ = ["HermiteCurve", "hermite_curve", "hermite_curve_from_chords", "dot_rows"]


def dot_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(m,) dot products of the rows of a, b (m, 2) (``np.einsum("ij,ij->i", a, b)``
    without einsum's call overhead on short arrays)."""
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]


#: 3-point Gauss-Legendre nodes and weights on [0, 1], and d/dt of the Hermite basis at the
#: nodes (4, 3)
_GL_X = np.array([0.5 - 0.5 * math.sqrt(0.6), 0.5, 0.5 + 0.5 * math.sqrt(0.6)])
_GL_W = np.array([5.0, 8.0, 5.0]) / 18.0
_GL_DBASIS_T = np.ascontiguousarray(hermite.basis_derivative(_GL_X).T)  # (3, 4)
#: the Hermite basis (h00, h10, h01, h11) in powers of t: row i holds the t^i coefficients
_HERMITE_TO_POWER = np.array([[1.0, 0.0, 0.0, 0.0],
                              [0.0, 1.0, 0.0, 0.0],
                              [-3.0, -2.0, 3.0, -1.0],
                              [2.0, 1.0, -2.0, 1.0]])


@dataclass(frozen=True)
class HermiteCurve:
    """A C1 piecewise cubic Hermite curve in the chord-length parameter u.

    knots: (m, 2) float64 points, m >= 2 (world mm, or px: any unit); h: (m-1,) chord
    lengths (> 0), the u-length of each segment; tangents: (m, 2) d point / du at the knots
    (Bessel: the derivative of the parabola through each knot and its neighbours;
    prescribed at the ends when given); seg_len: (m-1,) arc length of each segment
    (3-point Gauss-Legendre); cum_len: (m,) arc length from the first knot; coef:
    (4, m-1, 2) each segment's cubic in its own parameter t in [0, 1], in powers of t:
    p(t) = coef[0] + coef[1] t + coef[2] t^2 + coef[3] t^3, the Hermite cubic of
    :mod:`labctl.hermite` on (p_k, h_k m_k, p_k+1, h_k m_k+1) (the same curve; evaluated
    by Horner's rule, to ~1e-16 of the knots' magnitude). Exact for straight lines; for
    smooth curves sampled every h the position error is O(h^3 |kappa'|), ~1e-4 px for the
    arch at 8 px spacing.
    """

    knots: np.ndarray
    h: np.ndarray
    tangents: np.ndarray
    seg_len: np.ndarray
    cum_len: np.ndarray
    coef: np.ndarray

    @property
    def length(self) -> float:
        """Arc length from the first knot to the last (same unit as the knots)."""
        return float(self.cum_len[-1])

    def _segments(self, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(segment index (j,) int, parameter t in [0, 1] (j,)) of arc lengths (j,) from
        the first knot (clipped to [0, length])."""
        # (np.minimum / np.maximum: np.clip's Python wrapper costs more than the clipping)
        lengths = np.minimum(np.maximum(lengths, 0.0), self.length)
        # the inner knots' lengths at or below each: the segment (a length equal to the whole
        # length, or NaN, falls in the last)
        k = np.searchsorted(self.cum_len[1:-1], lengths, side="right")
        # Arc length is linear in the segment's parameter to O(h^2 kappa^2) (chord-length
        # parameter, Bessel tangents): 1e-6 of a segment for the arch.
        tau = np.minimum(np.maximum((lengths - self.cum_len[k]) / np.maximum(self.seg_len[k], 1e-300), 0.0), 1.0)
        return k, tau

    def points_at(self, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(points (j, 2), segment index (j,) int) at arc lengths (j,) from the first knot
        (clipped to [0, length])."""
        k, tau = self._segments(lengths)
        return self._horner(self.coef[:, k], tau[:, None]), k

    @staticmethod
    def _horner(c: np.ndarray, t: np.ndarray) -> np.ndarray:
        """c[0] + c[1] t + c[2] t^2 + c[3] t^3 for coefficients c (4, j, 2), t (j, 1)."""
        out = c[3] * t
        out += c[2]
        out *= t
        out += c[1]
        out *= t
        out += c[0]
        return out

    def at_lengths(self, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(points (j, 2), unit tangents (j, 2), segment index (j,) int) at arc lengths (j,)
        from the first knot (clipped to [0, length])."""
        k, tau = self._segments(lengths)
        c = self.coef[:, k]
        t = tau[:, None]
        pts = self._horner(c, t)
        d = self._horner(np.stack([c[1], 2.0 * c[2], 3.0 * c[3], np.zeros_like(c[3])]), t)  # dp/dt
        tan = d / np.maximum(np.sqrt(dot_rows(d, d)), 1e-300)[:, None]
        return pts, tan, k


def hermite_curve(knots: np.ndarray, start_tangent: np.ndarray | None = None,
                  end_tangent: np.ndarray | None = None) -> HermiteCurve:
    """The curve through ``knots`` (m >= 2, 2) in order; consecutive knots must differ.

    start_tangent, end_tangent: (2,) unit tangents at the first / last knot, or None
    (one-sided three-point derivative). ValueError for knots of another shape or
    coinciding consecutive knots.
    """
    p = np.asarray(knots, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2:
        raise ValueError(f"hermite_curve: knots must be (m >= 2, 2), got {p.shape}")
    chord = p[1:] - p[:-1]
    h = np.sqrt(dot_rows(chord, chord))
    if not (h > 0).all():
        raise ValueError("hermite_curve: consecutive knots coincide")
    return hermite_curve_from_chords(p, chord, h, start_tangent, end_tangent)


def hermite_curve_from_chords(p: np.ndarray, chord: np.ndarray, h: np.ndarray, start_tangent: np.ndarray | None,
                   end_tangent: np.ndarray | None) -> HermiteCurve:
    """:func:`hermite_curve` of float64 knots p (m >= 2, 2) with their chords
    ``p[1:] - p[:-1]`` (m-1, 2) and chord lengths h (m-1,), all > 0."""
    delta = chord / h[:, None]
    m = p.shape[0]
    tan = np.empty_like(p)
    if m == 2:
        tan[:] = delta[0]
    else:
        h0, h1 = h[:-1, None], h[1:, None]
        inner = tan[1:-1]  # (h1 delta_k-1 + h0 delta_k) / (h0 + h1), in place
        np.multiply(h1, delta[:-1], out=inner)
        inner += h0 * delta[1:]
        inner /= h0 + h1
        if start_tangent is None:
            tan[0] = ((2 * h[0] + h[1]) * delta[0] - h[0] * delta[1]) / (h[0] + h[1])
        if end_tangent is None:
            tan[-1] = ((2 * h[-1] + h[-2]) * delta[-1] - h[-1] * delta[-2]) / (h[-1] + h[-2])
    if start_tangent is not None:
        tan[0] = start_tangent
    if end_tangent is not None:
        tan[-1] = end_tangent
    # Hermite data (p_k, h_k m_k, p_k+1, h_k m_k+1) (4, m-1, 2) -> powers of t
    hermite_data = np.empty((4, m - 1, 2))
    hermite_data[0] = p[:-1]
    hc = h[:, None]
    np.multiply(tan[:-1], hc, out=hermite_data[1])
    hermite_data[2] = p[1:]
    np.multiply(tan[1:], hc, out=hermite_data[3])
    flat = hermite_data.reshape(4, -1)
    coef = (_HERMITE_TO_POWER @ flat).reshape(4, m - 1, 2)
    # Arc length of each segment: 3-point Gauss-Legendre quadrature of |dp/dt| over t in
    # [0, 1]; (3, 4) @ (4, 2 (m-1)) -> dp/dt at the nodes (3, m-1, 2).
    d = (_GL_DBASIS_T @ flat).reshape(_GL_X.size, m - 1, 2)
    seg = _GL_W @ np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1])
    cum = np.empty(m)
    cum[0] = 0.0
    np.cumsum(seg, out=cum[1:])
    return HermiteCurve(p, h, tan, seg, cum, coef)
