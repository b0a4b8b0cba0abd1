"""``labctl calibrate``: run calibration procedures on a rig and write the calibration set.

    labctl calibrate {projector,thermal,kbar,latency,drift,all} --rig RIG.yaml [--out DIR]

- projector: the visible camera from the dot card, then the projector (visible.yaml,
  projector.yaml);
- thermal: heated spots on the card (thermal.yaml; needs visible.yaml and projector.yaml in DIR);
- kbar: the strip clamped at one end, heated level by level (kbar_T.yaml and
  kbar_T.report.yaml; needs the three plane cameras in DIR);
- latency: flash-to-frame loop-back (latency.yaml);
- drift: check the set in DIR against the rig as a run uses it (writes nothing);
- all: projector, thermal, kbar, latency, then checks that DIR loads as a calibration set
  and runs the drift check.

A rig file with ``backend: sim`` and ``scene: SCENE.yaml`` runs everything on the simulated
rig (examples/rigs/sim.yaml); with ``backend: hardware`` it opens the rig's devices and asks
the operator to set up each target (the dot card needs ``--card CARD.yaml``).
Without --out the set goes where the rig file's ``calibration: {dir: ...}`` points, so a run
on that rig finds it; paths in a rig file are relative to the rig file's folder, --out (a
command-line path) to the current folder.
A calibration whose residuals exceed its limits is refused: nothing is written for it and the
command exits with status 2. Reference: docs/calibration.md.
"""

from __future__ import annotations

import argparse
import logging
import math
from pathlib import Path

ORDER = 50

log = logging.getLogger(__name__)

STEPS = ("projector", "thermal", "kbar", "latency", "drift", "all")


