"""Speed against error of perception (labctl.perception) on the default simulated scene.

    python bench/perception.py [--repeats N]
    python bench/perception.py --session SESSION.h5 [--ticks N] [--repeats N]

Scene: the lab's rig (sim.optics.default_rig_optics: 1920 x 1080 visible, 160 x 120 or
640 x 480 thermal), the unstimulated up arch at eps = 0.012 (sim.elastica), renderers'
default settings with noise on, three noise seeds. Each tick follows the strip from the
track of a frame in which the arch was 3 % lower (~3 px at the centre: a quasi-static step),
so the refinement passes have something to do. The strip carries a smooth heated region
(24 -> 48 C). Times are wall-clock medians (and minima) of ``--repeats`` calls on one thread
(cv2.setNumThreads(1), no BLAS threads), and the median CPU time of that thread (what
the work costs on one core when the machine is shared); errors are against the projected
ground truth:

- centreline: RMS distance of the stations from their true material points, |s| < 0.45, px;
- centre height: |h - h_true| in visible px; curvature: RMS over all stations, 1/L;
- T: RMS over valid stations at least 2 thermal px wide, K; modes: max |a_i - a_i,true|.

With ``--session``, the loop's whole pipeline (labctl.pipeline.Pipeline.step: track, shape,
sample, reconstruct, decide, mask) runs on the first ``--ticks`` ticks of a session recorded
by ``labctl sim --out`` (its frames, configuration and calibration, as ``labctl replay`` builds
it), ``--repeats`` times from a fresh pipeline; per tick and stage the median over the repeats
of the thread's CPU time is taken, and the table gives the median and p90 over the ticks. The
decisions are compared with the recorded ones (lit stations and projector pixels).

Numbers depend on the machine and on its load: the header says what it was.
"""

from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core: no BLAS threads

import cv2  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

import perception_scenes as ps  # noqa: E402
from labctl.perception import (  # noqa: E402
    ShapeConfig,
    ThermalConfig,
    TrackingConfig,
    measure_shape,
    reconstruct_kbar,
    sample_temperature,
    track,
    track_with_details,
)

PX_PER_MM = 40.0


def timed(fn, repeats: int):
    """(result of the last call, median wall s, min wall s, median CPU s of this thread)."""
    ts = []
    cpu = []
    out = None
    for _ in range(repeats):
        c0 = time.thread_time()
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
        cpu.append(time.thread_time() - c0)
    return out, float(np.median(ts)), float(np.min(ts)), float(np.median(cpu))


def machine() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (f"{dt.datetime.now().isoformat(timespec='minutes')}, {cpu}, {os.cpu_count()} cores, "
            f"load average {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}, Python {platform.python_version()}, "
            f"numpy {np.__version__}, OpenCV {cv2.__version__} (1 thread)")


