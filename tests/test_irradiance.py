"""Projector light on the strip's heat cells and on the background."""

from __future__ import annotations

import math

import numpy as np
import pytest


from labctl.geometry import Homography, PlaneCamera
from labctl.mask import band_edges, draw_mask
from sim.background_light import StripShadow, background_irradiance
from sim.irradiance import StripSampler, sample_strip
from sim.projected_image import ProjectedImage, ProjectorLight, lit_box

FULL = 7500.0
PX_PER_MM = 47.0  # the rig's 48 px/mm, a little smaller so that a straight 40 mm strip fits
N = 200
LENGTH_MM = 40.0
DS_MM = LENGTH_MM / N  # 0.2 mm = 9.4 px
BAND_MM = 0.6  # 28.2 px
METHODS = ["boxes", "exact"]


def _rig(offset_u: float = 19.8, offset_v: float = 540.0) -> Homography:
    """World mm (y up) -> projector px: u = 47 x + offset_u, v = offset_v - 47 y."""
    return Homography(np.array([[PX_PER_MM, 0.0, offset_u], [0.0, -PX_PER_MM, offset_v], [0.0, 0.0, 1.0]]))


def _tilted_rig() -> Homography:
    """A rotated and keystoned projector (the strip's plane seen obliquely)."""
    c, s = math.cos(0.05), math.sin(0.05)
    k = 46.0
    return Homography(np.array([[k * c, k * s, 30.0], [k * s, -k * c, 560.0], [2e-5, 1e-5, 1.0]]))


def _straight(y_mm: float = 0.0):
    s = (np.arange(N) + 0.5) * DS_MM
    return np.column_stack([s, np.full(N, y_mm)]), np.tile([1.0, 0.0], (N, 1))


def _arch(amp_rad: float):
    """theta(S) = amp sin(2 pi S / L), flat at both clamps; centres integrated along the arc."""
    m = N * 64
    sf = (np.arange(m) + 0.5) * LENGTH_MM / m
    thf = amp_rad * np.sin(2 * np.pi * sf / LENGTH_MM)
    xf = np.cumsum(np.cos(thf)) * LENGTH_MM / m
    yf = np.cumsum(np.sin(thf)) * LENGTH_MM / m
    s = (np.arange(N) + 0.5) * DS_MM
    th = amp_rad * np.sin(2 * np.pi * s / LENGTH_MM)
    return np.column_stack([np.interp(s, sf, xf), np.interp(s, sf, yf)]), np.column_stack([np.cos(th), np.sin(th)])


def _placed(geometry: str):
    """Centres and tangents of a strip shape placed inside the projector image."""
    if geometry == "straight":
        return _straight(5.0)
    if geometry == "arch":  # the default rig's arch: max tangent angle ~0.22 rad, 2.8 mm high
        c, t = _arch(0.22)
        return c + [0.0, 2.0], t
    c, t = _arch(0.8)  # a steep arch, ~10 mm high
    return c + [0.0, -5.0], t


def _clip(poly: list[tuple[float, float]], axis: int, bound: float, keep_above: bool) -> list[tuple[float, float]]:
    out = []
    for k in range(len(poly)):
        p, q = poly[k], poly[(k + 1) % len(poly)]
        pin = (p[axis] >= bound) if keep_above else (p[axis] <= bound)
        qin = (q[axis] >= bound) if keep_above else (q[axis] <= bound)
        if pin:
            out.append(p)
        if pin != qin:
            t = (bound - p[axis]) / (q[axis] - p[axis])
            out.append((p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])))
    return out


def _polygon_area(poly) -> float:
    return 0.5 * abs(sum(poly[k][0] * poly[(k + 1) % len(poly)][1] - poly[(k + 1) % len(poly)][0] * poly[k][1]
                         for k in range(len(poly))))


