"""Reading and validating YAML configuration files (rig, scene, protocol, calibration).

Every file is read through :class:`Section`, a view of one mapping that knows the file it
came from and its dotted path inside it. Each accessor validates one field and raises
:class:`~labctl.errors.ConfigError` naming the file, the field and the offending value, so a
typo or a wrong unit is caught before anything moves:

    sec = load_yaml("protocol.yaml")
    eps = sec.number("eps", min=0.0, min_inclusive=False, default=0.012)
    for seg in sec.sections("segments"):
        seg.choice("kind", ("ramp", "hold"))
    sec.reject_unknown()          # any key nobody asked for is an error (typos)
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from labctl.errors import ConfigError

_MISSING = object()


def _loader():
    """PyYAML's SafeLoader with YAML 1.2 floats: ``3.0e6`` and ``1e-5`` are numbers (YAML 1.1,
    PyYAML's default, reads them as strings unless written ``3.0e+6``), a trap for every
    physical constant in a scene or rig file."""
    import re

    import yaml

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
        list("-+0123456789."))
    return Loader


def parse_yaml_text(text: str):
    """Parse YAML text with the configuration loader (YAML 1.2 floats)."""
    import yaml

    return yaml.load(text, Loader=_loader())  # noqa: S506 - a SafeLoader subclass


def load_yaml(path: str | Path, what: str = "file") -> "Section":
    """Parse a YAML file whose top level is a mapping; ConfigError on any problem."""
    import yaml

    path = Path(path)
    src = str(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(src, what, src, f"cannot read: {exc.strerror or exc}") from None
    try:
        data = parse_yaml_text(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else what
        raise ConfigError(src, where, path.name, f"not valid YAML: {getattr(exc, 'problem', exc)}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(src, what, type(data).__name__, "the top level must be a mapping")
    return Section(data, src, "")


class Section:
    """A validated view of one mapping of a configuration file.

    data: the mapping; file: its file name (None for in-memory configs); path: dotted path of
    this mapping inside the file ("" at the top level).
    """

    def __init__(self, data: dict, file: str | None, path: str = ""):
        if not isinstance(data, dict):
            raise ConfigError(file, path or "<top>", data, "expected a mapping")
        self.data = data
        self.file = file
        self.path = path
        self._used: set[str] = set()

    # -- plumbing ---------------------------------------------------------------------
    def field(self, key: str) -> str:
        """Dotted path of ``key`` inside the file ("" names this mapping itself)."""
        if not key:
            return self.path or "<top>"
        return f"{self.path}.{key}" if self.path else key

    def error(self, key: str, value: Any, problem: str) -> ConfigError:
        return ConfigError(self.file, self.field(key), value, problem)

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default: Any = _MISSING) -> Any:
        self._used.add(key)
        if key in self.data:
            return self.data[key]
        if default is _MISSING:
            raise ConfigError(self.file, self.field(key), None, "required field is missing")
        return default

    def reject_unknown(self) -> None:
        """Error on the first key that no accessor asked for (catches misspelt fields)."""
        unknown = [k for k in self.data if k not in self._used]
        if unknown:
            k = unknown[0]
            known = ", ".join(sorted(self._used)) or "none"
            raise self.error(str(k), self.data[k], f"unknown field (known fields here: {known})")

    # -- scalars ----------------------------------------------------------------------
    def number(self, key: str, default: Any = _MISSING, *, min: float | None = None, max: float | None = None,
               min_inclusive: bool = True, max_inclusive: bool = True) -> float:
        """A finite real number within the given bounds."""
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, value, "must be a number")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, value, "must be finite")
        if min is not None and (value < min or (value == min and not min_inclusive)):
            raise self.error(key, value, f"must be {'>=' if min_inclusive else '>'} {min:g}")
        if max is not None and (value > max or (value == max and not max_inclusive)):
            raise self.error(key, value, f"must be {'<=' if max_inclusive else '<'} {max:g}")
        return value

    def integer(self, key: str, default: Any = _MISSING, *, min: int | None = None, max: int | None = None) -> int:
        """A whole number within the given bounds."""
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
            raise self.error(key, value, "must be a whole number")
        value = int(value)
        if min is not None and value < min:
            raise self.error(key, value, f"must be >= {min}")
        if max is not None and value > max:
            raise self.error(key, value, f"must be <= {max}")
        return value

    def boolean(self, key: str, default: Any = _MISSING) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, value, "must be true or false")
        return value

    def string(self, key: str, default: Any = _MISSING) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value:
            raise self.error(key, value, "must be a non-empty string")
        return value

    def choice(self, key: str, choices: Sequence[str], default: Any = _MISSING) -> str:
        value = self.raw(key, default)
        if value not in choices:
            raise self.error(key, value, f"must be one of {', '.join(map(str, choices))}")
        return value

    def path_value(self, key: str, default: Any = _MISSING, *, must_exist: bool = True) -> Path | None:
        """A file path, relative paths resolved against this file's folder."""
        value = self.raw(key, default)
        if value is None:
            return None
        if not isinstance(value, str) or not value:
            raise self.error(key, value, "must be a file path")
        path = Path(value)
        if not path.is_absolute() and self.file is not None:
            path = Path(self.file).parent / path
        if must_exist and not path.exists():
            raise self.error(key, value, f"no such file ({path})")
        return path

    def like(self, key: str, default: Any) -> Any:
        """``key`` read with the accessor that matches the type of ``default``: true/false, a
        whole number, a number, text, or a pair of numbers (for reading dataclass fields)."""
        if isinstance(default, bool):
            return self.boolean(key)
        if isinstance(default, int):
            return self.integer(key)
        if isinstance(default, float):
            return self.number(key)
        if isinstance(default, tuple) and len(default) == 2 and all(isinstance(v, float) for v in default):
            return tuple(float(v) for v in self.array(key, length=2))
        return self.string(key)

    # -- containers -------------------------------------------------------------------
    def array(self, key: str, default: Any = _MISSING, *, length: int | None = None,
              min_length: int = 0) -> np.ndarray:
        """A list of finite numbers as a float64 array, shape (n,)."""
        value = self.raw(key, default)
        if not isinstance(value, (list, tuple, np.ndarray)):
            raise self.error(key, value, "must be a list of numbers")
        out = np.empty(len(value))
        for i, item in enumerate(value):
            if isinstance(item, bool) or not isinstance(item, (int, float, np.number)) or not math.isfinite(item):
                raise ConfigError(self.file, f"{self.field(key)}[{i}]", item, "must be a finite number")
            out[i] = float(item)
        if length is not None and out.size != length:
            raise self.error(key, value, f"must have exactly {length} numbers")
        if out.size < min_length:
            raise self.error(key, value, f"must have at least {min_length} numbers")
        return out

    def section(self, key: str, default: Any = _MISSING) -> "Section":
        """A nested mapping (an absent optional one reads as empty)."""
        value = self.raw(key, {} if default is _MISSING else default)
        if value is None:
            value = {}
        if not isinstance(value, dict):
            raise self.error(key, value, "must be a mapping")
        return Section(value, self.file, self.field(key))

    def sections(self, key: str, default: Any = _MISSING, *, min_length: int = 0) -> list["Section"]:
        """A list of mappings."""
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise self.error(key, value, "must be a list")
        if len(value) < min_length:
            raise self.error(key, value, f"must have at least {min_length} entries")
        out = []
        for i, item in enumerate(value):
            if not isinstance(item, dict):
                raise ConfigError(self.file, f"{self.field(key)}[{i}]", item, "must be a mapping")
            out.append(Section(item, self.file, f"{self.field(key)}[{i}]"))
        return out

    def keys(self) -> Iterable[str]:
        return self.data.keys()
