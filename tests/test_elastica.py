"""Nonlinear elastica equilibria and their stability (sim.elastica, sim.elastica_stability).

References: the exact Euler elastica (elliptic integrals, PHYSICS.md section 4), Euler's
linear buckling loads (labctl.modes), and an independent shooting solution (adaptive DOP853
integrated piece by piece between the jumps of kbar, Newton/hybrid root finding on the end
conditions) that shares no code with the spectral solver.
"""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq, root
from scipy.special import ellipe, ellipk

from labctl.bc import BC
from sim import elastica as el
from labctl import modes
from labctl import profiles as P
from sim.elastica_stability import stability


def euler_elastica(eps):
    """Exact unstimulated elastica: (k, K(k)) with eps = 2 (1 - E/K), modulus k."""
    k = brentq(lambda k: 2.0 * (1.0 - ellipe(k * k) / ellipk(k * k)) - eps, 1e-8, 0.999, xtol=1e-16, rtol=1e-15)
    return k, float(ellipk(k * k))


def rel(a, b):
    return abs(a - b) / abs(b)


# -- the exact Euler elastica -------------------------------------------------------------


@pytest.mark.parametrize("eps,k_tab,f_tab,h_tab", [
    (0.012, 0.109462, 39.716898, 0.069476),
    (0.05, 0.222898, 40.493971, 0.140111),
    (0.15, 0.383505, 42.713112, 0.234720),
])
def test_physics_md_table_is_the_closed_form(eps, k_tab, f_tab, h_tab):
    k, K = euler_elastica(eps)
    assert abs(k - k_tab) <= 5e-7
    assert abs(16 * K * K - f_tab) <= 5e-7
    assert abs(k / K - h_tab) <= 5e-7


@pytest.mark.parametrize("eps", [0.012, 0.05, 0.15])
def test_clamped_elastica_matches_exact_solution(eps):
    k, K = euler_elastica(eps)
    eq = el.equilibrium_basic(BC.CLAMPED, eps)
    # requirement 1e-6; the spectral solver reaches round-off (measured ~1e-15)
    assert rel(eq.f, 16 * K * K) < 1e-9
    assert rel(eq.centre_height, k / K) < 1e-9
    # the largest angle 2 arcsin k sits at the inflection points s = -/+ 1/4
    theta_quarter = eq.sample(np.array([-0.25, 0.25])).theta
    assert np.allclose(np.abs(theta_quarter), 2 * math.asin(k), rtol=1e-9)
    assert abs(eq.v) < 1e-10 and eq.iterations <= 6


@pytest.mark.parametrize("eps", [0.012, 0.15])
def test_pinned_elastica_matches_exact_solution(eps):
    # one half-wave of the pendulum: f = 4 K^2, h = k / K, end angles -/+ 2 arcsin k
    k, K = euler_elastica(eps)
    eq = el.equilibrium_basic(BC.PINNED, eps)
    assert rel(eq.f, 4 * K * K) < 1e-9
    assert rel(eq.centre_height, k / K) < 1e-9
    assert abs(abs(eq.theta[0]) - 2 * math.asin(k)) < 1e-9
    assert abs(eq.m[0]) < 1e-12 and abs(eq.m[-1]) < 1e-12


def test_down_state_is_the_mirror_image():
    up = el.equilibrium_basic("clamped", 0.05)
    down = el.equilibrium_basic("clamped", 0.05, up=False)
    assert down.centre_height == pytest.approx(-up.centre_height, rel=1e-14)
    assert down.f == pytest.approx(up.f, rel=1e-14)
    assert down.energy == pytest.approx(up.energy, rel=1e-14)


