"""The qualitative outcome of the mode-1 experiment (PHYSICS.md section 7: the centre height
vanishes continuously, without a snap) in the simulated rig, on a fast version of
examples/protocols/mode1_continuous.yaml (default scene; the controller holding the mode-0
content with its trim on the measured realisation and spread switching thresholds,
control.hold_mode0, mode0_trim_s, switch_spread_k; the thermal frame sampled on the track at
its own exposure, and the decisions held through the thermal camera's flat-field correction).
One transition: the arch leaves the up state continuously near the threshold and, the trim
holding the realised mode-0 part slightly up-favouring, comes back to it the same way on the
ramp down (docs/loop.md, "Mode 1 now")."""

import json
from pathlib import Path

from labctl.cli import main

ROOT = Path(__file__).resolve().parent.parent
MODE1_CONTINUOUS_PER_L = 2.062  # shallow theory, 18.825 sqrt(eps) at eps = 1.2 % (PHYSICS.md section 3)


def test_mode1_leaves_the_up_state_continuously_near_the_threshold(tmp_path):
    out = tmp_path / "s.json"
    code = main(["sim", str(ROOT / "bench/protocols/mode1_fast.yaml"), "--quiet", "--summary-json", str(out)])
    s = json.loads(out.read_text())
    assert code == 0 and s["exit_status"] == "completed"
    assert s["snaps"] == []
    assert len(s["transitions"]) == 1 and s["final_state"] == "up"
    first = s["transitions"][0]
    assert (first["direction"], first["kind"]) == ("down", "continuous")
    # issue 16: within 10 % of the threshold (a ramp of 0.04/L per s through it lags a little)
    assert abs(first["alpha"] / MODE1_CONTINUOUS_PER_L - 1.0) < 0.10
