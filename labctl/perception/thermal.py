"""Stage 3 of the tick: the thermal frame + the track -> T(S_j), with freshness and a
registration check.

Pure function of (frame, track, calibration, geometry, settings, previous state); the state
(:class:`ThermalState`) carries only what staleness detection needs.

Stale frames
------------
A frame whose counter repeats the previous one, that the device marks frozen, or that comes
during a flat-field correction (FFC in progress: the shutter is closed and the video frozen)
is stale: the sample says so (``fresh`` False, ``stale_reason``) and carries the last fresh
temperatures for display with every station invalid, so stale data is never taken as new.

Sampling with partial coverage
------------------------------
On the lab's rig the 0.6 mm strip is ~2.1 thermal px wide, so no pixel sees only strip. A
microbolometer pixel integrates in-band radiance, and a radiometric camera reports the
temperature of a black body with the pixel's mean radiance: a pixel half covered by strip
at 58 C over 23 C reads ~42 C, not 40.5 C. So the correction works on radiance
L(T) (Planck's law integrated over ``band_um``; ``mixing="temperature"`` mixes temperatures
linearly instead, for cameras that do). Each station is mapped visible px -> world plane ->
thermal px through the calibration; the region of the frame the samples cover is converted
to radiance and sampled (bilinear, ``step_px`` apart) along the image normal of the band, on
``lines`` parallel lines spread along the strip with triangular weights. A pixel's radiance
= background + covered fraction x (strip - background), blurred by the PSF; the blur and the
pixel integration move radiance across the band but conserve it, so the excess over the
background integrated across the band is exactly (L_strip - L_background) x the band's
apparent width w (from the geometry and the thermal camera's Jacobian). Hence

    L_j = B_j + integral_{|t| <= w/2 + margin} (P_j(t) - B_j(t)) dt / w,   T_j = L^-1(L_j),

with the background B_j(t) a parabola (or a straight line) fitted to flanks beyond the integration range
(interpolated under the strip: a warm spot, a background heated by the projector's light,
a gradient). Exact for a straight band of uniform temperature over a linear background,
whatever the band's sub-pixel position and the PSF (as long as the margin holds the PSF).

Stations are invalid (never silently wrong) when: the track's station is invalid ("track");
the sampled region leaves the frame ("out-of-frame"); the station is within
``clamp_exclusion_px`` of a clamp point ("clamp": the clamp hides part of its pixels and a
hot clamp's edge is in its flanks); the band is narrower than ``min_width_px`` or covers its
best pixel less than ``min_coverage`` ("narrow": background-dominated); the background's
deviation from the background model, propagated to T, exceeds ``max_background_error_k``
or the estimate changes by more than that between a straight-line and a parabolic
background ("background": a hot clamp, a small warm feature or a tight heated halo next to
the strip: the background under the strip cannot be interpolated from its flanks; also a
NaN or infinite pixel within the station's window, whose samples are then NaN).

Registration check
------------------
Wherever the strip contrasts with its background (|T - B| >= registration_min_contrast_k),
its centre across the band is found in the thermal image itself: the peak of a band-pass
response (blind to smooth backgrounds) within +-registration_search_px of the predicted
position, then the centroid of the excess over a local background around that peak. The
offsets along the normals are fitted (robustly) by a rigid translation of the thermal image;
its size is the registration drift. Beyond ``drift_limit_px`` every station is
invalid ("registration-drift"): the calibration no longer puts the strip on the right
pixels. With too few contrasting stations the check is skipped ("registration-unchecked").
The along-clamp component is seen through the arch's tilted parts; a flat strip leaves it
unobservable (and the fit then keeps it near zero). The track must be where the strip was
during the thermal frame's exposure: a track of another moment reads the arch's motion as
drift (the pipeline passes the visible track interpolated to the thermal exposure's time,
labctl.pipeline.track_at).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from labctl.arrays import interp_uniform, median
from labctl.calibration_files import CalibrationSet
from labctl.frames import FfcState, ThermalFrame
from labctl.perception.config import PerceptionConfig, ThermalConfig, part
from labctl.perception.tracking import track_world_mm, unit_tangents
from labctl.strip import StripGeometry
from labctl.track import Track

__all__ = [
    "ThermalSample",
    "ThermalState",
    "sample_temperature",
    "frame_condition",
    "near_clamp",
    "stale_sample",
    "footprint_correction",
    "peak_coverage",
    "band_radiance",
    "radiance_temperature",
    "TH_TRACK",
    "TH_OUT_OF_FRAME",
    "TH_CLAMP",
    "TH_NARROW",
    "TH_BACKGROUND",
    "TH_DRIFT",
    "TH_STALE",
    "thermal_reasons",
]

TH_TRACK = 1 << 0  # the visible track's station is invalid (or no track)
TH_OUT_OF_FRAME = 1 << 1  # the sampled region leaves the thermal frame
TH_CLAMP = 1 << 2  # too near a clamp
TH_NARROW = 1 << 3  # band too narrow / best pixel mostly background
TH_BACKGROUND = 1 << 4  # background not linear under the strip (hot clamp, sharp feature)
TH_DRIFT = 1 << 5  # registration drift beyond the limit
TH_STALE = 1 << 6  # the frame is stale

_REASONS = {TH_TRACK: "track", TH_OUT_OF_FRAME: "out-of-frame", TH_CLAMP: "clamp", TH_NARROW: "narrow",
            TH_BACKGROUND: "background", TH_DRIFT: "registration-drift", TH_STALE: "stale"}


def thermal_reasons(bits: int) -> tuple[str, ...]:
    """Names of the TH_* bits set in ``bits``."""
    return tuple(name for bit, name in _REASONS.items() if bits & bit)


@dataclass(frozen=True)
class ThermalSample:
    """Temperature along the strip from one thermal frame.

    temp_c: (n,) float64 strip temperature at each station, C (NaN where it could not be
        measured; for a stale frame, the last fresh values).
    valid: (n,) bool, measured from this frame and trusted.
    fresh: False for a stale frame (repeated counter, frozen, FFC in progress).
    stale_reason: "repeated-counter", "frozen", "ffc-in-progress", or None when fresh.
    registration_drift_px: size of the fitted translation of the strip in the thermal image
        against where the calibration puts it, thermal px (NaN when not checked).
    drift_exceeded: the drift is beyond the limit (then every station is invalid).
    coverage: (n,) largest fraction of one pixel's signal that comes from the strip (band
        centred on a pixel, after the PSF), in [0, 1]; 0 where not sampled.
    width_px: (n,) apparent band width across the strip, thermal px.
    background_c: (n,) background temperature interpolated under the strip, C.
    station_flags: (n,) uint16 TH_* bits (0: measured).
    drift_vector_px: (2,) fitted translation (du, dv) of the strip in the thermal image
        relative to where the calibration puts it, px (NaN when not checked).
    registration_stations: stations that took part in the registration check.
    counter, t_device_s: the frame's counter and device timestamp.
    flags: short reasons ("stale", "no-track", "registration-drift",
        "registration-unchecked", "ffc-imminent", "counter-reset").
    """

    temp_c: np.ndarray
    valid: np.ndarray
    fresh: bool
    stale_reason: str | None
    registration_drift_px: float
    drift_exceeded: bool
    coverage: np.ndarray
    width_px: np.ndarray
    background_c: np.ndarray
    station_flags: np.ndarray
    drift_vector_px: np.ndarray
    registration_stations: int
    counter: int
    t_device_s: float
    flags: tuple[str, ...] = ()


@dataclass(frozen=True)
class ThermalState:
    """What sampling carries from one thermal frame to the next.

    last_counter, last_t_device_s: the last frame seen (fresh or not).
    last_fresh: the last fresh sample (None before the first).
    stale_frames: consecutive stale frames up to and including the last one.
    """

    last_counter: int | None = None
    last_t_device_s: float = math.nan
    last_fresh: ThermalSample | None = None
    stale_frames: int = 0


# -- in-band radiance ----------------------------------------------------------------------

_C2_UM_K = 14387.769  # second radiation constant hc / k, um K
_LUT_T_MIN_C, _LUT_T_MAX_C, _LUT_STEP_K = -60.0, 600.0, 0.05


@functools.lru_cache(maxsize=4)
def radiance_table(band_um: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(temperatures C, in-band black-body radiance relative to 0 C) on a 0.05 K grid from
    -60 to 600 C: Planck's law integrated over the band by Simpson's rule on 241
    wavelengths (~1e-10 relative); linear interpolation in it is good to ~1e-5 K."""
    lo, hi = band_um
    lam = np.linspace(lo, hi, 241)
    w = np.ones(lam.size)
    w[1:-1:2] = 4.0
    w[2:-1:2] = 2.0
    temp_c = _LUT_T_MIN_C + _LUT_STEP_K * np.arange(int(round((_LUT_T_MAX_C - _LUT_T_MIN_C) / _LUT_STEP_K)) + 1)
    tk = temp_c + 273.15
    rad = np.empty(temp_c.size)
    for i in range(0, temp_c.size, 2048):
        rad[i:i + 2048] = (lam ** -5 / np.expm1(_C2_UM_K / (lam * tk[i:i + 2048, None]))) @ w
    rad /= np.interp(0.0, temp_c, rad)
    for a in (temp_c, rad):
        a.setflags(write=False)
    return temp_c, rad


