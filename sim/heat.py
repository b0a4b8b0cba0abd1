"""Temperature along the strip: 1-D heat equation on the material arc length.

Model (per unit length, symbols and defaults in :mod:`sim.material`)::

    C' dT/dt = E_abs(S, t) b - H' (T - T_amb) + G' d^2T/dS^2,       0 < S < L
    -G' dT/dS = G_L (T_clamp_L - T)  at S = 0,   G' dT/dS = G_R (T_clamp_R - T)  at S = L

C' heat capacity, b the band width that intercepts light (the apparent width t), H' the
linearised loss to air, G' the axial conductance, G_L, G_R the clamp contact conductances
(W/K; inf holds the end at the clamp temperature, 0 insulates it). Clamp and ambient
temperatures are free inputs (warm clamps are allowed) and may change between steps.

Discretisation: N finite-volume cells of length dS = L/N, centres S_i = (i + 1/2) dS, the
absorbed irradiance constant over each cell and over each step. A clamp couples to the end
cell through its contact and half a cell of strip in series,
1 / G_end = 1 / G_clamp + dS / (2 G'), so a Dirichlet clamp is second order in dS like the
interior. The semi-discrete system is M dT/dt = F(T) = b - K T with M = C' dS I and K
symmetric positive (semi)definite tridiagonal.

Time integration (``scheme``):

- ``"tr-bdf2"`` (default): a trapezoidal stage over gamma dt then BDF2, gamma = 2 - sqrt 2.
  Second order and L-stable (amplification R(z) -> 0 as z = rate * dt -> inf), and with this
  gamma both stages have the same matrix M + (gamma/2) dt K: one factorisation per dt, two
  tridiagonal solves per step (the trapezoidal stage solved as t_g = 2 y - t0 with (M +
  (gamma/2) dt K) y = M t0 + (gamma/2) dt b: the same stage without a product with K). R(z) is
  in [0, 1] for z <= 1 + sqrt 2 = 2.414, so a step input (a mask switching on) gives a
  temperature that is monotone in time while dt <= :attr:`HeatModel.ring_free_dt_s` (2.414
  over the fastest rate of the grid, which grows as N^2: 0.15 s at N = 200 with the default
  material, longer than the loop's tick; 0.6 s at N = 100, 0.04 s at N = 400). For longer
  steps the fastest modes are reflected with a factor of at most 0.207 (at z = 8.2), decaying
  like 4.8 / z: bounded, damped ringing, never growth.
- ``"backward-euler"``: first order, L-stable and monotone for every dt (R(z) = 1/(1+z) > 0;
  M + dt K is an M-matrix, so a temperature never overshoots the range of its inputs); the
  choice for very long steps, at half the order of accuracy.
- ``"crank-nicolson"``: second order but only A-stable: the grid-scale conduction modes
  (rate ~4 G' / (C' dS^2), ~16 /s at N = 200) are reflected with factor
  (1 - z/2) / (1 + z/2) -> -1 for z = rate * dt >> 1, so a sharp mask edge rings from step to
  step at dt of a tick or more. Kept for comparison (bench/heat.py); do not use it in scenes.

The SPD tridiagonal step matrix is factorised with LAPACK ``dpttrf`` once per dt (kept for
up to 256 step lengths: the simulated world's steps take ~100; ``dpttrs`` solves in ~1.3 us
at N = 200); a read-only absorbed-light array given again (the world's, one per projector
image and cell set) is checked and converted to the right-hand side once. A TR-BDF2 step
costs ~20-25 us (bench/heat.py).

Energy: stored energy E = sum_i C' dS T_i. Each step accumulates the absorbed power, the
loss to air and the loss into each clamp with the quadrature weights of the scheme itself
(backward Euler: the end state; Crank-Nicolson: both ends halved; TR-BDF2: weights
1/(2(2-gamma)) on the start and stage states and (1-gamma)/(2-gamma) on the end state), so
E_end - E_start = absorbed - lost_to_air - lost_to_clamps holds to round-off over any run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import lapack

from labctl.choice import NamedChoice
from sim.material import ROOM_TEMP_C, StripThermal

__all__ = ["Scheme", "EnergyLedger", "HeatModel"]

_GAMMA = 2.0 - math.sqrt(2.0)
_dpttrs = lapack.dpttrs  # (bound once: the step calls it twice)
# TR-BDF2's BDF2 stage coefficients on the stage and start states
_ALPHA1 = 1.0 / (_GAMMA * (2.0 - _GAMMA))
_ALPHA0 = (1.0 - _GAMMA) ** 2 / (_GAMMA * (2.0 - _GAMMA))
# TR-BDF2's quadrature weights: on the start and the stage state each, and on the end state (sum 1)
_TRBDF2_W = (1.0 / (2.0 * (2.0 - _GAMMA)), (1.0 - _GAMMA) / (2.0 - _GAMMA))


class Scheme(NamedChoice):
    """Time integration scheme of :class:`HeatModel` (see the module docstring)."""

    __noun__ = "heat scheme"

    TR_BDF2 = "tr-bdf2"
    BACKWARD_EULER = "backward-euler"
    CRANK_NICOLSON = "crank-nicolson"


@dataclass(frozen=True)
class EnergyLedger:
    """Energy flows since the model was created (or its temperature last set), J.

    stored_change_j: change of the stored energy sum C' dS T.
    absorbed_j: absorbed projector light. lost_to_air_j: convective + radiative loss (negative
    if the air heated the strip). lost_to_clamps_j: (left, right) heat conducted into each clamp.
    residual_j: stored_change - (absorbed - lost_to_air - lost_to_clamps); round-off only.
    """

    stored_change_j: float
    absorbed_j: float
    lost_to_air_j: float
    lost_to_clamps_j: tuple[float, float]
    residual_j: float


def _pair(value: float | tuple[float, float] | list[float], name: str) -> tuple[float, float]:
    if isinstance(value, (tuple, list, np.ndarray)):
        if len(value) != 2:
            raise ValueError(f"{name}: expected one value or a (left, right) pair, got {value!r}")
        a, b = float(value[0]), float(value[1])
    else:
        a = b = float(value)
    return a, b


class HeatModel:
    """Temperature of the strip on N cells along its material arc length; explicit state.

    strip: geometry and thermal properties (defaults: :class:`sim.material.StripThermal`).
    n_cells: N, number of finite-volume cells (>= 2).
    ambient_c: air temperature, C.
    clamp_temp_c: clamp temperature, one value or (left, right), C; None: ambient.
    clamp_conductance_w_k: clamp contact conductance, one value or (left, right), W/K
        (inf: Dirichlet, 0: insulated); None: ``strip.clamp_conductance_w_k``.
    scheme: "tr-bdf2" (default), "backward-euler" or "crank-nicolson".
    initial_temp_c: scalar or (N,) initial temperature, C; None: ambient.

    Drive it with :meth:`step` (absorbed irradiance per cell, W/m^2, held over the step).
    Read :attr:`temp_c`, :meth:`temp_at_mm`, :meth:`clamp_face_temps_c`, :meth:`energy`.
    """

    def __init__(self, strip: StripThermal | None = None, n_cells: int = 200, *, ambient_c: float = ROOM_TEMP_C,
                 clamp_temp_c: float | tuple[float, float] | None = None,
                 clamp_conductance_w_k: float | tuple[float, float] | None = None,
                 scheme: str | Scheme = Scheme.TR_BDF2, initial_temp_c: float | np.ndarray | None = None):
        self.strip = strip if strip is not None else StripThermal()
        if isinstance(n_cells, bool) or int(n_cells) != n_cells or n_cells < 2:
            raise ValueError(f"n_cells: must be a whole number >= 2, got {n_cells!r}")
        self.n_cells = int(n_cells)
        self.scheme = Scheme.parse(scheme)
        s = self.strip
        n = self.n_cells
        self.cell_length_m = s.length_m / n
        ds = self.cell_length_m
        g_left, g_right = _pair(s.clamp_conductance_w_k if clamp_conductance_w_k is None else clamp_conductance_w_k,
                                "clamp_conductance_w_k")
        for g in (g_left, g_right):
            if not g >= 0.0:
                raise ValueError(f"clamp_conductance_w_k: must be >= 0 (inf allowed), got {g!r}")
        self.clamp_conductance_w_k = (g_left, g_right)
        half_cell = 2.0 * s.axial_conductance_w_m_k / ds  # conductance of half a cell, W/K
        self._half_cell_w_k = half_cell
        self._end_w_k = tuple(half_cell if math.isinf(g) else (g * half_cell / (g + half_cell) if g > 0 else 0.0)
                              for g in (g_left, g_right))
        self._capacity_j_k = s.heat_capacity_per_length_j_mk * ds  # per cell, J/K
        self._loss_w_k = s.loss_per_length_w_mk * ds  # per cell, W/K
        self._couple_w_k = s.axial_conductance_w_m_k / ds  # between neighbours, W/K
        self._power_per_w_m2 = s.band_width_m * ds  # W per (W/m^2) of absorbed irradiance per cell
        kd = np.full(n, self._loss_w_k + 2.0 * self._couple_w_k)
        kd[0] += self._end_w_k[0] - self._couple_w_k
        kd[-1] += self._end_w_k[1] - self._couple_w_k
        self._k_diag = kd
        self._factor_cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

        self.set_boundary(ambient_c=ambient_c, clamp_temp_c=ambient_c if clamp_temp_c is None else clamp_temp_c)
        self.time_s = 0.0
        self.set_temp_c(self.ambient_c if initial_temp_c is None else initial_temp_c)

    # -- grid ----------------------------------------------------------------------------
    @property
    def cell_length_mm(self) -> float:
        return self.cell_length_m * 1e3

    @property
    def cell_centres_mm(self) -> np.ndarray:
        """(N,) material arc length S of the cell centres from the left clamp, mm."""
        return (np.arange(self.n_cells) + 0.5) * self.cell_length_mm

    @property
    def cell_edges_mm(self) -> np.ndarray:
        """(N + 1,) cell boundaries, mm (0 and L at the clamps)."""
        return np.arange(self.n_cells + 1) * self.cell_length_mm

    @property
    def max_rate_per_s(self) -> float:
        """Upper bound (Gershgorin) on the fastest relaxation rate of the grid, 1/s."""
        kd = self._k_diag
        off = np.full(self.n_cells, 2.0 * self._couple_w_k)
        off[0] = off[-1] = self._couple_w_k
        return float(np.max(kd + off) / self._capacity_j_k)

    @property
    def ring_free_dt_s(self) -> float:
        """Longest dt for which TR-BDF2 damps every mode without a sign change, s."""
        return (1.0 + math.sqrt(2.0)) / self.max_rate_per_s

    # -- state ---------------------------------------------------------------------------
    @property
    def temp_c(self) -> np.ndarray:
        """(N,) cell temperatures, C (a copy)."""
        return self._temp.copy()

    @property
    def temp_view_c(self) -> np.ndarray:
        """(N,) cell temperatures, C, read-only and never changed afterwards (each step makes
        a new array): what the simulated world keeps per step without copying."""
        return self._temp

    def set_temp_c(self, temp_c: float | np.ndarray) -> None:
        """Set the temperature (scalar or (N,), C) and restart the energy ledger."""
        t = np.broadcast_to(np.asarray(temp_c, dtype=np.float64), (self.n_cells,)).copy()
        if not np.all(np.isfinite(t)):
            raise ValueError("initial_temp_c: temperatures must be finite")
        t.setflags(write=False)
        self._temp = t
        self._temp_sum = float(t.sum())
        self._start_energy_j = self.stored_energy_j
        self._absorbed_j = 0.0
        self._air_j = 0.0
        self._clamp_j = [0.0, 0.0]
        self._last_absorbed_w = 0.0

    def set_boundary(self, *, ambient_c: float | None = None,
                     clamp_temp_c: float | tuple[float, float] | None = None) -> None:
        """Change the air and/or clamp temperatures (C) for the following steps."""
        if ambient_c is not None:
            a = float(ambient_c)
            if not math.isfinite(a):
                raise ValueError(f"ambient_c: must be finite, got {ambient_c!r}")
            self.ambient_c = a
        if clamp_temp_c is not None:
            left, right = _pair(clamp_temp_c, "clamp_temp_c")
            if not (math.isfinite(left) and math.isfinite(right)):
                raise ValueError(f"clamp_temp_c: must be finite, got {clamp_temp_c!r}")
            self.clamp_temp_c = (left, right)
        self._rhs_cache = None  # (absorbed array, p, p_total, b) for read-only absorbed arrays
        # each clamp face's temperature as a + b T_end: the contact and half a cell in series
        faces = []
        for g, t_clamp in zip(self.clamp_conductance_w_k, self.clamp_temp_c):
            h = self._half_cell_w_k
            faces.append((t_clamp, 0.0) if math.isinf(g) else (g * t_clamp / (g + h), h / (g + h)))
        self._faces = tuple(faces)

    @property
    def stored_energy_j(self) -> float:
        """sum_i C' dS T_i, J (relative to 0 C)."""
        return float(self._capacity_j_k * self._temp.sum())

    def clamp_face_temps_c(self) -> tuple[float, float]:
        """Temperature of the strip where it enters each clamp (S = 0 and S = L), C."""
        (a0, b0), (a1, b1) = self._faces
        t = self._temp
        return a0 + b0 * float(t[0]), a1 + b1 * float(t[-1])

    def temp_at_mm(self, s_mm: np.ndarray | float) -> np.ndarray:
        """Temperature at material arc lengths ``s_mm`` (any shape, mm in [0, L]), C.

        Piecewise linear through the clamp faces and the cell centres (the second-order
        reconstruction of the finite-volume solution). Values outside [0, L] are clamped.
        """
        left, right = self.clamp_face_temps_c()
        xs = np.concatenate([[0.0], self.cell_centres_mm, [self.strip.geometry.length_mm]])
        ts = np.concatenate([[left], self._temp, [right]])
        return np.interp(np.asarray(s_mm, dtype=np.float64), xs, ts)

    # -- powers --------------------------------------------------------------------------
    def _absorbed_cell_w(self, absorbed_w_m2: np.ndarray | float) -> np.ndarray:
        e = np.asarray(absorbed_w_m2, dtype=np.float64)
        if e.ndim == 0:
            e = np.full(self.n_cells, float(e))
        elif e.shape != (self.n_cells,):
            raise ValueError(f"absorbed_w_m2: expected a scalar or shape ({self.n_cells},), got {e.shape}")
        if not (e.min() >= 0.0 and math.isfinite(float(e.sum()))):
            raise ValueError("absorbed_w_m2: irradiance must be finite and >= 0")
        return e * self._power_per_w_m2

    def _losses_w(self, t: np.ndarray, t_sum: float) -> tuple[float, float, float]:
        air = self._loss_w_k * (t_sum - self.n_cells * self.ambient_c)
        left = self._end_w_k[0] * (float(t[0]) - self.clamp_temp_c[0])
        right = self._end_w_k[1] * (float(t[-1]) - self.clamp_temp_c[1])
        return air, left, right

    def powers_w(self) -> dict[str, float]:
        """Instantaneous powers at the current state, W: absorbed (the last step's input),
        lost_to_air, lost_to_clamp_left, lost_to_clamp_right."""
        air, left, right = self._losses_w(self._temp, float(self._temp.sum()))
        return {"absorbed": self._last_absorbed_w, "lost_to_air": air,
                "lost_to_clamp_left": left, "lost_to_clamp_right": right}

    def energy(self) -> EnergyLedger:
        """The energy ledger since the temperature was last set."""
        stored = self.stored_energy_j - self._start_energy_j
        out = self._air_j + self._clamp_j[0] + self._clamp_j[1]
        return EnergyLedger(float(stored), float(self._absorbed_j), float(self._air_j),
                            (float(self._clamp_j[0]), float(self._clamp_j[1])),
                            float(stored - (self._absorbed_j - out)))

    # -- linear algebra --------------------------------------------------------------------
    def _rhs_b(self, p_cell_w: np.ndarray) -> np.ndarray:
        b = p_cell_w + self._loss_w_k * self.ambient_c
        b[0] += self._end_w_k[0] * self.clamp_temp_c[0]
        b[-1] += self._end_w_k[1] * self.clamp_temp_c[1]
        return b

    def _k_times(self, t: np.ndarray) -> np.ndarray:
        kt = self._k_diag * t
        kt[1:] -= self._couple_w_k * t[:-1]
        kt[:-1] -= self._couple_w_k * t[1:]
        return kt

    def _factor(self, a_dt: float) -> tuple[np.ndarray, np.ndarray]:
        """LDL^T factors of M + a_dt K (cached per a_dt)."""
        f = self._factor_cache.get(a_dt)
        if f is None:
            d = self._capacity_j_k + a_dt * self._k_diag
            e = np.full(self.n_cells - 1, -a_dt * self._couple_w_k)
            df, ef, info = lapack.dpttrf(d, e)
            if info != 0:
                raise np.linalg.LinAlgError(f"heat step matrix is not positive definite (dpttrf info {info})")
            if len(self._factor_cache) >= 256:  # (a world's steps take at most ~200 distinct dts)
                self._factor_cache.clear()
            f = (df, ef)
            self._factor_cache[a_dt] = f
        return f

    def _solve(self, factors: tuple[np.ndarray, np.ndarray], rhs: np.ndarray) -> np.ndarray:
        x, info = _dpttrs(factors[0], factors[1], rhs)
        if info != 0:
            raise np.linalg.LinAlgError(f"heat solve failed (dpttrs info {info})")
        return x

    # -- time stepping -------------------------------------------------------------------
    def _rhs_parts(self, absorbed_w_m2: np.ndarray | float) -> tuple[np.ndarray, float, np.ndarray]:
        """(p, p_total, b) of an absorbed irradiance: kept for a read-only array given again
        (the world hands the same array over every step until the light changes)."""
        cached = self._rhs_cache
        if cached is not None and cached[0] is absorbed_w_m2:
            return cached[1], cached[2], cached[3]
        p = self._absorbed_cell_w(absorbed_w_m2)
        p_total = float(p.sum())
        b = self._rhs_b(p)
        if isinstance(absorbed_w_m2, np.ndarray) and not absorbed_w_m2.flags.writeable:
            self._rhs_cache = (absorbed_w_m2, p, p_total, b)
        return p, p_total, b

    def step(self, dt_s: float, absorbed_w_m2: np.ndarray | float) -> None:
        """Advance by ``dt_s`` seconds with absorbed irradiance ``absorbed_w_m2`` per cell.

        absorbed_w_m2: (N,) or scalar, W/m^2 absorbed on the band (incident irradiance times
        ``strip.absorptance``), constant over the step; finite and >= 0. (A read-only array
        given again for the next steps is checked and converted once.)
        """
        dt = float(dt_s)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt_s: must be finite and > 0, got {dt_s!r}")
        p, p_total, b = self._rhs_parts(absorbed_w_m2)
        t0 = self._temp
        cap = self._capacity_j_k
        s0 = self._temp_sum
        if self.scheme is Scheme.TR_BDF2:
            adt = (0.5 * _GAMMA) * dt
            df, ef = self._factor(adt)
            ab = adt * b
            # the trapezoidal stage (M + a dt K) t_g = (M - a dt K) t0 + 2 a dt b is
            # t_g = 2 y - t0 with (M + a dt K) y = M t0 + a dt b (no product with K needed)
            m0 = cap * t0
            r = m0 + ab
            y, info_g = _dpttrs(df, ef, r, overwrite_b=1)  # (in place: r is the step's own)
            # then BDF2: (M + a dt K) t1 = cap (alpha1 t_g - alpha0 t0) + a dt b
            #                            = 2 cap alpha1 y - cap (alpha1 + alpha0) t0 + a dt b
            r = (2.0 * cap * _ALPHA1) * y
            m0 *= _ALPHA1 + _ALPHA0
            r -= m0
            r += ab
            t1, info = _dpttrs(df, ef, r, overwrite_b=1)
            if info_g or info:
                raise np.linalg.LinAlgError(f"heat solve failed (dpttrs info {info_g or info})")
            # the losses with the scheme's weights on the start, stage and end states (they are
            # linear in T: weighted sums of the states' sums and end cells; t0 + t_g = 2 y)
            s1 = float(t1.sum())
            w0, w1 = _TRBDF2_W
            air = self._loss_w_k * (w0 * 2.0 * float(y.sum()) + w1 * s1 - self.n_cells * self.ambient_c)
            ends = self._end_w_k
            left = ends[0] * (w0 * 2.0 * float(y[0]) + w1 * float(t1[0]) - self.clamp_temp_c[0])
            right = ends[1] * (w0 * 2.0 * float(y[-1]) + w1 * float(t1[-1]) - self.clamp_temp_c[1])
            self._close_step(dt, p_total, t1, s1, air, left, right)
            return
        elif self.scheme is Scheme.BACKWARD_EULER:
            t1 = self._solve(self._factor(dt), cap * t0 + dt * b)
            states = ((1.0, t1, None),)
        else:
            half = 0.5 * dt
            t1 = self._solve(self._factor(half), cap * t0 - half * self._k_times(t0) + dt * b)
            states = ((0.5, t0, s0), (0.5, t1, None))
        air = left = right = 0.0
        s1 = 0.0
        for w, t, t_sum in states:
            if t_sum is None:
                t_sum = s1 = float(t.sum())
            la, ll, lr = self._losses_w(t, t_sum)
            air += w * la
            left += w * ll
            right += w * lr
        self._close_step(dt, p_total, t1, s1, air, left, right)

    def _close_step(self, dt: float, p_total: float, t1: np.ndarray, s1: float, air: float, left: float,
                    right: float) -> None:
        """Book a step's flows (mean powers over it, W) and take its end state."""
        self._air_j += dt * air
        self._clamp_j[0] += dt * left
        self._clamp_j[1] += dt * right
        self._absorbed_j += dt * p_total
        self._last_absorbed_w = p_total
        t1.setflags(write=False)
        self._temp = t1
        self._temp_sum = s1
        self.time_s += dt

    def advance(self, duration_s: float, absorbed_w_m2: np.ndarray | float, max_dt_s: float) -> int:
        """Advance by ``duration_s`` in equal steps of at most ``max_dt_s``; returns the step count."""
        duration = float(duration_s)
        if not (duration >= 0.0 and math.isfinite(duration)):
            raise ValueError(f"duration_s: must be finite and >= 0, got {duration_s!r}")
        if not (max_dt_s > 0.0):
            raise ValueError(f"max_dt_s: must be > 0, got {max_dt_s!r}")
        if duration == 0.0:
            return 0
        n = max(1, math.ceil(duration / max_dt_s - 1e-12))
        for _ in range(n):
            self.step(duration / n, absorbed_w_m2)
        return n

    def steady_state_c(self, absorbed_w_m2: np.ndarray | float) -> np.ndarray:
        """(N,) steady temperature under constant absorbed irradiance (K T = b), C.

        ValueError if there is no steady state (no loss to air and both ends insulated).
        """
        b = self._rhs_b(self._absorbed_cell_w(absorbed_w_m2))
        if self._loss_w_k == 0.0 and self._end_w_k[0] == 0.0 and self._end_w_k[1] == 0.0:
            raise ValueError("no steady state: no loss to air and both clamps insulated")
        d = self._k_diag.copy()
        e = np.full(self.n_cells - 1, -self._couple_w_k)
        df, ef, info = lapack.dpttrf(d, e)
        if info != 0:
            raise np.linalg.LinAlgError(f"steady-state matrix is not positive definite (dpttrf info {info})")
        return self._solve((df, ef), b)
