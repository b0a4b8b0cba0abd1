"""Calibration files: round trips, residual limits, age warnings, clear errors."""

import datetime as dt
import warnings

import numpy as np
import pytest
import yaml

from labctl.calibration_files import (CalibrationAgeWarning, CalibrationRejected, Header, load_plane_camera,
                                      now_iso, save_plane_camera)
from labctl.errors import ConfigError
from labctl.geometry import BrownConrady, Homography, PlaneCamera

CAM = PlaneCamera(Homography(np.array([[40.0, 0.2, 100.0], [0.1, -40.0, 900.0], [1e-5, 0.0, 1.0]])), 1920, 1080,
                  BrownConrady(2000.0, 2000.0, 960.0, 540.0, k1=-0.05, p2=1e-4))


def header(**kw):
    base = dict(kind="plane-camera", name="visible", date=now_iso(), rig="test",
                residuals={"rms_px": 0.1, "max_px": 0.4}, limits={"rms_px": 0.5, "max_px": 2.0})
    base.update(kw)
    return Header(**base)


def test_round_trip_preserves_the_mapping(tmp_path):
    path = save_plane_camera(tmp_path / "visible.yaml", CAM, header())
    cam, hdr = load_plane_camera(path)
    pts = np.array([[0.0, 0.0], [20.0, 5.0], [40.0, 10.0]])
    assert np.allclose(cam.world_to_pixel(pts), CAM.world_to_pixel(pts), atol=1e-9)
    assert hdr.residuals == {"rms_px": 0.1, "max_px": 0.4}


def test_residual_over_limit_is_refused(tmp_path):
    path = save_plane_camera(tmp_path / "v.yaml", CAM, header(residuals={"rms_px": 0.9}))
    with pytest.raises(CalibrationRejected, match=r"v\.yaml: residuals\.rms_px: .*limit 0\.5"):
        load_plane_camera(path)


def test_old_calibration_warns(tmp_path):
    old = (dt.datetime.now(dt.timezone.utc) - dt.timedelta(days=90)).isoformat()
    path = save_plane_camera(tmp_path / "v.yaml", CAM, header(date=old))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        load_plane_camera(path)
    assert any(issubclass(w.category, CalibrationAgeWarning) and "90 days old" in str(w.message) for w in caught)


@pytest.mark.parametrize("field, value, match", [
    ("homography_mm_to_px", [[1, 0], [0, 1]], "homography_mm_to_px"),
    ("kind", "kbar_curve", "kind"),
    ("version", 99, "version"),
    ("date", "yesterday", "date"),
    ("size_px", [1920], "size_px"),
])
def test_bad_fields_are_named(tmp_path, field, value, match):
    path = save_plane_camera(tmp_path / "v.yaml", CAM, header())
    data = yaml.safe_load(path.read_text())
    data[field] = value
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match=match):
        load_plane_camera(path)
