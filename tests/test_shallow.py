"""Shallow theory: projection, spectrum, threshold, energy, passive ratio and equilibria.

Independent reference: ``direct`` below solves the linear BVP theta'' + f theta + v = kbar' in
its first-order moment form (theta' = m + kbar, m' = -f theta - v, Y' = theta) by linear
shooting with DOP853, restarting at every knot of the profile (theta and m are continuous
across jumps of kbar). It shares no code with the modal theory.
"""

import math
import warnings

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import minimize_scalar

from labctl import profiles as P
from labctl.bc import BC
from labctl.modes import curvature_profile, mode_table
from labctl.profiles import get_profile
from sim.shallow import DEFAULT_N_MODES, ShallowModel, analyse
from sim.shallow_projection import project
from sim.shallow_spectrum import BRANCH_POINT, FLATTENING, FOLD, Spectrum
from sim.theory_result import Transition

ALL_BC = [BC.CLAMPED, BC.PINNED, BC.MIXED]


# -- the independent reference ---------------------------------------------------------------


def _piece_functions(profile):
    if isinstance(profile, P.PiecewiseLinearProfile):
        out = []
        for a, b, pa, pb in profile.pieces:
            out.append((a, b, lambda s, a=a, b=b, pa=pa, pb=pb: pa + (pb - pa) * (s - a) / (b - a)))
        return out
    edges = np.concatenate([[-0.5], profile.breakpoints, [0.5]])
    return [(a, b, lambda s: float(profile(s))) for a, b in zip(edges[:-1], edges[1:])]


def direct(profile, bc, f, alpha=1.0, s_eval=()):
    """(eps, energy, theta(s_eval), y(s_eval)) of the linear BVP at force f, kbar = alpha p."""
    pieces = _piece_functions(profile)
    s_eval = np.asarray(s_eval, dtype=float)

    def run(z0, v, with_p, extra):
        z = np.array(z0, dtype=float)
        th_out, y_out = np.full(s_eval.shape, np.nan), np.full(s_eval.shape, np.nan)
        for a, b, p in pieces:
            def rhs(s, zz):
                kb = alpha * p(s) if with_p else 0.0
                d = [zz[1] + kb, -f * zz[0] - v, zz[0]]
                if extra:
                    d += [0.5 * zz[0] ** 2, 0.5 * zz[1] ** 2]
                return d

            sol = solve_ivp(rhs, (a, b), z, method="DOP853", rtol=1e-12, atol=1e-14, dense_output=extra)
            if extra and s_eval.size:
                inside = (s_eval >= a) & (s_eval <= b)
                if np.any(inside):
                    zz = sol.sol(s_eval[inside])
                    th_out[inside], y_out[inside] = zz[0], zz[2]
            z = sol.y[:, -1]
        return z, th_out, y_out

    zp = run([0, 0, 0], 0.0, True, False)[0]
    zt = run([1, 0, 0], 0.0, False, False)[0]
    zm = run([0, 1, 0], 0.0, False, False)[0]
    zv = run([0, 0, 0], 1.0, False, False)[0]
    if bc is BC.CLAMPED:  # theta(-1/2) = 0; unknown m(-1/2), v; theta(1/2) = 0, Y(1/2) = 0
        A = np.array([[zm[0], zv[0]], [zm[2], zv[2]]])
        x = np.linalg.solve(A, -np.array([zp[0], zp[2]]))
        z0, v = [0.0, x[0], 0.0], x[1]
    elif bc is BC.PINNED:  # m(-1/2) = 0; unknown theta(-1/2), v; m(1/2) = 0, Y(1/2) = 0
        A = np.array([[zt[1], zv[1]], [zt[2], zv[2]]])
        x = np.linalg.solve(A, -np.array([zp[1], zp[2]]))
        z0, v = [x[0], 0.0, 0.0], x[1]
    else:  # theta(-1/2) = 0; unknown m(-1/2), v; m(1/2) = 0, Y(1/2) = 0
        A = np.array([[zm[1], zv[1]], [zm[2], zv[2]]])
        x = np.linalg.solve(A, -np.array([zp[1], zp[2]]))
        z0, v = [0.0, x[0], 0.0], x[1]
    z, th, y = run(z0 + [0.0, 0.0], v, True, True)
    return z[3], z[4], th, y


def direct_g(profile, bc, f):
    return math.sqrt(direct(profile, bc, f)[0])


def normalised(profile):
    return project(profile, BC.CLAMPED, 2).profile


PROFILES = {
    "rect0.7": P.top_hat(0.7),
    "rect-off": P.top_hat(0.3, 0.1),
    "min-threshold": P.min_threshold(),
    "symmetric": P.symmetric_snap(),
    "ramp": P.from_samples([-0.5, -0.2, 0.1, 0.5], [0.0, 1.0, 0.3, 0.8]),
    "mode1": curvature_profile(BC.CLAMPED, 1, sign=-1),
}


