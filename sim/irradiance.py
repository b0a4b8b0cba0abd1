"""Projector light on the strip and on the background behind it.

The projector shows the same images a real one accepts: (1080, 1920) bool or uint8 (see
:class:`ProjectorLight` for the radiometric map). Its light falls on the strip's plane
through the world->projector mapping (a :class:`labctl.geometry.Homography`, a
:class:`labctl.geometry.PlaneCamera`, or a plain (3, 3) matrix, world mm -> projector px,
pixel centres at integer (u, v), pixel ``image[i, j]`` covering [j - 1/2, j + 1/2] x
[i - 1/2, i + 1/2]).

Strip cells
-----------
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

Background
----------
:func:`background_irradiance` returns the light that misses the strip on a coarse grid of
projector blocks (default 24 x 24 px = 0.5 mm): the strip's shadow is its footprint
rasterised with the pixel-centre rule (by :func:`labctl.mask.draw_mask`, the same footprint
the controller's masks use), and each block keeps the exact sum of its unshadowed pixels, so
the map is never negative. Strip light and background light (shadow pixels) together equal
the image's light up to the sub-pixel difference between the exact footprint and its
pixel-centre rasterisation along the band's edges (measured in ``bench/heat.py``).
:meth:`BackgroundIrradiance.at_world` interpolates the block map at world points, e.g. the
thermal renderer's pixel centres. Only the blocks holding lit pixels are summed, from one
summed-area table of them (kept on the image, where the strip's cells are integrated too),
less the light on the shadow's pixels taken as row runs within one block each (four table
look-ups a run; :meth:`StripShadow.pieces`); the shadow can be rasterised once for several
images (:class:`StripShadow`): ~0.1-0.2 ms per image for a mask along the strip.

Keystone: the irradiance at a world point is the pixel's code mapped through
:class:`ProjectorLight` and does not vary with the homography's local area scale; the
projector is assumed to be calibrated to a uniform full-power irradiance over its field.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from labctl.geometry import Homography, PlaneCamera, as_points
from labctl.mask import band_edges, station_boundaries
from sim.material import FULL_POWER_W_M2

__all__ = [
    "ProjectorLight",
    "ProjectedImage",
    "StripIrradiance",
    "BackgroundIrradiance",
    "BlockSampler",
    "sample_strip",
    "StripSampler",
    "background_irradiance",
    "StripShadow",
    "lit_box",
    "LitImage",
    "read_only_copy",
    "station_footprints",
]


@dataclass(frozen=True)
class ProjectorLight:
    """Radiometric model of the projector: image code -> irradiance on the strip's plane.

    full_power_w_m2: irradiance of a fully-on pixel (code 255, or True), W/m^2 (default
        7500 = 750 mW/cm^2, PHYSICS.md section 1).
    gamma: irradiance = full_power * (code / 255) ** gamma. 1 (default) is linear: a DMD
        makes grey levels by pulse-width modulation, so time-averaged light is proportional
        to the code when the controller's video de-gamma is off (the rig's setting); 2.2 for a
        projector left in a video gamma mode. Bool images are binary: True = full power.
    width_px, height_px: image size the projector accepts (1920 x 1080).
    """

    full_power_w_m2: float = FULL_POWER_W_M2
    gamma: float = 1.0
    width_px: int = 1920
    height_px: int = 1080

    def __post_init__(self) -> None:
        if not (self.full_power_w_m2 >= 0.0 and math.isfinite(self.full_power_w_m2)):
            raise ValueError(f"ProjectorLight.full_power_w_m2: must be finite and >= 0, got {self.full_power_w_m2!r}")
        if not (self.gamma > 0.0 and math.isfinite(self.gamma)):
            raise ValueError(f"ProjectorLight.gamma: must be finite and > 0, got {self.gamma!r}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v <= 0:
                raise ValueError(f"ProjectorLight.{name}: must be a positive integer, got {v!r}")

    def irradiance_w_m2(self, code: np.ndarray | int) -> np.ndarray:
        """Irradiance (W/m^2) of 8-bit codes (any shape)."""
        c = np.asarray(code, dtype=np.float64) / 255.0
        return self.full_power_w_m2 * (c if self.gamma == 1.0 else c ** self.gamma)


class LitImage(np.ndarray):
    """A read-only projector image that carries its lit box, ``lit_box_px`` = (row0, row1,
    col0, col1) (:func:`lit_box`), so the world and the renderers that are handed the same
    image need not look for it again. Views, slices and results of arithmetic are plain
    about it (their box is None: computed when asked)."""

    lit_box_px: tuple[int, int, int, int] | None = None

    def __array_finalize__(self, obj) -> None:
        self.lit_box_px = None


def lit_box(image: np.ndarray) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1): the smallest pixel rectangle holding every non-zero pixel of
    a (H, W) bool/uint8/float image ((0, 0, 0, 0) when all are zero); a :class:`LitImage`'s
    own box when it carries one."""
    known = getattr(image, "lit_box_px", None)
    if known is not None:
        return known
    v = np.asarray(image)
    if v.dtype == np.bool_:
        v = v.view(np.uint8)
    elif v.dtype != np.uint8:
        v = (v != 0).view(np.uint8)
    if v.ndim == 2 and v.flags.c_contiguous and v.shape[1] % 8 == 0:
        # a row holds a lit pixel when one of its 8-byte words is non-zero (the same test, 8 pixels
        # a word; numpy's OR-reduction along a row is vectorised, its max is not)
        rows = np.flatnonzero(np.bitwise_or.reduce(v.view(np.uint64), axis=1))
    else:
        rows = np.flatnonzero(v.max(axis=1))  # (row maxima along the contiguous axis: faster than cv2.boundingRect)
    if rows.size == 0:
        return (0, 0, 0, 0)
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    cols = np.flatnonzero(v[y0:y1].max(axis=0))
    return (y0, y1, int(cols[0]), int(cols[-1]) + 1)


