"""CPU time per tick of each stage of ``labctl sim``, in process, by thread CPU time.

    python bench/tick_stages.py [PROTOCOL] [--json F]

Runs ``labctl sim PROTOCOL --quiet`` in this process (the built-in protocol by default) with
each stage's entry point wrapped to add its thread CPU time (``time.thread_time``, inclusive:
a stage called inside another counts in both) and its call count; garbage collection's time
is taken from ``gc.callbacks``. Prints a table of milliseconds of CPU per tick by stage, the
loop's process CPU (all threads) and the main thread's, and the run's summary line. Any
checkout can be measured: run this file with that checkout's interpreter from its directory
(``cd /work/base && .venv/bin/python /path/to/bench/tick_stages.py``); a stage whose entry
point that checkout lacks is left out.

    python bench/tick_stages.py [PROTOCOL] --capture F.pkl [--every 10 --count 120]
    python bench/tick_stages.py --replay F.pkl [--repeats 5]

``--capture`` keeps the inputs of every ``every``-th tick (both frames, the previous track,
the thermal state, the decision) and the pipeline's calibration, geometry and settings, and
stops after ``count``. ``--replay`` runs tracking, thermal sampling and mask drawing of this
checkout on them: process CPU per call (median of the repeats). Its measured loop runs
through ``itertools.starmap``, so ``valgrind --tool=callgrind --toggle-collect=starmap_next
python bench/tick_stages.py --replay F.pkl --repeats 1 --only track`` counts the
instructions of that loop alone (independent of the machine's load).
"""

from __future__ import annotations

import argparse
import functools
import gc
import importlib
import json
import os
import sys
import time
from pathlib import Path

#: (label, module, qualified name) of each stage's entry point
STAGES = [
    ("loop (whole run)", "labctl.loop", "Loop.run"),
    ("pipeline step", "labctl.pipeline", "Pipeline.step"),
    ("  tracking", "labctl.perception.tracking", "track_with_details"),
    ("  shape", "labctl.perception.shape", "measure_shape"),
    ("  thermal sampling", "labctl.perception.thermal", "sample_temperature"),
    ("  mask draw", "labctl.mask", "MaskCanvas.draw"),
    ("visible camera latest", "sim.devices", "SimVisibleCamera.latest"),
    ("  visible render", "sim.render_visible", "VisibleRenderer.render"),
    ("thermal camera latest", "sim.devices", "SimThermalCamera.latest"),
    ("  thermal render", "sim.render_thermal", "ThermalRenderer.render"),
    ("world advance_to", "sim.world", "World.advance_to"),
    ("projector show", "sim.devices", "SimProjector.show"),
    ("stats sink", "labctl.experiment_stats", "ExperimentStats.tick"),
]

_cpu: dict[str, float] = {}
_calls: dict[str, int] = {}
_depth: dict[str, int] = {}


def _wrap(label: str, fn):
    @functools.wraps(fn)
    def timed(*args, **kwargs):
        # a recursive call counts once
        if _depth.get(label, 0):
            return fn(*args, **kwargs)
        _depth[label] = 1
        t0 = time.thread_time()
        try:
            return fn(*args, **kwargs)
        finally:
            _cpu[label] = _cpu.get(label, 0.0) + time.thread_time() - t0
            _calls[label] = _calls.get(label, 0) + 1
            _depth[label] = 0
    return timed


def _install() -> list[str]:
    import labctl.cli._experiment  # noqa: F401 - load the modules that import the entry points
    import labctl.cli.sim  # noqa: F401
    missing = []
    for label, mod_name, qual in STAGES:
        try:
            mod = importlib.import_module(mod_name)
        except ImportError:
            missing.append(label)
            continue
        owner, _, attr = qual.rpartition(".")
        holder = getattr(mod, owner) if owner else mod
        orig = getattr(holder, attr, None)
        if orig is None:
            missing.append(label)
            continue
        wrapped = _wrap(label, orig)
        setattr(holder, attr, wrapped)
        if not owner:  # a function: replace it wherever it was imported by name
            for m in list(sys.modules.values()):
                d = getattr(m, "__dict__", None)
                if d is None:
                    continue
                for k, v in list(d.items()):
                    if v is orig:
                        d[k] = wrapped
    return missing


def _capture(argv: list[str], path: str, every: int, count: int) -> None:
    """Run ``labctl sim`` keeping the pipeline inputs of every ``every``-th tick (module docstring)."""
    import pickle

    import labctl.pipeline as pipeline_mod
    from labctl.cli import main as cli_main

    step = pipeline_mod.Pipeline.step
    kept: list[dict] = []
    ticks = [0]

    class _Enough(Exception):
        pass

    def keeping(self, t_s, visible, thermal, extra_safety_bits=0):
        ticks[0] += 1
        keep = ticks[0] % every == 0 and self.state.prev_track is not None
        if keep:
            tick = dict(visible=visible, thermal=thermal, prev_track=self.state.prev_track,
                        thermal_state=self.state.thermal_state)
        out = step(self, t_s, visible, thermal, extra_safety_bits)
        if keep:
            tick["lit"] = out.lit.copy()
            kept.append(tick)
            if len(kept) == count:
                kept[0]["pipeline"] = dict(calibration=self.calibration, geometry=self.geometry,
                                           perception=self.perception, levels=self.levels,
                                           mask_value=self.mask_value, shape=self.mask.shape,
                                           margin_mm=self.protocol.control.mask_margin_mm)
                with open(path, "wb") as f:
                    pickle.dump(kept, f)
                raise _Enough
        return out

    pipeline_mod.Pipeline.step = keeping
    try:
        cli_main(argv)
    except _Enough:
        pass
    print(f"kept {len(kept)} ticks in {path}" if len(kept) == count else f"the run ended after {len(kept)} kept ticks")


