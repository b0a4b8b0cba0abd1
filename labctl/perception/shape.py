"""Stage 4 (shape part): the track -> centre height, mode amplitudes, curvature, up/down state.

Pure function of (track, geometry, visible camera, settings). Everything is computed on the
world plane (the track's ``world_mm``, or ``visible.pixel_to_world`` of its pixels for a
track that does not carry them: perspective and lens distortion undone), in units of the
strip length L, as a function of the material arc length s in [-1/2, 1/2] (the
track's stations):

- **tangent angle and curvature**: a local polynomial (Savitzky-Golay) fit of x(s) and y(s)
  over ``curvature_window_L`` around each station (the window slides inwards at the ends;
  applied as a correlation in the interior),
  theta = atan2(y', x'), kappa = (x' y'' - y' x'') / |p'|^3 in 1/L. The window is the
  curvature's resolution along the strip; noise falls as window^-5/2 and the bias of a
  smooth arch's curvature as window^2 (~0.01/L for the lab's arch at the default window).
- **centre height**: y at s = 0 (the material midpoint, as the elastica defines it) from a
  local quadratic fit over ``centre_window_L``, in L.
- **mode amplitudes**: the tangent angle decomposed on the flat-clamped buckling modes
  theta_i (PHYSICS.md section 3; normalised <theta_i^2 / 2> = 1, each rising from the left
  clamp, mode 0 the symmetric up arch), by least squares over the valid stations with
  quadrature weights (for a complete set of valid stations, the projections
  a_i = <theta theta_i> / 2). In the shallow limit sum a_i^2 = <theta^2 / 2> = eps.
- **state**: +1 (up) / -1 (down) when the symmetric mode 0 carries more than
  ``state_dead_band`` of the total amplitude sqrt(sum a_i^2), with its sign; 0 otherwise
  (uncertain: a flat strip, a shape in the middle of a snap, too few valid stations).
- **mid-snap**: the antisymmetric modes carry more than ``mid_snap_fraction`` of
  sum a_i^2 (a snap through the antisymmetric mode passes through such shapes).

The flat-clamped modes are :mod:`labctl.modes`' (``mode_table("clamped", m)``): ordered by
force, alternating symmetric and antisymmetric, mode 0 the up arch.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from labctl.geometry import PlaneCamera
from labctl.modes import ANTISYMMETRIC, mode_table
from labctl.perception.config import PerceptionConfig, ShapeConfig, part
from labctl.perception.tracking import track_world_mm
from labctl.strip import StripGeometry
from labctl.track import Track

__all__ = ["ShapeMeasures", "measure_shape"]


@functools.lru_cache(maxsize=16)
def _window_support(n: int, half: int, degree: int, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(support (n, n) float64 0/1: the samples each station's fit uses, their count (n,),
    and when every station's support is one contiguous run, its first sample (n,) (else
    None)). Read-only; cached."""
    v_op = _local_poly_operators(n, half, degree, ds)[0]
    used = np.abs(v_op) > 0
    support = used.astype(np.float64)
    count = np.maximum(used.sum(axis=1), 1)
    first = np.argmax(used, axis=1)
    cols = np.arange(n)
    contiguous = bool(np.all(used == ((cols[None, :] >= first[:, None]) & (cols[None, :] < (first + count)[:, None]))))
    for a in (support, count, first):
        a.setflags(write=False)
    return support, count, first if contiguous else None


def _window_fraction(valid: np.ndarray, n: int, half: int, degree: int, ds: float) -> np.ndarray:
    """(n,) fraction of valid samples in each station's fitting window: the count of valid
    samples (an exact integer, by a cumulative sum over a contiguous window) over the
    window's size."""
    support, count, first = _window_support(n, half, degree, ds)
    if first is None:
        return support @ valid.astype(np.float64) / count
    csum = np.concatenate([[0], np.cumsum(valid, dtype=np.int64)])
    return (csum[first + count] - csum[first]) / count