def register(subparsers) -> None:
    p = subparsers.add_parser("calibrate", help="run calibration procedures on a rig and write the calibration files",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("step", choices=STEPS, help="which procedure to run")
    p.add_argument("--rig", required=True, metavar="RIG.yaml", help="rig file (backend sim or hardware)")
    p.add_argument("--out", metavar="DIR", help="calibration folder to write (and read earlier steps from); default: "
                                               "the rig file's calibration.dir (relative to the rig file's folder)")
    p.add_argument("--card", metavar="CARD.yaml", help="the dot card's layout (default on a simulated rig: its card)")
    p.add_argument("--strip-id", default=None, help="strip identifier for the kbar(T) file (default: the rig's name)")
    p.add_argument("--free-length-mm", type=float, default=None, help="kbar(T): free length of the clamped strip")
    p.add_argument("--clamp-angle-deg", type=float, default=None, help="kbar(T): direction the strip leaves the clamp")
    p.add_argument("--kbar-t-max", type=float, default=None, metavar="C", help="kbar(T): highest temperature (75 C)")
    p.add_argument("--kbar-max-step", type=float, default=None, metavar="PER_L",
                   help="kbar(T): largest kbar change between heating levels (0.5/L)")
    p.add_argument("--kbar-no-cooling", action="store_true", help="kbar(T): no cooling branch (no hysteresis check)")
    p.add_argument("--flashes", type=int, default=None, help="latency: number of flashes (30)")
    p.add_argument("--drift-limit-px", type=float, default=1.0, help="drift: limit, visible px (1.0)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(handler=run)


def _rig_calibration_dir(path: str) -> Path:
    """The rig file's calibration.dir, resolved against the rig file's folder."""
    from labctl.errors import UsageError
    from labctl.rig_file import load_rig_file

    if not Path(path).exists():
        raise UsageError(f"labctl calibrate: --rig {path!r}: no such file")
    rig = load_rig_file(path)
    if rig.calibration_dir is None:
        raise UsageError(f"labctl calibrate: {path} has no calibration: {{dir: ...}}; give --out DIR")
    return rig.calibration_dir


def _load_rig(path: str):
    """(the validated RigFile, the scene (sim backend) or None): the rig file read by the
    loader ``labctl run`` uses (labctl.rig_file), every field checked, unknown ones refused."""
    from labctl.errors import UsageError
    from labctl.rig_file import load_rig_file

    if not Path(path).exists():
        raise UsageError(f"labctl calibrate: --rig {path!r}: no such file")
    rig = load_rig_file(path)
    if rig.backend == "sim":
        from sim.scene import default_scene, load_scene

        return rig, load_scene(rig.scene) if rig.scene else default_scene()
    return rig, None


def _targets(args, progress, rig, scene):
    """The Targets for the rig file (:func:`_load_rig`), the card layout and the cantilever fixture."""
    from calibration.kbar_curve import Cantilever
    from calibration.patterns import card_layout_from_section
    from labctl.config import load_yaml
    from labctl.errors import UsageError

    name, backend = rig.name, rig.backend
    card = card_layout_from_section(load_yaml(args.card, what="card")) if args.card else None
    fixture_kw = {}
    if args.free_length_mm is not None:
        if not args.free_length_mm > 0:
            raise UsageError(f"labctl calibrate: --free-length-mm must be > 0, got {args.free_length_mm}")
        fixture_kw["free_length_mm"] = args.free_length_mm
    if args.clamp_angle_deg is not None:
        fixture_kw["angle_rad"] = math.radians(args.clamp_angle_deg)
    if backend == "sim":
        from calibration.sim_targets import CardSpec, SimTargets

        g = scene.geometry
        fixture = Cantilever(reference_length_mm=g.length_mm, band_width_mm=g.band_width_mm, **fixture_kw)
        spec = CardSpec(layout=card) if card is not None else CardSpec()
        targets = SimTargets(scene, name, card=spec, cantilever=fixture)
        progress(f"rig {name}: simulated (scene {scene.name})")
        return targets, spec.layout, fixture
    from calibration import Bench, OperatorTargets
    from hardware.rig import open_devices
    from labctl.clock import WallClock

    if card is None and args.step in ("projector", "thermal", "all"):
        raise UsageError("labctl calibrate: a hardware rig needs --card CARD.yaml (the dot card's layout)")
    visible, thermal, projector = open_devices(rig.devices)
    fixture = Cantilever(**fixture_kw)
    progress(f"rig {name}: hardware")
    return OperatorTargets(Bench(visible, thermal, projector, WallClock(), name)), card, fixture


def _need(out: Path, names: tuple[str, ...], step: str):
    """The plane cameras an earlier step wrote (UsageError naming the step that writes them)."""
    from labctl.calibration_files import SET_FILES, load_plane_camera
    from labctl.errors import UsageError

    cams = {}
    for n in names:
        path = out / SET_FILES[n]
        if not path.exists():
            writer = "projector" if n in ("visible", "projector") else "thermal"
            raise UsageError(f"labctl calibrate {step}: {path} is missing; run `labctl calibrate {writer}` first")
        cams[n], _ = load_plane_camera(path)
    return cams


def _row(name: str, header, unit_keys: dict[str, str]) -> str:
    r = header.residuals
    parts = [f"{label} {r[k]:.4g}" for k, label in unit_keys.items() if k in r and math.isfinite(r[k])]
    return f"  {name:<10} " + ", ".join(parts)


def run(args: argparse.Namespace) -> int:
    from labctl.calibration_files import load_calibration_set
    from labctl.config import check_output_folder
    from labctl.errors import UsageError

    from labctl.progress import StepLog

    progress = StepLog(__name__)  # INFO records: --quiet hides them
    if args.out is None:
        args.out = str(_rig_calibration_dir(args.rig))
        progress(f"--out: the rig file's calibration.dir, {args.out}")
    rig, scene = _load_rig(args.rig)  # a bad rig file is refused before --out is created
    out = check_output_folder(args.out, "labctl calibrate: --out")
    if args.flashes is not None and args.flashes < 1:
        raise UsageError(f"labctl calibrate: --flashes must be >= 1, got {args.flashes}")
    targets, card, fixture = _targets(args, progress, rig, scene)
    step = args.step
    rows: list[str] = []
    try:
        if step in ("projector", "all"):
            rows += _run_projector(targets, card, out, progress)
        if step in ("thermal", "all"):
            rows += _run_thermal(targets, card, out, progress)
        if step in ("kbar", "all"):
            rows += _run_kbar(targets, fixture, out, args, progress)
        if step in ("latency", "all"):
            rows += _run_latency(targets, out, args, progress)
        if step == "all":
            cal = load_calibration_set(out)
            progress(f"calibration set {out} loads: {', '.join(sorted(cal.headers))}")
        if step in ("drift", "all"):
            from calibration.drift import check_drift

            cal = load_calibration_set(out)
            res = check_drift(targets.bench("run"), cal, limit_px=args.drift_limit_px, progress=progress)
            rows.append(f"  {'drift':<10} max {res.max_px:.3g} px, rms {res.rms_px:.3g} px "
                        f"({'EXCEEDS' if res.exceeded else 'within'} {res.limit_px:g} px)")
            if res.exceeded:
                print("\n".join(rows))
                log.error("labctl calibrate: %s: recalibrate before running", res.message)
                return 1
    finally:
        targets.close()
    print(f"calibration {step} on rig {targets.rig} -> {out}")
    print("\n".join(rows))
    return 0


def _run_projector(targets, card, out: Path, progress) -> list[str]:
    from calibration.projector import calibrate_projector, calibrate_visible

    bench = targets.bench("card")
    vis = calibrate_visible(bench, card, progress=progress)
    vis.save(out)
    proj = calibrate_projector(bench, vis.camera, card, progress=progress)
    proj.save(out)
    return [_row("visible", vis.header, {"rms_px": "rms px", "max_px": "max px"}),
            _row("projector", proj.header, {"rms_px": "rms projector px", "max_px": "max",
                                            "rms_camera_px": "rms camera px", "rms_mm": "rms mm"})]


def _run_thermal(targets, card, out: Path, progress) -> list[str]:
    from calibration.thermal import calibrate_thermal

    cams = _need(out, ("visible", "projector"), "thermal")
    th = calibrate_thermal(targets.bench("card"), cams["visible"], cams["projector"], card, progress=progress)
    th.save(out)
    return [_row("thermal", th.header, {"rms_px": "rms thermal px", "max_px": "max", "rms_mm": "rms mm"})]


def _run_kbar(targets, fixture, out: Path, args, progress) -> list[str]:
    from calibration.kbar_curve import KbarSettings, calibrate_kbar

    cams = _need(out, ("visible", "thermal", "projector"), "kbar")
    given = {"t_max_c": args.kbar_t_max, "max_step_per_L": args.kbar_max_step,
             "cooling_every": 0 if args.kbar_no_cooling else None}
    s = KbarSettings(strip_id=args.strip_id or targets.rig, **{k: v for k, v in given.items() if v is not None})
    res = calibrate_kbar(targets.bench("cantilever"), fixture, cams["visible"], cams["thermal"], cams["projector"],
                         settings=s, progress=progress)
    res.save(out)
    return [_row("kbar(T)", res.header, {"rms_per_L": "rms /L", "max_per_L": "max /L",
                                         "hysteresis_max_per_L": "hysteresis /L"})
            + f", {len(res.points)} levels, {res.curve.temp_min_c:.1f}-{res.curve.temp_max_c:.1f} C"]


def _run_latency(targets, out: Path, args, progress) -> list[str]:
    import dataclasses

    from calibration.latency import LatencySettings, measure_latency

    s = LatencySettings() if args.flashes is None else dataclasses.replace(LatencySettings(), flashes=args.flashes)
    res = measure_latency(targets.bench("card"), settings=s, progress=progress)
    res.save(out)
    st = res.stats
    return [f"  {'latency':<10} median {st['median_s'] * 1e3:.1f} ms, 5-95% {st['p05_s'] * 1e3:.1f}-"
            f"{st['p95_s'] * 1e3:.1f} ms, {res.samples_s.size} flashes"]
