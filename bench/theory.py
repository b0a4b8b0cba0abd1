"""Speed against error of the shallow arch theory (``sim.shallow.analyse``).

    python bench/theory.py            # full tables (~1 min on 2 busy cores)
    python bench/theory.py --quick    # fewer repeats

Prints markdown tables (medians of repeats) for docs/theory.md:

1. per method setting (number of modes; closed-form vs sampled projection and sample count;
   tail correction on/off) the time of one full analysis (projection, threshold, snap energy,
   passive ratio) and the relative error of alpha_c/sqrt(eps) against a converged reference
   (closed form, 4096 modes), for the three reference profiles of PHYSICS.md (clamped);
2. the time for whole tables of profiles: the library profiles on all three boundary
   conditions, and a 10 x 10 grid of top-hats (width x offset).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine, median_time  # noqa: E402
from labctl import profiles as P  # noqa: E402
from labctl.profiles import get_profile  # noqa: E402
from sim.shallow import DEFAULT_N_MODES, analyse  # noqa: E402

REFERENCE_MODES = 4096
PHYSICS_MD = {"mode0": 26.28, "rect 0.7": 21.52, "mode1": 18.84}






def reference_profiles() -> dict[str, P.Profile]:
    return {"mode0": get_profile("mode0"), "rect 0.7": P.top_hat(0.7), "mode1": get_profile("mode1")}


def sampled(profile: P.Profile, n: int) -> P.PiecewiseLinearProfile:
    """The profile sampled at n uniform points, as its linear interpolant (what a file gives)."""
    s = np.linspace(-0.5, 0.5, n)
    return P.from_samples(s, profile(s), name=f"{profile.name}-sampled{n}")


def threshold(profile, n_modes: int, tail: bool = True) -> float:
    return analyse(profile, "clamped", 0.012, n_modes=n_modes, tail_correction=tail).threshold.alpha_per_sqrt_eps


def speed_error_table(repeats: int) -> str:
    profs = reference_profiles()
    refs = {name: threshold(p, REFERENCE_MODES) for name, p in profs.items()}
    settings: list[tuple[str, dict]] = []
    for n in (2, 4, 8, 16, 32, DEFAULT_N_MODES, 64, 128, 256, 512):
        settings.append((f"closed form, {n} modes", {"n_modes": n}))
    for n in (8, 32, 128):
        settings.append((f"closed form, {n} modes, no tail correction", {"n_modes": n, "tail": False}))
    for ns in (50, 200, 1000, 5000, 20000):
        settings.append((f"sampled {ns} points, {DEFAULT_N_MODES} modes", {"n_modes": DEFAULT_N_MODES, "samples": ns}))
    header = "| method setting | " + " | ".join(f"{n}: ms | {n}: rel. error" for n in profs) + " |"
    lines = [header, "|---|" + "---:|---:|" * len(profs)]
    for label, opt in settings:
        cells = []
        for name, prof in profs.items():
            p = sampled(prof, opt["samples"]) if "samples" in opt else prof
            fn = lambda p=p: threshold(p, opt["n_modes"], opt.get("tail", True))  # noqa: E731
            fn()
            t = median_time(fn, repeats).wall
            err = abs(fn() - refs[name]) / refs[name]
            cells.append(f"{t * 1e3:.3f} | {err:.1e}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    refs_line = ", ".join(f"{n} {v:.6f} (PHYSICS.md {PHYSICS_MD[n]}, {abs(v - PHYSICS_MD[n]) / PHYSICS_MD[n]:.1e} off)"
                          for n, v in refs.items())
    return "\n".join(lines) + f"\n\nReference alpha_c/sqrt(eps) ({REFERENCE_MODES} modes, closed form): {refs_line}."


def whole_tables(repeats: int) -> str:
    library = [("mode0", {}), ("mode1", {}), ("binary-mode0", {}), ("binary-mode1", {}), ("rect", {"width": 0.7}),
               ("max-energy", {}), ("min-threshold", {}), ("symmetric", {})]
    cases = [(get_profile(n, bc=bc, **kw), bc) for n, kw in library for bc in ("clamped", "pinned", "mixed")]
    grid = [P.top_hat(w, l) for w in np.linspace(0.1, 1.0, 10) for l in np.linspace(-0.25, 0.25, 10)]
    rows = ["| table | thresholds | total ms | ms per profile |", "|---|---:|---:|---:|"]
    for label, items in ((f"library profiles x 3 bcs, {DEFAULT_N_MODES} modes", cases),
                         (f"top-hat grid 10 widths x 10 offsets (clamped), {DEFAULT_N_MODES} modes",
                          [(p, "clamped") for p in grid])):
        fn = lambda items=items: [analyse(p, bc, 0.012) for p, bc in items]  # noqa: E731
        fn()
        t = median_time(fn, max(3, repeats // 4)).wall
        rows.append(f"| {label} | {len(items)} | {t * 1e3:.1f} | {t * 1e3 / len(items):.3f} |")
    # the mode profiles are built per call (their exact peak-to-peak is cheap); include that
    build = lambda: [get_profile(n, bc=bc, **kw)  # noqa: E731
                     for n, kw in library for bc in ("clamped", "pinned", "mixed")]
    rows.append(f"| building the 24 library profiles | - | {median_time(build, repeats).wall * 1e3:.1f} | - |")
    return "\n".join(rows)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    args = ap.parse_args()
    repeats = 5 if args.quick else 21
    print(f"Machine: {machine()}\n")
    print("## Time per threshold against error (clamped, eps = 0.012; median of %d repeats)\n" % repeats)
    print(speed_error_table(repeats))
    print("\n## Whole tables of profiles\n")
    print(whole_tables(repeats))


if __name__ == "__main__":
    main()