# -- PHYSICS.md reference values ----------------------------------------------------------------


def test_reference_mode0_curvature():
    r = analyse(get_profile("mode0"), "clamped", 0.012)
    f0, f1 = mode_table(BC.CLAMPED, 2).f
    assert r.threshold.alpha_per_sqrt_eps == pytest.approx(26.28, rel=1e-3)
    # exact: g = a0 f0 / (f - f0) with a0 = 1/(8 pi), threshold at f1
    assert r.threshold.alpha_per_sqrt_eps == pytest.approx(8 * math.pi * (f1 - f0) / f0, rel=1e-13)
    assert r.threshold.transition is Transition.ASYMMETRIC_SNAP and r.threshold.f == pytest.approx(f1, rel=1e-15)
    # mode-0 amplitude at threshold alpha_0 = 1.05 sqrt(eps)
    assert (abs(r.extras["mode_amplitudes_per_alpha"][0]) * r.threshold.alpha_per_sqrt_eps
            == pytest.approx(1.05, abs=5e-3))


def test_reference_top_hat_0p7():
    r = analyse(P.top_hat(0.7), "clamped", 0.012)
    assert r.threshold.alpha_per_sqrt_eps == pytest.approx(21.52, rel=1e-3)
    assert r.threshold.transition is Transition.ASYMMETRIC_SNAP
    assert r.threshold.f == pytest.approx(80.763, abs=5e-4)
    assert round(r.threshold.alpha, 2) == 2.36
    # against the direct BVP next to the branch point (g is smooth through an unexcited f_1)
    f1 = mode_table(BC.CLAMPED, 2).f[1]
    g = 0.5 * (direct_g(P.top_hat(0.7), BC.CLAMPED, f1 - 1e-4) + direct_g(P.top_hat(0.7), BC.CLAMPED, f1 + 1e-4))
    assert 1 / g == pytest.approx(r.threshold.alpha_per_sqrt_eps, rel=1e-7)  # default 48 modes
    converged = ShallowModel(P.top_hat(0.7), "clamped", n_modes=512).threshold().alpha_per_sqrt_eps
    assert 1 / g == pytest.approx(converged, rel=1e-10)


def test_reference_mode1_curvature():
    r = analyse(get_profile("mode1"), "clamped", 0.012)
    f0, f1 = mode_table(BC.CLAMPED, 2).f
    k1 = math.sqrt(f1)
    ptp_kappa1 = 4 * k1 / abs(math.sin(k1 / 2))
    assert r.threshold.alpha_per_sqrt_eps == pytest.approx(18.84, rel=1e-3)
    assert r.threshold.alpha_per_sqrt_eps == pytest.approx(ptp_kappa1 * (f1 - f0) / f1, rel=1e-12)
    assert r.threshold.transition is Transition.CONTINUOUS and r.extras["mechanism"] == "none"
    assert (abs(r.extras["mode_amplitudes_per_alpha"][1]) * r.threshold.alpha_per_sqrt_eps
            == pytest.approx(0.51, abs=5e-3))
    assert r.energy_release_per_alpha2 == 0.0


# -- projection ---------------------------------------------------------------------------


def _random_piecewise(seed, n=7, jumps=True):
    rng = np.random.default_rng(seed)
    knots = np.sort(np.concatenate([[-0.5, 0.5], rng.uniform(-0.5, 0.5, n - 1)]))
    left = rng.normal(size=n)
    right = left + rng.normal(size=n)
    if not jumps:
        vals = rng.normal(size=n + 1)
        left, right = vals[:-1], vals[1:]
    return P.PiecewiseLinearProfile(knots, left, right, "random")


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("seed", [1, 2])
def test_closed_form_projection_matches_quadrature(bc, seed):
    prof = _random_piecewise(seed)
    proj = project(prof, bc, 120, normalise=False)
    xi, wi = np.polynomial.legendre.leggauss(40)
    inner = np.zeros(120)
    for a, b, pa, pb in prof.pieces:  # Gauss-Legendre on sub-panels of every piece: no quadrature over a jump
        e = np.linspace(a, b, 41)
        for lo, hi in zip(e[:-1], e[1:]):
            x = 0.5 * (lo + hi) + 0.5 * (hi - lo) * xi
            p = pa + (pb - pa) * (x - a) / (b - a)
            inner += proj.modes.kappa(x) @ (p * wi) * 0.5 * (hi - lo)
    assert np.allclose(proj.a, inner / (2 * proj.modes.f), rtol=0, atol=1e-13 * np.max(np.abs(proj.a)))


