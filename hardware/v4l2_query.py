"""What a V4L2 device node offers, from its ioctls (``<linux/videodev2.h>``): capabilities,
pixel formats, frame sizes and frame intervals. Read-only: nothing is configured or streamed.

    VIDIOC_QUERYCAP            _IOR('V', 0, struct v4l2_capability)      104 bytes
    VIDIOC_ENUM_FMT            _IOWR('V', 2, struct v4l2_fmtdesc)         64 bytes
    VIDIOC_ENUM_FRAMESIZES     _IOWR('V', 74, struct v4l2_frmsizeenum)    44 bytes
    VIDIOC_ENUM_FRAMEINTERVALS _IOWR('V', 75, struct v4l2_frmivalenum)    52 bytes
"""

from __future__ import annotations

import ctypes
import errno
import os
from dataclasses import dataclass, field

from hardware.linux_io import Syscalls, ior, iowr
from hardware.uvc_capture import fourcc_text

u32 = ctypes.c_uint32


class V4l2Capability(ctypes.Structure):
    _fields_ = [("driver", ctypes.c_char * 16), ("card", ctypes.c_char * 32), ("bus_info", ctypes.c_char * 32),
                ("version", u32), ("capabilities", u32), ("device_caps", u32), ("reserved", u32 * 3)]


class V4l2Fmtdesc(ctypes.Structure):
    _fields_ = [("index", u32), ("type", u32), ("flags", u32), ("description", ctypes.c_char * 32),
                ("pixelformat", u32), ("mbus_code", u32), ("reserved", u32 * 3)]


class V4l2FrmsizeDiscrete(ctypes.Structure):
    _fields_ = [("width", u32), ("height", u32)]


class V4l2FrmsizeStepwise(ctypes.Structure):
    _fields_ = [("min_width", u32), ("max_width", u32), ("step_width", u32), ("min_height", u32),
                ("max_height", u32), ("step_height", u32)]


class _FrmsizeUnion(ctypes.Union):
    _fields_ = [("discrete", V4l2FrmsizeDiscrete), ("stepwise", V4l2FrmsizeStepwise)]


class V4l2Frmsizeenum(ctypes.Structure):
    _anonymous_ = ("u",)
    _fields_ = [("index", u32), ("pixel_format", u32), ("type", u32), ("u", _FrmsizeUnion), ("reserved", u32 * 2)]


class V4l2Fract(ctypes.Structure):
    _fields_ = [("numerator", u32), ("denominator", u32)]


class V4l2FrmivalStepwise(ctypes.Structure):
    _fields_ = [("min", V4l2Fract), ("max", V4l2Fract), ("step", V4l2Fract)]


class _FrmivalUnion(ctypes.Union):
    _fields_ = [("discrete", V4l2Fract), ("stepwise", V4l2FrmivalStepwise)]


class V4l2Frmivalenum(ctypes.Structure):
    _anonymous_ = ("u",)
    _fields_ = [("index", u32), ("pixel_format", u32), ("width", u32), ("height", u32), ("type", u32),
                ("u", _FrmivalUnion), ("reserved", u32 * 2)]


VIDIOC_QUERYCAP = ior("V", 0, ctypes.sizeof(V4l2Capability))
VIDIOC_ENUM_FMT = iowr("V", 2, ctypes.sizeof(V4l2Fmtdesc))
VIDIOC_ENUM_FRAMESIZES = iowr("V", 74, ctypes.sizeof(V4l2Frmsizeenum))
VIDIOC_ENUM_FRAMEINTERVALS = iowr("V", 75, ctypes.sizeof(V4l2Frmivalenum))

V4L2_CAP_VIDEO_CAPTURE = 0x00000001
V4L2_CAP_META_CAPTURE = 0x00800000
V4L2_CAP_DEVICE_CAPS = 0x80000000
V4L2_BUF_TYPE_VIDEO_CAPTURE = 1
V4L2_FRMSIZE_TYPE_DISCRETE = 1
V4L2_FRMIVAL_TYPE_DISCRETE = 1
MAX_ENUM = 256  # guard against drivers that never return EINVAL


