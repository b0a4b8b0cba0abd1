"""Visible camera and visible <-> projector calibration, on the printed dot card.

1. **Visible camera -> world** (:func:`calibrate_visible`). The card (a
   :class:`calibration.patterns.CardLayout`: dark dots of known spacing, mounted in the
   strip's plane at a known place in the world frame) is imaged with the projector dark
   (the mean of ``card_frames`` frames). Dots are found on the card's darkness image
   (:func:`calibration.detect.card_darkness`), elongated or odd-sized blobs (dots cut by a
   clamp or the frame) are dropped, the rest are matched to the card's grid through its
   marker L and a :class:`labctl.geometry.PlaneCamera` (homography + radial distortion) is
   fitted to (dot mm, dot px) (:func:`calibration.fit.fit_plane_camera`). This is the
   world frame's only reference: every other device is registered through it.
2. **Projector -> world** (:func:`calibrate_projector`), in two passes, each from three
   mean images: projector dark, fully on (the flat field) and showing dots. Their
   normalised difference (dots - dark) / (flat - dark) removes the card's reflectance, the
   illumination and the vignetting (:func:`calibration.detect.normalised_difference`).

   - *Coarse*: a 16 x 9 grid of dots on the projector's pixel grid. Dots that fall on a
     printed dot are partly lost in the normalisation; the fit only has to be good to a
     fraction of a millimetre.
   - *Fine*: dots placed through the coarse fit at the centres of the card's grid cells,
     between the printed dots (0.7 mm clear of them), inside ``fine_region_mm`` (clear of
     the clamps). Each dot's light centroid in projector pixels is exact (integer centres,
     symmetric discs); its world position is the visible camera's inverse mapping of the
     detected centroid. The homography projector px -> world mm is fitted with the noisy
     side (world, from the camera) as the destination (:func:`calibration.fit.fit_homography`).

   Residuals are reported in projector px (the fitted mapping of each dot's world position
   against its pattern position), in camera px (the pattern position through the fitted
   projector and visible mappings against the detected centroid) and in mm.

The file the loop loads is each device's plane camera in world mm (labctl.calibration_files),
so visible -> projector is the composition of the two (CalibrationSet.visible_to_projector).
A calibration whose residuals exceed its limits is refused (``PlaneCalibration.save``
raises :class:`labctl.calibration_files.CalibrationRejected` and writes nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration import Bench, Progress, quiet
from calibration.detect import (Blobs, GridMatch, card_darkness, detect_blobs, match_marked_grid,
                                normalised_difference)
from calibration.fit import FitError, ResidualStats, fit_homography, fit_plane_camera
from calibration.patterns import (CardLayout, DotPattern, MarkedGrid, projector_dot_grid, uniform_image,
                                  world_dot_pattern)
from labctl.calibration_files import (SET_FILES, CalibrationRejected, Header, check_header, now_iso,
                                      save_plane_camera)
from labctl.geometry import PlaneCamera

__all__ = [
    "PlaneCalibration",
    "ProjectorSettings",
    "VISIBLE_LIMITS",
    "PROJECTOR_LIMITS",
    "calibrate_visible",
    "calibrate_projector",
    "distortion_summary",
    "filter_blobs",
    "projector_frames",
]

VISIBLE_LIMITS = {"rms_px": 0.3, "max_px": 1.5, "outlier_fraction": 0.2}
PROJECTOR_LIMITS = {"rms_px": 0.5, "max_px": 2.0, "rms_camera_px": 0.5, "max_camera_px": 2.0,
                    "outlier_fraction": 0.2}


@dataclass(frozen=True)
class PlaneCalibration:
    """One device's measured plane camera, ready to be checked and written.

    name: "visible", "projector" or "thermal" (the file it becomes: SET_FILES[name]).
    camera: world mm -> the device's pixels. header: the file's header (residuals, limits,
    summary of the raw measurements). points: the raw measurements (arrays), kept for
    reports and tests, not written.
    """

    name: str
    camera: PlaneCamera
    header: Header
    points: dict = field(default_factory=dict)

    @property
    def accepted(self) -> bool:
        """True when every residual is within its limit."""
        return all(self.header.residuals.get(k, -math.inf) <= v for k, v in self.header.limits.items())

    def check(self) -> None:
        """CalibrationRejected if a residual exceeds its limit."""
        check_header(self.header, f"{self.name} calibration")

    def save(self, folder: str | Path) -> Path:
        """Check, then write ``folder/<name>.yaml``; a refused calibration writes nothing."""
        self.check()
        return save_plane_camera(Path(folder) / SET_FILES[self.name], self.camera, self.header)


@dataclass(frozen=True)
class ProjectorSettings:
    """How the visible and projector procedures run.

    card_frames: frames averaged for the card image. dot_frames: frames averaged for each
    projector image. visible_distortion: distortion model of the visible camera
    (calibration.fit.DISTORTION_MODELS). projector_distortion: "none" (a homography; DLP
    light engines have little distortion) or a model fitted with the projector px as the
    destination. coarse_columns, coarse_rows, coarse_pitch_px: the coarse grid.
    dot_radius_px, marker_radius_px: projected dot radii. fine_region_mm: (x_min, x_max,
    y_min, y_max) world region for the fine dots (clear of the clamps: the left clamp face
    is at x = 0, the right one at L (1 - eps) = 39.5 mm on the lab's rig).
    min_contrast_fraction: flat-field contrast below this fraction of the median is not
    used (outside the projector's field). Low enough to keep the printed dots (~13% of the
    white card's contrast), whose pixels are noisier but not missing.
    """

    card_frames: int = 4
    dot_frames: int = 3
    visible_distortion: str = "radial2"
    projector_distortion: str = "none"
    coarse_columns: int = 16
    coarse_rows: int = 9
    coarse_pitch_px: int = 112
    coarse_radius_px: float = 30.0
    coarse_marker_radius_px: float = 48.0
    dot_radius_px: float = 12.0
    marker_radius_px: float = 20.0
    fine_region_mm: tuple[float, float, float, float] = (0.5, 38.5, -10.5, 10.5)
    min_contrast_fraction: float = 0.08


def distortion_summary(camera: PlaneCamera) -> dict:
    """The distortion coefficients of a plane camera as plain floats (for file summaries)."""
    d = camera.distortion
    if d is None:
        return {"model": "none"}
    return {"k1": float(d.k1), "k2": float(d.k2), "p1": float(d.p1), "p2": float(d.p2),
            "normalisation_px": float(d.fx_px)}


def filter_blobs(blobs: Blobs, *, max_elongation_ratio: float = 1.15, area_range: tuple[float, float] = (0.5, 4.5)
                 ) -> Blobs:
    """Drop blobs much more elongated than the median (cut by a clamp or the frame edge,
    merged with a neighbour) or of implausible area relative to the median."""
    if blobs.n == 0:
        return blobs
    e = np.median(blobs.elongation)
    a = np.median(blobs.area_px)
    keep = ((blobs.elongation <= max_elongation_ratio * e) & (blobs.area_px >= area_range[0] * a)
            & (blobs.area_px <= area_range[1] * a))
    return blobs.subset(keep)


def _card_blobs(image: np.ndarray) -> Blobs:
    """Dark dots of the card image: the dot size from a first rough pass sets the white
    level's window, then sub-pixel blobs on the darkness image."""
    import cv2

    img = np.asarray(image, dtype=np.float32)
    rough = (img < 0.5 * float(np.median(img))).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(rough, connectivity=8)
    areas = stats[1:, cv2.CC_STAT_AREA]
    areas = areas[areas >= 9]
    if areas.size < 8:
        raise CalibrationRejected(None, "card", int(areas.size), "fewer than 8 card dots are visible; is the card "
                                  "mounted and lit?")
    diameter = 2.0 * math.sqrt(float(np.median(areas)) / math.pi)
    white_px = int(2 * round(1.5 * diameter) + 1)
    dark = card_darkness(img, white_px)
    blobs = detect_blobs(dark, 0.4, min_area_px=0.25 * float(np.median(areas)), pad_px=max(2.0, 0.15 * diameter))
    return filter_blobs(blobs)


def _header(name: str, bench: Bench, residuals: dict, limits: dict, summary: dict) -> Header:
    return Header("plane-camera", name, now_iso(), bench.rig, {k: float(v) for k, v in residuals.items()},
                  dict(limits), summary)


def calibrate_visible(bench: Bench, card: CardLayout, *, settings: ProjectorSettings = ProjectorSettings(),
                      limits: dict | None = None, progress: Progress = quiet) -> PlaneCalibration:
    """The visible camera's world mm -> px mapping from the dot card (module docstring, step 1)."""
    limits = dict(VISIBLE_LIMITS if limits is None else limits)
    progress("visible: card image, projector dark")
    t_on = bench.blank()
    image = bench.mean_visible(settings.card_frames, t_on)
    blobs = _card_blobs(image)
    progress(f"visible: {blobs.n} card dots detected")
    try:
        match = match_marked_grid(blobs, card.grid, marker_score="area")
        fit = fit_plane_camera(match.positions, match.xy_px, bench.visible.size_px,
                               distortion=settings.visible_distortion)
    except (ValueError, FitError) as exc:
        raise CalibrationRejected(None, "visible", blobs.n, f"the card's dots could not be matched or fitted: {exc}")
    n = match.n
    outliers = int(n - fit.inliers.sum())
    residuals = {"rms_px": fit.stats.rms, "max_px": fit.stats.max, "outlier_fraction": outliers / n}
    summary = {"target": "dot card", "card": _card_summary(card), "dots_detected": int(blobs.n), "points": int(n),
               "outliers": outliers, "distortion": fit.distortion_model, "coefficients": distortion_summary(fit.camera),
               "frames_averaged": settings.card_frames}
    progress(f"visible: {n} dots matched, rms {fit.stats.rms:.3f} px, max {fit.stats.max:.3f} px")
    return PlaneCalibration("visible", fit.camera, _header("visible", bench, residuals, limits, summary),
                            {"world_mm": match.positions, "px": match.xy_px, "inliers": fit.inliers,
                             "residuals_px": fit.residuals})


def _card_summary(card: CardLayout) -> dict:
    g = card.grid
    return {"columns": g.columns, "rows": g.rows, "pitch_mm": list(g.pitch), "origin_mm": list(g.origin),
            "marker": list(g.marker), "dot_diameter_mm": card.dot_diameter_mm,
            "marker_diameter_mm": card.marker_diameter_mm}


def projector_frames(bench: Bench, images: list[np.ndarray], n_frames: int) -> list[np.ndarray]:
    """Mean visible image (float32) while each projector image is shown, in order."""
    out = []
    for img in images:
        t_on = bench.show(img)
        out.append(bench.mean_visible(n_frames, t_on))
    return out


def _detect_pattern(norm: np.ndarray, pattern: DotPattern) -> GridMatch:
    blobs = filter_blobs(detect_blobs(norm, 0.5, min_area_px=6.0, pad_px=3.0))
    match = match_marked_grid(blobs, pattern.grid, marker_score="mass")
    keep = pattern.drawn[match.grid_index]
    return GridMatch(match.grid_index[keep], match.blob_index[keep], match.xy_px[keep], match.positions[keep])


def _fine_grid(card: CardLayout, region: tuple[float, float, float, float]) -> MarkedGrid:
    """The card's cell centres inside ``region``, with a marker L away from the card's markers."""
    g = card.grid
    x0, x1, y0, y1 = region
    px, py = g.pitch
    cx = g.origin[0] + (np.arange(g.columns - 1) + 0.5) * px
    cy = g.origin[1] + (np.arange(g.rows - 1) + 0.5) * py
    xs = cx[(cx >= x0) & (cx <= x1)]
    ys = cy[(cy >= y0) & (cy <= y1)]
    if xs.size < 4 or ys.size < 3:
        raise CalibrationRejected(None, "fine_region_mm", list(region), "too few card cells inside the fine region")
    cols, rows = xs.size, ys.size
    card_markers = g.at(g.marker_indices())
    best = None
    for j0 in range(rows - 1):
        for i0 in range(cols - 2):
            pts = np.array([[xs[i0], ys[j0]], [xs[i0 + 2], ys[j0]], [xs[i0], ys[j0 + 1]]])
            clear = float(np.min(np.linalg.norm(pts[:, None, :] - card_markers[None, :, :], axis=2)))
            # prefer the L near a quarter of the region (inside, far from the card's markers)
            pref = abs(i0 - 0.25 * cols) + abs(j0 - 0.3 * rows)
            if clear >= 2.5 * min(abs(px), abs(py)) and (best is None or pref < best[0]):
                best = (pref, i0, j0)
    if best is None:
        raise CalibrationRejected(None, "fine_region_mm", list(region), "no room for the marker L away from the "
                                  "card's markers")
    return MarkedGrid(cols, rows, (px, py), (float(xs[0]), float(ys[0])), (best[1], best[2]))


def calibrate_projector(bench: Bench, visible: PlaneCamera, card: CardLayout, *,
                        settings: ProjectorSettings = ProjectorSettings(), limits: dict | None = None,
                        progress: Progress = quiet) -> PlaneCalibration:
    """The projector's world mm -> px mapping (module docstring, step 2).

    bench: the card in front of the devices. visible: the visible camera's calibration
    (:func:`calibrate_visible`). card: the card's layout (the fine dots go between its dots).
    """
    limits = dict(PROJECTOR_LIMITS if limits is None else limits)
    w, h = bench.projector.size_px
    s = settings
    coarse = projector_dot_grid(s.coarse_columns, s.coarse_rows, s.coarse_pitch_px, s.coarse_radius_px,
                                s.coarse_marker_radius_px, (w, h))
    coarse_img, coarse_light = coarse.image()
    progress("projector: dark, flat and coarse dot images")
    dark, flat, lit = projector_frames(bench, [uniform_image(0, (w, h)), uniform_image(255, (w, h)), coarse_img],
                                       s.dot_frames)
    contrast = flat - dark
    min_contrast = s.min_contrast_fraction * float(np.median(contrast[contrast > 0])) if (contrast > 0).any() else 1.0
    saturated = float(np.mean(flat >= 0.995 * (255.0 if flat.max() <= 255.0 else 65535.0)))
    try:
        m1 = _detect_pattern(normalised_difference(lit, dark, flat, min_contrast), coarse)
        world1 = visible.pixel_to_world(m1.xy_px)
        f1 = fit_homography(coarse_light[m1.grid_index], world1, ransac_threshold=0.2)
    except (ValueError, FitError) as exc:
        raise CalibrationRejected(None, "projector", "coarse dots", f"the coarse projector dots could not be "
                                  f"matched or fitted: {exc}")
    coarse_cam = PlaneCamera(f1.homography.inverse(), w, h)
    progress(f"projector: coarse fit on {int(f1.inliers.sum())} dots, rms {f1.stats.rms * 1e3:.1f} um")
    grid = _fine_grid(card, s.fine_region_mm)
    fine = world_dot_pattern(grid, coarse_cam.world_to_pixel, s.dot_radius_px, s.marker_radius_px, (w, h))
    if not fine.drawn[grid.is_marker()].all():
        raise CalibrationRejected(None, "fine_region_mm", list(s.fine_region_mm),
                                  "the fine pattern's markers fall outside the projector's image")
    fine_img, fine_light = fine.image()
    progress(f"projector: fine dots between the card's dots ({int(fine.drawn.sum())} dots)")
    (lit2,) = projector_frames(bench, [fine_img], s.dot_frames)
    bench.blank()
    try:
        m2 = _detect_pattern(normalised_difference(lit2, dark, flat, min_contrast), fine)
        q = fine_light[m2.grid_index]
        world = visible.pixel_to_world(m2.xy_px)
        if s.projector_distortion == "none":
            f2 = fit_homography(q, world, ransac_threshold=0.1)
            cam = PlaneCamera(f2.homography.inverse(), w, h)
            inliers = f2.inliers
        else:
            fp = fit_plane_camera(world, q, (w, h), distortion=s.projector_distortion, ransac_threshold_px=5.0)
            cam = fp.camera
            inliers = fp.inliers
    except (ValueError, FitError) as exc:
        raise CalibrationRejected(None, "projector", "fine dots", f"the fine projector dots could not be "
                                  f"matched or fitted: {exc}")
    res_proj = cam.world_to_pixel(world) - q
    back_mm = cam.pixel_to_world(q)
    res_mm = back_mm - world
    res_cam = visible.world_to_pixel(back_mm) - m2.xy_px
    st_p = ResidualStats.of(res_proj[inliers])
    st_c = ResidualStats.of(res_cam[inliers])
    st_m = ResidualStats.of(res_mm[inliers])
    n = m2.n
    outliers = int(n - inliers.sum())
    residuals = {"rms_px": st_p.rms, "max_px": st_p.max, "rms_camera_px": st_c.rms, "max_camera_px": st_c.max,
                 "rms_mm": st_m.rms, "max_mm": st_m.max, "outlier_fraction": outliers / n}
    summary = {"target": "dot card", "points": int(n), "outliers": outliers,
               "pattern": f"dots between the card's dots, {grid.columns} x {grid.rows} at {grid.pitch[0]:g} mm",
               "coarse": {"points": int(f1.inliers.sum()), "rms_mm": f1.stats.rms,
                          "pattern": f"{s.coarse_columns} x {s.coarse_rows} dots at {s.coarse_pitch_px} px"},
               "distortion": s.projector_distortion, "frames_averaged": s.dot_frames,
               "flat_saturated_fraction": saturated}
    progress(f"projector: {n} dots, rms {st_p.rms:.3f} projector px / {st_c.rms:.3f} camera px / "
             f"{st_m.rms * 1e3:.2f} um")
    return PlaneCalibration("projector", cam, _header("projector", bench, residuals, limits, summary),
                            {"world_mm": world, "projector_px": q, "camera_px": m2.xy_px, "inliers": inliers,
                             "residuals_px": res_proj, "coarse": coarse_cam})
