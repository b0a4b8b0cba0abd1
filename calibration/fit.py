"""Robust fits of plane mappings: homographies and plane cameras (homography + lens distortion).

Both fits follow the same three stages:

1. **Consensus.** ``cv2.findHomography`` with MAGSAC++ (``cv2.USAC_MAGSAC``; deterministic:
   OpenCV's USAC seeds its sampler with a fixed state) on all points, with a generous
   threshold: it only removes gross mismatches (a dot matched to the wrong grid index, a
   reflection, a half-occluded dot).
2. **Robust refinement.** Levenberg-Marquardt (``scipy.optimize.least_squares``) on the
   consensus set with a Huber loss, then on the points whose residual is within
   ``outlier_sigma`` robust standard deviations (the median residual norm / 1.1774, the
   Rayleigh median of an isotropic Gaussian), repeated until the inlier set stops changing.
3. **Least squares.** A last plain least-squares solve on the final inliers, so the result
   is the maximum-likelihood estimate for Gaussian noise on the destination points.

Coordinates are normalised (Hartley: centroid at 0, mean distance sqrt 2) for the
parameters, so the solves are well conditioned whatever the units (mm, 1080p pixels).

:func:`fit_homography` minimises residuals in the destination's units.
:func:`fit_plane_camera` fits a :class:`labctl.geometry.PlaneCamera` (world mm -> image px):
a homography and Brown-Conrady distortion centred on the image centre, normalised by
``max(width, height)`` (the model family of the simulator's and OpenCV's cameras: a pinhole
with radial k1, k2 and optionally tangential p1, p2). The fitted distortion is checked to be
invertible over the whole image (``BrownConrady.undistort`` on the image border); if it is
not (a poorly constrained k2 beyond the measured area), fewer terms are fitted and the
fallback is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labctl.geometry import BrownConrady, Homography, PlaneCamera, as_points

__all__ = [
    "ResidualStats",
    "HomographyFit",
    "PlaneCameraFit",
    "fit_homography",
    "fit_plane_camera",
    "DISTORTION_MODELS",
    "FitError",
]

DISTORTION_MODELS = {"none": (), "radial1": ("k1",), "radial2": ("k1", "k2"),
                     "radial2-tangential": ("k1", "k2", "p1", "p2")}
_RAYLEIGH_MEDIAN = math.sqrt(2.0 * math.log(2.0))  # median of |r| / sigma for a 2-D isotropic Gaussian


class FitError(ValueError):
    """Too few points, or points that do not determine the mapping (collinear, all outliers)."""


@dataclass(frozen=True)
class ResidualStats:
    """Summary of residual vectors (n, 2): RMS and max of their norms, and the count."""

    rms: float
    max: float
    median: float
    n: int

    @classmethod
    def of(cls, residuals: np.ndarray) -> "ResidualStats":
        r = np.asarray(residuals, dtype=np.float64).reshape(-1, 2)
        if r.shape[0] == 0:
            return cls(math.nan, math.nan, math.nan, 0)
        norm = np.sqrt(np.einsum("ij,ij->i", r, r))
        return cls(float(np.sqrt(np.mean(norm * norm))), float(norm.max()), float(np.median(norm)), int(r.shape[0]))

    def to_dict(self, unit: str = "px") -> dict[str, float]:
        return {f"rms_{unit}": self.rms, f"max_{unit}": self.max}


@dataclass(frozen=True)
class HomographyFit:
    """Result of :func:`fit_homography`.

    homography: src -> dst. inliers: (n,) bool, the points kept. residuals: (n, 2)
    homography(src) - dst for every point (outliers included), dst units. stats: of the
    inliers' residuals.
    """

    homography: Homography
    inliers: np.ndarray
    residuals: np.ndarray
    stats: ResidualStats


@dataclass(frozen=True)
class PlaneCameraFit:
    """Result of :func:`fit_plane_camera`.

    camera: the fitted world mm -> px camera. inliers: (n,) bool. residuals: (n, 2)
    camera.world_to_pixel(world) - px, px, every point. stats: of the inliers.
    distortion_model: the model finally fitted (a key of DISTORTION_MODELS); it differs
    from the one asked for when the richer model was not invertible over the image.
    """

    camera: PlaneCamera
    inliers: np.ndarray
    residuals: np.ndarray
    stats: ResidualStats
    distortion_model: str


# -- helpers ---------------------------------------------------------------------------------


def _check_pairs(src: np.ndarray, dst: np.ndarray, minimum: int) -> tuple[np.ndarray, np.ndarray]:
    a = as_points(src, "src").reshape(-1, 2)
    b = as_points(dst, "dst").reshape(-1, 2)
    if a.shape != b.shape:
        raise FitError(f"src and dst must have the same number of points, got {a.shape[0]} and {b.shape[0]}")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise FitError("src and dst must be finite")
    if a.shape[0] < minimum:
        raise FitError(f"need at least {minimum} point pairs, got {a.shape[0]}")
    return a, b


def _normaliser(p: np.ndarray) -> np.ndarray:
    """Hartley normalisation (3, 3): centroid to 0, mean distance sqrt(2)."""
    c = p.mean(axis=0)
    d = float(np.mean(np.sqrt(np.sum((p - c) ** 2, axis=1))))
    if not d > 0:
        raise FitError("the points coincide")
    s = math.sqrt(2.0) / d
    return np.array([[s, 0.0, -s * c[0]], [0.0, s, -s * c[1]], [0.0, 0.0, 1.0]])


def apply_matrix(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(n, 2) points ``p`` through the (3, 3) projective map ``m``."""
    w = m[2, 0] * p[:, 0] + m[2, 1] * p[:, 1] + m[2, 2]
    return np.stack([(m[0, 0] * p[:, 0] + m[0, 1] * p[:, 1] + m[0, 2]) / w,
                     (m[1, 0] * p[:, 0] + m[1, 1] * p[:, 1] + m[1, 2]) / w], axis=1)


