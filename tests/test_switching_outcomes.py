"""The qualitative outcomes of the continuous-switching experiments (PHYSICS.md section 7) in the
simulated rig, on fast versions of examples/protocols/continuous_switching*.yaml (default scene,
the controller holding the mode-0 content, control.hold_mode0): the route around the critical
point goes from up to down without a snap; the route inside the bistable region snaps down and
stays down."""

import json
from pathlib import Path

from labctl.cli import main

ROOT = Path(__file__).resolve().parent.parent


def _summary(tmp_path, protocol: str) -> dict:
    out = tmp_path / "s.json"
    code = main(["sim", str(ROOT / "bench/protocols" / protocol), "--quiet", "--summary-json", str(out)])
    s = json.loads(out.read_text())
    assert code == 0 and s["exit_status"] == "completed"
    return s


def test_the_route_around_the_critical_point_ends_down_without_a_snap(tmp_path):
    s = _summary(tmp_path, "continuous_switching_fast.yaml")
    assert s["snaps"] == []
    assert [(t["direction"], t["kind"]) for t in s["transitions"]] == [("down", "continuous")]
    assert s["final_state"] == "down"


def test_the_route_inside_the_bistable_region_snaps_down_once_and_stays_down(tmp_path):
    s = _summary(tmp_path, "continuous_switching_inside_fast.yaml")
    assert [(t["direction"], t["kind"]) for t in s["transitions"]] == [("down", "snap")]
    assert s["final_state"] == "down"
    # shallow theory of binary mode 0 from the up state: 2.233/L; a fast ramp (0.1/L per s) lags
    assert 2.233 * 0.85 < s["snaps"][0]["alpha"] < 2.233 * 1.25
