"""The configuration a session file keeps (JSON bytes): the pipeline's settings, the scene and
the calibration set a run used, so that a replay can rebuild them.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def pipeline_snapshot(pipeline) -> bytes:
    """What replay needs besides the protocol and calibration to rebuild the same pipeline:
    the perception settings, the pipeline settings, the strip geometry and the stations s_j
    the run used, as JSON."""
    import dataclasses
    import json

    return json.dumps({
        "version": 1,
        "stations": {"s": [float(v) for v in pipeline.stations], "unit": "L",
                     "description": "material stations s_j = S_j / L - 1/2, S_j the arc length from the left "
                                    "clamp (the per-tick arrays of n values are at these)"},
        "perception": dataclasses.asdict(pipeline.perception),
        "settings": dataclasses.asdict(pipeline.settings),
        "geometry": dataclasses.asdict(pipeline.geometry),
        "projector_shape": list(pipeline.mask.shape),
    }, indent=1).encode()


def _plain(obj: Any) -> Any:
    """``obj`` as JSON values: dataclasses field by field, enums by value, arrays as lists,
    objects with ``to_dict`` (kbar curves) by it, paths as text."""
    import dataclasses
    import enum
    from pathlib import PurePath

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, PurePath):
        return str(obj)
    if hasattr(obj, "to_dict"):
        return _plain(obj.to_dict())
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot record a {type(obj).__name__} in a session snapshot")


def scene_snapshot(scene) -> bytes:
    """The simulated world a run used, every value written out (the :class:`sim.scene.Scene`
    field by field, as JSON): also for the built-in default, which an empty scene file gives."""
    import json

    return json.dumps({"version": 1, "kind": "scene-values", "scene": _plain(scene)}, indent=1).encode()


def calibration_snapshot(calibration) -> bytes:
    """The calibration a run used, in full (the three plane cameras as their calibration files
    hold them, the kbar(T) curve, the latency), as JSON: also when it is the simulator's truth,
    built in memory. Replay rebuilds the run's calibration from it (labctl.replay.recorded_calibration)."""
    import json

    from labctl.calibration_files import Header, now_iso, plane_camera_to_dict

    cams = {}
    for name in ("visible", "thermal", "projector"):
        header = calibration.headers.get(name) or Header("plane-camera", name, now_iso(), "unknown", {}, {}, {})
        cams[name] = plane_camera_to_dict(getattr(calibration, name), header)
    latency = float(calibration.latency_s)
    return json.dumps({"version": 1, "folder": None if calibration.folder is None else str(calibration.folder),
                       **cams, "kbar_curve": calibration.kbar_curve.to_dict(),
                       "latency_s": latency if math.isfinite(latency) else None}, indent=1).encode()
