"""A dry run makes every check the run makes: what ``labctl sim|run --dry-run`` passes, the
run does not refuse, and the dry run reports what the run will use (its calibration's kbar(T)
curve, its thresholds against the programme)."""

from pathlib import Path

import pytest

from labctl.cli import main

ROOT = Path(__file__).resolve().parents[1]
SIM_RIG = str(ROOT / "examples/rigs/sim.yaml")


def _default_protocol_text() -> str:
    from labctl.cli import _experiment as X

    return X.default_protocol_path().read_text()


@pytest.mark.parametrize("profile", ["{name: mode1}", "{name: rect, width: 0.3, offset: 0.2}"])
def test_a_dry_run_refuses_the_asymmetric_profile_a_mirrored_run_refuses(tmp_path, capsys, profile):
    base = _default_protocol_text()
    assert "{name: rect, width: 0.7}" in base and "mirror: true" in base
    proto = tmp_path / "p.yaml"
    proto.write_text(base.replace("{name: rect, width: 0.7}", profile))
    assert main(["sim", str(proto), "--quiet"]) == 2  # the run refuses it before it starts
    run_err = capsys.readouterr().err
    assert "control.mirror: the profiles are not mirror-symmetric" in run_err
    assert main(["sim", str(proto), "--dry-run"]) == 2
    assert capsys.readouterr().err == run_err
    assert main(["run", str(proto), "--rig", SIM_RIG, "--dry-run"]) == 1
    out = capsys.readouterr().out.splitlines()
    refused = [line for line in out if line.startswith("the run would be refused:")]
    assert len(refused) == 1 and "control.mirror: the profiles are not mirror-symmetric" in refused[0], out
    assert out[-1] == "dry run: PROBLEMS found (see above)"


def test_the_pipeline_and_the_dry_run_share_one_mirror_check():
    import numpy as np

    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.errors import ConfigError
    from labctl.pipeline import check_profiles
    from labctl.protocol import load_protocol
    from labctl.strip import StripGeometry

    protocol = load_protocol(X.default_protocol_path())
    stations = StripGeometry().stations(41)
    q = _predictions.profiles_at(protocol, stations)
    assert np.array_equal(check_profiles(protocol, q, stations), q)
    with pytest.raises(ConfigError, match="control.mirror"):
        check_profiles(protocol, q + 0.01 * stations, stations)
    with pytest.raises(ValueError, match="shape"):
        check_profiles(protocol, q[:, 1:], stations)


