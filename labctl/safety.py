"""Safety interlocks, evaluated every tick, and the independent watchdog.

:func:`evaluate` is pure: it looks at this tick's measurements and the interlock state and
says whether the projector must be dark this tick and whether the run must stop. Interlocks
that clear by themselves (a flat-field-correction freeze, a brief tracking loss) keep the
projector dark only while they last; over-temperature latches until the hottest station is
``rearm_k`` below the limit; a device error, a stalled loop or the run-time limit abort the run.

Reasons are bits of one integer so each tick's safety state records as a single number.

Through an announced flat-field correction
------------------------------------------
A thermal camera freezes its video for 1-3 s at each flat-field correction (HARDWARE.md),
announced ~2 s ahead. On such a freeze (``ffc_hold``: the pipeline has checked that the last
fresh frame announced it and that the freeze is within its stated longest duration) the
thermal-stale interlock does not trip while a conservative prediction
(:func:`predicted_temperatures`: every station's last measured temperature plus its lit time
since that measurement times an upper bound on the heating rate, no cooling) stays within
``max_temp_c``; once it does not, thermal-stale trips as for any frozen frame (dark; a
prediction does not latch over-temperature). So over-temperature stays impossible while
nothing is measured.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

REASONS = {
    "over-temperature": 1,
    "tracking-lost": 2,
    "visible-stale": 4,
    "thermal-stale": 8,
    "device-error": 16,
    "watchdog": 32,
    "on-time": 64,
    "run-time": 128,
    "interrupted": 256,
}
ABORTING = ("device-error", "watchdog", "run-time", "interrupted")
_ABORTING_BITS = sum(REASONS[r] for r in ABORTING)


def reasons_from_bits(bits: int) -> tuple[str, ...]:
    return tuple(name for name, bit in REASONS.items() if bits & bit)


@dataclass(frozen=True)
class SafetyLimits:
    """Interlock thresholds.

    max_temp_c: hottest allowed station, C. rearm_k: over-temperature clears this far below.
    max_on_time_s: longest continuous illumination of any station, s.
    max_stale_s: a camera whose newest frame is older than this (loop time) is stale, s.
    min_track_quality: tracking quality below this counts as lost.
    max_run_s: abort after this long (inf for no limit), s.
    """

    max_temp_c: float = 85.0
    rearm_k: float = 3.0
    max_on_time_s: float = 600.0
    max_stale_s: float = 0.5
    min_track_quality: float = 0.5
    max_run_s: float = float("inf")


@dataclass
class SafetyState:
    """What the interlocks remember between ticks.

    on_since_s: (n,) loop time each station was last switched on (NaN while off).
    overtemp_latched: over-temperature has tripped and not yet re-armed.
    """

    on_since_s: np.ndarray
    overtemp_latched: bool = False

    @classmethod
    def initial(cls, n_stations: int) -> "SafetyState":
        return cls(np.full(n_stations, np.nan))


@dataclass(frozen=True)
class Verdict:
    """This tick's safety outcome. dark: projector all off. abort: stop the run.
    bits: the active reasons (see REASONS)."""

    dark: bool
    abort: bool
    bits: int

    @property
    def reasons(self) -> tuple[str, ...]:
        return reasons_from_bits(self.bits)


@dataclass(frozen=True)
class SafetyInputs:
    """One tick's measurements for the interlocks.

    t_s: loop time, s. temp_c, temp_valid: (n,) strip temperature and validity.
    track_found, track_quality: from tracking. visible_age_s, thermal_age_s: loop time since
    each camera last delivered a new frame, s. thermal_frozen: the camera reports a freeze.
    device_error: message of a device fault this tick, or None. on: (n,) controller decision.
    ffc_hold: the thermal camera is in an announced flat-field-correction freeze within its
        stated duration (module docstring): temp_c must then be the conservative prediction
        (:func:`predicted_temperatures`), and thermal-stale trips only when it exceeds
        max_temp_c.
    """

    t_s: float
    temp_c: np.ndarray
    temp_valid: np.ndarray
    track_found: bool
    track_quality: float
    visible_age_s: float
    thermal_age_s: float
    thermal_frozen: bool
    on: np.ndarray
    device_error: str | None = None
    extra_bits: int = 0
    ffc_hold: bool = False


def predicted_temperatures(temp_c: np.ndarray, lit_s: np.ndarray, heating_k_per_s: float) -> np.ndarray:
    """An upper bound on each station's temperature while nothing is measured, C (n,):
    ``temp_c`` (the last measured, C) + ``lit_s`` (each station's lit time since, s) x
    ``heating_k_per_s`` (an upper bound on the rate a lit station heats at, K/s; cooling and
    conduction from hotter neighbours within it are ignored, so the bound holds while the
    rate bound does)."""
    return np.asarray(temp_c, dtype=float) + np.asarray(lit_s, dtype=float) * float(heating_k_per_s)


def evaluate(x: SafetyInputs, state: SafetyState, limits: SafetyLimits) -> tuple[Verdict, SafetyState]:
    """The interlocks for one tick: (verdict, new state). Pure."""
    bits = x.extra_bits
    hottest = float(np.max(x.temp_c, where=x.temp_valid, initial=-np.inf))  # -inf: nothing valid
    latched = state.overtemp_latched
    if x.ffc_hold and hottest > limits.max_temp_c:
        # a prediction, not a measurement: the hold ends (dark as for any frozen frame);
        # nothing is latched that was never measured
        bits |= REASONS["thermal-stale"]
    elif hottest > limits.max_temp_c:
        latched = True
    elif latched and hottest < limits.max_temp_c - limits.rearm_k:
        latched = False
    if latched:
        bits |= REASONS["over-temperature"]
    if not x.track_found or x.track_quality < limits.min_track_quality:
        bits |= REASONS["tracking-lost"]
    if x.visible_age_s > limits.max_stale_s:
        bits |= REASONS["visible-stale"]
    if not x.ffc_hold and (x.thermal_frozen or x.thermal_age_s > limits.max_stale_s):
        bits |= REASONS["thermal-stale"]
    if x.device_error is not None:
        bits |= REASONS["device-error"]
    if x.t_s > limits.max_run_s:
        bits |= REASONS["run-time"]

    on_since = np.where(x.on, np.where(np.isnan(state.on_since_s), x.t_s, state.on_since_s), np.nan)
    if (x.t_s - on_since > limits.max_on_time_s).any():  # (NaN where off: never true there)
        bits |= REASONS["on-time"]
        on_since = np.full_like(on_since, np.nan)  # going dark resets every on-time

    abort = bool(bits & _ABORTING_BITS)
    dark = bits != 0
    if dark:
        on_since = np.full_like(on_since, np.nan)
    return Verdict(dark, abort, bits), SafetyState(on_since, latched)


class Watchdog:
    """An independent thread that turns the projector dark when the loop stops ticking.

    The loop calls :meth:`kick` every tick. If no kick arrives for ``timeout_s`` (wall
    time), the watchdog calls ``on_stall`` once (e.g. ``projector.dark``) and sets
    :attr:`fired`; the loop sees that and aborts. A virtual-clock simulation uses the
    wall-time timeout too: a stalled simulation is a stalled process.
    """

    def __init__(self, on_stall: Callable[[], None], timeout_s: float = 1.0):
        self._on_stall = on_stall
        self.timeout_s = timeout_s
        self._last = time.monotonic()
        self._stop = threading.Event()
        self.fired = threading.Event()
        self._thread = threading.Thread(target=self._run, name="labctl-watchdog", daemon=True)

    def start(self) -> "Watchdog":
        self._last = time.monotonic()
        self._thread.start()
        return self

    def kick(self) -> None:
        self._last = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _run(self) -> None:
        period = min(0.05, self.timeout_s / 4)
        while not self._stop.wait(period):
            if time.monotonic() - self._last > self.timeout_s and not self.fired.is_set():
                self.fired.set()
                try:
                    self._on_stall()
                except Exception:  # noqa: BLE001 - the watchdog must never die
                    pass

    def __enter__(self) -> "Watchdog":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
