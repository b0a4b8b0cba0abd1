"""Stage 4 (material part): T(S_j) -> kbar(S_j) through the strip's calibration curve.

The curve (:class:`labctl.kbar_curve.KbarCurve`) is monotone and known only on its
calibrated temperature range. Outside it the curve's value is its end value and the station
is flagged ``out_of_range``; :class:`ReconstructConfig` says whether such a station stays
valid ("clamp": the LCE's curve saturates at both ends, so the end value is a fair estimate)
or not ("invalid", the default: nothing outside the calibration is trusted). Stations the
thermal sample did not measure (invalid, stale) are invalid here too; their kbar is NaN
where the temperature is NaN.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labctl.kbar_curve import KbarCurve
from labctl.perception.config import PerceptionConfig, ReconstructConfig, part
from labctl.perception.thermal import ThermalSample

__all__ = ["Reconstruction", "reconstruct_kbar"]


@dataclass(frozen=True)
class Reconstruction:
    """Preferred curvature along the strip.

    kbar_per_L: (n,) float64 kbar(S_j), 1/L (the curve's end value out of range, NaN where
        the temperature is unknown).
    valid: (n,) bool: measured this tick, and in range (or out of range with policy "clamp").
    out_of_range: (n,) bool: the temperature was outside the curve's calibrated range.
    temp_c: (n,) the temperatures it was computed from, C.
    fresh: the thermal sample's freshness (a stale sample gives no valid station).
    """

    kbar_per_L: np.ndarray
    valid: np.ndarray
    out_of_range: np.ndarray
    temp_c: np.ndarray
    fresh: bool


def reconstruct_kbar(sample: ThermalSample, curve: KbarCurve,
                     cfg: ReconstructConfig | PerceptionConfig | None = None) -> Reconstruction:
    """kbar(S_j) of a thermal sample through the calibration curve (module docstring).

    cfg: :class:`ReconstructConfig` (or a :class:`PerceptionConfig`)."""
    cfg = part(cfg, "reconstruct", ReconstructConfig)
    temp = np.asarray(sample.temp_c, dtype=np.float64)
    known = np.isfinite(temp)
    values, out = curve.kbar(np.where(known, temp, curve.temp_min_c))
    kbar = np.where(known, values, np.nan)
    out_of_range = out & known
    valid = np.asarray(sample.valid, dtype=bool) & known & bool(sample.fresh)
    if cfg.out_of_range == "invalid":
        valid &= ~out_of_range
    return Reconstruction(kbar_per_L=kbar, valid=valid, out_of_range=out_of_range, temp_c=temp.copy(),
                          fresh=bool(sample.fresh))
