"""The thermal camera against a fake PureThermal/Lepton: Y16 mode order, centikelvin to C,
telemetry counters, UVC duplicates, FFC freezes; the generic Y16 camera; the pure tracker."""

import time

import numpy as np
import pytest

from hardware.thermal_camera import RepeatTracker, Y16ThermalCamera, open_purethermal
from hardware.lepton import LinearY16
from hwfake_capture import FakeUvcDevice, Mode
from hwfake_lepton import FFC_IMMINENT, FakeLepton
from labctl.devices import ThermalCamera
from labctl.errors import DeviceError
from labctl.frames import FfcState

FAST = dict(open_timeout_s=1.0, first_frame_timeout_s=1.0, read_timeout_s=0.1, reconnect_timeout_s=0.5)
PT_MODES = [Mode("YUYV", 160, 120, 9.0), Mode("Y16 ", 160, 120, 9.0), Mode("Y16 ", 160, 122, 9.0),
            Mode("GREY", 160, 120, 9.0)]


def purethermal(lep, layout="2d", **kw):
    dev = FakeUvcDevice("/dev/video2", PT_MODES, lep.frame, layout=layout)
    opts = dict(FAST, capture_factory=dev.open, exists=dev.exists)
    opts.update(kw)
    return dev, open_purethermal("/dev/video2", **opts)


def step(dev, cam, n=1):
    """Emit n frames, each read by the driver before the next; return the newest frame."""
    for _ in range(n):
        target = dev.consumed + 1
        dev.emit(1, wait_consumed=True)
        dev.wait_consumed(target)
    deadline = time.monotonic() + 1.0
    while cam.stats["frames_received"] < dev.consumed and time.monotonic() < deadline:
        time.sleep(0.002)
    return cam.latest(1.0)


@pytest.mark.parametrize("layout", ["2d", "flat_words", "flat_bytes"])
def test_purethermal_frames_in_degrees_with_telemetry(layout):
    lep = FakeLepton(seed=1)
    dev, cam = purethermal(lep, layout)
    try:
        assert isinstance(cam, ThermalCamera) and cam.size_px == (160, 120)
        assert cam.describe()["negotiated"]["height"] == 122  # image + 2 telemetry rows
        f = step(dev, cam, 2)
        truth = lep.truth[2]
        assert f.temp_c.shape == (120, 160) and f.temp_c.dtype == np.float32
        np.testing.assert_allclose(f.temp_c, (truth["image_counts"].astype(np.float64) - 27315) / 100, atol=1e-4)
        assert f.counter == truth["counter"] and f.ffc_state is FfcState.COMPLETE and not f.frozen
        assert cam.last_telemetry.fpa_temp_c == pytest.approx(30.0)
    finally:
        cam.close()


def test_y16_is_set_before_convert_rgb_so_frames_stay_16_bit():
    lep = FakeLepton()
    dev, cam = purethermal(lep)
    cam.close()
    props = [p for p, _ in dev.captures[0].set_log]
    assert props.index(6) < props.index(16)


def test_uvc_duplicates_repeat_the_counter_and_are_not_freezes():
    lep = FakeLepton(seed=2)
    lep.duplicates = {3}
    dev, cam = purethermal(lep)
    try:
        f2 = step(dev, cam, 2)
        f3 = step(dev, cam)
        assert f3.counter == f2.counter and not f3.frozen
        np.testing.assert_array_equal(f3.temp_c, f2.temp_c)
        f4 = step(dev, cam)
        assert f4.counter == f2.counter + 3
        assert cam.stats["duplicate_frames"] == 1 and cam.stats["frozen_frames"] == 0
    finally:
        cam.close()


def test_an_ffc_is_announced_then_frozen_then_complete():
    lep = FakeLepton(seed=3)
    lep.ffc = [(3, 2, 4)]  # imminent at frames 3-4, frozen 5-8
    dev, cam = purethermal(lep)
    try:
        frames = [cam.latest(1.0)] + [step(dev, cam) for _ in range(10)]
        states = [f.ffc_state for f in frames]
        assert states[3:5] == [FfcState.IMMINENT] * 2
        assert states[5:9] == [FfcState.IN_PROGRESS] * 4
        assert states[9] == FfcState.COMPLETE
        assert [f.frozen for f in frames] == [False] * 5 + [True] * 4 + [False] * 2
        assert len({f.counter for f in frames}) == len(frames)  # the counter keeps running
        np.testing.assert_array_equal(frames[6].temp_c, frames[5].temp_c)
    finally:
        cam.close()


