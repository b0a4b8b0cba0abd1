"""kbar(T) procedure: the strip free at one end, heated uniformly to a series of temperatures.

Why a free end: with both ends flat-clamped only kbar' shapes the arch (PHYSICS.md section
2), so a uniform kbar is invisible. With one end free there is no load, the bending moment
vanishes everywhere and the strip's curvature *is* its preferred curvature, pointwise:
kappa(S) = kbar(T(S)) / L. The fixture (:class:`Cantilever`) holds a piece of the strip in
the rig's left clamp with a short free length (13 mm by default: at room temperature the
strip curls by kbar x 13 / 40 = 1.69 rad, staying inside the projector's field and the
cameras' views; a 40 mm strip would curl by 5.2 rad, nearly a full turn, out of view), the
clamp tilted by half that turn so the free end never points more than ~48 degrees from the
horizontal (the simulator's renderers cut a free end square in image columns, which over a
steep end would spoil its last millimetres).

Procedure (:func:`calibrate_kbar`), per temperature level:

1. the strip is lit at one projector code over its whole length, and nothing else: the
   light is drawn along the tracked shape (band plus ``mask_margin_mm`` each side, past the
   free end; :func:`labctl.mask.draw_mask` through the projector calibration) and redrawn
   as the strip moves. Lighting the whole field would warm the backdrop everywhere but in
   the strip's own shadow, a dip under the strip that thermal sampling cannot see from the
   flanks (-0.05 K on the plateau in simulation at 25 K over ambient). Codes for target
   temperatures come from the gain (temperature rise per code) measured on the levels so
   far (a linear heat balance; re-estimated at every level);
2. wait for steady state: every ``check_interval_s`` the mean thermal image over the hot
   band (the strip) is compared with the previous one; steady when the mean change is below
   ``settle_tol_k`` for two checks in a row (at least ``min_settle_s``, at most
   ``max_settle_s``, after which the point is kept and flagged);
3. measure: the mean of ``visible_frames`` visible frames is tracked
   (:func:`track_cantilever`: a ridge follower from the clamp, then sub-pixel edge pairs
   along the normals, into a :class:`labctl.track.Track` from the clamp (s = -1/2) to just
   short of the free end (s = +1/2); perception's :func:`labctl.perception.track` follows a
   strip from clamp to clamp and cannot be used for a free end); the temperature along it
   is :func:`labctl.perception.sample_temperature`'s on the mean of ``thermal_frames``
   frames, through the visible and thermal calibrations;
4. the point (T, kbar) is taken on the plateau: stations beyond ``plateau_start_fraction``
   of the free length (clear of the clamp's cold zone, ~3 fin lengths of 1.8 mm), validly
   sampled, within ``plateau_band_k`` of their median temperature. T is their mean; kbar is
   L x the curvature at that temperature, from a fit of the tracked stations over the
   plateau's extent with curvature linear in the measured temperature along the strip
   (:func:`fit_plateau_curvature`): the plateau still warms by a few tenths of a kelvin
   towards the free end, and a curvature averaged over the stations would not belong to
   their mean temperature. (A local curvature per station, as
   :func:`labctl.perception.measure_shape` computes for the arch, is too noisy at this
   scale: with 0.3 um of position noise, its 1.5 mm window gives ~0.1/L per station; the
   arc over the ~5 mm plateau gives ~0.005/L.)

Heating goes up in steps chosen from the local slope, so that kbar changes by about
``max_step_per_L`` between levels (fine steps through the transition, coarse ones where the
curve is flat), until ``t_max_c``; cooling comes back down through every
``cooling_every``-th heating code (the hysteresis check) to dark. The curve
(:func:`fit_monotone_curve`): the weighted isotonic regression of all points (runs that
break monotonicity, where the noise exceeds the curve's rise, pooled), joined by PCHIP,
exactly the form of :class:`labctl.kbar_curve.KbarCurve` (measured points and their
monotone interpolant). Reported (kbar_T.report.yaml, with every raw point): the residuals
of the points about the curve (RMS, max, 1/L), the leave-one-out prediction errors (what
the interpolation between points is worth), the largest step between consecutive points,
and the hysteresis: each cooling point's kbar minus the heating points' curve at its
temperature (max and mean, 1/L).
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration import Bench, Progress, quiet
from labctl.calibration_files import (CalibrationRejected, CalibrationSet, Header, check_header, now_iso,
                                     write_text_atomic)
from labctl.geometry import PlaneCamera
from labctl.strip import StripGeometry
from labctl.track import Track

__all__ = [
    "Cantilever",
    "arc_positions",
    "CantileverTrack",
    "track_cantilever",
    "fit_plateau_curvature",
    "MonotoneFit",
    "fit_monotone_curve",
    "KbarPoint",
    "KbarSettings",
    "KbarCalibration",
    "KBAR_LIMITS",
    "calibrate_kbar",
]

KBAR_LIMITS = {"rms_per_L": 0.05, "max_per_L": 0.2, "max_step_per_L": 1.0, "hysteresis_max_per_L": 0.2}


@dataclass(frozen=True)
class Cantilever:
    """The kbar(T) fixture: the strip held by one clamp, free at the other end (world mm).

    clamp_mm: (x, y) where the strip leaves the clamp (default: the rig's left clamp face on
    the clamp line, the world origin). angle_rad: direction of the clamp's tangent (0: along
    +x); the default 0.845 rad (48.4 deg) is half the strip's turn at room temperature
    (5.2/L x 13 mm / 40 mm = 1.69 rad), so the curl is symmetric about the horizontal and
    the free end never points more than 48 deg from it. free_length_mm: material length
    from the clamp face to the free end.
    reference_length_mm: the length L that kbar is expressed in (the arch's strip length).
    band_width_mm: apparent width of the band the cameras see (the thickness).
    """

    clamp_mm: tuple[float, float] = (0.0, 0.0)
    angle_rad: float = 0.845
    free_length_mm: float = 13.0
    reference_length_mm: float = 40.0
    band_width_mm: float = 0.6

    def __post_init__(self) -> None:
        for name in ("free_length_mm", "reference_length_mm", "band_width_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Cantilever.{name}: must be finite and > 0, got {v!r}")
        if not all(math.isfinite(float(c)) for c in self.clamp_mm) or not math.isfinite(self.angle_rad):
            raise ValueError(f"Cantilever: clamp_mm and angle_rad must be finite, got {self.clamp_mm!r}, "
                             f"{self.angle_rad!r}")
        object.__setattr__(self, "clamp_mm", (float(self.clamp_mm[0]), float(self.clamp_mm[1])))

    @property
    def tangent(self) -> np.ndarray:
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])


def arc_positions(theta_nodes: np.ndarray, length_mm: float, origin_mm: np.ndarray, s_mm: np.ndarray) -> np.ndarray:
    """Positions (n, 2) at arc lengths s_mm (n,) of a curve with piecewise-constant curvature.

    theta_nodes: (m + 1,) tangent angle at m + 1 equally spaced nodes over [0, length_mm]
    (curvature constant between nodes, so each segment is an exact circular arc).
    origin_mm: (2,) position at s = 0.
    """
    origin_mm = np.asarray(origin_mm, dtype=np.float64)
    th = np.asarray(theta_nodes, dtype=np.float64)
    m = th.size - 1
    h = length_mm / m
    kappa = np.diff(th) / h
    # exact arc of each whole segment: h sinc(kappa h / 2) (cos, sin)(theta_mid)
    mid = 0.5 * (th[:-1] + th[1:])
    chord = h * _sinc(0.5 * kappa * h)
    nodes = np.empty((m + 1, 2))
    nodes[0] = origin_mm
    nodes[1:, 0] = origin_mm[0] + np.cumsum(chord * np.cos(mid))
    nodes[1:, 1] = origin_mm[1] + np.cumsum(chord * np.sin(mid))
    s = np.clip(np.asarray(s_mm, dtype=np.float64), 0.0, length_mm)
    k = np.minimum((s / h).astype(np.int64), m - 1)
    part = s - k * h
    kap = kappa[k]
    mid_p = th[k] + 0.5 * kap * part
    f = part * _sinc(0.5 * kap * part)
    out = nodes[k]
    out[:, 0] += f * np.cos(mid_p)
    out[:, 1] += f * np.sin(mid_p)
    return out


def _sinc(x: np.ndarray) -> np.ndarray:
    """sin(x) / x (1 at 0; the series below 1e-4, where the quotient loses digits)."""
    x = np.asarray(x, dtype=np.float64)
    small = np.abs(x) < 1e-4
    safe = np.where(small, 1.0, x)
    return np.where(small, 1.0 - x * x / 6.0, np.sin(safe) / safe)


# -- tracking the free strip -------------------------------------------------------------------


@dataclass(frozen=True)
class CantileverTrack:
    """A tracked free strip.

    track: the :class:`labctl.track.Track` (stations from the clamp, s = -1/2, to
    ``length_mm`` along the strip, s = +1/2). world_mm: (n, 2) station positions.
    length_mm: material length the stations span (the free length less the tip margin).
    followed_mm: how far the ridge follower got from the clamp. measured: (n,) bool,
    stations whose edges were measured. residual_px: RMS of the measured centres about the
    smoothed curve, visible px.
    """

    track: Track
    world_mm: np.ndarray
    length_mm: float
    followed_mm: float
    measured: np.ndarray
    residual_px: float
    band_width_mm: float = 0.6

    @property
    def geometry(self) -> StripGeometry:
        """The geometry perception needs for this track: a "strip" of the tracked length
        from the clamp at the world origin, no compression (its "right clamp" point is the
        straight strip's end, where sampling excludes the tip anyway)."""
        return StripGeometry(length_mm=self.length_mm, thickness_mm=self.band_width_mm, eps=0.0)


def _sample(image: np.ndarray, px: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 image at pixel positions (..., 2) (edge values outside)."""
    import cv2

    shape = px.shape[:-1]
    flat = px.reshape(-1, 2).astype(np.float32)
    out = cv2.remap(image, flat[:, 0:1], flat[:, 1:2], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.reshape(shape).astype(np.float64)


def _follow_ridge(img: np.ndarray, fixture: Cantilever, visible: PlaneCamera, step_mm: float,
                  search_mm: float, max_length_mm: float) -> np.ndarray:
    """Coarse centreline (m, 2) world mm of a dark band from the clamp point, by marching:
    predict one step ahead with the current tangent turned by the last step's turn, find the
    band on a profile across it (box matched filter), accept while the band's contrast holds."""
    w = fixture.band_width_mm
    d_off = w / 8.0  # 8 samples across the band
    n_side = int(math.ceil(search_mm / d_off))
    offs = np.arange(-n_side, n_side + 1) * d_off
    half = 4  # the band box: 9 samples, the band's width plus one sample
    flank = 4
    p = np.asarray(fixture.clamp_mm, dtype=np.float64)
    t = fixture.tangent
    pts = [p.copy()]
    turn = 0.0
    first_contrast = None
    misses = 0
    length = 0.0
    while length < max_length_mm:
        c, s_ = math.cos(turn), math.sin(turn)
        t_pred = np.array([c * t[0] - s_ * t[1], s_ * t[0] + c * t[1]])
        q = p + step_mm * t_pred
        nrm = np.array([-t_pred[1], t_pred[0]])
        prof_pts = q[None, :] + offs[:, None] * nrm[None, :]
        prof = _sample(img, visible.world_to_pixel(prof_pts))
        cum = np.concatenate([[0.0], np.cumsum(prof)])

        def box(a, b):
            a = np.clip(a, 0, prof.size)
            b = np.clip(b, 0, prof.size)
            return (cum[b] - cum[a]) / np.maximum(b - a, 1)

        k = np.arange(prof.size)
        band = box(k - half, k + half + 1)
        sides = 0.5 * (box(k - half - flank, k - half) + box(k + half + 1, k + half + 1 + flank))
        resp = sides - band  # a dark band on a brighter surround
        resp[: half + flank] = -np.inf
        resp[prof.size - half - flank:] = -np.inf
        kb = int(np.argmax(resp))
        contrast = float(resp[kb])
        if first_contrast is None:
            first_contrast = contrast
        if not (contrast > 0.35 * first_contrast and contrast > 0):
            misses += 1
            if misses >= 2:
                break
            p = q
            length += step_mm
            continue
        misses = 0
        frac = 0.0
        if 0 < kb < prof.size - 1 and np.isfinite(resp[kb - 1]) and np.isfinite(resp[kb + 1]):
            den = resp[kb - 1] - 2 * resp[kb] + resp[kb + 1]
            if den < 0:
                frac = 0.5 * (resp[kb - 1] - resp[kb + 1]) / den
        new = q + (offs[kb] + frac * d_off) * nrm
        d = new - p
        t_new = d / np.linalg.norm(d)
        turn = math.atan2(t[0] * t_new[1] - t[1] * t_new[0], float(t @ t_new))
        t = t_new
        p = new
        length += float(np.linalg.norm(d))
        pts.append(p.copy())
    return np.asarray(pts)


def _gauss_peak(gm: np.ndarray, g0: np.ndarray, gp: np.ndarray) -> np.ndarray:
    """Sub-sample offset of the peak of three positive samples (three-point Gaussian fit,
    exact for the derivative of a Gaussian-blurred edge); NaN where not a positive peak."""
    with np.errstate(divide="ignore", invalid="ignore"):
        lm, l0, lp = np.log(gm), np.log(g0), np.log(gp)
        den = lm - 2.0 * l0 + lp
        delta = 0.5 * (lm - lp) / den
    bad = ~((gm > 0) & (g0 > 0) & (gp > 0) & (den < 0) & (np.abs(delta) <= 0.5))
    delta[bad] = np.nan
    return delta


def _edge_offsets(img: np.ndarray, centres_px: np.ndarray, normals_px: np.ndarray, half_px: np.ndarray,
                  search_px: float, lines: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """(centre offset along the normal, edge distance), px, of a dark band at each station:
    the falling and rising edges are the extrema of the profile's derivative near -+ the
    half width (three-point Gaussian sub-pixel fit); NaN where not found."""
    n = centres_px.shape[0]
    reach = int(math.ceil(search_px + half_px.max() + 4))
    t = np.arange(-reach, reach + 1, dtype=np.float64)
    tang = np.stack([normals_px[:, 1], -normals_px[:, 0]], axis=1)
    along = (np.arange(lines) - 0.5 * (lines - 1)) * 1.0
    pts = (centres_px[:, None, None, :] + along[None, :, None, None] * tang[:, None, None, :]
           + t[None, None, :, None] * normals_px[:, None, None, :])
    prof = _sample(img, pts).mean(axis=1)  # (n, K)
    deriv = np.zeros_like(prof)
    deriv[:, 1:-1] = 0.5 * (prof[:, 2:] - prof[:, :-2])
    mid = reach
    rows = np.arange(n)
    edges = []
    s_int = int(math.ceil(search_px))
    for sign, centre in ((-1.0, -half_px), (1.0, half_px)):
        lo = np.clip(np.rint(mid + centre - s_int).astype(np.int64), 1, t.size - 2)
        hi = np.clip(np.rint(mid + centre + s_int).astype(np.int64), 1, t.size - 2)
        best = np.empty(n, dtype=np.int64)
        for j in range(n):
            seg = sign * deriv[j, lo[j] : hi[j] + 1]
            best[j] = lo[j] + int(np.argmax(seg))
        best = np.clip(best, 1, t.size - 2)
        g0 = sign * deriv[rows, best]
        gm = sign * deriv[rows, best - 1]
        gp = sign * deriv[rows, best + 1]
        edges.append(t[best] + _gauss_peak(gm, g0, gp))
    e0, e1 = edges
    return 0.5 * (e0 + e1), e1 - e0


def _curve_to_length(hermite_curve, knots: np.ndarray, start_tangent: np.ndarray, length: float):
    """The Hermite curve through ``knots`` (clamp tangent at the start), continued straight
    along its end tangent when it is shorter than ``length`` (unmeasured stations at the tip
    then get distinct positions along the continuation)."""
    curve = hermite_curve(knots, start_tangent)
    if curve.length < length:
        end = knots[-1] - knots[-2]
        end = end / np.linalg.norm(end)
        knots = np.vstack([knots, knots[-1] + end * (length - curve.length + 0.05)])
        curve = hermite_curve(knots, start_tangent)
    return curve


def track_cantilever(image: np.ndarray, fixture: Cantilever, visible: PlaneCamera, *, n_stations: int = 61,
                     tip_margin_mm: float = 0.9, passes: int = 3, search_px: float = 4.0) -> CantileverTrack:
    """Track the free strip in a visible frame (module docstring, step 3).

    image: (H, W) visible frame (any real dtype; a mean of frames is fine). fixture: where
    the clamp is. visible: the visible calibration. n_stations: stations from the clamp to
    ``free_length - tip_margin_mm`` (the free end's rounded tip is not a band).
    ValueError if the strip is not found from the clamp on.
    """
    from labctl.perception.curve import hermite_curve
    from labctl.perception.tracking import apparent_half_width_px

    img = np.asarray(image, dtype=np.float32)
    length = fixture.free_length_mm - tip_margin_mm
    coarse = _follow_ridge(img, fixture, visible, step_mm=0.4, search_mm=max(1.0, 1.5 * fixture.band_width_mm),
                           max_length_mm=fixture.free_length_mm + 1.0)
    seg = np.linalg.norm(np.diff(coarse, axis=0), axis=1)
    followed = float(seg.sum())
    if followed < 0.8 * length:
        raise ValueError(f"track_cantilever: the strip was followed for only {followed:.2f} mm of {length:.2f} mm")
    s_mm = np.linspace(0.0, length, n_stations)
    curve = _curve_to_length(hermite_curve, coarse, fixture.tangent, length)
    world, _, _ = curve.at_lengths(s_mm)
    measured = np.zeros(n_stations, dtype=bool)
    resid = math.nan
    for _ in range(passes):
        px = visible.world_to_pixel(world)
        d = np.gradient(px, axis=0)
        tan = d / np.linalg.norm(d, axis=1, keepdims=True)
        nrm = np.stack([-tan[:, 1], tan[:, 0]], axis=1)
        half = apparent_half_width_px(visible, world, fixture.band_width_mm)
        off, width = _edge_offsets(img, px, nrm, half, search_px)
        ok = np.isfinite(off) & (np.abs(width - 2 * half) <= 0.3 * 2 * half) & (s_mm > 0.3)
        if ok.sum() < 0.6 * n_stations:
            raise ValueError(f"track_cantilever: edges found at only {int(ok.sum())} of {n_stations} stations")
        meas_px = px + np.where(ok, off, 0.0)[:, None] * nrm
        meas_mm = visible.pixel_to_world(meas_px)
        knots = np.vstack([np.asarray(fixture.clamp_mm)[None, :], meas_mm[ok]])
        keep = np.r_[True, np.linalg.norm(np.diff(knots, axis=0), axis=1) > 1e-6]
        curve = _curve_to_length(hermite_curve, knots[keep], fixture.tangent, length)
        world, _, _ = curve.at_lengths(s_mm)
        resid = float(np.sqrt(np.mean(off[ok] ** 2)))
        measured = ok
        search_px = 2.0
    px = visible.world_to_pixel(world)
    d = np.gradient(px, axis=0)
    trk = Track(s=np.linspace(-0.5, 0.5, n_stations), xy_px=px, tangent_rad=np.arctan2(d[:, 1], d[:, 0]),
                valid=measured | (s_mm <= 0.3), width_px=float(np.nanmedian(2 * half)), quality=float(measured.mean()),
                found=True, flags=())
    return CantileverTrack(trk, world, length, followed, measured, resid, fixture.band_width_mm)


def fit_plateau_curvature(s_mm: np.ndarray, xy_mm: np.ndarray, temp_c: np.ndarray,
                          temp_ref_c: float | None = None) -> tuple[float, float, float, float]:
    """Curvature at a reference temperature from tracked positions and the temperature along
    the strip: (kappa at temp_ref 1/mm, its standard error, d kappa / dT 1/(mm K), RMS
    position residual mm).

    s_mm: (n >= 6,) arc lengths of the stations (increasing); xy_mm: (n, 2) their positions;
    temp_c: (n,) their measured temperatures (NaN allowed: interpolated from the others).
    temp_ref_c: default the mean of the finite temperatures.
    Model (the strip is free, so its curvature is kbar(T(S)) / L pointwise; kbar linearised
    over the plateau's few tenths of a kelvin): kappa(S) = a + b (T(S) - T_ref), theta its
    integral, positions the integral of (cos, sin) theta from the station nearest the mean
    arc length; five parameters (that station's position and angle, a, b), least squares on
    the positions. The measured temperature profile only shapes the curvature profile (b is
    a few 1e-3 /mm per K), so its noise barely matters; a is the curvature where T = T_ref.
    """
    from scipy.optimize import least_squares

    s = np.asarray(s_mm, dtype=np.float64)
    p = np.asarray(xy_mm, dtype=np.float64)
    tc = np.asarray(temp_c, dtype=np.float64)
    if s.size < 6 or p.shape != (s.size, 2) or tc.shape != s.shape:
        raise ValueError(f"fit_plateau_curvature: need n >= 6 stations with (n, 2) positions and (n,) "
                         f"temperatures, got {s.shape}, {p.shape}, {tc.shape}")
    good = np.isfinite(tc)
    if good.sum() < 2:
        raise ValueError("fit_plateau_curvature: fewer than 2 measured temperatures")
    t_ref = float(np.mean(tc[good])) if temp_ref_c is None else float(temp_ref_c)
    tc = np.interp(s, s[good], tc[good])
    # fine grid: 10 sub-steps per station interval, stations on it
    sub = 10
    fine = np.concatenate([np.linspace(s[i], s[i + 1], sub, endpoint=False) for i in range(s.size - 1)] + [s[-1:]])
    at = np.arange(s.size) * sub
    i_ref = int(np.argmin(np.abs(s - np.mean(s))))
    t_fine = np.interp(fine, s, tc) - t_ref
    h = np.diff(fine)
    cum_t = np.concatenate([[0.0], np.cumsum(0.5 * h * (t_fine[1:] + t_fine[:-1]))])
    cum_t -= cum_t[at[i_ref]]
    ds = fine - s[i_ref]

    def model(x):
        th = x[2] + x[3] * ds + x[4] * cum_t
        c, sn = np.cos(th), np.sin(th)
        px = np.concatenate([[0.0], np.cumsum(0.5 * h * (c[1:] + c[:-1]))])
        py = np.concatenate([[0.0], np.cumsum(0.5 * h * (sn[1:] + sn[:-1]))])
        px = px[at] - px[at[i_ref]] + x[0]
        py = py[at] - py[at[i_ref]] + x[1]
        return np.stack([px, py], axis=1)

    j0, j1 = max(i_ref - 1, 0), min(i_ref + 1, s.size - 1)
    d = p[j1] - p[j0]
    d0 = p[1] - p[0]
    d1 = p[-1] - p[-2]
    turn = math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(d0 @ d1))
    x0 = np.array([p[i_ref, 0], p[i_ref, 1], math.atan2(d[1], d[0]), turn / max(s[-1] - s[0], 1e-9), 0.0])
    sol = least_squares(lambda x: (model(x) - p).ravel(), x0, method="lm", x_scale="jac")
    r = sol.fun
    var = float(r @ r) / max(r.size - x0.size, 1)
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * var
        sem = math.sqrt(max(cov[3, 3], 0.0))
    except np.linalg.LinAlgError:
        sem = math.inf
    return float(sol.x[3]), sem, float(sol.x[4]), math.sqrt(float(r @ r) / s.size)


# -- the monotone curve --------------------------------------------------------------------------


@dataclass(frozen=True)
class MonotoneFit:
    """A monotone curve through (T, kbar) points: their weighted isotonic regression, joined
    by PCHIP (the interpolant :class:`labctl.kbar_curve.KbarCurve` uses).

    temps_c, kbars_per_L: (m,) the curve's points, strictly increasing temperatures and
    strictly monotone kbar (points within ``merge_k`` of each other merged; runs that break
    monotonicity pooled into their weighted mean). residuals: (n,) measured kbar minus the
    curve at every input point, 1/L. rms, max: of those. loo_residuals: (n,) leave-one-out
    prediction errors (the curve refitted without the point, at its temperature; NaN for the
    two end points), 1/L: what the curve's interpolation between points is worth.
    """

    temps_c: np.ndarray
    kbars_per_L: np.ndarray
    residuals: np.ndarray
    rms: float
    max: float
    loo_residuals: np.ndarray
    increasing: bool

    @property
    def temp_range_c(self) -> tuple[float, float]:
        return (float(self.temps_c[0]), float(self.temps_c[-1]))

    def __call__(self, temp_c: np.ndarray) -> np.ndarray:
        return _pchip(self.temps_c, self.kbars_per_L, temp_c)


def _pchip(t: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
    from scipy.interpolate import PchipInterpolator

    xx = np.clip(np.asarray(x, dtype=np.float64), t[0], t[-1])
    if t.size == 1:
        return np.full(xx.shape, y[0])
    return PchipInterpolator(t, y, extrapolate=False)(xx)


def _isotonic(t: np.ndarray, y: np.ndarray, w: np.ndarray, increasing: bool, merge_k: float):
    """(block temperatures, block values) of the weighted isotonic regression (pool adjacent
    violators) of points sorted by t, after merging points closer than merge_k."""
    order = np.argsort(t, kind="stable")
    t, y, w = t[order], y[order], w[order]
    sign = 1.0 if increasing else -1.0
    blocks: list[list[float]] = []  # [sum w, sum w t, sum w y]
    for ti, yi, wi in zip(t, y, w):
        if blocks and ti - blocks[-1][1] / blocks[-1][0] < merge_k:
            b = blocks[-1]
            b[0] += wi
            b[1] += wi * ti
            b[2] += wi * yi
        else:
            blocks.append([wi, wi * ti, wi * yi])
        while len(blocks) > 1 and sign * (blocks[-1][2] / blocks[-1][0] - blocks[-2][2] / blocks[-2][0]) <= 0:
            b = blocks.pop()
            a = blocks[-1]
            a[0] += b[0]
            a[1] += b[1]
            a[2] += b[2]
    arr = np.asarray(blocks)
    return arr[:, 1] / arr[:, 0], arr[:, 2] / arr[:, 0]


def fit_monotone_curve(temps_c: np.ndarray, kbars: np.ndarray, sigma: np.ndarray | None = None, *,
                       increasing: bool | None = None, merge_k: float = 0.05) -> MonotoneFit:
    """The monotone curve through (T, kbar) points (:class:`MonotoneFit`).

    temps_c, kbars: (n >= 2,) points. sigma: (n,) standard errors of kbar (weights
    1 / sigma^2; None: equal). increasing: the direction (None: from the sign of a
    straight-line fit). merge_k: points closer than this in temperature are averaged.
    """
    t = np.asarray(temps_c, dtype=np.float64)
    y = np.asarray(kbars, dtype=np.float64)
    if t.shape != y.shape or t.ndim != 1 or t.size < 2:
        raise ValueError(f"fit_monotone_curve: need matching (n >= 2,) arrays, got {t.shape}, {y.shape}")
    if not (np.isfinite(t).all() and np.isfinite(y).all()):
        raise ValueError("fit_monotone_curve: points must be finite")
    w = np.ones_like(t) if sigma is None else 1.0 / np.maximum(np.asarray(sigma, dtype=np.float64), 1e-9) ** 2
    if increasing is None:
        increasing = bool(np.polyfit(t, y, 1)[0] >= 0) if np.ptp(t) > 0 else True
    bt, by = _isotonic(t, y, w, increasing, merge_k)
    if bt.size < 2:
        raise ValueError("fit_monotone_curve: the points pool into a single value (no temperature dependence)")
    res = y - _pchip(bt, by, t)
    loo = np.full(t.size, np.nan)
    inner = np.flatnonzero((t > t.min()) & (t < t.max()))
    for i in inner:
        keep = np.ones(t.size, dtype=bool)
        keep[i] = False
        lt, ly = _isotonic(t[keep], y[keep], w[keep], increasing, merge_k)
        if lt.size >= 2:
            loo[i] = y[i] - _pchip(lt, ly, t[i : i + 1])[0]
    return MonotoneFit(bt, by, res, float(np.sqrt(np.mean(res * res))), float(np.max(np.abs(res))), loo, increasing)


# -- the procedure ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class KbarPoint:
    """One steady-state measurement: plateau values and what went into them."""

    temp_c: float
    kbar_per_L: float
    temp_sem_k: float
    kbar_sem_per_L: float
    stations: int
    direction: str
    level: int
    settle_s: float
    settled: bool
    t_s: float

    def to_dict(self) -> dict:
        return {"temp_c": self.temp_c, "kbar_per_L": self.kbar_per_L, "temp_sem_k": self.temp_sem_k,
                "kbar_sem_per_L": self.kbar_sem_per_L, "stations": self.stations, "direction": self.direction,
                "level": self.level, "settle_s": self.settle_s, "settled": self.settled, "t_s": self.t_s}

    def sigma_per_L(self, slope_per_k: float) -> float:
        """Standard error of the point's kbar including its temperature's, at a local slope."""
        return math.hypot(self.kbar_sem_per_L, slope_per_k * self.temp_sem_k)


@dataclass(frozen=True)
class KbarSettings:
    """How the kbar(T) procedure runs (module docstring).

    t_max_c: the heating stops at the first level at or above it. probe_level: projector
    code of the first heated level (it measures the gain, a few kelvin). max_step_per_L:
    the next heating target is chosen so that kbar changes by about this much (from the
    local slope, extrapolated), within min_step_k .. max_step_k of temperature. max_levels:
    cap on heating levels. cooling_every: on the way down, every n-th heating level's code
    again (0: no cooling branch). mask_margin_mm: the light covers the strip's band plus
    this much each side (and beyond the free end); it is redrawn along the tracked shape
    every mask_interval_s for the first mask_fast_s of a level (while the strip moves), then
    at every check. check_interval_s, settle_tol_k, min_settle_s,
    max_settle_s: steady-state test. visible_frames, thermal_frames: frames averaged per
    measurement. n_stations: tracked stations. plateau_start_fraction, plateau_tip_gap_mm,
    plateau_band_k, min_plateau_stations: the plateau (its temperatures from stations at
    least plateau_tip_gap_mm short of the free end: the end's own thermal footprint reads
    low). strip_id: written into the curve file.
    """

    t_max_c: float = 75.0
    probe_level: int = 8
    max_step_per_L: float = 0.5
    min_step_k: float = 1.5
    max_step_k: float = 6.0
    max_levels: int = 40
    cooling_every: int = 2
    mask_margin_mm: float = 0.1
    mask_interval_s: float = 5.0
    mask_fast_s: float = 25.0
    check_interval_s: float = 10.0
    settle_tol_k: float = 0.03
    min_settle_s: float = 20.0
    max_settle_s: float = 300.0
    visible_frames: int = 6
    thermal_frames: int = 8
    n_stations: int = 61
    plateau_start_fraction: float = 0.5
    plateau_tip_gap_mm: float = 1.5
    plateau_band_k: float = 0.5
    min_plateau_stations: int = 5
    strip_id: str = "unnamed"


@dataclass(frozen=True)
class KbarCalibration:
    """The result: the curve, its fit and the report header.

    curve: the :class:`labctl.kbar_curve.KbarCurve` to write (kbar_T.yaml): the monotone
    fit's points. fit: the :class:`MonotoneFit` of every point. points: the measurements.
    header: residuals, limits, hysteresis and a summary (kbar_T.report.yaml, with the points).
    hysteresis: (k,) cooling kbar minus the heating curve at each cooling point's
    temperature, 1/L.
    """

    curve: object
    fit: MonotoneFit
    points: list[KbarPoint]
    header: Header
    hysteresis: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def check(self) -> None:
        check_header(self.header, "kbar(T) calibration")

    def save(self, folder: str | Path) -> tuple[Path, Path]:
        """Check, then write ``kbar_T.yaml`` (the curve) and ``kbar_T.report.yaml`` (header
        and raw points); a refused calibration writes nothing."""
        import yaml

        self.check()
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        report = self.header.to_dict()
        report["points"] = [p.to_dict() for p in self.points]
        rep_path = folder / "kbar_T.report.yaml"
        write_text_atomic(rep_path, yaml.safe_dump(report, sort_keys=False))
        curve_path = folder / "kbar_T.yaml"
        write_text_atomic(curve_path, self.curve.to_yaml())
        return curve_path, rep_path


def _band_change(a: np.ndarray, b: np.ndarray) -> float:
    """Mean change b - a over the hottest band of b (the strip's pixels: above half-way from
    the median to the 99.9th percentile), K."""
    med = float(np.median(b))
    top = float(np.percentile(b, 99.9))
    mask = b > med + 0.5 * (top - med)
    if mask.sum() < 5 or not top > med + 0.2:
        return float(np.mean(np.abs(b - a)))
    return float(np.mean((b - a)[mask]))


def _settle(bench: Bench, s: KbarSettings, t_on: float, remask) -> tuple[float, bool]:
    """Wait for steady state (module docstring, step 2); ``remask()`` redraws the light along
    the strip's current shape every ``mask_interval_s`` while it moves and at every check."""
    t0 = t_on
    t_mask = t_on
    prev = None
    quiet_checks = 0
    t_check = t_on + s.check_interval_s
    while True:
        now = bench.clock.now_s()
        t_next_mask = t_mask + (s.mask_interval_s if now - t0 < s.mask_fast_s else s.check_interval_s)
        if t_next_mask < t_check:
            bench.clock.sleep_until(t_next_mask)
            t_mask = bench.clock.now_s()
            remask()
            continue
        cur, _ = bench.mean_thermal(4, t_check)
        t = bench.clock.now_s()
        if prev is not None:
            change = abs(_band_change(prev, cur))
            quiet_checks = quiet_checks + 1 if change < s.settle_tol_k else 0
            if quiet_checks >= 2 and t - t0 >= s.min_settle_s:
                return t - t0, True
            if t - t0 >= s.max_settle_s:
                return t - t0, False
        prev = cur
        remask()
        t_mask = t
        t_check = t + s.check_interval_s


def _measure(bench: Bench, fixture: Cantilever, calib: CalibrationSet, s: KbarSettings):
    """((T, kbar, T sem, kbar sem, stations) or None, the track, the thermal sample)."""
    from labctl.frames import FfcState, ThermalFrame
    from labctl.perception import sample_temperature

    t = bench.clock.now_s()
    vis = bench.mean_visible(s.visible_frames, t)
    tmean, last = bench.mean_thermal(s.thermal_frames, t)
    ct = track_cantilever(vis, fixture, calib.visible, n_stations=s.n_stations)
    frame = ThermalFrame(tmean, last.t_device_s, last.counter, FfcState.COMPLETE, False, last.t_host_s)
    sample, _ = sample_temperature(frame, ct.track, calib, ct.geometry)
    s_mm = (ct.track.s + 0.5) * ct.length_mm
    ok = (sample.valid & ct.measured & (s_mm >= s.plateau_start_fraction * fixture.free_length_mm)
          & (s_mm <= fixture.free_length_mm - s.plateau_tip_gap_mm) & np.isfinite(sample.temp_c))
    if ok.sum() < s.min_plateau_stations:
        return None, ct, sample
    med = float(np.median(sample.temp_c[ok]))
    ok &= np.abs(sample.temp_c - med) <= s.plateau_band_k
    if ok.sum() < s.min_plateau_stations:
        return None, ct, sample
    # the curvature at the plateau's mean temperature, from every measured station over the
    # plateau's extent (temperatures where validly sampled)
    idx = np.flatnonzero(ok)
    span = np.arange(idx[0], s_mm.size)
    span = span[ct.measured[span]]
    tt = sample.temp_c[ok]
    t_span = np.where(ok[span], sample.temp_c[span], np.nan)
    kappa, k_sem, _, _ = fit_plateau_curvature(s_mm[span], ct.world_mm[span], t_span, float(tt.mean()))
    n = int(ok.sum())
    # neighbouring stations share thermal pixels (a station every 0.2 mm, a pixel every
    # 0.29 mm, the PSF): the mean's standard error from an effective count of independent ones
    n_eff = max(1.0, (s_mm[idx[-1]] - s_mm[idx[0]]) / 0.6)
    t_sem = float(tt.std(ddof=1) / math.sqrt(n_eff)) if n > 1 else math.inf
    scale = fixture.reference_length_mm
    return (float(tt.mean()), kappa * scale, t_sem, k_sem * scale, n), ct, sample


def _next_target(heating: list[KbarPoint], s: KbarSettings) -> float:
    """The next heating temperature: a step that changes kbar by about max_step_per_L, the
    local slope extrapolated from the last two intervals (it grows into the transition)."""
    pts = sorted(heating, key=lambda p: p.temp_c)
    last = pts[-1]
    if len(pts) < 2:
        return last.temp_c + s.max_step_k
    a, b = pts[-2], pts[-1]
    slope = abs(b.kbar_per_L - a.kbar_per_L) / max(b.temp_c - a.temp_c, 1e-6)
    if len(pts) >= 3:
        c = pts[-3]
        prev = abs(a.kbar_per_L - c.kbar_per_L) / max(a.temp_c - c.temp_c, 1e-6)
        slope *= float(np.clip(slope / max(prev, 1e-9), 1.0, 3.0))
    step = float(np.clip(s.max_step_per_L / max(slope, 1e-9), s.min_step_k, s.max_step_k))
    return last.temp_c + step


def calibrate_kbar(bench: Bench, fixture: Cantilever, visible: PlaneCamera, thermal: PlaneCamera,
                   projector: PlaneCamera, *, settings: KbarSettings = KbarSettings(), limits: dict | None = None,
                   progress: Progress = quiet) -> KbarCalibration:
    """Measure kbar(T) on the cantilever fixture (module docstring).

    bench: the "cantilever" target. fixture: the clamp and the free length. visible,
    thermal, projector: the plane-camera calibrations (tracking and sampling go through them).
    CalibrationRejected when too few levels could be measured.
    """
    from labctl.kbar_curve import KbarCurve
    from labctl.mask import draw_mask

    limits = dict(KBAR_LIMITS if limits is None else limits)
    s = settings
    calib = CalibrationSet(visible, thermal, projector, None)
    w, h = bench.projector.size_px
    points: list[KbarPoint] = []
    failures: list[str] = []

    state: dict = {"track": None}

    def current_track() -> CantileverTrack | None:
        frame = bench.visible_frames(1, bench.clock.now_s())[0]
        try:
            state["track"] = track_cantilever(frame.image, fixture, visible, n_stations=s.n_stations, passes=1)
        except ValueError:
            pass  # keep the last good shape (a blurred frame mid-motion)
        return state["track"]

    def lit(code: int) -> np.ndarray:
        """The strip's footprint (band + margin each side, continued past the free end) at ``code``."""
        img = np.zeros((h, w), dtype=np.uint8)
        ct = current_track() if code > 0 else None
        if ct is None:
            return img
        pts = ct.world_mm
        end = pts[-1] - pts[-2]
        end = end / np.linalg.norm(end)
        reach = fixture.free_length_mm - ct.length_mm + s.mask_margin_mm
        pts = np.vstack([pts, pts[-1] + end * reach])
        draw_mask(np.ones(pts.shape[0], dtype=bool), pts, 0.5 * fixture.band_width_mm + s.mask_margin_mm,
                  projector.world_to_pixel, img, value=code)
        return img

    def level_point(code: int, direction: str) -> KbarPoint | None:
        t_on = bench.show(lit(code))
        settle_s, settled = _settle(bench, s, t_on, lambda: bench.show(lit(code)) if code > 0 else None)
        try:
            res, *_ = _measure(bench, fixture, calib, s)
        except ValueError as exc:
            failures.append(f"level {code} ({direction}): {exc}")
            progress(f"kbar: level {code}: not measured ({exc})")
            return None
        if res is None:
            failures.append(f"level {code} ({direction}): too few plateau stations")
            progress(f"kbar: level {code}: too few plateau stations")
            return None
        temp, kbar, t_sem, k_sem, n = res
        p = KbarPoint(temp, kbar, t_sem, k_sem, n, direction, code, settle_s, settled, bench.clock.now_s())
        points.append(p)
        progress(f"kbar: {direction} level {code:3d}: T = {temp:6.2f} C, kbar = {kbar:+.4f} /L "
                 f"({n} stations, settled in {settle_s:.0f} s{'' if settled else ', NOT settled'})")
        return p

    first = level_point(0, "heating")
    if first is None:
        raise CalibrationRejected(None, "kbar", failures, "the strip could not be measured with the projector dark")
    t_amb = first.temp_c
    codes: list[int] = [0]
    code = int(np.clip(s.probe_level, 1, 255))
    while len(codes) < s.max_levels:
        codes.append(code)
        p = level_point(code, "heating")
        heating = [q for q in points if q.direction == "heating"]
        if p is not None and p.temp_c >= s.t_max_c:
            break
        heated = [q for q in heating if q.level > 0]
        if not heated:
            failures.append("no temperature rise under the projector: is it on and aimed at the strip?")
            break
        c = np.array([q.level for q in heated], dtype=float)
        d = np.array([q.temp_c - t_amb for q in heated])
        gain = float(c @ d / (c @ c))  # kelvin per code, through the dark level
        if not gain > 0.01:
            failures.append(f"the strip barely warms under the projector ({gain:.3g} K per code)")
            break
        target = min(_next_target(heating, s), s.t_max_c + 0.5)
        code = max(code + 1, int(round((target - t_amb) / gain)))
        if code > 255:
            failures.append(f"{s.t_max_c:g} C needs more than the projector's full power")
            break
    if s.cooling_every > 0:
        for code in sorted(set(codes[1:-1][::-1][s.cooling_every - 1 :: s.cooling_every]), reverse=True):
            level_point(code, "cooling")
        level_point(0, "cooling")
    bench.blank()
    if len(points) < 4:
        raise CalibrationRejected(None, "kbar", failures, f"only {len(points)} levels were measured (need 4)")
    temps = np.array([p.temp_c for p in points])
    kbars = np.array([p.kbar_per_L for p in points])
    rough = fit_monotone_curve(temps, kbars)
    slope = np.gradient(rough(np.linspace(*rough.temp_range_c, 400)), np.linspace(*rough.temp_range_c, 400))
    slope_at = np.interp(temps, np.linspace(*rough.temp_range_c, 400), np.abs(slope))
    sig = np.array([p.sigma_per_L(sl) for p, sl in zip(points, slope_at)])
    fit = fit_monotone_curve(temps, kbars, sig, increasing=rough.increasing)
    heat = [p for p in points if p.direction == "heating"]
    cool = [p for p in points if p.direction == "cooling"]
    hyst = np.zeros(0)
    if len(heat) >= 2 and cool:
        hfit = fit_monotone_curve(np.array([p.temp_c for p in heat]), np.array([p.kbar_per_L for p in heat]),
                                  increasing=fit.increasing)
        lo_h, hi_h = hfit.temp_range_c
        inside = [p for p in cool if lo_h <= p.temp_c <= hi_h]
        hyst = np.array([p.kbar_per_L - float(hfit(np.array([p.temp_c]))[0]) for p in inside])
    loo = fit.loo_residuals[np.isfinite(fit.loo_residuals)]
    steps = np.abs(np.diff(fit.kbars_per_L))
    residuals = {"rms_per_L": fit.rms, "max_per_L": fit.max,
                 "max_step_per_L": float(steps.max()) if steps.size else 0.0}
    if hyst.size:
        residuals["hysteresis_max_per_L"] = float(np.max(np.abs(hyst)))
    lo, hi = fit.temp_range_c
    summary = {"target": "cantilever", "free_length_mm": fixture.free_length_mm,
               "reference_length_mm": fixture.reference_length_mm, "levels": len(points),
               "heating_levels": len(heat), "cooling_levels": len(cool), "temp_range_c": [lo, hi],
               "curve_points": int(fit.temps_c.size),
               "loo_rms_per_L": float(np.sqrt(np.mean(loo * loo))) if loo.size else math.nan,
               "loo_max_per_L": float(np.max(np.abs(loo))) if loo.size else math.nan,
               "hysteresis_mean_per_L": float(np.mean(hyst)) if hyst.size else math.nan,
               "unsettled_levels": sum(not p.settled for p in points), "failures": failures,
               "curve": "weighted isotonic regression of the points, PCHIP between them"}
    header = Header("kbar-calibration", "kbar_T", now_iso(), bench.rig, residuals, limits, summary)
    notes = (f"Measured on rig {bench.rig}: {len(points)} steady-state levels ({len(heat)} heating, {len(cool)} "
             f"cooling), {lo:.1f}-{hi:.1f} C, cantilever {fixture.free_length_mm:g} mm free. Monotone fit residual "
             f"RMS {fit.rms:.4f}/L (max {fit.max:.4f}/L); leave-one-out RMS {summary['loo_rms_per_L']:.4f}/L; "
             f"hysteresis max {residuals.get('hysteresis_max_per_L', math.nan):.4f}/L. "
             f"Raw points: kbar_T.report.yaml.")
    curve = KbarCurve(fit.temps_c, fit.kbars_per_L, s.strip_id, dt.date.today().isoformat(), notes)
    progress(f"kbar: {len(points)} points -> {fit.temps_c.size} curve points, residual rms {fit.rms:.4f}/L, "
             f"leave-one-out rms {summary['loo_rms_per_L']:.4f}/L, hysteresis max "
             f"{residuals.get('hysteresis_max_per_L', math.nan):.4f}/L")
    return KbarCalibration(curve, fit, points, header, hyst)
