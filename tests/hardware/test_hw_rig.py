"""Rig file parsing, open_devices and probe on a whole fake rig (two fake UVC cameras, a fake
DRM card, a fake I2C bus with a DLPC347x, a fake sysfs tree)."""

from pathlib import Path

import numpy as np
import pytest

from hardware.rig import Transports, open_devices, parse_devices, probe
from hwfake_capture import FakeUvcDevice, Mode
from hwfake_drm import FakeDrmCard
from hwfake_i2c import FakeDlpc347x, FakeI2cSyscalls
from hwfake_lepton import FakeLepton
from hwfake_router import RoutedSyscalls
from hwfake_sysfs import build_tree
from labctl.config import Section, load_yaml
from labctl.devices import Projector, ThermalCamera, VisibleCamera
from labctl.errors import ConfigError, DeviceDisconnected

EXAMPLE = Path(__file__).resolve().parents[2] / "examples/rigs/lab.yaml"
FAST = {"open_timeout_s": 1.0, "first_frame_timeout_s": 0.5, "read_timeout_s": 0.1, "reconnect_timeout_s": 0.3}


def devices(**over):
    d = {
        "visible": {"driver": "v4l2", "device": "/dev/video0", "fourcc": "GREY", "width": 1920, "height": 1080,
                    "fps": 50, **FAST},
        "thermal": {"driver": "purethermal", "device": "/dev/video2", **FAST},
        "projector": {"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                      "control": {"bus": "/dev/i2c-1", "address": 0x1B}, "led_current": [0, 0, 1000]},
    }
    for key, value in over.items():
        d[key] = value
    return Section(d, "rig.yaml", "devices")


class FakeRig:
    def __init__(self, tmp_path: Path, thermal_present=True):
        self.visible = FakeUvcDevice("/dev/video0", [Mode("GREY", 1920, 1080, 50.0), Mode("YUYV", 640, 480, 30.0)])
        self.lepton = FakeLepton(seed=5)
        self.thermal = FakeUvcDevice("/dev/video2", [Mode("Y16 ", 160, 120, 9.0), Mode("Y16 ", 160, 122, 9.0)],
                                     self.lepton.frame)
        self.thermal.present = thermal_present
        self.card = FakeDrmCard()
        self.dlpc = FakeDlpc347x()
        self.bus = FakeI2cSyscalls({0x1B: self.dlpc})
        self.cams = {"/dev/video0": self.visible, "/dev/video2": self.thermal}
        self.transports = Transports(capture_factory=self.capture,
                                     syscalls=RoutedSyscalls(card=self.card, bus=self.bus),
                                     exists=self.exists, sysfs_root=str(build_tree(tmp_path)))

    def capture(self, path, api):
        if path not in self.cams:
            return FakeUvcDevice(path, [Mode("GREY", 1, 1, 1.0)]).open("/nothing", api)
        return self.cams[path].open(path, api)

    def exists(self, path):
        return path in self.cams and self.cams[path].present


def test_the_example_rig_file_is_valid():
    rig = load_yaml(EXAMPLE)
    assert rig.string("backend") == "hardware"
    spec = parse_devices(rig.section("devices"))
    assert (spec.visible.fourcc, spec.visible.width, spec.visible.fps) == ("GREY", 1920, 50.0)
    assert spec.thermal.driver == "purethermal" and spec.thermal.conversion == "T = (v - 27315) / 100"
    assert spec.projector.control.address == 0x1B and spec.projector.led_current.as_tuple() == (0, 0, 1000)
    assert spec.projector.output.connector == "HDMI-A-1" and spec.projector.output.require_full_range


@pytest.mark.parametrize("over, field, shown", [
    (dict(visible={"driver": "v4l2", "device": "/dev/video0", "fourcc": "GRAY", "width": 1, "height": 1, "fps": 1}),
     "devices.visible.fourcc", "'GRAY'"),
    (dict(visible={"driver": "v4l2", "device": "/dev/video0", "width": 1, "height": 1, "fps": 1, "widht": 3}),
     "devices.visible.widht", "3"),
    (dict(visible={"driver": "v4l2", "device": "video0", "width": 1, "height": 1, "fps": 1}),
     "devices.visible.device", "'video0'"),
    (dict(thermal={"driver": "y16", "device": "/dev/video2", "width": 382, "height": 288, "fps": 27,
                   "offset_c": -100}), "devices.thermal.scale_c", "None"),
    (dict(thermal={"driver": "flir", "device": "/dev/video2"}), "devices.thermal.driver", "'flir'"),
    (dict(thermal={"driver": "purethermal", "device": "/dev/video2", "resolution_k": 0.05}),
     "devices.thermal.resolution_k", "0.05"),
    (dict(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                     "control": {"bus": "/dev/i2c-1", "address": 0x80}, "led_current": [0, 0, 1]}),
     "devices.projector.control.address", "128"),
    (dict(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                     "control": {"bus": "/dev/i2c-1"}, "led_current": [0, 0, 1000.5]}),
     "devices.projector.led_current[2]", "1000.5"),
    (dict(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                     "control": {"bus": "/dev/i2c-1"}, "led_current": [0, 1000]}),
     "devices.projector.led_current", "[0, 1000]"),
    (dict(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                     "control": {"bus": "/dev/i2c-1"}}), "devices.projector.led_current", "None"),
    (dict(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                     "led_current": [0, 0, 1]}), "devices.projector.led_current", "[0, 0, 1]"),
    (dict(projector={"output": {"kind": "hdmi"}}), "devices.projector.output.kind", "'hdmi'"),
    (dict(projector={"output": {"kind": "fbdev", "device": "/dev/fb0", "connector": "HDMI-A-1"}}),
     "devices.projector.output.connector", "'HDMI-A-1'"),
])
def test_rig_errors_name_file_field_and_value(over, field, shown):
    with pytest.raises(ConfigError) as err:
        parse_devices(devices(**over))
    msg = str(err.value)
    assert msg.startswith(f"rig.yaml: {field}: ") and f"(got {shown})" in msg


