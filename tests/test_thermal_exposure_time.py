"""The thermal frame sampled on the visible track at the thermal exposure's time
(labctl.pipeline.track_at, PipelineState.visible_tracks; labctl.frames, "Exposure time").

An arch that moves between two visible frames is seen by a thermal frame exposed between
them: on the later visible track the registration check reads the motion as drift; on the
track interpolated to the thermal exposure it does not, and a real misregistration (a
shifted thermal camera) is still caught.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

import perception_scenes as ps
from labctl.frames import ThermalFrame, VisibleFrame, exposure_time_s
from labctl.geometry import Homography, PlaneCamera
from labctl.perception import ThermalConfig, sample_temperature, track
from labctl.pipeline import TRACK_HISTORY, TRACK_TIME_TOLERANCE_S, remember_track, track_at

GEO = ps.geometry()
CFG = ThermalConfig()
T_A_S, T_B_S = 10.0, 10.111  # two visible exposures one loop period apart
LAM = 0.4  # the thermal exposure, as a fraction of the way from A to B


def shifted_thermal(calib, du_px: float, dv_px: float):
    """The calibration with its thermal camera moved by (du, dv) px (a bumped camera)."""
    cam = calib.thermal
    shift = Homography(np.array([[1.0, 0.0, du_px], [0.0, 1.0, dv_px], [0.0, 0.0, 1.0]]))
    return replace(calib, thermal=PlaneCamera(shift @ cam.homography, cam.width_px, cam.height_px, cam.distortion))


@pytest.fixture(scope="module")
def moving_arch():
    """Visible tracks of the up arch (A) and of the arch half way through mode 1's
    transition (B: its stations up to 2.4 mm from A's), and a thermal frame of the blend at LAM."""
    a, b = ps.arch("up"), ps.arch("midsnap")
    cal = ps.calibration()
    tr_a = track(ps.render_visible(ps.stations_mm(a), seed=1), None, GEO, cal.visible)
    tr_b = track(ps.render_visible(ps.stations_mm(b), seed=2), None, GEO, cal.visible)
    assert tr_a.found and tr_b.found and tr_a.valid.all() and tr_b.valid.all()
    s = np.linspace(-0.5, 0.5, 401)
    img = ps.thermal_renderer().render(ps.blend_mm(a, b, LAM), ps.bump_temperature(s),
                                       ps.thermal_renderer().background(ps.AMBIENT_C, ()), np.random.default_rng(5))
    frame = ThermalFrame(img.astype(np.float32), t_device_s=T_A_S + LAM * (T_B_S - T_A_S), counter=1)
    moved_mm = float(np.max(np.hypot(*(ps.stations_mm(a) - ps.stations_mm(b)).T)))
    return cal, tr_a, tr_b, frame, moved_mm


def test_a_moving_arch_is_not_registration_drift(moving_arch):
    cal, tr_a, tr_b, frame, moved_mm = moving_arch
    assert moved_mm > 0.8  # the motion between the visible frames (mm; a thermal px is 0.29 mm)
    # on the newest visible track the motion looks like drift: every station invalid
    stale_pairing, _ = sample_temperature(frame, tr_b, cal, GEO, CFG)
    assert stale_pairing.drift_exceeded and not stale_pairing.valid.any()
    # on the track at the thermal exposure's time: no drift, temperatures within target
    history = remember_track(remember_track((), T_A_S, tr_a), T_B_S, tr_b)
    tr = track_at(history, float(frame.t_device_s))
    sample, _ = sample_temperature(frame, tr, cal, GEO, CFG)
    assert not sample.drift_exceeded and sample.registration_drift_px < 0.3
    assert sample.valid.mean() > 0.9
    err = sample.temp_c[sample.valid] - ps.bump_temperature(tr.s[sample.valid])
    assert ps.rms(err) <= 0.3  # perception's target (K RMS, test_thermal_sampling)


@pytest.mark.parametrize("du,dv", [(0.0, -1.5), (2.0, 0.0)])
def test_real_drift_is_still_caught_on_the_interpolated_track(moving_arch, du, dv):
    cal, tr_a, tr_b, frame, _ = moving_arch
    history = remember_track(remember_track((), T_A_S, tr_a), T_B_S, tr_b)
    tr = track_at(history, float(frame.t_device_s))
    sample, _ = sample_temperature(frame, tr, shifted_thermal(cal, du, dv), GEO, CFG)
    assert sample.drift_exceeded and not sample.valid.any() and "registration-drift" in sample.flags
    np.testing.assert_allclose(sample.drift_vector_px, [-du, -dv], atol=0.2)


# -- the history and the interpolation ----------------------------------------------------


def _moving_track(t_s: float, valid=None):
    """A straight track translating at (1, -2) px/s and (0.1, 0.05) mm/s, turning 0.1 rad/s
    through the +-pi cut of the tangent angle at t = 1.05 s."""
    s = np.linspace(-0.5, 0.5, 11)
    xy = np.stack([100.0 + 50.0 * s, 200.0 + 0.0 * s], axis=1) + t_s * np.array([1.0, -2.0])
    world = np.stack([20.0 + 40.0 * s, 0.0 * s], axis=1) + t_s * np.array([0.1, 0.05])
    from labctl.track import Track

    tangent = np.angle(np.exp(1j * (math.pi - 0.005 + 0.1 * (t_s - 1.0))))  # wrapped to (-pi, pi]
    return Track(s, xy, np.full(s.size, tangent), np.ones(s.size, bool) if valid is None else valid,
                 20.0 + t_s, 1.0 - 0.01 * t_s, world_mm=world, half_width_px=np.full(s.size, 10.0 + t_s))


def test_track_at_is_exact_for_uniform_motion_and_holds_the_ends():
    history = ()
    for t in (1.0, 1.1, 1.2):
        history = remember_track(history, t, _moving_track(t))
    for t in (1.0, 1.03, 1.15, 1.2):
        got, want = track_at(history, t), _moving_track(t)
        np.testing.assert_allclose(got.xy_px, want.xy_px, atol=1e-12)
        np.testing.assert_allclose(got.world_mm, want.world_mm, atol=1e-12)
        np.testing.assert_allclose(got.half_width_px, want.half_width_px, atol=1e-12)
        np.testing.assert_allclose(got.width_px, want.width_px, atol=1e-12)
        # the tangent angle the shorter way round, across the +-pi cut
        np.testing.assert_allclose(np.exp(1j * got.tangent_rad), np.exp(1j * want.tangent_rad), atol=1e-12)
    # beyond the ends: the nearest track, unchanged
    assert track_at(history, 0.9) is history[0][1]
    assert track_at(history, 1.3) is history[-1][1]
    # stamps that are not on one clock (or not finite): the newest track
    assert track_at(history, 1.0 - TRACK_TIME_TOLERANCE_S - 0.01) is history[-1][1]
    assert track_at(history, math.nan) is history[-1][1]


def test_track_at_validity_and_the_history_bookkeeping():
    half = np.ones(11, bool)
    half[:5] = False
    history = remember_track(remember_track((), 1.0, _moving_track(1.0)), 1.1, _moving_track(1.1, half))
    got = track_at(history, 1.05)
    assert np.array_equal(got.valid, half) and got.quality == pytest.approx(1.0 - 0.011)
    # a lost track next to a found one: the nearer of the two
    lost = replace(_moving_track(1.2), found=False)
    h2 = remember_track(history, 1.2, lost)
    assert track_at(h2, 1.13) is h2[1][1] and track_at(h2, 1.17) is lost
    # the same exposure again replaces the newest entry; the history keeps TRACK_HISTORY
    again = remember_track(h2, 1.2, _moving_track(1.2))
    assert len(again) == 3 and again[-1][1].found
    long = ()
    for k in range(TRACK_HISTORY + 3):
        long = remember_track(long, 0.1 * k, _moving_track(0.1 * k))
    assert len(long) == TRACK_HISTORY and long[-1][0] == pytest.approx(0.1 * (TRACK_HISTORY + 2))
    # a device clock that went back starts again
    assert len(remember_track(long, 0.0, _moving_track(0.0))) == 1


def test_exposure_time_is_the_stamp_plus_the_stated_offset():
    frame = VisibleFrame(np.zeros((2, 2), np.uint8), t_device_s=3.0, counter=1)
    assert exposure_time_s(frame, 0.005) == pytest.approx(3.005)
    assert exposure_time_s(frame, -0.05) == pytest.approx(2.95)


def test_the_simulated_cameras_state_half_an_exposure():
    from sim.devices import SimRig
    from sim.scene import default_scene

    scene = default_scene()
    rig = SimRig(scene)
    try:
        vis, th = scene.visible, scene.thermal
        assert rig.visible.exposure_offset_s == pytest.approx(0.5 * vis.settings.exposure_fraction / vis.fps)
        assert rig.thermal.exposure_offset_s == pytest.approx(0.5 * th.settings.exposure_fraction / th.fps)
    finally:
        rig.close()
