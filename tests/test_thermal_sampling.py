"""Temperature along the strip from thermal frames (labctl.perception.thermal) and kbar(S)
(labctl.perception.reconstruct), against the simulated rig: frames by sim.render_thermal
(radiometric pixel mixing, PSF, NETD noise on) of elastica shapes carrying a known T(s).

Target (issue 5): T(S) <= 0.3 K RMS where the strip is at least 2 thermal px wide.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import quad

import perception_scenes as ps
from labctl.frames import FfcState, ThermalFrame
from labctl.geometry import Homography, PlaneCamera
from labctl.perception import ReconstructConfig, ThermalConfig, reconstruct_kbar, sample_temperature, track
from labctl.perception.thermal import (
    FOOTPRINT_STENCIL,
    TH_BACKGROUND,
    TH_CLAMP,
    TH_DRIFT,
    TH_STALE,
    band_radiance,
    footprint_correction,
    footprint_variance_px2,
    peak_coverage,
    radiance_temperature,
)
from sim.render_thermal import ThermalSettings, ThermalSpot

GEO = ps.geometry()
CFG = ThermalConfig()
TARGET_K = 0.3


@pytest.fixture(scope="module")
def up_track():
    eq = ps.arch("up")
    trk = track(ps.render_visible(ps.stations_mm(eq), seed=1), None, GEO, ps.rig().visible)
    assert trk.found and trk.valid.all()
    return eq, trk


def temp_errors(sample, trk, temp_fn=ps.bump_temperature) -> np.ndarray:
    return sample.temp_c - temp_fn(trk.s)


def shifted_thermal(calib, du_px: float, dv_px: float):
    """The calibration with its thermal camera moved by (du, dv) px (a bumped camera)."""
    cam = calib.thermal
    shift = Homography(np.array([[1.0, 0.0, du_px], [0.0, 1.0, dv_px], [0.0, 0.0, 1.0]]))
    return replace(calib, thermal=PlaneCamera(shift @ cam.homography, cam.width_px, cam.height_px, cam.distortion))


# -- radiometry and coverage ------------------------------------------------------------------


def _planck_band(temp_c: float, lo: float = 8.0, hi: float = 14.0) -> float:
    c2 = 14387.769
    tk = temp_c + 273.15
    return quad(lambda lam: lam ** -5 / math.expm1(c2 / (lam * tk)), lo, hi, epsabs=0, epsrel=1e-12)[0]


def test_band_radiance_against_direct_planck_integration():
    temps = np.array([-20.0, 0.0, 23.0, 37.5, 58.0, 95.0, 250.0])
    ref = np.array([_planck_band(t) for t in temps]) / _planck_band(0.0)
    np.testing.assert_allclose(band_radiance(temps), ref, rtol=1e-7)
    np.testing.assert_allclose(radiance_temperature(band_radiance(temps)), temps, atol=1e-4)
    # a pixel half covered by strip at 58 C over 23 C reads ~42 C, not the mean 40.5 C
    half = 0.5 * (_planck_band(58.0) + _planck_band(23.0)) / _planck_band(0.0)
    assert float(radiance_temperature(np.array(half))) == pytest.approx(41.9, abs=0.2)


def test_peak_coverage():
    np.testing.assert_allclose(peak_coverage(np.array([0.3, 1.0, 2.5]), 0.0), [0.3, 1.0, 1.0])
    # against numerical integration of the blurred band over the pixel
    from scipy.special import erf

    for w, sig in ((2.1, 0.5), (0.8, 0.7), (8.4, 2.0)):
        x = np.linspace(-0.5, 0.5, 20001)
        g = 0.5 * (erf((x + w / 2) / (math.sqrt(2) * sig)) - erf((x - w / 2) / (math.sqrt(2) * sig)))
        assert float(peak_coverage(np.array(w), sig)) == pytest.approx(np.trapezoid(g, x), abs=1e-7)
    assert float(peak_coverage(np.array(50.0), 0.5)) == pytest.approx(1.0, abs=1e-12)


def test_config_validation():
    with pytest.raises(ValueError, match="mixing"):
        ThermalConfig(mixing="average")
    with pytest.raises(ValueError, match="step_px"):
        ThermalConfig(step_px=2.0)
    with pytest.raises(ValueError, match="band_low_um"):
        ThermalConfig(band_low_um=15.0)
    with pytest.raises(ValueError, match="out_of_range"):
        ReconstructConfig(out_of_range="extrapolate")


# -- accuracy ---------------------------------------------------------------------------------


@pytest.mark.parametrize("size", [(160, 120), (640, 480)])
def test_default_scene_meets_the_temperature_target(up_track, size):
    eq, trk = up_track
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=1, thermal_size=size)
    sample, state = sample_temperature(frame, trk, ps.calibration(thermal_size=size), GEO, CFG, None)
    assert sample.fresh and sample.stale_reason is None and sample.flags == ()
    wide = sample.valid & (sample.width_px >= 2.0)
    assert wide.sum() >= 0.85 * trk.n
    err = temp_errors(sample, trk)
    assert ps.rms(err[wide]) <= TARGET_K
    assert np.abs(err[sample.valid]).max() <= 3 * TARGET_K
    # the strip is ~2.1 px wide at 160 x 120 (partial coverage), ~8.4 px at 640 x 480
    assert np.median(sample.width_px) == pytest.approx(2.1 * size[0] / 160, rel=0.05)
    assert (np.median(sample.coverage) < 0.98) == (size[0] == 160)
    # registration checked against the strip itself: no drift
    assert sample.registration_drift_px < 0.1 and not sample.drift_exceeded
    assert state.last_counter == frame.counter and state.last_fresh is sample and state.stale_frames == 0


def test_partial_coverage_needs_radiometric_mixing(up_track):
    """Mixing temperatures instead of radiance mis-reads the 2 px strip by ~2 %: the
    correction must be done in the quantity the pixels average."""
    eq, trk = up_track
    frame = ps.render_thermal(eq, lambda s: np.full(s.shape, 48.0), seed=2,
                              settings=ThermalSettings(noise=False))
    cal = ps.calibration()
    good, _ = sample_temperature(frame, trk, cal, GEO, CFG)
    naive, _ = sample_temperature(frame, trk, cal, GEO, replace(CFG, mixing="temperature"))
    g = good.temp_c[good.valid] - 48.0
    b = naive.temp_c[naive.valid] - 48.0
    assert ps.rms(g) <= 0.1
    assert np.mean(b) > 0.3


def test_background_hotter_than_the_strip(up_track):
    eq, trk = up_track
    cool = lambda s: np.full(np.shape(s), 30.0)  # noqa: E731
    frame = ps.render_thermal(eq, cool, seed=3, scene=ps.ThermalScene(background_c=38.0))
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    assert sample.valid.mean() > 0.9
    assert ps.rms(temp_errors(sample, trk, cool)[sample.valid]) <= TARGET_K
    np.testing.assert_allclose(np.median(sample.background_c[sample.valid]), 38.0, atol=0.1)
    assert np.isfinite(sample.registration_drift_px) and sample.registration_drift_px < 0.1


def heated_background(trk, margin_mm: float, spread_mm: float, full_power_k: float = 15.0,
                      spots=()) -> np.ndarray:
    """Background warmed by the projector light that misses the strip (the lit stations'
    mask, 0.1 +- 0.2 L, with ``margin_mm`` each side; the strip's own footprint is its
    shadow), spread by ``spread_mm`` (heat in the backdrop) and scaled to ``full_power_k``
    under full light -- sim.scene.BackgroundHeating's model -- plus warm spots."""
    import cv2

    from labctl.mask import draw_mask

    rig = ps.rig()
    tr = ps.thermal_renderer()
    eq = ps.arch("up")
    xy = ps.truth_px(rig.visible, eq, trk.s)
    half_px = 0.5 * 0.6 * 40.0
    to_proj = lambda p: rig.projector.world_to_pixel(rig.visible.pixel_to_world(p))  # noqa: E731
    lit = np.zeros(rig.projector.shape, np.uint8)
    draw_mask(np.abs(trk.s - 0.1) < 0.2, xy, half_px + 40.0 * margin_mm, to_proj, lit)
    shadow = np.zeros_like(lit)
    draw_mask(np.ones(trk.n, bool), xy, half_px, to_proj, shadow)
    light = tr.projector_light(np.where(shadow > 0, 0, lit).astype(np.uint8))
    px_per_mm = 3.5
    halo = full_power_k * cv2.GaussianBlur(light, (0, 0), spread_mm * px_per_mm)
    return tr.background(ps.AMBIENT_C, spots) + halo


