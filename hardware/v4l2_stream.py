"""V4L2 memory-mapped streaming on the kernel's own ioctls, with each buffer's sequence
number, timestamp and flags (``<linux/videodev2.h>``; structures for 64-bit Linux, where
``struct timeval`` is two 64-bit fields):

    VIDIOC_QUERYCAP  _IOR('V', 0, struct v4l2_capability)       104 bytes
    VIDIOC_G_FMT     _IOWR('V', 4, struct v4l2_format)          208 bytes
    VIDIOC_S_FMT     _IOWR('V', 5, struct v4l2_format)
    VIDIOC_REQBUFS   _IOWR('V', 8, struct v4l2_requestbuffers)   20 bytes
    VIDIOC_QUERYBUF  _IOWR('V', 9, struct v4l2_buffer)           88 bytes
    VIDIOC_QBUF      _IOWR('V', 15, struct v4l2_buffer)
    VIDIOC_DQBUF     _IOWR('V', 17, struct v4l2_buffer)
    VIDIOC_STREAMON  _IOW('V', 18, int)
    VIDIOC_STREAMOFF _IOW('V', 19, int)
    VIDIOC_G_PARM    _IOWR('V', 21, struct v4l2_streamparm)     204 bytes
    VIDIOC_S_PARM    _IOWR('V', 22, struct v4l2_streamparm)

Why not OpenCV's capture: it hides ``v4l2_buffer.sequence`` and dequeues one buffer per read,
so frames that piled up in the driver's queue come out one by one looking new. Here every
read dequeues everything the driver has filled, keeps the newest, gives the older ones back
at once (counted), and reports the newest buffer's sequence and timestamp.

What the fields mean (uvcvideo): ``sequence`` advances for every frame the camera sent,
including frames dropped because no buffer was queued ("discontinuous sequence numbers
indicate lost frames", uvcvideo since 2.6.37), so drops are counted exactly from its gaps.
``timestamp`` is CLOCK_MONOTONIC (flag V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) taken when the
frame's first USB packet reached the host, not the start of exposure, unless the module's
``hwtimestamps`` option is on (the buffer flags claim start of exposure either way); it is
comparable with ``time.monotonic()``.

:class:`V4l2MmapCapture` has the small ``cv2.VideoCapture`` surface that
:class:`hardware.uvc_capture.UvcStream` drives (``isOpened``, ``set``, ``get``, ``read``,
``release``) plus :attr:`V4l2MmapCapture.last_buffer`; frames come out as raw bytes, (1, N)
uint8, for :func:`hardware.uvc_capture.raw_frame_to_array` to lay out (OpenCV remains only
the MJPG decoder there).
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
import time
from contextlib import suppress
from dataclasses import dataclass

import numpy as np

from hardware.linux_io import Syscalls, errno_name, iow, iowr
from hardware.v4l2_query import V4L2_BUF_TYPE_VIDEO_CAPTURE, V4L2_CAP_DEVICE_CAPS, V4L2_CAP_VIDEO_CAPTURE, \
    VIDIOC_QUERYCAP, V4l2Capability, V4l2Fract

u8 = ctypes.c_uint8
u32 = ctypes.c_uint32


class V4l2PixFormat(ctypes.Structure):
    _fields_ = [("width", u32), ("height", u32), ("pixelformat", u32), ("field", u32), ("bytesperline", u32),
                ("sizeimage", u32), ("colorspace", u32), ("priv", u32), ("flags", u32), ("ycbcr_enc", u32),
                ("quantization", u32), ("xfer_func", u32)]


class _FmtUnion(ctypes.Union):
    # raw_data[200] in the kernel; struct v4l2_window's pointers give the union 8-byte alignment
    _fields_ = [("pix", V4l2PixFormat), ("raw_data", u8 * 200), ("_align", ctypes.c_void_p)]


class V4l2Format(ctypes.Structure):
    _fields_ = [("type", u32), ("fmt", _FmtUnion)]


class V4l2CaptureParm(ctypes.Structure):
    _fields_ = [("capability", u32), ("capturemode", u32), ("timeperframe", V4l2Fract), ("extendedmode", u32),
                ("readbuffers", u32), ("reserved", u32 * 4)]


class _ParmUnion(ctypes.Union):
    _fields_ = [("capture", V4l2CaptureParm), ("raw_data", u8 * 200)]


class V4l2Streamparm(ctypes.Structure):
    _fields_ = [("type", u32), ("parm", _ParmUnion)]


class V4l2Requestbuffers(ctypes.Structure):
    _fields_ = [("count", u32), ("type", u32), ("memory", u32), ("capabilities", u32), ("flags", u8),
                ("reserved", u8 * 3)]


class Timeval64(ctypes.Structure):
    """``struct timeval`` on 64-bit Linux: seconds and microseconds, 64 bits each."""

    _fields_ = [("tv_sec", ctypes.c_int64), ("tv_usec", ctypes.c_int64)]


class V4l2Timecode(ctypes.Structure):
    _fields_ = [("type", u32), ("flags", u32), ("frames", u8), ("seconds", u8), ("minutes", u8), ("hours", u8),
                ("userbits", u8 * 4)]


class _BufferM(ctypes.Union):
    _fields_ = [("offset", u32), ("userptr", ctypes.c_ulong), ("planes", ctypes.c_void_p), ("fd", ctypes.c_int32)]


class _BufferTail(ctypes.Union):
    _fields_ = [("request_fd", ctypes.c_int32), ("reserved", u32)]


class V4l2Buffer(ctypes.Structure):
    _anonymous_ = ("tail",)
    _fields_ = [("index", u32), ("type", u32), ("bytesused", u32), ("flags", u32), ("field", u32),
                ("timestamp", Timeval64), ("timecode", V4l2Timecode), ("sequence", u32), ("memory", u32),
                ("m", _BufferM), ("length", u32), ("reserved2", u32), ("tail", _BufferTail)]


VIDIOC_G_FMT = iowr("V", 4, ctypes.sizeof(V4l2Format))
VIDIOC_S_FMT = iowr("V", 5, ctypes.sizeof(V4l2Format))
VIDIOC_REQBUFS = iowr("V", 8, ctypes.sizeof(V4l2Requestbuffers))
VIDIOC_QUERYBUF = iowr("V", 9, ctypes.sizeof(V4l2Buffer))
VIDIOC_QBUF = iowr("V", 15, ctypes.sizeof(V4l2Buffer))
VIDIOC_DQBUF = iowr("V", 17, ctypes.sizeof(V4l2Buffer))
VIDIOC_STREAMON = iow("V", 18, ctypes.sizeof(ctypes.c_int))
VIDIOC_STREAMOFF = iow("V", 19, ctypes.sizeof(ctypes.c_int))
VIDIOC_G_PARM = iowr("V", 21, ctypes.sizeof(V4l2Streamparm))
VIDIOC_S_PARM = iowr("V", 22, ctypes.sizeof(V4l2Streamparm))

V4L2_CAP_STREAMING = 0x04000000
V4L2_MEMORY_MMAP = 1
V4L2_FIELD_ANY = 0
V4L2_BUF_FLAG_ERROR = 0x00000040
V4L2_BUF_FLAG_TIMESTAMP_MASK = 0x0000E000
V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC = 0x00002000
V4L2_BUF_FLAG_TSTAMP_SRC_MASK = 0x00070000
V4L2_BUF_FLAG_TSTAMP_SRC_SOE = 0x00010000

# cv2 property ids this capture answers (the values of hardware.uvc_capture)
_POS_MSEC, _WIDTH, _HEIGHT, _FPS, _FOURCC, _CONVERT_RGB, _BUFFERSIZE, _READ_TIMEOUT = 0, 3, 4, 5, 6, 16, 38, 54


@dataclass(frozen=True, slots=True)
class BufferInfo:
    """The dequeued buffer a frame came from.

    sequence: the driver's frame sequence number (u32). t_s: its timestamp, s (CLOCK_MONOTONIC
    when ``monotonic``). flags: ``v4l2_buffer.flags``. bytesused: payload size.
    skipped: older filled buffers dequeued in the same read and given back unread.
    """

    sequence: int
    t_s: float
    flags: int
    bytesused: int
    skipped: int

    @property
    def monotonic(self) -> bool:
        return self.flags & V4L2_BUF_FLAG_TIMESTAMP_MASK == V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC


def sequence_gap(previous: int, current: int) -> int:
    """Frames the driver lost between two buffers' u32 sequence numbers (wrap-around safe)."""
    return max(0, ((current - previous) & 0xFFFFFFFF) - 1)