def test_sinc_kernels_against_scipy_and_series():
    from scipy.special import spherical_jn

    from sim.shallow_projection import _j0_j1

    x = np.concatenate([[0.0, 1e-300, 1e-12, 1e-6], np.linspace(1e-3, 0.6, 200), np.geomspace(0.6, 1e4, 200)])
    j0, j1 = _j0_j1(x)
    assert np.allclose(j0, spherical_jn(0, x), rtol=1e-14, atol=1e-17)
    assert np.allclose(j1, spherical_jn(1, x), rtol=1e-13, atol=1e-17)
    small = x[(x > 0) & (x < 0.5)]
    assert np.allclose(_j0_j1(small)[1], small / 3 - small**3 / 30 + small**5 / 840 - small**7 / 45360, rtol=1e-15)


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("width", [1e-3, 1e-7])
def test_narrow_pieces_and_high_modes_keep_precision(bc, width):
    """A sloped piece of width 1e-3 or 1e-7, 600 modes: against Gauss-Legendre on the piece in
    extended precision. (The integrated-by-parts form p theta - p' y loses ~1e-19 / width to
    cancellation even in long double; the closed form used here must not.)"""
    if np.finfo(np.longdouble).eps > 1e-18:
        pytest.skip("needs an extended-precision long double")
    a, b = 0.1234, 0.1234 + width
    prof = P.PiecewiseLinearProfile(np.array([-0.5, a, b, 0.5]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 3.0, 0.0]))
    modes = mode_table(bc, 600)
    proj = project(prof, bc, 600, normalise=False)
    L = np.longdouble
    xi, wi = np.polynomial.legendre.leggauss(24)
    la, lb = L(a), L(b)
    x = 0.5 * (la + lb) + 0.5 * (lb - la) * xi.astype(L)
    p = L(1) + L(2) * (x - la) / (lb - la)
    k, sg = modes.k.astype(L)[:, None], modes.sigma.astype(L)[:, None]
    phi = k * (x[None, :] - sg)
    kappa = modes.P.astype(L)[:, None] * np.cos(phi) + modes.Q.astype(L)[:, None] * np.sin(phi)
    ref = (kappa * (p * wi.astype(L))).sum(axis=1) * (lb - la) / 2
    ref_a = (ref / (2 * k[:, 0] ** 2)).astype(float)
    assert np.max(np.abs(proj.a - ref_a) / np.max(np.abs(ref_a))) < 1e-12
    assert np.max(np.abs(proj.a - ref_a) / np.abs(ref_a)) < 1e-9  # mode by mode, small ones included


@pytest.mark.parametrize("bc", ALL_BC)
def test_parseval_and_static_norm(bc):
    """<p^2> = sum 2 f_i a_i^2 + <p_perp^2> (completeness; the sum converges as 1/N for jumps),
    and S0 = <theta0^2/2> = sum a_i^2 (converges as N^-3)."""
    prof = normalised(P.min_threshold())
    errs, s0errs = [], []
    for n in (100, 400, 1600):
        proj = project(prof, bc, n)
        errs.append(proj.norm2 - proj.perp_norm2 - float(np.sum(2 * proj.modes.f * proj.a**2)))
        s0errs.append(proj.static_norm2 - float(np.sum(proj.a**2)))
    assert all(e > 0 for e in errs) and errs[2] < 2e-3
    assert 3.0 < errs[0] / errs[1] < 5.0 and 3.0 < errs[1] / errs[2] < 5.0
    assert all(e >= -1e-15 for e in s0errs) and s0errs[2] < 1e-9 * proj.static_norm2
    assert s0errs[0] / s0errs[1] > 40


