"""Stage 5 of the tick: decide which stations to illuminate.

A controller maps measured temperatures and target temperatures at the material stations to
an on/off decision per station. Controllers are pure: the state they carry from tick to tick
(e.g. the previous decision, for hysteresis) is passed in and returned, so replay with the
same inputs reproduces the same decisions exactly.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np


class Controller(Protocol):
    """What the loop needs from a controller."""

    name: str

    def initial_state(self, n_stations: int) -> np.ndarray:
        """The state before the first tick (for bang-bang: all off), shape (n,)."""
        ...

    def decide(self, temp_c: np.ndarray, target_temp_c: np.ndarray, usable: np.ndarray,
               state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(on (n,) bool, new state). Stations that are not ``usable`` are never on."""
        ...


@dataclass(frozen=True)
class BangBang:
    """Illuminate where T < T*, with an optional hysteresis band.

    hysteresis_k: full width of the band, K. A station turns on below T* - h/2, off above
    T* + h/2, and keeps its previous decision in between. h = 0 is plain bang-bang
    (on exactly where T < T*).
    mirror: decide each pair of mirror-image stations (s, -s) together, on their mean
    temperature and mean target (stations must be symmetric about s = 0). The stimulus then
    has no antisymmetric part from measurement noise and switching ripple: what seeds the
    asymmetric mode and makes an arch snap below its (branch-point) threshold.
    spread_k: full width of a fixed per-station offset of the switching thresholds, K
    (:func:`switch_offsets`: a zero-mean low-discrepancy sequence along the strip). Stations
    held at the same target would otherwise switch in step (their ~1 s cycles lock through
    conduction and the common thermal frame), so the light, and the stimulus's mode-0 part,
    ripples coherently; offset thresholds spread their switching phases. The offsets move
    each station's mean temperature by at most spread_k / 2 in a pattern that alternates from
    station to station, which a clamped arch's low modes do not feel. 0: no offsets.
    """

    hysteresis_k: float = 0.0
    mirror: bool = False
    spread_k: float = 0.0
    name: str = "bang-bang"

    def initial_state(self, n_stations: int) -> np.ndarray:
        return np.zeros(n_stations, dtype=bool)

    def decide(self, temp_c: np.ndarray, target_temp_c: np.ndarray, usable: np.ndarray,
               state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        half = 0.5 * self.hysteresis_k
        if self.mirror:
            both = usable & usable[::-1]
            temp_c = 0.5 * (temp_c + temp_c[::-1])
            target_temp_c = 0.5 * (target_temp_c + target_temp_c[::-1])
            usable = both
        error = target_temp_c - temp_c
        if self.spread_k != 0.0:
            error = error + self.spread_k * switch_offsets(error.size, self.mirror)
        if half == 0.0:
            on = error > 0.0
        else:
            on = np.where(error > half, True, np.where(error < -half, False, state))
        on = on & usable & np.isfinite(error)
        return on, on


_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


@functools.lru_cache(maxsize=8)
def switch_offsets(n_stations: int, mirror: bool = False) -> np.ndarray:
    """(n,) float64 per-station threshold offsets of unit full width: frac(j phi) - 1/2 for
    station j (phi the golden ratio's conjugate, the most uniform sequence on [-1/2, 1/2):
    neighbours differ by about 0.38 or 0.62 of the width, any run of stations has a mean near
    0). With ``mirror``, station n - 1 - j takes station j's offset (for j < n / 2), so that
    mirrored decisions stay mirror-symmetric. Read-only; cached."""
    j = np.arange(n_stations)
    if mirror:
        j = np.minimum(j, n_stations - 1 - j)
    out = np.mod(j * _GOLDEN, 1.0) - 0.5
    out.setflags(write=False)
    return out


def make_controller(name: str, hysteresis_k: float = 0.0, mirror: bool = False, spread_k: float = 0.0) -> Controller:
    """The controller a protocol's ``control`` section names."""
    if name == "bang-bang":
        return BangBang(hysteresis_k, mirror, spread_k)
    raise ValueError(f"unknown controller {name!r}")
