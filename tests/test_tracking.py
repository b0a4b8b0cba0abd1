"""Tracking the strip in visible frames (labctl.perception.tracking) against the simulated
rig's ground truth: frames rendered by sim.render_visible (noise on) from elastica
equilibria (tests/perception_scenes.py); truth = the same material points projected by the
camera.

Targets (issue 5): centreline error <= 0.1 px RMS away from the clamps on the default scene.
Hard cases: each either meets a stated tolerance or is flagged, and never reports a valid
station far from the truth.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import perception_scenes as ps
from labctl.config import Section
from labctl.errors import ConfigError
from labctl.mask import draw_mask
from labctl.perception import TrackingConfig, perception_config_from_section, track, track_with_details
from labctl.perception.curve import hermite_curve
from labctl.perception.tracking import ST_CLAMP, ST_GAP, ST_NO_EDGES, ST_OUT_OF_FRAME, station_reasons
from labctl.track import Track
from sim.render_visible import VisibleSettings

CFG = TrackingConfig()
GEO = ps.geometry()
RIG = ps.rig()
CAM = RIG.visible
AWAY = 0.45  # "away from the clamps": |s| < 0.45 (the last 2 mm at each end excluded)


def errors_px(trk: Track, eq, camera=CAM) -> np.ndarray:
    return np.linalg.norm(trk.xy_px - ps.truth_px(camera, eq, trk.s), axis=1)


@pytest.fixture(scope="module")
def up_frame():
    eq = ps.arch("up")
    return eq, ps.render_visible(ps.stations_mm(eq), seed=1)


@pytest.fixture(scope="module")
def up_track(up_frame):
    eq, img = up_frame
    return track_with_details(img, None, GEO, CAM, CFG)


# -- settings ------------------------------------------------------------------------------


def test_config_rejects_bad_values_naming_the_field():
    with pytest.raises(ValueError, match="n_stations"):
        TrackingConfig(n_stations=2)
    with pytest.raises(ValueError, match="polarity"):
        TrackingConfig(polarity="grey")
    with pytest.raises(ValueError, match="search_px"):
        TrackingConfig(search_px=-1.0)
    sec = Section({"tracking": {"n_stations": 101, "serch_px": 3.0}}, "rig.yaml", "perception")
    with pytest.raises(ConfigError, match=r"rig.yaml: perception.tracking.serch_px"):
        perception_config_from_section(sec)
    sec = Section({"tracking": {"refine_passes": 0}}, "rig.yaml", "perception")
    with pytest.raises(ConfigError, match=r"perception.tracking.refine_passes"):
        perception_config_from_section(sec)
    sec = Section({"thermal": {"drift_limit_px": "big"}}, "rig.yaml", "perception")
    with pytest.raises(ConfigError, match=r"perception.thermal.drift_limit_px.*number"):
        perception_config_from_section(sec)
    cfg = perception_config_from_section(Section({"tracking": {"n_stations": 101}}, "rig.yaml", "perception"))
    assert cfg.tracking.n_stations == 101 and cfg.thermal.drift_limit_px == 0.75


# -- the curve used to place stations --------------------------------------------------------


def test_hermite_curve_is_exact_on_a_line_and_accurate_on_a_circle():
    line = np.c_[np.linspace(0.0, 3.0, 7), np.linspace(1.0, 5.0, 7)]
    c = hermite_curve(line)
    assert c.length == pytest.approx(5.0, abs=1e-12)
    pts, tan, _ = c.at_lengths(np.array([0.0, 1.25, 5.0]))
    np.testing.assert_allclose(pts, [[0.0, 1.0], [0.75, 2.0], [3.0, 5.0]], atol=1e-12)
    np.testing.assert_allclose(tan, np.tile([0.6, 0.8], (3, 1)), atol=1e-12)
    # quarter circle of radius 10, 50 knots: arc length and midpoint to ~1e-6 relative
    a = np.linspace(0.0, 0.5 * math.pi, 50)
    circle = 10.0 * np.c_[np.cos(a), np.sin(a)]
    c = hermite_curve(circle, np.array([0.0, 1.0]), np.array([-1.0, 0.0]))
    assert c.length == pytest.approx(5.0 * math.pi, rel=2e-6)
    pts, _, _ = c.at_lengths(np.array([2.5 * math.pi]))
    np.testing.assert_allclose(pts[0], 10.0 * np.array([math.cos(math.pi / 4), math.sin(math.pi / 4)]), atol=1e-4)
    with pytest.raises(ValueError, match="coincide"):
        hermite_curve(np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0]]))


# -- the default scene -------------------------------------------------------------------------


def test_default_scene_acquisition_meets_the_accuracy_target(up_frame, up_track):
    eq, _ = up_frame
    trk, det = up_track
    assert trk.found and trk.flags == () and det.mode == "acquire"
    assert trk.n == CFG.n_stations and trk.valid.all()
    np.testing.assert_allclose(trk.s, np.linspace(-0.5, 0.5, CFG.n_stations))
    err = errors_px(trk, eq)
    away = np.abs(trk.s) < AWAY
    assert ps.rms(err[away]) <= 0.1
    assert err.max() <= 0.3
    assert trk.quality > 0.9
    # the measured length of the strip between the clamps (inextensible elastica: L)
    assert det.length_mm == pytest.approx(ps.L_MM, abs=0.01)
    assert det.labelling == "normalised" and det.polarity == 1
    # the apparent band width matches the geometry (0.6 mm at ~40 px/mm)
    assert trk.width_px == pytest.approx(float(np.median(det.expected_width_px)), rel=0.02)
    # end stations are the clamp points
    assert det.station_flags[0] & ST_CLAMP and det.station_flags[-1] & ST_CLAMP


def test_following_a_moved_strip_converges_to_the_new_shape(up_frame, up_track):
    eq, img = up_frame
    trk, _ = up_track
    # a prior from a lower arch: the strip has risen by up to ~11 px since
    prior_world = ps.world_mm(eq, trk.s) * np.array([1.0, 0.9])
    prior = Track(trk.s, CAM.world_to_pixel(prior_world), trk.tangent_rad, trk.valid, trk.width_px, 1.0)
    out, det = track_with_details(img, prior, GEO, CAM, CFG)
    assert det.mode == "follow" and out.flags == () and det.passes >= 2
    assert ps.rms(errors_px(out, eq)[np.abs(out.s) < AWAY]) <= 0.1
    # following an unmoved strip takes one pass and gives the same answer
    again, det2 = track_with_details(img, out, GEO, CAM, CFG)
    assert det2.passes == 1
    assert np.max(np.linalg.norm(again.xy_px - out.xy_px, axis=1)) < 0.05


@pytest.mark.parametrize("kind,eps", [("down", ps.EPS), ("midsnap", ps.EPS), ("midsnap-down", ps.EPS),
                                      ("up", 0.15), ("midsnap", 0.15)])
def test_up_down_and_mid_snap_shapes(kind, eps):
    eq = ps.arch(kind, eps)
    img = ps.render_visible(ps.stations_mm(eq), seed=2, eps=eps)
    cam = ps.rig(eps).visible
    trk = track(img, None, ps.geometry(eps), cam, CFG)
    assert trk.found and trk.flags == () and trk.valid.all()
    err = errors_px(trk, eq, cam)
    assert ps.rms(err[np.abs(trk.s) < AWAY]) <= 0.1
    assert err.max() <= 0.3


def test_a_bright_strip_is_found_with_auto_polarity():
    eq = ps.arch("up")
    bright = VisibleSettings(strip_level=0.85, background_level=0.25, clamp_level=0.5)
    img = ps.render_visible(ps.stations_mm(eq), seed=3, settings=bright)
    trk, det = track_with_details(img, None, GEO, CAM, CFG)
    assert trk.found and det.polarity == -1
    assert ps.rms(errors_px(trk, eq)[np.abs(trk.s) < AWAY]) <= 0.1
    # told the wrong polarity it does not report the bright strip as a dark one
    wrong = track(img, None, GEO, CAM, TrackingConfig(polarity="dark"))
    assert not wrong.found or ps.rms(errors_px(wrong, eq)[wrong.valid]) <= 0.1


def test_rejects_frames_that_are_not_mono_frames_of_the_camera():
    with pytest.raises(ValueError, match="shape"):
        track(np.zeros((480, 640), np.uint8), None, GEO, CAM, CFG)
    with pytest.raises(ValueError, match="mono"):
        track(np.zeros((1080, 1920, 3), np.uint8), None, GEO, CAM, CFG)


# -- hard cases -------------------------------------------------------------------------------


def _swept_distance(trk: Track, eq_from, eq_to, lam0: float, exposure: float = 0.5) -> np.ndarray:
    """Distance of each station to its material point's path during the exposure (the
    shape blends from lam0 towards eq_to over the frame; the exposure is the last part)."""
    lams = np.linspace(1.0 - exposure, 1.0, 41)
    a = ps.world_mm(eq_from, trk.s)
    b = ps.world_mm(eq_to, trk.s)
    start = (1.0 - lam0) * a + lam0 * b
    cand = np.stack([CAM.world_to_pixel((1.0 - lam) * start + lam * b) for lam in lams])
    return np.linalg.norm(cand - trk.xy_px[None], axis=2).min(axis=0)


def test_slow_motion_gives_the_mid_exposure_position():
    eq = ps.arch("up")
    cur = ps.stations_mm(eq)
    before = cur * np.array([1.0, 0.97])  # ~3 px lower one frame interval earlier
    prev = track(ps.render_visible(before, seed=4), None, GEO, CAM, CFG)
    trk = track(ps.render_visible(cur, seed=5, previous_mm=before), prev, GEO, CAM, CFG)
    assert trk.found and trk.valid.all() and "motion-blur" not in trk.flags
    s = trk.s
    mid = CAM.world_to_pixel(0.25 * ps.world_mm(eq, s) * np.array([1.0, 0.97]) + 0.75 * ps.world_mm(eq, s))
    assert ps.rms(np.linalg.norm(trk.xy_px - mid, axis=1)[np.abs(s) < AWAY]) <= 0.1


@pytest.mark.parametrize("lam0", [0.0, 0.8])
def test_snap_through_motion_blur_is_flagged_never_garbage(lam0):
    up, down = ps.arch("up"), ps.arch("down")
    start = ps.blend_mm(up, down, lam0)
    prev = track(ps.render_visible(start, seed=6), None, GEO, CAM, CFG)
    img = ps.render_visible(ps.stations_mm(down), seed=7, previous_mm=start)
    trk = track(img, prev, GEO, CAM, CFG)
    if trk.found:
        assert "motion-blur" in trk.flags
        assert trk.quality < 0.6
        # every station it calls valid lies on its material point's path during the exposure
        assert np.all(_swept_distance(trk, up, down, lam0)[trk.valid] <= 0.5)
    else:
        assert trk.flags == ("lost",) and not trk.valid.any()


def test_clamp_occlusion_near_the_ends():
    overhang = 1.5  # mm of strip hidden behind each clamp
    eq = ps.arch("up")
    img = ps.render_visible(ps.stations_mm(eq), seed=8, clamp_overhang_mm=overhang)
    trk, det = track_with_details(img, None, GEO, CAM, CFG)
    assert trk.found and "occluded" in trk.flags
    hidden = ~ps.truth_visible(CAM, eq, trk.s, ps.rig(clamp_overhang_mm=overhang).clamps)
    clamp_points = (det.station_flags & ST_CLAMP) != 0
    assert hidden.sum() >= 10
    assert not trk.valid[hidden & ~clamp_points].any()
    assert all("no-edges" in station_reasons(int(b)) or "gap" in station_reasons(int(b))
               for b in det.station_flags[hidden & ~clamp_points])
    err = errors_px(trk, eq)
    assert ps.rms(err[trk.valid & (np.abs(trk.s) < AWAY)]) <= 0.1
    assert err[trk.valid].max() <= 0.3
    # the hidden part is bridged from the clamp: still close (not trusted, but not wild)
    assert err[hidden].max() <= 1.0


def test_low_contrast_and_uneven_background():
    eq = ps.arch("up")
    low = VisibleSettings(strip_level=0.50, background_level=0.62, gradient_x=0.5, gradient_y=0.3,
                          vignetting=0.35, texture_rms=0.06, texture_scale_px=25.0)
    img = ps.render_visible(ps.stations_mm(eq), seed=9, settings=low)
    trk, det = track_with_details(img, None, GEO, CAM, CFG)
    assert trk.found and trk.valid.mean() > 0.9
    err = errors_px(trk, eq)
    # contrast 0.12 of full scale against a 6 % texture: stated tolerance 0.15 px RMS
    assert ps.rms(err[trk.valid & (np.abs(trk.s) < AWAY)]) <= 0.15
    assert err[trk.valid].max() <= 0.5
    follow = track(img, trk, GEO, CAM, CFG)
    assert ps.rms(errors_px(follow, eq)[follow.valid & (np.abs(follow.s) < AWAY)]) <= 0.15


@pytest.mark.parametrize("margin_px", [0.0, 4.0])
def test_stray_projector_light_on_the_strip(margin_px):
    """The projector lights stations 0.1 +- 0.2 L along the true track (the loop's mask,
    labctl.mask.draw_mask, with the given margin beyond the strip's edges)."""
    eq = ps.arch("up")
    s = GEO.stations(CFG.n_stations)
    xy = ps.truth_px(CAM, eq, s)
    lit = np.abs(s - 0.1) < 0.2
    proj = np.zeros(RIG.projector.shape, np.uint8)
    draw_mask(lit, xy, 12.0 + margin_px, lambda p: RIG.projector.world_to_pixel(CAM.pixel_to_world(p)), proj)
    img = ps.render_visible(ps.stations_mm(eq), seed=10, projector_image=proj)
    trk = track(img, None, GEO, CAM, CFG)
    assert trk.found and trk.valid.all()
    err = errors_px(trk, eq)
    assert ps.rms(err[lit]) <= 0.1
    assert ps.rms(err[np.abs(trk.s) < AWAY]) <= 0.1


def test_strip_lost_and_reacquired(up_track):
    trk0, _ = up_track
    blank = ps.render_visible(None, seed=11)
    lost, det = track_with_details(blank, trk0, GEO, CAM, CFG)
    assert not lost.found and lost.flags == ("lost",) and not lost.valid.any() and lost.quality == 0.0
    # the strip comes back, in the other state
    down = ps.arch("down")
    img = ps.render_visible(ps.stations_mm(down), seed=12)
    back, det = track_with_details(img, lost, GEO, CAM, CFG)
    assert back.found and det.mode == "acquire" and back.flags == ()
    assert ps.rms(errors_px(back, down)[np.abs(back.s) < AWAY]) <= 0.1
    # following from the up state into a frame of the down state: the follow fails and
    # the same call re-acquires
    jumped, det = track_with_details(img, trk0, GEO, CAM, CFG)
    assert jumped.found and det.mode == "reacquire" and "reacquired" in jumped.flags
    assert ps.rms(errors_px(jumped, down)[np.abs(jumped.s) < AWAY]) <= 0.1


@pytest.mark.parametrize("shift_mm", [6.0, 10.0])
def test_strip_partly_out_of_frame(shift_mm):
    eq = ps.arch("up")
    cam = ps.shifted_visible(shift_mm)
    img = ps.render_visible(ps.stations_mm(eq), seed=13, camera=cam)
    trk, det = track_with_details(img, None, GEO, cam, CFG)
    assert trk.found and "partly-out" in trk.flags
    out = ~ps.truth_visible(cam, eq, trk.s)
    assert out.sum() >= 8
    clamp_points = (det.station_flags & ST_CLAMP) != 0
    assert not trk.valid[out & ~clamp_points].any()
    err = errors_px(trk, eq, cam)
    assert ps.rms(err[trk.valid & (np.abs(trk.s) < AWAY)]) <= 0.1
    assert err[trk.valid].max() <= 0.3
    if shift_mm >= 10.0:
        # too much unseen to count arc length across it: nominal length from the seen clamp
        assert "nominal-length" in trk.flags and np.all(det.station_flags[out & ~clamp_points] & ST_GAP)
    follow = track(img, trk, GEO, cam, CFG)
    assert "partly-out" in follow.flags
    assert ps.rms(errors_px(follow, eq, cam)[follow.valid & (np.abs(follow.s) < AWAY)]) <= 0.1


def test_stages_accept_the_whole_perception_config_and_reuse_world_positions(up_frame, up_track):
    from labctl.perception import PerceptionConfig, measure_shape
    from labctl.perception.tracking import track_world_mm

    eq, img = up_frame
    trk0, _ = up_track
    cfg = PerceptionConfig(tracking=TrackingConfig(n_stations=101))
    assert cfg.n_stations == 101
    trk = track(img, None, GEO, CAM, cfg)
    assert trk.n == 101 and trk.found
    assert measure_shape(trk, GEO, CAM, cfg).state == 1
    with pytest.raises(TypeError, match="TrackingConfig"):
        track(img, None, GEO, CAM, object())
    # the world positions remembered for a returned track are those of its pixels
    world = track_world_mm(trk0, CAM)
    np.testing.assert_allclose(world, CAM.pixel_to_world(trk0.xy_px), atol=1e-9)
    assert not world.flags.writeable
    # a track built elsewhere (or a copy) is converted afresh, never confused with another
    copy = Track(trk0.s, trk0.xy_px + 5.0, trk0.tangent_rad, trk0.valid, trk0.width_px, trk0.quality)
    np.testing.assert_allclose(track_world_mm(copy, CAM), CAM.pixel_to_world(copy.xy_px), atol=1e-12)
    # following from a track with other stations resamples it by its labels
    out = track(img, trk, GEO, CAM, CFG)
    assert out.n == CFG.n_stations and ps.rms(errors_px(out, eq)[np.abs(out.s) < AWAY]) <= 0.1


# -- the profile analysis on frames of known truth -------------------------------------------
# An analytic band across the frame: rows v, a dark (or bright) band between a = v0 - w/2
# and b = v0 + w/2 with Gaussian-blurred edges of sigma px (the image of a step through a
# Gaussian PSF), levels ``above`` the band, ``strip`` on it, ``below`` it. The profiles run
# down the columns (normal (0, 1)), so the truth is the band's centre v0 and width w.


def _band_frame(v0: float, width: float, sigma: float = 1.0, above: float = 200.0, strip: float = 80.0,
                below: float | None = None, noise: float = 0.0, seed: int = 0, shape=(160, 400)) -> np.ndarray:
    from scipy.special import ndtr

    below = above if below is None else below
    v = np.arange(shape[0], dtype=np.float64)[:, None]
    a, b = v0 - 0.5 * width, v0 + 0.5 * width
    img = above + (strip - above) * ndtr((v - a) / sigma) + (below - strip) * ndtr((v - b) / sigma)
    img = np.broadcast_to(img, shape).copy()
    if noise:
        img += np.random.default_rng(seed).normal(0.0, noise, shape)
    return img.astype(np.float32)


_U = np.arange(40.0, 361.0, 4.0)  # the stations' columns


def _profiles(img, v_centre, half_w, cfg=CFG, hint=0, search_px=10.0, noise=None, u=_U):
    from labctl.perception.tracking import _measure_profiles

    centres = np.c_[u, np.full(u.size, float(v_centre))]
    normals = np.tile([0.0, 1.0], (u.size, 1))
    return _measure_profiles(img, centres, normals, np.full(u.size, float(half_w)), search_px, cfg, hint, noise)


@pytest.mark.parametrize("lines,smooth", [(1, True), (2, True), (3, True), (5, True), (3, False), (1, False)])
@pytest.mark.parametrize("polarity", ["dark", "bright", "auto"])
def test_edge_pairs_of_an_analytic_band(lines, smooth, polarity):
    """Centre and width of a blurred band (sigma 1 px) 3.3 px off the profiles' centres,
    with 1, 2, 3, 5 lines a profile (1 px apart on pixel columns, so each line's samples are
    pixels with independent noise), smoothing on and off, every polarity setting.

    Noise-free: within 0.02 px (centre) and 0.04 px (width) of the truth (the profiles'
    linear interpolation of the blurred edges is the only error). Noise 2 DN per pixel
    (edge SNR 40-170): RMS over the stations 0.05 px (centre) and 0.1 px (width); the noise
    of one averaged profile sample 2 / sqrt(lines) DN to 15 % from the outer lines'
    difference (25 % from second differences with one line: the edges inflate it); the edge SNR the smaller
    step through the derivative filter (gain 22/32 smoothed, 1 unsmoothed) over that noise,
    to 10 %."""
    bright = polarity == "bright"
    cfg = TrackingConfig(lines_per_profile=lines, smooth_profiles=smooth, polarity=polarity, line_spacing_px=1.0)
    step = 170.0 if bright else 120.0
    for noise in (0.0, 2.0):
        img = _band_frame(83.3, 24.6, noise=noise, seed=lines, strip=230.0 if bright else 80.0,
                          above=60.0 if bright else 200.0)
        prof = _profiles(img, 80.0, 12.3, cfg, u=_U + 0.5 * (lines % 2 == 0))
        assert prof.polarity == (-1 if bright else 1)
        assert np.all(prof.status == 0), tr_reasons(prof.status)
        assert np.all(prof.spread < cfg.max_edge_spread_px)
        if not noise:
            assert np.max(np.abs(prof.offset - 3.3)) <= 0.02
            assert np.max(np.abs(prof.width - 24.6)) <= 0.04
            continue
        assert ps.rms(prof.offset - 3.3) <= 0.05
        assert ps.rms(prof.width - 24.6) <= 0.1
        assert prof.noise == pytest.approx(noise / math.sqrt(lines), rel=0.15 if lines > 1 else 0.25)
        gain = 22.0 / 32.0 if smooth else 1.0
        assert np.median(prof.snr) == pytest.approx(gain * step / prof.noise, rel=0.1)


def tr_reasons(status: np.ndarray) -> list[tuple[str, ...]]:
    return sorted({station_reasons(int(b)) for b in status})


def test_polarity_auto_picks_the_stronger_and_ties_go_to_the_hint():
    dark = _band_frame(80.0, 24.0)
    assert _profiles(dark, 80.0, 12.0, hint=-1).polarity == 1  # no tie: the hint does not matter
    bright = _band_frame(80.0, 24.0, above=60.0, strip=230.0)
    assert _profiles(bright, 80.0, 12.0, hint=1).polarity == -1
    flat = np.full((160, 400), 128.0, np.float32)
    for hint, expected in ((0, 1), (1, 1), (-1, -1)):
        prof = _profiles(flat, 80.0, 12.0, hint=hint)
        assert prof.polarity == expected
        assert np.all(prof.status & ST_NO_EDGES) and np.isnan(prof.offset).all()
    # told "dark" in a frame of a bright band: never a measured station at the truth
    wrong = _profiles(bright, 80.0, 12.0, TrackingConfig(polarity="dark"))
    assert wrong.polarity == 1
    measured = wrong.status == 0
    assert not np.any(np.abs(wrong.offset[measured]) <= 0.5)


def test_every_status_bit_of_the_profile_tests():
    from labctl.perception.tracking import ST_ASYMMETRIC, ST_BLURRED, ST_SEARCH_LIMIT, ST_WIDTH

    img = _band_frame(80.0, 24.0, noise=1.0)
    assert np.all(_profiles(img, 80.0, 12.0).status == 0)
    # the expected width 26 px for the band's 24 px at a 5 % tolerance (the edges are still
    # found: within the edge window of their predicted places)
    assert np.all(_profiles(img, 80.0, 13.0, TrackingConfig(width_tolerance=0.05)).status == ST_WIDTH)
    # one edge 5x the other's step (max_edge_asymmetry 3)
    uneven = _band_frame(80.0, 24.0, above=104.0, strip=80.0, below=200.0, noise=1.0)
    assert np.all(_profiles(uneven, 80.0, 12.0).status == ST_ASYMMETRIC)
    # edges blurred to sigma 3.5 px (spread sigma sqrt(2 pi) = 8.8 px > 6 px)
    blurred = _band_frame(80.0, 40.0, sigma=3.5, noise=0.5)
    prof = _profiles(blurred, 80.0, 20.0)
    assert np.all(prof.status == ST_BLURRED) and np.all(prof.spread > 6.0)
    # the band 13 px away, beyond the search range of 10 px: the best centre at the range's
    # end (the edges still within their windows, 3 px off)
    prof = _profiles(img, 93.0, 12.0, TrackingConfig(polarity="dark"), search_px=10.0)
    assert np.all(prof.status == ST_SEARCH_LIMIT) and np.max(np.abs(prof.offset + 13.0)) <= 0.1
    # no band: no edge pair above the noise
    assert np.all(_profiles(_band_frame(80.0, 24.0, strip=200.0, noise=1.0), 80.0, 12.0).status == ST_NO_EDGES)
    # out of frame: profiles centred beyond the frame, ones whose edge samples leave it
    # (the band at the top edge), and non-finite centres
    assert np.all(_profiles(img, 400.0, 12.0).status == ST_OUT_OF_FRAME)
    top = _band_frame(14.0, 24.0, noise=1.0)
    prof = _profiles(top, 14.0, 12.0)
    assert np.all(prof.status & ST_OUT_OF_FRAME)
    centres = np.c_[_U, np.full(_U.size, 80.0)]
    centres[5] = np.nan
    from labctl.perception.tracking import _measure_profiles

    prof = _measure_profiles(img, centres, np.tile([0.0, 1.0], (_U.size, 1)), np.full(_U.size, 12.0), 10.0, CFG, 0)
    assert np.all(prof.status == ST_OUT_OF_FRAME)
    # the profiles of the stations running off the frame's side are flagged, the others not
    wide = _profiles(img, 80.0, 12.0, u=np.arange(300.0, 420.0, 4.0))
    assert np.all((wide.status == ST_OUT_OF_FRAME) == (np.arange(300.0, 420.0, 4.0) + 1.5 > 399.0))


def test_nan_inf_and_flat_patches_fail_only_their_stations():
    """A float frame with NaN, +-inf and a saturated flat patch over the band at some
    stations: those are not measured, every other station is, at the truth."""
    img = _band_frame(83.0, 24.0, noise=1.0)
    hit = [10, 20, 30, 40, 50, 60]
    for j, value in zip(hit, (np.nan, np.inf, -np.inf, np.nan, 255.0, np.nan)):
        u = int(_U[j])
        img[60:105, u - 2:u + 3] = value
    prof = _profiles(img, 80.0, 12.0)
    failed = prof.status != 0
    assert np.all(failed[hit])
    far = np.ones(_U.size, bool)
    for j in hit:
        far[max(0, j - 2):j + 3] = False
    assert np.all(~failed[far]) and np.max(np.abs(prof.offset[far] - 3.0)) <= 0.1
    assert math.isfinite(prof.noise)
    # every sample NaN (or inf): no noise estimate (the floor 1e-6), no edges
    for value in (np.nan, np.inf):
        for lines in (1, 3):
            prof = _profiles(np.full_like(img, value), 80.0, 12.0, TrackingConfig(lines_per_profile=lines))
            assert prof.noise == 1e-6 and np.all(prof.status & (ST_NO_EDGES | ST_OUT_OF_FRAME))


def test_outliers_are_flagged_against_the_local_trend():
    from labctl.perception.tracking import ST_NO_EDGES as NO, ST_OUTLIER, _mark_outliers

    rng = np.random.default_rng(5)
    n = 201
    x = np.linspace(-1.0, 1.0, n)
    smooth = 2.0 * x + 1.5 * x ** 2 + rng.normal(0.0, 0.03, n)  # a smooth offset profile + noise 0.03 px
    offset = smooth.copy()
    spikes = [17, 90, 120, 150]
    offset[spikes] += [1.5, -2.0, 1.0, 0.8]
    status = np.zeros(n, np.uint16)
    status[[40, 41, 42]] = NO  # unmeasured stations are skipped, not counted as neighbours
    out, rms = _mark_outliers(offset, status, CFG)
    assert sorted(np.flatnonzero(out & ST_OUTLIER)) == spikes
    assert np.all(out[[40, 41, 42]] == NO)
    assert rms == pytest.approx(0.03 * math.sqrt(1.0 + 0.5 / 2.0), rel=0.25)  # d - mean of 2 neighbours' pairs
    # a step of 0.4 px (below outlier_px) is no outlier; fewer than 5 measured: nothing
    step = smooth + np.where(x > 0, 0.4, 0.0)
    assert not np.any(_mark_outliers(step, np.zeros(n, np.uint16), CFG)[0] & ST_OUTLIER)
    few = np.full(n, NO, np.uint16)
    few[:4] = 0
    st, rms = _mark_outliers(offset, few, CFG)
    assert np.array_equal(st, few) and math.isnan(rms)


# -- stations on the curve through measured points, against an analytic shape ---------------


def _cosine_arch(geo, n_dense: int = 200001):
    """A flat-ended arch y = H (1 - cos(2 pi (x - x_left) / span)) / 2 between the clamps,
    H chosen so that its arc length is the strip's length L (bisection on a dense
    trapezoid sum); returns a function: arc length from the left clamp (mm) -> (x, y) mm."""
    x0, x1 = float(geo.left_clamp_mm[0]), float(geo.right_clamp_mm[0])
    x = np.linspace(x0, x1, n_dense)

    def arc(height):
        y = 0.5 * height * (1.0 - np.cos(2.0 * math.pi * (x - x0) / (x1 - x0)))
        return y, np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])

    lo, hi = 0.0, geo.length_mm
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if arc(mid)[1][-1] < geo.length_mm else (lo, mid)
    y, cum = arc(0.5 * (lo + hi))
    return lambda S: np.c_[np.interp(S, cum, x), np.interp(S, cum, y)]


