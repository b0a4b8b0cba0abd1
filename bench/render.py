"""Rendering speed against accuracy: visible 1080p and thermal 160 x 120 / 640 x 480 frames.

    python bench/render.py [--quick] [--devices-only]

Through the devices: the default scene's rig (sim.devices.SimRig) driven like the closed
loop, a 9 Hz tick that shows a projector mask over the central 70% of the true shape (power
0.4) and asks both cameras for their latest frame. CPU time (time.process_time) of each
camera's ``latest`` with the world already stepped and the frame's world sample resolved
beforehand, so it is the rendering alone (noise, blur, motion blur, stray light, the
thermal background heated by the light: everything the loop's frames have), median and p90
over the ticks. The error columns compare each frame's expected (noise-free) image with a
straightforward reference computed here from the renderer's public pieces: the visible
frame as the full-frame expression base + blur(strip_delta x coverage + light x (stray_bg +
stray_delta x coverage)) with the band's exact coverage over its whole bounding box and the
stray light resampled from the whole projector image; the thermal frame as T(blur(L(scene)))
over the whole frame with the strip's coverage and radiance integral at 32 sub-columns and a
1e-5 px refinement (pixels the strip covers by more than 5%, and all pixels).

Visible: time per frame (median of repeats) for each setting, and the centreline error of
the rendered frame against the projected truth. The error is measured the way a simple
tracker would: in each image column (away from the clamps) the intensity-weighted centre
of the strip's contrast, taken on the noise-free frame (blur on) and divided by the local
strip-minus-backdrop level (so the backdrop's texture does not bias it), minus the
projected centreline at that column (from 20000 projected points of the same shape). Two
shapes: the first-mode arch (up state) and an asymmetric mid-snap shape (steeper). The
"fillPoly" rows are a supersampling baseline (cv2.fillPoly at S x S subpixels, then
INTER_AREA) in place of the exact area coverage, for comparison.

Thermal: time per frame, and the error of each pixel (coverage > 5%) against a reference
rendering with 32 sub-columns and a 1e-5 px refinement tolerance, for a strip heated over
its central 70% (a 30 K step with 0.3 mm edges), blur and noise off for the error.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine, median_time  # noqa: E402
from labctl.mask import draw_mask  # noqa: E402
from sim.devices import SimRig  # noqa: E402
from sim.centreline import band_edges_px  # noqa: E402
from sim.coverage import band_coverage  # noqa: E402
from sim.optics import default_rig_optics  # noqa: E402
from sim.render_thermal import band_radiance, temperature_from_radiance  # noqa: E402
from sim.scene import default_scene  # noqa: E402
from sim.render_thermal import ThermalRenderer, ThermalSettings  # noqa: E402
from sim.render_visible import VisibleRenderer, VisibleSettings  # noqa: E402


class Timing(float):
    """Median time in ms (a float), with the fastest repeat kept to show what contention
    from other processes on the machine added."""

    best: float

    def __format__(self, spec: str) -> str:
        return f"{float(self):{spec}} ({self.best:{spec}})"


def median_ms(fn, repeats: int) -> Timing:
    """CPU time (process_time) of fn, ms: median of repeats, fastest kept."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    t = Timing(1e3 * statistics.median(times))
    t.best = 1e3 * min(times)
    return t


def shapes(span: float):
    s = np.linspace(0.0, 1.0, 20000)
    up = np.c_[s * span, 2.78 * (1.0 - np.cos(2.0 * np.pi * s)) / 2.0]
    # mid-snap: mode 0 nearly gone, antisymmetric mode 1 grown (steeper, S-shaped)
    mid = np.c_[s * span, 0.6 * (1.0 - np.cos(2.0 * np.pi * s)) / 2.0
                + 2.4 * np.sin(2.0 * np.pi * s) * np.sin(np.pi * s)]
    return {"up": up, "mid-snap": mid}


def subsample(dense: np.ndarray, n: int) -> np.ndarray:
    idx = np.round(np.linspace(0, dense.shape[0] - 1, n)).astype(int)
    return dense[idx]