def test_open_devices_gives_the_three_protocol_objects(tmp_path):
    rig = FakeRig(tmp_path)
    visible, thermal, projector = open_devices(devices(), transports=rig.transports)
    try:
        assert isinstance(visible, VisibleCamera) and isinstance(thermal, ThermalCamera)
        assert isinstance(projector, Projector)
        assert visible.size_px == (1920, 1080) and thermal.size_px == (160, 120) and projector.size_px == (1920, 1080)
        assert visible.latest(1.0).image.shape == (1080, 1920)
        assert thermal.latest(1.0).temp_c.shape == (120, 160)
        assert not rig.dlpc.emitting and not rig.card.scanout().any()
        img = np.zeros((1080, 1920), np.uint8)
        img[:, 900:1000] = 255
        projector.show(img, 0.5)
        assert rig.dlpc.emitting
    finally:
        for dev in (visible, thermal, projector):
            dev.close()
    assert not rig.dlpc.emitting and not rig.card.master


def test_a_failing_camera_closes_what_was_opened(tmp_path):
    rig = FakeRig(tmp_path, thermal_present=False)
    with pytest.raises(DeviceDisconnected, match="/dev/video2"):
        open_devices(devices(), transports=rig.transports)
    assert not rig.card.master and rig.card.fbs == {}  # the projector was closed, dark
    assert not rig.dlpc.emitting and rig.bus.fds_open == 0
    assert rig.visible.captures and all(c.released for c in rig.visible.captures)


def test_probe_reads_everything_back_and_lights_nothing(tmp_path):
    rig = FakeRig(tmp_path)
    assert rig.dlpc.emitting  # power-up state: LEDs on
    reports = probe(devices(), transports=rig.transports)
    by = {r.name: r for r in reports}
    assert [r.name for r in reports] == ["projector", "visible", "thermal"]
    assert all(r.ok for r in reports), [r.text() for r in reports]
    p = by["projector"].details
    assert p["controller"] == "DLPC3478" and p["temperature_c"] == 35.2
    assert p["leds_enabled"] == [True, True, True] and p["leds_switched_off"]
    assert p["led_control_method"] == "AUTOMATIC" and p["dark_check"]["ok"]
    assert not any(e[0] == "w" and e[1][0] == 0x52 and e[1][1] for e in rig.dlpc.log)  # never enabled
    assert not rig.dlpc.emitting
    writes = {e[1][0] for e in rig.dlpc.log if e[0] == "w" and len(e[1]) > 1 and e[1][0] != 0xD3}
    assert writes == {0x52}  # the only setting written: LEDs off
    v = by["visible"].details
    assert v["negotiated"] == {"fourcc": "GREY", "width": 1920, "height": 1080, "fps": 50.0, "convert_rgb": 0.0}
    t = by["thermal"].details
    assert t["telemetry"] == "footer" and t["frame_ffc_state"] == "COMPLETE" and t["fpa_temp_c"] == 30.0
    assert 20.0 < t["temp_median_c"] < 40.0 and t["conversion"] == "T = (v - 27315) / 100"
    assert "FAILED" not in by["thermal"].text()