def _replay(path: str, repeats: int, only: str | None) -> None:
    """Tracking, thermal sampling and mask drawing of this checkout on captured ticks."""
    import itertools
    import pickle

    import cv2
    import numpy as np

    from labctl.mask import MaskCanvas
    from labctl.perception.thermal import sample_temperature
    from labctl.perception.tracking import track_with_details, track_world_mm

    cv2.setNumThreads(1)  # as the loop runs it
    with open(path, "rb") as f:
        ticks = pickle.load(f)
    pp = ticks[0]["pipeline"]
    cal, geo, cfg = pp["calibration"], pp["geometry"], pp["perception"]
    canvas = MaskCanvas(pp["shape"], pp["mask_value"])
    for tick in ticks:
        tick["track"] = track_with_details(tick["visible"].image, tick["prev_track"], geo, cal.visible, cfg)[0]

    def run(stage: str) -> None:
        for tick in ticks:
            if stage == "track":
                track_with_details(tick["visible"].image, tick["prev_track"], geo, cal.visible, cfg)
            elif stage == "thermal":
                sample_temperature(tick["thermal"], tick["track"], cal, geo, cfg, tick["thermal_state"])
            else:
                tr = tick["track"]
                px_per_mm = float(cal.visible.px_per_mm(track_world_mm(tr, cal.visible)[tr.n // 2]))
                canvas.draw(tick["lit"], tr.xy_px, 0.5 * tr.width_px + pp["margin_mm"] * px_per_mm,
                            cal.visible_to_projector, pp["levels"])

    print(f"{os.getcwd()}: {len(ticks)} captured ticks, load {os.getloadavg()[0]:.2f}")
    for stage in ("track", "thermal", "mask"):
        if only and stage != only:
            continue
        run(stage)  # the caches (tables, windows) filled
        cpu = []
        for _ in itertools.starmap(lambda: cpu.append(_timed(run, stage)), [()] * repeats):
            pass
        print(f"{stage}: {1e3 * float(np.median(cpu)) / len(ticks):.3f} ms CPU per call (median of {repeats})")


def _timed(fn, *args) -> float:
    t0 = time.process_time()
    fn(*args)
    return time.process_time() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("protocol", nargs="?")
    ap.add_argument("--json", help="write the table (ms per tick) and the run's summary here")
    ap.add_argument("--capture", metavar="F.pkl", help="keep pipeline inputs of some ticks here instead")
    ap.add_argument("--every", type=int, default=10, help="--capture: keep every N-th tick")
    ap.add_argument("--count", type=int, default=120, help="--capture: ticks to keep")
    ap.add_argument("--replay", metavar="F.pkl", help="time the stages on captured ticks instead")
    ap.add_argument("--repeats", type=int, default=5, help="--replay: repeats")
    ap.add_argument("--only", choices=("track", "thermal", "mask"), help="--replay: one stage")
    args = ap.parse_args()
    sys.path.insert(0, os.getcwd())
    if args.replay:
        _replay(args.replay, args.repeats, args.only)
        return
    if args.capture:
        import labctl.cli._experiment  # noqa: F401
        _capture(["sim", "--quiet"] + ([args.protocol] if args.protocol else []), args.capture, args.every,
                 args.count)
        return
    missing = _install()
    gc_t = [0.0, 0, 0.0]  # seconds, collections, start

    def on_gc(phase, info):
        if phase == "start":
            gc_t[2] = time.thread_time()
        else:
            gc_t[0] += time.thread_time() - gc_t[2]
            gc_t[1] += 1
    gc.callbacks.append(on_gc)

    from labctl.cli import main as cli_main
    summary_path = Path(f"/tmp/tick_stages_{os.getpid()}.json")
    argv = ["sim", "--quiet", "--summary-json", str(summary_path)] + ([args.protocol] if args.protocol else [])
    p0 = time.process_time()
    rc = cli_main(argv)
    p1 = time.process_time()
    summary = json.loads(summary_path.read_text())
    summary_path.unlink()
    ticks = summary["ticks"]
    print(f"{os.getcwd()}: exit {rc}, {ticks} ticks, realtime {summary['realtime_factor']}x, "
          f"tick compute median {summary['tick_compute_ms']['median']:.2f} ms p99 "
          f"{summary['tick_compute_ms']['p99']:.2f} ms, load {os.getloadavg()[0]:.2f}, "
          f"snaps {[(s['direction'], s['alpha']) for s in summary['snaps']]}")
    rows = {}
    print("| stage | ms CPU per tick | calls per tick |")
    print("|---|---|---|")
    loop_proc_ms = 1e3 * summary["cpu_per_tick_over_period"] * 0.111
    print(f"| loop, process CPU (all threads) | {loop_proc_ms:.2f} | |")
    for label, _, _ in STAGES:
        if label in _cpu:
            rows[label] = 1e3 * _cpu[label] / ticks
            print(f"| {label} | {rows[label]:.3f} | {_calls[label] / ticks:.2f} |")
    rows["garbage collection"] = 1e3 * gc_t[0] / ticks
    print(f"| garbage collection ({gc_t[1]} runs) | {rows['garbage collection']:.3f} | |")
    print(f"| whole process incl. start-up / tick | {1e3 * (p1 - p0) / ticks:.2f} | |")
    if missing:
        print("not in this checkout:", ", ".join(missing))
    if args.json:
        Path(args.json).write_text(json.dumps({"ms_per_tick": rows, "summary": summary}, indent=1))


if __name__ == "__main__":
    main()
