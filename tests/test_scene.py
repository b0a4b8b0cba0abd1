"""Scene files (sim.scene): defaults match the lab's rig, examples load, bad files name file/field/value."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from labctl.errors import ConfigError
from labctl.frames import FfcState
from labctl.bc import BC
from sim.faults import Fault
from sim.material import default_kbar_formula
from sim.optics import default_rig_optics
from sim.scene import FfcSchedule, build_optics, default_scene, load_scene, scene_from_mapping

ROOT = Path(__file__).resolve().parents[1]
SCENES = ROOT / "examples" / "scenes"


def _fields_equal(a, b, path=""):
    """Recursively compare two scenes' dataclass trees; returns the differing paths."""
    out = []
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        for f in dataclasses.fields(a):
            out += _fields_equal(getattr(a, f.name), getattr(b, f.name), f"{path}.{f.name}")
        return out
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return [] if np.array_equal(a, b) else [path]
    if hasattr(a, "temps_c"):  # KbarCurve
        ok = np.array_equal(a.temps_c, b.temps_c) and np.array_equal(a.kbars_per_L, b.kbars_per_L)
        return [] if ok else [path]
    return [] if a == b else [path]


def test_defaults_are_the_lab_rig():
    sc = default_scene()
    g = sc.geometry
    assert (g.length_mm, g.thickness_mm, g.width_mm, g.eps) == (40.0, 0.6, 3.5, 0.012)
    assert sc.bc is BC.CLAMPED and sc.initial_state == "up"
    assert sc.span_mm == pytest.approx(39.52)
    assert (sc.optics.visible.width_px, sc.optics.visible.height_px) == (1920, 1080)
    assert (sc.optics.thermal.width_px, sc.optics.thermal.height_px) == (160, 120)
    assert (sc.optics.projector.width_px, sc.optics.projector.height_px) == (1920, 1080)
    assert sc.visible.fps == 50.0 and sc.thermal.fps == 8.7
    assert sc.projector.light.full_power_w_m2 == 7500.0
    assert sc.thermal.settings.netd_k == 0.05
    assert sc.thermal.ffc.period_s == 180.0 and sc.thermal.ffc.duration_s == 2.0
    assert sc.shape.model == "auto"
    # the default curve: -5.2/L at room temperature, ~0 hot (PHYSICS.md section 1)
    k = sc.kbar_curve.kbar(np.array([22.0, 47.5, 65.0])).value
    np.testing.assert_allclose(k, default_kbar_formula([22.0, 47.5, 65.0]), atol=2e-4)
    assert k[0] == pytest.approx(-5.2, abs=1e-3)
    # bending time of the default strip (sim.rod_units)
    assert sc.mechanics.bending_time_s == pytest.approx(0.177, abs=1e-3)


def test_build_optics_is_the_default_rig():
    ours = build_optics(default_scene())
    ref = default_rig_optics()
    for name in ("visible", "thermal", "projector"):
        a, b = getattr(ours, name), getattr(ref, name)
        np.testing.assert_array_equal(a.homography.matrix, b.homography.matrix)
        assert a.shape == b.shape
    assert ours.clamps == ref.clamps and ours.span_mm == ref.span_mm


def test_default_example_spells_out_the_defaults():
    from_file = load_scene(SCENES / "default.yaml")
    assert _fields_equal(from_file, default_scene()) == [".file"]


def test_other_examples():
    large = load_scene(SCENES / "large_eps.yaml")
    assert large.eps == 0.15 and large.shape.model == "auto"
    theory = load_scene(SCENES / "theory_only.yaml")
    assert not theory.visible.render and not theory.thermal.render
    assert theory.shape.model == "shallow"


def test_kbar_curve_from_file_and_embedded(tmp_path):
    csv = ROOT / "examples" / "calibration" / "kbar_T_default.csv"
    p = tmp_path / "s.yaml"
    p.write_text(f"material: {{kbar_curve: {csv}}}\n")
    sc = load_scene(p)
    assert sc.kbar_curve_source == str(csv)
    assert sc.kbar_curve.kbar(22.0).value == pytest.approx(-5.2, abs=1e-3)
    # relative paths resolve against the scene's folder
    (tmp_path / "c.csv").write_text(csv.read_text())
    p.write_text("material: {kbar_curve: c.csv}\n")
    assert load_scene(p).kbar_curve.n_points == sc.kbar_curve.n_points
    emb = {"material": {"kbar_curve": {"version": 1, "kind": "kbar_curve", "strip_id": "S1", "date": "2026-01-02",
                                       "temperatures_c": [20, 40, 70], "kbar_per_L": [-4.0, -2.0, 0.0]}}}
    sc = scene_from_mapping(emb, "x.yaml")
    assert sc.kbar_curve.kbar(40.0).value == pytest.approx(-2.0)


