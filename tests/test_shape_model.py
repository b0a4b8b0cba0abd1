"""sim.shape_model's fast paths against the direct constructions they replace.

The static shape from cumulative integrals against the dense exact operators, the run of
branch proofs against the proof of each step, the root's equation with the sign folded into
the pole offsets against the equation with the sign, and the Hermite basis on grid nodes
against the cubic Hermite interpolant. (The models themselves are tested in test_world.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.bc import BC
from sim.shape_model import HermiteBasis, ShallowBranch, _left_root, _StaticShape, _static_operators, hermite

N_CELLS = 200
KNOTS = np.concatenate([[-0.5], (np.arange(N_CELLS) + 0.5) / N_CELLS - 0.5, [0.5]])
GRID = np.linspace(-0.5, 0.5, 401)


@pytest.mark.parametrize("bc", list(BC))
def test_static_shape_from_cumulative_integrals_equals_the_dense_operators(bc):
    rng = np.random.default_rng(1)
    t0, y0 = _static_operators(bc, KNOTS, GRID)
    static = _StaticShape(bc, KNOTS, GRID)
    for v in (np.full(KNOTS.size, -5.2), -5.2 + rng.normal(size=KNOTS.size),
              np.where(np.abs(KNOTS) < 0.35, -3.0, -5.2)):
        out = static(v)
        scale = max(1.0, float(np.abs(t0 @ v).max()))
        np.testing.assert_allclose(out[0], t0 @ v, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(out[1], y0 @ v, rtol=0, atol=1e-13 * scale)
    # and on knots that are not uniform
    z = np.sort(np.concatenate([[-0.5, 0.5], rng.uniform(-0.5, 0.5, 60)]))
    t0, y0 = _static_operators(bc, z, GRID)
    v = rng.normal(size=z.size)
    out = _StaticShape(bc, z, GRID)(v)
    np.testing.assert_allclose(out, np.stack([t0 @ v, y0 @ v]), rtol=0, atol=1e-12)


def _left_root_with_signs(A, d, sgn, eps, guess, r_safe, r_limit):
    """The root finder with G written with the signs (the form before they were folded in)."""
    def g_dg(r):
        q = 1.0 / (d + sgn * r)
        t = A * q * q
        return float(t.sum()) - eps, float(-2.0 * (sgn * t) @ q)

    r = None
    if guess is not None and 0.0 < guess < r_limit:
        g, dg = g_dg(guess)
        if g > 0.0 and dg < 0.0:
            r = guess
        elif dg < 0.0:
            r_left = guess - g / dg
            if 0.0 < r_left < guess:
                g, dg = g_dg(r_left)
                if dg < 0.0:
                    if g <= 0.0:
                        return r_left
                    r = r_left
    if r is None:
        r = r_safe
        if not r < r_limit:
            return None
        g, dg = g_dg(r)
    for _ in range(200):
        if g <= 0.0:
            return r
        if dg >= 0.0:
            return None
        step = -g / dg
        r_new = r + step
        if not r_new < r_limit:
            return None
        if step <= 1e-15 * r_new:
            return r_new
        r = r_new
        g, dg = g_dg(r)
    return r


def test_root_with_the_sign_folded_into_the_offsets_is_bit_for_bit_the_same():
    rng = np.random.default_rng(4)
    f = (np.arange(1, 40) * math.pi) ** 2
    for trial in range(200):
        A = rng.uniform(0.0, 1.0, 40) ** 3
        d = np.concatenate([[0.0], np.sort(rng.uniform(1.0, 400.0, 39))])
        sgn = np.where(rng.random(40) < 0.5, 1.0, -1.0)
        sgn[0] = 1.0
        eps = rng.uniform(1e-3, 0.05)
        guess = None if trial % 3 == 0 else rng.uniform(0.0, 30.0)
        r_safe = 0.5 * math.sqrt(A[0]) / math.sqrt(eps)
        limit = math.inf if trial % 2 else f[1] - f[0]
        want = _left_root_with_signs(A, d, sgn, eps, guess, r_safe, limit)
        got = _left_root(A, d, sgn, eps, guess, r_safe, limit)
        assert (want is None and got is None) or want == got
        ones = np.ones_like(d)
        assert _left_root(A, d, None, eps, guess, r_safe, limit) == _left_root(A, d, ones, eps, guess, r_safe, limit)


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
    from sim.shape_model import _ModalEq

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
