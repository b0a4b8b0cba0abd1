"""The shallow modal branch of the simulated world: PHYSICS.md section 3 on the world's kbar.

kbar is the piecewise-linear interpolant of node values v (1/L) on fixed knots z; it changes
shape every step, so :class:`ShallowBranch` holds the shallow theory's pieces
(:mod:`sim.shallow_projection`, :mod:`sim.shallow_spectrum`) as linear operators on the
knots, made once, and solves only the scalar equation of the force per step:

- projection: alpha_i = <kbar kappa_i> / (2 f_i) exactly
  (:func:`sim.shallow_projection.interpolant_inner`), the static solution theta0 (f = 0) and
  its height y0 from kbar's cumulative integrals
  (:class:`sim.shallow_projection.PiecewiseLinearStatic`), its weight S0 = <theta0^2/2> as a
  quadratic form (3-point Gauss on every piece: exact), and the modes beyond ``n_modes``
  lumped into one pseudo-mode of weight T = S0 - sum alpha_i^2 at the first omitted force
  f_N, as :class:`sim.shallow_spectrum.Spectrum` does;
- equilibria: G = sum_i (alpha_i f_i / (f - f_i))^2 + T (f_N / (f_N - f))^2 - eps = 0 in the
  offset r from the nearest pole, by :func:`sim.shallow_spectrum.left_root` warm-started
  from the previous state. The stable roots are at most: the unique root below the first
  excited pole (if f < f_0), the left root between f_0 and min(next excited pole, f_1) (G is
  convex there: the opposed state, lost at the minimum of G = a fold, or at f_1 = a branch
  point when mode 1 is not excited), and the two spikes +-sqrt(eps - ...) theta_0 at f_0
  when mode 0 is not excited;
- shapes: theta = theta0 + sum_i (c_i - alpha_i) theta_i, c_i = alpha_i f_i / (f_i - f);
  y = int theta, x = int (1 - theta^2 / 2) (the shallow constraint, so the end lands on the
  clamp).

With symmetric ends, knots and grid the modal tables are halved by the modes' parities
(:meth:`ShallowBranch._mirror_tables`); a run of steps is projected in one product
(:meth:`ShallowBranch.project_rows`) and its branch proofs made together
(:meth:`ShallowBranch.keeps_branch_run`). Cost: ~0.1 ms per solved step (root and shape),
~20 us per step proven kept. Thresholds are tested against :class:`sim.shallow.ShallowModel`'s
on the same profile. Expected error against the elastica on the same kbar (bench/sim.py):
centre height +eps / 3 (+0.38% at eps = 1.2%, +5% at 15%), threshold +0.055 eps (+6.1e-4 at
1.2%, +8.6e-3 at 15%).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl.bc import BC
from labctl.modes import mode_table
from sim.shallow_projection import PiecewiseLinearStatic, _gauss, interpolant_inner
from sim.shallow_spectrum import left_root
from sim.shape_state import ShapeState

__all__ = ["ShallowBranch", "ModalRows"]


def _shallow_x(s: np.ndarray, theta: np.ndarray, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """(x, dx/ds) of the shallow model, x = int (1 - theta^2 / 2) by the trapezoid rule on the
    uniform grid, scaled so the end sits exactly on the clamp at 1 - eps (the rule's O(h^2)
    error, ~1e-6 L at 401 points, is spread along the strip instead of piling up at the end;
    the rule's factor h / 2 cancels in that scaling)."""
    dx = theta * theta
    dx *= -0.5
    dx += 1.0
    x = np.empty_like(dx)
    x[0] = 0.0
    np.cumsum(dx[1:] + dx[:-1], out=x[1:])
    x *= (1.0 - eps) / x[-1]
    return x, dx


@dataclass(frozen=True)
class ModalRows:
    """The modal projection of k kbar rows (:meth:`ShallowBranch.project_rows`): alpha (k, modes)
    (0 on unexcited modes), the tail weight T (k,), excited (k, modes) bool."""

    alpha: np.ndarray
    tail: np.ndarray
    excited: np.ndarray

    def row(self, k: int) -> tuple[np.ndarray, float, np.ndarray]:
        """(alpha, T, excited) of row k."""
        return self.alpha[k], float(self.tail[k]), self.excited[k]

    def rows(self, start: int, stop: int) -> "ModalRows":
        return ModalRows(self.alpha[start:stop], self.tail[start:stop], self.excited[start:stop])

    def __iter__(self):
        return iter((self.alpha, self.tail, self.excited))


@dataclass(frozen=True, eq=False)
class _ModalEq:
    """A shallow equilibrium: kind ("natural", "opposed", "spike"), force f, mode amplitudes c
    (theta = sum c_i theta_i), and for regular roots the pole they are measured from and the
    offset r from it (f = pole - r natural, pole + r opposed)."""

    kind: str
    f: float
    c: np.ndarray
    pole: float = math.nan
    r: float = math.nan


class ShallowBranch:
    """The shallow modal model of one (bc, eps) on fixed kbar knots (module docstring).

    z: (n,) knots of the piecewise-linear kbar, -1/2 .. 1/2 strictly increasing.
    grid_points: M of the output :class:`ShapeState` grid. branch_change: the largest
    relative change of the mode amplitudes that still counts as the same branch.
    """

    name = "shallow"

    def __init__(self, bc: BC | str, eps: float, z: np.ndarray, *, n_modes: int = 64, grid_points: int = 401,
                 branch_change: float = 0.3):
        self.bc = BC.parse(bc)
        self.eps = float(eps)
        self.z = np.asarray(z, dtype=float)
        if self.z.ndim != 1 or self.z.size < 2 or abs(self.z[0] + 0.5) > 1e-12 or abs(self.z[-1] - 0.5) > 1e-12 \
                or np.any(np.diff(self.z) <= 0):
            raise ValueError("z: knots must increase strictly from -1/2 to +1/2")
        self.branch_change = float(branch_change)
        table = mode_table(self.bc, int(n_modes) + 1)
        self.f = np.array(table.f[:-1])
        self.f_tail = float(table.f[-1])
        modes = mode_table(self.bc, int(n_modes))
        self.grid = np.linspace(-0.5, 0.5, int(grid_points))
        self._A = interpolant_inner(modes, self.z) / (2.0 * self.f[:, None])  # alpha = A @ v
        # S0 = v S v = <theta0^2 / 2>: theta0 is piecewise quadratic, 3-point Gauss is exact
        s3, w3 = _gauss(self.z, 3)
        g3 = PiecewiseLinearStatic(self.bc, self.z, s3)(np.eye(self.z.size))[0]
        self._S = 0.5 * (g3.T * w3) @ g3
        self._TH = modes.theta(self.grid)
        self._YM = modes.y(self.grid)
        # theta and y on the grid: [theta0; y0](v) + dc @ [TH, YM]
        self._static = PiecewiseLinearStatic(self.bc, self.z, self.grid)
        self._THYM = np.hstack([self._TH, self._YM])
        w = np.full(self.grid.size, self.grid[1] - self.grid[0])
        w[[0, -1]] *= 0.5
        self._proj = 0.5 * self._TH * w  # c_i = <theta theta_i> / 2 by the trapezoid rule
        # alpha and v S of many rows in one product (S is symmetric): rows @ [A; S].T
        self._AS_T = np.ascontiguousarray(np.vstack([self._A, self._S]).T)
        self._halves = self._mirror_tables()
        # every mode excited (the usual case: the imperfection excites all of them): the poles'
        # offsets of the natural and the opposed root's equations, the tail's last
        f0, ft = float(self.f[0]), self.f_tail
        self._d_natural = np.append(self.f - f0, ft - f0)
        self._sd_opposed = -self._d_natural  # sgn d: sgn_0 = +1 on d_0 = 0, -1 on the others
        self._sd_opposed[0] = 0.0
        self._current: _ModalEq | None = None
        self._v: np.ndarray | None = None
        self._state: ShapeState | None = None
        self._unbuilt: tuple | None = None  # (eq, v, alpha) of a state accepted but not built yet
        self._modal_cache: tuple | None = None  # (v, modal) of the last projection
        self._last_roots: dict[tuple[str, float], float] = {}  # Newton starts for the roots not followed

    @property
    def state(self) -> ShapeState | None:
        """The current state (built on first use after :meth:`track_lazily`)."""
        if self._unbuilt is not None:
            eq, v, alpha = self._unbuilt
            self._state = self._shape(eq, v, alpha)
            self._unbuilt = None
        return self._state

    # -- the equilibria of one kbar -------------------------------------------------------
    def _modal(self, v: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        """(alpha, tail weight T, excited mask) of kbar node values v (the last one is kept)."""
        cached = self._modal_cache
        if cached is not None and (cached[0] is v or np.array_equal(cached[0], v)):
            return cached[1]
        out = self._project(v)
        self._modal_cache = (v, out)
        return out

    def _mirror_tables(self) -> dict | None:
        """Half-size tables for a left-right symmetric problem (clamped or pinned ends, knots
        and grid symmetric about s = 0): mode i's y and its curvature projection have parity
        (-1)^i and its theta the opposite, and S commutes with the reflection, so with
        u = v_left + v_right reversed and w = v_left - v_right reversed, alpha of the even
        modes is A_half u, of the odd ones A_half w, and v S v = u S_u u + w S_w w; the modal
        theta and y on the grid are the right half's sums, mirrored with the parities. The
        products then read half the tables (memory, not arithmetic, is what they cost in the
        loop). Returns None when the problem is not symmetric (checked to 1e-12)."""
        z, grid, m = self.z, self.grid, self.f.size
        nz, ng = z.size, grid.size
        if self.bc is BC.MIXED or nz % 2 or ng % 2 == 0 or m < 2:
            return None
        if np.abs(z[::-1] + z).max() > 1e-12 or np.abs(grid[::-1] + grid).max() > 1e-12:
            return None
        sign = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)[:, None]  # (-1)^i: y's and A's parity

        def parity_ok(table: np.ndarray, par: np.ndarray) -> bool:
            return bool(np.all(np.abs(table[:, ::-1] - par * table).max(axis=1) <= 1e-12 * np.abs(table).max(axis=1)))

        if not (parity_ok(self._A, sign) and parity_ok(self._YM, sign) and parity_ok(self._TH, -sign)):
            return None
        S = self._S
        if np.abs(S[::-1, ::-1] - S).max() > 1e-12 * np.abs(S).max():
            return None
        h = nz // 2
        P, QJ = S[:h, :h], S[:h, h:][:, ::-1]
        s_u = 0.5 * (P + QJ)  # v S v = u S_u u + w S_w w (S_u, S_w symmetric: QJ is)
        s_w = 0.5 * (P - QJ)
        c = ng // 2
        return {
            "h": h, "c": c,
            # u @ MU_T: alpha of the even modes, then u S_u (u = v_left + v_right reversed)
            "MU_T": np.ascontiguousarray(np.vstack([self._A[0::2, :h], 0.5 * (s_u + s_u.T)]).T),
            "MW_T": np.ascontiguousarray(np.vstack([self._A[1::2, :h], 0.5 * (s_w + s_w.T)]).T),
            # dc_even @ TY_E, dc_odd @ TY_O: [theta, y] of each parity on the right half (centre on)
            "TY_E": np.ascontiguousarray(np.hstack([self._TH[0::2, c:], self._YM[0::2, c:]])),
            "TY_O": np.ascontiguousarray(np.hstack([self._TH[1::2, c:], self._YM[1::2, c:]])),
        }

    def _project(self, v: np.ndarray) -> tuple[np.ndarray, float, np.ndarray]:
        return self.project_rows(v[None, :]).row(0)

    def project_rows(self, vs: np.ndarray) -> ModalRows:
        """The modal projection of many kbar rows vs (k, n) in one product. A mode is excited
        when |alpha_i| > 1e-12 max |v|; a tail below round-off is 0."""
        m = self.f.size
        half = self._halves
        if half is None:
            prod = vs @ self._AS_T  # (k, modes + n): alpha, then v S
            alpha = prod[:, :m]
            s0 = np.einsum("ij,ij->i", prod[:, m:], vs)
        else:
            h = half["h"]
            left, right = vs[:, :h], vs[:, :h - 1:-1]
            u = left + right
            w = left - right
            pu = u @ half["MU_T"]
            pw = w @ half["MW_T"]
            me = (m + 1) // 2
            alpha = np.empty((vs.shape[0], m))
            alpha[:, 0::2] = pu[:, :me]
            alpha[:, 1::2] = pw[:, :m - me]
            s0 = np.einsum("ij,ij->i", pu[:, me:], u) + np.einsum("ij,ij->i", pw[:, m - me:], w)
        tail = np.maximum(s0 - np.einsum("ij,ij->i", alpha, alpha), 0.0)
        scale = np.maximum(np.abs(vs).max(axis=1), 1e-300)  # max |v| of each row
        excited = np.abs(alpha) > 1e-12 * scale[:, None]
        # below round-off of S0 or of the scale: (tail <= 1e-24 max(S0, 1e-300)) | (tail <= (1e-12 scale)^2)
        tail[tail <= 1e-24 * np.maximum(np.maximum(s0, 1e-300), scale * scale)] = 0.0
        if not excited.all():
            alpha = np.where(excited, alpha, 0.0)
        return ModalRows(alpha, tail, excited)

    def _use(self, v: np.ndarray, row: tuple | None) -> np.ndarray:
        """v as an array, with its projection ``row`` (:meth:`ModalRows.row`, if made) kept for
        the solve."""
        v = np.asarray(v, dtype=float)
        if row is not None:
            self._modal_cache = (v, row)
        return v

    def _weights_all_excited(self, alpha: np.ndarray, tail: float) -> np.ndarray:
        """A of the root equations when every mode is excited: (alpha_i f_i)^2, then the tail's."""
        a = np.empty(alpha.size + 1)
        np.multiply(alpha, self.f, out=a[:-1])
        a[:-1] *= a[:-1]
        a[-1] = tail * self.f_tail * self.f_tail
        return a

    def equilibria(self, v: np.ndarray) -> list[_ModalEq]:
        """Every stable shallow equilibrium of kbar node values v (at most three)."""
        alpha, tail, excited = self._modal(np.asarray(v, dtype=float))
        f, ft, eps = self.f, self.f_tail, self.eps
        out: list[_ModalEq] = []
        if excited.any() or tail > 0.0:
            out.append(self._root("natural", alpha, tail, excited))
        if excited[0]:
            out.append(self._root("opposed", alpha, tail, excited))
        else:
            # spikes: any amount of the unexcited mode 0 at f = f_0
            c = np.where(excited, alpha * f / np.where(excited, f - f[0], 1.0), 0.0)
            rest = float(c @ c) + tail * (ft / (ft - f[0])) ** 2
            if rest < eps:
                c0 = math.sqrt(eps - rest)
                for sign in (1.0, -1.0):
                    cs = c.copy()
                    cs[0] = sign * c0
                    out.append(_ModalEq("spike", float(f[0]), cs))
        return [eq for eq in out if eq is not None]

    def _root(self, kind: str, alpha: np.ndarray, tail: float, excited: np.ndarray) -> _ModalEq | None:
        """The natural equilibrium (r = F_a - f > 0 below the first excited pole F_a; None unless
        f < f_0) or the opposed one (mode 0 excited: r = f - f_0, the left root below
        min(next excited pole, f_1)), the root of G(r) = sum_i A_i / (d_i + sgn_i r)^2 - eps,
        A_i = (alpha_i f_i)^2 of the excited modes and the tail's, by :func:`left_root` from
        the previous root of its kind. None: no root."""
        f, ft = self.f, self.f_tail
        every = bool(excited.all())
        pole = float(f[0])
        if every:  # the usual case (the imperfection excites every mode): offsets tabulated
            A = self._weights_all_excited(alpha, tail)
            d, sgn = (self._d_natural if kind == "natural" else self._sd_opposed), None
        else:
            idx = np.flatnonzero(excited)
            af2 = (alpha * f) ** 2
            if kind == "natural":
                pole = float(f[idx[0]]) if idx.size else ft
                A = np.append(af2[idx], tail * ft * ft)
                d, sgn = np.append(f[idx] - pole, ft - pole), None
            else:
                rest = idx[1:]
                A = np.concatenate([[af2[0]], af2[rest], [tail * ft * ft]])
                d = np.concatenate([[0.0], f[rest] - pole, [ft - pole]])
                sgn = np.full(d.size, -1.0)
                sgn[0] = 1.0
        lead = A[0] if kind == "opposed" or excited.any() else A[-1]
        r_limit = math.inf if kind == "natural" else f[1] - f[0]
        r = left_root(A, d, sgn, self.eps, self._guess(kind, pole), 0.5 * math.sqrt(lead) / math.sqrt(self.eps),
                      r_limit)
        if r is None:
            return None
        if kind == "natural":
            return self._regular(kind, pole - r, alpha, excited, r, every) if pole - r < f[0] else None
        return self._regular(kind, pole + r, alpha, excited, r, every)

    def _guess(self, kind: str, pole: float) -> float | None:
        """The previous state's offset from ``pole`` when it was the same kind of root, else
        the last root of that kind found from that pole (the other state's)."""
        cur = self._current
        if cur is None or cur.kind != kind or cur.pole != pole:
            return self._last_roots.get((kind, pole))
        return cur.r

    def _regular(self, kind: str, fr: float, alpha: np.ndarray, excited: np.ndarray, r: float,
                 all_excited: bool = False) -> _ModalEq:
        if all_excited:
            c = alpha * self.f
            c /= self.f - fr
        else:
            c = np.where(excited, alpha * self.f / np.where(excited, self.f - fr, 1.0), 0.0)
        eq = _ModalEq(kind, float(fr), c, self.f[0] if kind == "opposed" else float(fr + r), float(r))
        self._last_roots[(kind, eq.pole)] = eq.r
        return eq

    # -- tracking ----------------------------------------------------------------------
    def _shape(self, eq: _ModalEq, v: np.ndarray, alpha: np.ndarray) -> ShapeState:
        dc = eq.c - alpha
        m = self.grid.size
        both = self._static(v).ravel()
        half = self._halves
        if half is None:
            both += dc @ self._THYM
        else:
            c = half["c"]
            a = dc[0::2] @ half["TY_E"]  # [theta, y] on the right half: theta odd, y even in s
            b = dc[1::2] @ half["TY_O"]  # theta even, y odd
            n_half = m - c
            right = a + b
            both[c:m] += right[:n_half]
            both[m + c:] += right[n_half:]
            both[:c] += (b[:n_half] - a[:n_half])[n_half - 1:0:-1]
            both[m:m + c] += (a[n_half:] - b[n_half:])[n_half - 1:0:-1]
        # y exactly (the modal integrals), x from the trapezoid of 1 - theta^2 / 2.
        theta, y = both[:m], both[m:]
        x, dx = _shallow_x(self.grid, theta, self.eps)
        return ShapeState(self.grid, theta, x, y, dx, theta, eq.f, self.name)

    def _relative(self, c: np.ndarray, ref: np.ndarray) -> float:
        d = c - ref
        return math.sqrt(float(d @ d)) / max(math.sqrt(float(ref @ ref)), math.sqrt(self.eps) * 1e-3)

    def start(self, v: np.ndarray, up: bool) -> ShapeState:
        """The initial state: the stable equilibrium of v in the named state (mode-0 sign)."""
        v = np.asarray(v, dtype=float)
        cands = [e for e in self.equilibria(v) if (e.c[0] > 0) == up and e.c[0] != 0.0]
        if not cands:
            raise ValueError(f"the arch has no stable {'up' if up else 'down'} state for the initial kbar")
        eq = max(cands, key=lambda e: abs(e.c[0]))
        return self._accept(eq, v)

    def _accept(self, eq: _ModalEq, v: np.ndarray, build: bool = True) -> ShapeState | None:
        alpha, _, _ = self._modal(v)
        self._current = eq
        self._v = v
        self._state = None
        self._unbuilt = (eq, v, alpha)
        return self.state if build else None

    def _nearest(self, v: np.ndarray) -> _ModalEq | None:
        ref = self._current.c
        best, change = None, math.inf
        for eq in self.equilibria(v):
            d = self._relative(eq.c, ref)
            if d < change:
                best, change = eq, d
        if best is None or change > self.branch_change:
            return None
        return best

    def track(self, v: np.ndarray, row: tuple | None = None) -> ShapeState | None:
        """The state after kbar moved to v, or None when the branch is lost (the state is kept).
        row: v's projection (:meth:`ModalRows.row`), if made already. Only the current
        branch's root is solved for when that is shown to pick it (:meth:`_track_fast`),
        every stable equilibrium otherwise."""
        v = self._use(v, row)
        st = self._track_fast(v)
        if st is not None:
            return st
        best = self._nearest(v)
        return None if best is None else self._accept(best, v)

    def track_lazily(self, v: np.ndarray, row: tuple | None = None) -> bool:
        """:meth:`track` without building the state's shape (until ``state`` is read)."""
        v = self._use(v, row)
        best = self._nearest(v)
        if best is None:
            return False
        self._accept(best, v, build=False)
        return True

    def _track_fast(self, v: np.ndarray) -> ShapeState | None:
        """:meth:`track` when it can be shown to pick the current branch's equilibrium:
        only that root is solved for (the same equation and start as :meth:`equilibria`;
        mode 0 excited, so the other state's mode-0 amplitude has the other sign and it is
        at least half the state's norm away, while this one is within ``branch_change``).
        None when that cannot be shown (or the root is gone): solve for every equilibrium."""
        cur = self._current
        if cur is None or cur.kind not in ("natural", "opposed"):
            return None
        c = cur.c
        if abs(c[0]) < 0.5 * math.sqrt(float(c @ c)):
            return None
        alpha, tail, excited = self._modal(v)
        if not excited[0] or (cur.kind == "natural" and cur.pole != self.f[0]):
            return None
        eq = self._root(cur.kind, alpha, tail, excited)
        if eq is None or self._relative(eq.c, c) > min(self.branch_change, 0.5):
            return None
        return self._accept(eq, v)

    def keeps_branch(self, v: np.ndarray) -> bool:
        """True when the current branch provably still has its stable equilibrium at the kbar
        node values v, found without solving for it (False: not shown, solve to find out).

        The natural state of an excited mode 0 always exists. The opposed state exists while
        G (see :meth:`_root`) has a root in (0, f_1 - f_0): G(0+) = +inf, so G <= 0 at
        any r in there proves one. G is tried at the current root and half-way from it to the
        limit. The state itself is left as it was: the caller tracks the last of a run of
        steps in full, and only the proof that none of those before lost the branch comes
        from here."""
        return self.keeps_branch_run(np.asarray(v, dtype=float)[None, :]) == 1

    def keeps_branch_run(self, vs: np.ndarray, projection: ModalRows | None = None) -> int:
        """How many leading rows of vs ((k, n) kbar node values, in order) :meth:`keeps_branch`
        proves keep the branch, for a run of steps in a few array operations (a proof leaves
        the state as it was, so every row is tested against the same state). Unexcited modes
        are terms A_i = 0 of G. projection: :meth:`project_rows` of vs, if made already."""
        cur = self._current
        k = vs.shape[0]
        if cur is None or k == 0:
            return 0
        f = self.f
        if cur.kind not in ("natural", "opposed") or (cur.kind == "natural" and cur.pole != f[0]) \
                or not math.isfinite(cur.r):
            return 0
        alpha, tail, excited = projection if projection is not None else self.project_rows(vs)
        if cur.kind == "natural":
            proven = excited[:, 0].copy()
        else:
            a = np.empty((k, alpha.shape[1] + 1))
            np.multiply(alpha, f, out=a[:, :-1])
            a[:, :-1] *= a[:, :-1]
            a[:, -1] = tail * (self.f_tail * self.f_tail)
            r_limit = f[1] - f[0]
            proven = np.zeros(k, dtype=bool)
            for r in (cur.r, cur.r + 0.5 * (r_limit - cur.r)):
                if 0.0 < r < r_limit:
                    q = 1.0 / (self._sd_opposed + r)
                    t = a * q
                    t *= q
                    proven |= t.sum(axis=1) - self.eps <= 0.0
            proven &= excited[:, 0]
        if proven.all():
            return k
        return int(np.argmin(proven))

    def reseed(self, v: np.ndarray, shape: ShapeState, f: float = math.nan,
               vf: float = 0.0) -> tuple[ShapeState, float] | None:
        """The stable equilibrium of v nearest ``shape`` and its relative distance (None: none).
        (The rod's force f and its rate vf, which the nonlinear branch starts from, are not
        needed: every shallow equilibrium is found.)"""
        v = np.asarray(v, dtype=float)
        c_ref = self._proj @ shape.theta_at(self.grid)
        cands = self.equilibria(v)
        if not cands:
            return None
        eq = min(cands, key=lambda e: self._relative(e.c, c_ref))
        alpha, _, _ = self._modal(v)
        st = self._shape(eq, v, alpha)
        return st, st.distance(shape)

    def adopt(self, v: np.ndarray, shape: ShapeState) -> None:
        """Make the equilibrium of v nearest ``shape`` current (after :meth:`reseed`)."""
        v = np.asarray(v, dtype=float)
        c_ref = self._proj @ shape.theta_at(self.grid)
        eq = min(self.equilibria(v), key=lambda e: self._relative(e.c, c_ref))
        self._accept(eq, v)
