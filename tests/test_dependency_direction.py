"""The packages' dependency direction (DESIGN.md, "Packages"): ``hardware``, ``sim`` and
``calibration`` depend on the core ``labctl``, never the reverse outside the composition
root (``labctl/__init__.py``): the CLI (``labctl/cli`` and ``labctl/__main__.py``), the sweep
runner (``labctl/sweep``) and the report (``labctl/report``). Every other core module names
none of the three, at module level or lazily inside a function, and none of the composition
root's packages either (a way round the rule through them)."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "labctl"
COMPOSITION_ROOT = ("cli", "sweep", "report", "__main__.py")
OUTER = {"sim", "hardware", "calibration"}
ROOT_MODULES = {"labctl.cli", "labctl.sweep", "labctl.report"}


def _imports(path: Path) -> set[str]:
    """Dotted names of every module an import statement in the file names, wherever it sits
    (``from a.b import c`` gives a.b and a.b.c)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)
    return names


def _offending(names: set[str]) -> set[str]:
    """The names of an outer package or of the composition root's packages."""
    return {n for n in names if n.split(".")[0] in OUTER
            or any(n == root or n.startswith(root + ".") for root in ROOT_MODULES)}


def test_the_core_outside_the_composition_root_imports_no_outer_package():
    scanned, offenders = [], {}
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE)
        if rel.parts[0] in COMPOSITION_ROOT:
            continue
        scanned.append(rel.as_posix())
        bad = _offending(_imports(path))
        if bad:
            offenders[rel.as_posix()] = sorted(bad)
    # the scan reached the modules the rule is about (the controller, the protocol language)
    assert {"pipeline.py", "profiles.py", "modes.py", "loop.py", "perception/shape.py"} <= set(scanned)
    assert offenders == {}


def test_the_scan_sees_what_it_must():
    # the composition root itself does import the simulator (lazily, inside functions)
    assert "sim.devices" in _imports(CORE / "cli" / "sim.py")
    assert _offending({"labctl.cli._predictions", "sim.shallow", "labctl.protocol", "labctl.reporting"}) == {
        "labctl.cli._predictions", "sim.shallow"}


def test_the_scan_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from sim.modes import mode_table\n    import hardware.kms\n")
    assert _imports(f) == {"sim.modes", "sim.modes.mode_table", "hardware.kms"}