def test_probe_reports_failures_without_raising(tmp_path):
    rig = FakeRig(tmp_path)
    rig.thermal.enospc = True
    rig.dlpc.controller_id = 0x05
    reports = {r.name: r for r in probe(devices(), transports=rig.transports)}
    assert reports["visible"].ok
    assert not reports["thermal"].ok and "ENOSPC" in reports["thermal"].error
    assert "shares USB bus 1 with /dev/video0" in reports["thermal"].error
    assert not reports["projector"].ok and "DLPC3438" in reports["projector"].error
    assert "FAILED" in reports["thermal"].text()


def test_led_current_above_10_bits_is_a_config_error():
    """TI DLPU075B/DLPU081B, Write RGB LED Current (54h): the codes are 10 bit (0..1023)."""
    with pytest.raises(ConfigError) as err:
        parse_devices(devices(projector={"output": {"kind": "kms", "card": "/dev/dri/card0", "connector": "HDMI-A-1"},
                                         "control": {"bus": "/dev/i2c-1"}, "led_current": [0, 0, 1024]}))
    text = str(err.value)
    assert "devices.projector.led_current[2]" in text and "0..1023" in text and "1024" in text
    spec = parse_devices(devices(projector={"output": {"kind": "kms", "card": "/dev/dri/card0",
                                                       "connector": "HDMI-A-1"},
                                            "control": {"bus": "/dev/i2c-1"}, "led_current": [0, 0, 1023]}))
    assert spec.projector.led_current.as_tuple() == (0, 0, 1023)
    assert spec.projector.control.adapter_timeout_s is None and spec.projector.control.adapter_retries is None


def test_dry_run_with_an_led_code_above_1023_fails_before_touching_a_device(tmp_path, monkeypatch, capsys):
    """Issue 20 'Done when': `labctl run PROTOCOL --rig RIG.yaml --dry-run` with
    led_current [0, 0, 2000] exits 2 with one line naming led_current and 0..1023 (DLPU075B/
    DLPU081B, Write RGB LED Current (54h): 10-bit codes), and no device is opened."""
    import yaml

    import hardware.linux_io
    import hardware.rig
    from labctl.cli import main

    def touched(*args, **kwargs):
        raise AssertionError("a device was touched")

    for name in ("open_output", "open_control", "open_visible", "open_thermal"):
        monkeypatch.setattr(hardware.rig, name, touched)
    monkeypatch.setattr(hardware.linux_io.Syscalls, "open", touched)
    rig = yaml.safe_load(EXAMPLE.read_text())
    rig["devices"]["projector"]["led_current"] = [0, 0, 2000]
    rig_path = tmp_path / "rig.yaml"
    rig_path.write_text(yaml.safe_dump(rig))
    protocol = Path(__file__).resolve().parents[2] / "examples/protocols/mode1_continuous.yaml"
    code = main(["run", str(protocol), "--rig", str(rig_path), "--dry-run"])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1, err
    assert "led_current" in err and "0..1023" in err and "2000" in err and str(rig_path) in err


def test_probe_reports_the_external_video_format_and_refuses_ycbcr(tmp_path):
    """TI dlpc347x.h DLPC347X_ExternalVideoFormat_e, read 08h: reported with the settings;
    a YCbCr 4:2:2 source (0x61) is a problem naming the accepted RGB888 formats."""
    rig = FakeRig(tmp_path)
    reports = {r.name: r for r in probe(devices(), transports=rig.transports)}
    assert reports["projector"].ok and reports["projector"].details["external_video_format"] == "PARALLEL_RGB888_BW24"
    rig = FakeRig(tmp_path / "b")
    rig.dlpc.regs[0x07] = bytes([0x61])
    reports = {r.name: r for r in probe(devices(), transports=rig.transports)}
    assert not reports["projector"].ok and "PARALLEL_YCBCR422_BW16" in reports["projector"].error
    assert "PARALLEL_RGB888_BW24 (0x43)" in reports["projector"].error
