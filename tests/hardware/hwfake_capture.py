"""A fake UVC camera behind a fake ``cv2.VideoCapture``, modelling the behaviour the drivers
must survive (HARDWARE.md):

- mode negotiation like VIDIOC_S_FMT / S_PARM: an unsupported request silently yields the
  nearest supported mode, and ``set`` still returns True;
- OpenCV's V4L2 backend re-initialises the stream when FOURCC or size change, which turns
  CONVERT_RGB back on: set CONVERT_RGB before FOURCC and you get 8-bit BGR frames;
- a V4L2 queue of ``buffers`` (4) filled in order: while no one dequeues, new frames are
  dropped, so an on-demand reader gets frames several periods old (stale buffers);
- ``CAP_PROP_POS_MSEC`` = the buffer's device timestamp (0 before the first frame);
- raw frames optionally returned flattened, (1, N) words or bytes;
- disconnects (the node disappears, reads fail), ENOSPC at stream start (opens fine, the
  first read fails), stalls (reads time out).

Frames are produced when the test calls ``emit`` (deterministic), on a device clock that
advances one period per produced frame, including dropped ones.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

CAP_PROP_POS_MSEC = 0
CAP_PROP_FRAME_WIDTH = 3
CAP_PROP_FRAME_HEIGHT = 4
CAP_PROP_FPS = 5
CAP_PROP_FOURCC = 6
CAP_PROP_CONVERT_RGB = 16
CAP_PROP_BUFFERSIZE = 38
CAP_PROP_READ_TIMEOUT_MSEC = 54


def fourcc(text: str) -> int:
    return int.from_bytes(text.encode("ascii"), "little")


@dataclass(frozen=True)
class Mode:
    fourcc: str
    width: int
    height: int
    fps: float


class FakeUvcDevice:
    """The camera and its driver queue. ``make_frame(k, mode)`` returns frame k's raw
    content: (H, W) uint8 for GREY, uint16 for Y16, (H, W, 2) uint8 for YUYV."""

    def __init__(self, path: str, modes: list[Mode], make_frame=None, *, buffers: int = 4,
                 layout: str = "2d", t0_ms: float = 5_000_000.0):
        self.path = path
        self.modes = modes
        self.make_frame = make_frame or self._default_frame
        self.buffers = buffers
        self.layout = layout  # "2d", "flat_words" (1, H*W) native dtype, "flat_bytes" (1, nbytes) uint8
        self.t0_ms = t0_ms
        self.present = True
        self.enospc = False
        self.stalled = False
        self.open_fails = False
        self.captures: list[FakeVideoCapture] = []
        self.streaming: FakeVideoCapture | None = None
        self.k = 0  # frames produced (device clock)
        self.dropped = 0
        self.queue: list[tuple[int, float, np.ndarray]] = []
        self.cond = threading.Condition()
        self.consumed = 0
        self.frames_at_stream_start = 1  # a camera that starts streaming sends a frame at once

    @staticmethod
    def _default_frame(k: int, mode: Mode) -> np.ndarray:
        if mode.fourcc == "Y16 ":
            return np.full((mode.height, mode.width), 1000 + k, np.uint16)
        if mode.fourcc == "YUYV":
            out = np.full((mode.height, mode.width, 2), 128, np.uint8)
            out[:, :, 0] = k % 256
            return out
        return np.full((mode.height, mode.width), k % 256, np.uint8)

    # -- the camera side ---------------------------------------------------------------
    def negotiate(self, want_fourcc: str, width: int, height: int, fps: float) -> Mode:
        """Nearest supported mode, like the driver's S_FMT then S_PARM."""
        same = [m for m in self.modes if m.fourcc == want_fourcc] or [m for m in self.modes
                                                                       if m.fourcc == self.modes[0].fourcc]
        def distance(m: Mode) -> int:  # uvcvideo's uvc_v4l2_try_format: area of the symmetric difference
            overlap = min(m.width, width) * min(m.height, height)
            return m.width * m.height + width * height - 2 * overlap

        size = min(same, key=distance)
        rates = [m for m in same if (m.width, m.height) == (size.width, size.height)]
        return min(rates, key=lambda m: abs(m.fps - fps))

    def _emit_locked(self) -> None:
        cap = self.streaming
        k = self.k
        self.k += 1
        if cap is None or cap.mode is None:
            self.dropped += 1
            return
        mode = cap.mode
        t_ms = self.t0_ms + k * 1000.0 / mode.fps
        if len(self.queue) >= self.buffers:
            self.dropped += 1  # no free buffer: the driver drops the frame
        else:
            self.queue.append((k, t_ms, self.make_frame(k, mode)))
        self.cond.notify_all()

    def emit(self, n: int = 1, wait_consumed: bool = False, timeout_s: float = 2.0) -> None:
        """Produce ``n`` frames; with ``wait_consumed`` wait until each was dequeued."""
        for _ in range(n):
            with self.cond:
                self._emit_locked()
                if wait_consumed:
                    deadline = time.monotonic() + timeout_s
                    while self.queue and time.monotonic() < deadline:
                        self.cond.wait(deadline - time.monotonic())
                    if self.queue:
                        raise AssertionError("the reader did not dequeue the frame in time")

    def wait_consumed(self, count: int, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while self.consumed < count and time.monotonic() < deadline:
                self.cond.wait(0.01)
        if self.consumed < count:
            raise AssertionError(f"only {self.consumed} of {count} frames were read")

    def unplug(self) -> None:
        with self.cond:
            self.present = False
            self.queue.clear()
            self.cond.notify_all()

    def replug(self) -> None:
        with self.cond:
            self.present = True
            self.cond.notify_all()

    def exists(self, path: str) -> bool:
        return path == self.path and self.present

    def open(self, path, api) -> "FakeVideoCapture":
        cap = FakeVideoCapture(self, path)
        self.captures.append(cap)
        return cap


class FakeVideoCapture:
    """The subset of ``cv2.VideoCapture`` the drivers use, with OpenCV's V4L2 semantics."""

    def __init__(self, device: FakeUvcDevice, path):
        self.dev = device
        self.threads: set[int] = set()
        self.opened = device.present and not device.open_fails and path == device.path
        first = device.modes[0]
        self.req = [first.fourcc, first.width, first.height, first.fps]
        self.mode: Mode | None = first if self.opened else None
        self.convert_rgb = True
        self.read_timeout_s = 10.0
        self.t_ms = 0.0
        self.got_frame = False
        self.released = False
        self.set_log: list[tuple[int, float]] = []

    def _touch(self) -> None:
        self.threads.add(threading.get_ident())

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        self._touch()
        return self.opened and not self.released

    def _reinit(self) -> None:
        self.mode = self.dev.negotiate(*self.req)
        self.convert_rgb = True  # re-initialising the stream turns conversion back on

    def set(self, prop: int, value: float) -> bool:
        self._touch()
        self.set_log.append((prop, value))
        if not self.opened:
            return False
        if prop == CAP_PROP_FOURCC:
            self.req[0] = int(value).to_bytes(4, "little").decode("ascii")
            self._reinit()
        elif prop == CAP_PROP_FRAME_WIDTH:
            self.req[1] = int(value)
            self._reinit()
        elif prop == CAP_PROP_FRAME_HEIGHT:
            self.req[2] = int(value)
            self._reinit()
        elif prop == CAP_PROP_FPS:
            self.req[3] = float(value)
            self.mode = self.dev.negotiate(*self.req)
        elif prop == CAP_PROP_CONVERT_RGB:
            self.convert_rgb = bool(value)
        elif prop == CAP_PROP_READ_TIMEOUT_MSEC:
            self.read_timeout_s = value / 1000.0
        return True

    def get(self, prop: int) -> float:
        self._touch()
        m = self.mode
        if m is None:
            return 0.0
        return {CAP_PROP_FOURCC: float(fourcc(m.fourcc)), CAP_PROP_FRAME_WIDTH: float(m.width),
                CAP_PROP_FRAME_HEIGHT: float(m.height), CAP_PROP_FPS: float(m.fps),
                CAP_PROP_CONVERT_RGB: float(self.convert_rgb),
                CAP_PROP_POS_MSEC: self.t_ms if self.got_frame else 0.0}.get(prop, -1.0)

    def _convert(self, raw: np.ndarray) -> np.ndarray:
        m = self.mode
        if self.convert_rgb:  # OpenCV's conversions to 8-bit BGR
            if m.fourcc == "Y16 ":
                grey = (raw >> 8).astype(np.uint8)
            elif m.fourcc == "YUYV":
                grey = raw[:, :, 0]
            else:
                grey = raw
            return np.repeat(grey[:, :, None], 3, axis=2)
        if self.dev.layout == "flat_words":
            return raw.reshape(1, -1).copy()
        if self.dev.layout == "flat_bytes":
            return np.frombuffer(raw.astype(raw.dtype.newbyteorder("<")).tobytes(), np.uint8).reshape(1, -1)
        return raw.copy()

    def read(self):
        self._touch()
        dev = self.dev
        if not self.opened or self.released:
            return False, None
        deadline = time.monotonic() + self.read_timeout_s
        with dev.cond:
            if dev.enospc:
                return False, None  # VIDIOC_STREAMON: No space left on device
            if dev.streaming is None and dev.present:
                dev.streaming = self  # VIDIOC_STREAMON on the first read
                for _ in range(dev.frames_at_stream_start):
                    dev._emit_locked()
            while True:
                if not dev.present:
                    return False, None  # VIDIOC_DQBUF: No such device
                if dev.queue and not dev.stalled:
                    k, t_ms, raw = dev.queue.pop(0)
                    dev.consumed += 1
                    dev.cond.notify_all()
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False, None  # select() timeout
                dev.cond.wait(min(remaining, 0.02))
        self.t_ms = t_ms
        self.got_frame = True
        return True, self._convert(raw)

    def release(self) -> None:
        self._touch()
        self.released = True
        with self.dev.cond:
            if self.dev.streaming is self:
                self.dev.streaming = None
                self.dev.queue.clear()
            self.dev.cond.notify_all()
