"""The dry run's "as the rig can apply it" thresholds (labctl.cli._predictions.realisable_thresholds):
heating only, the clamp keep-out, and control.hold_mode0's correction of the mode-0 content."""

from pathlib import Path

import numpy as np

from labctl.cli import _predictions
from labctl.profiles import cell_averages, resolve
from labctl.protocol import load_protocol
from labctl.targets import mode0_amplitude, station_widths
from labctl.modes import mode_table

ROOT = Path(__file__).resolve().parents[1]
KEEPOUT_L = 1.0 / 40.0  # the protocols' 1 mm keep-out on the 40 mm strip


def _profile(name: str):
    protocol = load_protocol(ROOT / "examples/protocols" / name)
    return resolve(protocol.profiles[0], protocol.bc, protocol.source), protocol


def test_without_a_keep_out_the_mode0_hold_changes_nothing():
    prof, _ = _profile("central70_hysteresis.yaml")
    plain = _predictions.realisable_thresholds(prof, "clamped", 0.012, 0.0)
    held = _predictions.realisable_thresholds(prof, "clamped", 0.012, 0.0, hold_mode0=True)
    for side in ("positive", "negative"):
        assert held[side]["transition"] == plain[side]["transition"]
        assert abs(held[side]["alpha_per_L"] - plain[side]["alpha_per_L"]) < 1e-9


def test_mode1_through_the_keep_out_folds_and_the_mode0_hold_makes_it_continuous():
    # the keep-out zeroes the hot end of the odd pattern q - min q: an even (mode-0) part that
    # turns the pitchfork into a snap; holding the mode-0 content at the full pattern's (zero
    # for an odd q on clamped ends) leaves a pattern without mode 0, which leaves the up state
    # continuously (PHYSICS.md section 3)
    prof, _ = _profile("mode1_continuous.yaml")
    plain = _predictions.realisable_thresholds(prof, "clamped", 0.012, KEEPOUT_L)
    held = _predictions.realisable_thresholds(prof, "clamped", 0.012, KEEPOUT_L, hold_mode0=True)
    assert plain["positive"]["transition"] != "continuous"
    for side, sign in (("positive", 1.0), ("negative", -1.0)):
        assert held[side]["transition"] == "continuous" and held[side]["opposes"] is None
        assert sign * held[side]["alpha_per_L"] > 2.062  # the ideal odd profile's 18.83 sqrt(eps)


def test_the_held_pattern_has_the_full_patterns_mode0_content():
    prof, _ = _profile("central70_hysteresis.yaml")
    s = np.linspace(-0.5, 0.5, 4001)
    q = cell_averages(prof, s)
    allowed = np.abs(s) <= 0.5 - KEEPOUT_L
    full = q - q.min()
    held = _predictions._hold_mode0(full, s, allowed, "clamped")
    kappa0, w = mode_table("clamped", 1).kappa(s)[0], station_widths(s)
    assert held.min() >= 0.0 and np.all(held[~allowed] == 0.0)
    assert abs(mode0_amplitude(held, kappa0, w) - mode0_amplitude(full, kappa0, w)) < 1e-10 * np.ptp(full)


def test_the_dry_run_compares_mode1_with_the_held_pattern():
    _, protocol = _profile("mode1_continuous.yaml")
    assert protocol.control.hold_mode0
    lines = _predictions._theory_lines(protocol, _predictions.predictions(protocol))
    real = [ln for ln in lines if ln.startswith("  as the rig can apply it")]
    assert len(real) == 1 and "(continuous, from either state)" in real[0]