def band_radiance(temp_c: np.ndarray, band_um: tuple[float, float] = (8.0, 14.0), dtype=np.float64) -> np.ndarray:
    """In-band black-body radiance at ``temp_c`` (any shape, C), relative to 0 C, computed
    in float64 and returned as ``dtype``. Temperatures outside -60 .. 600 C take the end
    values; NaN and infinite ones give NaN."""
    tab, steps = _radiance_steps(tuple(float(b) for b in band_um), np.float64)
    return interp_uniform(temp_c, _LUT_T_MIN_C, 1.0 / _LUT_STEP_K, tab, steps, dtype)


@functools.lru_cache(maxsize=8)
def _radiance_steps(band_um: tuple[float, float], dtype) -> tuple[np.ndarray, np.ndarray]:
    """(radiance, difference to the next entry) of the table as ``dtype``, for
    :func:`labctl.arrays.interp_uniform`."""
    _, rad = radiance_table(band_um)
    tab = rad.astype(dtype)
    steps = np.append(np.diff(rad), 0.0).astype(dtype)
    for a in (tab, steps):
        a.setflags(write=False)
    return tab, steps


def _image_radiance(temp_c: np.ndarray, band_um: tuple[float, float]) -> np.ndarray:
    """:func:`band_radiance` of an image region (h, w), computed in float32 (relative error
    ~1e-7). NaN and infinite pixels give NaN (every sample near them is then NaN and the
    station is flagged, never silently wrong)."""
    tab, steps = _radiance_steps(band_um, np.float32)
    return interp_uniform(np.asarray(temp_c, dtype=np.float32), _LUT_T_MIN_C, 1.0 / _LUT_STEP_K, tab, steps)


@dataclass(frozen=True)
class _InterpTables:
    """The radiance table's columns as :func:`np.interp` takes them, (m,) float64 each:
    temp_c, radiance, and dT / dL (K per radiance unit: central differences, one-sided at
    the ends). Writeable arrays that nothing writes to: ``np.interp`` copies a read-only
    table on every call (its contiguous-array conversion asks for a writeable one)."""

    temp_c: np.ndarray
    radiance: np.ndarray
    inverse_slope: np.ndarray


