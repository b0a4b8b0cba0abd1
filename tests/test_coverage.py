"""Band coverage (sim.coverage, its compiled loops in sim.coverage_kernels), the centreline's
spline and band edges (sim.centreline) and the radiance tables' look-up, against references
that do not share their code: exact polygon areas, exact integrals of linear values,
scipy's not-a-knot spline, the camera's inverse map and np.interp.

Every coverage test runs on both implementations (``sim.coverage.COMPILED`` True: the
kernels; False: numpy). Tolerances: coverage is float32 (a cell to 2e-6 of a pixel's area;
a sum over n cells to n x 1e-7), the windows themselves float64 (1e-9 px^2 between the two
implementations).
"""

from __future__ import annotations

import numpy as np
import pytest

import sim.coverage as coverage_module
from sim.coverage import band_coverage, column_windows
from sim.coverage import _column_windows

IMPLEMENTATIONS = pytest.mark.parametrize("compiled", [True, False], ids=["kernels", "numpy"])


@pytest.fixture
def compiled(request, monkeypatch):
    monkeypatch.setattr(coverage_module, "COMPILED", request.param)
    return request.param


# -- independent references -----------------------------------------------------------------


def _shoelace(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def _clip(poly: list, a: np.ndarray, b: np.ndarray) -> list:
    """Sutherland-Hodgman: the part of ``poly`` left of the directed line a -> b."""
    out = []
    side = lambda p: (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])  # noqa: E731
    for i in range(len(poly)):
        p, q = poly[i], poly[(i + 1) % len(poly)]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    return out


def _quad_pixel_areas(quad: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) exact area of each pixel (r - 1/2 .. r + 1/2, c - 1/2 .. c + 1/2) inside the
    convex quadrilateral ``quad`` (4, 2) (u, v), counter-clockwise in (u, v)."""
    out = np.zeros(shape)
    u0, v0 = quad.min(axis=0)
    u1, v1 = quad.max(axis=0)
    for r in range(max(0, int(np.floor(v0 + 0.5))), min(shape[0], int(np.floor(v1 + 0.5)) + 1)):
        for c in range(max(0, int(np.floor(u0 + 0.5))), min(shape[1], int(np.floor(u1 + 0.5)) + 1)):
            poly = [np.array(p, float) for p in ((c - 0.5, r - 0.5), (c + 0.5, r - 0.5), (c + 0.5, r + 0.5),
                                                  (c - 0.5, r + 0.5))]
            for i in range(4):
                poly = _clip(poly, quad[i], quad[(i + 1) % 4])
                if not poly:
                    break
            if len(poly) >= 3:
                out[r, c] = abs(_shoelace(np.array(poly)))
    return out


def _full(cov, shape, attr="cov") -> np.ndarray:
    out = np.zeros(shape)
    if cov is not None:
        out[cov.rows, cov.cols] = getattr(cov, attr)
    return out


def _straight_band(rng: np.random.Generator, width: int, height: int):
    """Edges (m, 2) of a straight band: centreline v = v0 + slope u (|slope| < 0.9),
    edges +-h px from it in v (h 0.2 .. 8), both ending at the same u (cut square in u)."""
    slope = rng.uniform(-0.9, 0.9)
    u = np.linspace(rng.uniform(-5, 0.3 * width), rng.uniform(0.5 * width, width + 5), int(rng.integers(2, 30)))
    v = rng.uniform(0.3 * height, 0.7 * height) + slope * (u - u[0])
    h = rng.uniform(0.2, 8.0)
    return np.stack([u, v - h], 1), np.stack([u, v + h], 1)


# -- coverage ---------------------------------------------------------------------------------


@IMPLEMENTATIONS
def test_straight_bands_cover_each_pixel_by_its_exact_area(compiled):
    """Straight bands at any slope, narrow (overlapping windows) and wide, partly outside the
    image, along the columns or (transposed) the rows: every pixel's coverage is the area of
    the pixel inside the band's quadrilateral (polygon clipping), to float32 round-off."""
    rng = np.random.default_rng(5)
    for trial in range(40):
        shape = (int(rng.integers(30, 80)), int(rng.integers(30, 90)))
        ea, eb = _straight_band(rng, shape[1], shape[0])
        quad = np.array([ea[0], ea[-1], eb[-1], eb[0]])
        if _shoelace(quad) < 0:
            quad = quad[::-1]
        ref = _quad_pixel_areas(quad, shape)
        ns = int(rng.integers(1, 4))
        got = _full(band_coverage(ea, eb, shape, ns), shape)
        np.testing.assert_allclose(got, ref, rtol=0, atol=2e-6)
        assert ref.sum() > 1.0, trial
        swapped = _full(band_coverage(ea[:, ::-1], eb[:, ::-1], shape[::-1], ns), shape[::-1])
        np.testing.assert_allclose(swapped, ref.T, rtol=0, atol=2e-6)


