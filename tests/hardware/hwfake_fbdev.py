"""A fake framebuffer device: FBIOGET_VSCREENINFO / FBIOGET_FSCREENINFO answered with the
uapi layouts packed here by hand (fb_var_screeninfo: 40 u32; fb_fix_screeninfo: 80 bytes on
LP64 with its padding), and the framebuffer memory a temporary file that ``mmap`` maps."""

from __future__ import annotations

import errno
import mmap
import struct
import tempfile

import numpy as np

FBIOGET_VSCREENINFO, FBIOGET_FSCREENINFO, FBIOBLANK = 0x4600, 0x4602, 0x4611
LAYOUTS = {  # bpp: ((red off, len), (green off, len), (blue off, len))
    32: ((16, 8), (8, 8), (0, 8)),
    24: ((16, 8), (8, 8), (0, 8)),
    16: ((11, 5), (5, 6), (0, 5)),
}


class FakeFbdev:
    def __init__(self, path="/dev/fb0", width=1920, height=1080, bpp=32, line_pad=64, yoffset=0,
                 visual=2, fb_type=0):
        self.path, self.width, self.height, self.bpp = path, width, height, bpp
        self.line_length = width * bpp // 8 + line_pad
        self.yoffset = yoffset
        self.visual, self.fb_type = visual, fb_type
        self.smem_len = self.line_length * (height + yoffset)
        self.file = tempfile.TemporaryFile()
        self.file.truncate(self.smem_len)
        self.blank_calls: list[int] = []

    def open(self, path, flags):
        if path != self.path:
            raise OSError(errno.ENOENT, "No such file or directory")
        return 11

    def close(self, fd):
        pass

    def var_bytes(self) -> bytes:
        (ro, rl), (go, gl), (bo, bl) = LAYOUTS[self.bpp]
        fields = [self.width, self.height, self.width, self.height + self.yoffset, 0, self.yoffset, self.bpp, 0,
                  ro, rl, 0, go, gl, 0, bo, bl, 0, 0, 0, 0]
        fields += [0] * (40 - len(fields))
        return struct.pack("<40I", *fields)

    def fix_bytes(self) -> bytes:
        out = bytearray(80)
        struct.pack_into("<16s", out, 0, b"fakefb")
        struct.pack_into("<Q", out, 16, 0xE000_0000)  # smem_start
        struct.pack_into("<IIII", out, 24, self.smem_len, self.fb_type, 0, self.visual)
        struct.pack_into("<HHH", out, 40, 0, 1, 0)  # xpanstep, ypanstep, ywrapstep
        struct.pack_into("<I", out, 48, self.line_length)
        struct.pack_into("<QII", out, 56, 0, 0, 0)  # mmio_start, mmio_len, accel
        return bytes(out)

    def ioctl(self, fd, request, arg):
        if request == FBIOBLANK:
            self.blank_calls.append(int(arg))
            return 0
        buf = memoryview(arg).cast("B")
        if request == FBIOGET_VSCREENINFO:
            assert len(buf) == 160, f"fb_var_screeninfo is {len(buf)} bytes, the kernel's is 160"
            buf[:] = self.var_bytes()
        elif request == FBIOGET_FSCREENINFO:
            assert len(buf) == 80, f"fb_fix_screeninfo is {len(buf)} bytes, the kernel's is 80 on LP64"
            buf[:] = self.fix_bytes()
        else:
            raise OSError(errno.ENOTTY, "Inappropriate ioctl for device")
        return 0

    def mmap(self, fd, length, offset):
        assert offset == 0 and length == self.smem_len
        return mmap.mmap(self.file.fileno(), length)

    def channels(self) -> np.ndarray:
        """(H, W, 3) raw red, green, blue channel values of the visible rows, from the file."""
        self.file.seek(0)
        raw = np.frombuffer(self.file.read(self.smem_len), np.uint8).reshape(-1, self.line_length)
        rows = raw[self.yoffset:self.yoffset + self.height, :self.width * self.bpp // 8]
        if self.bpp == 24:
            px = rows.reshape(self.height, self.width, 3).astype(np.uint32)
            px = px[..., 0] | px[..., 1] << 8 | px[..., 2] << 16
        else:
            px = rows.copy().view("<u4" if self.bpp == 32 else "<u2").astype(np.uint32)
        return np.stack([(px >> off) & ((1 << length) - 1) for off, length in LAYOUTS[self.bpp]], axis=-1)

    def padding_untouched(self) -> bool:
        """The bytes past each line's pixels (and rows outside the visible area) are still zero."""
        self.file.seek(0)
        raw = np.frombuffer(self.file.read(self.smem_len), np.uint8).reshape(-1, self.line_length)
        visible = raw[self.yoffset:self.yoffset + self.height]
        return not visible[:, self.width * self.bpp // 8:].any() and not raw[:self.yoffset].any()
