"""Perception from the simulated world's ground truth, for scenes that render no frames.

A theory-level scene (``render: false`` for both cameras, examples/scenes/theory_only.yaml)
models heat and shape only: its cameras deliver frames with empty images, so the pipeline
cannot track or sample them. :class:`TruthPerception` stands in for stages 2-3 of the tick:
for each frame it takes the world's state at that frame's exposure (the camera's
``sample_for``: positions and temperatures at the scene's stations), and hands the
pipeline what perfect tracking and thermal sampling would:

- the track: the true centreline at the pipeline's stations, projected into the visible
  camera (every station valid, quality 1, the true apparent width: the strip's
  ``band_width_mm`` at the centre station's scale);
- the shape: :func:`labctl.perception.measure_shape` of that track (exact points);
- the frame's state as thermal sampling reads it from the frame's header
  (:func:`labctl.perception.thermal.frame_condition`): stale when frozen, during a flat-field
  correction or on a repeated counter (then :func:`~labctl.perception.thermal.stale_sample`:
  every station invalid, the last fresh temperatures), and a fresh frame's flags
  ("ffc-imminent", "counter-reset"), which the pipeline's FFC hold needs;
- the temperature of a fresh frame: the true strip temperature at the stations, valid where
  thermal sampling can measure it: not at the stations whose centre in the thermal camera
  (the calibration's) lies within ``clamp_exclusion_px + along_half_px`` of a clamp point,
  perception's own clamp rule
  (:func:`labctl.perception.sample_temperature`, flag "clamp"; ~1.0-1.2 mm at each clamp on
  the default rig). The controller then lights those end stations open-loop as it does on
  the rendered rig (:func:`labctl.pipeline.light_end_zones`).

What is left out is exactly perception's error (noise, blur, partial views, registration),
which the rendered scenes are for. Control and safety are unchanged; the loop lights the
strip station by station (:meth:`sim.world.World.set_station_light`: the light of a mask
drawn along this perfect track), so the thermal frame's sample needs its temperatures only,
not its shape.
"""

from __future__ import annotations

import numpy as np

from labctl.perception import PerceptionConfig, measure_shape
from labctl.perception.config import ThermalConfig, part
from labctl.perception.thermal import (TH_CLAMP, ThermalSample, ThermalState, frame_condition, near_clamp,
                                       stale_sample)
from labctl.track import Track


class TruthPerception:
    """Track, shape and temperature from the ground truth of a :class:`sim.devices.SimRig`.

    sim_rig: the rig whose cameras delivered the frames. calibration: the CalibrationSet the
    pipeline uses (its visible camera places the stations). geometry: the strip.
    perception: the pipeline's PerceptionConfig (stations and shape settings).
    """

    def __init__(self, sim_rig, calibration, geometry, perception: PerceptionConfig):
        self.rig = sim_rig
        self.calibration = calibration
        self.geometry = geometry
        self.perception = perception
        self.stations = geometry.stations(perception.n_stations)
        self._thermal_cfg = part(perception, "thermal", ThermalConfig)
        g = geometry
        # the two clamp points in the thermal camera, px (2, 2), as sample_temperature projects them
        self._clamp_px = calibration.thermal.world_to_pixel(
            np.array([g.left_clamp_mm, g.right_clamp_mm], dtype=np.float64))
        n = self.stations.size
        scene_s = sim_rig.world.station_s
        #: the pipeline's stations are the scene's (the default): the world's values are taken as they are
        self._same_stations = scene_s.shape == self.stations.shape and bool(np.array_equal(scene_s, self.stations))
        self._valid = np.ones(n, bool)
        self._valid.setflags(write=False)
        self._nan = np.full(n, np.nan)
        self._nan.setflags(write=False)
        self._ones = np.ones(n)
        self._ones.setflags(write=False)

    def near_clamp(self, world_mm: np.ndarray) -> np.ndarray:
        """(n,) bool: the stations at world_mm (n, 2) that thermal sampling flags "clamp" (their
        centre in the calibration's thermal camera within the clamp reach of a clamp point:
        :func:`labctl.perception.thermal.near_clamp`)."""
        return near_clamp(self.calibration.thermal.world_to_pixel(world_mm), self._clamp_px, self._thermal_cfg)

    def __call__(self, visible, thermal, prev_track: Track | None, thermal_state: ThermalState | None):
        """(track, shape measures, thermal sample, thermal state) of this tick's frames."""
        # the frames' world states, at the scene's stations (the world's own), read as the
        # renderers would draw them and interpolated to the pipeline's stations
        scene_s = self.rig.world.station_s
        xy = self.rig.visible.sample_for(visible).xy_mm
        s = self.stations
        if self._same_stations:
            world_mm = xy
        else:
            world_mm = np.stack([np.interp(s, scene_s, xy[:, 0]), np.interp(s, scene_s, xy[:, 1])], 1)
        cam = self.calibration.visible
        n = s.size
        xy_px = cam.world_to_pixel(world_mm)
        d = np.empty_like(xy_px)  # np.gradient along the stations: central differences, one-sided at the ends
        d[1:-1] = xy_px[2:] - xy_px[:-2]
        d[0] = xy_px[1] - xy_px[0]
        d[-1] = xy_px[-1] - xy_px[-2]
        width_px = self.geometry.band_width_mm * float(cam.px_per_mm(world_mm[n // 2]))
        track = Track(s=s, xy_px=xy_px, tangent_rad=np.arctan2(d[:, 1], d[:, 0]), valid=self._valid,
                      width_px=width_px, quality=1.0, found=True, world_mm=world_mm,
                      half_width_px=np.full(n, 0.5 * width_px))
        shape = measure_shape(track, self.geometry, cam, self.perception)
        # the frame's freshness and header flags as thermal sampling reads them (frozen, FFC
        # in progress or announced, repeated counter): the pipeline's FFC hold needs them
        reason, header_flags = frame_condition(thermal, thermal_state)
        if reason is not None:
            sample, state = stale_sample(thermal, n, reason, thermal_state)
            return track, shape, sample, state
        th = self.rig.thermal.sample_for(thermal)
        temp = th.station_temp_c if self._same_stations else np.interp(s, scene_s, th.station_temp_c)
        clamp = self.near_clamp(world_mm)  # (where the track puts the stations, as perception)
        flags = np.where(clamp, np.uint16(TH_CLAMP), np.uint16(0))
        sample = ThermalSample(temp_c=temp, valid=~clamp, fresh=True, stale_reason=None, registration_drift_px=0.0,
                               drift_exceeded=False, coverage=self._ones, width_px=self._nan,
                               background_c=self._nan, station_flags=flags,
                               drift_vector_px=np.zeros(2), registration_stations=n, counter=int(thermal.counter),
                               t_device_s=float(thermal.t_device_s), flags=header_flags)
        return track, shape, sample, ThermalState(int(thermal.counter), float(thermal.t_device_s), sample, 0)
