"""Visible <-> thermal registration: heat spots with the projector, detect them in both cameras.

On the card (the "card" target), in batches:

1. a grid of spots (:class:`calibration.patterns.MarkedGrid` in world mm, with its marker
   L of larger spots) is placed at centres of the card's grid cells, between the printed
   dots, and drawn into the projector through the projector calibration
   (:func:`calibration.patterns.world_dot_pattern`); each batch shifts the grid by whole
   card cells, so the batches together cover the field;
2. the thermal camera's mean image just before the spots go on is the batch's cold
   reference; the spots heat the card for ``heat_s``; the mean of ``thermal_frames`` frames
   at the end, minus the reference, is the heating image (whatever the background, warm
   clamps or spots left from earlier batches, as long as it is steady);
3. the same spots are seen by the visible camera in the light they reflect (normalised
   difference with the projector dark and fully on, as the projector procedure does);
4. in each camera the spots are detected (:func:`calibration.detect.detect_blobs`) and
   matched to the grid by their marker L (:func:`calibration.detect.match_marked_grid`); a
   spot's world position is the visible camera's inverse mapping of its visible centroid,
   so the thermal camera is registered to the visible one (and to the world through it);
5. the projector goes dark and the card cools for ``cool_s`` before the next batch.

The thermal camera's :class:`labctl.geometry.PlaneCamera` (homography + radial distortion)
is fitted to (spot world mm, spot thermal px) over every batch
(:func:`calibration.fit.fit_plane_camera`); residuals are reported in thermal px and in mm.
The projector calibration's own prediction of each spot's world position (the inverse
mapping of its light centroid) is compared with the visible camera's as a consistency
check (``summary.projector_vs_visible_rms_mm``).

The heated spot is the light's footprint blurred by conduction in the card, symmetric about
the light's centre, so its centroid is the light's centroid; a thermal camera's pixels mix
radiance, not temperature, which moves the centroid of a blurred spot by far less than the
noise (docs/calibration.md has the figures).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from calibration import Bench, Progress, quiet
from calibration.detect import MatchError, detect_blobs, match_marked_grid, normalised_difference
from calibration.fit import FitError, ResidualStats, fit_plane_camera
from calibration.patterns import CardLayout, MarkedGrid, uniform_image, world_dot_pattern
from calibration.projector import PlaneCalibration, distortion_summary, filter_blobs, projector_frames
from labctl.calibration_files import CalibrationRejected, Header, now_iso
from labctl.geometry import PlaneCamera

__all__ = ["ThermalSettings", "THERMAL_LIMITS", "calibrate_thermal", "spot_grid"]

THERMAL_LIMITS = {"rms_px": 0.25, "max_px": 1.0, "outlier_fraction": 0.2}


@dataclass(frozen=True)
class ThermalSettings:
    """How the thermal procedure runs.

    cells_per_pitch: spot pitch in card cells (3 cells = 6 mm on the default card: heated
    spots stay well apart after conduction). offsets: (di, dj) shifts of the grid per batch,
    in card cells. region_mm: (x_min, x_max, y_min, y_max) world region for the spots.
    spot_radius_mm, marker_radius_mm: heated disc radii (kept clear of the printed dots).
    level: projector code of the spots. heat_s, cool_s: heating and cooling times per batch.
    settle_s: wait after the flat-field image before the first batch (the card cools).
    thermal_frames: frames averaged for the cold reference and the heated image.
    visible_frames: frames averaged per visible image. distortion: the thermal camera's
    distortion model (calibration.fit.DISTORTION_MODELS).
    """

    cells_per_pitch: int = 3
    offsets: tuple[tuple[int, int], ...] = ((0, 0), (1, 1), (2, 0), (1, 2))
    region_mm: tuple[float, float, float, float] = (0.5, 38.5, -10.5, 10.5)
    spot_radius_mm: float = 0.7
    marker_radius_mm: float = 0.9
    level: int = 255
    heat_s: float = 4.0
    cool_s: float = 10.0
    settle_s: float = 10.0
    thermal_frames: int = 4
    visible_frames: int = 2
    distortion: str = "radial2"


def spot_grid(card: CardLayout, settings: ThermalSettings, offset: tuple[int, int]) -> MarkedGrid:
    """The batch's spot grid: card cell centres every ``cells_per_pitch`` cells, shifted by
    ``offset`` cells, inside the region; the marker L at the grid's lower left (+1, +1)."""
    g = card.grid
    step = settings.cells_per_pitch
    px, py = g.pitch
    x0, x1, y0, y1 = settings.region_mm
    cx = g.origin[0] + (np.arange(g.columns - 1) + 0.5) * px
    cy = g.origin[1] + (np.arange(g.rows - 1) + 0.5) * py
    ix = np.flatnonzero((cx >= x0) & (cx <= x1))
    iy = np.flatnonzero((cy >= y0) & (cy <= y1))
    if ix.size == 0 or iy.size == 0:
        raise ValueError(f"spot_grid: no card cell inside the region {settings.region_mm}")
    xs = cx[ix[0] + offset[0] :: step]
    xs = xs[xs <= x1]
    ys = cy[iy[0] + offset[1] :: step]
    ys = ys[ys <= y1]
    if xs.size < 4 or ys.size < 3:
        raise ValueError(f"spot_grid: only {xs.size} x {ys.size} spots fit the region at offset {offset}")
    return MarkedGrid(xs.size, ys.size, (step * px, step * py), (float(xs[0]), float(ys[0])), (1, 1))


def _thermal_blobs(diff: np.ndarray):
    peak = float(np.percentile(diff, 99.9))
    if not peak > 0:
        return None
    return filter_blobs(detect_blobs(diff, 0.3 * peak, min_area_px=3.0, pad_px=3.0), max_elongation_ratio=1.3)


