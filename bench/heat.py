"""Speed against error of the heat model, the irradiance sampling and the kbar(T) inverse.

    python bench/heat.py            # full tables (~1 min)
    python bench/heat.py --quick    # fewer repeats

Prints markdown tables (medians of repeats) for docs/heat.md:

1. heat step time against N and scheme;
2. heat error against a fine reference (N = 2000, dt = 1 ms) on a switched mask;
3. irradiance sampling time and error against a brute-force footprint integral, over the
   tile settings, plus the cost of preparing an image and of the background map;
4. kbar(T) evaluation and inverse time for 100 and 400 stations, and the inverse's accuracy.
"""

from __future__ import annotations

import argparse
import itertools
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine, median_time  # noqa: E402
from labctl.geometry import Homography  # noqa: E402
from labctl.mask import draw_mask  # noqa: E402
from sim.background_light import background_irradiance  # noqa: E402
from sim.heat import HeatModel, Scheme  # noqa: E402
from sim.irradiance import sample_strip  # noqa: E402
from sim.material import FULL_POWER_W_M2, StripThermal, default_kbar_curve  # noqa: E402
from sim.projected_image import ProjectedImage, ProjectorLight  # noqa: E402

STRIP = StripThermal()
ABSORBED = STRIP.absorptance * FULL_POWER_W_M2








# -- 1, 2: heat ---------------------------------------------------------------------------------
def lit_profile(n: int) -> np.ndarray:
    """The central 70% of the strip at full power (absorbed), the rest dark, as cell means
    (a cell the edge cuts gets its lit fraction, as the irradiance sampling gives it)."""
    edges = np.arange(n + 1) / n - 0.5
    lit = np.clip(np.minimum(edges[1:], 0.35) - np.maximum(edges[:-1], -0.35), 0.0, None) * n
    return ABSORBED * lit


def run_scenario(n: int, dt: float, scheme: str) -> tuple[np.ndarray, np.ndarray]:
    """3 s lit (central 70%), then 2 s dark. Returns (T at 3 s, T at 5 s), each (n,)."""
    model = HeatModel(STRIP, n, scheme=scheme)
    light = lit_profile(n)
    model.advance(3.0, light, dt)
    t3 = model.temp_c
    model.advance(2.0, 0.0, dt)
    return t3, model.temp_c


def cell_means(t: np.ndarray, n: int) -> np.ndarray:
    return t.reshape(n, -1).mean(axis=1)


