"""``labctl sweep``: many simulated experiments or theory queries on Dask, one tidy table.

    labctl sweep SWEEP.yaml --out DIR [--scheduler ADDRESS] [--workers N] [--resume]
    labctl sweep report DIR

The sweep file (docs/sweeps.md, :mod:`labctl.sweep.spec`) names the base, the parameters, the
points and the figures; every point is validated before any runs. Without ``--scheduler`` a
local Dask cluster of N worker processes (default: the cores) runs the points; with it the
existing cluster at ADDRESS (``tcp://HOST:PORT`` or a scheduler file) does. Rows are written
to DIR as points finish; ``--resume`` runs only the points DIR has no row for. ``report``
draws the study's figures into DIR/report/.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ORDER = 25


def register(subparsers) -> None:
    p = subparsers.add_parser("sweep", help="run a sweep of simulated experiments or theory on Dask; "
                                            "'sweep report DIR' draws its figures",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("sweep", metavar="SWEEP.yaml | report", help="the sweep file, or 'report' to draw a sweep's figures")
    p.add_argument("dir", nargs="?", metavar="DIR", help="with report: the sweep's results directory")
    p.add_argument("--out", metavar="DIR", help="results directory (the table, one part per finished point)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (tcp://HOST:PORT or a scheduler file) instead of a local cluster")
    p.add_argument("--workers", type=int, metavar="N",
                   help="worker processes of the local cluster (default: the cores)")
    p.add_argument("--resume", action="store_true", help="complete the sweep in --out: run only its unfinished points")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from labctl.errors import UsageError

    if args.sweep == "report":
        if not args.dir:
            raise UsageError("labctl sweep report: give the sweep's results directory (labctl sweep report DIR)")
        if args.out or args.scheduler or args.workers or args.resume:
            raise UsageError("labctl sweep report DIR takes no other options")
        from labctl.sweep.report import render_report

        for path in render_report(args.dir):
            print(path)
        return 0
    if args.dir:
        raise UsageError(f"labctl sweep: unexpected argument {args.dir!r} (the results directory is --out DIR)")
    if not args.out:
        raise UsageError("labctl sweep: --out DIR is required")
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers applies to the local cluster; an existing cluster (--scheduler) has its own")
    _require_packages()
    from labctl.sweep.runner import run_sweep
    from labctl.sweep.spec import load_sweep

    sweep = load_sweep(args.sweep)  # every point validated before anything starts
    outcome = run_sweep(sweep, Path(args.out), scheduler=args.scheduler, workers=args.workers, resume=args.resume)
    print(f"{outcome.total} points: {outcome.skipped} were done, {outcome.ran} ran now, {outcome.failed} failed; "
          f"table: {Path(args.out) / 'results.parquet'}")
    return 0 if outcome.failed == 0 else 1


def _require_packages() -> None:
    import importlib

    from labctl.errors import LabctlError

    for module in ("distributed", "pyarrow"):
        try:
            importlib.import_module(module)
        except ImportError:
            raise LabctlError(f"labctl sweep needs dask.distributed and pyarrow, the 'sweep' extra: "
                              f"pip install '.[sweep]' in the labctl clone ({module} is missing)") from None
