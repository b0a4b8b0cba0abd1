"""The arch's shape in the simulated world: a quasi-static branch, and the rod while it snaps.

The world hands this module the preferred curvature after every heat step, as node values
``v`` (1/L) of a piecewise-linear kbar(s) on fixed knots ``z`` (s in [-1/2, 1/2], the heat
cells' centres plus the two clamp faces). A :class:`ShapeModel` keeps the shape
(:class:`sim.shape_state.ShapeState`):

- quasi-statically while a stable equilibrium exists near the previous one: each step
  solves for the equilibrium warm-started from (shallow: nearest to) the last state, so the
  arch stays on its branch and hysteresis is real;
- when the branch is lost (no stable equilibrium within ``branch_change`` of the previous
  one: a fold or a branch point was passed) the discrete rod (:mod:`sim.rod_branch`) takes
  over, starting at rest in the last quasi-static shape, with kbar ramped over each step,
  until it has slowed below ``settle_speed`` *and* a stable quasi-static equilibrium lies
  within ``handback_tolerance`` of it; then quasi-static again. A rod that settles where the
  quasi-static model has no equilibrium (the models' thresholds differ slightly) simply
  keeps running: the more accurate model wins.

Models (``ShapeSpec.model``), each a :class:`QuasiStaticBranch` but the rod:

- ``shallow``: :class:`sim.shallow_branch.ShallowBranch`, the modal theory of PHYSICS.md
  section 3 (:mod:`sim.shallow_projection`, :mod:`sim.shallow_spectrum`) on the current kbar;
- ``nonlinear``: :class:`sim.nonlinear_branch.NonlinearBranch`, the elastica;
- ``rod``: :class:`sim.rod_branch.RodDynamics` all the time;
- ``auto``: shallow while eps / 3 <= ``auto_tolerance``, else nonlinear.

Sign conventions: mode 0 is the up arch (y > 0 at the centre, theta rises from the left
end, :mod:`labctl.modes`); positions are in units of L with x from the left clamp (0) to the
right clamp (1 - eps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from labctl.bc import BC
from sim.nonlinear_branch import NonlinearBranch
from sim.rod_branch import RodDynamics
from sim.shallow_branch import ShallowBranch
from sim.shape_state import ShapeState

__all__ = ["ShapeModel", "ModelReport", "QuasiStaticBranch", "choose_model", "expected_error"]


class QuasiStaticBranch(Protocol):
    """What :class:`ShapeModel` asks of a quasi-static model (:class:`ShallowBranch`,
    :class:`NonlinearBranch`). v: (n,) kbar node values; vs: (k, n) the kbar of a run of
    steps, in order; row: what :meth:`project_rows` made for one step (None: not made)."""

    name: str

    @property
    def state(self) -> ShapeState | None:
        """The current state."""

    def start(self, v: np.ndarray, up: bool) -> ShapeState:
        """The stable equilibrium of v in the named state (ValueError: none)."""

    def project_rows(self, vs: np.ndarray):
        """What every step of a run needs, made for all of them at once (None: nothing);
        ``.row(k)`` is step k's, ``.rows(a, b)`` steps a..b-1's."""

    def keeps_branch_run(self, vs: np.ndarray, projection) -> int:
        """How many leading steps of vs provably keep the branch without solving them (the
        state is left as it was)."""

    def track(self, v: np.ndarray, row=None) -> ShapeState | None:
        """The state after kbar moved to v; None when the branch is lost (state kept)."""

    def track_lazily(self, v: np.ndarray, row=None) -> bool:
        """:meth:`track` whose shape is built when ``state`` is read."""

    def reseed(self, v: np.ndarray, shape: ShapeState, f: float = math.nan,
               vf: float = 0.0) -> tuple[ShapeState, float] | None:
        """The stable equilibrium of v near ``shape`` (the rod's, with its force f and rate
        vf) and its relative RMS theta distance from it; None: none."""

    def adopt(self, v: np.ndarray, shape: ShapeState) -> None:
        """Make the equilibrium :meth:`reseed` found current."""


def expected_error(model: str, eps: float, rod_segments: int = 100) -> dict[str, float]:
    """Expected relative errors of a model against the exact elastica (measured: bench/sim.py,
    docs/sim.md; docs/rod.md for the rod).

    centre_height: relative error of the centre height; threshold: relative error of a snap
    threshold (top-hat 0.7, clamped). shallow: eps / 3 in height (PHYSICS.md section 4's Euler
    table and the bench: 0.31-0.34 eps over eps = 1.2-15%) and 0.055 eps in threshold (bench:
    0.051-0.057 eps), both overestimates of the shallow arch's height and threshold.
    nonlinear: the spectral mesh, ~1e-9. rod: second order in 1 / N (docs/rod.md, N = 100:
    1.8e-4 height, 4.8e-4 threshold, low).
    """
    if model == "shallow":
        return {"centre_height": eps / 3.0, "threshold": 0.055 * eps}
    if model == "nonlinear":
        return {"centre_height": 1e-9, "threshold": 1e-9}
    if model == "rod":
        scale = (100.0 / rod_segments) ** 2
        return {"centre_height": 1.8e-4 * scale, "threshold": 4.8e-4 * scale}
    raise ValueError(f"unknown shape model {model!r}")


def choose_model(choice: str, eps: float, tolerance: float) -> str:
    """The quasi-static model a scene's ``shape.model`` asks for ("rod": always dynamic)."""
    if choice == "auto":
        return "shallow" if expected_error("shallow", eps)["centre_height"] <= tolerance else "nonlinear"
    if choice not in ("shallow", "nonlinear", "rod"):
        raise ValueError(f"shape model must be auto, shallow, nonlinear or rod, got {choice!r}")
    return choice