@IMPLEMENTATIONS
def test_curved_band_total_coverage_is_the_band_area(compiled):
    """A curved band whose edges are sampled at the column boundaries (so the renderer's
    chords are the polygon's sides): the coverage sums to the polygon's shoelace area."""
    rng = np.random.default_rng(8)
    for _ in range(20):
        shape = (200, 120)
        u = np.arange(10, 100) - 0.5
        v = 100 + rng.uniform(5, 60) * np.sin(u / rng.uniform(8, 40))
        half = rng.uniform(0.3, 10)
        ea, eb = np.stack([u, v - half], 1), np.stack([u, v + half], 1)
        cov = band_coverage(ea, eb, shape)
        area = abs(_shoelace(np.concatenate([ea, eb[::-1]])))
        assert float(cov.cov.astype(np.float64).sum()) == pytest.approx(area, abs=cov.cov.size * 1e-7)
        assert cov.cov.min() >= 0.0 and cov.cov.max() <= 1.0 + 1e-6


@IMPLEMENTATIONS
def test_known_coverage_of_a_straight_band(compiled):
    # a horizontal band from v = 10.25 to 12.75 over columns 0 .. 9 (pixel r spans
    # r - 0.5 .. r + 0.5): a quarter of rows 10 and 13, all of rows 11 and 12
    ea = np.array([[-0.5, 10.25], [9.5, 10.25]])
    eb = np.array([[-0.5, 12.75], [9.5, 12.75]])
    cov = band_coverage(ea, eb, (20, 10))
    expect = np.zeros(20)
    expect[[10, 13]] = 0.25
    expect[[11, 12]] = 1.0
    np.testing.assert_array_equal(_full(cov, (20, 10)), np.repeat(expect[:, None], 10, axis=1))


@IMPLEMENTATIONS
def test_a_linear_value_is_integrated_exactly(compiled):
    """A horizontal band carrying a value linear in u (isolines vertical): each pixel's
    integral is its coverage times the value at its column's centre; a constant value
    gives the coverage times it, on a tilted band too."""
    shape = (40, 60)
    u = np.linspace(-0.5, 59.5, 7)
    ea = np.stack([u, np.full_like(u, 12.3)], 1)
    eb = np.stack([u, np.full_like(u, 19.85)], 1)
    values = 20.0 + 0.75 * u
    for ns in (1, 3):
        cov = band_coverage(ea, eb, shape, ns, 0.5 * (ea + eb), values)
        expect = cov.cov.astype(np.float64) * (20.0 + 0.75 * np.arange(cov.col0, cov.col0 + cov.cov.shape[1]))
        np.testing.assert_allclose(cov.weighted, expect, rtol=2e-6, atol=2e-6)
    rng = np.random.default_rng(2)
    ea, eb = _straight_band(rng, 60, 40)
    cov = band_coverage(ea, eb, shape, 2, 0.5 * (ea + eb), np.full(ea.shape[0], 37.5))
    np.testing.assert_allclose(cov.weighted, 37.5 * cov.cov.astype(np.float64), rtol=2e-6, atol=1e-5)


def _random_band(rng: np.random.Generator, width: int):
    """Edges (m, 2) u increasing, centre, values and isoline slopes of a straight or curved
    band of random half width 0.2 .. 15 px, reaching beyond the image's columns or not."""
    m = int(rng.integers(2, 80))
    u = np.sort(rng.uniform(-20, width + 20, m)) + np.arange(m) * 1e-9
    v = 50 + (rng.random() < 0.5) * np.sin(u / rng.uniform(10, 60)) * rng.uniform(1, 30)
    half = rng.uniform(0.2, 15)
    ea = np.stack([u, v - half], 1)
    eb = np.stack([u, v + half], 1)
    return ea, eb, np.stack([u, v], 1), rng.uniform(20, 80, m), rng.uniform(-0.5, 0.5, m)


