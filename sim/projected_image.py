"""The projector's images and where their light goes: the radiometric map, the lit box, and
the summed-area tables the light on the strip and on the background is integrated from.

The projector shows the same images a real one accepts: (1080, 1920) bool or uint8 (see
:class:`ProjectorLight` for the radiometric map). Its light falls on the strip's plane
through the world->projector mapping (a :class:`labctl.geometry.Homography`, a
:class:`labctl.geometry.PlaneCamera`, or a plain (3, 3) matrix, world mm -> projector px,
pixel centres at integer (u, v), pixel ``image[i, j]`` covering [j - 1/2, j + 1/2] x
[i - 1/2, i + 1/2]).

Keystone: the irradiance at a world point is the pixel's code mapped through
:class:`ProjectorLight` and does not vary with the homography's local area scale; the
projector is assumed to be calibrated to a uniform full-power irradiance over its field.

The light on the strip's cells is :mod:`sim.irradiance`'s, the light that misses the strip
:mod:`sim.background_light`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from labctl.geometry import Homography, PlaneCamera
from sim.material import FULL_POWER_W_M2

__all__ = ["ProjectorLight", "LitImage", "lit_box", "read_only_copy", "ProjectedImage", "ProjectorMapping"]


@dataclass(frozen=True)
class ProjectorLight:
    """Radiometric model of the projector: image code -> irradiance on the strip's plane.

    full_power_w_m2: irradiance of a fully-on pixel (code 255, or True), W/m^2 (default
        7500 = 750 mW/cm^2, PHYSICS.md section 1).
    gamma: irradiance = full_power * (code / 255) ** gamma. 1 (default) is linear: a DMD
        makes grey levels by pulse-width modulation, so time-averaged light is proportional
        to the code when the controller's video de-gamma is off (the rig's setting); 2.2 for a
        projector left in a video gamma mode. Bool images are binary: True = full power.
    width_px, height_px: image size the projector accepts (1920 x 1080).
    """

    full_power_w_m2: float = FULL_POWER_W_M2
    gamma: float = 1.0
    width_px: int = 1920
    height_px: int = 1080

    def __post_init__(self) -> None:
        if not (self.full_power_w_m2 >= 0.0 and math.isfinite(self.full_power_w_m2)):
            raise ValueError(f"ProjectorLight.full_power_w_m2: must be finite and >= 0, got {self.full_power_w_m2!r}")
        if not (self.gamma > 0.0 and math.isfinite(self.gamma)):
            raise ValueError(f"ProjectorLight.gamma: must be finite and > 0, got {self.gamma!r}")
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v <= 0:
                raise ValueError(f"ProjectorLight.{name}: must be a positive integer, got {v!r}")

    def irradiance_w_m2(self, code: np.ndarray | int) -> np.ndarray:
        """Irradiance (W/m^2) of 8-bit codes (any shape)."""
        c = np.asarray(code, dtype=np.float64) / 255.0
        return self.full_power_w_m2 * (c if self.gamma == 1.0 else c ** self.gamma)


class LitImage(np.ndarray):
    """A read-only projector image that carries its lit box, ``lit_box_px`` = (row0, row1,
    col0, col1) (:func:`lit_box`), so the world and the renderers that are handed the same
    image need not look for it again. Views, slices and results of arithmetic are plain
    about it (their box is None: computed when asked)."""

    lit_box_px: tuple[int, int, int, int] | None = None

    def __array_finalize__(self, obj) -> None:
        self.lit_box_px = None


def lit_box(image: np.ndarray) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1): the smallest pixel rectangle holding every non-zero pixel of
    a (H, W) bool/uint8/float image ((0, 0, 0, 0) when all are zero); a :class:`LitImage`'s
    own box when it carries one."""
    known = getattr(image, "lit_box_px", None)
    if known is not None:
        return known
    v = np.asarray(image)
    if v.dtype == np.bool_:
        v = v.view(np.uint8)
    elif v.dtype != np.uint8:
        v = (v != 0).view(np.uint8)
    if v.ndim == 2 and v.flags.c_contiguous and v.shape[1] % 8 == 0:
        # a row holds a lit pixel when one of its 8-byte words is non-zero (the same test, 8 pixels
        # a word; numpy's OR-reduction along a row is vectorised, its max is not)
        rows = np.flatnonzero(np.bitwise_or.reduce(v.view(np.uint64), axis=1))
    else:
        rows = np.flatnonzero(v.max(axis=1))  # (row maxima along the contiguous axis: faster than cv2.boundingRect)
    if rows.size == 0:
        return (0, 0, 0, 0)
    y0, y1 = int(rows[0]), int(rows[-1]) + 1
    cols = np.flatnonzero(v[y0:y1].max(axis=0))
    return (y0, y1, int(cols[0]), int(cols[-1]) + 1)


def read_only_copy(image: np.ndarray) -> LitImage:
    """A read-only copy of ``image`` ((H, W) bool or uint8) that carries its lit box: a zeroed
    array (calloc'd: its pages are not touched) into which only the lit box is copied, so a
    mostly dark projector image costs a copy of its lit part, not of the whole frame."""
    box = lit_box(image)
    r0, r1, c0, c1 = box
    out = np.zeros(image.shape, dtype=image.dtype)
    if r1 > r0:
        out[r0:r1, c0:c1] = image[r0:r1, c0:c1]
    out = out.view(LitImage)
    out.lit_box_px = box
    out.setflags(write=False)
    return out