def reference_ms() -> float:
    """Median time of a fixed small-array numpy workload, ms: how fast the (shared) machine
    is running right now, to compare runs taken under different loads."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((201, 64))
    b = rng.standard_normal((64, 8))
    ts = []
    for _ in range(50):
        t0 = time.perf_counter()
        for _ in range(100):
            c = np.maximum(a * 1.5 + 0.25, 0.0) @ b
            c.sum()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def table(title: str, header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    line = lambda cells: "| " + " | ".join(c.rjust(w) for c, w in zip(cells, widths)) + " |"  # noqa: E731
    out = [f"\n{title}\n", line(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(r) for r in rows]
    return "\n".join(out)


class Scene:
    def __init__(self):
        self.geo = ps.geometry()
        self.eq = ps.arch("up")
        self.cam = ps.rig().visible
        shape = ps.stations_mm(self.eq)
        self.frames = [ps.render_visible(shape, seed=100 + k) for k in range(3)]
        # the previous tick's frames: the arch 3 % lower (~3 px at the centre) and 10 % lower
        self.prior_frames = {step: [ps.render_visible(shape * np.array([1.0, 1.0 - step]), seed=200 + k)
                                    for k in range(3)] for step in (0.03, 0.10)}
        self.thermal = {size: [ps.render_thermal(self.eq, ps.bump_temperature, seed=300 + k, thermal_size=size,
                                                 counter=k + 1) for k in range(3)]
                        for size in ((160, 120), (640, 480))}
        self.calib = {size: ps.calibration(thermal_size=size) for size in self.thermal}

    def priors(self, cfg: TrackingConfig, step: float = 0.03):
        return [track(img, None, self.geo, self.cam, cfg) for img in self.prior_frames[step]]

    def centreline_rms(self, trk) -> float:
        err = np.linalg.norm(trk.xy_px - ps.truth_px(self.cam, self.eq, trk.s), axis=1)
        return ps.rms(err[np.abs(trk.s) < 0.45])

    def shape_errors(self, trk, cfg: ShapeConfig):
        sm = measure_shape(trk, self.geo, self.cam, cfg)
        h_px = abs(sm.centre_height_L - self.eq.centre_height) * ps.L_MM * PX_PER_MM
        kappa = ps.rms(sm.curvature_per_L - self.eq.sample(trk.s).kappa)
        modes = float(np.max(np.abs(sm.mode_amplitudes - ps.truth_mode_amplitudes(self.eq, cfg.basis_size))))
        return h_px, kappa, modes


def bench_tracking(sc: Scene, repeats: int) -> str:
    rows = []
    forced = dict(converge_px=1e-6, converge_rad=1e-9)  # run exactly refine_passes passes
    configs = [(0.03, TrackingConfig(n_stations=n)) for n in (101, 201, 401)]
    configs += [(0.03, TrackingConfig(lines_per_profile=k)) for k in (1, 5)]
    configs += [(0.03, TrackingConfig(smooth_profiles=False))]
    configs += [(0.10, TrackingConfig(refine_passes=p, **forced)) for p in (1, 2, 3)]
    configs += [(0.10, TrackingConfig())]
    for step, cfg in configs:
        priors = sc.priors(cfg, step)
        res = []
        med = []
        mins = []
        cpus = []
        passes = []
        for img, prior in zip(sc.frames, priors):
            (trk, det), m, mn, c = timed(lambda: track_with_details(img, prior, sc.geo, sc.cam, cfg), repeats)
            res.append(trk)
            med.append(m)
            mins.append(mn)
            cpus.append(c)
            passes.append(det.passes)
        cl = np.mean([sc.centreline_rms(t) for t in res])
        errs = np.array([sc.shape_errors(t, ShapeConfig()) for t in res])
        rows.append([f"{100 * step:.0f} %", str(cfg.n_stations), str(cfg.refine_passes) + (
                     " (forced)" if cfg.converge_px < 1e-3 else ""), str(cfg.lines_per_profile),
                     "yes" if cfg.smooth_profiles else "no", f"{np.mean(passes):.1f}",
                     f"{1e3 * np.median(med):.2f}", f"{1e3 * np.min(mins):.2f}", f"{1e3 * np.median(cpus):.2f}",
                     f"{cl:.4f}",
                     f"{errs[:, 0].mean():.4f}", f"{errs[:, 1].mean():.4f}"])
    return table("Tracking (follow from the previous tick's track; the arch rose by 3 % (~3 px) or 10 % (~11 px))",
                 ["step", "stations", "max passes", "lines", "smooth", "passes", "median ms", "min ms", "cpu ms",
                  "centreline px", "centre h px", "curvature 1/L"], rows)


def bench_acquisition(sc: Scene, repeats: int) -> str:
    rows = []
    for cfg in (TrackingConfig(), TrackingConfig(polarity="dark"), TrackingConfig(acquire_columns=81)):
        res = []
        med = []
        for img in sc.frames:
            trk, m, _, _ = timed(lambda: track(img, None, sc.geo, sc.cam, cfg), max(3, repeats // 5))
            res.append(trk)
            med.append(m)
        rows.append([cfg.polarity, str(cfg.acquire_columns), f"{1e3 * np.median(med):.1f}",
                     f"{np.mean([sc.centreline_rms(t) for t in res]):.4f}"])
    return table("Acquisition (no prior), default scene", ["polarity", "columns", "median ms", "centreline px"], rows)


def bench_thermal(sc: Scene, repeats: int) -> str:
    rows = []
    for size in ((160, 120), (640, 480)):
        for n in (101, 201, 401):
            tcfg = TrackingConfig(n_stations=n)
            trks = [track(img, None, sc.geo, sc.cam, tcfg) for img in sc.frames]
            for label, cfg in (("default", ThermalConfig()), ("linear bg", ThermalConfig(background_model="linear")),
                               ("3 lines", ThermalConfig(lines=3))):
                if n != 201 and label != "default":
                    continue
                errs, med, mins, recon, cpus = [], [], [], [], []
                for trk, frame in zip(trks, sc.thermal[size]):
                    (smp, _), m, mn, c = timed(
                        lambda: sample_temperature(frame, trk, sc.calib[size], sc.geo, cfg, None), repeats)
                    cpus.append(c)
                    _, mr, _, _ = timed(lambda: reconstruct_kbar(smp, sc.calib[size].kbar_curve), repeats)
                    wide = smp.valid & (smp.width_px >= 2.0)
                    err = smp.temp_c - ps.bump_temperature(trk.s)
                    errs.append((ps.rms(err[wide]), float(np.max(np.abs(err[smp.valid]))), smp.registration_drift_px))
                    med.append(m)
                    mins.append(mn)
                    recon.append(mr)
                e = np.array(errs)
                rows.append([f"{size[0]} x {size[1]}", str(n), label, f"{1e3 * np.median(med):.2f}",
                             f"{1e3 * np.min(mins):.2f}", f"{1e3 * np.median(cpus):.2f}",
                             f"{1e3 * np.median(recon):.3f}", f"{e[:, 0].mean():.3f}",
                             f"{e[:, 1].max():.3f}", f"{e[:, 2].mean():.3f}"])
    return table("Thermal sampling + kbar reconstruction, default scene (bump 24 -> 48 C)",
                 ["thermal", "stations", "setting", "sample median ms", "min ms", "cpu ms", "kbar ms", "T rms K",
                  "T max K", "drift px"], rows)


def bench_heated_background(sc: Scene, repeats: int) -> str:
    """Accuracy and exclusions when the projector's light heats the background beside the
    lit part of the strip (tests/test_thermal_sampling.heated_background: 15 K at full
    light, the strip's own shadow, spread by heat in the backdrop)."""
    from test_thermal_sampling import heated_background

    rows = []
    trk = track(sc.frames[0], None, sc.geo, sc.cam)
    cal = sc.calib[(160, 120)]
    for margin, spread in ((0.25, 2.0), (0.25, 1.0), (0.5, 1.0), (0.1, 0.5), (1.0, 0.5)):
        frame = ps.render_thermal(sc.eq, ps.bump_temperature, seed=500,
                                  background_c=heated_background(trk, margin, spread))
        cells = [f"{margin:g}", f"{spread:g}"]
        for limit in (0.5, 1.0, 1e9):
            smp, _ = sample_temperature(frame, trk, cal, sc.geo, ThermalConfig(max_background_error_k=limit), None)
            err = smp.temp_c - ps.bump_temperature(trk.s)
            v = smp.valid
            cells += [f"{v.mean():.2f}", f"{ps.rms(err[v]):.2f}", f"{np.max(np.abs(err[v])):.2f}"]
        rows.append(cells)
    return table("Heated background (160 x 120): valid fraction, T rms K, T max K at max_background_error_k = "
                 "0.5 (default) | 1.0 | no check",
                 ["margin mm", "spread mm", "valid", "rms", "max", "valid", "rms", "max", "valid", "rms", "max"], rows)


def bench_shape(sc: Scene, repeats: int) -> str:
    rows = []
    trks = [track(img, None, sc.geo, sc.cam, TrackingConfig()) for img in sc.frames]
    eq15 = ps.arch("up", 0.15)
    cam15 = ps.rig(0.15).visible
    trk15 = track(ps.render_visible(ps.stations_mm(eq15), seed=400, eps=0.15), None, ps.geometry(0.15), cam15)
    configs = [ShapeConfig(basis_size=m) for m in (4, 8, 16, 32)]
    configs += [ShapeConfig(curvature_degree=d, curvature_window_L=w) for d, w in ((3, 0.1), (3, 0.06), (5, 0.1),
                                                                                      (4, 0.15), (5, 0.2))]
    for cfg in configs:
        med = []
        errs = []
        for trk in trks:
            _, m, _, _ = timed(lambda: measure_shape(trk, sc.geo, sc.cam, cfg), repeats)
            med.append(m)
            errs.append(sc.shape_errors(trk, cfg))
        e = np.array(errs)
        sm15 = measure_shape(trk15, ps.geometry(0.15), cam15, cfg)
        k15 = ps.rms(sm15.curvature_per_L - eq15.sample(trk15.s).kappa)
        rows.append([str(cfg.basis_size), str(cfg.curvature_degree), f"{cfg.curvature_window_L:g}",
                     f"{1e3 * np.median(med):.2f}", f"{e[:, 0].mean():.4f}", f"{e[:, 1].mean():.4f}", f"{k15:.4f}",
                     f"{e[:, 2].mean():.1e}"])
    return table("Shape measures (from the default track)",
                 ["basis", "degree", "window L", "median ms", "centre h px", "curvature 1/L", "curv. eps=0.15",
                  "mode amp err"], rows)


def bench_tick(sc: Scene, repeats: int) -> str:
    rows = []
    cfg = TrackingConfig()
    priors = sc.priors(cfg)
    for size in ((160, 120), (640, 480)):
        ts = []
        cpu = []
        for k in range(3 * repeats):
            i = k % 3
            c0 = time.thread_time()
            t0 = time.perf_counter()
            trk = track(sc.frames[i], priors[i], sc.geo, sc.cam, cfg)
            smp, _ = sample_temperature(sc.thermal[size][i], trk, sc.calib[size], sc.geo, ThermalConfig(), None)
            reconstruct_kbar(smp, sc.calib[size].kbar_curve)
            ts.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)
        ts = 1e3 * np.array(ts)
        cpu = 1e3 * np.array(cpu)
        rows.append([f"{size[0]} x {size[1]}", f"{np.median(ts):.2f}", f"{np.percentile(ts, 90):.2f}",
                     f"{ts.min():.2f}", f"{np.median(cpu):.2f}"])
    return table("Tick: track (follow) + sample + reconstruct, defaults",
                 ["thermal", "median ms", "p90 ms", "min ms", "cpu median ms"], rows)