def test_without_telemetry_duplicates_and_freezes_come_from_the_content():
    lep = FakeLepton(seed=4, telemetry=False)
    lep.duplicates = {2}
    lep.ffc = [(4, 0, 6)]
    modes = [Mode("Y16 ", 160, 120, 9.0)]
    dev = FakeUvcDevice("/dev/video2", modes, lep.frame)
    cam = open_purethermal("/dev/video2", telemetry=None, capture_factory=dev.open, exists=dev.exists,
                           freeze_after_s=0.3, **FAST)
    try:
        frames = [cam.latest(1.0)] + [step(dev, cam) for _ in range(9)]
        counters = [f.counter for f in frames]
        assert counters[:4] == [0, 1, 1, 2]  # frame 2 duplicates frame 1
        # the FFC shows frame 3's image again for frames 4-9: no new counter, and frozen once
        # the content has not changed for 0.3 s of device time (1/9 s per frame: from frame 6)
        assert counters[4:] == [2] * 6
        assert [f.frozen for f in frames[3:]] == [False, False, False, True, True, True, True]
        assert all(f.ffc_state is FfcState.COMPLETE for f in frames)
    finally:
        cam.close()


def test_generic_y16_camera_scale_offset():
    modes = [Mode("Y16 ", 382, 288, 27.0)]

    def frame(k, mode):
        return np.full((288, 382), 1250 + k, np.uint16)

    dev = FakeUvcDevice("/dev/video4", modes, frame)
    cam = Y16ThermalCamera("/dev/video4", to_celsius=LinearY16(0.1, -100.0), width=382, height=288, fps=27.0,
                           capture_factory=dev.open, exists=dev.exists, **FAST)
    try:
        f = cam.latest(1.0)
        np.testing.assert_allclose(f.temp_c, 25.0, atol=1e-5)
        assert cam.size_px == (382, 288) and cam.describe()["telemetry"] == "off"
    finally:
        cam.close()


def test_telemetry_mode_missing_is_a_mode_error():
    """A board without the 160x122 telemetric mode: the driver says so instead of misparsing."""
    lep = FakeLepton()
    dev = FakeUvcDevice("/dev/video2", [Mode("Y16 ", 160, 120, 9.0)], lep.frame)
    with pytest.raises(DeviceError, match="size 160x120"):
        open_purethermal("/dev/video2", capture_factory=dev.open, exists=dev.exists, **FAST)


def test_tracker_rules_directly():
    tr = RepeatTracker(freeze_after_s=0.5)
    a, b = np.zeros((2, 2), np.uint16), np.ones((2, 2), np.uint16)
    assert tr.update(a, 10, FfcState.COMPLETE, 0.0) == (10, False, False)
    assert tr.update(a, 10, FfcState.COMPLETE, 0.1) == (10, True, False)  # UVC duplicate
    assert tr.update(a, 13, FfcState.COMPLETE, 0.2) == (13, False, True)  # new counter, same pixels: frozen
    assert tr.update(b, 16, FfcState.IN_PROGRESS, 0.3) == (16, False, True)  # telemetry says so
    assert tr.update(a, 19, FfcState.COMPLETE, 0.4) == (19, False, False)
    host = RepeatTracker(freeze_after_s=0.5)
    assert host.update(a, None, FfcState.COMPLETE, 0.0) == (0, False, False)
    assert host.update(a, None, FfcState.COMPLETE, 0.4) == (0, True, False)
    assert host.update(a, None, FfcState.COMPLETE, 0.5) == (0, True, True)
    assert host.update(b, None, FfcState.COMPLETE, 0.6) == (1, False, False)


def test_imminent_constant_matches():
    assert FfcState(FFC_IMMINENT) is FfcState.IMMINENT