@pytest.mark.parametrize("bc", ["clamped", "pinned", "mixed"])
def test_basic_state_stability_gap_is_euler_f1_minus_f0(bc):
    # at small eps the constrained Hessian of the mode-0 arch has lowest eigenvalue f_1 - f_0
    table = modes.mode_table(bc, 2)
    eq = el.equilibrium_basic(bc, 1e-6)
    st = stability(eq)
    assert st.stable
    assert rel(eq.f, table.f[0]) < 1e-5
    assert rel(st.lambda_min, table.f[1] - table.f[0]) < 1e-5


# -- stimulated equilibria against an independent shooting solution ---------------------


def shooting_reference(kbar, bc, eps, start, force=None):
    """Solve the BVP by shooting from s = -1/2 (DOP853, rtol 1e-13, restarted at every
    breakpoint of the profile and at s = 0), root finding started from ``start``.

    Unknowns: the free left value (m if clamped, theta if pinned), f and v; with ``force``
    given, f is fixed and eps is the third unknown instead (then ``eps`` is ignored).
    Returns (f, v, left value, energy, centre height, eps).
    """
    bc = BC.parse(bc)
    prof = kbar.profile
    bps = [] if prof is None else [float(b) for b in prof.breakpoints]
    edges = sorted({-0.5, 0.0, 0.5, *bps})

    def integrate(left, f, v):
        theta0, m0 = (0.0, left) if bc.left_clamped else (left, 0.0)
        y = np.array([theta0, m0, 0.0, 0.0, 0.0])
        height = math.nan
        for a, b in zip(edges[:-1], edges[1:]):
            pad = 1e-13 * (b - a)

            def rhs(s, y, a=a, b=b, pad=pad):
                th, m = y[0], y[1]
                kb = float(kbar(min(max(s, a + pad), b - pad)))  # the piece's own values
                return [m + kb, -f * math.sin(th) - v * math.cos(th), math.sin(th),
                        2 * math.sin(0.5 * th) ** 2, 0.5 * m * m]

            y = solve_ivp(rhs, (a, b), y, method="DOP853", rtol=1e-13, atol=1e-15).y[:, -1]
            if b == 0.0:
                height = y[2]
        return y, height

    def residual(q):
        left, third, v = q
        f, e = (third, eps) if force is None else (force, third)
        y, _ = integrate(left, f, v)
        return [y[0] if bc.right_clamped else y[1], y[2], y[3] - e]

    left0 = start.m[0] if bc.left_clamped else start.theta[0]
    q0 = [left0, start.f if force is None else start.eps, start.v]
    sol = root(residual, q0, method="hybr", options={"xtol": 1e-13})
    assert np.max(np.abs(sol.fun)) < 1e-11, sol.message
    left, third, v = sol.x
    f, e = (third, eps) if force is None else (force, third)
    y, height = integrate(left, f, v)
    return f, v, left, y[4], height, e


def gaussian(width=0.1, centre=0.15):
    return P.FunctionProfile(lambda s: np.exp(-((s - centre) / width) ** 2), name="gaussian")


STIMULATED = [
    ("clamped", el.Kbar(P.top_hat(0.7), 1.5), 0.012),
    ("clamped", el.Kbar(P.top_hat(0.01), 30.0), 0.012),
    ("mixed", el.Kbar(P.max_energy(), 0.8), 0.15),
    ("pinned", el.Kbar(P.min_threshold(), 0.6, base=0.3), 0.05),
    ("mixed", el.Kbar(gaussian(), 2.0), 0.15),
    ("clamped", el.Kbar(P.symmetric_snap(), 3.0), 0.15),
]


@pytest.mark.parametrize("bc,kbar,eps", STIMULATED, ids=lambda x: getattr(getattr(x, "profile", None), "name", str(x)))
def test_stimulated_equilibrium_matches_independent_shooting(bc, kbar, eps):
    start = el.equilibrium_basic(bc, eps)
    eq = el.solve(kbar.with_alpha(0.5 * kbar.alpha), bc, eps, start)
    eq = el.solve(kbar, bc, eps, eq)
    f, v, left, energy, height, _ = shooting_reference(kbar, bc, eps, eq)
    left_mine = eq.m[0] if BC.parse(bc).left_clamped else eq.theta[0]
    scale = max(abs(eq.f), 10.0)
    assert abs(eq.f - f) < 1e-8 * scale
    assert abs(eq.v - v) < 1e-8 * scale
    assert abs(left_mine - left) < 1e-8 * max(abs(left), 1.0)
    assert rel(eq.energy, energy) < 1e-8
    assert abs(eq.centre_height - height) < 1e-9


