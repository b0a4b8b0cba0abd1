"""Quick drift check at the start of a run: is the projector <-> camera mapping still the file's?

With the strip mounted for the run (the "run" target), a few small dots are flashed on the
backdrop at world positions clear of the strip and the clamps (default: two rows at
y = -8 and +8 mm, x = 5 .. 35 mm; the arch stays within a few mm of the clamp line). Each dot
is drawn at the projector pixel the calibration puts its world position on, and its light
centroid is mapped back through the calibration into the visible camera: that is where the
dot should appear. The visible camera's difference image (dots on minus dark) gives where it
does appear (:func:`calibration.detect.detect_blobs`, each detection taken as the one
nearest to its prediction within ``search_px``). The deviation, in visible px, is
what the loop's masks would be off by: beyond ``limit_px`` (or with more than half the dots
missing) the run should not start on this calibration.

Takes a fraction of a second (two short exposures); the dots heat nothing measurably.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration import Bench, Progress, quiet
from calibration.detect import detect_blobs
from calibration.patterns import draw_discs
from labctl.calibration_files import CalibrationSet

__all__ = ["DriftResult", "check_drift", "DEFAULT_DRIFT_POINTS_MM"]

DEFAULT_DRIFT_POINTS_MM = np.array([[x, y] for y in (-8.0, 8.0) for x in (5.0, 15.0, 25.0, 35.0)])


@dataclass(frozen=True)
class DriftResult:
    """The drift check's outcome.

    max_px, rms_px: largest and RMS deviation of the found dots from where the calibration
    puts them, visible px (NaN if none was found). limit_px: the limit used. exceeded: the
    deviation is beyond the limit, or more than half the dots were not found. found: (n,)
    bool per dot. predicted_px, measured_px: (n, 2) (NaN where not found).
    """

    max_px: float
    rms_px: float
    limit_px: float
    exceeded: bool
    found: np.ndarray
    predicted_px: np.ndarray
    measured_px: np.ndarray

    @property
    def message(self) -> str:
        n = int(self.found.sum())
        state = "EXCEEDS the limit" if self.exceeded else "within the limit"
        return (f"drift check: {n}/{self.found.size} dots found, max {self.max_px:.2f} px, rms {self.rms_px:.2f} px "
                f"({state} {self.limit_px:g} px)")


def check_drift(bench: Bench, calib: CalibrationSet, *, points_mm: np.ndarray | None = None, limit_px: float = 1.0,
                radius_px: float = 10.0, frames: int = 2, search_px: float = 25.0,
                progress: Progress = quiet) -> DriftResult:
    """Flash dots through the calibration and measure where the visible camera sees them
    (module docstring). bench: the rig as the run uses it. calib: the calibration set the
    run will load."""
    pts = DEFAULT_DRIFT_POINTS_MM if points_mm is None else np.asarray(points_mm, dtype=np.float64).reshape(-1, 2)
    w, h = bench.projector.size_px
    proj_px = np.rint(calib.projector.world_to_pixel(pts))
    inside = np.isfinite(proj_px).all(axis=1) & (proj_px >= radius_px + 2).all(axis=1) \
        & (proj_px[:, 0] <= w - radius_px - 3) & (proj_px[:, 1] <= h - radius_px - 3)
    img = np.zeros((h, w), dtype=np.uint8)
    light = np.full(pts.shape, np.nan)
    light[inside] = draw_discs(img, proj_px[inside], radius_px)
    predicted = np.full(pts.shape, np.nan)
    predicted[inside] = calib.visible.world_to_pixel(calib.projector.pixel_to_world(light[inside]))
    dark = bench.mean_visible(frames, bench.blank())
    lit = bench.mean_visible(frames, bench.show(img))
    bench.blank()
    diff = lit - dark
    top = float(np.percentile(diff, 99.99))
    measured = np.full(pts.shape, np.nan)
    if top > 0:
        blobs = detect_blobs(diff, 0.5 * top, min_area_px=4.0, pad_px=3.0)
        if blobs.n:
            for k in np.flatnonzero(inside):
                d = np.linalg.norm(blobs.xy_px - predicted[k], axis=1)
                j = int(np.argmin(d))
                if d[j] <= search_px:
                    measured[k] = blobs.xy_px[j]
    found = np.isfinite(measured).all(axis=1)
    dev = np.linalg.norm(measured[found] - predicted[found], axis=1)
    max_px = float(dev.max()) if dev.size else math.nan
    rms_px = float(np.sqrt(np.mean(dev * dev))) if dev.size else math.nan
    exceeded = bool(found.sum() < 0.5 * pts.shape[0] or not (max_px <= limit_px))
    res = DriftResult(max_px, rms_px, float(limit_px), exceeded, found, predicted, measured)
    progress(res.message)
    return res
