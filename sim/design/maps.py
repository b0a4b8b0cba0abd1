"""Maps over design spaces (the paper's Fig. 3a,b and Fig. 2c), as arrays.

- :func:`offset_rect_map`: threshold alpha_c / sqrt(eps) and snap energy per alpha^2 of the
  top-hat of width gamma centred at l, over a (gamma, l) grid: one vectorised batch.
- :func:`phase_diagram`: the number of stable states of kbar = alpha_0 kappa_0 + alpha_1 kappa_1
  over (x_0, x_1) = (alpha_0, alpha_1) / sqrt(eps) (kappa_i the mode curvatures of
  :mod:`labctl.modes`, <kappa_i^2> = 2 f_i). With only two modes excited,
  eps = sum c_i^2, c_i = alpha_i f_i / (f_i - f), so a second stable state (on the
  opposed branch between f_0 and its fold) exists iff min over (f_0, f_1) of
  G(f) = sum x_i^2 f_i^2 / (f - f_i)^2 is below 1, i.e. iff the batch threshold of the
  amplitudes (x_0, x_1) exceeds 1. The bistable region ends at the critical points
  x_0 = 0, x_1 = +-(f_1 - f_0) / f_1 (where the spike states at f_0 cease to exist).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labctl.bc import BC
from labctl.modes import mode_table
from sim.design.batch import MECHANISM_NAMES, BatchResult, ModalBatch, binary_batch, evaluate
from sim.shallow import DEFAULT_N_MODES


@dataclass(frozen=True)
class RectMap:
    """gamma (n,), l (m,); threshold, energy_per_alpha2 (n, m); mechanism (n, m) names;
    symmetric (n, m) bool."""

    bc: str
    gamma: np.ndarray
    l: np.ndarray
    threshold: np.ndarray
    energy_per_alpha2: np.ndarray
    mechanism: np.ndarray
    symmetric: np.ndarray


def offset_rect_map(bc: BC | str, gamma: np.ndarray, l: np.ndarray, *, n_modes: int = DEFAULT_N_MODES) -> RectMap:
    """Threshold and energy of the top-hat [l - gamma/2, l + gamma/2] (clipped to the strip)."""
    bc = BC.parse(bc)
    G, Lg = np.meshgrid(np.asarray(gamma, float), np.asarray(l, float), indexing="ij")
    a = np.clip(Lg - 0.5 * G, -0.5, 0.5).ravel()
    b = np.clip(Lg + 0.5 * G, -0.5, 0.5).ravel()
    r: BatchResult = evaluate(binary_batch(a[:, None], b[:, None], bc, n_modes))
    shape = G.shape
    names = np.asarray(MECHANISM_NAMES)[r.mechanism].reshape(shape)
    return RectMap(bc.value, np.asarray(gamma, float), np.asarray(l, float), r.threshold.reshape(shape),
                   r.energy_per_alpha2.reshape(shape), names, r.symmetric.reshape(shape))


@dataclass(frozen=True)
class PhaseDiagram:
    """x0 (n,), x1 (m,); stable_states (n, m) int (1 or 2); critical_points [(0, +-x1c)]."""

    bc: str
    x0: np.ndarray
    x1: np.ndarray
    stable_states: np.ndarray
    critical_points: list[tuple[float, float]]


def phase_diagram(bc: BC | str, x0: np.ndarray, x1: np.ndarray) -> PhaseDiagram:
    """Stable states of kbar = alpha_0 kappa_0 + alpha_1 kappa_1 (see the module docstring)."""
    bc = BC.parse(bc)
    modes = mode_table(bc, 2)
    X0, X1 = np.meshgrid(np.asarray(x0, float), np.asarray(x1, float), indexing="ij")
    a = np.stack([X0.ravel(), X1.ravel()], axis=1)
    f = modes.f
    batch = ModalBatch(modes, a, np.sum(a * a, axis=1), 2.0 * (a * a) @ f, np.any(a != 0.0, axis=1))
    r = evaluate(batch)
    states = np.where(r.threshold > 1.0, 2, 1).reshape(X0.shape)
    states[(X0 == 0.0) & (X1 == 0.0)] = 2
    x1c = float((f[1] - f[0]) / f[1])
    return PhaseDiagram(bc.value, np.asarray(x0, float), np.asarray(x1, float), states, [(0.0, x1c), (0.0, -x1c)])
