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

import difflib
import math
import os
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from labctl.errors import ConfigError

_MISSING = object()


#: largest configuration file read, bytes: a protocol, scene, rig or calibration file is a few
#: kB; a CSV profile or a calibration table at most a few MB
MAX_CONFIG_BYTES = 16 * 1024 * 1024
#: most values (mappings, lists, scalars) a YAML document may expand to, aliases counted at
#: every place they are used: a billion-laughs file of 2 kB expands to ~10^9 values
MAX_YAML_VALUES = 2_000_000
#: deepest nesting of mappings and lists in a YAML document
MAX_YAML_DEPTH = 100


def _yaml_error_class():
    import yaml

    class YamlBoundsError(yaml.YAMLError):
        """A YAML document beyond what a configuration may hold (size, depth, aliases) or with
        a duplicate key. ``problem`` says what, ``problem_mark`` where (may be None)."""

        def __init__(self, problem: str, mark=None):
            super().__init__(problem)
            self.problem = problem
            self.problem_mark = mark

    return YamlBoundsError


_BOUNDS_ERROR = None


def _bounds_error(problem: str, mark=None):
    global _BOUNDS_ERROR
    if _BOUNDS_ERROR is None:
        _BOUNDS_ERROR = _yaml_error_class()
    return _BOUNDS_ERROR(problem, mark)


_LOADER = None


def _loader():
    """PyYAML's SafeLoader with YAML 1.2 floats: ``3.0e6`` and ``1e-5`` are numbers (YAML 1.1,
    PyYAML's default, reads them as strings unless written ``3.0e+6``), a trap for every
    physical constant in a scene or rig file. It also refuses a duplicate key in a mapping
    (PyYAML keeps the last one silently) and nesting deeper than ``MAX_YAML_DEPTH`` (PyYAML's
    composer recurses once per level)."""
    global _LOADER
    if _LOADER is not None:
        return _LOADER
    import re

    import yaml
    from yaml.nodes import MappingNode, ScalarNode

    class Loader(yaml.SafeLoader):
        _depth = 0

        def compose_node(self, parent, index):
            self._depth += 1
            try:
                if self._depth > MAX_YAML_DEPTH:
                    raise _bounds_error(f"nested deeper than {MAX_YAML_DEPTH} levels", self.peek_event().start_mark)
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1

        def construct_mapping(self, node, deep=False):
            if isinstance(node, MappingNode):
                seen: dict = {}
                for key_node, _value in node.value:
                    if not isinstance(key_node, ScalarNode) or key_node.tag == "tag:yaml.org,2002:merge":
                        continue
                    key = self.construct_object(key_node)
                    try:
                        first = seen.setdefault(key, key_node)
                    except TypeError:
                        continue
                    if first is not key_node:
                        raise _bounds_error(f"duplicate key {str(key)[:40]!r} (first at line "
                                            f"{first.start_mark.line + 1})", key_node.start_mark)
            return super().construct_mapping(node, deep=deep)

    Loader.add_implicit_resolver(
        "tag:yaml.org,2002:float",
        re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                    |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                    |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
        list("-+0123456789."))
    _LOADER = Loader
    return Loader


def _expanded_values(root) -> int:
    """How many values the node graph ``root`` stands for once every alias is expanded
    (shared nodes counted once per use); raises on a recursive alias. Linear in the number of
    distinct nodes."""
    from yaml.nodes import MappingNode, SequenceNode

    counts: dict[int, int] = {}
    active: set[int] = set()
    stack = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if done:
            active.discard(key)
            if isinstance(node, SequenceNode):
                children = node.value
            elif isinstance(node, MappingNode):
                children = [n for pair in node.value for n in pair]
            else:
                children = ()
            counts[key] = 1 + sum(counts[id(c)] for c in children)
            continue
        if key in counts:
            continue
        if key in active:
            raise _bounds_error("a recursive alias (a value that contains itself)", node.start_mark)
        active.add(key)
        stack.append((node, True))
        if isinstance(node, SequenceNode):
            stack.extend((c, False) for c in node.value if id(c) not in counts)
        elif isinstance(node, MappingNode):
            stack.extend((c, False) for pair in node.value for c in pair if id(c) not in counts)
    return counts[id(root)]


