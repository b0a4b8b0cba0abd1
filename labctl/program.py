"""Amplitude programmes: alpha(t) and the profile blend w(t) of an experiment protocol.

A protocol's ``program`` is a list of segments (ramps, holds, steps, morphs, repeats). They
compile into a :class:`Program`: a sequence of :class:`Segment` objects, each linear in time
from a start state to an end state. A state is the amplitude alpha (peak-to-peak kbar, 1/L)
plus the weights of the protocol's profiles (the target shape is sum_k w_k p_k(s)); a morph
moves the weights, a ramp moves alpha.

A segment may end early on an event (``until: snap-down``, ``until: snap-up``, ``until:
snap``): :class:`ProgramRunner` is the stateful player the loop uses; it starts the next
segment from wherever the interrupted one had got to. Without events the programme is a
pure function of time, :meth:`Program.state_at`.

YAML forms of a segment (``alpha`` in 1/L, times in s):

    {hold: 10}                                  # keep the current state for 10 s
    {ramp_to: 3.0, rate: 0.02}                  # alpha to 3.0 at 0.02 /L per s
    {ramp_to: -3.0, duration: 120, until: snap-up}
    {step_to: 1.0}                              # jump (duration 0)
    {morph_to: 1, duration: 60}                 # blend to profile 1 (index into profiles)
    {morph_to: [0.5, 0.5, 0], duration: 30}     # or to explicit weights
    {repeat: 3, segments: [...]}                # the inner list, 3 times
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl.config import Section

#: what ``until:`` may name: a snap (either way or one), a continuous transition (either way
#: or one), or any transition (labctl.transitions)
EVENTS = ("snap", "snap-down", "snap-up", "continuous", "continuous-down", "continuous-up", "transition")


@dataclass(frozen=True)
class State:
    """Where the programme is: amplitude alpha_per_L (1/L) and profile weights, shape (n_profiles,)."""

    alpha_per_L: float
    weights: tuple[float, ...]

    def lerp(self, other: "State", u: float) -> "State":
        """(1 - u) self + u other, for u in [0, 1]."""
        a = self.alpha_per_L + (other.alpha_per_L - self.alpha_per_L) * u
        w = tuple(x + (y - x) * u for x, y in zip(self.weights, other.weights))
        return State(a, w)


@dataclass(frozen=True)
class Segment:
    """A piece of the programme linear in time.

    kind: "hold", "ramp", "step" or "morph" (what the file said).
    duration_s: length in s (0 for a step).
    target_alpha_per_L: alpha at the end, or None to keep the alpha it starts from.
    target_weights: profile weights at the end, or None to keep them.
    until: event that ends it early ("snap", "snap-down", "snap-up") or None.
    rate_per_L_per_s: for ramps given by rate: |d alpha/dt|; the duration then depends on
        the start state and is recomputed when the segment starts.
    source: the dotted field path in the protocol file, for messages.
    """

    kind: str
    duration_s: float
    target_alpha_per_L: float | None = None
    target_weights: tuple[float, ...] | None = None
    until: str | None = None
    rate_per_L_per_s: float | None = None
    source: str = ""

    def end_state(self, start: State) -> State:
        alpha = start.alpha_per_L if self.target_alpha_per_L is None else self.target_alpha_per_L
        weights = start.weights if self.target_weights is None else self.target_weights
        return State(alpha, weights)

    def duration_from(self, start: State) -> float:
        """The segment's length when it starts from ``start``, s."""
        if self.rate_per_L_per_s is not None and self.target_alpha_per_L is not None:
            return abs(self.target_alpha_per_L - start.alpha_per_L) / self.rate_per_L_per_s
        return self.duration_s


