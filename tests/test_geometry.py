"""Homographies, Brown-Conrady distortion and plane cameras (labctl.geometry)."""

from __future__ import annotations

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from labctl.geometry import BrownConrady, Homography, PlaneCamera, as_points, map_between


def _random_homography(rng: np.random.Generator) -> Homography:
    m = np.eye(3) + 0.2 * rng.standard_normal((3, 3))
    m[2, :2] *= 1e-3  # mild perspective, like a camera on a plane
    return Homography(m)


def test_homography_apply_matches_cv2_perspective_transform():
    rng = np.random.default_rng(1)
    h = _random_homography(rng)
    pts = rng.uniform(-50, 50, (200, 2))
    ref = cv2.perspectiveTransform(pts.reshape(-1, 1, 2), h.matrix).reshape(-1, 2)
    np.testing.assert_allclose(h.apply(pts), ref, rtol=0, atol=1e-9)


def test_homography_inverse_and_compose_round_trip():
    rng = np.random.default_rng(2)
    a = _random_homography(rng)
    b = _random_homography(rng)
    pts = rng.uniform(-30, 30, (500, 2))
    np.testing.assert_allclose(a.inverse().apply(a.apply(pts)), pts, atol=1e-10)
    np.testing.assert_allclose((a @ b).apply(pts), a.apply(b.apply(pts)), atol=1e-9)
    np.testing.assert_allclose(a.compose(b).matrix, (a @ b).matrix)
    np.testing.assert_allclose((a @ a.inverse()).matrix, np.eye(3), atol=1e-12)


def test_homography_keeps_leading_shape_and_is_immutable():
    h = Homography(np.diag([2.0, 3.0, 1.0]))
    grid = np.zeros((4, 5, 2))
    grid[..., 0] = 1.0
    out = h.apply(grid)
    assert out.shape == (4, 5, 2) and out.dtype == np.float64
    assert np.all(out[..., 0] == 2.0)
    with pytest.raises(ValueError):
        h.matrix[0, 0] = 5.0


def test_homography_from_quad_is_exact():
    src = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 22.5], [0.0, 22.5]])
    dst = np.array([[3.0, 1070.0], [1910.0, 1085.0], [1900.0, 4.0], [10.0, -2.0]])
    h = Homography.from_quad(src, dst)
    np.testing.assert_allclose(h.apply(src), dst, atol=1e-9)


def test_homography_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    h = _random_homography(rng)
    p = rng.uniform(-20, 20, (10, 2))
    e = 1e-6
    num = np.stack(
        [(h.apply(p + [e, 0]) - h.apply(p - [e, 0])) / (2 * e), (h.apply(p + [0, e]) - h.apply(p - [0, e])) / (2 * e)],
        axis=-1,
    )
    np.testing.assert_allclose(h.jacobian(p), num, atol=1e-7)


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match="shape"):
        Homography(np.eye(2))
    with pytest.raises(ValueError, match="singular"):
        Homography(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="points"):
        as_points(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="fx_px"):
        BrownConrady(0.0, 1.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="width_px"):
        PlaneCamera(Homography.identity(), 0, 10)


DIST = BrownConrady(1500.0, 1480.0, 955.0, 545.0, k1=-0.12, k2=0.05, k3=-0.01, p1=1e-3, p2=-5e-4)


def test_distortion_matches_cv2_project_points():
    rng = np.random.default_rng(4)
    p = rng.uniform([0, 0], [1920, 1080], (1000, 2))
    k = np.array([[DIST.fx_px, 0, DIST.cx_px], [0, DIST.fy_px, DIST.cy_px], [0, 0, 1.0]])
    xyz = np.c_[(p[:, 0] - DIST.cx_px) / DIST.fx_px, (p[:, 1] - DIST.cy_px) / DIST.fy_px, np.ones(len(p))]
    coeffs = np.array([DIST.k1, DIST.k2, DIST.p1, DIST.p2, DIST.k3])
    ref, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), k, coeffs)
    np.testing.assert_allclose(DIST.distort(p), ref.reshape(-1, 2), atol=1e-8)