@dataclass(slots=True)
class V4l2Format:
    fourcc: str
    description: str
    sizes: list[tuple[int, int, list[float]]] = field(default_factory=list)  # (w, h, [fps...])
    stepwise: str = ""  # a description when the sizes are a range instead of a list

    def text(self) -> str:
        if self.stepwise:
            return f"{self.fourcc.strip()} {self.stepwise}"
        parts = []
        for w, h, rates in self.sizes:
            rate = ",".join(f"{r:g}" for r in rates) if rates else "?"
            parts.append(f"{w}x{h}@{rate}")
        return f"{self.fourcc.strip()} " + " ".join(parts)


@dataclass(slots=True)
class V4l2Info:
    driver: str
    card: str
    bus_info: str
    is_capture: bool
    formats: list[V4l2Format]


def query_device(path: str, syscalls: Syscalls | None = None) -> V4l2Info:
    """Open ``path`` read-only-ish (O_RDWR | O_NONBLOCK, as V4L2 tools do) and enumerate it.

    OSError propagates (ENOENT, EACCES, EBUSY) so the caller can say why."""
    sys_ = syscalls or Syscalls()
    fd = sys_.open(path, os.O_RDWR | os.O_NONBLOCK)
    try:
        cap = V4l2Capability()
        sys_.ioctl(fd, VIDIOC_QUERYCAP, cap)
        caps = cap.device_caps if cap.capabilities & V4L2_CAP_DEVICE_CAPS else cap.capabilities
        info = V4l2Info(cap.driver.decode(errors="replace"), cap.card.decode(errors="replace"),
                        cap.bus_info.decode(errors="replace"), bool(caps & V4L2_CAP_VIDEO_CAPTURE), [])
        if not info.is_capture:
            return info
        for i in range(MAX_ENUM):
            desc = V4l2Fmtdesc(index=i, type=V4L2_BUF_TYPE_VIDEO_CAPTURE)
            if not _try(sys_, fd, VIDIOC_ENUM_FMT, desc):
                break
            fmt = V4l2Format(fourcc_text(desc.pixelformat), desc.description.decode(errors="replace"))
            _enum_sizes(sys_, fd, desc.pixelformat, fmt)
            info.formats.append(fmt)
        return info
    finally:
        sys_.close(fd)


def _try(sys_: Syscalls, fd: int, request: int, arg) -> bool:
    """True if the ioctl succeeded; False at the end of an enumeration (EINVAL)."""
    try:
        sys_.ioctl(fd, request, arg)
        return True
    except OSError as exc:
        if exc.errno in (errno.EINVAL, errno.ENOTTY):
            return False
        raise


def _enum_sizes(sys_: Syscalls, fd: int, pixfmt: int, fmt: V4l2Format) -> None:
    for j in range(MAX_ENUM):
        size = V4l2Frmsizeenum(index=j, pixel_format=pixfmt)
        if not _try(sys_, fd, VIDIOC_ENUM_FRAMESIZES, size):
            return
        if size.type != V4L2_FRMSIZE_TYPE_DISCRETE:
            s = size.stepwise
            fmt.stepwise = (f"{s.min_width}x{s.min_height} to {s.max_width}x{s.max_height} "
                            f"(step {s.step_width}x{s.step_height})")
            return
        w, h = size.discrete.width, size.discrete.height
        rates = []
        for k in range(MAX_ENUM):
            ival = V4l2Frmivalenum(index=k, pixel_format=pixfmt, width=w, height=h)
            if not _try(sys_, fd, VIDIOC_ENUM_FRAMEINTERVALS, ival):
                break
            if ival.type != V4L2_FRMIVAL_TYPE_DISCRETE:
                lo, hi = ival.stepwise.max, ival.stepwise.min  # longest interval = lowest rate
                if lo.numerator and hi.numerator:
                    rates = [lo.denominator / lo.numerator, hi.denominator / hi.numerator]
                break
            f = ival.discrete
            if f.numerator:
                rates.append(round(f.denominator / f.numerator, 3))
        fmt.sizes.append((int(w), int(h), rates))