def _exact_reference(image: np.ndarray, rig: Homography, centres: np.ndarray, cells) -> np.ndarray:
    """Independent exact reference: each cell's quad (same footprint construction) clipped
    against every pixel square (Sutherland-Hodgman), area-weighted mean irradiance."""
    plus, minus = band_edges(centres, 0.5 * BAND_MM)
    out = []
    for i in cells:
        quad = rig.apply(np.array([minus[i], minus[i + 1], plus[i + 1], plus[i]]))
        poly = [tuple(p) for p in quad]
        total = 0.0
        for r in range(int(np.floor(quad[:, 1].min() + 0.5)), int(np.floor(quad[:, 1].max() + 0.5)) + 1):
            band = _clip(_clip(poly, 1, r - 0.5, True), 1, r + 0.5, False)
            if len(band) < 3:
                continue
            us = [p[0] for p in band]
            for c in range(int(np.floor(min(us) + 0.5)), int(np.floor(max(us) + 0.5)) + 1):
                if not (0 <= r < image.shape[0] and 0 <= c < image.shape[1]) or image[r, c] == 0:
                    continue
                piece = _clip(_clip(band, 0, c - 0.5, True), 0, c + 0.5, False)
                if len(piece) >= 3:
                    total += _polygon_area(piece) * float(image[r, c])
        out.append(total / _polygon_area(poly) / 255.0 * FULL)
    return np.array(out)


# -- the exact method is exact ---------------------------------------------------------------------
@pytest.mark.parametrize("geometry", ["straight", "arch", "steep arch"])
def test_exact_method_matches_polygon_clipping(geometry):
    rng = np.random.default_rng(11)
    image = (rng.random((1080, 1920)) * 256).astype(np.uint8)
    image[rng.random((1080, 1920)) < 0.3] = 0
    centres, _ = _placed(geometry)
    rig = _tilted_rig()
    got = sample_strip(ProjectedImage(image), rig, centres, BAND_MM, method="exact").irradiance_w_m2
    cells = [0, 37, 100, 163, 199]
    ref = _exact_reference(image, rig, centres, cells)
    np.testing.assert_allclose(got[cells], ref, rtol=1e-10, atol=1e-10 * FULL)


# -- uniform light ---------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("geometry", ["straight", "arch", "steep arch"])
@pytest.mark.parametrize("rig", [_rig, _tilted_rig], ids=["aligned", "keystoned"])
def test_uniform_light_is_exact_for_any_tilt(geometry, rig, method):
    centres, _ = _placed(geometry)
    for image, expected in [(np.full((1080, 1920), 255, np.uint8), FULL),
                            (np.full((1080, 1920), 200, np.uint8), FULL * 200 / 255),
                            (np.ones((1080, 1920), bool), FULL)]:
        got = sample_strip(ProjectedImage(image), rig(), centres, BAND_MM, method=method)
        np.testing.assert_allclose(got.irradiance_w_m2, expected, rtol=1e-10)
        np.testing.assert_allclose(got.power_w, expected * got.footprint_area_mm2 * 1e-6, rtol=1e-10)
        # The footprints tile the band: each ~ cell length x band width.
        np.testing.assert_allclose(got.footprint_area_mm2, DS_MM * BAND_MM, rtol=2e-3)


def test_gamma_map_and_configurable_full_power():
    light = ProjectorLight(full_power_w_m2=5000.0, gamma=2.2)
    image = np.full((1080, 1920), 128, np.uint8)
    centres, _ = _arch(0.3)
    got = sample_strip(ProjectedImage(image, light), _rig(), centres + [0, 3], BAND_MM)
    np.testing.assert_allclose(got.irradiance_w_m2, 5000.0 * (128 / 255) ** 2.2, rtol=1e-11)
    assert light.irradiance_w_m2(255) == 5000.0


@pytest.mark.parametrize("method", METHODS)
def test_light_outside_the_projector_image_is_zero(method):
    centres, _ = _straight(0.0)
    rig = _rig(offset_v=1079.5)  # the centreline sits on the image's bottom edge
    got = sample_strip(ProjectedImage(np.full((1080, 1920), 255, np.uint8)), rig, centres, BAND_MM, method=method)
    np.testing.assert_allclose(got.irradiance_w_m2, 0.5 * FULL, rtol=1e-11)


# -- partial coverage --------------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_mask_edge_half_way_across_a_cell_gives_half_the_power(method):
    centres, _ = _straight(5.0)
    rig = _rig()  # cell 100's centre, x = 20.1 mm, lands on the pixel boundary u = 964.5
    assert rig.apply(centres[100])[0] == pytest.approx(964.5, abs=1e-12)
    image = np.zeros((1080, 1920), np.uint8)
    image[:, :965] = 255
    got = sample_strip(ProjectedImage(image), rig, centres, BAND_MM, method=method).irradiance_w_m2
    # Exact up to round-off of the summed-area table (sums ~1e8, so ~1e-12 relative).
    assert got[100] == pytest.approx(0.5 * FULL, abs=1e-11 * FULL)
    np.testing.assert_allclose(got[:100], FULL, rtol=1e-11)
    np.testing.assert_allclose(got[101:], 0.0, atol=1e-11 * FULL)


