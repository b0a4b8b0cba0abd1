"""Shallow (linearised) arch theory: threshold, snap energy, passive ratio, equilibria.

PHYSICS.md section 3. The public entry point is :func:`analyse`; :class:`ShallowModel` keeps
the projection and spectrum of one (profile, bc, n_modes) for repeated queries (the simulator
and protocol dry-runs ask many (eps, alpha)).

Pieces: :mod:`labctl.modes` (buckling modes), :mod:`sim.shallow_projection` (a_i, the
non-deforming part, the static solution), :mod:`sim.shallow_spectrum` (g(f), threshold),
:mod:`sim.shallow_equilibria` (branches, stability, shapes).

Conventions: kbar = alpha p with p normalised to peak-to-peak 1 (alpha in 1/L); alpha > 0 is
the stimulation that opposes the arch's state (the state named by ``opposes``); thresholds
are reported as alpha_c / sqrt(eps); energies in B/L.
"""

from __future__ import annotations

import math
from typing import Any

from labctl.bc import BC
from sim.shallow_equilibria import DEFAULT_MAX_MODE, Equilibrium, equilibria, equilibrium_at
from sim.shallow_projection import Projection, project
from sim.shallow_spectrum import (BRANCH_POINT, EXCITATION_RTOL, FLATTENING, FOLD, Spectrum, ThresholdPoint,
                                  find_threshold)
from sim.theory_result import TheoryResult, Threshold, Transition, mechanism_label

#: default number of modes: with the tail correction, thresholds of profiles with jumps are
#: converged to ~2e-8 relative (top-hat 0.7) and within 2e-5 for pieces as narrow as 1e-3
#: (docs/theory.md has the measured table)
DEFAULT_N_MODES = 48
METHOD = "shallow"

__all__ = [
    "DEFAULT_N_MODES", "ShallowModel", "SnapEnergy", "analyse", "Equilibrium", "Projection", "Spectrum",
    "ThresholdPoint", "project", "FOLD", "BRANCH_POINT", "FLATTENING",
]


class SnapEnergy(tuple):
    """(per_alpha2, per_eps, f_after): energy released by the snap in B/L divided by alpha^2 and
    by eps, and the force of the state the arch lands in (NaN for a continuous transition)."""

    __slots__ = ()

    def __new__(cls, per_alpha2: float, per_eps: float, f_after: float):
        return super().__new__(cls, (per_alpha2, per_eps, f_after))

    per_alpha2 = property(lambda self: self[0])
    per_eps = property(lambda self: self[1])
    f_after = property(lambda self: self[2])


