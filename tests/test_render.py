"""Optics and rendering of the simulated rig (sim.optics, sim.centreline, sim.coverage, sim.render_visible,
sim.render_thermal).

References are independent of the renderer: pixel areas and temperature integrals come
from clipping the band's polygon against each pixel square (Sutherland-Hodgman) and the
shoelace formula; positions come from projecting a 20000-point version of the shape.
"""

from __future__ import annotations

import numpy as np
import pytest

from labctl.geometry import Homography, PlaneCamera
from sim.centreline import band_edges_px, project_stations
from sim.coverage import band_coverage, rect_coverage
from sim.optics import ClampBlock, default_rig_optics
from sim.render_thermal import ThermalRenderer, ThermalSettings, ThermalSpot, band_radiance, temperature_from_radiance
from sim.render_visible import VisibleRenderer, VisibleSettings, sub_exposure_fractions

RIG = default_rig_optics()
SPAN = RIG.span_mm
FLAT_LIGHT = dict(gradient_x=0.0, gradient_y=0.0, vignetting=0.0, texture_rms=0.0)


def arch(n: int, height_mm: float = 2.78) -> np.ndarray:
    """(n, 2) stations of the first-mode arch y = h (1 - cos 2 pi x / span) / 2 (world mm)."""
    s = np.linspace(0.0, 1.0, n)
    return np.c_[s * SPAN, height_mm * (1.0 - np.cos(2.0 * np.pi * s)) / 2.0]


def line(n: int, start, end) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n)[:, None]
    return np.asarray(start, float) + t * (np.asarray(end, float) - np.asarray(start, float))


# -- independent references ------------------------------------------------------------------


def _clip_polygon(poly, x0, x1, y0, y1):
    pts = [tuple(p) for p in poly]
    planes = (
        (lambda p: p[0] >= x0, lambda p, q: (x0, p[1] + (q[1] - p[1]) * (x0 - p[0]) / (q[0] - p[0]))),
        (lambda p: p[0] <= x1, lambda p, q: (x1, p[1] + (q[1] - p[1]) * (x1 - p[0]) / (q[0] - p[0]))),
        (lambda p: p[1] >= y0, lambda p, q: (p[0] + (q[0] - p[0]) * (y0 - p[1]) / (q[1] - p[1]), y0)),
        (lambda p: p[1] <= y1, lambda p, q: (p[0] + (q[0] - p[0]) * (y1 - p[1]) / (q[1] - p[1]), y1)),
    )
    for inside, cross in planes:
        out = []
        for i in range(len(pts)):
            cur, prev = pts[i], pts[i - 1]
            if inside(cur):
                if not inside(prev):
                    out.append(cross(prev, cur))
                out.append(cur)
            elif inside(prev):
                out.append(cross(prev, cur))
        pts = out
        if not pts:
            return None
    return np.array(pts) if len(pts) >= 3 else None


def pixel_integrals(poly: np.ndarray, shape, temp_at=None, cols=None):
    """Per pixel: area of poly inside it, and the integral of temp_at (linear) over that part.

    cols: only these columns (default: all the polygon touches)."""
    area = np.zeros(shape)
    integral = np.zeros(shape)
    c0, r0 = np.maximum(np.floor(poly.min(axis=0) + 0.5).astype(int), 0)
    c1, r1 = np.minimum(np.floor(poly.max(axis=0) + 0.5).astype(int), [shape[1] - 1, shape[0] - 1])
    for i in range(r0, r1 + 1):
        for j in (range(c0, c1 + 1) if cols is None else cols):
            q = _clip_polygon(poly, j - 0.5, j + 0.5, i - 0.5, i + 0.5)
            if q is None:
                continue
            x, y = q[:, 0], q[:, 1]
            cross = x * np.roll(y, -1) - np.roll(x, -1) * y
            a = 0.5 * cross.sum()
            if abs(a) < 1e-14:
                continue
            area[i, j] = abs(a)
            if temp_at is not None:
                cen = np.array([((x + np.roll(x, -1)) * cross).sum(), ((y + np.roll(y, -1)) * cross).sum()]) / (6 * a)
                integral[i, j] = abs(a) * temp_at(cen)  # exact for a linear temperature
    return area, integral


def column_centres(contrast: np.ndarray, truth_px: np.ndarray, cols: np.ndarray, half: int = 40) -> np.ndarray:
    """Intensity-weighted centre of each column of ``contrast`` minus the truth curve's v there."""
    err = []
    for u in cols:
        vc = np.interp(u, truth_px[:, 0], truth_px[:, 1])
        r0 = int(round(vc)) - half
        c = contrast[r0 : r0 + 2 * half + 1, u].astype(np.float64)
        err.append((c * np.arange(r0, r0 + 2 * half + 1)).sum() / c.sum() - vc)
    return np.array(err)


@pytest.fixture(scope="module")
def visible_flat():
    """Default camera (perspective + distortion), flat lighting, blur on, noise off."""
    return VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, **FLAT_LIGHT), projector=RIG.projector)


@pytest.fixture(scope="module")
def visible_default():
    return VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(), projector=RIG.projector)


# -- band coverage -----------------------------------------------------------------------------


