"""The simulated strip's material: its default kbar(T) curve and its thermal properties.

Everything here is a documented default for the simulator (PHYSICS.md section 1); a scene
may override any of it, and a real strip's curve always comes from its calibration file.

Default calibration curve
-------------------------
A logistic step from the room-temperature curvature to ~0 across the nematic-isotropic
transition::

    kbar(T) = KBAR_ROOM_PER_L * sigma(T) / sigma(ROOM_TEMP_C),
    sigma(T) = 1 / (1 + exp((T - TRANSITION_MID_C) / TRANSITION_WIDTH_K))

with KBAR_ROOM_PER_L = -5.2 /L at ROOM_TEMP_C = 22 C, TRANSITION_MID_C = 47.5 C (the middle
of 30-65 C) and TRANSITION_WIDTH_K = 4.375 K (so 30 C and 65 C are the midpoint -/+ 4
widths: kbar(30 C) = -5.12 /L, 98.5% of the room value, and kbar(65 C) = -0.094 /L, 1.8%).
It is strictly increasing, so every sample is distinct. :func:`default_kbar_curve` samples it
every 1 C from 10 C to 100 C into a :class:`~labctl.kbar_curve.KbarCurve` (the PCHIP
interpolant of the samples is within 1.3e-4 /L of the formula everywhere; the simulator uses
the sampled curve, the same object type a measured calibration gives).

Strip thermal model (:class:`StripThermal`)
-------------------------------------------
Geometry (PHYSICS.md, :class:`labctl.strip.StripGeometry`): L = 40 mm free length,
w = 3.5 mm wide, t = 0.6 mm thick. The cameras and the projector see the strip side-on, so in
their images it is a band of apparent width t (0.6 mm, ~29 projector px) around the
centreline, and the projector light enters the 0.6 mm-wide edge face and travels across the
width w.

The heat model is 1-D along the material arc length. It lumps a layer of depth
``heated_depth_mm`` behind the illuminated face: heat diffuses ~0.6 mm in
d^2 / diffusivity ~ 2.3 s, so on the loop's time scale (a 111 ms tick, snaps within seconds)
the face the thermal camera sees is heated through that depth, not through the whole width
(3.5 mm takes ~80 s). With the depth equal to t the model reproduces PHYSICS.md's "absorbed
750 mW/cm^2 on a 0.6 mm strip heats it at roughly 10 K/s"; with the full width w (set
heated_depth_mm = geometry.width_mm) the same light heats it ~6x more slowly. Per unit length
(b the apparent band width, t unless the geometry overrides it):

    heat capacity   C' = rho c_p t d                       (J / (m K))
    absorbed power  P' = E_abs b                           (W / m, E_abs absorbed W/m^2)
    conduction      G' = k t d                             (W m / K)
    loss to air     H' = h p,  p = t + 2 d (+ t if d >= w)  (W / (m K))

(p: the illuminated face plus the two broad-face stripes beside the layer; the layer's back
borders the cooler bulk of the strip and that leak is lumped into h; if the layer is the
whole width the back edge face is exposed too.)

Defaults and what they imply (d = t = 0.6 mm):

- density 1100 kg/m^3: LCE (acrylate/thiol networks) are 1.0-1.2 g/cm^3.
- specific heat 1150 J/(kg K): polymer networks are 1.1-2 kJ/(kg K); the low end is chosen so
  that rho c_p = 1.27e6 J/(m^3 K) gives E_abs / (rho c_p d) = 9.9 K/s at E_abs = 7500 W/m^2
  (PHYSICS.md's ~10 K/s).
- conductivity 0.2 W/(m K): typical of elastomers (0.15-0.25). Diffusivity 1.6e-7 m^2/s.
- absorptance 0.9: fraction of the incident projector light absorbed (dye-doped LCE in the
  projector's band; an assumption, not a measurement). Full power, 750 mW/cm^2 incident,
  heats at 8.9 K/s.
- loss coefficient 12 W/(m^2 K): natural convection from a mm-sized body (~6-8) plus
  linearised radiation 4 eps sigma T^3 (~5.5 at emissivity 0.9, 300 K). With p = 1.8 mm the
  cooling time constant is C' / H' = 21 s ("cools over tens of seconds"), and the
  steady-state rise under uniform full power (absorbed 0.9 x 7500 W/m^2) is P' / H' = 190 K
  (the loop never holds it).
- fin length sqrt(G' / H') = 1.8 mm: how far a clamp's temperature reaches into the strip.
- clamp conductance 3.6e-3 W/K per clamp: contact conductance ~1000 W/(m^2 K) (polymer pressed
  on metal, 500-3000) over 3 mm of grip on both broad faces of the layer (2 x 3 mm x 0.6 mm).
  That is ~90 times the strip's own fin conductance sqrt(G' H') = 3.9e-5 W/K, so the clamp
  face sits within ~1% of the way from clamp to strip temperature: nearly Dirichlet.
- ambient 22 C; clamps at ambient unless a scene says otherwise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

from labctl.kbar_curve import KbarCurve
from labctl.strip import StripGeometry

__all__ = [
    "ROOM_TEMP_C",
    "KBAR_ROOM_PER_L",
    "TRANSITION_MID_C",
    "TRANSITION_WIDTH_K",
    "FULL_POWER_W_M2",
    "DEFAULT_CURVE_DATE",
    "default_kbar_formula",
    "default_kbar_curve",
    "StripThermal",
]

ROOM_TEMP_C = 22.0
KBAR_ROOM_PER_L = -5.2
TRANSITION_MID_C = 47.5
TRANSITION_WIDTH_K = 4.375
FULL_POWER_W_M2 = 7500.0  # 750 mW/cm^2, the projector at full power (PHYSICS.md section 1)
DEFAULT_CURVE_DATE = "2026-12-12"  # when this synthetic default was defined (files need a date)


def default_kbar_formula(temp_c: np.ndarray | float) -> np.ndarray:
    """The default curve's formula (module docstring) at ``temp_c`` (any shape, C), 1/L."""
    t = np.asarray(temp_c, dtype=np.float64)
    sigma = 1.0 / (1.0 + np.exp((t - TRANSITION_MID_C) / TRANSITION_WIDTH_K))
    sigma_room = 1.0 / (1.0 + math.exp((ROOM_TEMP_C - TRANSITION_MID_C) / TRANSITION_WIDTH_K))
    return KBAR_ROOM_PER_L * sigma / sigma_room


