"""One syscalls object for several fake devices, routed by path (what hardware.rig passes to
every driver), with file descriptors of its own so two fakes never share one."""

from __future__ import annotations


class RoutedSyscalls:
    def __init__(self, **devices):
        self.by_path = {dev.path: dev for dev in devices.values()}
        self.fds: dict[int, tuple[object, int]] = {}
        self.next_fd = 100

    def open(self, path, flags):
        dev = self.by_path.get(path)
        if dev is None:
            raise FileNotFoundError(2, "No such file or directory", path)
        inner = dev.open(path, flags)
        self.next_fd += 1
        self.fds[self.next_fd] = (dev, inner)
        return self.next_fd

    def _dev(self, fd):
        return self.fds[fd]

    def close(self, fd):
        dev, inner = self.fds.pop(fd)
        dev.close(inner)

    def ioctl(self, fd, request, arg):
        dev, inner = self._dev(fd)
        return dev.ioctl(inner, request, arg)

    def mmap(self, fd, length, offset):
        dev, inner = self._dev(fd)
        return dev.mmap(inner, length, offset)

    def poll_in(self, fd, timeout_s):
        dev, inner = self._dev(fd)
        return dev.poll_in(inner, timeout_s)

    def read(self, fd, n):
        dev, inner = self._dev(fd)
        return dev.read(inner, n)
