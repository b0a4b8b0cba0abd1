"""Station light (sim.world.World.set_station_light): the strip lit station by station in
material coordinates, for scenes that render no frames, checked against an independent
construction of the footprints, the heat model's energy ledger and the projector-image path
(a mask drawn along the true shape, rasterised and integrated over the cells)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labctl.errors import DeviceError
from labctl.mask import draw_mask
from labctl.pipeline import StationLight
from sim.devices import SimRig
from sim.irradiance import station_footprints
from sim.scene import default_scene, load_scene
from sim.world import World

ROOT = Path(__file__).resolve().parent.parent
THEORY_ONLY = ROOT / "examples/scenes/theory_only.yaml"


def _nearest_station_shares(s: np.ndarray, n_cells: int, per_cell: int = 4000) -> np.ndarray:
    """(n_cells, n) share of each cell nearer to each station than to any other (the
    footprints are the stations' Voronoi cells, the end ones ending half a station beyond),
    by the midpoint rule on ``per_cell`` points a cell."""
    x = (np.arange(n_cells * per_cell) + 0.5) / (n_cells * per_cell) - 0.5
    nearest = np.argmin(np.abs(x[:, None] - s[None, :]), axis=1)
    ds_end = (s[1] - s[0], s[-1] - s[-2])
    inside = (x >= s[0] - 0.5 * ds_end[0]) & (x <= s[-1] + 0.5 * ds_end[1])
    out = np.zeros((n_cells, s.size))
    np.add.at(out, (np.arange(x.size) // per_cell, nearest), inside / per_cell)
    return out


@pytest.mark.parametrize("s, n_cells", [
    (np.linspace(-0.5, 0.5, 81), 200),  # the pipeline's stations, ends on the clamps
    (np.linspace(-0.45, 0.4, 13), 37),  # not aligned with the cells, ends inside the strip
])
def test_footprints_are_the_stations_nearest_material(s, n_cells):
    fp = station_footprints(s, n_cells)
    ref = _nearest_station_shares(s, n_cells)
    # the reference's midpoint rule is off by at most one of its points per footprint edge
    assert np.abs(fp - ref).max() <= 1.0 / 4000 + 1e-12
    # a cell wholly between the end footprints' outer edges is covered once
    edges = np.linspace(-0.5, 0.5, n_cells + 1)
    inside = (edges[:-1] >= s[0] - 0.5 * (s[1] - s[0])) & (edges[1:] <= s[-1] + 0.5 * (s[-1] - s[-2]))
    assert inside.sum() >= n_cells - 8
    assert np.allclose(fp.sum(axis=1)[inside], 1.0, rtol=0, atol=1e-12)


def test_footprints_reject_bad_stations():
    with pytest.raises(ValueError, match="increasing"):
        station_footprints(np.array([0.1, 0.0, 0.2]), 10)
    with pytest.raises(ValueError, match="increasing"):
        station_footprints(np.array([0.0]), 10)


def _light(world: World, lit: np.ndarray, level: int = 255, margin_mm: float = 0.15) -> StationLight:
    s = np.linspace(-0.5, 0.5, lit.size)
    return StationLight(s, np.where(lit, np.uint8(level), np.uint8(0)), 0.5 * world.band_width_mm + margin_mm)


def test_station_light_energy_is_the_lit_area_times_the_power():
    """Absorbed energy = absorptance x irradiance x lit material length x band width x time,
    and the heat model's ledger closes to round-off."""
    world = World(load_scene(THEORY_ONLY))
    n = 81
    lit = np.zeros(n, bool)
    lit[20:61] = True  # stations 20..60: the material from the midpoints 19.5 .. 60.5 station spacings
    level = 170
    world.set_station_light(_light(world, lit, level))
    t_s = 2.0
    world.advance_to(t_s)
    ds = 1.0 / (n - 1)
    lit_len_m = 41 * ds * world.length_mm * 1e-3
    full = world.light.full_power_w_m2 * level / 255.0
    expected_j = world.absorptance * full * lit_len_m * world.band_width_mm * 1e-3 * t_s
    ledger = world.energy()
    assert ledger.absorbed_j == pytest.approx(expected_j, rel=1e-12)
    assert abs(ledger.residual_j) <= 1e-12 * ledger.absorbed_j
    # a mask narrower than the band lights that share of it
    world2 = World(load_scene(THEORY_ONLY))
    world2.set_station_light(StationLight(np.linspace(-0.5, 0.5, n), np.where(lit, np.uint8(level), 0),
                                          0.25 * world.band_width_mm))
    world2.advance_to(t_s)
    assert world2.energy().absorbed_j == pytest.approx(0.5 * expected_j, rel=1e-12)


def test_a_station_light_given_again_is_the_same_light():
    """Each tick hands the world a new StationLight; one equal to the last (the same read-only
    stations, levels and width) keeps the last one's absorbed array, and a different one does
    not: the absorbed energy over a sequence of lights is each one's lit area x power x time."""
    world = World(load_scene(THEORY_ONLY))
    n = 81
    s = np.linspace(-0.5, 0.5, n)
    s.setflags(write=False)
    half_width_mm = 0.5 * world.band_width_mm + 0.15
    first, second = np.zeros(n, bool), np.zeros(n, bool)
    first[20:61] = True  # 41 stations lit
    second[30:41] = True  # 11
    level = 170
    ds = 1.0 / (n - 1)
    power = world.absorptance * world.light.full_power_w_m2 * level / 255.0 * world.band_width_mm * 1e-3
    expected_j, t_s, previous = 0.0, 0.0, None
    for lit, dt_s, same in ((first, 1.0, False), (first, 0.5, True), (second, 0.5, False), (first, 0.5, False)):
        world.set_station_light(StationLight(s, np.where(lit, np.uint8(level), np.uint8(0)), half_width_mm))
        assert (world._absorbed is previous) == same
        previous = world._absorbed
        t_s += dt_s
        world.advance_to(t_s)
        expected_j += power * lit.sum() * ds * world.length_mm * 1e-3 * dt_s
    ledger = world.energy()
    assert ledger.absorbed_j == pytest.approx(expected_j, rel=1e-12)
    assert abs(ledger.residual_j) <= 1e-12 * ledger.absorbed_j


def test_station_light_matches_a_mask_drawn_along_the_true_shape():
    """The projector-image path (the mask rasterised along the true centreline, integrated
    over the cells' footprints) and the station light heat the strip alike: total absorbed
    energy within 0.5 % (each run's two ends are rasterised to 1/2 projector px, 0.01 mm of
    ~14-28 mm lit), temperatures within 2 % of the rise (the boxes' tilt error moves light
    between neighbouring cells, 1.6 % of full power at worst)."""
    scene = load_scene(THEORY_ONLY)
    img_world, st_world = World(scene), World(scene)
    n = 81
    s = np.linspace(-0.5, 0.5, n)
    lit = np.abs(s) <= 0.35
    lit[::7] = False  # a few gaps: more edges
    xy_mm = img_world.positions_mm(s)
    margin_mm = 0.15
    half_mm = 0.5 * img_world.band_width_mm + margin_mm
    proj = img_world.optics.projector
    image = np.zeros((img_world.light.height_px, img_world.light.width_px), np.uint8)
    draw_mask(lit, xy_mm, half_mm, proj.world_to_pixel, image, 255)
    img_world.set_projector_image(image)
    st_world.set_station_light(StationLight(s, np.where(lit, np.uint8(255), 0), half_mm))
    for t in (0.5, 1.0, 2.0):
        img_world.advance_to(t)
        st_world.advance_to(t)
    e_img, e_st = img_world.energy().absorbed_j, st_world.energy().absorbed_j
    assert e_st == pytest.approx(e_img, rel=5e-3)
    rise_img = img_world.heat.temp_c - scene.heat.ambient_c
    rise_st = st_world.heat.temp_c - scene.heat.ambient_c
    assert np.abs(rise_st - rise_img).max() <= 0.02 * rise_img.max()


def test_dark_station_light_is_dark():
    world = World(load_scene(THEORY_ONLY))
    world.set_station_light(_light(world, np.zeros(81, bool)))
    world.advance_to(1.0)
    assert world.energy().absorbed_j == 0.0 and world.projector_image is None and world.projector_level == 0.0


def test_station_light_is_refused_where_the_backdrop_needs_the_image():
    scene = default_scene()
    rig = SimRig(scene)
    if rig.world.backdrop is None:
        pytest.skip("the default scene models no projector-heated backdrop")
    light = _light(rig.world, np.ones(81, bool))
    with pytest.raises(DeviceError, match="backdrop"):
        rig.projector.show_station_light(light, timeout_s=0.1)
    with pytest.raises(ValueError, match="backdrop"):
        rig.world.set_station_light(light)


def test_projector_flips_station_light_at_the_next_vblank():
    rig = SimRig(load_scene(THEORY_ONLY))
    light = _light(rig.world, np.abs(np.linspace(-0.5, 0.5, 81)) < 0.3)
    shown = rig.projector.show_station_light(light, timeout_s=0.1)
    assert shown.t_flip_s >= rig.projector.latency_s
    rig.clock.sleep_until(shown.t_flip_s - 1e-3)
    rig.sync()
    assert rig.world.projector_level == 0.0
    rig.clock.sleep_until(shown.t_flip_s + 0.05)
    rig.sync()
    assert rig.projector.flip_count == 1 and rig.projector.last_image is None
    assert rig.world.projector_level > 0.0


def test_an_image_after_station_light_falls_on_the_shape_of_now():
    """Switching from station light to an image: the image's light is sampled on the cells'
    positions of the current shape (not kept while lit by stations), the same light as in a
    world lit by that image from the start at that shape."""
    scene = load_scene(THEORY_ONLY)
    n = 81
    s = np.linspace(-0.5, 0.5, n)
    lit = np.abs(s) <= 0.35
    world = World(scene)
    world.set_station_light(StationLight(s, np.where(lit, np.uint8(255), 0), 0.45))
    world.advance_to(20.0)  # the arch moves under the light (kbar rises at the centre)
    xy_now = world.positions_mm(s)
    image = np.zeros((world.light.height_px, world.light.width_px), np.uint8)
    draw_mask(lit, xy_now, 0.45, world.optics.projector.world_to_pixel, image, 255)
    e0 = world.energy().absorbed_j
    world.set_projector_image(image)
    world.advance_to(21.0)
    # the mask drawn along the shape of now lights the same material: the same power, to the
    # rasterisation of its two ends (0.5 %, as against the station light above)
    expected = world.absorptance * world.light.full_power_w_m2 * lit.sum() / (n - 1) * world.length_mm * 1e-3 \
        * world.band_width_mm * 1e-3
    assert world.energy().absorbed_j - e0 == pytest.approx(expected, rel=5e-3)