def read_only_copy(image: np.ndarray) -> LitImage:
    """A read-only copy of ``image`` ((H, W) bool or uint8) that carries its lit box: a zeroed
    array (calloc'd: its pages are not touched) into which only the lit box is copied, so a
    mostly dark projector image costs a copy of its lit part, not of the whole frame."""
    box = lit_box(image)
    r0, r1, c0, c1 = box
    out = np.zeros(image.shape, dtype=image.dtype)
    if r1 > r0:
        out[r0:r1, c0:c1] = image[r0:r1, c0:c1]
    out = out.view(LitImage)
    out.lit_box_px = box
    out.setflags(write=False)
    return out


class ProjectedImage:
    """One projector image prepared for sampling: its sums, and summed-area tables on demand.

    image: (height_px, width_px) bool or uint8, exactly what the projector is shown.
    light: the projector's radiometric model.

    Attributes: ``values`` ((H, W) uint8 codes or 0/1, or float64 gamma-mapped fractions),
    ``total`` (the exact sum of ``values``), ``dark`` (nothing lit), ``w_m2_per_unit``
    (irradiance of one unit of ``values``), ``sat`` ((H + 1, W + 1) int32 or float64,
    ``sat[i, j]`` = sum of ``values`` over rows < i and columns < j; built on first use).
    The cells of :func:`sample_strip` are integrated on a summed-area table of just the
    window of the image they cover (the strip's footprint and 16 px around it, kept while
    the cells stay inside it), not the whole image: the same exact integrals for a tenth of
    the cost of the full table.
    """

    def __init__(self, image: np.ndarray, light: ProjectorLight | None = None):
        self.light = light if light is not None else ProjectorLight()
        img = np.asarray(image)
        shape = (self.light.height_px, self.light.width_px)
        if img.shape != shape:
            raise ValueError(f"projector image: expected shape {shape}, got {img.shape}")
        if img.dtype == np.bool_:
            self.values = np.ascontiguousarray(img).view(np.uint8)
            self.w_m2_per_unit = self.light.full_power_w_m2
        elif img.dtype == np.uint8:
            if self.light.gamma == 1.0:
                self.values = np.ascontiguousarray(img)
                self.w_m2_per_unit = self.light.full_power_w_m2 / 255.0
            else:
                lut = (np.arange(256) / 255.0) ** self.light.gamma
                self.values = lut[img]
                self.w_m2_per_unit = self.light.full_power_w_m2
        else:
            raise ValueError(f"projector image: dtype must be bool or uint8, got {img.dtype}")
        self.height_px, self.width_px = shape
        self._sat: np.ndarray | None = None
        self._windows: dict[tuple[int, int, int, int], np.ndarray] = {}  # (a0, a1, b0, b1) -> flattened SAT
        self._lit_box = lit_box(image)
        r0, r1, c0, c1 = self._lit_box
        # exact: integer codes (at most 2^29 in all), or float64 fractions summed in double
        self.total = float(cv2.sumElems(self.values[r0:r1, c0:c1])[0]) if r1 > r0 else 0.0

    @property
    def dark(self) -> bool:
        """True when no pixel is lit."""
        return self.total == 0.0

    @property
    def sat(self) -> np.ndarray:
        """The whole image's summed-area table (built on first use)."""
        if self._sat is None:
            self._sat = self._integral(self.values)
        return self._sat

    @property
    def _flat(self) -> np.ndarray:
        return self.sat.ravel()

    def _integral(self, values: np.ndarray) -> np.ndarray:
        return cv2.integral(values) if values.dtype == np.uint8 else cv2.integral(values, sdepth=cv2.CV_64F)

    @property
    def lit_box(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1): the smallest pixel rectangle holding every lit pixel
        (empty, (0, 0, 0, 0), when dark)."""
        return self._lit_box

    @property
    def mean_irradiance_w_m2(self) -> float:
        """Mean irradiance over the whole image, W/m^2."""
        return self.total * self.w_m2_per_unit / (self.width_px * self.height_px)

    def sat_window(self, a0: int, a1: int, b0: int, b1: int) -> np.ndarray:
        """The flattened ((b1 - b0 + 1) * (a1 - a0 + 1),) summed-area table of the pixel rows
        [b0, b1) and columns [a0, a1) (kept for the image: samplers of several cell sets share it)."""
        key = (a0, a1, b0, b1)
        flat = self._windows.get(key)
        if flat is None:
            flat = self._integral(self.values[b0:b1, a0:a1]).ravel()
            if len(self._windows) >= 4:
                self._windows.clear()
            self._windows[key] = flat
        return flat

    def sat_containing(self, a0: int, a1: int, b0: int, b1: int) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """A kept window (geometry, flattened table) holding columns [a0, a1) and rows [b0, b1),
        or None."""
        for key, flat in self._windows.items():
            if key[0] <= a0 and a1 <= key[1] and key[2] <= b0 and b1 <= key[3]:
                return key, flat
        return None


_CORNER_A = np.array([0, 1, 0, 1])  # rows of (u0, u1, v0, v1) giving each corner's a ...
_CORNER_B = np.array([2, 2, 3, 3])  # ... and b


class _Mapping:
    """world mm -> projector px from a Homography, a PlaneCamera or a (3, 3) array.

    With lens distortion (a PlaneCamera that has one) only the footprints' corners are
    distorted, their edges stay straight between them: a projector's distortion bends a
    0.2 mm edge by far less than a pixel.
    """

    def __init__(self, projector: Homography | PlaneCamera | np.ndarray):
        self.camera = projector if isinstance(projector, PlaneCamera) else None
        if self.camera is not None and self.camera.distortion is None:
            projector = self.camera.homography  # an ideal lens: the fast homography path
            self.camera = None
        if self.camera is not None:
            self.homography = None
            self.to_px = projector.world_to_pixel
        else:
            if not isinstance(projector, Homography):
                projector = Homography(np.asarray(projector, dtype=np.float64))
            self.homography = projector
            self.to_px = self._apply_homography

    def to_px_rows(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`to_px` of points given as rows (2, m) (x, y), returned as rows (2, m) (u, v)."""
        if self.homography is None:
            return np.ascontiguousarray(self.to_px(rows.T).T)
        m = self.homography.matrix
        x, y = rows[0], rows[1]
        with np.errstate(divide="ignore"):
            rw = 1.0 / (m[2, 0] * x + m[2, 1] * y + m[2, 2])
        out = np.empty_like(rows)
        np.multiply(m[0, 0] * x + m[0, 1] * y + m[0, 2], rw, out=out[0])
        np.multiply(m[1, 0] * x + m[1, 1] * y + m[1, 2], rw, out=out[1])
        return out

    def _apply_homography(self, points: np.ndarray) -> np.ndarray:
        """``Homography.apply`` for an (m, 2) float64 array, in fewer array operations."""
        m = self.homography.matrix
        x = points[:, 0]
        y = points[:, 1]
        with np.errstate(divide="ignore"):
            rw = 1.0 / (m[2, 0] * x + m[2, 1] * y + m[2, 2])
        out = np.empty_like(points)
        out[:, 0] = (m[0, 0] * x + m[0, 1] * y + m[0, 2]) * rw
        out[:, 1] = (m[1, 0] * x + m[1, 1] * y + m[1, 2]) * rw
        return out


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
        mapping = _Mapping(projector)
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
    flat = image._flat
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


