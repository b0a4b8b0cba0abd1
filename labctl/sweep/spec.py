"""Sweep files: what a study varies, over which base, and which figures it keeps.

    version: 1
    kind: sweep
    name: upsnap-clamp-ramp
    base:
      model: sim-perception           # sim-perception | theory (see MODELS)
      protocol: ../protocols/central70_hysteresis.yaml   # relative to this file
      scene: ../scenes/default.yaml   # optional (default: the lab's rig)
    parameters:
      grid:                           # the Cartesian product; the last path varies fastest
        scene.material.clamp_conductance_w_k: [1.0e-3, 3.6e-3, 1.0e-2]
        protocol.program[3].rate: [0.01, 0.02]
    figures:
      up_alpha: {path: "snaps[direction=up].alpha", theory: "theory[0].realisable.negative.alpha_per_L"}
      final_state: final_state

A theory base is the arguments of ``labctl theory`` as a mapping (``base: {model: theory,
theory: {profile: rect, width: 0.7, bc: clamped, eps: 0.012, method: nonlinear}}``), its
parameters ``theory.ARG`` and its figures paths into ``labctl theory --json``.

Parameters are dotted paths into the parsed base (``scene.``, ``protocol.`` or ``theory.``
first; ``name[i]`` indexes a list). Points are one of ``grid`` (mapping path -> values),
``points`` (a list of mappings path -> value) or ``random`` (``n``, ``seed`` and ``ranges``:
path -> ``[lo, hi]`` uniform, or ``{choices: [...]}``). Figures are paths into what a point
produces (the run summary of ``labctl sim --summary-json``, or theory's JSON); a list step may
select by index (``snaps[0]``) or by the first entry whose key has a value
(``snaps[direction=up]``). A figure absent from a point's output (no snap happened) is null
in its row, not a failure.

:func:`load_sweep` validates the whole study before anything runs: every point is applied to
the base and read through the project's own loaders (:func:`labctl.protocol.parse_protocol`,
:func:`sim.scene.scene_from_mapping`, ``labctl theory``'s parser and checks); an error names
the sweep file, the field and the value (:class:`~labctl.errors.ConfigError`).
"""

from __future__ import annotations

import copy
import dataclasses
import hashlib
import itertools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labctl.config import Section, load_yaml, parse_yaml_text
from labctl.errors import ConfigError, LabctlError

SWEEP_VERSION = 1
#: the point models a base may name. sim-perception: a full simulated run (rendered frames,
#: the perception pipeline, the loop). sim-truth: the same loop on the world's truth, nothing
#: rendered (sim.truth_perception: the model for thresholds and other figures perception's
#: error does not enter). theory: ``labctl theory``.
MODELS = ("sim-perception", "sim-truth", "theory")
#: what each model's parameter paths start with
ROOTS = {"sim-perception": ("protocol", "scene"), "sim-truth": ("protocol", "scene"), "theory": ("theory",)}
#: the top-level keys of a simulated run's summary (labctl.loop.RunResult.summary, plus the
#: "theory" and "world" entries ``labctl sim`` adds)
SUMMARY_KEYS = ("exit_status", "message", "ticks", "duration_s", "wall_s", "realtime_factor",
                "cpu_per_tick_over_period", "tick_compute_ms", "late_ticks", "unused_frames",
                "tracking_error_kbar_rms", "snaps", "transitions", "final_state", "safety_ticks", "theory",
                "world")
#: the keys ``labctl theory --json`` always has (sim.theory_result.TheoryResult.to_json) and
#: the methods' extras (shallow and nonlinear)
THEORY_KEYS = ("bc", "eps", "method", "profile", "threshold", "energy_release", "passive", "mechanism", "opposes",
               "f_after_snap", "eps_fab_per_alpha2", "n_modes", "f_modes", "mode_amplitudes_per_alpha",
               "nonlinear")
#: the keys inside those of THEORY_KEYS that every result has, whatever the method
#: (sim.theory_result.TheoryResult.to_json; tests/test_sweep.py checks the two agree)
THEORY_NESTED_KEYS = {"threshold": ("alpha", "alpha_per_sqrt_eps", "f", "transition"),
                      "energy_release": ("per_alpha2", "per_eps"), "passive": ("eps_threshold_over_eps_fab",)}
#: theory arguments that would name a file on the driver's machine (they cannot travel)
THEORY_FILE_ARGS = ("profile_file",)

