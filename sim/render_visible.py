"""Visible-camera frames of the simulated rig: the strip seen side-on, the clamps, the background.

The scene, front to back: the clamps (blocks, occlude everything behind them), the strip (a
band of apparent width ``apparent_width_mm`` around its centreline) and a lit, textured
backdrop. Intensities are fractions of the sensor's full scale; the image formation is

    E(u, v)        illumination: linear gradient x smooth texture x vignetting
    scene          = clamps over (strip over backdrop), each reflectance x E, with the
                     strip's exact pixel-area coverage (sim.coverage.band_coverage), averaged
                     over sub-exposure positions when the strip moves during the exposure
    + stray light  projector image mapped into the camera x reflectance (optional)
    blurred        Gaussian PSF (sigma in px)
    + noise        shot noise (Poisson, as a Gaussian with variance = signal in electrons)
                   and read noise, from a bank of standard normals at a random offset
    quantised      round to integers, saturate, mono8 or mono16.

Everything that does not move (backdrop, clamps, their blur, the noise's standard deviation
there, and with noise on a set of complete noisy frames of the empty scene) is computed once
in the constructor. A frame copies its backdrop band by band from those noisy frames and
redraws only where the strip and the stray light change the scene, in blocks of columns
each as tall as the band within the PSF's reach (the same pixels as the bounding box would
give), the band's coverage written from its edge windows into a persistent canvas over the
blocks only. One compiled pass draws the blocks (sim.visible_kernels; the OpenCV path,
:meth:`VisibleRenderer._block`, is the readable version and is used with
``COMPILED_BLOCKS = False``; the two agree to float32 round-off): a 1080p frame costs
~1-2 ms (docs/rendering.md, Benchmark). Every frame is a new array.

Anti-aliasing is exact area coverage (box filter over each pixel) for band edges that are
straight within a pixel column; with the default settings the rendered band's
intensity-weighted centre across the strip matches the projected truth to ~1e-3 px
(tests/test_render.py, bench/render.py).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from labctl.geometry import PlaneCamera
from sim.centreline import (  # the underscored ones: the public functions without re-checking the stations
    DEFAULT_APPARENT_WIDTH_MM,
    Centreline,
    band_edges_px,
    _check_stations,
    _refine_centreline,
    _refinement_factor,
    max_px_per_mm,
)
from sim.coverage import ColumnWindows, Coverage, band_coverage, column_windows, rect_coverage
from sim.optics import ClampBlock, PlaneRemap
from sim.projected_image import lit_box
from sim.visible_kernels import MODE_EXPECTED, MODE_NOISY, MODE_QUANTISE, fill_canvas_kernel, gaussian_taps, \
    render_blocks_kernel

__all__ = ["VisibleSettings", "VisibleRenderer", "sub_exposure_fractions", "union_coverage", "union_windows"]


@dataclass(frozen=True)
class VisibleSettings:
    """How the visible camera sees the scene. Levels are fractions of full scale.

    dtype: "uint8" (full scale 255) or "uint16" (full scale 65535).
    apparent_width_mm: width of the strip's band (its thickness seen side-on).
    background_level, strip_level, clamp_level: reflectance x illumination at the frame
        centre (the strip is dark on a bright backdrop by default; any order works).
    gradient_x, gradient_y: relative change of illumination across the full width / height.
    vignetting: relative fall-off of everything at the image corners (quadratic in radius).
    texture_rms, texture_scale_px: smooth random texture of the backdrop (relative rms,
        correlation length).
    psf_sigma_px: Gaussian optical blur; 0 turns it off.
    noise: add shot and read noise (False: the exact expected image, still quantised).
    full_well_e, read_noise_e: electrons at full scale; read noise rms in electrons.
    exposure_fraction: exposure time / frame interval; the strip moves linearly from the
        previous shape to the current one over the interval and the exposure is its last
        ``exposure_fraction``.
    max_motion_step_px: largest displacement between sub-exposure positions;
        max_sub_exposures caps their number. The mean position is exact for any step (linear
        motion, midpoint rule); the smear's profile differs from the continuous one by at
        most 0.14 DN at 1 px steps with the 1 px PSF (0.03 DN at 0.5 px, 0.3 DN at 2 px:
        bench/render.py), below the quantisation step. Without blur use steps < 0.5 px.
    stray_background, stray_strip: light added per unit projector level (0..1) where the
        projector's light lands on the backdrop / on the strip, as a fraction of full scale.
    sub_columns: sub-columns per pixel column for the coverage (1 is exact for straight
        edges; more only helps strongly curved edges).
    refine_tol_px: centreline refinement tolerance (chord vs curve).
    noise_bank_margin_px: the noise bank is this much larger than the frame each way; a
        frame reads it at a random offset (and sign) where the strip is, so consecutive
        frames' noise fields there are independent samples, shifted copies of one bank (the
        backdrop elsewhere comes from VisibleRenderer.NOISY_BACKDROPS noisy empty frames,
        picked per row band).
    seed: seeds the backdrop texture and the noise bank (per-frame randomness comes from
        the Generator passed to render()).
    """

    dtype: str = "uint8"
    apparent_width_mm: float = DEFAULT_APPARENT_WIDTH_MM
    background_level: float = 0.70
    strip_level: float = 0.12
    clamp_level: float = 0.35
    gradient_x: float = 0.12
    gradient_y: float = -0.06
    vignetting: float = 0.15
    texture_rms: float = 0.02
    texture_scale_px: float = 40.0
    psf_sigma_px: float = 1.0
    noise: bool = True
    full_well_e: float = 12000.0
    read_noise_e: float = 12.0
    exposure_fraction: float = 0.5
    max_motion_step_px: float = 1.0
    max_sub_exposures: int = 64
    stray_background: float = 0.25
    stray_strip: float = 0.08
    sub_columns: int = 1
    refine_tol_px: float = 1e-3
    noise_bank_margin_px: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        if self.dtype not in ("uint8", "uint16"):
            raise ValueError(f"VisibleSettings.dtype: expected 'uint8' or 'uint16', got {self.dtype!r}")
        for name in ("apparent_width_mm", "full_well_e"):
            if not getattr(self, name) > 0:
                raise ValueError(f"VisibleSettings.{name}: must be > 0, got {getattr(self, name)!r}")
        for name in ("background_level", "strip_level", "clamp_level", "texture_rms", "psf_sigma_px",
                     "read_noise_e", "stray_background", "stray_strip", "vignetting"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"VisibleSettings.{name}: must be finite and >= 0, got {v!r}")
        if not 0 < self.exposure_fraction <= 1:
            raise ValueError(f"VisibleSettings.exposure_fraction: must be in (0, 1], got {self.exposure_fraction!r}")
        if not self.max_motion_step_px > 0 or self.max_sub_exposures < 1:
            raise ValueError("VisibleSettings: max_motion_step_px must be > 0 and max_sub_exposures >= 1")
        if int(self.sub_columns) != self.sub_columns or self.sub_columns < 1:
            raise ValueError(f"VisibleSettings.sub_columns: must be a positive integer, got {self.sub_columns!r}")
        if not self.refine_tol_px > 0:
            raise ValueError(f"VisibleSettings.refine_tol_px: must be > 0, got {self.refine_tol_px!r}")

    @property
    def full_scale_dn(self) -> float:
        return 255.0 if self.dtype == "uint8" else 65535.0


def sub_exposure_fractions(max_displacement_px: float, exposure_fraction: float, max_step_px: float,
                           max_count: int) -> np.ndarray:
    """Interpolation parameters lam in (1 - exposure_fraction, 1] of the sub-exposures.

    The strip's shape is previous + lam (current - previous); the exposure covers lam in
    [1 - f, 1]. The midpoints of n equal sub-intervals, with n the smallest count that keeps
    consecutive positions within ``max_step_px`` (capped at ``max_count``).
    """
    f = float(exposure_fraction)
    n = int(min(max_count, max(1, math.ceil(max_displacement_px * f / max_step_px))))
    return 1.0 - f + f * (np.arange(n) + 0.5) / n


def union_coverage(parts: Sequence[Coverage | None]) -> Coverage | None:
    """The mean of several coverages (sub-exposures) on their common bounding region.

    Entries that are None (a sub-exposure whose band missed the image) count as zero
    coverage; returns None when all are None.
    """
    hits = [p for p in parts if p is not None]
    if not hits:
        return None
    if len(hits) == 1 and len(parts) == 1:
        return hits[0]
    r0 = min(p.row0 for p in hits)
    c0 = min(p.col0 for p in hits)
    r1 = max(p.row0 + p.cov.shape[0] for p in hits)
    c1 = max(p.col0 + p.cov.shape[1] for p in hits)
    acc = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
    for p in hits:
        acc[p.row0 - r0 : p.row0 - r0 + p.cov.shape[0], p.col0 - c0 : p.col0 - c0 + p.cov.shape[1]] += p.cov
    acc *= np.float32(1.0 / len(parts))
    extent = None
    if all(p.extent is not None for p in hits):
        extent = np.empty((2, c1 - c0), dtype=np.int64)
        extent[0] = r1
        extent[1] = r0
        for p in hits:
            cols = slice(p.col0 - c0, p.col0 - c0 + p.cov.shape[1])
            np.minimum(extent[0, cols], p.extent[0], out=extent[0, cols])
            np.maximum(extent[1, cols], p.extent[1], out=extent[1, cols])
    return Coverage(r0, c0, acc, None, extent)


def union_windows(parts: Sequence[ColumnWindows | Coverage | None], shape: tuple[int, int]) -> Coverage | None:
    """:func:`union_coverage` of sub-exposures given (some or all) as edge windows, without
    assembling each over its bounding box: every part's fully covered rows go into a
    difference array along the rows (+wsum where they start, -wsum where they end: two
    scatters per part), its window cells into a second array, and one cumulative sum over
    the common bounding box adds them up. Equal to union_coverage to float32 round-off.
    shape: the image's (height, width)."""
    height = int(shape[0])
    wins = [p for p in parts if isinstance(p, ColumnWindows) and p.separate]
    covs = [p.coverage() if isinstance(p, ColumnWindows) and not p.separate else p for p in parts
            if not (isinstance(p, ColumnWindows) and p.separate)]
    covs = [c for c in covs if c is not None]
    if not wins:
        return union_coverage(covs + [None] * (len(parts) - len(covs)))
    r0 = min([int(wn.lo[0].min()) for wn in wins] + [c.row0 for c in covs])
    r1 = max([int(wn.lo[1].max()) + wn.k for wn in wins] + [c.row0 + c.cov.shape[0] for c in covs])
    c0 = min([wn.col0 for wn in wins] + [c.col0 for c in covs])
    c1 = max([wn.col0 + wn.ncol for wn in wins] + [c.col0 + c.cov.shape[1] for c in covs])
    nrow, ncol = r1 - r0, c1 - c0
    # float32 like union_coverage's sum (64 parts at most: 4e-6 relative round-off)
    steps = np.zeros((nrow + 1) * ncol, dtype=np.float32)  # row-wise differences of the whole rows
    cells = np.zeros(nrow * ncol, dtype=np.float32)  # the windows' cells and the assembled parts
    top = np.full(ncol, r1, dtype=np.int64)
    bot = np.full(ncol, r0, dtype=np.int64)
    for wn in wins:
        lo, k, n = wn.lo, wn.k, wn.ncol
        cols = np.arange(wn.col0 - c0, wn.col0 - c0 + n)
        wsum = wn.wsum.astype(np.float32)
        steps[(lo[0] + k - r0) * ncol + cols] += wsum  # one cell per column and part: no repeats
        steps[(lo[1] - r0) * ncol + cols] -= wsum
        flat = (lo[:, :, None] + np.arange(k) - r0) * ncol + cols[:, None]
        vals = np.empty(wn.area_w.shape)
        np.subtract(wn.wsum[:, None], wn.area_w[0], out=vals[0])
        vals[1] = wn.area_w[1]
        cells[flat.reshape(-1)] += vals.reshape(-1)  # the two windows do not overlap (separate)
        span = slice(wn.col0 - c0, wn.col0 - c0 + n)
        np.minimum(top[span], lo[0], out=top[span])
        np.maximum(bot[span], lo[1] + k, out=bot[span])
    grid = cells.reshape(nrow, ncol)
    for c in covs:
        rows, cs = slice(c.row0 - r0, c.row0 - r0 + c.cov.shape[0]), slice(c.col0 - c0, c.col0 - c0 + c.cov.shape[1])
        grid[rows, cs] += c.cov
        ext = c.extent if c.extent is not None else np.array([[c.row0], [c.row0 + c.cov.shape[0]]])
        np.minimum(top[cs], ext[0], out=top[cs])
        np.maximum(bot[cs], ext[1], out=bot[cs])
    grid += np.cumsum(steps.reshape(nrow + 1, ncol)[:-1], axis=0)
    grid *= np.float32(1.0 / len(parts))
    a, b = max(0, -r0), min(nrow, height - r0)
    if b <= a:
        return None
    extent = np.empty((2, ncol), dtype=np.int64)
    np.clip(top, r0 + a, r0 + b, out=extent[0])
    np.clip(bot, r0 + a, r0 + b, out=extent[1])
    return Coverage(r0 + a, c0, grid[a:b], None, extent)