def test_non_deforming_parts_per_bc():
    affine = P.from_samples([-0.5, 0.5], [0.0, 1.0])  # p = s + 1/2
    s = np.linspace(-0.5, 0.5, 11)
    proj = project(affine, BC.CLAMPED, 50)
    assert np.max(np.abs(proj.a)) < 1e-15 and np.allclose(proj.perp_part(s), s + 0.5)
    assert ShallowModel(affine, "clamped").threshold() is None
    assert analyse(affine, "clamped", 0.012).to_json()["threshold"]["transition"] == "none"
    # mixed: only multiples of (1/2 - s) are invisible; (1/2 + s) bends the arch
    down = P.from_samples([-0.5, 0.5], [1.0, 0.0])
    assert np.max(np.abs(project(down, BC.MIXED, 50).a)) < 1e-15
    assert np.max(np.abs(project(affine, BC.MIXED, 50).a)) > 1e-2
    # pinned ends feel everything, a constant included
    const = P.top_hat(1.0)
    pinned = project(const, BC.PINNED, 50)
    assert pinned.perp == () and abs(pinned.a[0]) > 0.1
    assert ShallowModel(const, "pinned").threshold() is not None


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("name", ["rect-off", "ramp", "mode1"])
def test_static_solution(bc, name):
    proj = project(PROFILES[name], bc, 800)
    s = np.linspace(-0.5, 0.5, 41)
    th0 = proj.static_theta(s)
    # the truncated modal sum converges to it (slowly, ~1/N, for a profile with jumps)
    err = [np.max(np.abs(th0 - project(PROFILES[name], bc, n).a @ mode_table(bc, n).theta(s))) for n in (100, 800)]
    assert err[1] < 3e-3 * np.max(np.abs(th0)) and err[1] <= max(err[0] / 4, 1e-15)
    assert np.allclose(proj.static_y(s), proj.a @ proj.modes.y(s), atol=1e-6 * np.max(np.abs(th0)))
    # against the direct BVP at f = 0
    eps, energy, th, y = direct(proj.profile, bc, 0.0, s_eval=s)
    assert np.allclose(th0, th, atol=1e-10) and np.allclose(proj.static_y(s), y, atol=1e-11)
    assert proj.static_norm2 == pytest.approx(eps, rel=1e-9)
    assert 0.5 * proj.perp_norm2 == pytest.approx(energy, rel=1e-8, abs=1e-14)


# -- the spectrum against the direct BVP ------------------------------------------------------------


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("name", list(PROFILES))
def test_spectrum_energy_and_shape_match_direct_bvp(bc, name):
    model = ShallowModel(PROFILES[name], bc, n_modes=256)
    spec = model.spectrum
    f = mode_table(bc, 3).f
    s = np.linspace(-0.5, 0.5, 21)
    for force in (-30.0, 0.5 * (f[0] + f[1]), f[1] + 7.0):
        j, r = spec.locate(force)
        eps_d, energy_d, th_d, y_d = direct(model.projection.profile, bc, force, s_eval=s)
        assert spec.g(force) ** 2 == pytest.approx(eps_d, rel=1e-9)
        e_modal = spec.energy_per_alpha2(j, r) + 0.5 * model.projection.perp_norm2
        assert e_modal == pytest.approx(energy_d, rel=1e-8)
        eq = model.equilibrium_at(eps_d, force)  # alpha = 1 by construction
        assert eq.alpha == pytest.approx(1.0, rel=1e-9)
        assert np.allclose(eq.theta(s), th_d, atol=1e-7 * np.max(np.abs(th_d)))
        assert np.allclose(eq.y(s), y_d, atol=1e-8 * np.max(np.abs(y_d)))
        assert eq.energy == pytest.approx(energy_d, rel=1e-7)


@pytest.mark.parametrize("bc", ALL_BC)
def test_equilibrium_shape_satisfies_its_constraints(bc):
    model = ShallowModel(P.max_energy(), bc, n_modes=200)
    th = model.threshold()
    xi, wi = np.polynomial.legendre.leggauss(30)
    # panels split at the jumps of p, where theta' jumps
    e = np.unique(np.concatenate([np.linspace(-0.5, 0.5, 41), P.max_energy().knots]))
    x = (0.5 * (e[:-1, None] + e[1:, None]) + 0.5 * np.diff(e)[:, None] * xi).ravel()
    w = (0.5 * np.diff(e)[:, None] * wi).ravel()
    for eps in (1e-4, 0.012, 0.15):
        for eq in model.equilibria(eps, 0.8 * th.alpha_per_sqrt_eps * math.sqrt(eps)):
            theta = eq.theta(x)
            assert 0.5 * np.sum(theta**2 * w) == pytest.approx(eps, rel=1e-6)
            assert abs(np.sum(theta * w)) < 1e-8 * math.sqrt(eps)
            assert abs(float(eq.y(0.5))) < 1e-8 * math.sqrt(eps)


# -- hard cases ---------------------------------------------------------------------------------


@pytest.mark.parametrize("bc", ALL_BC)
def test_stable_at_and_near_every_pole(bc):
    """No blow-up at f -> f_i: 1/g -> 0 linearly at excited poles, finite at spikes; amplitudes finite."""
    model = ShallowModel(P.top_hat(0.3, 0.1), bc, n_modes=64)
    spec = model.spectrum
    eps = 0.012
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for i in range(8):
            fi = float(spec.f_modes[i])
            for rel in (1e-2, 1e-5, 1e-9, 1e-13, 0.0, -1e-13, -1e-9, -1e-5):
                eq = model.equilibrium_at(eps, fi * (1 + rel))
                assert math.isfinite(eq.alpha) and np.all(np.isfinite(eq.c))
                jj, rr = spec.locate(eq.f)
                assert float(np.sum(eq.c**2)) + eq.alpha**2 * spec.tail_g2(jj, rr) == pytest.approx(eps, rel=1e-12)
                assert np.isfinite(eq.centre_height) and math.isfinite(eq.energy)
            if spec.excited[i]:
                j = int(np.flatnonzero(spec.index == i)[0])
                for r in (1e-6, 1e-10, 1e-14):
                    # 1/g = |r| / (|a_i| f_i) (1 + O(r)) next to an excited pole
                    assert spec.inv_g(j, r) == pytest.approx(r / abs(spec.a_poles[j] * spec.poles[j]),
                                                             rel=10 * r + 1e-13)
                assert spec.inv_g(j, 0.0) == 0.0


