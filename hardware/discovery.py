"""What devices this machine has: V4L2 cameras (and which are PureThermal thermal cameras),
DRM outputs, framebuffers and I2C buses.

Everything is read from sysfs and ``/dev`` under a ``root`` directory ("/" on a real
machine; a fake tree in the tests). Camera modes come from the V4L2 enumeration ioctls
(:mod:`hardware.v4l2_query`), injected as ``query_modes`` so the tests can fake them too.
Nothing is configured, streamed, lit or written to any bus.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import asdict, dataclass, field
from typing import Callable

from hardware.thermal_camera import PURETHERMAL_USB_ID
from hardware.v4l2_query import V4l2Info, query_device


def _natural(path: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t for t in re.split(r"(\d+)", os.path.basename(path)))


def _read(path: str) -> str | None:
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            return fh.read().strip()
    except OSError:
        return None


@dataclass
class CameraInfo:
    device: str  # as the rig file names it: /dev/videoN
    name: str | None  # sysfs name (the camera's USB product string for uvcvideo)
    usb_id: str | None  # "vvvv:pppp"
    usb_bus: int | None
    usb_product: str | None
    modes: list[str] = field(default_factory=list)
    modes_error: str | None = None
    driver: str | None = None


@dataclass
class DrmOutputInfo:
    card: str  # /dev/dri/cardN
    connector: str  # HDMI-A-1
    status: str | None  # connected / disconnected / unknown
    enabled: str | None
    modes: list[str] = field(default_factory=list)
    driver: str | None = None


@dataclass
class FramebufferInfo:
    device: str
    name: str | None
    virtual_size: str | None
    bits_per_pixel: str | None


@dataclass
class I2cBusInfo:
    device: str
    name: str | None


@dataclass
class Inventory:
    root: str
    cameras: list[CameraInfo] = field(default_factory=list)
    thermal_cameras: list[CameraInfo] = field(default_factory=list)
    drm_outputs: list[DrmOutputInfo] = field(default_factory=list)
    framebuffers: list[FramebufferInfo] = field(default_factory=list)
    i2c_buses: list[I2cBusInfo] = field(default_factory=list)

    @property
    def empty(self) -> bool:
        return not (self.cameras or self.thermal_cameras or self.drm_outputs or self.framebuffers or self.i2c_buses)

    def to_dict(self) -> dict:
        return asdict(self)


def _usb_parent(sys_dir: str, root: str) -> str | None:
    """The USB device directory above a sysfs class device (the one with idVendor)."""
    dev = os.path.join(sys_dir, "device")
    if not os.path.exists(dev):
        return None
    path = os.path.realpath(dev)
    stop = os.path.realpath(os.path.join(root, "sys"))
    while path.startswith(stop) and path != stop:
        if os.path.exists(os.path.join(path, "idVendor")):
            return path
        path = os.path.dirname(path)
    return None


def _nodes(root: str, dev_pattern: str, sys_pattern: str) -> list[str]:
    """Node names (``video0``) present in /dev or in the sysfs class, naturally sorted."""
    names = {os.path.basename(p) for p in glob.glob(os.path.join(root, dev_pattern))}
    names |= {os.path.basename(p) for p in glob.glob(os.path.join(root, sys_pattern))}
    return sorted(names, key=_natural)


def _default_query(root: str) -> Callable[[str], V4l2Info]:
    def query(device: str) -> V4l2Info:
        return query_device(os.path.join(root, device.lstrip("/")))
    return query


def video_devices(root: str = "/", query_modes: Callable[[str], V4l2Info] | None = None) -> list[CameraInfo]:
    """Every V4L2 capture node (metadata-only nodes are left out) with its USB identity and modes."""
    query = query_modes or _default_query(root)
    out = []
    for node in _nodes(root, "dev/video*", "sys/class/video4linux/video*"):
        sys_dir = os.path.join(root, "sys/class/video4linux", node)
        usb = _usb_parent(sys_dir, root)
        vid = _read(os.path.join(usb, "idVendor")) if usb else None
        pid = _read(os.path.join(usb, "idProduct")) if usb else None
        bus = _read(os.path.join(usb, "busnum")) if usb else None
        info = CameraInfo(device=f"/dev/{node}", name=_read(os.path.join(sys_dir, "name")),
                          usb_id=f"{vid}:{pid}" if vid and pid else None,
                          usb_bus=int(bus) if bus and bus.isdigit() else None,
                          usb_product=_read(os.path.join(usb, "product")) if usb else None)
        try:
            v4l2 = query(info.device)
        except OSError as exc:
            if _read(os.path.join(sys_dir, "index")) not in (None, "0"):
                continue  # a secondary node (uvcvideo metadata) of a camera listed already

            reason = {13: "permission denied (add the user to group 'video')", 16: "busy (in use by another program)",
                      2: "no device node"}.get(exc.errno or 0, os.strerror(exc.errno or 0) if exc.errno else str(exc))
            info.modes_error = reason
        else:
            if not v4l2.is_capture:
                continue  # e.g. the uvcvideo metadata node next to each camera
            info.driver = v4l2.driver
            info.modes = [f.text() for f in v4l2.formats]
            if not info.name:
                info.name = v4l2.card
        out.append(info)
    return out


def drm_outputs(root: str = "/") -> list[DrmOutputInfo]:
    out = []
    for path in sorted(glob.glob(os.path.join(root, "sys/class/drm/card*-*")), key=_natural):
        base = os.path.basename(path)
        card, _, connector = base.partition("-")
        modes_text = _read(os.path.join(path, "modes")) or ""
        driver_link = os.path.join(root, "sys/class/drm", card, "device/driver")
        driver = os.path.basename(os.path.realpath(driver_link)) if os.path.exists(driver_link) else None
        out.append(DrmOutputInfo(card=f"/dev/dri/{card}", connector=connector,
                                 status=_read(os.path.join(path, "status")),
                                 enabled=_read(os.path.join(path, "enabled")),
                                 modes=list(dict.fromkeys(m for m in modes_text.splitlines() if m.strip())),
                                 driver=driver))
    return out


def framebuffers(root: str = "/") -> list[FramebufferInfo]:
    out = []
    for node in _nodes(root, "dev/fb[0-9]*", "sys/class/graphics/fb[0-9]*"):
        sys_dir = os.path.join(root, "sys/class/graphics", node)
        out.append(FramebufferInfo(device=f"/dev/{node}", name=_read(os.path.join(sys_dir, "name")),
                                   virtual_size=_read(os.path.join(sys_dir, "virtual_size")),
                                   bits_per_pixel=_read(os.path.join(sys_dir, "bits_per_pixel"))))
    return out


def i2c_buses(root: str = "/") -> list[I2cBusInfo]:
    out = []
    for node in _nodes(root, "dev/i2c-*", "sys/class/i2c-dev/i2c-*"):
        name = (_read(os.path.join(root, "sys/class/i2c-dev", node, "name"))
                or _read(os.path.join(root, "sys/bus/i2c/devices", node, "name")))
        out.append(I2cBusInfo(device=f"/dev/{node}", name=name))
    return out


def discover(root: str = "/", query_modes: Callable[[str], V4l2Info] | None = None) -> Inventory:
    """Everything at once; PureThermal boards (USB 1e4e:0100) are listed as thermal cameras."""
    inv = Inventory(root=root)
    thermal_id = ":".join(PURETHERMAL_USB_ID)
    for cam in video_devices(root, query_modes):
        (inv.thermal_cameras if cam.usb_id == thermal_id else inv.cameras).append(cam)
    inv.drm_outputs = drm_outputs(root)
    inv.framebuffers = framebuffers(root)
    inv.i2c_buses = i2c_buses(root)
    return inv


def usb_bus_neighbours(device: str, root: str = "/") -> tuple[int | None, list[str]]:
    """(USB bus number of ``device``, the other cameras' capture nodes on that bus), from sysfs
    only. Nodes of the same USB device and secondary nodes (sysfs index != 0, e.g. uvcvideo
    metadata) are left out."""
    def usb_of(node: str) -> str | None:
        return _usb_parent(os.path.join(root, "sys/class/video4linux", node), root)

    def bus_of(usb: str | None) -> int | None:
        text = _read(os.path.join(usb, "busnum")) if usb else None
        return int(text) if text and text.isdigit() else None

    node = os.path.basename(device)
    own = usb_of(node)
    bus = bus_of(own)
    if bus is None:
        return None, []
    others = []
    for n in _nodes(root, "dev/video*", "sys/class/video4linux/video*"):
        usb = usb_of(n)
        index = _read(os.path.join(root, "sys/class/video4linux", n, "index"))
        if n != node and usb != own and bus_of(usb) == bus and index in (None, "0"):
            others.append(f"/dev/{n}")
    return bus, others
