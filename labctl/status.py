"""The live status line and protocol progress bar of a run.

On a terminal: a tqdm progress bar over the protocol's duration with the status in its
postfix (tick rate, compute time, alpha, centre height, hottest station, safety state). Not
on a terminal (CI, logs): one plain line every ``log_every_s`` of wall time, so logs stay
readable. Never slows the loop: it formats at most a few times a second.
"""

from __future__ import annotations

import collections
import sys
import time
from typing import IO

import numpy as np

from labctl.tick import TickOutput
from labctl.safety import reasons_from_bits


class StatusLine:
    """Callable per tick: ``status(out, timing)``. Close it at the end of the run."""

    def __init__(self, duration_s: float, *, stream: IO[str] | None = None, tty: bool | None = None,
                 refresh_s: float = 0.25, log_every_s: float = 10.0, label: str = "run"):
        self.stream = stream or sys.stderr
        self.tty = self.stream.isatty() if tty is None else tty
        self.refresh_s = refresh_s
        self.log_every_s = log_every_s
        self.duration_s = duration_s
        self._compute = collections.deque(maxlen=50)
        self._walls = collections.deque(maxlen=50)
        self._last_draw = 0.0
        self._bar = None
        if self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=round(duration_s, 1), unit="s", desc=label, file=self.stream,
                             bar_format="{desc} {percentage:3.0f}%|{bar:20}| {n:.1f}/{total:.1f} s [{elapsed}<{remaining}] {postfix}")

    def text(self, out: TickOutput) -> str:
        rate = (len(self._walls) - 1) / (self._walls[-1] - self._walls[0]) if len(self._walls) > 1 and \
            self._walls[-1] > self._walls[0] else float("nan")
        t_max = float(np.max(out.temp_c[out.temp_valid])) if np.any(out.temp_valid) else float("nan")
        safety = ",".join(reasons_from_bits(out.safety_bits)) or "ok"
        return (f"t {out.t_s:7.1f} s | {rate:5.1f} ticks/s | compute {np.median(self._compute):5.2f} ms | "
                f"alpha {out.alpha_per_L:+6.3f}/L | h {out.centre_height_L:+.4f} L | Tmax {t_max:5.1f} C | {safety}")

    def __call__(self, out: TickOutput, timing) -> None:
        self._compute.append(out.compute_ms)
        self._walls.append(timing.t_wall_s)
        now = time.monotonic()
        if self._bar is not None:
            if now - self._last_draw >= self.refresh_s:
                self._last_draw = now
                self._bar.n = min(round(out.t_s, 1), self._bar.total)
                self._bar.set_postfix_str(self.text(out).split(" | ", 1)[1], refresh=True)
        elif now - self._last_draw >= self.log_every_s:
            self._last_draw = now
            pct = 100.0 * out.t_s / self.duration_s if self.duration_s > 0 else 100.0
            print(f"[{pct:5.1f}%] {self.text(out)}", file=self.stream, flush=True)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