@pytest.mark.parametrize("angle_deg", [0.0, 7.0, 44.0, 89.0, 135.0, 210.0])
@pytest.mark.parametrize("half_width_px", [0.3, 1.05, 4.2])
@pytest.mark.parametrize("n_sub", [1, 3])
def test_band_coverage_is_the_exact_pixel_area_and_integral(angle_deg, half_width_px, n_sub):
    th = np.radians(angle_deg)
    t = np.array([np.cos(th), np.sin(th)])
    nrm = np.array([-t[1], t[0]])
    c = np.array([30.3, 25.7])
    s = np.linspace(-25, 25, 5)
    centre = c + s[:, None] * t
    a, b = centre + half_width_px * nrm, centre - half_width_px * nrm
    cov = band_coverage(a, b, (60, 60), n_sub, centre, 20.0 + 1.7 * s)
    got_a = np.zeros((60, 60))
    got_a[cov.rows, cov.cols] = cov.cov
    got_i = np.zeros((60, 60))
    got_i[cov.rows, cov.cols] = cov.weighted
    ref_a, ref_i = pixel_integrals(np.array([a[0], a[-1], b[-1], b[0]]), (60, 60), lambda p: 20.0 + 1.7 * (p - c) @ t)
    # away from the ends (the band is cut square in columns there)
    u, v = np.meshgrid(np.arange(60), np.arange(60))
    mid = np.abs((u - c[0]) * t[0] + (v - c[1]) * t[1]) < 8
    assert np.abs(got_a - ref_a)[mid].max() < 1e-6  # float32 storage
    assert np.abs(got_i - ref_i)[mid].max() < 1e-4  # values ~20-60: float32 relative 2e-7
    assert ref_a[mid].sum() > 9.0  # the test looked at the band (0.6 px x 16 px at least)


def test_band_coverage_rejects_a_band_that_folds_back():
    t = np.linspace(0, 2 * np.pi, 50)
    loop = np.c_[20 + 10 * np.cos(t), 20 + 10 * np.sin(t)]
    with pytest.raises(ValueError, match="folds back"):
        band_coverage(loop * 1.05 - 1, loop * 0.95 + 1, (40, 40))


def test_clamp_rectangle_coverage_matches_its_polygon():
    cam = RIG.visible.with_distortion(None).resized(640, 360)
    blk = RIG.clamps[1]
    cov = rect_coverage(cam, blk)
    corners = cam.world_to_pixel(np.array([[blk.x_min_mm, blk.y_min_mm], [blk.x_max_mm, blk.y_min_mm],
                                           [blk.x_max_mm, blk.y_max_mm], [blk.x_min_mm, blk.y_max_mm]]))
    ref, _ = pixel_integrals(corners, cam.shape)
    err = np.abs(cov - ref)
    # exact but for the pixels at the four corners (product of two band coverages)
    assert np.sort(err.ravel())[-5] < 1e-6
    assert err.max() < 0.25
    assert abs(cov.sum() - ref.sum()) < 0.5


# -- projected truth ---------------------------------------------------------------------------


def test_projected_truth_flags_and_width():
    st = arch(201)
    truth = RIG.truth(st)
    vis = truth["visible"]
    assert vis.xy_px.shape == (201, 2) and vis.in_frame.all()
    np.testing.assert_allclose(vis.xy_px, RIG.visible.world_to_pixel(st))
    assert vis.occluded[0] and vis.occluded[-1] and not vis.occluded[5:-5].any()
    np.testing.assert_allclose(np.linalg.norm(vis.tangent_px, axis=1), 1.0)
    # apparent width: 0.6 mm at ~40 px/mm
    assert np.all(np.abs(2 * vis.half_width_px - 24.0) < 0.5)
    th = truth["thermal"]
    assert np.all((2 * th.half_width_px > 1.8) & (2 * th.half_width_px < 2.4))
    # the band's column sums are its vertical thickness 2 hw / cos(phi) (straight strip, no distortion)
    cam = RIG.thermal.with_distortion(None)
    st = line(50, (2.0, -0.5), (37.0, 2.5))
    ps = project_stations(cam, st, RIG.apparent_width_mm)
    r = ThermalRenderer(cam, (), ThermalSettings(noise=False, psf_sigma_px=0.0))
    cov = r.coverage(st, np.full(50, 30.0))
    col_sum = cov.cov.sum(axis=0)
    cos_phi = np.abs(ps.tangent_px[:, 0])
    expect = np.interp(np.arange(cov.col0, cov.col0 + cov.cov.shape[1]), ps.xy_px[:, 0], 2 * ps.half_width_px / cos_phi)
    np.testing.assert_allclose(col_sum[20:-20], expect[20:-20], rtol=2e-4)


# -- visible frames ----------------------------------------------------------------------------


def test_visible_frame_dtype_shape_and_levels(visible_default):
    rng = np.random.default_rng(1)
    frame = visible_default.render(arch(200), rng)
    assert frame.dtype == np.uint8 and frame.shape == (1080, 1920)
    truth = RIG.truth(arch(200))["visible"]
    u, v = np.round(truth.xy_px[100]).astype(int)
    assert frame[v, u] < 50 and frame[v + 40, u] > 140  # dark strip on a bright backdrop
    cam16 = RIG.visible.resized(480, 270)
    r16 = VisibleRenderer(cam16, RIG.clamps, VisibleSettings(dtype="uint16"))
    f16 = r16.render(arch(200), rng)
    assert f16.dtype == np.uint16 and f16.shape == (270, 480) and f16.max() > 40000


def test_visible_frames_are_deterministic_for_a_seed(visible_default):
    st = arch(200)
    a = visible_default.render(st, np.random.default_rng(7))
    b = visible_default.render(st, np.random.default_rng(7))
    c = visible_default.render(st, np.random.default_rng(8))
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    other = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings())
    assert np.array_equal(other.render(st, np.random.default_rng(7)), a)


def test_visible_noise_has_the_modelled_variance(visible_default):
    rng = np.random.default_rng(3)
    st = arch(200)
    expected = visible_default.render_expected(st)
    sig = visible_default._sigma_dn(expected)
    patch = (slice(700, 900), slice(600, 1300))  # backdrop only
    diffs = [visible_default.render(st, rng)[patch] - expected[patch] for _ in range(4)]
    z = np.concatenate([d.ravel() for d in diffs])
    model = np.sqrt(np.mean(sig[patch] ** 2) + 1.0 / 12.0)  # shot + read + quantisation
    assert abs(z.std() / model - 1.0) < 0.03
    assert abs(z.mean()) < 0.02


