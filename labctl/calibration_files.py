"""Calibration files and the calibration set the loop loads.

Every calibration file is versioned YAML with a common header:

    version: 1
    kind: plane-camera            # or kbar_curve (see labctl.kbar_curve), latency
    name: projector               # which device it calibrates
    date: 2026-12-12T10:00:00+00:00
    rig: sim-default
    residuals: {rms_px: 0.08, max_px: 0.31}
    limits: {rms_px: 0.5, max_px: 2.0}   # the loop refuses the file if a residual exceeds its limit
    summary: {points: 96, pattern: dots-12x8}

A ``plane-camera`` file maps world millimetres on the strip's plane to the device's pixels
(a :class:`labctl.geometry.PlaneCamera`: homography plus optional Brown-Conrady distortion).
The visible camera, the thermal camera and the projector are each one, all on the same world
plane, so every registration (visible -> thermal, visible -> projector) is a composition
through that plane.

A calibration set is a folder with ``visible.yaml``, ``thermal.yaml``, ``projector.yaml``
(plane cameras), ``kbar_T.yaml`` (the strip's curve; its fit residuals and limits are in
``kbar_T.report.yaml``, checked like every header) and optionally ``latency.yaml``.
"""

from __future__ import annotations

import datetime as dt
import os
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from labctl.config import Section, load_yaml
from labctl.errors import ConfigError
from labctl.geometry import BrownConrady, Homography, PlaneCamera

FILE_VERSION = 1
DEFAULT_MAX_AGE_DAYS = 30.0
SET_FILES = {"visible": "visible.yaml", "thermal": "thermal.yaml", "projector": "projector.yaml"}


class CalibrationRejected(ConfigError):
    """A calibration file whose residuals exceed its limits (or the loop's)."""


class CalibrationAgeWarning(UserWarning):
    """A calibration file older than the allowed age."""


@dataclass(frozen=True)
class Header:
    """The common header of a calibration file (see the module docstring)."""

    kind: str
    name: str
    date: str
    rig: str
    residuals: dict[str, float] = field(default_factory=dict)
    limits: dict[str, float] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    version: int = FILE_VERSION

    def to_dict(self) -> dict[str, Any]:
        return {"version": self.version, "kind": self.kind, "name": self.name, "date": self.date,
                "rig": self.rig, "residuals": dict(self.residuals), "limits": dict(self.limits),
                "summary": dict(self.summary)}

    def age_days(self, now: dt.datetime | None = None) -> float:
        now = now or dt.datetime.now(dt.timezone.utc)
        when = dt.datetime.fromisoformat(self.date)
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.timezone.utc)
        return (now - when).total_seconds() / 86400.0


def now_iso() -> str:
    return dt.datetime.now(dt.timezone.utc).replace(microsecond=0).isoformat()


def parse_header(sec: Section, kind: str) -> Header:
    version = sec.integer("version", min=1)
    if version > FILE_VERSION:
        raise sec.error("version", version, f"written by a newer labctl (this one reads up to {FILE_VERSION})")
    got = sec.string("kind")
    if got != kind:
        raise sec.error("kind", got, f"expected a {kind} calibration file")
    date = sec.string("date") if not isinstance(sec.raw("date"), dt.datetime) else sec.raw("date").isoformat()
    try:
        dt.datetime.fromisoformat(date)
    except ValueError:
        raise sec.error("date", date, "must be an ISO 8601 date-time") from None
    return Header(kind=kind, name=sec.string("name"), date=date, rig=sec.string("rig"),
                  residuals=_floats(sec.section("residuals")), limits=_floats(sec.section("limits")),
                  summary=dict(sec.section("summary").data), version=version)


def _floats(sec: Section) -> dict[str, float]:
    return {str(k): sec.number(str(k)) for k in list(sec.keys())}


def check_header(header: Header, file: str | None, *, max_age_days: float = DEFAULT_MAX_AGE_DAYS,
                 now: dt.datetime | None = None) -> None:
    """Refuse residuals above their limits (CalibrationRejected); warn when the file is old."""
    for key, limit in header.limits.items():
        value = header.residuals.get(key)
        if value is not None and value > limit:
            raise CalibrationRejected(file, f"residuals.{key}", value,
                                      f"calibration residual exceeds its limit {limit:g}; recalibrate")
    age = header.age_days(now)
    if age > max_age_days:
        warnings.warn(f"{file}: calibration is {age:.0f} days old (limit {max_age_days:g}); consider recalibrating",
                      CalibrationAgeWarning, stacklevel=2)


# -- plane cameras ------------------------------------------------------------------------


def plane_camera_to_dict(camera: PlaneCamera, header: Header) -> dict[str, Any]:
    out = header.to_dict()
    out["size_px"] = [int(camera.width_px), int(camera.height_px)]
    out["homography_mm_to_px"] = [[float(v) for v in row] for row in camera.homography.matrix]
    d = camera.distortion
    out["distortion"] = None if d is None else {
        "fx_px": d.fx_px, "fy_px": d.fy_px, "cx_px": d.cx_px, "cy_px": d.cy_px,
        "k1": d.k1, "k2": d.k2, "k3": d.k3, "p1": d.p1, "p2": d.p2}
    return out


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` as :func:`write_bytes_atomic` does."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` so that a crash never leaves half a file and nothing can be
    redirected: the bytes go to a new file of unpredictable name in the same folder (created
    with O_EXCL: an existing file or symbolic link there is never opened), are synced, made
    readable (0644) and renamed over ``path`` (``os.replace`` replaces a symbolic link at
    ``path`` itself instead of following it)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fchmod(fh.fileno(), 0o644)
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def save_plane_camera(path: str | Path, camera: PlaneCamera, header: Header) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(path, yaml.safe_dump(plane_camera_to_dict(camera, header), sort_keys=False))


