"""``labctl run``: run a protocol closed-loop on the rig a rig file describes.

    labctl run PROTOCOL --rig RIG.yaml [--out SESSION.h5] [--summary-json F] [--dry-run]

A real rig (``backend: hardware``) runs on the wall clock with a 111 ms deadline; a rig file
with ``backend: sim`` runs the simulator exactly as ``labctl sim`` does. ``--dry-run`` checks
every device answers (opening each, reading back its mode, never lighting anything), the
calibration set, and prints the programme with the theory's thresholds.
"""

from __future__ import annotations

import argparse
import json
from contextlib import suppress
from pathlib import Path

from labctl.cli._run_options import add_run_options

ORDER = 30


def register(subparsers) -> None:
    p = subparsers.add_parser("run", help="run a protocol closed-loop on a rig (hardware or simulated)",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("protocol", help="protocol file")
    p.add_argument("--rig", required=True, metavar="RIG.yaml", help="rig file (examples/rigs/lab.yaml, sim.yaml)")
    p.add_argument("--out", metavar="SESSION.h5",
                   help="session file (default: sessions/PROTOCOL-YYYYmmdd-HHMMSS.h5; every real run is recorded)")
    p.add_argument("--no-record", action="store_true", help="do not record the run (simulated rigs only)")
    p.add_argument("--dry-run", action="store_true", help="check devices and calibration, print the programme; "
                                                          "light nothing")
    p.add_argument("--skip-drift-check", action="store_true",
                   help="do not check the projector<->camera mapping against the calibration before the run")
    add_run_options(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.errors import UsageError, exit_code
    from labctl.protocol import load_protocol
    from labctl.rig_file import load_rig_file

    protocol = load_protocol(args.protocol)
    rig_file = load_rig_file(args.rig)
    if args.out and Path(args.out).exists() and not args.overwrite:
        raise UsageError(f"--out {args.out}: the file exists (use --overwrite to replace it)")
    if args.dry_run:
        return _dry_run(protocol, rig_file, args.out, args.full_frames, args.live, args.no_record,
                        args.allow_unreachable)
    if args.no_record and rig_file.backend == "hardware":
        raise UsageError("--no-record: a run on the real rig is always recorded")
    if args.out is None and not args.no_record:
        args.out = default_session_path(protocol)
        Path("sessions").mkdir(exist_ok=True)
    scene = load_rig_scene(rig_file)
    X.check_run(protocol, rig_file.strip if scene is None else scene.geometry, live=args.live, out=args.out,
                truth_perception=scene is not None and X.renders_no_frames(scene))
    rig, calibration, geometry, ambient, info = open_rig(rig_file, scene)
    if not args.allow_unreachable:
        try:
            unreachable = _predictions.unreachable_targets(protocol, calibration.kbar_curve, ambient, geometry)
            _predictions.refuse_unreachable(args.protocol, unreachable)
        except UsageError:
            rig.projector.dark()
            rig.close()
            raise
    if calibration.folder is not None and not args.skip_drift_check:
        try:
            print(X.drift_check(rig, calibration, rig_file.name))
        except BaseException:
            rig.projector.dark()
            rig.close()
            raise
    snapshots = {"protocol": Path(args.protocol), "rig": Path(args.rig)}  # the writer records each resolved path
    if rig_file.scene is not None:
        snapshots["scene"] = rig_file.scene
    if "scene_used" in info:
        snapshots["scene_used"] = info["scene_used"]
    if calibration.folder is not None:
        for f in sorted(Path(calibration.folder).glob("*.yaml")):
            snapshots[f"calibration_{f.stem}"] = f
    metadata = {**{k: str(v) for k, v in info.items() if k not in ("arch", "truth_perception", "scene_used")},
                "protocol": protocol.name, "rig": rig_file.name}
    metadata.update({k: getattr(args, k) for k in ("operator", "sample", "note") if getattr(args, k)})
    result = X.run_experiment(protocol, rig, calibration, geometry, ambient_c=ambient, out=args.out,
                              snapshots=snapshots, metadata=metadata, overwrite=args.overwrite,
                              status=not args.quiet, live=args.live, full_frames=args.full_frames, arch=info["arch"],
                              truth_perception=info.get("truth_perception"))
    summary = result.summary()
    summary["theory"] = _predictions.predictions(protocol, **info["arch"])
    X.print_summary(summary, args.out, simulated=rig_file.backend == "sim")
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    return exit_code(result.exit_status)  # docs/exit-codes.md


def default_session_path(protocol) -> str:
    """Where a run records without --out: sessions/PROTOCOL-YYYYmmdd-HHMMSS.h5."""
    import time

    return str(Path("sessions") / f"{protocol.name}-{time.strftime('%Y%m%d-%H%M%S')}.h5")


def load_rig_scene(rig_file):
    """The simulated world of a ``backend: sim`` rig file (its scene file, or the built-in
    default), None for a real rig."""
    if rig_file.backend != "sim":
        return None
    from sim.scene import default_scene, load_scene

    return load_scene(rig_file.scene) if rig_file.scene else default_scene()


#: the room temperature a real rig's file may leave out (``ambient_c``), C
HARDWARE_AMBIENT_C = 22.0


def rig_ambient_c(rig_file, scene) -> float:
    """The ambient temperature a run on the rig assumes, C: the rig file's ``ambient_c``, else
    the simulated scene's (``scene``: :func:`load_rig_scene`'s, None for a real rig), else
    :data:`HARDWARE_AMBIENT_C`."""
    if rig_file.ambient_c is not None:
        return rig_file.ambient_c
    return scene.heat.ambient_c if scene is not None else HARDWARE_AMBIENT_C


def open_rig(rig_file, scene=None):
    """(Rig, CalibrationSet, StripGeometry, ambient_c, info) for a rig file; devices open,
    projector dark. info: backend, scene, the arch that runs ({"eps", "bc"}) and, for a
    simulated scene that renders no frames, its truth perception. ``scene``: the simulated
    rig's scene, already loaded (None: :func:`load_rig_scene`)."""
    from labctl.cli import _experiment as X
    from labctl.cli import _snapshots
    from labctl.calibration_files import load_calibration_set
    from labctl.clock import WallClock
    from labctl.errors import ConfigError
    from labctl.loop import Rig

    if rig_file.backend == "sim":
        from sim.devices import SimRig

        scene = scene or load_rig_scene(rig_file)
        sim_rig = SimRig(scene)
        cal = load_calibration_set(rig_file.calibration_dir) if rig_file.calibration_dir else sim_rig.calibration
        rig = Rig(rig_file.name, sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
        ambient = rig_ambient_c(rig_file, scene)
        truth = X.truth_perception_for(scene, sim_rig)
        return rig, cal, scene.geometry, ambient, {"backend": "sim", "scene": scene.name,
                                                   "arch": {"eps": float(scene.eps), "bc": scene.bc.value},
                                                   "truth_perception": truth,
                                                   "scene_used": _snapshots.scene_snapshot(scene)}
    if rig_file.calibration_dir is None or not rig_file.calibration_dir.is_dir():
        raise ConfigError(rig_file.source, "calibration.dir", str(rig_file.calibration_dir),
                          "a real rig needs a calibration set: run `labctl calibrate all --rig ... "
                          "--card CARD.yaml` first (the dot card: docs/calibration.md)")
    cal = load_calibration_set(rig_file.calibration_dir)
    from hardware.rig import open_devices

    visible, thermal, projector = open_devices(rig_file.devices)

    def close() -> None:
        for dev in (projector, visible, thermal):
            with suppress(Exception):  # close everything we can
                dev.close()

    rig = Rig(rig_file.name, visible, thermal, projector, WallClock(), close)
    ambient = rig_ambient_c(rig_file, None)
    return rig, cal, rig_file.strip, ambient, {"backend": "hardware",
                                               "arch": {"eps": float(rig_file.strip.eps), "bc": None}}


def _refusal(exc, folder) -> str:
    """A calibration set's ConfigError for a line that already names the set's ``folder``: the
    file within it (none for the folder itself), the field (none for a missing file or folder),
    the problem, and the offending value unless it is that path again."""
    from labctl.errors import short_repr

    folder = Path(folder)
    file = Path(exc.file) if exc.file else folder
    where = "" if file == folder else f"{file.relative_to(folder) if file.is_relative_to(folder) else file}: "
    field = "" if exc.field in ("calibration", "file") else f"{exc.field}: "
    got = "" if str(exc.value) in (str(folder), str(file), file.name) else f" (got {short_repr(exc.value)})"
    return f"{where}{field}{exc.problem}{got}"


def _dry_run(protocol, rig_file, out: str | None = None, full_frames: bool = False, live: str | None = None,
             no_record: bool = False, allow_unreachable: bool = False) -> int:
    from labctl.calibration_files import load_calibration_set
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.cli import _session_space
    from labctl.errors import ConfigError, UsageError
    from labctl.perception import PerceptionConfig

    print(f"rig {rig_file.name} ({rig_file.backend})")
    ok = True
    curve = cal = scene = None
    if rig_file.backend == "hardware":
        from hardware.rig import probe

        for report in probe(rig_file.devices):
            print(report.text())
            ok &= report.ok
        geometry = rig_file.strip
        arch = {"eps": float(geometry.eps), "bc": None}
    else:
        scene = load_rig_scene(rig_file)
        print(f"simulated rig: scene {scene.name} (eps {scene.eps:g})")
        geometry, curve = scene.geometry, scene.kbar_curve
        arch = {"eps": float(scene.eps), "bc": scene.bc.value}
    try:  # what the run refuses of the protocol and the options before it opens a device
        X.check_run(protocol, geometry, live=live, out=None if no_record else out or default_session_path(protocol),
                    truth_perception=scene is not None and X.renders_no_frames(scene))
    except (ConfigError, UsageError) as exc:
        print(f"the run would be refused: {exc}")
        ok = False
    if rig_file.calibration_dir is not None:
        try:
            cal = load_calibration_set(rig_file.calibration_dir)
            curve = cal.kbar_curve
            print(f"calibration {rig_file.calibration_dir}: accepted")
        except ConfigError as exc:
            print(f"calibration {rig_file.calibration_dir}: REFUSED: {_refusal(exc, rig_file.calibration_dir)}")
            ok = False
    elif rig_file.backend == "hardware":
        print("calibration: none configured (calibration.dir): the run would be refused")
        ok = False
    reach = None
    if curve is not None:
        stations = geometry.stations(PerceptionConfig().n_stations)
        ambient = rig_ambient_c(rig_file, scene)
        profiles = _predictions.profiles_at(protocol, stations)
        reach = _predictions.reachability(protocol, curve, ambient, stations, profiles)
    print("\n".join(_predictions.dry_run_lines(protocol, _predictions.predictions(protocol, **arch), reach, curve)))
    if reach is not None and reach["unreachable"] and not allow_unreachable:
        print("the run would be refused: the material cannot reach the programme's targets "
              "(--allow-unreachable runs it anyway)")
        ok = False
    if cal is None and rig_file.backend == "sim":
        from sim.devices import ideal_calibration

        cal = ideal_calibration(scene)
    if cal is None:
        print("session: expected size unknown without a calibration set (it gives the cameras' sizes)")
    else:
        cfg = PerceptionConfig()

        def estimate(full: bool):
            return _session_space.expected_session_bytes(protocol, cal, geometry, n_stations=cfg.n_stations,
                                                         n_modes=cfg.shape.basis_size, full_frames=full)

        out = out or str(Path("sessions") / f"{protocol.name}.h5")
        print("\n".join(_session_space.session_size_lines(out, estimate(full_frames), estimate(True))))
    print("dry run: " + ("every check passed" if ok else "PROBLEMS found (see above)"))
    return 0 if ok else 1
