"""Speed against error of the discrete rod (sim.rod, sim.rod_statics), for bench/solvers.py.

``rows(eps)`` measures, for the flat-clamped arch under the centred top-hat of width 0.7 at
compression ``eps``, the rod at N = 50, 100, 200 in two settings:

- "static Newton": one equilibrium by Newton on the rod's discrete equations, warm-started
  from the equilibrium 1% lower in alpha (t_equilibrium_ms), and the rod's threshold by its
  own branch continuation (t_threshold_ms, err_threshold_rel);
- "relax dynamics": the same equilibrium reached by the damped dynamics (Rod.relax, tol
  1e-6, no Newton polish) after a step in kbar, from the equilibrium 1% lower; dynamics give
  no threshold (PHYSICS.md section 6: quote thresholds from continuation), so those fields
  are NaN.

The equilibrium is the up state at alpha = alpha_c / 2; err_height_rel is its centre height
against the converged reference. References (threshold and height): Richardson
extrapolation of the rod itself at N = 200 and 400 (second-order convergence with the
profile's jumps on nodes; the extrapolate of N = 100/200 and 200/400 agree to 2e-8), so the
reference does not depend on any other solver. Times are CPU time of this process
(time.process_time, medians of repeats, ms), so that other work on a shared machine
inflates them less than wall time; run with OPENBLAS_NUM_THREADS=1 (the dense solves of the
statics would otherwise count several threads).

Run ``python bench/rod_rows.py [eps ...]`` for the table plus the dynamics table (cost and
accuracy of a simulated snap against dt and N).
"""

from __future__ import annotations

import math
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np

from labctl.bc import BC
from labctl.profiles import top_hat
from sim.rod import Rod
from sim.rod_grid import RodGrid
from sim.rod_statics import buckled, rod_threshold, solve_static

RESOLUTIONS = (50, 100, 200)
PROFILE_WIDTH = 0.7


