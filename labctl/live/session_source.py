"""The live view over a recorded session (``labctl view SESSION.h5``), complete or still being
written (SWMR): any tick by index, for the page's time slider. Controls are refused: a
recorded session cannot be steered.
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np

from labctl.config import Section, parse_yaml_text
from labctl.live.buffer import RunInfo
from labctl.live.view import FRAME_STRIDE, TickView
from labctl.protocol import parse_protocol
from labctl.recording import SessionReader
from labctl.strip import StripGeometry
from labctl.tick import event_names

#: the recorded per-tick fields the page shows, TickView name -> session field
STATION_FIELDS = {"temp_c": "temp_c", "temp_valid": "temp_valid", "kbar_per_L": "kbar_per_L",
                  "kbar_valid": "kbar_valid", "target_kbar_per_L": "target_kbar_per_L",
                  "target_temp_c": "target_temp_c", "lit": "lit", "track_xy_px": "track_xy_px",
                  "track_valid": "track_valid"}
#: a still-recording file is re-read at most this often, s
REFRESH_S = 0.5


class SessionSource:
    """A view source (as :class:`labctl.live.buffer.LiveBuffer`) reading a session file.

    path: the session. thresholds: theory's lines for the hysteresis plot, label -> 1/L.
    calibration: a CalibrationSet to place the stations on the thermal frame (optional).
    """

    controllable = False
    paused = False

    def __init__(self, path, thresholds: dict[str, float] | None = None, calibration=None):
        self.path = str(path)
        self.reader = SessionReader(path)
        self.calibration = calibration
        self._lock = threading.Lock()
        self._last_refresh = time.monotonic()
        protocol = parse_protocol(Section(parse_yaml_text(self.reader.snapshot("protocol").text),
                                          f"{path}:/config/protocol"))
        pipe = json.loads(self.reader.snapshot("pipeline").text)
        geometry = StripGeometry(**pipe["geometry"])
        stations = geometry.stations(int(pipe["perception"]["tracking"]["n_stations"]))
        keepout_L = protocol.control.clamp_keepout_mm / geometry.length_mm
        self.protocol = protocol
        self.info = RunInfo(protocol.name, protocol.duration_s, stations, np.abs(stations) <= 0.5 - keepout_L,
                            thresholds or {}, mode="recorded")
        self.segment_kinds = [seg.kind for seg in protocol.program.segments]

    # -- what the server asks ---------------------------------------------------------------
    def touch(self) -> None:
        if self.reader.live and time.monotonic() - self._last_refresh > REFRESH_S:
            with self._lock:
                self.reader.refresh()
                self._last_refresh = time.monotonic()

    async def fresh(self) -> None:
        """A recorded tick is as fresh as the file (touch re-reads a growing one)."""

    @property
    def finished(self) -> bool:
        return self.reader.state != "running"

    @property
    def exit_status(self) -> str | None:
        """completed / aborted / failed, 'incomplete' for a crashed writer, None while recording."""
        return None if self.reader.state == "running" else self.reader.state

    def n_ticks(self) -> int:
        return int(self.reader.n_ticks)

    def latest(self) -> TickView | None:
        return self.tick_at(None)

    def tick_at(self, k: int | None) -> TickView | None:
        """Tick k (the newest when None or past the end) as a TickView, frames included."""
        with self._lock:
            n = self.reader.n_ticks
            if n == 0:
                return None
            k = n - 1 if k is None else min(int(k), n - 1)
            r = self.reader
            row = {name: r.tick_field(name, k, k + 1)[0] for name in (
                "t_loop_s", "alpha_per_L", "alpha_measured_per_L", "centre_height_L", "shape_state", "segment",
                "events", "safety_bits", "dark", "late")}
            stations = {key: np.asarray(r.tick_field(f, k, k + 1)[0]) for key, f in STATION_FIELDS.items()}
            compute = sum(float(r.tick_field(f"stage_ms_{s}", k, k + 1)[0]) for s in
                          ("track", "shape", "sample", "reconstruct", "decide", "mask"))
            visible = thermal = None
            if "visible" in r.streams:
                f = r.frame_at_tick("visible", k)
                if f is not None:
                    visible = np.ascontiguousarray(f.image[::FRAME_STRIDE, ::FRAME_STRIDE])
            if "thermal" in r.streams:
                f = r.frame_at_tick("thermal", k)
                if f is not None:
                    thermal = np.asarray(f.image, dtype=np.float32)
            late_ticks = int(np.sum(r.tick_field("late", 0, k + 1)))
        seg = int(row["segment"])
        kind = self.segment_kinds[min(seg, len(self.segment_kinds) - 1)]
        return TickView(k, float(row["t_loop_s"]), float(row["alpha_per_L"]), float(row["alpha_measured_per_L"]),
                        float(row["centre_height_L"]), int(row["shape_state"]), seg, kind, int(row["events"]),
                        int(row["safety_bits"]), bool(row["dark"]), compute, bool(row["late"]), stations,
                        visible, thermal, extra={"late_ticks": late_ticks})

    def history(self, since: int = 0) -> np.ndarray:
        with self._lock:
            n = self.reader.n_ticks
            if since >= n:
                return np.zeros((0, 4))
            cols = [self.reader.tick_field(f, since, n).astype(np.float64)
                    for f in ("t_loop_s", "alpha_per_L", "alpha_measured_per_L", "centre_height_L")]
        return np.stack(cols, axis=1)

    @property
    def transitions(self) -> list[dict]:
        """Every transition the loop detected (its ``events`` field), in tick order."""
        with self._lock:
            n = self.reader.n_ticks
            events = self.reader.tick_field("events", 0, n).astype(np.int64)
            ticks = np.flatnonzero(events)
            t = self.reader.tick_field("t_loop_s", 0, n)
            alpha = self.reader.tick_field("alpha_per_L", 0, n)
        return [{"t_s": round(float(t[k]), 3), "alpha_per_L": round(float(alpha[k]), 4), "event": name}
                for k in ticks for name in event_names(int(events[k]))]

    def control(self, name: str) -> None:  # pragma: no cover - the server refuses before asking
        raise PermissionError("a recorded session cannot be steered")

    def close(self) -> None:
        self.reader.close()