#: the table's own columns (figures may not take these names)
RESERVED_COLUMNS = ("point", "point_id", "status", "model", "labctl_version", "seed", "sample_seed", "wall_s")

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_\-]*)((?:\[[^\]]+\])*)$")
_INDEX = re.compile(r"\[([^\]]+)\]")


# --------------------------------------------------------------------------------------
# Dotted paths
# --------------------------------------------------------------------------------------


def parse_path(text: str, *, filters: bool) -> tuple[Any, ...]:
    """The steps of a dotted path: str keys, int list indices and (key, value) list filters.

    ``protocol.program[3].rate`` -> ("protocol", "program", 3, "rate");
    ``snaps[direction=up].alpha`` -> ("snaps", ("direction", "up"), "alpha"). ValueError when
    the text is not a path (or has a filter and ``filters`` is False)."""
    if not isinstance(text, str) or not text:
        raise ValueError("must be a dotted path such as strip.eps or program[2].rate")
    steps: list[Any] = []
    for part in text.split("."):
        m = _STEP.match(part)
        if m is None:
            raise ValueError(f"{part!r} is not a key (letters, digits, _ and -) with optional [index]")
        steps.append(m.group(1))
        for idx in _INDEX.findall(m.group(2)):
            if re.fullmatch(r"\d+", idx):
                steps.append(int(idx))
            elif filters and re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*=[^=]+", idx):
                k, v = idx.split("=", 1)
                steps.append((k, v))
            else:
                raise ValueError(f"[{idx}] is not a list index" + (" or a key=value selection" if filters else ""))
    return tuple(steps)


def set_path(data: dict, steps: tuple[Any, ...], value: Any) -> None:
    """Set ``value`` at ``steps`` inside the parsed YAML ``data`` (in place). Missing mapping keys
    are created (the loader then refuses any key it does not know); a list index must exist.
    ValueError naming the step that cannot be followed."""
    node: Any = data
    for i, step in enumerate(steps):
        last = i == len(steps) - 1
        where = _show(steps[:i + 1])
        if isinstance(step, int):
            if not isinstance(node, list):
                raise ValueError(f"{where}: {_show(steps[:i]) or 'the base'} is not a list")
            if step >= len(node):
                raise ValueError(f"{where}: the list has {len(node)} entries")
            if last:
                node[step] = value
            else:
                node = node[step]
            continue
        if not isinstance(node, dict):
            raise ValueError(f"{where}: {_show(steps[:i]) or 'the base'} is not a mapping")
        if last:
            node[step] = value
        else:
            if node.get(step) is None:
                node[step] = {}
            node = node[step]


def get_path(data: Any, steps: tuple[Any, ...]) -> Any:
    """The value at ``steps`` (keys, indices, (key, value) filters: first entry whose key's
    value, as text, equals it), or None when any step is absent."""
    node = data
    for step in steps:
        if isinstance(step, tuple):
            if not isinstance(node, list):
                return None
            key, want = step
            node = next((e for e in node if isinstance(e, dict) and str(e.get(key)) == want), None)
        elif isinstance(step, int):
            node = node[step] if isinstance(node, list) and step < len(node) else None
        else:
            node = node.get(step) if isinstance(node, dict) else None
        if node is None:
            return None
    return node


def _show(steps: tuple[Any, ...]) -> str:
    out = ""
    for s in steps:
        if isinstance(s, int):
            out += f"[{s}]"
        elif isinstance(s, tuple):
            out += f"[{s[0]}={s[1]}]"
        else:
            out += f".{s}" if out else s
    return out


# --------------------------------------------------------------------------------------
# The sweep
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Figure:
    """A kept figure: its column ``name``, the ``path`` into a point's output, and optionally
    ``theory``, the path of the theory's prediction of the same figure (column ``NAME.theory``)."""

    name: str
    path: str
    theory: str | None = None