def test_visible_band_centre_matches_projected_truth(visible_flat):
    """Noise off, blur on, default camera (perspective + distortion): the intensity-weighted
    centre across the strip in each column is the projected centreline to < 0.01 px (the
    remaining ~0.004 px max is the column-vs-normal difference of a curved band, second
    order in its width)."""
    for n in (60, 200):
        st = arch(n)
        truth = RIG.visible.world_to_pixel(arch(20000))
        contrast = visible_flat.render_expected(None) - visible_flat.render_expected(st)
        err = column_centres(contrast, truth, np.arange(300, 1620, 11))
        assert np.sqrt(np.mean(err**2)) < 0.003 and np.abs(err).max() < 0.006, (n, np.abs(err).max())
        # quantised to uint8: still well under 0.05 px
        q = visible_flat.render(st).astype(np.float64)
        err_q = column_centres(visible_flat._static.base_frame.astype(np.float64) - q, truth, np.arange(300, 1620, 11))
        assert np.abs(err_q).max() < 0.02


def test_visible_band_is_exact_for_a_straight_strip():
    """Affine camera, straight oblique strip, flat light. Without blur the rendered column
    centres equal those of the exact pixel areas (polygon clipping) to float32 precision.
    Those differ from the true centreline by the pixel-phase bias of a box-sampled band, at
    most 1 / (8 W) px for a band W px tall; the blur, applied on the pixel grid, averages
    that bias over neighbouring columns and does not remove it (a PSF before the pixel
    integration would)."""
    cam = PlaneCamera(Homography(np.array([[40.0, 1.5, 100.0], [-0.8, -40.0, 540.0], [0.0, 0.0, 1.0]])), 1920, 1080)
    start, end = np.array([1.0, -3.0]), np.array([42.0, 4.0])
    st = line(40, start, end)
    truth = cam.world_to_pixel(st)
    cols = np.arange(200, 1700, 37)
    d = (end - start) / np.linalg.norm(end - start)
    n = np.array([-d[1], d[0]]) * RIG.apparent_width_mm / 2
    poly = cam.world_to_pixel(np.array([start + n, end + n, end - n, start - n]))
    area, _ = pixel_integrals(poly, cam.shape, cols=cols)
    err_ref = column_centres(area, truth, cols, half=20)
    tall = area[:, cols].sum(axis=0)
    assert np.all(np.abs(err_ref) <= 1.0 / (8.0 * tall) + 1e-9)
    for sigma in (0.0, 1.0):
        r = VisibleRenderer(cam, (), VisibleSettings(noise=False, psf_sigma_px=sigma, **FLAT_LIGHT))
        contrast = (r.render_expected(None) - r.render_expected(st)).astype(np.float64)
        err = column_centres(contrast, truth, cols, half=20)
        if sigma == 0.0:
            # float32 frame: rounding of ~180 DN values limits the centroid to ~1e-4 px
            assert np.abs(err - err_ref).max() < 2e-4
        assert np.abs(err).max() < 1.0 / (8.0 * tall.min()) + 2e-4


def test_visible_default_scene_centre_after_normalising_the_backdrop(visible_default):
    """With the textured, graded backdrop the raw centroid is biased (the strip hides a
    non-uniform backdrop); divided by the local strip-minus-backdrop level it is not."""
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False))
    st = arch(200)
    truth = RIG.visible.world_to_pixel(arch(20000))
    delta = r._blur(r._static.strip_delta_dn)
    with np.errstate(invalid="ignore", divide="ignore"):  # zero behind the clamps
        norm = (r.render_expected(st) - r.render_expected(None)) / delta
    err = column_centres(norm, truth, np.arange(300, 1620, 11))
    assert np.abs(err).max() < 0.006


def test_motion_blur_averages_the_positions_over_the_exposure():
    cam = PlaneCamera(Homography(np.array([[40.0, 0.0, 100.0], [0.0, -40.0, 540.0], [0.0, 0.0, 1.0]])), 1920, 1080)
    r = VisibleRenderer(cam, (), VisibleSettings(noise=False, psf_sigma_px=0.0, max_motion_step_px=0.25, **FLAT_LIGHT))
    prev = line(40, (0.0, 0.0), (40.0, 0.0))
    cur = prev + [0.0, 0.3]  # 12 px up during the frame interval
    for frac in (0.5, 1.0):
        img = r.render_expected(cur, previous_mm=prev, exposure_fraction=frac)
        contrast = r.render_expected(None) - img
        lam_mean = 1.0 - frac / 2.0
        truth = cam.world_to_pixel(prev + lam_mean * (cur - prev))
        err = column_centres(contrast, truth, np.arange(300, 1600, 17), half=25)
        assert np.abs(err).max() < 5e-4  # float32 frame
        # the band keeps its area, and its edges are ramps as wide as the sweep
        static = r.render_expected(None) - r.render_expected(cur)
        np.testing.assert_allclose(contrast[:, 800].sum(), static[:, 800].sum(), rtol=1e-5)
        rel = contrast[:, 800] / static[:, 800].max()
        ramp_rows = int(np.sum((rel > 0.02) & (rel < 0.98)))
        sweep_px = 12.0 * frac
        assert 2 * sweep_px - 2 <= ramp_rows <= 2 * sweep_px + 2
        assert int(np.sum((static[:, 800] / static[:, 800].max() > 0.02)
                          & (static[:, 800] / static[:, 800].max() < 0.98))) <= 2
    lams = sub_exposure_fractions(12.0, 0.5, 0.25, 64)
    assert lams.size == 24 and np.isclose(lams.mean(), 0.75) and lams.min() > 0.5


