"""Discrete-rod statics and dynamics (sim.rod_grid, sim.rod_statics, sim.rod, sim.rod_units).

References: the exact Euler elastica (PHYSICS.md section 4, recomputed here from the elliptic
integrals), the exact shallow-theory threshold of the top-hat (mode sum, PHYSICS.md
section 3), the discrete energy identity of the time stepper, and the rod's own static
equilibria and thresholds for the snap tests (both branches, both sides of threshold).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk

from labctl.bc import BC
from labctl.modes import curvature_profile
from labctl.profiles import symmetric_snap, top_hat
from sim.rod import DT_MAX, Rod
from sim.rod_grid import RodGrid, antisymmetric_imperfection
from sim.rod_statics import buckled, rod_threshold, solve_static, stability
from sim.rod_units import Damping, StripMaterial
from sim.theory_result import Transition

EPS = 0.012
IMPERFECTION = 1e-5


def exact_elastica(eps: float) -> tuple[float, float]:
    """(k, K(k)) of the unstimulated elastica: eps = 2 (1 - E/K)."""
    m = brentq(lambda m: 2.0 * (1.0 - ellipe(m) / ellipk(m)) - eps, 1e-12, 0.99, xtol=1e-16)
    return math.sqrt(m), float(ellipk(m))


def smooth_ramp(rod: Rod, kbar_of, duration: float, chunks: int, record: list) -> None:
    """Ramp kbar_of(lam) with lam = smoothstep(t / duration), piecewise-linear per chunk."""
    for i in range(1, chunks + 1):
        x = i / chunks
        rod.advance(duration / chunks, kbar=kbar_of(x * x * (3.0 - 2.0 * x)))
        record.append((rod.t, rod.centre_height, rod.kinetic_energy))


def hold(rod: Rod, until: float, record: list, sample: float = 0.05) -> None:
    while rod.t < until - 1e-12:
        rod.advance(sample)
        record.append((rod.t, rod.centre_height, rod.kinetic_energy))


# -- statics against exact references ------------------------------------------------------


@pytest.mark.parametrize("eps, f_table, h_table", [(0.012, 39.716898, 0.069476), (0.15, 42.713112, 0.234720)])
def test_unstimulated_clamped_arch_converges_to_exact_elastica(eps, f_table, h_table):
    k, K = exact_elastica(eps)
    f_exact, h_exact = 16.0 * K * K, k / K
    assert f_exact == pytest.approx(f_table, abs=1e-6) and h_exact == pytest.approx(h_table, abs=1e-6)
    errors = {}
    for n in (100, 200):
        grid = RodGrid(n, BC.CLAMPED)
        st = buckled(grid, eps)
        assert abs(st.v) < 1e-10
        assert np.max(np.abs(grid.end_gap(st.theta, eps))) < 1e-12
        errors[n] = ((st.f - f_exact) / f_exact, (grid.height_at(st.theta) - h_exact) / h_exact)
    # Stated discretisation error: below 4e-4 relative at N = 100 (0.033 / N^2).
    assert max(abs(e) for e in errors[100]) < 4e-4
    for i in (0, 1):
        order = math.log2(errors[100][i] / errors[200][i])
        assert 1.9 < order < 2.1
        richardson = (4.0 * errors[200][i] - errors[100][i]) / 3.0
        assert abs(richardson) < 2e-6


def test_pinned_arch_converges_to_exact_elastica():
    # The pinned arch is the middle half of the clamped one: f = 4 K^2, h = k / K.
    eps = 0.05
    k, K = exact_elastica(eps)
    errors = []
    for n in (100, 200):
        grid = RodGrid(n, BC.PINNED)
        st = buckled(grid, eps)
        errors.append((st.f / (4 * K * K) - 1.0, grid.height_at(st.theta) / (k / K) - 1.0))
        assert stability(grid, st.theta, st.f, st.v) > 0
    for i in (0, 1):
        assert abs(errors[0][i]) < 4e-4
        assert 1.9 < math.log2(errors[0][i] / errors[1][i]) < 2.1


def test_mixed_arch_is_asymmetric_with_the_clamped_pinned_buckling_force():
    # Shallow limit: f -> k^2 with tan k = k (k = 1.4303 pi).
    k_mixed = brentq(lambda k: math.tan(k) - k, 4.0, 4.6)
    grid = RodGrid(200, BC.MIXED)
    st = buckled(grid, 1e-6)
    assert st.f == pytest.approx(k_mixed**2, rel=2e-4)
    st = buckled(grid, EPS)
    x, y = grid.positions(st.theta, EPS)
    assert x[np.argmax(y)] > 0.02  # the peak leans towards the pinned (right) end
    assert st.theta[0] > 0 and abs(st.v) > 0.1  # the asymmetric arch needs a vertical end force
    # Moment-free right end: curvature next to the pin tends to 0 with h.
    kappa_last = [RodGrid(n, BC.MIXED).curvature(buckled(RodGrid(n, BC.MIXED), EPS).theta, np.zeros(n + 1))[-2]
                  for n in (100, 200)]
    assert abs(kappa_last[1]) < 0.6 * abs(kappa_last[0])


def test_uniform_kbar_bends_pinned_ends_but_not_clamped_ones():
    for bc, moves in ((BC.CLAMPED, False), (BC.PINNED, True), (BC.MIXED, True)):
        grid = RodGrid(80, bc)
        flat = buckled(grid, EPS)
        # Uniform kbar of the up arch's own sign (it supports the arch, no snap).
        bent = solve_static(grid, np.full(81, -0.5), EPS, flat.theta, flat.f, flat.v)
        change = np.max(np.abs(bent.theta - flat.theta))
        if moves:
            assert change > 1e-3
        else:
            assert change < 1e-12 and bent.f == pytest.approx(flat.f, rel=1e-12)


def test_rod_threshold_matches_exact_shallow_theory_at_small_eps():
    # Shallow top-hat(0.7) threshold: the branch point at f_1 (tan(k/2) = k/2), with
    # g(f_1)^2 = sum_m 4 sin^2(0.35 k_m) / (f_1 - k_m^2)^2 over the symmetric modes k_m = 2 pi m.
    k1 = brentq(lambda k: math.tan(k / 2) - k / 2, 8.6, 9.4)
    km = 2 * math.pi * np.arange(1, 400001)
    shallow = 1.0 / math.sqrt(np.sum(4 * np.sin(0.35 * km) ** 2 / (k1**2 - km**2) ** 2))
    assert shallow == pytest.approx(21.5138, abs=1e-4)
    eps = 1e-4
    values = []
    for n in (60, 120):
        grid = RodGrid(n, BC.CLAMPED)
        th = rod_threshold(grid, grid.node_kbar(top_hat(0.7)), eps)
        assert th.transition is Transition.ASYMMETRIC_SNAP
        assert th.f == pytest.approx(k1**2, rel=10.0 / n**2)  # f_1, to O(h^2)
        values.append(th.alpha / math.sqrt(eps))
    assert abs(values[1] / shallow - 1) < 5.0 / 120**2
    richardson = (4 * values[1] - values[0]) / 3
    # Nonlinear corrections at eps = 1e-4 are ~5e-6 relative.
    assert abs(richardson / shallow - 1) < 2e-5


# -- preferred curvature sampling ---------------------------------------------------------


def test_node_kbar_takes_exact_cell_means_across_jumps():
    grid = RodGrid(10, BC.CLAMPED)
    # Jumps at -0.27 (inside node 2's cell [-0.35, -0.25]) and +0.33 (node 8's cell [0.25, 0.35]).
    prof = top_hat(0.6, offset=0.03)
    kb = grid.node_kbar(prof)
    assert kb[2] == pytest.approx(0.2, abs=1e-14)
    assert kb[8] == pytest.approx(0.8, abs=1e-14)
    assert np.all(kb[3:8] == pytest.approx(1.0, abs=1e-14)) and kb[0] == 0 and kb[-1] == 0
    # Per-segment arrays are piecewise constant; node arrays pass through; bad shapes fail.
    seg = np.arange(10.0)
    assert grid.node_kbar(seg)[1:-1] == pytest.approx(seg[:-1] + 0.5)
    with pytest.raises(ValueError, match=r"shape \(11,\).*got \(7,\)"):
        grid.node_kbar(np.zeros(7))
    with pytest.raises(ValueError, match="not finite"):
        grid.node_kbar(np.array([0.0] * 10 + [np.nan]))


# -- dynamics ------------------------------------------------------------------------------


def perturbed_rod(damping: Damping | None = None, **kwargs) -> Rod:
    """The up arch at rest, kicked by a stepped kbar (a non-equilibrium start)."""
    rod = Rod.buckled(BC.CLAMPED, EPS, 60, damping=damping, **kwargs)
    rod.set_kbar(top_hat(0.7).scaled(1.5))
    return rod


def test_energy_is_conserved_without_damping_and_decreases_monotonically_with_it():
    # The scheme's discrete energy identity: exact conservation with no damping, gamma = 1/2
    # and no velocity projection.
    rod = perturbed_rod(Damping(0.0, 0.0), unresolved_decay_rate=0.0, project_velocities=False)
    e0 = rod.energy
    energies, kinetic = [], []
    for _ in range(600):
        rod.step()
        energies.append(rod.energy)
        kinetic.append(rod.kinetic_energy)
    assert np.max(np.abs(np.array(energies) - e0)) < 1e-11 * e0
    assert max(kinetic) > 0.05 * e0  # it did move: energy went back and forth into motion
    # The velocity projection only ever removes kinetic energy, and nothing else does here.
    rod = perturbed_rod(Damping(0.0, 0.0), unresolved_decay_rate=0.0)
    energies = [rod.energy]
    for _ in range(600):
        rod.step()
        energies.append(rod.energy)
    assert np.all(np.diff(energies) <= 1e-14 * e0)
    assert e0 - energies[-1] == pytest.approx(rod.projected_energy, rel=1e-8)
    assert 0 < rod.projected_energy < 0.02 * e0

    rod = perturbed_rod()
    e0 = rod.energy
    energies = [e0]
    for _ in range(1500):
        rod.step()
        energies.append(rod.energy)
    assert np.all(np.diff(energies) <= 1e-14 * e0)
    static = solve_static(rod.grid, rod.kbar_nodes, EPS, rod.theta, rod.f, rod.v)
    e_static = rod.grid.bending_energy(static.theta, rod.kbar_nodes)
    # 3 T_b with zeta = 0.05 removes most of the excess energy.
    assert energies[-1] - e_static < 0.2 * (e0 - e_static)


def test_drag_damps_every_mode_at_half_the_drag_coefficient():
    # Mass-proportional damping: mode energies decay as exp(-drag t). A smooth kbar step
    # excites resolved modes only; the trapezoidal rule (r = 0) adds no numerical damping.
    rod = Rod.buckled(BC.CLAMPED, EPS, 60, damping=Damping(drag=0.8, viscosity=0.0), dt=1e-3,
                      unresolved_decay_rate=0.0, imperfection=0.0)
    rod.set_kbar(curvature_profile(BC.CLAMPED, 2).scaled(0.05))
    static = solve_static(rod.grid, rod.kbar_nodes, EPS, rod.theta, rod.f, rod.v)
    e_static = rod.grid.bending_energy(static.theta, rod.kbar_nodes)
    excess = []
    for _ in range(300):
        rod.advance(0.01)
        excess.append(rod.energy - e_static)
    slope = np.polyfit(0.01 * np.arange(1, 301), np.log(excess), 1)[0]
    assert slope == pytest.approx(-0.8, rel=0.01)


def test_relax_finds_the_static_equilibrium_and_polish_makes_it_exact():
    rod = perturbed_rod()
    result = rod.relax(tol=1e-6, polish=False)
    assert result.settled and not result.polished
    static = solve_static(rod.grid, rod.kbar_nodes, EPS, rod.theta, rod.f, rod.v)
    assert np.max(np.abs(rod.theta - static.theta)) < 1e-5
    assert rod.f == pytest.approx(static.f, rel=1e-4)
    rod.relax(tol=1e-6, polish=True)
    assert np.max(np.abs(rod.theta - static.theta)) < 1e-11
    assert rod.end_forces().f_left == pytest.approx(static.f, rel=1e-10)
    assert rod.kinetic_energy == 0.0 and rod.is_settled(1e-12)


def test_inextensible_to_round_off_through_a_snap():
    rod = Rod.buckled(BC.CLAMPED, EPS, 100, imperfection=IMPERFECTION)
    rod.set_kbar(top_hat(0.7).scaled(2.6))
    rod.advance(1.0)
    assert rod.centre_height < 0  # it snapped
    x, y = rod.positions()
    lengths = np.hypot(np.diff(x), np.diff(y))
    assert np.max(np.abs(lengths - rod.grid.h)) < 1e-15
    assert np.max(np.abs(rod.end_gap)) < 1e-11
    assert x[0] == -0.5 * (1 - EPS) and y[0] == 0.0


def test_largest_allowed_step_is_stable_and_lands_on_the_right_equilibrium():
    with pytest.raises(ValueError, match="dt must be in"):
        Rod.buckled(BC.CLAMPED, EPS, 40, dt=1.01 * DT_MAX)
    rod = Rod.buckled(BC.CLAMPED, EPS, 100, dt=DT_MAX, imperfection=IMPERFECTION)
    rod.set_kbar(top_hat(0.7).scaled(2.6))
    e0 = rod.energy
    energies = []
    for _ in range(500):  # 10 T_b
        rod.step()
        energies.append(rod.energy)
    assert np.all(np.diff(energies) <= 1e-14 * e0) and energies[0] <= e0
    assert rod.is_settled(1e-4) and rod.centre_height < 0
    down = buckled(rod.grid, EPS, rod.kbar_nodes, direction=-1)
    assert np.max(np.abs(rod.theta - down.theta)) < 1e-4


def test_time_stepping_is_second_order():
    def history(dt):
        rod = Rod.buckled(BC.CLAMPED, EPS, 50, dt=dt, imperfection=IMPERFECTION)
        rod.set_kbar(top_hat(0.7).scaled(2.6))
        out = []
        for _ in range(15):
            rod.advance(0.02)
            out.append(rod.centre_height)
        return np.array(out)

    ref = history(2.5e-4)
    err = [np.max(np.abs(history(dt) - ref)) for dt in (4e-3, 2e-3)]
    assert 3.0 < err[0] / err[1] < 5.0
    assert err[1] < 5e-4


# -- the snap -------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def continuation():
    """Thresholds of the nonlinear continuation solver (sim.continuation), eps = 1.2%."""
    from sim.continuation import analyse

    profiles = {"top-hat": top_hat(0.7), "symmetric": symmetric_snap(), "mode1": curvature_profile(BC.CLAMPED, 1)}
    return {name: analyse(p, BC.CLAMPED, EPS, tol=1e-8).threshold for name, p in profiles.items()}


def test_rod_thresholds_converge_to_the_continuation_thresholds(continuation):
    cases = (("top-hat", top_hat(0.7), 1.0, Transition.ASYMMETRIC_SNAP),
             # the continuation solver reports +p as opposing the down state; from up it is -p
             ("symmetric", symmetric_snap(), -1.0, Transition.SYMMETRIC_SNAP))
    for name, profile, sign, transition in cases:
        ref = continuation[name]
        assert ref.transition is transition
        errors = []
        for n in (60, 120):  # the profiles' jumps sit on nodes for both
            grid = RodGrid(n, BC.CLAMPED)
            th = rod_threshold(grid, sign * grid.node_kbar(profile), EPS)
            assert th.transition is transition
            errors.append(th.alpha / ref.alpha - 1.0)
            # Stated: below 5 / N^2 relative (4.8e-4 at N = 100 for the top-hat).
            assert abs(errors[-1]) < 5.0 / n**2
        assert 3.5 < errors[0] / errors[1] < 4.5  # second order
        assert abs((4 * errors[1] - errors[0]) / 3) < 1e-6


@pytest.fixture(scope="module")
def tophat_continuation():
    """The continuation solver's top-hat-0.7 thresholds at the compressions of the cases below."""
    from sim.continuation import analyse

    return {eps: analyse(top_hat(0.7), BC.CLAMPED, eps, tol=1e-8).threshold for eps in (0.03, 0.05, 0.08)}