def _runs_flat(start: np.ndarray, stop: np.ndarray, width: int) -> np.ndarray:
    """Flat indices into an (H, width) array of rows start[c] .. stop[c] - 1 of every
    column c (start, stop: (width,) int64; empty where stop <= start)."""
    length = np.maximum(stop - start, 0)
    total = int(length.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    cols = np.flatnonzero(length)
    length = length[cols]
    base = start[cols] * width + cols
    offsets = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(length) - length, length)
    return np.repeat(base, length) + offsets * width


_NO_LIGHT = np.zeros(0, dtype=np.float32)


@functools.lru_cache(maxsize=8)
def _blur_taps(sigma_px: float) -> np.ndarray:
    """OpenCV's float32 Gaussian taps for ``sigma_px`` (read-only: shared by the renderers)."""
    taps = gaussian_taps(sigma_px)
    taps.setflags(write=False)
    return taps


@dataclass
class _Static:
    base_dn: np.ndarray  # (H, W) float32, blurred backdrop + clamps, DN
    strip_delta_dn: np.ndarray  # (H, W) float32, (strip - backdrop) x E x (1 - clamp coverage), DN
    vignette: np.ndarray  # (H, W) float32
    clamp_cov: np.ndarray  # (H, W) float32
    sigma_dn: np.ndarray  # (H, W) float32, noise std of base_dn
    base_frame: np.ndarray  # (H, W) output dtype, quantised base_dn (noise-free)
    bank: np.ndarray  # (H + 2m, W + 2m) float32 standard normals
    stray_bg_dn: np.ndarray  # (H, W) float32, stray light on backdrop/clamps per unit projector level, DN
    stray_delta_dn: np.ndarray  # (H, W) float32, (strip's - backdrop's) stray light where the strip is unhidden
    noisy: np.ndarray | None  # (K, H, W) output dtype: noisy quantised backdrops (None without noise)