@functools.lru_cache(maxsize=16)
def _centre_fit(n: int, s_first: float, s_last: float,
                half_window_L: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For n uniform stations from s_first to s_last: (the stations s (n,), the indices
    (k,) of those within the centre window, the row (k,) of the pseudo-inverse of their
    quadratic Vandermonde matrix that gives the value at s = 0: the least-squares fit when
    all k are valid). Read-only; cached."""
    s = np.linspace(s_first, s_last, n)
    sel = np.flatnonzero(np.abs(s) <= half_window_L + 1e-12)
    row = np.linalg.pinv(np.vander(s[sel], 3, increasing=True))[0] if sel.size >= 3 else np.zeros(sel.size)
    for a in (s, sel, row):
        a.setflags(write=False)
    return s, sel, row


@functools.lru_cache(maxsize=16)
def _all_valid_modes(n: int, n_modes: int, s_key: tuple[float, float]) -> np.ndarray:
    """(m, n) theta -> mode amplitudes when every station is valid: the weighted least
    squares of :func:`measure_shape` as one operator. Read-only; cached."""
    phi, quad, _ = _basis(n, n_modes, s_key)
    a_mat = (phi * quad) @ phi.T
    op = np.linalg.solve(a_mat + 1e-12 * np.trace(a_mat) * np.eye(n_modes), phi * quad)
    op.setflags(write=False)
    return op


@functools.lru_cache(maxsize=16)
def _local_poly_operators(n: int, half: int, degree: int, ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(value, first, second derivative) operators (n, n) of the local polynomial fit of
    ``degree`` over 2 half + 1 uniformly spaced samples (spacing ds), the window sliding
    inwards at the ends. Read-only; cached."""
    size = min(2 * half + 1, n)
    ops = np.zeros((3, n, n))
    for i in range(n):
        a = min(max(i - half, 0), n - size)
        x = (np.arange(a, a + size) - i) * ds
        vand = np.vander(x, degree + 1, increasing=True)
        pinv = np.linalg.pinv(vand)  # (degree + 1, size)
        ops[0, i, a:a + size] = pinv[0]
        ops[1, i, a:a + size] = pinv[1]
        ops[2, i, a:a + size] = 2.0 * pinv[2]
    for op in ops:
        op.setflags(write=False)
    return ops[0], ops[1], ops[2]


@functools.lru_cache(maxsize=16)
def _banded_operators(n: int, half: int, degree: int,
                      ds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The first and second derivative operators of :func:`_local_poly_operators` as bands,
    for n >= 2 half + 3 stations: (the interior's centred rows (size,) of d1 and d2, the
    rows (2 half, size) of d1 then d2 of the first half stations on the first size samples,
    the same of the last half stations on the last size samples), size = 2 half + 1; the end
    rows complex (they multiply a complex centreline). Read-only; cached."""
    _, d1_op, d2_op = _local_poly_operators(n, half, degree, ds)
    size = 2 * half + 1
    out = (d1_op[half, :size].copy(), d2_op[half, :size].copy(),
           np.vstack([d1_op[:half, :size], d2_op[:half, :size]]).astype(np.complex128),
           np.vstack([d1_op[n - half:, n - size:], d2_op[n - half:, n - size:]]).astype(np.complex128))
    for a in out:
        a.setflags(write=False)
    return out


def _local_derivatives_complex(z: np.ndarray, half: int, degree: int, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """(dz / ds, d^2 z / ds^2), each (n,) complex128, of the local polynomial fits
    (:func:`_local_poly_operators`) at the n stations of the centreline z = x + i y (n,)
    complex128, spacing ``ds``: the fits are linear and real, so both coordinates are fitted
    at once.

    An interior station's window is centred on it, so there the fits are one correlation
    with the centred row of the operator; the ``half`` stations at each end, whose windows
    slide inwards, take their own rows (the operators are banded: a dense product would
    read n^2 coefficients for ~(2 half + 1) n non-zero ones).
    """
    n = z.shape[0]
    size = 2 * half + 1
    if n < size + 2:  # no interior stations: every window touches an end
        _, d1_op, d2_op = _local_poly_operators(n, half, degree, ds)
        return d1_op @ z, d2_op @ z
    c1, c2, left, right = _banded_operators(n, half, degree, ds)
    d1 = np.empty(n, np.complex128)
    d2 = np.empty(n, np.complex128)
    d1[half:n - half] = np.correlate(z, c1, "valid")
    d2[half:n - half] = np.correlate(z, c2, "valid")
    ends = left @ z[:size]
    d1[:half], d2[:half] = ends[:half], ends[half:]
    ends = right @ z[n - size:]
    d1[n - half:], d2[n - half:] = ends[:half], ends[half:]
    return d1, d2


def _local_derivatives(pts: np.ndarray, half: int, degree: int, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """(d pts / ds, d^2 pts / ds^2), each (n, 2) float64, of the local polynomial fits
    (:func:`_local_poly_operators`) at the n stations of ``pts`` (n, 2), spacing ``ds``
    (:func:`_local_derivatives_complex` on x + i y)."""
    z = _as_complex(pts)
    d1, d2 = _local_derivatives_complex(z, half, degree, ds)
    return d1.view(np.float64).reshape(-1, 2), d2.view(np.float64).reshape(-1, 2)


def _as_complex(pts: np.ndarray) -> np.ndarray:
    """(n,) complex128 x + i y of points (n, 2) (a view when they are contiguous float64)."""
    return np.ascontiguousarray(pts, dtype=np.float64).view(np.complex128).reshape(-1)


@functools.lru_cache(maxsize=16)
def _basis(n: int, n_modes: int, s_key: tuple[float, float]
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta_i of the flat-clamped modes at n uniform stations (m, n), Simpson / trapezoid
    quadrature weights (n,), which modes are antisymmetric (m,) bool). Read-only; cached."""
    s = np.linspace(s_key[0], s_key[1], n)
    table = mode_table("clamped", n_modes)
    phi = table.theta(s)
    anti = np.array([family == ANTISYMMETRIC for family in table.family])
    w = np.ones(n)
    if n % 2 == 1 and n >= 3:
        w[1:-1:2] = 4.0
        w[2:-1:2] = 2.0
        w *= (s[1] - s[0]) / 3.0
    else:
        w[[0, -1]] = 0.5
        w *= s[1] - s[0]
    for a in (phi, w, anti):
        a.setflags(write=False)
    return phi, w, anti


@dataclass(frozen=True)
class ShapeMeasures:
    """The strip's shape from one track.

    centre_height_L: height y(s = 0) of the material midpoint above the clamp line, L
        (NaN when not measured).
    mode_amplitudes: (m,) amplitudes a_i of theta on the flat-clamped modes (mode 0 the
        symmetric arch, odd indices antisymmetric), rad.
    curvature_per_L: (n,) curvature kappa(s_j) = d theta / ds, 1/L.
    theta: (n,) tangent angle on the world plane, rad (0 along the clamp line, positive
        rising to the right).
    state: +1 up, -1 down, 0 uncertain (module docstring).
    mid_snap: the shape is dominated by the antisymmetric modes.
    antisymmetric_fraction: share of sum a_i^2 carried by the antisymmetric modes.
    valid: (n,) bool, theta and curvature trusted at the station (its neighbourhood valid).
    modal_residual_rad: RMS of theta minus its modal reconstruction over valid stations
        (large when the basis is too small for the shape), rad.
    flags: "no-track", "too-few-stations", "mid-snap", "flat".
    """

    centre_height_L: float
    mode_amplitudes: np.ndarray
    curvature_per_L: np.ndarray
    theta: np.ndarray
    state: int
    mid_snap: bool
    antisymmetric_fraction: float
    valid: np.ndarray
    modal_residual_rad: float
    flags: tuple[str, ...] = ()


def _unmeasured(n: int, m: int, flags: tuple[str, ...]) -> ShapeMeasures:
    nan = np.full(n, np.nan)
    return ShapeMeasures(math.nan, np.full(m, np.nan), nan, nan.copy(), 0, False, math.nan,
                         np.zeros(n, dtype=bool), math.nan, flags)


def measure_shape(track: Track, geometry: StripGeometry, visible: PlaneCamera,
                  cfg: ShapeConfig | PerceptionConfig | None = None) -> ShapeMeasures:
    """Shape measures of a track (module docstring).

    track: the tick's track (stations evenly spaced in s, as :func:`labctl.perception.track`
    makes them). geometry: the strip (its length L sets the units). visible: the camera the
    track is in. cfg: :class:`ShapeConfig` (or a :class:`PerceptionConfig`).
    """
    cfg = part(cfg, "shape", ShapeConfig)
    n = track.n
    m = cfg.basis_size
    if not track.found:
        return _unmeasured(n, m, ("no-track",))
    valid = np.asarray(track.valid, dtype=bool)
    n_valid = int(np.count_nonzero(valid))
    if n < 5 or n_valid / n < cfg.min_valid_fraction:  # (the valid fraction, as valid.mean())
        return _unmeasured(n, m, ("too-few-stations",))
    all_valid = n_valid == n
    s = np.asarray(track.s, dtype=np.float64)
    s_key = (float(s[0]), float(s[-1]))
    s_uniform, window, centre_row = _centre_fit(n, s_key[0], s_key[1], 0.5 * cfg.centre_window_L)
    ds = float(s[1] - s[0])
    uniform = bool((s == s_uniform).all())  # (the stations labctl makes: then evenly spaced)
    if not uniform:
        step = s[1:] - s[:-1]
        step -= ds
        if np.abs(step).max() > 1e-12 + 1e-9 * abs(ds):  # np.allclose, without its overhead
            raise ValueError("measure_shape: the track's stations must be evenly spaced in s")
    try:
        world_mm = track_world_mm(track, visible)
    except ValueError:
        return _unmeasured(n, m, ("no-track",))
    pts = world_mm - geometry.left_clamp_mm
    pts /= geometry.length_mm
    half = max(1, int(round(0.5 * cfg.curvature_window_L / ds)))
    d1, d2 = _local_derivatives_complex(_as_complex(pts), half, cfg.curvature_degree, ds)
    theta = np.angle(d1)
    speed2 = d1.real * d1.real
    speed2 += d1.imag * d1.imag
    np.maximum(speed2, 1e-300, out=speed2)
    kappa = (d1.conj() * d2).imag  # x' y'' - y' x''
    kappa /= speed2 * np.sqrt(speed2)
    # A station's theta and curvature are trusted when its window is mostly valid and its
    # immediate neighbours are.
    if all_valid:
        ok = np.ones(n, dtype=bool)
    else:
        frac = _window_fraction(valid, n, half, cfg.curvature_degree, ds)
        near = valid & np.concatenate([valid[1:], [True]]) & np.concatenate([[True], valid[:-1]])
        ok = near & (frac >= 0.8)
    # Centre height: local quadratic through the stations within the centre window.
    flags: list[str] = []
    if window.size >= 3 and uniform and (all_valid or valid[window].all()):
        centre_h = float(centre_row @ pts[window, 1])
    else:
        sel = np.flatnonzero((np.abs(s) <= 0.5 * cfg.centre_window_L + 1e-12) & valid)
        if sel.size >= 3:
            vand = np.vander(s[sel], 3, increasing=True)
            centre_h = float(np.linalg.lstsq(vand, pts[sel, 1], rcond=None)[0][0])
        else:
            centre_h = math.nan
    # Mode amplitudes: weighted least squares on the valid stations.
    phi, quad, anti_mode = _basis(n, m, s_key)
    if all_valid:
        wts = quad
        amps = _all_valid_modes(n, m, s_key) @ theta
    else:
        wts = quad * valid
        a_mat = (phi * wts) @ phi.T
        amps = np.linalg.solve(a_mat + 1e-12 * np.trace(a_mat) * np.eye(m), (phi * wts) @ theta)
    resid = theta - amps @ phi
    modal_res = math.sqrt(float((wts * resid) @ resid) / max(float(wts.sum()), 1e-300))
    total = float(amps @ amps)
    anti_amps = amps[anti_mode]
    anti = float(anti_amps @ anti_amps)
    anti_frac = anti / total if total > 0 else math.nan
    # Flat: total amplitude below a tenth of that of the nominal arch, sqrt(eps).
    flat = total < 0.01 * max(geometry.eps, 1e-12)
    state = 0
    if not flat and total > 0:
        ratio = amps[0] / math.sqrt(total)
        if ratio >= cfg.state_dead_band:
            state = 1
        elif ratio <= -cfg.state_dead_band:
            state = -1
    mid = bool(not flat and anti_frac > cfg.mid_snap_fraction)
    if mid:
        flags.append("mid-snap")
    if flat:
        flags.append("flat")
    return ShapeMeasures(centre_h, amps, kappa, theta, state, mid, anti_frac, ok, modal_res, tuple(flags))
