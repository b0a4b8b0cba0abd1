"""A fake DRM card: the kernel side of the KMS ioctls, on a memory-mapped temporary file.

Ioctl numbers are the kernel's literal values (amd64/arm64), and every argument is unpacked
and packed here with ``struct`` from the uapi layouts, independently of hardware.kms's ctypes
structures; a size mismatch between the two is an assertion. Arrays behind the structures'
pointers are read and written through those pointers, with the kernel's two-call protocol
(counts first, then arrays of at most the given count).

Dumb buffers live in one temporary file (page-aligned offsets; a pitch padded to 256 bytes,
as real drivers pad); ``mmap`` maps that file. Page flips complete at the next vblank of a
60 Hz clock (CLOCK_MONOTONIC), queueing a DRM_EVENT_FLIP_COMPLETE on the card fd.

Faults: another DRM master; a disconnected connector; a "Broadcast RGB" property that is
absent, settable, or stuck at "Limited 16:235"; flips that never complete; EBUSY on flip;
the card disappearing (ENODEV).
"""

from __future__ import annotations

import ctypes
import errno
import mmap
import struct
import tempfile
import threading
import time

import numpy as np

GET_CAP, SET_MASTER, DROP_MASTER = 0xC010640C, 0x641E, 0x641F
GETRESOURCES, GETCRTC, SETCRTC = 0xC04064A0, 0xC06864A1, 0xC06864A2
GETENCODER, GETCONNECTOR, GETPROPERTY = 0xC01464A6, 0xC05064A7, 0xC04064AA
ADDFB, RMFB, PAGE_FLIP = 0xC01C64AE, 0xC00464AF, 0xC01864B0
CREATE_DUMB, MAP_DUMB, DESTROY_DUMB = 0xC02064B2, 0xC01064B3, 0xC00464B4
OBJ_GETPROPERTIES, OBJ_SETPROPERTY = 0xC02064B9, 0xC01864BA

CARD_RES = struct.Struct("<4Q8I")  # 64
MODEINFO = struct.Struct("<I10H3I32s")  # 68
CONNECTOR = struct.Struct("<4Q12I")  # 80
ENCODER = struct.Struct("<5I")  # 20
CRTC = struct.Struct("<Q7I")  # 36, then a modeinfo: 104
CREATE = struct.Struct("<6IQ")  # 32
MAPD = struct.Struct("<IIQ")  # 16
FBCMD = struct.Struct("<7I")  # 28
FLIP = struct.Struct("<4IQ")  # 24
CAP = struct.Struct("<QQ")  # 16
OBJ_GET = struct.Struct("<QQ3I4x")  # 32
OBJ_SET = struct.Struct("<Q3I4x")  # 24
PROP = struct.Struct("<QQII32sII")  # 64
PROP_ENUM = struct.Struct("<Q32s")  # 40
EVENT = struct.Struct("<IIQIIII")  # 32

CONNECTOR_OBJ = 0xC0C0C0C0
PAGE = mmap.ALLOCATIONGRANULARITY


def mode(w, h, hz, preferred=False, name=None):
    clock = w * h * hz // 1000
    return dict(clock=clock, h=(w, w + 88, w + 132, w + 280, 0), v=(h, h + 4, h + 9, h + 45, 0), vrefresh=hz,
                flags=0x5, type=0x40 | (0x8 if preferred else 0), name=(name or f"{w}x{h}").encode())


def pack_mode(m) -> bytes:
    return MODEINFO.pack(m["clock"], *m["h"], *m["v"], m["vrefresh"], m["flags"], m["type"], m["name"])


