"""A sweep's errors name the full field path of what is wrong: in a theory base
``base.theory.<argument>`` (not ``base``), with the argument's value."""

import pytest

from labctl.errors import ConfigError
from labctl.sweep.spec import load_sweep

SWEEP = """\
base:
  model: theory
  theory: {{{theory}, bc: clamped, eps: 0.012}}
parameters:
  grid:
    theory.eps: [0.01, 0.02]
figures: [threshold.alpha]
"""


@pytest.mark.parametrize("theory, field, value", [
    ("profile: blob, width: 0.7", "base.theory.profile", "blob"),
    ("profile: rect, width: 1.7", "base.theory.width", 1.7),
    ("profile: rect, width: 0.7, offset: 0.5", "base.theory.offset", 0.5),
    ("profile: rect, width: 0.7, widht: 0.5", "base.theory.widht", 0.5),
    ("profile: rect, width: 0.7, json: true", "base.theory.json", True),
])
def test_a_bad_theory_base_names_its_field(tmp_path, theory, field, value):
    path = tmp_path / "s.yaml"
    path.write_text(SWEEP.format(theory=theory))
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.file == str(path) and info.value.field == field and info.value.value == value, info.value


def test_a_bad_point_names_its_parameter(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  grid:\n"
                    "    theory.eps: [0.01]\n    theory.profile: [rect, blob]\nfigures: [threshold.alpha]\n")
    with pytest.raises(ConfigError) as info:
        load_sweep(path)
    assert info.value.field == "parameters.theory.profile (point 1)" and info.value.value == "blob"
