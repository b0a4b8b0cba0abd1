"""Frames as they leave the devices, before any processing.

Each frame carries its image, the device's own timestamp and the device's frame counter, so
the loop can tell a new frame from a repeated one and measure latency. Arrays are never
copied by these types; producers hand over arrays they will not write to again.

Exposure time
-------------
What moment a device timestamp means differs between devices (the start of the exposure,
the arrival of the frame's first USB packet, ...). Each camera therefore states its
``exposure_offset_s``: the middle of a frame's exposure minus the frame's ``t_device_s``
(s; negative when the stamp comes after the exposure). :func:`exposure_time_s` applies it.
Simulated cameras (``sim.devices``) state what they produce; real ones take it from the rig
file (``devices.visible.exposure_offset_s``, ``devices.thermal.exposure_offset_s``,
docs/hardware.md). The pipeline pairs a thermal frame with the visible track at the thermal
exposure's time (:class:`labctl.pipeline.PipelineSettings`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np


class FfcState(enum.IntEnum):
    """Flat-field-correction state of a thermal camera (Lepton telemetry bits 4-5)."""

    NEVER = 0  # no FFC has run since start-up
    IMMINENT = 1  # an FFC will start in about 2 s
    IN_PROGRESS = 2  # shutter closed: the video is frozen
    COMPLETE = 3  # the last FFC has finished


@dataclass(frozen=True, slots=True)
class VisibleFrame:
    """One frame of the visible (shape-tracking) camera.

    image: (H, W) uint8 or uint16 mono intensity, row 0 at the top.
    t_device_s: the device's (driver's) timestamp of the frame, s, monotonic. What moment it
        means is the camera's ``exposure_offset_s`` (module docstring): uvcvideo stamps on
        CLOCK_MONOTONIC, at the start of exposure when the camera sends UVC clock
        information (HARDWARE.md), else when the frame's first USB packet arrived, after
        exposure and readout; simulated cameras: the start of exposure.
    counter: device frame counter; increases by one per frame the device produced.
    t_host_s: host clock time when the frame reached labctl, s (NaN if unknown).
    """

    image: np.ndarray
    t_device_s: float
    counter: int
    t_host_s: float = math.nan


@dataclass(frozen=True, slots=True)
class ThermalFrame:
    """One frame of the radiometric thermal camera.

    temp_c: (H, W) float32 temperature in degrees C, row 0 at the top.
    t_device_s: the device's (driver's) timestamp, s, monotonic; the moment it means is the
        camera's ``exposure_offset_s`` (module docstring). A PureThermal board over
        uvcvideo: the host's CLOCK_MONOTONIC at the frame's first USB packet, at least one
        sensor frame after the exposure (the board buffers a whole frame before sending);
        simulated cameras: the start of the bolometer's integration window.
    counter: device frame counter; a repeated counter means a duplicated (stale) frame.
    ffc_state: flat-field-correction state reported with the frame.
    frozen: True when the device says the video is not updating (FFC in progress).
    t_host_s: host clock time when the frame reached labctl, s (NaN if unknown).
    """

    temp_c: np.ndarray
    t_device_s: float
    counter: int
    ffc_state: FfcState = FfcState.COMPLETE
    frozen: bool = False
    t_host_s: float = math.nan


def exposure_time_s(frame: VisibleFrame | ThermalFrame, exposure_offset_s: float) -> float:
    """The middle of ``frame``'s exposure on its device clock, s: ``t_device_s`` plus the
    camera's stated ``exposure_offset_s`` (module docstring)."""
    return float(frame.t_device_s) + float(exposure_offset_s)


@dataclass(frozen=True, slots=True)
class ShownImage:
    """What the projector reports after an image was queued for display.

    t_flip_s: time at which the image reached the DMD (vblank/flip timestamp), s; NaN when
        the output has no reliable flip timestamps (fbdev).
    sequence: output frame (vblank) sequence number, or -1 if unknown.
    """

    t_flip_s: float
    sequence: int
