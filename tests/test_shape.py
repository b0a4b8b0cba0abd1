"""Shape measures (labctl.perception.shape): the mode basis against the clamped modes'
closed forms and tan x = x's published root, the local fits on exact polynomials, and
centre height / curvature / mode amplitudes / state measured from tracked simulator frames
against the elastica's own values.

Targets (issue 5, default scene): centre height <= 0.05 px, curvature <= 0.05/L RMS.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest

import perception_scenes as ps
from labctl.perception import ShapeConfig, measure_shape, track
from labctl.perception.shape import _basis, _local_derivatives, _local_poly_operators
from labctl.track import Track

CFG = ShapeConfig()
PX_PER_MM = 40.0  # the visible camera's scale at the strip


@functools.lru_cache(maxsize=16)
def tracked(kind: str, eps: float = ps.EPS):
    eq = ps.arch(kind, eps)
    trk = track(ps.render_visible(ps.stations_mm(eq), seed=21, eps=eps), None, ps.geometry(eps), ps.rig(eps).visible)
    assert trk.found and trk.valid.all()
    return eq, trk


def measure(kind: str, eps: float = ps.EPS, cfg: ShapeConfig = CFG):
    eq, trk = tracked(kind, eps)
    return eq, trk, measure_shape(trk, ps.geometry(eps), ps.rig(eps).visible, cfg)


# -- the mode basis and the local fits --------------------------------------------------------


def test_the_mode_basis_is_the_clamped_modes_orthonormal_on_the_stations():
    n, n_st = 12, 2001
    phi, w, anti = _basis(n_st, n, (-0.5, 0.5))
    s = np.linspace(-0.5, 0.5, n_st)
    # closed forms (PHYSICS.md section 3): mode 0 = -2 sin(2 pi s), the up arch; mode 1 =
    # 2 (cos(k s) - cos(k/2)) / sin(k/2) with k = 2 x_1, x_1 = 4.493409457909064 the first
    # positive root of tan x = x (Abramowitz & Stegun, table 4.19)
    np.testing.assert_allclose(phi[0], -2.0 * np.sin(2.0 * np.pi * s), atol=1e-12)
    k1 = 2.0 * 4.493409457909064
    np.testing.assert_allclose(phi[1], 2.0 * (np.cos(k1 * s) - np.cos(0.5 * k1)) / np.sin(0.5 * k1), atol=1e-12)
    # symmetric and antisymmetric alternate, mode 0 symmetric
    assert list(anti) == [i % 2 == 1 for i in range(n)]
    # orthonormal under the basis's own quadrature: <theta_i theta_j> = 2 delta_ij
    np.testing.assert_allclose((phi * w) @ phi.T, 2.0 * np.eye(n), atol=1e-9)
    # flat clamps, and every mode rises from the left clamp
    np.testing.assert_allclose(phi[:, [0, -1]], 0.0, atol=1e-12)
    assert (phi[:, 1] > 0).all()


def test_local_polynomial_operators_are_exact_on_polynomials():
    n, half, deg, ds = 41, 5, 4, 0.025
    v, d1, d2 = _local_poly_operators(n, half, deg, ds)
    s = np.arange(n) * ds - 0.5
    y = 1.0 - 2.0 * s + 3.0 * s**2 - 0.7 * s**3 + 0.3 * s**4
    np.testing.assert_allclose(v @ y, y, atol=1e-12)
    np.testing.assert_allclose(d1 @ y, -2.0 + 6.0 * s - 2.1 * s**2 + 1.2 * s**3, atol=1e-9)
    np.testing.assert_allclose(d2 @ y, 6.0 - 4.2 * s + 3.6 * s**2, atol=1e-7)
    # the banded evaluation measure_shape uses: the same fits (x = s, y the quartic), also
    # with windows as wide as the track (no interior station)
    pts = np.c_[s, y]
    for h in (half, 19, 20):
        _, d1, d2 = _local_poly_operators(n, h, deg, ds)
        g1, g2 = _local_derivatives(pts, h, deg, ds)
        np.testing.assert_allclose(g1, d1 @ pts, rtol=0, atol=1e-12)
        np.testing.assert_allclose(g2, d2 @ pts, rtol=0, atol=1e-9)
    g1, g2 = _local_derivatives(pts, half, deg, ds)
    np.testing.assert_allclose(g1[:, 1], -2.0 + 6.0 * s - 2.1 * s**2 + 1.2 * s**3, atol=1e-9)
    np.testing.assert_allclose(g2[:, 1], 6.0 - 4.2 * s + 3.6 * s**2, atol=1e-7)


def test_config_validation():
    with pytest.raises(ValueError, match="curvature_degree"):
        ShapeConfig(curvature_degree=1)
    with pytest.raises(ValueError, match="state_dead_band"):
        ShapeConfig(state_dead_band=1.5)
    with pytest.raises(ValueError, match="basis_size"):
        ShapeConfig(basis_size=0)


# -- measured shapes ---------------------------------------------------------------------------


def test_default_scene_meets_the_shape_targets():
    eq, trk, sm = measure("up")
    assert sm.valid.all() and sm.flags == ()
    # centre height: <= 0.05 px
    assert abs(sm.centre_height_L - eq.centre_height) * ps.L_MM * PX_PER_MM <= 0.05
    # curvature: <= 0.05 / L RMS (every station, the clamps included)
    truth = eq.sample(trk.s)
    assert ps.rms(sm.curvature_per_L - truth.kappa) <= 0.05
    assert ps.rms(sm.theta - truth.theta) <= 1e-3
    # mode amplitudes: the projections of the true theta on the clamped modes
    np.testing.assert_allclose(sm.mode_amplitudes, ps.truth_mode_amplitudes(eq, CFG.basis_size), atol=1e-3)
    assert sm.mode_amplitudes[0] == pytest.approx(np.sqrt(ps.EPS), rel=0.02)  # shallow: sum a^2 = eps
    assert sm.state == 1 and not sm.mid_snap and sm.antisymmetric_fraction < 0.01
    assert sm.modal_residual_rad < 1e-3


@pytest.mark.parametrize("kind,state,mid", [("down", -1, False), ("midsnap", 1, True), ("midsnap-down", -1, True),
                                            ("antisymmetric", 0, True)])
def test_state_and_mid_snap(kind, state, mid):
    eq, trk, sm = measure(kind)
    assert sm.state == state and sm.mid_snap == mid
    assert ("mid-snap" in sm.flags) == mid
    truth_amps = ps.truth_mode_amplitudes(eq, CFG.basis_size)
    np.testing.assert_allclose(sm.mode_amplitudes, truth_amps, atol=1e-3)
    truth_anti = np.sum(truth_amps[1::2] ** 2) / np.sum(truth_amps**2)
    assert sm.antisymmetric_fraction == pytest.approx(truth_anti, abs=0.01)
    assert abs(sm.centre_height_L - eq.centre_height) * ps.L_MM * PX_PER_MM <= 0.05
    assert ps.rms(sm.curvature_per_L - eq.sample(trk.s).kappa) <= 0.05


@pytest.mark.parametrize("kind", ["up", "midsnap"])
def test_large_compression(kind):
    """eps = 0.15 (h = 0.235 L): nonlinear arches, curvature up to ~6/L."""
    eq, trk, sm = measure(kind, 0.15)
    assert abs(sm.centre_height_L - eq.centre_height) * ps.L_MM * PX_PER_MM <= 0.05
    assert ps.rms(sm.curvature_per_L - eq.sample(trk.s).kappa) <= 0.05
    np.testing.assert_allclose(sm.mode_amplitudes, ps.truth_mode_amplitudes(eq, CFG.basis_size), atol=1e-3)


def test_a_window_too_narrow_for_the_noise_is_worse():
    """The curvature window trades noise for resolution: a narrow cubic fit is noise-bound."""
    eq, trk, good = measure("up")
    _, _, narrow = measure("up", cfg=ShapeConfig(curvature_window_L=0.04, curvature_degree=5))
    kappa = eq.sample(trk.s).kappa
    assert ps.rms(narrow.curvature_per_L - kappa) > 3 * ps.rms(good.curvature_per_L - kappa)


def test_flat_strip_and_missing_tracks():
    geo = ps.geometry()
    cam = ps.rig().visible
    s = geo.stations(201)
    flat_world = np.stack([(s + 0.5) * geo.right_clamp_mm[0], np.zeros(s.size)], axis=1)
    flat = Track(s, cam.world_to_pixel(flat_world), np.zeros(s.size), np.ones(s.size, bool), 24.0, 1.0)
    sm = measure_shape(flat, geo, cam, CFG)
    assert sm.state == 0 and "flat" in sm.flags and not sm.mid_snap
    assert abs(sm.centre_height_L) < 1e-9
    lost = Track(s, flat.xy_px, flat.tangent_rad, np.zeros(s.size, bool), np.nan, 0.0, found=False, flags=("lost",))
    sm = measure_shape(lost, geo, cam, CFG)
    assert sm.state == 0 and sm.flags == ("no-track",) and np.isnan(sm.centre_height_L)
    assert not sm.valid.any() and np.all(np.isnan(sm.mode_amplitudes))
    half = Track(s, flat.xy_px, flat.tangent_rad, s < -0.2, 24.0, 0.3)
    sm = measure_shape(half, geo, cam, CFG)
    assert sm.flags == ("too-few-stations",) and sm.state == 0


def test_gaps_in_the_track_mark_the_shape_invalid_there():
    eq, trk = tracked("up")
    valid = trk.valid.copy()
    valid[90:110] = False
    sm = measure_shape(Track(trk.s, trk.xy_px, trk.tangent_rad, valid, trk.width_px, 0.9), ps.geometry(),
                       ps.rig().visible, CFG)
    assert not sm.valid[90:110].any() and sm.valid[:60].all()
    # the amplitudes come from the remaining stations and stay right
    np.testing.assert_allclose(sm.mode_amplitudes[:4], ps.truth_mode_amplitudes(eq, 4), atol=2e-3)


# -- exact tracks: the elastica's own positions, with stations missing -----------------------


def _exact_track(kind: str, valid: np.ndarray, s: np.ndarray | None = None, xy: np.ndarray | None = None) -> Track:
    """A track whose pixels are the camera's image of the equilibrium's material points."""
    geo = ps.geometry()
    s = geo.stations(valid.size) if s is None else s
    if xy is None:
        xy = ps.rig().visible.world_to_pixel(ps.world_mm(ps.arch(kind), s))
    return Track(s, xy, np.zeros(s.size), valid, 24.0, 1.0)


def test_exact_positions_with_missing_stations_against_the_elastica():
    """measure_shape on noise-free tracks (the equilibrium's material points projected: the
    only error is the method's) of every shape, with isolated and random invalid stations,
    a gap over the centre, invalid ends, too few valid, and other settings; against the
    elastica's centre height, theta, curvature and projections on the clamped modes.

    Tolerances (the method's bias on exact data, ~3-10x what it is here): centre height
    5e-5 L where at least 3 valid stations lie in the centre window (NaN otherwise); mode
    amplitudes 1e-3 (the default scene's target); at the stations reported valid, theta
    2e-3 rad and curvature RMS 0.01/L (0.06/L for a quadratic over 0.05 L, whose bias is
    O(window^2 kappa''))."""
    rng = np.random.default_rng(12)
    geo = ps.geometry()
    cam = ps.rig().visible
    n = 201
    s = geo.stations(n)
    ds = s[1] - s[0]
    cfgs = (CFG, ShapeConfig(basis_size=5), ShapeConfig(curvature_window_L=0.05, curvature_degree=2),
            ShapeConfig(centre_window_L=0.02), ShapeConfig(min_valid_fraction=0.2))
    expected_state = {"up": 1, "down": -1, "midsnap": 1, "antisymmetric": 0}
    seen = {"too-few": 0, "centre-nan": 0, "measured": 0}
    for kind, state in expected_state.items():
        eq = ps.arch(kind)
        truth = eq.sample(s)
        variants = [np.ones(n, bool)] + [rng.random(n) > f for f in (0.02, 0.1, 0.3, 0.7)]
        gap = np.ones(n, bool)
        gap[n // 2 - 10:n // 2 + 10] = False
        ends = np.ones(n, bool)
        ends[:15] = False
        for valid in variants + [gap, ends]:
            trk = _exact_track(kind, valid)
            for cfg in cfgs:
                sm = measure_shape(trk, geo, cam, cfg)
                if valid.mean() < cfg.min_valid_fraction:
                    assert sm.flags == ("too-few-stations",) and sm.state == 0 and not sm.valid.any()
                    assert np.isnan(sm.centre_height_L) and np.all(np.isnan(sm.mode_amplitudes))
                    seen["too-few"] += 1
                    continue
                seen["measured"] += 1
                assert sm.state == state
                assert sm.mid_snap == (kind in ("midsnap", "antisymmetric")) and "flat" not in sm.flags
                np.testing.assert_allclose(sm.mode_amplitudes, ps.truth_mode_amplitudes(eq, cfg.basis_size), atol=1e-3)
                in_centre = np.abs(s) <= 0.5 * cfg.centre_window_L + 1e-12
                if np.count_nonzero(valid & in_centre) >= 3:
                    assert abs(sm.centre_height_L - eq.centre_height) <= 5e-5
                else:
                    assert np.isnan(sm.centre_height_L)
                    seen["centre-nan"] += 1
                # valid: never where the track is invalid or next to an invalid station;
                # always where the whole fit window is valid
                near = valid & np.r_[valid[1:], True] & np.r_[True, valid[:-1]]
                assert not np.any(sm.valid & ~near)
                half = max(1, int(round(0.5 * cfg.curvature_window_L / ds)))
                whole = np.array([valid[max(0, j - half):j + half + 1].all() for j in range(n)])
                whole[:half] = whole[-half:] = False  # the windows slide inwards at the ends
                assert np.all(sm.valid[whole])
                ok = sm.valid
                if ok.any():
                    assert np.max(np.abs(sm.theta - truth.theta)[ok]) <= 2e-3
                    tol = 0.06 if cfg.curvature_degree == 2 and cfg.curvature_window_L <= 0.05 else 0.01
                    assert ps.rms((sm.curvature_per_L - truth.kappa)[ok]) <= tol
    assert seen["too-few"] >= 10 and seen["centre-nan"] >= 5 and seen["measured"] >= 100


def test_stations_not_the_cached_ones_give_the_same_measures():
    """Stations 1e-9 off the uniform ones take the general path (no cached centre fit or
    all-valid projection): the same measures to 1e-6; an uneven spacing raises; a lost
    track or a non-finite pixel is 'no-track'."""
    geo = ps.geometry()
    cam = ps.rig().visible
    for kind in ("up", "midsnap"):
        valid = np.ones(201, bool)
        uniform = _exact_track(kind, valid)
        other = _exact_track(kind, valid, s=uniform.s * (1.0 + 1e-9), xy=uniform.xy_px)
        a, b = measure_shape(uniform, geo, cam, CFG), measure_shape(other, geo, cam, CFG)
        assert (a.state, a.mid_snap, a.flags) == (b.state, b.mid_snap, b.flags)
        np.testing.assert_allclose(b.mode_amplitudes, a.mode_amplitudes, atol=1e-6)
        np.testing.assert_allclose(b.centre_height_L, a.centre_height_L, atol=1e-6)
        np.testing.assert_allclose(b.theta, a.theta, atol=1e-6)
        uneven = uniform.s.copy()
        uneven[7] += 1e-4
        with pytest.raises(ValueError, match="evenly spaced"):
            measure_shape(_exact_track(kind, valid, s=uneven, xy=uniform.xy_px), geo, cam, CFG)
        lost = Track(uniform.s, uniform.xy_px, uniform.tangent_rad, valid, 24.0, 0.0, found=False)
        assert measure_shape(lost, geo, cam, CFG).flags == ("no-track",)
        bad = uniform.xy_px.copy()
        bad[67] = np.nan
        sm = measure_shape(_exact_track(kind, valid, s=uniform.s, xy=bad), geo, cam, CFG)
        assert sm.flags == ("no-track",) and sm.state == 0 and not sm.valid.any()


def test_a_tracked_track_carries_its_world_positions():
    """measure_shape reads the world positions a tracked track carries (Track.world_mm):
    the same measures as from its pixels mapped afresh, to the mapping's round trip."""
    eq, trk = tracked("up")
    assert trk.world_mm is not None
    np.testing.assert_allclose(trk.world_mm, ps.rig().visible.pixel_to_world(trk.xy_px), atol=1e-9)
    bare = Track(trk.s, trk.xy_px, trk.tangent_rad, trk.valid, trk.width_px, trk.quality)
    a = measure_shape(trk, ps.geometry(), ps.rig().visible, CFG)
    b = measure_shape(bare, ps.geometry(), ps.rig().visible, CFG)
    np.testing.assert_allclose(a.mode_amplitudes, b.mode_amplitudes, atol=1e-9)
    np.testing.assert_allclose(a.curvature_per_L, b.curvature_per_L, atol=1e-6)