# (eps, N) where the branch point once fell so that the critical point was corrected right at
# the singular point of the corrector (StaticConvergenceError); N = 100 is the default.
@pytest.mark.parametrize("eps, n", [(0.03, 70), (0.03, 120), (0.05, 50), (0.05, 80), (0.05, 90),
                                    (0.08, 40), (0.08, 50), (0.08, 90), (0.08, 100)])
def test_rod_threshold_is_found_wherever_the_branch_point_falls(tophat_continuation, eps, n):
    ref = tophat_continuation[eps]
    grid = RodGrid(n, BC.CLAMPED)
    th = rod_threshold(grid, grid.node_kbar(top_hat(0.7)), eps)
    assert th.transition is Transition.ASYMMETRIC_SNAP
    # The rod's stated discretisation error (docs/rod.md): below 5 / N^2 relative with the
    # top-hat's jumps on nodes (N a multiple of 20), below 16 / N^2 with them on segment midpoints.
    on_nodes = round(0.15 * n, 9) == round(0.15 * n)
    bound = (5.0 if on_nodes else 16.0) / n**2
    err = th.alpha / ref.alpha - 1.0
    assert -bound < err < 0.0
    # the located point is an equilibrium of the rod at that alpha, and marginally stable
    # (the constrained Hessian's smallest eigenvalue is ~40 at the start of the branch)
    state = solve_static(grid, th.alpha * grid.node_kbar(top_hat(0.7)), eps, th.theta, th.f, th.v)
    assert np.max(np.abs(state.theta - th.theta)) < 1e-6 * np.max(np.abs(th.theta))
    assert abs(stability(grid, state.theta, state.f, state.v)) < 1e-4


