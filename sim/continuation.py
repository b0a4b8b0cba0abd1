"""Branch following of elastica equilibria and location of the arch's threshold.

Continuation (in alpha at fixed eps, or in eps at fixed alpha) is pseudo-arclength: the
unknowns are the equilibrium state x and the parameter p together, X = (x, p); each step
predicts along the unit tangent of the branch and corrects with Newton on

    F(x, p) = 0,    t . (X - X_predicted) = 0      (t scaled, see ``_weights``),

whose Jacobian stays regular at folds, where dp/dsigma = 0 and a natural-parameter Newton
would be singular. So a fold is passed like any other point: no step halving in p is needed.
The step length adapts to the Newton count and to the turning of the tangent (a step is
retried shorter only when the corrector fails or the tangent turns by more than 0.3 rad).

Along the branch three test functions are monitored at every accepted point:

- tau = dp/dsigma, the parameter component of the tangent: a sign change is a fold;
- lambda_min, the smallest eigenvalue of the constrained second variation
  (:mod:`sim.elastica_stability`): a sign change where tau does not change sign is a branch
  point (an asymmetric mode goes unstable on a symmetric branch, PHYSICS.md section 6);
- the mode-0 amplitude c_0 = <theta theta_0> / 2: a sign change means the arch went over
  (for a symmetric problem it vanishes exactly where the up and down branches merge; for
  mixed ends it is the shallow theory's "flattening" point).

A bracketed event is located by Brent's method on the arclength sigma along the hyperplane
family t_A . (X - X_A) = sigma from the point A before it (regular through folds), to a
relative tolerance far below the requested one on alpha, so thresholds come out to ~1e-9.

Transition character, as the shallow theory reports it (``sim.theory_result.Transition``):
fold -> "symmetric-snap" for a mirror-symmetric profile on clamped or pinned ends, else
"asymmetric-snap"; branch point -> "asymmetric-snap"; a turning point at which the
state stays stable on both sides (the up and down branches merging in a pitchfork, e.g. a
profile without mode-0 content), or the arch passing y(0) = 0 with no loss of stability ->
"continuous". For mixed ends (no symmetry) a shallow branch point is unfolded by the O(eps)
geometric coupling into a fold, reported as such ("asymmetric-snap", mechanism "fold").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from labctl.bc import BC
from sim.elastica import (
    Equilibrium,
    EquilibriumSystem,
    Kbar,
    MeshSpec,
    NoEquilibrium,
    equilibrium_basic,
    flipped,
    make_equilibrium,
    natural_state,
    state_on,
    system_for,
)
from sim.elastica_stability import stability
from labctl.profiles import Profile
from sim.theory_result import TheoryResult, Threshold, Transition, mechanism_label, snap_transition

__all__ = [
    "BranchState",
    "Continuation",
    "CriticalPoint",
    "analyse",
    "find_critical_point",
    "follow",
    "NonlinearThreshold",
    "nonlinear_threshold",
    "up_mode",
]

Param = Literal["alpha", "eps"]


@dataclass(frozen=True, eq=False)
class BranchState:
    """One accepted point of a branch.

    X: (n+1,) state vector and parameter; tangent: (n+1,) unit tangent (weighted norm)
    oriented along the direction of travel; tau: its parameter component dp/dsigma;
    lambda_min / lambda_2: the two smallest constrained eigenvalues (1/L^2);
    centre_height: y(0) in L; mode0_amplitude: c_0 = <theta theta_0> / 2, the projection on
    the up Euler mode theta_0 of the flat strip (normalised <theta_0^2 / 2> = 1, as in the
    shallow theory), > 0 for the up state; alpha, eps: the parameters at this point.
    """

    X: np.ndarray
    tangent: np.ndarray
    alpha: float
    eps: float
    lambda_min: float
    lambda_2: float
    centre_height: float
    mode0_amplitude: float
    equilibrium: Equilibrium = field(repr=False)

    @property
    def tau(self) -> float:
        return float(self.tangent[-1])

    @property
    def f(self) -> float:
        return self.equilibrium.f


_UP_MODES: list[tuple[object, BC, np.ndarray]] = []


def up_mode(mesh, bc: BC) -> np.ndarray:
    """theta_0 at the mesh nodes: the flat strip's lowest Euler mode, <theta_0^2 / 2> = 1,
    signed so that it is the up arch (y(0) > 0). Cached for the last 16 (mesh, bc)."""
    from sim.elastica import _buckling_mode

    bc = BC.parse(bc)
    for msh, b, mode in _UP_MODES:
        if msh is mesh and b is bc:
            return mode
    _, mode = _buckling_mode(mesh, bc)
    mode = mode * math.sqrt(2.0)
    if (mesh.Q @ mode)[mesh.centre] < 0:
        mode = -mode
    mode.setflags(write=False)
    _UP_MODES.insert(0, (mesh, bc, mode))
    del _UP_MODES[16:]
    return mode


class Continuation:
    """Pseudo-arclength continuation of one branch of ``system`` in ``param``.

    start: an equilibrium on the branch (any mesh; it is transferred to ``system``).
    param: "alpha" (profile amplitude, eps fixed at start.eps) or "eps" (alpha fixed).
    direction: +1 or -1, the initial sense of travel in the parameter.
    h0, h_max: initial and largest arclength step (weighted norm); defaults scale with
    sqrt(eps).
    """

    def __init__(self, system: EquilibriumSystem, start: Equilibrium, param: Param = "alpha", direction: int = +1, *,
                 h0: float | None = None, h_max: float | None = None, tol: float = 1e-11):
        if param not in ("alpha", "eps"):
            raise ValueError(f"continuation parameter must be 'alpha' or 'eps', got {param!r}")
        self.system = system
        self.param = param
        self.alpha = start.alpha
        self.eps = start.eps
        self.tol = tol
        scale = 4.0 * math.pi * math.sqrt(self.eps)
        self.h = h0 if h0 is not None else 0.05 * scale
        self.h_max = h_max if h_max is not None else 60.0 * self.h
        self.h_min = 1e-7 * self.h
        self.d = self._weights(start)
        self.mode0 = up_mode(system.mesh, system.bc)
        x = state_on(system, start)
        p = self.alpha if param == "alpha" else self.eps
        X = np.concatenate([x, [p]])
        t = self._initial_tangent(X, float(np.sign(direction) or 1.0))
        self.current = self._state(X, t)
        self.steps = 0

    # -- pieces ------------------------------------------------------------------------
    def _weights(self, start: Equilibrium) -> np.ndarray:
        """Diagonal weights of the arclength norm: |X|^2 = int m^2 + theta_L^2 +
        (f^2 + v^2) / (4 f_ref) + p^2 * w_p, so all parts are measured as curvatures."""
        mesh = self.system.mesh
        N = mesh.size
        d = np.empty(self.system.n + 1)
        d[:N] = np.sqrt(mesh.w)
        d[N] = 1.0
        fref = max(abs(start.f), 10.0)
        d[N + 1] = d[N + 2] = 1.0 / (2.0 * math.sqrt(fref))
        d[-1] = 1.0 if self.param == "alpha" else 2.0 * math.pi / math.sqrt(self.eps)
        return d

    def params(self, X: np.ndarray) -> tuple[float, float]:
        return (float(X[-1]), self.eps) if self.param == "alpha" else (self.alpha, float(X[-1]))

    def _augmented(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        alpha, eps = self.params(X)
        R, J, Fa, Fe = self.system.evaluate(X[:-1], alpha, eps)
        Fp = Fa if self.param == "alpha" else Fe
        return R, np.column_stack([J, Fp])

    def _tangent(self, X: np.ndarray, orient: np.ndarray) -> np.ndarray:
        """Unit tangent at X, with positive component along ``orient`` (a row vector)."""
        _, JF = self._augmented(X)
        M = np.vstack([JF, orient])
        rhs = np.zeros(X.size)
        rhs[-1] = 1.0
        t = np.linalg.solve(M, rhs)
        return t / float(np.linalg.norm(self.d * t))

    def _initial_tangent(self, X: np.ndarray, direction: float) -> np.ndarray:
        """Unit null vector of [F_x F_p] at X, oriented so that p moves in ``direction``.

        At a fold the null vector has no p component; the orientation is then that of its
        largest (weighted) component, times ``direction``, so both senses are reachable.
        """
        _, JF = self._augmented(X)
        _, _, vt = np.linalg.svd(JF / self.d[None, :])
        t = vt[-1] / self.d
        t /= float(np.linalg.norm(self.d * t))
        if abs(t[-1]) > 1e-8:
            return t * math.copysign(1.0, t[-1]) * direction
        k = int(np.argmax(np.abs(self.d * t)))
        return t * math.copysign(1.0, t[k]) * direction

    def _scale(self, X: np.ndarray) -> np.ndarray:
        alpha, eps = self.params(X)
        sc = self.system.unknown_scale(X[:-1], eps)
        p_scale = max(abs(alpha), math.sqrt(eps)) if self.param == "alpha" else eps
        return np.concatenate([sc, [p_scale]])

    def _correct(self, X_guess: np.ndarray, normal: np.ndarray, offset: float,
                 max_iter: int = 10) -> tuple[np.ndarray, int]:
        """Newton on F(X) = 0, normal . X = offset. Raises NoEquilibrium on failure."""
        X = X_guess.copy()
        for it in range(1, max_iter + 1):
            R, JF = self._augmented(X)
            G = np.concatenate([R, [normal @ X - offset]])
            try:
                dX = np.linalg.solve(np.vstack([JF, normal]), -G)
            except np.linalg.LinAlgError:
                raise NoEquilibrium("singular corrector matrix") from None
            if not np.all(np.isfinite(dX)):
                raise NoEquilibrium("non-finite corrector update")
            X += dX
            step = float(np.max(np.abs(dX) / self._scale(X)))
            if step > 0.5 and it > 3:
                raise NoEquilibrium("corrector diverging")
            if step < self.tol:
                return X, it
        raise NoEquilibrium(f"corrector did not converge in {max_iter} iterations")

    def _state(self, X: np.ndarray, t: np.ndarray) -> BranchState:
        alpha, eps = self.params(X)
        eq = make_equilibrium(self.system, X[:-1], alpha, eps)
        st = stability(eq, 2)
        return BranchState(X, t, alpha, eps, float(st.eigenvalues[0]), float(st.eigenvalues[-1]),
                           eq.centre_height, 0.5 * float(self.system.mesh.w @ (eq.theta * self.mode0)), eq)

    def solve_at(self, base: BranchState, sigma: float, guess: np.ndarray | None = None) -> BranchState:
        """The branch point at arclength ``sigma`` from ``base`` along base's tangent
        hyperplanes (used to locate events between two accepted points)."""
        normal = self.d**2 * base.tangent
        X0 = base.X + sigma * base.tangent if guess is None else guess
        X, _ = self._correct(X0, normal, normal @ base.X + sigma)
        t = self._tangent(X, normal)
        return self._state(X, t)

    def step(self) -> BranchState:
        """One accepted arclength step from the current point (adapting its length)."""
        A = self.current
        normal = self.d**2 * A.tangent
        h = self.h
        while True:
            if h < self.h_min:
                raise NoEquilibrium(f"continuation step fell below {self.h_min:.3g} at {self.param} = {A.X[-1]:.6g}")
            X_pred = A.X + h * A.tangent
            try:
                X, its = self._correct(X_pred, normal, normal @ X_pred)
                t = self._tangent(X, normal)
            except NoEquilibrium:
                h *= 0.5
                continue
            cosang = float((self.d * t) @ (self.d * A.tangent))
            angle = math.acos(max(-1.0, min(1.0, cosang)))
            if angle > 0.3:
                h *= 0.5
                continue
            B = self._state(X, t)
            if abs(B.lambda_min - A.lambda_min) > 0.25 * max(abs(A.lambda_min), 10.0) and h > 4 * self.h_min:
                h *= 0.5
                continue
            break
        grow = 1.6 if its <= 2 else (1.25 if its == 3 else (1.0 if its == 4 else 0.6))
        if angle > 0.15:
            grow = min(grow, 0.8)
        self.h = min(self.h_max, h * grow)
        self.current = B
        self.steps += 1
        return B


# -- events -----------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CriticalPoint:
    """Where a branch loses the state it started in.

    kind: "fold" (dp/dsigma = 0 with a stability change), "branch-point" (lambda_min = 0
    with p monotone), "flattening" (dp/dsigma = 0 with the state stable on both sides: the
    up and down branches merging, as for a profile without mode-0 part), "crossing" (the
    mode-0 amplitude passed 0 with no loss of stability). The names match ``sim.shallow``'s mechanisms.
    state: the located point. before: the last accepted point before it.
    """

    kind: str
    state: BranchState
    before: BranchState
    steps: int

    @property
    def transition(self) -> Transition:
        return {
            "fold": Transition.SYMMETRIC_SNAP,
            "branch-point": Transition.ASYMMETRIC_SNAP,
            "flattening": Transition.CONTINUOUS,
            "crossing": Transition.CONTINUOUS,
        }[self.kind]


def _interpolated_state(cont: Continuation, lo: BranchState, hi: BranchState, frac: float) -> BranchState:
    X = lo.X + frac * (hi.X - lo.X)
    t = lo.tangent + frac * (hi.tangent - lo.tangent)
    return cont._state(X, t / float(np.linalg.norm(cont.d * t)))


def _locate(cont: Continuation, A: BranchState, B: BranchState, monitor, rtol: float, with_bracket: bool = False):
    """Root of monitor(state) between accepted points A and B (monitor(A), monitor(B) of
    opposite signs), in the arclength sigma of the hyperplanes t_A . (X - X_A) = sigma.

    Branch points are singular points of the arclength system, so the root is never
    evaluated directly: each iteration evaluates the monitor at sigma_hat -/+ delta around the
    secant estimate sigma_hat (delta >= rtol * |sigma_B|), keeping the corrector away from the
    singularity, and the final root is the linear interpolant between the last two points
    bracketing it (error O(delta^2)). The returned state is interpolated there; with
    ``with_bracket`` the two bracketing states are returned too.
    """
    normal = cont.d**2 * A.tangent
    sigma_B = float(normal @ (B.X - A.X))
    lo, hi = (0.0, A, monitor(A)), (sigma_B, B, monitor(B))
    if lo[2] == 0.0 or hi[2] == 0.0:
        hit = A if lo[2] == 0.0 else B
        return (hit, hit, hit) if with_bracket else hit
    delta_min = max(rtol, 1e-12) * abs(sigma_B)

    def evaluate(sigma: float):
        frac = (sigma - lo[0]) / (hi[0] - lo[0])
        guess = lo[1].X + frac * (hi[1].X - lo[1].X)
        st = cont.solve_at(A, sigma, guess)
        return sigma, st, monitor(st)

    for _ in range(60):
        width = hi[0] - lo[0]
        if abs(width) <= 2.05 * delta_min:
            break
        est = lo[0] - lo[2] * width / (hi[2] - lo[2])
        delta = max(delta_min, 1e-3 * abs(width)) * math.copysign(1.0, width)
        # keep both probes strictly inside the bracket
        est = min(max(est, lo[0] + 1.5 * delta), hi[0] - 1.5 * delta) if width > 0 else \
            max(min(est, lo[0] + 1.5 * delta), hi[0] - 1.5 * delta)
        points = []
        for sigma in (est - delta, est + delta):
            try:
                points.append(evaluate(sigma))
            except NoEquilibrium:
                continue
        if not points:
            delta_min *= 10.0
            continue
        for p in sorted(points, key=lambda q: q[0] * math.copysign(1.0, width)):
            if p[2] == 0.0:
                return (p[1], p[1], p[1]) if with_bracket else p[1]
            if (p[2] > 0) == (lo[2] > 0):
                lo = p
            else:
                hi = p
                break
    frac = lo[2] / (lo[2] - hi[2])
    state = _interpolated_state(cont, lo[1], hi[1], frac)
    if with_bracket:
        return state, lo[1], hi[1]
    return state


def find_critical_point(cont: Continuation, *, p_limit: float, max_steps: int = 600, rtol: float = 1e-9,
                        watch_crossing: bool = True) -> CriticalPoint | None:
    """Follow ``cont`` until the state it started in is lost; None if the parameter passes
    ``p_limit`` first (in the direction of travel). The start must be stable."""
    A = cont.current
    if A.lambda_min <= 0.0:
        raise ValueError(f"the starting state is not stable (lambda_min = {A.lambda_min:.4g})")
    tau0 = math.copysign(1.0, A.tau)
    h_sign = math.copysign(1.0, A.mode0_amplitude) if A.mode0_amplitude != 0.0 else 0.0
    restarts = 0
    for _ in range(max_steps):
        B = cont.step()
        fold = B.tau * tau0 <= 0.0
        lost = B.lambda_min <= 0.0
        crossed = watch_crossing and h_sign != 0.0 and B.mode0_amplitude * h_sign <= 0.0
        if lost and not fold:
            st, lo, hi = _locate(cont, A, B, lambda s: s.lambda_min, rtol, with_bracket=True)
            gap = float(np.linalg.norm(cont.d * (hi.X - lo.X)))
            dsigma = abs(float((cont.d**2 * A.tangent) @ (hi.X - lo.X)))
            # A genuine branch point lies on a smooth branch along which p keeps moving.
            smooth = gap <= 3.0 * dsigma + 1e-12 and min(lo.tau * tau0, hi.tau * tau0) > 0.5 * abs(A.tau)
            if smooth or restarts >= 6:
                return CriticalPoint("branch-point", st, A, cont.steps)
            # Otherwise the step jumped the gap of an imperfect (unfolded) branch point: the
            # followed branch folds just after ``lo``. Resume there with steps below the gap.
            restarts += 1
            cont.current = lo
            cont.h = max(0.1 * gap, 10.0 * cont.h_min)
            A = lo
            continue
        if fold:
            st = _locate(cont, A, B, lambda s: s.tau * tau0, rtol)
            return CriticalPoint("fold" if lost else "flattening", st, A, cont.steps)
        if crossed:
            st = _locate(cont, A, B, lambda s: s.mode0_amplitude * h_sign, rtol)
            return CriticalPoint("crossing", st, A, cont.steps)
        if (B.X[-1] - p_limit) * tau0 >= 0.0:
            return None
        A = B
    raise NoEquilibrium(f"no critical point within {max_steps} continuation steps")


def follow(start: Equilibrium, param: Param, target: float, *, system: EquilibriumSystem | None = None,
           max_steps: int = 600, **kw) -> tuple[Equilibrium, list[BranchState]]:
    """Continue ``start`` in ``param`` ("alpha" or "eps") until the branch first reaches
    ``target``; returns the equilibrium at exactly ``target`` and the accepted points on the
    way (:class:`BranchState`, with stability). Folds on the way are passed, so the returned
    state may lie beyond one (check its stability); raises :class:`NoEquilibrium` if
    ``max_steps`` steps do not reach ``target``. ``kw`` go to :class:`Continuation`.
    """
    system = system or start.system
    p0 = start.alpha if param == "alpha" else start.eps
    if target == p0:
        return start, []
    cont = Continuation(system, start, param, +1 if target > p0 else -1, **kw)
    path = [cont.current]
    A = cont.current
    for _ in range(max_steps):
        B = cont.step()
        path.append(B)
        if (B.X[-1] - target) * (A.X[-1] - target) <= 0.0:
            st = _locate(cont, A, B, lambda s: s.X[-1] - target, 1e-12)
            alpha, eps = (target, cont.eps) if param == "alpha" else (cont.alpha, target)
            x, its = system.newton(st.X[:-1], alpha, eps)
            return make_equilibrium(system, x, alpha, eps, its), path
        A = B
    raise NoEquilibrium(f"{param} did not reach {target:g} within {max_steps} continuation steps")


# -- the threshold of a stimulated arch ---------------------------------------------------


@dataclass(frozen=True, eq=False)
class NonlinearThreshold:
    """Result of :func:`nonlinear_threshold` (alpha in 1/L, energies in B/L).

    critical: the located critical point (None when alpha_max was reached first).
    up: the equilibrium at threshold on the followed (up) branch; down: the equilibrium on the
    down branch at the same (eps, alpha) (None for continuous transitions or when absent).
    energy_release: up.energy - down.energy (0 for continuous, NaN when undefined).
    eps_fab: end shortening of the stress-free state with kbar = alpha_th p (f = 0).
    sign: +1 if the profile was used as given, -1 if it was reversed to oppose the up state.
    """

    critical: CriticalPoint | None
    up: Equilibrium | None
    down: Equilibrium | None
    energy_release: float
    eps_fab: float
    sign: float
    profile: Profile
    notes: tuple[str, ...] = ()
    symmetric: bool = False

    @property
    def alpha(self) -> float:
        return math.nan if self.critical is None else self.critical.state.alpha

    @property
    def transition(self) -> Transition:
        """The critical point's transition, with a fold labelled by the profile's symmetry."""
        if self.critical is None:
            return Transition.NONE
        return snap_transition(self.critical.kind, self.symmetric)


def mirror_symmetric(profile: Profile, bc: BC, n: int = 4001) -> bool:
    """p(s) = p(-s) (to 1e-12 of its peak-to-peak), on clamped or pinned ends; sampled away
    from the breakpoints, where a right-continuous jump and its mirror image differ."""
    if bc is BC.MIXED:
        return False
    s = np.linspace(-0.5, 0.5, n) + 0.5 / (n * math.pi)
    s = s[np.abs(s) < 0.5]
    bp = np.asarray(getattr(profile, "breakpoints", np.empty(0)), dtype=float)
    if bp.size:
        s = s[np.min(np.abs(np.abs(s)[:, None] - np.abs(bp)[None, :]), axis=1) > 1e-9]
    p, q = profile(s), profile(-s)
    return bool(np.max(np.abs(p - q)) <= 1e-12 * max(float(np.ptp(p)), 1e-300))


def _opposing_sign(up: Equilibrium, profile: Profile) -> float:
    """-1 if the profile (at positive amplitude) supports the up state, else +1.

    up: the unstimulated up arch on the profile's own mesh (jumps of p on element edges).
    Uses dE_up/dalpha at alpha = 0, -int m p = -(m P)|_{+1/2} - int (f sin + v cos) P
    (integrated by parts against the exact P, smooth inside every element of this mesh):
    positive when the stimulation opposes the state. To first order this is the sign of the
    shallow theory's mode-0 amplitude a_0 (int kappa_0 p = 2 f_0 a_0).
    """
    from sim.elastica import profile_integral

    P = profile_integral(profile, up.s)
    mesh = up.system.mesh
    g = up.f * np.sin(up.theta) + up.v * np.cos(up.theta)
    int_mp = float(up.m[-1] * P[-1] + mesh.w @ (g * P))
    scale = math.sqrt(float(mesh.w @ (up.m * up.m))) * max(float(np.max(np.abs(P))), 1e-300)
    return -1.0 if int_mp > 1e-9 * scale else 1.0


def _on_system(system: EquilibriumSystem, eq: Equilibrium) -> Equilibrium:
    """``eq`` (alpha = 0) transferred to ``system``'s mesh and polished by Newton there."""
    x, its = system.newton(state_on(system, eq), 0.0, eq.eps)
    return make_equilibrium(system, x, 0.0, eq.eps, its)