def test_background_heated_by_projector_light_and_warm_spots(up_track):
    """The background under the strip is warmer than ambient by a few K near the lit part
    and curved (warm spots): it is interpolated from the flanks, and where that is unsure
    (line and parabola disagree, flanks not smooth) the station is excluded."""
    eq, trk = up_track
    spots = (ThermalSpot(8.0, 1.5, 1.5, 5.0), ThermalSpot(30.0, -1.0, 1.2, 4.0))
    bg = heated_background(trk, margin_mm=0.25, spread_mm=1.0, spots=spots)
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=4, background_c=bg)
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    assert not sample.drift_exceeded and sample.valid.mean() > 0.4
    err = temp_errors(sample, trk)
    assert ps.rms(err[sample.valid]) <= TARGET_K
    assert np.abs(err[sample.valid]).max() <= 2 * TARGET_K
    flagged = (sample.station_flags & TH_BACKGROUND) != 0
    assert flagged.any()
    # a gentler halo (spread 2 mm) is interpolated without excluding anything
    bg = heated_background(trk, margin_mm=0.25, spread_mm=2.0)
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=5, background_c=bg)
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    assert not np.any(sample.station_flags & TH_BACKGROUND)
    assert ps.rms(temp_errors(sample, trk)[sample.valid]) <= TARGET_K


@pytest.mark.parametrize("margin_mm,spread_mm", [(0.1, 0.5), (0.25, 0.5), (0.5, 1.0), (1.0, 0.5)])
def test_tight_heated_halos_are_excluded_not_misread(up_track, margin_mm, spread_mm):
    eq, trk = up_track
    bg = heated_background(trk, margin_mm=margin_mm, spread_mm=spread_mm)
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=6, background_c=bg)
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    err = temp_errors(sample, trk)
    assert ps.rms(err[sample.valid]) <= TARGET_K
    assert np.abs(err[sample.valid]).max() <= 2 * TARGET_K