def test_rod_static_shapes_converge_to_the_continuation_equilibrium(continuation):
    from sim.elastica import Kbar, solve

    alpha = 0.5 * continuation["top-hat"].alpha
    eq = None
    for frac in np.linspace(0.1, 1.0, 10):  # continue from the unstimulated up state
        eq = solve(Kbar(top_hat(0.7), frac * alpha), BC.CLAMPED, EPS, guess=eq)
    assert eq.centre_height > 0
    f_err, h_err = [], []
    for n in (100, 200):
        grid = RodGrid(n, BC.CLAMPED)
        st = buckled(grid, EPS, alpha * grid.node_kbar(top_hat(0.7)))
        f_err.append(st.f / eq.f - 1.0)
        h_err.append(grid.height_at(st.theta) / eq.centre_height - 1.0)
    for err in (f_err, h_err):
        assert abs(err[0]) < 4e-4 and 3.5 < err[0] / err[1] < 4.5
        assert abs((4 * err[1] - err[0]) / 3) < 2e-6
    # A rod built from the continuum equilibrium starts at rest in its own equilibrium.
    rod = Rod.from_equilibrium(eq, 100, imperfection=0.0)
    assert rod.centre_height == pytest.approx(eq.centre_height, rel=4e-4)
    assert rod.f == pytest.approx(eq.f, rel=4e-4)
    rod.advance(0.5)
    assert rod.kinetic_energy < 1e-20
    raw = Rod.from_equilibrium(eq, 100, equilibrate=False, imperfection=0.0)
    assert np.max(np.abs(raw.theta - rod.theta)) < 1e-4