class BackgroundIrradiance:
    """Light that misses the strip, on a grid of projector pixel blocks.

    irradiance_w_m2: (nby, nbx) mean irradiance of the light that reaches the background in
        each block, W/m^2. block_px: block size; block (i, j) covers projector pixels
        rows [i B, (i+1) B) and columns [j B, (j+1) B) (smaller at the far edges).
    intercepted_fraction: (nby, nbx) fraction of each block's light the strip intercepted
        (computed on first use: the world only needs the irradiance).
    """

    __slots__ = ("irradiance_w_m2", "block_px", "width_px", "height_px", "_mapping", "_fraction")

    def __init__(self, irradiance_w_m2: np.ndarray, block_px: int, width_px: int, height_px: int, mapping: "_Mapping",
                 fraction):
        self.irradiance_w_m2 = irradiance_w_m2
        self.block_px = block_px
        self.width_px = width_px
        self.height_px = height_px
        self._mapping = mapping
        self._fraction = fraction  # the fraction, or a function computing it

    @property
    def intercepted_fraction(self) -> np.ndarray:
        if callable(self._fraction):
            self._fraction = self._fraction()
        return self._fraction

    def at_pixels(self, points_px: np.ndarray) -> np.ndarray:
        """Background irradiance at projector pixel positions (..., 2), W/m^2 (0 outside the image).

        Bilinear between block centres (held constant beyond the outermost centres).
        """
        return self.sampler(points_px)(self)

    def at_world(self, points_mm: np.ndarray) -> np.ndarray:
        """Background irradiance at world points (..., 2) mm, W/m^2."""
        return self.sampler_for_world(points_mm)(self)

    def sampler(self, points_px: np.ndarray) -> "BlockSampler":
        """The interpolation of :meth:`at_pixels` at fixed points, for any map on the same
        blocks (reuse it when the points stay: e.g. a camera's pixel centres)."""
        return BlockSampler(points_px, self.block_px, self.width_px, self.height_px)

    def sampler_for_world(self, points_mm: np.ndarray) -> "BlockSampler":
        """:meth:`sampler` at world points (..., 2) mm."""
        p = as_points(points_mm, "points_mm")
        return self.sampler(self._mapping.to_px(p.reshape(-1, 2)).reshape(p.shape))