def test_curvature_jumps_exactly_at_the_profile_jumps():
    alpha = 1.5
    eq = el.solve(el.Kbar(P.top_hat(0.7), alpha), "clamped", 0.012, el.equilibrium_basic("clamped", 0.012))
    d = 1e-12
    left, right = eq.sample(np.array([0.35 - d, 0.35 + d])), eq.sample(np.array([-0.35 - d, -0.35 + d]))
    assert left.kappa[1] - left.kappa[0] == pytest.approx(-alpha, abs=1e-9)
    assert right.kappa[1] - right.kappa[0] == pytest.approx(alpha, abs=1e-9)
    assert abs(left.m[1] - left.m[0]) < 1e-9  # the moment is continuous
    # the jump positions are mesh nodes
    assert np.min(np.abs(eq.s - 0.35)) < 1e-15 and np.min(np.abs(eq.s + 0.35)) < 1e-15


def test_geometry_and_sampling_are_consistent():
    eps = 0.15
    eq = el.solve(el.Kbar(P.max_energy(), 1.0), "mixed", eps, el.equilibrium_basic("mixed", eps))
    assert abs(eq.y[0]) < 1e-15 and abs(eq.y[-1]) < 1e-13
    assert eq.x[0] == pytest.approx(-(1 - eps) / 2, abs=1e-15)
    assert eq.x[-1] == pytest.approx((1 - eps) / 2, abs=1e-13)
    smp = eq.sample(eq.s)
    assert np.allclose(smp.theta, eq.theta, atol=1e-13) and np.allclose(smp.y, eq.y, atol=1e-14)
    # the sampled shape has the right end shortening and zero vertical displacement
    s = np.linspace(-0.5, 0.5, 20001)
    th = eq.sample(s).theta
    w = np.full(s.size, s[1] - s[0])
    w[[0, -1]] *= 0.5
    assert w @ (1 - np.cos(th)) == pytest.approx(eps, abs=1e-7)
    assert abs(w @ np.sin(th)) < 1e-7
    assert eq.centre_height == pytest.approx(float(eq.sample(0.0).y), abs=1e-14)


def test_warm_start_follows_a_slowly_changing_kbar_in_few_iterations():
    eps = 0.012
    eq = el.equilibrium_basic("clamped", eps)
    kb = el.Kbar(P.max_energy(), 0.0)
    for alpha in np.linspace(0.0, 1.0, 41)[1:]:
        eq = el.solve(kb.with_alpha(alpha), "clamped", eps, eq)
        assert eq.iterations <= 4
    from sim.continuation import follow

    continued, _ = follow(el.solve(kb, "clamped", eps, el.equilibrium_basic("clamped", eps)), "alpha", 1.0)
    assert eq.distance(continued) < 1e-10
    # a guess on another mesh (a sampled kbar with other breakpoints) is transferred
    s = np.linspace(-0.5, 0.5, 81)
    sampled = P.PiecewiseLinearProfile(s, P.max_energy()(s[:-1]), P.max_energy()(s[:-1]), "stations")
    other = el.solve(el.Kbar(sampled, 1.0), "clamped", eps, eq)
    assert other.system.mesh is not eq.system.mesh and other.iterations <= 6


