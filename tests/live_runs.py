"""Runs of ``labctl sim`` in another process, for the tests that act on a run while it goes on
(a second writer, a report of a live session, signals, a full disk).

ROOT: the repository. ENV: the environment such a process runs in (this checkout first on
the path). :func:`long_protocol`: a protocol that outlives any test step. :func:`wait_for_ticks`:
block until a session being written holds some ticks.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

from labctl.recording import SessionReader

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}

_LONG_PROTOCOL = """
protocol: long
profiles: [{{name: rect, width: 0.7}}]
program:
  - {{hold: 0.5}}
  - {{ramp_to: 2.0, rate: 1.0}}
  - {{hold: {hold_s:g}}}
recording: {{frames: {frames}}}
"""


def long_protocol(path: Path, hold_s: float = 3600.0, frames: bool = False) -> Path:
    """Write at ``path`` (and return it) a protocol of a 0.5 s hold, a ramp to 2.0/L at 1/L per s
    and a hold of ``hold_s`` (an hour by default: it outlives the test), recording frames or not."""
    path.write_text(_LONG_PROTOCOL.format(hold_s=hold_s, frames="true" if frames else "false"))
    return path


def wait_for_ticks(path: Path, n: int, proc, timeout_s: float = 240.0) -> None:
    """Return once the session at ``path`` that process ``proc`` writes holds ``n`` ticks;
    AssertionError if ``proc`` ends or ``timeout_s`` passes first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            with SessionReader(path) as r:
                if r.n_ticks >= n:
                    return
        except Exception:  # noqa: BLE001 - the file is not yet in SWMR mode
            pass
        time.sleep(0.3)
    why = proc.stderr.read() if proc.poll() is not None and proc.stderr is not None else ""
    raise AssertionError(f"the run never recorded {n} ticks (exit {proc.poll()}) {why}")
