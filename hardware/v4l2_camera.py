"""The visible (shape-tracking) camera: a UVC camera through OpenCV's V4L2 backend.

Implements :class:`labctl.devices.VisibleCamera`. Frames carry the driver's buffer timestamp
(uvcvideo: host CLOCK_MONOTONIC when the frame's first USB packet arrived, comparable with
``time.monotonic()``; not the start of exposure, which precedes it by at least the exposure
and readout time) and a frame counter. With the mmap capture the counter is the driver's
``v4l2_buffer.sequence``, which uvcvideo advances for every frame the camera sent, so frames
the driver dropped (no free buffer, a USB error) show as gaps and are counted exactly. A
capture without sequence numbers (``cv2.VideoCapture``) gets a counter that advances by the
number of frame periods between consecutive timestamps instead.
"""

from __future__ import annotations

import math

import numpy as np

from hardware.uvc_capture import Arrival, CaptureMode, UvcStream, normalise_fourcc
from hardware.v4l2_stream import sequence_gap
from labctl.frames import VisibleFrame

VISIBLE_FOURCCS = ("GREY", "Y16 ", "YUYV", "MJPG")


class V4l2Camera:
    """A mono camera at an explicit mode.

    device: ``/dev/videoN``; fourcc: GREY (8-bit), Y16 (16-bit), YUYV (luma kept) or MJPG
    (decoded to grey); width, height, fps: the mode, read back and checked at open.
    exposure_offset_s: the middle of a frame's exposure minus its ``t_device_s``, s, as the rig
    file states it (labctl.frames, "Exposure time"). Other keyword arguments go to
    :class:`hardware.uvc_capture.UvcStream` (timeouts, ``capture_factory`` for tests).
    """

    def __init__(self, device: str, fourcc: str, width: int, height: int, fps: float, *, name: str = "visible",
                 exposure_offset_s: float = 0.0, **stream_options):
        fourcc = normalise_fourcc(fourcc)
        if fourcc not in VISIBLE_FOURCCS:
            raise ValueError(f"visible camera FOURCC must be one of {', '.join(f.strip() for f in VISIBLE_FOURCCS)} "
                             f"(got {fourcc.strip()!r})")
        self.name = name
        self.exposure_offset_s = float(exposure_offset_s)
        self.mode = CaptureMode(fourcc, int(width), int(height), float(fps))
        self._period_s = 1.0 / self.mode.fps
        self._counter = -1
        self._frame_sink = None
        self._last_t: float | None = None
        self._last_sequence: int | None = None
        self.dropped_frames = 0
        self.host_timestamped_frames = 0
        stream_options.setdefault("stale_after_s", max(0.5, 10 * self._period_s))
        self._stream = UvcStream(device, self.mode, self._process, name=name, **stream_options)

    def _process(self, image: np.ndarray, arrival: Arrival) -> VisibleFrame:
        t_device_s, t_host_s = arrival.t_device_s, arrival.t_host_s
        if math.isnan(t_device_s):  # the driver gave no timestamp: fall back on arrival time
            t_device_s = t_host_s
            self.host_timestamped_frames += 1
        step = 1
        if arrival.sequence is not None:
            if self._last_sequence is not None and not arrival.reconnected:
                gap = sequence_gap(self._last_sequence, arrival.sequence)
                step += gap
                self.dropped_frames += max(0, gap - arrival.skipped)  # skipped ones were delivered
            self._last_sequence = arrival.sequence
        elif self._last_t is not None and not arrival.reconnected:
            periods = round((t_device_s - self._last_t) / self._period_s)
            if periods > 1:
                step = periods
                self.dropped_frames += periods - 1
        self._counter += step
        self._last_t = t_device_s
        image.setflags(write=False)
        frame = VisibleFrame(image=image, t_device_s=t_device_s, counter=self._counter, t_host_s=t_host_s)
        sink = self._frame_sink
        if sink is not None:
            sink(frame)  # e.g. SessionWriter.offer_frame: never blocks, counts what it drops
        return frame

    def set_frame_sink(self, sink) -> None:
        """Hand every frame the camera delivers to ``sink(frame)`` from the reader thread (the
        high-rate recording). The sink must not block; None stops it."""
        self._frame_sink = sink

    @property
    def size_px(self) -> tuple[int, int]:
        return (self.mode.width, self.mode.height)

    def latest(self, timeout_s: float) -> VisibleFrame:
        return self._stream.latest(timeout_s)

    @property
    def unused_frames(self) -> int:
        """Frames replaced (or skipped in the driver's queue) before any ``latest`` call took
        them, plus frames the driver dropped."""
        return self._stream.superseded_frames + self.dropped_frames

    @property
    def stats(self) -> dict:
        return {**self._stream.counters(), "dropped_frames": self.dropped_frames,
                "host_timestamped_frames": self.host_timestamped_frames}

    def describe(self) -> dict:
        return {"driver": "v4l2", "device": self._stream.device, "requested": str(self.mode),
                "negotiated": dict(self._stream.negotiated)}

    def close(self) -> None:
        self._stream.close()