def test_natural_state_of_pinned_strip_is_stress_free():
    # pinned ends with f = 0 force v = 0 and m = 0: theta = theta_L + K exactly
    kbar = el.Kbar(P.min_threshold(), 2.0, base=0.5)
    nat = el.natural_state(kbar, "pinned")
    assert abs(nat.f) == 0.0 and abs(nat.v) < 1e-12 and np.max(np.abs(nat.m)) < 1e-12
    s = np.linspace(-0.5, 0.5, 200001)
    th = nat.theta[0] + kbar.integral(s)
    w = np.full(s.size, s[1] - s[0])
    w[[0, -1]] *= 0.5
    assert nat.eps == pytest.approx(w @ (1 - np.cos(th)), rel=1e-8)
    assert abs(w @ np.sin(th)) < 1e-9


def test_natural_state_of_clamped_strip_matches_shooting():
    kbar = el.Kbar(P.max_energy(), 3.0)
    nat = el.natural_state(kbar, "clamped")
    assert nat.f == 0.0 and 0.0 < nat.eps < 0.1
    _, v, left, _, _, eps = shooting_reference(kbar, "clamped", None, nat, force=0.0)
    assert abs(nat.v - v) < 1e-8 * max(abs(v), 1.0)
    assert abs(nat.m[0] - left) < 1e-8 * max(abs(left), 1.0)
    assert rel(nat.eps, eps) < 1e-8


def test_profile_integral_is_exact():
    p = P.PiecewiseLinearProfile(np.array([-0.5, -0.1, 0.2, 0.5]), np.array([1.0, -2.0, 0.5]),
                                 np.array([3.0, 1.0, 0.5]))
    s = np.array([-0.5, -0.3, -0.1, 0.0, 0.2, 0.4, 0.5])
    # pieces: 1 + 5 (s + 1/2) on the first, -2 + 10 (s + 0.1) on the second, 0.5 after
    expect = np.where(s <= -0.1, (s + 0.5) + 2.5 * (s + 0.5) ** 2,
                      np.where(s <= 0.2, 0.8 + (-2 * (s + 0.1) + 5 * (s + 0.1) ** 2),
                               0.8 + (-0.6 + 0.45) + 0.5 * (s - 0.2)))
    assert np.allclose(el.profile_integral(p, s), expect, atol=1e-15)
    smooth = P.FunctionProfile(lambda s: np.cos(3 * s), name="cos3s", breakpoints=np.array([0.1]))
    assert np.allclose(el.profile_integral(smooth, s), (np.sin(3 * s) - np.sin(-1.5)) / 3, atol=1e-15)


@pytest.mark.parametrize("eps", [0.0, -0.1, 1.0, float("nan")])
def test_bad_eps_is_rejected(eps):
    with pytest.raises(ValueError, match="eps"):
        el.solve(el.Kbar(), "clamped", eps)


def test_bad_kbar_and_mesh_are_rejected():
    with pytest.raises(ValueError, match="alpha"):
        el.Kbar(P.top_hat(0.5), float("inf"))
    with pytest.raises(ValueError, match="nodes_per_element"):
        el.MeshSpec(nodes_per_element=2)
    with pytest.raises(ValueError, match="max_element_length"):
        el.MeshSpec(max_element_length=0.0)
    with pytest.raises(ValueError, match="boundary condition"):
        el.solve(el.Kbar(), "glued", 0.01)
    with pytest.raises(TypeError, match="kbar"):
        el.solve("top-hat", "clamped", 0.01)


def test_no_equilibrium_near_a_lost_state_is_reported_not_invented():
    # the up arch pushed well past its fold (alpha_fold = 1.135 at eps = 1.2%): there is no
    # equilibrium near it; Newton either fails or lands far away, and track says "lost"
    from sim.continuation import follow

    eps = 0.012
    start = el.solve(el.Kbar(P.max_energy(), 0.0), "clamped", eps, el.equilibrium_basic("clamped", eps))
    up, _ = follow(start, "alpha", 1.1)
    assert up.centre_height > 0 and stability(up).stable
    tracked = el.track(el.Kbar(P.max_energy(), 1.3), "clamped", eps, up)
    assert tracked.status == "lost" and tracked.equilibrium is None
    with pytest.raises(el.NoEquilibrium):
        el.solve(el.Kbar(P.max_energy(), 1.3), "clamped", eps, up, max_iter=6)


