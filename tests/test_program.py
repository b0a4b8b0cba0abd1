"""Amplitude programmes: compilation, timing, early endings on events."""

import numpy as np
import pytest

from labctl.config import Section
from labctl.errors import ConfigError
from labctl.program import ProgramRunner, State, parse_program


def compile_(program, n_profiles=1, alpha0=0.0):
    sec = Section({"program": program}, "p.yaml")
    init = State(alpha0, tuple(1.0 if k == 0 else 0.0 for k in range(n_profiles)))
    return parse_program(sec, "program", n_profiles, init)


def test_ramp_by_rate_and_duration_and_hold():
    prog = compile_([{"hold": 2}, {"ramp_to": 1.0, "rate": 0.5}, {"ramp_to": -1.0, "duration": 4}])
    assert prog.duration_s == pytest.approx(2 + 2 + 4)
    assert prog.state_at(1.0).alpha_per_L == 0.0
    assert prog.state_at(3.0).alpha_per_L == pytest.approx(0.5)
    assert prog.state_at(6.0).alpha_per_L == pytest.approx(0.0)
    assert prog.state_at(100.0).alpha_per_L == pytest.approx(-1.0)
    assert prog.alpha_range() == (-1.0, 1.0)


def test_step_is_instant_and_repeat_unrolls():
    prog = compile_([{"repeat": 3, "segments": [{"step_to": 1.0}, {"hold": 1}, {"step_to": 0.0}, {"hold": 1}]}])
    assert len(prog.segments) == 12 and prog.duration_s == pytest.approx(6.0)
    alpha, _ = prog.sample(np.array([0.5, 1.5, 2.5]))
    assert np.array_equal(alpha, [1.0, 0.0, 1.0])


def test_morph_moves_weights():
    prog = compile_([{"morph_to": 1, "duration": 10}, {"morph_to": [0, 0, 1], "duration": 10}], n_profiles=3)
    assert prog.state_at(5.0).weights == pytest.approx((0.5, 0.5, 0.0))
    assert prog.state_at(15.0).weights == pytest.approx((0.0, 0.5, 0.5))


def test_runner_ends_segment_on_snap_and_continues_from_there():
    prog = compile_([{"ramp_to": 4.0, "rate": 0.1, "until": "snap-down"}, {"ramp_to": 0.0, "rate": 1.0}])
    run = ProgramRunner(prog)
    assert run.state(10.0).alpha_per_L == pytest.approx(1.0)
    assert run.state(20.0, events=("snap-up",)).alpha_per_L == pytest.approx(2.0)  # wrong event: ignored
    st = run.state(25.0, events=("snap-down",))
    # the ramp ended at alpha 2.0 (its last realised state), the next starts from there at 25 s
    assert run.segment_index == 1 and st.alpha_per_L == pytest.approx(2.0)
    assert run.state(26.0).alpha_per_L == pytest.approx(1.0)
    assert run.state(27.5).alpha_per_L == pytest.approx(0.0) and run.finished


def test_runner_without_events_matches_pure_programme():
    prog = compile_([{"hold": 1.5}, {"ramp_to": 2.0, "duration": 3.0}, {"step_to": -1}, {"hold": 2}])
    run = ProgramRunner(prog)
    for t in np.arange(0, 8, 0.111):
        assert run.state(float(t)).alpha_per_L == pytest.approx(prog.state_at(float(t)).alpha_per_L)


@pytest.mark.parametrize("bad, field", [
    ([{"ramp_to": 1.0}], "program[0].ramp_to"),
    ([{"ramp_to": 1.0, "rate": -1}], "program[0].rate"),
    ([{"hold": "x"}], "program[0].hold"),
    ([{"hold": 1, "ramp_to": 2, "rate": 1}], "program[0]"),
    ([{"hold": 1, "colour": "red"}], "program[0].colour"),
    ([{"step_to": 1, "until": "snap"}], "program[0].until"),
    ([{"morph_to": 5, "duration": 1}], "program[0].morph_to"),
    ([{"repeat": 0, "segments": [{"hold": 1}]}], "program[0].repeat"),
    ([], "program"),
])
def test_bad_programmes_name_the_field(bad, field):
    with pytest.raises(ConfigError) as info:
        compile_(bad)
    assert str(info.value).startswith(f"p.yaml: {field}:")
