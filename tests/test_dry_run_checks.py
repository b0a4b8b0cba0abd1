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
    from labctl.errors import ConfigError
    from labctl.pipeline import check_profiles
    from labctl.protocol import load_protocol
    from labctl.strip import StripGeometry

    protocol = load_protocol(X.default_protocol_path())
    stations = StripGeometry().stations(41)
    q = X.profiles_at(protocol, stations)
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
