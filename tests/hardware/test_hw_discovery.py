"""Device discovery on a fake sysfs/dev tree, V4L2 mode enumeration on a fake node, and the
``labctl devices`` command (on this machine, which has no devices, and on the fake tree)."""

import errno
import json

import pytest

from hardware.discovery import discover, usb_bus_neighbours
from hardware.v4l2_query import query_device
from hwfake_sysfs import FakeV4l2Node, build_tree
from labctl.cli import main

UVC_FORMATS = {"GREY": [(1920, 1080, [(1, 50), (1, 30)]), (640, 480, [(1, 100)])], "YUYV": [(640, 480, [(1, 30)])]}
PT_FORMATS = {"Y16 ": [(160, 120, [(1, 9)]), (160, 122, [(1, 9)])], "YUYV": [(160, 120, [(1, 9)])]}


def fake_query(device):
    nodes = {
        "/dev/video0": FakeV4l2Node("/dev/video0", formats=UVC_FORMATS),
        "/dev/video1": FakeV4l2Node("/dev/video1", capture=False),
        "/dev/video2": FakeV4l2Node("/dev/video2", "PureThermal (fw:v1.3.0)", formats=PT_FORMATS),
        "/dev/video3": FakeV4l2Node("/dev/video3", capture=False),
    }
    node = nodes[device]
    return query_device(device, syscalls=node)


def test_query_device_enumerates_formats_sizes_and_rates():
    node = FakeV4l2Node("/dev/video0", formats=UVC_FORMATS, stepwise={"MJPG": (16, 1920, 16, 16, 1080, 8)})
    info = query_device("/dev/video0", syscalls=node)
    assert info.is_capture and info.driver == "uvcvideo" and info.card == "HD USB Camera"
    assert [f.text() for f in info.formats] == ["GREY 1920x1080@50,30 640x480@100", "YUYV 640x480@30",
                                                "MJPG 16x16 to 1920x1080 (step 16x8)"]
    assert node.closed == 1
    meta = query_device("/dev/video1", syscalls=FakeV4l2Node("/dev/video1", capture=False))
    assert not meta.is_capture and meta.formats == []
    with pytest.raises(OSError) as err:
        query_device("/dev/video0", syscalls=FakeV4l2Node("/dev/video0", open_errno=errno.EBUSY))
    assert err.value.errno == errno.EBUSY


def test_discovery_on_a_fake_tree(tmp_path):
    inv = discover(str(build_tree(tmp_path)), query_modes=fake_query)
    assert [c.device for c in inv.cameras] == ["/dev/video0"]  # the metadata nodes are left out
    cam = inv.cameras[0]
    assert (cam.name, cam.usb_id, cam.usb_bus, cam.driver) == ("HD USB Camera", "32e4:9230", 1, "uvcvideo")
    assert cam.modes == ["GREY 1920x1080@50,30 640x480@100", "YUYV 640x480@30"]
    assert [c.device for c in inv.thermal_cameras] == ["/dev/video2"]
    assert inv.thermal_cameras[0].usb_id == "1e4e:0100" and "Y16 160x120@9 160x122@9" in inv.thermal_cameras[0].modes
    outs = {o.connector: o for o in inv.drm_outputs}
    assert outs["HDMI-A-1"].status == "connected" and outs["HDMI-A-1"].modes == ["1920x1080", "1280x720"]
    assert outs["HDMI-A-1"].card == "/dev/dri/card0" and outs["HDMI-A-1"].driver == "vc4"
    assert outs["DP-1"].status == "disconnected" and outs["DP-1"].modes == []
    assert [(f.device, f.name, f.virtual_size) for f in inv.framebuffers] == [("/dev/fb0", "vc4drmfb", "1920,1080")]
    assert [(b.device, b.name) for b in inv.i2c_buses] == [("/dev/i2c-1", "CP2112 SMBus Bridge")]
    assert not inv.empty and json.loads(json.dumps(inv.to_dict()))["root"] == str(tmp_path)


def test_unreadable_nodes_are_listed_with_the_reason(tmp_path):
    root = build_tree(tmp_path)

    def denied(device):
        raise PermissionError(errno.EACCES, "Permission denied")

    inv = discover(str(root), query_modes=denied)
    assert all(c.modes_error.startswith("permission denied") for c in inv.cameras + inv.thermal_cameras)
    # without the ioctls the metadata nodes are told apart by their sysfs index (1, not 0)
    assert [c.device for c in inv.cameras] == ["/dev/video0"]
    assert [c.device for c in inv.thermal_cameras] == ["/dev/video2"]


def test_usb_bus_neighbours(tmp_path):
    root = build_tree(tmp_path)
    assert usb_bus_neighbours("/dev/video0", str(root)) == (1, ["/dev/video2"])
    assert usb_bus_neighbours("/dev/video9", str(root)) == (None, [])


def test_labctl_devices_on_this_machine(capsys):
    assert main(["devices"]) == 0
    out = capsys.readouterr().out
    assert out.strip() == "No cameras, thermal cameras, DRM outputs, framebuffers or I2C buses found." or \
        "Cameras" in out or "DRM outputs" in out or "I2C buses" in out or "Framebuffers" in out
    assert main(["devices", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) == {"root", "cameras", "thermal_cameras", "drm_outputs", "framebuffers", "i2c_buses"}


def test_labctl_devices_with_none(tmp_path, capsys):
    assert main(["devices", "--root", str(tmp_path)]) == 0
    assert capsys.readouterr().out.strip() == (f"No cameras, thermal cameras, DRM outputs, framebuffers or I2C "
                                               f"buses found under {tmp_path}.")
    assert main(["devices", "--root", str(tmp_path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["cameras"] == []


def test_labctl_devices_on_the_fake_tree(tmp_path, capsys):
    root = build_tree(tmp_path)
    assert main(["devices", "--root", str(root)]) == 0
    out = capsys.readouterr().out
    assert "/dev/video0" in out and '"HD USB Camera"' in out and "usb 32e4:9230" in out
    assert "Thermal cameras" in out and "/dev/video2" in out
    assert "/dev/dri/card0 HDMI-A-1  connected" in out and "/dev/i2c-1  CP2112 SMBus Bridge" in out
    # the fake nodes are plain files: the mode ioctls fail, and the listing says why
    assert "modes: unavailable" in out


def test_labctl_devices_bad_root(capsys):
    assert main(["devices", "--root", "/no/such/dir"]) == 2
    assert "not a directory" in capsys.readouterr().err
