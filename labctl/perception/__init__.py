"""Perception: stages 2-4 of the tick (DESIGN.md), pure functions of frames and explicit state.

- :func:`track` (visible frame + previous track -> :class:`labctl.track.Track`),
- :func:`measure_shape` (track -> :class:`ShapeMeasures`: centre height, mode amplitudes,
  curvature, up/down state, mid-snap),
- :func:`sample_temperature` (thermal frame + track -> :class:`ThermalSample`, with
  staleness and the registration check; :class:`ThermalState` carries what is needed from
  frame to frame),
- :func:`reconstruct_kbar` (sample + calibration curve -> :class:`Reconstruction`).

Settings: :mod:`labctl.perception.config`. Method, accuracy and speed: docs/perception.md.
"""

from labctl.perception.config import (
    PerceptionConfig,
    ReconstructConfig,
    ShapeConfig,
    ThermalConfig,
    TrackingConfig,
    perception_config_from_section,
)
from labctl.perception.reconstruct import Reconstruction, reconstruct_kbar
from labctl.perception.shape import ShapeMeasures, measure_shape
from labctl.perception.thermal import ThermalSample, ThermalState, sample_temperature
from labctl.perception.tracking import TrackDetails, track, track_with_details

__all__ = [
    "PerceptionConfig",
    "ReconstructConfig",
    "ShapeConfig",
    "ThermalConfig",
    "TrackingConfig",
    "perception_config_from_section",
    "Reconstruction",
    "reconstruct_kbar",
    "ShapeMeasures",
    "measure_shape",
    "ThermalSample",
    "ThermalState",
    "sample_temperature",
    "TrackDetails",
    "track",
    "track_with_details",
]
