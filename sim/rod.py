"""Damped dynamics of the inextensible discrete rod: the arch snapping in time.

Model (non-dimensional, :mod:`sim.rod_units` for seconds and newtons): the grid of
:mod:`sim.rod_grid`, N segments with angles theta_k as coordinates, so the rod is
inextensible by construction and the length error is zero to round-off (the end gap
:attr:`Rod.end_gap` is enforced by Newton to ~1e-15). Mass h is lumped at the N-1 interior
nodes; both end nodes are held at (-(1-eps)/2, 0) and ((1-eps)/2, 0) for every boundary
condition (clamps fix the end angle, pins do not). The segments are massless links carrying
the internal force F_k = (f_k, -v_k) (PHYSICS.md signs), which is the Lagrange multiplier of
x_{k+1} - x_k = h (cos theta_k, sin theta_k). Damping is Rayleigh (:class:`Damping`): air
drag on the nodes and a Kelvin-Voigt bending viscosity.

Time stepping: the theta-method on positions, velocities and angles, with the segment
rotation taken by its exact secant (t(theta') - t(theta) = dt w n~, n~ = n(theta + dt w/2)
sinc(dt w/2)) and forces evaluated at t + gamma dt. Per step the unknowns are the N angular
velocities w and the N segment forces F; moment balance of each segment and compatibility
of the node velocities form a banded system (3N unknowns, bandwidth 3 + 3 interleaved) that
Newton solves with LAPACK gbtrf/gbtrs in O(N), warm-started by extrapolating w (about 1.1
iterations per step). Why this scheme:

- It is unconditionally stable and exactly dissipative. Summing the discrete equations gives
      (T + E)^{n+1} - (T + E)^n = -dt (drag |u_g|^2_m + viscosity |w|^2_K)
                                   - (gamma - 1/2) (|du|^2_m + |dtheta|^2_K) <= 0
  for every dt (T = sum_j h |u_j|^2 / 2, E the bending energy, u_g the node velocity at
  t + gamma dt), with kbar held, to the Newton tolerance. There is no explicit stability
  limit (the axial-wave limit of extensible rods does not arise: no stretching).
- The theta-method's end-of-step velocity u' = (u_g - (1 - gamma) u) / gamma is compatible
  with the shape only to O(dt^2), and unresolved (omega dt > 1) content leaves it with a
  stretching part that alternates in sign from step to step and that drag cannot reach (it
  is absent from u_g). Each step therefore replaces u' by the nearest velocities (in kinetic
  energy) that stretch no segment of the new shape (a tridiagonal solve, as RATTLE does for
  constrained molecular dynamics). That can only remove kinetic energy, so the identity
  above becomes an inequality. At the defaults the projection removes 0.14% of the energy
  dissipated in a snap after a stepped top-hat (the step rings unresolved modes) and 1e-6 of
  it after a smooth kick, without changing the outcome (to 1e-13 in the final shape);
  :attr:`Rod.projected_energy` accounts for it, ``project_velocities=False`` turns it off.
- gamma = 1/2 + r dt / 4 with r = ``unresolved_decay_rate`` (default 10 / T_b): modes the
  step cannot resolve (omega dt >> 1, and the overdamped Kelvin-Voigt modes, which the
  trapezoidal rule gamma = 1/2 would leave ringing with a sign flip every step) decay like
  exp(-r t); resolved modes get a numerical damping ratio r omega dt^2 / 4 (5e-4 for the
  antisymmetric snap mode, omega ~ 50 / T_b, at the default dt = 2e-3 T_b, against a
  physical 0.05 or more; 1e-3 for the symmetric one, omega ~ 100, against 0.16), and the
  scheme stays second order in dt: the centre-height history of a
  snap converges as dt^2 (docs/rod.md: 2e-4 L error at dt = 2e-3, 1.5e-3 L at 5e-3).
- The step is fixed (kbar is piecewise-linear in time per :meth:`Rod.advance` call, set by
  the caller) and capped at DT_MAX = 0.02 T_b: there the step's inertia still dominates the
  compressive force (1 / (gamma dt^2) > f ~ 80), so each step has a unique, Newton-reachable
  solution; the lowest modes (omega <= 60) stay within omega dt <= 1.2, which relaxation
  (:meth:`Rod.relax`) tolerates. A step whose Newton iteration fails is split in halves (up
  to 4 levels) rather than accepted.

The snap itself is captured because nothing constrains the shape's symmetry; for exactly
symmetric stimulation set ``imperfection`` (a persistent kbar = delta sin(2 pi s) added to
every preferred curvature) so that the branch point is not postponed by round-off
(PHYSICS.md section 6). Thresholds should be quoted from continuation, not from the
dynamics: near threshold the escape is slowed critically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.linalg import lapack, solve_banded

from labctl.bc import BC
from sim.rod_grid import RodGrid, antisymmetric_imperfection
from sim.rod_statics import StaticConvergenceError, buckled, solve_static
from sim.rod_units import Damping

DEFAULT_DT = 2e-3
DT_MAX = 0.02
DEFAULT_UNRESOLVED_DECAY = 10.0
# Persistent antisymmetric kbar imperfection, 1/L: lowers a symmetric branch-point threshold
# by ~3e-4 relative (top-hat 0.7, eps = 1.2%; the shift scales as delta^(2/3)).
DEFAULT_IMPERFECTION = 1e-5
_MAX_NEWTON = 12
_MAX_SPLIT = 4

KbarLike = Callable[[np.ndarray], np.ndarray] | np.ndarray | float


class RodStepError(RuntimeError):
    """A time step could not be solved even after splitting it."""


@dataclass(frozen=True)
class EndForces:
    """Forces in the segments next to each end, B/L^2, at the last step's t + gamma dt
    (within 2e-3 dt of its end at the default settings).

    f > 0 is compression; v follows PHYSICS.md section 2. At rest left and right agree."""

    f_left: float
    v_left: float
    f_right: float
    v_right: float


@dataclass(frozen=True)
class RelaxResult:
    """What :meth:`Rod.relax` did: model time spent (T_b), whether the rod settled, and
    whether the static Newton polish was applied."""

    duration: float
    settled: bool
    polished: bool


class Rod:
    """A damped inextensible rod of N segments, compressed by eps, with time-varying kbar.

    theta: (N,) initial segment angles (rad) at the segment midpoints; corrected onto the
        end constraints (the smooth correction that changes the bending least; ValueError if
        the right end misses its clamp by more than 0.05 L).
    bc: boundary condition (BC or its name). eps: end-to-end compression, 0 < eps < 1.
    kbar: initial preferred curvature (see :meth:`set_kbar`), 1/L.
    damping: :class:`Damping` (default ``Damping.from_ratios(bc=bc)``: zeta = 0.05).
    dt: time step, T_b, 0 < dt <= DT_MAX.
    unresolved_decay_rate: r >= 0 (1/T_b), the theta-method's gamma = 1/2 + r dt / 4: the
        rate at which modes too fast for the step are damped (0: trapezoidal rule).
    imperfection: amplitude delta (1/L) of the persistent kbar perturbation delta sin(2 pi s)
        (default 1e-5: the strip is never perfect, and a symmetric branch point is then not
        postponed by round-off; 0 for the exactly symmetric model).
    project_velocities: after each step, replace the node velocities by the nearest (in
        kinetic energy) ones that stretch no segment (see the module notes). Off, the scheme
        conserves energy exactly when undamped; on (default), slightly less than exactly.
    The rod starts at rest at time t = 0 unless ``t`` is given.
    """

    def __init__(self, theta: np.ndarray, bc: BC | str, eps: float, *, kbar: KbarLike = 0.0,
                 damping: Damping | None = None, dt: float = DEFAULT_DT,
                 unresolved_decay_rate: float = DEFAULT_UNRESOLVED_DECAY,
                 imperfection: float = DEFAULT_IMPERFECTION, project_velocities: bool = True,
                 t: float = 0.0) -> None:
        theta = np.array(theta, dtype=float)
        if theta.ndim != 1:
            raise ValueError(f"theta must be a 1-D array of segment angles, got shape {theta.shape}")
        if not np.all(np.isfinite(theta)):
            raise ValueError("theta must be finite")
        eps = _number("eps", eps)
        if not 0.0 < eps < 1.0:
            raise ValueError(f"eps must be in (0, 1), got {eps!r}")
        unresolved_decay_rate = _number("unresolved_decay_rate", unresolved_decay_rate)
        if not 0.0 <= unresolved_decay_rate <= 1e3:
            raise ValueError(f"unresolved_decay_rate must be in [0, 1000] per T_b, got {unresolved_decay_rate!r}")
        imperfection = _number("imperfection", imperfection)
        self.grid = RodGrid(theta.size, BC.parse(bc))
        self.bc = self.grid.bc
        self.eps = float(eps)
        self.damping = damping if damping is not None else Damping.from_ratios(bc=self.bc)
        self.unresolved_decay_rate = float(unresolved_decay_rate)
        self.dt = self._check_dt(dt)
        self.imperfection = float(imperfection)
        self._imperfection_nodes = self.imperfection * self.grid.node_kbar(antisymmetric_imperfection)
        self._diag, self._off = self.grid.bending_bands()
        self.t = float(t)
        self._theta = _project(self.grid, theta, self.eps)
        n = self.grid.n_segments
        self._u = np.zeros((n - 1, 2))
        self._accel = np.zeros((n - 1, 2))
        self._w = np.zeros(n)
        self._w_prev = np.zeros(n)
        self._last_dt = 0.0
        self.newton_iterations = 0
        self.project_velocities = bool(project_velocities)
        self.projected_energy = 0.0  # kinetic energy removed by the projection so far, B/L
        self._bands_key = None
        self._bands = None
        (self._idx_diag, self._idx_nx, self._idx_ny, self._idx_wx, self._idx_wy) = _variable_band_indices(n)
        self._kb = self.grid.node_kbar(kbar) + self._imperfection_nodes
        self._force = self._rest_force()

    # -- constructors -----------------------------------------------------------------
    @classmethod
    def buckled(cls, bc: BC | str, eps: float, n_segments: int = 100, *, direction: int = 1,
                kbar: KbarLike = 0.0, **kwargs) -> "Rod":
        """The arch at rest in its static equilibrium, buckled up (direction=+1) or down,
        reached from the kbar = 0 arch by continuation in the amplitude of ``kbar`` (and
        the imperfection, if any). kwargs: as for :class:`Rod`."""
        grid = RodGrid(n_segments, BC.parse(bc))
        imperfection = _number("imperfection", kwargs.get("imperfection", DEFAULT_IMPERFECTION))
        kb = grid.node_kbar(kbar) + imperfection * grid.node_kbar(antisymmetric_imperfection)
        state = buckled(grid, eps, kb, direction)
        rod = cls(state.theta, bc, eps, kbar=kbar, **kwargs)
        rod._force[:] = (state.f, -state.v)
        return rod

    @classmethod
    def from_shape(cls, theta: "Callable[[np.ndarray], np.ndarray] | np.ndarray", bc: BC | str, eps: float, *,
                   s: np.ndarray | None = None, n_segments: int = 100, equilibrate: bool = False,
                   kbar: KbarLike = 0.0, **kwargs) -> "Rod":
        """A rod at rest in a given shape, e.g. an equilibrium of the continuation solver.

        theta: tangent angle as a callable theta(s) on arrays, or samples at the material
            points ``s`` (increasing, covering [-1/2, 1/2]; linearly interpolated).
        equilibrate: if True, replace the resampled shape by the rod's own static
            equilibrium nearest to it (Newton), so the rod starts exactly at rest.
        kwargs: as for :class:`Rod`.
        """
        grid = RodGrid(n_segments, BC.parse(bc))
        s_mid = grid.s_segments
        if callable(theta):
            values = np.asarray(theta(s_mid), dtype=float) * np.ones_like(s_mid)
        else:
            if s is None:
                raise ValueError("from_shape: give the material points s of the theta samples")
            s_arr, th_arr = np.asarray(s, dtype=float), np.asarray(theta, dtype=float)
            if s_arr.ndim != 1 or s_arr.shape != th_arr.shape or s_arr.size < 2:
                raise ValueError(f"from_shape: s and theta must be 1-D of equal length >= 2, got {s_arr.shape}"
                                 f" and {th_arr.shape}")
            if np.any(np.diff(s_arr) <= 0) or s_arr[0] > -0.5 + 1e-9 or s_arr[-1] < 0.5 - 1e-9:
                raise ValueError("from_shape: s must increase and cover [-1/2, 1/2]")
            values = np.interp(s_mid, s_arr, th_arr)
        rod = cls(values, bc, eps, kbar=kbar, **kwargs)
        if equilibrate:
            state = solve_static(rod.grid, rod._kb, rod.eps, rod._theta, rod.f, rod.v)
            rod._theta = state.theta
            rod._force[:] = (state.f, -state.v)
        return rod

    @classmethod
    def from_equilibrium(cls, equilibrium, n_segments: int = 100, *, equilibrate: bool = True, **kwargs) -> "Rod":
        """A rod at rest in an equilibrium of the continuation solver.

        equilibrium: a :class:`sim.elastica.Equilibrium` (or anything with ``bc``, ``eps``,
            a callable ``kbar`` and ``sample(s).theta``); its shape is sampled at the segment
            midpoints and its kbar cell-averaged (jumps of ``kbar.profile`` honoured).
        equilibrate: as for :meth:`from_shape` (default True: the rod's own equilibrium
            nearest the continuum one, O(h^2) from it, so the rod starts exactly at rest).
        kwargs: as for :class:`Rod` (``kbar`` is taken from the equilibrium).
        """
        kbar = equilibrium.kbar
        breakpoints = getattr(getattr(kbar, "profile", None), "breakpoints", None)
        grid = RodGrid(n_segments, BC.parse(equilibrium.bc))
        kb = grid.node_kbar(kbar, breakpoints=breakpoints)
        return cls.from_shape(lambda s: equilibrium.sample(s).theta, equilibrium.bc, equilibrium.eps,
                              n_segments=n_segments, equilibrate=equilibrate, kbar=kb, **kwargs)

    # -- preferred curvature ------------------------------------------------------------
    def set_kbar(self, kbar: KbarLike) -> None:
        """Set the preferred curvature now (a step in time), 1/L.

        kbar: callable kbar(s) (profile, ``profile.scaled(alpha, base)``, any function; cell
        means are taken, jumps integrated exactly), an (N+1,) array of node values, an (N,)
        array of segment values (piecewise constant), or a scalar. The imperfection is added.
        """
        self._kb = self.grid.node_kbar(kbar) + self._imperfection_nodes

    @property
    def kbar_nodes(self) -> np.ndarray:
        """Preferred curvature now, on the nodes (cell means, imperfection included), (N+1,)."""
        return self._kb.copy()

    # -- time stepping ----------------------------------------------------------------
    def advance(self, duration: float, kbar: KbarLike | None = None) -> None:
        """Advance by ``duration`` (T_b) in equal steps no longer than :attr:`dt`.

        kbar: if given, the preferred curvature ramps linearly in time from its current value
        to this one over the interval (it is the new value at the end); otherwise it is held.
        """
        duration = _number("duration", duration)
        if duration < 0:
            raise ValueError(f"duration must be a finite number >= 0, got {duration!r}")
        if duration == 0:
            if kbar is not None:
                self.set_kbar(kbar)
            return
        steps = max(1, math.ceil(duration / self.dt - 1e-9))
        dt = duration / steps
        kb_start = self._kb
        kb_end = None if kbar is None else self.grid.node_kbar(kbar) + self._imperfection_nodes
        t0 = self.t
        for i in range(steps):
            if kb_end is None:
                self._step(dt, kb_start)
            else:
                frac = (i + self.gamma(dt)) / steps
                self._step(dt, kb_start + frac * (kb_end - kb_start))
        if kb_end is not None:
            self._kb = kb_end
        self.t = t0 + duration

    def step(self, dt: float | None = None) -> None:
        """One step of ``dt`` (default :attr:`dt`), T_b, with kbar held."""
        self._step(self._check_dt(self.dt if dt is None else dt), self._kb)

    def gamma(self, dt: float) -> float:
        """The theta-method's gamma for a step of dt: 1/2 + r dt / 4, at most 1."""
        return min(1.0, 0.5 + 0.25 * self.unresolved_decay_rate * dt)

    def _check_dt(self, dt: float) -> float:
        dt = _number("dt", dt)
        if not 0.0 < dt <= DT_MAX:
            raise ValueError(f"time step dt must be in (0, {DT_MAX}] T_b, got {dt!r}")
        return dt

    def _step(self, dt: float, kb: np.ndarray, depth: int = 0) -> None:
        try:
            self._solve_step(dt, kb)
        except RodStepError:
            if depth >= _MAX_SPLIT:
                raise
            self._step(dt / 2, kb, depth + 1)
            self._step(dt / 2, kb, depth + 1)

    def _solve_step(self, dt: float, kb: np.ndarray) -> None:
        grid, h, n, g = self.grid, self.grid.h, self.grid.n_segments, self.gamma(dt)
        theta, u = self._theta, self._u
        gdt = g * dt
        c1 = 1.0 / gdt + self.damping.drag
        beta = 1.0 / (h * c1)
        coef_k = gdt + self.damping.viscosity
        bands = self._band_template(dt, beta, coef_k)
        p = np.zeros((n + 1, 2))
        p[1:-1] = u / (gdt * c1)
        dp = np.diff(p, axis=0)
        r0 = grid.kbar_force(kb) - self._apply_k(theta)
        # Predictor: linear extrapolation of the angular velocity over equal steps.
        w = self._w + (self._w - self._w_prev) if self._last_dt == dt else self._w.copy()
        force = self._force.copy()
        ab = np.empty_like(bands)
        flat = ab.reshape(-1)
        rhs = np.empty(3 * n)
        for it in range(_MAX_NEWTON):
            x = (0.5 * dt) * w
            sc, scp = _sinc_and_prime(x)
            cs = np.cos(np.concatenate([theta + x, theta + 2.0 * x]))
            sn = np.sin(np.concatenate([theta + x, theta + 2.0 * x]))
            ch, sh, c_new, s_new = cs[:n], sn[:n], cs[n:], sn[n:]
            nx, ny = -sh * sc, ch * sc
            fx, fy = force[:, 0], force[:, 1]
            res2 = coef_k * self._apply_k(w) + h * (nx * fx + ny * fy) - r0
            lf = _second_difference(force)
            hw = h * w
            rhs[0::3] = -res2
            rhs[1::3] = hw * nx - beta * lf[:, 0] - dp[:, 0]
            rhs[2::3] = hw * ny - beta * lf[:, 1] - dp[:, 1]
            ab[:] = bands
            flat[self._idx_diag] += (0.5 * h * dt) * (sc * (-ch * fx - sh * fy) + scp * (ch * fy - sh * fx))
            flat[self._idx_nx] = h * nx
            flat[self._idx_ny] = h * ny
            flat[self._idx_wx] = h * s_new
            flat[self._idx_wy] = -h * c_new
            lu, piv, info = lapack.dgbtrf(ab, 3, 3)
            if info != 0:
                raise RodStepError(f"singular step matrix (dgbtrf info {info})")
            sol, info = lapack.dgbtrs(lu, 3, 3, rhs, piv)
            if info != 0 or not np.all(np.isfinite(sol)):
                raise RodStepError("step solve failed")
            dw = sol[0::3]
            w += dw
            force += sol.reshape(n, 3)[:, 1:]
            # The equations are linear in F and nonlinear only through dt * w, so once
            # dt * dw is below 1e-7 the residual left (quadratic in it, ~ (h/dt) (dt dw)^2)
            # is at round-off.
            if dt * np.abs(dw).max() <= 1e-7:
                break
        else:
            raise RodStepError(f"Newton did not converge in {_MAX_NEWTON} iterations (dt = {dt:g})")
        self.newton_iterations += it + 1
        u_gamma = p[1:-1] + beta * (force[:-1] - force[1:])
        theta_new = theta + dt * w
        u_new = (u_gamma - (1.0 - g) * u) / g
        if self.project_velocities:
            u_raw = u_new
            u_new = _compatible(u_raw, theta_new)
            self.projected_energy += 0.5 * h * float(np.sum(u_raw * u_raw) - np.sum(u_new * u_new))
        self._accel = (u_new - u) / dt
        self._u = u_new
        self._theta = theta_new
        self._w_prev = self._w
        self._w = w
        self._last_dt = dt
        self._force = force
        self.t += dt

    def _band_template(self, dt: float, beta: float, coef_k: float) -> np.ndarray:
        """Band storage of the constant part of the step Jacobian (cached per dt)."""
        key = (dt, beta, coef_k)
        if self._bands_key != key:
            self._bands = _constant_bands(self.grid.n_segments, coef_k * self._diag, coef_k * self._off, beta)
            self._bands_key = key
        return self._bands

    def _apply_k(self, x: np.ndarray) -> np.ndarray:
        out = self._diag * x
        out[:-1] += self._off * x[1:]
        out[1:] += self._off * x[:-1]
        return out

    # -- rest and equilibrium -----------------------------------------------------------
    def _rest_force(self) -> np.ndarray:
        """Uniform (f, -v) best balancing the current shape (least squares)."""
        h = self.grid.h
        r = self.grid.kbar_force(self._kb) - self.grid.apply_bending(self._theta)  # = h n.F at rest
        a = h * np.stack([-np.sin(self._theta), np.cos(self._theta)], axis=1)
        fxy, *_ = np.linalg.lstsq(a, r, rcond=None)
        return np.tile(fxy, (self.grid.n_segments, 1))

    def is_settled(self, tol: float = 1e-5) -> bool:
        """True when the rms node speed (L/T_b) and the rms node acceleration (L/T_b^2) over
        the last step are both below ``tol``: a residual oscillation at angular frequency
        omega then has amplitude below tol / max(omega, omega^2)."""
        speed = math.sqrt(float(np.mean(np.sum(self._u**2, axis=1))))
        accel = math.sqrt(float(np.mean(np.sum(self._accel**2, axis=1))))
        return speed <= tol and accel <= tol

    def relax(self, tol: float = 1e-6, max_duration: float = 200.0, dt: float | None = None,
              polish: bool = True) -> RelaxResult:
        """Find the static equilibrium the rod falls into, by its own damped dynamics.

        Steps of ``dt`` (default DT_MAX; the end state does not depend on it) until
        :meth:`is_settled` (tol), at most ``max_duration`` T_b; then, if ``polish``, one static
        Newton solve from the settled shape removes the last ~tol of motion (it is refused,
        and the dynamic state kept, if Newton moves the shape by more than 100 tol). The
        rod is left at rest. Time :attr:`t` advances by the dynamic part.
        """
        dt_relax = self._check_dt(DT_MAX if dt is None else dt)
        saved = self.dt
        self.dt = dt_relax
        t0 = self.t
        settled = False
        try:
            while self.t - t0 < max_duration:
                self.advance(min(50 * dt_relax, max_duration - (self.t - t0)))
                if self.is_settled(tol):
                    settled = True
                    break
        finally:
            self.dt = saved
        polished = False
        if settled and polish:
            try:
                state = solve_static(self.grid, self._kb, self.eps, self._theta, self.f, self.v)
            except StaticConvergenceError:
                state = None
            if state is not None and np.max(np.abs(state.theta - self._theta)) <= 100 * tol:
                self._theta = state.theta
                self._force[:] = (state.f, -state.v)
                polished = True
        if settled:
            self._u = np.zeros_like(self._u)
            self._accel = np.zeros_like(self._accel)
            self._w = np.zeros_like(self._w)
            self._last_dt = 0.0  # the predictor's history no longer applies
        return RelaxResult(self.t - t0, settled, polished)

    # -- state ------------------------------------------------------------------------
    @property
    def n_segments(self) -> int:
        return self.grid.n_segments

    @property
    def theta(self) -> np.ndarray:
        """Segment angles at the segment midpoints :attr:`s_segments`, (N,), rad."""
        return self._theta.copy()

    @property
    def s_segments(self) -> np.ndarray:
        return self.grid.s_segments

    @property
    def s_nodes(self) -> np.ndarray:
        return self.grid.s_nodes

    @property
    def theta_nodes(self) -> np.ndarray:
        """Tangent angle at the nodes :attr:`s_nodes`, (N+1,), rad (0 at clamps)."""
        return self.grid.theta_nodes(self._theta)

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Node positions (x, y), each (N+1,), L; the ends at (-+(1-eps)/2, 0)."""
        return self.grid.positions(self._theta, self.eps)

    @property
    def x(self) -> np.ndarray:
        return self.positions()[0]

    @property
    def y(self) -> np.ndarray:
        return self.positions()[1]

    @property
    def node_velocities(self) -> np.ndarray:
        """Velocities of the nodes, (N+1, 2), L/T_b (ends at rest)."""
        out = np.zeros((self.grid.n_segments + 1, 2))
        out[1:-1] = self._u
        return out

    @property
    def centre_height(self) -> float:
        """y at s = 0, L (> 0: arch up)."""
        return self.grid.height_at(self._theta, 0.0)

    @property
    def curvature(self) -> np.ndarray:
        """Curvature at the nodes, (N+1,), 1/L (kbar at a pinned end)."""
        return self.grid.curvature(self._theta, self._kb)

    @property
    def kinetic_energy(self) -> float:
        """T = sum_j h |u_j|^2 / 2, B/L."""
        return float(0.5 * self.grid.h * np.sum(self._u**2))

    @property
    def bending_energy(self) -> float:
        """sum_j w_j (kappa_j - kbar_j)^2 / 2 with the current kbar, B/L."""
        return self.grid.bending_energy(self._theta, self._kb)

    @property
    def energy(self) -> float:
        """Kinetic plus bending energy, B/L (the end forces do no work: the ends are fixed)."""
        return self.kinetic_energy + self.bending_energy

    def end_forces(self) -> EndForces:
        fl, fr = self._force[0], self._force[-1]
        return EndForces(float(fl[0]), float(-fl[1]), float(fr[0]), float(-fr[1]))

    @property
    def f(self) -> float:
        """Compressive end force, B/L^2 (mean of the two ends; they agree at rest)."""
        return float(0.5 * (self._force[0, 0] + self._force[-1, 0]))

    @property
    def v(self) -> float:
        """Vertical end force, B/L^2 (mean of the two ends)."""
        return float(-0.5 * (self._force[0, 1] + self._force[-1, 1]))

    @property
    def end_gap(self) -> np.ndarray:
        """Right end minus its prescribed position, (2,), L: the length/closure error."""
        return self.grid.end_gap(self._theta, self.eps)


def _number(name: str, value) -> float:
    """value as a finite float, or ValueError naming the parameter."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def _project(grid: RodGrid, theta: np.ndarray, eps: float) -> np.ndarray:
    """Correction of theta onto g(theta) = 0 that changes the bending least.

    Gauss-Newton in the metric K + I (K the bending matrix): the correction is smooth and
    vanishes at clamps, so a corrected shape does not start with a curvature spike at the
    ends (which would ring the shortest modes)."""
    gap = grid.end_gap(theta, eps)
    if np.max(np.abs(gap)) > 0.05:
        raise ValueError(
            f"shape is incompatible with eps = {eps}: its right end misses the clamp by "
            f"({gap[0]:.3g}, {gap[1]:.3g}) L"
        )
    diag, off = grid.bending_bands()
    bands = np.zeros((3, theta.size))
    bands[0, 1:], bands[1], bands[2, :-1] = off, diag + 1.0, off
    th = theta.copy()
    for _ in range(20):
        gap = grid.end_gap(th, eps)
        if np.max(np.abs(gap)) <= 1e-15:
            break
        c = grid.h * np.stack([-np.sin(th), np.cos(th)])
        wc = solve_banded((1, 1), bands, c.T)
        th -= wc @ np.linalg.solve(c @ wc, gap)
    return th


