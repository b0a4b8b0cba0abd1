"""The closed loop on the simulated rig: a snap is seen and ends its segment, and every
interlock darkens the projector within a tick of its fault (faults injected in the devices)."""

import time

import numpy as np
import pytest

from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.loop import Loop, Rig, StopRequest
from labctl.protocol import parse_protocol
from labctl.safety import REASONS
from sim.devices import SimRig
from sim.faults import Fault
from sim.scene import default_scene

PERIOD = 0.111


def protocol(program, **extra):
    data = {"protocol": "test", "profiles": [{"name": "rect", "width": 0.7}], "program": program, **extra}
    return parse_protocol(Section(data, "test.yaml"))


class Ticks:
    """A sink keeping every tick's output (and the projector state right after it)."""

    def __init__(self, sim_rig):
        self.sim_rig = sim_rig
        self.rows = []

    def tick(self, k, out, timing, visible, thermal):
        self.rows.append((out, self.sim_rig.projector.is_dark))


def run(proto, faults=(), stop_at_s=None, sink_delay_s=0.0, watchdog_timeout_s=2.0):
    sim_rig = SimRig(default_scene(), faults=faults)
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    ticks = Ticks(sim_rig)
    stop = StopRequest()
    sinks = [ticks]
    if stop_at_s is not None or sink_delay_s:
        class Control:
            def tick(self, k, out, timing, visible, thermal):
                if stop_at_s is not None and out.t_s >= stop_at_s:
                    stop.set("test stop")
                if sink_delay_s and k == 5:
                    time.sleep(sink_delay_s)
        sinks.append(Control())
    result = Loop(rig, pipe, sinks=tuple(sinks), stop=stop, watchdog_timeout_s=watchdog_timeout_s).run()
    return result, ticks.rows, sim_rig


HEAT = [{"hold": 0.5}, {"step_to": 1.5}, {"hold": 4.5}]


def test_fast_ramp_snaps_down_and_the_snap_ends_the_ramp():
    proto = protocol([{"hold": 1.0}, {"ramp_to": 3.5, "rate": 0.25, "until": "snap-down"}, {"hold": 2.0}])
    result, rows, sim_rig = run(proto)
    assert result.exit_status == "completed", result.message
    assert len(result.snaps) == 1
    t_snap, alpha_snap, direction, _ = result.snaps[0]
    assert direction == "down"
    # the ramp ended at the snap: the run is the snap time plus the 2 s hold, not the full ramp
    assert result.duration_s == pytest.approx(t_snap + 2.0, abs=2 * PERIOD)
    # the world agrees: it snapped once, and the arch ends down
    assert sim_rig.world.centre_height_mm() < 0
    heights = np.array([r[0].centre_height_L for r in rows])
    assert heights[0] > 0.05 and heights[-1] < -0.05
    assert sim_rig.projector.is_dark


def test_all_clear_run_lights_the_strip_and_ends_dark():
    result, rows, sim_rig = run(protocol(HEAT))
    assert result.exit_status == "completed"
    lit = [out.lit.sum() for out, _ in rows]
    assert max(lit) > 50 and all(out.safety_bits == 0 for out, _ in rows[3:])
    assert sim_rig.projector.is_dark and sim_rig.projector.shown_count > 10


def first_dark_after(rows, t0):
    for out, dark in rows:
        if out.t_s >= t0 and out.dark:
            return out
    return None