def _median_ms(func, repeats: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.process_time()
        out = func()
        times.append(1e3 * (time.process_time() - t0))
    return statistics.median(times), out


def reference(eps: float) -> tuple[float, float]:
    """(alpha_c, centre height at alpha_c / 2) extrapolated from N = 200, 400."""
    alphas, heights = {}, {}
    for n in (200, 400):
        grid = RodGrid(n, BC.CLAMPED)
        alphas[n] = rod_threshold(grid, grid.node_kbar(top_hat(PROFILE_WIDTH)), eps).alpha
    alpha_ref = (4 * alphas[400] - alphas[200]) / 3
    for n in (200, 400):
        grid = RodGrid(n, BC.CLAMPED)
        st = buckled(grid, eps, 0.5 * alpha_ref * grid.node_kbar(top_hat(PROFILE_WIDTH)))
        heights[n] = grid.height_at(st.theta)
    return alpha_ref, (4 * heights[400] - heights[200]) / 3


def rows(eps: float) -> list[dict]:
    """Bench rows for the rod at this eps (keys: model, setting, t_equilibrium_ms,
    t_threshold_ms, err_threshold_rel, err_height_rel)."""
    alpha_ref, height_ref = reference(eps)
    out: list[dict] = []
    profile = top_hat(PROFILE_WIDTH)
    for n in RESOLUTIONS:
        grid = RodGrid(n, BC.CLAMPED)
        p_nodes = grid.node_kbar(profile)
        t_thr, th = _median_ms(lambda: rod_threshold(grid, p_nodes, eps), 3)
        kb = 0.5 * alpha_ref * p_nodes
        near = buckled(grid, eps, 0.99 * kb)
        t_eq, st = _median_ms(lambda: solve_static(grid, kb, eps, near.theta, near.f, near.v), 5)
        out.append({
            "model": f"rod N={n}",
            "setting": "static Newton",
            "t_equilibrium_ms": t_eq,
            "t_threshold_ms": t_thr,
            "err_threshold_rel": abs(th.alpha / alpha_ref - 1.0),
            "err_height_rel": abs(grid.height_at(st.theta) / height_ref - 1.0),
        })

        def relax():
            rod = Rod(near.theta, BC.CLAMPED, eps, kbar=0.99 * kb, imperfection=0.0)
            rod.set_kbar(kb)
            rod.relax(tol=1e-6, polish=False)
            return rod

        t_rel, rod = _median_ms(relax, 3)
        out.append({
            "model": f"rod N={n}",
            "setting": "relax dynamics",
            "t_equilibrium_ms": t_rel,
            "t_threshold_ms": math.nan,
            "err_threshold_rel": math.nan,
            "err_height_rel": abs(rod.centre_height / height_ref - 1.0),
        })
    return out


def snap_rows(eps: float = 0.012, duration: float = 4.0) -> list[dict]:
    """Cost and accuracy of a simulated snap: the up arch, kbar stepped to 1.1 alpha_c
    (top-hat), simulated for ``duration`` T_b; error = max |h(t) - h_ref(t)| over samples
    every 0.02 T_b against dt = 1.25e-4 at the same N, and the final height against the
    static down state."""
    out = []
    for n in RESOLUTIONS:
        grid = RodGrid(n, BC.CLAMPED)
        alpha = 1.1 * rod_threshold(grid, grid.node_kbar(top_hat(PROFILE_WIDTH)), eps).alpha

        def history(dt):
            rod = Rod.buckled(BC.CLAMPED, eps, n, dt=dt)
            rod.set_kbar(top_hat(PROFILE_WIDTH).scaled(alpha))
            heights = []
            t0 = time.process_time()
            for _ in range(int(round(duration / 0.02))):
                rod.advance(0.02)
                heights.append(rod.centre_height)
            return np.array(heights), 1e3 * (time.process_time() - t0), rod

        ref, _, rod_ref = history(1.25e-4)
        down = buckled(grid, eps, rod_ref.kbar_nodes, direction=-1)
        for dt in (1e-3, 2e-3, 5e-3, 2e-2):
            runs = [history(dt) for _ in range(3)]
            heights, _, rod = runs[0]
            out.append({
                "N": n,
                "dt": dt,
                "cpu_ms": statistics.median(r[1] for r in runs),
                "steps": int(round(duration / dt)),
                "err_height_history": float(np.max(np.abs(heights - ref))),
                "final_minus_static": abs(rod.centre_height - grid.height_at(down.theta)),
                "newton_per_step": rod.newton_iterations / int(round(duration / dt)),
                "end_gap": float(np.max(np.abs(rod.end_gap))),
            })
    return out


def demo_rows(eps: float = 0.012, n: int = 100) -> list[dict]:
    """The snap on both sides of threshold: kbar = alpha p ramped smoothly (smoothstep) over
    5 T_b from the up arch, then held until settled (tol 1e-5) or 30 T_b. alpha is 0.99 and
    1.01 times the continuation solver's threshold (sim.continuation.analyse); the symmetric
    profile is applied as -p (the continuation solver quotes +p against the down state)."""
    from sim.continuation import analyse
    from labctl.modes import curvature_profile
    from labctl.profiles import symmetric_snap

    cases = (("top-hat 0.7", top_hat(PROFILE_WIDTH), 1.0), ("symmetric", symmetric_snap(), -1.0),
             ("mode-1 curvature", curvature_profile(BC.CLAMPED, 1), 1.0))
    out = []
    for name, profile, sign in cases:
        th = analyse(profile, BC.CLAMPED, eps, tol=1e-8).threshold
        for factor in (0.99, 1.01, 1.3) if name.startswith("mode") else (0.99, 1.01):
            rod = Rod.buckled(BC.CLAMPED, eps, n)
            h0 = rod.centre_height
            alpha = sign * factor * th.alpha
            t0 = time.process_time()
            heights, kinetic, times = [h0], [0.0], [0.0]
            chunks = 250
            for i in range(1, chunks + 1):
                x = i / chunks
                rod.advance(5.0 / chunks, kbar=profile.scaled(alpha * x * x * (3 - 2 * x)))
                heights.append(rod.centre_height), kinetic.append(rod.kinetic_energy), times.append(rod.t)
            while rod.t < 30.0 and not (rod.t > 5.5 and rod.is_settled(1e-5)):
                rod.advance(0.02)
                heights.append(rod.centre_height), kinetic.append(rod.kinetic_energy), times.append(rod.t)
            cpu = time.process_time() - t0
            h = np.array(heights)
            below = np.flatnonzero(h < -0.5 * h0)  # gone over (half-way down)
            out.append({
                "profile": name,
                "alpha/alpha_c": factor,
                "transition": th.transition.value,
                "t_over_Tb": float(times[below[0]]) if below.size else math.nan,
                "max_KE": max(kinetic),
                "h_final/h0": rod.centre_height / h0,
                "settled_Tb": rod.t,
                "cpu_s": cpu,
            })
    return out


def _print_table(table: list[dict]) -> None:
    keys = list(table[0])
    cells = [[_fmt(r[k]) for k in keys] for r in table]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    print("  ".join(k.ljust(w) for k, w in zip(keys, widths)))
    for c in cells:
        print("  ".join(v.ljust(w) for v, w in zip(c, widths)))


def _fmt(v) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "-"
        return f"{v:.3g}" if abs(v) < 1e-2 or abs(v) >= 1e4 else f"{v:.4g}"
    return str(v)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description="Speed against error of the discrete rod (module docstring).")
    ap.add_argument("eps", nargs="*", type=float, default=[0.012, 0.15], help="compressions (default 0.012 0.15)")
    eps_values = ap.parse_args().eps
    for eps in eps_values:
        print(f"\nrod, clamped, top-hat {PROFILE_WIDTH}, eps = {eps}")
        _print_table(rows(eps))
    print("\nrod dynamics: a snap (kbar stepped to 1.1 alpha_c), 4 T_b, eps = 0.012")
    _print_table(snap_rows())
    print("\nrod dynamics: ramp to 0.99 / 1.01 x the continuation threshold, N = 100, eps = 0.012")
    _print_table(demo_rows())
