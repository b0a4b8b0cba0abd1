"""A recording process does not grow: 1500 ticks with a fresh 1 MB projector mask each
(what `labctl sim --out` writes with frames off) in a fresh process, RSS compared after the
first 100 ticks and at the end. With c-blosc compressing through HDF5's filter, one thread, and
glibc's dynamic mmap threshold it grew ~10 MB over these ticks (~100 MB per experiment-hour:
c-blosc's per-call scratch buffers leave holes glibc's memalign never reuses); the recorder's
own compression (labctl.recording.chunks) keeps it flat. bench/recording_memory.py measures
the long run; docs/session-format.md, "Memory over a long recording"."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SOAK = r'''
import sys
from pathlib import Path
import numpy as np
from labctl.recording import SessionWriter, StreamFrame
from labctl.session import tick_fields

def rss_mb():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024

w = SessionWriter(Path(sys.argv[1]), commit_wait_s=5.0)
fields = tick_fields(201, 8, 1)
for name, shape, dt, unit, desc in fields:
    w.declare_field(name, shape, dt, unit, desc)
w.declare_stream("mask", (800, 1280), "u1", compression="blosc-lz4-bitshuffle", dedupe_counter=False)
w.start()
values = {name: np.zeros(shape, dt) for name, shape, dt, *_ in fields}
mask = np.zeros((800, 1280), np.uint8)
mask[300:400, 100:1100] = 255
for i in range(1500):
    w.append_tick(values, {"mask": StreamFrame(mask.copy(), 0.111 * i, i)})
    if i == 100:
        early = rss_mb()
late = rss_mb()
w.close("completed")
print(early, late)
'''


def test_recording_a_mask_per_tick_does_not_grow_the_process(tmp_path):
    proc = subprocess.run([sys.executable, "-c", SOAK, str(tmp_path / "soak.h5")], cwd=ROOT, capture_output=True,
                          text=True, timeout=900, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    early, late = map(float, proc.stdout.split())
    assert late - early < 4.0, f"RSS {early:.1f} MB after 100 ticks, {late:.1f} MB after 1500"