def bench_heat(repeats: int) -> None:
    print("\n### Heat step time (median of repeats)\n")
    print("Times are CPU / wall microseconds per step.\n")
    print("| N | tr-bdf2 (us) | backward-euler (us) | crank-nicolson (us) | ring-free dt, TR-BDF2 (s) |")
    print("|---|---|---|---|---|")
    for n in (50, 100, 200, 400, 1000, 2000):
        row = []
        for scheme in Scheme:
            model = HeatModel(STRIP, n, scheme=scheme)
            light = lit_profile(n)
            row.append(median_time(lambda: model.step(0.111, light), repeats, 400))
        ring = HeatModel(STRIP, n).ring_free_dt_s
        print(f"| {n} | {row[0].us()} | {row[1].us()} | {row[2].us()} | {ring:.3g} |")
    model = HeatModel(STRIP, 200)
    light = lit_profile(200)
    dts = itertools.cycle([0.05, 0.111])
    changing = median_time(lambda: model.step(next(dts), light), repeats, 400)
    print(f"\nN = 200, dt alternating between two values (factorisation cache hit every step): "
          f"{changing.us()} us per step.")
    # as the simulated world drives it: its ~100 step lengths (whole numbers of 0.1 ms up to
    # 20 ms) and one read-only light array per image, converted once
    world_dts = itertools.cycle([k * 1e-4 for k in (200, 33, 100, 167, 11, 144, 56, 67, 122, 78, 133, 189)])
    frozen = lit_profile(200)
    frozen.setflags(write=False)
    model = HeatModel(STRIP, 200)
    as_world = median_time(lambda: model.step(next(world_dts), frozen), repeats, 400)
    print(f"N = 200 as the world steps it (12 step lengths in turn, a read-only light array): "
          f"{as_world.us()} us per step.")

    n_ref = 2000
    ref3, ref5 = run_scenario(n_ref, 0.001, "tr-bdf2")
    print("\n### Heat error against the fine reference (N = 2000, dt = 1 ms, TR-BDF2)\n")
    print("Scenario: central 70% lit at full power (absorbed 6750 W/m^2; cells cut by the mask edge "
          "get their lit fraction) for 3 s, then dark for 2 s; default strip and clamps. Error = max "
          "over cells of |T - T_ref| with T_ref averaged over each coarse cell, in K; the peak rise "
          f"is {ref3.max() - 22.0:.1f} K at 3 s and {ref5.max() - 22.0:.1f} K at 5 s. CPU time per "
          "simulated second.\n")
    print("| N | dt (s) | scheme | max err at 3 s (K) | max err at 5 s (K) | steps per sim second "
          "| CPU ms per sim second |")
    print("|---|---|---|---|---|---|---|")
    for n in (50, 100, 200, 400):
        for dt in (0.0167, 0.111, 0.5):
            for scheme in ("tr-bdf2", "backward-euler", "crank-nicolson"):
                if scheme == "crank-nicolson" and dt != 0.111:
                    continue
                t3, t5 = run_scenario(n, dt, scheme)
                e3 = np.max(np.abs(t3 - cell_means(ref3, n)))
                e5 = np.max(np.abs(t5 - cell_means(ref5, n)))
                model = HeatModel(STRIP, n, scheme=scheme)
                light = lit_profile(n)
                per_step = median_time(lambda: model.step(dt, light), max(3, repeats // 2), 200)
                print(f"| {n} | {dt:g} | {scheme} | {e3:.3g} | {e5:.3g} | {1 / dt:.3g} | {per_step / dt * 1e3:.3g} |")


# -- 3: irradiance -------------------------------------------------------------------------------
def arch(n: int, amp_rad: float, length_mm: float = 40.0):
    m = 64 * 200
    sf = (np.arange(m) + 0.5) * length_mm / m
    thf = amp_rad * np.sin(2 * np.pi * sf / length_mm)
    xf = np.cumsum(np.cos(thf)) * length_mm / m
    yf = np.cumsum(np.sin(thf)) * length_mm / m
    s = (np.arange(n) + 0.5) * length_mm / n
    th = amp_rad * np.sin(2 * np.pi * s / length_mm)
    return np.column_stack([np.interp(s, sf, xf), np.interp(s, sf, yf)]), np.column_stack([np.cos(th), np.sin(th)])


def rig() -> Homography:
    """A projector like the rig's (47 px/mm, the rig has 48) with a slight rotation and keystone."""
    c, s = np.cos(0.03), np.sin(0.03)
    return Homography(np.array([[47.0 * c, 47.0 * s, 20.0], [47.0 * s, -47.0 * c, 700.0], [1e-5, 5e-6, 1.0]]))


def bench_irradiance(repeats: int) -> None:
    h = rig()
    band = STRIP.geometry.band_width_mm
    rng = np.random.default_rng(0)
    print("\n### Projector image preparation (summed-area table), 1920 x 1080\n")
    print("| image | CPU / wall (ms) |")
    print("|---|---|")
    img_u8 = (rng.random((1080, 1920)) * 255).astype(np.uint8)
    img_b = rng.random((1080, 1920)) < 0.5
    for name, img, light in [("bool", img_b, None), ("uint8, linear", img_u8, None),
                             ("uint8, gamma 2.2", img_u8, ProjectorLight(gamma=2.2))]:
        t = median_time(lambda: ProjectedImage(img, light), repeats, 5)
        print(f"| {name} | {t.ms()} |")

    print("\n### Irradiance sampling: time and error against the exact method\n")
    print("Light: (a) the controller's mask (labctl.mask.draw_mask, 0.3 mm margin) over random "
          "on/off runs of 40 stations (not aligned with the heat cells); (b) random 8 x 8 px blocks. "
          "Shapes: the default arch (max tangent angle 0.22 rad) and a steep one (0.8 rad), through a "
          "slightly rotated and keystoned 47 px/mm projector. Error: max over cells of |E - E_exact| / "
          "full power. Time: default arch, light (a).\n")
    print("| N | method (tiles) | CPU / wall (us) | (a) arch | (a) steep | (b) arch | (b) steep |")
    print("|---|---|---|---|---|---|---|")
    for n in (100, 200, 400):
        cases = {}
        for amp, key in ((0.22, "arch"), (0.8, "steep")):
            shift = [0.0, -4.0 if key == "steep" else 1.0]
            centres = arch(n, amp)[0] + shift
            stations = arch(40, amp)[0] + shift
            mask = np.zeros((1080, 1920), np.uint8)
            draw_mask(rng.random(40) < 0.5, stations, 0.5 * band + 0.3, h.apply, mask)
            blocks = np.kron(rng.random((135, 240)) < 0.5, np.ones((8, 8), bool))
            for mname, img in (("a", mask), ("b", blocks)):
                proj = ProjectedImage(img)
                exact = sample_strip(proj, h, centres, band, method="exact").irradiance_w_m2
                cases[(key, mname)] = (proj, centres, exact)
        proj, centres, _ = cases[("arch", "a")]
        for along in (1, 2, 4, None):
            method = "exact" if along is None else "boxes"
            kw = {} if along is None else {"tiles_along": along}
            errs = {}
            for key in ("arch", "steep"):
                for mname in ("a", "b"):
                    p, c, exact = cases[(key, mname)]
                    got = sample_strip(p, h, c, band, method=method, **kw)
                    errs[(key, mname)] = np.max(np.abs(got.irradiance_w_m2 - exact)) / FULL_POWER_W_M2
            tiles = sample_strip(proj, h, centres, band, method=method, **kw).tiles
            t = median_time(lambda: sample_strip(proj, h, centres, band, method=method, **kw), repeats, 50)
            label = "exact" if along is None else f"boxes ({tiles[0]} x {tiles[1]})"
            print(f"| {n} | {label} | {t.us()} | {errs[('arch', 'a')]:.4f} | {errs[('steep', 'a')]:.4f} "
                  f"| {errs[('arch', 'b')]:.4f} | {errs[('steep', 'b')]:.4f} |")
        if n == 200:
            kept = cases

    proj, centres, _ = kept[("arch", "a")]
    t = median_time(lambda: background_irradiance(proj, h, centres, band), repeats, 5)
    from sim.background_light import StripShadow
    from sim.irradiance import StripSampler
    shadow = StripShadow(h, centres, band, 1920, 1080)
    t_shadow = median_time(lambda: StripShadow(h, centres, band, 1920, 1080), repeats, 5)
    t_kept = median_time(lambda: background_irradiance(proj, h, centres, band, shadow=shadow), repeats, 5)
    sampler = StripSampler(h, centres, band)
    t_init = median_time(lambda: StripSampler(h, centres, band), repeats, 20)
    t_call = median_time(lambda: sampler(proj), repeats, 20)
    print(f"\nAs the world uses them (N = 200, light (a), default arch): a StripSampler for new cell positions "
          f"{t_init.us()} us, a new image on kept cells {t_call.us()} us (the window's table kept on the "
          f"image); the strip's shadow {t_shadow.ms()} ms per cut, the background map with the shadow kept "
          f"{t_kept.ms()} ms (CPU / wall).")
    strip = sample_strip(proj, h, centres, band, method="exact")
    bg = background_irradiance(proj, h, centres, band)
    jac = abs(np.linalg.det(h.jacobian(np.array([20.0, 2.0]))))  # px^2 per mm^2
    total = float(proj.sat[-1, -1]) * proj.w_m2_per_unit / jac * 1e-6
    on_bg = float(bg.irradiance_w_m2.sum()) * 24 * 24 / jac * 1e-6
    on_strip = float(strip.power_w.sum())
    print(f"\nBackground map (24 px blocks, N = 200): {t.ms()} ms (CPU / wall). Light budget on light (a), default "
          f"arch: image {total * 1e3:.3f} mW, strip {on_strip * 1e3:.3f} mW, background {on_bg * 1e3:.3f} mW; "
          f"strip + background - image = {(on_strip + on_bg - total) / on_strip * 100:+.2f}% of the strip's "
          f"light (the pixel-centre rasterisation of the shadow's edges; the keystone makes the px/mm^2 "
          f"scale vary by ~1% over the field, which this budget ignores).")


# -- 4: kbar curve -------------------------------------------------------------------------------
def bench_kbar(repeats: int) -> None:
    curve = default_kbar_curve()
    rng = np.random.default_rng(1)
    lo, hi = curve.kbar_range_per_L
    print("\n### kbar(T) curve (default: 91 points, PCHIP)\n")
    print("Times are CPU / wall microseconds per call.\n")
    print("| stations | kbar(T) (us) | T(kbar) (us) | dkbar/dT (us) | max abs(kbar(T(k)) - k) (1/L) |")
    print("|---|---|---|---|---|")
    for n in (1, 100, 400, 10000):
        temps = rng.uniform(15.0, 85.0, n)
        kbars = rng.uniform(lo - 0.1, hi + 0.1, n)
        tf = median_time(lambda: curve.kbar(temps), repeats, 500 if n < 10000 else 50)
        ti = median_time(lambda: curve.temp(kbars), repeats, 500 if n < 10000 else 50)
        td = median_time(lambda: curve.dkbar_dtemp(temps), repeats, 500 if n < 10000 else 50)
        inside = np.clip(kbars, lo, hi)
        err = np.max(np.abs(curve.kbar(curve.temp(inside).value).value - inside))
        print(f"| {n} | {tf.us()} | {ti.us()} | {td.us()} | {err:.1e} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats")
    args = parser.parse_args()
    repeats = 3 if args.quick else 9
    print(f"Machine: {machine()} (other engineers' jobs may share the cores)")
    bench_kbar(repeats)
    bench_heat(repeats)
    bench_irradiance(repeats)
    print(f"\nLoad average at the end: {', '.join(f'{x:.1f}' for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
