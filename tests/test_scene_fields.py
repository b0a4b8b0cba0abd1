"""A misspelt field in a scene file is refused with a hint that lists every field its section
accepts (not only those the file sets) and suggests the close match."""

import copy
import re
from pathlib import Path

import pytest
import yaml

from labctl.errors import ConfigError
from sim.scene import scene_from_mapping

ROOT = Path(__file__).resolve().parent.parent
#: the lab's rig with every field spelled out: the reference for what each section accepts
DEFAULT = yaml.safe_load((ROOT / "examples/scenes/default.yaml").read_text())


def _sections(data: dict, path: tuple = ()):
    """(path, mapping) of every mapping in the scene, the top level included."""
    yield path, data
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _sections(value, path + (key,))


def _known_fields(message: str) -> set[str]:
    m = re.search(r"known fields here: ([^)]*)\)", message)
    assert m, message
    return set(m.group(1).split(", "))


SECTIONS = [p for p, _ in _sections(DEFAULT)]


@pytest.mark.parametrize("path", SECTIONS, ids=lambda p: ".".join(p) or "<top>")
def test_an_unknown_field_lists_every_field_the_section_accepts(path):
    """A file that sets nothing but the misspelt field: the hint still lists every field
    default.yaml spells out for that section."""
    data: dict = {}
    node = data
    for key in path:
        node = node.setdefault(key, {})
    node["zz_not_a_field"] = 1
    with pytest.raises(ConfigError) as info:
        scene_from_mapping(data, "s.yaml")
    assert info.value.field == ".".join(path + ("zz_not_a_field",))
    reference = DEFAULT
    for key in path:
        reference = reference[key]
    assert set(reference) <= _known_fields(str(info.value)), set(reference) - _known_fields(str(info.value))


def test_the_hint_suggests_the_close_match():
    data = {"material": {"clamp_conductanse_w_k": 3.6e-3}}
    with pytest.raises(ConfigError) as info:
        scene_from_mapping(data, "s.yaml")
    msg = str(info.value)
    assert info.value.field == "material.clamp_conductanse_w_k"
    assert "did you mean clamp_conductance_w_k?" in msg and "clamp_conductance_w_k" in _known_fields(msg)


def test_the_default_scene_still_reads():
    assert scene_from_mapping(copy.deepcopy(DEFAULT), "default.yaml").name
