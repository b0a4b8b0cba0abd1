"""The CLI's contract: --help, --version, one-line errors with exit code 2."""

import json
import subprocess
import sys

from labctl import __version__
from labctl.cli import main


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as exc:
        assert exc.code == 0
    assert __version__ in capsys.readouterr().out


def test_help_lists_subcommands(capsys):
    try:
        main(["--help"])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    from labctl.cli import _subcommand_modules

    assert "usage: labctl" in out
    assert all(m.__name__.rsplit(".", 1)[1] in out for m in _subcommand_modules())


def test_unknown_subcommand_is_one_line_exit_2(capsys):
    assert main(["no-such-command"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("labctl: error:")


def test_console_entry_point_runs_as_module():
    res = subprocess.run([sys.executable, "-m", "labctl", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and __version__ in res.stdout


#: the arch theory's modules: what ``labctl run --dry-run`` may load from sim to print predictions
THEORY_MODULES = {"sim", "sim.theory_result", "sim.shallow", "sim.shallow_projection",
                  "sim.shallow_spectrum", "sim.shallow_equilibria", "sim.continuation", "sim.elastica",
                  "sim.elastica_stability"}
#: the simulated rig and the profiles' former home, which a dry run on a real rig must not load
RIG_MODULES = {"sim.world", "sim.devices", "sim.render_visible", "sim.render_thermal", "sim.heat",
               "sim.optics", "sim.scene", "sim.irradiance", "sim.projected_image", "sim.background_light",
               "sim.shape_model", "sim.profiles", "sim.profile_library"}

DRY_RUN = """
import json, sys
from labctl.cli import main
code = main(["run", "examples/protocols/central70_hysteresis.yaml", "--rig", "examples/rigs/lab.yaml", "--dry-run"])
print(json.dumps({"code": code, "modules": sorted(m for m in sys.modules if m == "sim" or m.startswith("sim."))}))
"""


def test_run_dry_run_on_the_lab_rig_loads_the_theory_and_not_the_simulated_rig():
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", DRY_RUN], cwd=root, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.splitlines()
    report = json.loads(lines[-1])
    # no cameras, projector nor calibration here: the checks fail, the programme and theory still print
    assert report["code"] == 1 and "dry run: PROBLEMS found (see above)" in lines
    assert "profiles: [0] rect(width=0.7,offset=0)" in lines
    assert any(line.startswith("theory (shallow) rect(width=0.7,offset=0): leaves the up state by asymmetric-snap "
                               "at alpha = +2.357/L") for line in lines)
    loaded = set(report["modules"])
    assert "sim.shallow" in loaded
    assert loaded <= THEORY_MODULES, sorted(loaded - THEORY_MODULES)
    assert not loaded & RIG_MODULES


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]
SUBCOMMANDS = ("theory", "design", "sim", "sweep", "run", "replay", "report", "view", "calibrate", "devices")


def _help(argv, capsys) -> str:
    try:
        main([*argv, "--help"])
    except SystemExit as exc:
        assert exc.code == 0
    return capsys.readouterr().out


def test_every_help_is_plain_text_with_numbers_for_defaults(capsys):
    import re

    from labctl.cli import theory
    from sim.shallow import DEFAULT_N_MODES

    for argv in ([], *([c] for c in SUBCOMMANDS)):
        text = _help(argv, capsys)
        assert "usage: labctl" in text
        assert "``" not in text and not re.search(r":(mod|func|class|meth):`", text), (argv, text)
        assert "DEFAULT_" not in text and "sim.shallow." not in text, (argv, text)
    assert theory.HELP_N_MODES == DEFAULT_N_MODES
    assert f"default {DEFAULT_N_MODES})" in " ".join(_help(["theory"], capsys).split())
    assert "labctl sim: run a protocol closed-loop" in _help(["sim"], capsys)
    assert "-v, --verbose" in _help(["sim"], capsys)


def test_sim_dry_run_on_a_large_eps_scene_gives_the_nonlinear_theory_for_the_scene(capsys):
    assert main(["sim", "--scene", str(ROOT / "examples/scenes/large_eps.yaml"), "--dry-run"]) == 0
    cap = capsys.readouterr()
    lines = cap.out.splitlines()
    assert "theory for the arch that runs: eps 0.15, bc clamped; model nonlinear (eps > 0.05: the shallow " \
           "theory is not accurate there)" in lines
    nl = [line for line in lines if line.startswith("theory (nonlinear) rect(width=0.7,offset=0)")]
    # the nonlinear (elastica continuation) threshold at eps 0.15, as the issue measured it: 8.26/L
    assert len(nl) == 1 and "alpha = +8.26" in nl[0], lines
    assert not any("2.357" in line for line in lines)  # the protocol's eps 0.012 theory is not printed
    assert "labctl: warning: the protocol says bc clamped, eps 0.012; the scene's arch (bc clamped, eps 0.15)" \
           in cap.err


def test_dry_run_on_pinned_ends_says_the_thresholds_leave_out_the_uniform_curvature(tmp_path, capsys):
    from labctl.cli._predictions import UNIFORM_KBAR_NOTE

    scene = tmp_path / "pinned.yaml"
    scene.write_text("version: 1\nkind: scene\nname: pinned\nstrip: {bc: pinned}\n")
    assert main(["sim", "--scene", str(scene), "--dry-run"]) == 0
    assert UNIFORM_KBAR_NOTE in capsys.readouterr().out.splitlines()
    assert main(["sim", "--dry-run"]) == 0  # clamped ends do not feel it
    assert "natural curvature" not in capsys.readouterr().out


def test_summary_printer_names_the_model_and_arch_and_the_session(capsys):
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.protocol import load_protocol

    protocol = load_protocol(X.default_protocol_path())
    summary = {"exit_status": "completed", "message": "programme finished", "ticks": 10, "duration_s": 1.1,
               "wall_s": 0.5, "realtime_factor": 2.2, "tick_compute_ms": {"median": 1.0, "p99": 2.0},
               "late_ticks": 0, "snaps": [{"direction": "down", "t_s": 100.0, "alpha": 2.3}],
               "tracking_error_kbar_rms": 0.1,
               "theory": [{"profile": "rect(width=0.7,offset=0)", "eps": 0.15, "bc": "clamped", "model": "nonlinear",
                           "nonlinear": {"alpha_per_L": 8.261, "transition": "asymmetric-snap"},
                           "shallow": {"alpha_per_L": 8.332, "transition": "asymmetric-snap"}}]}
    X.print_summary(summary, "s.h5", simulated=False)
    out = capsys.readouterr().out.splitlines()
    assert "snaps: down at t = 100.0 s, alpha = +2.300/L" in out
    assert "theory (nonlinear, eps 0.15, clamped) rect(width=0.7,offset=0): asymmetric-snap at +-8.261/L " \
           "(ideal profile)" in out
    assert out[-1] == "session: s.h5" and "in 0.5 s of wall time" in out[0]
    rows = _predictions.predictions(protocol, eps=0.15, bc="clamped", nonlinear=False)
    assert rows[0]["eps"] == 0.15 and rows[0]["model"] == "shallow" and "nonlinear" not in rows[0]
    assert _predictions.predictions(protocol)[0]["eps"] == protocol.eps


def test_summary_printer_explains_a_continuous_departure_followed_by_a_return(capsys):
    """Mode 1 leaves the up state continuously and comes back to it: the one transition
    listed is the departure (direction down), and the final state says it returned."""
    from labctl.cli import _experiment as X

    summary = {"exit_status": "completed", "message": "programme finished", "ticks": 10, "duration_s": 1.1,
               "wall_s": 0.5, "realtime_factor": 2.2, "tick_compute_ms": {"median": 1.0, "p99": 2.0},
               "late_ticks": 0, "snaps": [], "tracking_error_kbar_rms": 0.1, "final_state": "up",
               "transitions": [{"t_s": 113.4, "alpha": 2.169, "direction": "down", "kind": "continuous"}]}
    X.print_summary(summary, None)
    out = capsys.readouterr().out.splitlines()
    assert "final state: up (it returned to up after leaving it continuously at t = 113.4 s, without " \
           "reaching down)" in out
    summary["final_state"] = "down"  # the departure that did reach down needs no word
    X.print_summary(summary, None)
    assert "final state: down" in capsys.readouterr().out.splitlines()


def test_summary_printer_notes_what_pinned_thresholds_leave_out(capsys):
    from labctl.cli import _experiment as X
    from labctl.cli._predictions import UNIFORM_KBAR_NOTE

    summary = {"exit_status": "completed", "message": "programme finished", "ticks": 10, "duration_s": 1.1,
               "wall_s": 0.5, "realtime_factor": 2.2, "tick_compute_ms": {"median": 1.0, "p99": 2.0},
               "late_ticks": 0, "snaps": [], "tracking_error_kbar_rms": 0.1,
               "theory": [{"profile": "rect(width=0.7,offset=0)", "eps": 0.012, "bc": "pinned", "model": "shallow",
                           "shallow": {"alpha_per_L": 1.793, "transition": "asymmetric-snap"}}]}
    X.print_summary(summary, None)
    assert UNIFORM_KBAR_NOTE in capsys.readouterr().out.splitlines()
    summary["theory"][0]["bc"] = "clamped"
    X.print_summary(summary, None)
    assert UNIFORM_KBAR_NOTE not in capsys.readouterr().out.splitlines()


def test_a_run_warns_when_the_scene_overrides_the_protocols_arch(tmp_path, capsys):
    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    scene = tmp_path / "eps02.yaml"
    scene.write_text("version: 1\nkind: scene\nname: eps02\nstrip: {eps: 0.02}\n")
    assert main(["sim", str(proto), "--scene", str(scene), "--quiet"]) == 0
    assert ("labctl: warning: the protocol says bc clamped, eps 0.012; the scene's arch (bc clamped, eps 0.02) is "
            "what runs and what the theory printed is for") in capsys.readouterr().err


SHORT = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program: [{hold: 0.5}, {ramp_to: 1.0, rate: 2.0, until: snap}, {hold: 0.5}]
"""


def test_run_prints_the_shared_summary_with_its_session_line(tmp_path, capsys):
    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    rig = tmp_path / "rig.yaml"
    rig.write_text(f"rig: theory-rig\nbackend: sim\nscene: {ROOT / 'examples/scenes/theory_only.yaml'}\n")
    out = tmp_path / "s.h5"
    assert main(["run", str(proto), "--rig", str(rig), "--out", str(out), "--quiet",
                 "--skip-drift-check"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("completed: programme finished;") and "simulated in" in lines[0]
    assert "snaps: none" in lines and f"session: {out}" == lines[-1]
    assert not any("{'" in line for line in lines)  # no raw dicts
    assert any(line.startswith("theory (shallow, eps 0.012, clamped) rect(width=0.7,offset=0)") for line in lines)


def test_dry_run_prints_the_safety_limits_and_warns_above_the_material_range(tmp_path, capsys):
    from labctl.cli import _experiment as X

    base = X.default_protocol_path().read_text()
    assert "max_temp_c: 85" in base
    assert main(["sim", "--dry-run"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert ("safety limits: max_temp_c 85 C (projector dark above; hottest target 80 C), max_on_time_s 900 s, "
            "max_run_s none (the programme's end stops the run)") in out
    assert any(line.startswith("material: kbar(T) calibrated over 10-100 C") and "~65 C" in line for line in out)
    assert not any(line.startswith("WARNING") for line in out)
    hot = tmp_path / "hot.yaml"
    hot.write_text(base.replace("max_temp_c: 85", "max_temp_c: 185"))
    for argv in (["sim", str(hot), "--dry-run"],
                 ["run", str(hot), "--rig", str(ROOT / "examples/rigs/sim.yaml"), "--dry-run"]):
        main(argv)
        out = capsys.readouterr().out.splitlines()
        warn = [line for line in out if line.startswith("WARNING: limits.max_temp_c 185 C is above the kbar(T) "
                                                        "curve's calibrated range (10-100 C)")]
        assert len(warn) == 1 and "nematic-isotropic transition is ~65 C" in warn[0], out


def test_rig_paths_are_relative_to_the_rig_file_and_calibrate_writes_there(tmp_path, monkeypatch):
    from labctl.cli.calibrate import _rig_calibration_dir
    from labctl.rig_file import load_rig_file

    monkeypatch.chdir(tmp_path)  # wherever labctl is started
    lab = ROOT / "examples/rigs/lab.yaml"
    assert load_rig_file(lab).calibration_dir.resolve() == (ROOT / "examples/rigs/calibration").resolve()
    assert _rig_calibration_dir(str(lab)).resolve() == (ROOT / "examples/rigs/calibration").resolve()
    text = lab.read_text()
    assert "--out calibration/" not in text and "relative to this file's folder" in text
    assert "relative to the rig file's folder" in (ROOT / "docs/hardware.md").read_text()


def test_a_missing_extra_is_named_as_a_clone_user_installs_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)
    assert main(["sweep", str(ROOT / "examples/sweeps/upsnap_clamp_ramp.yaml"), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install '.[sweep]'" in err and "labctl[" not in err


def test_an_unreachable_programme_is_refused_unless_asked(tmp_path, capsys):
    from labctl.cli import main

    proto = tmp_path / "unreach.yaml"
    proto.write_text("protocol: u\nprofiles: [{name: rect, width: 0.7}]\n"
                     "program:\n  - {ramp_to: 1.0e+300, duration: 2}\n")
    assert main(["sim", str(proto), "--dry-run"]) == 2
    assert "would refuse to start" in capsys.readouterr().out
    assert main(["sim", str(proto), "--quiet"]) == 2
    assert "cannot reach" in capsys.readouterr().err
    # asked for: it runs (the interlocks hold the strip below max_temp_c)
    assert main(["sim", str(proto), "--quiet", "--allow-unreachable"]) in (0, 1)


def test_output_into_a_closed_pipe_ends_quietly_with_success():
    # `labctl ... | head`: the reader has gone before labctl writes (closed here at once, so
    # every write meets the closed pipe)
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen([sys.executable, "-m", "labctl", "sim", "--dry-run"], cwd=root,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=600) == 0, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err


def test_the_clis_own_lists_of_choices_are_the_modules():
    """The CLI keeps the choices of some options itself, so that ``labctl --help`` imports
    neither numpy nor sim: they are the lists of the modules that take them."""
    from labctl.cli import design, theory
    from labctl.profiles import NAMES
    from sim.design.families import FAMILIES
    from sim.design.search import OBJECTIVES

    assert theory.PROFILE_CHOICES == tuple(n for n in NAMES if n != "file")
    assert design.FAMILIES == FAMILIES and design.OBJECTIVES == OBJECTIVES