@dataclass(frozen=True)
class Sweep:
    """A validated sweep.

    file: the sweep file. model: one of MODELS. protocol_text / scene_text: the base files as
    text ("" for none: the scene defaults to the lab's rig); protocol_name / scene_name: where
    they came from (for messages and the table). theory: the theory query (argument -> value).
    parameters: the varied paths, in order. points: one mapping path -> value per point.
    sample_seed: the random sample's seed (None unless ``random``). figures: what to keep.
    """

    file: str
    name: str
    model: str
    protocol_text: str
    protocol_name: str
    scene_text: str
    scene_name: str
    theory: dict
    parameters: tuple[str, ...]
    points: tuple[dict, ...]
    sample_seed: int | None
    figures: tuple[Figure, ...]

    @property
    def digest(self) -> str:
        """A hash of everything that decides the results (base texts, points, figures)."""
        return _digest({"model": self.model, "protocol": self.protocol_text, "scene": self.scene_text,
                        "theory": self.theory, "points": list(self.points),
                        "figures": [(f.name, f.path, f.theory) for f in self.figures]})

    def point_id(self, index: int) -> str:
        """The id of point ``index``: a hash of the base and its parameter values (its part's name)."""
        return f"{index:05d}-" + _digest({"model": self.model, "protocol": self.protocol_text,
                                         "scene": self.scene_text, "theory": self.theory,
                                         "point": self.points[index]})[:12]


def _digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


def load_sweep(path: str | Path) -> Sweep:
    """Read a sweep file and validate every point against the base (ConfigError naming the
    sweep file, the field and the value; a base file's own errors name that file)."""
    sec = load_yaml(path, what="sweep")
    file = str(path)
    version = sec.integer("version", SWEEP_VERSION, min=1)
    if version > SWEEP_VERSION:
        raise sec.error("version", version,
                        f"written for a newer labctl (this one reads sweep version {SWEEP_VERSION})")
    sec.choice("kind", ("sweep",), default="sweep")
    name = sec.string("name", Path(file).stem)

    base = sec.section("base")
    model = base.choice("model", MODELS, default="theory" if base.has("theory") else "sim-perception")
    protocol_text = scene_text = ""
    protocol_name = scene_name = ""
    theory: dict = {}
    if model == "theory":
        theory = base.section("theory").data
        if not theory:
            raise base.error("theory", theory, "a theory base needs the query (e.g. {profile: rect, width: 0.7})")
    else:
        protocol_name, protocol_text = _read_base_file(base, "protocol", required=False)
        scene_name, scene_text = _read_base_file(base, "scene", required=False)
    base.reject_unknown()

    psec = sec.section("parameters")
    parameters, points, sample_seed = _read_points(psec, model)
    psec.reject_unknown()
    figures = _read_figures(sec, model)
    sec.reject_unknown()

    sweep = Sweep(file, name, model, protocol_text, protocol_name, scene_text, scene_name, theory, parameters,
                  tuple(points), sample_seed, figures)
    validate_points(sweep)
    return sweep


def _read_base_file(base: Section, key: str, *, required: bool) -> tuple[str, str]:
    """(name, text) of a base file named relative to the sweep file ("", "" when absent)."""
    if not base.has(key) and not required:
        if key == "protocol":
            from labctl.cli._experiment import default_protocol_path

            p = default_protocol_path()
            return f"built-in {p.name}", p.read_text()
        return "built-in default", ""
    p = base.path_value(key)
    try:
        return str(p), p.read_text()
    except OSError as exc:
        raise base.error(key, str(p), f"cannot read: {exc.strerror or exc}") from None


def _check_root(sec: Section, key: str, path: str, model: str) -> None:
    try:
        steps = parse_path(path, filters=False)
    except ValueError as exc:
        raise ConfigError(sec.file, sec.field(key), path, str(exc)) from None
    roots = ROOTS[model]
    if steps[0] not in roots or len(steps) < 2:
        raise ConfigError(sec.file, sec.field(key), path,
                          f"unknown parameter path: a {model} base's paths start with "
                          + " or ".join(f"{r}." for r in roots))


def _number_list(values: list) -> list:
    """Numbers of one parameter as one type: floats if any is a float (one Parquet column)."""
    if any(isinstance(v, float) for v in values) and all(
            isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values]
    return list(values)


