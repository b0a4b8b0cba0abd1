"""Radiometric thermal cameras streaming Y16 over UVC: PureThermal/Lepton and generic.

Implements :class:`labctl.devices.ThermalCamera`. Transport (:mod:`hardware.uvc_capture`),
raw-to-degrees conversion and telemetry decoding (:mod:`hardware.lepton`) are separate;
this module composes them and decides, frame by frame, what the loop must know:

- ``counter``: the Lepton's telemetry frame counter when telemetry is on; without telemetry
  a host counter that advances only when the image content changes. A repeated counter
  marks a duplicated (stale) frame, which UVC delivers when the host polls faster than the
  sensor (~8.7 Hz) and during a flat-field correction.
- ``frozen``: the video is not updating: telemetry FFC state "in progress", or new frames
  (new counter) with bit-identical content, or content unchanged for ``freeze_after_s``.
  (Live Lepton frames are never bit-identical: NETD ~50 mK against 0.01 K counts.)
- ``ffc_state``: from telemetry; without telemetry it cannot be known and is reported as
  COMPLETE, with freezes still caught from the content.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from hardware.lepton import (LeptonTelemetry, LinearY16, TelemetryLocation, centikelvin_to_celsius,
                             parse_telemetry_row_a, split_telemetry)
from hardware.uvc_capture import CaptureMode, UvcStream
from labctl.frames import FfcState, ThermalFrame

PURETHERMAL_USB_ID = ("1e4e", "0100")


class RepeatTracker:
    """Duplicate and freeze detection over a stream of raw frames. Pure state machine.

    update(raw, device_counter | None, ffc_state, t_s) -> (counter, duplicate, frozen).
    """

    def __init__(self, freeze_after_s: float):
        self.freeze_after_s = freeze_after_s
        self._prev_raw: np.ndarray | None = None
        self._prev_counter: int | None = None
        self._host_counter = -1
        self._t_changed = -math.inf

    def update(self, raw: np.ndarray, device_counter: int | None, ffc_state: FfcState,
               t_s: float) -> tuple[int, bool, bool]:
        same_content = self._prev_raw is not None and np.array_equal(raw, self._prev_raw)
        if not same_content:
            self._t_changed = t_s
        if device_counter is None:
            if not same_content:
                self._host_counter += 1
            counter = self._host_counter
            duplicate = same_content
            frozen = same_content and t_s - self._t_changed >= self.freeze_after_s
        else:
            counter = device_counter
            duplicate = self._prev_counter is not None and counter == self._prev_counter
            frozen = (ffc_state == FfcState.IN_PROGRESS or (same_content and not duplicate)
                      or (same_content and t_s - self._t_changed >= self.freeze_after_s))
        self._prev_raw = raw
        self._prev_counter = counter
        return counter, duplicate, frozen


class Y16ThermalCamera:
    """A radiometric camera sending 16-bit frames over UVC.

    device: ``/dev/videoN``. to_celsius: raw (H, W) uint16 -> (H, W) float32 degrees C.
    width, height: the image (without telemetry rows); fps: the UVC rate to ask for.
    telemetry: where Lepton telemetry rows are (None: no telemetry); telemetry_rows: how many
    rows the stream adds for it (2 on a PureThermal with a Lepton 3.x: 160 x 122).
    freeze_after_s: content unchanged this long counts as frozen. Other keyword arguments go
    to :class:`hardware.uvc_capture.UvcStream`.
    """

    def __init__(self, device: str, *, to_celsius: Callable[[np.ndarray], np.ndarray], width: int = 160,
                 height: int = 120, fps: float = 9.0, telemetry: TelemetryLocation | None = None,
                 telemetry_rows: int = 2, freeze_after_s: float = 0.5, name: str = "thermal",
                 driver: str = "y16", **stream_options):
        self.name = name
        self.driver = driver
        self.width, self.height = int(width), int(height)
        self.telemetry = telemetry
        self._rows = self.height + (telemetry_rows if telemetry is not None else 0)
        self._to_celsius = to_celsius
        self._tracker = RepeatTracker(freeze_after_s)
        self.duplicate_frames = 0
        self.frozen_frames = 0
        self.last_telemetry: LeptonTelemetry | None = None
        self.mode = CaptureMode("Y16 ", self.width, self._rows, float(fps))
        stream_options.setdefault("stale_after_s", 1.0)
        self._stream = UvcStream(device, self.mode, self._process, name=name, **stream_options)

    def _process(self, raw: np.ndarray, t_device_s: float, t_host_s: float, reconnected: bool) -> ThermalFrame:
        if self.telemetry is not None:
            image, words = split_telemetry(raw, self.height, self.telemetry)
            tel = parse_telemetry_row_a(words)
            self.last_telemetry = tel
            device_counter, ffc = tel.frame_counter, tel.ffc_state
        else:
            image, device_counter, ffc = raw, None, FfcState.COMPLETE
        if math.isnan(t_device_s):
            t_device_s = t_host_s
        image = np.array(image, copy=True)  # the tracker keeps it; the stream's buffer is reused
        counter, duplicate, frozen = self._tracker.update(image, device_counter, ffc, t_device_s)
        self.duplicate_frames += duplicate
        self.frozen_frames += frozen
        temp_c = np.asarray(self._to_celsius(image), dtype=np.float32)
        temp_c.setflags(write=False)
        return ThermalFrame(temp_c=temp_c, t_device_s=t_device_s, counter=int(counter), ffc_state=ffc,
                            frozen=bool(frozen), t_host_s=t_host_s)

    @property
    def size_px(self) -> tuple[int, int]:
        return (self.width, self.height)

    def latest(self, timeout_s: float) -> ThermalFrame:
        return self._stream.latest(timeout_s)

    @property
    def unused_frames(self) -> int:
        return self._stream.superseded_frames

    @property
    def stats(self) -> dict:
        s = self._stream
        return {"frames_received": s.frames_received, "superseded_frames": s.superseded_frames,
                "duplicate_frames": self.duplicate_frames, "frozen_frames": self.frozen_frames,
                "bad_frames": s.bad_frames, "reconnects": s.reconnects}

    def describe(self) -> dict:
        out = {"driver": self.driver, "device": self._stream.device, "requested": str(self.mode),
               "negotiated": dict(self._stream.negotiated),
               "telemetry": self.telemetry.value if self.telemetry is not None else "off"}
        tel = self.last_telemetry
        if tel is not None:
            out.update(frame_counter=tel.frame_counter, ffc_state=tel.ffc_state.name,
                       fpa_temp_c=round(tel.fpa_temp_c, 2), ms_since_last_ffc=tel.ms_since_last_ffc)
        return out

    def close(self) -> None:
        self._stream.close()


def open_purethermal(device: str, *, telemetry: TelemetryLocation | None = TelemetryLocation.FOOTER,
                     resolution_k: float = 0.01, fps: float = 9.0, **options) -> Y16ThermalCamera:
    """A FLIR Lepton 3.x on a PureThermal board (USB 1e4e:0100): 160 x 120 Y16, TLinear
    radiometry (T = (v - 27315) / 100 at 0.01 K), telemetry rows at the footer (160 x 122)."""
    to_c = centikelvin_to_celsius if resolution_k == 0.01 else LinearY16.tlinear(resolution_k)
    options.setdefault("fps_tolerance", 0.15)
    return Y16ThermalCamera(device, to_celsius=to_c, width=160, height=120, fps=fps, telemetry=telemetry,
                            telemetry_rows=2, driver="purethermal", **options)