class FakeDrmCard:
    def __init__(self, path="/dev/dri/card0", *, connection=1, broadcast_rgb="Automatic",
                 broadcast_rgb_stuck=False, modes=None, other_master=False, period_s=1 / 60, pitch_align=256):
        self.path = path
        self.connection = connection
        self.modes = modes or [mode(1920, 1080, 60, preferred=True), mode(1920, 1080, 50), mode(1280, 720, 60)]
        self.broadcast = broadcast_rgb  # None: the driver has no such property
        self.broadcast_stuck = broadcast_rgb_stuck
        self.rgb_enum = {"Automatic": 0, "Full": 1, "Limited 16:235": 2}
        self.other_master = other_master
        self.unprivileged_never_master = False
        self.period_s = period_s
        self.pitch_align = pitch_align
        self.flip_never_completes = False
        self.flip_ebusy = False
        self.gone = False
        self.master = False
        self.file = tempfile.TemporaryFile()
        self.file_size = 0
        self.dumbs: dict[int, dict] = {}
        self.fbs: dict[int, dict] = {}
        self.next_id = 100
        self.crtc = {"id": 41, "fb": 0, "mode": None, "connectors": []}
        self.connector = {"id": 77, "type": 11, "type_id": 1, "encoder": 31}
        self.other_connector = {"id": 78, "type": 10, "type_id": 1}  # a DisplayPort, listed first
        self.encoder = {"id": 31, "crtc": 0, "possible_crtcs": 0b10}  # CRTC index 1 -> id 41
        self.crtc_ids = [40, 41]
        self.pending = None  # (fb_id, user_data, t_vblank)
        self.events: list[bytes] = []
        self.sequence = 1000
        self.flips = 0
        self.lock = threading.Lock()
        self.log: list[str] = []
        self.maps: list[mmap.mmap] = []
        self.disabled_while_lit: bool | None = None

    # -- syscalls ------------------------------------------------------------------------
    def open(self, path, flags):
        if path != self.path:
            raise OSError(errno.ENOENT, "No such file or directory")
        return 9

    def close(self, fd):
        self.master = False
        self.log.append("close")

    def exists(self, path):
        return path == self.path and not self.gone

    def mmap(self, fd, length, offset):
        if offset % PAGE:
            raise OSError(errno.EINVAL, "unaligned offset")
        if not any(d["offset"] == offset and length <= d["size"] for d in self.dumbs.values()):
            raise OSError(errno.EINVAL, "not a dumb buffer mapping")
        m = mmap.mmap(self.file.fileno(), length, offset=offset)
        self.maps.append(m)
        return m

    def _complete(self) -> None:
        if self.pending is not None and time.monotonic() >= self.pending[2]:
            fb, user_data, t = self.pending
            self.pending = None
            self.crtc["fb"] = fb
            self.sequence += 1
            sec = int(t)
            self.events.append(EVENT.pack(0x02, EVENT.size, user_data, sec, int((t - sec) * 1e6), self.sequence,
                                          self.crtc["id"]))

    def poll_in(self, fd, timeout_s):
        deadline = time.monotonic() + timeout_s
        while True:
            with self.lock:
                self._complete()
                if self.events:
                    return True
                wake = self.pending[2] if self.pending is not None else deadline
            now = time.monotonic()
            if now >= deadline:
                return False
            time.sleep(max(0.0, min(wake, deadline) - now))

    def read(self, fd, n):
        with self.lock:
            self._complete()
            if not self.events:
                raise OSError(errno.EAGAIN, "Resource temporarily unavailable")
            data = b"".join(self.events)
            self.events.clear()
            return data[:n]

    # -- ioctls --------------------------------------------------------------------------
    def ioctl(self, fd, request, arg):
        if self.gone:
            raise OSError(errno.ENODEV, "No such device")
        if isinstance(arg, int):
            size = 0
            buf = None
        else:
            buf = memoryview(arg).cast("B")
            size = len(buf)
        want = (request >> 16) & 0x3FFF
        assert size == want or (want == 0 and isinstance(arg, int)), \
            f"ioctl 0x{request:08X}: argument is {size} bytes, the kernel expects {want}"
        handler = {GET_CAP: self._get_cap, SET_MASTER: self._set_master, DROP_MASTER: self._drop_master,
                   GETRESOURCES: self._resources, GETCONNECTOR: self._connector, GETENCODER: self._encoder,
                   GETCRTC: self._getcrtc, SETCRTC: self._setcrtc, CREATE_DUMB: self._create, MAP_DUMB: self._map,
                   DESTROY_DUMB: self._destroy, ADDFB: self._addfb, RMFB: self._rmfb, PAGE_FLIP: self._flip,
                   OBJ_GETPROPERTIES: self._obj_get, GETPROPERTY: self._getprop,
                   OBJ_SETPROPERTY: self._obj_set}.get(request)
        if handler is None:
            raise OSError(errno.ENOTTY, f"unknown ioctl 0x{request:08X}")
        with self.lock:
            return handler(buf)

    def _need_master(self):
        if not self.master:
            raise OSError(errno.EACCES, "Permission denied")

    def _get_cap(self, buf):
        cap, _ = CAP.unpack(buf)
        buf[:] = CAP.pack(cap, {1: 1, 6: 1}.get(cap, 0))
        return 0

    def _set_master(self, buf):
        # drm_auth.c drm_setmaster_ioctl: the permission check (drm_master_check_perm) comes
        # first, EACCES for a caller without CAP_SYS_ADMIN whose file was never master; then
        # EBUSY if another file is master.
        if self.unprivileged_never_master:
            raise OSError(errno.EACCES, "Permission denied")
        if self.other_master:
            raise OSError(errno.EBUSY, "Device or resource busy")
        self.master = True
        return 0

    def _drop_master(self, buf):
        self.master = False
        return 0

    @staticmethod
    def _put_u32s(ptr, values, room):
        n = min(len(values), room)
        if ptr and n:
            data = struct.pack(f"<{n}I", *values[:n])
            ctypes.memmove(ptr, data, len(data))

    def _resources(self, buf):
        fbp, crtcp, connp, encp, nfb, ncrtc, nconn, nenc, *_ = CARD_RES.unpack(buf)
        conns = [self.other_connector["id"], self.connector["id"]]
        self._put_u32s(crtcp, self.crtc_ids, ncrtc)
        self._put_u32s(connp, conns, nconn)
        self._put_u32s(encp, [self.encoder["id"]], nenc)
        buf[:] = CARD_RES.pack(fbp, crtcp, connp, encp, len(self.fbs), len(self.crtc_ids), len(conns), 1,
                               0, 8192, 0, 8192)
        return 0

    def _connector(self, buf):
        f = list(CONNECTOR.unpack(buf))
        encp, modesp, propsp, valsp, nmodes, nprops, nenc, _, cid = f[:9]
        if cid == self.other_connector["id"]:
            c = self.other_connector
            buf[:] = CONNECTOR.pack(encp, modesp, propsp, valsp, 0, 0, 0, 0, cid, c["type"], c["type_id"], 2,
                                    0, 0, 0, 0)
            return 0
        if cid != self.connector["id"]:
            raise OSError(errno.ENOENT, "no such connector")
        modes = self.modes if self.connection == 1 else []
        if modesp and nmodes:
            data = b"".join(pack_mode(m) for m in modes[:nmodes])
            ctypes.memmove(modesp, data, len(data))
        self._put_u32s(encp, [self.encoder["id"]], nenc)
        c = self.connector
        buf[:] = CONNECTOR.pack(encp, modesp, propsp, valsp, len(modes), 1 if self.broadcast else 0, 1, c["encoder"],
                                cid, c["type"], c["type_id"], self.connection, 520, 290, 0, 0)
        return 0

    def _encoder(self, buf):
        eid, *_ = ENCODER.unpack(buf)
        if eid != self.encoder["id"]:
            raise OSError(errno.ENOENT, "no such encoder")
        e = self.encoder
        buf[:] = ENCODER.pack(eid, 2, e["crtc"], e["possible_crtcs"], 0)
        return 0

    def _getcrtc(self, buf):
        self._complete()
        head = list(CRTC.unpack(buf[:CRTC.size]))
        if head[2] != self.crtc["id"]:
            raise OSError(errno.ENOENT, "no such crtc")
        m = self.crtc["mode"]
        buf[:CRTC.size] = CRTC.pack(head[0], 0, self.crtc["id"], self.crtc["fb"], 0, 0, 256, int(m is not None))
        buf[CRTC.size:] = pack_mode(m) if m is not None else bytes(MODEINFO.size)
        return 0

    def _setcrtc(self, buf):
        self._need_master()
        connp, nconn, crtc_id, fb_id, x, y, _, valid = CRTC.unpack(buf[:CRTC.size])
        if crtc_id != self.crtc["id"]:
            raise OSError(errno.EINVAL, "crtc cannot drive this connector")
        conns = list(struct.unpack(f"<{nconn}I", ctypes.string_at(connp, 4 * nconn))) if nconn else []
        if conns != [self.connector["id"]] or fb_id not in self.fbs or not valid:
            raise OSError(errno.EINVAL, "bad SETCRTC")
        m = MODEINFO.unpack(bytes(buf[CRTC.size:]))
        modes = {pack_mode(mm): mm for mm in self.modes}
        raw = bytes(buf[CRTC.size:])
        if raw not in modes:
            raise OSError(errno.EINVAL, f"mode {m[1]}x{m[6]} not offered")
        fb = self.fbs[fb_id]
        if (fb["width"], fb["height"]) != (m[1], m[6]):
            raise OSError(errno.ENOSPC, "framebuffer does not fit the mode")
        self.pending = None
        self.crtc.update(fb=fb_id, mode=modes[raw], connectors=conns)
        self.log.append(f"setcrtc fb={fb_id}")
        return 0

    def _create(self, buf):
        h, w, bpp, flags, *_ = CREATE.unpack(buf)
        pitch = -(-w * bpp // 8 // self.pitch_align) * self.pitch_align
        size = -(-pitch * h // PAGE) * PAGE
        offset = self.file_size
        self.file_size += size
        self.file.truncate(self.file_size)
        handle = self._id()
        self.dumbs[handle] = dict(offset=offset, size=size, pitch=pitch, width=w, height=h)
        buf[:] = CREATE.pack(h, w, bpp, flags, handle, pitch, size)
        return 0

    def _id(self):
        self.next_id += 1
        return self.next_id

    def _map(self, buf):
        handle, pad, _ = MAPD.unpack(buf)
        if handle not in self.dumbs:
            raise OSError(errno.ENOENT, "no such buffer")
        buf[:] = MAPD.pack(handle, pad, self.dumbs[handle]["offset"])
        return 0

    def _destroy(self, buf):
        (handle,) = struct.unpack("<I", buf)
        self.dumbs.pop(handle, None)
        return 0

    def _addfb(self, buf):
        _, w, h, pitch, bpp, depth, handle = FBCMD.unpack(buf)
        d = self.dumbs.get(handle)
        if d is None or pitch != d["pitch"] or (bpp, depth) != (32, 24) or (w, h) != (d["width"], d["height"]):
            raise OSError(errno.EINVAL, "bad ADDFB")
        fb_id = self._id()
        self.fbs[fb_id] = dict(handle=handle, width=w, height=h, pitch=pitch)
        buf[:] = FBCMD.pack(fb_id, w, h, pitch, bpp, depth, handle)
        return 0

    def _rmfb(self, buf):
        (fb_id,) = struct.unpack("<I", buf)
        if fb_id == self.crtc["fb"]:
            # removing the scanned-out framebuffer disables the CRTC (no signal from then on)
            self.disabled_while_lit = bool(self._pixels(fb_id).any())
            self.crtc.update(fb=0, mode=None)
        self.fbs.pop(fb_id, None)
        return 0

    def _flip(self, buf):
        self._need_master()
        crtc_id, fb_id, flags, _, user_data = FLIP.unpack(buf)
        self._complete()
        if self.flip_ebusy or self.pending is not None:
            raise OSError(errno.EBUSY, "Device or resource busy")
        if crtc_id != self.crtc["id"] or fb_id not in self.fbs or self.crtc["mode"] is None:
            raise OSError(errno.EINVAL, "bad page flip")
        assert flags & 0x01, "the driver must ask for a flip event"
        now = time.monotonic()
        t_vblank = (int(now / self.period_s) + 1) * self.period_s
        if self.flip_never_completes:
            t_vblank = float("inf")
        self.pending = (fb_id, user_data, t_vblank)
        self.flips += 1
        return 0

    def _obj_get(self, buf):
        propsp, valsp, n, obj_id, obj_type = OBJ_GET.unpack(buf)
        assert (obj_id, obj_type) == (self.connector["id"], CONNECTOR_OBJ)
        props = [(501, self.rgb_enum[self.broadcast])] if self.broadcast else []
        k = min(n, len(props))
        if propsp and k:
            ctypes.memmove(propsp, struct.pack(f"<{k}I", *[p for p, _ in props[:k]]), 4 * k)
        if valsp and k:
            ctypes.memmove(valsp, struct.pack(f"<{k}Q", *[v for _, v in props[:k]]), 8 * k)
        buf[:] = OBJ_GET.pack(propsp, valsp, len(props), obj_id, obj_type)
        return 0

    def _getprop(self, buf):
        valsp, enump, prop_id, _, _, nvals, nenum = PROP.unpack(buf)
        if prop_id != 501:
            raise OSError(errno.ENOENT, "no such property")
        items = list(self.rgb_enum.items())
        if enump and nenum:
            data = b"".join(PROP_ENUM.pack(v, k.encode()) for k, v in items[:nenum])
            ctypes.memmove(enump, data, len(data))
        if valsp and nvals:
            data = struct.pack(f"<{min(nvals, 3)}Q", *[v for _, v in items[:nvals]])
            ctypes.memmove(valsp, data, len(data))
        buf[:] = PROP.pack(valsp, enump, prop_id, 1 << 3, b"Broadcast RGB", 3, 3)
        return 0

    def _obj_set(self, buf):
        self._need_master()
        value, prop_id, obj_id, obj_type = OBJ_SET.unpack(buf)
        if prop_id != 501 or obj_id != self.connector["id"] or obj_type != CONNECTOR_OBJ:
            raise OSError(errno.EINVAL, "bad property")
        if not self.broadcast_stuck:
            self.broadcast = {v: k for k, v in self.rgb_enum.items()}[value]
        return 0

    # -- what the tests look at ------------------------------------------------------------
    def scanout(self) -> np.ndarray:
        """(H, W) uint32 XRGB8888 of the buffer the CRTC scans out, read from the file; all zero
        when the CRTC is disabled (no signal)."""
        with self.lock:
            self._complete()
            fb_id = self.crtc["fb"]
        if fb_id == 0:
            return np.zeros((1080, 1920), np.uint32)
        return self._pixels(fb_id)

    def _pixels(self, fb_id: int) -> np.ndarray:
        d = self.dumbs[self.fbs[fb_id]["handle"]]
        self.file.seek(d["offset"])
        raw = np.frombuffer(self.file.read(d["pitch"] * d["height"]), np.uint8)
        return raw.reshape(d["height"], d["pitch"])[:, :4 * d["width"]].copy().view("<u4")