def nonlinear_threshold(profile: Profile, bc: BC | str, eps: float, *, tol: float = 1e-6,
                        mesh: MeshSpec | None = None, alpha_max_per_sqrt_eps: float = 3000.0,
                        energy: bool = True, passive: bool = True) -> NonlinearThreshold:
    """Threshold amplitude of kbar = alpha * p (p normalised to peak-to-peak 1) on the
    pre-buckled up arch, with the stimulation's sign chosen to oppose the up state.

    tol: relative accuracy of the located alpha (the events are located to tol / 1000 of a
    step in arclength; the discretisation error is set by ``mesh``).
    """
    bc = BC.parse(bc)
    ptp = float(getattr(profile, "ptp", math.nan))
    notes: list[str] = []
    # A constant profile (ptp 0) is used as it is, alpha its kbar, as the shallow theory does
    # (labctl.profiles: normalised() leaves it unchanged): pinned and mixed ends feel it.
    if not (ptp >= 0.0 and math.isfinite(ptp)):
        return NonlinearThreshold(None, None, None, math.nan, math.nan, 1.0, profile,
                                  (f"the profile's peak-to-peak amplitude is {ptp!r}: not a finite profile",))
    if ptp == 0.0 and not float(np.max(np.abs(profile(np.linspace(-0.5, 0.5, 101))))) > 0.0:
        return NonlinearThreshold(None, None, None, math.nan, math.nan, 1.0, profile,
                                  ("the profile is zero: nothing to stimulate with",))
    base_profile = profile.normalised()
    up0 = equilibrium_basic(bc, eps, up=True, mesh=mesh)
    sign = _opposing_sign(_on_system(system_for(Kbar(base_profile, 0.0), bc, mesh), up0), base_profile)
    used = base_profile if sign > 0 else base_profile.scaled(-1.0, name=base_profile.name)
    system = system_for(Kbar(used, 0.0), bc, mesh)
    start = _on_system(system, up0)
    cont = Continuation(system, start, "alpha", +1)
    alpha_max = alpha_max_per_sqrt_eps * math.sqrt(eps)
    try:
        crit = find_critical_point(cont, p_limit=alpha_max, rtol=min(1e-3 * tol, 1e-8))
    except NoEquilibrium as exc:
        return NonlinearThreshold(None, None, None, math.nan, math.nan, sign, used,
                                  (f"branch not followed to a threshold: {exc}",))
    if crit is None:
        return NonlinearThreshold(None, None, None, math.nan, math.nan, sign, used,
                                  (f"no loss of the up state up to alpha = {alpha_max:.4g}",))
    up = crit.state.equilibrium
    alpha_th = crit.state.alpha
    down = None
    release = 0.0
    if crit.transition is not Transition.CONTINUOUS and energy:
        try:
            down0 = _on_system(system, flipped(up0))
            down, _ = follow(down0, "alpha", alpha_th)
            release = up.energy - down.energy
            if stability(down, 1).lambda_min <= 0.0:
                notes.append("the down state at threshold is not stable")
        except NoEquilibrium as exc:
            notes.append(f"down branch not found at threshold: {exc}")
            release = math.nan
    eps_fab = math.nan
    if passive:
        try:
            eps_fab = natural_state(Kbar(used, alpha_th), bc, mesh=mesh).eps
        except NoEquilibrium as exc:
            notes.append(f"stress-free state not found: {exc}")
    return NonlinearThreshold(crit, up, down, release, eps_fab, sign, used, tuple(notes), mirror_symmetric(used, bc))