def test_clamps_occlude_the_strip(visible_flat):
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, psf_sigma_px=0.0, **FLAT_LIGHT))
    st = arch(200)
    with_strip = r.render_expected(st)
    without = r.render_expected(None)
    inside = r.clamp_coverage >= 1.0
    assert inside.sum() > 5000
    assert np.array_equal(with_strip[inside], without[inside])
    # the strip really runs into the clamp: just outside the clamp face it is there
    face = RIG.visible.world_to_pixel(np.array([[0.15, 0.0], [SPAN - 0.15, 0.0]]))
    for u, v in np.round(face).astype(int):
        assert with_strip[v, u] < 0.5 * without[v, u]


def test_stray_projector_light_adds_where_it_lands(visible_flat):
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, psf_sigma_px=0.0, **FLAT_LIGHT),
                        projector=RIG.projector)
    s = r.settings
    st = arch(200)
    proj = np.zeros((1080, 1920), dtype=np.uint8)
    proj[:, 800:1100] = 255
    lit = r.render_expected(st, projector_image=proj)
    dark = r.render_expected(st)
    added = lit - dark
    # a backdrop pixel well inside the lit columns, and a strip pixel on the centreline
    world_mid = RIG.projector.pixel_to_world(np.array([[950.0, 100.0]]))
    u, v = np.round(RIG.visible.world_to_pixel(world_mid)[0]).astype(int)
    assert added[v, u] == pytest.approx(255.0 * s.stray_background, rel=1e-5)
    pu = RIG.projector.world_to_pixel(st)
    j = int(np.argmin(np.abs(pu[:, 0] - 950.0)))
    u, v = np.round(RIG.visible.world_to_pixel(st[j : j + 1])[0]).astype(int)
    assert added[v, u] == pytest.approx(255.0 * s.stray_strip, rel=1e-4)
    # nothing where the projector is dark
    far = RIG.visible.world_to_pixel(RIG.projector.pixel_to_world(np.array([[300.0, 540.0]])))[0]
    assert added[int(far[1]), int(far[0])] == 0.0
    with pytest.raises(ValueError, match="projector_image"):
        r.render_expected(st, projector_image=np.zeros((10, 10), np.uint8))


def test_visible_bad_inputs_are_named(visible_flat):
    with pytest.raises(ValueError, match="stations_mm"):
        visible_flat.render(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="previous_mm"):
        visible_flat.render(arch(50), previous_mm=arch(60))
    with pytest.raises(ValueError, match="dtype"):
        VisibleSettings(dtype="float32")
    noisy = VisibleRenderer(RIG.visible.resized(192, 108), (), VisibleSettings())
    with pytest.raises(ValueError, match="Generator"):
        noisy.render(arch(50))


# -- thermal frames ----------------------------------------------------------------------------


def _straight_strip_polygon(cam, start, end, width_mm):
    d = np.asarray(end, float) - np.asarray(start, float)
    t = d / np.linalg.norm(d)
    n = np.array([-t[1], t[0]]) * width_mm / 2
    world = np.array([start + n, end + n, end - n, start - n])
    return cam.world_to_pixel(world), t


