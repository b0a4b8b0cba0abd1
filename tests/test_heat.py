"""The strip's heat model against exact solutions, its energy ledger and its stability."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.heat import HeatModel, Scheme
from sim.material import FULL_POWER_W_M2, ROOM_TEMP_C, StripThermal

STRIP = StripThermal()
ABSORBED = STRIP.absorptance * FULL_POWER_W_M2  # full projector power, absorbed


def _fin_dirichlet(model: HeatModel, absorbed: float, t_left: float, t_right: float) -> np.ndarray:
    """Exact steady state of G' T'' - H' (T - T_amb) + E b = 0 with T(0), T(L) given."""
    s = model.strip
    m = 1.0 / s.fin_length_m
    length = s.length_m
    x = model.cell_centres_mm * 1e-3
    t_inf = model.ambient_c + absorbed * s.band_width_m / s.loss_per_length_w_mk
    return t_inf + ((t_left - t_inf) * np.sinh(m * (length - x))
                    + (t_right - t_inf) * np.sinh(m * x)) / np.sinh(m * length)


def _fin_robin(model: HeatModel, absorbed: float, t_clamp: float, g_clamp: float) -> np.ndarray:
    """Exact steady state with both clamps at t_clamp through contact conductance g_clamp."""
    s = model.strip
    m = 1.0 / s.fin_length_m
    half = 0.5 * s.length_m
    x = model.cell_centres_mm * 1e-3
    t_inf = model.ambient_c + absorbed * s.band_width_m / s.loss_per_length_w_mk
    amp = g_clamp * (t_clamp - t_inf) / (g_clamp * math.cosh(m * half)
                                         + s.axial_conductance_w_m_k * m * math.sinh(m * half))
    return t_inf + amp * np.cosh(m * (x - half))


# -- steady state: the 1-D fin equation ---------------------------------------------------------
def test_steady_state_matches_the_cosh_fin_profile_to_second_order():
    """Uniform full power, clamps held at 30 C. Cell-centred finite volumes are second order:
    the error at N = 200 (m dS = 0.11) is below 2e-3 of the clamp-to-plateau drop (the
    leading term is ~(m dS)^2 / 12 = 1e-3), and halving dS cuts it ~4x."""
    errors = []
    for n in (100, 200, 400):
        model = HeatModel(n_cells=n, clamp_conductance_w_k=math.inf, clamp_temp_c=30.0)
        exact = _fin_dirichlet(model, ABSORBED, 30.0, 30.0)
        errors.append(np.max(np.abs(model.steady_state_c(ABSORBED) - exact)))
    drop = abs(30.0 - (ROOM_TEMP_C + STRIP.steady_rise_k(ABSORBED)))
    assert errors[1] <= 2e-3 * drop
    assert errors[0] / errors[1] > 3.6 and errors[1] / errors[2] > 3.6


def test_steady_state_with_warm_unequal_clamps():
    model = HeatModel(n_cells=400, clamp_conductance_w_k=math.inf, clamp_temp_c=(45.0, 25.0))
    exact = _fin_dirichlet(model, 0.3 * ABSORBED, 45.0, 25.0)
    err = np.max(np.abs(model.steady_state_c(0.3 * ABSORBED) - exact))
    assert err <= 2e-3 * 0.25 * 60.0  # second order: (m dS)^2 / 12 of a ~60 K drop, N = 400


def test_steady_state_with_contact_conductance_clamps():
    g = 1e-4  # comparable to the fin conductance, so the contact matters
    model = HeatModel(n_cells=400, clamp_conductance_w_k=g, clamp_temp_c=22.0)
    exact = _fin_robin(model, ABSORBED, 22.0, g)
    drop = STRIP.steady_rise_k(ABSORBED)
    assert np.max(np.abs(model.steady_state_c(ABSORBED) - exact)) <= 5e-4 * drop
    # And the contact really is resolved: a Dirichlet clamp would be far off.
    dirichlet = _fin_dirichlet(model, ABSORBED, 22.0, 22.0)
    assert np.max(np.abs(exact - dirichlet)) > 0.1 * drop


def test_linear_profile_between_clamps_without_losses_is_exact():
    strip = StripThermal(loss_coefficient_w_m2k=0.0)
    model = HeatModel(strip, n_cells=50, clamp_conductance_w_k=math.inf, clamp_temp_c=(40.0, 20.0))
    model.set_temp_c(model.steady_state_c(0.0))
    s = np.linspace(0.0, 40.0, 101)
    np.testing.assert_allclose(model.temp_at_mm(s), 40.0 - 0.5 * s, rtol=0, atol=1e-11)
    assert model.clamp_face_temps_c() == (40.0, 20.0)


# -- transients -----------------------------------------------------------------------------------
@pytest.mark.parametrize("scheme, order", [("tr-bdf2", 2), ("backward-euler", 1), ("crank-nicolson", 2)])
def test_uniform_cooling_time_constant(scheme, order):
    """Insulated clamps, uniform start: T - T_amb = dT0 exp(-t / tau), tau = C' / H' = 21.08 s."""
    tau = STRIP.cooling_time_s
    assert 15.0 < tau < 40.0  # "cools over tens of seconds"
    errors = []
    for dt in (0.2, 0.1):
        model = HeatModel(n_cells=20, clamp_conductance_w_k=0.0, scheme=scheme, initial_temp_c=60.0)
        model.advance(30.0, 0.0, dt)
        excess = model.temp_c - ROOM_TEMP_C
        assert np.ptp(excess) <= 1e-12 * excess[0]  # stays uniform
        tau_measured = -30.0 / math.log(excess[0] / 38.0)
        errors.append(abs(tau_measured / tau - 1.0))
    # Second order: ~C (dt/tau)^2 with C ~ 0.04 (TR-BDF2), 0.08 (CN); backward Euler's leading
    # error is ln(1 + dt/tau) / (dt/tau) - 1 = -dt / (2 tau).
    assert errors[1] <= (2e-6 if order == 2 else 1.05 * 0.1 / (2.0 * tau))
    assert errors[0] / errors[1] == pytest.approx(2.0 ** order, rel=0.05)


def test_fundamental_mode_decay_includes_conduction_into_the_clamps():
    """Clamps held at ambient, T - T_amb = A sin(pi S / L): an exact eigenvector of the grid, decaying
    at 1/tau + alpha pi^2 / L^2 (the conduction part is 2% of the rate: checked to 0.1%)."""
    model = HeatModel(n_cells=200, clamp_conductance_w_k=math.inf, clamp_temp_c=ROOM_TEMP_C)
    shape = np.sin(math.pi * model.cell_centres_mm / STRIP.geometry.length_mm)
    model.set_temp_c(ROOM_TEMP_C + 10.0 * shape)
    model.advance(20.0, 0.0, 0.05)
    excess = model.temp_c - ROOM_TEMP_C
    amp = excess @ shape / (shape @ shape)
    np.testing.assert_allclose(excess, amp * shape, rtol=0, atol=1e-10)
    rate = -math.log(amp / 10.0) / 20.0
    conduction = STRIP.diffusivity_m2_s * math.pi ** 2 / STRIP.length_m ** 2
    assert rate == pytest.approx(1.0 / STRIP.cooling_time_s + conduction, rel=1e-5)
    assert rate - 1.0 / STRIP.cooling_time_s == pytest.approx(conduction, rel=1e-3)


def test_heating_rate_at_full_power_is_about_10_k_per_s():
    model = HeatModel(n_cells=200)
    model.advance(0.05, FULL_POWER_W_M2, 0.005)  # 750 mW/cm^2 absorbed
    rate = (model.temp_c[100] - ROOM_TEMP_C) / 0.05
    assert 9.0 < rate < 11.0
    assert rate == pytest.approx(STRIP.heating_rate_k_s(FULL_POWER_W_M2), rel=5e-3)
    # Incident full power through the default absorptance (0.9): ~8.9 K/s.
    model = HeatModel(n_cells=200)
    model.advance(0.05, ABSORBED, 0.005)
    assert (model.temp_c[100] - ROOM_TEMP_C) / 0.05 == pytest.approx(0.9 * rate, rel=5e-3)


@pytest.mark.parametrize("scheme, order", [("tr-bdf2", 2), ("backward-euler", 1)])
def test_time_convergence_on_a_switched_mask(scheme, order):
    """Central 70% lit for 2 s then dark for 1 s, against a dt = 1 ms reference on the same grid."""
    lit = np.zeros(100)
    lit[15:85] = ABSORBED

    def run(dt: float) -> np.ndarray:
        model = HeatModel(n_cells=100, scheme=scheme)
        model.advance(2.0, lit, dt)
        model.advance(1.0, 0.0, dt)
        return model.temp_c

    ref = run(0.001)
    e1 = np.max(np.abs(run(0.1) - ref))
    e2 = np.max(np.abs(run(0.05) - ref))
    assert e1 / e2 == pytest.approx(2.0 ** order, rel=0.15)
    assert e1 < (0.05 if order == 2 else 0.5)  # K, over a ~17 K rise


# -- energy ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("scheme", [s.value for s in Scheme])
def test_energy_balance_holds_to_round_off(scheme):
    rng = np.random.default_rng(42)
    model = HeatModel(n_cells=200, scheme=scheme, clamp_temp_c=(35.0, 20.0))
    for k in range(300):
        if k == 100:
            model.set_boundary(ambient_c=25.0, clamp_temp_c=(22.0, 50.0))
        light = rng.uniform(0.0, ABSORBED, 200) * (rng.random(200) < 0.6)
        model.step(rng.choice([0.01, 0.05, 0.111, 0.3]), light)
    p = model.powers_w()
    assert p["absorbed"] == pytest.approx(float(light.sum()) * STRIP.band_width_m * model.cell_length_m, rel=1e-12)
    model.advance(60.0, 0.0, 0.111)  # dark: the strip cools towards 25 C between a 22 C and a 50 C clamp
    ledger = model.energy()
    flows = ledger.absorbed_j + abs(ledger.lost_to_air_j) + sum(map(abs, ledger.lost_to_clamps_j))
    assert ledger.absorbed_j > 1.0 and ledger.lost_to_air_j > 0.1
    assert abs(ledger.residual_j) <= 1e-13 * flows + 1e-14 * abs(model.stored_energy_j)
    # The pieces are the physics, not just a closed sum: the warm clamp heats the strip now.
    p = model.powers_w()
    assert p["absorbed"] == 0.0
    assert p["lost_to_clamp_left"] > 0.0 and p["lost_to_clamp_right"] < 0.0


# -- stability ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("scheme", ["tr-bdf2", "backward-euler"])
def test_huge_steps_land_on_the_steady_state(scheme):
    light = np.zeros(200)
    light[40:160] = ABSORBED
    model = HeatModel(n_cells=200, scheme=scheme)
    steady = model.steady_state_c(light)
    rise = steady.max() - ROOM_TEMP_C
    for _ in range(3):
        model.step(1e9, light)
        assert np.all(np.isfinite(model.temp_c))
        np.testing.assert_allclose(model.temp_c, steady, rtol=0, atol=1e-6 * rise)
    ledger = model.energy()
    assert abs(ledger.residual_j) <= 1e-13 * ledger.absorbed_j


@pytest.mark.parametrize("scheme, bound", [("backward-euler", 1.0), ("tr-bdf2", 1.21)])
def test_long_steps_stay_bounded(scheme, bound):
    """Random masks held for 1000 s steps: backward Euler obeys the maximum principle; TR-BDF2
    may overshoot by its worst reflection factor (0.207), never more."""
    rng = np.random.default_rng(3)
    model = HeatModel(n_cells=200, scheme=scheme)
    top = STRIP.steady_rise_k(ABSORBED)
    for _ in range(40):
        model.step(1000.0, ABSORBED * (rng.random(200) < 0.5))
        excess = model.temp_c - ROOM_TEMP_C
        assert excess.min() >= -(bound - 1.0) * top - 1e-9
        assert excess.max() <= bound * top + 1e-9


@pytest.mark.parametrize("scheme, dt, rings", [
    ("tr-bdf2", 0.111, False), ("tr-bdf2", 0.15, False),
    ("backward-euler", 10.0, False), ("backward-euler", 100.0, False),
    ("crank-nicolson", 10.0, True),
])
def test_step_input_rings_only_where_documented(scheme, dt, rings):
    """Half the strip switched on: the exact temperature rises monotonically at every point."""
    light = np.zeros(200)
    light[:100] = ABSORBED
    model = HeatModel(n_cells=200, scheme=scheme)
    if scheme == "tr-bdf2":
        assert dt <= model.ring_free_dt_s
    worst_drop = 0.0
    prev = model.temp_c
    for _ in range(20):
        model.step(dt, light)
        now = model.temp_c
        worst_drop = max(worst_drop, float(np.max(prev - now)))
        prev = now
    if rings:
        assert worst_drop > 0.5
    else:
        assert worst_drop <= 1e-9


# -- bookkeeping and errors -----------------------------------------------------------------------------
def test_grid_and_interpolation():
    model = HeatModel(n_cells=4, clamp_conductance_w_k=math.inf, clamp_temp_c=(30.0, 10.0),
                      initial_temp_c=np.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(model.cell_centres_mm, [5.0, 15.0, 25.0, 35.0])
    np.testing.assert_allclose(model.cell_edges_mm, [0.0, 10.0, 20.0, 30.0, 40.0])
    np.testing.assert_allclose(model.temp_at_mm([0.0, 5.0, 10.0, 40.0, 50.0]), [30.0, 1.0, 1.5, 10.0, 10.0])
    insulated = HeatModel(n_cells=4, clamp_conductance_w_k=0.0, initial_temp_c=np.array([1.0, 2.0, 3.0, 4.0]))
    assert insulated.clamp_face_temps_c() == (1.0, 4.0)


def test_bad_inputs_are_rejected():
    model = HeatModel(n_cells=10)
    with pytest.raises(ValueError, match="dt_s"):
        model.step(0.0, 0.0)
    with pytest.raises(ValueError, match="shape"):
        model.step(0.1, np.zeros(11))
    with pytest.raises(ValueError, match=">= 0"):
        model.step(0.1, -np.ones(10))
    with pytest.raises(ValueError, match="finite"):
        model.step(0.1, np.full(10, np.nan))
    with pytest.raises(ValueError, match="scheme"):
        HeatModel(scheme="rk4")
    with pytest.raises(ValueError, match="n_cells"):
        HeatModel(n_cells=1)
    with pytest.raises(ValueError, match="no steady state"):
        HeatModel(StripThermal(loss_coefficient_w_m2k=0.0), clamp_conductance_w_k=0.0).steady_state_c(1.0)
    with pytest.raises(ValueError, match="absorptance"):
        StripThermal(absorptance=1.5)
    with pytest.raises(ValueError, match="heated_depth_mm"):
        StripThermal(heated_depth_mm=4.0)


def test_a_read_only_light_given_again_is_converted_once_and_still_exact():
    """The world hands the heat model one read-only array of absorbed light per image for all
    its steps: the model converts it once (power per cell, right-hand side) and reuses that.
    The steps are bit for bit those of a fresh writable copy each step, a change of the
    boundary temperatures takes effect at once, and a writable array is never cached."""
    rng = np.random.default_rng(8)
    light = rng.uniform(0.0, ABSORBED, 200)
    frozen = light.copy()
    frozen.setflags(write=False)
    a = HeatModel(n_cells=200, clamp_temp_c=(30.0, 24.0))
    b = HeatModel(n_cells=200, clamp_temp_c=(30.0, 24.0))
    dts = [0.02, 0.0033, 0.0167, 0.02, 0.011]
    for k in range(40):
        if k == 20:
            for m in (a, b):
                m.set_boundary(ambient_c=26.0, clamp_temp_c=(40.0, 22.0))
        a.step(dts[k % len(dts)], frozen)
        b.step(dts[k % len(dts)], light.copy())
        np.testing.assert_array_equal(a.temp_c, b.temp_c)
    assert a._rhs_cache is not None and a._rhs_cache[0] is frozen and b._rhs_cache is None
    assert not a.temp_view_c.flags.writeable and np.array_equal(a.temp_view_c, a.temp_c)
    before = a.temp_view_c
    a.step(0.02, frozen)
    assert a.temp_view_c is not before  # a step makes a new array: views kept by callers stay valid
    # a writable array changed in place between steps is read again every step
    buf = light.copy()
    c = HeatModel(n_cells=200)
    d = HeatModel(n_cells=200)
    for k in range(5):
        buf *= 0.5
        c.step(0.02, buf)
        d.step(0.02, buf.copy())
    np.testing.assert_array_equal(c.temp_c, d.temp_c)
    ledger = a.energy()
    assert abs(ledger.residual_j) <= 1e-13 * ledger.absorbed_j
