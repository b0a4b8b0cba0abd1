"""The strip as the rig holds it: what is known mechanically, before any camera looks.

World frame (shared by the simulator, calibration and perception): millimetres on the
plane of bending, x along the line of the clamps from the left clamp's edge, y up. The strip
leaves the left clamp at ``left_clamp_mm`` and enters the right clamp at ``right_clamp_mm``;
flat clamps hold it tangent to the x axis there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StripGeometry:
    """Where the clamps hold the strip and how big it is.

    length_mm: free length L between the clamps (material arc length), mm.
    thickness_mm: in the plane of bending; the side-on cameras see a band this wide
        (``apparent_width_mm`` overrides it when the view is not exactly side-on), mm.
    width_mm: across the plane of bending (along the cameras' line of sight), mm.
    eps: nominal end-to-end compression; the clamps are L (1 - eps) apart.
    apparent_width_mm: width of the band the cameras see, mm (None: the thickness).
    """

    length_mm: float = 40.0
    thickness_mm: float = 0.6
    width_mm: float = 3.5
    eps: float = 0.012
    apparent_width_mm: float | None = None

    @property
    def band_width_mm(self) -> float:
        return self.thickness_mm if self.apparent_width_mm is None else self.apparent_width_mm

    @property
    def left_clamp_mm(self) -> np.ndarray:
        """(2,) where the strip leaves the left clamp, mm."""
        return np.array([0.0, 0.0])

    @property
    def right_clamp_mm(self) -> np.ndarray:
        """(2,) where the strip enters the right clamp, mm."""
        return np.array([self.length_mm * (1.0 - self.eps), 0.0])

    def stations(self, n: int) -> np.ndarray:
        """n material stations s_j in [-1/2, 1/2] (units of L), evenly spaced, ends included."""
        return np.linspace(-0.5, 0.5, n)
