"""Protocol files: validation with file/field/value errors, defaults, the dry-run description."""

from pathlib import Path

import pytest

from labctl.errors import ConfigError
from labctl.protocol import describe, load_protocol

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "protocols"

MINIMAL = """
protocol: t
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 1}
  - {ramp_to: 3.0, rate: 0.1, until: snap-down}
"""


def write(tmp_path, text, name="p.yaml"):
    f = tmp_path / name
    f.write_text(text)
    return f


def test_minimal_protocol_gets_documented_defaults(tmp_path):
    p = load_protocol(write(tmp_path, MINIMAL))
    assert p.bc == "clamped" and p.eps == 0.012
    assert p.profiles[0].params == {"width": 0.7, "offset": 0.0}
    assert p.limits.max_temp_c == 85.0 and p.control.controller == "bang-bang"
    assert p.duration_s == pytest.approx(31.0)
    assert p.text.startswith("\nprotocol: t")


@pytest.mark.parametrize("patch, field, value", [
    ("bc: hinged\n", "bc", "hinged"),
    ("eps: -0.01\n", "eps", "-0.01"),
    ("limits: {max_temp_c: 500}\n", "limits.max_temp_c", "500"),
    ("limits: {max_temp: 80}\n", "limits.max_temp", "80"),
    ("control: {controller: pid}\n", "control.controller", "pid"),
    ("target: {affine: true}\nbc: pinned\n", "target.affine", "True"),
    ("control: {hold_mode0: true}\nbc: pinned\n", "control.hold_mode0", "True"),
    ("control: {switch_spread_k: -0.5}\n", "control.switch_spread_k", "-0.5"),
    ("control: {mode0_trim_s: 5}\n", "control.mode0_trim_s", "5"),
    ("recording: {compression: zip}\n", "recording.compression", "zip"),
    ("colour: red\n", "colour", "red"),
])
def test_errors_name_file_field_and_value(tmp_path, patch, field, value):
    f = write(tmp_path, MINIMAL + patch)
    with pytest.raises(ConfigError) as info:
        load_protocol(f)
    msg = str(info.value)
    assert msg.startswith(f"{f}: {field}:") and value in msg


def test_bad_profile_entries(tmp_path):
    f = write(tmp_path, MINIMAL.replace("{name: rect, width: 0.7}", "{name: rect, width: 1.7}"))
    with pytest.raises(ConfigError, match=r"profiles\[0\]\.width"):
        load_protocol(f)
    f = write(tmp_path, MINIMAL.replace("{name: rect, width: 0.7}", "{name: file, path: nope.csv}"))
    with pytest.raises(ConfigError, match=r"profiles\[0\]\.path: no such file"):
        load_protocol(f)


def test_yaml_syntax_error_names_the_line(tmp_path):
    f = write(tmp_path, "protocol: t\nprofiles: [\n")
    with pytest.raises(ConfigError, match=r"line \d+"):
        load_protocol(f)


def test_describe_lists_every_segment(tmp_path):
    lines = describe(load_protocol(write(tmp_path, MINIMAL)))
    assert any("hold" in ln for ln in lines)
    assert any("ramp alpha +0.000 -> +3.000/L (or until snap-down)" in ln for ln in lines)
    assert lines[-1].startswith("duration 31.0 s")


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.yaml")), ids=lambda p: p.name)
def test_example_protocols_validate(path):
    p = load_protocol(path)
    assert p.duration_s > 0


@pytest.mark.parametrize("line, field, hint", [
    ("{ramp_to: 3.0, rte: 0.1, until: snap-down}", "program[1].rte", "did you mean rate?"),
    ("{ramp_to: 3.0, durations: 10}", "program[1].durations", "did you mean duration?"),
    ("{ramp_to: 3.0, rate: 0.1, untill: snap-down}", "program[1].untill", "did you mean until?"),
    ("{holt: 1}", "program[1]", "each segment needs exactly one of"),
])
def test_a_misspelt_segment_field_is_named(tmp_path, line, field, hint):
    """A typo inside a programme step is named (with the field it likely meant) before any
    rule it breaks: 'rte' is not reported as a ramp missing its rate."""
    text = MINIMAL.replace("{ramp_to: 3.0, rate: 0.1, until: snap-down}", line)
    with pytest.raises(ConfigError) as err:
        load_protocol(write(tmp_path, text))
    msg = str(err.value)
    assert f": {field}:" in msg and hint in msg, msg


def test_a_misspelt_required_profile_field_is_named(tmp_path):
    """A required field that is absent while a field of a very close name is present names
    that field as a likely misspelling."""
    with pytest.raises(ConfigError) as err:
        load_protocol(write(tmp_path, MINIMAL.replace("width: 0.7", "widht: 0.7")))
    assert ": profiles[0].width: required field is missing (the file has 'widht': a misspelling?) (got None)" \
        in str(err.value)
