"""A session file's per-tick record as arrays, and what the report derives from it.

:func:`load_session` reads the intact part of a session file (complete, crashed, truncated or
still running) once, into plain numpy arrays, so every figure, the summary and the movie
work on the same data without going back to HDF5. The derived quantities (snaps, compute
time, latency, frame ages, hold ticks, the stations allowed to be lit) are functions of
those arrays, each documented with its exact definition, so that the report says the same
as the loop's own accounting (:class:`labctl.loop.RunResult`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labctl.recording import SessionReader
from labctl.recording.reader import StreamInfo
from labctl.safety import REASONS
from labctl.tick import EVENT_BITS as TICK_EVENT_BITS
from labctl.tick import STAGES

#: the per-tick fields the report reads (others, e.g. curvature, are left in the file)
REPORT_FIELDS = (
    "t_loop_s", "t_wall_s", "visible_t_device_s", "visible_counter", "thermal_t_device_s", "thermal_counter",
    "thermal_frozen", "thermal_ffc_state", "thermal_fresh", "acquire_ms", "show_ms", "late", "alpha_per_L",
    "alpha_measured_per_L",
    "weights", "segment",
    "events", "track_xy_px", "track_valid", "track_quality", "track_found", "track_width_px",
    "centre_height_L", "shape_state", "mode_amplitudes", "temp_c", "temp_valid", "kbar_per_L", "kbar_valid",
    "target_kbar_per_L", "target_temp_c", "reachable", "on", "lit", "safety_bits", "dark",
    *(f"stage_ms_{s}" for s in STAGES),
)

#: bits of the ``events`` field (labctl.tick.EVENT_BITS): bit value -> (kind, direction)
EVENT_BITS = {bit: tuple(name.split("-")) for name, bit in TICK_EVENT_BITS.items()}

#: snap heights are medians over at most this many ticks on each side of the event
SNAP_WINDOW_TICKS = 5

#: frame ages are shown only when the device clock agrees with a loop clock: median age in
#: [0, MAX_MEDIAN_AGE_S] and no age below -AGE_TOLERANCE_S (a frame from the future)
MAX_MEDIAN_AGE_S = 5.0
AGE_TOLERANCE_S = 1e-3


@dataclass(frozen=True)
class Snap:
    """One transition the loop detected (an ``events`` bit): kind "snap" (a fast jump) or
    "continuous" (a slow crossing, labctl.transitions).

    tick: the tick that saw it (row index). t_s: its loop time, s. alpha_per_L: the programme
    amplitude at that tick, 1/L. alpha_measured_per_L: the amplitude the material realised just
    before: the last finite ``alpha_measured_per_L`` of the SNAP_WINDOW_TICKS ticks before the
    snap (the loop's own summary takes the tick before only, so it says null when that tick
    could not measure it), 1/L, NaN if none. direction: "down" or "up". h_before_L / h_after_L: median
    centre height (L) over the last ticks before it in the old state and the first ticks from
    it on in the new state (at most SNAP_WINDOW_TICKS each, never across another snap); NaN
    when no such tick exists.
    """

    tick: int
    t_s: float
    alpha_per_L: float
    direction: str
    h_before_L: float
    h_after_L: float
    alpha_measured_per_L: float = math.nan
    kind: str = "snap"


@dataclass
class SessionData:
    """The intact ticks of one session file, as arrays.

    path: the file. n_ticks: whole, readable ticks (rows 0..n_ticks-1). ticks: {field:
    (n_ticks, *shape) array} for every REPORT_FIELDS entry the file has (plus "tick").
    units: {field: unit}. s: (n_stations,) material station positions in L, in [-1/2, 1/2].
    state: "completed" / "aborted" / "failed" (the exit status), "running" or "incomplete"
    (no exit status: crashed or killed). warnings: one line per thing the report could not
    trust or had to assume. streams: {name: StreamInfo}; intact_frames: {stream: readable
    leading frames}. protocol: the parsed protocol snapshot, or None (protocol_note says why);
    protocol_file_profiles: indices of its profiles read from files (stood in for, see
    :func:`_protocol_from_snapshots`). arch: {"eps", "bc", "from"} of the arch that ran (the
    session's scene_used record, else its strip geometry, else the protocol's:
    :func:`_arch_from_snapshots`), None without any.
    """

    path: Path
    n_ticks: int
    ticks: dict[str, np.ndarray]
    units: dict[str, str]
    s: np.ndarray
    state: str
    exit_status: str | None
    exit_message: str
    opened_as: str
    problems: list[str]
    warnings: list[str]
    streams: dict[str, StreamInfo]
    intact_frames: dict[str, int]
    metadata: dict[str, Any]
    software_version: str
    created_utc: str
    late_commits: int
    snapshot_names: list[str]
    protocol: Any = None
    protocol_note: str = ""
    missing_fields: list[str] = field(default_factory=list)
    protocol_file_profiles: tuple[int, ...] = ()
    arch: dict[str, Any] | None = None
    _theory: Any = field(default=None, repr=False)

    def has(self, *names: str) -> bool:
        return all(n in self.ticks for n in names)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.ticks[name]

    @property
    def n_stations(self) -> int:
        return int(self.s.size)

    @property
    def t_s(self) -> np.ndarray:
        """(n_ticks,) loop time of each tick, s (tick index x nominal period if not recorded)."""
        if "t_loop_s" in self.ticks:
            return self.ticks["t_loop_s"].astype(float)
        return np.arange(self.n_ticks) * 0.111

    @property
    def crashed(self) -> bool:
        """No exit status and no live writer: the run crashed or was killed."""
        return self.exit_status is None and self.state != "running"


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def load_session(path: str | Path, decode_frames: bool = False) -> SessionData:
    """Read the intact part of a session file for reporting.

    A file without an exit status (crashed, killed, still running) or with problems is
    verified first (``SessionReader.verify``) and only the ticks and frames that read back are
    used; what was left out is said in ``warnings``. Raises SessionFileError (naming the file)
    when the file cannot be read as a session at all, or a field has another shape than the
    session format says. decode_frames: decompress every frame while verifying (what the movie
    does anyway; without a movie it is the only way to know the frames are whole).
    """
    from labctl.replay import check_session_fields

    path = Path(path)
    # the reader tells a live writer from a dead one (pid and heartbeat): a running session is
    # read in SWMR mode, a crashed one through its patched superblock
    with SessionReader(path) as r:
        check_session_fields(r)
        warnings: list[str] = []
        n = r.n_ticks
        intact_frames = {name: info.n_frames for name, info in r.streams.items()}
        if r.exit_status is None or r.problems or decode_frames:
            rep = r.verify(decode_frames=decode_frames)
            if rep.intact_ticks < n:
                warnings.append(f"only the first {rep.intact_ticks} of {n} committed ticks read back intact")
            n = rep.intact_ticks
            intact_frames = dict(rep.intact_frames)
        for p in r.problems:
            warnings.append(_one_line(p))
        if r.exit_status is None and r.live:
            warnings.insert(0, f"the session is still being written (its writer, pid {r.writer_pid}, is running): "
                               f"reporting the {n} ticks committed so far")
        elif r.exit_status is None:
            warnings.insert(0, f"the session has no exit status (the writer crashed or was killed): "
                               f"reporting its {n} intact ticks")
        ticks: dict[str, np.ndarray] = {}
        units: dict[str, str] = {}
        missing = [f for f in REPORT_FIELDS if f not in r.fields]
        for name in ("tick", *REPORT_FIELDS):
            if name != "tick" and name not in r.fields:
                continue
            ticks[name] = np.asarray(r.tick_field(name, 0, n))
            units[name] = r.fields[name].unit if name in r.fields else ""
        if missing:
            warnings.append("fields not recorded (their figures are left out or partial): " + ", ".join(missing))
        n_st = _n_stations(r.fields)
        snapshot_names = r.snapshot_names
        protocol, note, file_profiles = _protocol_from_snapshots(r)
        arch = _arch_from_snapshots(r, protocol)
        data = SessionData(
            path=path, n_ticks=n, ticks=ticks, units=units, s=np.linspace(-0.5, 0.5, n_st), state=r.state,
            exit_status=r.exit_status, exit_message=r.exit_message, opened_as=r.opened_as,
            problems=list(r.problems), warnings=warnings, streams=r.streams, intact_frames=intact_frames,
            metadata=dict(r.metadata), software_version=r.software_version, created_utc=r.created_utc,
            late_commits=r.late_commits, snapshot_names=snapshot_names, protocol=protocol, protocol_note=note,
            missing_fields=missing, protocol_file_profiles=file_profiles, arch=arch)
    if protocol is None and note:
        data.warnings.append(note)
    return data


def _n_stations(fields) -> int:
    for name in ("temp_c", "kbar_per_L", "track_valid", "lit", "on", "target_kbar_per_L"):
        if name in fields and len(fields[name].shape) == 1:
            return int(fields[name].shape[0])
    if "track_xy_px" in fields:
        return int(fields["track_xy_px"].shape[0])
    return 0


def _protocol_from_snapshots(r: SessionReader):
    """(protocol, "", file_profiles): the protocol the run used, parsed from its snapshot
    ("protocol" or "protocol*"), or (None, why not, ()). Profile files named by the protocol
    need not exist any more: they are stood in for by a built-in profile (the programme is
    what matters here) and their indices are returned in file_profiles."""
    names = [n for n in r.snapshot_names if n == "protocol"] or \
        [n for n in r.snapshot_names if n.startswith("protocol")]
    if not names:
        return None, "no protocol snapshot in the session: hold segments are taken as ticks of constant programme", ()
    import yaml

    from labctl.config import Section, parse_yaml_text
    from labctl.errors import ConfigError
    from labctl.protocol import parse_protocol

    snap = r.snapshot(names[0])
    where = f"{r.path}:/config/{names[0]}"
    try:
        raw = parse_yaml_text(snap.text)  # as the run read it (YAML 1.2 floats)
        if not isinstance(raw, dict):
            raise ValueError("the top level is not a mapping")
        file_profiles = []
        for i, prof in enumerate(raw.get("profiles") or []):
            if isinstance(prof, dict) and prof.get("name") == "file":
                # only the programme matters here: stand in a built-in profile for a file one
                raw["profiles"][i] = {"name": "mode0"}
                file_profiles.append(i)
        return parse_protocol(Section(raw, where)), "", tuple(file_profiles)
    except (ConfigError, ValueError, yaml.YAMLError, UnicodeDecodeError) as exc:
        return None, (f"the protocol snapshot {where} does not parse ({_one_line(exc)}): hold segments are "
                      "taken as ticks of constant programme"), ()


def _arch_from_snapshots(r: SessionReader, protocol) -> dict[str, Any] | None:
    """{"eps", "bc", "from"} of the arch that ran, from the first record that has it:

    - ``scene_used``: every value of a simulated run's scene (JSON);
    - else eps from the ``pipeline`` record's strip geometry (what the loop ran on, in every
      session), with bc from the ``scene`` record (the scene file a simulated run named, if
      it sets ``strip.bc``) or else the protocol's;
    - else the protocol's eps and bc.

    A record that does not read (damaged, or values out of range) is passed over."""
    from labctl.bc import BC

    def eps_of(value) -> float | None:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0.0 < value < 0.5
        return float(value) if ok else None

    def bc_of(value) -> str | None:
        try:
            return BC.parse(value).value
        except (TypeError, ValueError):
            return None

    used = r.snapshot_mapping("scene_used")
    scene = used.get("scene") if used is not None else None
    if isinstance(scene, dict) and isinstance(scene.get("geometry"), dict):
        eps, bc = eps_of(scene["geometry"].get("eps")), bc_of(scene.get("bc"))
        if eps is not None and bc is not None:
            return {"eps": eps, "bc": bc, "from": "the session's scene"}
    pipeline = r.snapshot_mapping("pipeline")
    geometry = pipeline.get("geometry") if pipeline is not None else None
    eps = eps_of(geometry.get("eps")) if isinstance(geometry, dict) else None
    if eps is not None:
        scene_file = r.snapshot_mapping("scene")
        strip = scene_file.get("strip") if scene_file is not None else None
        bc = bc_of(strip.get("bc")) if isinstance(strip, dict) and "bc" in strip else None
        if bc is not None:
            return {"eps": eps, "bc": bc, "from": "the session's strip and scene file"}
        if protocol is not None:
            return {"eps": eps, "bc": protocol.bc, "from": "the session's strip, the protocol's bc"}
    if protocol is None:
        return None
    return {"eps": float(protocol.eps), "bc": protocol.bc, "from": "the protocol"}


@dataclass(frozen=True)
class Threshold:
    """One theory threshold line: profile (its label), kind "ideal" (the profile as given, with
    the model the arch's eps needs) or "realisable" (heating only, clamp keep-out: shallow
    theory), alpha_per_L (signed), transition (e.g. "asymmetric-snap", "continuous"), model."""

    profile: str
    profile_index: int
    kind: str
    alpha_per_L: float
    transition: str
    model: str


def theory(data: SessionData) -> tuple[list[Threshold], str]:
    """The theory's thresholds for the arch that ran (:func:`labctl.cli._predictions.predictions`
    with :attr:`SessionData.arch`), and a one-line note of what they are for ("" if none).

    Ideal: +-alpha_c of each profile (clamped ends: the way back is the mirror image) with the
    model the arch's eps needs; realisable: both signs for what the rig can apply. Profiles
    read from files are left out (the report does not have them). Computed once per data.
    """
    if data._theory is not None:
        return data._theory
    out: list[Threshold] = []
    note = ""
    if data.protocol is not None and data.arch is not None:
        from labctl.cli._predictions import predictions

        arch = data.arch
        keepout_L = None
        length = data.metadata.get("strip_length_mm")
        if isinstance(length, (int, float)) and not isinstance(length, bool) and length > 0:
            keepout_L = data.protocol.control.clamp_keepout_mm / float(length)
        try:
            rows = predictions(data.protocol, eps=arch["eps"], bc=arch["bc"], keepout_L=keepout_L)
        except Exception as exc:  # noqa: BLE001 - the figure is drawn without theory, and says why
            rows, note = [], f"no theory: {_one_line(exc)}"
        for i, row in enumerate(rows):
            if i in data.protocol_file_profiles:
                continue
            model = row["model"]
            ideal = row.get(model)
            if ideal is not None:
                a = float(ideal["alpha_per_L"])
                signs = (1.0, -1.0) if row["bc"] == "clamped" else (1.0,)
                out += [Threshold(row["profile"], i, "ideal", sg * a, ideal["transition"], model) for sg in signs]
            for side in ("positive", "negative"):
                th = (row.get("realisable") or {}).get(side)
                if th is not None:
                    out.append(Threshold(row["profile"], i, "realisable", float(th["alpha_per_L"]),
                                         th["transition"], "shallow"))
        if not note:
            model = rows[0]["model"] if rows else "shallow"
            note = f"theory: eps {arch['eps']:g}, {arch['bc']} ({arch['from']}), {model} model"
    data._theory = (out, note)
    return data._theory


# -- derived quantities --------------------------------------------------------------------
def snaps(data: SessionData) -> list[Snap]:
    """Every snap of the session, in tick order (see :class:`Snap`)."""
    return [x for x in transitions(data) if x.kind == "snap"]


def transitions(data: SessionData) -> list[Snap]:
    """Every transition of the session (snaps and continuous ones), in tick order; heights
    before/after are never taken across another transition."""
    if not data.has("events"):
        return []
    ev = data["events"].astype(np.int64)
    t = data.t_s
    alpha = data["alpha_per_L"].astype(float) if data.has("alpha_per_L") else np.full(data.n_ticks, np.nan)
    h = data["centre_height_L"].astype(float) if data.has("centre_height_L") else np.full(data.n_ticks, np.nan)
    state = data["shape_state"].astype(np.int64) if data.has("shape_state") else np.sign(np.nan_to_num(h)).astype(int)
    am = data["alpha_measured_per_L"].astype(float) if data.has("alpha_measured_per_L") else \
        np.full(data.n_ticks, np.nan)
    rows = [(int(k), bit) for k in np.flatnonzero(ev) for bit in EVENT_BITS if ev[k] & bit]
    ticks = [k for k, _ in rows]
    out = []
    for i, (k, bit) in enumerate(rows):
        kind, direction = EVENT_BITS[bit]
        new = -1 if direction == "down" else 1
        lo = ticks[i - 1] if i > 0 else 0
        hi = ticks[i + 1] if i + 1 < len(rows) else data.n_ticks
        before = np.flatnonzero(state[lo:k] == -new)[-SNAP_WINDOW_TICKS:] + lo
        after = np.flatnonzero(state[k:hi] == new)[:SNAP_WINDOW_TICKS] + k
        prior = am[max(lo, k - SNAP_WINDOW_TICKS):k]
        prior = prior[np.isfinite(prior)]
        out.append(Snap(k, float(t[k]), float(alpha[k]), direction, _nanmedian(h[before]), _nanmedian(h[after]),
                        float(prior[-1]) if prior.size else math.nan, kind))
    return out


def _nanmedian(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.median(x)) if x.size else math.nan


def stage_ms(data: SessionData) -> dict[str, np.ndarray]:
    """{stage: (n_ticks,) compute time of that pipeline stage, ms} for the recorded stages."""
    return {s: data[f"stage_ms_{s}"].astype(float) for s in STAGES if data.has(f"stage_ms_{s}")}


def compute_ms(data: SessionData) -> np.ndarray:
    """(n_ticks,) the pipeline's compute time per tick, ms: the sum of the stage times (what
    the loop's ``TickOutput.compute_ms`` reports). NaN where no stage was recorded."""
    st = stage_ms(data)
    if not st:
        return np.full(data.n_ticks, np.nan)
    a = np.stack(list(st.values()))
    total = np.nansum(a, axis=0)
    total[np.all(np.isnan(a), axis=0)] = np.nan
    return total