def analyse(profile: Profile, bc: BC | str, eps: float, *, tol: float = 1e-6, mesh: MeshSpec | None = None,
            alpha_max_per_sqrt_eps: float = 3000.0) -> TheoryResult:
    """Nonlinear (inextensible elastica) threshold analysis, method "nonlinear".

    Same conventions as the shallow theory: p normalised to peak-to-peak 1, alpha the
    peak-to-peak kbar amplitude in 1/L, the pre-buckled arch in its up state and the
    stimulation opposing it, threshold alpha > 0; energy release in B/L; passive ratio
    eps_th / eps_fab at alpha = alpha_th, where eps_th = eps by construction (the threshold
    set in the (alpha, eps) plane is one curve) and eps_fab is the end shortening of the
    stress-free (f = 0) state with natural curvature alpha_th p.
    """
    bc = BC.parse(bc)
    if not (0.0 < float(eps) < 1.0):
        raise ValueError(f"eps (end shortening / L) must be in (0, 1), got {eps!r}")
    res = nonlinear_threshold(profile, bc, eps, tol=tol, mesh=mesh, alpha_max_per_sqrt_eps=alpha_max_per_sqrt_eps)
    name = getattr(profile, "name", "profile")
    details: dict = {"notes": list(res.notes)}
    extras: dict = {"mechanism": None, "opposes": None, "f_after_snap": None, "eps_fab_per_alpha2": None,
                    "nonlinear": details}
    if res.critical is None:
        return TheoryResult(bc.value, float(eps), "nonlinear", name, None, math.nan, math.nan, math.nan, extras)
    st = res.critical.state
    alpha = st.alpha
    continuous = res.transition is Transition.CONTINUOUS
    th = Threshold(alpha, alpha / math.sqrt(eps), st.f, res.transition)
    extras.update({
        "mechanism": mechanism_label(res.critical.kind),
        "opposes": None if continuous else ("up" if res.sign > 0 else "down"),
        "f_after_snap": None if res.down is None else res.down.f,
        "eps_fab_per_alpha2": res.eps_fab / alpha**2 if math.isfinite(res.eps_fab) else None,
    })
    details.update({
        "lambda_min_at_threshold": st.lambda_min,
        "centre_height_at_threshold": st.centre_height,
        "clamp_moment_left_at_threshold": res.up.clamp_moment_left,
        "eps_fab": res.eps_fab if math.isfinite(res.eps_fab) else None,
        "mesh_nodes": int(res.up.s.size),
        "continuation_steps": res.critical.steps,
    })
    release = res.energy_release
    passive = eps / res.eps_fab if math.isfinite(res.eps_fab) and res.eps_fab > 0 else math.nan
    return TheoryResult(bc.value, float(eps), "nonlinear", name, th, release / alpha**2, release / eps, passive, extras)