class BlockSampler:
    """Bilinear interpolation of block maps (:class:`BackgroundIrradiance`) at fixed projector
    pixel positions (..., 2): the indices and weights computed once. Calling it on a
    BackgroundIrradiance with the same block size and image size gives its
    :meth:`~BackgroundIrradiance.at_pixels` at those points (0 outside the image).

    For points on a 2-D grid ((H, W, 2), e.g. a camera's pixel centres) :meth:`support` and
    :meth:`sample_rect` evaluate a map on just the rectangle of points a range of blocks
    reaches (the same values, the rest being 0).
    """

    def __init__(self, points_px: np.ndarray, block_px: int, width_px: int, height_px: int):
        p = as_points(points_px, "points_px")
        b = float(block_px)
        self.key = (int(block_px), int(width_px), int(height_px))
        nbx, nby = -(-int(width_px) // int(block_px)), -(-int(height_px) // int(block_px))
        self.blocks = (nby, nbx)
        u = p[..., 0]
        v = p[..., 1]
        self.inside = (u >= -0.5) & (u <= width_px - 0.5) & (v >= -0.5) & (v <= height_px - 0.5)
        # Block centres (the last, possibly partial, block's centre is the middle of its pixels).
        cx = (np.arange(nbx) + 0.5) * b - 0.5
        cy = (np.arange(nby) + 0.5) * b - 0.5
        cx[-1] = 0.5 * ((nbx - 1) * b + width_px) - 0.5
        cy[-1] = 0.5 * ((nby - 1) * b + height_px) - 0.5
        fx = np.interp(u, cx, np.arange(nbx, dtype=np.float64))
        fy = np.interp(v, cy, np.arange(nby, dtype=np.float64))
        ix = np.minimum(np.floor(fx).astype(np.intp), max(nbx - 2, 0))
        iy = np.minimum(np.floor(fy).astype(np.intp), max(nby - 2, 0))
        ax = np.clip(fx - ix, 0.0, 1.0) if nbx > 1 else np.zeros_like(fx)
        ay = np.clip(fy - iy, 0.0, 1.0) if nby > 1 else np.zeros_like(fy)
        ix1 = np.minimum(ix + 1, nbx - 1)
        iy1 = np.minimum(iy + 1, nby - 1)
        # per point its four blocks and their weights (none outside the image)
        self.shape = u.shape
        cols = np.stack([(i * nbx + j).ravel() for i, j in ((iy, ix), (iy, ix1), (iy1, ix), (iy1, ix1))], axis=1)
        wts = np.stack([w.ravel() for w in ((1 - ax) * (1 - ay), ax * (1 - ay), (1 - ax) * ay, ax * ay)], axis=1)
        wts[~self.inside.ravel()] = 0.0
        self._grid = len(self.shape) == 2
        # (4,) + shape, int64 / float64: the four corners first, so the sum over them is three
        # elementwise adds (a reduction over a short last axis is slow in numpy)
        self._cols = np.ascontiguousarray(cols.T).reshape((4,) + self.shape)
        self._wts = np.ascontiguousarray(wts.T).reshape((4,) + self.shape)
        if self._grid:
            hh, ww = self.shape
            # per block, the rectangle of grid points whose interpolation uses it (empty: r0 >= r1)
            rows = np.broadcast_to(np.arange(hh)[:, None], (hh, ww)).ravel()
            cols_px = np.broadcast_to(np.arange(ww)[None, :], (hh, ww)).ravel()
            used = wts > 0.0
            r0 = np.full(nby * nbx, hh, dtype=np.intp)
            r1 = np.zeros(nby * nbx, dtype=np.intp)
            c0 = np.full(nby * nbx, ww, dtype=np.intp)
            c1 = np.zeros(nby * nbx, dtype=np.intp)
            for k in range(4):
                sel = used[:, k]
                blk = cols[sel, k]
                np.minimum.at(r0, blk, rows[sel])
                np.maximum.at(r1, blk, rows[sel] + 1)
                np.minimum.at(c0, blk, cols_px[sel])
                np.maximum.at(c1, blk, cols_px[sel] + 1)
            self._reach = tuple(a.reshape(nby, nbx) for a in (r0, r1, c0, c1))

    def __call__(self, bg: BackgroundIrradiance) -> np.ndarray:
        if (bg.block_px, bg.width_px, bg.height_px) != self.key:
            raise ValueError("BlockSampler: the map has other blocks than the sampler was built for")
        return self._interpolate(self._cols, self._wts, bg.irradiance_w_m2).reshape(self.shape)

    @staticmethod
    def _interpolate(cols: np.ndarray, wts: np.ndarray, block_map: np.ndarray) -> np.ndarray:
        """(...) bilinear values: per point the sum of its four blocks' values (cols (4, ...)
        flat block indices) times their weights (wts (4, ...))."""
        vals = np.take(np.asarray(block_map, dtype=np.float64).reshape(-1), cols)
        vals *= wts
        return vals[0] + vals[1] + vals[2] + vals[3]

    def support(self, i0: int, i1: int, j0: int, j1: int) -> tuple[int, int, int, int]:
        """(r0, r1, c0, c1): the smallest rectangle of grid points holding every point whose
        value uses a block of rows [i0, i1) and columns [j0, j1) (r0 >= r1 when none does).
        Grid points only ((H, W, 2) points)."""
        if not self._grid:
            raise ValueError("BlockSampler.support: the points are not a 2-D grid")
        r0, r1, c0, c1 = (a[i0:i1, j0:j1] for a in self._reach)
        if r0.size == 0:
            return (0, 0, 0, 0)
        return int(r0.min()), int(r1.max()), int(c0.min()), int(c1.max())

    def sample_rect(self, block_map: np.ndarray, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """(r1 - r0, c1 - c0) float64: the interpolated ``block_map`` ((nby, nbx), the blocks
        of this sampler) at the grid points [r0:r1, c0:c1]; equal to ``__call__`` there."""
        if not self._grid:
            raise ValueError("BlockSampler.sample_rect: the points are not a 2-D grid")
        if block_map.shape != self.blocks:
            raise ValueError(f"BlockSampler: expected a {self.blocks} block map, got {block_map.shape}")
        return self._interpolate(self._cols[:, r0:r1, c0:c1], self._wts[:, r0:r1, c0:c1], block_map)


class StripShadow:
    """The strip's footprint rasterised in the projector with the pixel-centre rule (the cell
    quads of :func:`labctl.mask.draw_mask`), over the footprint's bounding box: what
    :func:`background_irradiance` cuts out of an image, kept for further images while the
    cells stay where they are.

    projector: world mm -> projector px. centres_mm: (n >= 2, 2) cell centres, mm.
    band_width_mm: the strip's apparent width. width_px, height_px: the projector's image.
    Attributes: ``box`` (row0, row1, col0, col1) and ``mask`` (uint8, 255 in the shadow).
    """

    def __init__(self, projector: Homography | PlaneCamera | np.ndarray, centres_mm: np.ndarray,
                 band_width_mm: float, width_px: int, height_px: int):
        from labctl.mask import draw_mask

        centres = as_points(centres_mm, "centres_mm")
        if centres.ndim != 2 or centres.shape[0] < 2:
            raise ValueError(f"centres_mm: expected shape (n >= 2, 2), got {centres.shape}")
        if not band_width_mm > 0:
            raise ValueError(f"band_width_mm: must be > 0, got {band_width_mm!r}")
        self.centres_mm = centres_mm  # as given (callers may recognise their own array)
        self.projector = projector
        self.mapping = mapping = _Mapping(projector)
        plus, minus = band_edges(centres, 0.5 * band_width_mm)
        px = mapping.to_px(np.concatenate([plus, minus]))
        if not np.isfinite(px).all():
            raise ValueError("centres_mm: the strip's footprint must map to finite projector pixels")
        c0 = max(0, int(math.floor(px[:, 0].min())) - 1)
        c1 = min(int(width_px), int(math.ceil(px[:, 0].max())) + 2)
        r0 = max(0, int(math.floor(px[:, 1].min())) - 1)
        r1 = min(int(height_px), int(math.ceil(px[:, 1].max())) + 2)
        self.box = (r0, max(r0, r1), c0, max(c0, c1))
        self._pieces: dict[tuple[int, int], tuple] = {}
        self._corners: tuple | None = None
        self.mask = np.zeros((self.box[1] - r0, self.box[3] - c0), dtype=np.uint8)
        if self.mask.size:
            offset = np.array([c0, r0], dtype=np.float64)
            draw_mask(np.ones(centres.shape[0], dtype=bool), centres, 0.5 * band_width_mm,
                      lambda p: mapping.to_px(p) - offset, self.mask)

    def pieces(self, block_px: int, width_px: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The shadow's pixels as runs along rows, cut where blocks of block_px columns begin:
        (row, col0, col1, block) each (P,) intp, absolute pixel rows and columns [col0, col1),
        block = its block's flat index (row // B) * nbx + col // B (kept per block size)."""
        key = (int(block_px), int(width_px))
        cached = self._pieces.get(key)
        if cached is not None:
            return cached
        bsz = key[0]
        nbx = -(-key[1] // bsz)
        hh, ww = self.mask.shape
        # the changes along each row of the mask with a dark column either side: an even number
        # per row, each run's start then its end, in row-major order
        padded = np.zeros((hh, ww + 2), dtype=np.uint8)
        padded[:, 1:-1] = self.mask
        change = np.flatnonzero(padded[:, 1:] != padded[:, :-1])
        r0, _, c0, _ = self.box
        rows = change[0::2] // (ww + 1) + r0
        starts = change[0::2] % (ww + 1) + c0
        ends = change[1::2] % (ww + 1) + c0
        first, last = starts // bsz, (ends - 1) // bsz
        count = last - first + 1
        idx = np.repeat(np.arange(rows.size), count)
        col_block = first[idx] + (np.arange(idx.size) - np.repeat(np.cumsum(count) - count, count))
        col0 = np.maximum(starts[idx], col_block * bsz)
        col1 = np.minimum(ends[idx], (col_block + 1) * bsz)
        out = (rows[idx], col0, col1, (rows[idx] // bsz) * nbx + col_block)
        self._pieces[key] = out
        return out

    def piece_corners(self, block_px: int, width_px: int,
                      window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray]:
        """For a summed-area table of the pixel columns [x0, x1) and rows [y0, y1) (window,
        flattened): the table indices (4, P) of the :meth:`pieces` inside it -- (r + 1, col1),
        (r, col1), (r + 1, col0), (r, col0) -- and their blocks (P,) (kept for the last window:
        the same lit blocks are common from one image to the next)."""
        key = (int(block_px), int(width_px), tuple(int(v) for v in window))
        if self._corners is not None and self._corners[0] == key:
            return self._corners[1], self._corners[2]
        x0, x1, y0, y1 = key[2]
        rows, col0, col1, block = self.pieces(block_px, width_px)
        inside = (rows >= y0) & (rows < y1) & (col0 >= x0) & (col1 <= x1)
        if not inside.all():
            rows, col0, col1, block = rows[inside], col0[inside], col1[inside], block[inside]
        stride = x1 - x0 + 1
        top = (rows - y0) * stride - x0
        below = top + stride
        corners = np.stack([below + col1, top + col1, below + col0, top + col0])
        self._corners = (key, corners, block)
        return corners, block

    def over(self, r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        """(r1 - r0, c1 - c0) uint8: the shadow over that pixel rectangle."""
        out = np.zeros((r1 - r0, c1 - c0), dtype=np.uint8)
        a0, a1 = max(r0, self.box[0]), min(r1, self.box[1])
        b0, b1 = max(c0, self.box[2]), min(c1, self.box[3])
        if a1 > a0 and b1 > b0:
            out[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0] = self.mask[a0 - self.box[0] : a1 - self.box[0],
                                                                b0 - self.box[2] : b1 - self.box[2]]
        return out


@functools.lru_cache(maxsize=8)
def _block_areas(block_px: int, width_px: int, height_px: int) -> np.ndarray:
    """(nby, nbx) pixel count of each block (read-only)."""
    xe = np.minimum(np.arange(-(-width_px // block_px) + 1) * block_px, width_px)
    ye = np.minimum(np.arange(-(-height_px // block_px) + 1) * block_px, height_px)
    out = np.outer(np.diff(ye), np.diff(xe)).astype(np.float64)
    out.setflags(write=False)
    return out


def background_irradiance(image: ProjectedImage, projector: Homography | PlaneCamera | np.ndarray,
                          centres_mm: np.ndarray, band_width_mm: float, block_px: int = 24,
                          shadow: StripShadow | None = None) -> BackgroundIrradiance:
    """The light of ``image`` that misses the strip, on blocks of ``block_px`` projector px.

    centres_mm: (n >= 2, 2) world positions of the cell centres along the centreline, mm,
    equally spaced in material length (the heat cells); band_width_mm: apparent width.
    The strip's shadow is its footprint (the same cell quads the controller's mask uses,
    :func:`labctl.mask.draw_mask`) rasterised with the pixel-centre rule; each block keeps the
    exact sum of its unshadowed pixels. Only the blocks that hold lit pixels are summed
    (the rest are dark), so a mask along the strip costs ~0.1-0.2 ms, a full image ~2 ms.
    shadow: the footprint of these centres already rasterised (:class:`StripShadow`), to
    reuse for several images (then ``centres_mm`` is not looked at again).
    """
    if isinstance(block_px, bool) or int(block_px) != block_px or block_px < 1:
        raise ValueError(f"block_px: must be a whole number >= 1, got {block_px!r}")
    if shadow is None:
        centres = as_points(centres_mm, "centres_mm")
        if centres.ndim != 2 or centres.shape[0] < 2:
            raise ValueError(f"centres_mm: expected shape (n >= 2, 2), got {centres.shape}")
        if not band_width_mm > 0:
            raise ValueError(f"band_width_mm: must be > 0, got {band_width_mm!r}")
    bsz = int(block_px)
    w, h = image.width_px, image.height_px
    mapping = shadow.mapping if shadow is not None and shadow.projector is projector else _Mapping(projector)
    nbx, nby = -(-w // bsz), -(-h // bsz)
    remainder = np.zeros((nby, nbx))
    r0, r1, c0, c1 = image.lit_box
    region = None
    if r1 > r0:
        # the lit pixels' rectangle, widened to whole blocks
        bx0, bx1 = c0 // bsz, -(-c1 // bsz)
        by0, by1 = r0 // bsz, -(-r1 // bsz)
        x0, x1 = bx0 * bsz, min(bx1 * bsz, w)
        y0, y1 = by0 * bsz, min(by1 * bsz, h)
        if shadow is None:
            shadow = StripShadow(projector, centres, band_width_mm, w, h)
        # the summed-area table of the lit blocks (kept on the image: the strip's cells are
        # integrated on it too); each block's light, less the light on the shadow's pixels
        # (row runs inside one block each: four table look-ups a run)
        flat = image.sat_window(x0, x1, y0, y1)
        stride = x1 - x0 + 1
        xe = np.minimum(np.arange(bx0, bx1 + 1) * bsz, w) - x0
        ye = np.minimum(np.arange(by0, by1 + 1) * bsz, h) - y0
        corners, block = shadow.piece_corners(bsz, w, (x0, x1, y0, y1))
        c = flat[ye[:, None] * stride + xe[None, :]].astype(np.float64)
        total = np.zeros((nby, nbx))
        total[by0:by1, bx0:bx1] = c[1:, 1:] - c[:-1, 1:] - c[1:, :-1] + c[:-1, :-1]
        looked = flat[corners]  # (4, P): each run's row prefix sums at its two ends, rows r + 1 and r
        on_shadow = ((looked[0] - looked[1]) - (looked[2] - looked[3])).astype(np.float64)
        remainder = total - np.bincount(block, weights=on_shadow, minlength=nby * nbx).reshape(nby, nbx)
        if image.values.dtype != np.uint8:  # (integer sums are exact; float ones may round below 0)
            np.maximum(remainder, 0.0, out=remainder)
        region = total
    irr = remainder * (image.w_m2_per_unit / _block_areas(bsz, w, h))

    def fraction() -> np.ndarray:
        total = region if region is not None else np.zeros((nby, nbx))
        return np.where(total > 0, 1.0 - remainder / np.where(total > 0, total, 1.0), 0.0)

    return BackgroundIrradiance(irr, bsz, w, h, mapping, fraction)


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