def test_the_kernels_and_the_numpy_agree(monkeypatch):
    """The two implementations of the same formulas on random bands (straight and curved,
    narrow and wide, partly outside the image, 1-5 sub-columns, with and without values):
    the windows to 1e-9 px^2, the assembled coverage and integrals to float32 round-off."""
    rng = np.random.default_rng(1)
    checked = 0
    for _ in range(300):
        width, height = int(rng.integers(20, 400)), int(rng.integers(5, 300))
        ea, eb, centre, values, iso = _random_band(rng, width)
        ns = int(rng.integers(1, 6))
        with_values = bool(rng.integers(0, 2))
        args = (ea, eb, width, height, ns) + ((centre, values, iso) if with_values else (None, None, None))
        monkeypatch.setattr(coverage_module, "COMPILED", True)
        a = _column_windows(*args)
        ca = None if a is None else a.coverage()
        monkeypatch.setattr(coverage_module, "COMPILED", False)
        b = _column_windows(*args)
        cb = None if b is None else b.coverage()
        assert (a is None) == (b is None)
        if a is None:
            continue
        assert (a.col0, a.k, a.separate) == (b.col0, b.k, b.separate)
        np.testing.assert_array_equal(a.lo, b.lo)
        for x, y in ((a.wsum, b.wsum), (a.area_w, b.area_w), (a.above_w, b.above_w), (a.base, b.base),
                     (a.grad, b.grad)):
            if x is None:
                assert y is None
            else:
                np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-9)
        assert (ca is None) == (cb is None)
        if ca is not None:
            assert (ca.row0, ca.col0) == (cb.row0, cb.col0)
            np.testing.assert_allclose(ca.cov, cb.cov, rtol=0, atol=2e-6)
            if with_values:
                np.testing.assert_allclose(ca.weighted, cb.weighted, rtol=2e-6, atol=2e-4)
            checked += 1
    assert checked > 100


@IMPLEMENTATIONS
def test_a_band_too_tall_is_refused_by_name(compiled):
    ea = np.array([[0.0, -40000.0], [10.0, 40000.0]])
    eb = ea + np.array([0.0, 2.0])
    with pytest.raises(ValueError, match="the band spans .* rows; at most 32766"):
        _column_windows(ea, eb, 20, 20, 1, None, None)


@IMPLEMENTATIONS
def test_column_windows_assemble_to_band_coverage(compiled):
    rng = np.random.default_rng(4)
    for _ in range(20):
        ea, eb, _, _, _ = _random_band(rng, 150)
        win = column_windows(ea, eb, (120, 150))
        ref = band_coverage(ea, eb, (120, 150))
        if ref is None:
            continue
        np.testing.assert_array_equal(_full(win.coverage(), (120, 150)), _full(ref, (120, 150)))


def test_warm_up_compiles_what_the_rig_renders_with():
    """After the warm-ups (which a rendering SimRig calls when built) the frames of the
    default scene, a lit mask and motion included, need no further compilation: a first
    compile in the loop's first tick would look like a stalled loop to the watchdog."""
    from sim import coverage_kernels, visible_kernels
    from sim.devices import SimRig
    from sim.scene import scene_from_mapping

    assert coverage_kernels.warm_up() >= 0.0 and visible_kernels.warm_up("uint8") >= 0.0
    dispatchers = (coverage_kernels.column_windows_kernel, coverage_kernels.assemble_kernel,
                   visible_kernels.render_blocks_kernel)
    compiled = [len(k.signatures) for k in dispatchers]
    rig = SimRig(scene_from_mapping({}, "warm-up"))
    rig.clock.sleep_until(0.3)
    image = np.zeros((1080, 1920), np.uint8)
    image[400:700, 300:1600] = 255
    rig.projector.show(image, 0.1)
    for k in range(1, 6):
        rig.clock.sleep_until(0.3 + k / 9.0)
        assert rig.visible.latest(0.2).image.shape == (1080, 1920)
        assert rig.thermal.latest(0.2).temp_c.shape == (120, 160)
    assert [len(k.signatures) for k in dispatchers] == compiled


# -- the centreline -----------------------------------------------------------------------------


