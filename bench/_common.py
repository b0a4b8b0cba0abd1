"""What every benchmark script shares: the machine line printed with each table, and timing.

Benchmarks run on a shared 2-core machine; the machine line records the load average so a
reader can judge the noise, and timings report the median of repeats, as process CPU time
(least disturbed by other jobs) with the wall time beside it.
"""

from __future__ import annotations

import datetime
import importlib
import os
import platform
import time
from pathlib import Path

import numpy as np


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def machine(*libraries: str) -> str:
    """Date and time, CPU, cores, Python, numpy (and the named libraries' versions), the BLAS
    thread setting and the load average."""
    versions = [f"numpy {np.__version__}"]
    for name in libraries:
        mod = importlib.import_module(name)
        version = getattr(mod, "__version__", None) or getattr(getattr(mod, "version", None), "version", "?")
        versions.append(f"{name} {version}")
        if name == "h5py":
            versions.append(f"HDF5 {mod.version.hdf5_version}")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    return (f"{datetime.datetime.now().isoformat(timespec='minutes')}, {cpu_model()}, "
            f"{len(os.sched_getaffinity(0))} cores, Python {platform.python_version()}, {', '.join(versions)}, "
            f"OPENBLAS_NUM_THREADS={blas}, load average {load}")


class Timing(float):
    """Median seconds per call of process CPU time, with the median wall time as ``.wall``."""

    wall: float

    def __new__(cls, cpu: float, wall: float) -> "Timing":
        obj = super().__new__(cls, cpu)
        obj.wall = wall
        return obj

    def us(self) -> str:
        return f"{self * 1e6:.1f} / {self.wall * 1e6:.1f}"

    def ms(self) -> str:
        return f"{self * 1e3:.2f} / {self.wall * 1e3:.2f}"


def median_time(fn, repeats: int, number: int = 1) -> Timing:
    """Median over ``repeats`` of the mean time of ``number`` calls (CPU and wall), seconds."""
    cpu, wall = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(number):
            fn()
        cpu.append((time.process_time() - c0) / number)
        wall.append((time.perf_counter() - t0) / number)
    return Timing(float(np.median(cpu)), float(np.median(wall)))