def test_hot_clamp_stations_are_excluded(up_track):
    eq, trk = up_track
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=5, scene=ps.ThermalScene(clamp_temp_c=60.0))
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    near = (sample.station_flags & TH_CLAMP) != 0
    assert near[:3].all() and near[-3:].all() and not sample.valid[near].any()
    err = temp_errors(sample, trk)
    assert ps.rms(err[sample.valid]) <= TARGET_K
    assert np.abs(err[sample.valid]).max() <= 1.0
    # without the exclusion the stations at the clamp would read far off
    loose, _ = sample_temperature(frame, trk, ps.calibration(), GEO, replace(CFG, clamp_exclusion_px=0.0,
                                                                             along_half_px=0.0))
    assert np.nanmax(np.abs(temp_errors(loose, trk)[:3])) > 1.0


# -- staleness --------------------------------------------------------------------------------


def test_flat_field_correction_freeze_and_repeated_frames_are_stale(up_track):
    eq, trk = up_track
    cal = ps.calibration()
    f1 = ps.render_thermal(eq, ps.bump_temperature, seed=6, counter=10)
    s1, st = sample_temperature(f1, trk, cal, GEO, CFG, None)
    assert s1.fresh and s1.valid.any()
    # the same frame again (repeated counter), then frozen frames during an FFC
    stale_frames = [f1,
                    ps.render_thermal(eq, ps.bump_temperature, seed=7, counter=11, frozen=True),
                    ps.render_thermal(eq, ps.bump_temperature, seed=8, counter=12, ffc=FfcState.IN_PROGRESS)]
    reasons = []
    for k, frame in enumerate(stale_frames, start=1):
        s, st = sample_temperature(frame, trk, cal, GEO, CFG, st)
        assert not s.fresh and not s.valid.any() and "stale" in s.flags
        assert np.all(s.station_flags & TH_STALE)
        np.testing.assert_array_equal(s.temp_c, s1.temp_c)  # the last fresh values, for display
        assert st.stale_frames == k and st.last_fresh is s1
        reasons.append(s.stale_reason)
    assert reasons == ["repeated-counter", "frozen", "ffc-in-progress"]
    # "imminent" is announced but the frame is fresh; then a new frame is used again
    f4 = ps.render_thermal(eq, ps.bump_temperature, seed=9, counter=13, ffc=FfcState.IMMINENT)
    s4, st = sample_temperature(f4, trk, cal, GEO, CFG, st)
    assert s4.fresh and "ffc-imminent" in s4.flags and st.stale_frames == 0 and st.last_fresh is s4
    assert ps.rms(temp_errors(s4, trk)[s4.valid]) <= TARGET_K


def test_no_track_gives_no_temperature(up_track):
    eq, trk = up_track
    lost = replace(trk, found=False, valid=np.zeros(trk.n, bool), flags=("lost",))
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=10)
    s, _ = sample_temperature(frame, lost, ps.calibration(), GEO, CFG)
    assert s.fresh and not s.valid.any() and "no-track" in s.flags
    with pytest.raises(ValueError, match="thermal frame shape"):
        sample_temperature(replace(frame, temp_c=np.zeros((480, 640), np.float32)), trk, ps.calibration(), GEO, CFG)


# -- registration -----------------------------------------------------------------------------


@pytest.mark.parametrize("du,dv,exceeded", [(0.0, 0.3, False), (0.0, -1.5, True), (2.0, 0.0, True),
                                            (0.0, 3.0, True)])
def test_registration_drift_is_measured_and_flagged(up_track, du, dv, exceeded):
    eq, trk = up_track
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=11)
    sample, _ = sample_temperature(frame, trk, shifted_thermal(ps.calibration(), du, dv), GEO, CFG)
    # the strip is found where it really is: (-du, -dv) from where the calibration expects it
    np.testing.assert_allclose(sample.drift_vector_px, [-du, -dv], atol=0.15)
    assert sample.drift_exceeded == exceeded
    if exceeded:
        assert not sample.valid.any() and "registration-drift" in sample.flags
        assert np.all(sample.station_flags & TH_DRIFT)
    else:
        assert sample.valid.mean() > 0.9


def test_registration_is_unchecked_without_contrast(up_track):
    eq, trk = up_track
    ambient = lambda s: np.full(np.shape(s), ps.AMBIENT_C)  # noqa: E731
    frame = ps.render_thermal(eq, ambient, seed=12)
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    assert "registration-unchecked" in sample.flags and math.isnan(sample.registration_drift_px)
    assert not sample.drift_exceeded and sample.valid.mean() > 0.9
    assert ps.rms(temp_errors(sample, trk, ambient)[sample.valid]) <= TARGET_K


# -- kbar -------------------------------------------------------------------------------------


def test_kbar_reconstruction_and_out_of_range(up_track):
    eq, trk = up_track
    curve = ps.calibration().kbar_curve
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=13)
    sample, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    rec = reconstruct_kbar(sample, curve)
    assert rec.fresh and not rec.out_of_range.any()
    np.testing.assert_array_equal(rec.valid, sample.valid)
    truth = curve.kbar(ps.bump_temperature(trk.s)).value
    slope = np.abs(curve.dkbar_dtemp(ps.bump_temperature(trk.s)).value)
    # the error is the temperature error through the curve's slope
    assert np.all(np.abs(rec.kbar_per_L - truth)[rec.valid] <= slope[rec.valid] * 3 * TARGET_K + 1e-9)
    # temperatures beyond the calibrated range (10..100 C): flagged, end value, invalid by default
    hot = replace(sample, temp_c=np.where(np.arange(trk.n) < 50, 120.0, sample.temp_c))
    rec = reconstruct_kbar(hot, curve)
    assert rec.out_of_range[:50].all() and not rec.out_of_range[50:].any()
    assert not rec.valid[:50].any()
    np.testing.assert_allclose(rec.kbar_per_L[:50], curve.kbar_at_max_temp_per_L)
    kept = reconstruct_kbar(hot, curve, ReconstructConfig(out_of_range="clamp"))
    np.testing.assert_array_equal(kept.valid[:50], sample.valid[:50])
    # unknown temperatures give NaN, stale samples give nothing valid
    unknown = replace(sample, temp_c=np.full(trk.n, np.nan))
    assert np.all(np.isnan(reconstruct_kbar(unknown, curve).kbar_per_L))
    stale = replace(sample, fresh=False)
    assert not reconstruct_kbar(stale, curve).valid.any()