@pytest.mark.parametrize("bc", [BC.CLAMPED, BC.PINNED, BC.MIXED])
def test_all_three_end_conditions_converge_to_the_continuation_equilibrium(bc):
    from sim.elastica import Kbar, solve

    eps, alpha, profile = 0.03, 0.8, top_hat(0.5, offset=0.1)  # off-centre: no symmetry
    eq = None
    for frac in np.linspace(0.2, 1.0, 5):
        eq = solve(Kbar(profile, frac * alpha), bc, eps, guess=eq)
    errors = {"f": [], "h": [], "v": []}
    for n in (60, 120):
        grid = RodGrid(n, bc)
        st = buckled(grid, eps, alpha * grid.node_kbar(profile))
        errors["f"].append(st.f / eq.f - 1.0)
        errors["h"].append(grid.height_at(st.theta) / eq.centre_height - 1.0)
        if bc is BC.PINNED:
            assert abs(st.v) < 1e-10 and abs(eq.v) < 1e-10  # moment balance about a pin
        else:
            errors["v"].append(st.v / eq.v - 1.0)
    for err in errors.values():
        if err:
            assert abs(err[0]) < 5.0 / 60**2 and 3.5 < err[0] / err[1] < 4.5
            assert abs((4 * err[1] - err[0]) / 3) < 2e-6


