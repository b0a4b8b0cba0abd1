"""Stage 6 of the tick: on/off stations -> the projector image, drawn along the tracked shape.

Targets are Lagrangian (stations of the material), the projector is Eulerian (lab pixels):
each lit station becomes a quadrilateral covering its share of the centreline (from the
midpoint with its left neighbour to the midpoint with its right neighbour) across the
strip's apparent width plus a margin on each side. The quadrilaterals are built in
visible-camera pixels and mapped to projector pixels through the visible->projector
registration; a homography maps straight edges to straight edges, so mapping the corners is
exact for a homography registration. Nothing outside that footprint is ever lit: the first
and last stations' quads end half a station beyond them, and stations the caller does not
allow (near the clamps) are never drawn.
"""

from __future__ import annotations

from typing import Callable

import cv2
import numpy as np

_SHIFT = 4  # fractional bits of cv2.fillPoly's fixed-point vertices (1/16 px)


def band_edges(xy_px: np.ndarray, half_width_px: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two long edges of the strip's footprint at the station boundaries.

    xy_px: (n, 2) centreline positions, n >= 2, ordered along the strip.
    half_width_px: half the lit width across the centreline (scalar or (n,)).
    Returns (plus, minus), each (n + 1, 2) float64: boundary k separates stations k-1 and k
    (boundary 0 and n lie half a station beyond the end stations), offset by +-half width
    along the normal. Station j's footprint is the quad plus[j], plus[j+1], minus[j+1], minus[j].
    """
    xy = np.asarray(xy_px, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 2:
        raise ValueError(f"xy_px must have shape (n >= 2, 2), got {xy.shape}")
    mid = 0.5 * (xy[1:] + xy[:-1])
    bounds = np.concatenate([xy[:1] - (mid[:1] - xy[:1]), mid, xy[-1:] + (xy[-1:] - mid[-1:])])
    # Normals at the boundaries from the chord of the neighbouring stations.
    chord = np.concatenate([xy[1:2] - xy[:1], xy[1:] - xy[:-1], xy[-1:] - xy[-2:-1]])
    chord /= np.maximum(np.linalg.norm(chord, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-chord[:, 1], chord[:, 0]], axis=1)
    hw = np.broadcast_to(np.asarray(half_width_px, dtype=float), (xy.shape[0],))
    hw_b = np.concatenate([hw[:1], 0.5 * (hw[1:] + hw[:-1]), hw[-1:]])[:, None]
    return bounds + hw_b * normal, bounds - hw_b * normal


def lit_runs(on: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last + 1)] of every run of consecutive True stations."""
    padded = np.concatenate([[False], np.asarray(on, dtype=bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _shrink_ribbon(plus: np.ndarray, minus: np.ndarray, by_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Move a ribbon's edges inward by ``by_px`` (across it, and at its two ends along it).

    cv2.fillPoly lights every pixel its outline touches as well as those inside, i.e. about
    half a pixel beyond the polygon all round; shrinking by half a pixel first makes the
    result the pixel-centre-inside rule to within the fixed-point rounding.
    """
    across = minus - plus
    width = np.linalg.norm(across, axis=1, keepdims=True)
    step = np.minimum(by_px, 0.5 * width) * across / np.maximum(width, 1e-12)
    plus, minus = plus + step, minus - step
    for end, nxt in ((0, 1), (-1, -2)):
        along = 0.5 * ((plus[nxt] - plus[end]) + (minus[nxt] - minus[end]))
        length = float(np.linalg.norm(along))
        if length > 0:
            d = min(by_px, 0.5 * length) * along / length
            plus[end] = plus[end] + d
            minus[end] = minus[end] + d
    return plus, minus


def draw_mask(on: np.ndarray, xy_px: np.ndarray, half_width_px: float | np.ndarray,
              to_projector: Callable[[np.ndarray], np.ndarray], out: np.ndarray, value: int = 255) -> np.ndarray:
    """Fill ``out`` (projector image, (H, W) uint8) with ``value`` over the lit stations, 0 elsewhere.

    on: (n,) bool decision per station (already False where lighting is not allowed).
    xy_px: (n, 2) tracked centreline in visible px. half_width_px: half the strip's apparent
    width plus the margin, visible px. to_projector: maps (m, 2) visible px -> projector px.
    Consecutive lit stations are drawn as one polygon; a projector pixel is lit when its
    centre lies inside the footprint (to 1/16 px). Returns ``out``.
    """
    out[...] = 0
    runs = lit_runs(on)
    if not runs:
        return out
    plus, minus = band_edges(xy_px, half_width_px)
    n_b = plus.shape[0]
    mapped = to_projector(np.concatenate([plus, minus])).reshape(2, n_b, 2)
    polys = []
    for a, b in runs:
        p, m = _shrink_ribbon(mapped[0, a:b + 1].copy(), mapped[1, a:b + 1].copy(), 0.5)
        polys.append(np.round(np.concatenate([p, m[::-1]]) * (1 << _SHIFT)).astype(np.int32))
    cv2.fillPoly(out, polys, int(value), lineType=cv2.LINE_8, shift=_SHIFT)
    return out
