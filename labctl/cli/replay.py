"""``labctl replay``: run a recorded session's frames through the identical pipeline.

    labctl replay SESSION.h5 [--json] [--set SECTION.FIELD=VALUE ...] [--calibration DIR]

With the recorded configuration it reproduces every recorded decision and says so; with
overrides (``--set tracking.stations=301``, ``--set control.hysteresis_k=0.5``, another
calibration folder) it reports where and how the results differ. A truncated or crashed
session replays what is intact, and says so.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import logging
import tempfile
from pathlib import Path

log = logging.getLogger(__name__)

ORDER = 35

#: --set names that differ from the settings' own field names
ALIASES = {"tracking.stations": "tracking.n_stations"}


def register(subparsers) -> None:
    p = subparsers.add_parser("replay", help="replay a session's frames through the pipeline and compare decisions",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("session", help="session file (.h5) written by labctl sim/run --out")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a perception (tracking., shape., thermal., reconstruct.) or control. setting")
    p.add_argument("--calibration", metavar="DIR", help="replay with another calibration set")
    p.add_argument("--quiet", action="store_true", help="no progress line")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from labctl.errors import UsageError
    from labctl.recording.reader import SessionReader

    path = Path(args.session)
    if not path.exists():
        raise UsageError(f"{path}: no such session file")
    reader = SessionReader(path)
    try:
        return _replay(args, path, reader)
    finally:
        reader.close()


def _replay(args, path, reader) -> int:
    import yaml

    from labctl.calibration_files import load_calibration_set
    from labctl.cli import _experiment as X
    from labctl.config import Section, parse_yaml_text
    from labctl.errors import UsageError
    from labctl.loop import Loop, Rig, StopRequest
    from labctl.perception import perception_config_from_section
    from labctl.protocol import parse_protocol
    from labctl.replay import (REPLAY_FIELDS, DecisionComparer, EndOfRecording, ReplayError, ReplayRig,
                               check_session_fields, replayable_ticks)
    from labctl.replay import recorded_stations as replay_stations
    from labctl.strip import StripGeometry

    check_session_fields(reader, REPLAY_FIELDS)
    notes = []
    n_ticks = None
    if reader.state not in ("completed", "aborted", "failed") or reader.opened_as != "closed" or reader.problems:
        n_ticks, problems = replayable_ticks(reader)
        if n_ticks == 0:
            raise ReplayError(f"{path}: no tick can be replayed: "
                              + "; ".join(problems[:2] or [f"the session is {reader.state} ({reader.opened_as})"]))
        notes.append(f"the session is {reader.state} ({reader.opened_as}): replaying its {n_ticks} intact "
                     f"ticks of {reader.n_ticks}")
        notes += list(dict.fromkeys([*reader.problems, *problems]))[:4]
    names = reader.snapshot_names
    for needed in ("protocol", "pipeline"):
        if needed not in names:
            raise UsageError(f"{path}: the session has no {needed} snapshot; it was not written by labctl sim/run")
    proto_where = f"{path}:/config/protocol"
    proto_raw = _snapshot_yaml(reader, "protocol", proto_where)
    pipe_cfg = _snapshot_yaml(reader, "pipeline", f"{path}:/config/pipeline")
    pipe_sec = Section(pipe_cfg, f"{path}:/config/pipeline")
    geometry = _geometry(StripGeometry, pipe_sec.section("geometry"))
    # the recorded run's stations, read before --set changes the perception settings (a
    # --set tracking.stations=N replays on N stations, compared on the recorded ones)
    recorded_stations = replay_stations(pipe_cfg, geometry, f"{path}:/config/pipeline")
    perception_raw = copy.deepcopy(pipe_sec.section("perception").data)
    control_over = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or "." not in key:
            raise UsageError(f"--set {item}: expected SECTION.FIELD=VALUE")
        key = ALIASES.get(key, key)
        section, fld = key.split(".", 1)
        try:  # the loader of the files themselves: 1e-1 is a number, as in the protocol file
            parsed = parse_yaml_text(value)
        except yaml.YAMLError as exc:
            raise UsageError(f"--set {item}: not a valid value ({' '.join(str(exc).split())})") from None
        if section == "control":
            control_over[fld] = parsed
        elif section in perception_raw:
            if fld not in perception_raw[section]:
                aliases = [a.split(".", 1)[1] for a in ALIASES if a.startswith(f"{section}.")]
                raise UsageError(f"--set {item}: {section} has no setting {fld!r} "
                                 f"(known: {', '.join(sorted([*perception_raw[section], *aliases]))})")
            perception_raw[section][fld] = parsed
        else:
            raise UsageError(f"--set {item}: unknown section {section!r} "
                             f"(tracking, shape, thermal, reconstruct, control)")
    perception = perception_config_from_section(Section(perception_raw, "--set"))
    if control_over:  # through the protocol's own parser: the same types and limits as the file
        control = proto_raw.get("control") if isinstance(proto_raw.get("control"), dict) else {}
        proto_raw = {**proto_raw, "control": {**control, **control_over}}
        proto_where = f"--set over {proto_where}"
    protocol = parse_protocol(Section(proto_raw, proto_where))
    calibration = _calibration(reader, args.calibration, load_calibration_set)
    settings_sec = pipe_sec.section("settings")
    ambient = settings_sec.number("ambient_c", min=-50.0, max=200.0)
    offsets = tuple(settings_sec.number(f"{cam}_exposure_offset_s", 0.0, min=-10.0, max=10.0)
                    for cam in ("visible", "thermal"))
    shape = tuple(int(v) for v in pipe_sec.array("projector_shape", length=2))
    if min(shape) < 1:
        raise pipe_sec.error("projector_shape", list(shape), "must be two positive sizes")

    for stream, cam in (("visible", calibration.visible), ("thermal", calibration.thermal)):
        info = reader.streams.get(stream)
        if info is not None and tuple(info.shape) != (cam.height_px, cam.width_px):
            raise ReplayError(f"{path}: dataset /streams/{stream}/frames holds {info.shape[1]} x {info.shape[0]} px "
                              f"frames, but the calibration's {stream} camera is {cam.width_px} x {cam.height_px} px")
    if "mask" in reader.streams and tuple(reader.streams["mask"].shape) != shape:
        raise ReplayError(f"{path}: dataset /streams/mask/frames has shape {reader.streams['mask'].shape}, "
                          f"the pipeline snapshot's projector_shape {list(shape)}")
    replay = ReplayRig.open(reader, shape, n_ticks)
    rig = Rig("replay", replay.visible, replay.thermal, replay.projector, replay.clock)
    pipeline = X.build_pipeline(protocol, calibration, geometry, replay.projector.size_px, ambient_c=ambient,
                                perception=perception, exposure_offsets_s=offsets)
    stop = StopRequest()
    masks = (lambda k: reader.frame_at_tick("mask", k).image) if "mask" in reader.streams else (lambda k: None)
    if "mask" not in reader.streams:
        notes.append("the session has no mask stream: the projector images are not compared")
    comparer = DecisionComparer(replay.ticks, recorded_stations, pipeline.stations, masks, stop)
    status = None
    if not args.quiet and not args.json:
        from labctl.status import StatusLine

        status = StatusLine(float(replay.ticks["t_loop_s"][-1]), label="replay")
    try:
        Loop(rig, pipeline, sinks=(comparer,), status=status, stop=stop, watchdog_timeout_s=60.0).run()
    except EndOfRecording:
        pass
    except ReplayError as exc:
        notes.append(f"replay stopped early: {exc}")
    finally:
        if status is not None:
            status.close()
    report = comparer.report()
    report["session"] = str(path)
    report["overrides"] = list(args.set) + ([f"calibration={args.calibration}"] if args.calibration else [])
    report["notes"] = notes
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        _print(report)
    same_config = not report["overrides"]
    return 0 if (report["decisions_match"] or not same_config) else 1


def _snapshot_yaml(reader, name: str, where: str) -> dict:
    """A stored configuration snapshot (YAML or JSON text) as a mapping; ConfigError naming the
    session and the snapshot when it is damaged or not a mapping."""
    import yaml

    from labctl.config import parse_yaml_text
    from labctl.errors import ConfigError

    snap = reader.snapshot(name)
    if not snap.intact:
        raise ConfigError(where, "sha256", snap.sha256[:16],
                          "the snapshot does not match its stored checksum (damaged)")
    try:
        data = parse_yaml_text(snap.data.decode("utf-8"))
    except UnicodeDecodeError:
        raise ConfigError(where, "<text>", f"{len(snap.data)} bytes", "not UTF-8 text (damaged)") from None
    except yaml.YAMLError as exc:
        raise ConfigError(where, "<text>", name, f"not valid YAML/JSON: {' '.join(str(exc).split())}") from None
    if not isinstance(data, dict):
        raise ConfigError(where, "<top>", type(data).__name__, "must be a mapping (damaged snapshot)")
    return data


def _geometry(cls, sec):
    """The strip geometry of the pipeline snapshot, every field checked like a config file."""

    values = {}
    for f in dataclasses.fields(cls):
        if f.default is None:
            values[f.name] = None if sec.raw(f.name, None) is None else sec.number(f.name, min=0.0, min_inclusive=False)
        else:
            values[f.name] = sec.number(f.name, default=f.default, min=0.0)
    sec.reject_unknown()
    try:
        return cls(**values)
    except (TypeError, ValueError) as exc:
        raise sec.error("", values, str(exc)) from None


def _calibration(reader, override, load_calibration_set):
    """The calibration the recorded run used: its snapshot files, or the simulator's truth."""
    if override:
        return load_calibration_set(override)
    from labctl.replay import recorded_calibration

    recorded = recorded_calibration(reader)  # the calibration the run used, written out in full
    if recorded is not None:
        return recorded
    cal_files = [n for n in reader.snapshot_names if n.startswith("calibration_")]
    if cal_files:  # the loader reads a folder: a private one, removed once read
        with tempfile.TemporaryDirectory(prefix="labctl-replay-cal-") as tmp:
            for name in cal_files:
                (Path(tmp) / f"{name[len('calibration_'):]}.yaml").write_bytes(reader.snapshot(name).data)
            return load_calibration_set(tmp, max_age_days=float("inf"))
    from labctl.config import parse_yaml_text
    from sim.devices import ideal_calibration
    from sim.scene import default_scene, scene_from_mapping

    if "scene" in reader.snapshot_names:
        scene = scene_from_mapping(parse_yaml_text(reader.snapshot("scene").text) or {}, "session:/config/scene")
    else:
        scene = default_scene()
    return ideal_calibration(scene)


def _print(report: dict) -> None:
    """The replay's verdict on stdout; its notes (what it could not compare) as warnings."""
    for note in report["notes"]:
        log.warning("%s", note)
    if report["decisions_match"]:
        print(f"replayed {report['ticks']} ticks: every decision matches the recording")
        return
    print(f"replayed {report['ticks']} ticks: {report['mismatched_ticks']} differ from the recording")
    if "first_mismatch" in report:
        fm = report["first_mismatch"]
        print(f"  first at tick {fm['tick']} (t = {fm['t_s']} s): {fm['stations_differing']} stations, "
              f"{fm['mask_pixels_differing']} projector pixels")
        where = report["where_s"]
        # (no station decision differs when only the mask's pixels do)
        where_text = f"s in {where}" if where is not None else "no station decision differs"
        print(f"  where: {where_text}, when: t in {report['when_s']} s")
        print(f"  total: {report['stations_differing_total']} station decisions, "
              f"{report['mask_pixels_differing_total']} projector pixels")
    print(f"  largest difference in T: {report['max_temp_difference_c']} C, in kbar: "
          f"{report['max_kbar_difference_per_L']}/L")