@pytest.mark.parametrize("bc", [BC.CLAMPED, BC.PINNED, BC.MIXED])
def test_dynamics_relax_onto_the_static_equilibrium_for_every_end_condition(bc):
    rod = Rod.buckled(bc, EPS, 40)
    rod.set_kbar(top_hat(0.5, offset=0.1).scaled(0.8))
    result = rod.relax(tol=1e-7, polish=False)
    assert result.settled
    static = solve_static(rod.grid, rod.kbar_nodes, EPS, rod.theta, rod.f, rod.v)
    assert np.max(np.abs(rod.theta - static.theta)) < 1e-6
    assert rod.f == pytest.approx(static.f, rel=1e-6)
    moment = rod.curvature - rod.kbar_nodes
    scale = np.max(np.abs(moment))
    # A pin carries no moment (the interior moments extrapolate to ~0 at it); a clamp does.
    for end, step, clamped in ((0, 1, bc.left_clamped), (-1, -1, bc.right_clamped)):
        if clamped:
            assert abs(moment[end]) > 0.2 * scale
        else:
            assert abs(2 * moment[end + step] - moment[end + 2 * step]) < 0.01 * scale


def test_imperfection_lowers_a_branch_point_threshold_slightly():
    # It turns the branch point into a fold, lower by ~ delta^(2/3).
    grid = RodGrid(60, BC.CLAMPED)
    p = grid.node_kbar(top_hat(0.7))
    perfect = rod_threshold(grid, p, EPS)
    imperfect = rod_threshold(grid, p, EPS, base_nodes=IMPERFECTION * grid.node_kbar(antisymmetric_imperfection))
    assert imperfect.transition is Transition.SYMMETRIC_SNAP
    assert -1e-3 < imperfect.alpha / perfect.alpha - 1 < -1e-4


