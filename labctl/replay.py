"""Replay: a recorded session played back as a rig, through the identical loop.

:class:`ReplayRig` implements the device protocols from a session file: its visible and
thermal cameras return, tick by tick, the frames the recorded run used (with their device
timestamps, counters and flat-field state), its clock steps through the recorded loop times,
and its projector keeps what it is shown instead of lighting anything. Running the same
:class:`~labctl.loop.Loop` and :class:`~labctl.pipeline.Pipeline` on it therefore repeats
the run's perception and control exactly; :class:`DecisionComparer` says whether every
decision matches the recording, and where and how results differ when a setting was changed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labctl.errors import BadInput
from labctl.frames import FfcState, ShownImage, ThermalFrame, VisibleFrame
from labctl.recording.reader import SessionReader
from labctl.safety import REASONS


class ReplayError(BadInput):
    """A session that cannot be replayed (no frames recorded, nothing intact, damaged)."""


#: per-tick fields replay reads back (the recorded side of every comparison)
REPLAY_FIELDS = ("t_loop_s", "thermal_frozen", "lit", "temp_c", "temp_valid", "kbar_per_L", "kbar_valid",
                 "safety_bits", "dark")


def check_session_fields(reader: SessionReader, required: tuple[str, ...] = ()) -> None:
    """SessionFileError naming the dataset when a per-tick field of the session format
    (:func:`labctl.session.tick_fields`) has another shape or dtype kind than the format says
    for the file's station, mode and profile counts, or a ``required`` one is missing."""
    from labctl.session import tick_fields

    f = reader.fields
    n = int(f["temp_c"].shape[0]) if "temp_c" in f and len(f["temp_c"].shape) == 1 else 0
    if "n_stations" in reader.metadata:
        n = int(reader.metadata["n_stations"])
    modes = int(f["mode_amplitudes"].shape[0]) if "mode_amplitudes" in f and len(f["mode_amplitudes"].shape) == 1 else 0
    profiles = int(f["weights"].shape[0]) if "weights" in f and len(f["weights"].shape) == 1 else 0
    expected = {name: (shape, np.dtype(dt).kind) for name, shape, dt, _u, _d in tick_fields(n, modes, profiles)}
    reader.check_fields(expected, required)


