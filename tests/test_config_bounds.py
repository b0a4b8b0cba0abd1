"""Hostile configuration files: each is a one-line ConfigError naming the file, quickly and in
little memory, never a traceback (alias bombs, deep nesting, encodings, random bytes, duplicate
keys). The files are generated here."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import pytest

from labctl.config import MAX_YAML_VALUES, load_yaml, parse_yaml_text, read_config_text
from labctl.errors import ConfigError, short_repr

ROOT = Path(__file__).resolve().parents[1]


def billion_laughs(levels: int = 9) -> str:
    text = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n"
    for i in range(1, levels):
        prev, cur = chr(96 + i), chr(97 + i)
        text += f"{cur}: &{cur} [{', '.join(['*' + prev] * 9)}]\n"
    return text


HOSTILE = {
    "bomb.yaml": lambda: billion_laughs().encode(),
    "deep.yaml": lambda: ("a: " + "[" * 50_000).encode(),
    "recursive.yaml": lambda: b"a: &a [1, *a]\n",
    "latin1.yaml": lambda: "protocol: caf\xe9\neps: 0.012\n".encode("latin-1"),
    "utf16.yaml": lambda: "protocol: p\neps: 0.012\n".encode("utf-16"),
    "utf16_nobom.yaml": lambda: "protocol: p\neps: 0.012\n".encode("utf-16-le"),
    "random_small.yaml": lambda: bytes(range(256)) * 20,
    "duplicate.yaml": lambda: b"eps: 0.012\neps: 0.3\n",
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_hostile_yaml_is_one_config_error_naming_the_file(tmp_path, name):
    path = tmp_path / name
    path.write_bytes(HOSTILE[name]())
    t0 = time.process_time()
    with pytest.raises(ConfigError) as info:
        load_yaml(path, what="protocol")
    msg = str(info.value)
    assert msg.startswith(str(path)) and "\n" not in msg and len(msg) < 300, msg
    assert time.process_time() - t0 < 30  # a bomb is refused without being built (it took minutes)


def test_duplicate_key_names_both_lines(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("protocol: p\neps: 0.012\nprogram: []\neps: 0.3\n")
    with pytest.raises(ConfigError, match=r"line 4.*duplicate key 'eps' \(first at line 2\)"):
        load_yaml(path)


def test_merge_keys_may_still_be_overridden():
    data = parse_yaml_text("base: &b {x: 1, y: 2}\nderived: {<<: *b, y: 3}\n")
    assert data["derived"] == {"x": 1, "y": 3}


def test_bounds_leave_ordinary_aliases_and_large_tables_alone():
    text = "row: &r [" + ", ".join(["1.5"] * 1000) + "]\ntable: [" + ", ".join(["*r"] * 500) + "]\n"
    data = parse_yaml_text(text)
    assert len(data["table"]) == 500 and data["table"][0][999] == 1.5
    assert 500 * 1000 < MAX_YAML_VALUES


def test_a_bomb_in_a_subprocess_stays_small(tmp_path):
    """The alias bomb through the CLI, in a process limited to 2 GB of address space."""
    path = tmp_path / "billion_laughs.yaml"
    path.write_text(billion_laughs())

    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (2 << 30, 2 << 30))

    proc = subprocess.run([sys.executable, "-m", "labctl", "sim", str(path), "--dry-run"], cwd=ROOT,
                          capture_output=True, text=True, timeout=120, preexec_fn=limit,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and "alias" in proc.stderr and "Traceback" not in proc.stderr


def test_oversized_file_is_refused_before_reading_it_all(tmp_path):
    path = tmp_path / "big.csv"
    with open(path, "wb") as fh:
        fh.write(os.urandom(1 << 20))
    with pytest.raises(ConfigError, match="larger than the 65536 bytes a profile file may have"):
        read_config_text(path, "profile", max_bytes=65536)


def test_utf8_with_a_byte_order_mark_reads(tmp_path):
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbfeps: 0.012\n")
    assert load_yaml(path).number("eps") == 0.012


def test_error_message_of_a_huge_value_is_short_and_cheap():
    nested: list = []
    for _ in range(10_000):
        nested = [nested]
    shared = [list(range(10))] * 10
    for _ in range(30):  # 10^30 elements if expanded
        shared = [shared] * 10
    for value in (nested, shared, "x" * 10**7, {i: i for i in range(10**5)}):
        err = ConfigError("f.yaml", "k", value, "bad")
        assert len(str(err)) < 140
    assert short_repr("abc") == "'abc'"


def test_numpy_values_are_shown_as_the_numbers_they_hold():
    import numpy as np

    from labctl.profiles import from_samples

    assert short_repr(np.float64(-0.35)) == "-0.35" and short_repr(np.int64(3)) == "3"
    assert short_repr(np.bool_(True)) == "True"
    with pytest.raises(ConfigError) as err:
        from_samples([-0.5, 0.1, -0.35, 0.5], [0.0, 1.0, 1.0, 0.0], source="p.csv")
    assert str(err.value) == "p.csv: s[2]: arc lengths must be strictly increasing (got -0.35)"
