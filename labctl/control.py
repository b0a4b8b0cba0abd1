"""Stage 5 of the tick: decide which stations to illuminate.

A controller maps measured temperatures and target temperatures at the material stations to
an on/off decision per station. Controllers are pure: the state they carry from tick to tick
(e.g. the previous decision, for hysteresis) is passed in and returned, so replay with the
same inputs reproduces the same decisions exactly.
"""

from __future__ import annotations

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
    """

    hysteresis_k: float = 0.0
    mirror: bool = False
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
        if half == 0.0:
            on = error > 0.0
        else:
            on = np.where(error > half, True, np.where(error < -half, False, state))
        on = on & usable & np.isfinite(error)
        return on, on


def make_controller(name: str, hysteresis_k: float = 0.0, mirror: bool = False) -> Controller:
    """The controller a protocol's ``control`` section names."""
    if name == "bang-bang":
        return BangBang(hysteresis_k, mirror)
    raise ValueError(f"unknown controller {name!r}")