@pytest.mark.parametrize("bc", ALL_BC)
def test_alpha_to_zero_keeps_full_precision(bc):
    model = ShallowModel(P.min_threshold(), bc, n_modes=64)
    spec = model.spectrum
    f0, a0 = float(spec.poles[0]), float(spec.a_poles[0])
    eps = 0.012
    for alpha in (1e-3, 1e-8, 1e-14):
        eqs = [e for e in model.equilibria(eps, alpha) if e.stable]
        assert len(eqs) == 2  # up and down
        for e in eqs:
            assert abs(e.c[0]) == pytest.approx(math.sqrt(eps), rel=1e-3 * alpha / 1e-3 + 1e-15)
            # f - f_0 = -a0 f0 alpha / c0 (1 + O(alpha)), to the resolution of a float near f_0
            assert (e.f - f0) == pytest.approx(-a0 * f0 * alpha / e.c[0], rel=1e-2 * alpha / 1e-3 + 1e-7, abs=2e-14)
            # the other amplitudes c_i = alpha a_i f_i / (f_i - f) keep full relative precision:
            # they come from the offset to the pole, not from f
            others = spec.index[1:]
            f_i = spec.f_modes[others]
            expect = alpha * model.projection.a[others] * f_i / (f_i - f0)
            assert np.allclose(e.c[others], expect, rtol=1e-2 * alpha / 1e-3 + 1e-12, atol=0)
        assert {e.state for e in eqs} == {"up", "down"}


@pytest.mark.parametrize("bc", ALL_BC)
def test_large_alpha_keeps_the_tension_branch(bc):
    """Far beyond threshold (f -> -inf) the single remaining state is found: the lumped tail
    decays like the real modes, so g -> 0 as f -> -inf and no spurious floor hides it."""
    model = ShallowModel(P.top_hat(0.7), bc, n_modes=64)
    for ratio in (1e2, 1e4, 1e6):
        alpha = ratio * math.sqrt(0.012)
        eqs = model.equilibria(0.012, alpha)
        assert len(eqs) == 1 and eqs[0].stable and eqs[0].f < -100
        j, r = model.spectrum.locate(eqs[0].f)
        assert float(np.sum(eqs[0].c ** 2)) + alpha**2 * model.spectrum.tail_g2(j, r) == pytest.approx(0.012, rel=1e-12)
        if ratio == 1e2:  # shooting is too ill-conditioned (exp(sqrt(-f))) beyond this
            assert direct(model.projection.profile, bc, eqs[0].f, alpha)[0] == pytest.approx(0.012, rel=1e-6)


@pytest.mark.parametrize("profile", [get_profile("mode1"), get_profile("binary-mode1", bc="clamped"),
                                     P.from_heavisides([(0.0, 1.0)]), P.top_hat(0.3, 0.25), P.top_hat(0.5, 0.25)],
                         ids=["mode1", "binary-mode1", "step", "rect0.3@0.25", "rect0.5@0.25"])
def test_no_mode0_part_is_continuous(profile):
    model = ShallowModel(profile, "clamped", n_modes=128)
    th = model.threshold()
    assert not model.spectrum.excited[0]
    assert th.transition is Transition.CONTINUOUS and th.mechanism == FLATTENING and th.opposes is None
    f0 = mode_table(BC.CLAMPED, 1).f[0]
    assert th.f == f0
    # the direct BVP is singular at f_0 itself (theta_0 is free there): g is smooth through it
    g = [direct_g(model.projection.profile, BC.CLAMPED, f0 + d) for d in (-1e-4, 1e-4)]
    assert th.alpha_per_sqrt_eps == pytest.approx(2 / sum(g), rel=1e-8)
    # below threshold the flat-in-mode-0 spike states at f_0 are the stable ones; above, one state
    a = th.alpha_per_sqrt_eps * math.sqrt(0.012)
    below = [e for e in model.equilibria(0.012, 0.9 * a) if e.stable]
    assert len(below) == 2 and all(e.kind == "spike" and e.f == f0 for e in below)
    above = [e for e in model.equilibria(0.012, 1.1 * a) if e.stable]
    assert len(above) == 1 and above[0].f < f0


