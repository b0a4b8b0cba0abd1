"""Static equilibria of the discrete rod, their stability, and the rod's own threshold.

These are the exact fixed points of :class:`sim.rod.Rod` (same grid, same energy), so the
dynamics can be checked against them and the rod's discretisation error read off directly:

- :func:`solve_static`: Newton on the N + 2 equations (K theta - b)_k
  - h (f sin theta_k + v cos theta_k) = 0 (moment balance of segment k, f and v the
  multipliers of the two end constraints) and g(theta) = 0. Dense (N+2)-square solves:
  N <= 400 costs well under a few milliseconds per iteration and the Jacobian (tridiagonal
  plus two dense borders, indefinite under compression) needs pivoting anyway.
- :func:`stability`: the smallest eigenvalue of the Hessian of the Lagrangian restricted to
  the tangent space of the two constraints, divided by h so that it approximates the
  continuous operator's eigenvalue (mesh independent). Negative means unstable.
- :func:`rod_threshold`: pseudo-arclength continuation of R(theta, f, v, alpha) = 0 from
  the arch buckled under the base kbar, in the direction in which the stimulation raises f
  (it opposes the state, PHYSICS.md section 3), so folds are passed without special
  treatment (PHYSICS.md section 6). The fixed-alpha Jacobian is the bordered (KKT) matrix of
  the constrained Hessian, so the sign of its determinant flips exactly when a constrained
  eigenvalue crosses zero, at a fold and at a branch point alike; that sign is watched along
  the branch and the crossing located between the two converged points that straddle it, by
  false position (Illinois) on the determinant relative to the bracket start, interpolating
  between the bracket's ends rather than correcting at the critical point (at a branch point
  the corrector's own system is singular there: see :func:`_locate`). A fold (alpha
  stationary along the branch there) is a symmetric snap, a branch point (alpha moving) an
  asymmetric one; a branch whose base-state
  amplitude q = <theta, theta_start> / <theta_start, theta_start> falls to 0 without any
  crossing has gone over continuously. Dense (N+3)-square solves: O(N^3), about 50 ms at
  N = 100, 0.2 s at N = 200 (bench/rod_rows.py). This is the rod's threshold at its N, to
  measure its discretisation error (it converges at second order to the continuation
  solver's value); quote physical thresholds from sim.continuation.

Units as in :mod:`sim.rod_grid`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import brentq

from sim.rod_grid import RodGrid
from sim.theory_result import Transition


class StaticConvergenceError(RuntimeError):
    """Newton did not reach an equilibrium (no solution nearby, or a singular point)."""


@dataclass(frozen=True)
class StaticState:
    """An equilibrium of the discrete rod.

    theta: segment angles, shape (N,), rad. f, v: compressive and vertical end forces, B/L^2
    (PHYSICS.md section 2 signs: B theta'' + F sin theta + V cos theta = B kbar').
    iterations: Newton iterations used.
    """

    theta: np.ndarray
    f: float
    v: float
    iterations: int


def static_residual(grid: RodGrid, theta: np.ndarray, f: float, v: float, b: np.ndarray,
                    eps: float) -> tuple[np.ndarray, np.ndarray]:
    """(moment residual (N,), end gap (2,)) of the static equations."""
    r = grid.apply_bending(theta) - b - grid.h * (f * np.sin(theta) + v * np.cos(theta))
    return r, grid.end_gap(theta, eps)


def _jacobian(grid: RodGrid, theta: np.ndarray, f: float, v: float) -> np.ndarray:
    n, h = grid.n_segments, grid.h
    c, s = np.cos(theta), np.sin(theta)
    jac = np.zeros((n + 2, n + 2))
    jac[:n, :n] = grid.bending_matrix()
    jac[np.arange(n), np.arange(n)] -= h * (f * c - v * s)
    jac[:n, n] = -h * s
    jac[:n, n + 1] = -h * c
    jac[n, :n] = -h * s
    jac[n + 1, :n] = h * c
    return jac


def solve_static(grid: RodGrid, kbar_nodes: np.ndarray, eps: float, theta_guess: np.ndarray,
                 f_guess: float | None = None, v_guess: float = 0.0, *, tol: float = 1e-11,
                 max_iter: int = 40) -> StaticState:
    """Equilibrium nearest (in Newton's sense) to ``theta_guess``.

    kbar_nodes: (N+1,) preferred curvature on the nodes (:meth:`RodGrid.node_kbar`), 1/L.
    tol: on the max-norm of the residual (moment imbalance per segment, B/L, and end gap, L);
        a Newton step below 1e-13 relative also ends the iteration (round-off floor).
    Raises StaticConvergenceError when Newton with backtracking fails.
    """
    n = grid.n_segments
    theta = np.array(theta_guess, dtype=float)
    if theta.shape != (n,):
        raise ValueError(f"theta_guess must have shape ({n},), got {theta.shape}")
    b = grid.kbar_force(kbar_nodes)
    f = 4.0 * np.pi**2 if f_guess is None else float(f_guess)
    v = float(v_guess)

    def norm(theta, f, v):
        r, g = static_residual(grid, theta, f, v, b, eps)
        return max(float(np.max(np.abs(r))), float(np.max(np.abs(g))))

    res = norm(theta, f, v)
    for it in range(1, max_iter + 1):
        if res <= tol:
            return StaticState(theta, f, v, it - 1)
        r, g = static_residual(grid, theta, f, v, b, eps)
        step = np.linalg.solve(_jacobian(grid, theta, f, v), -np.concatenate([r, g]))
        lam = 1.0
        while True:
            trial = (theta + lam * step[:n], f + lam * step[n], v + lam * step[n + 1])
            trial_res = norm(*trial)
            if trial_res < res or lam < 1e-3:
                break
            lam *= 0.5
        if not np.isfinite(trial_res):
            raise StaticConvergenceError(f"Newton diverged at iteration {it}")
        if _negligible(step, theta, f):
            # At the round-off floor (the residual of K theta grows like 1/h^2 * 1e-16).
            return StaticState(*trial, it)
        if lam < 1e-3 and trial_res >= res:
            raise StaticConvergenceError(f"Newton stalled at residual {res:.3e} (iteration {it})")
        theta, f, v = trial
        res = trial_res
    if res <= tol:
        return StaticState(theta, f, v, max_iter)
    raise StaticConvergenceError(f"Newton did not converge in {max_iter} iterations (residual {res:.3e})")


def _negligible(step: np.ndarray, theta: np.ndarray, f: float) -> bool:
    n = theta.size
    return bool(np.max(np.abs(step[:n])) <= 1e-13 * (1.0 + np.max(np.abs(theta)))
                and np.max(np.abs(step[n:])) <= 1e-13 * (1.0 + abs(f)))


def stability(grid: RodGrid, theta: np.ndarray, f: float, v: float) -> float:
    """Smallest eigenvalue of the constrained Hessian divided by h (> 0: stable)."""
    return float(_constrained_eigs(grid, theta, f, v, 1)[0][0])


def _constrained_eigs(grid: RodGrid, theta, f, v, count):
    h = grid.h
    hess = grid.bending_matrix()
    hess[np.diag_indices_from(hess)] -= h * (f * np.cos(theta) - v * np.sin(theta))
    cons = np.stack([-np.sin(theta), np.cos(theta)], axis=1)
    q, _ = np.linalg.qr(cons, mode="complete")
    z = q[:, 2:]
    red = z.T @ hess @ z
    vals, vecs = scipy.linalg.eigh(red, subset_by_index=[0, count - 1])
    return vals / h, z @ vecs


def first_mode(grid: RodGrid) -> tuple[float, np.ndarray]:
    """Euler buckling of the straight rod: (f_0, theta_0 (N,)) of the lowest mode, normalised
    to <theta^2/2> = 1 (h sum theta^2 / 2 = 1) and signed so the centre rises."""
    n, h = grid.n_segments, grid.h
    k = grid.bending_matrix()
    # Linearised vertical constraint sum theta = 0 (horizontal one is second order).
    q, _ = np.linalg.qr(np.ones((n, 1)), mode="complete")
    z = q[:, 1:]
    vals, vecs = scipy.linalg.eigh(z.T @ k @ z, subset_by_index=[0, 0])
    mode = z @ vecs[:, 0]
    mode /= np.sqrt(h * np.sum(mode**2) / 2.0)
    if grid.height_at(mode, 0.0) < 0:
        mode = -mode
    return float(vals[0] / h), mode


def buckled(grid: RodGrid, eps: float, kbar_nodes: np.ndarray | None = None, direction: int = 1) -> StaticState:
    """The buckled arch (up for direction=+1, down for -1) at compression eps.

    Starts Newton from the shallow first mode scaled to eps (continuing in eps for large
    compressions) with kbar = 0, then continues to ``kbar_nodes`` if given."""
    if not 0.0 < eps < 1.0:
        raise ValueError(f"eps must be in (0, 1), got {eps!r}")
    if direction not in (1, -1):
        raise ValueError(f"direction must be +1 or -1, got {direction!r}")
    f0, mode = first_mode(grid)
    zero = np.zeros(grid.n_segments + 1)
    steps = max(1, int(np.ceil(eps / 0.03)))
    state = None
    for e in np.linspace(eps / steps, eps, steps):
        guess = direction * np.sqrt(e) * mode if state is None else state.theta * np.sqrt(e / prev)
        state = solve_static(grid, zero, e, guess, f0 if state is None else state.f, 0.0)
        prev = e
    if kbar_nodes is not None and np.any(kbar_nodes != 0):
        kb = np.asarray(kbar_nodes, dtype=float)
        for frac in np.linspace(0.25, 1.0, 4):
            state = solve_static(grid, frac * kb, eps, state.theta, state.f, state.v)
    return state


@dataclass(frozen=True)
class RodThreshold:
    """The discrete rod's threshold along the branch from the arch it starts in.

    alpha: amplitude of kbar = base + alpha p at threshold, 1/L (its sign is the one that
        opposes the starting state: the branch is followed from alpha = 0 in the direction
        that lowers the base-state amplitude).
    f, v: end forces there, B/L^2.
    transition: fold -> SYMMETRIC_SNAP (the growing mode inherits the base state's symmetry),
        branch point -> ASYMMETRIC_SNAP, no loss of stability before the state goes over ->
        CONTINUOUS (alpha is then the largest amplitude on the branch, where it merges).
    q: base-state amplitude <theta, theta_start> / <theta_start, theta_start> there.
    theta: (N,) shape at threshold. points: continuation points used (cost measure).
    """

    alpha: float
    f: float
    v: float
    transition: Transition
    q: float
    theta: np.ndarray
    points: int


class _Branch:
    """Pseudo-arclength continuation of R(theta, f, v, alpha) = 0 in X = (theta, f, v, alpha)."""

    def __init__(self, grid: RodGrid, b0: np.ndarray, bp: np.ndarray, eps: float, alpha_scale: float):
        self.grid, self.b0, self.bp, self.eps = grid, b0, bp, eps
        n = grid.n_segments
        # Scaled arclength: theta in units of sqrt(eps) (RMS), alpha in alpha_scale; f, v
        # ride along with a small weight so the metric stays definite.
        self.weight = np.concatenate([np.full(n, grid.h / eps), [1e-6, 1e-6], [1.0 / alpha_scale**2]])
        self.n = n

    def residual(self, x: np.ndarray) -> np.ndarray:
        n, grid = self.n, self.grid
        theta, f, v, alpha = x[:n], x[n], x[n + 1], x[n + 2]
        r = grid.apply_bending(theta) - self.b0 - alpha * self.bp - grid.h * (f * np.sin(theta) + v * np.cos(theta))
        return np.concatenate([r, grid.end_gap(theta, self.eps)])

    def static_jacobian(self, x: np.ndarray) -> np.ndarray:
        n = self.n
        return _jacobian(self.grid, x[:n], x[n], x[n + 1])

    def full_jacobian(self, x: np.ndarray) -> np.ndarray:
        n = self.n
        jac = np.zeros((n + 2, n + 3))
        jac[:, : n + 2] = self.static_jacobian(x)
        jac[:n, n + 2] = -self.bp
        return jac

    def tangent(self, x: np.ndarray, previous: np.ndarray) -> np.ndarray:
        jac = np.vstack([self.full_jacobian(x), (self.weight * previous)[None, :]])
        rhs = np.zeros(self.n + 3)
        rhs[-1] = 1.0
        t = np.linalg.solve(jac, rhs)
        return t / np.sqrt(np.sum(self.weight * t * t))

    def correct(self, x_pred: np.ndarray, normal: np.ndarray, max_iter: int = 12) -> tuple[np.ndarray, int]:
        """Newton on R = 0 within the hyperplane normal.W.(x - x_pred) = 0."""
        x = x_pred.copy()
        wn = self.weight * normal
        for it in range(1, max_iter + 1):
            res = np.concatenate([self.residual(x), [wn @ (x - x_pred)]])
            if it > 1 and np.max(np.abs(res)) <= 1e-12:
                # Residual at round-off: near a branch point the extended Jacobian is nearly
                # singular and the Newton step is round-off amplified, not a real correction.
                return x, it - 1
            jac = np.vstack([self.full_jacobian(x), wn[None, :]])
            dx = np.linalg.solve(jac, -res)
            x = x + dx
            if not np.all(np.isfinite(x)):
                break
            if np.sqrt(np.sum(self.weight * dx * dx)) <= 1e-11:
                return x, it
        raise StaticConvergenceError("branch corrector did not converge")

    def det_sign_log(self, x: np.ndarray) -> tuple[float, float]:
        """sign and log|det| of the fixed-alpha Jacobian: its sign flips exactly when an
        eigenvalue of the constrained Hessian crosses zero."""
        return tuple(np.linalg.slogdet(self.static_jacobian(x)))


def rod_threshold(grid: RodGrid, profile_nodes: np.ndarray, eps: float, *, base_nodes: np.ndarray | None = None,
                  direction: int = 1, ds_max: float = 0.1, xtol: float = 1e-10,
                  alpha_limit: float | None = None) -> RodThreshold:
    """Threshold of kbar = base + alpha p for the discrete rod, from the arch buckled in
    ``direction`` under kbar = base.

    profile_nodes, base_nodes: (N+1,) node values (:meth:`RodGrid.node_kbar`).
    ds_max: largest continuation step in the scaled arclength (theta in sqrt(eps), alpha in
        10 sqrt(eps)). xtol: width of the final bracket of the critical point relative to the
        continuation step (the critical point, interpolated between the bracket's ends, is then
        within ~(xtol ds)^2 of the true one; at a branch point the bracket stops earlier, where
        the corrector meets the singular point's round-off, typically at 1e-8 - 1e-12 of ds).
    alpha_limit: give up (ValueError) when |alpha| exceeds it (default 200 sqrt(eps)).
    Raises StaticConvergenceError if the branch cannot be followed.
    """
    n = grid.n_segments
    base = np.zeros(n + 1) if base_nodes is None else np.asarray(base_nodes, dtype=float)
    b0 = grid.kbar_force(base)
    bp = grid.kbar_force(np.asarray(profile_nodes, dtype=float))
    start = buckled(grid, eps, base, direction)
    alpha_scale = 10.0 * np.sqrt(eps)
    limit = 200.0 * np.sqrt(eps) if alpha_limit is None else float(alpha_limit)
    branch = _Branch(grid, b0, bp, eps, alpha_scale)
    theta0 = start.theta

    def q_of(x):
        return float(x[:n] @ theta0 / (theta0 @ theta0))

    x = np.concatenate([theta0, [start.f, start.v, 0.0]])
    # Initial direction: stimulation that opposes the state raises f (PHYSICS.md section 3);
    # for a profile that leaves f stationary (antisymmetric), alpha > 0.
    t_guess = np.zeros(n + 3)
    t_guess[n + 2] = 1.0
    tau = branch.tangent(x, t_guess)
    df_dalpha = tau[n] / tau[n + 2]
    if df_dalpha < -1e-6 * alpha_scale**-1 * start.f or (abs(df_dalpha) <= 1e-6 * start.f / alpha_scale
                                                          and tau[n + 2] < 0):
        tau = -tau
    sign0, _ = branch.det_sign_log(x)
    ds = 0.25 * ds_max
    points = 1
    while abs(x[n + 2]) <= limit:
        try:
            x_new, iters = branch.correct(x + ds * tau, tau)
        except (StaticConvergenceError, np.linalg.LinAlgError):
            if ds < 1e-8:
                raise StaticConvergenceError(f"branch lost at alpha = {x[n + 2]:.6g}") from None
            ds *= 0.3
            continue
        points += 1
        tau_new = branch.tangent(x_new, tau)
        sign, _ = branch.det_sign_log(x_new)
        if sign != sign0:
            return _locate(branch, x, tau, ds, x_new, sign0, q_of, points, xtol)
        if q_of(x_new) <= _Q_OVER:
            return _gone_over(branch, x, tau, ds, q_of, points)
        x, tau = x_new, tau_new
        ds = min(ds_max, ds * (1.5 if iters <= 3 else 0.7))
    raise ValueError(f"no loss of stability up to |alpha| = {limit:.4g}")


def _locate(branch: _Branch, x0, tau0, ds, x1, sign0, q_of, points, xtol) -> RodThreshold:
    """The critical point between two converged points of the branch, x0 (hyperplane
    parameter sigma = 0) and x1 (sigma = ds), across which the determinant's sign flips.

    At a branch point the corrector's extended Jacobian is itself singular (two branches
    cross there): a corrector run at the critical point amplifies round-off in the null
    direction and does not converge. So the critical point is never corrected: the bracket
    [lo, hi] of converged points is shrunk by the Illinois variant of false position on the
    test function d(sigma) = det J(sigma) / |det J(0)| (smooth, a simple zero at the critical
    point) until it is xtol * ds wide or the corrector no longer converges at the next trial
    point (the trial point is then within round-off reach of the singular point); the critical
    point is the linear interpolant of the two bracketing states at the zero of d's secant,
    within O(width^2) of the true one.
    """
    n = branch.n
    _, logdet0 = branch.det_sign_log(x0)

    def test(x) -> float:
        sign, logdet = branch.det_sign_log(x)
        return sign * sign0 * np.exp(np.clip(logdet - logdet0, -700, 700))

    lo, hi = (0.0, x0, 1.0), (ds, x1, test(x1))
    g_scale = [1.0, 1.0]  # Illinois: the weight of the end that stayed put twice
    last_kept = None
    evaluations = 0
    tol = max(xtol * ds, 1e-15)
    while hi[0] - lo[0] > tol:
        g_lo, g_hi = lo[2] * g_scale[0], hi[2] * g_scale[1]
        sigma = (lo[0] * g_hi - hi[0] * g_lo) / (g_hi - g_lo)
        width = hi[0] - lo[0]
        sigma = min(max(sigma, lo[0] + 1e-3 * width), hi[0] - 1e-3 * width)
        try:
            x, _ = branch.correct(x0 + sigma * tau0, tau0)
        except (StaticConvergenceError, np.linalg.LinAlgError):
            break
        evaluations += 1
        g = test(x)
        if g == 0.0:
            lo = hi = (sigma, x, 0.0)
            break
        if g > 0:
            lo = (sigma, x, g)
            kept = 1
        else:
            hi = (sigma, x, g)
            kept = 0
        g_scale = [1.0, 1.0]
        if last_kept == kept:
            g_scale[kept] = 0.5
        last_kept = kept
    if hi[0] > lo[0]:
        t = lo[2] / (lo[2] - hi[2])
        sigma_c = lo[0] + t * (hi[0] - lo[0])
        x_c = lo[1] + t * (hi[1] - lo[1])
    else:
        sigma_c, x_c = lo[0], lo[1]
    # At a fold alpha is stationary along the branch (d alpha/d sigma = O(delta) below); at a
    # branch point the branch through it is smooth and alpha moves at O(1) in scaled units.
    # (The final bracket is too narrow for its own secant: alpha's round-off would dominate.)
    for delta in (1e-5, 1e-4, 1e-3):
        try:
            a_plus = branch.correct(x0 + (sigma_c + delta) * tau0, tau0)[0][n + 2]
            a_minus = branch.correct(x0 + (sigma_c - delta) * tau0, tau0)[0][n + 2]
            break
        except (StaticConvergenceError, np.linalg.LinAlgError):
            continue
    else:
        raise StaticConvergenceError(f"branch corrector failed on both sides of the critical point "
                                     f"at alpha = {x_c[n + 2]:.6g}")
    evaluations += 2
    slope = abs(a_plus - a_minus) / (2 * delta) * np.sqrt(branch.weight[n + 2])
    transition = Transition.SYMMETRIC_SNAP if slope < 1e-3 else Transition.ASYMMETRIC_SNAP
    return RodThreshold(float(x_c[n + 2]), float(x_c[n]), float(x_c[n + 1]), transition, q_of(x_c),
                        x_c[:n].copy(), points + evaluations)


# The base-state amplitude below which the state counts as gone over (a continuous
# transition reaches q = 0 where the up and down branches merge; on the antisymmetric branch
# beyond, q = 0 to round-off).
_Q_OVER = 1e-6


def _gone_over(branch: _Branch, x0, tau0, ds, q_of, points) -> RodThreshold:
    """Where q falls to _Q_OVER on a branch that never lost stability (continuous)."""
    n = branch.n
    cache: dict[float, np.ndarray] = {}

    def q_minus(sigma: float) -> float:
        x, _ = branch.correct(x0 + sigma * tau0, tau0)
        cache[sigma] = x
        return q_of(x) - _Q_OVER

    sigma_c = brentq(q_minus, 0.0, ds, xtol=1e-14, rtol=4 * np.finfo(float).eps)
    x = cache.get(sigma_c)
    if x is None:
        x, _ = branch.correct(x0 + sigma_c * tau0, tau0)
    return RodThreshold(float(x[n + 2]), float(x[n]), float(x[n + 1]), Transition.CONTINUOUS, q_of(x),
                        x[:n].copy(), points + len(cache))