@pytest.mark.parametrize("method", METHODS)
def test_partial_coverage_is_linear_in_the_edge_position(method):
    """An edge at every pixel boundary across cell 100 (9.4 px long) gives exactly the covered
    fraction of its length, and the same holds across the band (28.2 px wide)."""
    centres, _ = _straight(5.0)
    rig = _rig()
    u_start = 964.5 - 4.7
    for j in range(958, 972):
        image = np.zeros((1080, 1920), np.uint8)
        image[:, :j] = 255  # lit up to u = j - 1/2
        got = sample_strip(ProjectedImage(image), rig, centres, BAND_MM, method=method).irradiance_w_m2[100]
        assert got == pytest.approx(np.clip((j - 0.5 - u_start) / 9.4, 0.0, 1.0) * FULL, abs=1e-8)
    v_centre = rig.apply(centres[100])[1]  # 305.0: the band spans v in [290.9, 319.1]
    for i in range(288, 322):
        image = np.zeros((1080, 1920), np.uint8)
        image[:i] = 255  # lit above v = i - 1/2
        got = sample_strip(ProjectedImage(image), rig, centres, BAND_MM, method=method).irradiance_w_m2[100]
        assert got == pytest.approx(np.clip((i - 0.5 - (v_centre - 14.1)) / 28.2, 0.0, 1.0) * FULL, abs=1e-8)


def test_tilted_cells_half_covered_by_a_perpendicular_edge():
    """On a steep arch (tangent angles up to 0.8 rad) light only the pixels whose centres lie
    behind the line through a cell's centre, perpendicular to the strip. The exact method
    gives half the power up to the pixelation of that line (< 2%); the boxes agree with it
    to 1% of full power (a tilted tile's box differs from the tile only at its corners, and a
    straight edge through its centre halves both)."""
    centres, tangents = _placed("steep arch")
    rig = _rig()
    vv, uu = np.mgrid[0:1080, 0:1920]
    for i in (20, 40, 60, 100, 150):
        c_px = rig.apply(centres[i])
        t_px = rig.jacobian(centres[i]) @ tangents[i]
        behind = (uu - c_px[0]) * t_px[0] + (vv - c_px[1]) * t_px[1] < 0
        proj = ProjectedImage(np.where(behind, 255, 0).astype(np.uint8))
        exact = sample_strip(proj, rig, centres, BAND_MM, method="exact").irradiance_w_m2[i]
        boxes = sample_strip(proj, rig, centres, BAND_MM).irradiance_w_m2[i]
        assert exact == pytest.approx(0.5 * FULL, abs=0.02 * FULL)
        assert boxes == pytest.approx(exact, abs=0.01 * FULL)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("geometry, tol", [("straight", 0.054), ("arch", 0.06), ("steep arch", 0.08)])
def test_mask_drawn_along_the_strip_lights_exactly_the_intended_cells(geometry, tol, method):
    """The controller's mask (labctl.mask.draw_mask, pixel-centre rule) over cells 60..139,
    0.3 mm wider than the strip on each side: every cell inside the run gets full power,
    every cell more than one cell away gets none; the two cells at each end of the run are
    off by at most the rasterisation of the run's end (half a pixel of the 9.4 px cell =
    5.3%) plus, for the boxes on a tilted strip, the corners of the tile boxes."""
    centres, _ = _placed(geometry)
    rig = _rig()
    on = np.zeros(N, bool)
    on[60:140] = True
    image = np.zeros((1080, 1920), np.uint8)
    draw_mask(on, centres, 0.5 * BAND_MM + 0.3, rig.apply, image)
    got = sample_strip(ProjectedImage(image), rig, centres, BAND_MM, method=method).irradiance_w_m2 / FULL
    np.testing.assert_allclose(got[61:139], 1.0, atol=1e-9)
    np.testing.assert_allclose(got[:59], 0.0, atol=1e-9)
    np.testing.assert_allclose(got[141:], 0.0, atol=1e-9)
    end_tol = 0.054 if method == "exact" else tol
    assert got[60] >= 1.0 - end_tol and got[139] >= 1.0 - end_tol
    assert got[59] <= end_tol and got[140] <= end_tol
    assert got.sum() == pytest.approx(80.0, abs=2 * end_tol)


