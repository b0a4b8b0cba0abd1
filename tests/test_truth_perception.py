"""Scenes that render no frames run closed loop on the world's truth (sim.truth_perception):
the track is the true centreline, the temperature the true one, and the loop behaves as the
theory says, with nothing rendered."""

import json
from pathlib import Path

import numpy as np

from labctl.cli import main
from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.loop import Loop, Rig
from labctl.perception import PerceptionConfig
from labctl.protocol import parse_protocol
from sim.devices import SimRig
from sim.scene import load_scene
from sim.truth_perception import TruthPerception

ROOT = Path(__file__).resolve().parent.parent
THEORY_ONLY = ROOT / "examples/scenes/theory_only.yaml"


def _step_then_hold_on_the_truth_scene(**pipeline_options):
    """The theory-only scene's rig and a pipeline on its truth for: step to 1.5/L, hold 3 s."""
    sim_rig = SimRig(load_scene(THEORY_ONLY))
    proto = parse_protocol(Section({"protocol": "t", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"step_to": 1.5}, {"hold": 3.0}]}, "t.yaml"))
    geo, cal = sim_rig.scene.geometry, sim_rig.calibration
    perceive = TruthPerception(sim_rig, cal, geo, PerceptionConfig())
    pipe = build_pipeline(proto, cal, geo, sim_rig.projector.size_px, ambient_c=sim_rig.scene.heat.ambient_c,
                          perceive=perceive, **pipeline_options)
    return sim_rig, pipe


def test_truth_perception_hands_the_pipeline_the_worlds_truth():
    sim_rig, pipe = _step_then_hold_on_the_truth_scene()
    geo, cal, perceive = sim_rig.scene.geometry, sim_rig.calibration, pipe.perceive
    seen = []

    class Check:
        def tick(self, k, out, timing, visible, thermal):
            assert visible.image.size == 0  # nothing rendered
            truth = sim_rig.visible.truth_for(visible, pixels=False)
            xy_true = np.stack([np.interp(pipe.stations, truth.s, truth.xy_mm[:, i]) for i in (0, 1)], axis=1)
            # the track is the true centreline, projected (to the camera model's round-off)
            assert np.allclose(out.track.xy_px, cal.visible.world_to_pixel(xy_true), atol=1e-9)
            assert out.track.valid.all() and out.track.found
            # the temperature is valid but where thermal sampling flags "clamp": the ends only,
            # the last ~1.0-1.2 mm at each clamp (2.5 + 1 thermal px of 0.29 mm)
            assert np.array_equal(out.temp_valid, ~perceive.near_clamp(xy_true))
            inside = np.flatnonzero(out.temp_valid)
            assert out.temp_valid[inside[0]:inside[-1] + 1].all()
            end_mm = (0.5 - np.abs(pipe.stations[[inside[0], inside[-1]]])) * geo.length_mm
            assert np.all((0.8 < end_mm) & (end_mm < 1.5)), end_mm
            t_true = np.interp(pipe.stations, *(lambda t: (t.s, t.temp_c))(sim_rig.thermal.truth_for(thermal, False)))
            assert np.allclose(out.temp_c, t_true, atol=1e-12)
            # the shape measure of exact points: the true centre height to the fit's accuracy
            assert abs(out.centre_height_L - truth.centre_height_mm / geo.length_mm) < 2e-4
            seen.append(out.lit.any())

    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    result = Loop(rig, pipe, sinks=(Check(),)).run()
    assert result.exit_status == "completed" and any(seen)


def test_labctl_sim_on_the_theory_only_scene_snaps_like_the_rendered_rig(tmp_path):
    summary = tmp_path / "s.json"
    code = main(["sim", str(ROOT / "bench/protocols/central70_fast.yaml"), "--scene", str(THEORY_ONLY), "--quiet",
                 "--summary-json", str(summary)])
    s = json.loads(summary.read_text())
    assert code == 0 and s["exit_status"] == "completed"
    kinds = [(t["direction"], t["kind"]) for t in s["transitions"]]
    assert kinds == [("down", "snap"), ("up", "snap")] and s["final_state"] == "up"
    # a fast ramp (0.1/L per s) lags: each snap within 25 % beyond theory's 2.357/L
    down, up = s["snaps"][0]["alpha"], s["snaps"][1]["alpha"]
    assert 2.357 * 0.9 < down < 2.357 * 1.25 and -2.357 * 1.25 < up < -2.357 * 0.9


def test_a_high_rate_recording_on_a_scene_that_renders_no_frames_is_refused(tmp_path, capsys):
    proto = tmp_path / "hr.yaml"
    proto.write_text((ROOT / "bench/protocols/central70_fast.yaml").read_text().replace(
        "recording: {frames: true}", "recording: {frames: true, high_rate_visible_fps: 9.0}"))
    assert "high_rate_visible_fps: 9.0" in proto.read_text()
    code = main(["sim", str(proto), "--scene", str(THEORY_ONLY), "--quiet", "--out", str(tmp_path / "s.h5")])
    err = capsys.readouterr().err
    assert code != 0
    assert "recording.high_rate_visible_fps" in err and "renders no frames" in err and "hr.yaml" in err
    assert not (tmp_path / "s.h5").exists()


def test_the_loop_lights_the_truth_scene_station_by_station_without_a_mask():
    """Loop(station_light=True) with a pipeline that draws no mask: every tick hands the
    projector the lit stations (no image reaches the world), and the strip heats by exactly
    the light of the stations lit."""
    sim_rig, pipe = _step_then_hold_on_the_truth_scene(draw_mask=False)
    outs = []

    class Keep:
        def tick(self, k, out, timing, visible, thermal):
            assert out.mask is None
            assert sim_rig.world.projector_image is None  # the world never sees an image
            outs.append(out)

    rig = Rig("sim", sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    result = Loop(rig, pipe, sinks=(Keep(),), station_light=True).run()
    assert result.exit_status == "completed"
    assert any(o.lit.any() for o in outs) and sim_rig.projector.flip_count > 0
    assert sim_rig.projector.last_image is None and sim_rig.world.energy().absorbed_j > 0.0
    light = pipe.station_light(outs[-1])
    assert (np.array_equal(light.level > 0, outs[-1].lit)
            and np.all(light.level[outs[-1].lit] == pipe.levels[outs[-1].lit]))
