"""Buckling modes: wavenumbers against PHYSICS.md and 40-digit references, shapes, normalisation."""

import decimal
import math
from decimal import Decimal

import numpy as np
import pytest

from labctl.bc import BC
from labctl.modes import (ANTISYMMETRIC, NO_SYMMETRY, SYMMETRIC, binary_curvature_profile, curvature_profile,
                       curvature_zeros, mode_table, tan_roots)

ALL_BC = [BC.CLAMPED, BC.PINNED, BC.MIXED]

# -- independent high-precision references (Python's decimal, 50 digits) --------------------

CTX = decimal.Context(prec=50)


def _dec_pi() -> Decimal:
    """pi by the series recipe of the decimal module's documentation."""
    with decimal.localcontext(CTX) as ctx:
        ctx.prec += 5
        lasts, t, s, n, na, d, da = 0, Decimal(3), Decimal(3), 1, 0, 0, 24
        while s != lasts:
            lasts = s
            n, na = n + na, na + 8
            d, da = d + da, da + 32
            t = (t * n) / d
            s += t
        return +s


PI = _dec_pi()


def _dec_sincos(x: Decimal) -> tuple[Decimal, Decimal]:
    with decimal.localcontext(CTX) as ctx:
        ctx.prec += 10
        x = x - (x / (2 * PI)).to_integral_value() * 2 * PI  # |x| <= pi
        s, c = Decimal(0), Decimal(0)
        term, i = Decimal(1), 0  # x^i / i!
        while True:
            if i % 4 == 0:
                c += term
            elif i % 4 == 1:
                s += term
            elif i % 4 == 2:
                c -= term
            else:
                s -= term
            i += 1
            term = term * x / i
            if abs(term) < Decimal(10) ** -(ctx.prec + 2):
                break
        return +s, +c


def _dec_tan_root(n: int) -> Decimal:
    """Root of tan x = x in (n pi, n pi + pi/2): Newton on F = sin x - x cos x, F' = x sin x."""
    with decimal.localcontext(CTX):
        q = (n + Decimal("0.5")) * PI
        x = q - 1 / q  # the asymptotic start
        for _ in range(60):
            s, c = _dec_sincos(x)
            step = (s - x * c) / (x * s)
            x -= step
            if abs(step) < Decimal(10) ** -45:
                break
        return x


# -- wavenumbers -----------------------------------------------------------------------------


def test_wavenumbers_match_physics_md():
    k = mode_table(BC.CLAMPED, 4).k / math.pi
    assert k[0] == pytest.approx(2.0, abs=1e-15)
    assert k[1] == pytest.approx(2.8606, abs=5e-5)
    assert k[2] == pytest.approx(4.0, abs=1e-15)
    assert k[3] == pytest.approx(4.9180, abs=5e-5)
    assert mode_table(BC.CLAMPED, 2).f[0] == pytest.approx(4 * math.pi**2, rel=1e-15)
    assert mode_table(BC.CLAMPED, 2).f[1] == pytest.approx(80.763, abs=5e-4)
    assert np.allclose(mode_table(BC.PINNED, 4).k / math.pi, [1, 2, 3, 4], rtol=0, atol=1e-15)
    km = mode_table(BC.MIXED, 2).k / math.pi
    assert km[0] == pytest.approx(1.4303, abs=5e-5) and km[1] == pytest.approx(2.4590, abs=5e-5)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 17, 50, 333, 1000])
def test_tan_roots_against_40_digit_reference(n):
    x = tan_roots(n)[-1]
    ref = _dec_tan_root(n)
    err = abs(Decimal(float(x)) - ref)
    assert err < Decimal("1e-12") * ref  # relative, and well inside the 1e-10 asked for
    assert err <= Decimal(math.ulp(float(x))) * 2


