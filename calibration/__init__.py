"""Calibration procedures: drive a rig (real or simulated) and write the calibration files the
loop loads (labctl.calibration_files). Reference: docs/calibration.md.

Modules: :mod:`~calibration.patterns` (dot grids), :mod:`~calibration.detect` (sub-pixel
dots, grid matching), :mod:`~calibration.fit` (robust homographies and plane cameras), the
procedures :mod:`~calibration.projector` (visible camera and projector),
:mod:`~calibration.thermal`, :mod:`~calibration.kbar_curve`, :mod:`~calibration.latency`,
the run-start :mod:`~calibration.drift` check, and :mod:`~calibration.sim_targets` (the
simulated calibration targets).

This module holds what every procedure shares: a :class:`Bench` (the three devices and the
clock, with frame acquisition that never uses a frame exposed before the projector showed
what it is asked to measure) and the :class:`Targets` a procedure asks for ("card": the dot
card in the strip's plane; "cantilever": the strip clamped at one end; "run": the rig as a
run uses it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from labctl.clock import Clock
from labctl.devices import Projector, ThermalCamera, VisibleCamera
from labctl.errors import DeviceTimeout
from labctl.frames import FfcState, ThermalFrame, VisibleFrame

__all__ = ["Bench", "Targets", "OperatorTargets", "TARGETS", "Progress", "quiet"]

TARGETS = ("card", "cantilever", "run")

Progress = Callable[[str], None]


def quiet(_message: str) -> None:
    """A progress callback that says nothing."""


def mean_image(images: list[np.ndarray]) -> np.ndarray:
    """(H, W) float32 mean of equal-shape images, summed in float64."""
    acc = np.zeros(images[0].shape, dtype=np.float64)
    for image in images:
        acc += image
    return (acc / len(images)).astype(np.float32)


@dataclass
class Bench:
    """The devices a procedure drives.

    visible, thermal, projector: labctl device protocols. clock: the rig's clock (virtual in
    simulation). rig: the rig's name (written into every calibration file).
    timeout_s: device call timeout. poll_s: how often to ask a camera for a new frame.
    settle_s: how long after ``show`` an image is taken to be on when the projector gives no
    flip timestamp (fbdev).
    """

    visible: VisibleCamera
    thermal: ThermalCamera
    projector: Projector
    clock: Clock
    rig: str
    timeout_s: float = 3.0
    poll_s: float = 0.002
    settle_s: float = 0.1
    _interval: dict = field(default_factory=dict, repr=False)

    # -- the projector -----------------------------------------------------------------------
    def show(self, image: np.ndarray) -> float:
        """Show ``image`` ((H, W) uint8/bool); returns the time from which it is on the DMD."""
        shown = self.projector.show(image, self.timeout_s)
        t = shown.t_flip_s
        if not math.isfinite(t):
            t = self.clock.now_s() + self.settle_s
        return float(t)

    def blank(self) -> float:
        """Show an all-dark image (timestamped, unlike ``dark()``); returns when it is on."""
        w, h = self.projector.size_px
        return self.show(np.zeros((h, w), dtype=np.uint8))

    def wait(self, duration_s: float) -> float:
        """Let ``duration_s`` pass on the rig's clock; returns the new time."""
        t = self.clock.now_s() + max(0.0, float(duration_s))
        self.clock.sleep_until(t)
        return t

    # -- frames -------------------------------------------------------------------------------
    def _frames(self, camera, key: str, n: int, after_s: float, usable: Callable[[object], bool]) -> list:
        clock = self.clock
        out: list = []
        last_counter = None
        last_t = None
        deadline = max(clock.now_s(), after_s) + self.timeout_s * (n + 1)
        # No frame that started before after_s is usable, and (simulated devices render on
        # demand) asking for one costs a rendering: wait until the first usable one can exist.
        interval = self._interval.get(key)
        first = after_s + (0.5 * interval if interval is not None else 0.0)
        if first > clock.now_s():
            clock.sleep_until(first)
        while len(out) < n:
            frame = camera.latest(self.timeout_s)
            new = frame.counter != last_counter and (last_t is None or frame.t_device_s > last_t)
            if new:
                if last_t is not None and frame.t_device_s > last_t:
                    self._interval[key] = frame.t_device_s - last_t
                last_counter, last_t = frame.counter, frame.t_device_s
                if frame.t_device_s >= after_s and usable(frame):
                    out.append(frame)
                    if len(out) == n:
                        break
            now = clock.now_s()
            if now > deadline:
                raise DeviceTimeout(key, f"no {n} usable frame(s) after t = {after_s:.3f} s within "
                                         f"{self.timeout_s * (n + 1):g} s (got {len(out)})")
            step = self.poll_s
            interval = self._interval.get(key)
            if new and interval is not None:
                step = max(step, 0.75 * interval)  # the next frame cannot come much sooner
            clock.sleep_until(now + step)
        return out

    def visible_frames(self, n: int, after_s: float) -> list[VisibleFrame]:
        """``n`` consecutive new visible frames whose exposure started at or after ``after_s``."""
        return self._frames(self.visible, "visible", n, after_s, lambda f: True)

    def thermal_frames(self, n: int, after_s: float) -> list[ThermalFrame]:
        """``n`` new live thermal frames taken at or after ``after_s`` (frozen frames and flat-field
        corrections skipped)."""
        return self._frames(self.thermal, "thermal", n, after_s,
                            lambda f: not f.frozen and f.ffc_state != FfcState.IN_PROGRESS)

    def mean_visible(self, n: int, after_s: float) -> np.ndarray:
        """(H, W) float32 mean of ``n`` visible frames (see :meth:`visible_frames`)."""
        return mean_image([f.image for f in self.visible_frames(n, after_s)])

    def mean_thermal(self, n: int, after_s: float) -> tuple[np.ndarray, ThermalFrame]:
        """((H, W) float32 mean temperature of ``n`` live thermal frames, C; the last frame)."""
        frames = self.thermal_frames(n, after_s)
        return mean_image([f.temp_c for f in frames]), frames[-1]

    def close(self) -> None:
        """Projector dark (never raises)."""
        self.projector.dark()


class Targets(Protocol):
    """What a procedure asks for: a bench with a given target in front of the devices.

    target: "card" (the printed dot card in the strip's plane), "cantilever" (the strip
    clamped at the rig's left clamp, free at the other end), "run" (the rig as a run uses it).
    """

    rig: str

    def bench(self, target: str) -> Bench: ...

    def close(self) -> None: ...


class OperatorTargets:
    """Targets on a real rig: one set of devices, and an operator who sets up each target.

    bench: the rig's devices. ask: shows the operator a message and returns once they
    confirm (default: ``input``). The projector is dark while the operator works.
    """

    _WHAT = {
        "card": "Mount the dot card in the strip's plane, against the left clamp face and the clamp line "
                "(docs/calibration.md), then press Enter.",
        "cantilever": "Clamp the strip in the left clamp only, free length as given, the rest free; "
                      "then press Enter.",
        "run": "Mount the strip for the run (both clamps), then press Enter.",
    }

    def __init__(self, bench: Bench, ask: Callable[[str], object] = input):
        self._bench = bench
        self._ask = ask
        self._current: str | None = None
        self.rig = bench.rig

    def bench(self, target: str) -> Bench:
        if target not in TARGETS:
            raise ValueError(f"unknown calibration target {target!r}; expected one of {', '.join(TARGETS)}")
        if target != self._current:
            self._bench.projector.dark()
            self._ask(self._WHAT[target])
            self._current = target
        return self._bench

    def close(self) -> None:
        self._bench.close()
