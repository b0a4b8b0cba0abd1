"""A sweep's results on disk: one small Parquet part per finished point, one table to read.

    DIR/sweep.json               what the results are of: the sweep's digest, name, file, points
    DIR/sweep.yaml               the sweep file as it was run
    DIR/parts/POINT_ID.parquet   one row per part, written when the point finishes
    DIR/results.parquet          all rows, sorted by point (written at the end of a run)

A part is written to a temporary name and moved into place with :func:`os.replace`, so a part
either exists whole or not at all: a driver killed at any moment loses no finished point and
leaves no half-written file that a reader would trip on. :func:`read_table` concatenates the
parts (the truth; ``results.parquet`` is a convenience copy), and :func:`done_ids` tells
``--resume`` which points have a part.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from labctl.calibration_files import write_bytes_atomic
from labctl.errors import UsageError

PARTS = "parts"
MANIFEST = "sweep.json"
RESULTS = "results.parquet"


def prepare(out: Path, sweep, *, resume: bool) -> None:
    """Create DIR for ``sweep`` (UsageError if it holds another run's results and not --resume,
    or, with --resume, results of a different sweep)."""
    manifest = out / MANIFEST
    if manifest.exists():
        old = json.loads(manifest.read_text())
        if not resume:
            raise UsageError(f"--out {out}: it holds the results of sweep {old.get('name')!r} "
                             "(use --resume to complete them, or another directory)")
        if old.get("digest") != sweep.digest:
            raise UsageError(f"--out {out}: its results are of a different sweep (base, points or figures "
                             f"changed since {old.get('file')}); use another directory")
    elif out.exists() and any(out.iterdir()):
        raise UsageError(f"--out {out}: the directory is not empty and holds no sweep")
    (out / PARTS).mkdir(parents=True, exist_ok=True)
    if not manifest.exists():
        from labctl._version import __version__

        write_bytes_atomic(out / "sweep.yaml", Path(sweep.file).read_bytes())
        write_bytes_atomic(manifest, (json.dumps({
            "name": sweep.name, "file": sweep.file, "digest": sweep.digest, "model": sweep.model,
            "points": len(sweep.points), "parameters": list(sweep.parameters),
            "figures": [{"name": f.name, "path": f.path, "theory": f.theory} for f in sweep.figures],
            "labctl_version": __version__}, indent=1) + "\n").encode())


def write_part(out: Path, row: dict[str, Any]) -> Path:
    """Write one point's row as DIR/parts/POINT_ID.parquet, atomically; returns the path."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(pa.Table.from_pylist([row]), buf)
    path = out / PARTS / f"{row['point_id']}.parquet"
    write_bytes_atomic(path, buf.getvalue())
    return path


def done_ids(out: Path) -> set[str]:
    """The point ids that have a part in DIR."""
    parts = out / PARTS
    return {p.stem for p in parts.glob("*.parquet")} if parts.is_dir() else set()


def read_manifest(out: Path) -> dict:
    path = Path(out) / MANIFEST
    if not path.exists():
        raise UsageError(f"{out}: not a sweep's results (no {MANIFEST})")
    return json.loads(path.read_text())


def read_table(out: str | Path):
    """Every finished point of DIR as one pyarrow Table, one row per point, sorted by point.
    Columns that are null in some parts take the type of the others."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    read_manifest(out)
    files = sorted((out / PARTS).glob("*.parquet"))
    if not files:
        return pa.table({})
    tables = [pq.read_table(f) for f in files]
    table = pa.concat_tables(tables, promote_options="permissive")
    return table.sort_by("point")


def write_results(out: Path) -> Path:
    """DIR/results.parquet: the parts concatenated (atomically replaced)."""
    import io

    import pyarrow.parquet as pq

    buf = io.BytesIO()
    pq.write_table(read_table(out), buf)
    path = out / RESULTS
    write_bytes_atomic(path, buf.getvalue())
    return path
