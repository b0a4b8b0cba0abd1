"""The calibration set written by `labctl calibrate all` drives `labctl sim`; a drifted
projector mapping is refused by the start-of-run drift check, and a kbar(T) fit over its
limits by the loader."""

import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from labctl.calibration_files import CalibrationRejected, load_calibration_set
from labctl.cli import main

ROOT = Path(__file__).resolve().parents[1]
SHORT = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program: [{hold: 0.5}, {ramp_to: 1.5, rate: 1.0}, {hold: 1.0}]
"""


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    cal = tmp_path_factory.mktemp("cal") / "set"
    assert main(["calibrate", "all", "--rig", str(ROOT / "examples/rigs/sim.yaml"), "--out", str(cal)]) == 0
    return cal


def copy(cal, tmp_path):
    out = tmp_path / "set"
    shutil.copytree(cal, out)
    return out


def test_measured_calibration_runs_and_drift_is_refused(calibrated, tmp_path, capsys):
    cal = copy(calibrated, tmp_path)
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


def test_kbar_fit_over_its_limit_is_refused(calibrated, tmp_path):
    cal = copy(calibrated, tmp_path)
    load_calibration_set(cal)  # accepted as written
    report = cal / "kbar_T.report.yaml"
    data = yaml.safe_load(report.read_text())
    data["residuals"]["rms_per_L"] = 10 * data["limits"]["rms_per_L"]
    report.write_text(yaml.safe_dump(data, sort_keys=False))
    with pytest.raises(CalibrationRejected, match="rms_per_L"):
        load_calibration_set(cal)


def test_a_real_rigs_dry_run_with_an_accepted_set_checks_reach_from_the_rooms_ambient(calibrated, tmp_path,
                                                                                      capsys):
    # the lab rig's file with its calibration.dir pointed at a measured set: no devices here,
    # but the set is accepted and the programme's reach is judged from 22 C (a real rig's
    # file that gives no ambient_c; run.rig_ambient_c)
    text = (ROOT / "examples/rigs/lab.yaml").read_text()
    assert "calibration: {dir: calibration/}" in text
    rig = tmp_path / "lab.yaml"
    rig.write_text(text.replace("calibration: {dir: calibration/}", f"calibration: {{dir: {calibrated}}}"))
    proto = ROOT / "examples/protocols/central70_hysteresis.yaml"
    assert main(["run", str(proto), "--rig", str(rig), "--dry-run"]) == 1  # the devices are missing
    out = capsys.readouterr().out
    assert f"calibration {calibrated}: accepted" in out
    assert "reachable: kbar from" in out and "(ambient 22.0 C)" in out
    assert "every target of the programme is reachable" in out