@pytest.mark.parametrize("mixing", ["temperature", "radiance"])
@pytest.mark.parametrize("size", [(160, 120), (640, 480)])
def test_thermal_pixels_are_area_weighted_averages(size, mixing):
    """Straight strip, no blur, no noise, no distortion (lines stay straight): each pixel is
    the area-weighted mean over its area of the temperature (mixing="temperature") or of
    the in-band radiance (mixing="radiance", then converted back to C), to float32
    precision; also when T varies linearly along the strip."""
    cam = default_rig_optics(thermal_size=size).thermal.with_distortion(None)
    r = ThermalRenderer(cam, (), ThermalSettings(noise=False, psf_sigma_px=0.0, mixing=mixing))
    to_l = (lambda t: band_radiance(t)) if mixing == "radiance" else (lambda t: np.asarray(t, float))
    from_l = temperature_from_radiance if mixing == "radiance" else (lambda x: x)
    start, end = np.array([-9.0, -1.2]), np.array([49.0, 3.0])  # beyond the frame's edges
    st = line(120, start, end)
    poly, t = _straight_strip_polygon(cam, start, end, RIG.apparent_width_mm)
    length = np.linalg.norm(end - start)
    for temps, temp_at in (
        (np.full(120, 61.5), lambda p: 61.5),
        (30.0 + 25.0 * np.linspace(0, 1, 120), None),
    ):
        frame = r.render(st, temps, 22.0)
        assert frame.dtype == np.float32 and frame.shape == (size[1], size[0])
        if temp_at is None:
            # T linear in arc length = linear in world position, mapped to pixels
            def temp_at(p_px):
                w = cam.pixel_to_world(p_px[None])[0]
                return 30.0 + 25.0 * ((w - start) @ t) / length

            # perspective makes T(pixel) slightly non-linear (~1e-4 K per px^2), and L(T) too
            tol = 2e-4
        else:
            tol = 1e-4
        cols = np.arange(0, size[0], max(1, size[0] // 160))  # 160 columns (all at 160 x 120)
        area, integral = pixel_integrals(poly, cam.shape, lambda p: float(to_l(temp_at(p))), cols=cols)
        ref = from_l(to_l(22.0) * (1.0 - area) + integral)
        touched = area[:, cols] > 0
        assert touched.sum() > 300
        assert np.abs(frame[:, cols] - ref[:, cols])[touched].max() < tol
        assert np.abs(frame[:, cols][~touched] - 22.0).max() < 1e-4


def test_radiance_mixing_reads_above_the_mean_temperature():
    """Half a pixel at 58 C over 23 C: the mean radiance's temperature, 41.74 C in 8-14 um
    (Planck), not the mean temperature 40.5 C; a 3-5 um band weights the hot part more."""
    lw = float(temperature_from_radiance(0.5 * (band_radiance(23.0) + band_radiance(58.0))))
    mw = float(temperature_from_radiance(0.5 * (band_radiance(23.0, (3.0, 5.0)) + band_radiance(58.0, (3.0, 5.0))),
                                         (3.0, 5.0)))
    assert 41.6 < lw < 41.9 and mw > lw + 1.0
    # round trip and monotonicity of the table
    t = np.linspace(-50.0, 500.0, 1001)
    np.testing.assert_allclose(temperature_from_radiance(band_radiance(t)), t, atol=1e-4)
    assert np.all(np.diff(band_radiance(t)) > 0)
    with pytest.raises(ValueError, match="temperature outside"):
        band_radiance(700.0)


def test_thermal_two_pixel_strip_on_the_default_camera():
    """Default 160 x 120 camera (distortion on): a uniform strip 35 K above the background
    reads T_b + a * 35 K with a the covered fraction; the strip is ~2 px wide."""
    r = ThermalRenderer(RIG.thermal, (), ThermalSettings(noise=False, psf_sigma_px=0.0))
    st = arch(200)
    frame = r.render(st, np.full(200, 58.0), 23.0)
    cov = r.coverage(st, np.full(200, 58.0))
    roi = frame[cov.rows, cov.cols]
    lb, ls = band_radiance(23.0), band_radiance(58.0)
    np.testing.assert_allclose(roi, temperature_from_radiance(lb + (ls - lb) * cov.cov), atol=1e-4)
    linear = ThermalRenderer(RIG.thermal, (), ThermalSettings(noise=False, psf_sigma_px=0.0, mixing="temperature"))
    np.testing.assert_allclose(linear.render(st, np.full(200, 58.0), 23.0)[cov.rows, cov.cols], 23.0 + 35.0 * cov.cov,
                               atol=2e-5)
    widths = cov.cov.sum(axis=0)[10:-10]
    assert 1.9 < widths.min() and widths.max() < 2.4
    # coverage against the distortion-free polygon integral is within the (tiny) curvature
    # of distorted straight lines: compare total area per column with the projected width
    truth = project_stations(RIG.thermal, st, RIG.apparent_width_mm)
    cos_phi = np.abs(truth.tangent_px[:, 0])
    cols = np.arange(cov.col0, cov.col0 + cov.cov.shape[1])
    expect = np.interp(cols, truth.xy_px[:, 0], 2 * truth.half_width_px / cos_phi)
    np.testing.assert_allclose(cov.cov.sum(axis=0)[10:-10], expect[10:-10], rtol=5e-3)


def test_thermal_clamps_background_spots_and_noise():
    r = ThermalRenderer(RIG.thermal, RIG.clamps, ThermalSettings(psf_sigma_px=0.0))
    st = arch(200)
    temps = np.full(200, 40.0)
    bg = r.background(23.0, [ThermalSpot(SPAN / 2, 6.0, 2.0, 5.0)])
    spot_px = RIG.thermal.world_to_pixel(np.array([[SPAN / 2, 6.0]]))[0]
    assert bg[int(round(spot_px[1])), int(round(spot_px[0]))] == pytest.approx(28.0, abs=0.05)
    exp = r.render_expected(st, temps, bg, clamp_temp_c=(26.0, 27.5))
    inside = r.clamp_coverage >= 1.0
    left = inside & (np.arange(160)[None, :] < 80)
    assert left.sum() > 30 and np.allclose(exp[left], 26.0) and np.allclose(exp[inside & ~left], 27.5)
    frames = np.stack([r.render(st, temps, bg, np.random.default_rng(k), clamp_temp_c=(26.0, 27.5)) for k in range(6)])
    noise = frames - exp
    assert abs(noise.std() / r.settings.netd_k - 1.0) < 0.03
    assert np.array_equal(frames[0], r.render(st, temps, bg, np.random.default_rng(0), clamp_temp_c=(26.0, 27.5)))


def test_thermal_motion_smear_and_blur_conserve_the_strip():
    # linear mixing, so that temperature excess is what is conserved (radiance mixing
    # conserves radiance instead)
    r = ThermalRenderer(RIG.thermal, (), ThermalSettings(noise=False, psf_sigma_px=0.5, mixing="temperature"))
    cur = arch(200)
    prev = arch(200, height_mm=2.0)
    temps = np.full(200, 50.0)
    still = r.render(cur, temps, 20.0) - 20.0
    moving = r.render(cur, temps, 20.0, previous_mm=prev, exposure_fraction=1.0) - 20.0
    # the strip's integrated excess is conserved, within 1% (the arc gets slightly longer)
    assert abs(moving.sum() / still.sum() - 1.0) < 0.01
    # at mid-span the strip moved 0.78 mm (2.7 px, more than its width): smeared
    u_mid = int(round(RIG.thermal.world_to_pixel(np.array([[SPAN / 2, 2.78]]))[0, 0]))
    assert moving[:, u_mid].max() < 0.8 * still[:, u_mid].max()
    assert abs(moving[:, u_mid].sum() / still[:, u_mid].sum() - 1.0) < 0.02
    with pytest.raises(ValueError, match="temp_c"):
        r.render(cur, temps[:10], 20.0)
    with pytest.raises(ValueError, match="background_c"):
        r.render(cur, temps, np.zeros((5, 5)))


def test_thermal_projector_light_is_the_footprint_mean():
    r = ThermalRenderer(RIG.thermal, (), ThermalSettings(), projector=RIG.projector)
    proj = np.zeros((1080, 1920), dtype=np.uint8)
    proj[:, :960] = 255  # left half of the projector field lit
    light = r.projector_light(proj)
    assert light.shape == (120, 160) and light.dtype == np.float32
    x_split = RIG.projector.pixel_to_world(np.array([[959.5, 540.0]]))[0]
    u_split = RIG.thermal.world_to_pixel(x_split[None])[0]
    row = int(round(u_split[1]))
    assert light[row, int(u_split[0]) - 3] == pytest.approx(1.0, abs=1e-5)
    assert light[row, int(u_split[0]) + 4] == pytest.approx(0.0, abs=1e-5)
    # total light is the lit region's area in thermal pixels (its outline mapped through the
    # plane, shoelace formula)
    t = np.linspace(0.0, 1.0, 400)[:, None]
    c = np.array([[-0.5, -0.5], [959.5, -0.5], [959.5, 1079.5], [-0.5, 1079.5], [-0.5, -0.5]])
    outline = np.concatenate([c[i] + t * (c[i + 1] - c[i]) for i in range(4)])
    px = RIG.thermal.world_to_pixel(RIG.projector.pixel_to_world(outline))
    x, y = px[:, 0], px[:, 1]
    area = 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))
    assert abs(light.sum() / area - 1.0) < 0.005