@pytest.mark.parametrize("fault, reason, delay_s", [
    (Fault("stale", "visible", at_s=2.0, until_s=2.8), "visible-stale", 0.5),
    (Fault("stale", "thermal", at_s=2.0, until_s=2.8), "thermal-stale", 0.5),
    (Fault("frozen", "thermal", at_s=2.0, until_s=2.8), "thermal-stale", 1 / 8.7),  # next thermal frame
    (Fault("blank", "visible", at_s=2.0, until_s=2.5, level=0.0), "tracking-lost", 0.0),
])
def test_each_camera_fault_darkens_within_a_tick_and_clears(fault, reason, delay_s):
    result, rows, sim_rig = run(protocol(HEAT), faults=(fault,))
    assert result.exit_status == "completed", result.message
    out = first_dark_after(rows, fault.at_s)
    assert out is not None and out.safety_bits & REASONS[reason]
    # dark within one tick of the fault becoming detectable (stale: after max_stale_s)
    assert out.t_s <= fault.at_s + delay_s + 1.5 * PERIOD
    # while dark nothing is lit and the projector really is dark
    for o, projector_dark in rows:
        if o.dark:
            assert not o.lit.any() and projector_dark
    # and the run recovers after the fault ends
    assert any(not o.dark and o.lit.any() for o, _ in rows if o.t_s > fault.until_s + 0.7)


def test_over_temperature_darkens_and_latches():
    proto = protocol([{"hold": 0.3}, {"step_to": 4.0}, {"hold": 6.0}],
                     limits={"max_temp_c": 40.0}, target={"headroom_k": 0.0})
    result, rows, _ = run(proto)
    hot = [o for o, _ in rows if o.safety_bits & REASONS["over-temperature"]]
    assert hot, "the strip never exceeded 40 C"
    first = next(i for i, (o, _) in enumerate(rows) if np.max(o.temp_c[o.temp_valid]) > 40.0)
    assert rows[first][0].dark  # the tick that measures it goes dark
    assert all(not o.lit.any() for o in hot)


def test_device_error_fails_the_run_projector_dark():
    result, rows, sim_rig = run(protocol(HEAT), faults=(Fault("error", "thermal", at_s=1.5, error="timeout"),))
    assert result.exit_status == "failed" and "thermal" in result.message
    assert rows[-1][0].t_s < 1.5 + PERIOD and sim_rig.projector.is_dark


def test_projector_error_fails_the_run_dark():
    result, _, sim_rig = run(protocol(HEAT), faults=(Fault("error", "projector", at_s=1.0),))
    assert result.exit_status == "failed" and "projector" in result.message
    assert sim_rig.projector.is_dark


def test_stop_request_aborts_dark():
    result, rows, sim_rig = run(protocol(HEAT), stop_at_s=1.5)
    assert result.exit_status == "aborted" and "test stop" in result.message
    assert rows[-1][0].safety_bits & REASONS["interrupted"] and sim_rig.projector.is_dark


def test_watchdog_darkens_a_stalled_loop():
    result, rows, sim_rig = run(protocol(HEAT), sink_delay_s=0.6, watchdog_timeout_s=0.2)
    assert result.exit_status == "failed" and "watchdog" in result.message
    assert sim_rig.projector.dark_count >= 2 and sim_rig.projector.is_dark


