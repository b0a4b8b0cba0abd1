"""One device on a Linux i2c-dev bus (``/dev/i2c-N``), through the ``I2C_RDWR`` ioctl.

Structures and request numbers are those of ``<linux/i2c-dev.h>`` and ``<linux/i2c.h>``:

    struct i2c_msg { __u16 addr; __u16 flags; __u16 len; __u8 *buf; };          (16 bytes)
    struct i2c_rdwr_ioctl_data { struct i2c_msg *msgs; __u32 nmsgs; };          (16 bytes)
    I2C_RETRIES 0x0701, I2C_TIMEOUT 0x0702 (units of 10 ms), I2C_FUNCS 0x0705, I2C_RDWR 0x0707

A read is a write of the command bytes followed by a read, either as two transactions
(stop, then start: what TI's DLPC sample code does through its USB bridge) or as one
``I2C_RDWR`` with a repeated start (``repeated_start=True``).

``I2C_TIMEOUT`` and ``I2C_RETRIES`` set the adapter's timeout and retry count: they apply to
the whole bus (every device on it, every program using it), not to one device, so they are
set only when asked (``adapter_timeout_s``, ``adapter_retries``); otherwise the adapter
keeps its driver's defaults.

Every transfer has a deadline. The kernel bounds a transfer by the adapter timeout
(``I2C_TIMEOUT``), but a USB-I2C bridge can block for much longer, and Python cannot
interrupt an ioctl; so transfers run on one worker thread per device and the caller waits at
most ``timeout_s``. A transfer that overruns raises :class:`~labctl.errors.DeviceTimeout`;
until the stuck one returns, further calls fail at once instead of queueing behind it.
"""

from __future__ import annotations

import ctypes
import errno
import os
import queue
import threading
import time
from contextlib import suppress
from typing import Protocol

from hardware.linux_io import Syscalls, errno_name
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout

I2C_RETRIES = 0x0701
I2C_TIMEOUT = 0x0702
I2C_SLAVE = 0x0703
I2C_FUNCS = 0x0705
I2C_RDWR = 0x0707
I2C_M_RD = 0x0001
I2C_FUNC_I2C = 0x00000001
I2C_RDWR_IOCTL_MAX_MSGS = 42  # the kernel's limit on nmsgs


class I2cMsg(ctypes.Structure):
    """``struct i2c_msg``."""

    _fields_ = [("addr", ctypes.c_uint16), ("flags", ctypes.c_uint16), ("len", ctypes.c_uint16),
                ("buf", ctypes.POINTER(ctypes.c_uint8))]


class I2cRdwrIoctlData(ctypes.Structure):
    """``struct i2c_rdwr_ioctl_data``."""

    _fields_ = [("msgs", ctypes.POINTER(I2cMsg)), ("nmsgs", ctypes.c_uint32)]


class I2cTransport(Protocol):
    """What a command codec needs from a bus: one device, writes and write-then-reads."""

    def write(self, data: bytes, timeout_s: float) -> None: ...

    def write_read(self, data: bytes, n_read: int, timeout_s: float) -> bytes: ...

    def close(self) -> None: ...


def _errno_error(device: str, where: str, exc: OSError) -> DeviceError:
    code = exc.errno
    if code in (errno.ENXIO, errno.EREMOTEIO):
        return DeviceError(device, f"{where}: no ACK ({errno_name(code)}): the device is off, "
                                   f"not on this bus, or at another address")
    if code == errno.ETIMEDOUT:
        return DeviceTimeout(device, f"{where}: the bus adapter timed out ({errno_name(code)})")
    if code in (errno.ENODEV, errno.ESHUTDOWN, errno.ENOENT):
        return DeviceDisconnected(device, f"{where}: the bus went away ({errno_name(code)}); "
                                          f"USB-I2C bridge unplugged?")
    if code == errno.EAGAIN:
        return DeviceError(device, f"{where}: bus busy or arbitration lost ({errno_name(code)})")
    if code in (errno.EOPNOTSUPP, errno.ENOTTY, errno.EINVAL):
        return DeviceError(device, f"{where}: the adapter refused the transfer ({errno_name(code)}); "
                                   f"it may not support plain I2C (I2C_RDWR)")
    return DeviceError(device, f"{where}: {errno_name(code)}")


