"""The rig's optics: camera and projector poses, the clamps, and one device's image mapped into another's.

World frame (mm): x along the clamp line from the left clamp's face, y up, the strip's plane
of bending is z = 0 and every device looks at it (the strip is seen side-on, as a band of
apparent width ``apparent_width_mm`` around its centreline). Every device is a
:class:`labctl.geometry.PlaneCamera` (world mm <-> its pixels); pixel centres are at
integer coordinates.

The strip as a camera sees it is in :mod:`sim.centreline` (the dense centreline, its band's
edges in pixels, the projected ground truth) and :mod:`sim.coverage` (the band rasterised by
exact pixel-area coverage).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labctl.geometry import BrownConrady, Homography, PlaneCamera, as_points
from sim.centreline import DEFAULT_APPARENT_WIDTH_MM, ProjectedStations, project_stations

__all__ = [
    "CameraPose",
    "default_visible_pose",
    "default_thermal_pose",
    "default_projector_pose",
    "camera_from_pose",
    "ClampBlock",
    "default_clamps",
    "RigOptics",
    "default_rig_optics",
    "PlaneRemap",
]


# --------------------------------------------------------------------------------------
# Poses
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraPose:
    """A pinhole device looking at the plane z = 0 from the +z side.

    width_px, height_px: image size.
    target_mm: (x, y) world point on the optical axis (it lands on the image centre).
    px_per_mm: scale at the target for a frontal view (focal length = px_per_mm * distance).
    distance_mm: from the centre of projection to the target.
    yaw_deg, pitch_deg, roll_deg: rotations of the device about its own y (vertical), x
        (horizontal) and optical axes, applied in that order after the frontal view.
    k1, k2, k3, p1, p2: Brown-Conrady coefficients in normalised coordinates (OpenCV's),
        normalised by the focal length about the image centre. All zero: no distortion.
    """

    width_px: int
    height_px: int
    target_mm: tuple[float, float]
    px_per_mm: float
    distance_mm: float
    yaw_deg: float = 0.0
    pitch_deg: float = 0.0
    roll_deg: float = 0.0
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self) -> None:
        for name in ("width_px", "height_px"):
            v = getattr(self, name)
            if int(v) != v or v <= 0:
                raise ValueError(f"CameraPose.{name}: must be a positive integer, got {v!r}")
        for name in ("px_per_mm", "distance_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"CameraPose.{name}: must be finite and > 0, got {v!r}")
        for name in ("yaw_deg", "pitch_deg", "roll_deg"):
            v = getattr(self, name)
            if not (math.isfinite(v) and abs(v) < 60.0):
                raise ValueError(f"CameraPose.{name}: must be within +-60 degrees, got {v!r}")

    @property
    def focal_px(self) -> float:
        return self.px_per_mm * self.distance_mm


def _rot(axis: int, deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    if axis == 0:
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)
    if axis == 1:
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def camera_from_pose(pose: CameraPose) -> PlaneCamera:
    """The :class:`PlaneCamera` of a pinhole device at ``pose`` (homography K [r1 r2 t])."""
    # Frontal view from +z: camera x = world x, camera y (down) = -world y, optical axis -z.
    r0 = np.diag([1.0, -1.0, -1.0])
    r = _rot(2, pose.roll_deg) @ _rot(0, pose.pitch_deg) @ _rot(1, pose.yaw_deg) @ r0
    target = np.array([pose.target_mm[0], pose.target_mm[1], 0.0])
    centre = target - pose.distance_mm * (r.T @ np.array([0.0, 0.0, 1.0]))
    f = pose.focal_px
    cx = 0.5 * (pose.width_px - 1)
    cy = 0.5 * (pose.height_px - 1)
    k = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    h = k @ np.column_stack([r[:, 0], r[:, 1], -r @ centre])
    dist = BrownConrady(f, f, cx, cy, pose.k1, pose.k2, pose.k3, pose.p1, pose.p2)
    return PlaneCamera(Homography(h), pose.width_px, pose.height_px, dist)


# --------------------------------------------------------------------------------------
# Clamps and the rig
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ClampBlock:
    """A clamp seen side-on: the rectangle [x_min, x_max] x [y_min, y_max] in world mm.

    It is in front of the strip (occludes it) and of the background.
    """

    x_min_mm: float
    x_max_mm: float
    y_min_mm: float
    y_max_mm: float

    def __post_init__(self) -> None:
        vals = (self.x_min_mm, self.x_max_mm, self.y_min_mm, self.y_max_mm)
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"ClampBlock: coordinates must be finite, got {vals}")
        if not (self.x_max_mm > self.x_min_mm and self.y_max_mm > self.y_min_mm):
            raise ValueError(f"ClampBlock: need x_max > x_min and y_max > y_min, got {vals}")

    def contains(self, points_mm: np.ndarray) -> np.ndarray:
        """(...,) bool: world points (..., 2) inside the block (closed)."""
        p = as_points(points_mm, "points_mm")
        return (
            (p[..., 0] >= self.x_min_mm)
            & (p[..., 0] <= self.x_max_mm)
            & (p[..., 1] >= self.y_min_mm)
            & (p[..., 1] <= self.y_max_mm)
        )


def default_clamps(span_mm: float, length_mm: float = 5.0, height_mm: float = 4.0) -> tuple[ClampBlock, ClampBlock]:
    """The two clamps for a strip clamped at x = 0 and x = span_mm on the line y = 0.

    length_mm: extent of each block along x, away from the strip; height_mm: along y,
    centred on the clamp line.
    """
    if not (span_mm > 0 and length_mm > 0 and height_mm > 0):
        raise ValueError("default_clamps: span, length and height must be > 0, "
                         f"got {span_mm}, {length_mm}, {height_mm}")
    h = 0.5 * height_mm
    return (ClampBlock(-length_mm, 0.0, -h, h), ClampBlock(span_mm, span_mm + length_mm, -h, h))


@dataclass(frozen=True)
class RigOptics:
    """Every device's view of the strip's plane, plus what occludes the strip.

    visible, thermal: the cameras; projector: world mm <-> projector pixels (the projector
    image's pixel (u, v) lights the world point projector.pixel_to_world((u, v))).
    clamps: the blocks in front of the strip's ends. apparent_width_mm: the band's width.
    span_mm: distance between the clamp faces (x of the right clamp face).
    """

    visible: PlaneCamera
    thermal: PlaneCamera
    projector: PlaneCamera
    clamps: tuple[ClampBlock, ...]
    span_mm: float
    apparent_width_mm: float = DEFAULT_APPARENT_WIDTH_MM

    def truth(self, stations_mm: np.ndarray) -> dict[str, ProjectedStations]:
        """Projected ground truth of ``stations_mm`` (n, 2) in each device, keyed by name."""
        return {
            name: project_stations(cam, stations_mm, self.apparent_width_mm, self.clamps)
            for name, cam in (("visible", self.visible), ("thermal", self.thermal), ("projector", self.projector))
        }


def default_visible_pose(span_mm: float, width_px: int = 1920, height_px: int = 1080) -> CameraPose:
    """The visible camera: 40 px/mm at 1920 px (48 x 27 mm field), 250 mm away, slightly
    off-frontal, mild barrel distortion (0.3 px at the corners)."""
    scale = width_px / 1920.0
    return CameraPose(width_px, height_px, (0.5 * span_mm, 0.0), 40.0 * scale, 250.0,
                      yaw_deg=1.5, pitch_deg=-2.0, roll_deg=0.4, k1=-0.05)


def default_thermal_pose(span_mm: float, width_px: int = 160, height_px: int = 120) -> CameraPose:
    """The thermal camera: 3.5 px/mm at 160 px (a 57-degree lens 42 mm from the strip, so the
    0.6 mm strip is ~2.1 px wide), looking in from the side (yaw 6 deg, pitch 4 deg),
    barrel distortion k1 = -0.08 (~4 px at the corners of 160 x 120)."""
    scale = width_px / 160.0
    return CameraPose(width_px, height_px, (0.5 * span_mm, 0.0), 3.5 * scale, 42.0,
                      yaw_deg=6.0, pitch_deg=4.0, roll_deg=-0.6, k1=-0.08)


def default_projector_pose(span_mm: float) -> CameraPose:
    """The projector: 1920 x 1080 over 40 x 22.5 mm (48 px/mm, 20.8 um/px, HARDWARE.md),
    frontal and centred on the strip."""
    return CameraPose(1920, 1080, (0.5 * span_mm, 0.0), 48.0, 200.0)


def default_rig_optics(
    strip_length_mm: float = 40.0,
    eps: float = 0.012,
    visible_size: tuple[int, int] = (1920, 1080),
    thermal_size: tuple[int, int] = (160, 120),
    apparent_width_mm: float = DEFAULT_APPARENT_WIDTH_MM,
    clamp_length_mm: float = 5.0,
    clamp_height_mm: float = 4.0,
) -> RigOptics:
    """The lab's rig (PHYSICS.md section 1): clamp faces ``strip_length_mm * (1 - eps)`` apart.

    visible_size / thermal_size: (width, height); other sizes see the same field of view
    (e.g. (640, 480) thermal at 14 px/mm).
    """
    if not (strip_length_mm > 0 and 0 <= eps < 1):
        raise ValueError(f"default_rig_optics: need strip_length_mm > 0 and 0 <= eps < 1, got {strip_length_mm}, {eps}")
    span = strip_length_mm * (1.0 - eps)
    return RigOptics(
        visible=camera_from_pose(default_visible_pose(span, *visible_size)),
        thermal=camera_from_pose(default_thermal_pose(span, *thermal_size)),
        projector=camera_from_pose(default_projector_pose(span)),
        clamps=default_clamps(span, clamp_length_mm, clamp_height_mm),
        span_mm=span,
        apparent_width_mm=apparent_width_mm,
    )


# --------------------------------------------------------------------------------------
# Mapping one device's image into another's
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlaneRemap:
    """Resample images of device ``src`` into the pixels of device ``dst`` through the plane.

    The maps (dst pixel -> src pixel, float32) are computed on first use and kept. For large
    destinations (over half a megapixel, e.g. the 1080p visible camera) they are computed
    exactly at the centres of ``block_px`` x ``block_px`` blocks (one block beyond the image
    all round) and bilinearly in between: 2.4e-4 px from the exact maps for the default
    visible camera, 0.05 s instead of 4 s. Smaller destinations, or block_px = 1, are
    computed at every pixel. Calls on a region of ``dst`` use slices of them. Bilinear
    sampling, zero outside ``src``.
    """

    src: PlaneCamera
    dst: PlaneCamera
    block_px: int = 8
    _maps: list = field(default_factory=list, init=False, repr=False)

    def maps(self) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        if not self._maps:
            h, w = self.dst.shape
            b = int(self.block_px)
            if b < 1 or w % b or h % b or h * w <= 500_000:
                b = 1
            kx, ky = w // b + 2, h // b + 2
            # block centres, the first block one block outside the image
            u = (np.arange(kx) + 0.5) * b - 0.5 - b
            v = (np.arange(ky) + 0.5) * b - 0.5 - b
            grid = np.stack(np.meshgrid(u, v), axis=-1)
            src_px = self.src.world_to_pixel(self.dst.pixel_to_world(grid))
            bad = ~np.isfinite(src_px).all(axis=-1)
            src_px[bad] = -1e6
            out = []
            for comp in (src_px[..., 0], src_px[..., 1]):
                comp = comp.astype(np.float32)
                if b > 1:
                    # cv2.resize maps output x to input (x + 0.5) / b - 0.5: block centres
                    comp = cv2.resize(comp, (kx * b, ky * b), interpolation=cv2.INTER_LINEAR)
                out.append(np.ascontiguousarray(comp[b : b + h, b : b + w]))
            self._maps.extend(out)
        return self._maps[0], self._maps[1]

    def __call__(self, src_image: np.ndarray, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """``src_image`` (src H, W), any cv2 dtype -> float32 image over dst[rows, cols]."""
        import cv2

        img = np.asarray(src_image)
        if img.shape[:2] != self.src.shape:
            raise ValueError(f"PlaneRemap: source image must have shape {self.src.shape}, got {img.shape}")
        if img.dtype == bool:
            img = img.astype(np.uint8)
        mx, my = self.maps()
        return cv2.remap(img.astype(np.float32, copy=False), mx[rows, cols], my[rows, cols], cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)

    def rows(self, src_rows: np.ndarray, row0: int, rows: slice = slice(None), cols: slice = slice(None)) -> np.ndarray:
        """As calling it on a source image that is ``src_rows`` (k, src W) at rows row0 ..
        row0 + k and zero elsewhere, converting only those rows to float: float32 over
        dst[rows, cols]. Equal to the whole-image call when the image is zero outside them
        (the offset is subtracted from the map exactly, so the samples' weights are the same)."""
        import cv2

        img = np.asarray(src_rows)
        if img.ndim != 2 or img.shape[1] != self.src.shape[1]:
            raise ValueError(f"PlaneRemap.rows: source rows must be (k, {self.src.shape[1]}), got {img.shape}")
        if img.dtype == bool:
            img = img.astype(np.uint8)
        mx, my = self.maps()
        my_roi = my[rows, cols]
        if row0:
            my_roi = my_roi - np.float32(row0)
        return cv2.remap(np.asarray(img, dtype=np.float32), mx[rows, cols], my_roi, cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
