"""The projector mask: lit stations -> quads along the tracked shape."""

import numpy as np
import pytest

from labctl.geometry import Homography
from labctl.mask import band_edges, draw_mask, lit_runs


def straight_track(n=50, x0=100.0, x1=1100.0, y=500.3):
    x = np.linspace(x0, x1, n)
    return np.stack([x, np.full(n, y)], axis=1)


def test_quads_tile_the_band_without_gaps_or_overlap():
    xy = straight_track()
    plus, minus = band_edges(xy, 5.0)
    assert plus.shape == (51, 2)
    assert np.allclose(np.linalg.norm(plus - minus, axis=1), 10.0)
    # boundaries are the midpoints; the footprint ends half a station beyond the end stations
    step = xy[1, 0] - xy[0, 0]
    assert np.allclose(0.5 * (plus + minus)[1:-1], 0.5 * (xy[1:] + xy[:-1]))
    assert plus[0, 0] == pytest.approx(xy[0, 0] - step / 2) and plus[-1, 0] == pytest.approx(xy[-1, 0] + step / 2)


def test_lit_runs():
    assert lit_runs(np.array([0, 1, 1, 0, 1, 0, 0, 1], bool)) == [(1, 3), (4, 5), (7, 8)]
    assert lit_runs(np.zeros(4, bool)) == []


def test_mask_lights_exactly_the_chosen_stations_through_a_homography():
    xy = straight_track()
    on = np.zeros(50, bool)
    on[10:20] = True
    H = Homography(np.array([[1.5, 0.0, 30.0], [0.0, 1.5, -100.0], [0.0, 0.0, 1.0]]))
    out = np.zeros((1080, 1920), np.uint8)
    draw_mask(on, xy, 4.0, H.apply, out)
    lit = np.argwhere(out > 0)
    step = (xy[1, 0] - xy[0, 0])
    u_lo, u_hi = 1.5 * (xy[10, 0] - step / 2) + 30, 1.5 * (xy[19, 0] + step / 2) + 30
    v_lo, v_hi = 1.5 * (500.3 - 4) - 100, 1.5 * (500.3 + 4) - 100
    # pixel-centre rule: lit pixels' centres lie inside the mapped footprint (1/16 px rounding)
    tol = 1 / 16
    assert lit[:, 1].min() >= u_lo - tol and lit[:, 1].max() <= u_hi + tol
    assert lit[:, 0].min() >= v_lo - tol and lit[:, 0].max() <= v_hi + tol
    expected = (np.floor(u_hi) - np.ceil(u_lo) + 1) * (np.floor(v_hi) - np.ceil(v_lo) + 1)
    assert abs((out > 0).sum() - expected) <= 2 * (u_hi - u_lo + v_hi - v_lo) * tol + 2


def test_mask_follows_a_curved_arch():
    s = np.linspace(-0.5, 0.5, 101)
    xy = np.stack([960 + 900 * s, 600 - 150 * (1 + np.cos(2 * np.pi * s))], axis=1)
    on = np.ones(101, bool)
    out = np.zeros((1080, 1920), np.uint8)
    draw_mask(on, xy, 3.0, lambda p: p, out)
    # every lit pixel is within the half-width (+1 px rasterisation) of the centreline polyline
    lit = np.argwhere(out > 0)[:, ::-1].astype(float)
    sd = np.linspace(-0.505, 0.505, 20001)  # the footprint runs half a station past the ends
    dense = np.stack([960 + 900 * sd, 600 - 150 * (1 + np.cos(2 * np.pi * sd))], axis=1)
    from scipy.spatial import cKDTree
    d, _ = cKDTree(dense).query(lit)
    assert d.max() <= 3.0 + 0.5  # pixel centres within the footprint (polyline chord error < 0.5 px)
    # and the centreline itself is lit
    c = np.round(xy[5:-5]).astype(int)
    assert np.all(out[c[:, 1], c[:, 0]] == 255)


def test_all_off_is_all_dark():
    out = np.full((1080, 1920), 7, np.uint8)
    draw_mask(np.zeros(10, bool), straight_track(10), 3.0, lambda p: p, out)
    assert not out.any()


def test_mask_value_sets_the_projector_level():
    out = np.zeros((1080, 1920), np.uint8)
    draw_mask(np.ones(50, bool), straight_track(), 4.0, lambda p: p, out, value=102)
    assert set(np.unique(out)) == {0, 102}