class ProjectedImage:
    """One projector image prepared for sampling: its sums, and summed-area tables on demand.

    image: (height_px, width_px) bool or uint8, exactly what the projector is shown.
    light: the projector's radiometric model.

    Attributes: ``values`` ((H, W) uint8 codes or 0/1, or float64 gamma-mapped fractions),
    ``total`` (the exact sum of ``values``), ``dark`` (nothing lit), ``w_m2_per_unit``
    (irradiance of one unit of ``values``), ``sat`` ((H + 1, W + 1) int32 or float64,
    ``sat[i, j]`` = sum of ``values`` over rows < i and columns < j; built on first use:
    the exact method of :func:`sim.irradiance.sample_strip` integrates on it).
    :meth:`sat_window` gives the table of a window of the image instead (up to four are
    kept per image, shared by the strip's samplers and the backdrop): the boxes of
    :class:`sim.irradiance.StripSampler` are integrated on the window where they meet the
    lit pixels, the same exact integrals for a tenth of the cost of the whole table.
    """

    def __init__(self, image: np.ndarray, light: ProjectorLight | None = None):
        self.light = light if light is not None else ProjectorLight()
        img = np.asarray(image)
        shape = (self.light.height_px, self.light.width_px)
        if img.shape != shape:
            raise ValueError(f"projector image: expected shape {shape}, got {img.shape}")
        if img.dtype == np.bool_:
            self.values = np.ascontiguousarray(img).view(np.uint8)
            self.w_m2_per_unit = self.light.full_power_w_m2
        elif img.dtype == np.uint8:
            if self.light.gamma == 1.0:
                self.values = np.ascontiguousarray(img)
                self.w_m2_per_unit = self.light.full_power_w_m2 / 255.0
            else:
                lut = (np.arange(256) / 255.0) ** self.light.gamma
                self.values = lut[img]
                self.w_m2_per_unit = self.light.full_power_w_m2
        else:
            raise ValueError(f"projector image: dtype must be bool or uint8, got {img.dtype}")
        self.height_px, self.width_px = shape
        self._sat: np.ndarray | None = None
        self._windows: dict[tuple[int, int, int, int], np.ndarray] = {}  # (a0, a1, b0, b1) -> flattened SAT
        self._lit_box = lit_box(image)
        r0, r1, c0, c1 = self._lit_box
        # exact: integer codes (at most 2^29 in all), or float64 fractions summed in double
        self.total = float(cv2.sumElems(self.values[r0:r1, c0:c1])[0]) if r1 > r0 else 0.0

    @property
    def dark(self) -> bool:
        """True when no pixel is lit."""
        return self.total == 0.0

    @property
    def sat(self) -> np.ndarray:
        """The whole image's summed-area table (built on first use)."""
        if self._sat is None:
            self._sat = self._integral(self.values)
        return self._sat

    def _integral(self, values: np.ndarray) -> np.ndarray:
        return cv2.integral(values) if values.dtype == np.uint8 else cv2.integral(values, sdepth=cv2.CV_64F)

    @property
    def lit_box(self) -> tuple[int, int, int, int]:
        """(row0, row1, col0, col1): the smallest pixel rectangle holding every lit pixel
        (empty, (0, 0, 0, 0), when dark)."""
        return self._lit_box

    @property
    def mean_irradiance_w_m2(self) -> float:
        """Mean irradiance over the whole image, W/m^2."""
        return self.total * self.w_m2_per_unit / (self.width_px * self.height_px)

    def sat_window(self, a0: int, a1: int, b0: int, b1: int) -> np.ndarray:
        """The flattened ((b1 - b0 + 1) * (a1 - a0 + 1),) summed-area table of the pixel rows
        [b0, b1) and columns [a0, a1) (kept for the image: samplers of several cell sets share it)."""
        key = (a0, a1, b0, b1)
        flat = self._windows.get(key)
        if flat is None:
            flat = self._integral(self.values[b0:b1, a0:a1]).ravel()
            if len(self._windows) >= 4:
                self._windows.clear()
            self._windows[key] = flat
        return flat

    def sat_containing(self, a0: int, a1: int, b0: int, b1: int) -> tuple[tuple[int, int, int, int], np.ndarray] | None:
        """A kept window (geometry, flattened table) holding columns [a0, a1) and rows [b0, b1),
        or None."""
        for key, flat in self._windows.items():
            if key[0] <= a0 and a1 <= key[1] and key[2] <= b0 and b1 <= key[3]:
                return key, flat
        return None


class ProjectorMapping:
    """world mm -> projector px from a Homography, a PlaneCamera or a (3, 3) array.

    With lens distortion (a PlaneCamera that has one) only the footprints' corners are
    distorted, their edges stay straight between them: a projector's distortion bends a
    0.2 mm edge by far less than a pixel.
    """

    def __init__(self, projector: Homography | PlaneCamera | np.ndarray):
        if isinstance(projector, PlaneCamera):
            # (an ideal lens: the homography alone)
            self.to_px = projector.world_to_pixel if projector.distortion is not None else projector.homography.apply
        else:
            if not isinstance(projector, Homography):
                projector = Homography(np.asarray(projector, dtype=np.float64))
            self.to_px = projector.apply

    def to_px_rows(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`to_px` of points given as rows (2, m) (x, y), returned as rows (2, m) (u, v)."""
        return np.ascontiguousarray(self.to_px(rows.T).T)