def test_a_slow_first_tick_does_not_trip_the_watchdog():
    """The first tick (the tracker's whole-frame acquisition, seconds on a loaded machine) runs
    before the watchdog is armed: nothing is lit before it. A stall after it still trips it."""
    proto = protocol(HEAT)
    sim_rig = SimRig(default_scene())
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    step = pipe.step
    calls = []

    def slow_first_step(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            time.sleep(3.0)  # three watchdog timeouts
        return step(*args, **kwargs)

    pipe.step = slow_first_step
    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    # 1 s: every later tick must finish within it in wall time, which a 0.2 s watchdog did not
    # give a tick on a 2-core machine at load 30 (it tripped there on a tick that was merely slow)
    result = Loop(rig, pipe, watchdog_timeout_s=1.0).run()
    assert result.exit_status == "completed", result.message
    assert len(calls) > 40


def test_a_run_compiles_nothing_once_the_rig_and_the_pipeline_are_built():
    """Every compiled kernel the loop uses (the simulator's, the cameras' maps, the pipeline's)
    is compiled or loaded when the rig and the pipeline are built, never in a tick: a compile
    there (seconds, the first time after installation) would trip the 2 s watchdog. A run
    through a lit ramp, the snap (rod dynamics) and a hold, with numba's compile events
    recorded."""
    from numba.core import event

    proto = protocol([{"hold": 1.0}, {"ramp_to": 3.5, "rate": 0.25, "until": "snap-down"}, {"hold": 1.0}])
    sim_rig = SimRig(default_scene())
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    with event.install_recorder("numba:compile") as recorder:
        result = Loop(rig, pipe, sinks=(), stop=StopRequest()).run()
    assert result.exit_status == "completed" and len(result.snaps) == 1
    compiled = sorted({str(e.data.get("dispatcher")) for _, e in recorder.buffer})
    assert not compiled, compiled


def test_operator_pause_holds_alpha_resume_carries_on_and_stop_aborts_dark():
    from labctl.loop import OperatorCommands

    proto = protocol([{"ramp_to": 2.0, "duration": 4.0}, {"hold": 4.0}])
    sim_rig = SimRig(default_scene())
    pipe = build_pipeline(proto, sim_rig.calibration, sim_rig.scene.geometry, sim_rig.projector.size_px,
                          ambient_c=sim_rig.scene.heat.ambient_c)
    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    commands = OperatorCommands()
    rows = []

    class Operator:
        def tick(self, k, out, timing, visible, thermal):
            rows.append((k, out.alpha_per_L, sim_rig.projector.is_dark))
            if k == 9:
                commands.submit("pause")
            elif k == 30:
                commands.submit("resume")
            elif k == 40:
                commands.submit("stop")

    loop = Loop(rig, pipe, sinks=(Operator(),), commands=commands)
    result = loop.run()
    alpha = {k: a for k, a, _ in rows}
    # the pause is taken at the start of tick 10: from then on alpha is held
    assert alpha[9] > alpha[8] > 0
    assert all(alpha[k] == alpha[10] for k in range(10, 31)) and abs(alpha[31] - alpha[10]) < 1e-12
    # resumed at tick 31: the ramp (0.5/L per s) goes on from where it was held, not from
    # where the loop's time is
    assert abs(alpha[32] - alpha[31] - 0.5 * PERIOD) < 1e-9 and abs(alpha[33] - alpha[32] - 0.5 * PERIOD) < 1e-9
    # stopped at tick 41: aborted, dark, by the operator
    assert result.exit_status == "aborted" and "operator" in result.message
    assert result.ticks == 42 and sim_rig.projector.is_dark
    assert [c for _, c, _ in loop.command_log] == ["pause", "resume", "stop"]
    import pytest as _pytest
    with _pytest.raises(ValueError, match="unknown command 'light'"):
        commands.submit("light")


def test_a_run_held_dark_most_of_the_time_ends_failed_and_says_why():
    # the thermal camera goes stale for good 1 s into a 6 s programme: every later tick is dark
    result, rows, sim_rig = run(protocol(HEAT), faults=(Fault("stale", "thermal", at_s=1.0),))
    dark = sum(out.dark for out, _ in rows)
    assert result.dark_ticks == dark and dark > 0.5 * result.ticks
    assert result.exit_status == "failed"
    assert "held dark" in result.message and "thermal-stale" in result.message
    assert result.summary()["dark_ticks"] == dark
    # a short stale spell stays a completed run
    result, rows, _ = run(protocol(HEAT), faults=(Fault("stale", "thermal", at_s=2.0, until_s=2.8),))
    assert result.exit_status == "completed" and 0 < result.dark_ticks < 0.25 * result.ticks


@pytest.mark.parametrize("device", ["thermal", "projector"])
def test_a_device_error_leaves_a_final_dark_tick_in_the_record(device):
    fault = (Fault("error", device, at_s=1.5, error="timeout") if device == "thermal"
             else Fault("error", device, at_s=1.5))
    result, rows, sim_rig = run(protocol(HEAT), faults=(fault,))
    assert result.exit_status == "failed"
    assert any(o.lit.any() for o, _ in rows[:-1])  # the run was lighting before the fault
    final, projector_dark = rows[-1]
    assert final.dark and final.abort and not final.lit.any() and not final.mask.any()
    assert final.safety_bits & REASONS["device-error"] and projector_dark