def test_binarised_modes_critical_point():
    # PHYSICS.md section 7: with binarised modes the critical point is at 14.46 sqrt(eps); the
    # converged value (the same at 512 and 4096 modes, against the direct BVP in
    # test_no_mode0_part_is_continuous) is 14.4512, 0.06 % below that rounded figure
    th = analyse(get_profile("binary-mode1", bc="clamped"), "clamped", 0.012, n_modes=512).threshold
    assert th.transition is Transition.CONTINUOUS
    assert th.alpha_per_sqrt_eps == pytest.approx(14.46, rel=1e-3)
    assert th.alpha_per_sqrt_eps == pytest.approx(14.451226, abs=1e-6)


def test_top_hat_offset_towards_quarter_tends_to_continuous():
    """A top-hat centred at l = 1/4 has no mode-0 part. Off it, a_0 ~ dl and the fold sits at
    f - f_0 ~ dl^(2/3) (g^2 = a_0^2 f_0^2 / (f - f_0)^2 + G(f), G rising at f_0), so the threshold
    converges to the continuous one as dl^(2/3): a factor 10^(2/3) = 4.64 per decade."""
    cont = ShallowModel(P.top_hat(0.3, 0.25), "clamped", n_modes=128).threshold()
    f0 = mode_table(BC.CLAMPED, 1).f[0]
    gaps, offsets = [], []
    for dl in (1e-3, 1e-4, 1e-5, 1e-6):
        th = ShallowModel(P.top_hat(0.3, 0.25 - dl), "clamped", n_modes=128).threshold()
        assert th.transition is Transition.ASYMMETRIC_SNAP and th.mechanism == FOLD and th.f > f0
        gaps.append((cont.alpha_per_sqrt_eps - th.alpha_per_sqrt_eps) / cont.alpha_per_sqrt_eps)
        offsets.append(th.f - f0)
    assert all(g > 0 for g in gaps) and gaps[-1] < 1e-3
    for ratios in (np.divide(gaps[:-1], gaps[1:]), np.divide(offsets[:-1], offsets[1:])):
        assert np.all((ratios > 4.0) & (ratios < 5.3))


def _direct_threshold(profile, bc):
    """Threshold from the direct BVP alone: minimum of g over (f_0, f_1) or the value at f_1."""
    f0, f1 = mode_table(bc, 2).f
    res = minimize_scalar(lambda f: direct_g(profile, bc, f), bounds=(f0 + 1e-3, f1 - 1e-3), method="bounded",
                          options={"xatol": 1e-7})
    return 1 / res.fun, res.x


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("name", ["min-threshold", "symmetric", "narrow", "wide", "rect-off"])
def test_thresholds_against_direct_bvp(bc, name):
    prof = {"narrow": P.top_hat(1e-3), "wide": P.top_hat(0.999)}.get(name) or PROFILES[name]
    # a piece of width w is resolved once k_N w >~ 1: more modes for the 1e-3 pieces
    model = ShallowModel(prof, bc, n_modes=1024 if name in ("narrow", "wide") else 256)
    th = model.threshold()
    ref_inv_g, ref_f = _direct_threshold(model.projection.profile, bc)
    f1 = mode_table(bc, 2).f[1]
    if th.mechanism == FOLD:
        assert th.alpha_per_sqrt_eps == pytest.approx(ref_inv_g, rel=1e-8)
        assert th.f == pytest.approx(ref_f, rel=1e-4)
    else:
        assert th.mechanism == BRANCH_POINT and th.f == f1
        assert ref_f == pytest.approx(f1, abs=1e-2)  # g still falls at f_1
        g = 0.5 * (direct_g(model.projection.profile, bc, f1 - 1e-4)
                   + direct_g(model.projection.profile, bc, f1 + 1e-4))
        assert th.alpha_per_sqrt_eps == pytest.approx(1 / g, rel=1e-7)


@pytest.mark.parametrize("width", [1e-3, 0.999])
@pytest.mark.parametrize("bc", ALL_BC)
def test_narrow_and_wide_top_hats_converge(width, bc):
    """Errors (against 4096 modes) fall fast once k_N * 1e-3 >~ 1; the default is within 1e-4."""
    ns = (DEFAULT_N_MODES, 256, 1024)
    ref = ShallowModel(P.top_hat(width), bc, n_modes=4096).threshold().alpha_per_sqrt_eps
    err = [abs(ShallowModel(P.top_hat(width), bc, n_modes=n).threshold().alpha_per_sqrt_eps - ref) / ref for n in ns]
    assert err[0] < 1e-4 and err[1] < 2e-7 and err[2] < 1e-9
    assert err[2] < err[1] / 30 or err[2] < 1e-14


