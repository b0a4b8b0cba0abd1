"""``labctl sim``: run a protocol closed-loop on the simulated rig (headless, virtual clock).

    labctl sim [PROTOCOL] [--scene SCENE] [--out SESSION.h5] [--summary-json F] [--realtime]
               [--calibration DIR] [--dry-run]

With no arguments it runs the built-in central-70% hysteresis protocol on the default scene
(the lab's rig). The controller sees only the simulated cameras' frames and drives only the
simulated projector, exactly as on the real rig.
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from labctl.cli._run_options import add_run_options

ORDER = 20

log = logging.getLogger(__name__)


def register(subparsers) -> None:
    p = subparsers.add_parser("sim", help="run a protocol closed-loop on the simulated rig",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("protocol", nargs="?", help="protocol file (default: the built-in central-70%% hysteresis loop)")
    p.add_argument("--scene", help="scene file (default: the lab's rig, examples/scenes/default.yaml)")
    p.add_argument("--calibration", metavar="DIR", help="calibration set to use (default: the simulator's truth)")
    p.add_argument("--out", metavar="SESSION.h5", help="record the run to this session file")
    p.add_argument("--realtime", action="store_true", help="pace the virtual clock to the wall clock")
    p.add_argument("--dry-run", action="store_true", help="validate and print the programme, reachability and "
                                                          "the theory's thresholds; run nothing")
    p.add_argument("--skip-drift-check", action="store_true",
                   help="with --calibration: do not check the projector<->camera mapping before the run")
    add_run_options(p)
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from labctl.calibration_files import load_calibration_set
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.cli import _snapshots
    from labctl.errors import exit_code
    from labctl.loop import Rig
    from labctl.protocol import load_protocol
    from sim.devices import SimRig, ideal_calibration
    from sim.scene import default_scene, load_scene

    proto_path = Path(args.protocol) if args.protocol else X.default_protocol_path()
    protocol = load_protocol(proto_path)
    scene = load_scene(args.scene) if args.scene else default_scene()
    check_output_paths(args)
    X.check_run(protocol, scene.geometry, live=args.live, out=args.out, truth_perception=X.renders_no_frames(scene))
    # the calibration the run uses: its kbar(T) curve is the one reachability is judged on
    calibration = load_calibration_set(args.calibration) if args.calibration else ideal_calibration(scene)
    if scene.bc.value != protocol.bc or abs(scene.eps - protocol.eps) > 1e-12:
        log.warning("the protocol says bc %s, eps %g; the scene's arch (bc %s, eps %g) is what runs and what "
                    "the theory printed is for", protocol.bc, protocol.eps, scene.bc.value, scene.eps)
    if args.dry_run:
        return _dry_run(protocol, scene, calibration, args)
    if not args.allow_unreachable:
        unreachable = _predictions.unreachable_targets(protocol, calibration.kbar_curve, scene.heat.ambient_c,
                                                       scene.geometry)
        _predictions.refuse_unreachable(proto_path, unreachable)

    sim_rig = SimRig(scene, paced=args.realtime)
    if sim_rig.kernel_warm_up_s > 1.0:
        log.info("compiled the simulator's kernels in %.1f s (once per installation: numba caches them)",
                 sim_rig.kernel_warm_up_s)
    ambient = scene.heat.ambient_c
    rig = Rig(scene.name, sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close,
              info={"backend": "sim", "scene": scene.name})
    if args.calibration and not args.skip_drift_check:
        print(X.drift_check(rig, calibration, scene.name))
    snapshots = {"protocol": proto_path}  # the writer records the resolved path with the bytes
    if args.scene:
        snapshots["scene"] = Path(args.scene)
    snapshots["scene_used"] = _snapshots.scene_snapshot(scene)  # every value, also of the built-in default
    if args.calibration:
        for f in sorted(Path(args.calibration).glob("*.yaml")):
            snapshots[f"calibration_{f.stem}"] = f
    metadata = {"backend": "sim", "scene": scene.name, "protocol": protocol.name,
                "calibration": str(args.calibration) if args.calibration else "simulator truth (ideal)",
                "scene_file": str(args.scene or "built-in default"), "protocol_file": str(proto_path)}
    metadata.update({k: getattr(args, k) for k in ("operator", "sample", "note") if getattr(args, k)})
    truth = X.truth_perception_for(scene, sim_rig)
    result = X.run_experiment(protocol, rig, calibration, scene.geometry, ambient_c=ambient, out=args.out,
                              snapshots=snapshots, metadata=metadata, overwrite=args.overwrite,
                              status=not args.quiet, live=args.live, full_frames=args.full_frames,
                              truth_perception=truth, arch=_arch(scene))
    summary = result.summary()
    summary["theory"] = _predictions.predictions(protocol, **_arch(scene))
    summary["world"] = _world_report(sim_rig)
    X.print_summary(summary, args.out)
    if args.summary_json:
        Path(args.summary_json).write_text(json.dumps(summary, indent=2) + "\n")
    return exit_code(result.exit_status)


def check_output_paths(args: argparse.Namespace) -> None:
    """Refuse, before anything runs, an output the run could not write at its end: --out (see
    :func:`labctl.recording.writer.check_session_output`) and --summary-json."""
    from labctl.config import check_output_file
    from labctl.recording.writer import check_session_output

    if args.out:
        check_session_output(args.out, args.overwrite)
    if args.summary_json:
        check_output_file(args.summary_json, "--summary-json")


def _arch(scene) -> dict:
    """The arch that runs: the scene's eps and boundary conditions."""
    return {"eps": float(scene.eps), "bc": scene.bc.value}


