"""Transitions of the arch between its up and down states: a snap, or a continuous crossing.

A **snap** is a fast jump: the arch leaves one definite state (up or down, as
:func:`labctl.perception.measure_shape` judges it from the mode-0 share of the shape) and
arrives in the other within ``snap_max_s`` (a few ticks), on its far branch: a centre height
beyond ``min_jump_fraction`` of the nominal arch height 2 sqrt(eps) / pi (L) on the new
side (a snap at a fold lands near the nominal height, ~0.96 of it in the examples). A
**continuous** transition is not: the arch leaves its definite state and stays undecided
(centre height near zero: the shape of a second-order transition, PHYSICS.md section 3) for
longer than ``snap_max_s``, or arrives in the other state only after longer than that (ticks
without a track in between). Each transition is reported once, on the tick that decides it:

- ``snap-down`` / ``snap-up``: on the first tick in the new state;
- ``continuous-down`` / ``continuous-up``: on the tick where the undecided spell exceeds
  ``snap_max_s`` (direction: away from the state left), or on the tick of a slow arrival;
  arriving in the opposite state later, or returning to the old one, reports nothing more.

A shape state counts as definite only with a centre height of its sign beyond
``clear_fraction`` of the nominal height: an undecided shape near zero height flickers across
the shape measure's dead band, and that is neither an arrival nor a return.

Near a critical point the arch's mode-0 stiffness vanishes, and the controller's on/off ripple
swings a weakly curved arch between small heights of either sign within a second or two
(docs/loop.md, "Chatter at a critical point"). Those swings are not transitions. Two rules
keep them out. An arrival in the other state needs the far branch's height, as above; the
swings reach 0.3-0.5 of the nominal height. After a continuous departure, the arch is back
in a definite state, of either sign, only once its centre height has stayed beyond
``min_jump_fraction`` of the nominal height on that side for ``settle_s``: a state the arch
keeps.

Pure: :func:`detect` maps (state, this tick's shape) to (new state, event names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

__all__ = ["TransitionConfig", "TransitionState", "detect", "nominal_height_L"]


@dataclass(frozen=True)
class TransitionConfig:
    """snap_max_s: longest passage between the two definite states that is a snap, s.
    min_jump_fraction: an arrival in the other state needs a centre height of at least this
    fraction of the nominal arch height on the new side, and so does a definite state after
    a continuous departure. clear_fraction: a definite shape state counts only with a centre
    height of at least this fraction of the nominal height, of its sign (an undecided shape
    near zero height flickers across the shape's dead band). settle_s: after a continuous
    departure, how long the centre height must stay beyond min_jump_fraction on one side
    before the arch counts as in that state, s."""

    snap_max_s: float = 1.0
    min_jump_fraction: float = 0.5
    clear_fraction: float = 0.25
    settle_s: float = 1.0


@dataclass(frozen=True)
class TransitionState:
    """definite: the last definite state, +1 up / -1 down (0 before the first).
    t_definite_s: loop time (s) of the last tick in it.
    departed: the arch has left it and that departure was reported as a continuous
    transition.
    settling, t_settling_s: after a departure, the side (+1 / -1, 0 for none) the centre
    height has stayed beyond min_jump_fraction on, and the loop time (s) of the first tick of
    that spell."""

    definite: int = 0
    t_definite_s: float = math.nan
    departed: bool = False
    settling: int = 0
    t_settling_s: float = math.nan


def nominal_height_L(eps: float) -> float:
    """The shallow arch's centre height 2 sqrt(eps) / pi at compression eps, L."""
    return 2.0 * math.sqrt(max(eps, 0.0)) / math.pi


def detect(state: TransitionState, t_s: float, shape_state: int, centre_height_L: float, found: bool,
           height_scale_L: float,
           cfg: TransitionConfig = TransitionConfig()) -> tuple[TransitionState, tuple[str, ...]]:
    """One tick of the detector.

    state: from the previous tick. t_s: loop time, s. shape_state: +1 up, -1 down, 0
    undecided (measure_shape). centre_height_L: measured centre height, L (NaN allowed).
    found: the strip was tracked (ticks without it change nothing). height_scale_L: the
    nominal arch height (:func:`nominal_height_L`), L.
    Returns the new state and the names of the transitions this tick decides (at most one).
    """
    if not found:
        return state, ()
    clear = abs(centre_height_L) >= cfg.clear_fraction * height_scale_L  # False for NaN
    shape_state = shape_state if clear and shape_state * centre_height_L > 0 else 0
    if shape_state != 0 and state.definite == 0:  # the first definite state: nothing to report
        return TransitionState(shape_state, t_s), ()
    if state.definite == 0:
        return state, ()
    if state.departed:
        return _settle(state, t_s, shape_state, centre_height_L, height_scale_L, cfg), ()
    direction = "down" if state.definite > 0 else "up"
    if shape_state == state.definite:  # still (or back) in the old state
        return TransitionState(shape_state, t_s), ()
    if shape_state == -state.definite and abs(centre_height_L) >= cfg.min_jump_fraction * height_scale_L:
        # arrived in the opposite state, on its far branch (a weaker height of that sign is
        # the ripple's swing of a weakly curved arch: undecided, below)
        arrived = TransitionState(shape_state, t_s)
        fast = t_s - state.t_definite_s <= cfg.snap_max_s
        return arrived, ((f"snap-{direction}",) if fast else (f"continuous-{direction}",))
    # undecided: a snap passes through here in a few ticks; a continuous transition stays
    if t_s - state.t_definite_s > cfg.snap_max_s:
        return replace(state, departed=True), (f"continuous-{direction}",)
    return state, ()


def _settle(state: TransitionState, t_s: float, shape_state: int, centre_height_L: float,
            height_scale_L: float, cfg: TransitionConfig) -> TransitionState:
    """A tick after a continuous departure: the arch is in a definite state again once its
    centre height has stayed beyond min_jump_fraction of the nominal height, on one side, for
    settle_s (module docstring). Reports nothing: the departure was the transition."""
    side = shape_state if abs(centre_height_L) >= cfg.min_jump_fraction * height_scale_L else 0
    if side == 0:
        return replace(state, settling=0, t_settling_s=math.nan)
    if side != state.settling:
        return replace(state, settling=side, t_settling_s=t_s)
    if t_s - state.t_settling_s >= cfg.settle_s:
        return TransitionState(side, t_s)
    return state
