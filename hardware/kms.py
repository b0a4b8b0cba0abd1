"""Projector image output through DRM/KMS: dumb buffers, page flips and vblank timestamps.

Only the kernel's ioctls (``<drm/drm.h>``, ``<drm/drm_mode.h>``) through ctypes, fcntl and
mmap; no libdrm. Start-up: open the card, become DRM master, find the connector by its
kernel name (``HDMI-A-1``), pick the requested mode, find a CRTC, create two 32-bit XRGB8888
dumb buffers, zero them, set the mode on the dark buffer, force the connector's
"Broadcast RGB" property to "Full" where the driver has one (a limited-range HDMI link maps
0 to 16/255: grey, not black), and read both back.

``show`` draws into the back buffer and page-flips with ``DRM_MODE_PAGE_FLIP_EVENT``; the
kernel's flip-complete event carries the vblank timestamp (CLOCK_MONOTONIC when the driver
reports ``DRM_CAP_TIMESTAMP_MONOTONIC``) and the vblank sequence number.

The screen must not belong to a desktop: the process must be able to become DRM master.
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
import struct
import time
from contextlib import suppress
from dataclasses import dataclass, field

import numpy as np

from hardware.linux_io import Syscalls, errno_name, io, iowr
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout
from labctl.frames import ShownImage

u32 = ctypes.c_uint32
u64 = ctypes.c_uint64
u16 = ctypes.c_uint16

DRM_DISPLAY_MODE_LEN = 32
DRM_PROP_NAME_LEN = 32


class DrmModeModeinfo(ctypes.Structure):
    _fields_ = [("clock", u32), ("hdisplay", u16), ("hsync_start", u16), ("hsync_end", u16), ("htotal", u16),
                ("hskew", u16), ("vdisplay", u16), ("vsync_start", u16), ("vsync_end", u16), ("vtotal", u16),
                ("vscan", u16), ("vrefresh", u32), ("flags", u32), ("type", u32),
                ("name", ctypes.c_char * DRM_DISPLAY_MODE_LEN)]


class DrmModeCardRes(ctypes.Structure):
    _fields_ = [("fb_id_ptr", u64), ("crtc_id_ptr", u64), ("connector_id_ptr", u64), ("encoder_id_ptr", u64),
                ("count_fbs", u32), ("count_crtcs", u32), ("count_connectors", u32), ("count_encoders", u32),
                ("min_width", u32), ("max_width", u32), ("min_height", u32), ("max_height", u32)]


class DrmModeGetConnector(ctypes.Structure):
    _fields_ = [("encoders_ptr", u64), ("modes_ptr", u64), ("props_ptr", u64), ("prop_values_ptr", u64),
                ("count_modes", u32), ("count_props", u32), ("count_encoders", u32), ("encoder_id", u32),
                ("connector_id", u32), ("connector_type", u32), ("connector_type_id", u32), ("connection", u32),
                ("mm_width", u32), ("mm_height", u32), ("subpixel", u32), ("pad", u32)]


class DrmModeGetEncoder(ctypes.Structure):
    _fields_ = [("encoder_id", u32), ("encoder_type", u32), ("crtc_id", u32), ("possible_crtcs", u32),
                ("possible_clones", u32)]


class DrmModeCrtc(ctypes.Structure):
    _fields_ = [("set_connectors_ptr", u64), ("count_connectors", u32), ("crtc_id", u32), ("fb_id", u32),
                ("x", u32), ("y", u32), ("gamma_size", u32), ("mode_valid", u32), ("mode", DrmModeModeinfo)]


class DrmModeCreateDumb(ctypes.Structure):
    _fields_ = [("height", u32), ("width", u32), ("bpp", u32), ("flags", u32), ("handle", u32), ("pitch", u32),
                ("size", u64)]


class DrmModeMapDumb(ctypes.Structure):
    _fields_ = [("handle", u32), ("pad", u32), ("offset", u64)]


class DrmModeDestroyDumb(ctypes.Structure):
    _fields_ = [("handle", u32)]


class DrmModeFbCmd(ctypes.Structure):
    _fields_ = [("fb_id", u32), ("width", u32), ("height", u32), ("pitch", u32), ("bpp", u32), ("depth", u32),
                ("handle", u32)]


class DrmModeCrtcPageFlip(ctypes.Structure):
    _fields_ = [("crtc_id", u32), ("fb_id", u32), ("flags", u32), ("reserved", u32), ("user_data", u64)]


class DrmGetCap(ctypes.Structure):
    _fields_ = [("capability", u64), ("value", u64)]


class DrmModeObjGetProperties(ctypes.Structure):
    _fields_ = [("props_ptr", u64), ("prop_values_ptr", u64), ("count_props", u32), ("obj_id", u32),
                ("obj_type", u32)]


class DrmModeObjSetProperty(ctypes.Structure):
    _fields_ = [("value", u64), ("prop_id", u32), ("obj_id", u32), ("obj_type", u32)]


class DrmModeGetProperty(ctypes.Structure):
    _fields_ = [("values_ptr", u64), ("enum_blob_ptr", u64), ("prop_id", u32), ("flags", u32),
                ("name", ctypes.c_char * DRM_PROP_NAME_LEN), ("count_values", u32), ("count_enum_blobs", u32)]


class DrmModePropertyEnum(ctypes.Structure):
    _fields_ = [("value", u64), ("name", ctypes.c_char * DRM_PROP_NAME_LEN)]


class DrmEventVblank(ctypes.Structure):
    _fields_ = [("type", u32), ("length", u32), ("user_data", u64), ("tv_sec", u32), ("tv_usec", u32),
                ("sequence", u32), ("crtc_id", u32)]


DRM_IOCTL_BASE = "d"
DRM_IOCTL_GET_CAP = iowr(DRM_IOCTL_BASE, 0x0C, ctypes.sizeof(DrmGetCap))
DRM_IOCTL_SET_MASTER = io(DRM_IOCTL_BASE, 0x1E)
DRM_IOCTL_DROP_MASTER = io(DRM_IOCTL_BASE, 0x1F)
DRM_IOCTL_MODE_GETRESOURCES = iowr(DRM_IOCTL_BASE, 0xA0, ctypes.sizeof(DrmModeCardRes))
DRM_IOCTL_MODE_GETCRTC = iowr(DRM_IOCTL_BASE, 0xA1, ctypes.sizeof(DrmModeCrtc))
DRM_IOCTL_MODE_SETCRTC = iowr(DRM_IOCTL_BASE, 0xA2, ctypes.sizeof(DrmModeCrtc))
DRM_IOCTL_MODE_GETENCODER = iowr(DRM_IOCTL_BASE, 0xA6, ctypes.sizeof(DrmModeGetEncoder))
DRM_IOCTL_MODE_GETCONNECTOR = iowr(DRM_IOCTL_BASE, 0xA7, ctypes.sizeof(DrmModeGetConnector))
DRM_IOCTL_MODE_GETPROPERTY = iowr(DRM_IOCTL_BASE, 0xAA, ctypes.sizeof(DrmModeGetProperty))
DRM_IOCTL_MODE_ADDFB = iowr(DRM_IOCTL_BASE, 0xAE, ctypes.sizeof(DrmModeFbCmd))
DRM_IOCTL_MODE_RMFB = iowr(DRM_IOCTL_BASE, 0xAF, ctypes.sizeof(ctypes.c_uint))
DRM_IOCTL_MODE_PAGE_FLIP = iowr(DRM_IOCTL_BASE, 0xB0, ctypes.sizeof(DrmModeCrtcPageFlip))
DRM_IOCTL_MODE_CREATE_DUMB = iowr(DRM_IOCTL_BASE, 0xB2, ctypes.sizeof(DrmModeCreateDumb))
DRM_IOCTL_MODE_MAP_DUMB = iowr(DRM_IOCTL_BASE, 0xB3, ctypes.sizeof(DrmModeMapDumb))
DRM_IOCTL_MODE_DESTROY_DUMB = iowr(DRM_IOCTL_BASE, 0xB4, ctypes.sizeof(DrmModeDestroyDumb))
DRM_IOCTL_MODE_OBJ_GETPROPERTIES = iowr(DRM_IOCTL_BASE, 0xB9, ctypes.sizeof(DrmModeObjGetProperties))
DRM_IOCTL_MODE_OBJ_SETPROPERTY = iowr(DRM_IOCTL_BASE, 0xBA, ctypes.sizeof(DrmModeObjSetProperty))

DRM_CAP_DUMB_BUFFER = 0x1
DRM_CAP_TIMESTAMP_MONOTONIC = 0x6
DRM_MODE_CONNECTED = 1
DRM_MODE_DISCONNECTED = 2
DRM_MODE_UNKNOWNCONNECTION = 3
DRM_MODE_TYPE_PREFERRED = 1 << 3
DRM_MODE_PAGE_FLIP_EVENT = 0x01
DRM_EVENT_VBLANK = 0x01
DRM_EVENT_FLIP_COMPLETE = 0x02
DRM_MODE_OBJECT_CONNECTOR = 0xC0C0C0C0
DRM_MODE_PROP_ENUM = 1 << 3

#: Kernel connector type names (drm_connector.c), by DRM_MODE_CONNECTOR_* value.
CONNECTOR_TYPE_NAMES = {
    0: "Unknown", 1: "VGA", 2: "DVI-I", 3: "DVI-D", 4: "DVI-A", 5: "Composite", 6: "SVIDEO", 7: "LVDS",
    8: "Component", 9: "DIN", 10: "DP", 11: "HDMI-A", 12: "HDMI-B", 13: "TV", 14: "eDP", 15: "Virtual",
    16: "DSI", 17: "DPI", 18: "Writeback", 19: "SPI", 20: "USB",
}
CONNECTION_NAMES = {DRM_MODE_CONNECTED: "connected", DRM_MODE_DISCONNECTED: "disconnected",
                    DRM_MODE_UNKNOWNCONNECTION: "unknown"}
BROADCAST_RGB = "Broadcast RGB"


def connector_name(connector_type: int, connector_type_id: int) -> str:
    """The kernel's name of a connector, e.g. ``HDMI-A-1`` (type 11, id 1)."""
    return f"{CONNECTOR_TYPE_NAMES.get(connector_type, 'Unknown')}-{connector_type_id}"


