"""On a scene that renders no frames, truth perception reports the thermal frame's state as
thermal sampling reads it (labctl.perception.thermal.frame_condition): the flat-field
correction announced ("ffc-imminent") and in progress (stale, frozen), so the pipeline holds
its last cycle of light through an announced FFC (PipelineSettings.ffc_hold_s) instead of
going dark, as it does on the rendered rig."""

from pathlib import Path

import yaml

from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.frames import FfcState
from labctl.loop import Loop, Rig
from labctl.perception import PerceptionConfig
from labctl.protocol import parse_protocol
from labctl.safety import REASONS
from sim.devices import SimRig
from sim.scene import scene_from_mapping
from sim.truth_perception import TruthPerception

ROOT = Path(__file__).resolve().parent.parent
THEORY_ONLY = ROOT / "examples/scenes/theory_only.yaml"
FFC_START_S = 4.0
FFC_DURATION_S = 2.0


def _rig_with_an_early_ffc():
    """The theory-only scene's rig with one FFC at FFC_START_S (announced 2 s ahead) and a
    pipeline on its truth for: step to 1.5/L, hold 8 s. The over-temperature limit is high
    enough (120 C) that the hold's conservative prediction (twice the fastest heating rate
    measured, ~9 K/s here, over the 2 s freeze) stays below it to the freeze's end."""
    data = yaml.safe_load(THEORY_ONLY.read_text())
    data["thermal"] = {**data["thermal"], "ffc": {"times_s": [FFC_START_S], "period_s": None,
                                                  "duration_s": FFC_DURATION_S, "imminent_s": 2.0}}
    sim_rig = SimRig(scene_from_mapping(data, str(THEORY_ONLY)))
    proto = parse_protocol(Section({"protocol": "t", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"step_to": 1.5}, {"hold": 8.0}],
                                    "limits": {"max_temp_c": 120.0}}, "t.yaml"))
    geo, cal = sim_rig.scene.geometry, sim_rig.calibration
    perceive = TruthPerception(sim_rig, cal, geo, PerceptionConfig())
    pipe = build_pipeline(proto, cal, geo, sim_rig.projector.size_px, ambient_c=sim_rig.scene.heat.ambient_c,
                          perceive=perceive)
    return sim_rig, pipe


def test_truth_perception_reads_the_ffc_from_the_frame_and_the_pipeline_holds_through_it():
    sim_rig, pipe = _rig_with_an_early_ffc()
    perceive = pipe.perceive
    samples = []

    def perceive_and_keep(visible, thermal, prev_track, thermal_state):
        got = perceive(visible, thermal, prev_track, thermal_state)
        samples.append((thermal.ffc_state, bool(thermal.frozen), got[2]))
        return got

    pipe.perceive = perceive_and_keep
    outs = []

    class Keep:
        def tick(self, k, out, timing, visible, thermal):
            outs.append((out, pipe.state.ffc_hold_ticks))

    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    result = Loop(rig, pipe, sinks=(Keep(),)).run()
    assert result.exit_status == "completed", result
    assert len(outs) == len(samples)

    announced = [k for k, (ffc, _, sample) in enumerate(samples) if ffc is FfcState.IMMINENT and sample.fresh]
    freeze = [k for k, (ffc, _, _) in enumerate(samples) if ffc is FfcState.IN_PROGRESS]
    assert announced and len(freeze) >= 15  # 2 s at the loop's ~9 Hz
    # a fresh frame that announces the FFC carries the flag thermal sampling gives it
    assert all("ffc-imminent" in samples[k][2].flags for k in announced)
    # a frame of the freeze (the simulated camera flags it frozen) is stale for that reason,
    # not as a mere repeated counter, every station invalid, as thermal sampling says
    for k in freeze:
        _, frozen, sample = samples[k]
        assert frozen and not sample.fresh and sample.stale_reason == "frozen"
        assert sample.flags == ("stale",) and not sample.valid.any()
    # the announced freeze is held (the last cycle of light shown again), not dark: it lasts
    # 2 s, within the protocol's default ffc_hold_s (3 s)
    assert not any(outs[k][0].dark or outs[k][0].safety_bits & REASONS["thermal-stale"] for k in freeze)
    assert outs[freeze[-1]][1] == len(freeze) and any(outs[k][0].lit.any() for k in freeze)