@pytest.mark.parametrize("geometry, tol", [("straight", 0.005), ("arch", 0.025), ("steep arch", 0.06)])
def test_boxes_against_exact_on_arbitrary_light(geometry, tol):
    """Random 8 x 8 px blocks through the keystoned mapping: the boxes' worst cell, as a
    fraction of full power (bench/heat.py tabulates this against the tile settings)."""
    rng = np.random.default_rng(5)
    proj = ProjectedImage(np.kron(rng.random((135, 240)) < 0.5, np.ones((8, 8), bool)))
    centres, _ = _placed(geometry)
    rig = _tilted_rig()
    exact = sample_strip(proj, rig, centres, BAND_MM, method="exact").irradiance_w_m2
    boxes = sample_strip(proj, rig, centres, BAND_MM)
    assert boxes.tiles == (1, 3)  # square tiles at N = 200
    assert np.max(np.abs(boxes.irradiance_w_m2 - exact)) <= tol * FULL
    finer = sample_strip(proj, rig, centres, BAND_MM, tiles_along=4).irradiance_w_m2
    assert np.max(np.abs(finer - exact)) <= max(0.35 * tol, 0.002) * FULL  # finer tiles converge


def test_mapping_types_agree():
    rng = np.random.default_rng(2)
    proj = ProjectedImage((rng.random((1080, 1920)) * 255).astype(np.uint8))
    centres, _ = _placed("arch")
    rig = _tilted_rig()
    for method in METHODS:
        a = sample_strip(proj, rig, centres, BAND_MM, method=method).irradiance_w_m2
        b = sample_strip(proj, rig.matrix, centres, BAND_MM, method=method).irradiance_w_m2
        c = sample_strip(proj, PlaneCamera(rig, 1920, 1080), centres, BAND_MM, method=method).irradiance_w_m2
        np.testing.assert_allclose(b, a, rtol=1e-10)
        np.testing.assert_allclose(c, a, rtol=1e-10)


# -- background ------------------------------------------------------------------------------------------
def _budget(proj: ProjectedImage, strip, bg):
    """(image, strip, background) light in W for the 47 px/mm rig."""
    px_mm2 = 1e-6 / PX_PER_MM ** 2
    total = float(proj.sat[-1, -1]) * proj.w_m2_per_unit * px_mm2
    on_bg = float(bg.irradiance_w_m2.sum()) * 24 * 24 * px_mm2
    return total, float(strip.power_w.sum()), on_bg


def test_background_gets_the_light_that_misses_the_strip():
    centres, _ = _placed("arch")
    rig = _rig()
    image = np.zeros((1080, 1920), np.uint8)
    on = np.zeros(N, bool)
    on[30:170] = True
    draw_mask(on, centres, 0.5 * BAND_MM + 0.5, rig.apply, image)  # 0.5 mm of margin each side
    proj = ProjectedImage(image)
    strip = sample_strip(proj, rig, centres, BAND_MM, method="exact")
    bg = background_irradiance(proj, rig, centres, BAND_MM)
    assert bg.irradiance_w_m2.shape == (45, 80)
    assert np.all(bg.irradiance_w_m2 >= 0.0)
    assert np.all((bg.intercepted_fraction >= 0.0) & (bg.intercepted_fraction <= 1.0))
    total, on_strip, on_background = _budget(proj, strip, bg)
    # Light is conserved up to the pixel-centre rasterisation of the shadow's two long edges:
    # at most half a pixel each along the strip, 2 x 0.5 / 28.2 = 3.5% of the strip's light.
    assert on_strip + on_background == pytest.approx(total, abs=0.035 * on_strip)
    # Margins only: about 2 x 0.5 mm / (0.6 + 2 x 0.5 mm) of the lit area.
    assert on_background / total == pytest.approx(1.0 / 1.6, abs=0.02)
    far = np.array([[5.0, 15.0], [35.0, -8.0], [20.0, 9.0]])
    np.testing.assert_array_equal(bg.at_world(far), 0.0)  # nothing lands where the mask is dark
    assert bg.intercepted_fraction.max() > 0.3