@pytest.mark.parametrize("bc", ALL_BC)
def test_convergence_in_number_of_modes(bc):
    """Hundreds of modes without loss of accuracy; errors fall as N^-5 with the tail correction
    (N^-3 without) for a profile with jumps."""
    prof = P.min_threshold()
    ref = ShallowModel(prof, bc, n_modes=2048).threshold().alpha_per_sqrt_eps
    ns = (8, 16, 32, 64, 128, 256, 512)
    err = [abs(ShallowModel(prof, bc, n_modes=n).threshold().alpha_per_sqrt_eps - ref) / ref for n in ns]
    err_plain = [abs(ShallowModel(prof, bc, n_modes=n, tail_correction=False).threshold().alpha_per_sqrt_eps - ref)
                 / ref for n in ns]
    assert err[3] < 1e-7 and err[-1] < 1e-11
    assert err_plain[3] < 1e-4 and err_plain[-1] < 1e-7
    assert err[2] / err[3] > 12 and err_plain[2] / err_plain[3] > 4  # measured orders ~5 and ~3
    assert all(e < p for e, p in zip(err[:5], err_plain[:5]))


def test_eps_range_scales_exactly():
    base = analyse(P.top_hat(0.7), "clamped", 0.012).threshold.alpha_per_sqrt_eps
    for eps in (1e-4, 1e-3, 0.05, 0.15):
        r = analyse(P.top_hat(0.7), "clamped", eps)
        assert r.threshold.alpha_per_sqrt_eps == base
        assert r.threshold.alpha == pytest.approx(base * math.sqrt(eps), rel=1e-15)
    for bad in (0.0, -0.01, 1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="eps"):
            analyse(P.top_hat(0.7), "clamped", bad)
    with pytest.raises(ValueError, match="n_modes"):
        analyse(P.top_hat(0.7), "clamped", 0.01, n_modes=1)


# -- energy, passive ratio, stability --------------------------------------------------------------


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("name", ["rect0.7", "min-threshold", "symmetric"])
def test_snap_energy_against_direct_bvp(bc, name):
    model = ShallowModel(PROFILES[name], bc, n_modes=256)
    th = model.threshold()
    energy = model.snap_energy()
    eps = 0.012
    alpha = th.alpha_per_sqrt_eps * math.sqrt(eps)
    prof = model.projection.profile
    f_up = th.f if th.mechanism == FOLD else th.f - 1e-6  # direct solve is singular exactly at f_1
    eps_up, e_up, _, _ = direct(prof, bc, f_up, alpha)
    eps_dn, e_dn, _, _ = direct(prof, bc, energy.f_after, alpha)
    assert eps_up == pytest.approx(eps, rel=1e-6) and eps_dn == pytest.approx(eps, rel=1e-8)
    assert energy.f_after < mode_table(bc, 1).f[0]
    assert energy.per_alpha2 * alpha**2 == pytest.approx(e_up - e_dn, rel=1e-6)
    assert energy.per_eps * eps == pytest.approx(e_up - e_dn, rel=1e-6)
    assert energy.per_alpha2 > 0
    r = model.result(eps)
    assert r.energy_release_per_alpha2 == energy.per_alpha2 and r.extras["f_after_snap"] == energy.f_after


@pytest.mark.parametrize("bc", ALL_BC)
def test_passive_ratio(bc):
    model = ShallowModel(P.min_threshold(), bc, n_modes=256)
    th = model.threshold()
    prof = model.projection.profile
    eps_fab = direct(prof, bc, 0.0)[0]  # alpha = 1, stress-free shape
    eps_th = (1 / th.alpha_per_sqrt_eps) ** 2
    assert model.passive_ratio() == pytest.approx(eps_th / eps_fab, rel=1e-8)
    assert model.result(0.01).passive_ratio == model.passive_ratio()


def _constrained_index(f_modes, c, f):
    """Negative eigenvalues of diag(f_i - f) restricted to the plane orthogonal to c (dense)."""
    n = f_modes.size
    q, _ = np.linalg.qr(np.column_stack([c, np.eye(n)[:, : n - 1]]))
    basis = q[:, 1:]  # orthonormal complement of c
    h = basis.T @ np.diag(f_modes - f) @ basis
    return int(np.sum(np.linalg.eigvalsh(h) < -1e-9))


@pytest.mark.parametrize("bc", ALL_BC)
@pytest.mark.parametrize("name", ["rect0.7", "min-threshold", "mode1"])
def test_stability_index_matches_constrained_hessian(bc, name):
    model = ShallowModel(PROFILES[name], bc, n_modes=24)
    th = model.threshold()
    for frac in (0.3, 0.9, 0.999, 1.001, 1.5):
        alpha = frac * th.alpha_per_sqrt_eps * math.sqrt(0.012)
        for eq in model.equilibria(0.012, alpha, max_mode=4):
            assert eq.index == _constrained_index(model.spectrum.f_modes, eq.c, eq.f), (frac, eq.f, eq.kind)