def snap_run(profile, alpha: float, n: int = 100) -> tuple[Rod, np.ndarray]:
    """Smooth ramp of kbar = alpha p over 5 T_b from the up arch, then hold until settled."""
    rod = Rod.buckled(BC.CLAMPED, EPS, n, imperfection=IMPERFECTION)
    record: list = [(rod.t, rod.centre_height, rod.kinetic_energy)]
    smooth_ramp(rod, lambda lam: profile.scaled(alpha * lam), 5.0, 100, record)
    while rod.t < 30.0:
        hold(rod, rod.t + 0.5, record)
        if rod.is_settled(1e-5):
            break
    return rod, np.array(record)


def check_settled_on_branch(rod: Rod, direction: int) -> None:
    assert rod.is_settled(1e-5)
    static = buckled(rod.grid, EPS, rod.kbar_nodes, direction)
    assert np.max(np.abs(rod.theta - static.theta)) < 1e-4
    assert stability(rod.grid, static.theta, static.f, static.v) > 0


@pytest.mark.parametrize("factor, snaps", [(0.99, False), (1.01, True)])
def test_tophat_arch_snaps_only_above_the_continuation_threshold(continuation, factor, snaps):
    rod, record = snap_run(top_hat(0.7), factor * continuation["top-hat"].alpha)
    h0 = record[0, 1]
    if snaps:
        assert rod.centre_height < -0.9 * h0  # up -> down
        check_settled_on_branch(rod, -1)
        assert record[:, 2].max() > 1e-3  # the snap is a burst of kinetic energy
    else:
        assert rod.centre_height > 0.8 * h0 and np.all(record[:, 1] > 0.8 * h0)
        check_settled_on_branch(rod, +1)
        assert record[:, 2].max() < 1e-4