@dataclass(frozen=True, slots=True)
class DrmEvent:
    type: int
    user_data: int
    t_s: float  # tv_sec + tv_usec / 1e6
    sequence: int
    crtc_id: int


def parse_drm_events(data: bytes) -> list[DrmEvent]:
    """Parse what ``read(card_fd)`` returned: a run of ``struct drm_event`` records.

    Vblank and flip-complete events (``struct drm_event_vblank``, 32 bytes) are decoded;
    other event types are skipped by their length. ValueError on a truncated record.
    """
    out = []
    i = 0
    header = struct.Struct("=II")
    while i < len(data):
        if len(data) - i < header.size:
            raise ValueError(f"truncated DRM event header at byte {i} of {len(data)}")
        ev_type, length = header.unpack_from(data, i)
        if length < header.size or i + length > len(data):
            raise ValueError(f"DRM event at byte {i} claims length {length}, {len(data) - i} bytes left")
        if ev_type in (DRM_EVENT_VBLANK, DRM_EVENT_FLIP_COMPLETE) and length >= ctypes.sizeof(DrmEventVblank):
            ev = DrmEventVblank.from_buffer_copy(data[i:i + ctypes.sizeof(DrmEventVblank)])
            out.append(DrmEvent(ev.type, ev.user_data, ev.tv_sec + ev.tv_usec * 1e-6, ev.sequence, ev.crtc_id))
        i += length
    return out


