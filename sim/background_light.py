"""Projector light that misses the strip: on the background behind it, on projector blocks.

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

The images and the world->projector mapping are :mod:`sim.projected_image`'s.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from labctl.geometry import Homography, PlaneCamera, as_points
from labctl.mask import band_edges
from sim.projected_image import ProjectedImage, ProjectorMapping

__all__ = ["BackgroundIrradiance", "BlockSampler", "StripShadow", "background_irradiance"]


class BackgroundIrradiance:
    """Light that misses the strip, on a grid of projector pixel blocks.

    irradiance_w_m2: (nby, nbx) mean irradiance of the light that reaches the background in
        each block, W/m^2. block_px: block size; block (i, j) covers projector pixels
        rows [i B, (i+1) B) and columns [j B, (j+1) B) (smaller at the far edges).
    intercepted_fraction: (nby, nbx) fraction of each block's light the strip intercepted
        (computed on first use: the world only needs the irradiance).
    """

    __slots__ = ("irradiance_w_m2", "block_px", "width_px", "height_px", "_mapping", "_fraction")

    def __init__(self, irradiance_w_m2: np.ndarray, block_px: int, width_px: int, height_px: int,
                 mapping: "ProjectorMapping", fraction):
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
        self.mapping = mapping = ProjectorMapping(projector)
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
    mapping = shadow.mapping if shadow is not None and shadow.projector is projector else ProjectorMapping(projector)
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
