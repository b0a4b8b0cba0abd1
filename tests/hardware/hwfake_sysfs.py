"""A fake /dev + /sys tree shaped like a real one (class devices are symlinks into
/sys/devices; a V4L2 node's ``device`` link points at its USB interface, whose parent is the
USB device with idVendor/idProduct/busnum), and a fake V4L2 ioctl responder for
hardware.v4l2_query with the structures packed here from videodev2.h's layout."""

from __future__ import annotations

import ctypes
import errno
import os
import struct
from pathlib import Path

USB = "sys/devices/pci0000:00/0000:00:14.0/usb{bus}/{port}"


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text + "\n")


def add_usb_camera(root: Path, nodes: list[tuple[str, int]], vid: str, pid: str, product: str, bus: int,
                   port: str) -> None:
    """nodes: (videoN, index) pairs; index 0 is the capture node, 1 the metadata node."""
    usb = root / USB.format(bus=bus, port=port)
    for name, value in (("idVendor", vid), ("idProduct", pid), ("product", product), ("busnum", str(bus))):
        _write(usb / name, value)
    iface = usb / f"{port}:1.0"
    iface.mkdir(parents=True, exist_ok=True)
    for node, index in nodes:
        d = iface / "video4linux" / node
        _write(d / "name", product)
        _write(d / "index", str(index))
        os.symlink("../..", d / "device")
        cls = root / "sys/class/video4linux"
        cls.mkdir(parents=True, exist_ok=True)
        os.symlink(os.path.relpath(d, cls), cls / node)
        (root / "dev").mkdir(exist_ok=True)
        (root / "dev" / node).write_text("")


def build_tree(root: Path) -> Path:
    add_usb_camera(root, [("video0", 0), ("video1", 1)], "32e4", "9230", "HD USB Camera", 1, "1-1")
    add_usb_camera(root, [("video2", 0), ("video3", 1)], "1e4e", "0100", "PureThermal (fw:v1.3.0)", 1, "1-2")
    drm = root / "sys/class/drm"
    _write(drm / "card0-HDMI-A-1/status", "connected")
    _write(drm / "card0-HDMI-A-1/enabled", "enabled")
    _write(drm / "card0-HDMI-A-1/modes", "1920x1080\n1920x1080\n1280x720")
    _write(drm / "card0-DP-1/status", "disconnected")
    _write(drm / "card0-DP-1/modes", "")
    drivers = root / "sys/bus/pci/drivers/vc4"
    drivers.mkdir(parents=True)
    (drm / "card0/device").mkdir(parents=True)
    os.symlink(os.path.relpath(drivers, drm / "card0/device"), drm / "card0/device/driver")
    _write(root / "sys/class/graphics/fb0/name", "vc4drmfb")
    _write(root / "sys/class/graphics/fb0/virtual_size", "1920,1080")
    _write(root / "sys/class/graphics/fb0/bits_per_pixel", "32")
    (root / "dev/fb0").write_text("")
    _write(root / "sys/class/i2c-dev/i2c-1/name", "CP2112 SMBus Bridge")
    (root / "dev/i2c-1").write_text("")
    (root / "dev/dri").mkdir()
    (root / "dev/dri/card0").write_text("")
    return root


# ---- V4L2 ioctls -------------------------------------------------------------------------
QUERYCAP, ENUM_FMT, ENUM_FRAMESIZES, ENUM_FRAMEINTERVALS = 0x80685600, 0xC0405602, 0xC02C564A, 0xC034564B
CAPABILITY = struct.Struct("<16s32s32sI I I 3I")
FMTDESC = struct.Struct("<III32sII3I")
FRMSIZE = struct.Struct("<III6I2I")
FRMIVAL = struct.Struct("<IIIII6I2I")


def fourcc(text: str) -> int:
    return int.from_bytes(text.encode(), "little")


class FakeV4l2Node:
    """formats: {fourcc: [(w, h, [(num, den), ...]), ...]}; capture False for a metadata node;
    stepwise: {fourcc: (min_w, max_w, step_w, min_h, max_h, step_h)} for range-sized formats."""

    def __init__(self, path, card="HD USB Camera", formats=None, capture=True, stepwise=None, open_errno=None):
        self.path, self.card, self.formats = path, card, formats or {}
        self.capture, self.stepwise, self.open_errno = capture, stepwise or {}, open_errno
        self.closed = 0

    def open(self, path, flags):
        if self.open_errno:
            raise OSError(self.open_errno, os.strerror(self.open_errno))
        assert path == self.path
        return 3

    def close(self, fd):
        self.closed += 1

    def ioctl(self, fd, request, arg):
        buf = memoryview(arg).cast("B")
        want = (request >> 16) & 0x3FFF
        assert len(buf) == want, f"ioctl 0x{request:08X}: {len(buf)} bytes, kernel expects {want}"
        names = list(self.formats) + list(self.stepwise)
        if request == QUERYCAP:
            caps = 0x1 if self.capture else 0x00800000
            buf[:] = CAPABILITY.pack(b"uvcvideo", self.card.encode(), b"usb-0000:00:14.0-1", 0x60800,
                                     0x84A00001 | caps, caps | 0x04000000, 0, 0, 0)
            return 0
        if request == ENUM_FMT:
            index, type_, *_ = FMTDESC.unpack(buf)
            if type_ != 1 or index >= len(names):
                raise OSError(errno.EINVAL, "Invalid argument")
            name = names[index]
            buf[:] = FMTDESC.pack(index, type_, 0, f"{name.strip()} format".encode(), fourcc(name), 0, 0, 0, 0)
            return 0
        if request == ENUM_FRAMESIZES:
            index, pix, *_ = FRMSIZE.unpack(buf)
            name = next(n for n in names if fourcc(n) == pix)
            if name in self.stepwise:
                if index > 0:
                    raise OSError(errno.EINVAL, "Invalid argument")
                buf[:] = FRMSIZE.pack(index, pix, 3, *self.stepwise[name], 0, 0)
                return 0
            sizes = self.formats[name]
            if index >= len(sizes):
                raise OSError(errno.EINVAL, "Invalid argument")
            w, h, _ = sizes[index]
            buf[:] = FRMSIZE.pack(index, pix, 1, w, h, 0, 0, 0, 0, 0, 0)
            return 0
        if request == ENUM_FRAMEINTERVALS:
            index, pix, w, h, *_ = FRMIVAL.unpack(buf)
            name = next(n for n in names if fourcc(n) == pix)
            rates = next(r for (sw, sh, r) in self.formats[name] if (sw, sh) == (w, h))
            if index >= len(rates):
                raise OSError(errno.EINVAL, "Invalid argument")
            num, den = rates[index]
            buf[:] = FRMIVAL.pack(index, pix, w, h, 1, num, den, 0, 0, 0, 0, 0, 0)
            return 0
        raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")