def _world_report(sim_rig) -> dict:
    st = sim_rig.status()
    return {"model": st["model"], "expected_error": st["expected_error"], "snaps": st["snaps"],
            "dynamic_s": st["dynamic_s"], "projector_dark_at_end": bool(sim_rig.projector.is_dark)}


def _dry_run(protocol, scene, calibration, args) -> int:
    """Print what a run of ``protocol`` on ``scene`` with ``calibration`` (the set the run
    uses: --calibration or the scene's truth) would do; the run's exit code for it (0, or
    EXIT_BAD_INPUT when the run would refuse an unreachable programme)."""
    from labctl.cli import _predictions
    from labctl.errors import EXIT_BAD_INPUT
    from labctl.perception import PerceptionConfig

    stations = scene.geometry.stations(PerceptionConfig().n_stations)
    preds = _predictions.predictions(protocol, **_arch(scene))
    curve = calibration.kbar_curve
    profiles = _predictions.profiles_at(protocol, stations)
    reach = _predictions.reachability(protocol, curve, scene.heat.ambient_c, stations, profiles)
    print(f"scene {scene.name}: eps {scene.eps:g}, strip {scene.geometry.length_mm:g} mm, bc {scene.bc.value}")
    print("\n".join(_predictions.dry_run_lines(protocol, preds, reach, curve)))
    print("\n".join(_session_lines(protocol, scene, calibration, args)))
    if reach["unreachable"] and not args.allow_unreachable:
        print("the run would refuse to start: the programme leaves the material's range "
              "(--allow-unreachable runs it anyway)")
        return EXIT_BAD_INPUT
    return 0


def _session_lines(protocol, scene, calibration, args) -> list[str]:
    """The dry run's lines on the session file --out would write (the expected size and the
    space where it goes; see labctl.cli._session_space.session_size_lines)."""
    from labctl.cli import _session_space
    from labctl.perception import PerceptionConfig

    cfg = PerceptionConfig()
    frames = protocol.recording.frames and scene.visible.render and scene.thermal.render

    def estimate(full: bool):
        return _session_space.expected_session_bytes(protocol, calibration, scene.geometry, n_stations=cfg.n_stations,
                                                     n_modes=cfg.shape.basis_size, full_frames=full, frames=frames)

    lines = _session_space.session_size_lines(args.out, estimate(args.full_frames), estimate(True))
    return lines if args.out else [lines[0].replace("session:", "session (with --out):", 1), *lines[1:]]