def latency_ms(data: SessionData) -> np.ndarray:
    """(n_ticks,) acquire + compute + show per tick, ms (from the start of acquisition to the
    mask handed to the projector). NaN where a part is missing."""
    acq = data["acquire_ms"].astype(float) if data.has("acquire_ms") else np.full(data.n_ticks, np.nan)
    show = data["show_ms"].astype(float) if data.has("show_ms") else np.full(data.n_ticks, np.nan)
    return acq + compute_ms(data) + show


def frame_age_s(data: SessionData, stream: str) -> tuple[np.ndarray | None, str]:
    """Age of the frame each tick used at the start of the tick, s, and the clock it was taken
    against ("t_loop_s" or "t_wall_s"), or (None, why not).

    Device timestamps are on the device's clock; they are comparable with a loop clock only if
    the rig stamps frames on it (the simulator's virtual clock, V4L2's CLOCK_MONOTONIC). A
    clock is accepted when the median age lies in [0, MAX_MEDIAN_AGE_S] and no frame is
    younger than -AGE_TOLERANCE_S; otherwise the ages are not shown.
    """
    name = f"{stream}_t_device_s"
    if not data.has(name):
        return None, f"{name} not recorded"
    dev = data[name].astype(float)
    for ref in ("t_loop_s", "t_wall_s"):
        if not data.has(ref):
            continue
        age = data[ref].astype(float) - dev
        ok = np.isfinite(age)
        if not ok.any():
            continue
        med = float(np.median(age[ok]))
        if 0.0 <= med <= MAX_MEDIAN_AGE_S and float(np.min(age[ok])) >= -AGE_TOLERANCE_S:
            return age, ref
    return None, f"the {stream} device clock is not comparable with the loop clock"


