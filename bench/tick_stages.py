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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("protocol", nargs="?")
    ap.add_argument("--json", help="write the table (ms per tick) and the run's summary here")
    args = ap.parse_args()
    sys.path.insert(0, os.getcwd())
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
