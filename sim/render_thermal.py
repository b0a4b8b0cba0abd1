"""Thermal-camera frames of the simulated rig: degrees C per pixel, as a radiometric camera reports.

A microbolometer pixel integrates the in-band radiance falling on it; the camera converts
that radiance to the temperature a uniform black body filling the pixel would have. So a
pixel that sees strip and background reads T(mean radiance), not the mean temperature:
half a pixel at 58 C over 23 C reads ~42 C, not 40.5 C (8-14 um band). The renderer does
exactly that (``mixing="radiance"``, the default; ``"temperature"`` mixes temperatures
linearly, for comparisons):

    scene    = clamps (their own temperature, in front)
               over the strip (its temperature along the material; exact pixel-area
               coverage of its band; the radiance integrated along and across the band)
               over the background temperature map (ambient, heated spots, light heating)
               -- all as in-band radiance L(T) (Planck's law over ``band_um``)
    blurred  Gaussian PSF (sigma in px) applied to the radiance
    -> C     T = L^-1(radiance)
    + noise  white, rms = NETD, from a bank of standard normals at a random offset.

For a straight strip of uniform temperature T_s over a uniform background T_b (blur and
noise off) a pixel reads exactly L^-1(L(T_b) + c (L(T_s) - L(T_b))), c its covered area
fraction (tests/test_render.py). Temperatures are apparent (black-body) temperatures:
emissivities below one belong to whoever sets them. Frame counters and flat-field-
correction freezes are the device layer's (it decides when to call render() and what to
stamp on the frame).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Sequence

import cv2
import numpy as np

from labctl.arrays import interp_uniform
from labctl.geometry import PlaneCamera
from labctl.perception.thermal import band_radiance as perceived_band_radiance
from labctl.perception.thermal import radiance_table
from sim.centreline import (
    DEFAULT_APPARENT_WIDTH_MM,
    band_edges_px,
    max_px_per_mm,
    _check_stations,  # the underscored ones: the public functions without re-checking the stations
    _refine_centreline,
    _refinement_factor,
)
from sim.coverage import Coverage, band_coverage, rect_coverage
from sim.optics import ClampBlock
from sim.render_visible import sub_exposure_fractions

__all__ = ["ThermalSettings", "ThermalSpot", "ThermalRenderer", "band_radiance", "temperature_from_radiance"]



@functools.lru_cache(maxsize=4)
def _inverse_table(band_um: tuple[float, float]) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The inverse of :func:`labctl.perception.thermal.band_radiance` on a grid uniform in
    radiance, 2^17 entries (linear interpolation in it is good to ~1e-5 K; 3e-4 K near
    -60 C, where T(L) bends most), for :func:`labctl.arrays.interp_uniform`:
    (first radiance, entries per unit radiance, temperatures C, their steps)."""
    temp_c, band = radiance_table(band_um)  # the camera model perception inverts
    grid = np.linspace(band[0], band[-1], 1 << 17)
    t_of_l = np.interp(grid, band, temp_c)
    steps = np.append(np.diff(t_of_l), 0.0)
    for a in (t_of_l, steps):  # shared by every caller of the cache
        a.setflags(write=False)
    return float(grid[0]), 1.0 / (grid[1] - grid[0]), t_of_l, steps


def _check_temperature(t: np.ndarray, band_um: tuple[float, float]) -> None:
    """ValueError for temperatures outside the camera model's table (radiance_table)."""
    temps, _ = radiance_table(band_um)
    lo, hi = float(temps[0]), float(temps[-1])
    if t.size and not (np.min(t) >= lo and np.max(t) <= hi):
        raise ValueError(f"temperature outside {lo:.0f} .. {hi:.0f} C: {np.min(t):.2f} .. {np.max(t):.2f}")


def band_radiance(temp_c: np.ndarray | float, band_um: tuple[float, float] = (8.0, 14.0),
                  dtype=np.float64) -> np.ndarray:
    """In-band black-body radiance at ``temp_c`` (C), relative to 0 C (same shape, float64
    or ``dtype``): :func:`labctl.perception.thermal.band_radiance`, with a ValueError
    outside -60 .. 600 C (a scene hotter or colder than the camera model is an error here)."""
    t = np.asarray(temp_c)
    if t.dtype.kind not in "fiu":
        t = t.astype(np.float64)
    band = tuple(float(b) for b in band_um)
    _check_temperature(t, band)
    return perceived_band_radiance(t, band, dtype)