def hold_ticks(data: SessionData) -> tuple[np.ndarray, str]:
    """(n_ticks,) bool: ticks in a hold segment, and how that was decided.

    With the protocol snapshot: the recorded ``segment`` index names the segment (its kind
    "hold"), exactly as the loop decides it. Without: ticks whose alpha and profile weights
    equal the previous tick's (an approximation: the first tick of a hold is not counted).
    """
    n = data.n_ticks
    if data.protocol is not None and data.has("segment"):
        segs = data.protocol.program.segments
        idx = np.clip(data["segment"].astype(np.int64), 0, len(segs) - 1)
        kinds = np.array([seg.kind == "hold" for seg in segs])
        return kinds[idx], "protocol"
    if not data.has("alpha_per_L"):
        return np.zeros(n, dtype=bool), "unknown"
    a = data["alpha_per_L"].astype(float)
    same = np.zeros(n, dtype=bool)
    same[1:] = a[1:] == a[:-1]
    if data.has("weights"):
        w = data["weights"].astype(float).reshape(n, -1)
        same[1:] &= np.all(w[1:] == w[:-1], axis=1)
    return same, "constant-programme"


def allowed_stations(data: SessionData) -> tuple[np.ndarray, dict[str, Any]]:
    """(n_stations,) bool: stations the controller may light (outside the clamp keep-out),
    and where the keep-out and strip length came from.

    keep-out: the protocol's ``control.clamp_keepout_mm`` (its default without a protocol);
    strip length: the run metadata ``strip_length_mm`` / ``length_mm`` if recorded, else
    :class:`labctl.strip.StripGeometry`'s default. Same rule as the pipeline:
    |s| <= 1/2 - keepout / length.
    """
    from labctl.protocol import ControlSpec
    from labctl.strip import StripGeometry

    keepout = data.protocol.control.clamp_keepout_mm if data.protocol is not None else ControlSpec.clamp_keepout_mm
    length, source = StripGeometry.length_mm, "default"
    for key in ("strip_length_mm", "length_mm"):
        value = data.metadata.get(key)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > 0:
            length, source = float(value), f"metadata {key}"
            break
    info = {"clamp_keepout_mm": keepout, "strip_length_mm": length, "strip_length_from": source,
            "keepout_from": "protocol" if data.protocol is not None else "default"}
    return np.abs(data.s) <= 0.5 - keepout / length, info