def test_thermal_uniform_background_shortcut_matches_the_full_frame_path():
    """A scalar background takes a shortcut (only the rows near the strip and the clamps are
    blurred and converted); it must equal the same background given as a map."""
    r = ThermalRenderer(RIG.thermal, RIG.clamps, ThermalSettings(noise=False))
    st = arch(200)
    temps = 23.0 + 30.0 * np.exp(-((np.linspace(0, 1, 200) - 0.5) / 0.2) ** 2)
    fast = r.render(st, temps, 24.0, clamp_temp_c=(26.0, 27.0))
    full = r.render(st, temps, np.full(RIG.thermal.shape, 24.0, np.float32), clamp_temp_c=(26.0, 27.0))
    np.testing.assert_allclose(fast, full, atol=2e-5)
    assert fast.max() > 45.0
    # no strip, clamps at the background's temperature: uniform (to the radiance tables' 1e-5 K)
    np.testing.assert_allclose(r.render(None, None, 24.0, clamp_temp_c=24.0), 24.0, atol=2e-5)


# -- the fast paths give the straightforward results -------------------------------------------


def _lit_mask(st: np.ndarray) -> np.ndarray:
    """A read-only projector image lighting the band of stations st plus a margin (as a loop's mask)."""
    from labctl.mask import draw_mask

    img = np.zeros((1080, 1920), np.uint8)
    on = np.abs(np.linspace(-0.5, 0.5, st.shape[0])) < 0.35
    draw_mask(on, st, 0.45, RIG.projector.world_to_pixel, img, value=200)
    img.setflags(write=False)
    return img


def test_blocks_give_the_bounding_box_result(visible_flat):
    """The changed region drawn in blocks of columns, each as tall as the band and the stray
    light within the PSF's reach, equals one block over the whole bounding box."""
    st, prev = arch(201), arch(201, 2.70)
    proj = _lit_mask(st)
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, **FLAT_LIGHT), projector=RIG.projector)
    r.BLOCK_PX = 10_000  # one block
    one = r.render_expected(st, prev, proj)
    for block in (64, 192):
        r.BLOCK_PX = block
        np.testing.assert_allclose(r.render_expected(st, prev, proj), one, rtol=0, atol=1e-4)
        assert np.array_equal(r.render(st, None, prev, proj), np.rint(one).astype(np.uint8))
    assert (one != r.render_expected(None)).sum() > 20_000  # the strip and the light were drawn


def test_noisy_frames_are_samples_of_the_scene():
    """With noise on, every pixel is the quantised expected value plus noise of the signal's
    standard deviation; frames' backdrops come from NOISY_BACKDROPS noisy frames in bands, so
    two frames share a pixel's noise with probability 1 / NOISY_BACKDROPS, not always."""
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(), projector=RIG.projector)
    st = arch(201)
    frames = [r.render(st, np.random.default_rng([7, k])).astype(np.float64) for k in range(12)]
    expected = r.render_expected(st).astype(np.float64)
    sigma = r._sigma_dn(expected.astype(np.float32)).astype(np.float64)
    z = np.stack([(f - expected) / sigma for f in frames[:6]])
    assert abs(z.mean()) < 0.01 and z.std() == pytest.approx(1.0, rel=0.03)  # quantisation adds 1/12 DN^2
    band = (slice(500, 520), slice(900, 1000))  # on the strip: drawn fresh every frame
    assert not np.array_equal(frames[0][band], frames[1][band])
    # the first four row bands (rows 0-359) are all backdrop: a pair of frames has the same
    # noise there exactly when both picked the same noisy backdrop for the band
    edges = np.linspace(0, 1080, r.BACKDROP_BANDS + 1).astype(int)
    assert edges[4] < 400
    shared = sum(np.array_equal(frames[a][edges[b]:edges[b + 1]], frames[c][edges[b]:edges[b + 1]])
                 for a in range(12) for c in range(a + 1, 12) for b in range(4))
    assert 4 <= shared <= 40  # 66 pairs x 4 bands / NOISY_BACKDROPS = 16.5 expected


def test_stray_light_from_the_lit_rows_equals_the_whole_image_remap():
    img = np.array(_lit_mask(arch(201)))
    remap = VisibleRenderer(RIG.visible, (), VisibleSettings(noise=False), projector=RIG.projector)._remap
    rows, cols = slice(300, 700), slice(100, 1800)
    whole = remap(img, rows, cols)
    lit = np.flatnonzero(img.max(axis=1))
    y0, y1 = lit[0] - 1, lit[-1] + 2
    assert np.array_equal(remap.rows(img[y0:y1], y0, rows, cols), whole)
    assert whole.max() == 200.0