class I2cDevice:
    """The device at 7-bit ``address`` on the i2c-dev bus ``bus_path``.

    name: the device's name in errors (the rig's name, e.g. ``projector``).
    adapter_timeout_s: if given, set as the adapter's timeout (I2C_TIMEOUT, rounded up to
    10 ms); adapter_retries: if given, the adapter's retry count (I2C_RETRIES). Both change
    the whole adapter for every device and program on it; None leaves them as they are.
    """

    def __init__(self, bus_path: str, address: int, *, name: str = "i2c", repeated_start: bool = False,
                 adapter_timeout_s: float | None = None, adapter_retries: int | None = None,
                 syscalls: Syscalls | None = None):
        if not 0x03 <= address <= 0x77:
            raise ValueError(f"7-bit I2C address must be 0x03..0x77 (got 0x{address:X})")
        self.bus_path = bus_path
        self.address = address
        self.name = name
        self.repeated_start = repeated_start
        self._sys = syscalls or Syscalls()
        self._where = f"{bus_path} @0x{address:02X}"
        try:
            self._fd = self._sys.open(bus_path, os.O_RDWR)
        except OSError as exc:
            if exc.errno == errno.EACCES:
                raise DeviceError(name, f"cannot open {bus_path}: permission denied (add the user to the "
                                        f"'i2c' group or fix the udev rule)") from None
            if exc.errno == errno.ENOENT:
                raise DeviceDisconnected(name, f"no I2C bus {bus_path} (is i2c-dev loaded? "
                                               f"`labctl devices` lists the buses)") from None
            raise _errno_error(name, f"open {bus_path}", exc) from None
        try:
            funcs = ctypes.c_ulong(0)
            self._sys.ioctl(self._fd, I2C_FUNCS, funcs)
            if not funcs.value & I2C_FUNC_I2C:
                raise DeviceError(name, f"{bus_path} supports SMBus only (functionality 0x{funcs.value:08X}), "
                                        f"not the plain I2C transfers the DLPC needs")
            if adapter_timeout_s is not None:
                self._sys.ioctl(self._fd, I2C_TIMEOUT, max(1, int(adapter_timeout_s * 100 + 0.999)))
            if adapter_retries is not None:
                self._sys.ioctl(self._fd, I2C_RETRIES, int(adapter_retries))
        except OSError as exc:
            self._sys.close(self._fd)
            raise _errno_error(name, f"configure {bus_path}", exc) from None
        except DeviceError:
            self._sys.close(self._fd)
            raise
        self._jobs: queue.Queue = queue.Queue()
        self._busy_since: float | None = None
        self._lock = threading.Lock()
        self._closed = False
        self.transfers_done = 0
        self._worker = threading.Thread(target=self._work, name=f"i2c-{name}", daemon=True)
        self._worker.start()

    # -- worker ------------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, box, done = job
            try:
                box["result"] = fn()
            except BaseException as exc:  # handed to the caller
                box["error"] = exc
            finally:
                with self._lock:
                    self._busy_since = None
                done.set()

    def _run(self, fn, what: str, timeout_s: float):
        if self._closed:
            raise DeviceError(self.name, f"{what}: {self._where} is closed")
        with self._lock:
            if self._busy_since is not None:
                stuck = time.monotonic() - self._busy_since
                raise DeviceTimeout(self.name, f"{what}: {self._where} is still blocked in a transfer "
                                               f"started {stuck:.2f} s ago")
            self._busy_since = time.monotonic()
        box: dict = {}
        done = threading.Event()
        self._jobs.put((fn, box, done))
        if not done.wait(timeout_s):
            raise DeviceTimeout(self.name, f"{what}: no answer from {self._where} within {timeout_s:g} s")
        if "error" in box:
            exc = box["error"]
            if isinstance(exc, OSError):
                raise _errno_error(self.name, f"{what} ({self._where})", exc) from None
            raise exc
        return box.get("result")

    def _transfer(self, msgs: list[tuple[int, bytes | int]]) -> list[bytes]:
        """Run one I2C_RDWR: ``msgs`` are (flags, data-to-write | length-to-read)."""
        arr = (I2cMsg * len(msgs))()
        buffers = []
        for i, (flags, payload) in enumerate(msgs):
            if flags & I2C_M_RD:
                buf = (ctypes.c_uint8 * payload)()
                length = payload
            else:
                buf = (ctypes.c_uint8 * len(payload)).from_buffer_copy(payload)
                length = len(payload)
            buffers.append(buf)
            arr[i].addr = self.address
            arr[i].flags = flags
            arr[i].len = length
            arr[i].buf = ctypes.cast(buf, ctypes.POINTER(ctypes.c_uint8))
        data = I2cRdwrIoctlData(ctypes.cast(arr, ctypes.POINTER(I2cMsg)), len(msgs))
        done = self._sys.ioctl(self._fd, I2C_RDWR, data)
        if done != len(msgs):
            raise OSError(errno.EIO, f"I2C_RDWR moved {done} of {len(msgs)} messages")
        self.transfers_done += 1
        return [bytes(b) for (flags, _), b in zip(msgs, buffers) if flags & I2C_M_RD]

    # -- transport API -----------------------------------------------------------------
    def write(self, data: bytes, timeout_s: float) -> None:
        data = bytes(data)
        if not data:
            raise ValueError("an I2C write needs at least one byte")
        self._run(lambda: self._transfer([(0, data)]), f"write {data[:1].hex()}", timeout_s)

    def write_read(self, data: bytes, n_read: int, timeout_s: float) -> bytes:
        data = bytes(data)
        if not data or n_read < 1:
            raise ValueError("an I2C read needs a command byte and at least one byte to read")

        def job() -> bytes:
            if self.repeated_start:
                return self._transfer([(0, data), (I2C_M_RD, n_read)])[0]
            self._transfer([(0, data)])
            return self._transfer([(I2C_M_RD, n_read)])[0]

        return self._run(job, f"read {data[:1].hex()}", timeout_s)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._jobs.put(None)
        self._worker.join(timeout=0.5)
        if not self._worker.is_alive():
            with suppress(OSError):
                self._sys.close(self._fd)
        # A worker stuck in the kernel keeps the fd; it is a daemon thread and exits with it.
