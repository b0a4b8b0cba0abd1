"""Files of ``labctl design map``: the offset-rect threshold and energy maps (the paper's
Fig. 3a,b) and the two-mode phase diagram (Fig. 2c) as CSV data and PNG figures."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from labctl.bc import BC
from sim.design.families import Constraints, make_family
from sim.design.maps import offset_rect_map, phase_diagram
from sim.design.search import search


def write_maps(out: Path, bc: BC | str, eps: float, *, resolution: int = 100, seed: int = 0) -> dict:
    """Write offset_rect_<bc>.csv/.png and phase_<bc>.csv/.png into ``out``; returns
    {what: path or figure}. gamma in (0, 1], l in [0, 1/2] (clamped, pinned: mirror symmetric)
    or [-1/2, 1/2] (mixed). The optima of both objectives in the family are searched and marked."""
    bc = BC.parse(bc)
    n = int(resolution)
    gamma = np.linspace(1.0 / n, 1.0, n)
    l = np.linspace(0.0 if bc is not BC.MIXED else -0.5, 0.5, n)
    t0 = time.perf_counter()
    m = offset_rect_map(bc, gamma, l)
    map_s = time.perf_counter() - t0
    fam = make_family("offset-rect", bc, Constraints(), segments=1, n_modes=48)
    optima = {}
    for obj in ("min-threshold", "max-energy"):
        r = search(fam, obj, seed=seed)
        d = fam.describe(r.x)
        optima[obj] = {"gamma": d["gamma"], "l": abs(d["l"]) if bc is not BC.MIXED else d["l"],
                       "value": r.value if obj == "min-threshold" else -r.value}
    G, L = np.meshgrid(gamma, l, indexing="ij")
    rows = np.column_stack([G.ravel(), L.ravel(), m.threshold.ravel(), m.energy_per_alpha2.ravel()])
    csv = out / f"offset_rect_{bc.value}.csv"
    with csv.open("w") as fh:
        fh.write(f"# labctl design map: top-hat of width gamma centred at l, bc {bc.value}, shallow theory "
                 f"(eps only scales alpha_c = threshold * sqrt(eps); eps = {eps:g})\n")
        fh.write("gamma,l,threshold_per_sqrt_eps,energy_release_per_alpha2,mechanism,symmetric\n")
        for (g, ll, th, en), mech, sym in zip(rows, m.mechanism.ravel(), m.symmetric.ravel()):
            fh.write(f"{g:.6g},{ll:.6g},{th:.10g},{en:.10g},{mech},{int(sym)}\n")
    x = np.linspace(-1.5, 1.5, 301)
    ph = phase_diagram(bc, x, x)
    pcsv = out / f"phase_{bc.value}.csv"
    X0, X1 = np.meshgrid(x, x, indexing="ij")
    with pcsv.open("w") as fh:
        fh.write(f"# stable states of kbar = alpha_0 kappa_0 + alpha_1 kappa_1, bc {bc.value}, shallow theory; "
                 f"critical points at alpha_1/sqrt(eps) = +-{ph.critical_points[0][1]:.6g}\n")
        fh.write("alpha0_per_sqrt_eps,alpha1_per_sqrt_eps,stable_states\n")
        for a0, a1, k in zip(X0.ravel(), X1.ravel(), ph.stable_states.ravel()):
            fh.write(f"{a0:.6g},{a1:.6g},{int(k)}\n")
    written = {"map_seconds": round(map_s, 3), "offset_rect_csv": str(csv), "phase_csv": str(pcsv),
               "optima": optima, "critical_points": ph.critical_points}
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        written["figures"] = "matplotlib not installed (pip install '.[report]' in the labctl clone): data only"
        return written
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    ext = [l[0], l[-1], gamma[0], gamma[-1]]
    for ax, data, title, obj in ((axes[0], m.threshold, r"threshold $\alpha_c/\sqrt{\epsilon}$", "min-threshold"),
                                 (axes[1], m.energy_per_alpha2, r"snap energy / $\alpha^2$ ($B L$)", "max-energy")):
        shown = np.where(np.isfinite(data), data, np.nan)
        if obj == "min-threshold":
            shown = np.minimum(shown, np.nanpercentile(shown, 95))
        im = ax.imshow(shown, origin="lower", extent=ext, aspect="auto", cmap="viridis")
        fig.colorbar(im, ax=ax)
        ax.contour(l, gamma, np.where(m.mechanism == "none", 1.0, 0.0), levels=[0.5], colors="w", linewidths=0.8)
        o = optima[obj]
        ax.plot([o["l"]], [o["gamma"]], "r*", ms=12, label=f"optimum {o['value']:.4g}")
        ax.axhline(0.7, color="w", ls=":", lw=0.8)
        ax.axvline(0.25, color="w", ls="--", lw=0.8)
        ax.set_xlabel("offset l")
        ax.set_ylabel(r"width $\gamma$")
        ax.set_title(f"{title}, {bc.value}")
        ax.legend(loc="upper right", fontsize=8)
    fig3 = out / f"offset_rect_{bc.value}.png"
    fig.savefig(fig3, dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(5, 4.5), constrained_layout=True)
    ax.contourf(x, x, ph.stable_states.T, levels=[0.5, 1.5, 2.5], colors=["#dddddd", "#6fa8dc"])
    for c in ph.critical_points:
        ax.plot([c[0]], [c[1]], "ko")
    ax.set_xlabel(r"$\alpha_0/\sqrt{\epsilon}$")
    ax.set_ylabel(r"$\alpha_1/\sqrt{\epsilon}$")
    ax.set_title(f"stable states (blue: bistable), {bc.value}")
    figp = out / f"phase_{bc.value}.png"
    fig.savefig(figp, dpi=120)
    plt.close(fig)
    written["figures"] = [str(fig3), str(figp)]
    return written
