"""Branch following, threshold location and the nonlinear analyse() (sim.continuation).

References: closed forms of the shallow theory (single-mode spectra and the centred top-hat
at f_1), sim.shallow at eps -> 0, independent bisections (on stability for a branch point,
on existence for a fold), and the exact elastica for eps continuation.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.optimize import brentq

from sim import elastica as el
from labctl import modes
from labctl import profiles as P
from sim import shallow
from sim.continuation import Continuation, analyse, find_critical_point, follow, nonlinear_threshold
from sim.elastica_stability import stability
from labctl.profiles import get_profile
from sim.theory_result import Transition


def rel(a, b):
    return abs(a - b) / abs(b)


# -- shallow closed forms (eps -> 0) --------------------------------------------------------


def kappa_ptp(bc, i):
    s = np.linspace(-0.5, 0.5, 400001)
    k = modes.mode_table(bc, i + 1).kappa(s)[i]
    return float(k.max() - k.min())


def single_mode_branch_point(bc):
    """p = mode-0 curvature: only mode 0 is excited, so the arch is lost at f_1 with
    eps = c_0^2, c_0 = a_0 alpha f_0 / (f_0 - f_1): alpha_c / sqrt(eps) = ptp(kappa_0)(f_1 - f_0)/f_0."""
    f = modes.mode_table(bc, 2).f
    return kappa_ptp(bc, 0) * (f[1] - f[0]) / f[0]


def single_mode_flattening(bc):
    """p = mode-1 curvature: mode 0 flattens at f_0 when c_1^2 = eps."""
    f = modes.mode_table(bc, 2).f
    return kappa_ptp(bc, 1) * (f[1] - f[0]) / f[1]


def centred_top_hat_at_f1(width):
    """Shallow symmetric solution of theta'' + f_1 theta = kbar' for a centred top-hat
    (theta odd, v = 0, theta' jumps by -/+ alpha at s = +/- width/2)."""
    k = math.sqrt(modes.mode_table("clamped", 2).f[1])
    c = width / 2
    A, B = np.linalg.solve([[math.sin(k * c), -math.sin(k * (0.5 - c))],
                            [k * math.cos(k * c), k * math.cos(k * (0.5 - c))]], [0.0, 1.0])
    th2 = lambda s: (A * math.sin(k * s)) ** 2 if s < c else (B * math.sin(k * (0.5 - s))) ** 2
    eps_per_alpha2 = quad(th2, 0, c, epsabs=1e-15, epsrel=1e-13)[0] + quad(th2, c, 0.5, epsabs=1e-15, epsrel=1e-13)[0]
    return 1.0 / math.sqrt(eps_per_alpha2)


def test_physics_md_reference_values():
    """The figures of PHYSICS.md section 3 that carry enough digits to be checked."""
    f = modes.mode_table("clamped", 2).f
    assert f[0] == pytest.approx(39.478, abs=5e-4) and f[1] == pytest.approx(80.763, abs=5e-4)
    mode0 = analyse(get_profile("mode0"), "clamped", 1e-4)
    assert mode0.threshold.alpha_per_sqrt_eps == pytest.approx(26.28, abs=0.005)
    assert mode0.threshold.transition is Transition.ASYMMETRIC_SNAP
    hat = analyse(P.top_hat(0.7), "clamped", 0.012)
    assert hat.threshold.alpha == pytest.approx(2.36, abs=0.005)  # "alpha = 2.36/L at eps = 1.2%"


@pytest.mark.parametrize("name,reference,transition,f_index", [
    ("mode0", lambda: single_mode_branch_point("clamped"), Transition.ASYMMETRIC_SNAP, 1),
    ("rect0.7", lambda: centred_top_hat_at_f1(0.7), Transition.ASYMMETRIC_SNAP, 1),
    ("mode1", lambda: single_mode_flattening("clamped"), Transition.CONTINUOUS, 0),
])
def test_reference_profiles_agree_with_shallow_closed_forms(name, reference, transition, f_index):
    profile = P.top_hat(0.7) if name == "rect0.7" else get_profile(name)
    res = analyse(profile, "clamped", 1e-4)
    f = modes.mode_table("clamped", 2).f
    assert res.method == "nonlinear"
    assert res.threshold.transition is transition
    assert rel(res.threshold.alpha_per_sqrt_eps, reference()) < 1e-4
    assert rel(res.threshold.f, f[f_index]) < 2e-4


CASES_VS_SHALLOW = [
    ("clamped", "mode0"), ("clamped", "rect0.7"), ("clamped", "mode1"), ("clamped", "max-energy"),
    ("clamped", "min-threshold"), ("clamped", "symmetric"), ("clamped", "binary-mode0"),
    ("pinned", "mode0"), ("pinned", "rect0.7"), ("mixed", "rect0.7"), ("mixed", "max-energy"),
]


def _profile(bc, name):
    return P.top_hat(0.7) if name == "rect0.7" else get_profile(name, bc=bc)


@pytest.mark.parametrize("bc,name", CASES_VS_SHALLOW)
def test_agrees_with_shallow_theory_at_small_eps(bc, name):
    """The three PHYSICS.md reference profiles at eps = 1e-4, thresholds to 1e-4 (their
    nonlinear corrections are O(eps) with coefficients 0.05-0.91). The other profiles, whose
    coefficients reach ~1.1 for the threshold and ~1.6 for the passive ratio, and the energy
    release and passive ratio of all, are compared at eps = 1e-5, also to 1e-4; the force of
    the state after the snap (which can be near 0) to 1e-4 of f_0."""
    profile = _profile(bc, name)
    eps = 1e-4 if bc == "clamped" and name in ("mode0", "rect0.7", "mode1") else 1e-5
    sh = shallow.analyse(profile, bc, eps)
    nl = analyse(profile, bc, eps)
    assert nl.threshold.transition is sh.threshold.transition
    assert nl.extras["mechanism"] == sh.extras["mechanism"]
    assert nl.extras["opposes"] == sh.extras["opposes"]
    assert rel(nl.threshold.alpha_per_sqrt_eps, sh.threshold.alpha_per_sqrt_eps) < 1e-4
    nl5 = nl if eps == 1e-5 else analyse(profile, bc, 1e-5)
    assert rel(nl5.passive_ratio, sh.passive_ratio) < 1e-4
    if sh.threshold.transition is Transition.CONTINUOUS:
        assert nl5.energy_release_per_alpha2 == 0.0
    else:
        assert rel(nl5.energy_release_per_alpha2, sh.energy_release_per_alpha2) < 1e-4
        f0 = modes.mode_table(bc, 1).f[0]
        assert abs(nl5.extras["f_after_snap"] - sh.extras["f_after_snap"]) < 1e-4 * f0


def test_nonlinear_correction_is_first_order_in_eps():
    shallow_value = single_mode_branch_point("clamped")
    d = [(analyse(get_profile("mode0"), "clamped", e).threshold.alpha_per_sqrt_eps / shallow_value - 1) / e
         for e in (1e-4, 1e-5)]
    assert d[0] == pytest.approx(d[1], rel=1e-2)
    assert 0.5 < d[0] < 1.5


def test_energy_release_and_passive_ratio_closed_forms():
    # single mode 0: E = eps f^2 / f_0 on both branches, the down state at f = 2 f_0 - f_1:
    # released energy 4 eps (f_1 - f_0); passive ratio (f_0 / (f_1 - f_0))^2. Mode 1: ratio
    # (f_1 / (f_1 - f_0))^2, nothing released.
    f0, f1 = modes.mode_table("clamped", 2).f[:2]
    r0 = analyse(get_profile("mode0"), "clamped", 1e-5)
    assert rel(r0.energy_release_per_eps, 4 * (f1 - f0)) < 1e-4
    assert rel(r0.extras["f_after_snap"], 2 * f0 - f1) < 1e-3
    assert rel(r0.passive_ratio, (f0 / (f1 - f0)) ** 2) < 1e-4
    r1 = analyse(get_profile("mode1"), "clamped", 1e-5)
    assert r1.energy_release_per_alpha2 == 0.0
    assert rel(r1.passive_ratio, (f1 / (f1 - f0)) ** 2) < 1e-4


# -- hard cases -----------------------------------------------------------------------------

#: centred top-hat width at which the clamp moment vanishes at the (branch-point) threshold,
#: eps = 1.2% (found by root finding on the width with this solver)
ZERO_CLAMP_MOMENT_WIDTH = 0.7003753951168672

HARD = [
    ("clamped", P.max_energy(), 0.15, "fold"),
    ("clamped", P.top_hat(0.7), 0.15, "branch-point"),
    ("clamped", P.top_hat(ZERO_CLAMP_MOMENT_WIDTH), 0.012, "branch-point"),
    ("clamped", P.top_hat(0.01), 0.012, "branch-point"),
    ("clamped", P.top_hat(0.01), 0.15, "fold"),
    ("pinned", get_profile("mode0", bc="pinned"), 0.05, "branch-point"),
    ("mixed", P.top_hat(0.7), 0.15, "fold"),
]


@pytest.fixture(scope="module")
def hard_results():
    return {i: nonlinear_threshold(prof, bc, eps, energy=False, passive=False)
            for i, (bc, prof, eps, _) in enumerate(HARD)}


@pytest.mark.parametrize("i", range(len(HARD)), ids=[f"{b}-{p.name}-{e}" for b, p, e, _ in HARD])
def test_threshold_approached_from_both_sides(hard_results, i):
    """1e-4 below the threshold the branch state exists and is stable; 1e-4 above there is
    no stable state on the branch (fold: nothing near; branch point: the symmetric state is
    unstable). Warm starts from the threshold state itself and from the last point before it."""
    bc, _, eps, kind = HARD[i]
    res = hard_results[i]
    assert res.critical.kind == kind
    kb = el.Kbar(res.profile, 0.0)
    a = res.alpha
    for guess in (res.up, res.critical.before.equilibrium):
        below = el.track(kb.with_alpha(a * (1 - 1e-4)), bc, eps, guess)
        assert below.status == "on-branch" and below.lambda_min > 0
        above = el.track(kb.with_alpha(a * (1 + 1e-4)), bc, eps, guess)
        if kind == "fold":
            assert above.status == "lost"
        else:
            assert above.status == "unstable" and above.lambda_min < 0
    assert abs(res.critical.state.lambda_min) < 1e-6 * abs(stability(el.equilibrium_basic(bc, eps)).lambda_min)


@pytest.mark.parametrize("i", [1, 4])
def test_threshold_is_mesh_converged(hard_results, i):
    """A coarser (12 nodes per element) and a finer (elements of 0.2) mesh agree with the
    default to 1e-8: the spectral error is far below the location tolerance."""
    bc, prof, eps, _ = HARD[i]
    ref = hard_results[i]
    for spec in (el.MeshSpec(nodes_per_element=12), el.MeshSpec(max_element_length=0.2)):
        other = nonlinear_threshold(prof, bc, eps, mesh=spec, energy=False, passive=False)
        assert other.up.s.size != ref.up.s.size
        assert rel(ref.alpha, other.alpha) < 1e-8
        assert rel(ref.critical.state.f, other.critical.state.f) < 1e-8


def test_zero_clamp_moment_branch_point_matches_a_bisection_on_stability(hard_results):
    res = hard_results[2]
    assert abs(res.up.clamp_moment_left) < 1e-6 * abs(res.up.m).max()
    # independent location: natural-parameter solves and the sign of lambda_min, bisected
    kb = el.Kbar(res.profile, 0.0)
    state = {"eq": res.critical.before.equilibrium}

    def lam(alpha):
        eq = el.solve(kb.with_alpha(alpha), "clamped", 0.012, state["eq"])
        return stability(eq).lambda_min

    a = res.alpha
    root = brentq(lam, a * (1 - 1e-3), a * (1 + 1e-3), xtol=1e-12 * a)
    assert rel(res.alpha, root) < 1e-8


def test_fold_matches_a_bisection_on_existence(hard_results):
    res = hard_results[0]
    kb, eps = el.Kbar(res.profile, 0.0), 0.15
    lo, hi = res.alpha * (1 - 1e-3), res.alpha * (1 + 1e-3)
    guess = el.solve(kb.with_alpha(lo), "clamped", eps, res.critical.before.equilibrium)
    for _ in range(20):  # bracket 2e-3 * 2^-20 = 2e-9 relative
        mid = 0.5 * (lo + hi)
        tr = el.track(kb.with_alpha(mid), "clamped", eps, guess, check_stability=False)
        if tr.status == "lost":
            hi = mid
        else:
            lo, guess = mid, tr.equilibrium
    assert rel(res.alpha, 0.5 * (lo + hi)) < 1e-7


def test_alpha_steps_landing_exactly_on_a_fold():
    """Natural stepping in alpha whose grid contains the fold exactly: every step up to the
    fold converges (the fold state is marginal, lambda ~ 0), the next step up is lost, and
    stepping back down from the fold state recovers the stable branch."""
    eps = 0.012
    res = nonlinear_threshold(P.max_energy(), "clamped", eps, energy=False, passive=False)
    a_fold = res.alpha
    kb = el.Kbar(res.profile, 0.0)
    eq = el.equilibrium_basic("clamped", eps)
    for alpha in np.linspace(0.0, a_fold, 21)[1:]:
        tr = el.track(kb.with_alpha(alpha), "clamped", eps, eq, check_stability=False)
        assert tr.status == "on-branch"
        eq = tr.equilibrium
    assert eq.alpha == a_fold
    assert abs(stability(eq).lambda_min) < 1e-3
    assert el.track(kb.with_alpha(a_fold * (1 + 1e-3)), "clamped", eps, eq).status == "lost"
    back = el.track(kb.with_alpha(a_fold * (1 - 1e-3)), "clamped", eps, eq)
    assert back.status == "on-branch" and back.lambda_min > 0


def test_continuation_passes_through_a_fold():
    eps = 0.05
    res = nonlinear_threshold(P.max_energy(), "clamped", eps, energy=False, passive=False)
    start = el.solve(el.Kbar(res.profile, 0.0), "clamped", eps, el.equilibrium_basic("clamped", eps))
    cont = Continuation(start.system, start, "alpha", +1)
    path = [cont.current]
    while len(path) < 200 and (path[-1].tau > 0 or len(path) < 5 or path[-1].alpha > 0.8 * res.alpha):
        path.append(cont.step())
    alphas = np.array([p.alpha for p in path])
    turn = int(np.argmax(alphas))
    assert 0 < turn < len(path) - 1
    assert alphas.max() <= res.alpha * (1 + 1e-12)
    assert all(p.lambda_min > 0 for p in path[:turn]) and all(p.lambda_min < 0 for p in path[turn + 1:])
    # the states past the fold are equilibria (unstable ones)
    far = path[-1]
    again = el.solve(el.Kbar(res.profile, far.alpha), "clamped", eps, far.equilibrium)
    assert again.distance(far.equilibrium) < 1e-9 and again.iterations <= 2


def test_continuation_started_exactly_on_a_fold_goes_both_ways():
    eps = 0.012
    res = nonlinear_threshold(P.max_energy(), "clamped", eps, energy=False, passive=False)
    lams = []
    for direction in (+1, -1):
        cont = Continuation(res.up.system, res.up, "alpha", direction)
        for _ in range(3):
            st = cont.step()
        assert st.alpha < res.alpha
        lams.append(st.lambda_min)
    assert min(lams) < 0 < max(lams)


def test_eps_continuation_of_the_basic_branch_reaches_the_exact_elastica():
    from scipy.special import ellipe, ellipk

    start = el.equilibrium_basic("clamped", 0.012)
    eq, path = follow(start, "eps", 0.15)
    k = brentq(lambda k: 2 * (1 - ellipe(k * k) / ellipk(k * k)) - 0.15, 1e-6, 0.99, xtol=1e-16)
    K = ellipk(k * k)
    assert eq.eps == 0.15 and len(path) < 40
    assert rel(eq.f, 16 * K * K) < 1e-10 and rel(eq.centre_height, k / K) < 1e-10
    assert all(p.lambda_min > 0 for p in path)


def test_eps_threshold_at_fixed_alpha_is_the_alpha_threshold():
    """The threshold set in the (alpha, eps) plane is one curve: continuing the stimulated up
    state in eps (decreasing) at alpha_th(eps = 0.05) loses it at eps = 0.05. This is what
    makes the passive ratio eps_th / eps_fab = eps / eps_fab(alpha_th)."""
    eps_th = 0.05
    res = nonlinear_threshold(P.max_energy(), "clamped", eps_th, energy=False, passive=False)
    kb = el.Kbar(res.profile, res.alpha)
    # the up state at a larger eps, reached by continuation in eps from the threshold side
    up, _ = follow(el.solve(kb.with_alpha(0.0), "clamped", 0.08, el.equilibrium_basic("clamped", 0.08)),
                   "alpha", res.alpha)
    assert up.centre_height > 0 and stability(up).stable
    cont = Continuation(up.system, up, "eps", -1)
    crit = find_critical_point(cont, p_limit=0.01)
    assert crit.kind == "fold"
    assert rel(crit.state.eps, eps_th) < 1e-7


# -- analyse(): conventions and output --------------------------------------------------------


def test_result_json_has_the_shallow_shape():
    nl = analyse(P.top_hat(0.7), "clamped", 0.012).to_json()
    sh = shallow.analyse(P.top_hat(0.7), "clamped", 0.012).to_json()
    for key in ("bc", "eps", "method", "profile", "threshold", "energy_release", "passive", "mechanism", "opposes",
                "f_after_snap", "eps_fab_per_alpha2"):
        assert key in nl and key in sh
    assert set(nl["threshold"]) == set(sh["threshold"])
    assert nl["method"] == "nonlinear" and nl["threshold"]["transition"] == "asymmetric-snap"
    assert nl["threshold"]["alpha"] > 0 and nl["mechanism"] == "branch-point"


def test_supporting_profile_is_turned_to_oppose_the_up_state():
    # mode0 of the library opposes the up arch; its negative supports it and is reversed
    p = get_profile("mode0")
    a = analyse(p, "clamped", 0.012)
    b = analyse(p.scaled(-1.0, name="-mode0"), "clamped", 0.012)
    assert a.extras["opposes"] == "up" and b.extras["opposes"] == "down"
    assert b.threshold.alpha == pytest.approx(a.threshold.alpha, rel=1e-10)
    assert b.energy_release_per_alpha2 == pytest.approx(a.energy_release_per_alpha2, rel=1e-9)


def test_mirrored_profile_has_the_same_threshold():
    p = P.min_threshold()
    a, b = analyse(p, "clamped", 0.05), analyse(p.mirrored(), "clamped", 0.05)
    assert b.threshold.alpha == pytest.approx(a.threshold.alpha, rel=1e-9)
    assert b.threshold.f == pytest.approx(a.threshold.f, rel=1e-9)


def test_profile_that_deforms_nothing_has_no_threshold():
    res = analyse(P.from_steps([-0.5, 0.5], [1.0]), "clamped", 0.012)
    assert res.threshold is None
    out = res.to_json()
    assert out["threshold"]["transition"] == "none" and out["threshold"]["alpha"] is None


def test_sampled_profile_with_kinks_inside_elements():
    """Kinks of a sampled (piecewise-linear) profile that are not element edges are still
    integrated exactly in K; the remaining in-element error, measured against the same profile
    with every kink on an element edge, is 5e-6 for 11 stations (2.5e-8 for 101)."""
    s = np.linspace(-0.5, 0.5, 11)
    smooth = get_profile("mode0")
    sampled = P.from_samples(s, smooth(s))
    inside = nonlinear_threshold(sampled, "clamped", 0.012, energy=False, passive=False, mesh=el.MeshSpec(max_kinks=0))
    edges = nonlinear_threshold(sampled, "clamped", 0.012, energy=False, passive=False, mesh=el.MeshSpec(max_kinks=16))
    assert set(np.round(s[1:-1], 12)) <= set(np.round(edges.up.s, 12))
    assert not set(np.round(s[1:-1], 12)) <= set(np.round(inside.up.s, 12))
    assert rel(inside.alpha, edges.alpha) < 1e-5
    # the sampling itself (h = 0.1) moves the threshold by O(h^2)
    assert 1e-3 < rel(edges.alpha,
                      nonlinear_threshold(smooth, "clamped", 0.012, energy=False, passive=False).alpha) < 5e-2


def test_bad_eps_in_analyse():
    with pytest.raises(ValueError, match="eps"):
        analyse(P.top_hat(0.7), "clamped", 1.5)
    with pytest.raises(ValueError, match="boundary condition"):
        analyse(P.top_hat(0.7), "hinged", 0.01)


@pytest.mark.parametrize("bc", ["pinned", "mixed"])
def test_a_constant_profile_has_a_threshold_where_the_ends_feel_it(bc):
    """kbar = alpha everywhere (the top hat of width 1) does nothing to a clamped arch but
    snaps a pinned or mixed one: the elastica's threshold agrees with the shallow theory's at
    small eps (to 3 eps relative: the shallow theory's own error is O(eps)), and for pinned
    ends with the shallow theory's 4 pi sqrt(eps), to 1e-6."""
    eps = 1e-4
    prof = get_profile("rect", width=1.0)
    res = nonlinear_threshold(prof, bc, eps, energy=False, passive=False)
    ref = shallow.analyse(prof, bc, eps).threshold.alpha
    assert res.critical is not None and res.alpha == pytest.approx(ref, rel=3 * eps)
    if bc == "pinned":
        assert ref / math.sqrt(eps) == pytest.approx(4 * math.pi, rel=1e-6)
    assert nonlinear_threshold(prof, "clamped", eps, energy=False, passive=False).critical is None
