"""What the live view's server reads, and the in-process tick sink that feeds it.

:class:`ViewSource` holds the newest tick's view (one slot: newest wins, nothing queues),
the hysteresis history and the transitions, and hands the page's controls on; the server
(:mod:`labctl.live.server`) reads only it. ``labctl sim/run --live`` serve from a process
of its own that reads the loop's ticks from shared memory (:mod:`labctl.live.process`);
:class:`LiveBuffer` feeds one from the loop's own thread (tests, embedding). Either way
nothing blocks on the viewer: a slow browser reads an older tick, a vanished one is never
waited for.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from labctl.live.view import TickView, from_output
from labctl.tick import event_names

#: frames are copied for the page only while a viewer asked for one in the last this many s
VIEWER_TIMEOUT_S = 3.0
#: hysteresis history kept (ticks): 12 h at 9 Hz
HISTORY_TICKS = 400_000
#: views kept by tick, so that a page's frame requests get the tick its arrays came from
RECENT_VIEWS = 4


@dataclass
class RunInfo:
    """What the page shows of the run as a whole.

    protocol: its name. duration_s: the programme's (longest) duration, s. stations_s: (n,)
    material stations s_j. allowed: (n,) bool, outside the clamp keep-out. thresholds:
    theory's amplitudes, name -> 1/L (drawn as lines on the hysteresis plot).
    """

    protocol: str
    duration_s: float
    stations_s: np.ndarray
    allowed: np.ndarray
    thresholds: dict[str, float] = field(default_factory=dict)
    mode: str = "live"  # "live": a running loop; "recorded": a session file

    def as_json(self) -> dict:
        return {"protocol": self.protocol, "duration_s": self.duration_s, "mode": self.mode,
                "stations_s": [round(float(x), 6) for x in self.stations_s],
                "allowed": [bool(x) for x in self.allowed],
                "thresholds": {k: float(v) for k, v in self.thresholds.items() if math.isfinite(v)}}


class ViewSource:
    """What the live view's server reads (:mod:`labctl.live.server`): the newest tick's view,
    the hysteresis history, the transitions, how the run ended, and where the controls go.

    A :class:`LiveBuffer` (the loop's own process) feeds it messages through :meth:`take`:
    ("tick", TickView, history rows, transitions), ("rows", None, ...) or ("end", exit status,
    ...); :class:`labctl.live.process.SharedViewSource` (the server process of ``--live``)
    reads the loop's shared memory instead. info: the RunInfo. calibration: places the
    stations on the thermal frame. submit(name): hands a control on (the loop's
    OperatorCommands, or the queue back to it). last_viewer: an object whose ``value`` gets
    the time of the last request (frames are copied only while it is recent).
    """

    def __init__(self, info: RunInfo, calibration, submit, last_viewer):
        self.info = info
        self.calibration = calibration
        self._submit = submit
        self._last_viewer = last_viewer
        self._lock = threading.Lock()
        self._latest: TickView | None = None
        # the newest few views by tick (a page asks for a tick's frames after its arrays)
        self._recent: dict[int, TickView] = {}
        self._history = np.full((HISTORY_TICKS, 4), np.nan)  # t_s, alpha, alpha measured, centre height
        self._n = 0
        self.transitions: list[dict] = []
        self.finished = False
        self.exit_status: str | None = None
        self.paused = False

    def take(self, message) -> None:
        kind, payload, rows, transitions = message
        with self._lock:
            m = min(len(rows), HISTORY_TICKS - self._n)
            if m > 0:
                self._history[self._n:self._n + m] = rows[:m]
                self._n += m
            self.transitions = list(transitions)
            if kind == "tick":
                self._keep(payload)
            elif kind == "end":
                self.finished, self.exit_status = True, payload

    def _keep(self, view: TickView) -> None:
        """(under the lock) view is the newest."""
        self._latest = view
        self._recent[view.tick] = view
        while len(self._recent) > RECENT_VIEWS:
            self._recent.pop(next(iter(self._recent)))

    def touch(self) -> None:
        """A viewer asked for something: frames are copied for it from the next tick on."""
        self._last_viewer.value = time.monotonic()

    async def fresh(self) -> None:
        """Before answering for the newest tick: nothing to wait for here (see SharedViewSource)."""

    def latest(self) -> TickView | None:
        with self._lock:
            return self._latest

    def tick_at(self, k: int | None) -> TickView | None:
        """Tick k if it is among the newest few views, else the newest (a running loop keeps
        no other)."""
        with self._lock:
            return self._recent.get(k, self._latest) if k is not None else self._latest

    def history(self, since: int = 0) -> np.ndarray:
        """(m, 4) rows (t_s, alpha, alpha measured, centre height) from tick ``since`` on."""
        with self._lock:
            return self._history[max(0, since):self._n].copy()

    def n_ticks(self) -> int:
        return self._n

    @property
    def controllable(self) -> bool:
        return not self.finished

    def control(self, name: str) -> None:
        """Hand an operator command on (ValueError for an unknown one)."""
        self._submit(name)
        if name in ("pause", "resume"):
            self.paused = name == "pause"


class _Clock:
    value = -math.inf


class LiveBuffer(ViewSource):
    """The live view's source in the loop's own process: a tick sink feeding itself.

    info: the RunInfo. commands: the loop's OperatorCommands. calibration, frames_dropped: as
    :class:`labctl.live.process.LiveProcess`. (``labctl sim/run --live`` serve from a process
    of their own; this is the in-process form, for tests and embedding.)
    """

    def __init__(self, info: RunInfo, commands, calibration=None, frames_dropped=None):
        super().__init__(info, calibration, lambda name: commands.submit(name, who="operator (live view)"), _Clock())
        self.commands = commands
        self._frames_dropped = frames_dropped or (lambda: None)
        self._all_transitions: list[dict] = []
        self.late_ticks = 0

    def viewer_active(self) -> bool:
        return time.monotonic() - self._last_viewer.value < VIEWER_TIMEOUT_S

    def tick(self, k: int, out, timing, visible, thermal) -> None:
        view = from_output(k, out, timing, visible, thermal, self.viewer_active())
        self.late_ticks += int(bool(getattr(timing, "late", False)))
        for name in event_names(out.events):
            self._all_transitions.append({"t_s": round(out.t_s, 3), "alpha_per_L": round(out.alpha_per_L, 4),
                                          "event": name})
        view.extra = {"late_ticks": self.late_ticks, "frames_dropped": self._frames_dropped()}
        row = [(out.t_s, out.alpha_per_L, out.alpha_measured_per_L, out.centre_height_L)]
        self.take(("tick", view, row, self._all_transitions[-20:]))

    def close(self, exit_status: str) -> None:
        """The run ended (the page says how)."""
        self.take(("end", exit_status, [], self._all_transitions[-20:]))
