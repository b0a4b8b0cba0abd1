"""Progress of report rendering on stderr: a tqdm bar on a terminal, plain lines otherwise."""

from __future__ import annotations

import sys
import time
from typing import IO


class Progress:
    """Counts ``total`` steps of one phase ("figures", "movie").

    On a terminal (``tty`` None: ask the stream) a tqdm bar; otherwise one plain line at the
    start, at most every ``every_s`` seconds of wall time, and at the end, so logs stay readable.
    ``stream`` None: sys.stderr. ``enabled`` False: silent.
    """

    def __init__(self, total: int, desc: str, *, stream: IO[str] | None = None, tty: bool | None = None,
                 every_s: float = 5.0, enabled: bool = True, unit: str = "step"):
        self.total = max(0, int(total))
        self.desc = desc
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(self.stream.isatty()) if tty is None and hasattr(self.stream, "isatty") else bool(tty)
        self.every_s = every_s
        self.n = 0
        self._bar = None
        self._last = time.monotonic()
        self._t0 = self._last
        if not enabled:
            return
        if self.tty:
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, file=self.stream, leave=True,
                             dynamic_ncols=True)
        else:
            print(f"report: {desc}: 0/{self.total}", file=self.stream, flush=True)

    def update(self, n: int = 1, what: str = "") -> None:
        self.n += n
        if not self.enabled:
            return
        if self._bar is not None:
            if what:
                self._bar.set_postfix_str(what, refresh=False)
            self._bar.update(n)
            return
        now = time.monotonic()
        if now - self._last >= self.every_s and self.n < self.total:
            self._last = now
            extra = f" ({what})" if what else ""
            print(f"report: {self.desc}: {self.n}/{self.total}{extra}", file=self.stream, flush=True)

    def close(self) -> None:
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.close()
            self._bar = None
        else:
            print(f"report: {self.desc}: {self.n}/{self.total} done in {time.monotonic() - self._t0:.1f} s",
                  file=self.stream, flush=True)
        self.enabled = False

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
