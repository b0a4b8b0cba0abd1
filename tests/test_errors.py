from labctl.errors import ConfigError


def test_config_error_names_file_field_value():
    err = ConfigError("proto.yaml", "segments[2].alpha_per_L", "abc", "must be a number")
    assert str(err) == "proto.yaml: segments[2].alpha_per_L: must be a number (got 'abc')"