def test_undistort_inverts_distort_to_1e_9_px_over_the_image():
    u, v = np.meshgrid(np.linspace(-0.5, 1919.5, 97), np.linspace(-0.5, 1079.5, 55))
    ideal = np.stack([u, v], axis=-1)
    np.testing.assert_allclose(DIST.undistort(DIST.distort(ideal)), ideal, atol=1e-9)
    observed = ideal
    np.testing.assert_allclose(DIST.distort(DIST.undistort(observed)), observed, atol=1e-9)


def test_undistort_beats_cv2_default_iterations_on_strong_distortion():
    # cv2.undistortPoints runs a fixed 5 fixed-point iterations; Newton must converge fully.
    strong = BrownConrady(800.0, 800.0, 960.0, 540.0, k1=-0.35, k2=0.12, p1=2e-3, p2=1e-3)
    corners = np.array([[0.0, 0.0], [1919.0, 0.0], [1919.0, 1079.0], [0.0, 1079.0], [960.0, 540.0]])
    back = strong.distort(strong.undistort(corners))
    np.testing.assert_allclose(back, corners, atol=1e-9)


def test_undistort_reports_points_beyond_the_fold():
    fold = BrownConrady(100.0, 100.0, 0.0, 0.0, k1=-0.5)  # x g(x) peaks at r = 1/sqrt(1.5)
    with pytest.raises(ValueError, match="invertible"):
        fold.undistort(np.array([[80.0, 0.0]]))  # beyond the maximum distorted radius ~54 px


def test_distortion_jacobian_matches_finite_differences():
    p = np.array([[100.0, 50.0], [1800.0, 1000.0], [960.0, 540.0]])
    e = 1e-5
    num = np.stack(
        [
            (DIST.distort(p + [e, 0]) - DIST.distort(p - [e, 0])) / (2 * e),
            (DIST.distort(p + [0, e]) - DIST.distort(p - [0, e])) / (2 * e),
        ],
        axis=-1,
    )
    np.testing.assert_allclose(DIST.jacobian(p), num, atol=1e-7)


def _camera(distortion=None) -> PlaneCamera:
    # 40 px/mm, y up in the world -> v down in the image, slight perspective
    m = np.array([[40.0, 0.3, 160.0], [0.2, -40.0, 540.0], [1e-4, 2e-5, 1.0]])
    return PlaneCamera(Homography(m), 1920, 1080, distortion)


def test_plane_camera_round_trip_with_and_without_distortion():
    rng = np.random.default_rng(5)
    world = rng.uniform([-4, -10], [44, 10], (300, 2))
    for cam in (_camera(), _camera(DIST)):
        np.testing.assert_allclose(cam.pixel_to_world(cam.world_to_pixel(world)), world, atol=1e-10)


def test_plane_camera_jacobian_and_scale():
    cam = _camera(DIST)
    p = np.array([[20.0, 0.0], [0.0, 3.0]])
    e = 1e-6
    num = np.stack(
        [
            (cam.world_to_pixel(p + [e, 0]) - cam.world_to_pixel(p - [e, 0])) / (2 * e),
            (cam.world_to_pixel(p + [0, e]) - cam.world_to_pixel(p - [0, e])) / (2 * e),
        ],
        axis=-1,
    )
    np.testing.assert_allclose(cam.jacobian(p), num, rtol=1e-7, atol=1e-6)
    assert np.all(np.abs(_camera().px_per_mm(p) - 40.0) < 0.5)


def test_resized_camera_keeps_the_view():
    cam = _camera(DIST)
    big = cam.resized(3840, 2160)
    world = np.array([[0.0, 0.0], [20.0, 5.0], [40.0, -7.0]])
    # pixel edges map to pixel edges: u' + 1/2 = 2 (u + 1/2)
    np.testing.assert_allclose(big.world_to_pixel(world) + 0.5, 2.0 * (cam.world_to_pixel(world) + 0.5), atol=1e-9)


def test_contains_and_map_between():
    cam = _camera()
    pts = np.array([[-0.5, -0.5], [-0.6, 10.0], [1919.5, 1079.5], [100.0, 1080.0]])
    assert cam.contains(pts).tolist() == [True, False, True, False]
    other = PlaneCamera(Homography(np.diag([4.0, -4.0, 1.0]) @ np.array([[1, 0, 0], [0, 1, -30.0], [0, 0, 1]])),
                        160, 120)
    world = np.array([[10.0, 1.0], [30.0, -2.0]])
    np.testing.assert_allclose(map_between(cam, other, cam.world_to_pixel(world)), other.world_to_pixel(world),
                               atol=1e-9)


