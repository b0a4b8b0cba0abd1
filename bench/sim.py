"""Speed and accuracy of the simulated rig (sim.world, sim.shape_model, sim.devices).

    OPENBLAS_NUM_THREADS=1 python bench/sim.py [--quick]

Tables (medians of repeats; CPU / wall ms; see docs/sim.md):

1. world step: one 20 ms step of heat + light + shape under a lit top-hat mask, per shape
   model, solved at its end, with the parts (light sampling, heat step, shape) timed alone;
   and the world's share of a 9 Hz tick as the rig drives it (heat stepped to every frame
   time, the shape solved lazily, light sampled on a new image);
2. the lazy world (its light tolerance and age included) against a world solving its shape
   and sampling the light at every step, driven alike by the same 9 Hz loop through a snap:
   temperature, positions of exact and interpolated samples, loss time, solves and CPU per
   tick (the cheaper choices' error against the exact coupling); and the thermal backdrop as
   the world keeps it (shadow and map tolerances) against one cut and mapped at every
   change, fed the same images: the error in the thermal frames and the cost;
3. snaps: compute spent per second of simulated snap (rod dynamics, loss -> hand-back);
4. frames: a visible 1080p frame (noise, motion blur, stray light), a thermal 160 x 120
   (and 640 x 480) frame, as rendered by the devices' ``latest``;
5. a 9 Hz loop tick against the rig (both cameras' latest + a mask shown), rendering on/off,
   with the parts (the mask itself is drawn outside the timing, as the loop's pipeline does);
6. error of the cheaper models against the nonlinear elastica (the most accurate
   quasi-static model) on the same kbar: centre height along a top-hat ramp and the
   threshold, at eps = 1.2%, 5%, 15%; and the same heating scene run with each shape model
   (contrast and time at the snap, hand-back jump).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._common import machine, median_time  # noqa: E402
from labctl.mask import draw_mask  # noqa: E402
from sim.continuation import nonlinear_threshold  # noqa: E402
from sim.devices import SimRig  # noqa: E402
from sim.irradiance import sample_strip  # noqa: E402
from labctl.profiles import PiecewiseLinearProfile, top_hat  # noqa: E402
from sim.scene import scene_from_mapping  # noqa: E402
from sim.shallow import ShallowModel  # noqa: E402
from sim.nonlinear_branch import NonlinearBranch  # noqa: E402
from sim.shallow_branch import ShallowBranch  # noqa: E402
from sim.world import World  # noqa: E402

HEADLESS = {"visible": {"render": False}, "thermal": {"render": False}}


def _scene(extra: dict | None = None):
    data = {k: dict(v) for k, v in HEADLESS.items()}
    for k, v in (extra or {}).items():
        data.setdefault(k, {}).update(v)
    return scene_from_mapping(data, "bench")


def _tophat_image(world: World, level: float, central: bool = True) -> np.ndarray:
    tr = world.truth()
    on = np.abs(tr.s) < 0.35 if central else np.abs(tr.s) > 0.35
    out = np.zeros((1080, 1920), np.uint8)
    to_proj = lambda p: world.optics.projector.world_to_pixel(world.optics.visible.pixel_to_world(p))  # noqa: E731
    draw_mask(on, tr.px["visible"].xy_px, 14.0, to_proj, out)
    lut = np.zeros(256, np.uint8)
    lut[255] = round(255 * level)
    return lut[out]


def world_steps(repeats: int) -> list[str]:
    rows = ["| model | eps | world step ms | light ms | heat ms | shape ms | world per 9 Hz tick ms |",
            "|---|---|---|---|---|---|---|"]
    for model, eps in (("shallow", 0.012), ("nonlinear", 0.012), ("nonlinear", 0.15), ("rod", 0.012)):
        w = World(_scene({"shape": {"model": model}, "strip": {"eps": eps}, "world": {"max_dt_s": 0.02}}))
        w.set_projector_image(_tophat_image(w, 0.1))
        w.advance_to(0.2)
        w.solve()
        n = 0

        def step():
            nonlocal n
            n += 1
            w.advance_to(0.2 + 0.02 * n)
            w.solve()

        t_step = median_time(step, repeats, 5)
        t_light = median_time(lambda: sample_strip(w._projected, w.optics.projector, w._cells_mm, w.band_width_mm),
                              repeats, 5)
        absorbed = np.full(w.heat.n_cells, 100.0)
        heat = w.heat
        t_heat = median_time(lambda: heat.step(0.02, absorbed), repeats, 5)
        v = w.kbar_nodes()
        if model == "rod":
            t_shape = median_time(lambda: w.shape.rod.advance(0.02, v), max(3, repeats // 3), 1)
        else:
            qs = w.shape.qs
            t_shape = median_time(lambda: qs.track(v), repeats, 5)
        t_tick = _world_tick_time(model, eps, max(5, repeats // 2))
        rows.append(f"| {model} | {eps:g} | {t_step.ms()} | {t_light.ms()} | {t_heat.ms()} | {t_shape.ms()} | "
                    f"{t_tick.ms()} |")
    return rows


def _world_tick_time(model: str, eps: float, repeats: int):
    """The world's share of a 9 Hz tick as the rig drives it (cameras not rendering, a new
    top-hat image every tick): heat stepped to every frame time, lazy shape solves."""
    rig = SimRig(_scene({"shape": {"model": model}, "strip": {"eps": eps}}))
    imgs = [_tophat_image(rig.world, level) for level in (0.08, 0.1, 0.12)]
    for im in imgs:
        im.setflags(write=False)
    k = [0]

    def tick():
        k[0] += 1
        rig.clock.sleep_until(k[0] / 9.0)
        rig.visible.latest(0.2)
        rig.thermal.latest(0.2)
        rig.projector.show(imgs[k[0] % 3], 0.1)

    for _ in range(5):
        tick()
    return median_time(tick, repeats, 1)


EVERY_STEP = "a solve and a light sampling every step"


def _lazy_run(rig: SimRig, t_end: float) -> dict:
    """The 9 Hz loop of :func:`lazy_against_every_step` on one rig: what it saw and cost."""
    cal = rig.calibration
    mask = np.zeros((1080, 1920), np.uint8)
    lut = np.zeros(256, np.uint8)
    temps, exact, between, cpu = [], [], [], []
    k = 0
    while rig.clock.now_s() < t_end:
        k += 1
        c0 = time.process_time()
        rig.clock.sleep_until(k / 9.0)
        vis = rig.visible.latest(0.2)
        rig.thermal.latest(0.2)
        c = time.process_time() - c0
        tr = rig.visible.truth_for(vis)
        draw_mask(np.abs(tr.s) < 0.35, tr.px["visible"].xy_px, 14.0, cal.visible_to_projector, mask)
        level = min(1.0, 0.03 * rig.clock.now_s() * (1.0 + 0.2 * math.sin(2.0 * math.pi * k / 5.0)))
        lut[255] = round(255 * level)
        image = cv2.LUT(mask, lut)
        c0 = time.process_time()
        rig.projector.show(image, 0.1)
        cpu.append(c + time.process_time() - c0)
        temps.append(rig.world.heat.temp_c)
        exact.append(tr.xy_mm)
        # an older frame of the history: its shape interpolated between solves (lazy world)
        snap = rig.visible._history[-4]
        between.append((snap.t_device_s, snap.sample.xy_mm, snap.sample.exact))
    r = rig.world.report
    lost = [e[0] for e in r.events if e[1] == "lost"]
    return dict(temps=np.array(temps), exact=exact, between=between, lost=lost[0] if lost else math.nan,
                solves=rig.world.solves / k, steps=rig.world.steps / k, cpu=np.array(cpu), ticks=k)


def lazy_against_every_step(quick: bool) -> list[str]:
    """The same 9 Hz loop (a central top-hat drawn along the visible frame's true shape,
    ramped at 3% of full power per s with a +-20% bang-bang-like wobble) against two rigs:
    the lazy world (its defaults: solves when needed, the light sampled again when a cell
    moved LIGHT_TOLERANCE_MM, a new image lit on a solve at most LIGHT_MAX_AGE_S old) and
    one that solves its shape and samples the light at every heat step (the exact coupling)."""
    import sim.world as world_module

    t_end = 18.0 if quick else 22.0
    out = {}
    exact = {"QS_SOLVE_INTERVAL_S": 1e-9, "LIGHT_TOLERANCE_MM": 0.0, "LIGHT_MAX_AGE_S": 0.0}
    for label, settings in (("lazy (default)", {}), (EVERY_STEP, exact)):
        saved = {name: getattr(world_module, name) for name in settings}
        for name, value in settings.items():
            setattr(world_module, name, value)
        try:
            out[label] = _lazy_run(SimRig(_scene({"visible": {"history_frames": 16}})), t_end)
        finally:
            for name, value in saved.items():
                setattr(world_module, name, value)
    lazy, ref = out["lazy (default)"], out[EVERY_STEP]
    n = min(lazy["ticks"], ref["ticks"])
    d_temp = np.abs(lazy["temps"][:n] - ref["temps"][:n])
    # quasi-static: up to half a second before the branch is lost (the arch then runs fast
    # towards the branch point, and after the snap the two rods' paths differ by their starts)
    qs = [i for i in range(n) if (i + 1) / 9.0 < min(lazy["lost"], ref["lost"]) - 0.5]
    d_qs = float(d_temp[qs].max())
    d_exact = max(float(np.abs(lazy["exact"][i] - ref["exact"][i]).max()) for i in qs)
    d_between = max(float(np.abs(lazy["between"][i][1] - ref["between"][i][1]).max())
                    for i in qs if not lazy["between"][i][2])
    rows = ["| world | solves per tick | heat steps per tick | CPU ms per quasi-static tick (world + snapshots, "
            "no rendering) | branch lost at s |", "|---|---|---|---|---|"]
    for label, o in out.items():
        rows.append(f"| {label} | {o['solves']:.2f} | {o['steps']:.2f} | {1e3 * np.median(o['cpu'][qs]):.2f} | "
                    f"{o['lost']:.4f} |")
    rows += ["", f"| lazy against {EVERY_STEP} | value |", "|---|---|",
             f"| temperature, quasi-static (to 0.5 s before the loss), max (K) | {d_qs:.2e} |",
             f"| temperature, the whole run with the snap, max / rms (K) | {d_temp.max():.2e} / "
             f"{np.sqrt(np.mean(d_temp ** 2)):.2e} |",
             f"| positions of the frames latest returns (exact samples), quasi-static, max (mm) | {d_exact:.2e} |",
             f"| positions of older frames (interpolated samples), quasi-static, max (mm) | {d_between:.2e} |",
             f"| loss time difference (s) | {lazy['lost'] - ref['lost']:+.4f} |"]
    return rows


def backdrop_against_exact(quick: bool) -> list[str]:
    """The thermal backdrop as the world keeps it (its shadow kept while the cells move less
    than SHADOW_TOLERANCE_MM, its thermal map handed out again while it cannot be off by more
    than BACKDROP_TOLERANCE_NETD x NETD) against one whose shadow is cut again whenever they
    move and whose map is made at every thermal frame (both kept on the projector's blocks and
    mapped to the thermal pixels when asked, which is exact: tests/test_world.py), fed the
    same images: a 9 Hz central top-hat ramp with a bang-bang-like wobble through the snap,
    the world stepped by itself (no rendering)."""
    import sim.world as world_module

    t_end = 18.0 if quick else 22.0
    w = World(scene_from_mapping({"visible": {"render": False}}, "bench"))
    bd = w.backdrop
    ref = world_module.Backdrop(bd.points_mm, bd.sigma_px / w.scene.thermal.background_heating.spread_mm,
                                bd.heating, bd.band_width_mm, shadow_tolerance_mm=0.0, tolerance_k=0.0)
    cpu = {"set_light": ([], []), "rise_k": ([], [])}
    cuts = [0, 0]
    made = [0, 0]
    orig = bd.set_light

    def both(t_s, image, projector, centres):
        for i, b in enumerate((bd, ref)):
            before = b._shadow
            c0 = time.process_time()
            (orig if b is bd else b.set_light)(t_s, image, projector, centres)
            cpu["set_light"][i].append(time.process_time() - c0)
            cuts[i] += b._shadow is not before

    bd.set_light = both
    err, peak = [], 0.0
    k, frame, images = 0, 0, 0
    period = 1.0 / w.scene.thermal.fps
    while w.t_s < t_end:
        k += 1
        t_tick = k / 9.0
        while (frame + 1) * period <= t_tick:
            frame += 1
            w.advance_to(frame * period)
            maps = []
            for i, b in enumerate((bd, ref)):
                before = b._made
                c0 = time.process_time()
                maps.append(b.rise_k(w.t_s))
                cpu["rise_k"][i].append(time.process_time() - c0)
                made[i] += b._made is not before
            err.append(float(np.abs(maps[0] - maps[1]).max()))
            peak = max(peak, float(maps[1].max()))
        w.advance_to(t_tick)
        level = min(1.0, 0.03 * w.t_s * (1.0 + 0.2 * math.sin(2.0 * math.pi * k / 5.0)))
        w.set_projector_image(_tophat_image(w, level))
        images += 1
    err = np.array(err)
    rows = ["| backdrop | shadow cuts | thermal maps made | CPU ms per image (set_light), median / mean | "
            "CPU ms per thermal frame (rise_k), median / mean |",
            "|---|---|---|---|---|"]
    for i, label in enumerate((f"default: shadow kept within {world_module.SHADOW_TOLERANCE_MM * 1e3:g} um, map kept "
                               f"within {bd.tolerance_k * 1e3:g} mK", "shadow cut at every move, map at every frame")):
        sl, rk = (np.array(cpu[name][i][1:]) * 1e3 for name in ("set_light", "rise_k"))  # (the first builds samplers)
        rows.append(f"| {label} | {cuts[i]} of {images} images | {made[i]} of {frame} frames | "
                    f"{np.median(sl):.3f} / {sl.mean():.3f} | {np.median(rk):.3f} / {rk.mean():.3f} |")
    rows += ["", "| default against the shadow cut at every move and the map made at every frame | value |",
             "|---|---|",
             f"| thermal frames compared | {frame} |",
             f"| backdrop rise, peak (K) | {peak:.3f} |",
             f"| error in a thermal frame, max / median of the frames' max (K) | {err.max():.2e} / "
             f"{np.median(err):.2e} |",
             f"| max error over peak rise | {err.max() / peak:.2e} |"]
    return rows


def _ramp_run(model: str, rate: float, t_max: float, tick: float = 1 / 9) -> dict:
    """Central top-hat heating ramped at ``rate`` (full power per s) until the arch is down
    and back on a quasi-static branch (or t_max); what happened and what it cost."""
    w = World(_scene({"shape": {"model": model}, "world": {"max_dt_s": 0.02}}))
    c0, t0 = time.process_time(), time.perf_counter()
    t = 0.0
    snap_t = snap_ptp = math.nan
    dyn_cpu = 0.0
    before = None  # (centre height, shape) at 10 s, well before the snap
    while t < t_max:
        w.set_projector_image(_tophat_image(w, min(1.0, rate * t)))
        t += tick
        c = time.process_time()
        was = w.shape.dynamic
        w.advance_to(t)
        if was or w.shape.dynamic:
            dyn_cpu += time.process_time() - c
        if before is None and w.t_s >= 10.0:
            before = (w.centre_height_mm(), w.shape_state)
        if math.isnan(snap_t) and w.centre_height_mm() < 0:
            v = w.kbar_nodes()
            snap_t, snap_ptp = w.t_s, float(v.max() - v.min())
        if not math.isnan(snap_t) and (model == "rod" or not w.shape.dynamic) and w.t_s > snap_t + 2.0:
            break
    r = w.report
    jumps = [e[3] for e in r.events if e[1] == "handback"]
    lost = [e[0] for e in r.events if e[1] == "lost"]
    return {"model": model, "snap_t": snap_t, "snap_ptp": snap_ptp, "lost_t": lost[0] if lost else math.nan,
            "cpu": time.process_time() - c0,
            "wall": time.perf_counter() - t0, "sim": w.t_s, "dyn_s": r.dynamic_s, "dyn_cpu": dyn_cpu,
            "jump": jumps[0] if jumps else math.nan, "snaps": r.snaps, "before": before}


def snaps_and_models(quick: bool) -> tuple[list[str], list[str]]:
    rate = 0.03
    runs = [_ramp_run(m, rate, 40.0) for m in (("shallow", "nonlinear") if quick else ("shallow", "nonlinear", "rod"))]
    ref = next(r for r in runs if r["model"] == "nonlinear")
    snap_rows = ["| model | simulated s | CPU s (wall) | dynamic s | CPU per dynamic s | hand-back jump |",
                 "|---|---|---|---|---|---|"]
    model_rows = ["| model | height at 10 s vs nonlinear | shape at 10 s vs nonlinear (rel. RMS theta) | "
                  "branch lost at s | centre height crosses 0 at s | contrast then /L | vs nonlinear |",
                  "|---|---|---|---|---|---|---|"]
    for r in runs:
        per = r["dyn_cpu"] / r["dyn_s"] if r["dyn_s"] else math.nan
        snap_rows.append(f"| {r['model']} | {r['sim']:.1f} | {r['cpu']:.2f} ({r['wall']:.2f}) | {r['dyn_s']:.2f} | "
                         f"{per:.2f} | {r['jump']:.2e} |")
        lost = "-" if math.isnan(r["lost_t"]) else f"{r['lost_t']:.2f}"
        dh = r["before"][0] / ref["before"][0] - 1.0
        dshape = ref["before"][1].distance(r["before"][1])
        model_rows.append(f"| {r['model']} | {dh:+.2e} | {dshape:.2e} | {lost} | {r['snap_t']:.2f} | "
                          f"{r['snap_ptp']:.4f} | {r['snap_ptp'] / ref['snap_ptp'] - 1:+.2e} |")
    return snap_rows, model_rows


def model_errors(eps_list) -> list[str]:
    """Shallow against nonlinear on exactly the same piecewise-linear kbar (top-hat 0.7 on the
    world's knots): centre height along the ramp and the threshold."""
    n = 200
    knots = np.concatenate([[-0.5], (np.arange(n) + 0.5) / n - 0.5, [0.5]])
    p = top_hat(0.7)(knots)
    prof = PiecewiseLinearProfile(knots, p[:-1], p[1:])
    rows = ["| eps | shallow threshold err | height err at 0 | at 0.5 alpha_c | at 0.9 alpha_c | "
            "shallow step ms | nonlinear step ms |", "|---|---|---|---|---|---|---|"]
    for eps in eps_list:
        ref = nonlinear_threshold(prof, "clamped", eps, energy=False, passive=False).alpha
        sh = ShallowModel(prof, "clamped", n_modes=64).threshold().alpha_per_sqrt_eps * math.sqrt(eps)
        errs, times = [], {}
        for frac in (0.0, 0.5, 0.9):
            heights = {}
            for cls in (ShallowBranch, NonlinearBranch):
                b = cls("clamped", eps, knots)
                b.start(np.full(knots.size, -5.2), up=True)
                steps = np.linspace(0, frac * ref, 8)
                c0 = time.process_time()
                for a in steps:
                    assert b.track(-5.2 + a * p) is not None
                times.setdefault(cls.name, []).append((time.process_time() - c0) / steps.size)
                heights[cls.name] = b.state.centre_height
            errs.append(heights["shallow"] / heights["nonlinear"] - 1)
        rows.append(f"| {eps:g} | {sh / ref - 1:+.2e} | {errs[0]:+.2e} | {errs[1]:+.2e} | {errs[2]:+.2e} | "
                    f"{np.median(times['shallow']) * 1e3:.2f} | {np.median(times['nonlinear']) * 1e3:.2f} |")
    return rows


def _render_time(rig: SimRig, camera, repeats: int, period_s: float):
    """Median time of rendering one snapshot through the device (the world already stepped)."""
    rig.clock.sleep_until(rig.clock.now_s() + (repeats + 2) * period_s)
    rig.sync()
    snaps = list(camera._history)

    def render():
        s = snaps[render.i % len(snaps)]
        render.i += 1
        s.frame = None
        camera._render(s)

    render.i = 0
    return median_time(render, repeats, 1)


def frames(repeats: int) -> list[str]:
    rows = ["| frame | setting | ms per frame (CPU / wall) |", "|---|---|---|"]
    hist = {"history_frames": repeats + 4}
    for label, data in (("visible 1920 x 1080 mono8", {"visible": dict(hist)}),
                        ("visible 1920 x 1080 mono8, no stray light",
                         {"visible": {**hist, "rendering": {"stray_background": 0.0, "stray_strip": 0.0}}})):
        rig = SimRig(scene_from_mapping({"thermal": {"render": False}, **data}, "bench"))
        rig.projector.show(_tophat_image(rig.world, 0.3), 0.1)
        rig.clock.sleep_until(0.5)
        # the strip moving (a snap under way would smear more): motion blur from the previous frame
        t = _render_time(rig, rig.visible, repeats, 0.02)
        rows.append(f"| {label} | noise, motion blur, lit top-hat mask | {t.ms()} |")
    for size in ((160, 120), (640, 480)):
        for lit in (False, True):
            rig = SimRig(scene_from_mapping({"visible": {"render": False}, "thermal": dict(hist),
                                             "optics": {"thermal": {"width_px": size[0], "height_px": size[1]}}},
                                            "bench"))
            if lit:
                rig.projector.show(_tophat_image(rig.world, 0.3), 0.1)
            rig.clock.sleep_until(0.5)
            t = _render_time(rig, rig.thermal, repeats, 1 / 8.7)
            what = "lit mask: backdrop heating map" if lit else "dark: uniform background"
            rows.append(f"| thermal {size[0]} x {size[1]} | radiance mixing, noise, blur, {what} | {t.ms()} |")
    return rows


def ticks(repeats: int) -> list[str]:
    """A 9 Hz loop's tick against the rig: the time in the rig's calls (the mask is drawn
    outside the timing, from the visible frame's truth, as the loop's pipeline would)."""
    rows = ["| rig | ms per 9 Hz tick (CPU / wall) | visible latest | thermal latest | projector show |",
            "|---|---|---|---|---|"]
    for label, data in (("default scene: visible 50 fps + thermal rendered", {}),
                        ("theory_only (rendering off, visible at 9 fps)", {"visible": {"render": False, "fps": 9.0},
                                                                            "thermal": {"render": False},
                                                                            "world": {"max_dt_s": 0.05}})):
        rig = SimRig(scene_from_mapping(data, "bench"))
        cal = rig.calibration
        out = np.zeros((1080, 1920), np.uint8)
        k = [0]
        parts = {"visible": [], "thermal": [], "show": []}
        s_all = np.linspace(-0.5, 0.5, rig.scene.shape.stations)

        def tick():
            k[0] += 1
            rig.clock.sleep_until(k[0] / 9.0)
            c0, w0 = time.process_time(), time.perf_counter()
            vis = rig.visible.latest(0.2)
            c1, w1 = time.process_time(), time.perf_counter()
            rig.thermal.latest(0.2)
            c2, w2 = time.process_time(), time.perf_counter()
            tr = rig.visible.truth_for(vis)
            draw_mask(np.abs(s_all) < 0.35, tr.px["visible"].xy_px, 14.0, cal.visible_to_projector, out, value=25)
            c3, w3 = time.process_time(), time.perf_counter()
            rig.projector.show(out, 0.1)
            c4, w4 = time.process_time(), time.perf_counter()
            parts["visible"].append((c1 - c0, w1 - w0))
            parts["thermal"].append((c2 - c1, w2 - w1))
            parts["show"].append((c4 - c3, w4 - w3))

        for _ in range(3):
            tick()
        for p in parts.values():
            p.clear()
        for _ in range(repeats):
            tick()
        med = {name: (float(np.median([c for c, _ in p])), float(np.median([w for _, w in p])))
               for name, p in parts.items()}
        cpu = sum(float(np.median([c for c, _ in p])) for p in parts.values())
        wall = sum(float(np.median([w for _, w in p])) for p in parts.values())
        cells = " | ".join(f"{1e3 * c:.2f} / {1e3 * w:.2f}" for c, w in med.values())
        rows.append(f"| {label} | {1e3 * cpu:.2f} / {1e3 * wall:.2f} | {cells} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats, no rod-always run")
    args = ap.parse_args()
    repeats = 7 if args.quick else 25
    print(f"bench/sim.py: {machine('scipy', 'cv2')}")
    print("\nWorld step (20 ms, lit top-hat at 10% power)\n")
    print("\n".join(world_steps(repeats)))
    print("\nThe lazy world against a solve and a light sampling every step (9 Hz loop, wobbling central top-hat "
          "ramp through the snap)\n")
    print("\n".join(lazy_against_every_step(args.quick)))
    print("\nThe backdrop as the world keeps it against the shadow cut at every move and the map made at every "
          "frame (same images)\n")
    print("\n".join(backdrop_against_exact(args.quick)))
    print("\nFrames\n")
    print("\n".join(frames(repeats)))
    print("\nLoop ticks against the rig\n")
    print("\n".join(ticks(repeats)))
    print("\nShallow against nonlinear on the same kbar (top-hat 0.7 on the world's 202 knots)\n")
    print("\n".join(model_errors((0.012, 0.05) if args.quick else (0.012, 0.05, 0.15))))
    snap_rows, model_rows = snaps_and_models(args.quick)
    print("\nA heating ramp (central top-hat, +3% of full power per s, 9 Hz masks) with each shape model\n")
    print("\n".join(snap_rows))
    print()
    print("\n".join(model_rows))


if __name__ == "__main__":
    main()
