"""Projector light on the strip and on the background behind it.

The projector shows the same images a real one accepts: (1080, 1920) bool or uint8 (see
:class:`ProjectorLight` for the radiometric map). Its light falls on the strip's plane
through the world->projector mapping (a :class:`labctl.geometry.Homography`, a
:class:`labctl.geometry.PlaneCamera`, or a plain (3, 3) matrix, world mm -> projector px,
pixel centres at integer (u, v), pixel ``image[i, j]`` covering [j - 1/2, j + 1/2] x
[i - 1/2, i + 1/2]).

Strip cells
-----------
Each heat cell's footprint is the piece of the band of apparent width ``band_width_mm``
(0.6 mm, ~29 px) around the centreline that the cell covers along it (``cell_length_mm``,
0.2 mm = ~9.6 px at N = 200). Mapped into the projector image it is (to first order, the
local Jacobian of the mapping) a parallelogram spanned by J t dS and J n b.

The irradiance of a cell is the mean of the image's irradiance over that footprint, computed
from a summed-area table (SAT) of the image:

- The image is constant on pixels, so its integral image I(a, b) is *bilinear* inside each
  pixel, and bilinear interpolation of the SAT at real-valued corners gives the exact
  integral of the pixelated image over any axis-aligned box, however it cuts pixels.
- The footprint is split into ``tiles_along`` x ``tiles_across`` equal sub-parallelograms
  (default 1 x 3: tiles of ~9.6 x 9.7 px, nearly square), and each tile is integrated as the
  axis-aligned box with the tile's centre, the aspect of its bounding box and exactly its
  area. When the strip runs along a pixel axis the boxes are the tiles and the result is
  exact for any mask (a mask edge half-way across a cell gives exactly half). A tilted tile's
  box differs from it only near its corners, and by symmetry a straight edge through a tile's
  centre still splits the box in half; the residual error for edges elsewhere is bounded by
  the corner area and shrinks with finer tiles (measured in ``bench/heat.py``).
- Uniform light gives the exact value for any tilt; light outside the projector image is 0.

Cost: building the SAT of a 1080p image (``cv2.integral``) ~0.4 ms once per new image;
sampling 200 cells x 3 tiles ~0.1 ms (16 SAT look-ups per tile, vectorised).

Background
----------
:func:`background_irradiance` returns the light that misses the strip on a coarse grid of
projector blocks (default 24 x 24 px = 0.5 mm): the strip's shadow is its footprint
rasterised with the pixel-centre rule (by :func:`labctl.mask.draw_mask`, the same footprint
the controller's masks use), and each block keeps the exact sum of its unshadowed pixels, so
the map is never negative. Strip light (tile boxes) and background light (shadow pixels)
together equal the image's light up to the sub-pixel difference between the exact footprint
and its pixel-centre rasterisation along the band's edges (measured in ``bench/heat.py``).
:meth:`BackgroundIrradiance.at_world` interpolates the block map at world points, e.g. the
thermal renderer's pixel centres. Cost ~1-2 ms per image (a fill and a second SAT).

Keystone: the irradiance at a world point is the pixel's code mapped through
:class:`ProjectorLight` and does not vary with the homography's local area scale; the
projector is assumed to be calibrated to a uniform full-power irradiance over its field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from labctl.geometry import Homography, PlaneCamera, as_points
from sim.material import FULL_POWER_W_M2

__all__ = [
    "ProjectorLight",
    "ProjectedImage",
    "StripIrradiance",
    "BackgroundIrradiance",
    "sample_strip",
    "background_irradiance",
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


class ProjectedImage:
    """One projector image prepared for sampling: its summed-area table.

    image: (height_px, width_px) bool or uint8, exactly what the projector is shown.
    light: the projector's radiometric model.

    Attributes: ``values`` ((H, W) uint8 codes or 0/1, or float64 gamma-mapped fractions),
    ``sat`` ((H + 1, W + 1) int32 or float64, ``sat[i, j]`` = sum of ``values`` over rows < i
    and columns < j) and ``w_m2_per_unit`` (irradiance of one unit of ``values``).
    """

    def __init__(self, image: np.ndarray, light: ProjectorLight | None = None):
        self.light = light if light is not None else ProjectorLight()
        img = np.asarray(image)
        shape = (self.light.height_px, self.light.width_px)
        if img.shape != shape:
            raise ValueError(f"projector image: expected shape {shape}, got {img.shape}")
        if img.dtype == np.bool_:
            self.values = np.ascontiguousarray(img).view(np.uint8)
            self.sat = cv2.integral(self.values)
            self.w_m2_per_unit = self.light.full_power_w_m2
        elif img.dtype == np.uint8:
            if self.light.gamma == 1.0:
                self.values = np.ascontiguousarray(img)
                self.sat = cv2.integral(self.values)
                self.w_m2_per_unit = self.light.full_power_w_m2 / 255.0
            else:
                lut = (np.arange(256) / 255.0) ** self.light.gamma
                self.values = lut[img]
                self.sat = cv2.integral(self.values, sdepth=cv2.CV_64F)
                self.w_m2_per_unit = self.light.full_power_w_m2
        else:
            raise ValueError(f"projector image: dtype must be bool or uint8, got {img.dtype}")
        self._flat = self.sat.ravel()
        self.height_px, self.width_px = shape

    @property
    def mean_irradiance_w_m2(self) -> float:
        """Mean irradiance over the whole image, W/m^2."""
        return float(self.sat[-1, -1]) * self.w_m2_per_unit / (self.width_px * self.height_px)

    def box_integral(self, u0: np.ndarray, v0: np.ndarray, u1: np.ndarray, v1: np.ndarray) -> np.ndarray:
        """Exact integral of the image over axis-aligned boxes [u0, u1] x [v0, v1] (pixel coords).

        All arguments (m,) float64 with u0 <= u1, v0 <= v1. Returns (m,) in SAT units x px^2
        (multiply by ``w_m2_per_unit`` for W/m^2 x px^2). Parts outside the image count as dark.
        """
        w, h = self.width_px, self.height_px
        m = u0.shape[0]
        # SAT coordinates a = u + 1/2, b = v + 1/2 of both box edges, clipped to the image.
        a = np.concatenate([u0, u1])
        a += 0.5
        np.clip(a, 0.0, float(w), out=a)
        b = np.concatenate([v0, v1])
        b += 0.5
        np.clip(b, 0.0, float(h), out=b)
        ia = a.astype(np.intp)  # a >= 0, so truncation is floor
        np.minimum(ia, w - 1, out=ia)
        ib = b.astype(np.intp)
        np.minimum(ib, h - 1, out=ib)
        fa = (a - ia).reshape(1, 2, m)
        fb = (b - ib).reshape(2, 1, m)
        ib *= w + 1
        base = ib.reshape(2, 1, m) + ia.reshape(1, 2, m)  # (y edge, x edge, box)
        flat = self._flat
        s00 = flat[base]
        s01 = flat[base + 1]
        base += w + 1
        s10 = flat[base]
        s11 = flat[base + 1]
        # The integral image is bilinear inside a pixel: interpolate it.
        top = s00 + fa * (s01 - s00)
        corner = top + fb * (s10 + fa * (s11 - s10) - top)
        return corner[1, 1] - corner[1, 0] - corner[0, 1] + corner[0, 0]


class _Mapping:
    """world mm -> projector px and its Jacobian, from a Homography, PlaneCamera or (3, 3) array."""

    def __init__(self, projector: Homography | PlaneCamera | np.ndarray):
        self.camera = projector if isinstance(projector, PlaneCamera) else None
        if self.camera is not None:
            self.homography = None
            self.to_px = projector.world_to_pixel
        else:
            if not isinstance(projector, Homography):
                projector = Homography(np.asarray(projector, dtype=np.float64))
            self.homography = projector
            self.to_px = projector.apply

    def px_and_jacobian(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """(u, v, du/dx, du/dy, dv/dx, dv/dy) at world points x, y (n,) mm, each (n,)."""
        if self.camera is not None:
            p = np.stack([x, y], axis=1)
            px = self.camera.world_to_pixel(p)
            j = self.camera.jacobian(p)
            return px[:, 0], px[:, 1], j[:, 0, 0], j[:, 0, 1], j[:, 1, 0], j[:, 1, 1]
        m = self.homography.matrix
        rw = 1.0 / (m[2, 0] * x + m[2, 1] * y + m[2, 2])
        u = (m[0, 0] * x + m[0, 1] * y + m[0, 2]) * rw
        v = (m[1, 0] * x + m[1, 1] * y + m[1, 2]) * rw
        return (u, v, (m[0, 0] - u * m[2, 0]) * rw, (m[0, 1] - u * m[2, 1]) * rw,
                (m[1, 0] - v * m[2, 0]) * rw, (m[1, 1] - v * m[2, 1]) * rw)


@dataclass(frozen=True, eq=False)
class StripIrradiance:
    """Projector light on the strip's cells.

    irradiance_w_m2: (n,) mean incident irradiance over each cell's footprint, W/m^2
        (multiply by the absorptance for the heat model's absorbed irradiance).
    power_w: (n,) incident power on each cell, irradiance x footprint area, W.
    footprint_area_mm2: (n,) cell length x band width, mm^2.
    """

    irradiance_w_m2: np.ndarray
    power_w: np.ndarray
    footprint_area_mm2: np.ndarray


def sample_strip(image: ProjectedImage, projector: Homography | PlaneCamera | np.ndarray, centres_mm: np.ndarray,
                 tangents: np.ndarray, cell_length_mm: float | np.ndarray, band_width_mm: float, *,
                 tiles_along: int = 1, tiles_across: int = 3) -> StripIrradiance:
    """Irradiance on each cell of the strip from one projector image.

    image: the prepared projector image. projector: world mm -> projector px.
    centres_mm: (n, 2) world positions of the cell centres on the centreline, mm.
    tangents: (n, 2) centreline direction at the centres (normalised here; sign irrelevant).
    cell_length_mm: scalar or (n,) material length of each cell, mm. band_width_mm: the
    strip's apparent width across the centreline, mm.
    tiles_along, tiles_across: footprint subdivision (module docstring).
    """
    if isinstance(tiles_along, bool) or int(tiles_along) != tiles_along or tiles_along < 1:
        raise ValueError(f"tiles_along: must be a whole number >= 1, got {tiles_along!r}")
    if isinstance(tiles_across, bool) or int(tiles_across) != tiles_across or tiles_across < 1:
        raise ValueError(f"tiles_across: must be a whole number >= 1, got {tiles_across!r}")
    m_l, m_w = int(tiles_along), int(tiles_across)
    centres = as_points(centres_mm, "centres_mm")
    tang = as_points(tangents, "tangents")
    if centres.ndim != 2 or tang.shape != centres.shape:
        raise ValueError(f"centres_mm and tangents: expected two (n, 2) arrays, got {centres.shape}, {tang.shape}")
    n = centres.shape[0]
    norm = np.hypot(tang[:, 0], tang[:, 1])
    if not np.all(norm > 0):
        raise ValueError("tangents: every tangent must be a non-zero vector")
    tang = tang / norm[:, None]
    length = np.broadcast_to(np.asarray(cell_length_mm, dtype=np.float64), (n,))
    if not (np.all(length > 0) and band_width_mm > 0):
        raise ValueError("cell_length_mm and band_width_mm: must be > 0")
    mapping = _Mapping(projector)
    tx = tang[:, 0]
    ty = tang[:, 1]
    u, v, jxx, jxy, jyx, jyy = mapping.px_and_jacobian(centres[:, 0], centres[:, 1])
    if not (np.all(np.isfinite(u)) and np.all(np.isfinite(v))):
        raise ValueError("centres_mm: some cells map to infinity in the projector (check the mapping)")
    # One tile's extent along the strip (J t dS / m_l) and across it (J n b / m_w), px;
    # n = (-ty, tx).
    la = length / m_l
    wa = band_width_mm / m_w
    along_u = (jxx * tx + jxy * ty) * la
    along_v = (jyx * tx + jyy * ty) * la
    across_u = (jxy * tx - jxx * ty) * wa
    across_v = (jyy * tx - jyx * ty) * wa
    area = np.abs(along_u * across_v - along_v * across_u)  # one tile, px^2
    # Axis-aligned box of the tile's bounding-box aspect and exactly its area.
    hx = np.abs(along_u) + np.abs(across_u)
    hy = np.abs(along_v) + np.abs(across_v)
    scale = np.sqrt(area / (hx * hy))
    hx *= 0.5 * scale
    hy *= 0.5 * scale
    tiles = m_l * m_w
    if tiles == 1:
        cu, cv = u, v
    else:
        ka = np.arange(m_l) + 0.5 - 0.5 * m_l
        kw = np.arange(m_w) + 0.5 - 0.5 * m_w
        off_a = np.repeat(ka, m_w)[None, :]
        off_w = np.tile(kw, m_l)[None, :]
        cu = (u[:, None] + off_a * along_u[:, None] + off_w * across_u[:, None]).ravel()
        cv = (v[:, None] + off_a * along_v[:, None] + off_w * across_v[:, None]).ravel()
        hx = np.repeat(hx, tiles)
        hy = np.repeat(hy, tiles)
    sums = image.box_integral(cu - hx, cv - hy, cu + hx, cv + hy)
    per_cell = sums if tiles == 1 else sums.reshape(n, tiles).sum(axis=1)
    irr = per_cell * (image.w_m2_per_unit / tiles) / area
    fp_area = length * band_width_mm
    return StripIrradiance(irr, irr * fp_area * 1e-6, fp_area)


@dataclass(frozen=True, eq=False)
class BackgroundIrradiance:
    """Light that misses the strip, on a grid of projector pixel blocks.

    irradiance_w_m2: (nby, nbx) mean irradiance of the light that reaches the background in
        each block, W/m^2. block_px: block size; block (i, j) covers projector pixels
        rows [i B, (i+1) B) and columns [j B, (j+1) B) (smaller at the far edges).
    intercepted_fraction: (nby, nbx) fraction of each block's light the strip intercepted.
    """

    irradiance_w_m2: np.ndarray
    intercepted_fraction: np.ndarray
    block_px: int
    width_px: int
    height_px: int
    _mapping: _Mapping

    def at_pixels(self, points_px: np.ndarray) -> np.ndarray:
        """Background irradiance at projector pixel positions (..., 2), W/m^2 (0 outside the image).

        Bilinear between block centres (held constant beyond the outermost centres).
        """
        p = as_points(points_px, "points_px")
        b = float(self.block_px)
        nby, nbx = self.irradiance_w_m2.shape
        u = p[..., 0]
        v = p[..., 1]
        inside = (u >= -0.5) & (u <= self.width_px - 0.5) & (v >= -0.5) & (v <= self.height_px - 0.5)
        # Block centres (the last, possibly partial, block's centre is the middle of its pixels).
        cx = (np.arange(nbx) + 0.5) * b - 0.5
        cy = (np.arange(nby) + 0.5) * b - 0.5
        cx[-1] = 0.5 * ((nbx - 1) * b + self.width_px) - 0.5
        cy[-1] = 0.5 * ((nby - 1) * b + self.height_px) - 0.5
        fx = np.interp(u, cx, np.arange(nbx, dtype=np.float64))
        fy = np.interp(v, cy, np.arange(nby, dtype=np.float64))
        ix = np.minimum(np.floor(fx).astype(np.intp), max(nbx - 2, 0))
        iy = np.minimum(np.floor(fy).astype(np.intp), max(nby - 2, 0))
        ax = np.clip(fx - ix, 0.0, 1.0) if nbx > 1 else np.zeros_like(fx)
        ay = np.clip(fy - iy, 0.0, 1.0) if nby > 1 else np.zeros_like(fy)
        g = self.irradiance_w_m2
        ix1 = np.minimum(ix + 1, nbx - 1)
        iy1 = np.minimum(iy + 1, nby - 1)
        val = ((1 - ax) * (1 - ay) * g[iy, ix] + ax * (1 - ay) * g[iy, ix1]
               + (1 - ax) * ay * g[iy1, ix] + ax * ay * g[iy1, ix1])
        return np.where(inside, val, 0.0)

    def at_world(self, points_mm: np.ndarray) -> np.ndarray:
        """Background irradiance at world points (..., 2) mm, W/m^2."""
        return self.at_pixels(self._mapping.to_px(as_points(points_mm, "points_mm")))


def background_irradiance(image: ProjectedImage, projector: Homography | PlaneCamera | np.ndarray,
                          centres_mm: np.ndarray, band_width_mm: float, block_px: int = 24) -> BackgroundIrradiance:
    """The light of ``image`` that misses the strip, on blocks of ``block_px`` projector px.

    centres_mm: (n >= 2, 2) world positions of the cell centres along the centreline, mm,
    equally spaced in material length (the heat cells); band_width_mm: apparent width.
    The strip's shadow is its footprint (the same cell quads the controller's mask uses,
    :func:`labctl.mask.draw_mask`) rasterised with the pixel-centre rule; each block keeps the
    exact sum of its unshadowed pixels. Cost ~1-2 ms per call (two full-image passes).
    """
    from labctl.mask import draw_mask

    if isinstance(block_px, bool) or int(block_px) != block_px or block_px < 1:
        raise ValueError(f"block_px: must be a whole number >= 1, got {block_px!r}")
    centres = as_points(centres_mm, "centres_mm")
    if centres.ndim != 2 or centres.shape[0] < 2:
        raise ValueError(f"centres_mm: expected shape (n >= 2, 2), got {centres.shape}")
    if not band_width_mm > 0:
        raise ValueError(f"band_width_mm: must be > 0, got {band_width_mm!r}")
    bsz = int(block_px)
    w, h = image.width_px, image.height_px
    mapping = _Mapping(projector)
    shadow = np.empty((h, w), dtype=np.uint8)
    draw_mask(np.ones(centres.shape[0], dtype=bool), centres, 0.5 * band_width_mm, mapping.to_px, shadow)
    values = image.values
    lit = values.copy()
    lit[shadow != 0] = 0
    sat = cv2.integral(lit) if lit.dtype == np.uint8 else cv2.integral(lit, sdepth=cv2.CV_64F)
    nbx, nby = -(-w // bsz), -(-h // bsz)
    xe = np.minimum(np.arange(nbx + 1) * bsz, w)
    ye = np.minimum(np.arange(nby + 1) * bsz, h)

    def block_sums(table: np.ndarray) -> np.ndarray:
        c = table[np.ix_(ye, xe)].astype(np.float64)
        return c[1:, 1:] - c[:-1, 1:] - c[1:, :-1] + c[:-1, :-1]

    total = block_sums(image.sat)
    remainder = block_sums(sat)
    block_area = np.outer(np.diff(ye), np.diff(xe)).astype(np.float64)
    frac = np.where(total > 0, 1.0 - remainder / np.where(total > 0, total, 1.0), 0.0)
    irr = remainder * image.w_m2_per_unit / block_area
    return BackgroundIrradiance(irr, frac, bsz, w, h, _mapping=mapping)
