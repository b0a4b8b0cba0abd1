"""Projector image output through a Linux framebuffer device (``/dev/fbN``): the fallback
when DRM/KMS is not available.

``<linux/fb.h>``: FBIOGET_VSCREENINFO 0x4600 (``struct fb_var_screeninfo``, 160 bytes),
FBIOGET_FSCREENINFO 0x4602 (``struct fb_fix_screeninfo``, 80 bytes on 64-bit), FBIOBLANK
0x4611. The visible area is memory-mapped and written directly, in whatever true-colour
layout the driver reports (16, 24 or 32 bits per pixel, channel offsets and lengths from
``fb_var_screeninfo``).

There is no page flip and no reliable vsync: ``show`` returns ``t_flip_s = NaN`` and
``sequence = -1``, the image can tear, and the HDMI RGB range cannot be read or set from
here (the dark check reports it as unknown).
"""

from __future__ import annotations

import ctypes
import errno
import math
import os
from contextlib import suppress

import numpy as np

from hardware.kms import DarkCheck
from hardware.linux_io import Syscalls, errno_name
from labctl.errors import DeviceDisconnected, DeviceError
from labctl.frames import ShownImage

u32 = ctypes.c_uint32


class FbBitfield(ctypes.Structure):
    _fields_ = [("offset", u32), ("length", u32), ("msb_right", u32)]


class FbVarScreeninfo(ctypes.Structure):
    _fields_ = [("xres", u32), ("yres", u32), ("xres_virtual", u32), ("yres_virtual", u32), ("xoffset", u32),
                ("yoffset", u32), ("bits_per_pixel", u32), ("grayscale", u32), ("red", FbBitfield),
                ("green", FbBitfield), ("blue", FbBitfield), ("transp", FbBitfield), ("nonstd", u32),
                ("activate", u32), ("height", u32), ("width", u32), ("accel_flags", u32), ("pixclock", u32),
                ("left_margin", u32), ("right_margin", u32), ("upper_margin", u32), ("lower_margin", u32),
                ("hsync_len", u32), ("vsync_len", u32), ("sync", u32), ("vmode", u32), ("rotate", u32),
                ("colorspace", u32), ("reserved", u32 * 4)]


class FbFixScreeninfo(ctypes.Structure):
    _fields_ = [("id", ctypes.c_char * 16), ("smem_start", ctypes.c_ulong), ("smem_len", u32), ("type", u32),
                ("type_aux", u32), ("visual", u32), ("xpanstep", ctypes.c_uint16), ("ypanstep", ctypes.c_uint16),
                ("ywrapstep", ctypes.c_uint16), ("line_length", u32), ("mmio_start", ctypes.c_ulong),
                ("mmio_len", u32), ("accel", u32), ("capabilities", ctypes.c_uint16),
                ("reserved", ctypes.c_uint16 * 2)]


FBIOGET_VSCREENINFO = 0x4600
FBIOPUT_VSCREENINFO = 0x4601
FBIOGET_FSCREENINFO = 0x4602
FBIOBLANK = 0x4611
FB_BLANK_UNBLANK = 0
FB_TYPE_PACKED_PIXELS = 0
FB_VISUAL_TRUECOLOR = 2
FB_VISUAL_DIRECTCOLOR = 4


def grey_lut(var: FbVarScreeninfo) -> np.ndarray:
    """(256,) uint32: the pixel word for grey level v, each channel scaled to its length."""
    v = np.arange(256, dtype=np.uint32)
    out = np.zeros(256, dtype=np.uint32)
    for ch in (var.red, var.green, var.blue):
        if ch.length:
            if ch.msb_right:
                raise ValueError("framebuffers with msb_right channels are not supported")
            out |= (v >> np.uint32(8 - min(ch.length, 8))) << np.uint32(ch.offset)
    return out


