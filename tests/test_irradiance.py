"""Projector light on the strip's heat cells and on the background."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labctl.geometry import Homography, PlaneCamera
from labctl.mask import draw_mask
from sim.irradiance import ProjectedImage, ProjectorLight, background_irradiance, sample_strip

FULL = 7500.0
PX_PER_MM = 47.0  # the rig's 48 px/mm, a little smaller so that a straight 40 mm strip fits
N = 200
LENGTH_MM = 40.0
DS_MM = LENGTH_MM / N  # 0.2 mm = 9.4 px
BAND_MM = 0.6  # 28.2 px


def _rig(offset_u: float = 19.8, offset_v: float = 540.0) -> Homography:
    """World mm (y up) -> projector px: u = 47 x + offset_u, v = offset_v - 47 y."""
    return Homography(np.array([[PX_PER_MM, 0.0, offset_u], [0.0, -PX_PER_MM, offset_v], [0.0, 0.0, 1.0]]))


def _tilted_rig() -> Homography:
    """A mildly rotated and keystoned projector (the strip's plane seen obliquely)."""
    c, s = math.cos(0.05), math.sin(0.05)
    k = 46.0
    m = np.array([[k * c, k * s, 30.0], [k * s, -k * c, 560.0], [2e-5, 1e-5, 1.0]])
    return Homography(m)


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


def _reference(image: np.ndarray, rig: Homography, centres, tangents, cells, k_along=64, k_across=192) -> np.ndarray:
    """Brute force: the footprint parallelogram supersampled at pixel lookups (midpoint rule)."""
    out = []
    for i in cells:
        a = (np.arange(k_along) + 0.5) / k_along - 0.5
        b = (np.arange(k_across) + 0.5) / k_across - 0.5
        aa, bb = np.meshgrid(a, b, indexing="ij")
        t = tangents[i] / np.linalg.norm(tangents[i])
        n = np.array([-t[1], t[0]])
        pts = centres[i] + aa[..., None] * DS_MM * t + bb[..., None] * BAND_MM * n
        px = rig.apply(pts.reshape(-1, 2))
        j = np.floor(px[:, 0] + 0.5).astype(int)
        r = np.floor(px[:, 1] + 0.5).astype(int)
        ok = (j >= 0) & (j < image.shape[1]) & (r >= 0) & (r < image.shape[0])
        vals = np.zeros(j.size)
        vals[ok] = image[r[ok], j[ok]]
        out.append(vals.mean() / 255.0 * FULL)
    return np.array(out)


# -- uniform light -----------------------------------------------------------------------------
@pytest.mark.parametrize("geometry", ["straight", "arch", "steep arch"])
@pytest.mark.parametrize("rig", [_rig, _tilted_rig], ids=["aligned", "keystoned"])
def test_uniform_light_is_exact_for_any_tilt(geometry, rig):
    centres, tangents = _placed(geometry)
    for image, expected in [(np.full((1080, 1920), 255, np.uint8), FULL),
                            (np.full((1080, 1920), 200, np.uint8), FULL * 200 / 255),
                            (np.ones((1080, 1920), bool), FULL)]:
        got = sample_strip(ProjectedImage(image), rig(), centres, tangents, DS_MM, BAND_MM)
        np.testing.assert_allclose(got.irradiance_w_m2, expected, rtol=1e-11)
        np.testing.assert_allclose(got.power_w, expected * DS_MM * BAND_MM * 1e-6, rtol=1e-11)


def test_gamma_map_and_configurable_full_power():
    light = ProjectorLight(full_power_w_m2=5000.0, gamma=2.2)
    image = np.full((1080, 1920), 128, np.uint8)
    centres, tangents = _arch(0.3)
    got = sample_strip(ProjectedImage(image, light), _rig(), centres + [0, 3], tangents, DS_MM, BAND_MM)
    np.testing.assert_allclose(got.irradiance_w_m2, 5000.0 * (128 / 255) ** 2.2, rtol=1e-11)
    assert light.irradiance_w_m2(255) == 5000.0


def test_light_outside_the_projector_image_is_zero():
    centres, tangents = _straight(0.0)
    rig = _rig(offset_v=1079.5)  # the centreline sits on the image's bottom edge
    got = sample_strip(ProjectedImage(np.full((1080, 1920), 255, np.uint8)), rig, centres, tangents, DS_MM, BAND_MM)
    np.testing.assert_allclose(got.irradiance_w_m2, 0.5 * FULL, rtol=1e-11)


# -- partial coverage ----------------------------------------------------------------------------
def test_mask_edge_half_way_across_a_cell_gives_half_the_power():
    centres, tangents = _straight(5.0)
    rig = _rig()  # cell 100's centre, x = 20.1 mm, lands on the pixel boundary u = 964.5
    assert rig.apply(centres[100])[0] == pytest.approx(964.5, abs=1e-12)
    image = np.zeros((1080, 1920), np.uint8)
    image[:, :965] = 255
    got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
    # Exact up to round-off of the summed-area table (sums ~1e8, so ~1e-12 relative).
    assert got[100] == pytest.approx(0.5 * FULL, abs=1e-11 * FULL)
    np.testing.assert_allclose(got[:100], FULL, rtol=1e-11)
    np.testing.assert_allclose(got[101:], 0.0, atol=1e-11 * FULL)


def test_partial_coverage_is_linear_in_the_edge_position():
    """An edge at every pixel boundary across cell 100 (9.4 px long) gives exactly the covered
    fraction of its length, and the same holds across the band (28.2 px wide)."""
    centres, tangents = _straight(5.0)
    rig = _rig()
    u_start = 964.5 - 4.7
    for j in range(958, 972):
        image = np.zeros((1080, 1920), np.uint8)
        image[:, :j] = 255  # lit up to u = j - 1/2
        got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2[100]
        expected = np.clip((j - 0.5 - u_start) / 9.4, 0.0, 1.0) * FULL
        assert got == pytest.approx(expected, abs=1e-8)
    v_centre = rig.apply(centres[100])[1]  # 305.0: the band spans v in [290.9, 319.1]
    for i in range(288, 322):
        image = np.zeros((1080, 1920), np.uint8)
        image[:i] = 255  # lit above v = i - 1/2
        got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2[100]
        expected = np.clip((i - 0.5 - (v_centre - 14.1)) / 28.2, 0.0, 1.0) * FULL
        assert got == pytest.approx(expected, abs=1e-8)


def test_tilted_cells_half_covered_by_a_perpendicular_edge():
    """On a steep arch (tangent angles up to 0.8 rad) light only the pixels whose centres lie
    behind the line through a cell's centre, perpendicular to the strip. The cell gets half
    the power up to the pixelation of that line, and agrees with a brute-force integral of
    the footprint to 1% of full power (tile boxes of tilted cells differ from the tiles only
    at their corners)."""
    centres, tangents = _placed("steep arch")
    rig = _rig()
    vv, uu = np.mgrid[0:1080, 0:1920]
    for i in (20, 40, 60, 100, 150):
        c_px = rig.apply(centres[i])
        t_px = rig.jacobian(centres[i]) @ tangents[i]
        behind = (uu - c_px[0]) * t_px[0] + (vv - c_px[1]) * t_px[1] < 0
        image = np.where(behind, 255, 0).astype(np.uint8)
        got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
        ref = _reference(image, rig, centres, tangents, [i])[0]
        assert got[i] == pytest.approx(ref, abs=0.01 * FULL)
        assert got[i] == pytest.approx(0.5 * FULL, abs=0.02 * FULL)


@pytest.mark.parametrize("geometry, tol", [("straight", 0.054), ("arch", 0.06), ("steep arch", 0.08)])
def test_mask_drawn_along_the_strip_lights_exactly_the_intended_cells(geometry, tol):
    """The controller's mask (labctl.mask.draw_mask, pixel-centre rule) over cells 60..139,
    0.3 mm wider than the strip on each side: every cell inside the run gets full power,
    every cell more than one cell away gets none; the two cells at each end of the run are
    off by at most the rasterisation of the run's end (half a pixel of the 9.4 px cell = 5.3%)
    plus, on a tilted strip, the corners of the tile boxes."""
    centres, tangents = _placed(geometry)
    rig = _rig()
    on = np.zeros(N, bool)
    on[60:140] = True
    image = np.zeros((1080, 1920), np.uint8)
    draw_mask(on, centres, 0.5 * BAND_MM + 0.3, rig.apply, image)
    got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2 / FULL
    np.testing.assert_allclose(got[61:139], 1.0, atol=1e-9)
    np.testing.assert_allclose(got[:59], 0.0, atol=1e-9)
    np.testing.assert_allclose(got[141:], 0.0, atol=1e-9)
    assert got[60] >= 1.0 - tol and got[139] >= 1.0 - tol
    assert got[59] <= tol and got[140] <= tol
    assert got.sum() == pytest.approx(80.0, abs=2 * tol)


def test_arbitrary_mask_agrees_with_brute_force():
    """A random binary mask of 8 x 8 px blocks on the default arch through a keystoned mapping:
    every cell within 1.2% of full power of a supersampled integral of its exact footprint
    (the reference itself is good to ~0.2%: 0.1 px sample spacing)."""
    rng = np.random.default_rng(5)
    image = np.kron(rng.random((135, 240)) < 0.5, np.ones((8, 8), bool)).astype(np.uint8) * 255
    centres, tangents = _arch(0.22)
    centres = centres + [0.0, 2.0]
    rig = _tilted_rig()
    got = sample_strip(ProjectedImage(image), rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
    cells = np.arange(0, N, 7)
    ref = _reference(image, rig, centres, tangents, cells, k_along=96, k_across=288)
    assert np.max(np.abs(got[cells] - ref)) <= 0.012 * FULL


def test_mapping_types_agree():
    rng = np.random.default_rng(2)
    image = (rng.random((1080, 1920)) * 255).astype(np.uint8)
    centres, tangents = _arch(0.22)
    centres = centres + [0.0, 2.0]
    rig = _tilted_rig()
    proj = ProjectedImage(image)
    a = sample_strip(proj, rig, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
    b = sample_strip(proj, rig.matrix, centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
    c = sample_strip(proj, PlaneCamera(rig, 1920, 1080), centres, tangents, DS_MM, BAND_MM).irradiance_w_m2
    np.testing.assert_allclose(b, a, rtol=1e-10)
    np.testing.assert_allclose(c, a, rtol=1e-10)
    finer = sample_strip(proj, rig, centres, tangents, DS_MM, BAND_MM, tiles_along=2, tiles_across=6).irradiance_w_m2
    assert np.max(np.abs(finer - a)) < 0.02 * FULL  # a noise image: tiles change little


# -- background ------------------------------------------------------------------------------------
def test_background_gets_the_light_that_misses_the_strip():
    centres, tangents = _arch(0.22)
    centres = centres + [0.0, 2.0]
    rig = _rig()
    image = np.zeros((1080, 1920), np.uint8)
    on = np.zeros(N, bool)
    on[30:170] = True
    draw_mask(on, centres, 0.5 * BAND_MM + 0.5, rig.apply, image)  # 0.5 mm of margin each side
    proj = ProjectedImage(image)
    strip = sample_strip(proj, rig, centres, tangents, DS_MM, BAND_MM)
    bg = background_irradiance(proj, rig, centres, BAND_MM)
    assert bg.irradiance_w_m2.shape == (45, 80)
    assert np.all(bg.irradiance_w_m2 >= 0.0)
    assert np.all((bg.intercepted_fraction >= 0.0) & (bg.intercepted_fraction <= 1.0))
    total = float(image.sum()) / 255.0 * FULL / PX_PER_MM ** 2 * 1e-6  # W
    on_strip = float(strip.power_w.sum())
    on_background = float(bg.irradiance_w_m2.sum()) * 24 * 24 / PX_PER_MM ** 2 * 1e-6
    # Light is conserved up to the pixel-centre rasterisation of the band's two edges:
    # at most half a pixel each along the strip's length, 2 x 0.5 / 28.2 = 3.5% of the strip light.
    assert on_strip + on_background == pytest.approx(total, abs=0.035 * on_strip)
    assert on_background == pytest.approx(total - on_strip, abs=0.035 * on_strip)
    # Margins only: about 2 x 0.5 mm / (0.6 + 2 x 0.5 mm) of the lit area.
    assert on_background / total == pytest.approx(1.0 / 1.6, abs=0.02)
    # Nothing lands where the mask is dark, and the blocks the strip crosses are partly shadowed.
    far = np.array([[5.0, 15.0], [35.0, -8.0], [20.0, 9.0]])
    np.testing.assert_array_equal(bg.at_world(far), 0.0)
    assert bg.intercepted_fraction.max() > 0.3


def test_background_of_full_light_is_full_away_from_the_strip():
    centres, tangents = _arch(0.22)
    centres = centres + [0.0, 2.0]
    rig = _rig()
    proj = ProjectedImage(np.full((1080, 1920), 255, np.uint8))
    bg = background_irradiance(proj, rig, centres, BAND_MM)
    far = np.array([[5.0, 10.0], [35.0, -8.0], [20.0, -3.0]])
    np.testing.assert_allclose(bg.at_world(far), FULL, rtol=1e-12)
    assert np.all(bg.at_world(np.array([[-5.0, 0.0], [20.0, 30.0]])) == 0.0)  # outside the image
    near = bg.at_world(centres[60:140])
    assert np.all(near < 0.8 * FULL)  # the shadow behind the strip
    strip = sample_strip(proj, rig, centres, tangents, DS_MM, BAND_MM)
    on_background = float(bg.irradiance_w_m2.sum()) * 24 * 24 / PX_PER_MM ** 2 * 1e-6
    total = FULL * 1920 * 1080 / PX_PER_MM ** 2 * 1e-6
    assert on_background + float(strip.power_w.sum()) == pytest.approx(total, abs=0.035 * float(strip.power_w.sum()))


# -- errors -----------------------------------------------------------------------------------------
def test_bad_inputs_are_rejected():
    centres, tangents = _straight(0.0)
    with pytest.raises(ValueError, match="shape"):
        ProjectedImage(np.zeros((1080, 1919), np.uint8))
    with pytest.raises(ValueError, match="dtype"):
        ProjectedImage(np.zeros((1080, 1920), np.float32))
    proj = ProjectedImage(np.zeros((1080, 1920), bool))
    with pytest.raises(ValueError, match="tiles_across"):
        sample_strip(proj, _rig(), centres, tangents, DS_MM, BAND_MM, tiles_across=0)
    with pytest.raises(ValueError, match="tangents"):
        sample_strip(proj, _rig(), centres, tangents[:-1], DS_MM, BAND_MM)
    with pytest.raises(ValueError, match="non-zero"):
        sample_strip(proj, _rig(), centres, np.zeros_like(tangents), DS_MM, BAND_MM)
    with pytest.raises(ValueError, match="block_px"):
        background_irradiance(proj, _rig(), centres, BAND_MM, block_px=0)
    with pytest.raises(ValueError, match="gamma"):
        ProjectorLight(gamma=0.0)