@functools.lru_cache(maxsize=4)
def _interp_tables(band_um: tuple[float, float]) -> _InterpTables:
    temps, rad = radiance_table(band_um)
    return _InterpTables(temps.copy(), rad.copy(), 1.0 / np.gradient(rad, temps))


def radiance_temperature(radiance: np.ndarray, band_um: tuple[float, float] = (8.0, 14.0)) -> np.ndarray:
    """Inverse of :func:`band_radiance`: the black-body temperature (C) of an in-band
    radiance (any shape; clamped to -60 .. 600 C)."""
    tab = _interp_tables(tuple(float(b) for b in band_um))
    return np.interp(np.asarray(radiance, dtype=np.float64), tab.radiance, tab.temp_c)


@functools.lru_cache(maxsize=8)
def _coverage_table(psf_sigma_px: float) -> tuple[np.ndarray, np.ndarray]:
    """peak_coverage on widths 0 .. 64 px every 1/64 px (linear interpolation in it is good
    to ~1e-5), for :func:`np.interp` (writeable arrays that nothing writes to: see
    :class:`_InterpTables`)."""
    w = np.arange(0, 64 * 64 + 1) / 64.0
    return w, peak_coverage(w, psf_sigma_px)


def peak_coverage(width_px: np.ndarray, psf_sigma_px: float) -> np.ndarray:
    """Fraction of a unit pixel's area-and-PSF-weighted view covered by a band of width
    ``width_px`` (any shape) centred on it: integral over the pixel of the PSF-blurred band.
    min(w, 1) without blur."""
    w = np.asarray(width_px, dtype=np.float64)
    if psf_sigma_px <= 0:
        return np.minimum(w, 1.0)
    from scipy.special import erf

    sc = math.sqrt(2.0) * psf_sigma_px

    def big_f(z: np.ndarray) -> np.ndarray:  # antiderivative of erf
        return z * erf(z) + np.exp(-z * z) / math.sqrt(math.pi)

    half = 0.5 * w
    return 0.5 * sc * (big_f((0.5 + half) / sc) - big_f((-0.5 + half) / sc)
                       - big_f((0.5 - half) / sc) + big_f((-0.5 - half) / sc))


def frame_condition(frame: ThermalFrame, prev: ThermalState | None) -> tuple[str | None, tuple[str, ...]]:
    """What a thermal frame's header says about it, before its image is read.

    frame: the thermal frame. prev: the sampling state after the previous frame (None at the
    start). Returns (stale reason, flags): the stale reason is "frozen" (the device's freeze
    flag), "ffc-in-progress" (flat-field correction: shutter closed, video frozen),
    "repeated-counter" (the previous frame's counter again) or None for a fresh frame; the
    flags of a fresh frame are "ffc-imminent" (the device announces a flat-field correction)
    and "counter-reset" (the counter went back), in that order, () for a stale one.
    """
    if frame.frozen:
        return "frozen", ()
    if frame.ffc_state == FfcState.IN_PROGRESS:
        return "ffc-in-progress", ()
    if prev is not None and prev.last_counter is not None and frame.counter == prev.last_counter:
        return "repeated-counter", ()
    flags: list[str] = []
    if frame.ffc_state == FfcState.IMMINENT:
        flags.append("ffc-imminent")
    if prev is not None and prev.last_counter is not None and frame.counter < prev.last_counter:
        flags.append("counter-reset")
    return None, tuple(flags)


def near_clamp(centre_px: np.ndarray, clamp_px: np.ndarray, cfg: ThermalConfig) -> np.ndarray:
    """(n,) bool: the stations flagged "clamp": their centres centre_px (n, 2) thermal px lie
    within clamp_exclusion_px + along_half_px of either clamp point clamp_px (2, 2) px (the
    sample lines reach along_half_px along the strip, and the clamp's edge blurs into them)."""
    d_clamp = np.minimum(np.hypot(*(centre_px - clamp_px[0]).T), np.hypot(*(centre_px - clamp_px[1]).T))
    return d_clamp < cfg.clamp_exclusion_px + cfg.along_half_px


def stale_sample(frame: ThermalFrame, n: int, reason: str,
                 prev: ThermalState | None) -> tuple[ThermalSample, ThermalState]:
    """(sample, new state) of a stale frame at n stations: every station invalid (TH_STALE),
    the last fresh temperatures (NaN before the first or if their station count differs),
    flag "stale", and one more consecutive stale frame in the state. reason: the frame's stale
    reason (:func:`frame_condition`)."""
    last = prev.last_fresh if prev is not None else None
    temp = last.temp_c if last is not None and last.temp_c.shape == (n,) else None
    sample = _empty(n, frame, ("stale",), TH_STALE, fresh=False, stale_reason=reason, temp=temp)
    state = ThermalState(frame.counter, frame.t_device_s, last, (prev.stale_frames if prev else 0) + 1)
    return sample, state


@dataclass(frozen=True)
class _Window:
    """Linear functionals of a profile sampled at offsets t (K,) across the strip, for a
    polynomial background of ``degree`` fitted to the flanks R_int < |t| <= R_int + bg and
    the excess integrated over |t| <= R_int.

    base: (K,) profile -> background at t = 0. excess: (K,) profile -> integral of the
    excess over the band's reach, per unit sample spacing. resid: (K, F) profile -> the
    flank residuals of the fit; dof: F - degree - 1. samples: (K, I) profile -> the excess
    at the I inner samples, at offsets t_inner (I,).
    """

    base: np.ndarray
    excess: np.ndarray
    resid: np.ndarray
    dof: int
    samples: np.ndarray
    t_inner: np.ndarray