class VisibleRenderer:
    """Renders visible frames for one camera, one set of clamps and fixed settings.

    camera: the visible camera (world mm <-> px). clamps: blocks in front of the strip's
    ends. settings: :class:`VisibleSettings`. projector: the projector's mapping, needed
    only for stray light.
    The constructor precomputes the static layers (0.2-0.3 s at 1080p). A frame leaves
    state for the next (the coverage canvas, the stray light's projector canvas and its
    light buffer): one thread at a time per renderer (the simulated camera's calls all
    come from the loop's thread); copy.copy gives a renderer sharing the static layers with
    state of its own.
    """

    NOISY_BACKDROPS = 16  # noisy frames of the empty scene kept (with noise on)
    BLOCK_PX = 192  # columns per block of the changed region
    HIDDEN_EXTENSION_MM = 1.0  # the strip continued this far into each clamp (40 px at the default scale)
    BACKDROP_BANDS = 12  # row bands a frame's backdrop is copied in, each from a random one of them
    COMPILED_BLOCKS = True  # draw the blocks with sim.visible_kernels (False: OpenCV, _block)

    def __init__(self, camera: PlaneCamera, clamps: Sequence[ClampBlock] = (), settings: VisibleSettings | None = None,
                 projector: PlaneCamera | None = None):
        self.camera = camera
        self.clamps = tuple(clamps)
        self.settings = settings or VisibleSettings()
        self.projector = projector
        self._remap = PlaneRemap(projector, camera) if projector is not None else None
        self._static = self._build_static()
        h, w = camera.shape
        self._band_edges = np.linspace(0, h, self.BACKDROP_BANDS + 1).astype(int)
        self._reset_frame_state()
        self._px_per_mm = max_px_per_mm(camera)
        # Length of the strip's straight continuation drawn inside each clamp: the clamp hides
        # all of it, so only the part next to the face matters (the first HIDDEN_EXTENSION_MM;
        # drawing the clamp's whole length changes no pixel by more than 1e-5 DN).
        clamp_mm = max((b.x_max_mm - b.x_min_mm for b in self.clamps), default=0.0)
        self._extend_mm = (min(clamp_mm, self.HIDDEN_EXTENSION_MM),) * 2

    def __copy__(self) -> "VisibleRenderer":
        """A renderer sharing the (read-only) static layers, with its own frame state: what
        a variant with other per-frame settings (noise, motion) may be made from."""
        new = self.__class__.__new__(self.__class__)
        new.__dict__.update(self.__dict__)
        new._reset_frame_state()
        return new

    def _reset_frame_state(self) -> None:
        """(Re)create what one frame leaves for the next: the coverage canvas and its
        bookkeeping, the stray light's projector canvas and cache, the lit blocks' light
        buffer. A renderer's state belongs to it alone: copy.copy makes a fresh one."""
        h, w = self.camera.shape
        self._stray_cache: tuple | None = None
        self._proj_canvas: np.ndarray | None = None  # the stray light's lit box as float32 (_load_stray)
        self._stray_serial = 0  # stray lights computed so far; each result carries its number
        self._proj_serial = 0  # the number of the stray light held in the projector canvas
        self._proj_box = (slice(0, 0), slice(0, 0))
        self._canvas = np.zeros((h, w), dtype=np.float32)  # the strip's coverage (see _fill_canvas)
        self._canvas_rows = (np.zeros(w, np.int64), np.zeros(w, np.int64), ())  # + the end columns' values
        self._canvas_cells = np.zeros(0, np.int64)
        self._canvas_dirty: list[tuple[int, int, int, int]] = []
        self._light_buffer = _NO_LIGHT  # the blocks' stray light for the kernel (_draw_blocks)

    # -- static layers ---------------------------------------------------------------------
    def _illumination(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(illumination incl. vignetting, vignetting, backdrop texture), each (H, W) float32."""
        s = self.settings
        h, w = self.camera.shape
        u = (np.arange(w, dtype=np.float32) - 0.5 * (w - 1)) / w
        v = (np.arange(h, dtype=np.float32) - 0.5 * (h - 1)) / h
        light = (1.0 + s.gradient_x * u)[None, :] + (s.gradient_y * v)[:, None]
        r2 = (u[None, :] ** 2 + (v[:, None] * h / w) ** 2) / (0.25 + 0.25 * (h / w) ** 2)
        vignette = (1.0 - s.vignetting * r2).astype(np.float32)
        texture = np.ones((h, w), dtype=np.float32)
        if s.texture_rms > 0:
            step = max(1, int(s.texture_scale_px // 4))
            coarse = rng.standard_normal((h // step + 3, w // step + 3)).astype(np.float32)
            coarse = cv2.GaussianBlur(coarse, (0, 0), s.texture_scale_px / step / 2.0)
            fine = cv2.resize(coarse, ((w // step + 3) * step, (h // step + 3) * step), interpolation=cv2.INTER_CUBIC)
            fine = fine[step : step + h, step : step + w]
            fine = (fine - fine.mean()) / max(float(fine.std()), 1e-12)
            texture = 1.0 + s.texture_rms * fine
        return (light * vignette).astype(np.float32), vignette, texture.astype(np.float32)

    def _build_static(self) -> _Static:
        s = self.settings
        rng = np.random.default_rng(s.seed)
        h, w = self.camera.shape
        fs = s.full_scale_dn
        light, vignette, texture = self._illumination(rng)
        clamp_cov = np.zeros((h, w), dtype=np.float32)
        for blk in self.clamps:
            clamp_cov += rect_coverage(self.camera, blk)
        np.clip(clamp_cov, 0.0, 1.0, out=clamp_cov)
        backdrop = light * texture * s.background_level
        scene = backdrop * (1.0 - clamp_cov) + light * s.clamp_level * clamp_cov
        base = self._blur(scene * fs)
        strip_delta = (light * s.strip_level - backdrop) * (1.0 - clamp_cov) * fs
        sigma = self._sigma_dn(base)
        m = s.noise_bank_margin_px
        bank = rng.standard_normal((h + 2 * m, w + 2 * m), dtype=np.float32)
        stray_bg = (vignette * np.float32(s.stray_background * fs)).astype(np.float32)
        stray_delta = (vignette * (1.0 - clamp_cov) * np.float32((s.stray_strip - s.stray_background) * fs))
        noisy = None
        if s.noise:
            # NOISY_BACKDROPS complete noisy frames of the empty scene, each from the bank at
            # its own offset and sign: a frame copies its rows band by band from randomly
            # chosen ones and redraws only the strip's region.
            noisy = np.empty((self.NOISY_BACKDROPS, h, w), dtype=np.dtype(s.dtype))
            for k in range(self.NOISY_BACKDROPS):
                dy, dx = (37 * k + 11) % (2 * m + 1), (61 * k + 5) % (2 * m + 1)
                field = cv2.multiply(sigma, bank[dy : dy + h, dx : dx + w], scale=1.0 if k % 2 == 0 else -1.0)
                noisy[k] = self._quantise(field, base)
        return _Static(base, strip_delta.astype(np.float32), vignette, clamp_cov, sigma,
                       self._quantise(base), bank, stray_bg, stray_delta.astype(np.float32), noisy)

    def _blur(self, img: np.ndarray) -> np.ndarray:
        sig = self.settings.psf_sigma_px
        img = np.asarray(img, dtype=np.float32)
        if sig <= 0:
            return img
        return cv2.GaussianBlur(img, (0, 0), sig, borderType=cv2.BORDER_REPLICATE)

    def _sigma_dn(self, signal_dn: np.ndarray) -> np.ndarray:
        s = self.settings
        e_per_dn = s.full_well_e / s.full_scale_dn
        var_e = np.maximum(signal_dn, 0.0) * e_per_dn + s.read_noise_e**2
        return (np.sqrt(var_e) / e_per_dn).astype(np.float32)

    def _quantise(self, img_dn: np.ndarray, plus: np.ndarray | float = 0.0) -> np.ndarray:
        """round(img_dn + plus), saturated to the output dtype (one OpenCV pass; halves to even)."""
        depth = cv2.CV_8U if self.settings.dtype == "uint8" else cv2.CV_16U
        return cv2.add(img_dn, plus, dtype=depth)

    # -- the strip -------------------------------------------------------------------------
    @property
    def clamp_coverage(self) -> np.ndarray:
        """(H, W) float32 fraction of each pixel covered by a clamp."""
        return self._static.clamp_cov

    def centreline(self, stations_mm: np.ndarray, factor: int | None = None) -> Centreline:
        """The dense centreline the renderer draws for ``stations_mm`` (n, 2)."""
        p = _check_stations(stations_mm)
        if factor is None:
            factor = _refinement_factor(p, self._px_per_mm, self.settings.refine_tol_px)
        return _refine_centreline(p, factor, self._extend_mm)

    def coverage(self, stations_mm: np.ndarray, previous_mm: np.ndarray | None = None,
                 exposure_fraction: float | None = None) -> Coverage | None:
        """The strip's pixel coverage, averaged over the exposure when ``previous_mm`` is given.

        stations_mm: (n, 2) current centreline (end of the frame interval), world mm.
        previous_mm: (n, 2) centreline one frame interval earlier, or None (no motion).
        exposure_fraction: overrides the settings' value for this frame.
        """
        return self._band(stations_mm, previous_mm, exposure_fraction, windows=False)

    def _band(self, stations_mm, previous_mm, exposure_fraction, windows: bool) -> Coverage | ColumnWindows | None:
        """:meth:`coverage`; with ``windows``, a single position of a band over the image
        columns whose edge windows do not overlap is left as :class:`ColumnWindows` (the
        frame fills only the blocks it draws from them)."""
        s = self.settings
        hw = 0.5 * s.apparent_width_mm
        shape = self.camera.shape
        cur = np.asarray(stations_mm, dtype=np.float64)

        def one(line: Centreline):
            _, a, b = band_edges_px(self.camera, line, hw, centre=False)
            if windows and s.sub_columns == 1:
                win = column_windows(a, b, shape)
                if win is not None:
                    return win if win.separate else win.coverage()
            return band_coverage(a, b, shape, s.sub_columns)

        if previous_mm is None:
            return one(self.centreline(cur))
        prev = np.asarray(previous_mm, dtype=np.float64)
        if prev.shape != cur.shape:
            raise ValueError(f"previous_mm: shape {prev.shape} differs from stations_mm {cur.shape}")
        f = s.exposure_fraction if exposure_fraction is None else float(exposure_fraction)
        if not 0 < f <= 1:
            raise ValueError(f"exposure_fraction: must be in (0, 1], got {f!r}")
        cur = _check_stations(cur)
        prev = _check_stations(prev, "previous_mm")
        ppm = self._px_per_mm
        factor = max(_refinement_factor(cur, ppm, s.refine_tol_px), _refinement_factor(prev, ppm, s.refine_tol_px))
        step = cur - prev
        disp = math.sqrt(float(np.max(np.einsum("ij,ij->i", step, step)))) * ppm
        lams = sub_exposure_fractions(disp, f, s.max_motion_step_px, s.max_sub_exposures)
        if lams.size == 1:
            # One position (the strip moved less than a step): the spline is linear in the
            # stations, so refining the blended stations is blending the refined lines (to
            # round-off; the straight continuations into the clamps, hidden there, to
            # ~(displacement / extension)^2 of their length).
            lam = float(lams[0])
            return one(_refine_centreline(prev + lam * step, factor, self._extend_mm))
        line_c = self.centreline(cur, factor)
        line_p = self.centreline(prev, factor)
        parts = []
        for lam in lams:
            _, a, b = band_edges_px(self.camera, line_p.blend(line_c, float(lam)), hw, centre=False)
            win = column_windows(a, b, shape) if windows and s.sub_columns == 1 else None
            parts.append(win if win is not None else band_coverage(a, b, shape, s.sub_columns))
        if windows and any(isinstance(p, ColumnWindows) for p in parts):
            return union_windows(parts, shape)
        return union_coverage(parts)

    # -- frames ----------------------------------------------------------------------------
    def render(
        self,
        stations_mm: np.ndarray,
        rng: np.random.Generator | None = None,
        previous_mm: np.ndarray | None = None,
        projector_image: np.ndarray | None = None,
        exposure_fraction: float | None = None,
        projector_key: int | None = None,
    ) -> np.ndarray:
        """One frame, (H, W) uint8 or uint16.

        stations_mm: (n, 2) float64 centreline at the material stations, world mm (None:
            no strip in view).
        rng: per-frame randomness (noise offset and sign); required when settings.noise.
        previous_mm: (n, 2) the centreline one frame interval earlier (motion blur), or None.
        projector_image: (1080, 1920) uint8 / bool projector frame shown during the
            exposure, for stray light (needs a projector at construction), or None.
        exposure_fraction: overrides settings.exposure_fraction for this frame.
        projector_key: a number naming projector_image (the world's serial number of the
            image shown): frames given the key of the last frame share its stray light,
            computed once; None computes it for this frame.

        With noise, the frame outside the region the strip and the stray light change is
        copied band by band from noisy frames of the empty scene made in the constructor
        (each pixel of it is an exact sample of the noisy, quantised backdrop; two frames
        share one pixel's noise with probability 1 / NOISY_BACKDROPS); the region itself
        is drawn with fresh noise from the bank at the frame's random offset and sign.

        The returned array is a new one, the caller's (the renderer keeps no reference).
        """
        s = self.settings
        st = self._static
        if s.noise and rng is None:
            raise ValueError("render: a numpy Generator is required when settings.noise is on")
        blocks, strip, stray = self._changed_blocks(stations_mm, previous_mm, projector_image, exposure_fraction,
                                                    projector_key)
        taps = self._kernel_taps(blocks)
        parts = None
        if taps is None:  # through OpenCV, block by block
            parts = [((slice(br0, br1), slice(bc0, bc1)), self._block(br0, br1, ic0, ic1, bc0, bc1, strip, stray))
                     for br0, br1, ic0, ic1, bc0, bc1 in blocks]
        frame = self._new_frame()
        depth = cv2.CV_8U if s.dtype == "uint8" else cv2.CV_16U
        if not s.noise:
            np.copyto(frame, st.base_frame)
            if parts is None:
                self._draw_blocks(blocks, strip, stray, taps, MODE_QUANTISE, frame)
            else:
                for roi, expected in parts:
                    cv2.add(expected, 0.0, dst=frame[roi], dtype=depth)
            return frame
        h, w = self.camera.shape
        m = s.noise_bank_margin_px
        dy, dx = (int(x) for x in rng.integers(0, 2 * m + 1, size=2))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        pick = rng.integers(0, st.noisy.shape[0], size=self.BACKDROP_BANDS)
        edges = self._band_edges
        for b in range(self.BACKDROP_BANDS):
            np.copyto(frame[edges[b] : edges[b + 1]], st.noisy[pick[b], edges[b] : edges[b + 1]])
        if parts is None:
            self._draw_blocks(blocks, strip, stray, taps, MODE_NOISY, frame, dy, dx, sign)
            return frame
        for roi, expected in parts:
            bank = st.bank[dy + roi[0].start : dy + roi[0].stop, dx + roi[1].start : dx + roi[1].stop]
            noise = cv2.multiply(self._sigma_dn_fast(expected), bank, scale=sign)
            cv2.add(noise, expected, dst=frame[roi], dtype=depth)
        return frame

    def _kernel_taps(self, blocks) -> np.ndarray | None:
        """The Gaussian taps for sim.visible_kernels.render_blocks_kernel, or None where the
        frame goes through OpenCV (COMPILED_BLOCKS off, or no blur)."""
        sigma = float(self.settings.psf_sigma_px)
        if not self.COMPILED_BLOCKS or not sigma > 0:
            return None
        return _blur_taps(sigma)

    def _draw_blocks(self, blocks, strip: bool, stray, taps: np.ndarray, mode: int, out: np.ndarray,
                     dy: int = 0, dx: int = 0, sign: float = 1.0) -> None:
        """The blocks drawn into ``out`` by sim.visible_kernels.render_blocks_kernel (mode:
        expected DN, quantised, or noisy with the bank at offset (dy, dx) and ``sign``): the
        stray light of each block resampled by OpenCV into one buffer first."""
        s = self.settings
        st = self._static
        arr = np.array(blocks, dtype=np.int64).reshape(-1, 6)
        lights = _NO_LIGHT
        if stray is None:
            rects = np.zeros((arr.shape[0], 5), dtype=np.int64)
        else:
            rects = self._lit_rects(arr, stray)
            total = int(rects[-1, 4] + (rects[-1, 1] - rects[-1, 0]) * (rects[-1, 3] - rects[-1, 2]))
            if total:
                if self._light_buffer.size < total:
                    self._light_buffer = np.empty(2 * total, dtype=np.float32)
                lights = self._light_buffer
                for a0, a1, b0, b1, off in rects.tolist():
                    if a1 > a0:
                        n = (a1 - a0) * (b1 - b0)
                        self._light(stray, a0, a1, b0, b1, dst=lights[off : off + n].reshape(a1 - a0, b1 - b0))
        g = s.full_scale_dn / s.full_well_e  # DN per electron, as _sigma_dn_fast
        c = (s.read_noise_e * g) ** 2
        render_blocks_kernel(arr, strip, self._canvas, st.strip_delta_dn, lights, rects, st.stray_delta_dn,
                             st.stray_bg_dn, taps, st.base_dn, mode, np.float32(g), np.float32(c), c < 1e-3,
                             st.bank, dy, dx, np.float32(sign), out, np.float32(s.full_scale_dn))

    def _new_frame(self) -> np.ndarray:
        """A new (H, W) output-dtype array to draw a frame in."""
        return np.empty(self.camera.shape, dtype=np.dtype(self.settings.dtype))

    def _sigma_dn_fast(self, signal_dn: np.ndarray) -> np.ndarray:
        """:meth:`_sigma_dn` of a float32 array in three OpenCV passes."""
        s = self.settings
        g = s.full_scale_dn / s.full_well_e  # DN per electron
        c = (s.read_noise_e * g) ** 2
        var = cv2.addWeighted(signal_dn, g, signal_dn, 0.0, c)  # (signal e- + read^2) in DN^2
        if c < 1e-3:
            # signal below 0 counts as 0. With read noise the variance is positive for any
            # signal above -c / g (-3 DN by default), and a frame's signal, a blur of
            # non-negative levels, is never below 0 by more than round-off: no pass needed.
            cv2.max(var, c, dst=var)
        return cv2.sqrt(var, dst=var)

    def render_expected(
        self,
        stations_mm: np.ndarray | None,
        previous_mm: np.ndarray | None = None,
        projector_image: np.ndarray | None = None,
        exposure_fraction: float | None = None,
    ) -> np.ndarray:
        """The noise-free, unquantised frame: (H, W) float32 in DN (the mean of render())."""
        out = self._static.base_dn.copy()
        blocks, strip, stray = self._changed_blocks(stations_mm, previous_mm, projector_image, exposure_fraction)
        taps = self._kernel_taps(blocks)
        if taps is not None:
            self._draw_blocks(blocks, strip, stray, taps, MODE_EXPECTED, out)
            return out
        for br0, br1, ic0, ic1, bc0, bc1 in blocks:
            out[br0:br1, bc0:bc1] = self._block(br0, br1, ic0, ic1, bc0, bc1, strip, stray)
        return out

    def _changed_blocks(self, stations_mm, previous_mm, projector_image, exposure_fraction, projector_key=None):
        """(blocks, strip, stray): the blocks (br0, br1, ic0, ic1, bc0, bc1) of the region
        where the strip and the stray light make the frame differ from the static scene
        (rows, input columns, own columns), whether the strip is drawn (its coverage is then
        in the canvas over the blocks' inputs) and the stray light (:meth:`_stray_light`).

        The changed region (the strip's band and the stray light, widened by the PSF's reach)
        is cut into blocks of about BLOCK_PX columns, each only as tall as the band and the
        light within reach of its columns: the arch's band is ~26 rows in each column but its
        bounding box is 5x that. Each block is blurred with its neighbours' columns within
        reach, so the result is the bounding box's, pixel for pixel. The coverage is written
        into a full-frame canvas only over the blocks' input regions (nothing else of the
        canvas is read)."""
        s = self.settings
        h, w = self.camera.shape
        band = None
        if stations_mm is not None:
            band = self._band(stations_mm, previous_mm, exposure_fraction, windows=True)
        stray = None
        if projector_image is not None:
            stray = self._stray_light(projector_image, projector_key)
        if band is None and stray is None:
            return [], False, None
        pad = int(math.ceil(4.0 * s.psf_sigma_px)) + 1 if s.psf_sigma_px > 0 else 0
        # Rows [top, bot) per image column that the strip or the light may change (before the blur).
        top = np.full(w, h, dtype=np.int64)
        bot = np.zeros(w, dtype=np.int64)
        if isinstance(band, ColumnWindows):
            cc = slice(band.col0, band.col0 + band.ncol)
            ext = band.extent()
            top[cc] = ext[0]
            bot[cc] = ext[1]
        elif band is not None:
            cc = slice(band.col0, band.col0 + band.cov.shape[1])
            if band.extent is not None:
                top[cc] = band.extent[0]
                bot[cc] = band.extent[1]
            else:
                top[cc] = band.row0
                bot[cc] = band.row0 + band.cov.shape[0]
        if stray is not None:
            for r0, r1, c0, c1 in stray[2]:
                np.minimum(top[c0:c1], r0, out=top[c0:c1])
                np.maximum(bot[c0:c1], r1, out=bot[c0:c1])
        active = np.flatnonzero(bot > top)
        if active.size == 0:
            return [], False, None
        if pad:  # widen by the blur's reach along rows (a running min / max over 2 pad + 1 columns)
            k = np.ones((1, 2 * pad + 1), np.uint8)
            top = cv2.erode(top.astype(np.float32)[None, :], k, borderType=cv2.BORDER_CONSTANT,
                            borderValue=float(h))[0].astype(np.int64) - pad
            bot = cv2.dilate(bot.astype(np.float32)[None, :], k, borderType=cv2.BORDER_CONSTANT,
                             borderValue=0.0)[0].astype(np.int64) + pad
        c_lo = max(0, int(active[0]) - pad)
        c_hi = min(w, int(active[-1]) + 1 + pad)
        n_blocks = max(1, int(round((c_hi - c_lo) / self.BLOCK_PX)))
        cuts = np.linspace(c_lo, c_hi, n_blocks + 1).round().astype(int)
        blocks = []
        for b in range(n_blocks):
            bc0, bc1 = int(cuts[b]), int(cuts[b + 1])
            if bc1 <= bc0:
                continue
            br0 = max(0, int(top[bc0:bc1].min()))
            br1 = min(h, int(bot[bc0:bc1].max()))
            if br1 <= br0:
                continue
            # the block's input: its columns and those within the blur's reach
            blocks.append((br0, br1, max(0, bc0 - pad), min(w, bc1 + pad), bc0, bc1))
        if band is not None:
            self._fill_canvas(band, blocks)
        return blocks, band is not None, stray

    def _fill_canvas(self, band: Coverage | ColumnWindows, blocks) -> None:
        """Make the canvas hold the band's coverage (zero elsewhere) over each block's input
        region.

        The canvas keeps the last band drawn from edge windows: per column the rows between
        its windows (``_canvas_rows``: first and end row, the value of the two end columns)
        and its window cells (``_canvas_cells``), zero everywhere else but for the rectangles
        an assembled coverage was copied into (``_canvas_dirty``). A band from windows then
        changes only the cells that differ: the rows between the windows that were not or
        are no longer so (about one per column and edge between frames of the loop), the
        end columns and the window cells; an assembled coverage clears the previous band and
        is copied over the blocks."""
        canvas = self._canvas
        flat_canvas = canvas.reshape(-1)
        h, w = self.camera.shape
        for r0, r1, c0, c1 in self._canvas_dirty:
            canvas[r0:r1, c0:c1] = 0.0
        self._canvas_dirty = []
        first0, end0, ends0 = self._canvas_rows
        if isinstance(band, Coverage):
            flat_canvas[self._canvas_cells] = 0.0
            flat_canvas[_runs_flat(first0, end0, w)] = 0.0
            self._canvas_rows = (np.zeros(w, np.int64), np.zeros(w, np.int64), ())
            self._canvas_cells = np.zeros(0, np.int64)
            cov = band.cov
            for r0, r1, c0, c1, _, _ in blocks:
                a0, a1 = max(r0, band.row0), min(r1, band.row0 + cov.shape[0])
                b0, b1 = max(c0, band.col0), min(c1, band.col0 + cov.shape[1])
                if a1 > a0 and b1 > b0:
                    canvas[a0:a1, b0:b1] = cov[a0 - band.row0 : a1 - band.row0, b0 - band.col0 : b1 - band.col0]
                    self._canvas_dirty.append((a0, a1, b0, b1))
            return
        if self.COMPILED_BLOCKS:  # the same cells written (sim.visible_kernels)
            first1, end1, end_cols, end_vals, cells = fill_canvas_kernel(
                canvas, self._canvas_cells, first0, end0, np.array([c for c, _ in ends0], np.int64), band.lo,
                band.k, band.col0, band.wsum, band.area_w)
            self._canvas_rows = (first1, end1, tuple(zip(end_cols.tolist(), end_vals)))
            self._canvas_cells = cells
            return
        self._fill_canvas_numpy(band)

    def _fill_canvas_numpy(self, band: ColumnWindows) -> None:
        """:meth:`_fill_canvas` of a band from edge windows, in numpy."""
        canvas = self._canvas
        flat_canvas = canvas.reshape(-1)
        h, w = self.camera.shape
        flat_canvas[self._canvas_cells] = 0.0
        first0, end0, ends0 = self._canvas_rows
        # Rows strictly between the two edges' windows are fully covered (the end columns by
        # their width inside the band's square-cut ends).
        lo, k, j0, n = band.lo, band.k, band.col0, band.ncol
        wsum = band.wsum
        first1 = np.zeros(w, dtype=np.int64)
        end1 = np.zeros(w, dtype=np.int64)
        np.clip(lo[0] + k, 0, h, out=first1[j0 : j0 + n])
        np.clip(lo[1], 0, h, out=end1[j0 : j0 + n])
        np.maximum(end1, first1, out=end1)
        ends1 = tuple((j0 + j, np.float32(wsum[j])) for j in sorted({0, n - 1}) if wsum[j] < 1.0 - 1e-12)
        # columns rewritten whole: the end columns, this frame's and the last one's
        special = sorted({c for c, _ in ends0} | {c for c, _ in ends1})
        for c in special:
            canvas[first0[c] : end0[c], c] = 0.0
        f0, e0, f1, e1 = first0.copy(), end0.copy(), first1.copy(), end1.copy()
        f0[special] = e0[special] = f1[special] = e1[special] = 0
        # the rows that stop being covered, then those that start to be
        flat_canvas[_runs_flat(f0, np.minimum(e0, f1), w)] = 0.0
        flat_canvas[_runs_flat(np.maximum(f0, e1), e0, w)] = 0.0
        flat_canvas[_runs_flat(f1, np.minimum(e1, f0), w)] = 1.0
        flat_canvas[_runs_flat(np.maximum(f1, e0), e1, w)] = 1.0
        values = dict(ends1)
        for c in special:
            canvas[first1[c] : end1[c], c] = values.get(c, np.float32(1.0))
        # The windows: the upper edge's cells are covered but for their part above it, the
        # lower edge's by their part above it (flat indices into the canvas, both edges at once).
        vals = np.empty(band.area_w.shape)
        np.subtract(wsum[:, None], band.area_w[0], out=vals[0])
        vals[1] = band.area_w[1]
        cells_r = lo[:, :, None] + np.arange(k)
        flat = cells_r * w
        flat += (j0 + np.arange(n))[:, None]
        if int(lo.min()) >= 0 and int(lo.max()) + k <= h:
            flat = flat.reshape(-1)
            flat_canvas[flat] = vals.reshape(-1)
        else:
            ok = (cells_r >= 0) & (cells_r < h)
            flat = flat[ok]
            flat_canvas[flat] = vals[ok]
        self._canvas_rows = (first1, end1, ends1)
        self._canvas_cells = flat

    def _block(self, r0: int, r1: int, c0: int, c1: int, bc0: int, bc1: int, strip: bool, stray) -> np.ndarray:
        """Expected DN over rows r0..r1, columns bc0..bc1, from the strip (its coverage in the
        canvas) and stray light on the input columns c0..c1 (the block's and those within
        the blur's reach)."""
        st = self._static
        if strip:
            dyn = cv2.multiply(st.strip_delta_dn[r0:r1, c0:c1], self._canvas[r0:r1, c0:c1])
        else:
            dyn = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
        if stray is not None:
            a0, a1, b0, b1 = self._lit_rects(np.array([[r0, r1, c0, c1, bc0, bc1]], np.int64), stray)[0, :4].tolist()
            if a1 > a0 and b1 > b0:
                light = self._light(stray, a0, a1, b0, b1)
                # Projector light on the backdrop and clamps, and on the strip where a clamp does
                # not hide it, seen through the vignetting: light x (bg + (strip - bg) x coverage).
                if strip:
                    refl = cv2.multiply(st.stray_delta_dn[a0:a1, b0:b1], self._canvas[a0:a1, b0:b1])
                    cv2.add(refl, st.stray_bg_dn[a0:a1, b0:b1], dst=refl)
                else:
                    refl = st.stray_bg_dn[a0:a1, b0:b1]
                cv2.accumulateProduct(light, refl, dyn[a0 - r0 : a1 - r0, b0 - c0 : b1 - c0])
        expected = self._blur(dyn)[:, bc0 - c0 : bc1 - c0]
        return cv2.add(expected, st.base_dn[r0:r1, bc0:bc1])

    @staticmethod
    def _lit_rects(blocks: np.ndarray, stray) -> np.ndarray:
        """(nb, 5) int64: per block (r0, r1, c0, c1, ...) of ``blocks`` (nb, 6) the rows a0..a1
        and columns b0..b1 of its input that the stray light may reach, and where they start
        in one flat buffer holding them all in order. The light is zero outside the outline's
        rectangles, so only the rows and columns of those that meet the block's input columns
        are resampled: their bounding box, clipped to the block (zeros where none meets it)."""
        rects = stray[1]
        r0, r1, c0, c1 = (blocks[:, i : i + 1] for i in range(4))
        meets = (rects[:, 2] < c1) & (rects[:, 3] > c0)  # (block, rectangle)
        big = np.iinfo(np.int64).max
        out = np.zeros((blocks.shape[0], 5), dtype=np.int64)
        out[:, 0] = np.maximum(r0[:, 0], np.where(meets, rects[:, 0], big).min(axis=1))
        out[:, 1] = np.minimum(r1[:, 0], np.where(meets, rects[:, 1], -big).max(axis=1))
        out[:, 2] = np.maximum(c0[:, 0], np.where(meets, rects[:, 2], big).min(axis=1))
        out[:, 3] = np.minimum(c1[:, 0], np.where(meets, rects[:, 3], -big).max(axis=1))
        lit = (out[:, 1] > out[:, 0]) & (out[:, 3] > out[:, 2])
        out[~lit, :4] = 0
        size = (out[:, 1] - out[:, 0]) * (out[:, 3] - out[:, 2])
        out[1:, 4] = np.cumsum(size)[:-1]
        return out

    def _light(self, stray, a0: int, a1: int, b0: int, b1: int, dst: np.ndarray | None = None) -> np.ndarray:
        """The stray light (projector levels 0..1) on camera rows a0..a1, columns b0..b1, (a1 -
        a0, b1 - b0) float32 (into ``dst`` if given): the lit rows resampled, equal to
        PlaneRemap.rows on them and to the whole image's remap."""
        mx, my = self._remap.maps()
        return cv2.remap(self._load_stray(stray), mx[a0:a1, b0:b1], my[a0:a1, b0:b1], cv2.INTER_LINEAR, dst=dst,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def _stray_light(self, projector_image: np.ndarray, key: int | None = None):
        """The stray light of a projector image, or None if it is all dark: (camera box
        (r0, r1, c0, c1) holding all of it, the camera rectangles as an (k, 4) int64 array,
        the rectangles [(r0, r1, c0, c1)] outside which it is zero, (the image's lit box one
        pixel beyond as uint8 / bool codes, the scale to levels 0..1), the box's first row
        and column, this renderer's serial number for the result). The result for the last
        ``key`` given is kept (the frames of one image); None: computed afresh."""
        cached = self._stray_cache
        if key is not None and cached is not None and cached[0] == key:
            return cached[1]
        out = self._stray_region(projector_image)
        if out is not None:
            self._stray_serial += 1
            out = (*out, self._stray_serial)
        self._stray_cache = None if key is None else (key, out)
        return out

    STRAY_STRIP_PX = 96  # projector columns per piece of the stray light's outline

    def _stray_region(self, projector_image: np.ndarray):
        """:meth:`_stray_light` computed."""
        if self._remap is None:
            raise ValueError("render: projector_image needs a projector mapping (VisibleRenderer(projector=...))")
        img = np.asarray(projector_image)
        if img.shape != self.projector.shape:
            raise ValueError(f"projector_image: expected shape {self.projector.shape}, got {img.shape}")
        if img.dtype == bool:
            full = 1.0
            img = np.ascontiguousarray(img).view(np.uint8)
        elif img.dtype == np.uint8:
            full = 255.0
        else:
            raise ValueError(f"projector_image: expected uint8 or bool, got {img.dtype}")
        y0, y1, x0, x1 = lit_box(projector_image)
        if y1 <= y0 or x1 <= x0:
            return None
        # The lit pixels' bounding boxes in pieces of STRAY_STRIP_PX columns, one pixel beyond
        # (the bilinear resampling's reach), mapped into the camera by their corners and edge
        # midpoints (a piece is small enough for the camera's distortion not to bend its edges
        # by a tenth of a pixel), with 2 px to spare.
        boxes = []
        for xs in range(x0, x1, self.STRAY_STRIP_PX):
            bx, by, bw, bh = cv2.boundingRect(img[y0:y1, xs : min(x1, xs + self.STRAY_STRIP_PX)])
            if bw > 0 and bh > 0:
                boxes.append((xs + bx - 1.0, xs + bx + bw, y0 + by - 1.0, y0 + by + bh))
        b = np.array(boxes, dtype=np.float64)
        u0, u1, v0, v1 = b[:, 0:1], b[:, 1:2], b[:, 2:3], b[:, 3:4]
        um, vm = 0.5 * (u0 + u1), 0.5 * (v0 + v1)
        us = np.hstack([u0, um, u1, u1, u1, um, u0, u0])
        vs = np.hstack([v0, v0, v0, vm, v1, v1, v1, vm])
        cam = self.camera.world_to_pixel(self.projector.pixel_to_world(np.stack([us.ravel(), vs.ravel()], axis=-1)))
        cam = cam.reshape(len(boxes), 8, 2)
        h, w = self.camera.shape
        lo = np.floor(cam.min(axis=1)).astype(np.int64) - 2
        hi = np.ceil(cam.max(axis=1)).astype(np.int64) + 3
        rects = []
        for (cu0, cv0), (cu1, cv1) in zip(lo, hi):
            c0, c1 = max(0, int(cu0)), min(w, int(cu1))
            r0, r1 = max(0, int(cv0)), min(h, int(cv1))
            if c1 > c0 and r1 > r0:
                rects.append((r0, r1, c0, c1))
        if not rects:
            return None
        box = (min(r[0] for r in rects), max(r[1] for r in rects), min(r[2] for r in rects), max(r[3] for r in rects))
        # Only the lit rows of the projector image (and one beyond) go to float (into the
        # projector canvas, when a frame needs them) and are resampled: everything else is
        # dark, and the bilinear samples outside them are zero either way.
        ya, yb = max(0, y0 - 1), min(img.shape[0], y1 + 1)
        xa, xb = max(0, x0 - 1), min(img.shape[1], x1 + 1)
        # rects as an array, for the rows each block's columns can see lit
        return box, np.array(rects, dtype=np.int64), rects, (img[ya:yb, xa:xb], np.float32(1.0 / full)), (ya, xa)

    def _load_stray(self, stray) -> np.ndarray:
        """The projector canvas holding ``stray``'s lit box (one pixel beyond, the bilinear
        reach) as float32 levels 0..1, zero elsewhere: only the previous image's box is
        cleared and the new one converted."""
        canvas = self._proj_canvas
        if self._proj_serial != stray[5]:
            if canvas is None:
                canvas = self._proj_canvas = np.zeros(self.projector.shape, dtype=np.float32)
            canvas[self._proj_box] = 0.0
            (lit_u8, scale), (ya, xa) = stray[3], stray[4]
            box = (slice(ya, ya + lit_u8.shape[0]), slice(xa, xa + lit_u8.shape[1]))
            np.multiply(lit_u8, scale, out=canvas[box], dtype=np.float32)
            self._proj_serial, self._proj_box = stray[5], box
        return canvas
