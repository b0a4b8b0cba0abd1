"""Least-heating target realisation and reachability."""

import numpy as np
import pytest

from labctl.targets import find_unreachable, realise

S = np.linspace(-0.5, 0.5, 401)
TOPHAT = (np.abs(S) < 0.35).astype(float)
COLD, HOT = -5.2, -0.4


def test_positive_alpha_heats_only_the_top_hat():
    t = realise(2.36, TOPHAT, S, COLD, HOT)
    assert t.reachable.all()
    assert np.allclose(t.kbar_per_L[TOPHAT == 0], COLD)
    assert np.allclose(t.kbar_per_L[TOPHAT == 1], COLD + 2.36)
    assert np.allclose(t.heating_per_L, 2.36 * TOPHAT)


def test_negative_alpha_heats_the_complement():
    t = realise(-2.0, TOPHAT, S, COLD, HOT)
    assert np.allclose(t.kbar_per_L[TOPHAT == 1], COLD)
    assert np.allclose(t.kbar_per_L[TOPHAT == 0], COLD + 2.0)
    # the kbar contrast is what was asked, whatever the base
    assert np.ptp(t.kbar_per_L) == pytest.approx(2.0)


def test_unreachable_when_contrast_exceeds_span():
    t = realise(6.0, TOPHAT, S, COLD, HOT)
    assert not t.reachable.all()
    assert np.all(np.abs(S[~t.reachable]) < 0.35)


def test_affine_part_reduces_heating_for_a_ramp_like_profile():
    q = S + 0.5  # linear: fully removable by the slope
    plain = realise(2.0, q, S, COLD, HOT)
    tilted = realise(2.0, q, S, COLD, HOT, affine=True)
    assert plain.heating_per_L.mean() == pytest.approx(1.0)
    assert tilted.heating_per_L.max() == pytest.approx(0.0, abs=1e-12)
    # kbar differs from the plain target by an affine function only
    d = tilted.kbar_per_L - plain.kbar_per_L
    assert np.allclose(np.diff(d, 2), 0.0, atol=1e-12)


def test_affine_slope_is_the_brute_force_optimum():
    rng = np.random.default_rng(3)
    q = np.cumsum(rng.normal(size=S.size)) * 0.05
    t = realise(1.0, q, S, COLD, HOT, affine=True)
    slopes = np.linspace(-30, 30, 60001)
    cost = [np.mean(q + b * S - np.min(q + b * S)) for b in slopes]
    assert t.heating_per_L.mean() <= min(cost) + 1e-9


def test_fixed_base_below_ambient_is_unreachable():
    t = realise(1.0, TOPHAT, S, COLD, HOT, base=COLD - 0.5)
    assert not t.reachable[TOPHAT == 0].any()


def test_heating_direction_is_taken_from_the_curve():
    # a material whose curvature falls when heated
    t = realise(1.0, TOPHAT, S, 5.2, 0.4)
    assert np.allclose(t.kbar_per_L[TOPHAT == 0], 5.2 - 1.0) and np.allclose(t.kbar_per_L[TOPHAT == 1], 5.2)
    assert t.reachable.all()


def test_find_unreachable_reports_when_and_where():
    t = np.linspace(0, 10, 101)
    alpha = 0.6 * t  # exceeds the span 4.8 after t = 8
    stretches = find_unreachable(t, alpha, np.ones((t.size, 1)), TOPHAT[None, :], S, COLD, HOT)
    assert len(stretches) == 1
    st = stretches[0]
    assert st.t0_s == pytest.approx(8.1) and st.t1_s == pytest.approx(10.0)
    assert -0.35 <= st.s_lo < -0.34 and 0.34 < st.s_hi <= 0.35
    assert st.worst_excess_per_L == pytest.approx(6.0 - 4.8)


def _mode1_and_kappa0(n=201):
    from labctl.profiles import cell_averages, get_profile
    from labctl.modes import mode_table

    s = np.linspace(-0.5, 0.5, n)
    return s, cell_averages(get_profile("mode1"), s), mode_table("clamped", 1).kappa(s)[0]


def test_station_widths_tile_the_arch():
    from labctl.targets import station_widths

    s = np.linspace(-0.5, 0.5, 201)
    w = station_widths(s)
    assert w.sum() == pytest.approx(1.0) and w[0] == pytest.approx(0.5 / 200) and w[100] == pytest.approx(1 / 200)


def test_end_zone_model_puts_the_stations_beyond_the_outermost_measured_at_the_clamp_value():
    from labctl.targets import end_zone_model

    k = np.arange(7.0)
    measured = np.array([0, 1, 1, 0, 1, 1, 0], bool)  # an interior hole is not a clamp zone
    assert np.array_equal(end_zone_model(k, measured, -1.0), [-1, 1, 2, 3, 4, 5, -1])
    assert np.array_equal(end_zone_model(k, np.zeros(7, bool), -1.0), k)