# -- drawn frames: a straight band, exact expectations ----------------------------------------
#
# A flat strip at y = Y_MM seen by cameras without distortion: its band is a horizontal
# stripe of the thermal image, THERMAL_PX_PER_MM * band width wide. Each pixel reads the
# black-body temperature of its mean in-band radiance over its area (the camera model of
# the module docstring, without a PSF): the background's radiance at its centre plus the
# strip's excess integrated over the part of the pixel the band covers. For a band of
# uniform temperature over a background linear in radiance the sampling is exact whatever
# the band's sub-pixel position (module docstring), so the expectations are the drawn
# temperatures themselves, to the radiance table's linear interpolation (~1e-5 K) and the
# float32 pixels and radiance (~4e-6 K at 42 C): EXACT_K.

from labctl.calibration_files import CalibrationSet
from labctl.perception.thermal import TH_NARROW, TH_OUT_OF_FRAME, TH_TRACK
from labctl.track import Track

EXACT_K = 5e-5
THERMAL_PX_PER_MM = 3.5
Y_MM = 4.0
U0_PX = 12.25  # thermal u of world x = 0


def drawn_calibration(v_centre_px: float) -> CalibrationSet:
    """Visible 40 px/mm and thermal 3.5 px/mm, both frontal and without distortion; the
    strip's centreline (y = Y_MM) at thermal row v_centre_px."""
    visible = PlaneCamera(Homography(np.array([[40.0, 0.0, 100.0], [0.0, -40.0, 700.0], [0.0, 0.0, 1.0]])), 1920, 1080)
    s = THERMAL_PX_PER_MM
    thermal = PlaneCamera(Homography(np.array([[s, 0.0, U0_PX], [0.0, -s, v_centre_px + s * Y_MM], [0.0, 0.0, 1.0]])),
                          160, 120)
    return replace(ps.calibration(), visible=visible, thermal=thermal)


def drawn_track(calib: CalibrationSet, n: int = 101, valid: np.ndarray | None = None) -> Track:
    x = np.linspace(3.0, 36.5, n)
    xy = calib.visible.world_to_pixel(np.stack([x, np.full(n, Y_MM)], axis=1))
    return Track(s=x / GEO.length_mm - 0.5, xy_px=xy, tangent_rad=np.zeros(n),
                 valid=np.ones(n, bool) if valid is None else valid, width_px=0.6 * 40.0, quality=1.0)


def drawn_frame(v_band_px: float, width_px: float, strip_c, background_c: float = 24.0,
                radiance_slope_per_px: float = 0.0, mixing: str = "radiance", counter: int = 1):
    """A 160 x 120 frame (float32, C) of a horizontal band centred on row v_band_px,
    width_px wide, at strip_c (a number, or a function of u px), over a background of
    radiance L(background_c) + radiance_slope_per_px (v - 60) (``mixing="temperature"``:
    the same in temperature units, pixels mixing temperatures linearly)."""
    from labctl.frames import ThermalFrame

    band = (8.0, 14.0)
    to_level = (lambda x: band_radiance(x, band)) if mixing == "radiance" else (lambda x: np.asarray(x, float))
    from_level = (lambda x: radiance_temperature(x, band)) if mixing == "radiance" else (lambda x: x)
    u, v = np.meshgrid(np.arange(160.0), np.arange(120.0))
    bg_level = to_level(background_c) + radiance_slope_per_px * (v - 60.0)
    strip_level = to_level(strip_c(u) if callable(strip_c) else np.full(u.shape, strip_c))
    a = np.maximum(v - 0.5, v_band_px - 0.5 * width_px)
    b = np.minimum(v + 0.5, v_band_px + 0.5 * width_px)
    covered = np.maximum(b - a, 0.0)
    # the excess over the background, integrated over the covered part of the pixel
    bg_under = to_level(background_c) + radiance_slope_per_px * (0.5 * (a + b) - 60.0)  # at the covered part's middle
    level = bg_level + covered * (strip_level - bg_under)
    return ThermalFrame(temp_c=from_level(level).astype(np.float32), t_device_s=counter / 8.7, counter=counter,
                        ffc_state=FfcState.COMPLETE, frozen=False)


@pytest.mark.parametrize("v_centre", [60.0, 60.25, 60.5, 59.63])
@pytest.mark.parametrize("mixing", ["radiance", "temperature"])
def test_drawn_band_is_measured_exactly_at_any_sub_pixel_position(v_centre, mixing):
    cal = drawn_calibration(v_centre)
    cfg = replace(CFG, mixing=mixing)
    frame = drawn_frame(v_centre, 0.6 * THERMAL_PX_PER_MM, 41.3, 24.0, mixing=mixing)
    s, _ = sample_temperature(frame, drawn_track(cal), cal, GEO, cfg)
    assert s.valid.all() and s.station_flags.max() == 0
    np.testing.assert_allclose(s.temp_c, 41.3, rtol=0, atol=EXACT_K)
    np.testing.assert_allclose(s.background_c, 24.0, rtol=0, atol=EXACT_K)
    np.testing.assert_allclose(s.width_px, 0.6 * THERMAL_PX_PER_MM, rtol=1e-12)
    # on a straight band the drift is observable across it only: none drawn, none found
    assert "registration-unchecked" not in s.flags and abs(s.drift_vector_px[1]) <= 0.02