def test_the_centreline_is_scipys_not_a_knot_spline():
    """sim.centreline's spline (a banded solve for the knot derivatives, labctl.hermite for
    the values) against scipy.interpolate.CubicSpline, to 1e-12 mm."""
    from scipy.interpolate import CubicSpline

    from sim.centreline import refine_centreline

    rng = np.random.default_rng(9)
    for n in (4, 5, 17, 201):
        for factor in (1, 2, 7):
            s = np.linspace(-0.5, 0.5, n)
            p = np.stack([40 * (s + 0.5), 3 * np.cos(np.pi * s) ** 2 + rng.normal(0, 0.01, n)], 1)
            line = refine_centreline(p, factor)
            ref = CubicSpline(np.arange(n), p, bc_type="not-a-knot")
            np.testing.assert_allclose(line.index, np.linspace(0, n - 1, (n - 1) * factor + 1), atol=1e-12)
            np.testing.assert_allclose(line.points_mm, ref(line.index), rtol=0, atol=1e-12)
            np.testing.assert_allclose(line.tangent_mm, ref(line.index, 1), rtol=0, atol=1e-11)


def test_band_edges_lie_half_a_width_along_the_world_normal():
    """Each edge pixel maps back (the camera's inverse, distortion included) to the
    centreline point offset by +-half_width along the unit normal, to 1e-9 mm; the centre
    is the centreline's own image."""
    from sim.centreline import band_edges_px, refine_centreline
    from sim.optics import default_rig_optics

    rig = default_rig_optics()
    s = np.linspace(-0.5, 0.5, 41)
    p = np.stack([rig.span_mm * (s + 0.5), 2.5 * np.cos(np.pi * s) ** 2], 1)
    line = refine_centreline(p, 3, (1.0, 1.0))
    t = line.tangent_mm / np.linalg.norm(line.tangent_mm, axis=1, keepdims=True)
    normal = np.stack([-t[:, 1], t[:, 0]], 1)
    for cam in (rig.visible, rig.thermal, rig.projector):
        centre, left, right = band_edges_px(cam, line, 0.3)
        np.testing.assert_allclose(cam.pixel_to_world(centre), line.points_mm, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cam.pixel_to_world(left), line.points_mm + 0.3 * normal, rtol=0, atol=1e-9)
        np.testing.assert_allclose(cam.pixel_to_world(right), line.points_mm - 0.3 * normal, rtol=0, atol=1e-9)
        none, left2, right2 = band_edges_px(cam, line, 0.3, centre=False)
        assert none is None and np.array_equal(left2, left) and np.array_equal(right2, right)


# -- the radiance tables ------------------------------------------------------------------------


@pytest.mark.parametrize("in_dtype", [np.float32, np.float64, np.int64])
@pytest.mark.parametrize("out_dtype", [np.float32, np.float64])
def test_radiance_lookups_are_linear_interpolation_in_the_tables(in_dtype, out_dtype):
    """band_radiance and temperature_from_radiance against np.interp on the same tables
    (clamped at their ends), to float64 round-off (float32 output: its rounding)."""
    from labctl.perception.thermal import radiance_table
    from sim.render_thermal import _inverse_table, band_radiance, temperature_from_radiance

    rng = np.random.default_rng(11)
    t_grid, l_tab = radiance_table((8.0, 14.0))
    l0, inv_dl, t_tab, _ = _inverse_table((8.0, 14.0))
    l_grid = l0 + np.arange(t_tab.size) / inv_dl
    for shape in ((), (1,), (37,), (120, 160)):
        t = np.asarray(rng.uniform(-60.0, 600.0, shape)).astype(in_dtype)
        radiance = np.asarray(rng.uniform(l_tab[0] - 5.0, l_tab[-1] + 5.0, shape)).astype(in_dtype)
        got = band_radiance(t, dtype=out_dtype)
        assert got.shape == t.shape and got.dtype == out_dtype
        rtol = 1e-6 if out_dtype == np.float32 else 1e-12
        np.testing.assert_allclose(got, np.interp(t.astype(np.float64), t_grid, l_tab), rtol=rtol, atol=rtol)
        back = temperature_from_radiance(radiance, dtype=out_dtype)
        np.testing.assert_allclose(back, np.interp(radiance.astype(np.float64), l_grid, t_tab), rtol=rtol,
                                   atol=100 * rtol)
