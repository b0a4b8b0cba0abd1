"""``labctl sweep report DIR``: the figures of a study, from its table.

For each kept figure, against the varied parameters (those with more than one value in the
table): one parameter gives lines (the figure against it; its theory's prediction, column
``NAME.theory``, dashed alongside); two give a heat map (a grid as cells, a random sample as
coloured points), with the theory's map beside it when there is one; a third and more give
one panel per combination of their values (at most :data:`MAX_PANELS`). Failed points are
marked (a red cross) where their parameters put them. Text figures (a transition's kind, the
final state) are drawn as categories. PNGs go to DIR/report/ with the data of each beside it
as CSV.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labctl.errors import UsageError
from labctl.report.figures import _figure, _save, require_matplotlib, write_csv
from labctl.sweep import store

MAX_PANELS = 12


def _column(table, name: str) -> np.ndarray:
    values = table.column(name).to_pylist()
    if all(v is None or isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return np.array([np.nan if v is None else float(v) for v in values])
    return np.array(["" if v is None else str(v) for v in values], dtype=object)


def _numeric(values: np.ndarray) -> tuple[np.ndarray, list[str] | None]:
    """(numbers, category labels or None): text columns become codes 0..k-1 (NaN for empty)."""
    if values.dtype != object:
        return values, None
    cats = sorted({v for v in values if v != ""})
    code = {c: i for i, c in enumerate(cats)}
    return np.array([code.get(v, np.nan) for v in values], dtype=float), cats


def varied_parameters(table, parameters: list[str]) -> list[str]:
    return [p for p in parameters if p in table.column_names and len(set(table.column(p).to_pylist())) > 1]


def render_report(out: str | Path) -> list[Path]:
    """Draw every figure of the sweep in ``out``; returns the files written."""
    require_matplotlib()
    out = Path(out)
    manifest = store.read_manifest(out)
    table = store.read_table(out)
    if table.num_rows == 0:
        raise UsageError(f"{out}: no finished point yet")
    params = varied_parameters(table, manifest["parameters"])
    if not params:
        raise UsageError(f"{out}: no parameter takes more than one value; nothing to plot against")
    folder = out / "report"
    folder.mkdir(exist_ok=True)
    ok = np.array([s == "ok" for s in table.column("status").to_pylist()])
    written: list[Path] = []
    for fig in manifest["figures"]:
        name = fig["name"]
        y = _column(table, name)
        th = _column(table, f"{name}.theory") if f"{name}.theory" in table.column_names else None
        xs = [_column(table, p) for p in params]
        png = folder / f"{_safe(name)}.png"
        if len(params) == 1:
            _lines(png, name, params[0], xs[0], y, th, ok)
        else:
            _maps(png, name, params, xs, y, th, ok)
        cols = [(p, x) for p, x in zip(params, xs)] + [(name, y)] + ([(f"{name}.theory", th)] if th is not None else [])
        cols.append(("status", np.array(table.column("status").to_pylist(), dtype=object)))
        written += [png, write_csv(folder / f"{_safe(name)}.csv", cols)]
    return written


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def _lines(png: Path, name: str, param: str, x: np.ndarray, y: np.ndarray, th, ok: np.ndarray) -> None:
    fig = _figure(7.0, 4.5)
    ax = fig.add_subplot()
    xn, xcats = _numeric(x)
    yn, ycats = _numeric(y)
    order = np.argsort(xn, kind="stable")
    good = order[ok[order]]
    ax.plot(xn[good], yn[good], "o-", color="#1f77b4", label=f"{name} (sweep)")
    if th is not None:
        tn, _ = _numeric(th)
        ax.plot(xn[order], tn[order], "--", color="#555555", label=f"{name} (theory)")
    bad = order[~ok[order]]
    if bad.size:
        lo = np.nanmin(yn[good]) if good.size and np.isfinite(yn[good]).any() else 0.0
        ax.plot(xn[bad], np.full(bad.size, lo), "x", color="#d62728", ms=9, label="failed point")
    _category_ticks(ax.set_xticks, ax.set_xticklabels, xcats)
    _category_ticks(ax.set_yticks, ax.set_yticklabels, ycats)
    ax.set_xlabel(param)
    ax.set_ylabel(name)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _save(fig, png)


def _category_ticks(set_ticks, set_labels, cats) -> None:
    if cats:
        set_ticks(range(len(cats)))
        set_labels(cats)


def _maps(png: Path, name: str, params: list[str], xs: list[np.ndarray], y: np.ndarray, th, ok: np.ndarray) -> None:
    """Heat maps of ``y`` over the first two parameters, one row of panels per combination of
    the others (each row: the sweep, and the theory when there is one)."""
    rest = params[2:]
    combos = sorted(set(zip(*(xs[2 + i] for i in range(len(rest)))))) if rest else [()]
    combos = combos[:MAX_PANELS]
    ncols = 2 if th is not None else 1
    fig = _figure(5.5 * ncols, 4.2 * len(combos))
    yn, ycats = _numeric(y)
    tn = _numeric(th)[0] if th is not None else None
    both = yn if tn is None else np.concatenate([yn, tn])
    vmin, vmax = (np.nanmin(both), np.nanmax(both)) if np.isfinite(both).any() else (0.0, 1.0)
    for r, combo in enumerate(combos):
        sel = np.ones(y.size, bool)
        for i, v in enumerate(combo):
            sel &= xs[2 + i] == v
        title = ", ".join(f"{p} = {v:g}" if isinstance(v, float) else f"{p} = {v}" for p, v in zip(rest, combo))
        for c, (values, what) in enumerate([(yn, "sweep")] + ([(tn, "theory")] if tn is not None else [])):
            ax = fig.add_subplot(len(combos), ncols, r * ncols + c + 1)
            mappable = _heat(ax, xs[0][sel], xs[1][sel], values[sel], ok[sel] if what == "sweep" else None,
                             vmin, vmax)
            ax.set_xlabel(params[0])
            ax.set_ylabel(params[1])
            ax.set_title(f"{name} ({what})" + (f"\n{title}" if title else ""), fontsize=9)
            cb = fig.colorbar(mappable, ax=ax)
            _category_ticks(cb.set_ticks, cb.set_ticklabels, ycats)
    _save(fig, png)


def _heat(ax, x: np.ndarray, y: np.ndarray, z: np.ndarray, ok, vmin: float, vmax: float):
    """One heat map: cells when (x, y) is a full grid, coloured points otherwise."""
    xn, xcats = _numeric(x)
    yn, ycats = _numeric(y)
    ux, uy = np.unique(xn), np.unique(yn)
    pairs = set(zip(xn.tolist(), yn.tolist()))
    if len(pairs) == xn.size == ux.size * uy.size:
        grid = np.full((uy.size, ux.size), np.nan)
        grid[np.searchsorted(uy, yn), np.searchsorted(ux, xn)] = z
        mappable = ax.pcolormesh(np.arange(ux.size + 1) - 0.5, np.arange(uy.size + 1) - 0.5, grid,
                                 vmin=vmin, vmax=vmax, cmap="viridis")
        ax.set_xticks(range(ux.size))
        ax.set_xticklabels(xcats if xcats else [f"{v:.3g}" for v in ux], rotation=45, fontsize=8)
        ax.set_yticks(range(uy.size))
        ax.set_yticklabels(ycats if ycats else [f"{v:.3g}" for v in uy], fontsize=8)
        if ok is not None and (~ok).any():
            ax.plot(np.searchsorted(ux, xn[~ok]), np.searchsorted(uy, yn[~ok]), "x", color="#d62728", ms=10)
        return mappable
    mappable = ax.scatter(xn, yn, c=z, vmin=vmin, vmax=vmax, cmap="viridis", s=40)
    if ok is not None and (~ok).any():
        ax.plot(xn[~ok], yn[~ok], "x", color="#d62728", ms=10)
    _category_ticks(ax.set_xticks, ax.set_xticklabels, xcats)
    _category_ticks(ax.set_yticks, ax.set_yticklabels, ycats)
    return mappable