def centre_errors(contrast: np.ndarray, truth_px: np.ndarray, cols: np.ndarray, half: int = 45) -> np.ndarray:
    err = []
    for u in cols:
        vc = np.interp(u, truth_px[:, 0], truth_px[:, 1])
        r0 = int(round(vc)) - half
        c = contrast[r0 : r0 + 2 * half + 1, u].astype(np.float64)
        err.append((c * np.arange(r0, r0 + 2 * half + 1)).sum() / c.sum() - vc)
    return np.array(err)


def fillpoly_coverage(renderer: VisibleRenderer, stations: np.ndarray, factor: int):
    """Baseline: the band polygon filled at factor x factor subpixels, area-averaged down."""
    line = renderer.centreline(stations)
    _, a, b = band_edges_px(renderer.camera, line, 0.5 * renderer.settings.apparent_width_mm)
    poly = np.concatenate([a, b[::-1]])
    h, w = renderer.camera.shape
    c0 = max(0, int(np.floor(poly[:, 0].min())) - 2)
    c1 = min(w, int(np.ceil(poly[:, 0].max())) + 3)
    r0 = max(0, int(np.floor(poly[:, 1].min())) - 2)
    r1 = min(h, int(np.ceil(poly[:, 1].max())) + 3)
    canvas = np.zeros(((r1 - r0) * factor, (c1 - c0) * factor), dtype=np.uint8)
    shift = 4
    # subpixel centres at (k + 0.5) / factor - 0.5 in pixel units
    pts = ((poly - [c0, r0] + 0.5) * factor - 0.5) * (1 << shift)
    cv2.fillPoly(canvas, [np.round(pts).astype(np.int32)], 255, lineType=cv2.LINE_8, shift=shift)
    small = cv2.resize(canvas.astype(np.float32) / 255.0, (c1 - c0, r1 - r0), interpolation=cv2.INTER_AREA)
    return (r0, c0, small)


# -- through the devices ------------------------------------------------------------------------


def _mask(rig: SimRig, level: float = 0.4) -> np.ndarray:
    """The projector image a loop shows: the central 70% of the true shape lit at ``level``."""
    tr = rig.world.truth()
    on = np.abs(tr.s) < 0.35
    out = np.zeros((1080, 1920), np.uint8)
    o = rig.optics
    to_proj = lambda p: o.projector.world_to_pixel(o.visible.pixel_to_world(p))  # noqa: E731
    draw_mask(on, tr.px["visible"].xy_px, 14.0, to_proj, out, value=round(255 * level))
    return out


def _visible_reference(r, stations, previous, projector_image) -> np.ndarray:
    """The visible expected frame computed over the whole frame, straightforwardly."""
    st = r._static
    h, w = r.camera.shape
    cov_full = np.zeros((h, w), np.float32)
    cov = r.coverage(stations, previous)
    if cov is not None:
        cov_full[cov.rows, cov.cols] = cov.cov
    dyn = st.strip_delta_dn * cov_full
    if projector_image is not None:
        img = np.asarray(projector_image)
        full = 1.0 if img.dtype == bool else 255.0
        light = r._remap(img.astype(np.float32) / np.float32(full))
        dyn += light * (st.stray_bg_dn + st.stray_delta_dn * cov_full)
    return st.base_dn + r._blur(dyn)


def _thermal_reference(r_ref, stations, temp_c, background_c, clamp_temp_c, previous) -> tuple[np.ndarray, np.ndarray]:
    """The thermal expected frame over the whole frame (32 sub-columns), and the strip's coverage."""
    h, w = r_ref.camera.shape
    band = r_ref.settings.band_um
    scene = band_radiance(np.broadcast_to(np.asarray(background_c, np.float64), (h, w)), band).astype(np.float32)
    cov = r_ref.coverage(stations, temp_c, previous)
    cov_full = np.zeros((h, w), np.float32)
    if cov is not None:
        roi = (cov.rows, cov.cols)
        scene[roi] += cov.weighted - cov.cov * scene[roi]
        cov_full[roi] = cov.cov
    clamp_l = band_radiance(np.broadcast_to(np.asarray(clamp_temp_c, np.float64), (len(r_ref.clamps),)), band)
    scene *= 1.0 - r_ref.clamp_coverage
    for cc, lc in zip(r_ref._clamp_cov, clamp_l):
        scene += cc * np.float32(lc)
    scene = cv2.GaussianBlur(scene, (0, 0), r_ref.settings.psf_sigma_px, borderType=cv2.BORDER_REPLICATE)
    return temperature_from_radiance(scene, band).astype(np.float32), cov_full


