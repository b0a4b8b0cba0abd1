"""Realising a target: kbar*(s, t) = base + alpha(t) q(s, t) inside what the material can reach.

The material can only be heated: every station's preferred curvature lies between
``kbar_cold`` (the calibration curve at ambient temperature, nothing lit) and ``kbar_hot``
(the curve at the hottest allowed temperature). Of all targets that differ only by what does
not matter, we choose the one that heats least:

- ``base = "auto"``: the constant offset c that puts the least-heated station exactly at
  ``kbar_cold``. Heating is then d(s) = u(s) - min u, u = sign * alpha * q, sign the heating
  direction of the curve; the target is reachable iff |alpha| * ptp(q) <= |kbar_hot - kbar_cold|,
  whatever c is.
- ``affine = True`` (clamped ends only: a linear part of kbar does not deform the arch in the
  shallow limit): also a slope b, chosen to minimise the mean heating; the min-max problem
  over b is convex and piecewise linear and is solved exactly.

All functions are pure, over arrays: s (n,) stations in [-1/2, 1/2], q (n,) the profile
blend sum_k w_k p_k(s) (peak-to-peak 1 for a single profile), kbar in 1/L.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Target:
    """A realised target.

    kbar_per_L: (n,) target preferred curvature, 1/L.
    heating_per_L: (n,) how far each station must move from kbar_cold toward kbar_hot, 1/L;
        reachable where 0 <= heating <= |kbar_hot - kbar_cold| (negative: colder than ambient).
    reachable: (n,) bool.
    base_per_L, slope_per_L: the offset c and slope b used (kbar = c + b s + alpha q).
    """

    kbar_per_L: np.ndarray
    heating_per_L: np.ndarray
    reachable: np.ndarray
    base_per_L: float
    slope_per_L: float


def realise(alpha_per_L: float, q: np.ndarray, s: np.ndarray, kbar_cold: float, kbar_hot: float, *,
            base: str | float = "auto", affine: bool = False) -> Target:
    """The least-heating target base + slope s + alpha q, see the module docstring."""
    q = np.asarray(q, dtype=float)
    s = np.asarray(s, dtype=float)
    sign = 1.0 if kbar_hot >= kbar_cold else -1.0
    span = abs(kbar_hot - kbar_cold)
    u = sign * alpha_per_L * q
    slope_h = 0.0  # slope in heating units (sign * b)
    if base == "auto":
        if affine:
            slope_h = _best_slope(u, s)
        heating = u + slope_h * s if slope_h != 0.0 else u  # (u is not needed again)
        lowest = float(heating.min()) if u.size else 0.0
        heating -= lowest
        c = kbar_cold - sign * lowest
    else:
        c = float(base)
        heating = sign * (c - kbar_cold) + u
    tol = 1e-12 * max(span, 1.0)
    reachable = (heating >= -tol) & (heating <= span + tol)
    kbar = alpha_per_L * q
    kbar += c
    if slope_h != 0.0:
        kbar += sign * slope_h * s
    return Target(kbar, heating, reachable, float(c), float(sign * slope_h))


def _best_slope(u: np.ndarray, s: np.ndarray) -> float:
    """argmin over b of the mean heating, mean(u + b s) - min_j (u_j + b s_j).

    The objective is convex and piecewise linear in b, with subgradient mean(s) - s_j* (j* the
    station that stays cold). The cold station is a vertex of the lower convex hull of the
    points (s_j, u_j), so the optimum tilts the hull edge that straddles mean(s) horizontal:
    b = -(slope of that edge). Exact, O(n).
    """
    hull = _lower_hull(s, u)
    if hull.size < 2:
        return 0.0
    mean_s = float(np.mean(s))
    k = int(np.clip(np.searchsorted(s[hull], mean_s) - 1, 0, hull.size - 2))
    i, j = hull[k], hull[k + 1]
    return float(-(u[j] - u[i]) / (s[j] - s[i]))


def _lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of points (x, y), x sorted ascending (monotone chain)."""
    order = np.argsort(x, kind="stable")
    hull: list[int] = []
    for i in order:
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross <= 0:
                hull.pop()
            else:
                break
        hull.append(int(i))
    return np.asarray(hull)


