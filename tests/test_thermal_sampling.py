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
from labctl.frames import FfcState
from labctl.geometry import Homography, PlaneCamera
from labctl.perception import ReconstructConfig, ThermalConfig, reconstruct_kbar, sample_temperature, track
from labctl.perception.thermal import (
    TH_BACKGROUND,
    TH_CLAMP,
    TH_DRIFT,
    TH_STALE,
    band_radiance,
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