def bench_session(path: str, n_ticks: int, repeats: int) -> str:
    """The pipeline's CPU time per stage on a recorded session's frames (module docstring)."""
    import json

    import labctl.pipeline as lp
    from labctl.cli import _experiment as X
    from labctl.cli.replay import _calibration
    from labctl.config import Section, parse_yaml_text
    from labctl.calibration_files import load_calibration_set
    from labctl.perception import perception_config_from_section
    from labctl.protocol import parse_protocol
    from labctl.recording.reader import SessionReader
    from labctl.replay import ReplayRig
    from labctl.strip import StripGeometry

    reader = SessionReader(path)
    protocol = parse_protocol(Section(parse_yaml_text(reader.snapshot("protocol").text), f"{path}:/config/protocol"))
    pipe_cfg = json.loads(reader.snapshot("pipeline").text)
    perception = perception_config_from_section(Section(pipe_cfg["perception"], "session"))
    geometry = StripGeometry(**pipe_cfg["geometry"])
    calibration = _calibration(reader, None, load_calibration_set)
    n = min(n_ticks, reader.n_ticks)
    rig = ReplayRig.open(reader, tuple(pipe_cfg["projector_shape"]), n)
    t_loop = np.asarray(rig.ticks["t_loop_s"], dtype=float)
    frames = []
    for k in range(n):
        rig.visible._c.k = k
        frames.append((rig.visible.latest(0.0), rig.thermal.latest(0.0)))
    masks = [reader.frame_at_tick("mask", k) for k in range(n)] if "mask" in reader.streams else [None] * n
    masks = [None if m is None else m.image for m in masks]
    import labctl.mask as lm

    stages = ("track", "shape", "sample", "reconstruct", "mask")
    # the functions each stage of Pipeline.step calls (the mask stage: its margin's scale and
    # the drawing or clearing); only the outermost timed call counts
    wrapped = [(lp, "track", "track"), (lp, "measure_shape", "shape"), (lp, "sample_temperature", "sample"),
               (lp, "reconstruct_kbar", "reconstruct"), (lp, "_px_per_mm", "mask"), (lp, "draw_mask", "mask")]
    if hasattr(lm, "MaskCanvas"):
        wrapped += [(lm.MaskCanvas, "draw", "mask"), (lm.MaskCanvas, "clear", "mask")]
    wrapped = [w for w in wrapped if hasattr(w[0], w[1])]
    originals = [(owner, attr, getattr(owner, attr)) for owner, attr, _ in wrapped]
    cpu = np.zeros((repeats, n, len(stages) + 2))  # stages, decide (the rest), total
    acc = {}
    depth = [0]

    def timed_stage(name, fn):
        def call(*a, **kw):
            depth[0] += 1
            c0 = time.thread_time()
            try:
                return fn(*a, **kw)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    acc[name] = acc.get(name, 0.0) + time.thread_time() - c0
        return call

    mismatch_ticks = mismatch_px = 0
    try:
        for (owner, attr, fn), (_, _, name) in zip(originals, wrapped):
            setattr(owner, attr, timed_stage(name, fn))
        for r in range(repeats):
            settings = pipe_cfg["settings"]  # the recorded settings, as labctl replay takes them
            pipe = X.build_pipeline(protocol, calibration, geometry, rig.projector.size_px,
                                    ambient_c=float(settings["ambient_c"]), perception=perception,
                                    exposure_offsets_s=(float(settings.get("visible_exposure_offset_s", 0.0)),
                                                        float(settings.get("thermal_exposure_offset_s", 0.0))))
            for k in range(n):
                acc.clear()
                c0 = time.thread_time()
                out = pipe.step(float(t_loop[k]), *frames[k])
                total = time.thread_time() - c0
                row = [acc.get(sname, 0.0) for sname in stages]
                cpu[r, k, :len(stages)] = row
                cpu[r, k, -2] = total - sum(row)
                cpu[r, k, -1] = total
                if r == 0:
                    lit_rec = rig.ticks["lit"][k]
                    px = 0 if masks[k] is None else int(np.count_nonzero(masks[k] != out.mask))
                    if px or not np.array_equal(lit_rec, out.lit):
                        mismatch_ticks += 1
                        mismatch_px += px
    finally:
        for owner, attr, fn in originals:
            setattr(owner, attr, fn)
        reader.close()
    per_tick = 1e3 * np.median(cpu, axis=0)  # (n, stages + 2) ms
    names = list(stages) + ["decide", "total"]
    rows = [[nm, f"{np.median(per_tick[:, i]):.3f}", f"{np.percentile(per_tick[:, i], 90):.3f}",
             f"{np.mean(per_tick[:, i]):.3f}"] for i, nm in enumerate(names)]
    title = (f"Pipeline.step on {n} ticks of {path} (CPU ms per tick, median over {repeats} repeats; "
             f"ticks whose decisions or mask differ from the recording: {mismatch_ticks}, "
             f"projector pixels differing: {mismatch_px})")
    return table(title, ["stage", "median ms", "p90 ms", "mean ms"], rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30, help="calls per timing and frame (median taken)")
    ap.add_argument("--session", help="time the whole pipeline on this recorded session (labctl sim --out)")
    ap.add_argument("--ticks", type=int, default=400, help="with --session: ticks replayed")
    args = ap.parse_args(argv)
    cv2.setNumThreads(1)
    print(f"bench/perception.py -- {machine()}")
    if args.session:
        print(bench_session(args.session, args.ticks, args.repeats), flush=True)
        return 0
    print(f"reference workload (fixed numpy loop): {reference_ms():.2f} ms before the run")
    t0 = time.perf_counter()
    sc = Scene()
    # warm caches (lookup tables, operators) before timing
    trk = track(sc.frames[0], None, sc.geo, sc.cam)
    for size in sc.thermal:
        sample_temperature(sc.thermal[size][0], trk, sc.calib[size], sc.geo)
    measure_shape(trk, sc.geo, sc.cam)
    for part in (bench_tick, bench_tracking, bench_thermal, bench_heated_background, bench_shape, bench_acquisition):
        print(part(sc, args.repeats), flush=True)
    print(f"\nreference workload after the run: {reference_ms():.2f} ms (total {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