@dataclass(frozen=True)
class Program:
    """A compiled programme: segments played in order from ``initial``."""

    initial: State
    segments: tuple[Segment, ...]

    @property
    def n_profiles(self) -> int:
        return len(self.initial.weights)

    def timeline(self) -> list[tuple[float, float, State, State, Segment]]:
        """[(t_start_s, t_end_s, start state, end state, segment)] when no segment ends early."""
        rows = []
        t, state = 0.0, self.initial
        for seg in self.segments:
            d = seg.duration_from(state)
            end = seg.end_state(state)
            rows.append((t, t + d, state, end, seg))
            t, state = t + d, end
        return rows

    @property
    def duration_s(self) -> float:
        """Total length when no segment ends early (the maximum when some may), s."""
        rows = self.timeline()
        return rows[-1][1] if rows else 0.0

    def state_at(self, t_s: float) -> State:
        """The state at time t_s with no early endings (after the end: the final state)."""
        state = self.initial
        for t0, t1, start, end, _ in self.timeline():
            if t_s < t1:
                return start.lerp(end, 0.0 if t1 == t0 else max(0.0, (t_s - t0) / (t1 - t0)))
            state = end
        return state

    def sample(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """alpha (n,) and weights (n, n_profiles) at times t_s (n,), no early endings."""
        states = [self.state_at(float(t)) for t in np.asarray(t_s, dtype=float)]
        alpha = np.array([st.alpha_per_L for st in states])
        weights = np.array([st.weights for st in states]).reshape(len(states), self.n_profiles)
        return alpha, weights

    def alpha_range(self) -> tuple[float, float]:
        """Smallest and largest alpha the programme visits (1/L)."""
        values = [self.initial.alpha_per_L] + [row[3].alpha_per_L for row in self.timeline()]
        return min(values), max(values)


class ProgramRunner:
    """Plays a :class:`Program` in time, ending segments early on events.

    Call :meth:`state` once per tick with the loop time (s since the run started, monotone)
    and the events seen since the last call; it returns the state to realise and whether
    the programme has finished.
    """

    def __init__(self, program: Program):
        self.program = program
        self._index = 0
        self._seg_t0 = 0.0
        self._seg_start = program.initial
        self._last = program.initial
        self.log: list[tuple[float, str]] = []  # (t_s, what happened), for the recorder

    @property
    def segment_index(self) -> int:
        return self._index

    @property
    def finished(self) -> bool:
        return self._index >= len(self.program.segments)

    def state(self, t_s: float, events: tuple[str, ...] = ()) -> State:
        segs = self.program.segments
        while self._index < len(segs):
            seg = segs[self._index]
            if seg.until is not None and any(_matches(seg.until, e) for e in events):
                self.log.append((t_s, f"segment {self._index} ({seg.source}) ended by {', '.join(events)}"))
                self._advance(t_s, self._last)
                events = ()  # an event ends at most one segment
                continue
            d = seg.duration_from(self._seg_start)
            if t_s < self._seg_t0 + d:
                u = 0.0 if d == 0 else (t_s - self._seg_t0) / d
                self._last = self._seg_start.lerp(seg.end_state(self._seg_start), max(0.0, u))
                return self._last
            self._advance(self._seg_t0 + d, seg.end_state(self._seg_start))
        return self._last

    def _advance(self, t_s: float, state: State) -> None:
        self._index += 1
        self._seg_t0 = t_s
        self._seg_start = state
        self._last = state


def _matches(until: str, event: str) -> bool:
    return until == event or until == "transition" or event.startswith(until + "-")


# -- parsing ------------------------------------------------------------------------------

#: each segment kind (the field that names it) and the fields a segment of that kind may have
_FIELDS = {"hold": ("hold", "until"), "ramp_to": ("ramp_to", "rate", "duration", "until"),
           "step_to": ("step_to", "until"), "morph_to": ("morph_to", "alpha", "duration", "until"),
           "repeat": ("repeat", "segments")}
_KINDS = tuple(_FIELDS)
MAX_SEGMENTS = 100_000


def parse_program(parent: Section, key: str, n_profiles: int, initial: State) -> Program:
    """Compile the list ``parent[key]`` of a protocol file into a Program (ConfigError if bad)."""
    segments: list[Segment] = []
    _parse_into(parent.sections(key, min_length=1), n_profiles, segments)
    return Program(initial, tuple(segments))


def _parse_into(items: list[Section], n_profiles: int, out: list[Segment]) -> None:
    for sec in items:
        kinds = [k for k in _KINDS if sec.has(k)]
        if len(kinds) != 1:
            raise sec.error("", dict(sec.data), f"each segment needs exactly one of {', '.join(_KINDS)}")
        kind = kinds[0]
        # a misspelt field is named before any rule that it breaks (a ramp's 'rte' is not
        # "a ramp needs a rate")
        sec.accept(*_FIELDS[kind])
        sec.reject_unknown()
        if kind == "repeat":
            count = sec.integer("repeat", min=1)
            inner = sec.sections("segments", min_length=1)
            for _ in range(count):
                _parse_into(inner, n_profiles, out)
                if len(out) > MAX_SEGMENTS:
                    raise sec.error("repeat", count, f"expands to more than {MAX_SEGMENTS} segments")
            continue
        until = sec.choice("until", EVENTS, default=None) if sec.has("until") else None
        if kind == "hold":
            seg = Segment("hold", sec.number("hold", min=0.0), until=until, source=sec.path)
        elif kind == "step_to":
            seg = Segment("step", 0.0, target_alpha_per_L=sec.number("step_to"), source=sec.path)
            if until is not None:
                raise sec.error("until", until, "a step takes no time and cannot end early")
        elif kind == "ramp_to":
            target = sec.number("ramp_to")
            has_rate, has_dur = sec.has("rate"), sec.has("duration")
            if has_rate == has_dur:
                raise sec.error("ramp_to", target, "a ramp needs exactly one of rate (1/L per s) or duration (s)")
            if has_rate:
                rate = sec.number("rate", min=0.0, min_inclusive=False)
                seg = Segment("ramp", math.nan, target_alpha_per_L=target, until=until,
                              rate_per_L_per_s=rate, source=sec.path)
            else:
                seg = Segment("ramp", sec.number("duration", min=0.0, min_inclusive=False),
                              target_alpha_per_L=target, until=until, source=sec.path)
        else:  # morph_to
            raw = sec.raw("morph_to")
            if isinstance(raw, bool) or not isinstance(raw, (int, list)):
                raise sec.error("morph_to", raw, "must be a profile index or a list of weights")
            if isinstance(raw, int):
                if not 0 <= raw < n_profiles:
                    raise sec.error("morph_to", raw, f"profile index must be in 0..{n_profiles - 1}")
                weights = tuple(1.0 if k == raw else 0.0 for k in range(n_profiles))
            else:
                arr = sec.array("morph_to", length=n_profiles)
                weights = tuple(float(x) for x in arr)
            target_alpha = sec.number("alpha", default=None) if sec.has("alpha") else None
            seg = Segment("morph", sec.number("duration", min=0.0), target_alpha_per_L=target_alpha,
                          target_weights=weights, until=until, source=sec.path)
        out.append(seg)