def test_radial_undistort_reaches_the_root_of_the_general_newton():
    # p1 = 1e-300 takes the general 2 x 2 Newton path with the same model to round-off
    for k in ((-0.05, 0.0, 0.0), (-0.35, 0.12, 0.01), (0.2, -0.05, 0.0)):
        radial = BrownConrady(800.0, 820.0, 960.0, 540.0, *k)
        general = BrownConrady(800.0, 820.0, 960.0, 540.0, *k, p1=1e-300)
        assert radial.is_radial and not general.is_radial
        u, v = np.meshgrid(np.linspace(-0.5, 1919.5, 41), np.linspace(-0.5, 1079.5, 23))
        observed = np.stack([u, v], axis=-1)
        back = radial.undistort(observed)
        np.testing.assert_allclose(back, general.undistort(observed), rtol=0, atol=1e-9)
        np.testing.assert_allclose(radial.distort(back), observed, rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="invertible"):
        BrownConrady(100.0, 100.0, 0.0, 0.0, k1=-0.5).undistort(np.array([[10.0, 0.0], [np.nan, 1.0]]))


def test_pixels_with_jacobian_are_the_two_calls_exactly():
    rng = np.random.default_rng(6)
    world = rng.uniform([-4, -10], [44, 10], (50, 2))
    for cam in (_camera(), _camera(DIST), _camera(BrownConrady(1500.0, 1480.0, 955.0, 545.0, k1=-0.1))):
        px, jac = cam.world_to_pixel_with_jacobian(world)
        assert np.array_equal(px, cam.world_to_pixel(world)) and np.array_equal(jac, cam.jacobian(world))
        ideal, hjac = cam.homography.apply_with_jacobian(world)
        assert np.array_equal(ideal, cam.homography.apply(world))
        assert np.array_equal(hjac, cam.homography.jacobian(world))


# -- the camera maps against OpenCV's projection and their own inverses ------------------------
#
# cv2.projectPoints is an independent implementation of the same model: a world point on the
# plane is the camera-frame point X = K^-1 H (x, y, 1) (K: the distortion's intrinsics), which
# OpenCV divides by its depth, distorts with distCoeffs (k1, k2, p1, p2, k3) and maps through
# K. Its Jacobian with respect to the translation is d pixel / d X, so d pixel / d world is
# that times the first two columns of K^-1 H.

MAP_TOL_PX = 1e-8  # double rounding on pixel coordinates up to ~3000 px, through a few operations
ROUND_TRIP_TOL_MM = 1e-9  # BrownConrady.undistort converges to 1e-10 px; 1 px ~ 1/40 mm


def _random_distortion(rng: np.random.Generator, kind: int) -> BrownConrady | None:
    if kind == 0:
        return None
    k = rng.normal(0.0, [0.08, 0.02, 0.005])
    p = rng.normal(0.0, 0.002, 2) if kind == 2 else (0.0, 0.0)
    return BrownConrady(float(rng.uniform(1500, 2500)), float(rng.uniform(1500, 2500)), float(rng.uniform(900, 1000)),
                        float(rng.uniform(500, 580)), k1=k[0], k2=k[1], k3=k[2], p1=p[0], p2=p[1])


def _random_camera(rng: np.random.Generator, kind: int) -> PlaneCamera:
    m = np.array([[40.0, 0.3, 160.0], [0.2, -40.0, 540.0], [1e-4, 2e-5, 1.0]]) * rng.uniform(0.8, 1.2, (3, 3))
    return PlaneCamera(Homography(m), 1920, 1080, _random_distortion(rng, kind))


