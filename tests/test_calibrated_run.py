"""The calibration set written by `labctl calibrate all` drives `labctl sim`, and a drifted
projector mapping is refused by the start-of-run drift check."""

from pathlib import Path

import numpy as np
import yaml

from labctl.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHORT = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program: [{hold: 0.5}, {ramp_to: 1.5, rate: 1.0}, {hold: 1.0}]
"""


def test_measured_calibration_runs_and_drift_is_refused(tmp_path, capsys):
    cal = tmp_path / "cal"
    assert main(["calibrate", "all", "--rig", str(ROOT / "examples/rigs/sim.yaml"), "--out", str(cal)]) == 0
    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    capsys.readouterr()
    assert main(["sim", str(proto), "--calibration", str(cal), "--quiet"]) == 0
    assert "drift check" in capsys.readouterr().out

    # shift the projector's mapping by 3 projector px: the rig no longer matches the file
    f = cal / "projector.yaml"
    data = yaml.safe_load(f.read_text())
    h = np.asarray(data["homography_mm_to_px"], dtype=float)
    h[0] += 3.0 * h[2]
    data["homography_mm_to_px"] = h.tolist()
    f.write_text(yaml.safe_dump(data, sort_keys=False))
    assert main(["sim", str(proto), "--calibration", str(cal), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "drift check failed" in err and err.count("\n") == 1