def mode_text(mode: DrmModeModeinfo) -> str:
    return f"{mode.hdisplay}x{mode.vdisplay}@{mode.vrefresh}"


@dataclass(slots=True)
class _DumbBuffer:
    handle: int
    pitch: int
    size: int
    fb_id: int
    mapping: object  # mmap.mmap
    pixels: np.ndarray | None  # (height, width) uint32 view of the mapping


@dataclass(slots=True)
class DarkCheck:
    """Result of the start-up darkness check of an image output."""

    ok: bool
    buffer_zero: bool  # the displayed buffer reads back all zero
    rgb_range: str  # "full", "limited", "automatic", or "unknown (...)"
    details: dict = field(default_factory=dict)


def set_master_problem(card: str, code: int | None) -> str:
    """Why DRM_IOCTL_SET_MASTER failed, from its errno (``drivers/gpu/drm/drm_auth.c``).

    EBUSY: another file is master (a desktop, X server or compositor holds the card).
    EACCES/EPERM: the permission check failed before the kernel looked for another master: the
    caller lacks CAP_SYS_ADMIN and this file was never master. Since Linux 5.8 an unprivileged
    process may (re)take master only on a file that was master before, which a file is when it
    was opened while no other program held the card; before 5.8 SET_MASTER was root-only.
    """
    if code == errno.EBUSY:
        return (f"cannot become DRM master of {card} ({errno_name(code)}): another program (a desktop, "
                f"X server or compositor) is master of this card")
    if code in (errno.EACCES, errno.EPERM):
        return (f"cannot become DRM master of {card} ({errno_name(code)}): this process is not root "
                f"(no CAP_SYS_ADMIN) and its file of {card} was never master. The kernel gives an "
                f"unprivileged process master only on a file opened while no other program held the "
                f"card (Linux >= 5.8; older kernels: root only), so another program held it when it "
                f"was opened, or the kernel is older than 5.8: stop that program and retry, or run "
                f"with CAP_SYS_ADMIN")
    return f"cannot become DRM master of {card} ({errno_name(code)})"


