"""Memory of a recording process over a long session: RSS against experiment time.

    python bench/recording_memory.py [N_TICKS] [REPO]     # default 16000 ticks (~30 min of experiment)

Writes, as fast as the disk takes them (faster than real time: the experiment clock is
0.111 s per tick), N ticks of the loop's session record (labctl.session.tick_fields, 201
stations) with a fresh copy of its 1280 x 800 projector mask each tick, what `labctl sim
--out` writes with recording.frames off. Prints RSS (MB) every 2000 ticks, then the growth
after warm-up (the first 4000 ticks, 444 s) in MB per experiment-hour, fitted by least
squares, and the process CPU per tick. REPO: the labctl checkout to measure (for
before/after comparisons). Results: docs/session-format.md ("Memory while recording").
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PERIOD_S = 0.111
WARM_UP_TICKS = 4000


def rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
    return float("nan")


def main() -> None:
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("n_ticks", nargs="?", type=int, default=16000, help="ticks to record (default 16000)")
    ap.add_argument("repo", nargs="?", default=str(Path(__file__).resolve().parents[1]),
                    help="checkout whose recorder is measured (default this one)")
    args = ap.parse_args()
    n, repo = args.n_ticks, args.repo
    sys.path.insert(0, repo)
    from labctl.recording import SessionWriter, StreamFrame
    from labctl.session import tick_fields

    with tempfile.TemporaryDirectory() as d:
        w = SessionWriter(Path(d) / "soak.h5", commit_wait_s=5.0)
        fields = tick_fields(201, 8, 1)
        for name, shape, dt, unit, desc in fields:
            w.declare_field(name, shape, dt, unit, desc)
        w.declare_stream("mask", (800, 1280), "u1", compression="blosc-lz4-bitshuffle", dedupe_counter=False)
        w.start()
        values = {name: np.zeros(shape, dt) for name, shape, dt, *_ in fields}
        mask = np.zeros((800, 1280), np.uint8)
        mask[300:400, 100:1100] = 255
        t0, cpu0 = time.time(), time.process_time()
        points: list[tuple[float, float]] = []
        print(f"labctl at {repo}")
        print("ticks  experiment_s  rss_mb  wall_s")
        for i in range(n + 1):
            # a fresh mask each tick, as the loop hands the recorder a copy
            w.append_tick(values, {"mask": StreamFrame(mask.copy(), PERIOD_S * i, i)})
            if i % 2000 == 0:
                rss = rss_mb()
                points.append((PERIOD_S * i, rss))
                print(f"{i:6d}  {PERIOD_S * i:10.0f}  {rss:6.1f}  {time.time() - t0:6.0f}", flush=True)
        cpu_ms = 1e3 * (time.process_time() - cpu0) / (n + 1)
        w.close("completed")
        size_mb = os.path.getsize(Path(d) / "soak.h5") / 1e6
    late = np.array([p for p in points if p[0] >= PERIOD_S * WARM_UP_TICKS])
    slope = np.polyfit(late[:, 0], late[:, 1], 1)[0] * 3600 if len(late) >= 2 else float("nan")
    print(f"growth after warm-up: {slope:+.1f} MB per experiment-hour ({len(late)} points); "
          f"CPU {cpu_ms:.2f} ms per tick; file {size_mb:.1f} MB")


if __name__ == "__main__":
    main()