def calibrate_thermal(bench: Bench, visible: PlaneCamera, projector: PlaneCamera, card: CardLayout, *,
                      settings: ThermalSettings = ThermalSettings(), limits: dict | None = None,
                      progress: Progress = quiet) -> PlaneCalibration:
    """The thermal camera's world mm -> px mapping (module docstring).

    bench: the card in front of the devices. visible, projector: their calibrations (the
    spots are placed through the projector's and located in the world through the visible
    camera's). card: the card's layout.
    """
    limits = dict(THERMAL_LIMITS if limits is None else limits)
    s = settings
    w, h = bench.projector.size_px
    ppm_proj = float(np.median(projector.px_per_mm(np.array([[20.0, 0.0], [5.0, 5.0], [35.0, -5.0]]))))
    r_spot = s.spot_radius_mm * ppm_proj
    r_mark = s.marker_radius_mm * ppm_proj
    progress("thermal: visible dark and flat images")
    dark, flat = projector_frames(bench, [uniform_image(0, (w, h)), uniform_image(255, (w, h))], s.visible_frames)
    contrast = flat - dark
    min_contrast = 0.08 * float(np.median(contrast[contrast > 0])) if (contrast > 0).any() else 1.0
    t_next = bench.blank() + s.settle_s
    world_all, th_all, proj_world_all, batch_of = [], [], [], []
    skipped: list[str] = []
    for b, off in enumerate(s.offsets):
        grid = spot_grid(card, s, off)
        pattern = world_dot_pattern(grid, projector.world_to_pixel, r_spot, r_mark, (w, h))
        if not pattern.drawn[grid.is_marker()].all():
            skipped.append(f"batch {b}: markers outside the projector")
            continue
        img, light = pattern.image()
        if s.level != 255:
            img = np.where(img > 0, np.uint8(s.level), np.uint8(0))
        cold, _ = bench.mean_thermal(s.thermal_frames, t_next)
        t_on = bench.show(img)
        lit = bench.mean_visible(s.visible_frames, t_on)
        hot, _ = bench.mean_thermal(s.thermal_frames, t_on + s.heat_s)
        t_next = bench.blank() + s.cool_s
        progress(f"thermal: batch {b + 1}/{len(s.offsets)}, {int(pattern.drawn.sum())} spots")
        try:
            vis_blobs = filter_blobs(detect_blobs(normalised_difference(lit, dark, flat, min_contrast), 0.5,
                                                  min_area_px=6.0, pad_px=3.0))
            mv = match_marked_grid(vis_blobs, grid, marker_score="mass")
            th_blobs = _thermal_blobs(hot - cold)
            if th_blobs is None:
                raise MatchError("no heating seen in the thermal camera")
            mt = match_marked_grid(th_blobs, grid, marker_score="mass", match_fraction=0.25)
        except MatchError as exc:
            skipped.append(f"batch {b}: {exc}")
            continue
        common, iv, it = np.intersect1d(mv.grid_index, mt.grid_index, return_indices=True)
        common_drawn = pattern.drawn[common]
        iv, it, common = iv[common_drawn], it[common_drawn], common[common_drawn]
        world_all.append(visible.pixel_to_world(mv.xy_px[iv]))
        th_all.append(mt.xy_px[it])
        proj_world_all.append(projector.pixel_to_world(light[common]))
        batch_of.append(np.full(common.size, b))
    bench.blank()
    if not world_all:
        raise CalibrationRejected(None, "thermal", skipped, "no batch of heated spots was seen in both cameras")
    world = np.concatenate(world_all)
    th_px = np.concatenate(th_all)
    proj_world = np.concatenate(proj_world_all)
    try:
        fit = fit_plane_camera(world, th_px, bench.thermal.size_px, distortion=s.distortion,
                               ransac_threshold_px=3.0, floor_px=0.05)
    except FitError as exc:
        raise CalibrationRejected(None, "thermal", int(world.shape[0]), f"the spots could not be fitted: {exc}")
    n = world.shape[0]
    inl = fit.inliers
    ppm = fit.camera.px_per_mm(world)
    res_mm = fit.residuals / ppm[:, None]
    st_mm = ResidualStats.of(res_mm[inl])
    outliers = int(n - inl.sum())
    consistency = ResidualStats.of((proj_world - world)[inl])
    residuals = {"rms_px": fit.stats.rms, "max_px": fit.stats.max, "rms_mm": st_mm.rms, "max_mm": st_mm.max,
                 "outlier_fraction": outliers / n}
    summary = {"target": "dot card, heated spots", "points": int(n), "outliers": outliers, "batches": len(world_all),
               "skipped": skipped, "spot_radius_mm": s.spot_radius_mm, "heat_s": s.heat_s, "cool_s": s.cool_s,
               "distortion": fit.distortion_model, "coefficients": distortion_summary(fit.camera),
               "projector_vs_visible_rms_mm": consistency.rms, "projector_vs_visible_max_mm": consistency.max,
               "frames_averaged": s.thermal_frames}
    progress(f"thermal: {n} spots, rms {fit.stats.rms:.3f} thermal px ({st_mm.rms * 1e3:.1f} um), "
             f"{outliers} outliers")
    header = Header("plane-camera", "thermal", now_iso(), bench.rig, {k: float(v) for k, v in residuals.items()},
                    limits, summary)
    return PlaneCalibration("thermal", fit.camera, header,
                            {"world_mm": world, "thermal_px": th_px, "inliers": inl, "residuals_px": fit.residuals,
                             "batch": np.concatenate(batch_of), "projector_world_mm": proj_world})