def parse_yaml_text(text: str):
    """Parse YAML text with the configuration loader (YAML 1.2 floats, no duplicate keys).

    Bounded before any value is built: at most ``MAX_YAML_DEPTH`` levels of nesting and
    ``MAX_YAML_VALUES`` values with aliases expanded (an alias bomb is refused in
    milliseconds instead of taking gigabytes). Every refusal is a ``yaml.YAMLError``.
    """
    if len(text) > MAX_CONFIG_BYTES:
        raise _bounds_error(f"{len(text)} characters; a configuration is at most {MAX_CONFIG_BYTES} bytes")
    loader = _loader()(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        n = _expanded_values(node)
        if n > MAX_YAML_VALUES:
            raise _bounds_error(f"expands to {n:.3g} values with its aliases (at most {MAX_YAML_VALUES:,}): "
                                "an alias bomb?", node.start_mark)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def read_config_text(path: str | Path, what: str = "file", max_bytes: int = MAX_CONFIG_BYTES) -> str:
    """The text of a configuration file (YAML, CSV), for every reader of such files.

    UTF-8, with or without a byte-order mark. ConfigError naming the file for an unreadable
    file, one larger than ``max_bytes``, UTF-16/32 text, or bytes that are not UTF-8 (with the
    line and byte offset of the first bad byte: a Latin-1 file, binary data).
    """
    path = Path(path)
    src = str(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(max_bytes + 1)
    except OSError as exc:
        raise ConfigError(src, what, src, f"cannot read: {exc.strerror or exc}") from None
    if len(raw) > max_bytes:
        raise ConfigError(src, what, path.name, f"larger than the {max_bytes} bytes a {what} file may have")
    for bom, name in ((b"\xff\xfe\x00\x00", "UTF-32"), (b"\x00\x00\xfe\xff", "UTF-32"), (b"\xff\xfe", "UTF-16"),
                      (b"\xfe\xff", "UTF-16")):
        if raw.startswith(bom):
            raise ConfigError(src, what, name, "the file is not UTF-8 text; save it as UTF-8")
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    nul = raw.find(b"\x00")
    if nul >= 0:
        line = raw.count(b"\n", 0, nul) + 1
        raise ConfigError(src, f"line {line}", f"byte 0x00 at offset {nul}",
                          "not text (UTF-16 without a byte-order mark, or binary data); save it as UTF-8")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(src, f"line {line}", f"byte 0x{raw[exc.start]:02x} at offset {exc.start}",
                          "not UTF-8 text (Latin-1? binary data?); save it as UTF-8") from None


def check_output_file(path: str | Path, option: str) -> Path:
    """Check, before a run or a measurement starts, that the file ``path`` can be written at its
    end: its folder exists and is writable, and it is not a folder. UsageError naming
    ``option`` (the command-line flag) otherwise."""
    from labctl.errors import UsageError

    path = Path(path)
    folder = path.parent
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a folder, not a file")
    if not folder.is_dir():
        raise UsageError(f"{option} {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise UsageError(f"{option} {path}: cannot be written (no permission)")
    return path


def check_output_folder(path: str | Path, option: str) -> Path:
    """Create the folder ``path`` (and its parents) if missing and check that files can be
    written in it, by writing and removing one: /proc or a read-only mount is refused before
    anything runs. UsageError naming ``option`` otherwise."""
    import tempfile

    from labctl.errors import UsageError

    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=path, prefix=".labctl-write-check-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot write there ({exc.strerror or exc})") from None
    return path


def load_yaml(path: str | Path, what: str = "file") -> "Section":
    """Parse a YAML file whose top level is a mapping; ConfigError on any problem (see
    :func:`read_config_text` and :func:`parse_yaml_text`), and when ``what`` is a protocol,
    rig, scene or sweep and the file is another of them. The returned section's ``text`` is
    the file's text as read."""
    import yaml

    path = Path(path)
    src = str(path)
    text = read_config_text(path, what)
    try:
        data = parse_yaml_text(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else what
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(src, where, path.name, f"not valid YAML: {problem}") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(src, what, type(data).__name__, "the top level must be a mapping")
    _refuse_other_kind(data, src, what)
    sec = Section(data, src, "")
    sec.text = text
    return sec


#: the files a user may hand one command for another's, and the top-level field that names
#: a file of each kind that has no ``kind:`` field (protocol and rig files)
_FILE_KINDS = ("protocol", "rig", "scene", "sweep")
_NAME_FIELDS = {"protocol": "protocol", "rig": "rig"}
#: the ``kind:`` values of the files that have one (labctl.kbar_curve.FILE_KIND too)
_OTHER_KINDS = ("scene", "sweep", "kbar_curve")


def _refuse_other_kind(data: dict, src: str, what: str) -> None:
    """ConfigError when a protocol, rig, scene or sweep file was given where another of them
    was expected (known by its ``kind:``, or by the ``protocol:`` / ``rig:`` field that names
    a protocol or a rig): the file's kind said, not its first missing field."""
    if what not in _FILE_KINDS:
        return
    kind = data.get("kind")
    if kind in _OTHER_KINDS and kind != what:  # (an unknown kind is the reader's to refuse)
        raise ConfigError(src, "kind", kind, f"this is a {kind} file, not a {what} file")
    for other, key in _NAME_FIELDS.items():
        if other != what and key in data:
            raise ConfigError(src, key, data[key], f"this is a {other} file, not a {what} file")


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
        self.text: str | None = None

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
            raise self._missing(key)
        return default

    def _missing(self, key: str) -> ConfigError:
        """The error for a required ``key`` that is absent, naming a field not read yet whose
        name is very close to it as a likely misspelling (``widht`` for ``width``; the cutoff
        keeps out real fields of a similar name, such as ``y_mm`` for ``x_mm``)."""
        unread = [k for k in self.data if isinstance(k, str) and k not in self._used]
        close = difflib.get_close_matches(key, unread, n=1, cutoff=0.8)
        hint = f" (the file has {close[0]!r}: a misspelling?)" if close else ""
        return ConfigError(self.file, self.field(key), None, f"required field is missing{hint}")

    def accept(self, *keys: str) -> None:
        """Count ``keys`` among this section's fields whether or not the file sets them (a
        reader that skips an absent field still names it in :meth:`reject_unknown`'s list of
        known fields)."""
        self._used.update(keys)

    def reject_unknown(self) -> None:
        """Error on the first key that no accessor asked for (catches misspelt fields)."""
        unknown = [k for k in self.data if k not in self._used]
        if unknown:
            k = unknown[0]
            known = sorted(self._used)
            close = difflib.get_close_matches(str(k), known, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise self.error(str(k), self.data[k],
                             f"unknown field ({hint}known fields here: {', '.join(known) or 'none'})")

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