@pytest.mark.parametrize("model", ["quadratic", "linear"])
def test_drawn_band_over_a_background_gradient(model):
    """A background linear in radiance across the band (0.02 per px, ~1.2 K per px at
    24 C): exact for either background model."""
    cal = drawn_calibration(60.3)
    frame = drawn_frame(60.3, 0.6 * THERMAL_PX_PER_MM, 45.0, 24.0, radiance_slope_per_px=0.02)
    s, _ = sample_temperature(frame, drawn_track(cal), cal, GEO, replace(CFG, background_model=model))
    assert s.valid.all()
    np.testing.assert_allclose(s.temp_c, 45.0, rtol=0, atol=EXACT_K)
    # the background under the strip: L(24 C) + 0.02 (v - 60) at the band's row, 0.3 px below the middle row
    np.testing.assert_allclose(s.background_c, radiance_temperature(band_radiance(24.0) + 0.02 * 0.3), atol=EXACT_K)


def test_uniform_field_reads_its_temperature_everywhere():
    cal = drawn_calibration(60.0)
    frame = drawn_frame(60.0, 0.6 * THERMAL_PX_PER_MM, 31.5, 31.5)
    s, _ = sample_temperature(frame, drawn_track(cal), cal, GEO, CFG)
    assert s.valid.all()
    np.testing.assert_allclose(s.temp_c, 31.5, rtol=0, atol=EXACT_K)
    np.testing.assert_allclose(s.background_c, 31.5, rtol=0, atol=EXACT_K)
    assert "registration-unchecked" in s.flags and s.registration_stations == 0  # no contrast to register on


def test_a_step_along_the_strip_is_resolved_to_its_footprint():
    """The strip at 40 C left of u = 80 px and 30 C right of it: stations whose sample
    lines (+-along_half_px) and their bilinear neighbours stay on one side read that side's
    temperature exactly (the raw footprint: the second-order correction along the strip, whose
    stencil spans +-3 stations, is off)."""
    cal = drawn_calibration(60.2)
    frame = drawn_frame(60.2, 0.6 * THERMAL_PX_PER_MM, lambda u: np.where(u < 80.0, 40.0, 30.0))
    trk = drawn_track(cal)
    s, _ = sample_temperature(frame, trk, cal, GEO, replace(CFG, footprint_correction=False))
    u = cal.thermal.world_to_pixel(cal.visible.pixel_to_world(trk.xy_px))[:, 0]
    clear = CFG.along_half_px + 1.0
    left, right = u < 80.0 - 0.5 - clear, u > 80.0 - 0.5 + clear  # the step lies between columns 79 and 80
    assert left.sum() > 30 and right.sum() > 30
    np.testing.assert_allclose(s.temp_c[left], 40.0, rtol=0, atol=EXACT_K)
    np.testing.assert_allclose(s.temp_c[right], 30.0, rtol=0, atol=EXACT_K)
    between = ~(left | right)
    assert np.all((s.temp_c[between] >= 30.0 - EXACT_K) & (s.temp_c[between] <= 40.0 + EXACT_K))


def test_a_background_step_beside_the_strip_is_flagged_not_misread():
    """A warm object edge 4 px above the band (in the flanks): the background under the strip
    cannot be interpolated, so every station is invalid ("background")."""
    cal = drawn_calibration(60.0)
    frame = drawn_frame(60.0, 0.6 * THERMAL_PX_PER_MM, 40.0)
    img = frame.temp_c.copy()
    img[:56] += 3.0
    s, _ = sample_temperature(replace(frame, temp_c=img), drawn_track(cal), cal, GEO, CFG)
    assert np.all(s.station_flags & TH_BACKGROUND) and not s.valid.any()


def test_strip_narrower_than_a_pixel():
    """A 0.2 mm band (0.7 thermal px): measured exactly (the integral does not care), and
    flagged "narrow" (min_width_px 1: background-dominated pixels on a real camera)."""
    geo = replace(GEO, apparent_width_mm=0.2)
    cal = drawn_calibration(60.4)
    frame = drawn_frame(60.4, 0.2 * THERMAL_PX_PER_MM, 50.0)
    s, _ = sample_temperature(frame, drawn_track(cal), cal, geo, CFG)
    np.testing.assert_allclose(s.width_px, 0.7, rtol=1e-12)
    np.testing.assert_allclose(s.temp_c, 50.0, rtol=0, atol=EXACT_K)
    assert np.all(s.station_flags & TH_NARROW) and not s.valid.any()
    assert "registration-unchecked" in s.flags  # narrow stations do not take part


