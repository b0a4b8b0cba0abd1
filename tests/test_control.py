import numpy as np

from labctl.control import BangBang


def test_plain_bang_bang_lights_exactly_the_cold_stations():
    c = BangBang()
    temp = np.array([20.0, 40.0, 50.0, 60.0])
    target = np.array([45.0, 45.0, 45.0, 60.0])
    on, _ = c.decide(temp, target, np.ones(4, bool), c.initial_state(4))
    assert on.tolist() == [True, True, False, False]


def test_hysteresis_keeps_previous_decision_inside_the_band():
    c = BangBang(hysteresis_k=1.0)
    target = np.full(3, 50.0)
    usable = np.ones(3, bool)
    on, st = c.decide(np.array([49.0, 49.8, 50.6]), target, usable, c.initial_state(3))
    assert on.tolist() == [True, False, False]
    on, st = c.decide(np.array([50.3, 49.4, 50.3]), target, usable, st)
    assert on.tolist() == [True, True, False]  # 0: still inside band, stays on; 1: below band
    on, _ = c.decide(np.array([50.6, 50.0, 49.6]), target, usable, st)
    assert on.tolist() == [False, True, False]


def test_unusable_and_nan_stations_are_never_lit():
    c = BangBang()
    temp = np.array([20.0, np.nan, 20.0])
    on, _ = c.decide(temp, np.full(3, 50.0), np.array([True, True, False]), c.initial_state(3))
    assert on.tolist() == [True, False, False]
