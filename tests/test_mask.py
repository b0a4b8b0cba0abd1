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