@pytest.mark.parametrize("dv,exceeded", [(0.4, False), (-0.3, False), (1.2, True)])
def test_drawn_registration_drift_of_a_known_shift(dv, exceeded):
    """The band drawn dv px below where the calibration puts it: the drift across the band
    is dv to 0.05 px (the centroid of pixel-integrated samples is biased by up to ~0.02 px
    with the band's sub-pixel phase), the along-band component (unobservable on a straight
    band) stays near 0; within the integration margin the temperatures stay exact."""
    cal = drawn_calibration(60.0)
    frame = drawn_frame(60.0 + dv, 0.6 * THERMAL_PX_PER_MM, 42.0)
    s, _ = sample_temperature(frame, drawn_track(cal), cal, GEO, CFG)
    assert s.registration_stations >= CFG.registration_min_stations
    assert abs(s.drift_vector_px[1] - dv) <= 0.05 and abs(s.drift_vector_px[0]) <= 0.05
    assert s.drift_exceeded == exceeded
    if exceeded:
        assert not s.valid.any() and np.all(s.station_flags & TH_DRIFT)
    else:
        assert s.valid.all()
        np.testing.assert_allclose(s.temp_c, 42.0, rtol=0, atol=EXACT_K)


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("mixing", ["radiance", "temperature"])
def test_non_finite_pixels_invalidate_the_stations_that_see_them(bad, mixing):
    """A non-finite pixel under the strip and one in a flank: the stations whose samples
    reach them are invalid; every other station reads what it reads without them."""
    cal = drawn_calibration(60.0)
    cfg = replace(CFG, mixing=mixing)
    frame = drawn_frame(60.0, 0.6 * THERMAL_PX_PER_MM, 42.0, mixing=mixing)
    trk = drawn_track(cal)
    clean, _ = sample_temperature(frame, trk, cal, GEO, cfg)
    img = frame.temp_c.copy()
    img[60, 50] = bad  # under the strip
    img[57, 110] = bad  # in the upper flank
    s, _ = sample_temperature(replace(frame, temp_c=img), trk, cal, GEO, cfg)
    u = cal.thermal.world_to_pixel(cal.visible.pixel_to_world(trk.xy_px))[:, 0]
    for col in (50, 110):
        assert not s.valid[np.argmin(np.abs(u - col))]
    far = (np.abs(u - 50) > CFG.along_half_px + 1.0) & (np.abs(u - 110) > CFG.along_half_px + 1.0)
    np.testing.assert_array_equal(s.temp_c[far], clean.temp_c[far])
    assert s.valid[far].all() and np.all(s.valid <= far)


def test_invalid_track_stations_and_the_frame_edge():
    """Invalid track stations are "track" exactly where the track says; a band whose flanks
    leave the frame (the strip 3 px from the top row) is "out-of-frame" with no temperature."""
    cal = drawn_calibration(60.0)
    valid = np.ones(101, bool)
    valid[[0, 7, 50, 51]] = False
    frame = drawn_frame(60.0, 0.6 * THERMAL_PX_PER_MM, 42.0)
    s, _ = sample_temperature(frame, drawn_track(cal, valid=valid), cal, GEO, CFG)
    np.testing.assert_array_equal((s.station_flags & TH_TRACK) != 0, ~valid)
    np.testing.assert_array_equal(s.valid, valid)
    edge = drawn_calibration(3.0)
    s, _ = sample_temperature(drawn_frame(3.0, 0.6 * THERMAL_PX_PER_MM, 42.0), drawn_track(edge), edge, GEO, CFG)
    assert np.all(s.station_flags & TH_OUT_OF_FRAME) and np.isnan(s.temp_c).all() and not s.valid.any()


# -- rendered frames: shapes, settings, sizes, failure paths ----------------------------------


@pytest.fixture(scope="module")
def tracks():
    out = {}
    for kind in ("up", "down", "midsnap"):
        eq = ps.arch(kind)
        trk = track(ps.render_visible(ps.stations_mm(eq), seed=3), None, GEO, ps.rig().visible)
        assert trk.found
        out[kind] = (eq, trk)
    return out


def rendered_error_k(sample, trk) -> float:
    """RMS error of T over the valid stations at least 2 thermal px wide (the target's set), K."""
    ok = sample.valid & (sample.width_px >= 2.0)
    assert ok.mean() > 0.4
    return ps.rms(temp_errors(sample, trk)[ok])


@pytest.mark.parametrize("kind", ["up", "down", "midsnap"])
def test_rendered_shapes(tracks, kind):
    eq, trk = tracks[kind]
    s, _ = sample_temperature(ps.render_thermal(eq, ps.bump_temperature, seed=22), trk, ps.calibration(), GEO, CFG)
    assert s.valid.mean() > 0.8 and "registration-unchecked" not in s.flags and s.registration_drift_px < 0.1
    assert rendered_error_k(s, trk) <= TARGET_K


@pytest.mark.parametrize("cfg", [
    ThermalConfig(background_model="linear"),
    ThermalConfig(step_px=0.25),
    ThermalConfig(step_px=1.0, lines=1),
    ThermalConfig(lines=5, along_half_px=2.0),
    ThermalConfig(psf_sigma_px=0.0, integrate_margin_px=1.5),
    ThermalConfig(max_background_error_k=0.05, min_coverage=0.6, clamp_exclusion_px=8.0),
])
def test_settings_keep_the_temperature_target(tracks, cfg):
    eq, trk = tracks["up"]
    s, _ = sample_temperature(ps.render_thermal(eq, ps.bump_temperature, seed=21), trk, ps.calibration(), GEO, cfg)
    assert rendered_error_k(s, trk) <= TARGET_K and s.registration_drift_px < 0.1


def test_registration_needs_its_stations(tracks):
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=21)
    cfg = ThermalConfig(registration_stride=1, registration_min_stations=400)  # more than there are
    s, _ = sample_temperature(frame, trk, ps.calibration(), GEO, cfg)
    assert "registration-unchecked" in s.flags and math.isnan(s.registration_drift_px) and s.valid.mean() > 0.8