@pytest.mark.parametrize("name", ["rect0.7", "symmetric", "min-threshold"])
def test_opposed_state_is_lost_at_threshold(name):
    model = ShallowModel(PROFILES[name], "clamped", n_modes=64)
    th = model.threshold()
    alpha_c = th.alpha_per_sqrt_eps * math.sqrt(0.012)
    before = [e for e in model.equilibria(0.012, alpha_c * (1 - 1e-6)) if e.stable]
    after = [e for e in model.equilibria(0.012, alpha_c * (1 + 1e-6)) if e.stable]
    assert sorted(e.state for e in before) == ["down", "up"]
    assert len(after) == 1 and after[0].state != th.opposes
    opposed = [e for e in before if e.state == th.opposes][0]
    assert opposed.f == pytest.approx(th.f, rel=2e-3)


def test_symmetric_profile_snaps_asymmetrically_unless_it_folds_first():
    assert ShallowModel(P.top_hat(0.7), "clamped").threshold().mechanism == BRANCH_POINT
    assert ShallowModel(P.symmetric_snap(), "clamped").threshold().mechanism == FOLD
    assert ShallowModel(P.max_energy(), "clamped").threshold().mechanism == FOLD  # asymmetric: excites mode 1


# -- inputs -------------------------------------------------------------------------------------


def test_sampled_arrays_are_projected_as_their_interpolant():
    s = np.linspace(-0.5, 0.5, 2001)
    smooth = get_profile("mode1")
    r_samp = analyse((s, smooth(s)), "clamped", 0.012)
    r_exact = analyse(smooth, "clamped", 0.012)
    assert r_samp.threshold.alpha_per_sqrt_eps == pytest.approx(r_exact.threshold.alpha_per_sqrt_eps, rel=1e-5)
    stacked = analyse(np.vstack([s, smooth(s)]), "clamped", 0.012)
    assert stacked.threshold.alpha_per_sqrt_eps == r_samp.threshold.alpha_per_sqrt_eps
    with pytest.raises(TypeError):
        analyse("rect", "clamped", 0.012)


def test_unnormalised_profile_is_normalised():
    a = analyse(P.top_hat(0.7).scaled(3.0, 1.0), "clamped", 0.012).threshold.alpha_per_sqrt_eps
    b = analyse(P.top_hat(0.7), "clamped", 0.012).threshold.alpha_per_sqrt_eps
    assert a == pytest.approx(b, rel=1e-14)


def test_result_shape():
    r = analyse(P.top_hat(0.7), "mixed", 0.02)
    assert r.method == "shallow" and r.bc == "mixed" and r.eps == 0.02
    assert r.extras["n_modes"] == DEFAULT_N_MODES
    js = r.to_json()
    assert js["threshold"]["transition"] in ("asymmetric-snap", "symmetric-snap", "continuous")


@pytest.mark.parametrize("bc", list(BC))
def test_static_shape_of_node_values_equals_the_projections(bc):
    """PiecewiseLinearStatic (cumulative sums at the knots, the world's O(n) path) against
    Projection.static_theta / static_y of the same piecewise-linear profile (Gauss moments),
    on uniform and random knots, one kbar and several as columns."""
    from sim.shallow_projection import PiecewiseLinearStatic

    rng = np.random.default_rng(1)
    grid = np.linspace(-0.5, 0.5, 401)
    uniform = np.concatenate([[-0.5], (np.arange(200) + 0.5) / 200 - 0.5, [0.5]])
    random = np.sort(np.concatenate([[-0.5, 0.5], rng.uniform(-0.5, 0.5, 60)]))
    for z in (uniform, random):
        static = PiecewiseLinearStatic(bc, z, grid)
        vs = [np.full(z.size, -5.2), -5.2 + rng.normal(size=z.size), np.where(np.abs(z) < 0.35, -3.0, -5.2)]
        for v in vs:
            proj = project(P.PiecewiseLinearProfile(z, v[:-1], v[1:]), bc, 4, normalise=False)
            out = static(v)
            scale = max(1.0, float(np.abs(out).max()))
            np.testing.assert_allclose(out[0], proj.static_theta(grid), rtol=0, atol=1e-13 * scale)
            np.testing.assert_allclose(out[1], proj.static_y(grid), rtol=0, atol=1e-13 * scale)
        cols = static(np.stack(vs, axis=1))
        np.testing.assert_allclose(cols, np.stack([static(v) for v in vs], axis=-1), rtol=0, atol=1e-13)