def default_kbar_curve(temps_c: np.ndarray | None = None, strip_id: str = "sim-default") -> KbarCurve:
    """The default curve sampled at ``temps_c`` (strictly increasing, C; default 10..100 C every 1 C)."""
    if temps_c is None:
        temps_c = np.arange(10.0, 100.0 + 0.5, 1.0)
    temps_c = np.asarray(temps_c, dtype=np.float64)
    notes = (
        "Synthetic default for the simulator (sim/material.py): kbar = -5.2 sigma(T) / sigma(22 C), "
        "sigma = 1 / (1 + exp((T - 47.5 C) / 4.375 K)). Not a measurement."
    )
    return KbarCurve(temps_c, default_kbar_formula(temps_c), strip_id=strip_id, date=DEFAULT_CURVE_DATE,
                     notes=notes)


@dataclass(frozen=True)
class StripThermal:
    """Thermal properties of the strip (defaults and sources: module docstring).

    geometry: the strip's size (:class:`labctl.strip.StripGeometry`: length L, thickness t,
        width w, apparent width of the band the projector lights).
    heated_depth_mm: depth d (along w, the light's direction) of the layer the 1-D model
        lumps; <= geometry.width_mm.
    density_kg_m3, specific_heat_j_kgk, conductivity_w_mk: bulk material properties.
    absorptance: fraction of incident projector light absorbed, in [0, 1].
    loss_coefficient_w_m2k: combined convective + linearised radiative loss coefficient h.
    clamp_conductance_w_k: thermal conductance of one clamp contact, W/K (inf: the strip's end
        is held at the clamp temperature; 0: insulated end).
    """

    geometry: StripGeometry = field(default_factory=StripGeometry)
    heated_depth_mm: float = 0.6
    density_kg_m3: float = 1100.0
    specific_heat_j_kgk: float = 1150.0
    conductivity_w_mk: float = 0.2
    absorptance: float = 0.9
    loss_coefficient_w_m2k: float = 12.0
    clamp_conductance_w_k: float = 3.6e-3

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, StripGeometry):
            raise ValueError(f"StripThermal.geometry: expected a StripGeometry, got {type(self.geometry).__name__}")
        g = self.geometry
        for name in ("length_mm", "thickness_mm", "width_mm", "band_width_mm"):
            v = getattr(g, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v < math.inf):
                raise ValueError(f"StripThermal.geometry.{name}: must be finite and > 0, got {v!r}")
        for f in fields(self):
            if f.name == "geometry":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ValueError(f"StripThermal.{f.name}: must be a number, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        for name in ("heated_depth_mm", "density_kg_m3", "specific_heat_j_kgk", "conductivity_w_mk"):
            v = getattr(self, name)
            if not (0.0 < v < math.inf):
                raise ValueError(f"StripThermal.{name}: must be finite and > 0, got {v!r}")
        if not 0.0 <= self.absorptance <= 1.0:
            raise ValueError(f"StripThermal.absorptance: must be in [0, 1], got {self.absorptance!r}")
        if not 0.0 <= self.loss_coefficient_w_m2k < math.inf:
            raise ValueError(f"StripThermal.loss_coefficient_w_m2k: must be finite and >= 0, "
                             f"got {self.loss_coefficient_w_m2k!r}")
        if not self.clamp_conductance_w_k >= 0.0:
            raise ValueError(f"StripThermal.clamp_conductance_w_k: must be >= 0 (inf allowed), "
                             f"got {self.clamp_conductance_w_k!r}")
        if self.heated_depth_mm > g.width_mm:
            raise ValueError(f"StripThermal.heated_depth_mm: must be <= geometry.width_mm ({g.width_mm!r}), "
                             f"got {self.heated_depth_mm!r}")

    # -- per unit length (SI) --------------------------------------------------------------
    @property
    def length_m(self) -> float:
        return self.geometry.length_mm * 1e-3

    @property
    def band_width_m(self) -> float:
        """Width of the band that intercepts projector light (the apparent width, t), m."""
        return self.geometry.band_width_mm * 1e-3

    @property
    def cross_section_m2(self) -> float:
        """Cross-section of the lumped layer, t d, m^2."""
        return self.geometry.thickness_mm * self.heated_depth_mm * 1e-6

    @property
    def exposed_perimeter_m(self) -> float:
        """Air-exposed perimeter of the lumped layer per unit length, m."""
        t = self.geometry.thickness_mm
        p = t + 2.0 * self.heated_depth_mm
        if self.heated_depth_mm >= self.geometry.width_mm:
            p += t
        return p * 1e-3

    @property
    def heat_capacity_per_length_j_mk(self) -> float:
        """C' = rho c_p t d, J/(m K)."""
        return self.density_kg_m3 * self.specific_heat_j_kgk * self.cross_section_m2

    @property
    def axial_conductance_w_m_k(self) -> float:
        """G' = k t d, W m / K (flux = -G' dT/dS)."""
        return self.conductivity_w_mk * self.cross_section_m2

    @property
    def loss_per_length_w_mk(self) -> float:
        """H' = h p, W/(m K)."""
        return self.loss_coefficient_w_m2k * self.exposed_perimeter_m

    @property
    def diffusivity_m2_s(self) -> float:
        return self.conductivity_w_mk / (self.density_kg_m3 * self.specific_heat_j_kgk)

    # -- what the numbers imply ------------------------------------------------------------
    def heating_rate_k_s(self, absorbed_w_m2: float) -> float:
        """Initial heating rate under uniform absorbed irradiance (no losses yet), K/s."""
        return absorbed_w_m2 * self.band_width_m / self.heat_capacity_per_length_j_mk

    @property
    def cooling_time_s(self) -> float:
        """Time constant of uniform cooling to ambient (insulated ends), C' / H', s (inf if h = 0)."""
        h = self.loss_per_length_w_mk
        return math.inf if h == 0.0 else self.heat_capacity_per_length_j_mk / h

    @property
    def fin_length_m(self) -> float:
        """sqrt(G' / H'): decay length of a clamp's influence along the strip, m (inf if h = 0)."""
        h = self.loss_per_length_w_mk
        return math.inf if h == 0.0 else math.sqrt(self.axial_conductance_w_m_k / h)

    def steady_rise_k(self, absorbed_w_m2: float) -> float:
        """Steady temperature rise above ambient far from the clamps under uniform light, K."""
        return absorbed_w_m2 * self.band_width_m / self.loss_per_length_w_mk