def device_rows(quick: bool) -> list[str]:
    from sim.render_thermal import ThermalRenderer, ThermalSettings

    scene = default_scene()
    rig = SimRig(scene)
    ticks = 60 if quick else 200
    vis_cpu, th_cpu, vis_wall, th_wall = [], [], [], []
    vis_err, vis_flips, th_err_strip, th_err_all, motion = [], 0, [], [], 0
    o = rig.optics
    ref_t = ThermalRenderer(o.thermal, o.clamps, ThermalSettings(**{**scene.thermal.settings.__dict__,
                                                                    "sub_columns": 32, "refine_tol_px": 1e-5}))
    check_every = 10
    for k in range(ticks + 5):
        rig.clock.sleep_until((k + 1) / 9.0)
        rig.sync()
        now = rig.clock.now_s()
        snaps = {}
        for cam in (rig.visible, rig.thermal):
            snap = cam._newest(now)
            if snap is not None:
                (snap.source or snap).truth  # the world's sample resolved outside the timing
            snaps[cam.name] = snap
        for cam, cpu, wall in ((rig.visible, vis_cpu, vis_wall), (rig.thermal, th_cpu, th_wall)):
            c0, t0 = time.process_time(), time.perf_counter()
            cam.latest(0.2)
            if k >= 5:  # the first frames build the renderers' static layers
                cpu.append(time.process_time() - c0)
                wall.append(time.perf_counter() - t0)
        if k >= 5 and k % check_every == 0:
            vs = snaps["visible"]
            r = rig.visible.renderer
            exp = r.render_expected(vs.sample.xy_mm, vs.previous_mm, vs.projector_image)
            ref = _visible_reference(r, vs.sample.xy_mm, vs.previous_mm, vs.projector_image)
            vis_err.append(float(np.abs(exp - ref).max()))
            vis_flips += int((np.rint(exp) != np.rint(ref)).sum())
            motion += vs.previous_mm is not None
            ts = snaps["thermal"]
            tr = ts.truth
            exp_t = rig.thermal.renderer.render_expected(tr.xy_mm, tr.temp_c, ts.background_c, ts.clamp_temp_c,
                                                         ts.previous_mm)
            ref_img, cov_full = _thermal_reference(ref_t, tr.xy_mm, tr.temp_c, ts.background_c, ts.clamp_temp_c,
                                                   ts.previous_mm)
            d = np.abs(exp_t - ref_img)
            th_err_strip.append(d[cov_full > 0.05])
            th_err_all.append(float(d.max()))
        rig.projector.show(_mask(rig), 0.1)
    rig.close()
    strip = np.concatenate(th_err_strip)
    vc, vw = 1e3 * np.array(vis_cpu), 1e3 * np.array(vis_wall)
    tc, tw = 1e3 * np.array(th_cpu), 1e3 * np.array(th_wall)
    n_checked = len(vis_err)
    return [
        f"| visible 1920 x 1080 mono8 (noise, 1 px blur, stray light, motion blur) | {np.median(vc):.2f} | "
        f"{np.percentile(vc, 90):.2f} | {np.median(vw):.2f} | max expected - full-frame reference "
        f"{max(vis_err):.1e} DN, {vis_flips} quantised pixels differ ({n_checked} frames) |",
        f"| thermal 160 x 120 float32 C (NETD 0.05 K, 0.5 px blur, heated background, 4 sub-columns) | "
        f"{np.median(tc):.3f} | {np.percentile(tc, 90):.3f} | {np.median(tw):.3f} | "
        f"vs 32 sub-columns, whole frame: strip pixels "
        f"{np.sqrt(np.mean(strip ** 2)):.4f} rms / {strip.max():.4f} max K, all pixels max {max(th_err_all):.4f} K |",
    ], ticks