def test_sections_override_and_derive():
    sc = scene_from_mapping({"seed": 7, "strip": {"eps": 0.05, "apparent_width_mm": 0.7},
                             "optics": {"thermal": {"width_px": 640, "height_px": 480}},
                             "visible": {"rendering": {"dtype": "uint16", "psf_sigma_px": 0.0}},
                             "heat": {"clamp_temp_c": [25.0, 30.0]},
                             "faults": [{"kind": "stale", "device": "visible", "at_s": 1.0, "until_s": 2.0}]})
    assert sc.visible.settings.seed == 7 and sc.thermal.settings.seed == 8
    assert sc.visible.settings.apparent_width_mm == 0.7 == sc.thermal.settings.apparent_width_mm
    assert sc.visible.settings.dtype == "uint16" and sc.visible.settings.psf_sigma_px == 0.0
    # a bigger thermal camera keeps the field of view (14 px/mm at 640 px)
    assert sc.optics.thermal.px_per_mm == pytest.approx(14.0)
    assert sc.optics.visible.target_mm == pytest.approx((0.5 * 40.0 * 0.95, 0.0))
    assert sc.heat.clamp_temp_c == (25.0, 30.0)
    assert sc.faults == (Fault("stale", "visible", 1.0, 2.0),)


@pytest.mark.parametrize("data, field, value", [
    ({"strip": {"epss": 0.01}}, "strip.epss", 0.01),  # typo
    ({"strip": {"eps": 0.9}}, "strip.eps", 0.9),
    ({"strip": {"eps": "big"}}, "strip.eps", "big"),
    ({"strip": {"bc": "glued"}}, "strip.bc", "glued"),
    ({"strip": {"initial_state": "sideways"}}, "strip.initial_state", "sideways"),
    ({"shape": {"model": "magic"}}, "shape.model", "magic"),
    ({"shape": {"rod_dt": 0.5}}, "shape.rod_dt", 0.5),
    ({"heat": {"n_cells": 2}}, "heat.n_cells", 2),
    ({"heat": {"scheme": "euler"}}, "heat.scheme", "euler"),
    ({"heat": {"clamp_temp_c": [20, 30, 40]}}, "heat.clamp_temp_c", [20, 30, 40]),
    ({"material": {"absorptance": 1.5}}, "material.absorptance", 1.5),
    ({"material": {"kbar_curve": "no/such/file.csv"}}, "material.kbar_curve", "no/such/file.csv"),
    ({"visible": {"rendering": {"exposure_fraction": 2.0}}}, "visible.rendering.exposure_fraction", 2.0),
    ({"visible": {"rendering": {"seed": 3}}}, "visible.rendering.seed", 3),
    ({"visible": {"fps": 0}}, "visible.fps", 0),
    ({"thermal": {"rendering": {"mixing": "average"}}}, "thermal.rendering.mixing", "average"),
    ({"thermal": {"ffc": {"period_s": 3.0}}}, "thermal.ffc.period_s", 3.0),
    ({"thermal": {"ffc": {"times_s": [10, -1]}}}, "thermal.ffc.times_s[1]", -1.0),
    ({"optics": {"visible": {"yaw_deg": 80}}}, "optics.visible.yaw_deg", 80),
    ({"optics": {"projector": {"width_px": 1280}}}, "optics.projector.width_px", 1280),
    ({"faults": [{"kind": "stale", "device": "projector"}]}, "faults[0].device", "projector"),
    ({"faults": [{"kind": "occlude", "device": "visible", "rect_mm": [5, 1, 0, 2]}]}, "faults[0].rect_mm",
     [5, 1, 0, 2]),
    ({"kind": "protocol"}, "kind", "protocol"),
    ({"version": 9}, "version", 9),
])
def test_bad_fields_name_file_field_and_value(data, field, value):
    with pytest.raises(ConfigError) as info:
        scene_from_mapping(data, "bad.yaml")
    err = info.value
    assert err.file == "bad.yaml"
    assert err.field == field
    assert err.value == value or (isinstance(err.value, list) and err.value == value)
    assert "bad.yaml" in str(err) and field in str(err)


def test_bad_files(tmp_path):
    p = tmp_path / "broken.yaml"
    p.write_text("strip: {eps: [0.01\n")
    with pytest.raises(ConfigError, match="broken.yaml.*not valid YAML"):
        load_scene(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_scene(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_scene(tmp_path / "missing.yaml")


def test_impossible_initial_state_is_a_config_error():
    from sim.world import World

    sc = scene_from_mapping({"strip": {"bc": "mixed", "initial_state": "down"}, "thermal": {"render": False}},
                            "mixed.yaml")
    with pytest.raises(ConfigError) as info:
        World(sc)
    assert info.value.field == "strip.initial_state" and "no stable down state" in str(info.value)


def test_ffc_schedule_states():
    ffc = FfcSchedule(times_s=(10.0,), period_s=None, duration_s=2.0, imminent_s=2.0)
    expect = {0.0: FfcState.COMPLETE, 7.9: FfcState.COMPLETE, 8.0: FfcState.IMMINENT, 9.99: FfcState.IMMINENT,
              10.0: FfcState.IN_PROGRESS, 11.99: FfcState.IN_PROGRESS, 12.0: FfcState.COMPLETE}
    for t, state in expect.items():
        assert ffc.state_at(t) is state, t
    periodic = FfcSchedule(period_s=180.0, first_s=60.0, startup=True)
    assert periodic.starts_until(500.0) == [0.0, 60.0, 240.0, 420.0]
    assert periodic.state_at(1.0) is FfcState.IN_PROGRESS and periodic.state_at(3.0) is FfcState.COMPLETE
    assert periodic.state_at(239.0) is FfcState.IMMINENT
    assert (FfcSchedule(period_s=None, startup=True, duration_s=1.0, imminent_s=0.0).state_at(0.5)
            is FfcState.IN_PROGRESS)
