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


def test_mirror_pairs_decide_together_on_their_mean():
    c = BangBang(mirror=True)
    temp = np.array([40.0, 49.0, 30.0, 52.0, 47.0])  # pairs (0,4): mean 43.5, (1,3): mean 50.5
    target = np.full(5, 50.0)
    on, _ = c.decide(temp, target, np.ones(5, bool), c.initial_state(5))
    assert on.tolist() == [True, False, True, False, True]
    assert np.array_equal(on, on[::-1])


def test_mirror_pair_is_off_when_either_station_is_unusable():
    c = BangBang(mirror=True)
    on, _ = c.decide(np.full(5, 20.0), np.full(5, 50.0), np.array([1, 1, 1, 1, 0], bool), c.initial_state(5))
    assert on.tolist() == [False, True, True, True, False]


def test_mirror_refuses_an_asymmetric_profile():
    import pytest

    from labctl.cli._experiment import build_pipeline
    from labctl.config import Section
    from labctl.errors import ConfigError
    from labctl.protocol import parse_protocol
    from sim.devices import ideal_calibration
    from sim.scene import default_scene

    proto = parse_protocol(Section({"profiles": [{"name": "max-energy"}], "program": [{"hold": 1}],
                                    "control": {"mirror": True}}, "p.yaml"))
    scene = default_scene()
    with pytest.raises(ConfigError, match="control.mirror"):
        build_pipeline(proto, ideal_calibration(scene), scene.geometry, (1920, 1080), ambient_c=22.0)


def test_switch_offsets_are_a_zero_mean_spread_of_unit_width():
    from labctl.control import switch_offsets

    off = switch_offsets(201)
    assert off.shape == (201,) and off.min() >= -0.5 and off.max() < 0.5
    # the golden-ratio sequence: any run of 10 neighbours has a mean within 0.1 of zero and
    # fills the width (no two neighbours closer than 0.2 of it)
    runs = np.convolve(off, np.ones(10) / 10, mode="valid")
    assert np.abs(runs).max() < 0.1
    assert np.abs(np.diff(off)).min() > 0.2
    mirrored = switch_offsets(201, mirror=True)
    assert np.array_equal(mirrored, mirrored[::-1])
    assert not np.array_equal(off, off[::-1])


def test_spread_moves_each_stations_switching_threshold_by_its_offset():
    from labctl.control import switch_offsets

    n, spread = 7, 0.8
    c = BangBang(spread_k=spread)
    off = spread * switch_offsets(n)
    target = np.full(n, 50.0)
    usable = np.ones(n, bool)
    # just below / above each station's own threshold T* + spread * offset
    on, _ = c.decide(target + off - 1e-6, target, usable, c.initial_state(n))
    assert on.all()
    on, _ = c.decide(target + off + 1e-6, target, usable, c.initial_state(n))
    assert not on.any()
    # with hysteresis the band is centred on the offset threshold
    c = BangBang(hysteresis_k=0.2, spread_k=spread)
    on, st = c.decide(target + off - 0.11, target, usable, c.initial_state(n))
    assert on.all()
    on, _ = c.decide(target + off + 0.09, target, usable, st)
    assert on.all()  # inside the band: stays on
    on, _ = c.decide(target + off + 0.11, target, usable, st)
    assert not on.any()


def test_spread_with_mirror_keeps_decisions_mirror_symmetric():
    c = BangBang(mirror=True, spread_k=1.0)
    rng = np.random.default_rng(3)
    temp = 50.0 + rng.normal(0.0, 0.5, 21)
    on, _ = c.decide(temp, np.full(21, 50.0), np.ones(21, bool), c.initial_state(21))
    assert np.array_equal(on, on[::-1])
