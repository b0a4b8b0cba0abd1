"""A UVC camera over V4L2: mode negotiated and checked, frames read by a background thread
that keeps only the newest, reconnection when the device disappears.

The capture object is :class:`hardware.v4l2_stream.V4l2MmapCapture` (the project's own mmap
streaming, which reports each buffer's sequence number and timestamp) unless a
``capture_factory`` is given; anything with ``cv2.VideoCapture``'s ``isOpened/set/get/read/
release`` works (``cv2.VideoCapture`` itself, or the tests' fakes), without per-buffer facts.

Why a thread: V4L2 queues a few buffers (4 by default); a reader that grabs on demand gets
frames up to ~4 periods old. The thread drains the queue as frames arrive and keeps one; the
mmap capture also dequeues everything that piled up at once and keeps the newest.

Age: a frame's age is judged from the driver's buffer timestamp when the capture gives one on
CLOCK_MONOTONIC (``time.monotonic()``'s clock), else from its arrival in the reader thread.
For uvcvideo that timestamp is when the frame's first USB packet reached the host (not the
start of exposure), so frames that waited in the driver's queue are seen to be old.

The capture object is created, configured, read and released by the reader thread only
(neither capture is thread-safe); callers wait on a condition with a timeout, so no call
blocks longer than its ``timeout_s`` even when the device hangs.

Mode negotiation, in the order that works (FOURCC and size re-initialise the stream in
OpenCV's backend, which can undo an earlier CONVERT_RGB): FOURCC, width, height, fps,
buffer count, then CONVERT_RGB = 0; then everything is read back and compared, because
devices silently pick another mode.
"""

from __future__ import annotations

import math
import os
import threading
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout

# cv2 property ids (stable across OpenCV 4.x/5.x; the cv2 module is imported lazily).
CAP_V4L2 = 200
CAP_PROP_POS_MSEC = 0
CAP_PROP_FRAME_WIDTH = 3
CAP_PROP_FRAME_HEIGHT = 4
CAP_PROP_FPS = 5
CAP_PROP_FOURCC = 6
CAP_PROP_CONVERT_RGB = 16
CAP_PROP_BUFFERSIZE = 38
CAP_PROP_READ_TIMEOUT_MSEC = 54

RAW_FORMATS = ("GREY", "Y16 ", "YUYV", "MJPG")


class FrameFormatError(ValueError):
    """A frame does not have the size or layout its negotiated mode implies."""


def fourcc_code(text: str) -> int:
    """The V4L2/OpenCV four-character code as an int (``'GREY'`` -> 0x59455247)."""
    if len(text) != 4:
        raise ValueError(f"a FOURCC has 4 characters (got {text!r})")
    return ord(text[0]) | ord(text[1]) << 8 | ord(text[2]) << 16 | ord(text[3]) << 24


def fourcc_text(code: float | int) -> str:
    code = int(code)
    return "".join(chr((code >> (8 * i)) & 0xFF) for i in range(4))


def normalise_fourcc(text: str) -> str:
    """Pad to 4 characters (``'Y16'`` -> ``'Y16 '``), upper case."""
    return str(text).upper().ljust(4)[:4]


@dataclass(frozen=True, slots=True)
class Arrival:
    """How one raw frame arrived.

    t_device_s: the driver's buffer timestamp, s (NaN when there is none). On uvcvideo: host
        CLOCK_MONOTONIC when the frame's first USB packet arrived, not the start of exposure.
    t_host_s: ``time.monotonic()`` when the reader thread had the frame, s.
    sequence: the driver's buffer sequence number (None when the capture does not expose it).
    device_monotonic: t_device_s is on CLOCK_MONOTONIC, comparable with t_host_s.
    reconnected: first frame after the capture was reopened (sequence numbers restart).
    skipped: older filled buffers the capture dequeued with this one and gave back unread
        (they account for part of a sequence gap; the rest the driver lost).
    """

    t_device_s: float
    t_host_s: float
    sequence: int | None = None
    device_monotonic: bool = False
    reconnected: bool = False
    skipped: int = 0

    @property
    def t_age_ref_s(self) -> float:
        """The time the frame's age is counted from: the buffer timestamp when it is on the
        host's monotonic clock, else the arrival."""
        if self.device_monotonic and math.isfinite(self.t_device_s):
            return self.t_device_s
        return self.t_host_s