def _read_points(psec: Section, model: str) -> tuple[tuple[str, ...], list[dict], int | None]:
    kinds = [k for k in ("grid", "points", "random") if psec.has(k)]
    if len(kinds) != 1:
        raise psec.error("", sorted(psec.data) if psec.data else None,
                         "give exactly one of grid, points, random")
    kind = kinds[0]
    if kind == "grid":
        grid = psec.section("grid")
        if not grid.data:
            raise grid.error("", grid.data, "an empty grid has no points")
        axes = []
        for key in grid.keys():
            _check_root(grid, key, key, model)
            values = grid.raw(key)
            if not isinstance(values, list) or not values:
                raise grid.error(key, values, "must be a non-empty list of values")
            axes.append((key, _number_list(values)))
        paths = tuple(k for k, _ in axes)
        points = [dict(zip(paths, combo)) for combo in itertools.product(*(v for _, v in axes))]
        return paths, points, None
    if kind == "points":
        raw = psec.raw("points")
        if not isinstance(raw, list) or not raw:
            raise psec.error("points", raw, "must be a non-empty list of mappings path -> value")
        paths: list[str] = []
        for i, pt in enumerate(raw):
            if not isinstance(pt, dict) or not pt:
                raise ConfigError(psec.file, f"{psec.field('points')}[{i}]", pt, "must be a mapping path -> value")
            for key in pt:
                if key not in paths:
                    _check_root(Section(pt, psec.file, f"{psec.field('points')}[{i}]"), key, key, model)
                    paths.append(key)
        missing = [(i, p) for i, pt in enumerate(raw) for p in paths if p not in pt]
        if missing:
            i, p = missing[0]
            raise ConfigError(psec.file, f"{psec.field('points')}[{i}]", raw[i],
                              f"every point sets the same parameters ({p} is missing)")
        cols = {p: _number_list([pt[p] for pt in raw]) for p in paths}
        return tuple(paths), [{p: cols[p][i] for p in paths} for i in range(len(raw))], None
    rnd = psec.section("random")
    n = rnd.integer("n", min=1)
    seed = rnd.integer("seed", min=0)
    ranges = rnd.section("ranges")
    if not ranges.data:
        raise ranges.error("", ranges.data, "a random sample needs at least one parameter range")
    import numpy as np

    rng = np.random.default_rng(seed)
    columns: dict[str, list] = {}
    for key in ranges.keys():
        _check_root(ranges, key, key, model)
        spec = ranges.raw(key)
        if isinstance(spec, dict):
            choices = Section(spec, ranges.file, ranges.field(key)).raw("choices")
            if not isinstance(choices, list) or not choices:
                raise ranges.error(key, spec, "{choices: [...]} needs a non-empty list")
            columns[key] = _number_list([choices[int(i)] for i in rng.integers(0, len(choices), n)])
        else:
            lo, hi = ranges.array(key, length=2)
            if not lo < hi:
                raise ranges.error(key, spec, "must be [lo, hi] with lo < hi")
            columns[key] = [float(v) for v in rng.uniform(lo, hi, n)]
    rnd.reject_unknown()
    paths = tuple(columns)
    return paths, [{p: columns[p][i] for p in paths} for i in range(n)], seed


def _read_figures(sec: Section, model: str) -> tuple[Figure, ...]:
    raw = sec.raw("figures")
    known = THEORY_KEYS if model == "theory" else SUMMARY_KEYS
    items: list[tuple[str, Any]]
    if isinstance(raw, list):
        items = [(str(p), p) for p in raw]
    elif isinstance(raw, dict):
        items = list(raw.items())
    else:
        raise sec.error("figures", raw, "must be a list of paths or a mapping name -> path")
    if not items:
        raise sec.error("figures", raw, "a sweep keeps at least one figure")
    out = []
    for name, spec in items:
        field = f"figures.{name}" if isinstance(raw, dict) else f"figures[{len(out)}]"
        theory_path = None
        if isinstance(spec, dict):
            fs = Section(spec, sec.file, field)
            path = fs.string("path")
            if fs.has("theory"):
                theory_path = fs.string("theory")
            fs.reject_unknown()
        else:
            path = spec
        for what, p in (("path", path), ("theory", theory_path)):
            if p is None:
                continue
            try:
                steps = parse_path(p, filters=True)
            except ValueError as exc:
                raise ConfigError(sec.file, field, p, str(exc)) from None
            allowed = known if what == "path" else ("theory",) if model != "theory" else known
            if steps[0] not in allowed:
                raise ConfigError(sec.file, field, p, f"unknown figure: a {model} point's output has "
                                  + ", ".join(allowed))
            inner = THEORY_NESTED_KEYS.get(steps[0]) if model == "theory" and len(steps) > 1 else None
            if inner is not None and steps[1] not in inner:
                raise ConfigError(sec.file, field, p, f"unknown figure: {steps[0]} has " + ", ".join(inner))
        if str(name) in RESERVED_COLUMNS or "." in str(name) and isinstance(raw, dict):
            raise ConfigError(sec.file, field, name, "a figure's name may not contain '.' nor be one of the "
                              "table's own columns (" + ", ".join(RESERVED_COLUMNS) + ")")
        out.append(Figure(str(name), path, theory_path))
    return tuple(out)


