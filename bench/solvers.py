"""Speed against error of the arch models: shallow theory, nonlinear elastica, discrete rod.

    python bench/solvers.py                 # eps = 0.012 and 0.15, 7 repeats
    python bench/solvers.py --quick         # 3 repeats
    python bench/solvers.py --blas-threads default   # keep the BLAS thread pool as it is

Problem (the same for every model): flat clamps, the centred top-hat of width 0.7,
kbar = alpha p. Columns:

- t_equilibrium_ms: one equilibrium at alpha = alpha_c / 2 on the up branch, warm-started
  from the equilibrium at 0.99 of that (the simulator's per-step call). Shallow: one
  ``ShallowModel.equilibria`` call (all equilibria at that (eps, alpha)) with the model built.
  Nonlinear: ``sim.elastica.solve``; "+stab" adds the stability eigenvalue (``track``).
- t_threshold_ms: the threshold from scratch. Shallow: ``sim.shallow.analyse`` (also gives
  energy and passive ratio). Nonlinear: ``nonlinear_threshold`` without (threshold) and with
  (full) the down-branch energy and the passive ratio.
- err_threshold_rel, err_height_rel: relative error of alpha_c and of the centre height at
  alpha_c / 2 against the converged inextensible elastica (nonlinear, 24 nodes per element of
  length 1/8, location tolerance 1e-10). For the shallow theory this is its model error.
  The rod rows come from ``bench/rod_rows.py`` (when present) and state their errors against
  the rod's own N -> infinity limit (Richardson, N = 200/400).

Times are medians of repeats, in ms, measured while other work shares the 2 cores.
BLAS is pinned to one thread by default (OPENBLAS_NUM_THREADS=1, set before numpy loads):
for these small dense systems (N ~ 60-130) a threaded BLAS competing for busy cores is
5-25x slower (see docs/solvers.md).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path



def _blas_threads(argv: list[str]) -> str:
    """The --blas-threads value, read before numpy is imported (the pool size is fixed then)."""
    for i, arg in enumerate(argv):
        if arg.startswith("--blas-threads="):
            return arg.split("=", 1)[1]
        if arg == "--blas-threads" and i + 1 < len(argv):
            return argv[i + 1]
    return "1"


if _blas_threads(sys.argv) != "default":
    for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[_var] = _blas_threads(sys.argv)

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from _common import machine  # noqa: E402
from labctl.bc import BC  # noqa: E402
from sim import elastica as el  # noqa: E402
from sim import shallow  # noqa: E402
from sim.continuation import follow, nonlinear_threshold  # noqa: E402
from labctl.profiles import top_hat  # noqa: E402

PROFILE = top_hat(0.7)
BCS = BC.CLAMPED
REFERENCE_MESH = el.MeshSpec(nodes_per_element=24, max_element_length=0.125)
NONLINEAR_MESHES = (
    ("6 nodes/element, h 1/2", el.MeshSpec(nodes_per_element=6, max_element_length=0.5, min_nodes=4)),
    ("8 nodes/element, h 1/2", el.MeshSpec(nodes_per_element=8, max_element_length=0.5)),
    ("10 nodes/element, h 1/4", el.MeshSpec(nodes_per_element=10)),
    ("12 nodes/element, h 1/4", el.MeshSpec(nodes_per_element=12)),
    ("16 nodes/element, h 1/4 (default)", el.MeshSpec()),
    ("20 nodes/element, h 1/5", el.MeshSpec(nodes_per_element=20, max_element_length=0.2)),
)
NONLINEAR_TOLS = (1e-4, 1e-6, 1e-9)
SHALLOW_MODES = (4, 8, 16, 48, 128)


def median_ms(fn, repeats: int) -> tuple[float, object]:
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(1e3 * (time.perf_counter() - t0))
    return statistics.median(times), out




def up_state(alpha: float, eps: float, mesh: el.MeshSpec) -> el.Equilibrium:
    """The up-branch equilibrium at alpha (continued from alpha = 0)."""
    start = el.solve(el.Kbar(PROFILE, 0.0), BCS, eps, el.equilibrium_basic(BCS, eps, mesh=mesh), mesh=mesh)
    return follow(start, "alpha", alpha)[0]


def reference(eps: float) -> tuple[float, float]:
    res = nonlinear_threshold(PROFILE, BCS, eps, tol=1e-10, mesh=REFERENCE_MESH, energy=False, passive=False)
    return res.alpha, up_state(0.5 * res.alpha, eps, REFERENCE_MESH).centre_height


def shallow_rows(eps: float, alpha_ref: float, h_ref: float, repeats: int) -> list[dict]:
    rows = []
    for n in SHALLOW_MODES:
        t_thr, res = median_ms(lambda n=n: shallow.analyse(PROFILE, BCS, eps, n_modes=n), repeats)
        model = shallow.ShallowModel(PROFILE, BCS, n_modes=n)
        alpha = 0.5 * alpha_ref
        t_eq, eqs = median_ms(lambda: model.equilibria(eps, alpha), repeats)
        up = [e for e in eqs if e.state == "up" and e.stable]
        rows.append({
            "model": "shallow", "setting": f"{n} modes", "size": n,
            "t_equilibrium_ms": t_eq, "t_threshold_ms": t_thr, "t_full_ms": t_thr,
            "err_threshold_rel": abs(res.threshold.alpha / alpha_ref - 1),
            "err_height_rel": abs(up[0].centre_height / h_ref - 1) if up else math.nan,
        })
    return rows


def nonlinear_row(label: str, mesh: el.MeshSpec, tol: float, eps: float, alpha_ref: float, h_ref: float,
                  repeats: int) -> dict:
    t_thr, res = median_ms(lambda: nonlinear_threshold(PROFILE, BCS, eps, tol=tol, mesh=mesh, energy=False,
                                                       passive=False), repeats)
    t_full, _ = median_ms(lambda: nonlinear_threshold(PROFILE, BCS, eps, tol=tol, mesh=mesh), max(1, repeats // 2))
    alpha = 0.5 * alpha_ref
    near = up_state(0.99 * alpha, eps, mesh)
    kb = el.Kbar(PROFILE, alpha)
    t_eq, eq = median_ms(lambda: el.solve(kb, BCS, eps, near, mesh=mesh), 5 * repeats)
    t_track, _ = median_ms(lambda: el.track(kb, BCS, eps, near, mesh=mesh), 5 * repeats)
    return {
        "model": "nonlinear", "setting": f"{label}, tol {tol:g}", "size": int(eq.s.size),
        "t_equilibrium_ms": t_eq, "t_track_ms": t_track, "t_threshold_ms": t_thr, "t_full_ms": t_full,
        "err_threshold_rel": abs(res.alpha / alpha_ref - 1),
        "err_height_rel": abs(eq.centre_height / h_ref - 1),
    }


def rod_rows(eps: float) -> list[dict]:
    try:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from rod_rows import rows  # type: ignore[import-not-found]
    except ImportError:
        return []
    return [dict(r, size=int(r["model"].split("=")[-1]) if "=" in r["model"] else "") for r in rows(eps)]


def fmt(x) -> str:
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return str(x)
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    if abs(x) >= 100:
        return f"{x:.0f}"
    if abs(x) >= 1:
        return f"{x:.2f}"
    if abs(x) >= 0.01:
        return f"{x:.3f}"
    return f"{x:.1e}"


def table(rows: list[dict]) -> str:
    keys = ["model", "setting", "size", "t_equilibrium_ms", "t_track_ms", "t_threshold_ms", "t_full_ms",
            "err_threshold_rel", "err_height_rel"]
    out = ["| " + " | ".join(keys) + " |", "|" + "---|" * 2 + "---:|" * (len(keys) - 2)]
    for r in rows:
        out.append("| " + " | ".join(fmt(r.get(k)) for k in keys) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 repeats instead of 7")
    ap.add_argument("--blas-threads", default="1",
                    help="BLAS threads: a number (default 1) or 'default' to leave the pool as numpy sets it")
    ap.add_argument("--eps", type=float, nargs="*", default=[0.012, 0.15])
    args = ap.parse_args()
    repeats = 3 if args.quick else 7
    print(f"Machine: {machine()}\n")
    for eps in args.eps:
        alpha_ref, h_ref = reference(eps)
        print(f"## eps = {eps:g}: clamped, centred top-hat 0.7; reference alpha_c = {alpha_ref:.12g} /L "
              f"(alpha_c/sqrt(eps) = {alpha_ref / math.sqrt(eps):.10g}), centre height at alpha_c/2 = {h_ref:.12g} L\n")
        rows = shallow_rows(eps, alpha_ref, h_ref, repeats)
        for label, mesh in NONLINEAR_MESHES:
            rows.append(nonlinear_row(label, mesh, 1e-6, eps, alpha_ref, h_ref, repeats))
        for tol in NONLINEAR_TOLS:
            if tol != 1e-6:
                rows.append(nonlinear_row("16 nodes/element, h 1/4 (default)", el.MeshSpec(), tol, eps, alpha_ref,
                                          h_ref, repeats))
        rows.extend(rod_rows(eps))
        print(table(rows))
        print()


if __name__ == "__main__":
    main()