def test_background_of_full_light_is_full_away_from_the_strip():
    centres, _ = _placed("arch")
    rig = _rig()
    proj = ProjectedImage(np.full((1080, 1920), 255, np.uint8))
    bg = background_irradiance(proj, rig, centres, BAND_MM)
    far = np.array([[5.0, 10.0], [35.0, -8.0], [20.0, -3.0]])
    np.testing.assert_allclose(bg.at_world(far), FULL, rtol=1e-12)
    assert np.all(bg.at_world(np.array([[-5.0, 0.0], [20.0, 30.0]])) == 0.0)  # outside the image
    assert np.all(bg.at_world(centres[60:140]) < 0.8 * FULL)  # the shadow behind the strip
    strip = sample_strip(proj, rig, centres, BAND_MM)
    total, on_strip, on_background = _budget(proj, strip, bg)
    assert on_strip + on_background == pytest.approx(total, abs=0.035 * on_strip)


# -- errors -----------------------------------------------------------------------------------------------
def test_bad_inputs_are_rejected():
    centres, _ = _straight(0.0)
    with pytest.raises(ValueError, match="shape"):
        ProjectedImage(np.zeros((1080, 1919), np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        ProjectedImage(np.zeros((1080, 1920), np.float32))
    proj = ProjectedImage(np.zeros((1080, 1920), bool))
    with pytest.raises(ValueError, match="tiles_across"):
        sample_strip(proj, _rig(), centres, BAND_MM, tiles_across=0)
    with pytest.raises(ValueError, match="method"):
        sample_strip(proj, _rig(), centres, BAND_MM, method="points")
    with pytest.raises(ValueError, match="centres_mm"):
        sample_strip(proj, _rig(), centres[:1], BAND_MM)
    with pytest.raises(ValueError, match="distinct"):
        sample_strip(proj, _rig(), np.zeros((5, 2)), BAND_MM)
    with pytest.raises(ValueError, match="band_width_mm"):
        sample_strip(proj, _rig(), centres, 0.0)
    with pytest.raises(ValueError, match="block_px"):
        background_irradiance(proj, _rig(), centres, BAND_MM, block_px=0)
    with pytest.raises(ValueError, match="gamma"):
        ProjectorLight(gamma=0.0)


# -- the fast paths give the straightforward results -------------------------------------------------


def _box_integrals_by_overlap(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """(m,) integrals of a pixel-constant image values (H, W) over the boxes edges (4, m) =
    (u0, u1, v0, v1) in pixel coordinates (pixel (i, j) covers [j - 1/2, j + 1/2] x
    [i - 1/2, i + 1/2], dark outside the image): each pixel a box touches, times the area of
    their overlap. Independent of the summed-area tables the package integrates on."""
    h, w = values.shape
    out = np.zeros(edges.shape[1])
    for k, (u0, u1, v0, v1) in enumerate(edges.T):
        j0, j1 = max(0, int(np.floor(u0 + 0.5))), min(w, int(np.ceil(u1 + 0.5)))
        i0, i1 = max(0, int(np.floor(v0 + 0.5))), min(h, int(np.ceil(v1 + 0.5)))
        if j1 <= j0 or i1 <= i0:
            continue
        cols, rows = np.arange(j0, j1), np.arange(i0, i1)
        across_u = np.clip(np.minimum(u1, cols + 0.5) - np.maximum(u0, cols - 0.5), 0.0, None)
        across_v = np.clip(np.minimum(v1, rows + 0.5) - np.maximum(v0, rows - 0.5), 0.0, None)
        out[k] = across_v @ values[i0:i1, j0:j1].astype(np.float64) @ across_u
    return out


def test_strip_sampler_on_the_lit_window_gives_the_exact_box_integrals():
    """The sampler integrates its boxes on the table of just the window where they meet the
    image's lit pixels (kept across images while it holds what they need): the exact
    integrals of the image over its boxes (pixel by pixel overlap), whatever the lit part --
    all of it, rectangles cutting through the footprint, a corner of it, pixels outside it, a
    strip partly off the image -- and the same again after the window was made for other
    images. Tolerance: rtol 1e-11 (float64 table differences of up to ~4e8 units)."""
    rng = np.random.default_rng(11)
    centres, _ = _placed("steep")
    rig = _tilted_rig()
    sampler = StripSampler(rig, centres, BAND_MM)
    off = StripSampler(rig, centres + [-3.0, 0.0], BAND_MM)  # its left end off the image
    images = [np.full((1080, 1920), 255, np.uint8), (rng.random((1080, 1920)) * 255).astype(np.uint8)]
    for r0, r1, c0, c1 in ((0, 1080, 700, 1300), (300, 420, 0, 1920), (0, 340, 0, 200), (900, 1080, 1500, 1920),
                           (500, 501, 950, 951), (0, 1080, 0, 3)):
        img = np.zeros((1080, 1920), np.uint8)
        img[r0:r1, c0:c1] = rng.integers(1, 256, (r1 - r0, c1 - c0))
        images.append(img)
    gamma = ProjectorLight(gamma=2.2)
    refs = {}
    for pass_ in range(2):
        for i, img in list(enumerate(images))[::1 if pass_ == 0 else -1]:
            for light in (ProjectorLight(), gamma):
                proj = ProjectedImage(img, light)
                for smp in (sampler, off):
                    got = smp(proj).irradiance_w_m2
                    key = (i, light.gamma, id(smp))
                    if key not in refs:
                        boxes = _box_integrals_by_overlap(proj.values, smp._sat_edges - 0.5)
                        refs[key] = smp._cell_sums(boxes) * proj.w_m2_per_unit / smp._area_px
                    np.testing.assert_allclose(got, refs[key], rtol=1e-11, atol=1e-9 * FULL)
    # a dark image, and light only where no box is
    assert not sampler(ProjectedImage(np.zeros((1080, 1920), np.uint8))).irradiance_w_m2.any()
    img = np.zeros((1080, 1920), np.uint8)
    img[1070:, 1900:] = 255
    assert not sampler(ProjectedImage(img)).irradiance_w_m2.any()


def test_projected_image_sums_and_lit_box():
    img = np.zeros((1080, 1920), np.uint8)
    img[300:420, 500:1400] = 77
    img[1079, 3] = 1
    proj = ProjectedImage(img)
    assert proj.total == 77.0 * 120 * 900 + 1.0 and not proj.dark
    assert proj.lit_box == (300, 1080, 3, 1400)
    assert proj.mean_irradiance_w_m2 == pytest.approx(proj.total * FULL / 255.0 / (1920 * 1080))
    assert float(proj.sat[-1, -1]) == proj.total
    assert ProjectedImage(np.zeros((1080, 1920), bool)).dark
    assert lit_box(np.zeros((1080, 1920), np.uint8)) == (0, 0, 0, 0)
    # a writable image is not remembered: writing to it and asking again gives the new box
    buf = np.zeros((1080, 1920), np.uint8)
    buf[10, 20] = 5
    assert lit_box(buf) == (10, 11, 20, 21)
    buf[900, 1000] = 5
    assert lit_box(buf) == (10, 901, 20, 1001)
    gamma = ProjectedImage(img, ProjectorLight(gamma=2.2))
    assert gamma.lit_box == proj.lit_box and gamma.total == pytest.approx(float(gamma.values.sum()))
    # rows tested 8 pixels a word when they can be, pixel by pixel otherwise: the same boxes
    odd = np.zeros((50, 61), np.uint8)
    odd[7, 60] = 3
    assert lit_box(odd) == (7, 8, 60, 61) and lit_box(img[:, 2:]) == (300, 1080, 1, 1398)
    assert lit_box(img.astype(bool)) == proj.lit_box and lit_box(img.astype(np.float32)) == proj.lit_box


def test_strip_sampler_and_shadow_reuse_give_the_same_light():
    centres, _ = _placed("arch")
    rig = _tilted_rig()
    sampler = StripSampler(rig, centres, BAND_MM)
    shadow = StripShadow(rig, centres, BAND_MM, 1920, 1080)
    for level, cols in ((255, slice(300, 1500)), (90, slice(0, 1920)), (200, slice(900, 950))):
        img = np.zeros((1080, 1920), np.uint8)
        img[:, cols] = level
        proj = ProjectedImage(img)
        a = sampler(proj)
        b = sample_strip(proj, rig, centres, BAND_MM)
        np.testing.assert_array_equal(a.irradiance_w_m2, b.irradiance_w_m2)
        with_shadow = background_irradiance(proj, rig, centres, BAND_MM, shadow=shadow)
        fresh = background_irradiance(proj, rig, centres, BAND_MM)
        np.testing.assert_array_equal(with_shadow.irradiance_w_m2, fresh.irradiance_w_m2)
        np.testing.assert_array_equal(with_shadow.intercepted_fraction, fresh.intercepted_fraction)
    # the shadow is the controller's footprint of all cells, rasterised once
    full = np.zeros((1080, 1920), np.uint8)
    draw_mask(np.ones(N, bool), centres, 0.5 * BAND_MM, lambda p: rig.apply(p), full)
    r0, r1, c0, c1 = shadow.box
    assert np.array_equal(shadow.over(0, 1080, 0, 1920), full) and full[r0:r1, c0:c1].sum() == full.sum()


def test_background_blocks_equal_the_image_less_its_shadow_summed_per_block():
    """The background map from the lit blocks' summed-area table less the shadow's row runs
    equals the direct construction -- the shadow's pixels (StripShadow.over) cut out of the
    image, then every block summed -- exactly for 8-bit images (integer sums; the final scaling
    to W/m^2 to an ulp) and to round-off
    for gamma-mapped ones, with blocks cut by the image's edge (25 px blocks), light on only
    part of the shadow, and light everywhere."""
    rng = np.random.default_rng(9)
    centres, _ = _placed("steep")
    rig = _tilted_rig()
    shadow = StripShadow(rig, centres, BAND_MM, 1920, 1080)
    images = [np.full((1080, 1920), 255, np.uint8), (rng.random((1080, 1920)) * 255).astype(np.uint8)]
    for r0, r1, c0, c1 in ((0, 1080, 700, 1300), (300, 420, 0, 1920), (0, 340, 0, 200), (1000, 1080, 1700, 1920)):
        img = np.zeros((1080, 1920), np.uint8)
        img[r0:r1, c0:c1] = rng.integers(1, 256, (r1 - r0, c1 - c0))
        images.append(img)
    cut = shadow.over(0, 1080, 0, 1920) != 0
    assert cut.any() and shadow.pieces(24, 1920)[0].size > cut.shape[0] // 4
    for img in images:
        for light, block in ((ProjectorLight(), 24), (ProjectorLight(), 25), (ProjectorLight(gamma=2.2), 24)):
            proj = ProjectedImage(img, light)
            got = background_irradiance(proj, rig, centres, BAND_MM, block_px=block, shadow=shadow)
            values = np.where(cut, 0.0, proj.values.astype(np.float64))
            nby, nbx = -(-1080 // block), -(-1920 // block)
            pad = np.zeros((nby * block, nbx * block))
            pad[:1080, :1920] = values
            sums = pad.reshape(nby, block, nbx, block).sum(axis=(1, 3))
            area = np.zeros((nby * block, nbx * block))
            area[:1080, :1920] = 1.0
            area = area.reshape(nby, block, nbx, block).sum(axis=(1, 3))
            ref = sums * proj.w_m2_per_unit / area
            if proj.values.dtype == np.uint8:  # exact sums; the scaling to W/m^2 rounds alike to an ulp
                np.testing.assert_allclose(got.irradiance_w_m2, ref, rtol=4e-16, atol=0)
            else:
                np.testing.assert_allclose(got.irradiance_w_m2, ref, rtol=1e-12, atol=1e-9 * FULL)
            assert np.all(got.irradiance_w_m2 >= 0.0)


def test_block_sampler_is_bilinear_between_block_centres():
    rng = np.random.default_rng(5)
    img = (rng.random((1080, 1920)) * 255).astype(np.uint8)
    centres, _ = _placed("straight")
    bg = background_irradiance(ProjectedImage(img), _rig(), centres, BAND_MM)
    pts = np.stack([rng.uniform(-5, 1925, 400), rng.uniform(-5, 1085, 400)], axis=-1)
    got = bg.at_pixels(pts)
    # reference: bilinear on the block-centre grid (the last blocks' centres at their pixels' middle)
    g = bg.irradiance_w_m2
    nby, nbx = g.shape
    cx = (np.arange(nbx) + 0.5) * 24 - 0.5
    cy = (np.arange(nby) + 0.5) * 24 - 0.5
    cx[-1], cy[-1] = 0.5 * ((nbx - 1) * 24 + 1920) - 0.5, 0.5 * ((nby - 1) * 24 + 1080) - 0.5
    for (u, v), val in zip(pts, got):
        if not (-0.5 <= u <= 1919.5 and -0.5 <= v <= 1079.5):
            assert val == 0.0
            continue
        fu, fv = np.interp(u, cx, np.arange(nbx)), np.interp(v, cy, np.arange(nby))
        i, j = min(int(fv), nby - 2), min(int(fu), nbx - 2)
        a, b = fu - j, fv - i
        ref = ((1 - a) * (1 - b) * g[i, j] + a * (1 - b) * g[i, j + 1]
               + (1 - a) * b * g[i + 1, j] + a * b * g[i + 1, j + 1])
        assert val == pytest.approx(ref, rel=1e-12, abs=1e-9)


def _lit_box_reference(img: np.ndarray) -> tuple[int, int, int, int]:
    """The smallest box of the non-zero pixels, from np.nonzero (the definition)."""
    rows, cols = np.nonzero(img)
    if rows.size == 0:
        return (0, 0, 0, 0)
    return (int(rows.min()), int(rows.max()) + 1, int(cols.min()), int(cols.max()) + 1)


def test_lit_box_agrees_with_the_definition():
    """Widths a multiple of 8 (the 8-pixel words) and others, views:
    single pixels at every byte position of a word, boxes touching the edges, dark and full
    images, scattered pixels, bool and uint8, read-only and writeable."""
    rng = np.random.default_rng(11)
    for trial in range(600):
        h = int(rng.integers(1, 40))
        w = int(rng.choice([8, 16, 24, 64, 1920, 9, 13, 31]))
        img = np.zeros((h, w), np.uint8)
        kind = trial % 5
        if kind == 1:
            img[int(rng.integers(h)), int(rng.integers(w))] = int(rng.integers(1, 256))
        elif kind == 2:
            img[rng.random((h, w)) < 0.05] = 1
        elif kind == 3:
            img[:] = 255
        elif kind == 4:
            r0, c0 = int(rng.integers(h)), int(rng.integers(w))
            img[r0 : r0 + int(rng.integers(1, h + 1)), c0 : c0 + int(rng.integers(1, w + 1))] = 7
        for view in (img, img.astype(bool), img[:, 1:] if w > 1 else img):
            expected = _lit_box_reference(view)
            assert lit_box(view) == expected
            ro = view.copy()
            ro.setflags(write=False)
            assert lit_box(ro) == expected and lit_box(ro) == expected  # (the second from the cache)


def test_block_sampler_rectangles_are_the_whole_grids_values():
    """BlockSampler.sample_rect on any rectangle of a camera-like grid (points beyond the
    image too) gives the whole grid's interpolation there, for random maps with zeros and
    signed values, rectangles at the grid's edges and single points (the bilinear values
    themselves: test_block_sampler_is_bilinear_between_block_centres)."""
    from sim.background_light import BackgroundIrradiance, BlockSampler

    rng = np.random.default_rng(21)
    hh, ww = 120, 160
    gu, gv = np.meshgrid(np.arange(ww, dtype=np.float64), np.arange(hh, dtype=np.float64))
    pts = np.stack([gu * 12.3 - 40.0 + 0.01 * gv, gv * 9.4 - 20.0], axis=-1)  # some beyond the image
    for block in (24, 25):
        sampler = BlockSampler(pts, block, 1920, 1080)
        for trial in range(40):
            bmap = rng.normal(size=sampler.blocks) * (rng.random(sampler.blocks) < 0.6)
            r0, c0 = int(rng.integers(0, hh)), int(rng.integers(0, ww))
            r1, c1 = int(rng.integers(r0 + 1, hh + 1)), int(rng.integers(c0 + 1, ww + 1))
            if trial == 0:
                r0, r1, c0, c1 = 0, hh, 0, ww
            whole = sampler(BackgroundIrradiance(bmap, block, 1920, 1080, None, None))
            assert whole.shape == (hh, ww)
            np.testing.assert_allclose(sampler.sample_rect(bmap, r0, r1, c0, c1), whole[r0:r1, c0:c1],
                                       rtol=0, atol=1e-12)