def ffc_ticks(data: SessionData) -> np.ndarray:
    """(n_ticks,) bool: ticks whose thermal frame the camera's flat-field correction froze
    (``thermal_frozen``, or ``thermal_ffc_state`` IN_PROGRESS: the shutter closed)."""
    from labctl.frames import FfcState

    out = np.zeros(data.n_ticks, dtype=bool)
    if data.has("thermal_frozen"):
        out |= data["thermal_frozen"].astype(bool)
    if data.has("thermal_ffc_state"):
        out |= data["thermal_ffc_state"].astype(np.int64) == int(FfcState.IN_PROGRESS)
    return out


def runs(active: np.ndarray) -> list[tuple[int, int]]:
    """[(first, last)] tick indices of each run of True in a bool series."""
    a = np.asarray(active, dtype=bool)
    if not a.any():
        return []
    d = np.diff(np.concatenate([[0], a.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1).tolist(), (np.flatnonzero(d == -1) - 1).tolist()))


def safety_matrix(data: SessionData) -> tuple[list[str], np.ndarray]:
    """Interlock reasons and a (n_reasons, n_ticks) bool matrix of when each was active."""
    names = list(REASONS)
    if not data.has("safety_bits"):
        return names, np.zeros((len(names), data.n_ticks), dtype=bool)
    bits = data["safety_bits"].astype(np.int64)
    return names, np.stack([(bits & REASONS[n]) != 0 for n in names])


def episodes(active: np.ndarray) -> np.ndarray:
    """Indices where a bool series switches on (its rising edges, the first tick included)."""
    a = np.asarray(active, dtype=bool)
    if a.size == 0:
        return np.zeros(0, dtype=np.int64)
    return np.flatnonzero(a & ~np.concatenate([[False], a[:-1]]))
