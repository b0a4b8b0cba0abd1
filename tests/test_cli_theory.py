"""``labctl theory``: the documented JSON, the table, every profile and bc, and one-line errors."""

import json

import numpy as np
import pytest

from labctl.cli import main
from labctl.cli import theory as theory_cli
from labctl import profiles as P
from labctl.profiles import NAMES, get_profile
from sim.shallow import analyse


def run(capsys, *argv):
    code = main(["theory", *argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_has_exactly_the_documented_shape(capsys):
    code, out, err = run(capsys, "--profile", "rect", "--width", "0.7", "--offset", "0", "--bc", "clamped",
                         "--eps", "0.012", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["bc"] == "clamped" and data["eps"] == 0.012 and data["method"] == "shallow"
    th = data["threshold"]
    assert set(th) == {"alpha", "alpha_per_sqrt_eps", "f", "transition"}
    assert th["alpha"] == pytest.approx(2.357, abs=1e-3)
    assert th["alpha_per_sqrt_eps"] == pytest.approx(21.52, rel=1e-3)
    assert th["f"] == pytest.approx(80.76, abs=5e-3)
    assert th["transition"] == "asymmetric-snap"
    assert set(data["energy_release"]) == {"per_alpha2", "per_eps"}
    assert data["energy_release"]["per_alpha2"] > 0
    assert set(data["passive"]) == {"eps_threshold_over_eps_fab"}
    assert data == json.loads(json.dumps(analyse(P.top_hat(0.7), "clamped", 0.012).to_json()))


@pytest.mark.parametrize("bc", ["clamped", "pinned", "mixed"])
@pytest.mark.parametrize("profile", ["mode0", "mode1", "binary-mode0", "binary-mode1", "max-energy", "min-threshold",
                                     "symmetric"])
def test_every_named_profile_and_bc(capsys, profile, bc):
    code, out, err = run(capsys, "--profile", profile, "--bc", bc, "--eps", "0.02", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["profile"] == profile and data["bc"] == bc
    assert data["threshold"]["transition"] in ("asymmetric-snap", "symmetric-snap", "continuous")
    ref = analyse(get_profile(profile, bc=bc), bc, 0.02).to_json()
    assert data["threshold"]["alpha"] == pytest.approx(ref["threshold"]["alpha"], rel=1e-14)


def test_physics_md_values_through_the_cli(capsys):
    for argv, value, transition in ((["--profile", "mode0"], 26.28, "asymmetric-snap"),
                                    (["--profile", "mode1"], 18.84, "continuous"),
                                    (["--profile", "symmetric"], None, "symmetric-snap")):
        code, out, _ = run(capsys, *argv, "--json")
        data = json.loads(out)
        assert data["threshold"]["transition"] == transition
        if value is not None:
            assert data["threshold"]["alpha_per_sqrt_eps"] == pytest.approx(value, rel=1e-3)


def test_human_readable_table(capsys):
    code, out, err = run(capsys, "--profile", "rect", "--width", "0.7")
    assert code == 0 and err == ""
    assert "threshold alpha (1/L)" in out and "2.357" in out and "asymmetric-snap" in out
    assert "21.514" in out and "opposes the state" in out and "up" in out
    code, out, _ = run(capsys, "--profile", "symmetric", "--eps", "0.1")
    assert "note: eps > 0.05" in out


def test_modes_option_changes_the_truncation(capsys):
    _, out8, _ = run(capsys, "--profile", "min-threshold", "--modes", "8", "--json")
    _, out512, _ = run(capsys, "--profile", "min-threshold", "--modes", "512", "--json")
    a8, a512 = (json.loads(o)["threshold"]["alpha_per_sqrt_eps"] for o in (out8, out512))
    assert a8 != a512 and a8 == pytest.approx(a512, rel=1e-4)
    assert json.loads(out512)["n_modes"] == 512


def test_profile_files_csv_and_yaml(capsys, tmp_path):
    s = np.linspace(-0.5, 0.5, 401)
    p = (np.abs(s) < 0.35).astype(float)
    csv = tmp_path / "hat.csv"
    csv.write_text("s,p\n" + "\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(s, p)) + "\n")
    yml = tmp_path / "hat.yaml"
    yml.write_text(f"s: {s.tolist()}\np: {p.tolist()}\n")
    res = []
    for f in (csv, yml):
        code, out, err = run(capsys, "--profile-file", str(f), "--json")
        assert code == 0 and err == ""
        res.append(json.loads(out))
    assert res[0]["threshold"] == res[1]["threshold"]
    # the linear interpolant of 401 samples of the top-hat: close to the exact 21.514
    assert res[0]["threshold"]["alpha_per_sqrt_eps"] == pytest.approx(21.514, rel=2e-2)
    assert res[0]["profile"] == "hat"


def test_a_profile_file_that_leaves_part_of_the_strip_unsampled_warns(capsys, tmp_path):
    """Samples on s in [0, 0.1] only: p is held at its end values over the rest of the strip,
    which the run says (a file of the whole strip, as above, says nothing)."""
    short = tmp_path / "short.csv"
    short.write_text("s,p\n0,0\n0.05,1\n0.1,0\n")
    code, out, err = run(capsys, "--profile-file", str(short), "--json")
    assert code == 0 and json.loads(out)["profile"] == "short"
    assert err == (f"labctl: warning: {short}: the samples cover s in [0.000, 0.100] of the strip's [-0.5, 0.5]; "
                   "p is held at its end values over the rest\n")


def _assert_one_line_error(code, out, err, *fragments):
    assert code == 2 and out == ""
    assert err.startswith("labctl: error:") and err.count("\n") == 1
    for frag in fragments:
        assert frag in err


@pytest.mark.parametrize("argv, fragment", [
    (["--profile", "mode0", "--eps", "-0.01"], "--eps"),
    (["--profile", "mode0", "--eps", "0"], "--eps"),
    (["--profile", "mode0", "--eps", "nan"], "--eps"),
    (["--profile", "mode0", "--eps", "1.5"], "--eps"),
    (["--profile", "mode0", "--eps", "abc"], "--eps"),
    (["--profile", "rect", "--width", "0"], "--width"),
    (["--profile", "rect", "--width", "-0.2"], "--width"),
    (["--profile", "rect", "--width", "1.01"], "--width"),
    (["--profile", "rect", "--width", "nan"], "--width"),
    (["--profile", "rect"], "--width"),
    (["--profile", "rect", "--width", "0.5", "--offset", "0.7"], "--offset"),
    (["--profile", "mode0", "--width", "0.5"], "--width"),
    (["--profile", "mode0", "--modes", "1"], "--modes"),
    (["--profile", "mode0", "--bc", "free"], "--bc"),
    (["--profile", "mode0", "--method", "exact"], "--method"),
    (["--profile", "nosuch"], "--profile"),
    ([], "--profile"),
    (["--profile", "mode0", "--profile-file", "x.csv"], "--profile-file"),
])
def test_bad_arguments_are_one_line_exit_2(capsys, argv, fragment):
    _assert_one_line_error(*run(capsys, *argv), fragment)


@pytest.mark.parametrize("name, content, fragment", [
    ("empty.csv", "", "empty"),
    ("blank.csv", "\n  \n", "empty"),
    ("header-only.csv", "s,p\n", "no numeric samples"),
    ("words.csv", "s,p\n-0.5,0\n0.0,high\n0.5,0\n", "line 3"),
    ("nan.csv", "-0.5,0\n0.0,nan\n0.5,0\n", "p[1]"),
    ("nan.yaml", "s: [-0.5, 0.0, 0.5]\np: [0, .nan, 1]\n", "p[1]"),
    ("words.yaml", "s: [-0.5, 0.0, 0.5]\np: [0, x, 1]\n", "p"),
    ("broken.yaml", "s: [0, 1\np: [\n", "not valid YAML"),
    ("list.yaml", "- 1\n- 2\n", "'s' and 'p'"),
    ("outside.csv", "-0.5,0\n0.9,1\n", "s[1]"),
])
def test_bad_profile_files_are_one_line_exit_2(capsys, tmp_path, name, content, fragment):
    f = tmp_path / name
    f.write_text(content)
    _assert_one_line_error(*run(capsys, "--profile-file", str(f)), str(f), fragment)


def test_missing_profile_file(capsys, tmp_path):
    _assert_one_line_error(*run(capsys, "--profile-file", str(tmp_path / "none.csv")), "none.csv", "cannot read")


def test_methods_dispatch_table(capsys, monkeypatch):
    """A method added to METHODS is offered by --method and gets (profile, bc, eps, args)."""
    seen = {}

    def fake(profile, bc, eps, args):
        seen.update(profile=profile.name, bc=bc, eps=eps)
        return analyse(profile, bc, eps)

    monkeypatch.setitem(theory_cli.METHODS, "fake", fake)
    code, out, _ = run(capsys, "--profile", "symmetric", "--bc", "pinned", "--eps", "0.03", "--method", "fake",
                       "--json")
    assert code == 0 and seen == {"profile": "symmetric", "bc": "pinned", "eps": 0.03}
    assert "shallow" in theory_cli.METHODS


def test_theory_appears_in_help(capsys):
    try:
        main(["--help"])
    except SystemExit:
        pass
    assert "theory" in capsys.readouterr().out


# -- the profile library ----------------------------------------------------------------------


def test_library_names_and_errors(tmp_path):
    for name in NAMES[:-1]:
        kwargs = {"width": 0.5} if name == "rect" else {}
        prof = get_profile(name, **kwargs)
        assert prof.ptp == pytest.approx(1.0, rel=1e-12)
    assert get_profile("mode3", bc="mixed").name == "mode3"
    assert get_profile("binary-mode2").is_piecewise_constant
    s = np.linspace(-0.5, 0.5, 11)
    assert np.allclose(get_profile("mode0")(s), np.cos(2 * np.pi * s) / 2, atol=1e-15)
    with pytest.raises(ValueError, match="width"):
        get_profile("rect")
    with pytest.raises(ValueError, match="apply to profile 'rect'"):
        get_profile("mode0", width=0.3)
    with pytest.raises(ValueError, match="unknown profile"):
        get_profile("hat")
    with pytest.raises(ValueError, match="mode index"):
        get_profile("mode100000")


def test_nonlinear_method_has_the_same_json_shape_and_agrees_in_the_shallow_limit(capsys):
    argv = ("--profile", "rect", "--width", "0.7", "--eps", "1e-4", "--json")
    _, out_s, _ = run(capsys, *argv)
    code, out_n, err = run(capsys, *argv, "--method", "nonlinear")
    assert code == 0 and err == ""
    shallow, nonlinear = json.loads(out_s), json.loads(out_n)
    assert nonlinear["method"] == "nonlinear"
    for key in ("bc", "eps", "threshold", "energy_release", "passive"):
        assert key in nonlinear
        if isinstance(shallow[key], dict):
            assert set(nonlinear[key]) == set(shallow[key])
    assert nonlinear["threshold"]["transition"] == shallow["threshold"]["transition"] == "asymmetric-snap"
    # eps = 1e-4: the nonlinear correction to the threshold is O(eps), i.e. ~1e-4 relative
    assert nonlinear["threshold"]["alpha_per_sqrt_eps"] == pytest.approx(shallow["threshold"]["alpha_per_sqrt_eps"],
                                                                         rel=3e-4)


def test_theory_names_a_top_hat_as_protocols_do(capsys):
    code, out, err = run(capsys, "--profile", "rect", "--width", "0.7")
    assert code == 0 and "rect(width=0.7,offset=0)" in out