@pytest.mark.parametrize("bc", ALL_BC)
def test_wavenumbers_against_references_for_every_family(bc):
    table = mode_table(bc, 12)
    pi = PI
    for i, k in enumerate(table.k):
        if bc is BC.CLAMPED:
            ref = (i // 2 + 1) * 2 * pi if i % 2 == 0 else 2 * _dec_tan_root(i // 2 + 1)
        elif bc is BC.PINNED:
            ref = (i + 1) * pi
        else:
            ref = _dec_tan_root(i + 1)
        assert abs(Decimal(float(k)) - ref) < Decimal("1e-13") * ref, (bc, i)


def test_tan_roots_large_n_match_asymptotic_series():
    """x_n = q - 1/q - 2/(3 q^3) - 13/(15 q^5) - 146/(105 q^7) + O(q^-9), q = (n + 1/2) pi."""
    n = np.arange(200, 2001, 100)
    q = (n + 0.5) * math.pi
    series = q - 1 / q - 2 / (3 * q**3) - 13 / (15 * q**5) - 146 / (105 * q**7)
    x = tan_roots(2000)[n - 1]
    assert np.max(np.abs(x - series) / x) < 2e-16 * 4


def test_tan_roots_satisfy_equation_and_brackets():
    x = tan_roots(3000)
    n = np.arange(1, 3001)
    assert np.all(x > n * math.pi) and np.all(x < n * math.pi + math.pi / 2)
    # residual of x = n pi + arctan(x) at one ulp level
    assert np.max(np.abs(x - (n * math.pi + np.arctan(x))) / x) < 4e-16


@pytest.mark.parametrize("bc", ALL_BC)
def test_modes_ordered_by_force_with_families(bc):
    table = mode_table(bc, 401)
    assert np.all(np.diff(table.f) > 0)
    assert np.array_equal(table.f, table.k**2)
    if bc is BC.MIXED:
        assert set(table.family) == {NO_SYMMETRY}
    else:
        assert table.family[0::2] == (SYMMETRIC,) * 201 and table.family[1::2] == (ANTISYMMETRIC,) * 200


def test_mode_table_is_cached_and_read_only():
    assert mode_table("clamped", 32) is mode_table(BC.CLAMPED, 32)
    with pytest.raises(ValueError):
        mode_table(BC.CLAMPED, 32).k[0] = 1.0
    with pytest.raises(ValueError, match="at least one mode"):
        mode_table(BC.CLAMPED, 0)


# -- shapes ------------------------------------------------------------------------------


def _gauss_grid(k_max, points=20):
    panels = max(64, int(k_max / 2))
    xi, wi = np.polynomial.legendre.leggauss(points)
    e = np.linspace(-0.5, 0.5, panels + 1)
    h = 0.5 * np.diff(e)[:, None]
    return (0.5 * (e[:-1, None] + e[1:, None]) + h * xi).ravel(), (h * wi).ravel()


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("sl", [slice(0, 16), slice(300, 310)])
def test_normalisation_and_orthogonality(bc, sl):
    table = mode_table(bc, 310)
    s, w = _gauss_grid(table.k[sl.stop - 1])
    th = table.theta(s)[sl]
    ka = table.kappa(s)[sl]
    f = table.f[sl]
    n = th.shape[0]
    assert np.allclose((th * w) @ th.T, 2 * np.eye(n), atol=1e-11)
    assert np.allclose(((ka * w) @ ka.T) / (2 * np.sqrt(np.outer(f, f))), np.eye(n), atol=1e-11)
    assert np.max(np.abs(th @ w)) < 1e-12  # <theta_i> = 0 (no vertical displacement)


@pytest.mark.parametrize("bc", ALL_BC)
def test_boundary_conditions_and_derivatives(bc):
    table = mode_table(bc, 40)
    ends = np.array([-0.5, 0.5])
    th, ka, y = table.theta(ends), table.kappa(ends), table.y(ends)
    scale = table.k
    if bc.left_clamped:
        assert np.max(np.abs(th[:, 0])) < 1e-13
    else:
        assert np.max(np.abs(ka[:, 0]) / scale) < 1e-13
    if bc.right_clamped:
        assert np.max(np.abs(th[:, 1])) < 1e-13
    else:
        assert np.max(np.abs(ka[:, 1]) / scale) < 1e-13
    assert np.max(np.abs(y)) < 1e-13  # both ends at height 0
    # kappa = theta', y' = theta (central differences, h^2 k^3 error), and
    # theta'' + f theta = -v constant (from differences of kappa)
    s = np.linspace(-0.45, 0.45, 37)
    h = 1e-5
    assert np.allclose((table.theta(s + h) - table.theta(s - h)) / (2 * h), table.kappa(s), rtol=0,
                       atol=1e-8 * table.k[-1] ** 3)
    assert np.allclose((table.y(s + h) - table.y(s - h)) / (2 * h), table.theta(s), rtol=0,
                       atol=1e-8 * table.k[-1] ** 2)
    lhs = (table.kappa(s + h) - table.kappa(s - h)) / (2 * h) + table.f[:, None] * table.theta(s)
    # truncation error of the differences ~ h^2 k^4 / 6 relative to the size f of each term
    assert np.all(np.std(lhs, axis=1) / table.f < h * h * table.f / 3 + 1e-9)


def test_shapes_match_physics_md_formulas():
    s = np.linspace(-0.5, 0.5, 101)
    c = mode_table(BC.CLAMPED, 4)
    assert np.allclose(c.theta(s)[0], -2 * np.sin(2 * np.pi * s), atol=1e-14)  # up arch: minus PHYSICS.md's sign
    assert np.allclose(c.theta(s)[2], 2 * np.sin(4 * np.pi * s), atol=1e-14)
    k1 = c.k[1]
    shape = np.cos(k1 * s) / np.cos(k1 / 2) - 1
    big = np.abs(shape) > 1e-2
    ratio = c.theta(s)[1][big] / shape[big]
    assert np.allclose(ratio, ratio[0], rtol=1e-12)  # proportional, as PHYSICS.md states
    p = mode_table(BC.PINNED, 2)
    assert np.allclose(p.theta(s)[0], -2 * np.sin(np.pi * s), atol=1e-14)
    assert np.allclose(p.theta(s)[1], -2 * np.cos(2 * np.pi * s), atol=1e-14)


@pytest.mark.parametrize("bc", ALL_BC)
def test_sign_convention_modes_rise_from_the_left_end(bc):
    table = mode_table(bc, 60)
    assert np.all(table.y(-0.5 + 1e-4) > 0)
    assert table.y(0.0)[0] > 0  # mode 0 is the up arch
    if bc is BC.CLAMPED:
        assert table.y(0.0)[0] == pytest.approx(2 / math.pi, rel=1e-14)  # h = 2 sqrt(eps) / pi


@pytest.mark.parametrize("bc", ALL_BC)
def test_symmetry_families(bc):
    table = mode_table(bc, 12)
    s = np.linspace(0, 0.5, 21)
    for i, fam in enumerate(table.family):
        y_plus, y_minus = table.y(s)[i], table.y(-s)[i]
        if fam == SYMMETRIC:
            assert np.allclose(y_plus, y_minus, atol=1e-13)
        elif fam == ANTISYMMETRIC:
            assert np.allclose(y_plus, -y_minus, atol=1e-13)
        else:
            assert not np.allclose(y_plus, y_minus, atol=1e-3) and not np.allclose(y_plus, -y_minus, atol=1e-3)


# -- mode-curvature profiles -----------------------------------------------------------------


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("i", [0, 1, 2, 7])
def test_curvature_profile_exact_ptp(bc, i):
    prof = curvature_profile(bc, i)
    s = np.linspace(-0.5, 0.5, 400001)
    v = prof(s)
    assert prof.ptp == 1.0
    assert np.ptp(v) == pytest.approx(1.0, rel=1e-9)
    table = mode_table(bc, i + 1)
    good = np.abs(table.kappa(s)[i]) > 1e-3
    ratio = v[good] / table.kappa(s)[i][good]
    assert np.allclose(ratio, ratio[0], rtol=1e-12) and ratio[0] > 0
    assert np.allclose(curvature_profile(bc, i, sign=-1)(s), -v, atol=0)


def test_clamped_mode0_profile_is_physics_md_cosine():
    s = np.linspace(-0.5, 0.5, 101)
    assert np.allclose(curvature_profile(BC.CLAMPED, 0, sign=-1)(s), np.cos(2 * np.pi * s) / 2, atol=1e-15)


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("i", [0, 1, 3, 10])
def test_binary_profile_has_exact_zero_crossings(bc, i):
    smooth = curvature_profile(bc, i)
    binary = binary_curvature_profile(bc, i)
    zeros = curvature_zeros(bc, i)
    k = mode_table(bc, i + 1).k[i]
    assert np.all(np.abs(smooth(zeros)) < 1e-14 * k)
    assert binary.is_piecewise_constant and set(np.unique(binary.left)) <= {0.0, 1.0}
    assert np.allclose(binary.jumps, zeros, atol=0)
    s = np.linspace(-0.5 + 1e-9, 0.5 - 1e-9, 20001)  # kappa vanishes at pinned ends
    far = np.min(np.abs(s[:, None] - zeros[None, :]), axis=1) > 1e-9 if zeros.size else np.ones(s.size, bool)
    assert np.array_equal(binary(s)[far], (smooth(s) > 0).astype(float)[far])
    assert np.array_equal(binary_curvature_profile(bc, i, sign=-1)(s)[far], (smooth(s) < 0).astype(float)[far])


def test_clamped_binary_mode0_is_centred_half_width_top_hat():
    b = binary_curvature_profile(BC.CLAMPED, 0, sign=-1)
    assert np.allclose(b.knots, [-0.5, -0.25, 0.25, 0.5], atol=1e-16)
    assert np.array_equal(b.left, [0.0, 1.0, 0.0])
