"""Device protocols: what the loop needs from a camera or a projector, and nothing more.

Real drivers (``hardware/``), simulated devices (``sim/``) and the replay rig all implement
these structurally (``typing.Protocol``); the loop never knows which it has. Every call that
can block takes a timeout and raises :class:`labctl.errors.DeviceTimeout` when it passes.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from labctl.frames import ShownImage, ThermalFrame, VisibleFrame


@runtime_checkable
class VisibleCamera(Protocol):
    """A mono camera that tracks the strip's shape."""

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the frames, pixels."""
        ...

    def latest(self, timeout_s: float) -> VisibleFrame:
        """The newest frame, waiting at most ``timeout_s`` for a first one; never a stale queue."""
        ...

    @property
    def unused_frames(self) -> int:
        """Frames the device produced that no ``latest`` call returned."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class ThermalCamera(Protocol):
    """A radiometric camera giving temperature in degrees C."""

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the frames, pixels."""
        ...

    def latest(self, timeout_s: float) -> ThermalFrame:
        """The newest frame, waiting at most ``timeout_s``; may repeat the previous counter."""
        ...

    @property
    def unused_frames(self) -> int: ...

    def close(self) -> None: ...


@runtime_checkable
class Projector(Protocol):
    """The DMD projector that heats the strip."""

    @property
    def size_px(self) -> tuple[int, int]:
        """(width, height) of the images it accepts, pixels (1920 x 1080 on the rig)."""
        ...

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        """Display ``image``: (height, width) bool or uint8 (0 = dark, 255 = full power)."""
        ...

    def dark(self) -> None:
        """Turn the light off now (all-zero image and, where possible, LEDs off). Never raises
        for a device that is already dark or closed; safety paths call it unconditionally."""
        ...

    def close(self) -> None:
        """Leave the projector dark and release it."""
        ...