def _shrink_one_ribbon(plus, minus, by_px):
    """The reference: one ribbon shrunk across, then at its start, then at its end."""
    across = minus - plus
    width = np.linalg.norm(across, axis=1, keepdims=True)
    step = np.minimum(by_px, 0.5 * width) * across / np.maximum(width, 1e-12)
    plus, minus = plus + step, minus - step
    for end, nxt in ((0, 1), (-1, -2)):
        along = 0.5 * ((plus[nxt] - plus[end]) + (minus[nxt] - minus[end]))
        length = float(np.linalg.norm(along))
        if length > 0:
            d = min(by_px, 0.5 * length) * along / length
            plus[end] = plus[end] + d
            minus[end] = minus[end] + d
    return plus, minus


def test_shrinking_all_ribbons_at_once_matches_one_at_a_time():
    from labctl.mask import _shrunk_edges

    rng = np.random.default_rng(11)
    xy = np.cumsum(rng.normal([8.0, 0.0], 2.0, (40, 2)), axis=0)
    plus, minus = band_edges(xy, rng.uniform(0.2, 6.0, 40))
    with_single = sorted(set(lit_runs(rng.random(40) < 0.5) + [(39, 40)]))  # one-station runs included
    longer = [(2, 9), (12, 13 + 1), (20, 38)]  # none shorter than two stations
    for runs in (with_single, longer):
        starts = np.array([a for a, _ in runs])
        ends = np.array([b for _, b in runs])
        p_all, m_all = np.split(_shrunk_edges(plus, minus, starts, ends, 0.5), 2)  # plus rows, then minus rows
        for a, b in runs:
            p_ref, m_ref = _shrink_one_ribbon(plus[a:b + 1].copy(), minus[a:b + 1].copy(), 0.5)
            np.testing.assert_allclose(p_all[a:b + 1], p_ref, rtol=0, atol=1e-12)
            np.testing.assert_allclose(m_all[a:b + 1], m_ref, rtol=0, atol=1e-12)


def test_mask_canvas_redraws_exactly_what_draw_mask_draws():
    from labctl.mask import MaskCanvas

    rng = np.random.default_rng(5)
    H = Homography(np.array([[1.02, 0.01, 37.0], [-0.02, 0.99, 12.0], [1e-5, -2e-5, 1.0]]))
    canvas = MaskCanvas((1080, 1920), value=77)
    for k in range(40):
        n = int(rng.integers(2, 120))
        t = np.linspace(0.0, 1.0, n)
        # some drawings reach beyond the image on either side
        xy = np.stack([rng.uniform(-600, 400) + rng.uniform(300, 2500) * t,
                       rng.uniform(-100, 1200) - rng.uniform(-300, 300) * np.sin(np.pi * t)], axis=1)
        on = rng.random(n) < rng.uniform(0.05, 0.95)
        hw = rng.uniform(0.3, 20.0)
        ref = np.zeros((1080, 1920), np.uint8)
        draw_mask(on, xy, hw, H.apply, ref, value=77)
        if k % 9 == 4:
            assert not canvas.clear().any()
        assert canvas.draw(on, xy, hw, H.apply) is canvas.image
        assert np.array_equal(canvas.image, ref)


def test_mask_canvas_draws_each_stations_own_level_and_clears_all_of_them():
    from labctl.mask import MaskCanvas

    xy = straight_track()
    n = xy.shape[0]
    levels = np.full(n, 102, np.uint8)
    levels[:8] = levels[-8:] = 178  # the stations next to the clamps
    on = np.ones(n, bool)
    on[20:30] = False
    canvas = MaskCanvas((1080, 1920), value=102)
    img = canvas.draw(on, xy, 4.0, lambda p: p, levels)
    assert set(np.unique(img)) == {0, 102, 178}
    # each level lights exactly the pixels draw_mask lights for its stations alone
    for value in (102, 178):
        ref = np.zeros_like(img)
        draw_mask(on & (levels == value), xy, 4.0, lambda p: p, ref, value=value)
        assert np.mean(img[ref > 0] == value) > 0.97  # the shared boundary pixel rows aside
    # all on at one level: the same image as without levels
    same = MaskCanvas((1080, 1920), value=102).draw(on, xy, 4.0, lambda p: p, np.full(n, 102, np.uint8))
    ref = np.zeros_like(img)
    draw_mask(on, xy, 4.0, lambda p: p, ref, value=102)
    assert np.array_equal(same, ref)
    assert not canvas.clear().any()