def test_tlinear_state_from_telemetry_row_c():
    """FLIR Lepton engineering datasheet, 'Telemetry Row C': word 48 TLinear enable state,
    word 49 TLinear resolution; FLIR SDK LEPTON_RAD.h LEP_RAD_TLINEAR_RESOLUTION_E:
    LEP_RAD_RESOLUTION_0_1 = 0, LEP_RAD_RESOLUTION_0_01 = 1. Row C follows rows A and B
    (80 words each), so its word 48 is telemetry word 208."""
    from hardware.lepton import parse_tlinear

    words = np.zeros(320, np.uint16)
    words[208], words[209] = 1, 1
    tl = parse_tlinear(words)
    assert tl.enabled and tl.resolution_k == 0.01 and tl.problem(0.01) is None
    words[209] = 0
    assert parse_tlinear(words).resolution_k == 0.1 and "0.1 K" in parse_tlinear(words).problem(0.01)
    words[208] = 0
    assert "TLinear is off" in parse_tlinear(words).problem(0.1)
    words[208], words[209] = 1, 7
    assert "unknown TLinear resolution code 7" in parse_tlinear(words).problem(0.01)
    with pytest.raises(ValueError, match="row C"):
        parse_tlinear(np.zeros(160, np.uint16))  # rows A and B only


@pytest.mark.parametrize("tlinear, code, match", [(False, 1, "TLinear is off"), (True, 0, "0.1 K per count")])
def test_a_camera_whose_first_frame_is_not_a_temperature_is_refused_at_open(tlinear, code, match):
    """The PureThermal firmware (groupgets/purethermal1-firmware) does not enable TLinear;
    the Lepton's own state arrives in every frame's row C (words 48-49): at open it must say
    TLinear on at the configured resolution (0.01 K by default)."""
    lep = FakeLepton(seed=7)
    lep.tlinear, lep.resolution_code = tlinear, code
    with pytest.raises(DeviceError, match=f"first frame is not a temperature: .*{match}"):
        purethermal(lep)


def test_tlinear_switching_off_in_the_stream_makes_frames_not_temperatures():
    """Row C is re-read whenever it changes: frames with TLinear off have temp_c all NaN and
    frozen set (the loop goes dark: thermal-stale), and temperatures come back with TLinear."""
    lep = FakeLepton(seed=8)
    lep.tlinear_off = {3, 4}
    dev, cam = purethermal(lep)
    try:
        f2 = step(dev, cam, 2)
        assert not f2.frozen and np.isfinite(f2.temp_c).all()
        f3 = step(dev, cam)
        assert f3.frozen and np.isnan(f3.temp_c).all() and "TLinear is off" in cam.describe()["radiometry_problem"]
        step(dev, cam)
        f5 = step(dev, cam)
        assert not f5.frozen and np.isfinite(f5.temp_c).all() and "radiometry_problem" not in cam.describe()
        assert cam.stats["not_temperature_frames"] == 2 and cam.describe()["tlinear_resolution_k"] == 0.01
    finally:
        cam.close()


def test_a_resolution_0_1_camera_configured_for_0_1_reads_decikelvin():
    """A Lepton set to TLinear 0.1 K (row C word 49 = 0) streams decikelvin; configured for
    0.1 K, the driver opens it and converts each count as 0.1 K (to float32 rounding)."""
    lep = FakeLepton(seed=9)
    lep.resolution_code = 0
    dev, cam = purethermal(lep, resolution_k=0.1)
    try:
        f = step(dev, cam, 2)
        counts = lep.truth[2]["image_counts"].astype(np.float64)
        assert counts.max() < 4000  # decikelvin (~300 K), not centikelvin
        np.testing.assert_allclose(f.temp_c, counts / 10.0 - 273.15, atol=1e-4)
        assert not f.frozen and cam.describe()["tlinear_resolution_k"] == 0.1
        assert "radiometry_problem" not in cam.describe()
    finally:
        cam.close()


def test_a_lepton_2_board_is_refused_with_the_reason():
    """Lepton 2.x on a PureThermal board streams 80 x 60 (80 x 63 with telemetry: rows A-C);
    the driver names the board and why it is refused instead of a bare mode mismatch."""
    dev = FakeUvcDevice("/dev/video2", [Mode("Y16 ", 80, 60, 9.0), Mode("Y16 ", 80, 63, 9.0)])
    with pytest.raises(DeviceError, match=r"gave size 80x63.*Lepton 2\.x .*one thermal pixel wide.*Lepton 3\.x"):
        open_purethermal("/dev/video2", **FAST, capture_factory=dev.open, exists=dev.exists)
