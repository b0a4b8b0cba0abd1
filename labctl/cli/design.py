"""``labctl design``: find the stimulation profile for a goal, and hand it to a protocol.

    labctl design --objective min-threshold|max-energy --bc clamped --eps 0.012
                  [--family binary|offset-rect|modes] [--segments N] [--min-width W]
                  [--keepout K] [--robust-offset D] [--method shallow|nonlinear]
                  [--out PROFILE.yaml] [--protocol PROTOCOL.yaml] [--json] [--seed S]
    labctl design map --family offset-rect --bc clamped --eps 0.012 --out DIR

Lengths (W, K, D) in units of the strip length L. The result has ``labctl theory``'s JSON
shape plus ``design`` (the profile) and ``search``. docs/design.md has the method and the
verified optima.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path

from labctl.cli.theory import BC_CHOICES, DEFAULT_EPS
from labctl.errors import UsageError

ORDER = 11
#: sim.design's objectives and families, for --help without importing sim (tests/test_cli checks)
OBJECTIVES = ("min-threshold", "max-energy")
FAMILIES = ("binary", "offset-rect", "modes")
MAX_SEGMENTS = 12
#: the strip length the protocol's clamp keep-out is written for, mm (PHYSICS.md section 1)
STRIP_LENGTH_MM = 40.0
#: the hysteresis ramps go to this multiple of the threshold, at RAMP_RATE per second (1/L/s)
RAMP_FACTOR = 1.5
RAMP_RATE = 0.02


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design", help="design the stimulation profile for a goal (lowest threshold, largest snap energy)",
        description="Search a family of profiles p(s) in [0, 1] for the one that snaps the arch at the lowest "
                    "amplitude (min-threshold: alpha_c / sqrt(eps)) or releases the most energy per alpha^2 "
                    "(max-energy), with the rig's constraints; print it in labctl theory's shape, write it as a "
                    "profile file and a hysteresis protocol. 'labctl design map' writes the offset-rect maps "
                    "and the two-mode phase diagram instead.")
    p.add_argument("what", nargs="?", choices=("optimum", "map"), default="optimum",
                   help="optimum (default): design one profile; map: write maps to --out DIR")
    p.add_argument("--objective", choices=OBJECTIVES, help="what to optimise (required for an optimum)")
    p.add_argument("--bc", choices=BC_CHOICES, default="clamped", help="boundary conditions (default clamped)")
    p.add_argument("--eps", type=float, default=DEFAULT_EPS,
                   help=f"end-shortening / L in (0, 1) (default {DEFAULT_EPS})")
    p.add_argument("--family", choices=FAMILIES, default=None,
                   help="design space (default binary; map: offset-rect, the only family it maps)")
    p.add_argument("--segments", type=int, default=None, metavar="N",
                   help="binary: at most N lit segments (default 2); modes: the first N mode curvatures (default 4)")
    p.add_argument("--min-width", type=float, metavar="W", help="shortest lit segment or dark gap, in L, in (0, 1)")
    p.add_argument("--keepout", type=float, default=0.0, metavar="K", help="p = 0 within K (in L) of each clamp")
    p.add_argument("--robust-offset", type=float, default=0.0, metavar="D",
                   help="optimise the worst case over pattern shifts in [-D, D] (in L)")
    p.add_argument("--method", choices=("shallow", "nonlinear"), default="shallow",
                   help="analyse the optimum with the shallow theory (default) or re-check it with the elastica")
    p.add_argument("--out", metavar="PATH", help="optimum: profile file to write (YAML s, p); map: output folder")
    p.add_argument("--protocol", metavar="PROTOCOL.yaml", help="write a hysteresis protocol for the designed profile")
    p.add_argument("--seed", type=int, default=0, help="seed of the global search (default 0)")
    p.add_argument("--resolution", type=int, default=100, metavar="N", help="map: N x N grid (default 100)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run)


def _check(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.eps) and 0.0 < args.eps < 1.0):
        raise UsageError(f"--eps must be in (0, 1), got {args.eps:g}")
    if args.segments is not None and not (1 <= args.segments <= MAX_SEGMENTS):
        raise UsageError(f"--segments must be between 1 and {MAX_SEGMENTS}, got {args.segments}")
    if args.min_width is not None and not (math.isfinite(args.min_width) and 0.0 < args.min_width < 1.0):
        raise UsageError(f"--min-width must be in (0, 1) (a length in units of L), got {args.min_width:g}")
    if not (math.isfinite(args.keepout) and 0.0 <= args.keepout < 0.5):
        raise UsageError(f"--keepout must be in [0, 0.5) (a length in units of L), got {args.keepout:g}")
    if not (math.isfinite(args.robust_offset) and 0.0 <= args.robust_offset < 0.5):
        raise UsageError(f"--robust-offset must be in [0, 0.5) (a length in units of L), got {args.robust_offset:g}")
    width = args.min_width or 0.0
    if 1.0 - 2.0 * args.keepout <= width:
        raise UsageError(f"--keepout {args.keepout:g} leaves {max(1 - 2 * args.keepout, 0):g} of the strip, "
                         f"nothing to light with --min-width {width:g}")
    if args.family is None:
        args.family = "offset-rect" if args.what == "map" else "binary"
    if args.family == "modes" and args.min_width is not None:
        raise UsageError("--min-width applies to the binary and offset-rect families")
    if args.what == "optimum" and args.objective is None:
        raise UsageError("labctl design needs --objective (min-threshold or max-energy)")
    if args.what == "map":
        if args.out is None:
            raise UsageError("labctl design map needs --out DIR")
        if args.family != "offset-rect":
            raise UsageError(f"labctl design map maps the offset-rect family only (got --family {args.family})")
        if not (4 <= args.resolution <= 1000):
            raise UsageError(f"--resolution must be between 4 and 1000, got {args.resolution}")
        if args.protocol:
            raise UsageError("--protocol goes with a designed optimum, not with map")


def _check_outputs(args: argparse.Namespace) -> None:
    """UsageError naming the option and the path when a file or folder the command will write
    cannot be: checked before the search runs. The map's --out folder is created here."""
    from labctl.config import check_output_file, check_output_folder

    if args.what == "map":
        check_output_folder(args.out, "--out")
        return
    if args.out:
        check_output_file(args.out, "--out")
    if args.protocol:
        check_output_file(args.protocol, "--protocol")
        if not args.out:
            check_output_file(_protocol_profile_path(args.protocol), "--protocol (its profile file)")