def _second_difference(force: np.ndarray) -> np.ndarray:
    """(L F)_k = 2 F_k - F_{k-1} - F_{k+1}, one-sided (F_k - F_neighbour) at the ends."""
    out = np.zeros_like(force)
    d = np.diff(force, axis=0)  # F_{k+1} - F_k
    out[:-1] -= d
    out[1:] += d
    return out


def _compatible(u: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """The node velocities nearest to u (N-1, 2) in the kinetic-energy norm that do not
    stretch any segment of the shape theta (N,): t_k . (u_{k+1} - u_k) = 0, u_0 = u_N = 0."""
    c, s = np.cos(theta), np.sin(theta)
    ux, uy = u[:, 0], u[:, 1]
    # stretch_k = t_k . (u_{k+1} - u_k), with the fixed end nodes at rest
    stretch = np.empty(theta.size)
    stretch[1:-1] = c[1:-1] * (ux[1:] - ux[:-1]) + s[1:-1] * (uy[1:] - uy[:-1])
    stretch[0] = c[0] * ux[0] + s[0] * uy[0]
    stretch[-1] = -(c[-1] * ux[-1] + s[-1] * uy[-1])
    off = -(c[1:] * c[:-1] + s[1:] * s[:-1])  # -cos(theta_{k+1} - theta_k)
    diag = np.full(theta.size, 2.0)
    diag[0] = diag[-1] = 1.0
    _, _, _, mu, info = lapack.dgtsv(off, diag, off.copy(), -stretch, overwrite_b=1)
    if info != 0:
        raise RodStepError(f"velocity projection failed (dgtsv info {info})")
    # u_j += (mu_{j-1} t_{j-1} - mu_j t_j) / m, with m absorbed in mu.
    out = np.empty_like(u)
    out[:, 0] = ux + mu[:-1] * c[:-1] - mu[1:] * c[1:]
    out[:, 1] = uy + mu[:-1] * s[:-1] - mu[1:] * s[1:]
    return out


def _sinc_and_prime(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """sin x / x and its derivative, stable near 0 (series below |x| = 1e-2)."""
    x2 = x * x
    sc = 1.0 - x2 * (1.0 / 6.0 - x2 / 120.0)
    scp = x * (x2 / 30.0 - 1.0 / 3.0)
    if x2.max() >= 1e-4:
        big = x2 >= 1e-4
        xb = x[big]
        sc[big] = np.sin(xb) / xb
        scp[big] = (xb * np.cos(xb) - np.sin(xb)) / (xb * xb)
    return sc, scp


# LAPACK gbtrf band layout for kl = ku = 3: A[i, j] is stored at ab[kl + ku + i - j, j].
# Unknowns (w_k, Fx_k, Fy_k) and rows (moment_k, compat_x_k, compat_y_k), k = 0..N-1.
_KL = _KU = 3


def _band_flat(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    return (_KL + _KU + rows - cols) * (3 * n) + cols


def _variable_band_indices(n: int) -> tuple[np.ndarray, ...]:
    """Flat indices of the entries that change every iteration: d moment_k/d w_k,
    d moment_k/d F_k (x, y), d compat_k/d w_k (x, y)."""
    k = 3 * np.arange(n)
    return (_band_flat(n, k, k), _band_flat(n, k, k + 1), _band_flat(n, k, k + 2),
            _band_flat(n, k + 1, k), _band_flat(n, k + 2, k))


def _constant_bands(n: int, k_diag: np.ndarray, k_off: np.ndarray, beta: float) -> np.ndarray:
    """Band storage with the fixed entries: the bending (+ viscous) matrix in w, and
    beta times the force second difference in the compatibility rows."""
    ab = np.zeros((2 * _KL + _KU + 1, 3 * n))
    flat = ab.reshape(-1)
    k = 3 * np.arange(n)
    flat[_band_flat(n, k, k)] = k_diag
    flat[_band_flat(n, k[:-1], k[:-1] + 3)] = k_off
    flat[_band_flat(n, k[1:], k[1:] - 3)] = k_off
    ldiag = np.full(n, 2.0 * beta)
    ldiag[0] = ldiag[-1] = beta
    for comp in (1, 2):
        flat[_band_flat(n, k + comp, k + comp)] = ldiag
        flat[_band_flat(n, k[:-1] + comp, k[:-1] + comp + 3)] = -beta
        flat[_band_flat(n, k[1:] + comp, k[1:] + comp - 3)] = -beta
    return ab
