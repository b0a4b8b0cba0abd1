"""The world's shape models' fast paths against the direct constructions they replace.

The root of the force equation (Newton, warm-started) against bounded minimisation and
Brent's method, the run of branch proofs against the proof of each step, the mirrored half
tables against the full ones, and the Hermite basis on grid nodes against the cubic Hermite
interpolant. (The models themselves are tested in test_world.py, the static shape in
test_shallow.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from scipy.optimize import brentq, minimize_scalar

from sim.shallow_branch import ShallowBranch
from sim.shallow_spectrum import left_root
from sim.shape_state import HermiteBasis, hermite

N_CELLS = 200
KNOTS = np.concatenate([[-0.5], (np.arange(N_CELLS) + 0.5) / N_CELLS - 0.5, [0.5]])
GRID = np.linspace(-0.5, 0.5, 401)


def _smallest_root(A, d, sgn, eps, r_limit):
    """The smallest root of G(r) = sum A / (d + sgn r)^2 - eps in (0, r_limit), G convex there:
    G's minimum by bounded minimisation, then Brent's method left of it (None: min G > 0)."""
    def G(r):
        return float(np.sum(A / (d + sgn * r) ** 2)) - eps

    hi = r_limit if math.isfinite(r_limit) else 1e6
    lo = 1e-12
    res = minimize_scalar(G, bounds=(lo, hi), method="bounded", options={"xatol": 1e-14 * hi})
    r_min = float(res.x)
    if G(r_min) > 0.0:
        return None, G(r_min)
    return brentq(G, lo, r_min, xtol=1e-300, rtol=1e-15), G(r_min)


@pytest.mark.parametrize("kind", ["natural", "opposed"])
def test_left_root_is_the_smallest_root_of_the_convex_force_equation(kind):
    """sim.shallow_spectrum.left_root, the shallow branch's Newton climb, against bounded
    minimisation and Brent's method on the same G: the natural root (every pole above the
    force) and the opposed one (f_0 below, the other poles above, r below f_1 - f_0), from a
    cold start and from guesses on either side of the root."""
    rng = np.random.default_rng(4)
    f = np.array([(2 * math.pi) ** 2 * 1.0, 80.76, 157.9, 238.7, 357.0, 466.7]) * np.linspace(1.0, 1.5, 6)
    found = missing = 0
    for trial in range(120):
        A = (rng.uniform(0.0, 1.0, f.size) * rng.choice([1e-2, 1.0, 30.0])) ** 2
        eps = rng.uniform(1e-3, 0.05)
        if kind == "natural":
            d, sgn, limit = f - f[0], np.ones(f.size), math.inf
        else:
            d, sgn, limit = np.append(0.0, f[1:] - f[0]), np.append(1.0, -np.ones(f.size - 1)), f[1] - f[0]
        want, g_min = _smallest_root(A, d, sgn, eps, limit)
        if abs(g_min) < 1e-6 * eps:
            continue  # a root at the fold itself: either answer is right to round-off
        r_safe = 0.5 * math.sqrt(A[0]) / math.sqrt(eps)
        for guess in (None, rng.uniform(0.0, 2.0) * (want or r_safe),
                      rng.uniform(0.0, limit if want is None else want)):
            got = left_root(A, d, sgn, eps, guess, r_safe, limit)
            if want is None:
                assert got is None, (trial, guess, got)
            else:
                assert got == pytest.approx(want, rel=1e-12), (trial, guess)
        found += want is not None
        missing += want is None
    assert found > 20 and (kind == "natural" or missing > 10)  # both outcomes were tested


def test_a_run_of_branch_proofs_equals_the_proof_of_each_step():
    """keeps_branch_run proves the leading steps that keeps_branch proves one by one, for the
    opposed state (the up arch under central heating) and the natural one, with and without
    unexcited modes (a symmetric top-hat excites no antisymmetric mode)."""
    p = np.where(np.abs(KNOTS) < 0.35, 1.0, 0.0)
    imperfection = 1e-5 * np.sin(2 * np.pi * KNOTS)
    for kbar0, kind in ((-5.2 + 1.5 * p + imperfection, "opposed"), (-5.2 + 1.5 * p, "opposed"),
                        (-5.2 - 1.0 * p + imperfection, "natural")):
        b = ShallowBranch("clamped", 0.012, KNOTS)
        b.start(kbar0, up=True)
        assert b._current.kind == kind
        # steps towards and past the branch's end
        vs = np.stack([kbar0 + a * p for a in np.linspace(0.0, 1.6 if kind == "opposed" else 0.2, 40)])
        one_by_one = 0
        while one_by_one < len(vs) and b.keeps_branch(vs[one_by_one]):
            one_by_one += 1
        assert b.keeps_branch_run(vs) == one_by_one
        assert b.keeps_branch_run(vs[:0]) == 0
        for start in (0, 5, 17):
            n = b.keeps_branch_run(vs[start:])
            assert all(b.keeps_branch(v) for v in vs[start:start + n])
            if start + n < len(vs):
                assert not b.keeps_branch(vs[start + n])
        if kind == "opposed":
            assert 0 < one_by_one < len(vs)  # the run reaches the end of the opposed branch


def test_hermite_basis_on_grid_nodes_is_the_interpolant():
    rng = np.random.default_rng(2)
    p = rng.normal(size=GRID.size)
    dp = rng.normal(size=GRID.size)
    cells = (np.arange(N_CELLS) + 0.5) / N_CELLS - 0.5  # odd grid nodes
    stations = np.linspace(-0.5, 0.5, 201)  # even grid nodes
    for s in (cells, stations, np.array([0.0]), np.array([0.5, -0.5, 0.1])):
        basis = HermiteBasis(GRID, s)
        assert basis.nodes is not None
        np.testing.assert_allclose(basis(p, dp), hermite(GRID, p, dp, s), rtol=0, atol=1e-12)
    off = HermiteBasis(GRID, cells + 1e-4)
    assert off.nodes is None
    np.testing.assert_allclose(off(p, dp), hermite(GRID, p, dp, cells + 1e-4), rtol=0, atol=1e-12)


@pytest.mark.parametrize("bc", ["clamped", "pinned", "mixed"])
def test_mirrored_half_tables_give_the_full_products(bc):
    """With symmetric ends, knots and grid the projection and the modal shape are made from
    half-size tables (parities of the modes, S commuting with the reflection); they equal the
    full tables' products to round-off. The mixed ends are not symmetric: full tables."""
    from sim.shallow_branch import _ModalEq

    b = ShallowBranch(bc, 0.012, KNOTS)
    assert (b._halves is None) == (bc == "mixed")
    rng = np.random.default_rng(6)
    vs = -5.2 + rng.normal(size=(5, KNOTS.size)) + np.where(np.abs(KNOTS) < 0.35, 2.0, 0.0)
    alpha, tail, excited = b.project_rows(vs)
    prod = vs @ b._AS_T
    m = b.f.size
    s0 = np.einsum("ij,ij->i", prod[:, m:], vs)
    np.testing.assert_allclose(alpha, np.where(excited, prod[:, :m], 0.0), rtol=0,
                               atol=1e-13 * np.abs(prod[:, :m]).max())
    np.testing.assert_allclose(tail, np.maximum(s0 - np.einsum("ij,ij->i", prod[:, :m], prod[:, :m]), 0.0), rtol=0,
                               atol=1e-14 * s0.max())
    eq = _ModalEq("natural", 20.0, 1.3 * alpha[0] + 0.01)
    st = b._shape(eq, vs[0], alpha[0])
    full = b._static(vs[0]).ravel() + (eq.c - alpha[0]) @ b._THYM
    n = b.grid.size
    np.testing.assert_allclose(st.theta, full[:n], rtol=0, atol=1e-14)
    np.testing.assert_allclose(st.y, full[n:], rtol=0, atol=1e-14)