# -- stability -----------------------------------------------------------------------------


def test_stability_sees_the_antisymmetric_mode_of_a_symmetric_arch():
    """Beyond the branch point of a centred top-hat the solver (no symmetry imposed) still
    returns the symmetric arch; only the constrained Hessian shows it is unstable, through a
    mode that is antisymmetric in shape (eta even in s)."""
    eps, kb = 0.012, el.Kbar(P.top_hat(0.7), 0.0)
    eq = el.equilibrium_basic("clamped", eps)
    for alpha in np.linspace(0.2, 2.45, 12):
        eq = el.solve(kb.with_alpha(alpha), "clamped", eps, eq)
    theta = eq.theta
    assert np.max(np.abs(theta + theta[::-1])) < 1e-9  # the state is symmetric (theta odd)
    st = stability(eq)
    assert st.lambda_min < 0 < st.eigenvalues[1] and st.morse_index == 1
    eta = st.modes[:, 0]
    assert np.max(np.abs(eta - eta[::-1])) < 1e-8 * np.max(np.abs(eta))
    w = eq.system.mesh.w
    assert w @ (eta * eta) == pytest.approx(1.0, rel=1e-12)
    # admissible: zero at the clamps, orthogonal to both constraint gradients
    assert eta[0] == 0.0 and eta[-1] == 0.0
    assert abs(w @ (np.cos(theta) * eta)) < 1e-12 and abs(w @ (np.sin(theta) * eta)) < 1e-12


def test_second_variation_matches_the_energy_along_a_constrained_path():
    """E(theta + t eta + t^2 chi) on the constraint manifold = E + lambda t^2 / 2 + O(t^3)."""
    eps = 0.05
    eq = el.solve(el.Kbar(P.max_energy(), 1.5), "clamped", eps, el.equilibrium_basic("clamped", eps))
    st = stability(eq)
    mesh, kb = eq.system.mesh, eq.kbar
    eta = st.modes[:, 0]
    deta = mesh.derivative(eta)

    def energy_on_manifold(t):
        # theta_t = theta + t eta + a c1 + b c2, with (a, b) = O(t^2) restoring both constraints
        # along two smooth directions that vanish at the clamps
        c1 = np.sin(np.pi * (mesh.s + 0.5))
        c2 = np.sin(2 * np.pi * (mesh.s + 0.5))
        ab = np.zeros(2)
        for _ in range(30):
            th = eq.theta + t * eta + ab[0] * c1 + ab[1] * c2
            r = np.array([mesh.w @ np.sin(th), mesh.w @ (1 - np.cos(th)) - eps])
            jac = np.array([[mesh.w @ (np.cos(th) * c1), mesh.w @ (np.cos(th) * c2)],
                            [mesh.w @ (np.sin(th) * c1), mesh.w @ (np.sin(th) * c2)]])
            ab -= np.linalg.solve(jac, r)
        dth = mesh.derivative(eq.theta - kb.integral(mesh.s)) + t * deta + ab[0] * mesh.derivative(c1) \
            + ab[1] * mesh.derivative(c2)
        # theta' - kbar = (theta - K)' + perturbation': smooth, so the quadrature is spectral
        return 0.5 * float(mesh.w @ (dth * dth))

    e0 = energy_on_manifold(0.0)
    assert e0 == pytest.approx(eq.energy, rel=1e-10)
    for t in (1e-3, 2e-3):
        second = (energy_on_manifold(t) + energy_on_manifold(-t) - 2 * e0) / t**2
        assert second == pytest.approx(st.lambda_min, rel=1e-4)
