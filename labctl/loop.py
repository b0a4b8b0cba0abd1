"""The control loop: acquire, run the pipeline, drive the projector, record, report.

One tick, in DESIGN.md's order: take the latest visible and thermal frames (never a queue of
stale ones), run the pure :class:`~labctl.pipeline.Pipeline` (track, sample, reconstruct,
decide, mask), show the mask (or go dark when an interlock says so), record the tick and
update the status line; then wait for the next deadline on the rig's clock. On hardware the
clock is the wall clock and the period a deadline; in simulation a virtual clock that runs as
fast as the machine allows.

However the run ends (programme finished, an aborting interlock, SIGINT/SIGTERM, an
exception), the projector is made dark first, then the recording is closed with the exit
status ``completed``, ``aborted`` or ``failed``. An independent watchdog thread darkens the
projector if the loop stalls.
"""

from __future__ import annotations

import dataclasses
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from labctl.clock import Clock
from labctl.devices import Projector, ThermalCamera, VisibleCamera
from labctl.errors import DeviceError
from labctl.experiment_stats import ExperimentStats
from labctl.pipeline import Pipeline
from labctl.tick import TickOutput
from labctl.safety import REASONS, Watchdog, reasons_from_bits


@dataclass
class Rig:
    """The three devices and the clock the loop drives, plus how to release them.

    name: as the rig file says. close: releases everything (called once, after dark()).
    info: descriptive facts for the session record (backend, scene, model choices, ...).
    """

    name: str
    visible: VisibleCamera
    thermal: ThermalCamera
    projector: Projector
    clock: Clock
    close: Callable[[], None] = lambda: None
    info: dict[str, Any] = field(default_factory=dict)


class TickSink(Protocol):
    """Where ticks go besides the projector (the session recorder, a test's list)."""

    def tick(self, k: int, out: TickOutput, timing: "TickTiming", visible, thermal) -> None: ...


@dataclass(frozen=True)
class TickTiming:
    """Loop-side timing of one tick.

    t_loop_s: loop clock at the start of the tick, s since the run began.
    t_wall_s: wall clock (time.monotonic) at the start of the tick, s.
    acquire_ms, compute_ms, show_ms: time spent getting frames, in the pipeline, and showing.
    late: the tick ended after its deadline (hardware) / its compute exceeded the period.
    """

    t_loop_s: float
    t_wall_s: float
    acquire_ms: float
    compute_ms: float
    show_ms: float
    late: bool


@dataclass
class RunResult:
    """How a run ended, how the loop kept time, and what the experiment measured (``stats``,
    the :class:`~labctl.experiment_stats.ExperimentStats` sink the loop fed); ``labctl sim
    --summary-json`` writes :meth:`summary`."""

    exit_status: str
    message: str
    ticks: int
    duration_s: float
    wall_s: float
    compute_ms: list[float]
    late_ticks: int
    unused_visible: int
    unused_thermal: int
    safety_ticks: dict[str, int]
    stats: ExperimentStats
    dark_ticks: int = 0  # ticks an interlock held the projector dark
    cpu_s: float = 0.0  # process CPU time of the run (all threads), s
    period_s: float = 0.111

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else math.inf

    @property
    def snaps(self) -> list[tuple[float, float, str, float]]:
        """(t_s, programme alpha 1/L, direction, measured alpha 1/L) of each snap."""
        return [s.as_tuple() for s in self.stats.snaps]

    @property
    def tracking_error_kbar_rms(self) -> float:
        return self.stats.tracking_error_kbar_rms

    def summary(self) -> dict[str, Any]:
        comp = np.asarray(self.compute_ms) if self.compute_ms else np.zeros(1)
        return {
            "exit_status": self.exit_status,
            "message": self.message,
            "ticks": self.ticks,
            "duration_s": round(self.duration_s, 6),
            "wall_s": round(self.wall_s, 3),
            "realtime_factor": round(self.realtime_factor, 3) if math.isfinite(self.realtime_factor) else None,
            # machine-load-independent: process CPU per tick over the tick period (< 1 keeps up)
            "cpu_per_tick_over_period": round(self.cpu_s / self.ticks / self.period_s, 4) if self.ticks else None,
            "tick_compute_ms": {"median": round(float(np.median(comp)), 4),
                                "p99": round(float(np.percentile(comp, 99)), 4)},
            "late_ticks": self.late_ticks,
            "dark_ticks": self.dark_ticks,
            "unused_frames": {"visible": self.unused_visible, "thermal": self.unused_thermal},
            "tracking_error_kbar_rms": None if math.isnan(self.tracking_error_kbar_rms)
            else round(self.tracking_error_kbar_rms, 6),
            "snaps": [{"t_s": round(t, 4), "alpha": round(a, 6), "direction": d,
                       "alpha_measured": None if math.isnan(am) else round(am, 6),
                       "lag_per_L": None if math.isnan(am) else round(a - am, 6)} for t, a, d, am in self.snaps],
            "transitions": [{"t_s": round(r.t_s, 4), "alpha": round(r.alpha_per_L, 6), "direction": r.direction,
                             "kind": r.kind,
                             "alpha_measured": None if math.isnan(r.alpha_measured_per_L)
                             else round(r.alpha_measured_per_L, 6)} for r in self.stats.transitions],
            "final_state": {1: "up", -1: "down"}.get(self.stats.final_state),
            "safety_ticks": dict(self.safety_ticks),
        }


