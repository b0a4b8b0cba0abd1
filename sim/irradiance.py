"""Projector light on the strip's cells (the heat model's), and the stations' footprints.

The projector's images, their radiometric map and the world->projector mapping are
:mod:`sim.projected_image`'s; the light that misses the strip is
:mod:`sim.background_light`'s.

The cells tile the band of apparent width ``band_width_mm`` (0.6 mm, ~29 px) around the
centreline: cell i is the quadrilateral between the band's two edges at its two boundaries,
built by :func:`labctl.mask.band_edges` from the cell centres (boundaries half-way between
neighbouring centres, across the chord's normal; the end boundaries half a cell beyond the
end centres), the same construction the controller uses for its masks. The quads are mapped
corner by corner into the projector (a homography keeps straight edges straight). A cell's
irradiance is the mean of the image's irradiance over its quad. The image is constant on
pixels, so its integral image I(a, b) (the summed-area table, SAT) is *bilinear* inside each
pixel: interpolating the SAT bilinearly is exact at any real-valued point. Two methods:

- ``method="boxes"`` (default, fast): each quad is split into ``tiles_along`` x
  ``tiles_across`` tiles (default 1 x auto: square tiles, 1 x 3 of ~9.4 x 9.4 px at
  N = 200), and each tile is integrated exactly as the axis-aligned box with the tile's
  centre, the aspect of its bounding box and exactly its area (four SAT look-ups). When the
  strip runs along a pixel axis the boxes are the tiles, so the result is exact for any mask
  (an edge half-way across a cell gives exactly half); uniform light is exact for any tilt.
  A tilted tile's box differs from it near its corners: on the default arch (tangent up to
  0.22 rad) the worst cell is off by ~1.6% of full power for arbitrary masks, ~3.6% on a
  0.8 rad arch; 4 x 12 tiles bring that to 0.1% / 0.8% (``bench/heat.py``). The errors move
  light between neighbouring cells of one footprint, well inside the 1.8 mm over which
  conduction smooths temperature.
- ``method="exact"``: Green's theorem on the SAT. The integral over a quad is the contour
  integral of dI/db db around it; dI/db is a pixel row's prefix sum, linear between pixel
  columns, so each edge split at its row and column crossings is integrated exactly by the
  midpoint rule. The cell boundaries (rungs) are shared by neighbouring cells. Exact to
  round-off for any shape, mapping and image (tested against polygon clipping), about 3x the
  cost of the boxes.

Cost (``bench/heat.py``): the image's sum and lit box (one pass) per new image, the SAT of
the window where the cells' boxes meet the lit pixels (``cv2.integral`` of at most ~1/8 of
a 1080p image, ~0.05 ms; a table the image already keeps for a larger window is used
instead); then ~0.1 ms (boxes) or ~0.4-0.6 ms (exact) per shape for 200 cells, or a few
tens of microseconds per image for the same cells (:class:`StripSampler` keeps their
boxes). The exact method integrates on the whole image's SAT (built on first use).

:func:`station_footprints`: the share of each heat cell under each station's footprint (the
light of a scene lit station by station, :meth:`sim.world.World.set_station_light`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from labctl.geometry import Homography, PlaneCamera, as_points
from labctl.mask import band_edges, station_boundaries
from sim.projected_image import ProjectedImage, ProjectorMapping

__all__ = ["StripIrradiance", "sample_strip", "StripSampler", "station_footprints"]

_CORNER_A = np.array([0, 1, 0, 1])  # rows of (u0, u1, v0, v1) giving each corner's a ...
_CORNER_B = np.array([2, 2, 3, 3])  # ... and b


@dataclass(frozen=True, eq=False)
class StripIrradiance:
    """Projector light on the strip's cells.

    irradiance_w_m2: (n,) mean incident irradiance over each cell's footprint, W/m^2
        (multiply by the absorptance for the heat model's absorbed irradiance).
    power_w: (n,) incident power on each cell, irradiance x footprint area, W.
    footprint_area_mm2: (n,) world area of each cell's footprint, mm^2 (~ cell length x band).
    method: "boxes" or "exact"; tiles: (along, across) for "boxes", (0, 0) for "exact".
    """

    irradiance_w_m2: np.ndarray
    power_w: np.ndarray
    footprint_area_mm2: np.ndarray
    method: str
    tiles: tuple[int, int]


def _quad_area_rows(q0: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray) -> np.ndarray:
    """:func:`_quad_area` with each corner's coordinates in rows (2, n)."""
    return 0.5 * ((q0[0] - q2[0]) * (q1[1] - q3[1]) - (q1[0] - q3[0]) * (q0[1] - q2[1]))


def _quad_area(q0: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray) -> np.ndarray:
    """Signed shoelace area of quads (q0, q1, q2, q3), each corner (n, 2)."""
    return 0.5 * ((q0[:, 0] - q2[:, 0]) * (q1[:, 1] - q3[:, 1]) - (q1[:, 0] - q3[:, 0]) * (q0[:, 1] - q2[:, 1]))


def sample_strip(image: ProjectedImage, projector: Homography | PlaneCamera | np.ndarray, centres_mm: np.ndarray,
                 band_width_mm: float, *, method: str = "boxes", tiles_along: int = 1,
                 tiles_across: int | None = None) -> StripIrradiance:
    """Irradiance on each cell of the strip from one projector image.

    image: the prepared projector image. projector: world mm -> projector px.
    centres_mm: (n >= 2, 2) world positions of the cell centres along the centreline, in
        order, mm (the heat cells: equal material length each).
    band_width_mm: the strip's apparent width across the centreline, mm.
    method: "boxes" (default, fast) or "exact" (module docstring).
    tiles_along, tiles_across: the boxes' subdivision of each footprint; tiles_across None
        picks the number that makes tiles square in the projector (3 at N = 200).

    Footprints: the cells tile the band exactly, cell i being the quadrilateral between the
    band's edges at its two boundaries (``labctl.mask.band_edges``: boundaries half-way
    between neighbouring centres, across the chord's normal, the end ones half a cell beyond
    the end centres), the same construction as the controller's masks.
    (:class:`StripSampler` keeps the footprints for several images on the same cells.)
    """
    return StripSampler(projector, centres_mm, band_width_mm, method=method, tiles_along=tiles_along,
                        tiles_across=tiles_across)(image)


class StripSampler:
    """:func:`sample_strip` for one set of cell centres: the footprints (and, for the boxes,
    their boxes) computed once, then ``sampler(image) -> StripIrradiance`` for any image.
    Arguments as :func:`sample_strip`."""

    def __init__(self, projector: Homography | PlaneCamera | np.ndarray, centres_mm: np.ndarray,
                 band_width_mm: float, *, method: str = "boxes", tiles_along: int = 1,
                 tiles_across: int | None = None):
        if method not in ("boxes", "exact"):
            raise ValueError(f"method: must be 'boxes' or 'exact', got {method!r}")
        if isinstance(tiles_along, bool) or int(tiles_along) != tiles_along or tiles_along < 1:
            raise ValueError(f"tiles_along: must be a whole number >= 1, got {tiles_along!r}")
        if tiles_across is not None and (isinstance(tiles_across, bool) or int(tiles_across) != tiles_across
                                         or tiles_across < 1):
            raise ValueError(f"tiles_across: must be None or a whole number >= 1, got {tiles_across!r}")
        centres = as_points(centres_mm, "centres_mm")
        if centres.ndim != 2 or centres.shape[0] < 2:
            raise ValueError(f"centres_mm: expected shape (n >= 2, 2), got {centres.shape}")
        if not (band_width_mm > 0 and math.isfinite(band_width_mm)):
            raise ValueError(f"band_width_mm: must be finite and > 0, got {band_width_mm!r}")
        self.centres_mm = centres_mm  # as given (callers may recognise their own array)
        # the footprints' corners with coordinates in rows ((2, n + 1) arrays: this runs for
        # every move of the cells, and contiguous rows are what numpy is quick on)
        plus, minus = (np.ascontiguousarray(e.T) for e in band_edges(centres, 0.5 * band_width_mm))
        self.area_mm2 = np.abs(_quad_area_rows(minus[:, :-1], minus[:, 1:], plus[:, 1:], plus[:, :-1]))
        mapping = ProjectorMapping(projector)
        n_b = plus.shape[1]
        corners = mapping.to_px_rows(np.concatenate([plus, minus], axis=1))  # (2, 2 (n + 1))
        # One check covers NaN centres, coincident neighbours (zero-area cells) and points the
        # mapping sends to infinity; nothing non-finite may reach the table look-ups.
        if not (np.isfinite(corners).all() and self.area_mm2.min() > 0.0):
            raise ValueError("centres_mm: centres must be finite, distinct neighbours, and map to finite projector "
                             "pixels")
        pp_rows, mp_rows = corners[:, :n_b], corners[:, n_b:]
        self._pp, self._mp = pp_rows.T, mp_rows.T  # (n + 1, 2) views
        self.method = method
        self._window: tuple | None = None  # (a0, a1, b0, b1, image w, h, arrays): the last SAT window
        if method == "boxes":
            # the boxes in SAT coordinates (a = u + 1/2, b = v + 1/2), tile by tile, and their extent
            self._sat_edges, self._area_px, self.tiles = _box_geometry(pp_rows, mp_rows, int(tiles_along),
                                                                      tiles_across)
            e = self._sat_edges
            self._extent = (float(e[0].min()), float(e[1].max()), float(e[2].min()), float(e[3].max()))
        else:
            self.tiles = (0, 0)

    def _cell_sums(self, box: np.ndarray) -> np.ndarray:
        """(n,) per cell: the sum of its tiles' values (box: one per box, tile-major order)."""
        return box.reshape(-1, self._area_px.size).sum(axis=0)

    def __call__(self, image: ProjectedImage) -> StripIrradiance:
        if self.method == "exact":
            integral, area_px = _exact_cells(image, self._pp, self._mp)
        else:
            integral, area_px = self._box_sums(image), self._area_px
        irr = integral * image.w_m2_per_unit / area_px
        return StripIrradiance(irr, irr * self.area_mm2 * 1e-6, self.area_mm2, self.method, self.tiles)

    _WINDOW_PAD_PX = 16

    def _box_sums(self, image: ProjectedImage) -> np.ndarray:
        """(n,) exact integrals of the image over each cell's boxes, on the summed-area table of
        the window where the boxes meet the image's lit pixels (a box's corners clamped to the
        window: beyond it every box sees dark pixels only, so the integrals are the same)."""
        n = self._area_px.size
        r0, r1, c0, c1 = image.lit_box
        lo_a, hi_a, lo_b, hi_b = self._extent
        lo_a, hi_a, lo_b, hi_b = max(lo_a, c0), min(hi_a, c1), max(lo_b, r0), min(hi_b, r1)
        if not (lo_a < hi_a and lo_b < hi_b):
            return np.zeros(n)
        win = self._window
        pad = self._WINDOW_PAD_PX
        w, h = image.width_px, image.height_px
        need = (int(math.floor(lo_a)), int(math.ceil(hi_a)), int(math.floor(lo_b)), int(math.ceil(hi_b)))
        kept = image.sat_containing(*need)  # (the backdrop's table of the lit blocks usually is)
        if kept is not None:
            geometry, flat = kept
        else:
            geometry = (max(0, need[0] - pad), min(w, need[1] + pad), max(0, need[2] - pad), min(h, need[3] + pad))
            flat = image.sat_window(*geometry)
        if win is None or win[:4] != geometry or win[4:6] != (w, h):
            a0, a1, b0, b1 = geometry
            wa, wb = a1 - a0, b1 - b0
            win = (a0, a1, b0, b1, w, h, np.array([[a0], [a0], [b0], [b0]], dtype=np.float64),
                   np.array([[wa], [wa], [wb], [wb]], dtype=np.float64),
                   np.array([[wa - 1], [wa - 1], [wb - 1], [wb - 1]], dtype=np.intp))
            self._window = win
        a0, a1, b0, b1 = win[:4]
        stride = a1 - a0 + 1
        e = self._sat_edges - win[6]
        np.clip(e, 0.0, win[7], out=e)
        idx = e.astype(np.intp)  # e >= 0: truncation is floor
        np.minimum(idx, win[8], out=idx)
        frac = e - idx
        idx[2:] *= stride
        # the four corners (a0, b0), (a1, b0), (a0, b1), (a1, b1) of every box, (4, m)
        base = idx[_CORNER_B] + idx[_CORNER_A]
        fa = frac[_CORNER_A]
        fb = frac[_CORNER_B]
        s00 = flat[base]
        s01 = flat[base + 1]
        base += stride
        s10 = flat[base]
        s11 = flat[base + 1]
        # the integral image is bilinear inside a pixel: interpolate it
        top = s00 + fa * (s01 - s00)
        corner = top + fb * (s10 + fa * (s11 - s10) - top)
        box = corner[3] - corner[2] - corner[1] + corner[0]
        return self._cell_sums(box)


@functools.lru_cache(maxsize=32)
def _tile_weights(m_l: int, m_w: int) -> np.ndarray:
    """(4, 3 * tiles) weights on a quad's corners (m0, m1, p0, p1) giving, per tile, its
    centre, its along side and its across side (bilinear coordinates alpha along, beta across)."""
    alpha = np.repeat((np.arange(m_l) + 0.5) / m_l, m_w)
    beta = np.tile((np.arange(m_w) + 0.5) / m_w, m_l)
    centre = np.stack([(1 - alpha) * (1 - beta), alpha * (1 - beta), (1 - alpha) * beta, alpha * beta])
    along = np.stack([-(1 - beta), 1 - beta, -beta, beta]) / m_l
    across = np.stack([-(1 - alpha), -alpha, 1 - alpha, alpha]) / m_w
    out = np.concatenate([centre, along, across], axis=1)
    out.setflags(write=False)
    return out


def _box_geometry(pp: np.ndarray, mp: np.ndarray, m_l: int,
                  m_w: int | None) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """The tile boxes of each cell quad from the band's corners pp, mp, each (2, n + 1) rows of
    (u, v) px: (edges (4, tiles x n) = (a0, a1, b0, b1) in SAT coordinates (u + 1/2, v + 1/2;
    not clipped), tile-major (box t * n + i is tile t of cell i), area (n,) px^2 of each quad,
    (tiles along, across))."""
    n = pp.shape[1] - 1
    corners = np.empty((4, 2, n))  # (m0, m1, p0, p1) x (u, v) x cell
    corners[0] = mp[:, :-1]
    corners[1] = mp[:, 1:]
    corners[2] = pp[:, :-1]
    corners[3] = pp[:, 1:]
    if m_w is None:  # square tiles: the band's width over the cell length, at the middle cell
        k = n // 2
        (m0u, m1u, p0u, p1u), (m0v, m1v, p0v, p1v) = corners[:, :, k].T
        across = math.hypot(p0u - m0u + p1u - m1u, p0v - m0v + p1v - m1v)
        along = math.hypot(m1u - m0u + p1u - p0u, m1v - m0v + p1v - p0v)
        m_w = max(1, int(round(m_l * across / along)))
    tiles = m_l * m_w
    # per tile: centre, along side, across side, each (u, v) over the cells: (3, tiles, 2, n)
    geo = (_tile_weights(m_l, m_w).T @ corners.reshape(4, 2 * n)).reshape(3, tiles, 2, n)
    along_side, across_side = geo[1], geo[2]
    area = along_side[:, 0] * across_side[:, 1]
    area -= along_side[:, 1] * across_side[:, 0]
    np.abs(area, out=area)  # (tiles, n) px^2
    # The box: the tile's centre, the aspect of the tile's bounding box, exactly its area.
    # (Measured against the exact method this beats a box spanning the tile's across side:
    # 1.5% vs 2% worst cell on the default arch, bench/heat.py.)
    sides = np.abs(geo[1:])
    bxy = sides[0] + sides[1]  # (tiles, 2, n): the bounding box's width and height
    scale = np.sqrt(area / (bxy[:, 0] * bxy[:, 1]))
    scale *= 0.5
    half = bxy * scale[:, None]
    centre = geo[0] + 0.5
    edges = np.empty((2, 2, tiles, n))  # (u, v) x (low, high) x tile x cell
    np.subtract(centre, half, out=edges[:, 0].transpose(1, 0, 2))
    np.add(centre, half, out=edges[:, 1].transpose(1, 0, 2))
    return edges.reshape(4, tiles * n), area.sum(axis=0), (m_l, m_w)


def _segment_integrals(image: ProjectedImage, a0: np.ndarray, b0: np.ndarray, a1: np.ndarray,
                       b1: np.ndarray) -> np.ndarray:
    """Exact line integrals of dI/db db along segments (a0, b0) -> (a1, b1) in SAT coordinates.

    dI/db at (a, b) is the prefix sum of pixel row floor(b) up to a: piecewise linear in a,
    constant in b within a row. Split at every pixel-row and pixel-column crossing, the
    integrand is linear along each piece, so the midpoint rule is exact on each.
    """
    w, h = image.width_px, image.height_px
    m = a0.size
    da = a1 - a0
    db = b1 - b0
    lo_a, hi_a = np.minimum(a0, a1), np.maximum(a0, a1)
    lo_b, hi_b = np.minimum(b0, b1), np.maximum(b0, b1)
    ka = np.floor(lo_a) + 1.0
    kb = np.floor(lo_b) + 1.0
    na = max(int(np.max(np.ceil(hi_a) - ka)) + 1, 0)
    nb = max(int(np.max(np.ceil(hi_b) - kb)) + 1, 0)
    t = np.empty((m, na + nb + 2))
    with np.errstate(divide="ignore", invalid="ignore"):
        t[:, :na] = (ka[:, None] + np.arange(na) - a0[:, None]) / da[:, None]
        t[:, na:na + nb] = (kb[:, None] + np.arange(nb) - b0[:, None]) / db[:, None]
    inner = t[:, :na + nb]
    inner[~((inner > 0.0) & (inner < 1.0))] = 1.0  # no crossing: zero-length pieces at the end
    t[:, -2] = 0.0
    t[:, -1] = 1.0
    t.sort(axis=1)
    dt = np.diff(t, axis=1)
    tm = t[:, :-1] + 0.5 * dt
    am = a0[:, None] + tm * da[:, None]
    bm = b0[:, None] + tm * db[:, None]
    np.clip(am, 0.0, float(w), out=am)
    row = np.floor(bm)
    valid = (row >= 0.0) & (row < h)
    np.clip(row, 0.0, h - 1.0, out=row)
    j = np.minimum(am.astype(np.intp), w - 1)
    fa = am - j
    base = row.astype(np.intp) * (w + 1) + j
    flat = image.sat.ravel()
    s00 = flat[base]
    s01 = flat[base + 1]
    base += w + 1
    s10 = flat[base]
    s11 = flat[base + 1]
    prefix = (s10 - s00) + fa * (s11 - s10 - s01 + s00)
    return db * np.einsum("ij,ij->i", np.where(valid, prefix, 0.0), dt)


def _exact_cells(image: ProjectedImage, pp: np.ndarray, mp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact integral and area (px) of each cell quad, by Green's theorem on the SAT.

    integral over a region = contour integral of dI/db db (I the integral image), taken
    along the band's two edges (rails) and the boundaries between cells (rungs); each rung
    is shared by two cells.
    """
    a_p, b_p = pp[:, 0] + 0.5, pp[:, 1] + 0.5
    a_m, b_m = mp[:, 0] + 0.5, mp[:, 1] + 0.5
    rungs = _segment_integrals(image, a_m, b_m, a_p, b_p)
    rails = _segment_integrals(image, np.concatenate([a_m[:-1], a_p[:-1]]), np.concatenate([b_m[:-1], b_p[:-1]]),
                               np.concatenate([a_m[1:], a_p[1:]]), np.concatenate([b_m[1:], b_p[1:]]))
    n = pp.shape[0] - 1
    contour = rails[:n] + rungs[1:] - rails[n:] - rungs[:-1]  # m_i -> m_i+1 -> p_i+1 -> p_i -> m_i
    area = _quad_area(mp[:-1], mp[1:], pp[1:], pp[:-1])
    return contour * np.sign(area), np.abs(area)


def station_footprints(station_s: np.ndarray, n_cells: int) -> np.ndarray:
    """(n_cells, n) share of each heat cell's length that each station's footprint covers.

    The footprints are the mask's (:func:`labctl.mask.station_boundaries`) taken in material
    coordinates: station j covers the material from the midpoint with its left neighbour to
    the midpoint with its right neighbour, the end stations half a station beyond them. The
    cells tile the strip, -1/2 .. 1/2 (units of L), in ``n_cells`` equal cells. Row i sums
    to the share of cell i under some station (1 inside the strip).

    station_s: (n,) increasing stations, units of L, n >= 2.

    Examples
    --------
    >>> station_footprints(np.array([-0.5, 0.0, 0.5]), 4)
    array([[1., 0., 0.],
           [0., 1., 0.],
           [0., 1., 0.],
           [0., 0., 1.]])
    """
    s = np.asarray(station_s, dtype=np.float64)
    if s.ndim != 1 or s.size < 2 or not np.all(np.diff(s) > 0):
        raise ValueError(f"station_s must be (n >= 2,) increasing, got shape {s.shape}")
    bounds = station_boundaries(s)
    edges = np.linspace(-0.5, 0.5, n_cells + 1)
    lo = np.maximum(edges[:-1, None], bounds[None, :-1])
    hi = np.minimum(edges[1:, None], bounds[None, 1:])
    return np.maximum(hi - lo, 0.0) * n_cells
