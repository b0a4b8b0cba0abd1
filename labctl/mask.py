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


def station_boundaries(x: np.ndarray) -> np.ndarray:
    """The boundaries of the stations' footprints along the strip: (n + 1, ...) float64 from
    x (n, ...), n >= 2, the stations' positions in order (material s, or image points).
    Boundary k is the midpoint of stations k-1 and k; boundaries 0 and n lie half a station
    beyond the end stations."""
    x = np.asarray(x, dtype=float)
    bounds = np.empty((x.shape[0] + 1,) + x.shape[1:])
    bounds[1:-1] = 0.5 * (x[1:] + x[:-1])
    bounds[0] = x[0] - (bounds[1] - x[0])
    bounds[-1] = x[-1] + (x[-1] - bounds[-2])
    return bounds


def band_edges(xy_px: np.ndarray, half_width_px: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two long edges of the strip's footprint at the station boundaries.

    xy_px: (n, 2) centreline positions, n >= 2, ordered along the strip.
    half_width_px: half the lit width across the centreline (scalar or (n,)).
    Returns (plus, minus), each (n + 1, 2) float64: boundary k separates stations k-1 and k
    (boundary 0 and n lie half a station beyond the end stations), offset by +-half width
    along the normal. Station j's footprint is the quad plus[j], plus[j+1], minus[j+1], minus[j].
    """
    edges = _band_edge_pair(xy_px, half_width_px)
    return edges[0], edges[1]


def _band_edge_pair(xy_px: np.ndarray, half_width_px: float | np.ndarray) -> np.ndarray:
    """(2, n + 1, 2) float64: :func:`band_edges`' plus and minus in one array."""
    xy = np.asarray(xy_px, dtype=float)
    if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 2:
        raise ValueError(f"xy_px must have shape (n >= 2, 2), got {xy.shape}")
    n = xy.shape[0]
    bounds = station_boundaries(xy)
    # Normals at the boundaries from the chord of the neighbouring stations (the end
    # boundaries take the end chords).
    chord = np.empty((n + 1, 2))
    np.subtract(xy[1:], xy[:-1], out=chord[1:-1])
    chord[0] = chord[1]
    chord[-1] = chord[-2]
    chord /= np.maximum(_row_norms(chord), 1e-12)[:, None]
    if np.ndim(half_width_px) == 0:
        hw_b = float(half_width_px)  # the same at every boundary
    else:
        hw = np.broadcast_to(np.asarray(half_width_px, dtype=float), (n,))
        hw_b = np.concatenate([hw[:1], 0.5 * (hw[1:] + hw[:-1]), hw[-1:]])
    # the normal (-chord_y, chord_x) times the half width
    offset = chord[:, ::-1] * np.multiply.outer(hw_b, (-1.0, 1.0))
    edges = np.empty((2, n + 1, 2))
    np.add(bounds, offset, out=edges[0])
    np.subtract(bounds, offset, out=edges[1])
    return edges


def _row_norms(v: np.ndarray) -> np.ndarray:
    """(m,) Euclidean lengths of the rows of v (m, 2): np.linalg.norm(v, axis=1), the same
    numbers without a reduction over the short axis."""
    sq = v * v
    return np.sqrt(sq[:, 0] + sq[:, 1])


def lit_runs(on: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last + 1)] of every run of consecutive True stations."""
    padded = np.concatenate([[False], np.asarray(on, dtype=bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[0::2].tolist(), edges[1::2].tolist()))


def _shrunk_edges(plus: np.ndarray, minus: np.ndarray, starts: np.ndarray, ends: np.ndarray,
                  by_px: float) -> np.ndarray:
    """Move ribbons' edges inward by ``by_px`` (across them, and at their two ends along them).

    cv2.fillPoly lights every pixel its outline touches as well as those inside, i.e. about
    half a pixel beyond the polygon all round; shrinking by half a pixel first makes the
    result the pixel-centre-inside rule to within the fixed-point rounding.

    Ribbon r is rows starts[r] .. ends[r] (inclusive, ends[r] > starts[r]) of the edges
    plus, minus (m, 2); ribbons do not share rows. Rows outside
    every ribbon are shrunk across only; returns (2m, 2) float64, the new plus rows then the
    new minus rows. All ribbons at once, in the order one ribbon is
    shrunk: across, then its start, then its end (a one-station ribbon's end moves along
    its already moved start; every other end is two rows or more from any start, so it
    moves in the same pass as the starts).
    """
    m = plus.shape[0]
    edges = np.concatenate([plus, minus])  # (2m, 2): plus rows, then minus rows
    across = edges[m:] - edges[:m]
    width = _row_norms(across)[:, None]
    across *= np.minimum(by_px, 0.5 * width)
    across /= np.maximum(width, 1e-12)
    edges[:m] += across
    edges[m:] -= across
    single = ends - starts < 2
    if single.any():
        passes = ((np.concatenate([starts, ends[~single]]), np.concatenate([starts + 1, ends[~single] - 1])),
                  (ends[single], ends[single] - 1))
    else:
        passes = ((np.concatenate([starts, ends]), np.concatenate([starts + 1, ends - 1])),)
    for end, nxt in passes:
        k = end.shape[0]
        both = np.concatenate([end, end + m])  # the end rows of plus, then of minus
        diff = edges[np.concatenate([nxt, nxt + m])] - edges[both]  # (2k, 2)
        along = diff[:k] + diff[k:]
        along *= 0.5
        length = _row_norms(along)
        if not length.all():  # an end whose neighbour coincides with it stays
            moves = length > 0
            end, along, length = end[moves], along[moves], length[moves]
            both = np.concatenate([end, end + m])
        ln = length[:, None]
        along *= np.minimum(by_px, 0.5 * ln)
        along /= ln
        edges[both] += np.concatenate([along, along])
    return edges


def _projected_edges(xy_px: np.ndarray, half_width_px: float | np.ndarray,
                     to_projector: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """(2, n + 1, 2) the band's two edges (:func:`band_edges`) in projector px."""
    edges = _band_edge_pair(xy_px, half_width_px)
    return to_projector(edges.reshape(-1, 2)).reshape(edges.shape)