@dataclass(frozen=True, slots=True)
class CaptureMode:
    fourcc: str  # 4 characters, e.g. "GREY", "Y16 "
    width: int
    height: int
    fps: float

    def __str__(self) -> str:
        return f"{self.fourcc.strip()} {self.width}x{self.height}@{self.fps:g}"


def raw_frame_to_array(frame: np.ndarray, fourcc: str, width: int, height: int) -> np.ndarray:
    """Reshape what ``VideoCapture.read`` returned for a raw (CONVERT_RGB = 0) stream.

    OpenCV returns raw frames as (H, W), (H, W, 2) or, on some versions and devices, as a
    flat (1, N) array of bytes or of 16-bit words; all are accepted when their byte count is
    the mode's. Returns (height, width) uint8 for GREY/YUYV (luma)/MJPG (decoded grey),
    uint16 for ``Y16 ``. FrameFormatError for a 3-channel (converted) or wrongly sized frame.
    """
    frame = np.asarray(frame)
    if frame.ndim == 3 and frame.shape[2] in (3, 4) and fourcc != "YUYV":
        raise FrameFormatError(f"got a {frame.shape} colour-converted frame: CONVERT_RGB is still on "
                               f"(it must be set to 0 after FOURCC and size)")
    if fourcc == "MJPG":
        import cv2

        img = cv2.imdecode(np.ascontiguousarray(frame).reshape(-1).view(np.uint8), cv2.IMREAD_GRAYSCALE)
        if img is None or img.shape != (height, width):
            got = None if img is None else img.shape
            raise FrameFormatError(f"MJPG frame did not decode to {height}x{width} (got {got})")
        return img
    raw = np.ascontiguousarray(frame)
    nbytes = raw.nbytes
    if fourcc == "GREY":
        if nbytes != width * height:
            raise FrameFormatError(f"GREY frame has {nbytes} bytes, {width}x{height} needs {width * height}")
        return raw.reshape(-1).view(np.uint8).reshape(height, width)
    if fourcc == "Y16 ":
        if nbytes != 2 * width * height:
            raise FrameFormatError(f"Y16 frame has {nbytes} bytes, {width}x{height} needs {2 * width * height}")
        words = raw.reshape(-1).view(np.uint8).view("<u2")
        return words.astype(np.uint16, copy=False).reshape(height, width)
    if fourcc == "YUYV":
        if nbytes != 2 * width * height:
            raise FrameFormatError(f"YUYV frame has {nbytes} bytes, {width}x{height} needs {2 * width * height}")
        return raw.reshape(-1).view(np.uint8).reshape(height, width, 2)[:, :, 0].copy()
    raise FrameFormatError(f"unsupported FOURCC {fourcc!r} (supported: {', '.join(f.strip() for f in RAW_FORMATS)})")


def stream_start_hint(device: str) -> str:
    return (f"{device} opened but delivered no frame: streaming did not start. With several UVC cameras on "
            f"one USB controller this is usually VIDIOC_STREAMON failing with ENOSPC (\"No space left on "
            f"device\": not enough USB bandwidth for this mode next to the other cameras): move a camera to "
            f"another USB controller, or lower its FOURCC/size/fps")


