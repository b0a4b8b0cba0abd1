"""Physical units of the rod model: the strip's material, its bending time, and damping.

The rod model (:mod:`sim.rod`) is non-dimensional: lengths in L, time in the bending time
T_b = L^2 sqrt(rho A / B), forces in B / L^2, energies in B / L. :class:`StripMaterial`
converts for a real strip; :class:`Damping` says what the model's damping means physically.

Defaults (the rig's strip, PHYSICS.md section 1): L = 40 mm, w = 3.5 mm, t = 0.6 mm.
Liquid-crystal elastomers have Young's moduli of roughly 1-10 MPa (nematic, below the
transition) and densities near 1100 kg/m^3; the default E = 3 MPa, rho = 1100 kg/m^3 gives
B = E w t^3 / 12 = 1.89e-7 N m^2, rho A = 2.31e-3 kg/m and T_b = 0.177 s. T_b scales as
1/sqrt(E): 0.31 s at 1 MPa, 0.099 s at 10 MPa. All are parameters; a scene file should set
the measured values.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from labctl.bc import BC

# First natural frequency of the straight, unloaded strip, in 1/T_b: (beta_1 L)^2 with
# cos(bL) cosh(bL) = 1 (clamped-clamped), bL = pi (pinned-pinned), tan(bL) = tanh(bL)
# (clamped-pinned).
FIRST_FREQUENCY = {
    BC.CLAMPED: 4.730040744862704**2,
    BC.PINNED: math.pi**2,
    BC.MIXED: 3.926602312047919**2,
}


@dataclass(frozen=True)
class StripMaterial:
    """A rectangular strip: dimensions in m, Young's modulus in Pa, density in kg/m^3."""

    length_m: float = 0.040
    width_m: float = 3.5e-3
    thickness_m: float = 0.6e-3
    youngs_modulus_pa: float = 3.0e6
    density_kg_m3: float = 1100.0

    def __post_init__(self) -> None:
        for name in ("length_m", "width_m", "thickness_m", "youngs_modulus_pa", "density_kg_m3"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"strip material: {name} must be a positive finite number, got {value!r}")

    @property
    def bending_stiffness_n_m2(self) -> float:
        """B = E w t^3 / 12, N m^2."""
        return self.youngs_modulus_pa * self.width_m * self.thickness_m**3 / 12.0

    @property
    def mass_per_length_kg_m(self) -> float:
        """rho A, kg/m."""
        return self.density_kg_m3 * self.width_m * self.thickness_m

    @property
    def bending_time_s(self) -> float:
        """T_b = L^2 sqrt(rho A / B), s: the rod model's unit of time."""
        return self.length_m**2 * math.sqrt(self.mass_per_length_kg_m / self.bending_stiffness_n_m2)

    @property
    def force_unit_n(self) -> float:
        """B / L^2, N: multiply the model's f, v by this."""
        return self.bending_stiffness_n_m2 / self.length_m**2

    @property
    def energy_unit_j(self) -> float:
        """B / L, J."""
        return self.bending_stiffness_n_m2 / self.length_m

    def to_seconds(self, t_model: float) -> float:
        """Model time (T_b) to seconds."""
        return t_model * self.bending_time_s

    def to_model_time(self, t_s: float) -> float:
        """Seconds to model time (T_b)."""
        return t_s / self.bending_time_s

    def first_frequency_hz(self, bc: BC | str = BC.CLAMPED) -> float:
        """First natural frequency of the straight, unloaded strip, Hz (20.1 Hz clamped by default)."""
        return FIRST_FREQUENCY[BC.parse(bc)] / (2.0 * math.pi * self.bending_time_s)


@dataclass(frozen=True)
class Damping:
    """Rayleigh damping of the rod, non-dimensional.

    drag: viscous force per unit length per unit velocity, in sqrt(rho A B) / L^2: air drag
        on the strip (mass-proportional; every mode decays at the same rate drag/2 per T_b).
    viscosity: Kelvin-Voigt bending viscosity, in T_b: the moment is B (kappa - kbar +
        viscosity * dkappa/dt): the elastomer's internal loss (stiffness-proportional; a mode
        at angular frequency omega gets damping ratio viscosity * omega / 2, so short
        wavelengths are overdamped, as in a real viscoelastic strip).

    A mode at omega (1/T_b) has damping ratio zeta = drag / (2 omega) + viscosity * omega / 2.
    """

    drag: float = 0.0
    viscosity: float = 0.0

    def __post_init__(self) -> None:
        for name in ("drag", "viscosity"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"damping: {name} must be a finite number >= 0, got {value!r}")

    @classmethod
    def from_ratios(cls, zeta_air: float = 0.01, zeta_material: float = 0.04,
                    bc: BC | str = BC.CLAMPED) -> "Damping":
        """Damping with the given ratios on the first mode of the straight, unloaded strip.

        Defaults: zeta_air = 0.01 (a quality factor ~50 in air for a 0.6 mm polymer strip
        near 20 Hz) and zeta_material = 0.04 (loss tangent ~0.08, at the low end of nematic
        elastomers, which reach 0.3 and more near the transition): zeta = 0.05 in total.
        """
        for name, value in (("zeta_air", zeta_air), ("zeta_material", zeta_material)):
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"damping: {name} must be a finite number >= 0, got {value!r}")
        omega = FIRST_FREQUENCY[BC.parse(bc)]
        return cls(drag=2.0 * zeta_air * omega, viscosity=2.0 * zeta_material / omega)

    def ratio(self, omega: float) -> float:
        """Damping ratio of a mode at angular frequency omega (1/T_b)."""
        return self.drag / (2.0 * omega) + self.viscosity * omega / 2.0