@dataclass
class ModelReport:
    """What the shape model is doing, for status lines and session records.

    chosen: the scene's choice resolved ("shallow", "nonlinear" or "rod"); in_use: what ran
    the last step ("rod" during a snap); expected_error: of the chosen model (see
    :func:`expected_error`); snaps: branch losses handed to the rod; handbacks: returns to
    quasi-static; dynamic_s: world time spent on the rod; events: (t_s, "lost" | "handback",
    centre height in L, detail) in order; detail is, for a hand-back, the relative RMS theta
    difference between the rod's shape and the quasi-static state taken over (the jump the
    hand-back makes), NaN for a loss.
    """

    chosen: str
    in_use: str
    expected_error: dict[str, float]
    snaps: int = 0
    handbacks: int = 0
    dynamic_s: float = 0.0
    events: list = field(default_factory=list)


class ShapeModel:
    """The world's shape: a quasi-static branch with rod dynamics while the branch is lost.

    bc, eps: boundary condition and end shortening. z: (n,) knots of kbar. v0: (n,) initial
    kbar node values. spec: :class:`sim.scene.ShapeSpec`. up: initial state.
    bending_time_s: T_b of the strip (sim.rod_units.StripMaterial). damping: the rod's.
    """

    def __init__(self, bc: BC | str, eps: float, z: np.ndarray, v0: np.ndarray, spec, *, up: bool = True,
                 bending_time_s: float, damping=None):
        self.bc = BC.parse(bc)
        self.eps = float(eps)
        self.z = np.asarray(z, dtype=float)
        self.spec = spec
        self.t_b = float(bending_time_s)
        self.damping = damping
        chosen = choose_model(spec.model, self.eps, spec.auto_tolerance)
        self.report = ModelReport(chosen, chosen, expected_error(chosen, self.eps, spec.rod_segments))
        self._v = np.asarray(v0, dtype=float).copy()
        self._lazy = False
        self.qs: QuasiStaticBranch | None = None
        self.rod: RodDynamics | None = None
        if chosen == "shallow":
            self.qs = ShallowBranch(self.bc, self.eps, self.z, n_modes=spec.n_modes, grid_points=spec.grid_points,
                                    branch_change=spec.branch_change)
        elif chosen == "nonlinear":
            self.qs = NonlinearBranch(self.bc, self.eps, self.z, grid_points=spec.grid_points,
                                      branch_change=spec.branch_change)
        if self.qs is not None:
            self.state = self.qs.start(self._v, up)
        else:
            self.rod = RodDynamics(self.bc, self.eps, self.z, None, self._v, bending_time_s=self.t_b,
                                   n_segments=spec.rod_segments, dt=spec.rod_dt, damping=damping,
                                   grid_points=spec.grid_points, buckled=1 if up else -1)
            self.state = self.rod.state
        self.handback_tolerance = spec.handback_tolerance if spec.handback_tolerance is not None else max(
            3.0 * self.report.expected_error["centre_height"],
            3.0 * expected_error("rod", self.eps, spec.rod_segments)["centre_height"], 2e-3)

    @property
    def dynamic(self) -> bool:
        """True while the rod is running."""
        return self.rod is not None

    @property
    def state(self) -> ShapeState:
        """The current shape (a quasi-static state accepted by :meth:`advance_steps` is built
        on first use)."""
        if self._lazy:
            self._state = self.qs.state
            self._lazy = False
        return self._state

    @state.setter
    def state(self, value: ShapeState) -> None:
        self._state = value
        self._lazy = False

    def advance_steps(self, steps, on_state=None) -> None:
        """:meth:`advance` through steps [(v, dt_s, t_s), ...] in order, as one call per step
        would, except that quasi-static steps before the last are not built: each is either
        proven to keep the branch without a solve (:meth:`QuasiStaticBranch.keeps_branch_run`)
        or tracked without building its shape. A branch is lost on the very step a call per
        step would lose it, and the rod then starts from the state of the step before.
        on_state(k), if given, is called after every step k whose state is built (the rod's
        steps and the last one)."""
        last = len(steps) - 1
        unsolved = None  # kbar of the latest step only proven to keep the branch
        proven_until = 0  # steps before this one are proven (by one run of proofs)
        vs = run = None
        for k, (v, dt_s, t_s) in enumerate(steps):
            if self.rod is None:
                qs = self.qs
                if vs is None:
                    # every step's kbar, prepared in one go (the shallow model's projections)
                    vs = np.array([s[0] for s in steps], dtype=float)
                    run = qs.project_rows(vs)
                v = vs[k]
                row = None if run is None else run.row(k)
                if k < last:
                    if k >= proven_until:
                        proven_until = k + qs.keeps_branch_run(vs[k:last], None if run is None else run.rows(k, last))
                    if k < proven_until:
                        unsolved = v
                        kept = True
                    else:
                        kept = qs.track_lazily(v, row)
                        if kept:
                            unsolved = None
                    if kept:
                        self._lazy = True
                        if k + 1 == last or k + 1 >= proven_until:
                            self._v = v.copy()
                        self.report.in_use = self.report.chosen
                        continue
                else:
                    st = qs.track(v, row)
                    if st is not None:
                        self.state = st
                        self._v = v.copy()
                        self.report.in_use = self.report.chosen
                        if on_state is not None:
                            on_state(k)
                        continue
                # the branch is lost at this step: the rod starts from the step before, solved
                if unsolved is not None:
                    if qs.track_lazily(unsolved):
                        self._lazy = True
                    unsolved = None
            self.advance(v, dt_s, t_s)
            if on_state is not None:
                on_state(k)

    def advance(self, v: np.ndarray, dt_s: float, t_s: float) -> ShapeState:
        """Move to the kbar node values v at the end of a step of dt_s ending at world time t_s."""
        v = np.asarray(v, dtype=float)
        if self.rod is None:
            st = self.qs.track(v)
            if st is not None:
                self.state = st
                self._v = v.copy()
                self.report.in_use = self.report.chosen
                return st
            self.report.snaps += 1
            self.report.events.append((t_s - dt_s, "lost", self.state.centre_height, math.nan))
            self.rod = RodDynamics(self.bc, self.eps, self.z, self.state, self._v, bending_time_s=self.t_b,
                                   n_segments=self.spec.rod_segments, dt=self.spec.rod_dt, damping=self.damping,
                                   grid_points=self.spec.grid_points)
        self.state = self.rod.advance(dt_s, v)
        self._v = v.copy()
        self.report.in_use = "rod"
        self.report.dynamic_s += dt_s
        if self.qs is not None and self.rod.settled(self.spec.settle_speed):
            found = self.qs.reseed(v, self.state, self.rod.rod.f, self.rod.rod.v)
            if found is not None and found[1] <= self.handback_tolerance:
                self.qs.adopt(v, self.state)
                self.state = self.qs.state
                self.rod = None
                self.report.handbacks += 1
                self.report.in_use = self.report.chosen
                self.report.events.append((t_s, "handback", self.state.centre_height, found[1]))
        return self.state
