"""The best a steady, per-station light level can realise on the scene's strip, and its threshold
(docs/loop.md, "Why the simulated loop is wider than theory").

    python bench/loop_steady.py [--scene SCENE] [--profile rect|mode1] [--max-level 1.0] [--keepout-mm 1.0]

The scene's heat model (sim.heat.HeatModel) is linear: the steady temperature rise is M E,
E the absorbed irradiance per cell (W/m^2), M built column by column from
HeatModel.steady_state_c. For the programme amplitude alpha the controller's target
(labctl.targets.realise: heating only, coldest station at ambient, affine slope free on
clamped ends) gives T*(s) through the scene's kbar curve; the light that realises it best is
the bounded least-squares solution 0 <= E <= max_level x absorbed full power, zero within
keepout_mm of a clamp (scipy.optimize.lsq_linear). Its steady kbar(s) is the pattern a
feed-forward of per-station levels would hold; the shallow theory of that pattern
(sim.shallow.analyse) gives, by a root find on alpha, the programme amplitude at which the
arch would lose its state (printed for both signs: + opposes the up arch, - the down one).
This is a static bound: no lag, no ripple, no perception error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]


def steady_matrix(heat) -> np.ndarray:
    """(n, n) steady temperature rise per unit absorbed irradiance in each cell, K / (W/m^2)."""
    n = heat.n_cells
    cols = np.empty((n, n))
    base = heat.steady_state_c(np.zeros(n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = 1.0
        cols[:, j] = heat.steady_state_c(e) - base
    return cols


def realised(alpha: float, q_cells, s_cells, curve, m, ambient_c: float, upper: np.ndarray,
             mode0_weight: float = 0.0):
    """(kbar (n,), temperature (n,), irradiance (n,)) of the best steady light for alpha.

    mode0_weight > 0 adds the condition that the realised kbar's mode-0 content,
    integral kbar cos(2 pi s) ds (PHYSICS.md section 3: the mode-0 curvature is cos(2 pi s)/2;
    constants and slopes do not enter), equals the target's, as a least-squares row of that
    weight (in K per 1/L of kbar, linearised through dkbar/dT and re-linearised 4 times)."""
    from scipy.optimize import lsq_linear

    from labctl.targets import realise

    cold, hot = float(curve.kbar(ambient_c).value), float(curve.kbar_at_max_temp_per_L)
    tgt = realise(alpha, q_cells, s_cells, cold, hot, affine=True)
    kbar_star = np.clip(tgt.kbar_per_L, min(cold, hot), max(cold, hot))
    temp_star = curve.temp(kbar_star).value
    free = upper > 0
    a, b = m[:, free], temp_star - ambient_c
    e = np.zeros_like(upper)
    temp = temp_star
    for _ in range(5 if mode0_weight > 0 else 1):
        if mode0_weight > 0:
            # kbar(T) ~ kbar(temp) + k'(temp) (T - temp): the mode-0 row of the realised minus the target kbar
            slope = curve.dkbar_dtemp(temp).value
            w = np.cos(2 * np.pi * s_cells) / s_cells.size
            row = (w * slope) @ a
            rhs = w @ (kbar_star - curve.kbar(temp).value) + row @ e[free]
            a_full, b_full = np.vstack([a, mode0_weight * row]), np.concatenate([b, [mode0_weight * rhs]])
        else:
            a_full, b_full = a, b
        sol = lsq_linear(a_full, b_full, bounds=(0.0, upper[free]), method="bvls")
        e = np.zeros_like(upper)
        e[free] = sol.x
        temp = ambient_c + m @ e
    return curve.kbar(temp).value, temp, e


def state_jump(s: np.ndarray, kbar: np.ndarray, bc: str, eps: float) -> tuple[float, float] | None:
    """Mode-0 amplitude c0 / sqrt(eps) (1 for the unstimulated arch; its sign is up/down) of the
    state that is lost, just below the threshold of the pattern kbar(s) scaled uniformly, and of
    the stable state left just above it (the nearest to the lost one), per the shallow theory; a
    continuous transition gives two values near 0, a snap a jump. None without a threshold."""
    from labctl import profiles as P
    from sim.shallow import ShallowModel

    model = ShallowModel(P.from_samples(s, kbar), bc)
    th = model.threshold()
    if th is None:
        return None
    a_c = th.alpha_per_sqrt_eps * np.sqrt(eps)
    below = [float(e.c[0]) for e in model.equilibria(eps, a_c * (1 - 1e-4)) if e.stable]
    above = [float(e.c[0]) for e in model.equilibria(eps, a_c * (1 + 1e-4)) if e.stable]
    if not below or not above:
        return None
    # the lost state: the one below whose nearest state above is farthest away
    lost = max(below, key=lambda c: min(abs(c - a) for a in above))
    left = min(above, key=lambda c: abs(c - lost))
    return lost / np.sqrt(eps), left / np.sqrt(eps)


def threshold(sign: float, q_cells, s_cells, curve, m, ambient_c, upper, bc, eps, mode0_weight=0.0) -> dict:
    """Programme alpha (signed) at which the best steady pattern's amplitude reaches its own
    shallow threshold."""
    from scipy.optimize import brentq

    from labctl import profiles as P
    from sim.shallow import analyse

    def margin(a):
        kb, _, _ = realised(sign * a, q_cells, s_cells, curve, m, ambient_c, upper, mode0_weight)
        th = analyse(P.from_samples(s_cells, kb), bc, eps).threshold
        return float(np.ptp(kb)) - (np.inf if th is None else th.alpha), th

    lo, hi = 1.0, 5.0
    if margin(hi)[0] < 0 or margin(lo)[0] > 0:
        return {"alpha": None}  # no state lost in 1-5/L, or already lost at 1/L
    a = brentq(lambda x: margin(x)[0], lo, hi, xtol=1e-4)
    kb, temp, e = realised(sign * a, q_cells, s_cells, curve, m, ambient_c, upper, mode0_weight)
    th = margin(a)[1]
    return {"alpha": sign * a, "transition": th.transition.value, "jump": state_jump(s_cells, kb, bc, eps),
            "max_temp_c": float(temp.max()), "edge_temp_c": (float(temp[0]), float(temp[-1])),
            "level_edges": (float(e[0]), float(e[-1])), "level_max": float(e.max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", help="scene file (default: examples/scenes/default.yaml)")
    ap.add_argument("--profile", default="rect", choices=("rect", "mode1"))
    ap.add_argument("--max-level", type=float, default=1.0, help="largest light level, fraction of full power")
    ap.add_argument("--keepout-mm", type=float, default=1.0, help="no light this close to a clamp, mm")
    ap.add_argument("--hold-mode0", type=float, default=0.0, metavar="W",
                    help="also hold the realised pattern's mode-0 content at the target's, with this weight "
                         "(K per 1/L; 0: pointwise temperatures only)")
    args = ap.parse_args(argv)

    from labctl.profiles import cell_averages
    from labctl.bc import BC
    from sim.heat import HeatModel
    from labctl.modes import curvature_profile
    from labctl.profiles import top_hat
    from sim.scene import default_scene, load_scene

    scene = load_scene(args.scene) if args.scene else default_scene()
    h = scene.heat
    heat = HeatModel(scene.thermal_props, h.n_cells, ambient_c=h.ambient_c, clamp_temp_c=h.clamp_temp_c)
    s_cells = (np.arange(h.n_cells) + 0.5) / h.n_cells - 0.5
    prof = top_hat(0.7) if args.profile == "rect" else curvature_profile(BC.CLAMPED, 1).normalised()
    q = cell_averages(prof, s_cells)
    m = steady_matrix(heat)
    full = scene.thermal_props.absorptance * scene.projector.light.full_power_w_m2
    keep = np.abs(s_cells) <= 0.5 - args.keepout_mm / scene.geometry.length_mm
    upper = np.where(keep, args.max_level * full, 0.0)
    print(f"scene {scene.name}, profile {args.profile}, light <= {args.max_level:g} of full power, "
          f"keep-out {args.keepout_mm:g} mm"
          + (f", mode 0 held (weight {args.hold_mode0:g})" if args.hold_mode0 else ""))
    for sign in (1.0, -1.0):
        r = threshold(sign, q, s_cells, scene.kbar_curve, m, h.ambient_c, upper, scene.bc.value, scene.eps,
                      args.hold_mode0)
        if r["alpha"] is None:
            print(f"  {'+' if sign > 0 else '-'}: no threshold bracketed in |alpha| = 1-5/L")
            continue
        print(f"  programme alpha at threshold {r['alpha']:+.3f}/L ({r['transition']}); T max "
              f"{r['max_temp_c']:.1f} C, cells at the clamps {r['edge_temp_c'][0]:.1f}/{r['edge_temp_c'][1]:.1f} C; "
              f"light at the end cells {r['level_edges'][0] / full:.2f}/{r['level_edges'][1] / full:.2f}, "
              f"max {r['level_max'] / full:.2f} of full power; mode-0 amplitude / sqrt(eps) "
              + ("n/a" if r["jump"] is None else f"{r['jump'][0]:+.2f} -> {r['jump'][1]:+.2f}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
