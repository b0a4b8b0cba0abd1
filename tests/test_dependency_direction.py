"""The packages' dependency direction (DESIGN.md, "Packages"): ``hardware``, ``sim`` and
``calibration`` depend on the core ``labctl``, never the reverse outside the composition
root. The composition root is the CLI (``labctl/cli``) and the sweep runner
(``labctl/sweep``, which runs simulated experiments for ``labctl sweep``); every other core
module, imported at module level or lazily inside a function, names none of the three."""

from __future__ import annotations

import ast
from pathlib import Path

CORE = Path(__file__).resolve().parents[1] / "labctl"
COMPOSITION_ROOT = ("cli", "sweep")
OUTER = ("sim", "hardware", "calibration")


def _imported_packages(path: Path) -> set[str]:
    """Top-level package names of every import statement in the file, wherever it sits."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_the_core_outside_the_composition_root_imports_no_outer_package():
    offenders = {}
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE)
        if rel.parts[0] in COMPOSITION_ROOT:
            continue
        outer = _imported_packages(path) & set(OUTER)
        if outer:
            offenders[str(rel)] = sorted(outer)
    assert offenders == {}


def test_the_scan_sees_lazy_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from sim.modes import mode_table\n    import hardware.kms\n")
    assert _imported_packages(f) == {"sim", "hardware"}