class FbdevOutput:
    """A framebuffer device showing (height, width) uint8/bool images as grey.

    device: ``/dev/fbN``; width, height: the resolution the framebuffer must already have
    (set it with the kernel command line or ``fbset``; it is checked, not changed).
    """

    kind = "fbdev"

    def __init__(self, device: str, width: int = 1920, height: int = 1080, *, name: str = "projector",
                 syscalls: Syscalls | None = None):
        self.device = device
        self.name = name
        self._sys = syscalls or Syscalls()
        self._fd = None
        self._mm = None
        self._view = None
        try:
            self._fd = self._sys.open(device, os.O_RDWR)
        except OSError as exc:
            if exc.errno == errno.ENOENT:
                raise DeviceDisconnected(name, f"no framebuffer {device}") from None
            if exc.errno == errno.EACCES:
                raise DeviceError(name, f"cannot open {device}: permission denied (group 'video')") from None
            raise DeviceError(name, f"cannot open {device}: {errno_name(exc.errno)}") from None
        try:
            self._start(width, height)
        except BaseException:
            self._release()
            raise

    def _ioctl(self, request: int, arg, what: str) -> None:
        try:
            self._sys.ioctl(self._fd, request, arg)
        except OSError as exc:
            if exc.errno == errno.ENODEV:
                raise DeviceDisconnected(self.name, f"{what} on {self.device}: the device went away") from None
            raise DeviceError(self.name, f"{what} on {self.device}: {errno_name(exc.errno)}") from None

    def _start(self, width: int, height: int) -> None:
        var = FbVarScreeninfo()
        fix = FbFixScreeninfo()
        self._ioctl(FBIOGET_VSCREENINFO, var, "FBIOGET_VSCREENINFO")
        self._ioctl(FBIOGET_FSCREENINFO, fix, "FBIOGET_FSCREENINFO")
        if (var.xres, var.yres) != (width, height):
            raise DeviceError(self.name, f"{self.device} is {var.xres}x{var.yres}, the rig asks for {width}x{height} "
                                         f"(set the mode with the kernel command line or fbset)")
        if fix.type != FB_TYPE_PACKED_PIXELS or fix.visual not in (FB_VISUAL_TRUECOLOR, FB_VISUAL_DIRECTCOLOR):
            raise DeviceError(self.name, f"{self.device}: unsupported framebuffer type {fix.type} / visual "
                                         f"{fix.visual} (need packed true-colour pixels)")
        bpp = var.bits_per_pixel
        if bpp not in (16, 24, 32):
            raise DeviceError(self.name, f"{self.device}: {bpp} bits per pixel is not supported (16, 24, 32)")
        bytes_per_px = bpp // 8
        rows_needed = var.yoffset + height
        if fix.line_length < width * bytes_per_px or fix.smem_len < fix.line_length * rows_needed:
            raise DeviceError(self.name, f"{self.device}: line length {fix.line_length} / memory {fix.smem_len} "
                                         f"too small for {width}x{height} at {bpp} bpp")
        try:
            self._lut = grey_lut(var)
        except ValueError as exc:
            raise DeviceError(self.name, f"{self.device}: {exc}") from None
        try:
            self._mm = self._sys.mmap(self._fd, int(fix.smem_len), 0)
        except OSError as exc:
            raise DeviceError(self.name, f"mmap of {self.device}: {errno_name(exc.errno)}") from None
        rows = np.ndarray((rows_needed, fix.line_length), dtype=np.uint8, buffer=self._mm)[var.yoffset:]
        self.width, self.height, self.bits_per_pixel = width, height, bpp
        self.fb_id = fix.id.decode(errors="replace")
        if bpp == 32:
            self._view = rows.view(np.uint32)[:, :width]
        elif bpp == 16:
            self._view = rows.view(np.uint16)[:, :width]
            self._lut = self._lut.astype(np.uint16)
        else:  # 24 bpp: three bytes per pixel, little-endian
            self._view = rows[:, :3 * width].reshape(height, width, 3)
            self._lut = np.stack([(self._lut >> np.uint32(8 * k)) & np.uint32(0xFF) for k in range(3)],
                                 axis=1).astype(np.uint8)
        try:
            self._sys.ioctl(self._fd, FBIOBLANK, FB_BLANK_UNBLANK)
        except OSError:
            pass  # not every driver implements blanking
        self._view[...] = 0

    @property
    def size_px(self) -> tuple[int, int]:
        return (self.width, self.height)

    def describe(self) -> dict:
        return {"kind": self.kind, "device": self.device, "id": self.fb_id,
                "mode": f"{self.width}x{self.height}", "bits_per_pixel": self.bits_per_pixel,
                "rgb_range": "unknown", "timestamps": "none"}

    def verify_dark(self) -> DarkCheck:
        zero = not np.any(self._view)
        return DarkCheck(ok=zero, buffer_zero=zero,
                         rgb_range="unknown (fbdev cannot report or set the HDMI RGB range)",
                         details={"device": self.device})

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        if image.shape != (self.height, self.width):
            raise ValueError(f"image shape {image.shape} != output {(self.height, self.width)}")
        if image.dtype == np.bool_:
            image = image.view(np.uint8) * np.uint8(255)
        elif image.dtype != np.uint8:
            raise ValueError(f"image dtype {image.dtype} must be uint8 or bool")
        try:
            self._view[...] = self._lut[image]
        except (ValueError, TypeError) as exc:  # the mapping was closed under us
            raise DeviceError(self.name, f"writing {self.device}: {exc}") from None
        return ShownImage(t_flip_s=math.nan, sequence=-1)

    def dark(self, timeout_s: float) -> ShownImage:
        self._view[...] = 0
        return ShownImage(t_flip_s=math.nan, sequence=-1)

    def _release(self) -> None:
        self._view = None
        if self._mm is not None:
            with suppress(BufferError, ValueError):
                self._mm.close()
            self._mm = None
        if self._fd is not None:
            with suppress(OSError):
                self._sys.close(self._fd)
            self._fd = None

    def close(self) -> None:
        if self._fd is None:
            return
        with suppress(DeviceError, TypeError, ValueError):
            self.dark(0.0)
        self._release()