def _protocol_profile_path(protocol: str) -> Path:
    """Where the designed profile goes when --protocol is given without --out: beside it."""
    return Path(protocol).with_name(Path(protocol).stem + "_profile.yaml")


def run(args: argparse.Namespace) -> int:
    _check(args)
    _check_outputs(args)
    if args.what == "map":
        return _run_map(args)
    from sim.design import Constraints, design

    constraints = Constraints(min_width=args.min_width or 0.0, keepout=args.keepout, robust_offset=args.robust_offset)
    segments = args.segments if args.segments is not None else (4 if args.family == "modes" else 2)
    try:
        d = design(args.objective, args.bc, args.eps, family=args.family, segments=segments, constraints=constraints,
                   method=args.method, seed=args.seed)
    except ValueError as exc:
        raise UsageError(" ".join(str(exc).split())) from None
    data = d.to_json()
    if args.out:
        write_profile_file(Path(args.out), d)
        data["design"]["profile_file"] = str(args.out)
    if args.protocol:
        profile_path = Path(args.out) if args.out else _protocol_profile_path(args.protocol)
        if not args.out:
            write_profile_file(profile_path, d)
            data["design"]["profile_file"] = str(profile_path)
        Path(args.protocol).write_text(protocol_text(d, data, profile_path, Path(args.protocol)))
        data["design"]["protocol_file"] = str(args.protocol)
    if args.json:
        print(json.dumps(data))
    else:
        print(format_design(data))
    return 0


def write_profile_file(path: Path, d) -> None:
    """The designed profile as a profile file (YAML s, p) that ``--profile-file`` and protocols read."""
    import numpy as np

    from sim.design import samples_of
    from labctl.profiles import PiecewiseLinearProfile

    prof = d.profile
    if isinstance(prof, PiecewiseLinearProfile):
        s, p = samples_of(prof)
    else:  # pragma: no cover - every family builds piecewise-linear profiles
        s = np.linspace(-0.5, 0.5, 4001)
        p = prof(s)
    th = d.result.to_json()["threshold"]
    lines = [f"# labctl design: {d.objective}, family {d.family}, bc {d.bc}, eps {d.eps:g}",
             f"# threshold alpha_c = {th['alpha']}/L ({th['alpha_per_sqrt_eps']} sqrt(eps)), {th['transition']}",
             "# jumps are ramps of 1e-7 L (a threshold bias of ~1e-14)",
             "s: [" + ", ".join(repr(float(v)) for v in s) + "]",
             "p: [" + ", ".join(repr(float(v)) for v in p) + "]"]
    path.write_text("\n".join(lines) + "\n")


