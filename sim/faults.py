"""Fault injection for the simulated rig: what the loop's safety tests make go wrong.

A :class:`FaultPlan` holds :class:`Fault` entries, each active on a window of virtual time
[at_s, until_s) (until_s None: for ever). The simulated devices (:mod:`sim.devices`) ask the
plan on every call. Kinds:

- ``error``: calls on ``device`` (visible, thermal or projector) raise
  :class:`~labctl.errors.DeviceError`, :class:`~labctl.errors.DeviceTimeout` or
  :class:`~labctl.errors.DeviceDisconnected` (``error: error | timeout | disconnected``).
  A projector's ``dark()`` never raises (safety paths call it unconditionally).
- ``stale``: a camera stops delivering new frames: ``latest`` keeps returning the last frame
  it delivered before ``at_s`` (same counter, same timestamp), as a hung stream does.
- ``frozen``: the thermal camera is stuck: new frames keep arriving with new timestamps but
  the image and the counter are those of the last live frame; ``flagged: true`` (default)
  reports FFC IN_PROGRESS and ``frozen`` as a stuck shutter would, ``flagged: false`` is a
  silent freeze that only the repeated counter reveals.
- ``occlude``: something in front of the strip in the visible camera: the world rectangle
  ``rect_mm: [x_min, x_max, y_min, y_max]`` drawn at ``level`` (fraction of full scale),
  with exact pixel coverage, over every frame in the window.
- ``blank``: tracking-hostile frames: the whole visible frame at ``level`` (0: black,
  1: saturated glare).

In a scene file (``faults:`` list)::

    faults:
      - {kind: error, device: projector, at_s: 12.0, error: timeout}
      - {kind: stale, device: visible, at_s: 5.0, until_s: 6.5}
      - {kind: frozen, device: thermal, at_s: 20.0, flagged: false}
      - {kind: occlude, device: visible, at_s: 3.0, until_s: 4.0, rect_mm: [15, 25, -2, 6], level: 0.05}

or programmatically: ``rig.faults.add(Fault("stale", "visible", at_s=5.0, until_s=6.5))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from labctl.config import Section
from labctl.errors import ConfigError, DeviceDisconnected, DeviceError, DeviceTimeout

__all__ = ["FAULT_KINDS", "Fault", "FaultPlan", "parse_faults"]

FAULT_KINDS = ("error", "stale", "frozen", "occlude", "blank")
ERRORS = ("error", "timeout", "disconnected")
_DEVICES = {
    "error": ("visible", "thermal", "projector"),
    "stale": ("visible", "thermal"),
    "frozen": ("thermal",),
    "occlude": ("visible",),
    "blank": ("visible",),
}


@dataclass(frozen=True)
class Fault:
    """One injected fault (see the module docstring).

    kind: one of FAULT_KINDS. device: "visible", "thermal" or "projector" (as allowed by the
    kind). at_s, until_s: active window in virtual seconds (until_s None: never ends).
    error: for kind "error", which exception. flagged: for kind "frozen", whether the camera
    reports the freeze. rect_mm: for "occlude", (x_min, x_max, y_min, y_max) world mm.
    level: for "occlude" / "blank", intensity as a fraction of full scale.
    """

    kind: str
    device: str
    at_s: float = 0.0
    until_s: float | None = None
    error: str = "error"
    flagged: bool = True
    rect_mm: tuple[float, float, float, float] | None = None
    level: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"Fault.kind: must be one of {', '.join(FAULT_KINDS)}, got {self.kind!r}")
        if self.device not in _DEVICES[self.kind]:
            raise ValueError(f"Fault.device: a {self.kind} fault applies to {', '.join(_DEVICES[self.kind])}, "
                             f"got {self.device!r}")
        if not (math.isfinite(self.at_s) and self.at_s >= 0):
            raise ValueError(f"Fault.at_s: must be finite and >= 0, got {self.at_s!r}")
        if self.until_s is not None and not (self.until_s > self.at_s):
            raise ValueError(f"Fault.until_s: must be after at_s ({self.at_s!r}), got {self.until_s!r}")
        if self.error not in ERRORS:
            raise ValueError(f"Fault.error: must be one of {', '.join(ERRORS)}, got {self.error!r}")
        if self.kind == "occlude":
            r = self.rect_mm
            if r is None or len(r) != 4 or not all(math.isfinite(v) for v in r) or not (r[1] > r[0] and r[3] > r[2]):
                raise ValueError(f"Fault.rect_mm: an occlude fault needs [x_min, x_max, y_min, y_max] with "
                                 f"x_max > x_min and y_max > y_min, got {r!r}")
        if not (0.0 <= self.level <= 1.0):
            raise ValueError(f"Fault.level: must be within 0 .. 1 of full scale, got {self.level!r}")

    def active(self, t_s: float) -> bool:
        return self.at_s <= t_s and (self.until_s is None or t_s < self.until_s)

    def exception(self) -> DeviceError:
        msg = f"injected {self.error} fault (active from t = {self.at_s:g} s)"
        cls = {"error": DeviceError, "timeout": DeviceTimeout, "disconnected": DeviceDisconnected}[self.error]
        return cls(self.device, msg)


class FaultPlan:
    """The faults of one simulated rig; devices query it with the current virtual time."""

    def __init__(self, faults=()):
        self._faults: list[Fault] = list(faults)

    def add(self, fault: Fault) -> Fault:
        """Add a fault (it takes effect from its at_s on the rig's clock)."""
        if not isinstance(fault, Fault):
            raise TypeError(f"expected a Fault, got {type(fault).__name__}")
        self._faults.append(fault)
        return fault

    def clear(self) -> None:
        self._faults.clear()

    @property
    def faults(self) -> tuple[Fault, ...]:
        return tuple(self._faults)

    def active(self, kind: str, device: str, t_s: float) -> list[Fault]:
        """Faults of ``kind`` on ``device`` active at t_s, in the order they were added."""
        return [f for f in self._faults if f.kind == kind and f.device == device and f.active(t_s)]

    def raise_if_failing(self, device: str, t_s: float) -> None:
        """Raise the exception of the first active ``error`` fault on ``device``."""
        hits = self.active("error", device, t_s)
        if hits:
            raise hits[0].exception()


def parse_faults(sections: list[Section]) -> tuple[Fault, ...]:
    """Faults from a scene's ``faults`` list (ConfigError naming the entry's field)."""
    out = []
    for sec in sections:
        kind = sec.choice("kind", FAULT_KINDS)
        device = sec.choice("device", _DEVICES[kind])
        at_s = sec.number("at_s", 0.0, min=0.0)
        until = sec.raw("until_s", None)
        until_s = None if until is None else sec.number("until_s", min=at_s, min_inclusive=False)
        error = sec.choice("error", ERRORS, default="error") if kind == "error" else "error"
        flagged = sec.boolean("flagged", True) if kind == "frozen" else True
        rect = None
        if kind == "occlude":
            r = sec.array("rect_mm", length=4)
            if not (r[1] > r[0] and r[3] > r[2]):
                raise sec.error("rect_mm", r.tolist(), "must be [x_min, x_max, y_min, y_max] with max > min")
            rect = tuple(float(v) for v in r)
        level = sec.number("level", 0.05 if kind == "occlude" else 0.0, min=0.0, max=1.0) \
            if kind in ("occlude", "blank") else 0.0
        sec.reject_unknown()
        try:
            out.append(Fault(kind, device, at_s, until_s, error, flagged, rect, level))
        except ValueError as exc:  # pragma: no cover - the checks above cover every field
            raise ConfigError(sec.file, sec.field("kind"), kind, str(exc)) from None
    return tuple(out)
