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
