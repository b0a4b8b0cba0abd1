"""``labctl theory``: what a stimulation profile does to the arch (threshold, snap energy).

    labctl theory --profile rect --width 0.7 [--offset 0] --bc clamped --eps 0.012 [--json]
    labctl theory --profile-file p.csv --bc pinned --eps 0.02 --modes 128

Prints a table by default; ``--json`` prints :meth:`sim.theory_result.TheoryResult.to_json`.
Methods are looked up in :data:`METHODS` (name -> runner(profile, bc, eps, args)); each runner
imports its model lazily so ``labctl --help`` stays instant.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any, Callable

from labctl.bc import BC
from labctl.errors import ConfigError, UsageError

ORDER = 10
#: labctl.profiles.NAMES but "file" (--profile-file), for --help without importing numpy (tests/test_cli checks)
PROFILE_CHOICES = ("mode0", "mode1", "binary-mode0", "binary-mode1", "rect", "max-energy", "min-threshold", "symmetric")
BC_CHOICES = tuple(b.value for b in BC)
DEFAULT_EPS = 0.012  # the main experiment (PHYSICS.md section 1)
MAX_MODES = 4096
#: PHYSICS.md: shallow theory is good to a few percent up to eps ~ 5%; above, the nonlinear model
SHALLOW_EPS_LIMIT = 0.05
#: sim.shallow.DEFAULT_N_MODES, for --help without importing sim (tests/test_cli checks they agree)
HELP_N_MODES = 48


def _run_shallow(profile: Any, bc: str, eps: float, args: argparse.Namespace):
    from sim.shallow import DEFAULT_N_MODES, analyse

    return analyse(profile, bc, eps, n_modes=args.modes or DEFAULT_N_MODES)


def _run_nonlinear(profile: Any, bc: str, eps: float, args: argparse.Namespace):
    from sim.continuation import analyse

    return analyse(profile, bc, eps)


#: method name -> runner(profile, bc, eps, args) -> sim.theory_result.TheoryResult
METHODS: dict[str, Callable[..., Any]] = {"shallow": _run_shallow, "nonlinear": _run_nonlinear}


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "theory",
        help="threshold, transition and snap energy of a stimulation profile (arch theory)",
        description="Predict what kbar = alpha p(s) does to the compressed arch: the threshold amplitude "
                    "alpha_c (peak-to-peak kbar, 1/L) of the stimulation that opposes the arch's state, the "
                    "force there, the character of the transition, the energy released and the passive "
                    "ratio eps_th/eps_fab.",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--profile", choices=PROFILE_CHOICES,
                     help="a named profile (PHYSICS.md section 5); mode profiles are those of --bc")
    src.add_argument("--profile-file", metavar="FILE", help="samples of p(s): YAML {s: [...], p: [...]} or CSV s,p")
    p.add_argument("--width", type=float, help="top-hat width in (0, 1] (--profile rect)")
    p.add_argument("--offset", type=float, help="top-hat centre in [-0.5, 0.5] (--profile rect; default 0)")
    p.add_argument("--bc", choices=BC_CHOICES, default="clamped", help="boundary conditions (default clamped)")
    p.add_argument("--eps", type=float, default=DEFAULT_EPS,
                   help=f"end-shortening / L in (0, 1) (default {DEFAULT_EPS})")
    p.add_argument("--method", choices=sorted(METHODS), default="shallow", help="arch theory (default shallow)")
    p.add_argument("--modes", type=int, metavar="N",
                   help=f"number of buckling modes kept (shallow method; default {HELP_N_MODES})")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(handler=run)


def _check_args(args: argparse.Namespace) -> None:
    if not (math.isfinite(args.eps) and 0.0 < args.eps < 1.0):
        raise UsageError(f"--eps must be in (0, 1), got {args.eps:g}")
    if args.profile == "rect":
        if args.width is None:
            raise UsageError("--profile rect needs --width")
        if not (math.isfinite(args.width) and 0.0 < args.width <= 1.0):
            raise UsageError(f"--width must be in (0, 1], got {args.width:g}")
        if args.offset is not None and not (math.isfinite(args.offset) and -0.5 <= args.offset <= 0.5):
            raise UsageError(f"--offset must be in [-0.5, 0.5], got {args.offset:g}")
    elif args.width is not None or args.offset is not None:
        raise UsageError("--width and --offset apply to --profile rect only")
    if args.modes is not None and not (2 <= args.modes <= MAX_MODES):
        raise UsageError(f"--modes must be between 2 and {MAX_MODES}, got {args.modes}")


def _load_profile(args: argparse.Namespace):
    from labctl.profiles import get_profile

    if args.profile_file is not None:
        try:
            return get_profile("file", path=args.profile_file)
        except ConfigError as exc:
            # one line, whatever the parser's message looked like
            raise ConfigError(exc.file, exc.field, exc.value, " ".join(str(exc.problem).split())) from None
    try:
        return get_profile(args.profile, bc=args.bc, width=args.width, offset=args.offset)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run(args: argparse.Namespace) -> int:
    _check_args(args)
    profile = _load_profile(args)
    try:
        result = METHODS[args.method](profile, args.bc, args.eps, args)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        print(format_table(result))
    return 0


def _fmt(x: Any, spec: str = ".6g") -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return "nan" if not math.isfinite(x) else format(x, spec)
    return str(x)


def format_table(result) -> str:
    """The human-readable summary of a TheoryResult."""
    data = result.to_json()
    th = data["threshold"]
    ex = result.extras
    rows: list[tuple[str, str]] = [
        ("profile", data["profile"]),
        ("boundary conditions", data["bc"]),
        ("eps (end-shortening / L)", _fmt(data["eps"])),
        ("method", f"{data['method']}" + (f" ({ex['n_modes']} modes)" if "n_modes" in ex else "")),
        ("threshold alpha (1/L)", _fmt(th["alpha"], ".4g")),
        ("alpha / sqrt(eps)", _fmt(th["alpha_per_sqrt_eps"], ".5g")),
        ("force at threshold f", _fmt(th["f"], ".6g")),
        ("transition", th["transition"] + (f" ({ex['mechanism']})" if ex.get("mechanism") else "")),
    ]
    if ex.get("opposes"):
        rows.append(("opposes the state", ex["opposes"]))
    if "f_modes" in ex:
        rows.append(("f_0, f_1", ", ".join(_fmt(v, ".6g") for v in ex["f_modes"])))
    rows += [
        ("energy release / alpha^2 (B L)", _fmt(data["energy_release"]["per_alpha2"], ".5g")),
        ("energy release / eps (B/L)", _fmt(data["energy_release"]["per_eps"], ".5g")),
        ("passive eps_th / eps_fab", _fmt(data["passive"]["eps_threshold_over_eps_fab"], ".5g")),
    ]
    width = max(len(k) for k, _ in rows)
    lines = [f"{k.ljust(width)}  {v}" for k, v in rows]
    if data["method"] == "shallow" and data["eps"] > SHALLOW_EPS_LIMIT:
        lines.append(f"note: eps > {SHALLOW_EPS_LIMIT:g}: the shallow theory is only good to a few percent below ~5%")
    return "\n".join(lines)
