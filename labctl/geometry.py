"""Plane-to-image geometry: homographies, Brown-Conrady lens distortion, plane cameras.

Pure functions and immutable types shared by the simulator (rendering, irradiance on the
strip) and perception (tracking, visible->thermal registration, mask drawing).

Conventions
-----------
- Points are float arrays whose last axis has length 2, shape (..., 2): (n, 2) lists or
  (H, W, 2) grids. Every function keeps the leading shape and returns float64.
- Pixel coordinates (u, v): u to the right (column), v down (row). The centre of pixel
  ``image[i, j]`` is at (u, v) = (j, i) exactly and the pixel covers [j - 1/2, j + 1/2] x
  [i - 1/2, i + 1/2]. This is OpenCV's convention (``cv2.warpPerspective``, ``remap``).
- World coordinates on the strip's plane are in mm (x along the clamp line from the left
  clamp, y up); a homography from world mm to pixels therefore usually flips y.
- The distortion model is OpenCV's (``cv2.projectPoints`` / ``cv2.undistortPoints``) with
  coefficients k1, k2, k3 (radial) and p1, p2 (tangential), expressed here as a map from
  ideal (undistorted) pixels to distorted pixels, so a :class:`PlaneCamera` is
  world mm --homography--> ideal px --distortion--> image px.

What OpenCV does here
---------------------
:meth:`Homography.apply` is ``cv2.perspectiveTransform`` (with the points it writes as
(0, 0), |w| <= FLT_EPSILON or NaN, divided out again). The distortion and its Jacobian are
numpy closed forms: ``cv2.projectPoints`` computes the same model (the tests compare them to
1e-8 px) but costs ~5x more on a few hundred points. The undistortion is Newton's method in
numpy: ``cv2.undistortPoints`` is a fixed-point iteration that stops silently where it does
not converge or has crossed the model's fold, where this module must raise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from labctl.arrays import frozen_float64

__all__ = [
    "as_points",
    "Homography",
    "BrownConrady",
    "PlaneCamera",
    "map_between",
]

# BrownConrady.undistort's defaults
_UNDISTORT_TOL_PX = 1e-10
_UNDISTORT_MAX_ITER = 50


def as_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """``points`` as a float64 array of shape (..., 2); ValueError naming ``name`` otherwise."""
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"{name}: expected an array of shape (..., 2), got shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class Homography:
    """A projective map of the plane, p' ~ M @ (x, y, 1).

    matrix: (3, 3) float64, normalised so that matrix[2, 2] == 1 when that entry is
    non-zero; read-only. Composition reads like matrix products: ``(a @ b).apply(p) ==
    a.apply(b.apply(p))``.
    """

    matrix: np.ndarray

    def __post_init__(self) -> None:
        m = np.asarray(self.matrix, dtype=np.float64)
        if m.shape != (3, 3):
            raise ValueError(f"Homography.matrix: expected shape (3, 3), got {m.shape}")
        if not np.all(np.isfinite(m)):
            raise ValueError("Homography.matrix: entries must be finite")
        if abs(np.linalg.det(m)) < 1e-300 or np.linalg.cond(m) > 1e15:
            raise ValueError("Homography.matrix: the matrix is singular")
        if m[2, 2] != 0.0:
            m = m / m[2, 2]
        object.__setattr__(self, "matrix", frozen_float64(m))

    # -- construction --------------------------------------------------------------------
    @classmethod
    def identity(cls) -> "Homography":
        return cls(np.eye(3))

    @classmethod
    def from_affine(cls, a: np.ndarray) -> "Homography":
        """From a (2, 3) affine matrix [[a, b, tx], [c, d, ty]]."""
        a = np.asarray(a, dtype=np.float64)
        if a.shape != (2, 3):
            raise ValueError(f"Homography.from_affine: expected shape (2, 3), got {a.shape}")
        return cls(np.vstack([a, [0.0, 0.0, 1.0]]))

    @classmethod
    def from_quad(cls, src: np.ndarray, dst: np.ndarray) -> "Homography":
        """The exact homography taking four points ``src`` (4, 2) to four points ``dst`` (4, 2).

        No three of either set may be collinear. (An exact solve, not a least-squares fit.)
        """
        src = as_points(src, "src")
        dst = as_points(dst, "dst")
        if src.shape != (4, 2) or dst.shape != (4, 2):
            raise ValueError(f"Homography.from_quad: expected two (4, 2) arrays, got {src.shape}, {dst.shape}")
        a = np.zeros((8, 8))
        b = np.zeros(8)
        for k, ((x, y), (u, v)) in enumerate(zip(src, dst)):
            a[2 * k] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]
            a[2 * k + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]
            b[2 * k] = u
            b[2 * k + 1] = v
        if np.linalg.cond(a) > 1e14:
            raise ValueError("Homography.from_quad: degenerate points (three are collinear)")
        h = np.linalg.solve(a, b)
        return cls(np.append(h, 1.0).reshape(3, 3))

    # -- algebra -------------------------------------------------------------------------
    def inverse(self) -> "Homography":
        return Homography(np.linalg.inv(self.matrix))

    def __matmul__(self, other: "Homography") -> "Homography":
        if not isinstance(other, Homography):
            return NotImplemented
        return Homography(self.matrix @ other.matrix)

    def compose(self, other: "Homography") -> "Homography":
        """``self`` after ``other``: the map p -> self(other(p))."""
        return self @ other

    # -- evaluation ----------------------------------------------------------------------
    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (..., 2) -> (..., 2) float64 (``cv2.perspectiveTransform``).

        Points on the line at infinity of the map (w == 0) come out as +-inf/nan; callers
        that can meet them (points behind a camera) must check ``np.isfinite``. NaN in
        gives NaN out.
        """
        p = as_points(points)
        if p.size == 0:
            return np.empty(p.shape)
        m = self.matrix
        out = cv2.perspectiveTransform(np.ascontiguousarray(p.reshape(-1, 1, 2)), m).reshape(p.shape)
        # OpenCV writes (0, 0) where |w| <= FLT_EPSILON or w is NaN: those points (and any
        # that truly map to the origin) are divided out here, giving the large, infinite or
        # NaN values the map has there.
        if np.count_nonzero(out) < out.size and (zero := (out[..., 0] == 0.0) & (out[..., 1] == 0.0)).any():
            q = p[zero]
            with np.errstate(divide="ignore", invalid="ignore"):
                out[zero] = (q @ m[:2, :2].T + m[:2, 2]) / (q @ m[2, :2] + m[2, 2])[:, None]
        return out

    def jacobian(self, points: np.ndarray) -> np.ndarray:
        """Derivative of the map at ``points`` (..., 2): (..., 2, 2), J[..., i, j] = d out_i / d in_j."""
        return self.apply_with_jacobian(points)[1]

    def apply_with_jacobian(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`apply`, :meth:`jacobian`) at ``points`` (..., 2): (..., 2) and (..., 2, 2).

        With (u, v) = (X / w, Y / w): d u / d x = (m00 - u m20) / w, and so on.
        """
        p = as_points(points)
        out = self.apply(p)
        planes = self._jacobian_planes(p.reshape(-1, 2), out.reshape(-1, 2))
        return out, np.ascontiguousarray(planes.transpose(2, 0, 1)).reshape(p.shape[:-1] + (2, 2))

    def _jacobian_planes(self, p: np.ndarray, out: np.ndarray) -> np.ndarray:
        """The Jacobian at points ``p`` (n, 2) mapped to ``out`` (n, 2), as (2, 2, n) planes
        J[i, j, k] (entry-major: every elementwise operation runs over n contiguous values;
        the (n, 2) layout would make numpy loop over rows of two)."""
        m = self.matrix
        w = p @ m[2, :2] + m[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return (m[:2, :2, None] - np.ascontiguousarray(out.T)[:, None, :] * m[2, :2, None]) / w

    def __repr__(self) -> str:
        rows = "; ".join(" ".join(f"{v:.6g}" for v in row) for row in self.matrix)
        return f"Homography([{rows}])"


@dataclass(frozen=True, eq=False)
class BrownConrady:
    """Brown-Conrady lens distortion as a map ideal pixels -> distorted pixels (OpenCV model).

    fx_px, fy_px: focal lengths in pixels; cx_px, cy_px: principal point in pixels. They only
    normalise coordinates, x = (u - cx) / fx; the projection itself is the camera's
    homography. k1, k2, k3: radial coefficients; p1, p2: tangential (decentring).

        r2 = x^2 + y^2,  g = 1 + k1 r2 + k2 r2^2 + k3 r2^3
        x_d = x g + 2 p1 x y + p2 (r2 + 2 x^2)
        y_d = y g + p1 (r2 + 2 y^2) + 2 p2 x y

    (identical to ``cv2.projectPoints`` with distCoeffs (k1, k2, p1, p2, k3)).
    """

    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "k3", "p1", "p2"):
            v = getattr(self, name)
            if not np.isfinite(v):
                raise ValueError(f"BrownConrady.{name}: must be finite, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("fx_px", "fy_px"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"BrownConrady.{name}: must be > 0, got {getattr(self, name)!r}")

    @property
    def is_identity(self) -> bool:
        return self.k1 == self.k2 == self.k3 == self.p1 == self.p2 == 0.0

    def _normalise(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return (p[..., 0] - self.cx_px) / self.fx_px, (p[..., 1] - self.cy_px) / self.fy_px

    @property
    def is_radial(self) -> bool:
        """No tangential (decentring) terms: p1 == p2 == 0."""
        return self.p1 == 0.0 and self.p2 == 0.0

    def _gain(self, r2: np.ndarray) -> np.ndarray:
        """The radial gain g(r2) = 1 + k1 r2 + k2 r2^2 + k3 r2^3 by Horner's rule, without the
        trailing zero terms (most lenses here have k1 only)."""
        if self.k3:
            return 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        if self.k2:
            return 1.0 + r2 * (self.k1 + r2 * self.k2)
        return 1.0 + self.k1 * r2

    def _gain_slope(self, r2: np.ndarray) -> np.ndarray | float:
        """dg / dr2 = k1 + 2 k2 r2 + 3 k3 r2^2 (a number when k2 = k3 = 0)."""
        if self.k3:
            return self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2)
        if self.k2:
            return self.k1 + r2 * (2.0 * self.k2)
        return self.k1

    def _radial_gain(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """r2 = x^2 + y^2 and the radial gain g(r2) at normalised (x, y)."""
        r2 = x * x + y * y
        return r2, self._gain(r2)

    def _distort_from_gain(self, x: np.ndarray, y: np.ndarray, r2: np.ndarray,
                           g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.is_radial:  # the tangential terms are exact zeros: the same numbers, fewer operations
            return x * g, y * g
        xd = x * g + 2.0 * self.p1 * x * y + self.p2 * (r2 + 2.0 * x * x)
        yd = y * g + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * x * y
        return xd, yd

    def _jacobian_from_gain(self, x: np.ndarray, y: np.ndarray, r2: np.ndarray, g: np.ndarray):
        dg_dr2 = self._gain_slope(r2)
        # d r2 / dx = 2x, d r2 / dy = 2y
        if self.is_radial:
            return g + x * dg_dr2 * 2.0 * x, x * dg_dr2 * 2.0 * y, y * dg_dr2 * 2.0 * x, g + y * dg_dr2 * 2.0 * y
        a = g + x * dg_dr2 * 2.0 * x + 2.0 * self.p1 * y + self.p2 * 6.0 * x  # dxd/dx
        b = x * dg_dr2 * 2.0 * y + 2.0 * self.p1 * x + self.p2 * 2.0 * y  # dxd/dy
        c = y * dg_dr2 * 2.0 * x + self.p1 * 2.0 * x + 2.0 * self.p2 * y  # dyd/dx
        d = g + y * dg_dr2 * 2.0 * y + self.p1 * 6.0 * y + 2.0 * self.p2 * x  # dyd/dy
        return a, b, c, d

    def _distort_normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self._distort_from_gain(x, y, *self._radial_gain(x, y))

    def _jacobian_normalised(self, x: np.ndarray, y: np.ndarray):
        return self._jacobian_from_gain(x, y, *self._radial_gain(x, y))

    def _to_pixels(self, p: np.ndarray, xd: np.ndarray, yd: np.ndarray) -> np.ndarray:
        """Normalised (xd, yd) -> pixels, shaped like ``p`` (..., 2)."""
        out = np.empty_like(p)
        out[..., 0] = xd * self.fx_px + self.cx_px
        out[..., 1] = yd * self.fy_px + self.cy_px
        return out

    def _pixel_jacobian(self, p: np.ndarray, a, b, c, d) -> np.ndarray:
        """The normalised Jacobian entries (a, b, c, d) -> d distorted px / d ideal px, (..., 2, 2)
        for points ``p`` (..., 2)."""
        jac = np.empty(p.shape[:-1] + (2, 2))
        sx = self.fx_px
        sy = self.fy_px
        jac[..., 0, 0] = a
        jac[..., 0, 1] = b * sx / sy
        jac[..., 1, 0] = c * sy / sx
        jac[..., 1, 1] = d
        return jac

    def distort(self, points_px: np.ndarray) -> np.ndarray:
        """Ideal pixel positions (..., 2) -> distorted (observed) pixel positions (..., 2)."""
        p = as_points(points_px, "points_px")
        return self._to_pixels(p, *self._distort_normalised(*self._normalise(p)))

    def jacobian(self, points_px: np.ndarray) -> np.ndarray:
        """Derivative of :meth:`distort` at ideal pixels (..., 2): (..., 2, 2)."""
        p = as_points(points_px, "points_px")
        return self._pixel_jacobian(p, *self._jacobian_normalised(*self._normalise(p)))

    def _distort_with_jacobian_planes(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`distort`, :meth:`jacobian`) at ideal pixels ``p`` (n, 2): distorted pixels
        (n, 2) and the Jacobian as (2, 2, n) planes J[i, j, k], normalising and evaluating r2
        and g once."""
        focal = np.array([[self.fx_px], [self.fy_px]])
        centre = np.array([[self.cx_px], [self.cy_px]])
        q = (np.ascontiguousarray(p.T) - centre) / focal  # (2, n) normalised (x, y), rows contiguous
        x, y = q
        r2, g = self._radial_gain(x, y)
        out = np.empty(p.shape)
        if self.is_radial:
            # J = g I + 2 g' q q^T (normalised): the outer product of (2 g' q) and q
            np.add(q * g * focal, centre, out=out.T)
            jac = (q * (2.0 * self._gain_slope(r2)))[:, None, :] * q[None, :, :]
            jac[0, 0] += g
            jac[1, 1] += g
        else:
            xd, yd = self._distort_from_gain(x, y, r2, g)
            out[:, 0] = xd * self.fx_px + self.cx_px
            out[:, 1] = yd * self.fy_px + self.cy_px
            jac = np.array(self._jacobian_from_gain(x, y, r2, g)).reshape(2, 2, x.size)
        # to pixels: d(xd fx) / d(y fy) = (d xd / d y) fx / fy, and so on
        jac[0, 1] *= self.fx_px
        jac[0, 1] /= self.fy_px
        jac[1, 0] *= self.fy_px
        jac[1, 0] /= self.fx_px
        return out, jac

    def undistort(self, points_px: np.ndarray, tol_px: float = _UNDISTORT_TOL_PX,
                  max_iter: int = _UNDISTORT_MAX_ITER) -> np.ndarray:
        """Distorted pixel positions (..., 2) -> ideal pixel positions (..., 2).

        Newton's method on the 2 x 2 system per point, started from the first-order
        inverse; converges to ``tol_px`` (in pixels) in a few iterations for any distortion a
        real lens has inside its image. Raises ValueError for points where it does not
        converge or converges onto a branch beyond the fold of a strongly distorted model
        (the forward map is not invertible there): the result always satisfies g > 0 and
        det(d distort / d ideal) > 0.
        """
        p = as_points(points_px, "points_px")
        if self.is_identity:
            return p.copy()
        tol = tol_px / max(self.fx_px, self.fy_px)
        if self.is_radial:
            return self._to_pixels(p, *self._undistort_radial(p, tol, max_iter))
        xd, yd = self._normalise(p)
        _, g = self._radial_gain(xd, yd)
        x = xd / g
        y = yd / g
        for _ in range(max_iter):
            r2, g = self._radial_gain(x, y)
            fx, fy = self._distort_from_gain(x, y, r2, g)
            rx = fx - xd
            ry = fy - yd
            if np.all(np.abs(rx) <= tol) and np.all(np.abs(ry) <= tol):
                break
            a, b, c, d = self._jacobian_from_gain(x, y, r2, g)
            det = a * d - b * c
            with np.errstate(divide="ignore", invalid="ignore"):
                x = x - (d * rx - b * ry) / det
                y = y - (-c * rx + a * ry) / det
        else:
            fx, fy = self._distort_normalised(x, y)
            bad = ~((np.abs(fx - xd) <= tol) & (np.abs(fy - yd) <= tol))
            worst = p[bad][0] if np.any(bad) else p.reshape(-1, 2)[0]
            raise ValueError(
                f"BrownConrady.undistort: no convergence for {int(np.sum(bad))} point(s), e.g. "
                f"({worst[0]:.3f}, {worst[1]:.3f}) px: outside the invertible region of the model"
            )
        # Newton can also land on a far branch beyond the fold (the point maps through the
        # centre, g < 0, or onto the decreasing part of the radial curve, det J < 0).
        r2, g = self._radial_gain(x, y)
        a, b, c, d = self._jacobian_from_gain(x, y, r2, g)
        bad = ~((g > 0.0) & (a * d - b * c > 0.0))
        if np.any(bad):
            worst = p[bad][0]
            raise ValueError(
                f"BrownConrady.undistort: {int(np.sum(bad))} point(s), e.g. ({worst[0]:.3f}, {worst[1]:.3f}) px, "
                "lie outside the invertible region of the model"
            )
        return self._to_pixels(p, x, y)

    def _undistort_radial(self, p: np.ndarray, tol: float, max_iter: int) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`undistort` of a radial model: pixels ``p`` (..., 2) -> normalised ideal (x, y).

        The ideal point is c (xd, yd) on the same ray, with c g(c^2 R) = 1 (R = xd^2 + yd^2):
        Newton's method on that one equation per point reaches the root of the 2 x 2 system
        (the same test: the residual of distort(x, y) against (xd, yd) in each coordinate is
        (xd, yd) (c g - 1)) at a fraction of the operations.
        """
        xd, yd = self._normalise(p)
        if xd.size == 0:
            return xd, yd
        big_r = xd * xd + yd * yd
        reach = np.maximum(np.abs(xd), np.abs(yd))
        # start from the root's series in a1 = k1 R, a2 = k2 R^2: c = 1 - a1 + 3 a1^2 - a2 + ...
        # (one Newton step then reaches the tolerance for the mild lenses here)
        a1 = self.k1 * big_r
        c = 1.0 - a1 + 3.0 * a1 * a1
        if self.k2:
            c -= self.k2 * big_r * big_r
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(max_iter):
                u = c * c * big_r
                g = self._gain(u)
                f = c * g - 1.0
                # d (c g(c^2 R)) / dc = g + 2 u g'(u); also the branch test below
                slope = g + 2.0 * u * self._gain_slope(u)
                # the max is NaN (and the test fails) if any residual is NaN
                if np.maximum.reduce(np.abs(reach * f), axis=None) <= tol:
                    break
                c = c - f / slope
            else:
                bad = ~(reach * np.abs(f) <= tol)
                worst = p[bad][0] if np.any(bad) else p.reshape(-1, 2)[0]
                raise ValueError(
                    f"BrownConrady.undistort: no convergence for {int(np.sum(bad))} point(s), e.g. "
                    f"({worst[0]:.3f}, {worst[1]:.3f}) px: outside the invertible region of the model"
                )
        # The branch test of the general case: g > 0 and det J = g (g + 2 u g') > 0.
        if not (np.minimum.reduce(g, axis=None) > 0.0 and np.minimum.reduce(slope, axis=None) > 0.0):
            bad = ~((g > 0.0) & (slope > 0.0))
            worst = p[bad][0]
            raise ValueError(
                f"BrownConrady.undistort: {int(np.sum(bad))} point(s), e.g. ({worst[0]:.3f}, {worst[1]:.3f}) px, "
                "lie outside the invertible region of the model"
            )
        return c * xd, c * yd


@dataclass(frozen=True, eq=False)
class PlaneCamera:
    """A camera (or projector) looking at the strip's plane: world mm <-> image pixels.

    homography: world (x_mm, y_mm) on the plane -> ideal pixels.
    width_px, height_px: image size; pixel centres at integer (u, v) (see the module notes).
    distortion: lens distortion applied after the homography, or None for an ideal lens.

    world_to_pixel = distortion.distort(homography.apply(p)); pixel_to_world inverts it.
    """

    homography: Homography
    width_px: int
    height_px: int
    distortion: BrownConrady | None = None
    _inverse: Homography = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.homography, Homography):
            raise ValueError(f"PlaneCamera.homography: expected a Homography, got {type(self.homography).__name__}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if int(v) != v or v <= 0:
                raise ValueError(f"PlaneCamera.{name}: must be a positive integer, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.distortion is not None and self.distortion.is_identity:
            object.__setattr__(self, "distortion", None)
        object.__setattr__(self, "_inverse", self.homography.inverse())

    @property
    def shape(self) -> tuple[int, int]:
        """(height, width) like a numpy image."""
        return (self.height_px, self.width_px)

    def world_to_pixel(self, points_mm: np.ndarray) -> np.ndarray:
        """World mm (..., 2) -> image pixels (..., 2), distortion included."""
        ideal = self.homography.apply(as_points(points_mm, "points_mm"))
        return ideal if self.distortion is None else self.distortion.distort(ideal)

    def pixel_to_world(self, points_px: np.ndarray) -> np.ndarray:
        """Image pixels (..., 2) -> world mm (..., 2) on the plane.

        ValueError (from :meth:`BrownConrady.undistort`) for pixels outside the distortion's
        invertible region, NaN pixels included.
        """
        p = as_points(points_px, "points_px")
        ideal = p if self.distortion is None else self.distortion.undistort(p)
        return self._inverse.apply(ideal)

    def jacobian(self, points_mm: np.ndarray) -> np.ndarray:
        """d pixel / d world-mm at ``points_mm`` (..., 2): (..., 2, 2), px per mm."""
        return self.world_to_pixel_with_jacobian(points_mm)[1]

    def world_to_pixel_with_jacobian(self, points_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`world_to_pixel`, :meth:`jacobian`) at ``points_mm`` (..., 2): image pixels
        (..., 2) and px per mm (..., 2, 2), the chain rule through the homography and the
        distortion (the same pixels as :meth:`world_to_pixel`)."""
        p = as_points(points_mm, "points_mm")
        if self.distortion is None:
            return self.homography.apply_with_jacobian(p)
        flat = p.reshape(-1, 2)
        ideal = self.homography.apply(flat)
        h_jac = self.homography._jacobian_planes(flat, ideal)
        pixel, d_jac = self.distortion._distort_with_jacobian_planes(ideal)
        # the chain rule d_jac @ h_jac on (2, 2, n) planes: sum over k of d[i, k] h[k, j]
        jac = np.empty((flat.shape[0], 2, 2))
        np.add.reduce(d_jac[:, :, None, :] * h_jac[None, :, :, :], axis=1, out=jac.transpose(1, 2, 0))
        return pixel.reshape(p.shape), jac.reshape(p.shape[:-1] + (2, 2))

    def px_per_mm(self, points_mm: np.ndarray) -> np.ndarray:
        """Local linear scale sqrt(|det J|) at ``points_mm`` (..., 2): (...,) px per mm."""
        j = self.jacobian(points_mm)
        return np.sqrt(np.abs(j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]))

    def contains(self, points_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """Boolean (...,): pixel positions inside the image (pixel areas), shrunk by ``margin_px``."""
        p = as_points(points_px, "points_px")
        lo = -0.5 + margin_px
        return (
            np.isfinite(p).all(axis=-1)
            & (p[..., 0] >= lo)
            & (p[..., 1] >= lo)
            & (p[..., 0] <= self.width_px - 0.5 - margin_px)
            & (p[..., 1] <= self.height_px - 0.5 - margin_px)
        )

    def with_distortion(self, distortion: BrownConrady | None) -> "PlaneCamera":
        return PlaneCamera(self.homography, self.width_px, self.height_px, distortion)

    def resized(self, width_px: int, height_px: int) -> "PlaneCamera":
        """The same view sampled on another pixel grid (e.g. a 640 x 480 version of a 160 x 120
        camera): the image area is kept, pixel centres follow the half-pixel convention, and
        the distortion's normalisation is rescaled with it."""
        sx = width_px / self.width_px
        sy = height_px / self.height_px
        # u' + 1/2 = sx (u + 1/2)
        scale = Homography(np.array([[sx, 0.0, 0.5 * (sx - 1.0)], [0.0, sy, 0.5 * (sy - 1.0)], [0.0, 0.0, 1.0]]))
        dist = None
        if self.distortion is not None:
            d = self.distortion
            dist = BrownConrady(
                d.fx_px * sx, d.fy_px * sy, (d.cx_px + 0.5) * sx - 0.5, (d.cy_px + 0.5) * sy - 0.5,
                d.k1, d.k2, d.k3, d.p1, d.p2,
            )
        return PlaneCamera(scale @ self.homography, width_px, height_px, dist)


def map_between(src: PlaneCamera, dst: PlaneCamera, points_px: np.ndarray) -> np.ndarray:
    """Pixels of camera ``src`` (..., 2) -> pixels of camera ``dst`` (..., 2) through the plane."""
    return dst.world_to_pixel(src.pixel_to_world(points_px))