@pytest.mark.parametrize("factor, snaps", [(0.99, False), (1.01, True)])
def test_symmetric_profile_snaps_through_a_fold_only_above_threshold(continuation, factor, snaps):
    rod, record = snap_run(symmetric_snap().scaled(-1.0), factor * continuation["symmetric"].alpha)
    h0 = record[0, 1]
    if snaps:
        assert rod.centre_height < -0.5 * h0
        check_settled_on_branch(rod, -1)
    else:
        assert np.all(record[:, 1] > 0.5 * h0)
        check_settled_on_branch(rod, +1)


def test_mode1_profile_moves_the_arch_over_continuously(continuation):
    ref = continuation["mode1"]
    assert ref.transition is Transition.CONTINUOUS
    coarse = RodGrid(100, BC.CLAMPED)
    th = rod_threshold(coarse, coarse.node_kbar(curvature_profile(BC.CLAMPED, 1)), EPS)
    assert th.transition is Transition.CONTINUOUS and th.alpha == pytest.approx(ref.alpha, rel=5e-4)

    grid = RodGrid(50, BC.CLAMPED)
    p1 = grid.node_kbar(curvature_profile(BC.CLAMPED, 1))
    p0 = grid.node_kbar(curvature_profile(BC.CLAMPED, 0))  # supports the up arch (kappa < 0 at s = 0)
    a1, bias = 1.3 * ref.alpha, 0.3 * ref.alpha

    def kbar_of(lam):  # mode-0 support fades from up to down while mode 1 rises and falls
        return a1 * math.sin(math.pi * lam) * p1 + bias * (1.0 - 2.0 * lam) * p0

    # The static branch along this programme is smooth and unique: follow it in lam.
    lams = np.linspace(0.0, 1.0, 41)
    static = buckled(grid, EPS, kbar_of(0.0))
    static_h = []
    for lam in lams:
        static = solve_static(grid, kbar_of(lam), EPS, static.theta, static.f, static.v)
        assert stability(grid, static.theta, static.f, static.v) > 0
        static_h.append(grid.height_at(static.theta))
    static_h = np.array(static_h)
    assert static_h[0] > 0.06 and static_h[-1] < -0.06
    assert np.max(np.abs(np.diff(static_h))) < 0.01  # no jump anywhere

    rod = Rod(buckled(grid, EPS, kbar_of(0.0)).theta, BC.CLAMPED, EPS, kbar=kbar_of(0.0))
    lag = []
    for i, lam in enumerate(lams[1:], start=1):
        rod.advance(0.5, kbar=kbar_of(lam))  # 20 T_b in all
        lag.append(abs(rod.centre_height - static_h[i]))
    # It tracks the equilibrium from up to down (lag < 5% of the height): no snap.
    assert max(lag) < 0.05 * static_h[0]
    assert rod.centre_height < -0.06


