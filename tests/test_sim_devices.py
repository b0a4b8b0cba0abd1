"""Simulated devices (sim.devices, sim.faults): protocols, timing, laziness, FFC, projector, faults,
determinism, and frames against the ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labctl.devices import Projector, ThermalCamera, VisibleCamera
from labctl.errors import DeviceError, DeviceTimeout
from labctl.frames import FfcState
from sim.devices import SimRig, ideal_calibration
from sim.faults import Fault
from sim.render_thermal import band_radiance
from sim.scene import scene_from_mapping

ROOT = Path(__file__).resolve().parents[1]
FLAT = {"gradient_x": 0.0, "gradient_y": 0.0, "vignetting": 0.0, "texture_rms": 0.0}


def _rig(data=None, **kw) -> SimRig:
    return SimRig(scene_from_mapping(data or {}, "test.yaml"), **kw)


def _headless(extra=None) -> dict:
    data = {"visible": {"render": False}, "thermal": {"render": False}}
    for k, v in (extra or {}).items():
        data.setdefault(k, {}).update(v)
    return data


def test_devices_implement_the_protocols_and_the_default_scene_file_loads():
    rig = SimRig.from_scene_file(ROOT / "examples" / "scenes" / "theory_only.yaml")
    assert isinstance(rig.visible, VisibleCamera)
    assert isinstance(rig.thermal, ThermalCamera)
    assert isinstance(rig.projector, Projector)
    assert rig.visible.size_px == (1920, 1080) and rig.thermal.size_px == (160, 120)
    assert rig.projector.size_px == (1920, 1080)
    frame = rig.visible.latest(1.0)
    assert frame.image.shape == (0, 0)  # rendering off: timestamps and counters only
    rig.close()
    with pytest.raises(DeviceError, match="closed"):
        rig.visible.latest(0.1)


def test_frame_timing_counters_and_unused_frames():
    rig = _rig(_headless())
    vis, th = rig.visible, rig.thermal
    # nothing before the first frame: latest waits on the clock (exposure 10 ms + latency 5 ms)
    f0 = vis.latest(0.5)
    assert f0.counter == 0 and f0.t_device_s == 0.0
    assert rig.clock.now_s() == pytest.approx(0.015)
    assert f0.t_host_s == pytest.approx(0.015)
    rig.clock.sleep_until(1.0)
    f = vis.latest(0.1)
    # frame k is available at k / 50 + 0.01 + 0.005: the newest by t = 1.0 is k = 49
    assert f.counter == 49 and f.t_device_s == pytest.approx(0.98)
    assert vis.unused_frames == 48  # 50 delivered, 2 returned
    assert vis.latest(0.1) is f and vis.unused_frames == 48  # same frame again: not counted twice
    t = th.latest(0.1)
    # 8.7 Hz, exposure 0.1 / 8.7, latency 30 ms
    k = int((1.0 - 0.1 / 8.7 - 0.03) * 8.7)
    assert t.counter == k and t.t_device_s == pytest.approx(k / 8.7)
    assert t.ffc_state is FfcState.COMPLETE and not t.frozen
    rig.clock.sleep_until(2.0)
    assert vis.unused_frames == 100 - 2  # frames 0..99 delivered by t = 2.0


def test_latest_times_out_before_a_first_frame():
    rig = _rig(_headless({"visible": {"phase_s": 1.0}}))
    with pytest.raises(DeviceTimeout):
        rig.visible.latest(0.2)
    assert rig.clock.now_s() == pytest.approx(0.2)
    assert rig.visible.latest(1.0).counter == 0  # the first frame at 1.0 + 15 ms
    assert rig.clock.now_s() == pytest.approx(1.015)


def test_frames_are_rendered_lazily():
    rig = _rig({"thermal": {"render": False}})
    rig.clock.sleep_until(2.0)
    frame = rig.visible.latest(0.1)
    rendered = [s for s in rig.visible._history if s.frame is not None]
    assert len(rendered) == 1 and rendered[0].counter == frame.counter
    assert frame.image.shape == (1080, 1920) and frame.image.dtype == np.uint8
    assert not frame.image.flags.writeable
    # high-rate recording: the frames since a counter, rendered on demand, oldest first
    since = rig.visible.frames_since(frame.counter - 4)
    assert [f.counter for f in since] == list(range(frame.counter - 3, frame.counter + 1))
    assert since[-1] is frame


def test_visible_centreline_agrees_with_the_projected_truth():
    """Noise off, flat lighting, mono16: per image column the coverage-weighted centre across
    the strip (backdrop minus frame, the backdrop from render_expected without the strip)
    lands on the true centreline (dense stations projected through the true camera)."""
    rig = _rig({"visible": {"rendering": {"noise": False, "dtype": "uint16", **FLAT}}, "thermal": {"render": False}})
    rig.clock.sleep_until(0.5)
    frame = rig.visible.latest(0.1)
    base = rig.visible.renderer.render_expected(None)
    signal = base - frame.image.astype(np.float64)
    dense = np.linspace(-0.5, 0.5, 8001)
    truth_px = rig.optics.visible.world_to_pixel(rig.world.positions_mm(dense))
    cam_u = truth_px[:, 0]
    assert np.all(np.diff(cam_u) > 0)
    errors = []
    for u in range(int(cam_u[0]) + 120, int(cam_u[-1]) - 120, 7):  # clear of the clamps
        v_true = np.interp(u, cam_u, truth_px[:, 1])
        rows = np.arange(int(v_true) - 25, int(v_true) + 26)
        w = signal[rows, u]
        errors.append(float(w @ rows / w.sum()) - v_true)
    errors = np.array(errors)
    assert errors.size > 150
    assert np.sqrt(np.mean(errors ** 2)) < 0.01 and np.max(np.abs(errors)) < 0.03
    # the frame's own truth is the same state
    tr = rig.visible.truth_for(frame)
    np.testing.assert_allclose(tr.px["visible"].xy_px, rig.optics.visible.world_to_pixel(tr.xy_mm))


def test_thermal_frame_agrees_with_the_true_temperature_and_position():
    """Strip at a known uniform temperature (noise and blur off): per column, the radiance
    excess over the background integrates to (L(T_strip) - L(T_bg)) x the band's pixel
    height, and its centre is on the true centreline."""
    rig = _rig({"visible": {"render": False}, "heat": {"initial_temp_c": 60.0, "clamp_temp_c": 60.0,
                                                         "ambient_c": 60.0},
                "thermal": {"rendering": {"noise": False, "psf_sigma_px": 0.0}, "spots": [],
                            "background_heating": {"gain_k_per_w_m2": 0.0}}})
    rig.clock.sleep_until(0.3)
    f = rig.thermal.latest(0.1)
    # everything at 60 C: the frame is uniform 60 C
    np.testing.assert_allclose(f.temp_c, 60.0, atol=1e-3)
    # warm clamps: the strip stays ~uniform and still (cold clamps would bend its ends as they
    # cool, and the frame's motion smear would then lag the end-of-exposure truth)
    rig2 = _rig({"visible": {"render": False}, "heat": {"initial_temp_c": 60.0, "clamp_temp_c": 60.0},
                 "thermal": {"rendering": {"noise": False, "psf_sigma_px": 0.0}, "spots": [],
                             "background_heating": {"gain_k_per_w_m2": 0.0}}})
    rig2.clock.sleep_until(0.3)
    f2 = rig2.thermal.latest(0.1)
    tr = rig2.thermal.truth_for(f2)
    middle = np.abs(tr.s) < 0.3
    assert np.ptp(tr.temp_c[middle]) < 0.05  # uniform away from the clamps
    t_strip = float(tr.temp_c[middle].mean())
    excess = band_radiance(f2.temp_c) - band_radiance(22.0)
    px = rig2.optics.thermal.world_to_pixel(rig2.world.positions_mm(np.linspace(-0.3, 0.3, 2001)))
    centre_err, height = [], []
    for u in range(int(px[0, 0]) + 2, int(px[-1, 0]) - 2):
        v = np.interp(u, px[:, 0], px[:, 1])
        rows = np.arange(int(v) - 4, int(v) + 6)
        w = excess[rows, u]
        centre_err.append(float(w @ rows / w.sum()) - v)
        height.append(w.sum() / (band_radiance(t_strip) - band_radiance(22.0)))
    assert np.max(np.abs(centre_err)) < 0.05
    hw = tr.px["thermal"].half_width_px[middle]
    assert np.median(height) == pytest.approx(2.0 * np.median(hw), rel=0.02)


def test_ffc_freezes_repeat_counter_and_image_with_flags():
    rig = _rig({"visible": {"render": False},
                "thermal": {"ffc": {"times_s": [2.0], "period_s": None, "duration_s": 1.5, "imminent_s": 1.0}}})
    th = rig.thermal
    seen = []
    for t in np.arange(0.2, 5.0, 1.0 / 8.7):
        rig.clock.sleep_until(t)
        f = th.latest(0.1)
        if not seen or seen[-1].t_device_s != f.t_device_s:
            seen.append(f)
    by_state = {s: [f for f in seen if f.ffc_state is s] for s in FfcState}
    assert by_state[FfcState.IMMINENT] and by_state[FfcState.IN_PROGRESS]
    for f in seen:
        start = f.t_device_s
        if start < 1.0 or start >= 3.5:
            assert f.ffc_state is FfcState.COMPLETE and not f.frozen
        elif start < 2.0:
            assert f.ffc_state is FfcState.IMMINENT and not f.frozen
        else:
            assert f.ffc_state is FfcState.IN_PROGRESS and f.frozen
    frozen = by_state[FfcState.IN_PROGRESS]
    last_live = max((f for f in seen if f.t_device_s < 2.0), key=lambda f: f.t_device_s)
    for f in frozen:
        assert f.counter == last_live.counter  # repeated counter
        assert np.array_equal(f.temp_c, last_live.temp_c)  # frozen image (noise and all)
    after = [f for f in seen if f.t_device_s >= 3.5]
    assert after[0].counter == last_live.counter + 1  # counting resumes where it stopped
    assert not np.array_equal(after[0].temp_c, last_live.temp_c)
    live = [f.counter for f in seen if not f.frozen]
    assert live == list(range(live[0], live[0] + len(live)))


def test_projector_accepts_what_a_real_one_does():
    rig = _rig(_headless())
    pj = rig.projector
    img = np.zeros((1080, 1920), np.uint8)
    img[500:600, 900:1000] = 255
    for bad in (np.zeros((1080, 1920), np.float32), np.zeros((720, 1280), np.uint8),
                np.zeros((1080, 1920, 3), np.uint8), img.tolist(), np.zeros((1920, 1080), bool)):
        with pytest.raises(DeviceError):
            pj.show(bad, 0.1)
    assert pj.rejected_count == 5 and pj.shown_count == 0
    rig.clock.sleep_until(0.1)
    shown = pj.show(img, 0.1)
    # first vblank at or after now + latency (16.7 ms): 60 Hz sequence 8, t = 0.1333 s
    assert shown.sequence == 8 and shown.t_flip_s == pytest.approx(8 / 60)
    img[:] = 0  # the caller reuses its buffer: the projector kept a copy
    rig.clock.sleep_until(0.13)
    rig.sync()
    assert rig.world.projector_image is None
    rig.clock.sleep_until(0.14)
    rig.sync()
    assert rig.world.projector_image is not None and rig.world.projector_image[550, 950] == 255
    assert pj.flip_count == 1 and pj.log[-1][1] == 8
    assert pj.log[-1][2] == pytest.approx(100 * 100 / (1920 * 1080))  # mean level of what was shown
    pj.show(np.ones((1080, 1920), bool), 0.1)  # bool images too
    rig.clock.sleep_until(0.2)
    pj.dark()
    assert pj.is_dark and rig.world.projector_image is None and pj.flip_count == 2
    # dark() works always: with an error fault active and after close
    rig.faults.add(Fault("error", "projector", at_s=0.0))
    with pytest.raises(DeviceError, match="injected"):
        pj.show(np.zeros((1080, 1920), np.uint8), 0.1)
    pj.dark()
    pj.close()
    pj.dark()
    with pytest.raises(DeviceError, match="closed"):
        pj.show(np.zeros((1080, 1920), np.uint8), 0.1)


def test_pending_image_dropped_by_dark_and_one_flip_per_vblank():
    rig = _rig(_headless())
    pj = rig.projector
    a = np.full((1080, 1920), 10, np.uint8)
    b = np.full((1080, 1920), 20, np.uint8)
    s1 = pj.show(a, 0.1)
    s2 = pj.show(b, 0.1)  # same vblank: the newer image wins
    assert s1.sequence == s2.sequence
    rig.clock.sleep_until(0.05)
    rig.sync()
    assert rig.world.projector_image[0, 0] == 20 and pj.flip_count == 1
    pj.show(a, 0.1)
    pj.dark()  # before the flip: the pending image never reaches the DMD
    rig.clock.sleep_until(0.2)
    rig.sync()
    assert rig.world.projector_image is None and pj.flip_count == 1


def test_injected_faults():
    rig = _rig({"visible": {"rendering": {"noise": False}}, "thermal": {"render": False},
                "faults": [{"kind": "error", "device": "visible", "at_s": 1.0, "until_s": 1.2, "error": "timeout"},
                           {"kind": "stale", "device": "visible", "at_s": 2.0, "until_s": 2.5},
                           {"kind": "frozen", "device": "thermal", "at_s": 3.0, "until_s": 4.0, "flagged": False},
                           {"kind": "occlude", "device": "visible", "at_s": 5.0, "until_s": 5.5,
                            "rect_mm": [15.0, 25.0, -3.0, 6.0], "level": 0.0},
                           {"kind": "blank", "device": "visible", "at_s": 6.0, "until_s": 6.5, "level": 1.0}]})
    vis, th = rig.visible, rig.thermal
    rig.clock.sleep_until(1.1)
    with pytest.raises(DeviceTimeout, match="injected"):
        vis.latest(0.1)
    rig.clock.sleep_until(1.999)
    before = vis.latest(0.1)
    assert before.counter == 99  # the last frame delivered before the stream hangs at 2.0
    rig.clock.sleep_until(2.4)
    stale = vis.latest(0.1)
    assert stale.counter == before.counter and stale.t_device_s == before.t_device_s
    rig.clock.sleep_until(2.6)
    assert vis.latest(0.1).counter > before.counter + 10  # the device kept counting while hung
    # silent thermal freeze: counter and image repeat, no flags
    rig.clock.sleep_until(3.0)
    live = th.latest(0.1)
    rig.clock.sleep_until(3.9)
    stuck = th.latest(0.1)
    assert stuck.counter == live.counter and stuck.t_device_s > live.t_device_s + 0.5
    assert stuck.ffc_state is FfcState.COMPLETE and not stuck.frozen
    rig.clock.sleep_until(4.07)  # the first frame after the freeze (exposed from 4.023 s)
    assert th.latest(0.1).counter == live.counter + 1
    # occluder: the rectangle is black in the frame, the rest is the normal image
    rig.clock.sleep_until(4.9)
    clear = vis.latest(0.1).image
    rig.clock.sleep_until(5.2)
    occluded = vis.latest(0.1).image
    centre = rig.optics.visible.world_to_pixel(np.array([20.0, 1.0])).round().astype(int)
    assert occluded[centre[1], centre[0]] == 0 and clear[centre[1], centre[0]] > 100
    assert np.array_equal(occluded[:, :200], clear[:, :200])
    rig.clock.sleep_until(6.2)
    assert np.all(vis.latest(0.1).image == 255)
    rig.clock.sleep_until(6.7)
    assert not np.all(vis.latest(0.1).image == 255)
    # programmatic faults, and they end
    rig.faults.add(Fault("error", "thermal", at_s=7.0, until_s=7.5, error="disconnected"))
    rig.clock.sleep_until(7.2)
    with pytest.raises(DeviceError, match="disconnected"):
        th.latest(0.1)
    rig.clock.sleep_until(7.6)
    th.latest(0.1)


def test_deterministic_for_a_seed():
    def run(seed):
        rig = _rig({"seed": seed, "world": {"max_dt_s": 0.05}})
        img = np.zeros((1080, 1920), np.uint8)
        img[:, 600:1300] = 255
        out = []
        for t in (0.3, 0.9, 1.5):
            rig.clock.sleep_until(t)
            rig.projector.show(img, 0.1)
            v, th = rig.visible.latest(0.1), rig.thermal.latest(0.1)
            out.append((v.image, th.temp_c, rig.world.shape_state.theta.copy(), rig.world.heat.temp_c))
        return out

    a, b, c = run(3), run(3), run(4)
    for x, y in zip(a, b):
        for p, q in zip(x, y):
            assert np.array_equal(p, q)
    assert not np.array_equal(a[-1][0], c[-1][0])  # other noise
    assert np.array_equal(a[-1][2], c[-1][2])  # the same physics


def test_ideal_calibration_is_the_truth():
    sc = scene_from_mapping(_headless(), "t.yaml")
    cal = ideal_calibration(sc)
    rig = SimRig(sc)
    for name in ("visible", "thermal", "projector"):
        np.testing.assert_array_equal(getattr(cal, name).homography.matrix,
                                      getattr(rig.optics, name).homography.matrix)
        assert "not a measurement" in cal.headers[name].summary["source"]
    assert cal.kbar_curve is sc.kbar_curve
    pts = np.array([[10.0, 1.0], [20.0, 2.5]])
    np.testing.assert_allclose(cal.visible_to_projector(rig.optics.visible.world_to_pixel(pts)),
                               rig.optics.projector.world_to_pixel(pts), atol=1e-6)
    assert 0.02 < cal.latency_s < 0.05
    assert "truth" in ideal_calibration.__doc__ and "not a measurement" in ideal_calibration.__doc__