def temperature_from_radiance(radiance: np.ndarray, band_um: tuple[float, float] = (8.0, 14.0),
                              dtype=np.float64) -> np.ndarray:
    """Inverse of :func:`band_radiance`: the temperature (C) of a black body with that in-band
    radiance (clamped to -60 .. 600 C; float64 or ``dtype``)."""
    l0, per_radiance, temps, steps = _inverse_table(tuple(float(b) for b in band_um))
    return interp_uniform(radiance, l0, per_radiance, temps, steps, dtype)


@dataclass(frozen=True)
class ThermalSettings:
    """How the thermal camera sees the scene.

    apparent_width_mm: width of the strip's band (its thickness seen side-on).
    psf_sigma_px: Gaussian optical blur; 0 turns it off.
    netd_k: noise-equivalent temperature difference (rms of the white noise), K.
    noise: add noise (False: the exact expected image).
    sub_columns: temperature samples along the band per pixel column (the coverage itself
        is exact for straight edges at any count).
    refine_tol_px: centreline refinement tolerance (chord vs curve).
    exposure_fraction: the bolometer's integration (time constant) / frame interval, used
        when the previous shape is given (motion smear during a snap).
    max_motion_step_px, max_sub_exposures: sub-exposure spacing and cap.
    noise_bank_margin_px: the noise bank's margin; frames read it at a random offset and sign.
    mixing: "radiance" (a pixel reads the temperature of its mean in-band radiance, as a
        real radiometric camera does) or "temperature" (mean temperature; linear).
    band_um: the camera's spectral band, um (Lepton: 8-14).
    seed: seeds the noise bank.
    """

    apparent_width_mm: float = DEFAULT_APPARENT_WIDTH_MM
    psf_sigma_px: float = 0.5
    netd_k: float = 0.05
    noise: bool = True
    sub_columns: int = 4
    refine_tol_px: float = 1e-3
    exposure_fraction: float = 0.1
    max_motion_step_px: float = 0.5
    max_sub_exposures: int = 32
    noise_bank_margin_px: int = 32
    mixing: str = "radiance"
    band_um: tuple[float, float] = (8.0, 14.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mixing not in ("radiance", "temperature"):
            raise ValueError(f"ThermalSettings.mixing: expected 'radiance' or 'temperature', got {self.mixing!r}")
        lo, hi = self.band_um
        if not (0 < lo < hi < 100):
            raise ValueError(f"ThermalSettings.band_um: expected 0 < low < high < 100 um, got {self.band_um!r}")
        if not self.apparent_width_mm > 0:
            raise ValueError(f"ThermalSettings.apparent_width_mm: must be > 0, got {self.apparent_width_mm!r}")
        for name in ("psf_sigma_px", "netd_k"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"ThermalSettings.{name}: must be finite and >= 0, got {v!r}")
        if int(self.sub_columns) != self.sub_columns or self.sub_columns < 1:
            raise ValueError(f"ThermalSettings.sub_columns: must be a positive integer, got {self.sub_columns!r}")
        if not 0 < self.exposure_fraction <= 1:
            raise ValueError(f"ThermalSettings.exposure_fraction: must be in (0, 1], got {self.exposure_fraction!r}")
        if not self.max_motion_step_px > 0 or self.max_sub_exposures < 1:
            raise ValueError("ThermalSettings: max_motion_step_px must be > 0 and max_sub_exposures >= 1")
        if not self.refine_tol_px > 0:
            raise ValueError(f"ThermalSettings.refine_tol_px: must be > 0, got {self.refine_tol_px!r}")


@dataclass(frozen=True)
class ThermalSpot:
    """A warm patch of the background: delta_k * exp(-r^2 / (2 sigma^2)) around (x, y) mm."""

    x_mm: float
    y_mm: float
    sigma_mm: float
    delta_k: float

    def __post_init__(self) -> None:
        if not self.sigma_mm > 0:
            raise ValueError(f"ThermalSpot.sigma_mm: must be > 0, got {self.sigma_mm!r}")


class ThermalRenderer:
    """Renders thermal frames for one camera, one set of clamps and fixed settings.

    camera: the thermal camera (world mm <-> px), any size (160 x 120, 640 x 480, ...).
    clamps: blocks in front of the strip's ends; their temperatures are given per frame.
    projector: the projector's mapping, needed only for :meth:`projector_light`.
    """

    def __init__(self, camera: PlaneCamera, clamps: Sequence[ClampBlock] = (), settings: ThermalSettings | None = None,
                 projector: PlaneCamera | None = None):
        self.camera = camera
        self.clamps = tuple(clamps)
        self.settings = settings or ThermalSettings()
        self.projector = projector
        h, w = camera.shape
        self._clamp_cov = [rect_coverage(camera, blk) for blk in self.clamps]
        total = np.zeros((h, w), dtype=np.float32)
        for c in self._clamp_cov:
            total += c
        np.clip(total, 0.0, 1.0, out=total)
        self._clamp_total = total
        self._open = (1.0 - total).astype(np.float32)  # not behind a clamp
        touched = np.flatnonzero(total.max(axis=1) > 0)
        # rows the clamps touch (the only rows where compositing them changes anything)
        self._clamp_rows = slice(int(touched[0]), int(touched[-1]) + 1) if touched.size else slice(0, 0)
        self._px_per_mm = max_px_per_mm(camera)
        self._extend_mm = tuple(max((b.x_max_mm - b.x_min_mm for b in self.clamps), default=0.0) for _ in range(2))
        m = self.settings.noise_bank_margin_px
        self._bank = np.random.default_rng(self.settings.seed).standard_normal((h + 2 * m, w + 2 * m), dtype=np.float32)
        self._world = None
        self._light_maps = None

    # -- inputs ----------------------------------------------------------------------------
    @property
    def clamp_coverage(self) -> np.ndarray:
        """(H, W) float32 fraction of each pixel covered by a clamp."""
        return self._clamp_total

    def pixel_world_mm(self) -> np.ndarray:
        """(H, W, 2) world mm of each pixel centre (computed once)."""
        if self._world is None:
            h, w = self.camera.shape
            grid = np.stack(np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64)), axis=-1)
            self._world = self.camera.pixel_to_world(grid)
        return self._world

    def background(self, ambient_c: float, spots: Sequence[ThermalSpot] = ()) -> np.ndarray:
        """(H, W) float32 background temperature, C: ambient plus Gaussian warm spots."""
        h, w = self.camera.shape
        out = np.full((h, w), float(ambient_c), dtype=np.float32)
        if spots:
            world = self.pixel_world_mm()
            for sp in spots:
                r2 = (world[..., 0] - sp.x_mm) ** 2 + (world[..., 1] - sp.y_mm) ** 2
                out += (sp.delta_k * np.exp(-0.5 * r2 / sp.sigma_mm**2)).astype(np.float32)
        return out

    def projector_light(self, projector_image: np.ndarray) -> np.ndarray:
        """(H, W) float32: mean projector level (0..1) over each thermal pixel's footprint.

        The projector image is box-averaged down to about the thermal pixel pitch before it
        is resampled, so each thermal pixel sees the mean of the ~(48 / 3.5)^2 projector
        pixels it covers rather than one of them. A background heating model (the world's)
        turns this into kelvin, e.g. ``ambient + gain * blur(light, spread)``.
        """
        if self.projector is None:
            raise ValueError("projector_light: the renderer was built without a projector mapping")
        img = np.asarray(projector_image)
        if img.shape != self.projector.shape:
            raise ValueError(f"projector_image: expected shape {self.projector.shape}, got {img.shape}")
        if self._light_maps is None:
            ratio = max_px_per_mm(self.projector) / self._px_per_mm
            k = max(1, int(math.floor(ratio)))
            world = self.pixel_world_mm()
            src = self.projector.world_to_pixel(world)
            # Coordinates in the k-times reduced image (INTER_AREA keeps pixel edges aligned).
            src = (src + 0.5) / k - 0.5
            ph, pw = self.projector.shape
            self._light_maps = (k, (pw // k, ph // k), src[..., 0].astype(np.float32), src[..., 1].astype(np.float32))
        k, size, mx, my = self._light_maps
        src_img = img.astype(np.float32) * np.float32(1.0 / (255.0 if img.dtype != bool else 1.0))
        if k > 1:
            src_img = cv2.resize(src_img[: size[1] * k, : size[0] * k], size, interpolation=cv2.INTER_AREA)
        return cv2.remap(src_img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    # -- the strip -------------------------------------------------------------------------
    def coverage(self, stations_mm: np.ndarray, temp_c: np.ndarray, previous_mm: np.ndarray | None = None,
                 exposure_fraction: float | None = None) -> Coverage | None:
        """The strip's coverage and the integral per pixel (Coverage.weighted) of its
        temperature, or of its in-band radiance with settings.mixing == "radiance",
        averaged over the sub-exposures when ``previous_mm`` is given."""
        s = self.settings
        cur = np.asarray(stations_mm, dtype=np.float64)
        temp = np.asarray(temp_c, dtype=np.float64)
        if temp.shape != (cur.shape[0],):
            raise ValueError(f"temp_c: expected shape ({cur.shape[0]},) to match stations_mm {cur.shape}, "
                             f"got {temp.shape}")
        if not np.all(np.isfinite(temp)):
            raise ValueError("temp_c: temperatures must be finite")
        hw = 0.5 * s.apparent_width_mm
        shape = self.camera.shape
        ppm = self._px_per_mm
        cur = _check_stations(cur)
        factor = _refinement_factor(cur, ppm, s.refine_tol_px)
        if previous_mm is None:
            lines = [_refine_centreline(cur, factor, self._extend_mm)]
        else:
            prev = np.asarray(previous_mm, dtype=np.float64)
            if prev.shape != cur.shape:
                raise ValueError(f"previous_mm: shape {prev.shape} differs from stations_mm {cur.shape}")
            f = s.exposure_fraction if exposure_fraction is None else float(exposure_fraction)
            if not 0 < f <= 1:
                raise ValueError(f"exposure_fraction: must be in (0, 1], got {f!r}")
            prev = _check_stations(prev, "previous_mm")
            factor = max(factor, _refinement_factor(prev, ppm, s.refine_tol_px))
            step = cur - prev
            disp = math.sqrt(float(np.max(np.einsum("ij,ij->i", step, step)))) * ppm
            lams = sub_exposure_fractions(disp, f, s.max_motion_step_px, s.max_sub_exposures)
            if lams.size == 1:  # one position: refine the blended stations (as VisibleRenderer.coverage)
                lines = [_refine_centreline(prev + float(lams[0]) * step, factor, self._extend_mm)]
            else:
                line_c = _refine_centreline(cur, factor, self._extend_mm)
                line_p = _refine_centreline(prev, factor, self._extend_mm)
                lines = [line_p.blend(line_c, float(lam)) for lam in lams]
        if s.mixing == "radiance":
            temp = band_radiance(temp, s.band_um)
        values = np.interp(lines[0].index, np.arange(cur.shape[0], dtype=np.float64), temp)
        parts = []
        for line in lines:
            c, a, b = band_edges_px(self.camera, line, hw)
            parts.append(band_coverage(a, b, shape, s.sub_columns, c, values))
        hits = [p for p in parts if p is not None]
        if not hits:
            return None
        if len(parts) == 1:
            return hits[0]
        r0 = min(p.row0 for p in hits)
        c0 = min(p.col0 for p in hits)
        r1 = max(p.row0 + p.cov.shape[0] for p in hits)
        c1 = max(p.col0 + p.cov.shape[1] for p in hits)
        cov = np.zeros((r1 - r0, c1 - c0), dtype=np.float32)
        wt = np.zeros_like(cov)
        for p in hits:
            sl = (slice(p.row0 - r0, p.row0 - r0 + p.cov.shape[0]), slice(p.col0 - c0, p.col0 - c0 + p.cov.shape[1]))
            cov[sl] += p.cov
            wt[sl] += p.weighted
        scale = np.float32(1.0 / len(parts))
        return Coverage(r0, c0, cov * scale, wt * scale)

    # -- frames ----------------------------------------------------------------------------
    def render(
        self,
        stations_mm: np.ndarray | None,
        temp_c: np.ndarray | None,
        background_c: float | np.ndarray,
        rng: np.random.Generator | None = None,
        clamp_temp_c: float | Sequence[float] | None = None,
        previous_mm: np.ndarray | None = None,
        exposure_fraction: float | None = None,
    ) -> np.ndarray:
        """One frame, (H, W) float32 degrees C.

        stations_mm: (n, 2) float64 centreline at the material stations, world mm (None: no
            strip in view). temp_c: (n,) strip temperature at those stations, C.
        background_c: scalar or (H, W) background temperature, C (see :meth:`background`).
        rng: per-frame randomness (noise offset and sign); required when settings.noise.
        clamp_temp_c: temperature of the clamps, one value or one per clamp; default: the
            background's mean.
        previous_mm: (n, 2) centreline one frame interval earlier (motion smear), or None.
        """
        expected = self.render_expected(stations_mm, temp_c, background_c, clamp_temp_c, previous_mm, exposure_fraction)
        s = self.settings
        if not s.noise or s.netd_k == 0:
            return expected
        if rng is None:
            raise ValueError("render: a numpy Generator is required when settings.noise is on")
        h, w = self.camera.shape
        m = s.noise_bank_margin_px
        dy, dx = (int(x) for x in rng.integers(0, 2 * m + 1, size=2))
        scale = s.netd_k if rng.random() < 0.5 else -s.netd_k
        return cv2.scaleAdd(self._bank[dy : dy + h, dx : dx + w], scale, expected)

    def render_expected(
        self,
        stations_mm: np.ndarray | None,
        temp_c: np.ndarray | None,
        background_c: float | np.ndarray,
        clamp_temp_c: float | Sequence[float] | None = None,
        previous_mm: np.ndarray | None = None,
        exposure_fraction: float | None = None,
    ) -> np.ndarray:
        """The noise-free frame (the mean of render()): (H, W) float32 degrees C."""
        h, w = self.camera.shape
        bg = np.asarray(background_c, dtype=np.float32)
        if bg.ndim != 0 and bg.shape != (h, w):
            raise ValueError(f"background_c: expected a scalar or shape {(h, w)}, got {bg.shape}")
        if not (math.isfinite(float(bg.min())) and math.isfinite(float(bg.max()))):  # min / max carry any NaN
            raise ValueError("background_c: temperatures must be finite")
        if clamp_temp_c is None:
            clamp_t = [float(bg.mean())] * len(self.clamps)
        else:
            clamp_t = np.broadcast_to(np.asarray(clamp_temp_c, dtype=np.float64), (len(self.clamps),)).tolist()
        radiometric = self.settings.mixing == "radiance"
        band_um = self.settings.band_um
        cov = None
        if stations_mm is not None:
            if temp_c is None:
                raise ValueError("render: temp_c is required with stations_mm")
            cov = self.coverage(stations_mm, temp_c, previous_mm, exposure_fraction)
        # Rows that differ from a uniform background: the clamps', the strip's, and those of a
        # background map that are not all equal to its first pixel. Only they (with the
        # blur's reach) are composed, blurred and converted; the rest of the frame is that
        # uniform temperature (exactly: not through the radiance tables and back).
        busy = [self._clamp_rows] if self.clamps else []
        if cov is not None:
            busy.append(cov.rows)
        if bg.ndim == 0:
            ref = float(bg)
        else:
            ref = float(bg[0, 0])
            differs = np.flatnonzero((bg != np.float32(ref)).any(axis=1))
            if differs.size:
                busy.append(slice(int(differs[0]), int(differs[-1]) + 1))
        if not busy:
            return np.full((h, w), ref, dtype=np.float32)
        sig = self.settings.psf_sigma_px
        pad = int(math.ceil(4.0 * sig)) + 1 if sig > 0 else 0
        r0 = max(0, min(r.start for r in busy) - pad)
        r1 = min(h, max(r.stop for r in busy) + pad)
        rows = slice(r0, r1)
        if radiometric:
            if bg.ndim == 0:  # one table lookup for the background and the clamps
                both = band_radiance(np.array([ref] + list(clamp_t)), band_um)
                scene = np.full((r1 - r0, w), both[0], dtype=np.float32)
                clamp_t = both[1:].tolist()
            else:
                clamp_t = band_radiance(np.asarray(clamp_t, dtype=np.float64), band_um).tolist()
                scene = band_radiance(bg[rows], band_um, np.float32)
        elif bg.ndim == 0:
            scene = np.full((r1 - r0, w), ref, dtype=np.float32)
        else:
            scene = bg[rows].copy()
        if cov is not None:
            # strip over background: L_b (1 - c) + integral of L over the covered part
            roi = (slice(cov.row0 - r0, cov.row0 - r0 + cov.cov.shape[0]), cov.cols)
            scene[roi] += cov.weighted - cov.cov * scene[roi]
        if self.clamps:
            crow = self._clamp_rows
            local = slice(crow.start - r0, crow.stop - r0)
            scene[local] *= self._open[crow]
            for cc, t in zip(self._clamp_cov, clamp_t):
                scene[local] += cc[crow] * np.float32(t)
        if sig > 0:
            scene = cv2.GaussianBlur(scene, (0, 0), sig, borderType=cv2.BORDER_REPLICATE)
        if radiometric:
            scene = temperature_from_radiance(scene, band_um, np.float32)
        if r0 == 0 and r1 == h:
            return np.ascontiguousarray(scene, dtype=np.float32)
        out = np.full((h, w), ref, dtype=np.float32)
        out[rows] = scene
        return out