def _cv2_project(cam: PlaneCamera, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pixels (n, 2), d pixel / d world (n, 2, 2)) of world points (n, 2) by cv2.projectPoints."""
    d = cam.distortion or BrownConrady(1000.0, 1000.0, 960.0, 540.0)
    k = np.array([[d.fx_px, 0.0, d.cx_px], [0.0, d.fy_px, d.cy_px], [0.0, 0.0, 1.0]])
    a = np.linalg.inv(k) @ cam.homography.matrix
    xyz = np.c_[world, np.ones(len(world))] @ a.T
    px, jac = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), k, np.array([d.k1, d.k2, d.p1, d.p2, d.k3]))
    d_px_d_x = jac[:, 3:6].reshape(-1, 2, 3)  # d pixel / d translation = d pixel / d X
    return px.reshape(-1, 2), d_px_d_x @ a[:, :2]


def test_camera_maps_match_cv2_project_points():
    """Random cameras without distortion, radial, radial + tangential; world points over and
    beyond the image: pixels and Jacobians as OpenCV projects them."""
    rng = np.random.default_rng(23)
    for trial in range(90):
        cam = _random_camera(rng, trial % 3)
        world = rng.uniform([-10.0, -15.0], [55.0, 15.0], (int(rng.integers(1, 300)), 2))
        ref_px, ref_jac = _cv2_project(cam, world)
        np.testing.assert_allclose(cam.world_to_pixel(world), ref_px, rtol=0, atol=MAP_TOL_PX)
        px, jac = cam.world_to_pixel_with_jacobian(world)
        np.testing.assert_allclose(px, ref_px, rtol=0, atol=MAP_TOL_PX)
        np.testing.assert_allclose(jac, ref_jac, rtol=1e-9, atol=1e-9)


def test_pixel_to_world_inverts_world_to_pixel_in_every_layout():
    """Shapes (2,), (0, 2), (n, 2), (a, b, 2), strided, Fortran-ordered and read-only points:
    the leading shape is kept and the round trip closes."""
    rng = np.random.default_rng(24)
    for trial in range(30):
        cam = _random_camera(rng, trial % 3)
        world = rng.uniform([-4.0, -10.0], [44.0, 10.0], (int(rng.integers(2, 300)), 2))
        ro = world.copy()
        ro.setflags(write=False)
        for pts in (world, world[0], world[:0], world[::3], world[: 2 * (len(world) // 2)].reshape(-1, 2, 2),
                    np.asfortranarray(world), ro):
            px = cam.world_to_pixel(pts)
            assert px.shape == pts.shape and px.dtype == np.float64
            back = cam.pixel_to_world(px)
            assert back.shape == pts.shape
            np.testing.assert_allclose(back, pts, rtol=0, atol=ROUND_TRIP_TOL_MM)
            np.testing.assert_allclose(cam.homography.inverse().apply(cam.homography.apply(pts)), pts, atol=1e-10)


def test_non_finite_points_and_the_line_at_infinity():
    """NaN in, NaN out; points on a homography's line at infinity (w = 0) come out
    non-finite, and points near it (|w| ~ 1e-9, which OpenCV's perspectiveTransform zeroes)
    as the large finite values x / w."""
    cam = _camera(DIST)
    out = cam.world_to_pixel(np.array([[np.nan, 1.0], [2.0, 3.0]]))
    assert np.isnan(out[0]).all() and np.isfinite(out[1]).all()
    h = Homography(np.array([[2.0, 0.0, 1.0], [0.0, 3.0, 0.0], [1.0, 0.0, 0.0]]))  # w = x
    out = h.apply(np.array([[0.0, 1.0], [1e-9, 1.0], [-1e-9, 2.0]]))
    assert not np.isfinite(out[0]).any()
    np.testing.assert_allclose(out[1:], [[(2e-9 + 1.0) / 1e-9, 3.0 / 1e-9], [(-2e-9 + 1.0) / -1e-9, 6.0 / -1e-9]],
                               rtol=1e-12)
    np.testing.assert_array_equal(h.apply(np.array([[0.5, 0.0]])), [[4.0, 0.0]])  # a true (.., 0) is kept


def test_undistortion_fails_beyond_the_fold_and_on_nan():
    """Points beyond the fold and NaN pixels: the ValueError of BrownConrady.undistort; a
    point inside still maps back."""
    fold = PlaneCamera(Homography(np.eye(3)), 200, 200, BrownConrady(100.0, 100.0, 0.0, 0.0, k1=-0.5))
    with pytest.raises(ValueError, match="invertible"):
        fold.pixel_to_world(np.array([[10.0, 0.0], [80.0, 0.0]]))
    with pytest.raises(ValueError, match="no convergence"):
        fold.pixel_to_world(np.array([[10.0, np.nan]]))
    inside = np.array([[10.0, 5.0]])
    np.testing.assert_allclose(fold.world_to_pixel(fold.pixel_to_world(inside)), inside, rtol=0, atol=1e-9)
