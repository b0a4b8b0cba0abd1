from pathlib import Path

import pytest

from labctl.errors import ConfigError


def test_config_error_names_file_field_value():
    err = ConfigError("proto.yaml", "segments[2].alpha_per_L", "abc", "must be a number")
    assert str(err) == "proto.yaml: segments[2].alpha_per_L: must be a number (got 'abc')"


def test_yaml_reads_exponent_floats_as_numbers(tmp_path):
    from labctl.config import load_yaml

    f = tmp_path / "c.yaml"
    f.write_text("youngs_modulus_pa: 3.0e6\nsmall: 1e-5\nn: 12\n")
    sec = load_yaml(f)
    assert sec.number("youngs_modulus_pa") == 3.0e6 and sec.number("small") == 1e-5 and sec.integer("n") == 12


def test_a_file_of_another_kind_is_named_as_such():
    """A scene, rig, protocol or sweep file handed to a command that reads another kind says
    what the file is, not which of the expected fields it lacks."""
    from labctl.protocol import load_protocol
    from labctl.rig_file import load_rig_file
    from labctl.sweep.spec import load_sweep
    from sim.scene import load_scene

    ex = Path(__file__).resolve().parents[1] / "examples"
    cases = [
        (load_protocol, ex / "scenes" / "default.yaml", "kind: this is a scene file, not a protocol file"),
        (load_protocol, ex / "rigs" / "sim.yaml", "rig: this is a rig file, not a protocol file"),
        (load_rig_file, ex / "scenes" / "default.yaml", "kind: this is a scene file, not a rig file"),
        (load_rig_file, ex / "protocols" / "mode1_continuous.yaml",
         "protocol: this is a protocol file, not a rig file"),
        (load_scene, ex / "protocols" / "mode1_continuous.yaml", "protocol: this is a protocol file, not a scene file"),
        (load_scene, ex / "sweeps" / "tophat_nonlinear_map.yaml", "kind: this is a sweep file, not a scene file"),
        (load_scene, ex / "rigs" / "sim.yaml", "rig: this is a rig file, not a scene file"),
        (load_sweep, ex / "protocols" / "mode1_continuous.yaml", "protocol: this is a protocol file, not a sweep file"),
    ]
    for load, path, message in cases:
        with pytest.raises(ConfigError) as err:
            load(path)
        assert str(err.value).startswith(f"{path}: {message}"), str(err.value)