def test_stations_from_measured_points_gaps_and_labellings():
    """_place_stations on the exact points of an inextensible flat-ended arch (arc length
    L): all measured, a lone failure, a gap in the middle, short and long unseen stretches
    next to a clamp, a point stepping backwards, coincident points, too few points.
    Positions against the arch's points at the stations' arc lengths: 1e-3 mm where
    measured or bridged between close neighbours (the Hermite curve through 0.2 mm spaced
    knots is ~1e-6 mm off; the dense reference's own error is ~1e-5 mm), 0.05 mm across an
    unseen stretch next to a clamp (bridged from the clamp's tangent)."""
    from labctl.perception.tracking import ST_INTERPOLATED, ST_OUTLIER, _place_stations, _stations

    geo = GEO
    n = CFG.n_stations
    s = _stations(geo, n)
    truth = _cosine_arch(geo)((s + 0.5) * geo.length_mm)

    def place(measured, points=truth, cfg=CFG):
        flags = np.where(measured, 0, ST_NO_EDGES).astype(np.uint16)
        return _place_stations(points, measured, flags, geo, s, cfg)

    def err(st):
        return np.linalg.norm(st.world_mm - truth, axis=1)

    everything = np.ones(n, bool)
    st = place(everything)
    assert st.labelling == "normalised" and st.valid.all()
    assert st.length_mm == pytest.approx(geo.length_mm, abs=1e-4)
    assert err(st).max() <= 1e-3
    assert (np.array_equal(np.flatnonzero(st.flags & ST_CLAMP), [0, n - 1])
            and not np.any(st.flags & ~np.uint16(ST_CLAMP)))
    # a lone failed station: bridged between its neighbours, valid
    lone = everything.copy()
    lone[77] = False
    st = place(lone)
    assert st.flags[77] == ST_NO_EDGES | ST_INTERPOLATED and st.valid[77] and err(st).max() <= 1e-3
    # a gap of 0.1 L in the middle: unseen; arc length counted from each clamp up to it
    gap = everything.copy()
    gap[90:110] = False
    st = place(gap)
    assert st.labelling == "nominal-both"
    in_gap = (st.flags & ST_GAP) != 0
    assert np.array_equal(np.flatnonzero(in_gap), np.arange(90, 110)) and not st.valid[in_gap].any()
    assert st.valid[~in_gap].all() and err(st)[~in_gap].max() <= 1e-3
    # 0.06 L unseen next to the left clamp (under clamp_bridge_L = 0.08): bridged, labels
    # by the measured length; its stations are flagged, not trusted
    near = everything.copy()
    near[1:13] = False
    st = place(near)
    assert st.labelling == "normalised"
    assert np.all(st.flags[1:13] & ST_GAP) and not st.valid[1:13].any() and st.valid[13:].all()
    assert err(st)[13:].max() <= 1e-3 and err(st)[1:13].max() <= 0.05
    # 0.15 L unseen next to the left clamp: too long to bridge; nominal length from the right
    # clamp (and from the left for the clamp point itself, at arc length 0: "both")
    far = everything.copy()
    far[1:31] = False
    st = place(far)
    assert st.labelling == "nominal-both" and st.valid[0] and st.valid[31:].all()
    assert np.all(st.flags[1:31] & ST_GAP) and not st.valid[1:31].any()
    assert err(st)[31:].max() <= 1e-3
    # a point 1 mm back along the strip is dropped (ST_OUTLIER), the station bridged
    back = truth.copy()
    back[120] = _cosine_arch(geo)(np.array([(s[120] + 0.5) * geo.length_mm - 1.0]))[0]
    st = place(everything, back)
    # (with the neighbour before it, whose local tangent the fold turned back)
    dropped = np.flatnonzero(st.flags & ST_OUTLIER)
    assert 120 in dropped and set(dropped) <= {119, 120, 121}
    assert err(st).max() <= 1e-3
    # two stations at the same point: one is dropped
    same = truth.copy()
    same[60] = same[59]
    st = place(everything, same)
    assert np.count_nonzero(st.flags[59:61] & ST_OUTLIER) == 1
    # fewer than two points between the clamps: no curve
    one = np.zeros(n, bool)
    one[100] = True
    assert place(one) is None
