"""Interlocks: each fault darkens the projector within the tick; aborting faults stop the run."""

import time

import numpy as np
import pytest

from labctl.safety import REASONS, SafetyInputs, SafetyLimits, SafetyState, Watchdog, evaluate

N = 5
LIM = SafetyLimits(max_temp_c=80.0, rearm_k=3.0, max_on_time_s=10.0, max_stale_s=0.5, max_run_s=100.0)


def inputs(**kw):
    base = dict(t_s=1.0, temp_c=np.full(N, 40.0), temp_valid=np.ones(N, bool), track_found=True,
                track_quality=0.9, visible_age_s=0.1, thermal_age_s=0.1, thermal_frozen=False,
                on=np.zeros(N, bool))
    base.update(kw)
    return SafetyInputs(**base)


def test_all_clear():
    v, _ = evaluate(inputs(), SafetyState.initial(N), LIM)
    assert not v.dark and not v.abort and v.bits == 0


@pytest.mark.parametrize("kw, reason, aborts", [
    (dict(temp_c=np.array([40, 40, 81, 40, 40.0])), "over-temperature", False),
    (dict(track_found=False), "tracking-lost", False),
    (dict(track_quality=0.2), "tracking-lost", False),
    (dict(visible_age_s=0.6), "visible-stale", False),
    (dict(thermal_age_s=0.6), "thermal-stale", False),
    (dict(thermal_frozen=True), "thermal-stale", False),
    (dict(device_error="thermal: timeout"), "device-error", True),
    (dict(t_s=101.0), "run-time", True),
])
def test_each_fault_darkens(kw, reason, aborts):
    v, _ = evaluate(inputs(**kw), SafetyState.initial(N), LIM)
    assert v.dark and reason in v.reasons and v.abort == aborts


def test_over_temperature_latches_until_rearmed():
    st = SafetyState.initial(N)
    hot = np.array([40, 40, 81, 40, 40.0])
    v, st = evaluate(inputs(temp_c=hot), st, LIM)
    assert v.dark
    v, st = evaluate(inputs(temp_c=hot - 2.0), st, LIM)  # 79: below the limit, not re-armed
    assert v.dark
    v, st = evaluate(inputs(temp_c=hot - 5.0), st, LIM)  # 76 < 77: re-armed
    assert not v.dark


def test_invalid_stations_do_not_trip_over_temperature():
    v, _ = evaluate(inputs(temp_c=np.array([40, 40, 300, 40, 40.0]),
                           temp_valid=np.array([1, 1, 0, 1, 1], bool)), SafetyState.initial(N), LIM)
    assert not v.dark


def test_on_time_limit():
    st = SafetyState.initial(N)
    on = np.array([1, 0, 0, 0, 0], bool)
    for t in np.arange(0.0, 10.0, 0.5):
        v, st = evaluate(inputs(t_s=float(t), on=on), st, LIM)
        assert not v.dark
    v, st = evaluate(inputs(t_s=10.6, on=on), st, LIM)
    assert v.dark and "on-time" in v.reasons
    # switching off and on again restarts the count
    v, st = evaluate(inputs(t_s=11.0, on=on), st, LIM)
    assert not v.dark


def test_watchdog_fires_once_when_not_kicked():
    calls = []
    # generous margins: a loaded 2-core CI machine may delay a 20 ms sleep many times over
    with Watchdog(lambda: calls.append(time.monotonic()), timeout_s=0.6) as wd:
        for _ in range(5):
            wd.kick()
            time.sleep(0.02)
        assert not wd.fired.is_set()
        assert wd.fired.wait(timeout=5.0)
    assert len(calls) == 1
    assert REASONS["watchdog"] == 32


def test_a_prediction_over_the_limit_during_an_ffc_hold_goes_dark_without_latching():
    from labctl.safety import predicted_temperatures

    st = SafetyState.initial(N)
    pred = predicted_temperatures(np.full(N, 70.0), np.array([0.0, 0.5, 1.0, 0.0, 0.0]), 12.0)
    np.testing.assert_allclose(pred, [70, 76, 82, 70, 70])
    v, st = evaluate(inputs(temp_c=pred, thermal_frozen=True, ffc_hold=True), st, LIM)  # 82 > 80
    assert v.dark and v.reasons == ("thermal-stale",) and not st.overtemp_latched
    v, st = evaluate(inputs(temp_c=pred - 5.0, thermal_frozen=True, ffc_hold=True), st, LIM)  # 77: held, lit
    assert not v.dark
    v, st = evaluate(inputs(temp_c=pred - 5.0, thermal_frozen=True), st, LIM)  # no hold: a frozen frame
    assert v.dark and v.reasons == ("thermal-stale",)