class StopRequest:
    """Set by SIGINT/SIGTERM (or a caller) to end the run as ``aborted`` at the next tick."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = ""
        #: a second SIGINT came: the run is to end at once, and the command with "interrupted"
        self.hard = False
        #: the run is ending (the loop has returned or raised): signals are only noted, so
        #: nothing interrupts darkening the projector and closing the recording
        self.ending = False

    def set(self, reason: str) -> None:
        self.reason = reason
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


class OperatorCommands:
    """The one path by which an operator (the terminal, the live view, a script) steers a
    running loop: ``pause`` (hold the programme where it is; control goes on), ``resume``, and
    ``stop`` (end the run as ``aborted``, projector dark). Commands are queued from any thread
    and taken by the loop at the start of its next tick, in order; none can light anything.
    """

    NAMES = ("pause", "resume", "stop")

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._pending: list[tuple[str, str]] = []

    def submit(self, name: str, who: str = "operator") -> None:
        """Queue a command (ValueError for an unknown name)."""
        if name not in self.NAMES:
            raise ValueError(f"unknown command {name!r}: expected one of {', '.join(self.NAMES)}")
        with self._lock:
            self._pending.append((name, who))

    def take(self) -> list[tuple[str, str]]:
        """The commands queued since the last call, (name, who) in order."""
        with self._lock:
            pending, self._pending = self._pending, []
        return pending


class Loop:
    """Runs a :class:`Pipeline` on a :class:`Rig` until the programme ends or something stops it.

    period_s: tick period (111 ms: the thermal camera's rate). frame_timeout_s: how long to
    wait for a frame before that counts as a device error. watchdog_timeout_s: wall time
    without a tick, from the end of the first tick on, before the watchdog darkens the
    projector. sinks: receive every tick.
    status: called with each tick's output and timing (the live status line). commands: the
    operator's pause / resume / stop, taken at the start of each tick. max_dark_fraction: a
    programme that finished with the interlocks holding the projector dark for more than
    this share of its ticks did not run the experiment it describes: it ends ``failed``.
    station_light: hand the projector each tick's lit stations
    (``projector.show_station_light(pipeline.station_light(out))``, a simulated projector for a
    scene that renders no frames) instead of the mask image.
    """

    def __init__(self, rig: Rig, pipeline: Pipeline, *, period_s: float = 0.111, frame_timeout_s: float = 0.5,
                 watchdog_timeout_s: float = 2.0, sinks: tuple[TickSink, ...] = (),
                 status: Callable[[TickOutput, TickTiming], None] | None = None,
                 stop: StopRequest | None = None, commands: OperatorCommands | None = None,
                 max_dark_fraction: float = 0.25, station_light: bool = False):
        self.rig = rig
        self.pipeline = pipeline
        self.period_s = period_s
        self.frame_timeout_s = frame_timeout_s
        self.watchdog_timeout_s = watchdog_timeout_s
        self.sinks = sinks
        self.status = status
        self.stop = stop or StopRequest()
        self.commands = commands or OperatorCommands()
        self.max_dark_fraction = max_dark_fraction
        self.station_light = station_light
        #: (loop time s, command, who) of every operator command taken
        self.command_log: list[tuple[float, str, str]] = []

    def run(self) -> RunResult:
        """Run to the end; the projector is dark when this returns or raises."""
        rig, clock = self.rig, self.rig.clock
        projector = rig.projector
        stats = ExperimentStats(self.pipeline.allowed)
        sinks = (stats, *self.sinks)
        result = RunResult("failed", "", 0, 0.0, 0.0, [], 0, 0, 0, {}, stats)
        counts = {name: 0 for name in REASONS}
        wall0 = time.monotonic()
        cpu0 = time.process_time()
        t_start = clock.now_s()
        watchdog = Watchdog(projector.dark, timeout_s=self.watchdog_timeout_s)
        k = 0
        last = None  # (output, timing, frames) of the last tick the sinks were given
        try:
            projector.dark()
            while True:
                deadline = t_start + k * self.period_s
                clock.sleep_until(deadline)
                t_wall = time.monotonic()
                t_loop = clock.now_s() - t_start
                start_lateness_s = t_loop - (deadline - t_start)
                self._take_commands(t_loop)
                extra = 0
                if watchdog.fired.is_set():
                    extra |= REASONS["watchdog"]
                if self.stop.is_set():
                    extra |= REASONS["interrupted"]
                a0 = time.perf_counter()
                try:
                    vis = rig.visible.latest(self.frame_timeout_s)
                    th = rig.thermal.latest(self.frame_timeout_s)
                except DeviceError as exc:
                    projector.dark()
                    result.exit_status, result.message = "failed", f"device error: {exc}"
                    if last is not None:
                        self._record_final_dark(sinks, k, last, t_loop, REASONS["device-error"])
                    break
                a1 = time.perf_counter()
                out = self.pipeline.step(t_loop, vis, th, extra_safety_bits=extra)
                a2 = time.perf_counter()
                try:
                    if out.dark:
                        projector.dark()
                    elif self.station_light:
                        projector.show_station_light(self.pipeline.station_light(out), timeout_s=self.frame_timeout_s)
                    else:
                        projector.show(out.mask, timeout_s=self.frame_timeout_s)
                except DeviceError as exc:
                    projector.dark()
                    result.exit_status, result.message = "failed", f"device error: {exc}"
                    timing = TickTiming(t_loop, t_wall, 1e3 * (a1 - a0), 1e3 * (a2 - a1), 0.0, False)
                    self._record_final_dark(sinks, k, (out, timing, vis, th), t_loop, REASONS["device-error"])
                    break
                a3 = time.perf_counter()
                # armed once the first tick is done: nothing is lit before it, and the first
                # tick's acquisition (a whole-frame search) may take seconds on a loaded machine
                if k == 0:
                    watchdog.start()
                else:
                    watchdog.kick()
                compute_ms = 1e3 * (a2 - a1)
                # late: the tick's own work (pipeline and projector; getting the latest frames is
                # near-instant on the rig, and in simulation is the world's cost, not ours) ended
                # past the next deadline
                late = start_lateness_s + (a3 - a1) > self.period_s
                timing = TickTiming(t_loop, t_wall, 1e3 * (a1 - a0), compute_ms, 1e3 * (a3 - a2), late)
                result.compute_ms.append(out.compute_ms)
                result.late_ticks += int(late)
                result.dark_ticks += int(out.dark)
                for name in reasons_from_bits(out.safety_bits):
                    counts[name] += 1
                for sink in sinks:
                    sink.tick(k, out, timing, vis, th)
                last = (out, timing, vis, th)
                if self.status is not None:
                    self.status(out, timing)
                k += 1
                result.ticks = k
                result.duration_s = t_loop
                if out.abort:
                    projector.dark()
                    reasons = ", ".join(r for r in reasons_from_bits(out.safety_bits))
                    if out.safety_bits & REASONS["interrupted"]:
                        result.exit_status, result.message = "aborted", self.stop.reason or "interrupted"
                    else:
                        result.exit_status, result.message = "failed", f"safety abort: {reasons}"
                    break
                if self.pipeline.finished:
                    result.exit_status, result.message = "completed", "programme finished"
                    share = result.dark_ticks / result.ticks
                    if share > self.max_dark_fraction:
                        reasons = ", ".join(f"{name} {n}" for name, n in counts.items() if n)
                        result.exit_status = "failed"
                        result.message = (f"programme finished, but the projector was held dark in {result.dark_ticks} "
                                          f"of {result.ticks} ticks ({100 * share:.0f} % > "
                                          f"{100 * self.max_dark_fraction:.0f} %; ticks per reason: {reasons})")
                    break
        except BaseException as exc:
            self.stop.ending = True
            projector.dark()
            # a second SIGINT raised inside a compiled kernel comes out as that kernel's SystemError
            interrupted = isinstance(exc, KeyboardInterrupt) or self.stop.hard
            result.exit_status = "aborted" if interrupted else "failed"
            if interrupted:
                result.message = ("interrupted at once (a second SIGINT)" if self.stop.hard
                                  else "interrupted (KeyboardInterrupt)")
            else:
                result.message = f"{type(exc).__name__}: {exc}"
            if interrupted and last is not None and not last[0].dark:
                # (a replay's end of recording is an exception too: only an interrupt is recorded)
                self._record_final_dark(sinks, result.ticks, last, clock.now_s() - t_start, REASONS["interrupted"])
            if interrupted and not isinstance(exc, KeyboardInterrupt):
                raise KeyboardInterrupt from exc
            raise
        finally:
            self.stop.ending = True
            projector.dark()
            watchdog.stop()
            result.wall_s = time.monotonic() - wall0
            result.cpu_s = time.process_time() - cpu0
            result.period_s = self.period_s
            result.safety_ticks = {k_: v for k_, v in counts.items() if v}
            result.unused_visible = int(getattr(rig.visible, "unused_frames", 0))
            result.unused_thermal = int(getattr(rig.thermal, "unused_frames", 0))
            self.result = result
        return result

    @staticmethod
    def _record_final_dark(sinks, k: int, last, t_loop_s: float, bits: int) -> None:
        """Give the sinks a last tick k that says what the projector is now: dark, nothing lit,
        ``bits`` among the interlock reasons (a run that ends by a device error or an interrupt
        would otherwise leave a lit last tick in the record). Best effort: a sink failing here
        must not hide the error that ended the run."""
        out, timing, vis, th = last
        final = dataclasses.replace(out, t_s=t_loop_s, lit=np.zeros_like(out.lit), dark=True, abort=True,
                                    safety_bits=out.safety_bits | bits, events=0,
                                    mask=None if out.mask is None else np.zeros_like(out.mask),
                                    stage_ms={})
        timing = dataclasses.replace(timing, t_loop_s=t_loop_s)
        for sink in sinks:
            try:
                sink.tick(k, final, timing, vis, th)
            except Exception:  # noqa: BLE001 - the run is ending on another error
                pass

    def _take_commands(self, t_loop_s: float) -> None:
        for name, who in self.commands.take():
            self.command_log.append((t_loop_s, name, who))
            if name == "pause":
                self.pipeline.pause()
            elif name == "resume":
                self.pipeline.resume()
            else:
                self.stop.set(f"stopped by the {who}")


def install_signal_handlers(stop: StopRequest) -> Callable[[], None]:
    """SIGINT/SIGTERM end the run as ``aborted`` at the next tick; returns a function that
    restores the previous handlers. A second SIGINT sets ``stop.hard`` and, while the loop
    runs, raises KeyboardInterrupt at once (once: a third one is only noted), which the loop
    ends on (projector dark, the final dark tick recorded); once ``stop.ending`` is set it
    raises nothing."""
    previous = {}

    def handler(signum, frame):
        if stop.is_set() and signum == signal.SIGINT:
            raise_now = not stop.hard and not stop.ending
            stop.hard = True
            if raise_now:
                raise KeyboardInterrupt
            return
        stop.set(f"stopped by {signal.Signals(signum).name}")

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, handler)
        except ValueError:  # not the main thread
            pass

    def restore() -> None:
        for sig, h in previous.items():
            signal.signal(sig, h)

    return restore
