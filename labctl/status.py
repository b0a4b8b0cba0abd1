"""The live status line and protocol progress bar of a run (sim, run, replay).

A :class:`labctl.progress.Progress` over the programme's seconds with the loop's status
beside it (tick rate, compute time, alpha, centre height, hottest station, safety state): a
tqdm bar on a terminal, one plain line every ``log_every_s`` of wall time otherwise. The
total is the programme's expected duration, "at most" when ``until:`` segments may end it
early; a run that completes ends at 100 %. Never slows the loop: it formats at most a few
times a second.
"""

from __future__ import annotations

import collections
import time
from typing import IO

import numpy as np

from labctl.progress import Progress
from labctl.safety import reasons_from_bits
from labctl.tick import TickOutput


class StatusLine:
    """Callable per tick: ``status(out, timing)``. Close it at the end of the run
    (``close(finished=False)`` when it did not complete: the bar stays where it stopped)."""

    def __init__(self, duration_s: float, *, stream: IO[str] | None = None, tty: bool | None = None,
                 refresh_s: float = 0.25, log_every_s: float = 10.0, label: str = "run",
                 at_most: bool = False):
        self.refresh_s = refresh_s
        self._compute = collections.deque(maxlen=50)
        self._walls = collections.deque(maxlen=50)
        self._last = -float("inf")
        self.bar = Progress(duration_s, label, unit="s", at_most=at_most, stream=stream, tty=tty,
                            every_s=log_every_s, refresh_s=0.0)

    @property
    def tty(self) -> bool:
        return self.bar.tty

    def rate_text(self) -> str:
        """The tick rate over the last ticks, "--" until two ticks tell it."""
        w = self._walls
        if len(w) < 2 or w[-1] <= w[0]:
            return "   -- ticks/s"
        return f"{(len(w) - 1) / (w[-1] - w[0]):5.1f} ticks/s"

    def text(self, out: TickOutput) -> str:
        if np.any(out.temp_valid):
            t_max = f"{float(np.max(out.temp_c[out.temp_valid])):5.1f} C"
        else:  # e.g. the thermal camera's flat-field correction: its frames are frozen
            t_max = "  -- C" if out.thermal_fresh else "  -- C (no fresh thermal frame)"
        safety = ",".join(reasons_from_bits(out.safety_bits)) or "ok"
        return (f"{self.rate_text()} | compute {np.median(self._compute):5.2f} ms | "
                f"alpha {out.alpha_per_L:+6.3f}/L | h {out.centre_height_L:+.4f} L | Tmax {t_max} | {safety}")

    def __call__(self, out: TickOutput, timing) -> None:
        self._compute.append(out.compute_ms)
        self._walls.append(timing.t_wall_s)
        now = time.monotonic()
        if now - self._last >= self.refresh_s:
            self._last = now
            self.bar.set(out.t_s, self.text(out))
        else:
            self.bar.n = min(round(out.t_s, 1), self.bar.total) if self.bar.total else out.t_s

    def close(self, finished: bool = True) -> None:
        self.bar.close(finished=finished)