@dataclass(frozen=True)
class Unreachable:
    """A stretch of the programme whose target the material cannot realise.

    t0_s, t1_s: when (programme time, s). s_lo, s_hi: where (arc length, in [-1/2, 1/2]).
    worst_excess_per_L: the largest shortfall, 1/L.
    """

    t0_s: float
    t1_s: float
    s_lo: float
    s_hi: float
    worst_excess_per_L: float

    def describe(self) -> str:
        return (f"t = {self.t0_s:.1f}-{self.t1_s:.1f} s, s in [{self.s_lo:+.3f}, {self.s_hi:+.3f}]: "
                f"target beyond the material's range by up to {self.worst_excess_per_L:.4g}/L")


def find_unreachable(t_s: np.ndarray, alpha_per_L: np.ndarray, weights: np.ndarray, profiles: np.ndarray,
                     s: np.ndarray, kbar_cold: float, kbar_hot: float, *, base: str | float = "auto",
                     affine: bool = False) -> list[Unreachable]:
    """Where and when a sampled programme leaves the reachable range.

    t_s (m,), alpha_per_L (m,), weights (m, k) programme samples; profiles (k, n) at stations s (n,).
    Consecutive unreachable samples merge into one :class:`Unreachable` stretch.
    """
    span = abs(kbar_hot - kbar_cold)
    out: list[Unreachable] = []
    current: list | None = None
    for t, a, w in zip(t_s, alpha_per_L, weights):
        tgt = realise(float(a), w @ profiles, s, kbar_cold, kbar_hot, base=base, affine=affine)
        bad = ~tgt.reachable
        if bad.any():
            h = tgt.heating_per_L
            excess = float(np.max(np.maximum(h - span, -h)))
            lo, hi = float(s[bad].min()), float(s[bad].max())
            if current is None:
                current = [t, t, lo, hi, excess]
            else:
                current[1] = t
                current[2], current[3] = min(current[2], lo), max(current[3], hi)
                current[4] = max(current[4], excess)
        elif current is not None:
            out.append(Unreachable(*current))
            current = None
    if current is not None:
        out.append(Unreachable(*current))
    return out


def end_zone_model(kbar_per_L: np.ndarray, measured: np.ndarray, kbar_clamp: float) -> np.ndarray:
    """The kbar the rig is expected to realise for the target ``kbar_per_L`` (n,): the target
    up to the outermost measured station at each end (feedback holds those), and ``kbar_clamp``
    beyond it, next to the clamps, where thermal sampling sees nothing: that zone (the
    keep-out, never lit, and about a station more) is held at the clamps' temperature by
    their heat sink (docs/loop.md: on the default scene this model's mode-0 content is within
    5 % of the true pattern's). measured: (n,) bool. Unchanged when no station is measured.
    """
    out = np.array(kbar_per_L, dtype=float)
    idx = np.flatnonzero(measured)
    if idx.size:
        out[:idx[0]] = kbar_clamp
        out[idx[-1] + 1:] = kbar_clamp
    return out


def realise_holding_mode0(alpha_per_L: float, q: np.ndarray, s: np.ndarray, kbar_cold: float, kbar_hot: float,
                          measured: np.ndarray, kappa0: np.ndarray, *, base: str | float = "auto",
                          affine: bool = False, iterations: int = 4, trim_alpha0_per_L: float = 0.0) -> Target:
    """The least-heating target (:func:`realise`) plus g kappa0(s), with g chosen so that the
    mode-0 content of what the rig is expected to realise (:func:`end_zone_model`: the cold
    clamp zones that no station measures) equals that of the plain target.

    The mode-0 content of a pattern k(s) is sum_j w_j k_j kappa0_j (w_j the stations' cell
    widths), the projection on the clamped arch's mode-0 curvature kappa0 (n,): the part of a
    stimulus that opposes or favours the up state. The clamps hold the hot end of an odd
    pattern (mode 1) cold, which adds an even part and turns its continuous transition into a
    fold; the correction moves that content back with the stations that feedback holds.
    measured: (n,) bool, the stations the controller measures. g is found by a fixed-point
    iteration on the (piecewise linear) content; the base is re-chosen each time, so the
    result is as reachable as :func:`realise` makes it. trim_alpha0_per_L: a mode-0 amplitude
    (:func:`mode0_amplitude`, 1/L) added to what the expected realisation is given (the
    controller's integral trim on the measured realisation, :func:`trim_mode0`; 0: none).
    Returns the corrected target.
    """
    q = np.asarray(q, dtype=float)
    kappa0 = np.asarray(kappa0, dtype=float)
    plain = realise(alpha_per_L, q, s, kbar_cold, kbar_hot, base=base, affine=affine)
    measured = np.asarray(measured, dtype=bool)
    if not measured.any() or alpha_per_L == 0.0:
        return plain
    w = station_widths(s)
    want = float(np.dot(w, (plain.kbar_per_L + trim_alpha0_per_L * kappa0) * kappa0))
    norm = float(np.dot(w[measured], kappa0[measured] ** 2))
    u = alpha_per_L * q
    g, tgt = 0.0, plain
    for _ in range(iterations):
        got = float(np.dot(w, end_zone_model(tgt.kbar_per_L, measured, kbar_cold) * kappa0))
        g += (want - got) / norm
        tgt = realise(1.0, u + g * kappa0, s, kbar_cold, kbar_hot, base=base, affine=affine)
    return tgt


