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
- radiometry: with Lepton telemetry, row C says per frame whether TLinear is on and at which
  resolution. It is checked on the first frame (a camera whose first frame is not a
  temperature at the configured resolution is refused at open) and whenever those words
  change; a frame that is not a temperature has ``temp_c`` all NaN and ``frozen`` set, so the
  loop goes dark (thermal-stale) until TLinear frames come back.
- ``t_device_s``: the driver's buffer timestamp. A PureThermal board reads a whole frame from
  the Lepton before sending it, and uvcvideo stamps the first USB packet's arrival, so the
  stamp lags the exposure by at least one sensor frame (~37 ms at the Lepton's ~26 Hz),
  plus the board's own buffering.
- drops: the driver's sequence numbers (mmap capture) count frames lost in the driver.
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np

from hardware.lepton import (LeptonTelemetry, LinearY16, TelemetryLocation, TLinearState, centikelvin_to_celsius,
                             parse_telemetry_row_a, parse_tlinear, split_telemetry)
from hardware.uvc_capture import Arrival, CaptureMode, UvcStream
from hardware.v4l2_stream import sequence_gap
from labctl.errors import DeviceError
from labctl.frames import FfcState, ThermalFrame

PURETHERMAL_USB_ID = ("1e4e", "0100")
#: Lepton 2.x through a PureThermal board: 80 x 60, with telemetry 80 x 63 (rows A, B, C).
LEPTON2_SIZES = ((80, 60), (80, 63))


def purethermal_mode_hint(got: CaptureMode) -> str | None:
    """Why a PureThermal board that gives 80 x 60 / 80 x 63 is refused."""
    if (got.width, got.height) in LEPTON2_SIZES:
        return ("this is a Lepton 2.x (80 x 60, 80 x 63 with telemetry) on a PureThermal board, which this "
                "rig does not support: the 3.5 mm strip would be about one thermal pixel wide, so no pixel "
                "lies wholly on the strip and every station's temperature would be a strip/background mix "
                "that the perception's strip-profile fit cannot separate; use a Lepton 3.x (160 x 120)")
    return None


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
    tlinear_resolution_k: with telemetry, the TLinear resolution ``to_celsius`` assumes (0.01
    or 0.1): every frame's row C must say TLinear on at this resolution (None: not checked).
    freeze_after_s: content unchanged this long counts as frozen. Other keyword arguments go
    to :class:`hardware.uvc_capture.UvcStream`.
    """

    def __init__(self, device: str, *, to_celsius: Callable[[np.ndarray], np.ndarray], width: int = 160,
                 height: int = 120, fps: float = 9.0, telemetry: TelemetryLocation | None = None,
                 telemetry_rows: int = 2, tlinear_resolution_k: float | None = None, freeze_after_s: float = 0.5,
                 name: str = "thermal", driver: str = "y16", exposure_offset_s: float = 0.0, **stream_options):
        self.name = name
        #: the middle of a frame's exposure minus its t_device_s, s (labctl.frames, "Exposure time")
        self.exposure_offset_s = float(exposure_offset_s)
        self.driver = driver
        self.width, self.height = int(width), int(height)
        self.telemetry = telemetry
        self._rows = self.height + (telemetry_rows if telemetry is not None else 0)
        self._to_celsius = to_celsius
        self._tracker = RepeatTracker(freeze_after_s)
        self.duplicate_frames = 0
        self.frozen_frames = 0
        self.dropped_frames = 0
        self.not_temperature_frames = 0
        self.tlinear_resolution_k = tlinear_resolution_k if telemetry is not None else None
        self.last_telemetry: LeptonTelemetry | None = None
        self.last_tlinear: TLinearState | None = None
        self.radiometry_problem: str | None = None
        self._last_sequence: int | None = None
        self.mode = CaptureMode("Y16 ", self.width, self._rows, float(fps))
        stream_options.setdefault("stale_after_s", 1.0)
        self._stream = UvcStream(device, self.mode, self._process, name=name, **stream_options)
        if self.radiometry_problem is not None:
            problem = self.radiometry_problem
            self._stream.close()
            raise DeviceError(name, f"{device}: the first frame is not a temperature: {problem}")

    def _check_radiometry(self, words: np.ndarray) -> None:
        tl = parse_tlinear(words)
        if tl != self.last_tlinear:  # first frame, or the words changed
            self.last_tlinear = tl
            self.radiometry_problem = tl.problem(self.tlinear_resolution_k)

    def _process(self, raw: np.ndarray, arrival: Arrival) -> ThermalFrame:
        t_device_s, t_host_s = arrival.t_device_s, arrival.t_host_s
        if self.telemetry is not None:
            image, words = split_telemetry(raw, self.height, self.telemetry)
            tel = parse_telemetry_row_a(words)
            self.last_telemetry = tel
            device_counter, ffc = tel.frame_counter, tel.ffc_state
            if self.tlinear_resolution_k is not None:
                self._check_radiometry(words)
        else:
            image, device_counter, ffc = raw, None, FfcState.COMPLETE
        if arrival.sequence is not None:
            if self._last_sequence is not None and not arrival.reconnected:
                self.dropped_frames += max(0, sequence_gap(self._last_sequence, arrival.sequence) - arrival.skipped)
            self._last_sequence = arrival.sequence
        if math.isnan(t_device_s):
            t_device_s = t_host_s
        image = np.array(image, copy=True)  # the tracker keeps it; the stream's buffer is reused
        counter, duplicate, frozen = self._tracker.update(image, device_counter, ffc, t_device_s)
        self.duplicate_frames += duplicate
        if self.radiometry_problem is not None:
            self.not_temperature_frames += 1
            frozen = True
            temp_c = np.full(image.shape, np.nan, np.float32)
        else:
            temp_c = np.asarray(self._to_celsius(image), dtype=np.float32)
        self.frozen_frames += frozen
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
        return {**self._stream.counters(), "dropped_frames": self.dropped_frames,
                "duplicate_frames": self.duplicate_frames, "frozen_frames": self.frozen_frames,
                "not_temperature_frames": self.not_temperature_frames}

    def describe(self) -> dict:
        out = {"driver": self.driver, "device": self._stream.device, "requested": str(self.mode),
               "negotiated": dict(self._stream.negotiated),
               "telemetry": self.telemetry.value if self.telemetry is not None else "off"}
        tel = self.last_telemetry
        if tel is not None:
            out.update(frame_counter=tel.frame_counter, ffc_state=tel.ffc_state.name,
                       fpa_temp_c=round(tel.fpa_temp_c, 2), ms_since_last_ffc=tel.ms_since_last_ffc)
        tl = self.last_tlinear
        if tl is not None:
            out.update(tlinear=tl.enabled, tlinear_resolution_k=tl.resolution_k)
        if self.radiometry_problem is not None:
            out["radiometry_problem"] = self.radiometry_problem
        return out

    def close(self) -> None:
        self._stream.close()


def open_purethermal(device: str, *, telemetry: TelemetryLocation | None = TelemetryLocation.FOOTER,
                     resolution_k: float = 0.01, fps: float = 9.0, **options) -> Y16ThermalCamera:
    """A FLIR Lepton 3.x on a PureThermal board (USB 1e4e:0100): 160 x 120 Y16, TLinear
    radiometry (T = (v - 27315) / 100 at 0.01 K), telemetry rows at the footer (160 x 122);
    every frame's TLinear state is checked against ``resolution_k``. A Lepton 2.x board
    (80 x 60) is refused with the reason (:func:`purethermal_mode_hint`)."""
    to_c = centikelvin_to_celsius if resolution_k == 0.01 else LinearY16.tlinear(resolution_k)
    options.setdefault("fps_tolerance", 0.15)
    options.setdefault("mode_hint", purethermal_mode_hint)
    return Y16ThermalCamera(device, to_celsius=to_c, width=160, height=120, fps=fps, telemetry=telemetry,
                            telemetry_rows=2, tlinear_resolution_k=resolution_k, driver="purethermal", **options)