class UvcStream:
    """One V4L2 capture device read continuously in a background thread.

    device: ``/dev/videoN`` (or an index). mode: the requested mode. process(raw, arrival) ->
    frame object: called in the reader thread on every raw frame (``raw`` already reshaped by
    :func:`raw_frame_to_array`, ``arrival`` an :class:`Arrival`); its result is what ``latest``
    returns. capture_factory(device, api) -> a cv2.VideoCapture-like object (default
    :class:`hardware.v4l2_stream.V4l2MmapCapture`; tests pass fakes). mode_hint(got) -> text
    or None: added to the error when the device gives another mode (e.g. names the board).
    """

    def __init__(self, device: str | int, mode: CaptureMode, process: Callable[[np.ndarray, Arrival], Any],
                 *, name: str, capture_factory: Callable | None = None, open_timeout_s: float = 5.0,
                 first_frame_timeout_s: float = 3.0, reconnect_timeout_s: float = 5.0, read_timeout_s: float = 1.0,
                 stale_after_s: float = 1.0, fps_tolerance: float = 0.05, buffer_count: int | None = None,
                 max_bad_frames: int = 5, exists: Callable[[str], bool] = os.path.exists,
                 hint_for_stream_start: Callable[[str], str] = stream_start_hint,
                 mode_hint: Callable[["CaptureMode"], str | None] | None = None):
        if capture_factory is None:
            from hardware.v4l2_stream import V4l2MmapCapture

            capture_factory = V4l2MmapCapture
        self.device = f"/dev/video{device}" if isinstance(device, int) else str(device)
        self.mode = mode
        self.name = name
        self._process = process
        self._factory = capture_factory
        self._first_frame_timeout_s = first_frame_timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self._read_timeout_s = read_timeout_s
        self.stale_after_s = stale_after_s
        self._fps_tolerance = fps_tolerance
        self._buffer_count = buffer_count
        self._max_bad_frames = max_bad_frames
        self._exists = exists
        self._hint = hint_for_stream_start
        self._mode_hint = mode_hint

        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._latest: Any = None
        self._latest_t_age_ref = -math.inf
        self._latest_returned = True
        self._error: DeviceError | None = None
        self._ready = threading.Event()
        self._reconnecting_since: float | None = None
        self.frames_received = 0
        self.superseded_frames = 0
        self.queue_skipped_frames = 0
        self.bad_frames = 0
        self.reconnects = 0
        self.negotiated: dict = {}

        self._thread = threading.Thread(target=self._run, name=f"uvc-{name}", daemon=True)
        self._thread.start()
        if not self._ready.wait(open_timeout_s + first_frame_timeout_s):
            self._stop.set()
            raise DeviceTimeout(name, f"{self.device} did not open and deliver a first frame within "
                                      f"{open_timeout_s + first_frame_timeout_s:g} s")
        with self._cond:
            if self._error is not None and self._latest is None:
                err = self._error
                self._stop.set()
                raise err

    # -- reader thread -----------------------------------------------------------------
    def _open_and_configure(self):
        if isinstance(self.device, str) and self.device.startswith("/dev/") and not self._exists(self.device):
            raise DeviceDisconnected(self.name, f"no such device {self.device} (`labctl devices` lists cameras)")
        cap = self._factory(self.device, CAP_V4L2)
        if not cap.isOpened():
            why = cap.describe_error() if hasattr(cap, "describe_error") else None
            cap.release()
            if why is not None and "EACCES" in why:
                raise DeviceError(self.name, f"cannot open {self.device}: permission denied (add the user to "
                                             f"group 'video')")
            if why is not None:
                raise DeviceError(self.name, f"cannot open {self.device} as a V4L2 streaming capture device: "
                                             f"{why}")
            if os.path.exists(self.device) and not os.access(self.device, os.R_OK | os.W_OK):
                raise DeviceError(self.name, f"cannot open {self.device}: permission denied (add the user to "
                                             f"group 'video')")
            raise DeviceError(self.name, f"OpenCV could not open {self.device} with V4L2 (busy in another "
                                         f"program, or not a capture device)")
        m = self.mode
        cap.set(CAP_PROP_FOURCC, fourcc_code(m.fourcc))
        cap.set(CAP_PROP_FRAME_WIDTH, m.width)
        cap.set(CAP_PROP_FRAME_HEIGHT, m.height)
        cap.set(CAP_PROP_FPS, m.fps)
        if self._buffer_count is not None:
            cap.set(CAP_PROP_BUFFERSIZE, self._buffer_count)
        cap.set(CAP_PROP_CONVERT_RGB, 0)
        cap.set(CAP_PROP_READ_TIMEOUT_MSEC, int(self._read_timeout_s * 1000))  # ignored where unsupported
        got = CaptureMode(fourcc_text(cap.get(CAP_PROP_FOURCC)), int(cap.get(CAP_PROP_FRAME_WIDTH)),
                          int(cap.get(CAP_PROP_FRAME_HEIGHT)), float(cap.get(CAP_PROP_FPS)))
        convert = cap.get(CAP_PROP_CONVERT_RGB)
        problems = []
        if got.fourcc != m.fourcc:
            problems.append(f"FOURCC {got.fourcc.strip()!r}")
        if (got.width, got.height) != (m.width, m.height):
            problems.append(f"size {got.width}x{got.height}")
        if not (got.fps > 0 and abs(got.fps - m.fps) <= self._fps_tolerance * m.fps):
            problems.append(f"{got.fps:g} fps")
        if convert != 0:
            problems.append(f"CONVERT_RGB = {convert:g}")
        if problems:
            cap.release()
            hint = self._mode_hint(got) if self._mode_hint is not None else None
            raise DeviceError(self.name, f"{self.device}: asked for {m}, the device gave {', '.join(problems)} "
                                         f"(devices silently pick another mode; `labctl devices` lists this "
                                         f"one's modes)" + (f": {hint}" if hint else ""))
        self.negotiated = {"fourcc": got.fourcc.strip(), "width": got.width, "height": got.height,
                           "fps": got.fps, "convert_rgb": float(convert)}
        return cap

    def _fail(self, err: DeviceError) -> None:
        with self._cond:
            self._error = err
            self._cond.notify_all()
        self._ready.set()

    def _publish(self, frame_obj: Any, t_age_ref: float, skipped: int = 0) -> None:
        with self._cond:
            if not self._latest_returned:
                self.superseded_frames += 1
            self.superseded_frames += skipped
            self.queue_skipped_frames += skipped
            self._latest = frame_obj
            self._latest_t_age_ref = t_age_ref
            self._latest_returned = False
            self.frames_received += 1
            self._reconnecting_since = None
            self._cond.notify_all()
        self._ready.set()

    def _reconnect(self, lost_at: float):
        with self._cond:
            self._reconnecting_since = lost_at
        last: DeviceError | None = None
        while not self._stop.is_set() and time.monotonic() - lost_at < self.reconnect_timeout_s:
            if isinstance(self.device, str) and self.device.startswith("/dev/") and not self._exists(self.device):
                time.sleep(0.05)
                continue
            try:
                cap = self._open_and_configure()
                self.reconnects += 1
                return cap
            except DeviceError as exc:
                last = exc
                time.sleep(0.1)
        if self._stop.is_set():
            return None
        why = f" (last attempt: {last.problem})" if last is not None else " (the device node did not come back)"
        self._fail(DeviceDisconnected(self.name, f"{self.device} stopped delivering frames and could not be "
                                                 f"reopened within {self.reconnect_timeout_s:g} s{why}"))
        return None

    def _run(self) -> None:
        try:
            cap = self._open_and_configure()
        except DeviceError as exc:
            self._fail(exc)
            return
        except Exception as exc:  # noqa: BLE001 - an OpenCV error is a device error here
            self._fail(DeviceError(self.name, f"opening {self.device}: {type(exc).__name__}: {exc}"))
            return
        got_any = False
        reconnected = False
        bad_in_row = 0
        opened_at = time.monotonic()
        try:
            while not self._stop.is_set():
                ok, frame = cap.read()
                t_host = time.monotonic()
                if self._stop.is_set():
                    break
                if not ok or frame is None:
                    if not got_any:
                        gone = isinstance(self.device, str) and not self._exists(self.device)
                        if not gone and t_host - opened_at < self._first_frame_timeout_s:
                            time.sleep(0.02)  # a slow first exposure; ENOSPC fails every try
                            continue
                        why = cap.describe_error() if hasattr(cap, "describe_error") else None
                        cap.release()
                        cap = None
                        if gone:
                            self._fail(DeviceDisconnected(self.name, f"{self.device} disappeared before the "
                                                                     f"first frame"))
                        elif why is not None and not why.startswith("ENOSPC"):
                            self._fail(DeviceError(self.name, f"{self.device}: streaming failed: {why}"))
                        else:
                            prefix = f"VIDIOC_STREAMON/DQBUF failed with {why}. " if why else ""
                            self._fail(DeviceError(self.name, prefix + self._hint(self.device)))
                        return
                    cap.release()
                    cap = None
                    cap = self._reconnect(t_host)
                    if cap is None:
                        return
                    reconnected = True
                    continue
                buffer = getattr(cap, "last_buffer", None)
                if buffer is not None:
                    arrival = Arrival(buffer.t_s if buffer.t_s > 0 else math.nan, t_host, buffer.sequence,
                                      buffer.monotonic, reconnected, buffer.skipped)
                else:
                    t_ms = float(cap.get(CAP_PROP_POS_MSEC))
                    arrival = Arrival(t_ms / 1000.0 if t_ms > 0 else math.nan, t_host, reconnected=reconnected)
                try:
                    raw = raw_frame_to_array(frame, self.mode.fourcc, self.mode.width, self.mode.height)
                    obj = self._process(raw, arrival)
                except FrameFormatError as exc:
                    self.bad_frames += 1
                    bad_in_row += 1
                    if bad_in_row >= self._max_bad_frames or not got_any:
                        self._fail(DeviceError(self.name, f"{self.device}: {exc}"))
                        return
                    continue
                bad_in_row = 0
                reconnected = False
                got_any = True
                self._publish(obj, arrival.t_age_ref_s, arrival.skipped)
        except Exception as exc:  # noqa: BLE001
            self._fail(DeviceError(self.name, f"reader for {self.device} failed: {type(exc).__name__}: {exc}"))
        finally:
            if cap is not None:
                cap.release()

    # -- caller side -------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        """The stream's frame counters: received, superseded (replaced before a ``latest``
        took them, queue skips included), skipped in the driver's queue, bad, reconnects."""
        return {"frames_received": self.frames_received, "superseded_frames": self.superseded_frames,
                "queue_skipped_frames": self.queue_skipped_frames, "bad_frames": self.bad_frames,
                "reconnects": self.reconnects}

    def latest(self, timeout_s: float) -> Any:
        """The newest frame. Returns at once if it is younger than ``stale_after_s`` (age from
        the buffer timestamp when the driver gives one on CLOCK_MONOTONIC, else from arrival); else
        waits up to ``timeout_s`` for a new one: DeviceTimeout, or the reader's error
        (DeviceDisconnected when the device went away and did not come back)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                if self._error is not None:
                    raise self._error
                now = time.monotonic()
                if self._latest is not None and now - self._latest_t_age_ref <= self.stale_after_s:
                    break
                remaining = deadline - now
                if remaining <= 0:
                    if self._latest is None:
                        raise DeviceTimeout(self.name, f"no frame from {self.device} within {timeout_s:g} s")
                    age = now - self._latest_t_age_ref
                    state = (f"; reconnecting for {now - self._reconnecting_since:.1f} s"
                             if self._reconnecting_since is not None else "")
                    raise DeviceTimeout(self.name, f"the newest frame from {self.device} is {age:.2f} s old "
                                                   f"and none came within {timeout_s:g} s{state}")
                self._cond.wait(remaining)
            self._latest_returned = True
            return self._latest

    def close(self, timeout_s: float | None = None) -> None:
        self._stop.set()
        self._thread.join(self._read_timeout_s + 1.0 if timeout_s is None else timeout_s)