def test_holding_mode0_gives_the_expected_realisation_the_targets_mode0_content():
    from labctl.targets import end_zone_model, realise_holding_mode0, station_widths

    s, q, kappa0 = _mode1_and_kappa0()
    w = station_widths(s)
    measured = np.abs(s) <= 0.47
    content = lambda k: float(np.dot(w, k * kappa0))  # noqa: E731
    for alpha in (0.5, 2.06, -2.06):
        plain = realise(alpha, q, s, COLD, HOT)
        held = realise_holding_mode0(alpha, q, s, COLD, HOT, measured, kappa0)
        # mode 1 has no mode-0 content; the cold clamp zones add some (the hot end held at COLD)
        assert abs(content(plain.kbar_per_L)) < 1e-9 * abs(alpha)
        assert abs(content(end_zone_model(plain.kbar_per_L, measured, COLD))) > 0.1 * abs(alpha)
        # held: what the rig is expected to realise has the target's content again (to the
        # fixed point's convergence), and the correction is a multiple of kappa0 (plus a constant)
        assert abs(content(end_zone_model(held.kbar_per_L, measured, COLD))) < 1e-4 * abs(alpha)
        d = held.kbar_per_L - plain.kbar_per_L
        g = np.polyfit(kappa0, d, 1)
        assert np.allclose(np.polyval(g, kappa0), d, atol=1e-12) and held.reachable.all()
        assert held.heating_per_L.min() == pytest.approx(0.0, abs=1e-12)  # still the least heating


def test_holding_mode0_changes_nothing_without_measured_stations_or_amplitude():
    from labctl.targets import realise_holding_mode0

    s, q, kappa0 = _mode1_and_kappa0()
    plain = realise(1.0, q, s, COLD, HOT)
    assert np.array_equal(realise_holding_mode0(1.0, q, s, COLD, HOT, np.zeros(s.size, bool), kappa0).kbar_per_L,
                          plain.kbar_per_L)
    zero = realise_holding_mode0(0.0, q, s, COLD, HOT, np.ones(s.size, bool), kappa0)
    assert np.allclose(zero.kbar_per_L, COLD)


def test_mode0_amplitude_projects_on_kappa0():
    from labctl.targets import mode0_amplitude, station_widths

    s, q, kappa0 = _mode1_and_kappa0()
    w = station_widths(s)
    assert mode0_amplitude(0.3 * kappa0 + 2.0, kappa0, w) == pytest.approx(0.3, rel=1e-3)  # a constant is orthogonal
    assert abs(mode0_amplitude(q, kappa0, w)) < 1e-9  # mode 1 has no mode-0 part


def test_measured_temperatures_run_straight_to_the_clamp_beyond_the_outermost_measured_station():
    from labctl.targets import measured_temperatures

    s = np.linspace(-0.5, 0.5, 11)  # stations 0.1 apart
    temp = np.full(11, np.nan)
    measured = np.zeros(11, bool)
    measured[[2, 3, 5, 8]] = True
    temp[[2, 3, 5, 8]] = [30.0, 32.0, 36.0, 40.0]
    out = measured_temperatures(temp, measured, s, 20.0)
    # left: 20 at s = -0.5 to 30 at s = -0.3; interior hole at 4 interpolated; right: 40 at 0.3 to 20 at 0.5
    assert np.allclose(out, [20, 25, 30, 32, 34, 36, 36 + 4 / 3, 36 + 8 / 3, 40, 30, 20])
    assert np.isnan(measured_temperatures(temp, np.zeros(11, bool), s, 20.0)).all()


def test_trim_mode0_integrates_the_error_within_its_limit():
    from labctl.targets import trim_mode0

    assert trim_mode0(0.001, 0.002, 0.5, 5.0, 0.01) == pytest.approx(0.001 + 0.002 * 0.1)
    assert trim_mode0(0.009, 0.1, 1.0, 1.0, 0.01) == 0.01
    assert trim_mode0(-0.009, -0.1, 1.0, 1.0, 0.01) == -0.01
    assert trim_mode0(0.003, float("nan"), 1.0, 1.0, 0.01) == 0.003
    assert trim_mode0(0.003, 0.1, 0.0, 1.0, 0.01) == 0.003


def test_holding_mode0_with_a_trim_adds_that_mode0_amplitude_to_the_expected_realisation():
    from labctl.targets import end_zone_model, mode0_amplitude, realise_holding_mode0, station_widths

    s, q, kappa0 = _mode1_and_kappa0()
    w = station_widths(s)
    measured = np.abs(s) <= 0.47
    for alpha, trim in ((2.06, 0.002), (2.06, -0.002), (-1.0, 0.001)):
        held = realise_holding_mode0(alpha, q, s, COLD, HOT, measured, kappa0, trim_alpha0_per_L=trim)
        got = mode0_amplitude(end_zone_model(held.kbar_per_L, measured, COLD), kappa0, w)
        assert got == pytest.approx(trim, abs=1e-4 * abs(alpha) / (2 * 4 * np.pi ** 2))
        assert held.reachable.all()