def load_plane_camera(path: str | Path, *, check: bool = True,
                      max_age_days: float = DEFAULT_MAX_AGE_DAYS) -> tuple[PlaneCamera, Header]:
    """Read a plane-camera calibration file; ConfigError naming file/field/value if invalid."""
    sec = load_yaml(path, what="calibration")
    header = parse_header(sec, "plane-camera")
    size = sec.array("size_px", length=2)
    rows = sec.raw("homography_mm_to_px")
    try:
        matrix = np.asarray(rows, dtype=float)
    except (TypeError, ValueError):
        raise sec.error("homography_mm_to_px", rows, "must be a 3 x 3 matrix of numbers") from None
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise sec.error("homography_mm_to_px", rows, "must be a 3 x 3 matrix of finite numbers")
    dist = None
    raw_d = sec.raw("distortion", None)
    if raw_d is not None:
        ds = sec.section("distortion")
        try:
            dist = BrownConrady(**{k: ds.number(k, default=0.0) for k in
                                   ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "k3", "p1", "p2")})
        except ValueError as exc:
            raise sec.error("distortion", raw_d, str(exc)) from None
        ds.reject_unknown()
    try:
        camera = PlaneCamera(Homography(matrix), int(size[0]), int(size[1]), dist)
    except ValueError as exc:
        raise sec.error("homography_mm_to_px", rows, str(exc)) from None
    sec.reject_unknown()
    if check:
        check_header(header, str(path), max_age_days=max_age_days)
    return camera, header


# -- the set ------------------------------------------------------------------------------


@dataclass(frozen=True)
class CalibrationSet:
    """Everything the loop needs to relate the three devices and the material.

    visible, thermal, projector: world mm on the strip's plane -> each device's pixels.
    kbar_curve: the strip's preferred curvature against temperature (labctl.kbar_curve.KbarCurve).
    latency_s: camera-to-projector loop-back latency, s (NaN if not measured).
    headers: the header of each file, by name, for the session record.
    folder: where it was read from (None if built in memory, e.g. from a scene's truth).
    """

    visible: PlaneCamera
    thermal: PlaneCamera
    projector: PlaneCamera
    kbar_curve: Any
    latency_s: float = float("nan")
    headers: dict[str, Header] = field(default_factory=dict)
    folder: Path | None = None

    def visible_to_thermal(self, points_px: np.ndarray) -> np.ndarray:
        return self.thermal.world_to_pixel(self.visible.pixel_to_world(points_px))

    def visible_to_projector(self, points_px: np.ndarray) -> np.ndarray:
        return self.projector.world_to_pixel(self.visible.pixel_to_world(points_px))


def load_calibration_set(folder: str | Path, *, max_age_days: float = DEFAULT_MAX_AGE_DAYS) -> CalibrationSet:
    """Read a calibration folder; refuses files whose residuals exceed their limits."""
    from labctl.kbar_curve import load_kbar_curve

    folder = Path(folder)
    if not folder.is_dir():
        raise ConfigError(str(folder), "calibration", str(folder), "no such calibration folder")
    cams, headers = {}, {}
    for name, fname in SET_FILES.items():
        path = folder / fname
        if not path.exists():
            raise ConfigError(str(path), "file", fname, f"the calibration set has no {name} calibration")
        cams[name], headers[name] = load_plane_camera(path, max_age_days=max_age_days)
    curve_path = folder / "kbar_T.yaml"
    if not curve_path.exists():
        raise ConfigError(str(curve_path), "file", "kbar_T.yaml", "the calibration set has no kbar(T) curve")
    curve = load_kbar_curve(curve_path)
    report_path = folder / "kbar_T.report.yaml"  # the curve file has no header: its fit report does
    if not report_path.exists():
        raise ConfigError(str(report_path), "file", "kbar_T.report.yaml",
                          "the calibration set has a kbar(T) curve but not its fit report, so the fit cannot "
                          "be checked against its limits (recalibrate: labctl calibrate kbar)")
    sec = load_yaml(report_path, what="calibration")
    headers["kbar_T"] = parse_header(sec, "kbar-calibration")
    check_header(headers["kbar_T"], str(report_path), max_age_days=max_age_days)
    latency = float("nan")
    lat_path = folder / "latency.yaml"
    if lat_path.exists():
        sec = load_yaml(lat_path, what="calibration")
        headers["latency"] = parse_header(sec, "latency")
        check_header(headers["latency"], str(lat_path), max_age_days=max_age_days)
        latency = sec.number("median_s", min=0.0)
    return CalibrationSet(cams["visible"], cams["thermal"], cams["projector"], curve, latency, headers, folder)
