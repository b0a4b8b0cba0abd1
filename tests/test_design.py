"""labctl design: the vectorised shallow theory against sim.shallow, the optima against the
PHYSICS.md section 5 profiles, the constraints, the files it writes and its errors (theory
only: no simulated run here)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labctl.cli import main
from labctl import profiles as P
from labctl.modes import mode_table
from sim.design import Constraints, design
from sim.design.batch import BRANCH_POINT, FOLD, NO_SNAP, binary_batch, evaluate, sampled_batch
from sim.design.families import make_family
from sim.design.maps import offset_rect_map, phase_diagram
from labctl.profiles import get_profile
from sim.shallow import analyse

BCS = ("clamped", "pinned", "mixed")


def _segments_profile(starts, ends):
    terms = []
    for a, b in zip(starts, ends):
        if b > a:
            terms += [(a, 1.0), (b, -1.0)]
    return P.from_heavisides(terms)


@pytest.mark.parametrize("bc", BCS)
def test_batch_matches_the_shallow_model(bc):
    """Random two-segment binary profiles plus the symmetric and continuous special cases:
    thresholds to 1e-9 and energies to 1e-9 of sim.shallow.analyse (independent code path:
    quadrature-free closed forms vs the projection module's per-piece kernels)."""
    rng = np.random.default_rng(3)
    e = np.sort(rng.uniform(-0.5, 0.5, (12, 4)), axis=1)
    starts = np.vstack([e[:, 0::2], [[-0.4, 0.2], [-0.2, 0.5]], [[0.1, 0.5]]])
    ends = np.vstack([e[:, 1::2], [[-0.2, 0.4], [0.2, 0.5]], [[0.4, 0.5]]])
    r = evaluate(binary_batch(starts, ends, bc))
    for k in range(starts.shape[0]):
        ref = analyse(_segments_profile(starts[k], ends[k]), bc, 0.012)
        assert r.threshold[k] == pytest.approx(ref.threshold.alpha_per_sqrt_eps, rel=1e-9)
        assert r.energy_per_alpha2[k] == pytest.approx(ref.energy_release_per_alpha2, rel=1e-9, abs=1e-12)
        name = {FOLD: "fold", BRANCH_POINT: "branch-point", NO_SNAP: "none"}[int(r.mechanism[k])]
        assert name == ref.extras["mechanism"]
    if bc == "clamped":  # the centred top-hat folds at f_1 by a branch point (PHYSICS.md table)
        assert r.mechanism[-2] == BRANCH_POINT and r.symmetric[-2]


def test_batch_reference_values():
    """PHYSICS.md section 3: centred top-hat 0.7 at 21.5138 (branch point, f = f_1); a top-hat
    centred at l = 1/4 has no mode-0 part for clamped ends (continuous)."""
    r = evaluate(binary_batch(np.array([[-0.35], [0.1]]), np.array([[0.35], [0.4]]), "clamped", 128))
    assert r.threshold[0] == pytest.approx(21.5138, abs=1e-4) and r.f[0] == pytest.approx(80.763, abs=1e-3)
    assert r.mechanism[1] == NO_SNAP and r.energy_per_alpha2[1] == 0.0


def test_sampled_batch_converges_to_the_exact_profile():
    """The modes family's midpoint-rule path: mode-1 curvature (continuous, 18.825 converged)
    sampled on 4000 cells, to 1e-5."""
    s = -0.5 + (np.arange(4000) + 0.5) / 4000
    p = get_profile("mode1")(s)
    r = evaluate(sampled_batch(p[None, :], "clamped"))
    assert r.mechanism[0] == NO_SNAP
    assert r.threshold[0] == pytest.approx(analyse(get_profile("mode1"), "clamped", 0.012).threshold.alpha_per_sqrt_eps,
                                           rel=1e-5)


@pytest.mark.parametrize("objective,reference", [("min-threshold", "min-threshold"), ("max-energy", "max-energy")])
def test_clamped_optima_match_or_beat_physics_profiles(objective, reference):
    """From scratch (no stored profile): at least as good as PHYSICS.md's rounded patterns, and
    within 0.1% of them in edge positions' effect (they are the paper's optima to 3 decimals)."""
    d = design(objective, "clamped", 0.012, segments=2, seed=1)
    ref = analyse(get_profile(reference), "clamped", 0.012)
    res = d.result
    if objective == "min-threshold":
        assert res.threshold.alpha_per_sqrt_eps <= ref.threshold.alpha_per_sqrt_eps * (1 + 1e-12)
        assert res.threshold.alpha_per_sqrt_eps == pytest.approx(ref.threshold.alpha_per_sqrt_eps, rel=1e-3)
    else:
        assert res.energy_release_per_alpha2 >= ref.energy_release_per_alpha2 * (1 - 1e-12)
        assert res.energy_release_per_alpha2 == pytest.approx(ref.energy_release_per_alpha2, rel=1e-3)
    assert d.search.restarts_agreeing >= 2
    # the search's own score is the shallow model's figure for the exact profile
    score = d.search.value if objective == "min-threshold" else -d.search.value
    figure = res.threshold.alpha_per_sqrt_eps if objective == "min-threshold" else res.energy_release_per_alpha2
    assert score == pytest.approx(figure, rel=1e-9)


def test_search_is_deterministic_for_a_seed():
    fam = make_family("offset-rect", "clamped", Constraints(), segments=1, n_modes=48)
    from sim.design.search import search

    a, b = search(fam, "min-threshold", seed=5), search(fam, "min-threshold", seed=5)
    assert np.array_equal(a.x, b.x) and a.value == b.value


def test_offset_rect_optimum_is_the_minimum_of_the_map():
    """The offset-rect search's minimum threshold is at or below every point of a 200 x 200 map
    of the same family (and within 1e-3 of the map's best)."""
    d = design("min-threshold", "clamped", 0.012, family="offset-rect")
    m = offset_rect_map("clamped", np.linspace(0.005, 1, 200), np.linspace(-0.5, 0.5, 200))
    best = float(np.min(m.threshold))
    assert d.result.threshold.alpha_per_sqrt_eps <= best * (1 + 1e-12)
    assert d.result.threshold.alpha_per_sqrt_eps == pytest.approx(best, rel=1e-3)


def test_max_energy_never_picks_a_continuous_transition():
    d = design("max-energy", "clamped", 0.012, family="offset-rect")
    assert d.result.threshold.transition.value != "continuous" and d.result.energy_release_per_alpha2 > 0


def test_constraints_are_respected():
    c = Constraints(min_width=0.1, keepout=0.05)
    d = design("min-threshold", "clamped", 0.012, segments=2, constraints=c)
    segs = d.params["segments"]
    assert all(b - a >= 0.1 - 1e-12 for a, b in segs)
    assert all(segs[i + 1][0] - segs[i][1] >= 0.1 - 1e-12 for i in range(len(segs) - 1))
    assert segs[0][0] >= -0.45 - 1e-12 and segs[-1][1] <= 0.45 + 1e-12
    free = design("min-threshold", "clamped", 0.012, segments=2)
    assert d.result.threshold.alpha_per_sqrt_eps >= free.result.threshold.alpha_per_sqrt_eps


def test_robust_design_is_no_worse_in_the_worst_case():
    """With misalignment D the robust optimum's worst case over shifts beats the nominal
    optimum's worst case (the nominal one is optimal only at d = 0)."""
    D = 0.03
    fam = make_family("offset-rect", "clamped", Constraints(robust_offset=D), segments=1, n_modes=48)
    from sim.design.search import Scorer

    robust = design("min-threshold", "clamped", 0.012, family="offset-rect", constraints=Constraints(robust_offset=D))
    nominal = design("min-threshold", "clamped", 0.012, family="offset-rect")
    scorer = Scorer(fam, "min-threshold")
    g_n, l_n = nominal.params["gamma"], nominal.params["l"]
    worst_nominal = float(scorer(np.array([[g_n, l_n + 0.5]]))[0])
    assert robust.search.value <= worst_nominal + 1e-9


def test_phase_diagram_critical_points():
    """Bistable at the origin, monostable far out; on the alpha_1 axis the bistable interval
    ends at (f_1 - f_0)/f_1 = 0.511 (PHYSICS.md: alpha_1 = 0.51 sqrt(eps)); on the alpha_0 axis
    (mode-0 curvature, threshold 26.28 per unit peak-to-peak) it ends at 1.05."""
    f0, f1 = mode_table("clamped", 2).f
    x1c = (f1 - f0) / f1
    ph = phase_diagram("clamped", np.array([0.0]), np.array([0.0, x1c * 0.999, x1c * 1.001]))
    assert ph.stable_states.tolist() == [[2, 2, 1]]
    ph0 = phase_diagram("clamped", np.array([1.04, 1.06]), np.array([0.0]))
    assert ph0.stable_states.ravel().tolist() == [2, 1]


def test_profile_and_protocol_files(tmp_path, capsys):
    from labctl.protocol import load_protocol

    prof, proto = tmp_path / "p.yaml", tmp_path / "proto.yaml"
    assert main(["design", "--objective", "max-energy", "--bc", "pinned", "--keepout", "0.025", "--out", str(prof),
                 "--protocol", str(proto), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["mechanism"] in ("fold", "branch-point", "none")
    for key in ("threshold", "energy_release", "passive", "search", "design"):
        assert key in data
    assert set(data["search"]) >= {"evaluations", "seconds", "restarts_agreeing"}
    assert main(["theory", "--profile-file", str(prof), "--bc", "pinned", "--json"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["threshold"]["alpha"] == pytest.approx(data["threshold"]["alpha"], rel=1e-9)
    p = load_protocol(proto)
    assert p.bc == "pinned" and p.control.clamp_keepout_mm == pytest.approx(1.0)
    assert p.profiles[0].name == "file" and p.profiles[0].file.exists()


def test_map_writes_data(tmp_path, capsys):
    assert main(["design", "map", "--family", "offset-rect", "--bc", "mixed", "--resolution", "20",
                 "--out", str(tmp_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = np.genfromtxt(out["offset_rect_csv"], delimiter=",", skip_header=2, usecols=(0, 1, 2, 3))
    assert rows.shape == (400, 4)
    assert np.nanmin(rows[:, 2]) >= out["optima"]["min-threshold"]["value"] * (1 - 1e-9)


def test_map_defaults_to_its_one_family_and_prints_a_readable_summary(tmp_path, capsys):
    assert main(["design", "map", "--resolution", "6", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "offset-rect map (6 x 6" in out and "min-threshold: width" in out and "{" not in out
    assert main(["design", "map", "--family", "binary", "--out", str(tmp_path / "b")]) == 2
    assert "offset-rect family only (got --family binary)" in capsys.readouterr().err


@pytest.mark.parametrize("argv,needle", [
    (["--objective", "lowest"], "invalid choice"),
    (["--objective", "min-threshold", "--segments", "0"], "--segments"),
    (["--objective", "min-threshold", "--min-width", "1.5"], "--min-width"),
    (["--objective", "min-threshold", "--min-width", "0"], "--min-width"),
    (["--objective", "min-threshold", "--keepout", "0.3", "--min-width", "0.5"], "nothing to light"),
    (["--objective", "min-threshold", "--keepout", "0.5"], "--keepout"),
    (["--objective", "min-threshold", "--eps", "0"], "--eps"),
    (["--bc", "clamped"], "--objective"),
])
def test_bad_arguments_are_one_line_exit_2(argv, needle, capsys):
    assert main(["design", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err


def test_protocol_without_out_says_where_its_profile_went(tmp_path, capsys):
    """--protocol alone writes the profile beside the protocol, and says so."""
    proto = tmp_path / "proto3.yaml"
    assert main(["design", "--objective", "max-energy", "--protocol", str(proto)]) == 0
    out = capsys.readouterr().out
    profile = tmp_path / "proto3_profile.yaml"
    assert profile.exists() and f"wrote {profile}" in out and f"wrote {proto}" in out