def test_refined_centreline_is_the_not_a_knot_spline():
    from scipy.interpolate import CubicSpline

    from sim.centreline import refine_centreline

    st = arch(37) + np.c_[np.zeros(37), 0.05 * np.sin(np.arange(37.0))]
    for factor in (1, 3, 8):
        line = refine_centreline(st, factor)
        spline = CubicSpline(np.arange(37.0), st, axis=0)
        np.testing.assert_allclose(line.points_mm, spline(line.index), rtol=0, atol=1e-12)
        np.testing.assert_allclose(line.tangent_mm, spline(line.index, 1), rtol=0, atol=1e-12)


def test_coverage_extent_bounds_the_band():
    st = arch(201)
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False), projector=RIG.projector)
    for prev in (None, arch(201, 2.60)):  # one position, and sub-exposures (union)
        cov = r.coverage(st, prev)
        rows = np.arange(cov.row0, cov.row0 + cov.cov.shape[0])[:, None]
        outside = (rows < cov.extent[0]) | (rows >= cov.extent[1])
        assert cov.cov[outside].max() == 0.0
        assert np.median(cov.extent[1] - cov.extent[0]) < 0.3 * cov.cov.shape[0]


def test_column_windows_assemble_to_band_coverage():
    """The edge windows a visible frame fills its blocks from are band_coverage's result."""
    from sim.coverage import column_windows

    rng = np.random.default_rng(5)
    for _ in range(40):
        th = np.radians(rng.uniform(-40, 40))  # band_coverage takes the column axis too
        t = np.array([np.cos(th), np.sin(th)])
        nrm = np.array([-t[1], t[0]])
        s = np.linspace(-30, 30, 40)
        centre = np.array([30.0, 30.0]) + s[:, None] * t + (rng.uniform(-4e-3, 4e-3) * s**2)[:, None] * nrm
        hw = rng.uniform(0.3, 6.0)
        a, b = centre + hw * nrm, centre - hw * nrm
        win = column_windows(a, b, (60, 60))
        ref = band_coverage(a, b, (60, 60))
        got = win.coverage()
        assert (got.row0, got.col0) == (ref.row0, ref.col0)
        assert np.array_equal(got.cov, ref.cov) and np.array_equal(got.extent, ref.extent)
        assert np.array_equal(win.extent(), ref.extent)
        if win.separate:  # the rows between the windows are whole, the windows hold the edges
            j = win.ncol // 2
            inner = ref.cov[win.lo[0, j] + win.k - ref.row0 : win.lo[1, j] - ref.row0, j]
            assert np.all(inner == 1.0)
    # a band that is not a graph over the columns is left to band_coverage
    v = np.linspace(0, 50, 30)
    assert column_windows(np.c_[np.full(30, 20.0), v], np.c_[np.full(30, 22.0), v], (60, 60)) is None


def test_frames_are_new_arrays():
    """Every frame is its own array: a frame kept by the caller is never drawn over."""
    r = VisibleRenderer(RIG.visible.resized(480, 270), RIG.clamps, VisibleSettings())
    st = arch(120)
    held = [r.render(st, np.random.default_rng(k)) for k in range(4)]
    copies = [f.copy() for f in held]
    for k in range(4):
        r.render(st, np.random.default_rng(100 + k))
    assert all(np.array_equal(f, c) for f, c in zip(held, copies))
    assert not any(np.shares_memory(a, b) for i, a in enumerate(held) for b in held[i + 1 :])


def test_stray_light_follows_the_image_shown(visible_flat):
    """The stray light's float rows are kept for the image last drawn: images that alternate
    (read-only and cached, or writeable) each give what a fresh renderer gives."""
    st = arch(201)
    a = _lit_mask(st)
    b = np.array(a)
    b[:, :900] = 0  # writeable, another lit region
    c = _lit_mask(arch(201, 2.5))
    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, **FLAT_LIGHT), projector=RIG.projector)
    frames = [r.render_expected(st, None, img) for img in (a, b, c, a, b, a)]
    for img, got in zip((a, b, c, a, b, a), frames):
        fresh = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False, **FLAT_LIGHT),
                                projector=RIG.projector)
        assert np.array_equal(got, fresh.render_expected(st, None, img))
    assert not np.array_equal(frames[0], frames[1])


def test_frames_of_one_projector_image_share_its_stray_light_by_key(visible_flat):
    """A key names the projector image (the world's serial number of the image shown): the
    frames given the last frame's key share its stray light, computed once; a new key (or
    none) computes it afresh; every frame equals a fresh renderer's."""
    st = arch(201)
    a = _lit_mask(st)
    b = np.array(a)
    b[:, :900] = 0
    settings = VisibleSettings(noise=False, **FLAT_LIGHT)
    r = VisibleRenderer(RIG.visible, RIG.clamps, settings, projector=RIG.projector)
    shown = [(a, 1), (a, 1), (a, 1), (b, 2), (b, 2), (a, 3), (b, None)]
    computed = []
    for img, key in shown:
        before = r._stray_serial
        got = r.render(st, None, None, img, projector_key=key)
        computed.append(r._stray_serial - before)
        fresh = VisibleRenderer(RIG.visible, RIG.clamps, settings, projector=RIG.projector)
        assert np.array_equal(got, fresh.render(st, None, None, img))
    assert computed == [1, 0, 0, 1, 0, 1, 1]