def test_registration_window_narrower_than_half_a_step(tracks):
    """integrate_margin_px + background_px beyond a sub-pixel band's half width under half a
    sample step: the registration has no window, and the check is skipped."""
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=21)
    thin = replace(GEO, apparent_width_mm=0.05)
    loose = ThermalConfig(integrate_margin_px=0.1, background_px=0.1, step_px=1.0, min_width_px=0.0,
                          min_coverage=0.0, registration_min_contrast_k=0.01)
    s, _ = sample_temperature(frame, trk, ps.calibration(), thin, loose)
    assert "registration-unchecked" in s.flags and s.registration_stations == 0


@pytest.mark.parametrize("du,dv,leaves", [(0.0, 58.0, "part"), (0.0, -52.0, "part"), (15.0, 0.0, "part"),
                                           (0.0, -300.0, "all")])
def test_strip_leaving_the_frame(tracks, du, dv, leaves):
    """The strip lies at u 15 .. 150, v 50 .. 60 of the 160 x 120 frame: moved by (du, dv)
    its stations beyond the frame are "out-of-frame" without a temperature; the others keep
    theirs (the drift check sees the move: every station is then invalid)."""
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=21)
    s, _ = sample_temperature(frame, trk, shifted_thermal(ps.calibration(), du, dv), GEO, CFG)
    out = (s.station_flags & TH_OUT_OF_FRAME) != 0
    assert {"part": out.any() and not out.all(), "all": out.all()}[leaves]
    assert np.isnan(s.temp_c[out]).all() and not s.valid[out].any()


def test_large_thermal_frame(tracks):
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=23, thermal_size=(640, 480))
    s, _ = sample_temperature(frame, trk, ps.calibration(thermal_size=(640, 480)), GEO, CFG)
    assert s.valid.mean() > 0.9 and rendered_error_k(s, trk) <= TARGET_K


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_non_finite_stations_give_no_track(tracks):
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=21)
    xy = trk.xy_px.copy()
    xy[7] = np.inf
    s, _ = sample_temperature(frame, replace(trk, xy_px=xy, world_mm=None), ps.calibration(), GEO, CFG)
    assert "no-track" in s.flags and not s.valid.any() and np.all(s.station_flags & TH_TRACK)


def test_frames_of_other_dtypes_and_read_only_frames(tracks):
    eq, trk = tracks["up"]
    frame = ps.render_thermal(eq, ps.bump_temperature, seed=21)
    ref, _ = sample_temperature(frame, trk, ps.calibration(), GEO, CFG)
    ro = frame.temp_c.copy()
    ro.setflags(write=False)
    for img in (frame.temp_c.astype(np.float64), ro):
        s, _ = sample_temperature(replace(frame, temp_c=img), trk, ps.calibration(), GEO, CFG)
        np.testing.assert_array_equal(s.temp_c, ref.temp_c)
        np.testing.assert_array_equal(s.station_flags, ref.station_flags)


def test_temperatures_beyond_the_radiance_table_are_clamped_not_invalid():
    """Pixels colder than -60 C or hotter than 600 C read as the table's ends: a strip drawn
    at 700 C reads 600 C."""
    cal = drawn_calibration(60.0)
    frame = drawn_frame(60.0, 0.6 * THERMAL_PX_PER_MM, 42.0)
    img = frame.temp_c.copy()
    img[img > 24.5] = 700.0
    s, _ = sample_temperature(replace(frame, temp_c=img), drawn_track(cal), cal, GEO, CFG)
    assert np.nanmax(s.temp_c) <= 600.0 + EXACT_K


def test_sampling_error_does_not_depend_on_the_arch_state():
    """The same temperature along the strip, sampled on an up-state arch under mode-1
    stimulation and on its down-state partner (the point reflection through the centre: the
    down state under the same antisymmetric pattern), exact tracks, no noise. The sampling
    error differs between the two shapes only by the pixel grid's phase under the ~2 px band
    (per station up to ~0.2 K), never as a bias: means over 10 stations (2 mm) agree within
    0.05 K and over either half within 0.02 K (the closed loop on mode 1 had raised a
    suspected state bias of 0.04-0.14 K over half the strip; docs/perception.md)."""
    from labctl.track import Track

    eq = ps.arch("midsnap")
    span = ps.L_MM * (1.0 - ps.EPS)

    def up(s):
        return ps.world_mm(eq, s)

    def down(s):
        p = ps.world_mm(eq, -np.asarray(s))
        return np.stack([span - p[:, 0], -p[:, 1]], axis=1)

    def temp(s):  # a mode-1-like pattern: the right half 30 K above the left, a 1.2 mm step
        return ps.AMBIENT_C + 15.0 * (1.0 + np.tanh((np.asarray(s) + 0.05) / 0.03))

    renderer = ps.thermal_renderer(settings=ThermalSettings(noise=False))
    calib = ps.calibration()
    s = np.linspace(-0.5, 0.5, 201)
    s_draw = np.linspace(-0.5, 0.5, 401)
    errors = []
    for shape in (up, down):
        img = renderer.render(shape(s_draw), temp(s_draw), ps.AMBIENT_C, None)
        frame = ThermalFrame(temp_c=img, t_device_s=1.0, counter=1, ffc_state=FfcState.COMPLETE, frozen=False)
        world = shape(s)
        px = calib.visible.world_to_pixel(world)
        d = np.gradient(px, axis=0)
        trk = Track(s=s, xy_px=px, tangent_rad=np.arctan2(d[:, 1], d[:, 0]), valid=np.ones(s.size, bool),
                    width_px=24.0, quality=1.0, world_mm=world)
        sample, _ = sample_temperature(frame, trk, calib, GEO, CFG, None)
        assert sample.valid.sum() >= 0.9 * s.size
        errors.append(np.where(sample.valid, sample.temp_c - temp(s), np.nan))
    assert np.array_equal(np.isnan(errors[0]), np.isnan(errors[1]))
    diff = (errors[1] - errors[0])[~np.isnan(errors[0])]
    runs = np.convolve(diff, np.ones(10) / 10, mode="valid")
    assert np.abs(runs).max() <= 0.05
    half = s[~np.isnan(errors[0])] < 0
    assert abs(diff[half].mean()) <= 0.02 and abs(diff[~half].mean()) <= 0.02