def test_a_dry_run_refuses_the_live_address_the_run_refuses(capsys):
    assert main(["sim", "--live", "abc", "--quiet"]) == 2
    run_err = capsys.readouterr().err
    assert run_err == "labctl: error: --live abc: expected [HOST:]PORT with PORT in 0..65535\n"
    assert main(["sim", "--live", "abc", "--dry-run"]) == 2
    assert capsys.readouterr().err == run_err
    proto = str(ROOT / "examples/protocols/central70_hysteresis.yaml")
    assert main(["run", proto, "--rig", SIM_RIG, "--live", "abc", "--dry-run"]) == 1
    out = capsys.readouterr().out.splitlines()
    assert "the run would be refused: --live abc: expected [HOST:]PORT with PORT in 0..65535" in out
    assert main(["run", proto, "--rig", SIM_RIG, "--live", "127.0.0.1:0", "--dry-run"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "dry run: every check passed"


def _calibration_set(folder: Path, temps_c, kbars_per_L) -> Path:
    """A calibration set as `labctl calibrate all` writes it: the default scene's true
    mappings, and the kbar(T) curve through (temps_c, kbars_per_L) with its fit report."""
    import numpy as np
    import yaml

    from labctl.calibration_files import Header, now_iso, save_plane_camera
    from labctl.kbar_curve import KbarCurve
    from sim.devices import ideal_calibration
    from sim.scene import default_scene

    folder.mkdir()
    cal = ideal_calibration(default_scene())
    for name in ("visible", "thermal", "projector"):
        save_plane_camera(folder / f"{name}.yaml", getattr(cal, name), cal.headers[name])
    KbarCurve(np.asarray(temps_c, float), np.asarray(kbars_per_L, float), strip_id="test",
              date=now_iso()[:10]).save(folder / "kbar_T.yaml")
    report = Header("kbar-calibration", "kbar_T", now_iso(), "test", {"rms_per_L": 0.001}, {"rms_per_L": 0.05})
    (folder / "kbar_T.report.yaml").write_text(yaml.safe_dump(report.to_dict(), sort_keys=False))
    return folder


def test_the_sim_dry_run_judges_the_limits_on_the_calibration_the_run_uses(tmp_path, capsys):
    import numpy as np

    from sim.scene import default_scene

    temps = np.linspace(22.0, 75.0, 12)  # the range `labctl calibrate all` measures on the simulated rig
    cal = _calibration_set(tmp_path / "cal", temps, default_scene().kbar_curve.kbar(temps).value)
    proto = str(ROOT / "examples/protocols/mode1_continuous.yaml")
    assert main(["sim", proto, "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert any(line.startswith("material: kbar(T) calibrated over 10-100 C") for line in out)
    assert not any(line.startswith("WARNING") for line in out)
    assert main(["sim", proto, "--calibration", str(cal), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    material = [line for line in out if line.startswith("material: kbar(T) calibrated over")]
    assert len(material) == 1 and "over 22-75 C" in material[0], out
    warn = [line for line in out if line.startswith("WARNING: limits.max_temp_c 85 C is above the kbar(T) curve's "
                                                    "calibrated range (22-75 C)")]
    assert len(warn) == 1, out


def test_the_sim_run_refuses_what_its_calibration_cannot_reach_and_the_dry_run_says_so(tmp_path, capsys):
    # a strip that only reaches from -5.2/L to -4.7/L: the central-70% loop's +-3.5/L is out of reach
    cal = _calibration_set(tmp_path / "cal", [20.0, 50.0, 100.0], [-5.2, -5.0, -4.7])
    assert main(["sim", "--dry-run"]) == 0
    assert "every target of the programme is reachable" in capsys.readouterr().out.splitlines()
    assert main(["sim", "--calibration", str(cal), "--dry-run"]) == 2
    out = capsys.readouterr().out.splitlines()
    assert "UNREACHABLE targets:" in out and any(line.startswith("the run would refuse to start") for line in out)
    assert main(["sim", "--calibration", str(cal), "--quiet"]) == 2
    assert "the programme asks for targets the material cannot reach" in capsys.readouterr().err


def test_the_run_dry_run_on_a_simulated_rig_takes_the_ambient_the_run_takes(tmp_path, capsys):
    (tmp_path / "warm.yaml").write_text("version: 1\nkind: scene\nname: warm\nheat: {ambient_c: 30}\n")
    rig = tmp_path / "rig.yaml"
    rig.write_text("rig: warm-rig\nbackend: sim\nscene: warm.yaml\n")  # no ambient_c: the scene's (run.open_rig)
    proto = str(ROOT / "examples/protocols/central70_hysteresis.yaml")
    assert main(["run", proto, "--rig", str(rig), "--dry-run"]) == 0
    reach = [line for line in capsys.readouterr().out.splitlines() if line.startswith("reachable:")]
    assert len(reach) == 1 and "(ambient 30.0 C)" in reach[0], reach


def test_the_calibrated_range_is_printed_to_a_tenth_of_a_degree(tmp_path, capsys):
    import numpy as np

    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.kbar_curve import KbarCurve
    from labctl.protocol import load_protocol
    from sim.scene import default_scene

    temps = np.linspace(22.0072, 75.0087, 12)  # the range `labctl calibrate all` measured on the simulated rig
    kbars = default_scene().kbar_curve.kbar(temps).value
    cal = _calibration_set(tmp_path / "cal", temps, kbars)
    assert main(["sim", "--calibration", str(cal), "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    material = [line for line in out if line.startswith("material:")]
    warn = [line for line in out if line.startswith("WARNING:")]
    assert len(material) == 1 and material[0].startswith("material: kbar(T) calibrated over 22-75 C (kbar"), out
    assert "65-75 C adds" in material[0]
    assert len(warn) == 1 and "calibrated range (22-75 C): the loop knows no kbar(T) above 75 C;" in warn[0], out
    # the run's warning is the same text
    protocol = load_protocol(X.default_protocol_path())
    assert _predictions.limit_warnings(protocol, KbarCurve(temps, kbars)) == [warn[0].removeprefix("WARNING: ")]
    curve = KbarCurve(np.array([21.96, 50.0, 74.94]), np.array([-5.2, -3.0, -0.1]))
    assert "calibrated range (22-74.9 C)" in _predictions.limit_warnings(protocol, curve)[0]


SHORT = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program: [{hold: 0.5}, {ramp_to: 1.5, rate: 1.0}, {hold: 1.0}]
"""


def test_the_end_of_a_recorded_run_says_its_frames_in_words(tmp_path, capsys):
    from types import SimpleNamespace

    from labctl.cli._experiment import session_frames_line

    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    assert main(["sim", str(proto), "--out", str(tmp_path / "s.h5")]) == 0
    cap = capsys.readouterr()
    frames = [line for line in cap.err.splitlines() if line.startswith("session frames:")]
    assert frames == ["session frames: whole keyframes 1 visible, 1 thermal; every region-of-interest frame passed "
                      "its check"], cap.err
    assert "{" not in cap.err and "{" not in cap.out
    regions = SimpleNamespace(keyframes={"visible": 45, "thermal": 44}, fallbacks={"visible": 0, "thermal": 3})
    assert session_frames_line(regions) == ("session frames: whole keyframes 45 visible, 44 thermal; stored whole "
                                            "where the region-of-interest check failed: 0 visible, 3 thermal")


def test_a_dry_run_without_a_calibration_says_so_once_and_names_the_folder_once(tmp_path, capsys):
    lab = (ROOT / "examples/rigs/lab.yaml").read_text()
    assert "calibration: {dir: calibration/}" in lab
    proto = str(ROOT / "examples/protocols/central70_hysteresis.yaml")
    for name, make in (("missing", lambda d: None), ("no-visible", lambda d: _calibration_set(d, [20.0, 100.0],
                                                                                              [-5.2, -0.1]))):
        folder = tmp_path / name
        make(folder)
        if folder.exists():
            (folder / "visible.yaml").unlink()
        rig = tmp_path / f"{name}.yaml"
        rig.write_text(lab.replace("calibration: {dir: calibration/}", f"calibration: {{dir: {folder}}}"))
        assert main(["run", proto, "--rig", str(rig), "--dry-run"]) == 1
        out = capsys.readouterr().out.splitlines()
        cal = [line for line in out if line.startswith("calibration")]
        assert len(cal) == 1 and cal[0].count(str(folder)) == 1, cal
        assert cal[0] == {"missing": f"calibration {folder}: REFUSED: no such calibration folder",
                          "no-visible": f"calibration {folder}: REFUSED: visible.yaml: the calibration set has "
                                        "no visible calibration"}[name]
        text = "\n".join(out)
        assert "hottest target" not in text  # the targets' temperatures come from the kbar(T) curve it lacks
        assert "safety limits: max_temp_c 85 C (projector dark above), max_on_time_s 900 s" in text
        assert [line for line in out if "kbar(T) curve" in line or "reachab" in line] == [
            "material: no kbar(T) curve (no calibration set accepted): the targets' temperatures, max_temp_c "
            "against the material and the programme's reachability cannot be checked"], out
        assert out[-1] == "dry run: PROBLEMS found (see above)"


def test_the_dry_run_notes_a_programme_that_never_reaches_the_predicted_threshold(tmp_path, capsys):
    # eps 0.15: the nonlinear threshold of the central 70% is 8.26/L; the default protocol ramps to +-3.5/L
    assert main(["sim", "--scene", str(ROOT / "examples/scenes/large_eps.yaml"), "--dry-run"]) == 0  # a note only
    out = capsys.readouterr().out.splitlines()
    notes = [line for line in out if line.startswith("NOTE:")]
    assert notes == ["NOTE: rect(width=0.7,offset=0): the programme's amplitude stays within [-3.500, +3.500]/L, "
                     "short of the predicted threshold(s) for leaving the up state +8.261/L (nonlinear), "
                     "+8.332/L (as the rig applies it, shallow): the theory predicts the arch stays up (the "
                     "material's contrast, up to 5.197/L, cannot reach any of them)"], out
    assert out.index(notes[0]) > max(i for i, line in enumerate(out) if line.startswith("theory"))
    # a threshold the material can reach: ramping further is the advice
    short_up = tmp_path / "short_up.yaml"
    short_up.write_text(_default_protocol_text().replace("ramp_to: 3.5", "ramp_to: 2.0"))
    assert main(["sim", str(short_up), "--dry-run"]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if line.startswith("NOTE")]
    assert len(notes) == 1 and notes[0].endswith("the theory predicts the arch stays up (fine for a sub-threshold "
                                                 "protocol; otherwise ramp further)"), notes
    # on the arch it was written for every example protocol reaches its thresholds, each way it goes
    for proto in sorted((ROOT / "examples/protocols").glob("*.yaml")):
        assert main(["sim", str(proto), "--dry-run"]) == 0
        assert not [line for line in capsys.readouterr().out.splitlines() if line.startswith("NOTE")], proto
    # coming back only to -2.5/L: past the ideal -2.357/L, short of the realisable -3.015/L (clamp keep-out)
    short_back = tmp_path / "short_back.yaml"
    short_back.write_text(_default_protocol_text().replace("ramp_to: -3.5", "ramp_to: -2.5"))
    assert main(["run", str(short_back), "--rig", SIM_RIG, "--dry-run"]) == 0
    notes = [line for line in capsys.readouterr().out.splitlines() if line.startswith("NOTE")]
    assert notes == ["NOTE: rect(width=0.7,offset=0): the programme's amplitude stays within [-2.500, +3.500]/L, "
                     "short of the predicted threshold(s) for leaving the down state -3.015/L (as the rig applies "
                     "it, shallow): the theory predicts the arch stays down once it has left the up state"]


def test_the_threshold_note_is_only_for_one_profile_at_fixed_weight():
    from labctl.cli import _predictions
    from labctl.protocol import load_protocol

    mixed = load_protocol(ROOT / "examples/protocols/continuous_switching.yaml")  # morphs binary modes 1 and 0
    assert _predictions.single_profile_amplitude(mixed) is None
    assert _predictions.unreached_threshold_notes(mixed, _predictions.predictions(mixed)) == []
    one = load_protocol(ROOT / "examples/protocols/mode1_continuous.yaml")
    assert _predictions.single_profile_amplitude(one) == (0, 0.0, 3.0)


def test_the_calibrated_range_reads_below_a_max_temp_just_above_it():
    from types import SimpleNamespace

    from labctl.cli._predictions import limit_warnings

    protocol = SimpleNamespace(limits=SimpleNamespace(max_temp_c=85.0))
    (warning,) = limit_warnings(protocol, SimpleNamespace(temp_range_c=(22.0072, 84.96)))
    assert "calibrated range (22-84.96 C)" in warning and "no kbar(T) above 84.96 C" in warning
    (warning,) = limit_warnings(protocol, SimpleNamespace(temp_range_c=(22.0072, 75.0087)))
    assert "calibrated range (22-75 C)" in warning
    assert limit_warnings(protocol, SimpleNamespace(temp_range_c=(22.0, 85.0))) == []


def test_run_refuses_an_unreachable_programme_as_sim_does(tmp_path, capsys):
    # a contrast of 8/L against the 5.2/L the default strip can reach (ambient to 80 C)
    proto = tmp_path / "far.yaml"
    proto.write_text("protocol: far\nprofiles: [{name: rect, width: 0.7}]\nprogram: [{ramp_to: 8.0, duration: 2}]\n")
    rig = str(ROOT / "examples/rigs/sim.yaml")
    assert main(["run", str(proto), "--rig", rig, "--no-record", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "far.yaml: the programme asks for targets the material cannot reach" in err and "--allow-unreachable" in err
    assert main(["run", str(proto), "--rig", rig, "--dry-run"]) == 1
    assert "the run would be refused: the material cannot reach" in capsys.readouterr().out
    assert main(["sim", str(proto), "--quiet"]) == 2
    assert "far.yaml: the programme asks for targets the material cannot reach" in capsys.readouterr().err