def _window(k_len: int, step: float, r_int: float, background_px: float, degree: int) -> _Window:
    """The :class:`_Window` for k_len samples at t = (k - k_len // 2) * step, k = 0 .. k_len - 1
    (symmetric, uniform)."""
    # the functionals depend only on which samples fall in each part
    n_in = math.floor(r_int / step + 1e-9)
    n_out = math.floor((r_int + background_px) / step + 1e-9)
    return _window_cached(k_len, step, n_in, n_out, degree)


@functools.lru_cache(maxsize=64)
def _window_cached(k_len: int, step: float, n_in: int, n_out: int, degree: int) -> _Window:
    offset = np.abs(np.arange(k_len) - k_len // 2)  # samples from the centre
    t = (np.arange(k_len) - k_len // 2) * step
    inner = offset <= n_in
    flank = (offset > n_in) & (offset <= n_out)
    vand = np.vander(t[flank], degree + 1, increasing=True)  # (F, d+1)
    fit = np.linalg.pinv(vand)  # (d+1, F): polynomial coefficients from the flank samples
    base = np.zeros(k_len)
    base[flank] = fit[0]
    # integral over the inner samples of (p - V c) = sum of p_inner - (sum_inner V) . c
    s_int = np.vander(t[inner], degree + 1, increasing=True).sum(axis=0)  # (d+1,)
    excess = inner.astype(np.float64)
    excess[flank] -= s_int @ fit
    n_flank = int(flank.sum())
    resid = np.zeros((k_len, n_flank))
    resid[flank] = np.eye(n_flank) - vand @ fit
    # excess at each inner sample: p_i - V_i . c
    samples = np.zeros((k_len, int(inner.sum())))
    samples[inner] = np.eye(int(inner.sum()))
    samples[flank] -= (np.vander(t[inner], degree + 1, increasing=True) @ fit).T
    t_inner = t[inner].copy()
    for a in (base, excess, resid, samples, t_inner):
        a.setflags(write=False)
    return _Window(base, excess, resid, n_flank - degree - 1, samples, t_inner)


@functools.lru_cache(maxsize=16)
def _sample_lines(lines: int, along_half_px: float) -> tuple[np.ndarray, np.ndarray]:
    """(offsets along the strip (nl,) px, triangular weights summing to 1 (nl,) float32) of
    the sample lines. Read-only; cached."""
    if lines > 1 and along_half_px > 0:
        along = np.linspace(-along_half_px, along_half_px, lines)
        spacing = along[1] - along[0]
        wl = (along_half_px + spacing) - np.abs(along)
    else:
        along = np.zeros(1)
        wl = np.ones(1)
    wl32 = (wl / wl.sum()).astype(np.float32)
    along.setflags(write=False)
    wl32.setflags(write=False)
    return along, wl32


def _empty(n: int, frame: ThermalFrame, flags: tuple[str, ...], bits: int, fresh: bool = True,
           stale_reason: str | None = None, temp: np.ndarray | None = None) -> ThermalSample:
    nan = np.full(n, np.nan)
    return ThermalSample(temp_c=nan.copy() if temp is None else temp.copy(), valid=np.zeros(n, dtype=bool),
                         fresh=fresh, stale_reason=stale_reason, registration_drift_px=math.nan, drift_exceeded=False,
                         coverage=np.zeros(n), width_px=nan.copy(), background_c=nan.copy(),
                         station_flags=np.full(n, bits, dtype=np.uint16), drift_vector_px=np.full(2, np.nan),
                         registration_stations=0, counter=int(frame.counter), t_device_s=float(frame.t_device_s),
                         flags=flags)


def sample_temperature(frame: ThermalFrame, track: Track, calib: CalibrationSet, geometry: StripGeometry,
                       cfg: ThermalConfig | PerceptionConfig | None = None,
                       prev: ThermalState | None = None) -> tuple[ThermalSample, ThermalState]:
    """T(S_j) at the track's stations from a thermal frame (module docstring).

    frame: the latest thermal frame (temp_c (H, W) float32, C). track: this tick's visible
    track. calib: the calibration set (visible and thermal plane cameras). geometry: the
    strip and its clamps. cfg: :class:`ThermalConfig` (or a :class:`PerceptionConfig`).
    prev: the state returned for the previous frame (None at the start).
    Returns (sample, new state). ValueError if the frame does not match the thermal
    camera's size or the track has fewer than 2 stations. A track whose stations or whose
    band's image is not finite gives "no-track".
    """
    cfg = part(cfg, "thermal", ThermalConfig)
    cam = calib.thermal
    img = np.asarray(frame.temp_c)
    if img.shape != cam.shape:
        raise ValueError(f"sample_temperature: thermal frame shape {img.shape} differs from the thermal camera's "
                         f"{cam.shape}")
    n = track.n
    reason, header_flags = frame_condition(frame, prev)
    if reason is not None:
        return stale_sample(frame, n, reason, prev)
    extra = list(header_flags)

    def done(sample: ThermalSample) -> tuple[ThermalSample, ThermalState]:
        return sample, ThermalState(frame.counter, frame.t_device_s, sample, 0)

    if not track.found:
        return done(_empty(n, frame, tuple(["no-track"] + extra), TH_TRACK))
    try:
        world = track_world_mm(track, calib.visible)
    except ValueError:
        return done(_empty(n, frame, tuple(["no-track"] + extra), TH_TRACK))
    if n < 2:
        raise ValueError(f"sample_temperature: the track has {n} station(s); at least 2 are needed for tangents")

    # -- where each station's band lies in the thermal image ------------------------------
    # the stations and the two clamp points in one projection: (n + 2, 2) px, (n + 2, 2, 2) px per mm
    px, jac = cam.world_to_pixel_with_jacobian(np.concatenate([world, geometry.left_clamp_mm[None],
                                                               geometry.right_clamp_mm[None]]))
    centre, clamp_px, jac = px[:n], px[n:], jac[:n]
    ut, normal, width, jt_len = _band_image(world, jac, float(geometry.band_width_mm))
    along, wl32 = _sample_lines(cfg.lines, cfg.along_half_px)
    base = centre[:, None, :] + along[None, :, None] * ut[:, None, :]  # (n, nl, 2) line centres, px
    if not (np.isfinite(width).all() and np.isfinite(base).all()):  # (base is NaN where the normal is)
        return done(_empty(n, frame, tuple(["no-track"] + extra), TH_TRACK))
    half_w = 0.5 * width
    # sample spacing across the band: the setting, or a quarter of the band (0.25 .. 1 px)
    # in multiples of 1/8 px, so that the cached window functionals are reused
    step = cfg.step_px if cfg.step_px > 0 else min(max(round(2.0 * median(width)) / 8.0, 0.25), 1.0)
    # offsets across the band, reaching the registration's band-pass (the band, a gap and a
    # band-wide box beside it on either side of any peak within the search range)
    r_bg = half_w + cfg.integrate_margin_px + cfg.background_px
    r_reg = np.maximum(r_bg, 1.5 * width + 2.0 * cfg.psf_sigma_px + 1.0 + step) + cfg.registration_search_px
    k_half = math.ceil(float(r_reg.max()) / step)
    t = np.arange(-k_half, k_half + 1) * step  # (K,) px
    k_len = t.size
    r_int_all = float(half_w.max()) + cfg.integrate_margin_px
    used = t[np.abs(t) <= r_int_all + cfg.background_px]  # the window's samples (an interval)
    # the same samples as _window counts them: offsets k_lo .. k_hi - 1 of t
    k_reach = min(math.floor((r_int_all + cfg.background_px) / step + 1e-9), k_half)
    k_lo, k_hi = k_half - k_reach, k_half + k_reach + 1
    # A station's samples within |t| <= r (a parallelogram: the first and last lines, +-r
    # along the normal) span base -+ r |normal| in x and y beyond the lines' extremes
    lines_lo = np.minimum(base[:, 0], base[:, -1])  # (n, 2) px
    lines_hi = np.maximum(base[:, 0], base[:, -1])
    reach = np.abs(normal)
    h, w = cam.shape
    top = np.array([w - 1.0, h - 1.0])

    def inside(r: float) -> np.ndarray:  # (n,) all samples with |t| <= r inside the frame
        c = np.minimum(lines_lo - r * reach, top - (lines_hi + r * reach))  # (n, 2): columns, not axis=1
        return np.minimum(c[:, 0], c[:, 1]) >= 0.0

    # -- the profiles: nl lines of K samples across the band per station, weighted -------
    radiometric = cfg.mixing == "radiance"
    band = (float(cfg.band_low_um), float(cfg.band_high_um))
    lo_all, hi_all = lines_lo - t[-1] * reach, lines_hi + t[-1] * reach
    region = ((lo_all[:, 0].min(), lo_all[:, 1].min()), (hi_all[:, 0].max(), hi_all[:, 1].max()))  # (x, y) px
    # Every station is sampled within the window (prof: (n, K_win)); only the registration's
    # stations (every registration_stride-th) beyond it too, to the band-pass's reach
    # (prof_reg: (m, K) their whole lines)
    reg = slice(0, None, cfg.registration_stride)
    t_win = t[k_lo:k_hi]
    prof, outer = _sample_block(img, base, normal, wl32, ((slice(None), t_win),
                                                         (reg, np.concatenate([t[:k_lo], t[k_hi:]]))),
                                region, radiometric, band)  # (n, K_win), (m, K - K_win)
    prof_reg = np.empty((outer.shape[0], k_len))
    prof_reg[:, :k_lo] = outer[:, :k_lo]
    prof_reg[:, k_lo:k_hi] = prof[reg]
    prof_reg[:, k_hi:] = outer[:, k_lo:]

    # -- levels and temperatures (module docstring) ----------------------------------------
    # One window for all stations (their widths differ by a few percent): the widest
    # station's reach, so every band's blurred signal is inside.
    deg = 2 if cfg.background_model == "quadratic" else 1
    win = _window(t_win.size, step, r_int_all, cfg.background_px, deg)
    alt = _window(t_win.size, step, r_int_all, cfg.background_px, 3 - deg)  # the other background model
    b0 = prof @ win.base
    level = b0 + (prof @ win.excess) * (step / width)
    flank_res = prof @ win.resid
    bg_rms = np.sqrt(np.einsum("ij,ij->i", flank_res, flank_res) / max(win.dof, 1))
    # Sensitivity to the background model: the same estimate with the other model (line
    # <-> parabola). A background curved on the scale of the flanks (a tight heated halo
    # around the strip, a small warm feature) makes them disagree; the data cannot tell
    # which is right, so the disagreement is part of the error.
    alt_level = prof @ alt.base + (prof @ alt.excess) * (step / width)
    if radiometric:
        temp, background = radiance_temperature(np.concatenate([level, b0]), band).reshape(2, n)
        tab = _interp_tables(band)
        dt_dl = np.interp(temp, tab.temp_c, tab.inverse_slope)  # K per radiance unit
    else:
        temp, background, dt_dl = level, b0, 1.0
    cov_w, cov_c = _coverage_table(float(cfg.psf_sigma_px))
    coverage = np.interp(width, cov_w, cov_c)

    # -- status bits -------------------------------------------------------------------------
    bits = np.zeros(n, dtype=np.uint16)
    bits[~np.asarray(track.valid, dtype=bool)] |= TH_TRACK
    if used.size:
        bits[~inside(float(used[-1]))] |= TH_OUT_OF_FRAME
    bits[near_clamp(centre, clamp_px, cfg)] |= TH_CLAMP
    bits[(width < cfg.min_width_px) | (coverage < cfg.min_coverage)] |= TH_NARROW
    # The flanks' deviation from the background model, carried into T through the integral
    # over 2 r_int (divided by w); a model that misses the background's shape under the
    # strip shows in the flanks too.
    bg_err = np.maximum(bg_rms * (2.0 * r_int_all) / width, np.abs(level - alt_level)) * dt_dl
    bits[~(bg_err <= cfg.max_background_error_k)] |= TH_BACKGROUND
    temp = np.where((bits & TH_OUT_OF_FRAME) == 0, temp, np.nan)
    if cfg.footprint_correction:
        var_mm2 = _footprint_var_px2(cfg.lines, cfg.along_half_px, float(cfg.psf_sigma_px)) / (jt_len * jt_len)
        temp = _undo_footprint(temp, bits == 0, world, var_mm2, FOOTPRINT_STENCIL)

    # -- registration check (module docstring) -----------------------------------------------
    cand = ((bits[reg] & (TH_TRACK | TH_CLAMP | TH_NARROW)) == 0) & inside(float(t[-1]))[reg]
    drift_vec, n_reg, fitted = _registration(prof_reg[cand], np.arange(n)[reg][cand], t, step, width, normal, r_int_all,
                                             deg, radiometric, band, cfg)
    valid = bits == 0
    drift = math.nan
    exceeded = False
    flags = list(extra)
    if fitted:
        drift = float(np.hypot(drift_vec[0], drift_vec[1]))
        exceeded = drift > cfg.drift_limit_px
        if exceeded:
            bits |= TH_DRIFT
            valid[:] = False
            flags.append("registration-drift")
    else:
        flags.append("registration-unchecked")
    sample = ThermalSample(temp_c=temp, valid=valid, fresh=True, stale_reason=None, registration_drift_px=drift,
                           drift_exceeded=exceeded, coverage=coverage, width_px=width, background_c=background,
                           station_flags=bits, drift_vector_px=drift_vec, registration_stations=n_reg,
                           counter=int(frame.counter), t_device_s=float(frame.t_device_s), flags=tuple(flags))
    return done(sample)


#: stations either side of the second difference the footprint correction takes (3: 0.6 mm on
#: the default strip, about two thermal pixels at 160 x 120: beyond the pixel grid's phase
#: ripple, which a one-station stencil amplifies)
FOOTPRINT_STENCIL = 3


def footprint_variance_px2(along_px: np.ndarray, weights: np.ndarray, psf_sigma_px: float) -> float:
    """Variance along the strip of the footprint one station's temperature is averaged over,
    thermal px^2: the sample lines (offsets ``along_px`` (nl,), weights (nl,) summing to 1),
    the pixel's box (1/12), the bilinear interpolation between pixels (a triangle: 1/6) and
    the PSF (sigma^2)."""
    w = np.asarray(weights, dtype=np.float64)
    return float(np.dot(w, np.asarray(along_px, dtype=np.float64) ** 2)) + 1.0 / 12.0 + 1.0 / 6.0 + psf_sigma_px ** 2


@functools.lru_cache(maxsize=16)
def _footprint_var_px2(lines: int, along_half_px: float, psf_sigma_px: float) -> float:
    """:func:`footprint_variance_px2` of the sample lines the settings give."""
    along, wl32 = _sample_lines(lines, along_half_px)
    return footprint_variance_px2(along, wl32, psf_sigma_px)


@functools.lru_cache(maxsize=8)
def _nearest_first(m: int) -> np.ndarray:
    """(2m,) station offsets +1, -1, +2, -2, ..., +m, -m (nearest first). Read-only; cached."""
    out = np.array([sign * k for k in range(1, m + 1) for sign in (1, -1)], dtype=np.intp)
    out.setflags(write=False)
    return out


def footprint_correction(temp_c: np.ndarray, ok: np.ndarray, world_mm: np.ndarray, jac: np.ndarray,
                         along_px: np.ndarray, weights: np.ndarray, psf_sigma_px: float,
                         stencil: int = FOOTPRINT_STENCIL) -> np.ndarray:
    """The sampled temperatures with the footprint's averaging along the strip undone to
    second order: T_j - sigma_j^2 T''_j / 2.

    A station's sample is the mean of T over a footprint along the strip of variance
    sigma^2 (:func:`footprint_variance_px2`, converted to mm^2 by the camera's scale along
    the strip |J t|), so it reads sigma^2 T'' / 2 off where the profile bends: low by up to
    ~1 K within 1.5 mm of a clamp, where the strip falls by ~20 K into the clamp's cold
    (docs/loop.md). T'' is the second difference over +-``stencil`` stations (by arc
    length along ``world_mm``), where those three stations are ``ok``; a measured station
    without it (the ends of a measured run) takes the nearest one's within ``stencil``.
    temp_c: (n,) C; ok: (n,) bool; world_mm: (n, 2); jac: (n, 2, 2) thermal px per mm.
    Returns (n,) float64 (unchanged where ok is False or no T'' is available).
    """
    tw = unit_tangents(world_mm)
    jt = np.einsum("nij,nj->ni", jac, tw)  # J t, px per mm of arc
    var_mm2 = footprint_variance_px2(along_px, weights, psf_sigma_px) / np.einsum("ni,ni->n", jt, jt)
    return _undo_footprint(np.asarray(temp_c, dtype=np.float64), ok, world_mm, var_mm2, int(stencil))


def _undo_footprint(temp: np.ndarray, ok: np.ndarray, world_mm: np.ndarray, var_mm2: np.ndarray,
                    m: int) -> np.ndarray:
    """:func:`footprint_correction` given each station's footprint variance var_mm2 (n,)
    mm^2 and the stencil m."""
    n = temp.size
    if n < 2 * m + 1:
        return temp.copy()
    d = np.diff(world_mm, axis=0)
    arc = np.zeros(n)
    np.cumsum(np.hypot(d[:, 0], d[:, 1]), out=arc[1:])
    # T'' at the inner stations i = m .. n - m - 1 from i - m, i, i + m (slices)
    h0, h1 = arc[m:-m] - arc[:-2 * m], arc[2 * m:] - arc[m:-m]
    good = ok[:-2 * m] & ok[m:-m] & ok[2 * m:]
    d2_pad = np.full(n + 2 * m, np.nan)  # station i at i + m: padded by m NaNs at each end
    d2_pad[2 * m:n] = np.where(good, 2.0 * (temp[:-2 * m] * h1 - temp[m:-m] * (h0 + h1) + temp[2 * m:] * h0)
                               / (h0 * h1 * (h0 + h1)), np.nan)
    d2 = d2_pad[m:n + m]
    # measured stations without their own T'': the nearest station's within the stencil
    # (inner first, the right neighbour before the left), one gather of the 2m candidates
    fill = np.flatnonzero(ok & np.isnan(d2))
    if fill.size:
        cand = d2_pad[_nearest_first(m)[:, None] + (fill + m)]  # (2m, k)
        d2[fill] = cand[np.argmax(np.isfinite(cand), axis=0), np.arange(fill.size)]
    return np.where(ok & np.isfinite(d2), temp - 0.5 * var_mm2 * d2, temp)


def _band_image(world_mm: np.ndarray, jac: np.ndarray, band_width_mm: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The band's image at each station: (unit image tangent (n, 2), unit image normal
    (n, 2), apparent width across the image of the centreline (n,) px, |J t| (n,) px per
    mm of arc).

    world_mm: (n, 2) ordered station positions, mm; jac: (n, 2, 2) the camera's px per mm
    there. The world tangent t and normal n = (-t_y, t_x) map to J t and J n; the band's
    width is band_width_mm |J t x J n| / |J t| (as tracking.apparent_half_width_px,
    doubled), where |J t x J n| = |det J| for the orthonormal pair (t, n).
    """
    tw = unit_tangents(world_mm)
    jt = np.einsum("nij,nj->ni", jac, tw)
    jt_len = np.maximum(np.sqrt(np.einsum("ni,ni->n", jt, jt)), 1e-300)
    ut = jt / jt_len[:, None]
    normal = np.empty_like(ut)
    normal[:, 0] = -ut[:, 1]
    normal[:, 1] = ut[:, 0]
    width = band_width_mm * np.abs(jac[:, 0, 0] * jac[:, 1, 1] - jac[:, 0, 1] * jac[:, 1, 0]) / jt_len
    return ut, normal, width, jt_len


def _sample_block(img: np.ndarray, base: np.ndarray, normal: np.ndarray, weights: np.ndarray,
                  groups: tuple[tuple[slice, np.ndarray], ...], region: tuple[np.ndarray, np.ndarray],
                  radiometric: bool, band_um: tuple[float, float]) -> list[np.ndarray]:
    """Profiles across the band: bilinear samples of the frame at base + t normal on each
    station's sample lines, weighted over the lines, for groups of stations each with its
    own offsets.

    img: (H, W) frame, C. base: (n, nl, 2) the sample lines' centres, px; normal: (n, 2)
    unit; weights: (nl,) float32 the lines' weights; groups: (stations: a slice of the n,
    offsets t (K,) px) pairs; region: every sample's bounding box ((x, y) min, (x, y) max)
    px. That region (plus a pixel) is converted to in-band radiance (``radiometric``) or
    kept in C, as float32, once, and sampled by ``cv2.remap`` (edges replicated; positions
    to 1/32 px, OpenCV's bilinear weight table) at each group's positions in the region:
    x and y maps (K, m nl) float32, offset-major, so that both the maps' broadcast and the
    sum over the lines run along the long axis. Returns one (m, K) float64 profile array
    per group (a transposed view).
    """
    h, w = img.shape
    n, nl = base.shape[:2]
    lo, hi = region
    c0 = min(max(math.floor(float(lo[0])) - 1, 0), w - 1)
    c1 = min(max(math.ceil(float(hi[0])) + 2, c0 + 1), w)
    r0 = min(max(math.floor(float(lo[1])) - 1, 0), h - 1)
    r1 = min(max(math.ceil(float(hi[1])) + 2, r0 + 1), h)
    roi = img[r0:r1, c0:c1]
    src = _image_radiance(roi, band_um) if radiometric else roi.astype(np.float32)
    # (axis, station, line): the lines' starts in the region and the normal's components
    start = (base.transpose(2, 0, 1) - np.array([c0, r0], dtype=np.float64)[:, None, None]).astype(np.float32)
    comp = np.repeat(normal.T.astype(np.float32)[:, :, None], nl, axis=2)
    out = []
    for stations, t in groups:
        st, cp = start[:, stations], comp[:, stations]
        m, k = st.shape[1], t.size
        if m == 0 or k == 0:
            out.append(np.empty((m, k)))
            continue
        xy = cp.reshape(2, 1, m * nl) * t.astype(np.float32)[None, :, None]  # (2, K, m nl)
        xy += st.reshape(2, 1, m * nl)
        samples = cv2.remap(src, xy[0], xy[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)  # (K, m nl)
        out.append((samples.reshape(k * m, nl) @ weights).reshape(k, m).astype(np.float64).T)
    return out


@functools.lru_cache(maxsize=64)
def _band_pass(k_len: int, k_first: int, k_last: int, box: int, gap: int) -> np.ndarray:
    """(K, S) the registration's band-pass response at centres k_first .. k_last of a
    profile of K samples: the sum over a box of ``box`` samples at the centre minus the mean
    of the sums over the boxes ``gap`` samples either side, each box clipped to the
    profile. Read-only; cached."""
    centres = np.arange(k_first, k_last + 1)
    out = np.zeros((k_len, centres.size))
    for shift, weight in ((0, 1.0), (-gap, -0.5), (gap, -0.5)):
        for j, k in enumerate(centres):
            lo = min(max(k + shift - box // 2, 0), k_len)
            out[lo:min(lo + box, k_len), j] += weight
    out.setflags(write=False)
    return out


def _registration(p: np.ndarray, idx: np.ndarray, t: np.ndarray, step: float, width: np.ndarray,
                  normal: np.ndarray, r_int_all: float, deg: int, radiometric: bool, band: tuple[float, float],
                  cfg: ThermalConfig) -> tuple[np.ndarray, int, bool]:
    """The registration check (module docstring) on the candidate stations' profiles.

    p: (m, K) profiles (radiance or C) at offsets t (K,) px of stations idx (m,); step: the
    sample spacing, px; width, normal: (n,) px and (n, 2) of all stations; r_int_all: the
    integration reach, px; deg: the background polynomial's degree.
    1: the strip's peak within the search range, from a band-pass response (a box of the
    band's width minus the mean of two boxes beside it: blind to linear backgrounds, nearly
    blind to smooth curvature such as a warm spot). 2: around the peak, the same
    measurement as the sampling (background model on flanks, the excess within the band's
    reach): its contrast, and the centroid of the excess. 3: a rigid translation fitted to
    the centroids along the normals, robustly (reweighted three times, dropping residuals
    beyond max(0.3 px, 4 sigma)).
    Returns ((2,) fitted translation (du, dv) px or NaN, stations in the fit, whether it
    was fitted). Skipped (not fitted) with fewer than registration_min_stations candidates
    or contrasting stations, or when the local window is under half a sample step.
    """
    nan2 = np.full(2, np.nan)
    reach = round((r_int_all + cfg.background_px) / step)  # the local window, samples each side
    if idx.size < cfg.registration_min_stations or reach < 1:
        return nan2, 0, False
    m, k_len = p.shape
    # 1: the band-pass response at the offsets within the search range: one linear map of
    # the profiles (boxes at k, k - gap and k + gap, each clipped to the profile)
    box = max(1, round(median(width[idx]) / step))
    gap = box + max(1, round((2.0 * cfg.psf_sigma_px + 1.0) / step))
    ks = np.flatnonzero(np.abs(t) <= cfg.registration_search_px)
    resp = p @ _band_pass(k_len, int(ks[0]), int(ks[-1]), box, gap)  # (m, S)
    best = np.abs(resp).argmax(axis=1)
    kp = ks[best]
    peak = t[kp]
    sign = np.sign(resp[np.arange(m), best])
    # 2: the sampling's window centred on each peak (a gather of the samples)
    offs_k = np.arange(-reach, reach + 1)
    gather = np.minimum(np.maximum(kp[:, None] + offs_k, 0), k_len - 1) + (np.arange(m) * k_len)[:, None]
    pw = p.ravel()[gather]  # (m, 2 reach + 1)
    wreg = _window(offs_k.size, step, r_int_all, cfg.background_px, deg)
    bg_at = pw @ wreg.base
    level_excess = (pw @ wreg.excess) * step / width[idx]
    if radiometric:
        strip_k, bg_k = radiance_temperature(np.concatenate([bg_at + level_excess, bg_at]), band).reshape(2, m)
        contrast_k = strip_k - bg_k
    else:
        contrast_k = level_excess
    # the excess over the local background inside the band's reach, and its centroid
    ew = np.maximum((pw @ wreg.samples) * sign[:, None], 0.0)
    offs = peak + (ew @ wreg.t_inner) / np.maximum(ew.sum(axis=1), 1e-300)
    keep = ((np.abs(contrast_k) >= cfg.registration_min_contrast_k) & (np.sign(contrast_k) == sign)
            & (np.abs(peak) < cfg.registration_search_px) & np.isfinite(offs))
    if np.count_nonzero(keep) < cfg.registration_min_stations:
        return nan2, int(np.count_nonzero(keep)), False
    # 3: offs ~ normal . d, weighted by |contrast|, a little ridge for an unobservable axis
    nrm, offs, wts = normal[idx[keep]], offs[keep], np.abs(contrast_k[keep])
    use = np.ones(offs.size, dtype=bool)
    drift_vec = nan2
    for _ in range(3):
        weighted = nrm.T * (wts * use)  # (2, k): the stations in use, weighted
        (a00, a01), (a10, a11) = (weighted @ nrm).tolist()
        ridge = 1e-6 * (a00 + a11)  # a little ridge for an unobservable axis
        a00 += ridge
        a11 += ridge
        r0, r1 = (weighted @ offs).tolist()
        det = a00 * a11 - a01 * a10  # the 2 x 2 solve by Cramer's rule
        drift_vec = np.array([(a11 * r0 - a01 * r1) / det, (a00 * r1 - a10 * r0) / det])
        res = np.abs(offs - nrm @ drift_vec)
        new_use = res <= max(0.3, 4.0 * 1.4826 * median(res[use]))
        if np.array_equal(new_use, use) or np.count_nonzero(new_use) < cfg.registration_min_stations:
            break
        use = new_use
    return drift_vec, int(use.sum()), True