def test_footprint_correction_reads_the_fall_into_the_clamps():
    """The strip's temperature falls by ~20 K over its last ~1.5 mm into a clamp at ambient
    (as the closed loop holds it: a decay length of 0.5 mm at each end, a 1.2 mm step in the
    middle), on a mode-1 arch, exact track, no noise. The raw sample averages T over the
    footprint along the strip and reads low where T bends (sigma^2 T'' / 2: 0.2-0.5 K at
    the outermost measured stations); the correction (footprint_correction) brings the
    outermost six measured stations at each end within 0.15 K RMS and the whole strip within
    0.05 K RMS (measured: 0.038 K; 0.074 K without)."""
    from labctl.track import Track

    eq = ps.arch("midsnap")

    def temp(s):
        s = np.asarray(s)
        core = ps.AMBIENT_C + 13.0 + 10.0 * np.tanh((s + 0.05) / 0.03)
        return ps.AMBIENT_C + (core - ps.AMBIENT_C) * (1.0 - np.exp(-np.clip(0.5 - np.abs(s), 0.0, None) / 0.0125))

    renderer = ps.thermal_renderer(settings=ThermalSettings(noise=False))
    calib = ps.calibration()
    s = np.linspace(-0.5, 0.5, 201)
    s_draw = np.linspace(-0.5, 0.5, 801)
    img = renderer.render(ps.world_mm(eq, s_draw), temp(s_draw), ps.AMBIENT_C, None)
    frame = ThermalFrame(temp_c=img, t_device_s=1.0, counter=1, ffc_state=FfcState.COMPLETE, frozen=False)
    world = ps.world_mm(eq, s)
    px = calib.visible.world_to_pixel(world)
    d = np.gradient(px, axis=0)
    trk = Track(s=s, xy_px=px, tangent_rad=np.arctan2(d[:, 1], d[:, 0]), valid=np.ones(s.size, bool),
                width_px=24.0, quality=1.0, world_mm=world)
    out = {}
    for on in (False, True):
        sample, _ = sample_temperature(frame, trk, calib, GEO, replace(CFG, footprint_correction=on), None)
        idx = np.flatnonzero(sample.valid)
        assert idx.size >= 0.9 * s.size
        err = sample.temp_c[idx] - temp(s[idx])
        ends = np.concatenate([err[:6], err[-6:]])
        out[on] = (ps.rms(ends), ps.rms(err))
    assert out[False][0] > 0.15  # without it the ends read low (measured 0.18 K RMS; with it 0.09 K)
    assert out[True][0] <= 0.15 and out[True][1] <= 0.05


def test_footprint_correction_fills_from_the_nearest_full_stencil():
    """A station without its own T'' stencil (next to a gap or an end of the measured run)
    takes the T'' of the nearest station within the stencil that has one (right before left
    at equal distance); stations not ok are left alone. On a cubic T(x) along a straight
    strip, with equal spacing, the three-point second difference is exact, so the
    reference is the analytic T'' = 18 x at that nearest station (the rule applied here by a
    plain loop over the stations)."""
    n, m = 31, FOOTPRINT_STENCIL
    x = 0.1 * np.arange(n)  # mm
    world = np.stack([x, np.zeros(n)], axis=1)
    jac = np.broadcast_to(10.0 * np.eye(2), (n, 2, 2))  # 10 px per mm
    temp = 20.0 + 3.0 * x ** 3
    ok = np.ones(n, dtype=bool)
    ok[15] = False  # a gap: stations 12 .. 18 lack a full stencil
    ok[6] = False  # station 9 lacks one, and both 8 and 10 have one: the right one is taken
    along, weights = np.array([-1.0, 0.0, 1.0]), np.array([0.25, 0.5, 0.25])
    got = footprint_correction(temp, ok, world, jac, along, weights, 0.5)
    var_mm2 = footprint_variance_px2(along, weights, 0.5) / 100.0
    full = [m <= i < n - m and ok[i - m] and ok[i] and ok[i + m] for i in range(n)]
    for j in range(n):
        if not ok[j]:
            assert got[j] == temp[j]
            continue
        src = next((j + d for k in range(m + 1) for d in ((k, -k) if k else (0,))
                    if 0 <= j + d < n and full[j + d]), None)
        if src is None:  # no T'' within the stencil: unchanged (station 0 here)
            assert got[j] == temp[j]
        else:
            assert got[j] == pytest.approx(temp[j] - 0.5 * var_mm2 * 18.0 * x[src], abs=1e-9)
    assert got[0] == temp[0] and got[9] != pytest.approx(temp[9] - 0.5 * var_mm2 * 18.0 * x[8], abs=1e-6)