class V4l2MmapCapture:
    """One V4L2 capture node streamed through memory-mapped buffers.

    device: ``/dev/videoN``. buffers: how many buffers to ask for (the driver may grant
    another number). syscalls: the system calls (tests pass a fake device).
    Not thread-safe: one thread creates, reads and releases it (as UvcStream does).
    """

    def __init__(self, device: str, api: int | None = None, *, buffers: int = 4, syscalls: Syscalls | None = None):
        self.device = device
        self._sys = syscalls or Syscalls()
        self._want_buffers = buffers
        self._fd: int | None = None
        self._fmt = V4l2Format()
        self._fps = 0.0
        self._maps: list = []
        self._streaming = False
        self.open_error: int | None = None
        self.stream_error: int | None = None
        self.last_buffer: BufferInfo | None = None
        self.error_buffers = 0
        self.read_timeout_s = 1.0
        self._failed = False
        try:
            self._fd = self._sys.open(device, os.O_RDWR | os.O_NONBLOCK)
            cap = V4l2Capability()
            self._sys.ioctl(self._fd, VIDIOC_QUERYCAP, cap)
        except OSError as exc:
            self.open_error = exc.errno
            self._close_fd()
            return
        caps = cap.device_caps if cap.capabilities & V4L2_CAP_DEVICE_CAPS else cap.capabilities
        if not (caps & V4L2_CAP_VIDEO_CAPTURE and caps & V4L2_CAP_STREAMING):
            self.open_error = errno.ENOTTY  # not a streaming capture node (e.g. uvcvideo's metadata node)
            self._close_fd()
            return
        self._get_format()

    # -- cv2.VideoCapture surface ------------------------------------------------------
    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self._fd is not None

    def set(self, prop: int, value: float) -> bool:
        if self._fd is None or self._streaming:
            return False
        try:
            if prop in (_FOURCC, _WIDTH, _HEIGHT):
                want = V4l2Format(type=V4L2_BUF_TYPE_VIDEO_CAPTURE)
                ctypes.memmove(ctypes.addressof(want), ctypes.addressof(self._fmt), ctypes.sizeof(V4l2Format))
                pix = want.fmt.pix
                if prop == _FOURCC:
                    pix.pixelformat = int(value)
                elif prop == _WIDTH:
                    pix.width = int(value)
                else:
                    pix.height = int(value)
                pix.field = V4L2_FIELD_ANY
                pix.bytesperline = 0
                self._sys.ioctl(self._fd, VIDIOC_S_FMT, want)  # the driver writes back what it chose
                self._fmt = want
            elif prop == _FPS:
                parm = V4l2Streamparm(type=V4L2_BUF_TYPE_VIDEO_CAPTURE)
                frac = interval_for_rate(float(value))
                parm.parm.capture.timeperframe = V4l2Fract(*frac)
                self._sys.ioctl(self._fd, VIDIOC_S_PARM, parm)
                self._fps = _rate(parm.parm.capture.timeperframe)
            elif prop == _BUFFERSIZE:
                self._want_buffers = int(value)
            elif prop == _READ_TIMEOUT:
                self.read_timeout_s = float(value) / 1000.0
            elif prop != _CONVERT_RGB:  # frames are always raw here
                return False
        except OSError:
            return False
        return True

    def get(self, prop: int) -> float:
        pix = self._fmt.fmt.pix
        if prop == _FOURCC:
            return float(pix.pixelformat)
        if prop == _WIDTH:
            return float(pix.width)
        if prop == _HEIGHT:
            return float(pix.height)
        if prop == _FPS:
            if not self._fps and self._fd is not None:
                parm = V4l2Streamparm(type=V4L2_BUF_TYPE_VIDEO_CAPTURE)
                try:
                    self._sys.ioctl(self._fd, VIDIOC_G_PARM, parm)
                    self._fps = _rate(parm.parm.capture.timeperframe)
                except OSError:
                    pass
            return self._fps
        if prop == _CONVERT_RGB:
            return 0.0
        if prop == _POS_MSEC:
            return 1000.0 * self.last_buffer.t_s if self.last_buffer is not None else 0.0
        return -1.0

    def read(self):
        """(True, (1, bytesused) uint8 copy of the newest filled buffer) or (False, None) when
        streaming cannot start (``stream_error``), the device went away, or nothing arrived
        within ``read_timeout_s``."""
        if self._fd is None or self._failed:
            return False, None
        try:
            if not self._streaming:
                try:
                    self._start()
                except OSError:
                    self._failed = True  # REQBUFS/mmap/STREAMON refused (ENOSPC: USB bandwidth)
                    raise
            deadline = time.monotonic() + self.read_timeout_s
            newest, skipped = None, 0
            while newest is None:  # only error buffers dequeued: wait on for a good one
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._sys.poll_in(self._fd, remaining):
                    return False, None
                newest, skipped = self._drain()
            data = np.frombuffer(self._maps[newest.index], np.uint8, newest.bytesused).copy()
            self._queue(newest.index)
        except OSError as exc:
            self.stream_error = exc.errno
            return False, None
        t_s = newest.timestamp.tv_sec + newest.timestamp.tv_usec * 1e-6
        self.last_buffer = BufferInfo(int(newest.sequence), t_s, int(newest.flags), int(newest.bytesused), skipped)
        return True, data.reshape(1, -1)

    def _drain(self) -> tuple["V4l2Buffer | None", int]:
        """Dequeue every filled buffer; requeue all but the newest good one at once.
        Returns (newest good buffer or None, how many good ones were given back unread)."""
        newest: V4l2Buffer | None = None
        skipped = 0
        while True:
            buf = V4l2Buffer(type=V4L2_BUF_TYPE_VIDEO_CAPTURE, memory=V4L2_MEMORY_MMAP)
            try:
                self._sys.ioctl(self._fd, VIDIOC_DQBUF, buf)
            except OSError as exc:
                if exc.errno == errno.EAGAIN:
                    break
                raise
            if buf.flags & V4L2_BUF_FLAG_ERROR:
                self.error_buffers += 1
                self._queue(buf.index)
                continue
            if newest is not None:
                skipped += 1
                self._queue(newest.index)
            newest = buf
        return newest, skipped

    def release(self) -> None:
        if self._fd is None:
            return
        if self._streaming:
            with suppress(OSError):
                self._sys.ioctl(self._fd, VIDIOC_STREAMOFF, ctypes.c_int(V4L2_BUF_TYPE_VIDEO_CAPTURE))
            self._streaming = False
        for m in self._maps:
            with suppress(BufferError, ValueError):
                m.close()
        self._maps = []
        self._close_fd()

    # -- internals ---------------------------------------------------------------------
    def _close_fd(self) -> None:
        if self._fd is not None:
            with suppress(OSError):
                self._sys.close(self._fd)
            self._fd = None

    def _get_format(self) -> None:
        fmt = V4l2Format(type=V4L2_BUF_TYPE_VIDEO_CAPTURE)
        try:
            self._sys.ioctl(self._fd, VIDIOC_G_FMT, fmt)
            self._fmt = fmt
        except OSError:
            pass

    def _queue(self, index: int) -> None:
        buf = V4l2Buffer(type=V4L2_BUF_TYPE_VIDEO_CAPTURE, memory=V4L2_MEMORY_MMAP, index=index)
        self._sys.ioctl(self._fd, VIDIOC_QBUF, buf)

    def _start(self) -> None:
        req = V4l2Requestbuffers(count=self._want_buffers, type=V4L2_BUF_TYPE_VIDEO_CAPTURE, memory=V4L2_MEMORY_MMAP)
        self._sys.ioctl(self._fd, VIDIOC_REQBUFS, req)
        if req.count < 1:
            raise OSError(errno.ENOMEM, f"VIDIOC_REQBUFS granted no buffers on {self.device}")
        for i in range(req.count):
            buf = V4l2Buffer(type=V4L2_BUF_TYPE_VIDEO_CAPTURE, memory=V4L2_MEMORY_MMAP, index=i)
            self._sys.ioctl(self._fd, VIDIOC_QUERYBUF, buf)
            self._maps.append(self._sys.mmap(self._fd, buf.length, buf.m.offset))
        for i in range(req.count):
            self._queue(i)
        self._sys.ioctl(self._fd, VIDIOC_STREAMON, ctypes.c_int(V4L2_BUF_TYPE_VIDEO_CAPTURE))
        self._streaming = True

    def describe_error(self) -> str | None:
        """The errno that stopped opening or streaming, as text, or None."""
        code = self.stream_error if self.stream_error is not None else self.open_error
        return None if code is None else errno_name(code)


def _rate(frac: V4l2Fract) -> float:
    return frac.denominator / frac.numerator if frac.numerator else 0.0


def interval_for_rate(fps: float) -> tuple[int, int]:
    """Frame interval as (numerator, denominator) for ``fps``: 1/fps exactly for integer
    rates, else in thousandths (8.7 fps -> 1000/8700)."""
    if fps <= 0 or not math.isfinite(fps):
        raise ValueError(f"a frame rate must be positive (got {fps!r})")
    if float(fps).is_integer():
        return 1, int(fps)
    return 1000, int(round(fps * 1000))