class KmsOutput:
    """One connector of a DRM card driven with dumb buffers and page flips.

    card: ``/dev/dri/cardN``; connector: kernel name (``HDMI-A-1``); width, height,
    refresh_hz: the mode to set (must be one the connector lists). require_full_range:
    raise at start-up if the driver has a "Broadcast RGB" property that cannot be set to
    "Full". name: the device's name in errors.
    """

    kind = "kms"

    def __init__(self, card: str, connector: str, width: int = 1920, height: int = 1080, refresh_hz: int = 60,
                 *, name: str = "projector", require_full_range: bool = True, syscalls: Syscalls | None = None):
        self.card = card
        self.connector_name = connector
        self.name = name
        self._sys = syscalls or Syscalls()
        self._buffers: list[_DumbBuffer] = []
        self._front = 0
        self._pending_token: int | None = None
        self._token = 0
        self._fd: int | None = None
        self._master = False
        self._require_full = require_full_range
        self.flips_done = 0
        try:
            self._fd = self._sys.open(card, os.O_RDWR)
        except OSError as exc:
            if exc.errno == errno.ENOENT:
                raise DeviceDisconnected(name, f"no DRM card {card} (`labctl devices` lists the outputs)") from None
            if exc.errno == errno.EACCES:
                raise DeviceError(name, f"cannot open {card}: permission denied (add the user to group 'video')") \
                    from None
            raise DeviceError(name, f"cannot open {card}: {errno_name(exc.errno)}") from None
        try:
            self._start(width, height, refresh_hz, require_full_range)
        except BaseException:
            self._release()
            raise

    # -- ioctl plumbing ----------------------------------------------------------------
    def _ioctl(self, request: int, arg, what: str) -> int:
        try:
            return self._sys.ioctl(self._fd, request, arg)
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                raise DeviceDisconnected(self.name, f"{what} on {self.card}: the device went away") from None
            if exc.errno in (errno.EACCES, errno.EPERM):
                raise DeviceError(self.name, f"{what} on {self.card}: {errno_name(exc.errno)}; another program "
                                             f"(a desktop, X server or compositor) is DRM master of this card") \
                    from None
            raise DeviceError(self.name, f"{what} on {self.card}: {errno_name(exc.errno)}") from None

    @staticmethod
    def _array(ctype, n: int):
        arr = (ctype * max(n, 1))()
        return arr, ctypes.addressof(arr)

    def _get_cap(self, capability: int) -> int:
        cap = DrmGetCap(capability, 0)
        self._ioctl(DRM_IOCTL_GET_CAP, cap, f"DRM_IOCTL_GET_CAP({capability})")
        return int(cap.value)

    # -- start-up ----------------------------------------------------------------------
    def _start(self, width: int, height: int, refresh_hz: int, require_full_range: bool) -> None:
        try:
            self._sys.ioctl(self._fd, DRM_IOCTL_SET_MASTER, 0)
        except OSError as exc:
            raise DeviceError(self.name, set_master_problem(self.card, exc.errno)) from None
        self._master = True
        if not self._get_cap(DRM_CAP_DUMB_BUFFER):
            raise DeviceError(self.name, f"{self.card} has no dumb buffers (DRM_CAP_DUMB_BUFFER = 0)")
        self.timestamps_monotonic = bool(self._get_cap(DRM_CAP_TIMESTAMP_MONOTONIC))

        res = DrmModeCardRes()
        self._ioctl(DRM_IOCTL_MODE_GETRESOURCES, res, "DRM_IOCTL_MODE_GETRESOURCES")
        crtcs, crtcs_ptr = self._array(u32, res.count_crtcs)
        conns, conns_ptr = self._array(u32, res.count_connectors)
        encs, encs_ptr = self._array(u32, res.count_encoders)
        n_crtcs, n_conns, n_encs = res.count_crtcs, res.count_connectors, res.count_encoders
        res = DrmModeCardRes(crtc_id_ptr=crtcs_ptr, connector_id_ptr=conns_ptr, encoder_id_ptr=encs_ptr,
                             count_crtcs=n_crtcs, count_connectors=n_conns, count_encoders=n_encs)
        self._ioctl(DRM_IOCTL_MODE_GETRESOURCES, res, "DRM_IOCTL_MODE_GETRESOURCES")
        self._crtc_ids = [crtcs[i] for i in range(min(n_crtcs, res.count_crtcs))]
        conn_ids = [conns[i] for i in range(min(n_conns, res.count_connectors))]

        found = []
        conn = None
        for cid in conn_ids:
            probe = DrmModeGetConnector(connector_id=cid)
            self._ioctl(DRM_IOCTL_MODE_GETCONNECTOR, probe, "DRM_IOCTL_MODE_GETCONNECTOR")
            cname = connector_name(probe.connector_type, probe.connector_type_id)
            found.append(cname)
            if cname == self.connector_name:
                conn = probe
                break
        if conn is None:
            raise DeviceError(self.name, f"{self.card} has no connector {self.connector_name} "
                                         f"(it has: {', '.join(found) or 'none'})")
        self.connector_id = conn.connector_id
        modes, modes_ptr = self._array(DrmModeModeinfo, conn.count_modes)
        conn_encs, conn_encs_ptr = self._array(u32, conn.count_encoders)
        n_modes, n_cencs = conn.count_modes, conn.count_encoders
        conn = DrmModeGetConnector(connector_id=self.connector_id, modes_ptr=modes_ptr, count_modes=n_modes,
                                   encoders_ptr=conn_encs_ptr, count_encoders=n_cencs)
        self._ioctl(DRM_IOCTL_MODE_GETCONNECTOR, conn, "DRM_IOCTL_MODE_GETCONNECTOR")
        if conn.connection != DRM_MODE_CONNECTED:
            state = CONNECTION_NAMES.get(conn.connection, str(conn.connection))
            raise DeviceError(self.name, f"{self.connector_name} on {self.card} is {state}: is the projector "
                                         f"powered and its video cable plugged in?")
        mode_list = [modes[i] for i in range(min(n_modes, conn.count_modes))]
        matching = [m for m in mode_list
                    if m.hdisplay == width and m.vdisplay == height and m.vrefresh == refresh_hz]
        if not matching:
            offered = ", ".join(dict.fromkeys(mode_text(m) for m in mode_list)) or "none"
            raise DeviceError(self.name, f"{self.connector_name} does not offer {width}x{height}@{refresh_hz} "
                                         f"(it offers: {offered})")
        matching.sort(key=lambda m: not (m.type & DRM_MODE_TYPE_PREFERRED))
        self.mode = DrmModeModeinfo.from_buffer_copy(matching[0])
        self.crtc_id = self._find_crtc(conn, [conn_encs[i] for i in range(min(n_cencs, conn.count_encoders))])
        self.width, self.height = width, height

        for _ in range(2):
            self._buffers.append(self._create_buffer(width, height))
        self._rgb = self._force_full_range(require_full_range)

        connectors = (u32 * 1)(self.connector_id)
        crtc = DrmModeCrtc(set_connectors_ptr=ctypes.addressof(connectors), count_connectors=1,
                           crtc_id=self.crtc_id, fb_id=self._buffers[0].fb_id, x=0, y=0, mode_valid=1,
                           mode=self.mode)
        self._ioctl(DRM_IOCTL_MODE_SETCRTC, crtc, "DRM_IOCTL_MODE_SETCRTC")
        self._front = 0

    def _find_crtc(self, conn: DrmModeGetConnector, encoder_ids: list[int]) -> int:
        candidates = ([conn.encoder_id] if conn.encoder_id else []) + [e for e in encoder_ids if e != conn.encoder_id]
        for enc_id in candidates:
            enc = DrmModeGetEncoder(encoder_id=enc_id)
            self._ioctl(DRM_IOCTL_MODE_GETENCODER, enc, "DRM_IOCTL_MODE_GETENCODER")
            if enc.crtc_id:
                return int(enc.crtc_id)
            for i, crtc_id in enumerate(self._crtc_ids):
                if enc.possible_crtcs & (1 << i):
                    return int(crtc_id)
        raise DeviceError(self.name, f"no CRTC can drive {self.connector_name} on {self.card}")

    def _create_buffer(self, width: int, height: int) -> _DumbBuffer:
        create = DrmModeCreateDumb(height=height, width=width, bpp=32)
        self._ioctl(DRM_IOCTL_MODE_CREATE_DUMB, create, "DRM_IOCTL_MODE_CREATE_DUMB")
        if create.pitch < 4 * width or create.size < create.pitch * height:
            raise DeviceError(self.name, f"dumb buffer {width}x{height}: pitch {create.pitch}, size {create.size} "
                                         f"too small")
        fb = DrmModeFbCmd(width=width, height=height, pitch=create.pitch, bpp=32, depth=24, handle=create.handle)
        self._ioctl(DRM_IOCTL_MODE_ADDFB, fb, "DRM_IOCTL_MODE_ADDFB")
        mapping = DrmModeMapDumb(handle=create.handle)
        self._ioctl(DRM_IOCTL_MODE_MAP_DUMB, mapping, "DRM_IOCTL_MODE_MAP_DUMB")
        try:
            mm = self._sys.mmap(self._fd, int(create.size), int(mapping.offset))
        except OSError as exc:
            raise DeviceError(self.name, f"mmap of a dumb buffer on {self.card}: {errno_name(exc.errno)}") from None
        pixels = np.ndarray((height, create.pitch // 4), dtype=np.uint32, buffer=mm)[:, :width]
        pixels[...] = 0
        return _DumbBuffer(int(create.handle), int(create.pitch), int(create.size), int(fb.fb_id), mm, pixels)

    def _connector_properties(self) -> dict[str, tuple[int, int, dict[str, int]]]:
        """name -> (prop_id, current value, {enum name: value}) for the connector."""
        objp = DrmModeObjGetProperties(obj_id=self.connector_id, obj_type=DRM_MODE_OBJECT_CONNECTOR)
        self._ioctl(DRM_IOCTL_MODE_OBJ_GETPROPERTIES, objp, "DRM_IOCTL_MODE_OBJ_GETPROPERTIES")
        n = objp.count_props
        ids, ids_ptr = self._array(u32, n)
        values, values_ptr = self._array(u64, n)
        objp = DrmModeObjGetProperties(props_ptr=ids_ptr, prop_values_ptr=values_ptr, count_props=n,
                                       obj_id=self.connector_id, obj_type=DRM_MODE_OBJECT_CONNECTOR)
        self._ioctl(DRM_IOCTL_MODE_OBJ_GETPROPERTIES, objp, "DRM_IOCTL_MODE_OBJ_GETPROPERTIES")
        out = {}
        for i in range(min(n, objp.count_props)):
            prop = DrmModeGetProperty(prop_id=ids[i])
            self._ioctl(DRM_IOCTL_MODE_GETPROPERTY, prop, "DRM_IOCTL_MODE_GETPROPERTY")
            enums: dict[str, int] = {}
            if prop.flags & DRM_MODE_PROP_ENUM and prop.count_enum_blobs:
                n_enum = prop.count_enum_blobs
                blobs, blobs_ptr = self._array(DrmModePropertyEnum, n_enum)
                vals, vals_ptr = self._array(u64, prop.count_values)
                prop2 = DrmModeGetProperty(prop_id=ids[i], enum_blob_ptr=blobs_ptr, count_enum_blobs=n_enum,
                                           values_ptr=vals_ptr, count_values=prop.count_values)
                self._ioctl(DRM_IOCTL_MODE_GETPROPERTY, prop2, "DRM_IOCTL_MODE_GETPROPERTY")
                enums = {blobs[j].name.decode(errors="replace"): int(blobs[j].value)
                         for j in range(min(n_enum, prop2.count_enum_blobs))}
            out[prop.name.decode(errors="replace")] = (int(ids[i]), int(values[i]), enums)
        return out

    def _force_full_range(self, require: bool) -> str:
        props = self._connector_properties()
        if BROADCAST_RGB not in props:
            return "unknown (the driver has no 'Broadcast RGB' property)"
        prop_id, value, enums = props[BROADCAST_RGB]
        names = {v: k for k, v in enums.items()}
        if names.get(value) != "Full" and "Full" in enums:
            setp = DrmModeObjSetProperty(value=enums["Full"], prop_id=prop_id, obj_id=self.connector_id,
                                         obj_type=DRM_MODE_OBJECT_CONNECTOR)
            self._ioctl(DRM_IOCTL_MODE_OBJ_SETPROPERTY, setp, "set 'Broadcast RGB' to Full")
            prop_id, value, enums = self._connector_properties()[BROADCAST_RGB]
        current = names.get(value, f"value {value}")
        if current != "Full":
            if require:
                raise DeviceError(self.name, f"{self.connector_name}: 'Broadcast RGB' is '{current}' and could not "
                                             f"be set to 'Full' (choices: {', '.join(enums) or 'none'}); a "
                                             f"limited-range link shows black as grey")
            return current.lower()
        return "full"

    # -- public API --------------------------------------------------------------------
    @property
    def size_px(self) -> tuple[int, int]:
        return (self.width, self.height)

    def describe(self) -> dict:
        return {"kind": self.kind, "card": self.card, "connector": self.connector_name,
                "mode": mode_text(self.mode), "crtc_id": self.crtc_id, "rgb_range": self._rgb,
                "timestamps": "CLOCK_MONOTONIC" if self.timestamps_monotonic else "CLOCK_REALTIME"}

    def verify_dark(self) -> DarkCheck:
        """Read back what the CRTC scans out: our front buffer, all zero, in our mode."""
        crtc = DrmModeCrtc(crtc_id=self.crtc_id)
        self._ioctl(DRM_IOCTL_MODE_GETCRTC, crtc, "DRM_IOCTL_MODE_GETCRTC")
        front = self._buffers[self._front]
        scanning_ours = crtc.fb_id == front.fb_id and bool(crtc.mode_valid) and \
            (crtc.mode.hdisplay, crtc.mode.vdisplay) == (self.width, self.height)
        zero = not np.any(front.pixels)
        full = self._rgb == "full" or self._rgb.startswith("unknown") or not self._require_full
        details = {"crtc_fb_id": int(crtc.fb_id), "front_fb_id": front.fb_id, "mode": mode_text(crtc.mode),
                   "scanning_out_dark_buffer": scanning_ours}
        return DarkCheck(ok=scanning_ours and zero and full, buffer_zero=zero, rgb_range=self._rgb, details=details)

    def _write(self, buf: _DumbBuffer, image: np.ndarray) -> None:
        if image.dtype == np.bool_:
            np.copyto(buf.pixels, np.where(image, np.uint32(0x00FFFFFF), np.uint32(0)))
        else:
            np.take(_GREY_TO_XRGB, image, out=buf.pixels)

    def _wait_flip(self, token: int, deadline: float) -> ShownImage:
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or not self._sys.poll_in(self._fd, remaining):
                raise DeviceTimeout(self.name, f"no page-flip event from {self.card} (token {token})")
            try:
                data = self._sys.read(self._fd, 4096)
            except OSError as exc:
                if exc.errno == errno.EAGAIN:
                    continue
                raise DeviceError(self.name, f"reading DRM events from {self.card}: {errno_name(exc.errno)}") \
                    from None
            for ev in parse_drm_events(data):
                if ev.type == DRM_EVENT_FLIP_COMPLETE and ev.user_data == token:
                    return ShownImage(t_flip_s=ev.t_s, sequence=int(ev.sequence))

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        """Draw ``image`` ((height, width) uint8 or bool) and flip to it at the next vblank;
        returns the flip's vblank timestamp and sequence. DeviceTimeout if no flip event
        arrives within ``timeout_s``."""
        if image.shape != (self.height, self.width):
            raise ValueError(f"image shape {image.shape} != output {(self.height, self.width)}")
        if image.dtype not in (np.uint8, np.bool_):
            raise ValueError(f"image dtype {image.dtype} must be uint8 or bool")
        deadline = time.monotonic() + timeout_s
        if self._pending_token is not None:
            self._wait_flip(self._pending_token, deadline)
            self._front = 1 - self._front
            self._pending_token = None
        back = 1 - self._front
        self._write(self._buffers[back], image)
        self._token += 1
        token = self._token
        flip = DrmModeCrtcPageFlip(crtc_id=self.crtc_id, fb_id=self._buffers[back].fb_id,
                                   flags=DRM_MODE_PAGE_FLIP_EVENT, user_data=token)
        self._ioctl(DRM_IOCTL_MODE_PAGE_FLIP, flip, "DRM_IOCTL_MODE_PAGE_FLIP")
        self._pending_token = token
        shown = self._wait_flip(token, deadline)
        self._pending_token = None
        self._front = back
        self.flips_done += 1
        return shown

    def dark(self, timeout_s: float) -> ShownImage:
        """Show an all-zero image; if the flip fails, set the zeroed buffer by a modeset."""
        zero = np.zeros((self.height, self.width), np.uint8)
        try:
            shown = self.show(zero, timeout_s)
        except DeviceError:
            self._pending_token = None
            for b in self._buffers:
                b.pixels[...] = 0
            connectors = (u32 * 1)(self.connector_id)
            crtc = DrmModeCrtc(set_connectors_ptr=ctypes.addressof(connectors), count_connectors=1,
                               crtc_id=self.crtc_id, fb_id=self._buffers[0].fb_id, mode_valid=1, mode=self.mode)
            self._ioctl(DRM_IOCTL_MODE_SETCRTC, crtc, "DRM_IOCTL_MODE_SETCRTC (dark)")
            self._front = 0
            shown = ShownImage(t_flip_s=math.nan, sequence=-1)
        self._buffers[1 - self._front].pixels[...] = 0
        return shown

    def _release(self) -> None:
        for buf in self._buffers:
            with suppress(OSError):
                self._sys.ioctl(self._fd, DRM_IOCTL_MODE_RMFB, ctypes.c_uint(buf.fb_id))
            buf.pixels = None  # drop the numpy view so the mapping can close
            with suppress(BufferError, ValueError):
                buf.mapping.close()
            with suppress(OSError):
                self._sys.ioctl(self._fd, DRM_IOCTL_MODE_DESTROY_DUMB, DrmModeDestroyDumb(buf.handle))
        self._buffers = []
        if self._fd is not None:
            if self._master:
                with suppress(OSError):
                    self._sys.ioctl(self._fd, DRM_IOCTL_DROP_MASTER, 0)
            with suppress(OSError):
                self._sys.close(self._fd)
            self._fd = None

    def close(self) -> None:
        """Leave the output dark and release the buffers and the card."""
        if self._fd is None:
            return
        with suppress(DeviceError):
            self.dark(0.1)
        self._release()


_GREY_TO_XRGB = (np.arange(256, dtype=np.uint32) * np.uint32(0x010101)).astype(np.uint32)