def recorded_stations(pipeline_snapshot: dict, geometry, where: str) -> np.ndarray:
    """(n,) the stations s_j (L) the recorded run used: the pipeline snapshot's ``stations``
    (written since session format 2.0), else the geometry's for the recorded station count.
    ConfigError naming ``where`` when the stored list is not n increasing values in [-1/2, 1/2]."""
    from labctl.errors import ConfigError

    n = int(pipeline_snapshot["perception"]["tracking"]["n_stations"])
    stored = pipeline_snapshot.get("stations")
    if stored is None:
        return geometry.stations(n)
    s = stored.get("s") if isinstance(stored, dict) else None
    unit = stored.get("unit") if isinstance(stored, dict) else None
    try:
        arr = np.asarray(s, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if unit != "L" or arr.shape != (n,) or not np.isfinite(arr).all() or np.any(np.diff(arr) <= 0) \
            or arr[0] < -0.5 - 1e-12 or arr[-1] > 0.5 + 1e-12:
        raise ConfigError(where, "stations", f"{arr.size} values, unit {unit!r}",
                          f"must be the {n} increasing stations s_j in [-1/2, 1/2], unit 'L'")
    return arr


def recorded_calibration(reader: SessionReader):
    """The CalibrationSet the recorded run used, from its ``used_calibration`` snapshot
    (written since session format 2.0, also for the simulator's truth); None for an older
    session. ConfigError naming the snapshot when it is damaged."""
    import json
    import tempfile
    from pathlib import Path

    import yaml

    from labctl.calibration_files import CalibrationSet, load_plane_camera
    from labctl.config import Section
    from labctl.errors import ConfigError
    from labctl.kbar_curve import KbarCurve

    if "used_calibration" not in reader.snapshot_names:
        return None
    where = f"{reader.path}:/config/used_calibration"
    snap = reader.snapshot("used_calibration")
    try:
        if not snap.intact:
            raise ValueError("it does not match its stored checksum")
        data = json.loads(snap.data.decode("utf-8"))
        if not isinstance(data, dict):
            raise ValueError("not a mapping")
    except (UnicodeDecodeError, ValueError) as exc:
        raise ConfigError(where, "<text>", f"{len(snap.data)} bytes", f"damaged snapshot ({exc})") from None
    cams, headers = {}, {}
    with tempfile.TemporaryDirectory(prefix="labctl-replay-cal-") as tmp:
        for name in ("visible", "thermal", "projector"):
            if not isinstance(data.get(name), dict):
                raise ConfigError(where, name, type(data.get(name)).__name__, "must be a plane-camera calibration")
            f = Path(tmp) / f"{name}.yaml"
            f.write_text(yaml.safe_dump(data[name], sort_keys=False))
            cams[name], headers[name] = load_plane_camera(f, check=False)
    if not isinstance(data.get("kbar_curve"), dict):
        raise ConfigError(where, "kbar_curve", type(data.get("kbar_curve")).__name__, "must be a kbar(T) curve")
    curve = KbarCurve.from_section(Section(data["kbar_curve"], where, "kbar_curve"))
    latency = data.get("latency_s")
    return CalibrationSet(cams["visible"], cams["thermal"], cams["projector"], curve,
                          float("nan") if latency is None else float(latency), headers, None)


class EndOfRecording(ReplayError):
    """The replay asked for a tick after the last recorded (intact) one: the normal end."""


class _Cursor:
    """Which recorded tick the replay is at; shared by the clock and the devices."""

    def __init__(self, t_loop_s: np.ndarray):
        self.t_loop_s = t_loop_s
        self.k = 0


class ReplayClock:
    """Steps through the recorded loop times: ``sleep_until(t)`` moves to the first recorded
    tick at or after loop time t (the loop asks for t_start + k * period), ``now_s`` is that
    tick's recorded time, so the pipeline sees exactly the recorded t_loop_s."""

    def __init__(self, cursor: _Cursor):
        self._c = cursor
        self._asked = 0

    def now_s(self) -> float:
        if self._asked == 0:  # the loop's t_start: recorded loop times count from 0
            return 0.0
        k = min(self._c.k, self._c.t_loop_s.size - 1)
        return float(self._c.t_loop_s[k])

    def sleep_until(self, t_s: float) -> None:
        # The loop asks for its k-th deadline in order; tick k of the recording answers it.
        if self._asked > 0:
            self._c.k += 1
        self._asked += 1


class _ReplayCamera:
    def __init__(self, reader: SessionReader, stream: str, cursor: _Cursor, n_ticks: int):
        self._r = reader
        self._stream = stream
        self._c = cursor
        self._n = n_ticks
        self._index = reader.frame_of_tick(stream)[:n_ticks]
        info = reader.streams[stream]
        h, w = info.shape[:2]
        self._size = (int(w), int(h))
        self._cache: tuple[int, object] | None = None

    @property
    def size_px(self) -> tuple[int, int]:
        return self._size

    @property
    def unused_frames(self) -> int:
        return 0

    def _stored(self):
        k = self._c.k
        if k >= self._n:
            raise EndOfRecording(f"{self._r.path}: end of the {self._n} replayable ticks")
        i = int(self._index[k])
        if i < 0:
            raise ReplayError(f"{self._r.path}: tick {k} has no {self._stream} frame recorded")
        if self._cache is None or self._cache[0] != i:
            self._cache = (i, self._r.frame(self._stream, i))
        return self._cache[1]

    def close(self) -> None:
        pass


class ReplayVisibleCamera(_ReplayCamera):
    def latest(self, timeout_s: float) -> VisibleFrame:
        f = self._stored()
        return VisibleFrame(f.image, f.t_device_s, f.counter, f.t_host_s)


class ReplayThermalCamera(_ReplayCamera):
    def __init__(self, reader: SessionReader, cursor: _Cursor, n_ticks: int, ticks: dict):
        super().__init__(reader, "thermal", cursor, n_ticks)
        self._frozen = ticks["thermal_frozen"]
        self._ffc = ticks["thermal_ffc_state"] if "thermal_ffc_state" in ticks else None

    def latest(self, timeout_s: float) -> ThermalFrame:
        f = self._stored()
        k = self._c.k
        ffc = FfcState(int(self._ffc[k])) if self._ffc is not None else FfcState.COMPLETE
        return ThermalFrame(f.image, f.t_device_s, f.counter, ffc, bool(self._frozen[k]), f.t_host_s)


class ReplayProjector:
    """Keeps the last image it was shown; lights nothing."""

    def __init__(self, shape_hw: tuple[int, int]):
        self._shape = shape_hw
        self.last_image: np.ndarray | None = None
        self.shown = 0

    @property
    def size_px(self) -> tuple[int, int]:
        return (self._shape[1], self._shape[0])

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        self.last_image = image
        self.shown += 1
        return ShownImage(math.nan, self.shown)

    def dark(self) -> None:
        self.last_image = None

    def close(self) -> None:
        self.last_image = None


@dataclass
class ReplayRig:
    """The three replay devices and the replay clock over one session file."""

    reader: SessionReader
    n_ticks: int
    ticks: dict
    visible: ReplayVisibleCamera
    thermal: ReplayThermalCamera
    projector: ReplayProjector
    clock: ReplayClock

    @classmethod
    def open(cls, reader: SessionReader, projector_shape: tuple[int, int],
             n_ticks: int | None = None) -> "ReplayRig":
        n = reader.n_ticks if n_ticks is None else n_ticks
        if n == 0:
            raise ReplayError(f"{reader.path}: no intact tick to replay")
        for stream in ("visible", "thermal"):
            if stream not in reader.streams:
                raise ReplayError(f"{reader.path}: the session recorded no {stream} frames: "
                                  f"{why_no_frames(reader, stream)}, so perception cannot be replayed")
        ticks = reader.ticks(0, n)
        cursor = _Cursor(np.asarray(ticks["t_loop_s"], dtype=float))
        return cls(reader, n, ticks, ReplayVisibleCamera(reader, "visible", cursor, n),
                   ReplayThermalCamera(reader, cursor, n, ticks), ReplayProjector(projector_shape),
                   ReplayClock(cursor))


def why_no_frames(reader: SessionReader, stream: str) -> str:
    """Why a session holds no ``stream`` frames, from its snapshots: the scene the run used
    renders none (``render: false``: the loop perceived the simulated world's truth), or the
    protocol's ``recording.frames`` was off; else that the session does not say."""
    scene = reader.snapshot_mapping("scene_used")
    scene = scene.get("scene") if isinstance(scene, dict) else None
    camera = scene.get(stream) if isinstance(scene, dict) else None
    if isinstance(camera, dict) and camera.get("render") is False:
        return (f"the run's scene {scene.get('name')!r} renders none (render: false; the loop perceived "
                "the simulated world's truth)")
    protocol = reader.snapshot_mapping("protocol")
    recording = protocol.get("recording") if isinstance(protocol, dict) else None
    if isinstance(recording, dict) and recording.get("frames") is False:
        return "the protocol's recording.frames was off"
    return "the session does not say why"


def replayable_ticks(reader: SessionReader) -> tuple[int, list[str]]:
    """How many leading ticks of a damaged or crashed session can be replayed: their rows
    read back and the frames they used lie inside the file. Returns (n, problems)."""
    report = reader.verify()
    n = report.intact_ticks
    limits = []
    for stream in ("visible", "thermal", "mask"):
        if stream not in reader.streams or n == 0:
            continue
        placed = report.placed_ticks.get(stream, n)
        if placed < n:
            limits.append(f"tick {placed} is the first whose {stream} frame cannot be matched to it "
                          f"(the stream's frame_of_tick is damaged from there)")
            n = placed
        intact = report.intact_frames.get(stream, 0)
        beyond = np.flatnonzero(reader.frame_of_tick(stream)[:n] >= intact)  # (-1: no frame, never beyond)
        if beyond.size:
            limits.append(f"tick {int(beyond[0])} is the first whose {stream} frame is not intact "
                          f"({intact} of {reader.streams[stream].n_frames} {stream} frames are)")
            n = int(beyond[0])
    return n, limits + list(report.problems)


@dataclass
class Difference:
    """How one replayed tick differs from the recording."""

    tick: int
    t_s: float
    stations_differing: int
    mask_pixels_differing: int
    s_range: tuple[float, float]


@dataclass
class DecisionComparer:
    """A TickSink comparing each replayed tick with the recorded one, and ending the replay
    where the recording ended (including an operator's stop).

    recorded: the session's per-tick arrays. stations_recorded: (n,) recorded stations s_j.
    masks: callable tick -> recorded projector image (or None when not recorded).
    """

    recorded: dict
    stations_recorded: np.ndarray
    stations_replayed: np.ndarray
    masks: object
    stop: object
    differences: list[Difference] = field(default_factory=list)
    ticks: int = 0
    replayed_lit_fraction: list[float] = field(default_factory=list)
    max_temp_diff_c: float = 0.0
    max_kbar_diff_per_L: float = 0.0

    def tick(self, k: int, out, timing, visible, thermal) -> None:
        rec = self.recorded
        n_rec = rec["lit"].shape[0]
        if k + 1 < n_rec and int(rec["safety_bits"][k + 1]) & (REASONS["interrupted"] | REASONS["device-error"]):
            # the recording's last tick is its final dark (a stop, or a device error): end there
            self.stop.set("the recorded run was stopped here")
        self.ticks = k + 1
        lit_rec = rec["lit"][k]
        idx = self._nearest_replayed()
        lit_new = out.lit[idx]
        both_t = rec["temp_valid"][k] & out.temp_valid[idx]
        if both_t.any():
            self.max_temp_diff_c = max(self.max_temp_diff_c, float(np.max(np.abs(
                rec["temp_c"][k][both_t] - out.temp_c[idx][both_t]))))
        both_k = rec["kbar_valid"][k] & out.kbar_valid[idx]
        if both_k.any():
            self.max_kbar_diff_per_L = max(self.max_kbar_diff_per_L, float(np.max(np.abs(
                rec["kbar_per_L"][k][both_k] - out.kbar_per_L[idx][both_k]))))
        self.replayed_lit_fraction.append(float(np.mean(out.lit)))
        diff = lit_rec != lit_new
        rec_mask = self.masks(k)
        mask_diff = 0 if rec_mask is None else int(np.count_nonzero(rec_mask != out.mask))
        if diff.any() or mask_diff or bool(rec["dark"][k]) != out.dark:
            s = self.stations_recorded[diff] if diff.any() else np.array([np.nan])
            self.differences.append(Difference(k, float(out.t_s), int(diff.sum()), mask_diff,
                                               (float(np.min(s)), float(np.max(s)))))

    def _nearest_replayed(self) -> np.ndarray:
        """(n_recorded,) index of the replayed station nearest each recorded one: the
        identity for the same stations; with another station count (--set
        tracking.stations=N) decisions, T and kbar are compared there."""
        if self.stations_replayed.size == self.stations_recorded.size:
            return np.arange(self.stations_recorded.size)
        hi = np.clip(np.searchsorted(self.stations_replayed, self.stations_recorded), 1,
                     self.stations_replayed.size - 1)
        lo = hi - 1
        nearer_lo = (self.stations_recorded - self.stations_replayed[lo]
                     <= self.stations_replayed[hi] - self.stations_recorded)
        return np.where(nearer_lo, lo, hi)

    def report(self) -> dict:
        n = self.ticks
        out = {"ticks": n, "decisions_match": not self.differences and n == self.recorded["lit"].shape[0],
               "mismatched_ticks": len(self.differences),
               "max_temp_difference_c": round(self.max_temp_diff_c, 6),
               "max_kbar_difference_per_L": round(self.max_kbar_diff_per_L, 6)}
        if self.differences:
            d0 = self.differences[0]
            out["first_mismatch"] = {"tick": d0.tick, "t_s": round(d0.t_s, 4),
                                     "stations_differing": d0.stations_differing,
                                     "mask_pixels_differing": d0.mask_pixels_differing}
            out["stations_differing_total"] = int(sum(d.stations_differing for d in self.differences))
            out["mask_pixels_differing_total"] = int(sum(d.mask_pixels_differing for d in self.differences))
            lo = min(d.s_range[0] for d in self.differences if not math.isnan(d.s_range[0])) \
                if any(not math.isnan(d.s_range[0]) for d in self.differences) else None
            hi = max(d.s_range[1] for d in self.differences if not math.isnan(d.s_range[1])) \
                if any(not math.isnan(d.s_range[1]) for d in self.differences) else None
            out["where_s"] = None if lo is None else [round(lo, 4), round(hi, 4)]
            out["when_s"] = [round(self.differences[0].t_s, 3), round(self.differences[-1].t_s, 3)]
        return out