def test_thermal_rows_of_a_partly_heated_background_match_the_full_frame():
    """A background map that differs from uniform in some rows only (the backdrop heated
    behind the strip) is composed and converted on those rows: the frame equals the
    straightforward whole-frame T(blur(L(scene))) to the radiance tables' 1e-5 K."""
    r = ThermalRenderer(RIG.thermal, RIG.clamps, ThermalSettings(noise=False))
    st = arch(200)
    temps = 23.0 + 30.0 * np.exp(-((np.linspace(0, 1, 200) - 0.5) / 0.2) ** 2)
    bg = np.full(RIG.thermal.shape, 22.0, np.float32)
    bg[45:70, 30:120] += np.float32(0.4) * np.hanning(90)[None, :].astype(np.float32)
    got = r.render_expected(st, temps, bg, clamp_temp_c=(24.0, 25.0))
    scene = band_radiance(bg.astype(np.float64)).astype(np.float32)
    cov = r.coverage(st, temps)
    roi = (cov.rows, cov.cols)
    scene[roi] += cov.weighted - cov.cov * scene[roi]
    scene *= 1.0 - r.clamp_coverage
    for cc, t_c in zip(r._clamp_cov, (24.0, 25.0)):
        scene += cc * np.float32(band_radiance(t_c))
    import cv2

    ref = temperature_from_radiance(cv2.GaussianBlur(scene, (0, 0), 0.5, borderType=cv2.BORDER_REPLICATE))
    np.testing.assert_allclose(got, ref, atol=2e-5)
    assert got[10, 80] == 22.0  # a uniform row: the background's temperature exactly
    with pytest.raises(ValueError, match="finite"):
        r.render_expected(st, temps, np.where(bg > 22.2, np.nan, bg).astype(np.float32))


def test_radiance_tables_in_float32_are_the_float64_values_rounded():
    t = np.linspace(-20.0, 120.0, 5000).astype(np.float32)
    np.testing.assert_array_equal(band_radiance(t, (8.0, 14.0), np.float32),
                                  band_radiance(t.astype(np.float64)).astype(np.float32))
    rad = band_radiance(t.astype(np.float64))
    np.testing.assert_array_equal(temperature_from_radiance(rad, (8.0, 14.0), np.float32),
                                  temperature_from_radiance(rad).astype(np.float32))
    assert band_radiance(25.0).shape == () and temperature_from_radiance(np.float64(band_radiance(25.0))).shape == ()


def test_union_of_windows_is_the_union_of_coverages():
    """Sub-exposures summed from their edge windows (whole rows as row differences, one
    cumulative sum) equal union_coverage of the assembled coverages, parts that are
    assembled coverages or miss the image included."""
    from sim.coverage import column_windows
    from sim.render_visible import union_coverage, union_windows

    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False))
    cur, prev = arch(200), arch(200) * [1.0, 0.0]
    line_c, line_p = r.centreline(cur, 4), r.centreline(prev, 4)
    wins, covs = [], []
    for lam in np.linspace(0.5, 1.0, 23):
        _, a, b = band_edges_px(r.camera, line_p.blend(line_c, float(lam)), 0.3, centre=False)
        wins.append(column_windows(a, b, r.camera.shape))
        covs.append(band_coverage(a, b, r.camera.shape))
    mixed = [w if k % 3 else c for k, (w, c) in enumerate(zip(wins, covs))] + [None]
    for parts, ref_parts in ((wins, covs), (mixed, covs + [None])):
        got, ref = union_windows(parts, r.camera.shape), union_coverage(ref_parts)
        full_got = np.zeros(r.camera.shape)
        full_got[got.rows, got.cols] = got.cov
        full_ref = np.zeros(r.camera.shape)
        full_ref[ref.rows, ref.cols] = ref.cov
        assert np.abs(full_got - full_ref).max() < 1e-6
        assert np.array_equal(got.extent, ref.extent[:, got.col0 - ref.col0 : got.col0 - ref.col0 + got.cov.shape[1]])
    # and a motion-blurred frame drawn from them is the one drawn from the assembled union
    slow = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False))
    slow._band = lambda st, pv, ef, windows: VisibleRenderer._band(slow, st, pv, ef, windows=False)
    np.testing.assert_allclose(r.render_expected(cur, prev), slow.render_expected(cur, prev), rtol=0, atol=1e-4)


def test_canvas_kept_between_frames_gives_each_frame_afresh():
    """The coverage canvas changes only the cells that differ from the last band drawn: any
    sequence of frames (the band moving, its partly covered end columns moving into the
    band, sub-exposures, no strip, stray light only, a band running off the top of the
    image) gives each frame what a fresh renderer gives."""
    settings = VisibleSettings(noise=False, **FLAT_LIGHT)
    mask = _lit_mask(arch(201))
    high = arch(201, 2.78) + [0.0, 12.7]  # the arch's top above the frame's top edge
    seq = [(arch(201), None, None), (arch(201, 2.7), arch(201, 2.69), None), (arch(201, 2.2), arch(201, 2.7), mask),
           (None, None, mask), (arch(201, 2.2), None, None), (arch(201, -2.5), None, mask), (high, None, None),
           (arch(201, 2.5) + [0.3, 0.0], None, None), (arch(201), arch(201, 2.0), None), (arch(201), None, mask),
           (arch(201) + [-0.3, 0.2], None, None), (arch(201) + [0.2, -0.3], None, None)]  # end columns move inside
    for clamps in (RIG.clamps, ()):  # without clamps the band's square-cut ends are in view
        r = VisibleRenderer(RIG.visible, clamps, settings, projector=RIG.projector)
        for st, prev, proj in seq:
            got = r.render_expected(st, prev, proj)
            fresh = VisibleRenderer(RIG.visible, clamps, settings, projector=RIG.projector)
            np.testing.assert_array_equal(got, fresh.render_expected(st, prev, proj))


def test_a_copied_renderer_has_its_own_frame_state():
    """copy.copy shares the static layers but not the canvases: drawing with the copy and
    the original in turn gives each its own frames (a variant with other per-frame
    settings is made this way in bench/render.py)."""
    import copy

    r = VisibleRenderer(RIG.visible, RIG.clamps, VisibleSettings(noise=False), projector=RIG.projector)
    twin = copy.copy(r)
    assert twin._static is r._static and twin._canvas is not r._canvas
    a, b = arch(201), arch(201, 2.2)
    first = r.render_expected(a)
    twin.render_expected(b)
    np.testing.assert_array_equal(r.render_expected(a), first)
    np.testing.assert_array_equal(twin.render_expected(a), first)