def _consensus(src: np.ndarray, dst: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(3, 3) homography src -> dst and (n,) bool consensus set from MAGSAC++ (RANSAC fallback)."""
    import cv2

    a = src.astype(np.float64)
    b = dst.astype(np.float64)
    h = None
    mask = None
    for method in (getattr(cv2, "USAC_MAGSAC", None), cv2.RANSAC):
        if method is None:
            continue
        try:
            h, mask = cv2.findHomography(a, b, method, float(threshold), maxIters=5000, confidence=0.9999)
        except cv2.error:
            h = None
        if h is not None and mask is not None and int(mask.sum()) >= 4:
            break
        h = None
    if h is None:
        raise FitError("no homography is consistent with the points (collinear, or mostly mismatched)")
    return h, mask.ravel().astype(bool)


def _robust_solve(residual_fn, x0: np.ndarray, n_points: int, inliers: np.ndarray, outlier_sigma: float,
                  floor: float, max_rounds: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Refine parameters x (robust stages 2-3 of the module docstring).

    residual_fn(x, idx) -> (len(idx), 2) residuals of the points idx. Returns (x, inliers).
    """
    from scipy.optimize import least_squares

    def flat(x, idx):
        return residual_fn(x, idx).ravel()

    idx = np.flatnonzero(inliers)
    if idx.size < 4:
        raise FitError("fewer than 4 points left after the consensus step")
    all_idx = np.arange(n_points)
    # Huber first: a scale from the consensus residuals (never below the floor).
    r0 = residual_fn(x0, idx)
    scale = max(float(np.median(np.sqrt(np.sum(r0 * r0, axis=1)))) / _RAYLEIGH_MEDIAN, floor)
    x = least_squares(flat, x0, args=(idx,), loss="huber", f_scale=scale, x_scale="jac", method="trf").x
    keep = inliers.copy()
    for _ in range(max_rounds):
        r = residual_fn(x, all_idx)
        norm = np.sqrt(np.sum(r * r, axis=1))
        sigma = float(np.median(norm[keep])) / _RAYLEIGH_MEDIAN if keep.any() else math.inf
        new_keep = norm <= max(outlier_sigma * sigma, floor)
        if new_keep.sum() < 4:
            raise FitError("fewer than 4 points are consistent with the fit")
        if np.array_equal(new_keep, keep):
            break
        keep = new_keep
        x = least_squares(flat, x, args=(np.flatnonzero(keep),), x_scale="jac", method="lm").x
    x = least_squares(flat, x, args=(np.flatnonzero(keep),), x_scale="jac", method="lm").x
    return x, keep


# -- homographies ----------------------------------------------------------------------------


def fit_homography(src: np.ndarray, dst: np.ndarray, *, ransac_threshold: float, outlier_sigma: float = 4.0,
                   floor: float | None = None) -> HomographyFit:
    """The homography src -> dst fitted robustly (module docstring); residuals in dst units.

    src, dst: (n >= 4, 2) corresponding points. ransac_threshold: consensus threshold in dst
    units (generous: several times the noise plus any unmodelled error). outlier_sigma:
    final outlier cut in robust standard deviations. floor: smallest residual ever called
    an outlier, dst units (default ransac_threshold / 100).
    """
    a, b = _check_pairs(src, dst, 4)
    if not ransac_threshold > 0:
        raise ValueError(f"ransac_threshold must be > 0, got {ransac_threshold!r}")
    floor = ransac_threshold / 100.0 if floor is None else float(floor)
    h_cv, consensus = _consensus(a, b, ransac_threshold)
    ta = _normaliser(a)
    tb = _normaliser(b)
    an = apply_matrix(ta, a)
    hn0 = tb @ h_cv @ np.linalg.inv(ta)
    hn0 = hn0 / hn0[2, 2]
    tb_inv = np.linalg.inv(tb)

    def residual(x, idx):
        hn = np.append(x, 1.0).reshape(3, 3)
        return apply_matrix(tb_inv @ hn, an[idx]) - b[idx]

    x, keep = _robust_solve(residual, hn0.ravel()[:8], a.shape[0], consensus, outlier_sigma, floor)
    m = tb_inv @ np.append(x, 1.0).reshape(3, 3) @ ta
    try:
        hom = Homography(m)
    except ValueError as exc:
        raise FitError(f"the fitted homography is degenerate: {exc}") from None
    res = hom.apply(a) - b
    return HomographyFit(hom, keep, res, ResidualStats.of(res[keep]))


# -- plane cameras ---------------------------------------------------------------------------


def _distortion(params: dict[str, float], f: float, cx: float, cy: float) -> BrownConrady:
    return BrownConrady(f, f, cx, cy, params.get("k1", 0.0), params.get("k2", 0.0), 0.0,
                        params.get("p1", 0.0), params.get("p2", 0.0))


def _invertible_over(dist: BrownConrady, width: int, height: int) -> bool:
    """True if the distortion undistorts every point of the image border and a coarse grid."""
    t = np.linspace(-0.5, 1.0, 17)
    border = np.concatenate([
        np.c_[t * width - 0.5, np.full_like(t, -0.5)], np.c_[t * width - 0.5, np.full_like(t, height - 0.5)],
        np.c_[np.full_like(t, -0.5), t * height - 0.5], np.c_[np.full_like(t, width - 0.5), t * height - 0.5]])
    try:
        ideal = dist.undistort(border)
    except ValueError:
        return False
    back = dist.distort(ideal)
    return bool(np.all(np.isfinite(ideal)) and np.max(np.abs(back - border)) < 1e-6)


def fit_plane_camera(world_mm: np.ndarray, px: np.ndarray, size_px: tuple[int, int], *,
                     distortion: str = "radial2", ransac_threshold_px: float | None = None,
                     outlier_sigma: float = 4.0, floor_px: float = 0.02) -> PlaneCameraFit:
    """A :class:`PlaneCamera` (world mm -> px) fitted to corresponding points (module docstring).

    world_mm: (n, 2) points on the world plane, mm (taken as exact). px: (n, 2) their
    measured image positions (the noisy side; residuals are in px). size_px: (width,
    height) of the image. distortion: one of DISTORTION_MODELS. ransac_threshold_px:
    consensus threshold (default 3% of the image diagonal: distortion is not modelled in the
    consensus step). floor_px: smallest residual ever called an outlier.
    """
    if distortion not in DISTORTION_MODELS:
        raise ValueError(f"distortion must be one of {', '.join(DISTORTION_MODELS)}, got {distortion!r}")
    width, height = int(size_px[0]), int(size_px[1])
    names = DISTORTION_MODELS[distortion]
    w, p = _check_pairs(world_mm, px, 8 + len(names))
    if ransac_threshold_px is None:
        ransac_threshold_px = 0.03 * math.hypot(width, height)
    h_cv, consensus = _consensus(w, p, ransac_threshold_px)
    f = float(max(width, height))
    cx, cy = 0.5 * (width - 1), 0.5 * (height - 1)
    tw = _normaliser(w)
    tp = _normaliser(p)
    wn = apply_matrix(tw, w)
    tp_inv = np.linalg.inv(tp)
    hn0 = tp @ h_cv @ np.linalg.inv(tw)
    hn0 = (hn0 / hn0[2, 2]).ravel()[:8]

    models = [distortion] + [m for m in ("radial1", "none") if len(DISTORTION_MODELS[m]) < len(names)]
    last_error: Exception | None = None
    for model in models:
        keys = DISTORTION_MODELS[model]

        def residual(x, idx, keys=keys):
            hom = tp_inv @ np.append(x[:8], 1.0).reshape(3, 3)
            ideal = apply_matrix(hom, wn[idx])
            if keys:
                d = _distortion(dict(zip(keys, x[8:])), f, cx, cy)
                ideal = d.distort(ideal)
            return ideal - p[idx]

        x0 = np.concatenate([hn0, np.zeros(len(keys))])
        try:
            x, keep = _robust_solve(residual, x0, w.shape[0], consensus, outlier_sigma, floor_px)
        except FitError as exc:
            last_error = exc
            continue
        dist = _distortion(dict(zip(keys, x[8:])), f, cx, cy) if keys else None
        if dist is not None and not _invertible_over(dist, width, height):
            continue
        try:
            hom = Homography(tp_inv @ np.append(x[:8], 1.0).reshape(3, 3) @ tw)
            cam = PlaneCamera(hom, width, height, dist)
        except ValueError as exc:
            last_error = exc
            continue
        res = cam.world_to_pixel(w) - p
        return PlaneCameraFit(cam, keep, res, ResidualStats.of(res[keep]), model)
    raise FitError(f"no plane camera fits the points ({last_error})" if last_error else
                   "no invertible distortion model fits the points")
