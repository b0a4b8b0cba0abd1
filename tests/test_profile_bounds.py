"""A parametrised profile must lie within the strip, s in [-1/2, 1/2]: a top hat reaching past
an end (|offset| + width/2 > 1/2) is refused where profiles are parsed (labctl.profiles), with
the field and the value, from every entry point: ``labctl theory``, protocol files (their dry
run), sweeps. (Clipped silently, rect(width=0.7, offset=0.5) is the top hat on [0.15, 0.5],
the profile of rect(width=0.35, offset=0.325), under the wrong label.)"""

import numpy as np
import pytest

from labctl.cli import main
from labctl.errors import ConfigError
from labctl.profiles import ProfileParameterError, get_profile, top_hat

PROTOCOL = """\
protocol: past-the-end
bc: clamped
eps: 0.012
profiles:
  - {{name: rect, width: {width}, offset: {offset}}}
program:
  - {{hold: 1}}
"""


@pytest.mark.parametrize("width, offset", [(0.7, 0.5), (0.7, -0.2), (1.0, 0.01), (0.2, 0.41), (0.5, -0.5)])
def test_a_top_hat_past_the_strips_end_is_refused_naming_offset_and_width(width, offset):
    with pytest.raises(ProfileParameterError) as info:
        get_profile("rect", width=width, offset=offset)
    assert info.value.key == "offset" and info.value.value == offset
    msg = str(info.value)
    assert f"offset {offset:g}" in msg and f"width {width:g}" in msg and "[-1/2, 1/2]" in msg


@pytest.mark.parametrize("width, offset", [(0.7, 0.15), (0.7, -0.15), (1.0, 0.0), (0.2, 0.4), (0.35, 0.325),
                                           (0.1, -0.45)])
def test_a_top_hat_that_reaches_the_end_exactly_is_accepted(width, offset):
    """The limit is inclusive: |offset| + width/2 = 1/2 in decimal (0.15 + 0.35 is 0.5 + 1 ulp in
    binary) is a top hat ending at the clamp."""
    p = get_profile("rect", width=width, offset=offset)
    lit = np.array([offset - width / 2, offset + width / 2])
    assert np.allclose(p.knots[[0, -1]], [-0.5, 0.5])
    inside = (p.knots > -0.5) & (p.knots < 0.5)
    assert np.all(np.isclose(p.knots[inside][:, None], lit[None, :]).any(axis=1))
    assert p.name == f"rect(width={width:g},offset={offset:g})"


def test_the_constructor_still_clips_for_internal_grids():
    """top_hat (the constructor the benches and the design families call) clips as documented;
    only parsing refuses."""
    assert np.allclose(top_hat(0.7, 0.5).knots, [-0.5, 0.15, 0.5])


def test_labctl_theory_refuses_it(capsys):
    assert main(["theory", "--profile", "rect", "--width", "0.7", "--offset", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "offset 0.5 with width 0.7" in err and "past the strip's end" in err
    assert main(["theory", "--profile", "rect", "--width", "0.35", "--offset", "0.325"]) == 0


def test_a_protocols_dry_run_refuses_it(tmp_path, capsys):
    proto = tmp_path / "p.yaml"
    proto.write_text(PROTOCOL.format(width=0.7, offset=0.5))
    assert main(["sim", str(proto), "--dry-run"]) == 2
    err = capsys.readouterr().err
    assert str(proto) in err and "profiles[0].offset" in err and "(got 0.5)" in err
    proto.write_text(PROTOCOL.format(width=0.7, offset=0.15))
    assert main(["sim", str(proto), "--dry-run"]) == 0


def test_a_sweep_refuses_it_before_running(tmp_path):
    from labctl.sweep.spec import load_sweep

    (tmp_path / "p.yaml").write_text(PROTOCOL.format(width=0.7, offset=0.0))
    sweep = tmp_path / "s.yaml"
    sweep.write_text("base: {model: sim-truth, protocol: p.yaml}\nparameters:\n  grid:\n"
                     "    protocol.profiles[0].offset: [0.0, 0.5]\nfigures: [final_state]\n")
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep)
    assert info.value.field == "parameters.protocol.profiles[0].offset (point 1)" and info.value.value == 0.5
    sweep.write_text("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  grid:\n"
                     "    theory.offset: [0.1, 0.2]\nfigures: [threshold.alpha]\n")
    with pytest.raises(ConfigError) as info:
        load_sweep(sweep)
    assert info.value.field == "parameters.theory.offset (point 1)" and info.value.value == 0.2
