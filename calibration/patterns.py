"""Calibration patterns: marked dot grids, as projector images and as printed cards.

Every pattern the procedures use is a rectangular grid of round dots with an "L" of three
larger *marker* dots that fixes the grid's indexing in any image, whatever its rotation,
mirroring or perspective (:func:`calibration.detect.match_marked_grid`):

    markers at grid indices (i0, j0), (i0 + 2, j0), (i0, j0 + 1)

The three distances between them (2, 1 and sqrt(5) pitches for a square grid) are all
different, so each marker is recognised by its distances alone, and the three fix an
affine map from grid indices to the image that seeds the matching of every other dot.

- :class:`MarkedGrid`: the grid itself (counts, pitch, origin, marker position), in any unit.
- :class:`DotPattern`, :func:`projector_dot_grid` (a grid in projector pixels) and
  :func:`world_dot_pattern` (dots at chosen world positions, through a projector
  calibration): dots drawn into 1920 x 1080 projector images. A dot is the set of projector
  pixels whose centres lie within its radius of its centre; a DMD pixel is binary, so the
  light's centroid is the mean of the lit pixel centres, which :meth:`DotPattern.image`
  returns exactly (dots are drawn on integer centres, where it is the centre itself).
- :class:`CardLayout`: a printed card of dark dots on white with known spacing in mm,
  placed in the strip's plane at a known position in the world frame (docs/calibration.md);
  it gives the visible camera its world -> pixel mapping.
- :func:`uniform_image`, :func:`rect_image`: full fields and patches (flat fields, heating,
  latency flashes).

Conventions (labctl.geometry): pixel (u, v) = (column, row), centre of ``image[i, j]`` at
(j, i). Images are (height, width) uint8, 0 dark, 255 full power.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl.config import Section
from labctl.errors import ConfigError

__all__ = [
    "MarkedGrid",
    "DotPattern",
    "projector_dot_grid",
    "world_dot_pattern",
    "CardLayout",
    "card_layout_from_section",
    "default_card_layout",
    "uniform_image",
    "rect_image",
    "draw_discs",
    "PROJECTOR_SIZE_PX",
]

PROJECTOR_SIZE_PX = (1920, 1080)  # (width, height), HARDWARE.md


@dataclass(frozen=True)
class MarkedGrid:
    """A columns x rows grid of dots with a marker "L" (module docstring).

    columns, rows: dot counts along i (first axis of the positions) and j.
    pitch: (along i, along j) spacing, in the grid's unit (px on a projector, mm on a card).
    origin: position of dot (0, 0). marker: (i0, j0) of the marker at the L's corner; the
    others are (i0 + 2, j0) and (i0, j0 + 1), all inside the grid.

    Dot k has indices (k % columns, k // columns) and position origin + (i, j) * pitch.
    """

    columns: int
    rows: int
    pitch: tuple[float, float]
    origin: tuple[float, float]
    marker: tuple[int, int]

    def __post_init__(self) -> None:
        for name in ("columns", "rows"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 2:
                raise ValueError(f"MarkedGrid.{name}: must be a whole number >= 2, got {v!r}")
        px, py = (float(p) for p in self.pitch)
        if not (math.isfinite(px) and math.isfinite(py) and px != 0 and py != 0):
            raise ValueError(f"MarkedGrid.pitch: must be two finite non-zero numbers, got {self.pitch!r}")
        # The L is recognised by its side lengths 2|px| and |py|: they must differ clearly.
        if abs(abs(2.0 * px) / abs(py) - 1.0) < 0.25:
            raise ValueError(f"MarkedGrid.pitch: the marker L's sides 2 |pitch_i| and |pitch_j| must differ by "
                             f"more than 25% (got pitch {self.pitch!r})")
        i0, j0 = self.marker
        if not (0 <= i0 and i0 + 2 < self.columns and 0 <= j0 and j0 + 1 < self.rows):
            raise ValueError(f"MarkedGrid.marker: the L at {self.marker!r} (and +2 along i, +1 along j) must lie "
                             f"inside the {self.columns} x {self.rows} grid")
        object.__setattr__(self, "columns", int(self.columns))
        object.__setattr__(self, "rows", int(self.rows))
        object.__setattr__(self, "pitch", (px, py))
        object.__setattr__(self, "origin", (float(self.origin[0]), float(self.origin[1])))
        object.__setattr__(self, "marker", (int(i0), int(j0)))

    @property
    def size(self) -> int:
        return self.columns * self.rows

    def indices(self) -> np.ndarray:
        """(n, 2) int64 grid indices (i, j) of every dot, i fastest."""
        j, i = np.divmod(np.arange(self.size), self.columns)
        return np.stack([i, j], axis=1)

    def positions(self) -> np.ndarray:
        """(n, 2) float64 positions of every dot, in the grid's unit."""
        return self.at(self.indices())

    def at(self, ij: np.ndarray) -> np.ndarray:
        """Positions (..., 2) of (possibly fractional) grid indices (..., 2)."""
        ij = np.asarray(ij, dtype=np.float64)
        return np.asarray(self.origin) + ij * np.asarray(self.pitch)

    def marker_indices(self) -> np.ndarray:
        """(3, 2) indices of the markers: the L's corner, the far one along i, the one along j."""
        i0, j0 = self.marker
        return np.array([[i0, j0], [i0 + 2, j0], [i0, j0 + 1]])

    def is_marker(self) -> np.ndarray:
        """(n,) bool: which dots are markers."""
        ij = self.indices()
        m = self.marker_indices()
        return ((ij[:, None, :] == m[None, :, :]).all(axis=2)).any(axis=1)


# -- drawing ---------------------------------------------------------------------------------


def draw_discs(image: np.ndarray, centres_px: np.ndarray, radii_px: np.ndarray, level: int = 255) -> np.ndarray:
    """Draw discs into ``image`` (H, W) uint8 in place; return the lit-pixel centroids (n, 2).

    A disc lights every pixel whose centre is within its radius of its centre (pixel
    centres at integer (u, v)). Returns, per disc, the mean of its lit pixel centres (the
    centroid of the light it sends), NaN for a disc with no pixel in the image.
    """
    c = np.asarray(centres_px, dtype=np.float64).reshape(-1, 2)
    r = np.broadcast_to(np.asarray(radii_px, dtype=np.float64), (c.shape[0],))
    h, w = image.shape
    out = np.full(c.shape, np.nan)
    for k, ((u, v), rad) in enumerate(zip(c, r)):
        u0 = max(0, int(math.floor(u - rad)))
        u1 = min(w - 1, int(math.ceil(u + rad)))
        v0 = max(0, int(math.floor(v - rad)))
        v1 = min(h - 1, int(math.ceil(v + rad)))
        if u1 < u0 or v1 < v0:
            continue
        uu, vv = np.meshgrid(np.arange(u0, u1 + 1), np.arange(v0, v1 + 1))
        inside = (uu - u) ** 2 + (vv - v) ** 2 <= rad * rad
        if not inside.any():
            continue
        image[v0 : v1 + 1, u0 : u1 + 1][inside] = level
        out[k] = (uu[inside].mean(), vv[inside].mean())
    return out


def uniform_image(level: int = 255, size_px: tuple[int, int] = PROJECTOR_SIZE_PX) -> np.ndarray:
    """A (height, width) uint8 projector image at one level (0..255)."""
    if not 0 <= int(level) <= 255:
        raise ValueError(f"uniform_image: level must be in 0..255, got {level!r}")
    return np.full((size_px[1], size_px[0]), int(level), dtype=np.uint8)


def rect_image(u0: int, v0: int, u1: int, v1: int, level: int = 255,
               size_px: tuple[int, int] = PROJECTOR_SIZE_PX) -> np.ndarray:
    """A dark projector image with the pixel rectangle columns u0..u1-1, rows v0..v1-1 at ``level``."""
    w, h = size_px
    if not (0 <= u0 < u1 <= w and 0 <= v0 < v1 <= h):
        raise ValueError(f"rect_image: rectangle ({u0}, {v0}) - ({u1}, {v1}) must lie inside {w} x {h} px")
    img = np.zeros((h, w), dtype=np.uint8)
    img[v0:v1, u0:u1] = int(level)
    return img


@dataclass(frozen=True)
class DotPattern:
    """Dots for the projector, indexed by a marked grid.

    grid: the dots' layout and indexing, in its own unit (projector px for a pixel grid,
    world mm for dots placed on the world plane). centres_px: (n, 2) projector pixel centre
    of every grid dot (NaN: not drawn). radius_px, marker_radius_px: disc radii.
    size_px: (width, height) of the projector image.
    """

    grid: MarkedGrid
    centres_px: np.ndarray
    radius_px: float
    marker_radius_px: float
    size_px: tuple[int, int] = PROJECTOR_SIZE_PX

    def __post_init__(self) -> None:
        if not (self.radius_px > 0 and self.marker_radius_px > self.radius_px):
            raise ValueError(f"DotPattern: need 0 < radius_px < marker_radius_px, got {self.radius_px!r}, "
                             f"{self.marker_radius_px!r}")
        c = np.asarray(self.centres_px, dtype=np.float64)
        if c.shape != (self.grid.size, 2):
            raise ValueError(f"DotPattern.centres_px: expected shape ({self.grid.size}, 2), got {c.shape}")
        c = c.copy()
        c.setflags(write=False)
        object.__setattr__(self, "centres_px", c)

    def radii(self) -> np.ndarray:
        """(n,) radius of every dot, px."""
        return np.where(self.grid.is_marker(), self.marker_radius_px, self.radius_px)

    @property
    def drawn(self) -> np.ndarray:
        """(n,) bool: dots with a centre (the others are never drawn)."""
        return np.isfinite(self.centres_px).all(axis=1)

    def image(self) -> tuple[np.ndarray, np.ndarray]:
        """(image (H, W) uint8, light centroids (n, 2) projector px; NaN for dots not drawn)."""
        w, h = self.size_px
        img = np.zeros((h, w), dtype=np.uint8)
        cent = np.full(self.centres_px.shape, np.nan)
        sel = self.drawn
        cent[sel] = draw_discs(img, self.centres_px[sel], self.radii()[sel])
        return img, cent


def projector_dot_grid(columns: int = 16, rows: int = 9, pitch_px: int = 112, radius_px: float = 12.0,
                       marker_radius_px: float = 20.0, size_px: tuple[int, int] = PROJECTOR_SIZE_PX,
                       marker: tuple[int, int] | None = None) -> DotPattern:
    """A grid of dots centred in the projector image, on integer pixel centres (so each dot's
    light centroid is its centre exactly). marker: (i0, j0) of the L (default: near the centre)."""
    w, h = size_px
    if int(pitch_px) != pitch_px or pitch_px <= 0:
        raise ValueError(f"projector_dot_grid: pitch_px must be a positive whole number of pixels, got {pitch_px!r}")
    u0 = round(0.5 * (w - 1 - (columns - 1) * pitch_px))
    v0 = round(0.5 * (h - 1 - (rows - 1) * pitch_px))
    if u0 - marker_radius_px < 0 or v0 - marker_radius_px < 0:
        raise ValueError(f"projector_dot_grid: {columns} x {rows} dots at {pitch_px} px pitch do not fit {w} x {h} px")
    if marker is None:
        marker = (max(0, min(columns - 3, columns // 2 - 1)), max(0, min(rows - 2, rows // 2 - 1)))
    grid = MarkedGrid(columns, rows, (float(pitch_px), float(pitch_px)), (float(u0), float(v0)), marker)
    return DotPattern(grid, grid.positions(), radius_px, marker_radius_px, size_px)


def world_dot_pattern(grid_mm: MarkedGrid, world_to_projector, radius_px: float, marker_radius_px: float,
                      size_px: tuple[int, int] = PROJECTOR_SIZE_PX, margin_px: float = 2.0) -> DotPattern:
    """Dots at the world positions of ``grid_mm``, drawn at the nearest projector pixel centres.

    world_to_projector: a callable (n, 2) mm -> (n, 2) projector px (e.g. a PlaneCamera's
    ``world_to_pixel``). Dots whose disc would leave the image are not drawn (NaN centres).
    """
    px = np.asarray(world_to_projector(grid_mm.positions()), dtype=np.float64)
    centres = np.rint(px)
    w, h = size_px
    r = np.where(grid_mm.is_marker(), marker_radius_px, radius_px)[:, None]
    inside = (np.isfinite(centres).all(axis=1)
              & (centres - r >= margin_px).all(axis=1) & (centres[:, 0] + r[:, 0] <= w - 1 - margin_px)
              & (centres[:, 1] + r[:, 0] <= h - 1 - margin_px))
    centres[~inside] = np.nan
    return DotPattern(grid_mm, centres, radius_px, marker_radius_px, size_px)


# -- the printed card -------------------------------------------------------------------------


@dataclass(frozen=True)
class CardLayout:
    """A printed calibration card: dark dots on white, mounted in the strip's plane.

    grid: dot centres in WORLD mm (the card's dot (0, 0) at ``grid.origin``, its i axis along
    world x, j along world y): the card is mounted against the rig's reference (the left
    clamp face and the clamp line; docs/calibration.md), which is what ties the visible
    camera to the world frame. dot_diameter_mm, marker_diameter_mm: printed diameters.
    """

    grid: MarkedGrid
    dot_diameter_mm: float = 0.8
    marker_diameter_mm: float = 1.3

    def __post_init__(self) -> None:
        if not (0 < self.dot_diameter_mm < self.marker_diameter_mm):
            raise ValueError(f"CardLayout: need 0 < dot_diameter_mm < marker_diameter_mm, got "
                             f"{self.dot_diameter_mm!r}, {self.marker_diameter_mm!r}")
        pitch = min(abs(self.grid.pitch[0]), abs(self.grid.pitch[1]))
        if self.marker_diameter_mm >= 0.8 * pitch:
            raise ValueError(f"CardLayout: marker_diameter_mm {self.marker_diameter_mm!r} must be below 0.8 x the "
                             f"pitch ({pitch:g} mm) so neighbouring dots stay apart")

    def dots_mm(self) -> np.ndarray:
        """(n, 2) world mm of every dot centre."""
        return self.grid.positions()


def default_card_layout() -> CardLayout:
    """The card the simulator's rig uses: 27 x 15 dots at 2 mm from world (-6, -14) mm, so it
    fills the visible camera's 48 x 27 mm field; markers around (18, 0) mm."""
    return CardLayout(MarkedGrid(27, 15, (2.0, 2.0), (-6.0, -14.0), (12, 7)), 0.8, 1.3)


def card_layout_from_section(sec: Section) -> CardLayout:
    """A card from a YAML mapping (ConfigError naming file, field and value)::

        columns: 27
        rows: 15
        pitch_mm: 2.0            # or [along x, along y]
        origin_mm: [-6.0, -14.0] # world position of dot (0, 0)
        marker: [12, 7]          # (i0, j0) of the marker L
        dot_diameter_mm: 0.8
        marker_diameter_mm: 1.3
    """
    columns = sec.integer("columns", min=3)
    rows = sec.integer("rows", min=2)
    raw = sec.raw("pitch_mm")
    if isinstance(raw, (list, tuple)):
        p = sec.array("pitch_mm", length=2)
        pitch = (float(p[0]), float(p[1]))
    else:
        v = sec.number("pitch_mm", min=0.0, min_inclusive=False)
        pitch = (v, v)
    origin = sec.array("origin_mm", length=2)
    marker = sec.array("marker", length=2)
    if not all(float(m).is_integer() for m in marker):
        raise sec.error("marker", marker.tolist(), "must be two whole numbers (grid indices)")
    dot = sec.number("dot_diameter_mm", 0.8, min=0.0, min_inclusive=False)
    mark = sec.number("marker_diameter_mm", 1.3, min=0.0, min_inclusive=False)
    sec.reject_unknown()
    try:
        grid = MarkedGrid(columns, rows, pitch, (float(origin[0]), float(origin[1])), (int(marker[0]), int(marker[1])))
        return CardLayout(grid, dot, mark)
    except ValueError as exc:
        raise ConfigError(sec.file, sec.field(""), dict(sec.data), str(exc)) from None