# -- construction and units -----------------------------------------------------------------


def test_from_shape_resamples_and_equilibrates():
    fine = RodGrid(400, BC.CLAMPED)
    st = buckled(fine, EPS)
    s_samples = np.concatenate([[-0.5], fine.s_segments, [0.5]])
    th_samples = np.concatenate([[0.0], st.theta, [0.0]])
    raw = Rod.from_shape(th_samples, BC.CLAMPED, EPS, s=s_samples, n_segments=100, imperfection=0.0)
    eq = Rod.from_shape(th_samples, BC.CLAMPED, EPS, s=s_samples, n_segments=100, equilibrate=True,
                        imperfection=0.0)
    coarse = buckled(RodGrid(100, BC.CLAMPED), EPS)
    assert np.max(np.abs(eq.theta - coarse.theta)) < 1e-12
    assert 1e-8 < np.max(np.abs(raw.theta - coarse.theta)) < 1e-4  # O(h^2) apart before
    assert np.max(np.abs(raw.end_gap)) < 1e-15  # projected onto the end constraints
    callable_rod = Rod.from_shape(lambda s: np.interp(s, s_samples, th_samples), BC.CLAMPED, EPS, n_segments=100,
                                  imperfection=0.0)
    assert np.max(np.abs(callable_rod.theta - raw.theta)) < 1e-15
    with pytest.raises(ValueError, match="incompatible with eps"):
        Rod(np.zeros(50), BC.CLAMPED, 0.2)
    with pytest.raises(ValueError, match="eps must be in"):
        Rod(np.zeros(50), BC.CLAMPED, 1.5)


def test_strip_material_bending_time_and_damping_ratios():
    strip = StripMaterial()
    b = 3e6 * 3.5e-3 * 0.6e-3**3 / 12
    rho_a = 1100 * 3.5e-3 * 0.6e-3
    assert strip.bending_stiffness_n_m2 == pytest.approx(1.89e-7, rel=1e-12)
    assert strip.bending_time_s == pytest.approx(0.040**2 * math.sqrt(rho_a / b), rel=1e-12)
    assert strip.bending_time_s == pytest.approx(0.1768, abs=1e-4)
    assert strip.to_model_time(strip.to_seconds(2.5)) == pytest.approx(2.5)
    assert strip.first_frequency_hz() == pytest.approx(20.14, abs=0.01)
    d = Damping.from_ratios(0.01, 0.04, BC.CLAMPED)
    assert d.ratio(4.730040744862704**2) == pytest.approx(0.05, rel=1e-12)
    with pytest.raises(ValueError, match="youngs_modulus_pa"):
        StripMaterial(youngs_modulus_pa=-1.0)
    with pytest.raises(ValueError, match="drag"):
        Damping(drag=float("nan"))


def test_bad_input_names_the_parameter_and_value():
    rod = Rod.buckled(BC.CLAMPED, EPS, 40)
    for kwargs, message in ((dict(dt=0.0), r"dt must be in \(0, 0.02\].*0.0"),
                            (dict(dt="fast"), "dt must be a number, got 'fast'"),
                            (dict(imperfection=float("inf")), "imperfection must be finite"),
                            (dict(unresolved_decay_rate=-1.0), "unresolved_decay_rate must be in")):
        with pytest.raises(ValueError, match=message):
            Rod(rod.theta, BC.CLAMPED, EPS, **kwargs)
    with pytest.raises(ValueError, match="duration must be a finite number >= 0, got -1.0"):
        rod.advance(-1.0)
    with pytest.raises(ValueError, match=r"kbar array must have shape \(41,\).*got \(12,\)"):
        rod.set_kbar(np.zeros(12))
    with pytest.raises(ValueError, match="unknown boundary condition 'clampd'"):
        Rod(rod.theta, "clampd", EPS)
    with pytest.raises(ValueError, match="n_segments must be an integer >= 4"):
        RodGrid(3, BC.CLAMPED)