# --------------------------------------------------------------------------------------
# Applying a point to the base, and validating it through the project's loaders
# --------------------------------------------------------------------------------------


class PathError(ValueError):
    """A parameter path that cannot be followed in the base (``path``: the parameter)."""

    def __init__(self, path: str, problem: str):
        self.path = path
        super().__init__(problem)


def apply_point(base_texts: dict[str, str], point: dict) -> dict[str, Any]:
    """The base's parsed mappings ({"protocol": ..., "scene": ...} or {"theory": ...}) with the
    point's values set. ``base_texts`` holds YAML texts, or for "theory" the mapping itself.
    ValueError naming the path that cannot be followed."""
    data = {}
    for root, text in base_texts.items():
        if isinstance(text, dict):
            data[root] = copy.deepcopy(text)
        else:
            parsed = parse_yaml_text(text) if text else {}
            data[root] = parsed if parsed is not None else {}
    for path, value in point.items():
        steps = parse_path(path, filters=False)
        try:
            set_path(data[steps[0]], steps[1:], value)
        except ValueError as exc:
            raise PathError(path, str(exc)) from None
    return data


def base_texts(sweep: Sweep) -> dict[str, Any]:
    if sweep.model == "theory":
        return {"theory": sweep.theory}
    return {"protocol": sweep.protocol_text, "scene": sweep.scene_text}


def theory_argv(query: dict) -> list[str]:
    """``labctl theory`` arguments of a theory query mapping (``{profile: rect, width: 0.7}``)."""
    argv = []
    for key, value in query.items():
        flag = "--" + str(key).replace("_", "-")
        if isinstance(value, bool):
            if value:
                argv.append(flag)
        else:
            argv += [flag, str(value)]
    return argv


def parse_theory_query(query: dict):
    """The validated ``labctl theory`` namespace of a query (UsageError / ConfigError as the
    command gives them)."""
    import argparse

    from labctl.cli import _Parser
    from labctl.cli import theory as T

    for key in THEORY_FILE_ARGS:
        if key in query:
            raise LabctlError(f"{key}: a file on this machine cannot travel with a sweep's points "
                              "(use a named profile)")
    if "json" in query:
        raise LabctlError("json: the sweep always reads theory's JSON")
    parser = _Parser(prog="labctl")
    T.register(parser.add_subparsers(dest="command", parser_class=_Parser))
    args: argparse.Namespace = parser.parse_args(["theory", *theory_argv(query)])
    T._check_args(args)
    _check_theory_profile(args)
    return args


def _check_theory_profile(args) -> None:
    """The profile a theory query names, built as ``labctl theory`` builds it (so a top hat
    reaching past the strip's end is refused before anything runs); UsageError naming the
    argument (``--offset: ...``)."""
    from labctl.errors import UsageError
    from labctl.profiles import ProfileParameterError, get_profile

    try:
        get_profile(args.profile, bc=args.bc, width=args.width, offset=args.offset)
    except ProfileParameterError as exc:
        raise UsageError(f"--{exc.key}: {exc}") from None
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _theory_key(query: dict, text: str) -> str | None:
    """The query's key whose ``--flag`` a theory error names first (``argument --profile:``,
    ``--width must be ...``, ``unrecognized arguments: --bogus 1``), else None."""
    flags = {"--" + str(k).replace("_", "-"): str(k) for k in query}
    for m in re.finditer(r"--[A-Za-z0-9][A-Za-z0-9-]*", text):
        if m.group(0) in flags:
            return flags[m.group(0)]
    return None


def validate_points(sweep: Sweep) -> None:
    """Apply every point to the base and read it through the loaders; ConfigError naming the
    sweep file, the point's parameter field and value. A base that is invalid on its own is
    reported against its own file."""
    texts = base_texts(sweep)
    _validate(sweep, apply_point(texts, {}), None)
    for i, point in enumerate(sweep.points):
        try:
            data = apply_point(texts, point)
        except PathError as exc:
            raise ConfigError(sweep.file, _point_field(sweep, i, exc.path), point[exc.path],
                              f"unknown parameter path ({exc})") from None
        _validate(sweep, data, i)