def protocol_text(d, data: dict, profile_path: Path, protocol_path: Path) -> str:
    """A hysteresis protocol: ramp against the arch's state past its threshold until it snaps,
    then the other way until it snaps back (the rig realises negative alpha by heating the
    complement), then back to 0. The clamp keep-out is the design's."""
    th = data["threshold"]
    alpha = th["alpha"]
    if alpha is None:
        raise UsageError("the designed profile has no threshold: nothing to ramp to")
    sign = 1.0 if data.get("opposes", "up") in ("up", None) else -1.0
    peak = math.ceil(RAMP_FACTOR * alpha / 0.05) * 0.05
    rel = os.path.relpath(profile_path.resolve(), protocol_path.resolve().parent)
    symmetric = th["transition"] == "symmetric-snap" or (data.get("mechanism") == "branch-point" and d.bc != "mixed")
    keepout_mm = round(d.constraints.keepout * STRIP_LENGTH_MM, 6)
    return "\n".join([
        f"# labctl design: {d.objective} on {d.bc} ends, family {d.family}. Shallow threshold",
        f"# alpha_c = {alpha:.4f}/L ({th['alpha_per_sqrt_eps']:.4f} sqrt(eps)), {th['transition']}"
        f" ({data.get('mechanism')}); ramps to {RAMP_FACTOR:g} x alpha_c at {RAMP_RATE:g}/L/s.",
        f"protocol: design-{d.objective}-{d.bc}",
        f"description: Hysteresis loop of the {d.objective} profile designed by labctl design",
        f"bc: {d.bc}",
        f"eps: {d.eps:g}",
        "profiles:",
        f"  - {{name: file, path: {json.dumps(rel)}}}",
        "program:",
        "  - {hold: 5}",
        f"  - {{ramp_to: {sign * peak:.2f}, rate: {RAMP_RATE:g}, until: snap-down}}",
        "  - {hold: 10}",
        f"  - {{ramp_to: {-sign * peak:.2f}, rate: {RAMP_RATE:g}, until: snap-up}}",
        "  - {hold: 10}",
        "  - {ramp_to: 0.0, rate: 0.05}",
        "  - {hold: 5}",
        "limits: {max_temp_c: 85, max_on_time_s: 900}",
        f"control: {{controller: bang-bang, hysteresis_k: 0.2, power: 0.4, mirror: {'true' if symmetric else 'false'}, "
        f"clamp_keepout_mm: {keepout_mm:g}}}",
        "recording: {frames: true}",
        ""])


def format_design(data: dict) -> str:
    th = data["threshold"]
    des, sea = data["design"], data["search"]
    lines = [f"objective {des['objective']}, family {des['family']}, bc {data['bc']}, eps {data['eps']:g}"]
    if "segments" in des:
        lines.append("lit segments: " + ", ".join(f"[{a:+.5f}, {b:+.5f}]" for a, b in des["segments"]))
    if "gamma" in des:
        lines.append(f"top-hat width gamma = {des['gamma']:.5f}, centre l = {des['l']:+.5f}")
    if "mode_coefficients" in des:
        lines.append(f"offset {des['offset']:+.4f}, mode coefficients "
                     + ", ".join(f"{c:+.4f}" for c in des["mode_coefficients"]))
    lines += [
        f"threshold alpha_c = {_f(th['alpha'], '.5g')}/L = {_f(th['alpha_per_sqrt_eps'], '.6g')} sqrt(eps), "
        f"f = {_f(th['f'], '.6g')}",
        f"transition {th['transition']} (mechanism {data.get('mechanism')}), opposes the {data.get('opposes')} state",
        f"energy release / alpha^2 = {_f(data['energy_release']['per_alpha2'], '.6g')} B L, / eps = "
        f"{_f(data['energy_release']['per_eps'], '.6g')} B/L  (method {data['method']})",
        f"search: {sea['evaluations']} evaluations in {sea['seconds']:.2f} s, {sea['restarts_agreeing']} of "
        f"{sea['restarts']} restarts agree",
    ]
    for key in ("profile_file", "protocol_file"):
        if key in des:
            lines.append(f"wrote {des[key]}")
    return "\n".join(lines)


def _f(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def _run_map(args: argparse.Namespace) -> int:
    from sim.design.plots import write_maps

    out = Path(args.out)  # created by _check_outputs
    written = write_maps(out, args.bc, args.eps, resolution=args.resolution, seed=args.seed)
    if args.json:
        print(json.dumps(written))
    else:
        print(f"offset-rect map ({args.resolution} x {args.resolution}, {written['map_seconds']:g} s): "
              f"{written['offset_rect_csv']}")
        for obj, o in written["optima"].items():
            unit = "alpha_c/sqrt(eps)" if obj == "min-threshold" else "dE/alpha^2"
            print(f"  {obj}: width {o['gamma']:.4f}, centre {o['l']:+.4f}, {unit} {o['value']:.4f}")
        crit = ", ".join(f"{a1:+.4f}" for _, a1 in written["critical_points"])
        print(f"two-mode phase diagram: {written['phase_csv']} (critical points at alpha_1/sqrt(eps) = {crit})")
        figures = written.get("figures", [])
        for path in [figures] if isinstance(figures, str) else figures:  # a str says why there are none
            print(f"figure: {path}")
    return 0
