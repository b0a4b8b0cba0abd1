"""The Linux system calls the drivers use, behind one small injectable object.

Ioctl request numbers are built exactly as ``<asm-generic/ioctl.h>`` builds them
(``_IOC(dir, type, nr, size)``: nr in bits 0-7, type in 8-15, size in 16-29, direction in
30-31), so each driver states its requests the way the kernel headers do.

:class:`Syscalls` is the real implementation (``os``, ``fcntl``, ``mmap``, ``select``). The
drivers take a ``syscalls`` argument so the tests can pass a fake that answers ioctls from a
model of the device and maps a temporary file instead of device memory.
"""

from __future__ import annotations

import errno
import fcntl
import mmap
import os
import select

_IOC_NRBITS = 8
_IOC_TYPEBITS = 8
_IOC_SIZEBITS = 14
_IOC_NRSHIFT = 0
_IOC_TYPESHIFT = _IOC_NRSHIFT + _IOC_NRBITS
_IOC_SIZESHIFT = _IOC_TYPESHIFT + _IOC_TYPEBITS
_IOC_DIRSHIFT = _IOC_SIZESHIFT + _IOC_SIZEBITS

IOC_NONE = 0
IOC_WRITE = 1
IOC_READ = 2


def ioc(direction: int, type_: int | str, nr: int, size: int) -> int:
    """``_IOC(dir, type, nr, size)``; ``type_`` may be the one-character string of the header."""
    if isinstance(type_, str):
        type_ = ord(type_)
    if not 0 <= size < (1 << _IOC_SIZEBITS):
        raise ValueError(f"ioctl argument size {size} does not fit in {_IOC_SIZEBITS} bits")
    return (direction << _IOC_DIRSHIFT) | (type_ << _IOC_TYPESHIFT) | (nr << _IOC_NRSHIFT) | (size << _IOC_SIZESHIFT)


def io(type_: int | str, nr: int) -> int:
    """``_IO(type, nr)``: no argument."""
    return ioc(IOC_NONE, type_, nr, 0)


def ior(type_: int | str, nr: int, size: int) -> int:
    """``_IOR(type, nr, size)``: the kernel writes the argument."""
    return ioc(IOC_READ, type_, nr, size)


def iow(type_: int | str, nr: int, size: int) -> int:
    """``_IOW(type, nr, size)``: the kernel reads the argument."""
    return ioc(IOC_WRITE, type_, nr, size)


def iowr(type_: int | str, nr: int, size: int) -> int:
    """``_IOWR(type, nr, size)``: both."""
    return ioc(IOC_READ | IOC_WRITE, type_, nr, size)


def errno_name(code: int | None) -> str:
    """``"ENOSPC (No space left on device)"`` for an errno value."""
    if code is None:
        return "unknown error"
    return f"{errno.errorcode.get(code, f'errno {code}')} ({os.strerror(code)})"


class Syscalls:
    """The real system calls. Fakes in the tests implement the same methods."""

    def open(self, path: str, flags: int) -> int:
        return os.open(path, flags | os.O_CLOEXEC)

    def close(self, fd: int) -> None:
        os.close(fd)

    def ioctl(self, fd: int, request: int, arg) -> int:
        """``ioctl(fd, request, arg)``; ``arg`` is an int or a writable buffer (a ctypes
        structure or bytearray) that the kernel may fill in place."""
        if isinstance(arg, int):
            return fcntl.ioctl(fd, request, arg)
        return fcntl.ioctl(fd, request, arg, True)

    def mmap(self, fd: int, length: int, offset: int) -> mmap.mmap:
        """A shared read/write mapping of ``length`` bytes at ``offset`` of ``fd``."""
        return mmap.mmap(fd, length, mmap.MAP_SHARED, mmap.PROT_READ | mmap.PROT_WRITE, offset=offset)

    def poll_in(self, fd: int, timeout_s: float) -> bool:
        """True when ``fd`` is readable within ``timeout_s``."""
        poller = select.poll()
        poller.register(fd, select.POLLIN)
        return bool(poller.poll(max(0, int(timeout_s * 1000 + 0.999))))

    def read(self, fd: int, n: int) -> bytes:
        return os.read(fd, n)

    def exists(self, path: str) -> bool:
        return os.path.exists(path)