def visible_table(quick: bool) -> list[str]:
    rig = default_rig_optics()
    span = rig.span_mm
    dense = shapes(span)
    repeats = 5 if quick else 25
    cols = np.arange(260, 1660, 5)
    rows = []
    base = VisibleSettings()
    configs = [
        ("default (n=200, exact area, 1 sub-col)", base, 200, None),
        ("n=50 stations", base, 50, None),
        ("n=100 stations", base, 100, None),
        ("n=400 stations", base, 400, None),
        ("refine tol 0.1 px", VisibleSettings(refine_tol_px=0.1), 200, None),
        ("no refinement (chords between stations)", VisibleSettings(refine_tol_px=1e9), 50, None),
        ("2 sub-columns", VisibleSettings(sub_columns=2), 200, None),
        ("4 sub-columns", VisibleSettings(sub_columns=4), 200, None),
        ("noise off", VisibleSettings(noise=False), 200, None),
        ("uint16", VisibleSettings(dtype="uint16"), 200, None),
        ("fillPoly 2x2 (baseline)", base, 200, 2),
        ("fillPoly 4x4 (baseline)", base, 200, 4),
        ("fillPoly 8x8 (baseline)", base, 200, 8),
    ]
    rng = np.random.default_rng(0)
    renderers: dict = {}
    for label, settings, n, fill in configs:
        key = settings
        if key not in renderers:
            renderers[key] = VisibleRenderer(rig.visible, rig.clamps, settings, projector=rig.projector)
        r = renderers[key]
        quiet = copy.copy(r)  # noise-free twin sharing the static layers (its own frame state)
        quiet.settings = VisibleSettings(**{**settings.__dict__, "noise": False})
        delta = r._blur(r._static.strip_delta_dn)
        errs = {}
        t_cov = None
        for name, shape in dense.items():
            st = subsample(shape, n)
            truth = rig.visible.world_to_pixel(shape)
            if fill is None:
                img = quiet.render_expected(st)
                if name == "up":
                    t_frame = median_ms(lambda: r.render(st, rng), repeats)
                    t_cov = median_ms(lambda: r.coverage(st), repeats)
            else:
                r0, c0, small = fillpoly_coverage(r, st, fill)
                full = np.zeros(rig.visible.shape, np.float32)
                full[r0 : r0 + small.shape[0], c0 : c0 + small.shape[1]] = small
                img = r._static.base_dn + r._blur(r._static.strip_delta_dn * full)
                if name == "up":
                    t_cov = median_ms(lambda: fillpoly_coverage(r, st, fill), repeats)
                    t_frame = "-"
            with np.errstate(invalid="ignore", divide="ignore"):
                norm = (img - r._static.base_dn) / delta
            e = centre_errors(norm, truth, cols)
            errs[name] = (float(np.sqrt(np.mean(e**2))), float(np.abs(e).max()))
        rows.append(f"| {label} | {t_frame if isinstance(t_frame, str) else format(t_frame, '.2f')} | {t_cov:.2f} | "
                    f"{errs['up'][0]:.4f} / {errs['up'][1]:.4f} | "
                    f"{errs['mid-snap'][0]:.4f} / {errs['mid-snap'][1]:.4f} |")
    # extras: motion blur and stray light on the default renderer
    r = renderers[base]
    up = subsample(dense["up"], 200)
    down = up * [1.0, -1.0]
    prev = 0.5 * (up + down)  # mid-way through a snap: 1.4 mm (56 px) per frame interval at mid-span
    for step in (0.25, 1.0):
        rs = copy.copy(r)
        rs.settings = VisibleSettings(max_motion_step_px=step)
        t = median_ms(lambda: rs.render(up, rng, previous_mm=prev), max(3, repeats // 4))
        n_sub = int(min(64, np.ceil(56.0 * rs.settings.exposure_fraction / step)))
        rows.append(f"| motion blur, 56 px/frame, exposure 0.5, step {step} px ({n_sub} sub-exposures) | "
                    f"{t:.2f} | | | |")
    proj = np.zeros((1080, 1920), np.uint8)
    pp = rig.projector.world_to_pixel(up[40:160])
    cv2.polylines(proj, [np.round(pp).astype(np.int32)], False, 255, 40)
    t = median_ms(lambda: r.render(up, rng, projector_image=proj), repeats)
    rows.append(f"| stray projector light (central 60% lit) | {t:.2f} | | | |")
    return rows


def thermal_table(quick: bool) -> list[str]:
    rows = []
    repeats = 50 if quick else 300
    for size in ((160, 120), (640, 480)):
        rig = default_rig_optics(thermal_size=size)
        span = rig.span_mm
        n = 200
        s = np.linspace(0.0, 1.0, n)
        st = np.c_[s * span, 2.78 * (1.0 - np.cos(2.0 * np.pi * s)) / 2.0]
        x_mm = (s - 0.5) * 40.0
        edge = 0.3  # mm
        temps = 23.0 + 30.0 / (1.0 + np.exp((np.abs(x_mm) - 0.35 * 40.0) / (edge / 4.0)))
        ref_r = ThermalRenderer(rig.thermal, rig.clamps,
                                ThermalSettings(noise=False, psf_sigma_px=0.0, sub_columns=32, refine_tol_px=1e-5))
        ref = ref_r.render(st, temps, 23.0, clamp_temp_c=25.0)
        cov_ref = ref_r.coverage(st, temps)
        mask = np.zeros(rig.thermal.shape, bool)
        mask[cov_ref.rows, cov_ref.cols] = cov_ref.cov > 0.05
        rng = np.random.default_rng(0)
        for n_sub in (1, 2, 4, 8):
            r = ThermalRenderer(rig.thermal, rig.clamps, ThermalSettings(sub_columns=n_sub))
            exact = ThermalRenderer(rig.thermal, rig.clamps,
                                    ThermalSettings(noise=False, psf_sigma_px=0.0, sub_columns=n_sub))
            img = exact.render(st, temps, 23.0, clamp_temp_c=25.0)
            err = np.abs(img - ref)[mask]
            t_frame = median_ms(lambda: r.render(st, temps, 23.0, rng, clamp_temp_c=25.0), repeats)
            t_cov = median_ms(lambda: r.coverage(st, temps), repeats)
            rows.append(f"| {size[0]} x {size[1]} | {n_sub} | {t_frame:.3f} | {t_cov:.3f} | "
                        f"{np.sqrt(np.mean(err**2)):.4f} / {err.max():.4f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--devices-only", action="store_true", help="only the through-the-devices table")
    args = ap.parse_args()
    cv2.setNumThreads(1)  # as the simulated devices run it inside the loop
    print(f"# bench/render.py  {machine('cv2')}")
    print()
    rows, ticks = device_rows(args.quick)
    print(f"Through the devices: default scene, {ticks} ticks at 9 Hz with a central-70% mask at power 0.4; "
          "CPU ms per frame of each camera's latest (world stepped and sampled outside the timing)")
    print()
    print("| frame | CPU ms median | CPU ms p90 | wall ms median | error against the reference rendering |")
    print("|---|---|---|---|---|")
    for row in rows:
        print(row)
    if args.devices_only:
        return
    print()
    print("Visible 1920 x 1080 mono8 (default camera: perspective + distortion; blur 1 px; noise on for timing)")
    print()
    print("Times: CPU ms, median of repeats (fastest repeat in brackets).")
    print()
    print("| setting | frame ms | coverage ms | centre error px, up arch (rms / max) | mid-snap (rms / max) |")
    print("|---|---|---|---|---|")
    for row in visible_table(args.quick):
        print(row)
    print()
    print("Thermal float32 C (default camera: 2.1 px strip at 160 x 120; blur 0.5 px, NETD 0.05 K for timing)")
    print()
    print("Times: CPU ms, median of repeats (fastest repeat in brackets).")
    print()
    print("| size | sub-columns | frame ms | coverage ms | pixel error K vs 32 sub-columns (rms / max) |")
    print("|---|---|---|---|---|")
    for row in thermal_table(args.quick):
        print(row)


if __name__ == "__main__":
    main()
