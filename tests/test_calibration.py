"""Calibration procedures (calibration/, labctl calibrate): patterns, detection, matching, fits,
and each procedure on the simulated rig against the simulator's truth.

The simulated rig is calibrated once (``labctl calibrate all`` through the CLI, kbar(T) with
coarser steps than the default to keep the suite fast) and the files it writes are compared
with the scene's true mappings and material curve; the procedures never see the truth.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from calibration.detect import Blobs, MatchError, detect_blobs, match_marked_grid, normalised_difference
from calibration.fit import FitError, fit_homography, fit_plane_camera
from calibration.kbar_curve import arc_positions, fit_monotone_curve, fit_plateau_curvature
from calibration.patterns import MarkedGrid, card_layout_from_section, projector_dot_grid, world_dot_pattern
from labctl.calibration_files import (CalibrationRejected, Header, load_calibration_set, load_plane_camera,
                                      save_plane_camera)
from labctl.cli import main
from labctl.config import Section
from labctl.errors import ConfigError
from labctl.geometry import Homography, PlaneCamera
from sim.optics import default_rig_optics
from sim.scene import load_scene, scene_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = ROOT / "examples" / "rigs" / "sim.yaml"
SCENE = ROOT / "examples" / "scenes" / "default.yaml"


def _strip_region(n: int = 25) -> np.ndarray:
    """World points (mm) over the region the loop uses: the clamp line and the arch above/below."""
    x, y = np.meshgrid(np.linspace(0.0, 39.5, n), np.linspace(-6.0, 10.0, n))
    return np.stack([x, y], axis=-1).reshape(-1, 2)


# -- patterns ----------------------------------------------------------------------------------


def test_marked_grid_indexing_and_validation():
    g = MarkedGrid(5, 4, (2.0, 2.0), (1.0, -3.0), (1, 1))
    ij = g.indices()
    assert ij.shape == (20, 2) and tuple(ij[7]) == (2, 1)
    assert np.allclose(g.positions()[7], [5.0, -1.0])
    assert g.is_marker().sum() == 3 and set(map(tuple, ij[g.is_marker()])) == {(1, 1), (3, 1), (1, 2)}
    with pytest.raises(ValueError, match="differ"):  # sides 2 x 1 and 2 would be equal
        MarkedGrid(5, 4, (1.0, 2.0), (0.0, 0.0), (0, 0))
    with pytest.raises(ValueError, match="inside"):
        MarkedGrid(5, 4, (2.0, 2.0), (0.0, 0.0), (3, 0))


def test_projector_dots_light_centroids_are_exact():
    pat = projector_dot_grid()
    img, light = pat.image()
    assert img.shape == (1080, 1920) and img.dtype == np.uint8
    # integer centres and symmetric discs: the lit pixels' centroid is the centre
    assert np.abs(light - pat.centres_px).max() < 1e-9
    # a dot's lit pixels are exactly those within its radius
    u, v = pat.centres_px[0].astype(int)
    r = int(pat.radius_px)
    assert img[v, u + r] == 255 and img[v, u + r + 1] == 0
    # world placement: dots leaving the image are not drawn
    cam = default_rig_optics().projector
    g = MarkedGrid(30, 3, (2.0, 2.0), (-10.0, 0.0), (10, 0))
    wp = world_dot_pattern(g, cam.world_to_pixel, 12.0, 20.0)
    assert not wp.drawn[0] and wp.drawn[g.is_marker()].all()
    _, light = wp.image()
    assert np.isnan(light[~wp.drawn]).all()


def test_card_layout_from_section_names_bad_fields():
    good = {"columns": 27, "rows": 15, "pitch_mm": 2.0, "origin_mm": [-6, -14], "marker": [12, 7]}
    card = card_layout_from_section(Section(good, "card.yaml"))
    assert card.grid.size == 405 and card.dots_mm()[0].tolist() == [-6.0, -14.0]
    with pytest.raises(ConfigError, match=r"card.yaml: marker.*whole numbers"):
        card_layout_from_section(Section({**good, "marker": [12.5, 7]}, "card.yaml"))
    with pytest.raises(ConfigError, match=r"card.yaml: spacing.*unknown field"):
        card_layout_from_section(Section({**good, "spacing": 2}, "card.yaml"))
    with pytest.raises(ConfigError, match="card.yaml"):
        card_layout_from_section(Section({**good, "marker": [26, 7]}, "card.yaml"))


# -- detection and matching --------------------------------------------------------------------


def _gaussian_image(centres: np.ndarray, sigma: float, shape=(200, 300), noise=0.01, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v, u = np.mgrid[0 : shape[0], 0 : shape[1]].astype(float)
    img = np.zeros(shape)
    for cu, cv in centres:
        img += np.exp(-((u - cu) ** 2 + (v - cv) ** 2) / (2 * sigma**2))
    return (img + rng.normal(0.0, noise, shape)).astype(np.float32)


def test_detect_blobs_is_subpixel_and_drops_cut_blobs():
    rng = np.random.default_rng(1)
    centres = np.stack([rng.uniform(20, 280, 30), rng.uniform(20, 180, 30)], axis=1)
    # keep them apart
    keep = [0]
    for k in range(1, 30):
        if np.min(np.linalg.norm(centres[keep] - centres[k], axis=1)) > 15:
            keep.append(k)
    centres = centres[keep]
    edge = np.array([[1.0, 100.0]])  # cut by the image border
    for noise in (0.0, 0.01):
        img = _gaussian_image(np.vstack([centres, edge]), 2.0, noise=noise)
        blobs = detect_blobs(img, 0.3, min_area_px=4)
        assert blobs.n == centres.shape[0]
        nearest = np.argmin(np.linalg.norm(blobs.xy_px[:, None, :] - centres[None, :, :], axis=2), axis=1)
        err = blobs.xy_px - centres[nearest]
        if noise == 0.0:
            assert np.abs(err).max() < 2e-3  # no bias from the threshold, the window or the pixel grid
            # second moments within the window (truncated at ~3 sigma): a size and shape measure
            assert np.all(np.abs(blobs.sigma_px - 2.0) < 0.1) and np.all(blobs.elongation < 1.05)
        else:
            # the noise limit of a first moment over the disc window (radius R = threshold radius
            # + pad): per axis noise * sqrt(pi R^4 / 4) / mass, mass = 2 pi sigma^2
            r = 2.0 * math.sqrt(2.0 * math.log(1 / 0.3)) + 3.0
            limit = noise * math.sqrt(math.pi * r**4 / 4.0) / (2 * math.pi * 4.0)
            assert np.sqrt(np.mean(err**2)) < 1.5 * limit


def test_normalised_difference_removes_reflectance():
    rng = np.random.default_rng(2)
    refl = rng.uniform(0.2, 1.0, (50, 60)).astype(np.float32)
    pattern = np.zeros((50, 60), dtype=np.float32)
    pattern[10:20, 10:30] = 1.0
    dark = 10.0 * refl
    flat = dark + 100.0 * refl
    lit = dark + 100.0 * refl * pattern
    n = normalised_difference(lit, dark, flat, 5.0)
    assert np.allclose(n, pattern, atol=1e-5)
    assert normalised_difference(lit, dark, dark, 5.0).max() == 0.0  # no contrast: nothing used


def _project_grid(grid: MarkedGrid, h: np.ndarray, marker_mass=3.0):
    pts = Homography(h).apply(grid.positions())
    mass = np.where(grid.is_marker(), marker_mass, 1.0)
    return pts, mass


def _blobs(xy, mass):
    n = xy.shape[0]
    return Blobs(np.asarray(xy, float), np.asarray(mass) * 50, np.asarray(mass, float), np.ones(n), np.ones(n),
                 np.ones(n))


@pytest.mark.parametrize("mirror", [False, True])
def test_match_marked_grid_under_rotation_mirroring_perspective_and_clutter(mirror):
    grid = MarkedGrid(14, 9, (2.0, 2.0), (0.0, 0.0), (5, 3))
    c, s = math.cos(2.6), math.sin(2.6)  # 149 degrees
    h = np.array([[40 * c, -40 * s, 900.0], [40 * s, 40 * c, 500.0], [2e-3, -1.5e-3, 1.0]])
    if mirror:
        h = h @ np.diag([1.0, -1.0, 1.0])
    xy, mass = _project_grid(grid, h)
    rng = np.random.default_rng(3)
    xy = xy + rng.normal(0, 0.05, xy.shape)
    missing = rng.choice(np.flatnonzero(~grid.is_marker()), 15, replace=False)
    keep = np.setdiff1d(np.arange(grid.size), missing)
    clutter = rng.uniform(xy.min(0), xy.max(0), (10, 2))
    all_xy = np.vstack([xy[keep], clutter])
    all_mass = np.concatenate([mass[keep], np.full(10, 1.0)])
    m = match_marked_grid(_blobs(all_xy, all_mass), grid)
    # every matched dot is the right one; clutter far from grid points is not matched
    true_idx = np.concatenate([keep, np.full(10, -1)])
    assert np.array_equal(true_idx[m.blob_index], m.grid_index)
    assert m.n >= keep.size - 2
    # without the markers' signal there is no indexing
    with pytest.raises(MatchError, match="marker"):
        match_marked_grid(_blobs(xy, np.ones(grid.size)), grid)


# -- fits --------------------------------------------------------------------------------------------


def test_fit_homography_recovers_truth_rejects_outliers_and_refuses_degenerate_points():
    rng = np.random.default_rng(4)
    h = np.array([[48.0, 0.5, 960.0], [-0.3, -47.0, 540.0], [1e-4, 2e-4, 1.0]])
    src = rng.uniform([-1, -11], [40, 11], (150, 2))
    dst = Homography(h).apply(src) + rng.normal(0, 0.03, (150, 2))
    dst[:6] += rng.uniform(5, 40, (6, 2))
    fit = fit_homography(src, dst, ransac_threshold=3.0)
    assert not fit.inliers[:6].any() and fit.inliers[6:].all()
    grid = np.stack(np.meshgrid(np.linspace(0, 39, 10), np.linspace(-10, 10, 10)), -1).reshape(-1, 2)
    # an 8-parameter fit from 144 points with 0.03 px noise predicts to ~0.03 sqrt(8 / 144) per
    # axis (0.007 px) near the data's centre, a few times that at its corners
    assert np.abs(fit.homography.apply(grid) - Homography(h).apply(grid)).max() < 0.04
    assert 0.03 < fit.stats.rms < 0.06  # the noise, sqrt(2) x 0.03 for 2-D residuals
    with pytest.raises(FitError):
        line = np.stack([np.linspace(0, 10, 20), np.zeros(20)], axis=1)
        fit_homography(line, line * 2.0, ransac_threshold=1.0)
    with pytest.raises(FitError, match="at least 4"):
        fit_homography(src[:3], dst[:3], ransac_threshold=1.0)


def test_fit_plane_camera_recovers_the_thermal_lens():
    """The simulated Lepton has ~4 px of barrel distortion at the corners: a homography cannot
    fit it, the radial model recovers the camera to well under 0.01 px with 0.02 px of noise."""
    cam = default_rig_optics().thermal
    rng = np.random.default_rng(5)
    world = np.stack(np.meshgrid(np.linspace(-2, 41, 16), np.linspace(-14, 14, 11)), -1).reshape(-1, 2)
    px = cam.world_to_pixel(world)
    ok = cam.contains(px, 1.0)
    world, px = world[ok], px[ok] + rng.normal(0, 0.02, (ok.sum(), 2))
    fit = fit_plane_camera(world, px, (160, 120), distortion="radial2")
    g = _strip_region()
    assert np.abs(fit.camera.world_to_pixel(g) - cam.world_to_pixel(g)).max() < 0.01
    flat = fit_plane_camera(world, px, (160, 120), distortion="none")
    assert flat.stats.max > 0.5 and fit.stats.max < 0.1
    with pytest.raises(ValueError, match="distortion"):
        fit_plane_camera(world, px, (160, 120), distortion="fisheye")


# -- kbar(T) numerics ----------------------------------------------------------------------------


def test_monotone_curve_pools_violations_and_is_strictly_monotone():
    t = np.array([20.0, 22.0, 24.0, 26.0, 30.0, 35.0, 40.0, 45.0, 50.0])
    k = np.array([-5.20, -5.21, -5.19, -5.20, -5.0, -4.4, -3.0, -1.5, -0.5])  # noise in the flat part
    fit = fit_monotone_curve(t, k)
    assert fit.increasing and np.all(np.diff(fit.kbars_per_L) > 0) and np.all(np.diff(fit.temps_c) > 0)
    assert fit.temps_c.size < t.size  # the flat part pooled
    assert fit.max < 0.02  # pooling moves points by at most their scatter
    assert np.allclose(fit(t[4:]), k[4:])  # monotone points are kept as they are
    assert np.isnan(fit.loo_residuals[[0, -1]]).all() and np.isfinite(fit.loo_residuals[1:-1]).all()
    from labctl.kbar_curve import KbarCurve

    KbarCurve(fit.temps_c, fit.kbars_per_L, "s", "2026-01-01")  # a valid curve file's points
    with pytest.raises(ValueError, match="single value"):
        fit_monotone_curve(np.array([1.0, 2.0, 3.0]), np.array([3.0, 2.0, 1.0]), increasing=True)


def test_arc_positions_and_plateau_curvature_are_exact():
    # a circle: piecewise-constant curvature is exact for any node count
    th = np.linspace(0.3, 0.3 - 1.2, 7)  # kappa = -1.2 / 10 per mm
    s = np.linspace(0.0, 10.0, 23)
    p = arc_positions(th, 10.0, np.zeros(2), s)
    r = 10.0 / 1.2
    centre = np.array([0.0, 0.0]) + r * np.array([math.sin(0.3), -math.cos(0.3)])
    assert np.abs(np.linalg.norm(p - centre, axis=1) - r).max() < 1e-12
    # curvature linear in a (non-linear) temperature profile: recovered exactly at T_ref
    s = np.linspace(6.0, 12.0, 30)
    temp = 40.0 - 2.0 * np.exp(-(s - 6.0) / 1.5)
    kappa = -0.07 + 0.004 * (temp - temp.mean())
    fine = np.linspace(0, 12.0, 12001)
    kf = np.interp(fine, s, kappa)
    theta = 0.5 + np.concatenate([[0], np.cumsum(0.5 * (kf[1:] + kf[:-1]) * np.diff(fine))])
    xy = arc_positions(theta, 12.0, np.zeros(2), s)
    a, sem, b, rms = fit_plateau_curvature(s, xy, temp)
    assert abs(a - (-0.07)) < 1e-6 and abs(b - 0.004) < 1e-5 and rms < 1e-6


# -- the simulated rig, calibrated by `labctl calibrate all` --------------------------------------


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    out = tmp_path_factory.mktemp("calibration")
    code = main(["calibrate", "all", "--rig", str(SIM_RIG), "--out", str(out), "--quiet", "--kbar-max-step", "1.0",
                 "--kbar-t-max", "65", "--flashes", "10"])
    assert code == 0
    return out, default_rig_optics(), load_scene(SCENE)


def test_calibrate_all_writes_a_set_the_loop_loads(calibrated):
    out, _, scene = calibrated
    names = {p.name for p in out.iterdir()}
    assert {"visible.yaml", "projector.yaml", "thermal.yaml", "kbar_T.yaml", "kbar_T.report.yaml",
            "latency.yaml"} <= names
    cal = load_calibration_set(out)
    assert set(cal.headers) == {"visible", "projector", "thermal", "latency", "kbar_T"}  # kbar_T: the fit report
    for h in cal.headers.values():
        assert h.rig == "sim-default" and all(h.residuals[k] <= v for k, v in h.limits.items())
    assert 0.02 < cal.latency_s < 0.06
    lo, hi = cal.kbar_curve.temp_range_c
    assert lo < scene.heat.ambient_c + 0.5 and hi > 60.0
    report = yaml.safe_load((out / "kbar_T.report.yaml").read_text())
    assert report["kind"] == "kbar-calibration" and report["rig"] == "sim-default"
    assert len(report["points"]) >= 10


def test_visible_camera_recovers_the_truth(calibrated):
    out, truth, _ = calibrated
    cam, header = load_plane_camera(out / "visible.yaml")
    g = _strip_region()
    err = np.abs(cam.world_to_pixel(g) - truth.visible.world_to_pixel(g)).max()
    assert err < 0.01  # measured 0.003 px
    assert header.summary["points"] > 250 and header.residuals["rms_px"] < 0.02


def test_projector_recovers_the_truth(calibrated):
    out, truth, _ = calibrated
    cam, header = load_plane_camera(out / "projector.yaml")
    vis, _ = load_plane_camera(out / "visible.yaml")
    g = _strip_region()
    assert np.abs(cam.world_to_pixel(g) - truth.projector.world_to_pixel(g)).max() < 0.02  # measured 0.005 px
    # the loop's composition: visible px -> projector px
    px = truth.visible.world_to_pixel(g)
    composed = cam.world_to_pixel(vis.pixel_to_world(px))
    assert np.abs(composed - truth.projector.world_to_pixel(g)).max() < 0.03
    r = header.residuals
    assert r["rms_px"] < 0.05 and r["rms_camera_px"] < 0.05 and r["rms_mm"] < 1e-3


def test_thermal_camera_recovers_the_truth(calibrated):
    out, truth, _ = calibrated
    cam, header = load_plane_camera(out / "thermal.yaml")
    g = _strip_region()
    assert np.abs(cam.world_to_pixel(g) - truth.thermal.world_to_pixel(g)).max() < 0.05  # measured 0.022 px
    assert header.summary["points"] >= 60 and header.summary["projector_vs_visible_rms_mm"] < 0.005


def test_kbar_points_and_curve_match_the_material_within_the_noise(calibrated):
    out, _, scene = calibrated
    truth = scene.kbar_curve
    points = yaml.safe_load((out / "kbar_T.report.yaml").read_text())["points"]
    t = np.array([p["temp_c"] for p in points])
    k = np.array([p["kbar_per_L"] for p in points])
    slope = truth.dkbar_dtemp(t).value
    sigma = np.hypot([p["kbar_sem_per_L"] for p in points], slope * np.array([p["temp_sem_k"] for p in points]))
    err = k - truth.kbar(t).value
    assert np.all(np.abs(err) <= 3.5 * sigma + 1e-3), (err, sigma)
    assert np.sqrt(np.mean((err / sigma) ** 2)) < 2.0  # noise-like, not a bias
    curve = load_calibration_set(out).kbar_curve
    assert np.abs(curve.kbar(t).value - truth.kbar(t).value).max() < 0.05
    heat = np.array([p["direction"] == "heating" for p in points])
    assert heat.sum() >= 6 and (~heat).sum() >= 2  # both branches measured


def test_latency_matches_the_simulated_devices_timing():
    """Each flash's loop-back time equals the sim's event arithmetic: show -> next vblank at or
    after now + latency -> the first exposure ending after the flip -> + camera latency."""
    from calibration.latency import LatencySettings, measure_latency
    from calibration.sim_targets import SimTargets

    scene = load_scene(SCENE)
    bench = SimTargets(scene, "sim").bench("card")
    res = measure_latency(bench, settings=LatencySettings(flashes=8))
    vis, pr = scene.visible, scene.projector
    period = 1.0 / vis.fps
    exposure = vis.settings.exposure_fraction * period
    expected = []
    for t_cmd in res.commanded_s:
        t_flip = math.ceil((t_cmd + pr.latency_s) * pr.refresh_hz - 1e-9) / pr.refresh_hz
        k = math.ceil((t_flip - exposure - vis.phase_s) / period - 1e-9)
        expected.append(vis.phase_s + k * period + exposure + vis.latency_s - t_cmd)
    assert np.allclose(res.samples_s, expected, atol=1e-9) and res.missed == 0
    assert res.stats["p05_s"] <= res.median_s <= res.stats["p95_s"]


def test_drift_check_sees_a_shifted_projector(calibrated):
    from calibration.drift import check_drift
    from calibration.sim_targets import SimTargets

    out, _, scene = calibrated
    cal = load_calibration_set(out)
    bench = SimTargets(scene, "sim").bench("run")
    ok = check_drift(bench, cal)
    assert not ok.exceeded and ok.found.all() and ok.max_px < 0.2
    moved = PlaneCamera(Homography(np.array([[1, 0, 2.0], [0, 1, -1.0], [0, 0, 1]])) @ cal.projector.homography,
                        1920, 1080)
    bad = check_drift(bench, type(cal)(cal.visible, cal.thermal, moved, cal.kbar_curve))
    assert bad.exceeded and 1.5 < bad.max_px < 2.5  # 2.2 projector px = 1.9 camera px


# -- refusal ------------------------------------------------------------------------------------------


def test_a_distorting_projector_is_refused(tmp_path):
    """A projector lens with strong barrel distortion (k1 = 1: ~3 px mid-field) cannot be
    represented by the homography the projector file holds: the residuals exceed the limits,
    the calibration is refused and nothing is written."""
    from calibration.projector import calibrate_projector
    from calibration.sim_targets import SimTargets
    from sim.scene import build_optics

    scene = scene_from_mapping({"optics": {"projector": {"k1": 1.0}}}, "bad-projector.yaml")
    targets = SimTargets(scene, "sim-bad")
    res = calibrate_projector(targets.bench("card"), build_optics(scene).visible, targets.card_layout)
    assert not res.accepted and res.header.residuals["max_px"] > res.header.limits["max_px"]
    with pytest.raises(CalibrationRejected, match="exceeds its limit"):
        res.save(tmp_path)
    assert not (tmp_path / "projector.yaml").exists()


def test_a_file_over_its_limits_is_refused_by_the_loader(calibrated, tmp_path):
    out, _, _ = calibrated
    for f in out.iterdir():
        (tmp_path / f.name).write_bytes(f.read_bytes())
    cam, header = load_plane_camera(tmp_path / "thermal.yaml")
    worse = Header(header.kind, header.name, header.date, header.rig, {**header.residuals, "rms_px": 0.9},
                   header.limits, header.summary)
    save_plane_camera(tmp_path / "thermal.yaml", cam, worse)
    with pytest.raises(CalibrationRejected, match=r"thermal.yaml: residuals.rms_px"):
        load_calibration_set(tmp_path)


def test_cli_errors_name_what_is_missing(tmp_path, capsys):
    code = main(["calibrate", "thermal", "--rig", str(SIM_RIG), "--out", str(tmp_path / "empty"), "--quiet"])
    assert code == 2 and "run `labctl calibrate projector` first" in capsys.readouterr().err
    bad = tmp_path / "rig.yaml"
    bad.write_text("rig: x\nbackend: simulated\n")
    assert main(["calibrate", "all", "--rig", str(bad), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "rig.yaml: backend" in err and "simulated" in err
    assert main(["calibrate", "all", "--rig", str(tmp_path / "nope.yaml"), "--out", str(tmp_path)]) == 2
    assert "no such file" in capsys.readouterr().err


def test_operator_targets_ask_once_per_target_and_keep_the_projector_dark():
    from calibration import OperatorTargets
    from calibration.sim_targets import SimTargets

    bench = SimTargets(scene_from_mapping({"visible": {"render": False}, "thermal": {"render": False}}),
                       "lab").bench("run")
    asked: list[str] = []
    ops = OperatorTargets(bench, ask=asked.append)
    assert ops.bench("card") is bench and ops.bench("card") is bench
    ops.bench("cantilever")
    assert len(asked) == 2 and "dot card" in asked[0] and "left clamp only" in asked[1]
    assert bench.projector.is_dark
    with pytest.raises(ValueError, match="unknown calibration target"):
        ops.bench("strip")