def _point_field(sweep: Sweep, index: int, path: str) -> str:
    return f"parameters.{path} (point {index})"


def _validate(sweep: Sweep, data: dict, index: int | None) -> None:
    """Read one point's data through the loaders; errors re-raised against the sweep file."""
    try:
        check_point_data(sweep.model, data, sweep.protocol_name, sweep.scene_name)
    except ConfigError as exc:
        if index is None:
            raise
        path = _culprit(sweep.points[index], exc.field)
        root = path.split(".", 1)[0]
        raise ConfigError(sweep.file, _point_field(sweep, index, path), sweep.points[index].get(path, exc.value),
                          f"the {root} refuses it ({exc.field}: {exc.problem})") from None
    except LabctlError as exc:  # theory's own argument checks (UsageError) and travel problems
        text = str(exc)
        if index is None:
            if sweep.model != "theory":
                raise ConfigError(sweep.file, "base", sweep.protocol_name, text) from None
            query = data["theory"]
            key = _theory_key(query, text) or next((k for k in query if text.startswith(f"{k}:")), None)
            raise ConfigError(sweep.file, "base.theory" + (f".{key}" if key else ""),
                              query[key] if key else query, text) from None
        point = sweep.points[index]
        key = _theory_key(data.get("theory") or {}, text)
        path = f"theory.{key}" if key is not None and f"theory.{key}" in point else next(iter(point))
        raise ConfigError(sweep.file, _point_field(sweep, index, path), point[path],
                          f"theory refuses it ({text})") from None


def _culprit(point: dict, field: str) -> str:
    """The point's parameter a loader's field names (the longest that matches), else the first."""
    best = None
    for path in point:
        inner = path.split(".", 1)[1]
        if field == inner or field.startswith(inner + ".") or field.startswith(inner + "[") \
                or inner.startswith(field + ".") or inner.startswith(field + "["):
            if best is None or len(path) > len(best):
                best = path
    return best or next(iter(point))


def check_point_data(model: str, data: dict, protocol_name: str = "protocol", scene_name: str = "scene"):
    """Read a point's data through the project's loaders and the model's own limits; returns
    (protocol, scene) or the theory namespace. ConfigError naming the base's field."""
    if model == "theory":
        return parse_theory_query(data["theory"])
    from labctl.protocol import parse_protocol
    from sim.scene import scene_from_mapping

    proto_data, scene_data = data["protocol"], data["scene"]
    if not isinstance(proto_data, dict):
        raise ConfigError(protocol_name, "<top>", type(proto_data).__name__, "the top level must be a mapping")
    if not isinstance(scene_data, dict):
        raise ConfigError(scene_name, "<top>", type(scene_data).__name__, "the top level must be a mapping")
    for i, prof in enumerate(proto_data.get("profiles") or []):
        if isinstance(prof, dict) and prof.get("name") == "file":
            raise ConfigError(protocol_name, f"profiles[{i}].path", prof.get("path"),
                              "a profile file cannot travel with a sweep's points (use a named profile)")
    curve = (scene_data.get("material") or {}).get("kbar_curve", "default")
    if isinstance(curve, str) and curve != "default":
        raise ConfigError(scene_name, "material.kbar_curve", curve,
                          "a curve file cannot travel with a sweep's points (embed the curve in the scene)")
    protocol = parse_protocol(Section(proto_data, protocol_name, ""))
    from labctl.profiles import resolve

    for spec in protocol.profiles:  # each profile built as the run builds it (e.g. a top hat within the strip)
        resolve(spec, protocol.bc, protocol_name)
    scene = scene_from_mapping(scene_data, scene_name)
    if model == "sim-perception":
        for cam in ("visible", "thermal"):
            if not getattr(scene, cam).render:
                raise ConfigError(scene_name, f"{cam}.render", False,
                                  "the sim-perception model perceives rendered frames; use model sim-truth "
                                  "for a scene without frames")
    elif model == "sim-truth":  # nothing is rendered: the loop runs on the world's truth
        scene = scene.with_changes(visible=dataclasses.replace(scene.visible, render=False),
                                 thermal=dataclasses.replace(scene.thermal, render=False))
    return protocol, scene