def station_widths(s: np.ndarray) -> np.ndarray:
    """(n,) the length of arch each station stands for: from the midpoint with its left
    neighbour to the midpoint with its right one, the end stations' cells reaching s = -1/2
    and +1/2 (s (n,) ascending in [-1/2, 1/2])."""
    s = np.asarray(s, dtype=float)
    edges = np.concatenate(([-0.5], 0.5 * (s[1:] + s[:-1]), [0.5]))
    return np.diff(edges)


def mode0_amplitude(kbar_per_L: np.ndarray, kappa0: np.ndarray, w: np.ndarray) -> float:
    """The mode-0 amplitude of a pattern kbar (n,), 1/L: its projection on the clamped arch's
    mode-0 curvature kappa0 (n,), sum_j w_j kbar_j kappa0_j / sum_j w_j kappa0_j^2, w (n,) the
    stations' cell widths (:func:`station_widths`). For kappa0 normalised as labctl.modes does
    (<kappa0^2> = 2 f_0) this is PHYSICS.md section 3's alpha_0."""
    return float(np.dot(w, np.asarray(kbar_per_L, dtype=float) * kappa0) / np.dot(w, kappa0 * kappa0))


def measured_temperatures(temp_c: np.ndarray, measured: np.ndarray, s: np.ndarray, clamp_temp_c: float) -> np.ndarray:
    """The strip's temperature at every station (n,), C, as far as the controller knows it:
    the measurement on the measured stations, linear interpolation across interior stations
    without one, and beyond the outermost measured station at each end (the clamp zone that
    thermal sampling cannot see) a straight line from that station's measurement to
    ``clamp_temp_c`` at the clamp, s = -+1/2. temp_c, measured (bool), s: (n,), s ascending
    in [-1/2, 1/2]. All NaN when no station is measured."""
    temp_c = np.asarray(temp_c, dtype=float)
    s = np.asarray(s, dtype=float)
    idx = np.flatnonzero(np.asarray(measured, dtype=bool) & np.isfinite(temp_c))
    if idx.size == 0:
        return np.full(s.shape, np.nan)
    a, b = idx[0], idx[-1]
    out = np.interp(s, s[idx], temp_c[idx])
    out[:a] = clamp_temp_c + (temp_c[a] - clamp_temp_c) * (s[:a] + 0.5) / (s[a] + 0.5)
    out[b + 1:] = clamp_temp_c + (temp_c[b] - clamp_temp_c) * (0.5 - s[b + 1:]) / (0.5 - s[b])
    return out


def trim_mode0(trim_alpha0_per_L: float, error_alpha0_per_L: float, dt_s: float, time_constant_s: float,
               limit_per_L: float) -> float:
    """One step of the integral trim of the target's mode-0 amplitude, 1/L: the trim moves by
    error * dt / tau (error = the plain target's :func:`mode0_amplitude` less that of the
    kbar the rig is measured to realise: the calibration curve at
    :func:`measured_temperatures`) and stays within +-limit (no wind-up while the target is
    out of reach). Returns the new trim; unchanged for a non-finite error or dt <= 0."""
    if not (np.isfinite(error_alpha0_per_L) and dt_s > 0.0):
        return trim_alpha0_per_L
    return float(np.clip(trim_alpha0_per_L + error_alpha0_per_L * dt_s / time_constant_s, -limit_per_L, limit_per_L))