class ShallowModel:
    """The shallow theory of one profile on one boundary condition.

    profile: a :class:`labctl.profiles.Profile` or samples (s, p); it is normalised to
        peak-to-peak 1. bc: boundary condition. n_modes: modes kept (>= 2).
    tail_correction, excitation_rtol: see :class:`sim.shallow_spectrum.Spectrum`.
    """

    def __init__(self, profile: Any, bc: BC | str, *, n_modes: int = DEFAULT_N_MODES,
                 tail_correction: bool = True, excitation_rtol: float = EXCITATION_RTOL):
        if int(n_modes) < 2:
            raise ValueError(f"the shallow threshold needs n_modes >= 2, got {n_modes}")
        self.bc = BC.parse(bc)
        self.projection = project(profile, self.bc, int(n_modes))
        self.spectrum = Spectrum(self.projection, tail_correction=tail_correction, excitation_rtol=excitation_rtol)
        self._threshold: ThresholdPoint | None | bool = False

    @property
    def n_modes(self) -> int:
        return len(self.projection.modes)

    def threshold(self) -> ThresholdPoint | None:
        """The threshold per unit sqrt(eps) (None if the profile deforms nothing); cached."""
        if self._threshold is False:
            self._threshold = find_threshold(self.spectrum)
        return self._threshold  # type: ignore[return-value]

    def snap_energy(self) -> SnapEnergy:
        """Energy released by the snap: E(opposed branch at threshold) - E(branch f < f_0, same eps, alpha).

        Both states have the same non-deforming part of kbar, so it cancels. Zero for a
        continuous transition; NaN if there is no threshold.
        """
        th = self.threshold()
        if th is None:
            return SnapEnergy(math.nan, math.nan, math.nan)
        if th.transition is Transition.CONTINUOUS:
            return SnapEnergy(0.0, 0.0, math.nan)
        spec = self.spectrum
        after = spec.below_first_pole(th.alpha_per_sqrt_eps)
        if after is None:
            return SnapEnergy(math.nan, math.nan, math.nan)
        per_alpha2 = spec.energy_per_alpha2(th.pole, th.offset) - spec.energy_per_alpha2(*after)
        return SnapEnergy(per_alpha2, per_alpha2 * th.alpha_per_sqrt_eps**2, spec.force(*after))

    def passive_ratio(self) -> float:
        """eps_th / eps_fab of the passive arch with natural curvature alpha p (alpha fixed).

        eps_fab = alpha^2 g(0)^2 (the stress-free shape), eps_th = alpha^2 g(f_th)^2.
        """
        th = self.threshold()
        if th is None:
            return math.nan
        j0, r0 = self.spectrum.locate(0.0)
        return (self.spectrum.inv_g(j0, r0) / th.alpha_per_sqrt_eps) ** 2

    def equilibria(self, eps: float, alpha: float, *, max_mode: int = DEFAULT_MAX_MODE) -> list[Equilibrium]:
        """Every equilibrium with f < f_{max_mode} at (eps, alpha >= 0), sorted by force."""
        return equilibria(self.spectrum, eps, alpha, max_mode=max_mode)

    def equilibrium_at(self, eps: float, f: float) -> Equilibrium:
        """The regular equilibrium at force f (alpha = sqrt(eps) / g(f))."""
        return equilibrium_at(self.spectrum, eps, f)

    def result(self, eps: float, *, profile_name: str | None = None) -> TheoryResult:
        """The :class:`TheoryResult` at end-shortening eps (> 0)."""
        eps = _check_eps(eps)
        th = self.threshold()
        energy = self.snap_energy()
        proj = self.projection
        f = proj.modes.f
        extras: dict[str, Any] = {
            "n_modes": self.n_modes,
            "mechanism": None if th is None else mechanism_label(th.mechanism),
            "opposes": None if th is None else th.opposes,
            "f_modes": [float(f[0]), float(f[1])],
            "mode_amplitudes_per_alpha": [float(proj.a[0]), float(proj.a[1])],
            "eps_fab_per_alpha2": float(proj.static_norm2),
            "f_after_snap": None if not math.isfinite(energy.f_after) else float(energy.f_after),
        }
        threshold = None
        if th is not None:
            threshold = Threshold(alpha=th.alpha_per_sqrt_eps * math.sqrt(eps),
                                  alpha_per_sqrt_eps=th.alpha_per_sqrt_eps, f=th.f, transition=th.transition)
        return TheoryResult(bc=self.bc.value, eps=eps, method=METHOD, profile=profile_name or proj.name,
                            threshold=threshold, energy_release_per_alpha2=float(energy.per_alpha2),
                            energy_release_per_eps=float(energy.per_eps), passive_ratio=self.passive_ratio(),
                            extras=extras)


def _check_eps(eps: float) -> float:
    eps = float(eps)
    if not (math.isfinite(eps) and 0.0 < eps < 1.0):
        raise ValueError(f"eps (end-shortening / L) must be in (0, 1), got {eps!r}")
    return eps


def analyse(profile: Any, bc: BC | str, eps: float, *, n_modes: int = DEFAULT_N_MODES,
            tail_correction: bool = True) -> TheoryResult:
    """Shallow-theory threshold, snap energy and passive ratio of ``profile`` on ``bc`` at ``eps``.

    profile: Profile or samples (s, p) (normalised to peak-to-peak 1 here). Returns a
    :class:`sim.theory_result.TheoryResult` with method "shallow".
    """
    _check_eps(eps)
    return ShallowModel(profile, bc, n_modes=n_modes, tail_correction=tail_correction).result(eps)