def _polygons(on: np.ndarray, xy_px: np.ndarray, half_width_px: float | np.ndarray,
              to_projector: Callable[[np.ndarray], np.ndarray],
              mapped: np.ndarray | None = None) -> tuple[list[np.ndarray], np.ndarray | None]:
    """(the fixed-point (1/16 px) projector polygons of the runs of lit stations (may be
    []), the (2, 2) int32 [[min u, min v], [max u, max v]] of their vertices or None).
    mapped: the band's edges in projector px (:func:`_projected_edges`) when already known."""
    runs = lit_runs(on)
    if not runs:
        return [], None
    if mapped is None:
        mapped = _projected_edges(xy_px, half_width_px, to_projector)
    n_b = mapped.shape[1]
    bounds = np.asarray(runs, dtype=np.intp)
    shrunk = _shrunk_edges(mapped[0], mapped[1], bounds[:, 0], bounds[:, 1], 0.5)
    fixed = np.round(shrunk * (1 << _SHIFT)).astype(np.int32)  # (2 n_b, 2): plus rows, then minus rows
    p_fixed, m_fixed = fixed[:n_b], fixed[n_b:]
    polys = [np.concatenate([p_fixed[a:b + 1], m_fixed[a:b + 1][::-1]]) for a, b in runs]
    vertices = np.concatenate(polys) if len(polys) > 1 else polys[0]
    u0, v0, du, dv = cv2.boundingRect(vertices)
    return polys, np.array([[u0, v0], [u0 + du - 1, v0 + dv - 1]], dtype=np.int32)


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
    polys, _ = _polygons(on, xy_px, half_width_px, to_projector)
    if polys:
        cv2.fillPoly(out, polys, int(value), lineType=cv2.LINE_8, shift=_SHIFT)
    return out


class MaskCanvas:
    """The projector image of a loop, redrawn every tick: :func:`draw_mask` that clears only
    the rectangle the previous drawing could have lit instead of the whole image.

    shape_hw: (H, W) of the projector; value: level of a lit pixel (1 .. 255). ``image``
    (uint8 (H, W)) is the current drawing; nobody else may write to it (what lies outside
    the remembered rectangle is known to be 0). Each drawing gives exactly the image
    :func:`draw_mask` gives.
    """

    def __init__(self, shape_hw: tuple[int, int], value: int = 255):
        self.image = np.zeros(shape_hw, dtype=np.uint8)
        self.value = int(value)
        self._lit_box: tuple[int, int, int, int] | None = None  # rows r0:r1, columns c0:c1

    def clear(self) -> np.ndarray:
        """Make the image dark; returns it."""
        if self._lit_box is not None:
            r0, r1, c0, c1 = self._lit_box
            self.image[r0:r1, c0:c1] = 0
            self._lit_box = None
        return self.image

    def draw(self, on: np.ndarray, xy_px: np.ndarray, half_width_px: float | np.ndarray,
             to_projector: Callable[[np.ndarray], np.ndarray], levels: np.ndarray | None = None) -> np.ndarray:
        """:func:`draw_mask` into ``image`` (arguments as there); returns the image.

        levels: (n,) uint8 level of each station when lit (None: ``value`` for all); the runs
        of each level are drawn with it.
        """
        self.clear()
        if levels is None:
            groups = [(on, self.value)]
        else:
            lit_levels = levels[on]
            if lit_levels.size and (lit_levels == lit_levels[0]).all():  # one level: no need to sort them
                groups = [(on, int(lit_levels[0]))]
            else:
                groups = [(on & (levels == v), int(v)) for v in np.unique(lit_levels)]
        boxes = []
        mapped = _projected_edges(xy_px, half_width_px, to_projector) if len(groups) > 1 else None
        for lit, value in groups:
            polys, box = _polygons(lit, xy_px, half_width_px, to_projector, mapped)
            if polys:
                cv2.fillPoly(self.image, polys, value, lineType=cv2.LINE_8, shift=_SHIFT)
                boxes.append(box)
        if boxes:
            # fillPoly lights pixels its outline touches: within a pixel of the vertices' bounds
            box = boxes[0] if len(boxes) == 1 else np.stack([np.min([b[0] for b in boxes], axis=0),
                                                             np.max([b[1] for b in boxes], axis=0)])
            lo, hi = box >> _SHIFT
            h, w = self.image.shape
            c0, r0 = max(int(lo[0]) - 1, 0), max(int(lo[1]) - 1, 0)
            c1, r1 = min(int(hi[0]) + 3, w), min(int(hi[1]) + 3, h)
            if c0 < c1 and r0 < r1:  # else entirely outside the image: nothing lit
                self._lit_box = (r0, r1, c0, c1)
        return self.image
