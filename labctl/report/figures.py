"""The report's figures: PNG files, each with its data beside it (CSV for series, NPZ for maps).

Each ``fig_*`` function takes a :class:`~labctl.report.data.SessionData` and the output
folder, writes its PNG and data file(s) and returns their paths (an empty list when the
session lacks the fields it needs). :data:`FIGURES` lists them in the order
:func:`render_figures` draws them; docs/reports.md says what each shows.

matplotlib is the ``report`` extra and is imported only when a figure is drawn; without it
:func:`require_matplotlib` raises :class:`ReportDependencyError` with one line naming the
extra. Figures are drawn on bare :class:`matplotlib.figure.Figure` objects with the Agg
canvas, never through pyplot, so rendering changes no global matplotlib state.

Kymographs are shown on a uniform time grid of at most :data:`MAX_KYMO_COLUMNS` columns, each
showing the tick in force at that time (a gap of more than 1.5 tick periods without a tick
is left blank); their NPZ files hold every tick and station, NaN where invalid.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from labctl.errors import LabctlError
from labctl.report import data as D
from labctl.report.data import SessionData

MAX_KYMO_COLUMNS = 1500
MAX_TIMING_BINS = 500
DPI = 120
SNAP_COLOURS = {"down": "#d62728", "up": "#1f77b4"}


class ReportDependencyError(LabctlError):
    """A package the report needs (matplotlib, the ``report`` extra) is not installed."""


def require_matplotlib():
    """Import matplotlib (the ``report`` extra) or raise ReportDependencyError in one line."""
    import importlib

    try:
        matplotlib = importlib.import_module("matplotlib")
        importlib.import_module("matplotlib.backends.backend_agg")  # the canvas every figure is drawn on
    except ImportError:
        raise ReportDependencyError(
            "the report's figures need matplotlib, the 'report' extra: pip install 'labctl[report]'") from None
    return matplotlib


def _figure(width_in: float = 8.0, height_in: float = 4.5, layout: str | None = "constrained"):
    """A bare Figure on an Agg canvas (no pyplot). layout None: the caller places the axes
    (faster than the constrained layout, used for the kymographs)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    return path


def write_csv(path: Path, columns: Sequence[tuple[str, np.ndarray]], fmt: dict[str, str] | None = None) -> Path:
    """Write equal-length columns [(header, values)] as CSV: one header line, then the rows.

    Floats are written with %.9g (NaN as "nan"), integers and bools as integers, strings as is.
    """
    fmt = fmt or {}
    n = len(columns[0][1]) if columns else 0
    cols = []
    for name, values in columns:
        v = np.asarray(values)
        if v.shape != (n,):
            raise ValueError(f"{path}: column {name!r} has shape {v.shape}, expected ({n},)")
        if v.dtype.kind == "f":
            f = fmt.get(name, "%.9g")
            cols.append([f % x for x in v.tolist()])
        elif v.dtype.kind in "biu":
            cols.append([str(int(x)) for x in v.tolist()])
        else:
            cols.append([str(x) for x in v.tolist()])
    lines = [",".join(name for name, _ in columns)]
    lines += [",".join(row) for row in zip(*cols)]
    path.write_text("\n".join(lines) + "\n")
    return path


# -- helpers ----------------------------------------------------------------------------------
def _mark_snaps(ax, snaps: list[D.Snap], label: bool = True) -> None:
    """A vertical line at each transition (dashed: snap, dotted: continuous), the first of
    each kind and direction labelled for the legend."""
    seen = set()
    for sn in snaps:
        key = (sn.kind, sn.direction)
        ax.axvline(sn.t_s, color=SNAP_COLOURS[sn.direction], lw=0.9, ls="--" if sn.kind == "snap" else ":",
                   alpha=0.8, label=f"{sn.kind} {sn.direction}" if label and key not in seen else None)
        seen.add(key)


def _robust_limits(a: np.ndarray, symmetric: bool = False) -> tuple[float, float, str]:
    """Colour limits from the 1st-99th percentiles of the finite values (and the colour bar's
    'extend' when values fall outside)."""
    x = a[np.isfinite(a)]
    if x.size == 0:
        return (-1.0, 1.0, "neither") if symmetric else (0.0, 1.0, "neither")
    if symmetric:
        m = float(np.percentile(np.abs(x), 99)) or float(np.max(np.abs(x))) or 1.0
        lo, hi = -m, m
    else:
        lo, hi = (float(v) for v in np.percentile(x, [1, 99]))
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
    below, above = bool(np.min(x) < lo), bool(np.max(x) > hi)
    return lo, hi, "both" if below and above else "min" if below else "max" if above else "neither"


def time_columns(t_s: np.ndarray, max_columns: int = MAX_KYMO_COLUMNS) -> tuple[np.ndarray, np.ndarray, float, float]:
    """A uniform display grid over the ticks' times.

    Returns (index (c,) int: the tick shown in each column, -1 for a gap; centres (c,) s; t0,
    t1: the grid's edges, s). Each column shows the last tick at or before its centre; a column
    more than 1.5 median periods after that tick is a gap.
    """
    n = t_s.size
    if n == 1:
        return np.zeros(1, dtype=np.int64), t_s.copy(), float(t_s[0]) - 0.5, float(t_s[0]) + 0.5
    period = float(np.median(np.diff(t_s)))
    if not period > 0:
        period = 1.0
    t0, t1 = float(t_s[0]) - 0.5 * period, float(t_s[-1]) + 0.5 * period
    c = int(min(max_columns, max(1, round((t1 - t0) / period))))
    centres = t0 + (np.arange(c) + 0.5) * (t1 - t0) / c
    idx = np.searchsorted(t_s, centres + 0.5 * period, side="right") - 1
    idx = np.clip(idx, 0, n - 1)
    gap = np.abs(centres - t_s[idx]) > 1.5 * period
    idx[gap] = -1
    return idx.astype(np.int64), centres, t0, t1


def column_any(active: np.ndarray, t_s: np.ndarray, idx: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """(r, c) bool: each row of ``active`` (r, n ticks) on the display grid of
    :func:`time_columns`, True where any tick inside the column (or the tick in force at its
    centre) is active, so that short episodes never fall between columns."""
    c = idx.size
    edges = t0 + np.arange(c + 1) * (t1 - t0) / c
    lo = np.searchsorted(t_s, edges[:-1], side="left")
    hi = np.searchsorted(t_s, edges[1:], side="left")
    cum = np.concatenate([np.zeros((active.shape[0], 1), np.int64), np.cumsum(active, axis=1)], axis=1)
    inside = (cum[:, hi] - cum[:, lo]) > 0
    in_force = np.where(idx >= 0, active[:, np.clip(idx, 0, None)], False)
    return inside | in_force


def _kymo_display(values: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """(m, c) float: the columns of a (n, m) per-tick map shown on the display grid, NaN in gaps."""
    out = values[np.clip(idx, 0, None)].astype(float).T
    out[:, idx < 0] = np.nan
    return out


FFC_COLOUR = "#17becf"


def ffc_note(data: SessionData, ffc: np.ndarray) -> str:
    """What the FFC marks mean, one line (with whether the projector was dark then)."""
    n = int(ffc.sum())
    dark = data["dark"].astype(bool) if data.has("dark") else np.zeros(data.n_ticks, bool)
    n_eps = len(D.runs(ffc))
    held = " and the projector was held dark" if n and dark[ffc].all() else \
        f"; the projector was dark on {int(dark[ffc].sum())} of them" if n else ""
    return (f"FFC ({n_eps} period{'s' * (n_eps != 1)}, {n} ticks): the thermal camera's flat-field correction "
            f"froze its frame (shutter closed), so T was not measured{held}")


def _mark_ffc(ax, t: np.ndarray, ffc: np.ndarray, period: float) -> list:
    """Shade each FFC period over its ticks' times (half a period either side) on ``ax``;
    returns the patches (gid "ffc:<first tick>:<last tick>")."""
    out = []
    for a, b in D.runs(ffc):
        p = ax.axvspan(t[a] - 0.5 * period, t[b] + 0.5 * period, color=FFC_COLOUR, alpha=0.9, lw=0)
        p.set_gid(f"ffc:{a}:{b}")
        out.append(p)
    return out


def draw_kymograph(data: SessionData, values: np.ndarray, title: str, label: str, cmap: str,
                   symmetric: bool = False, limits: tuple[float, float] | None = None):
    """One kymograph Figure (time across, material station up): (figure, {"ax", "legend",
    "ffc_ax" (None when the session has no FFC), "ffc_patches"}). The legend (transitions, FFC)
    sits above the map, outside it; FFC periods are shaded on a strip above the map and
    explained in a note under it."""
    import matplotlib
    from matplotlib.patches import Patch

    t = data.t_s
    idx, _c, t0, t1 = time_columns(t)
    shown = _kymo_display(values, idx)
    if limits is None:
        lo, hi, extend = _robust_limits(values, symmetric)
    else:
        lo, hi = limits
        x = values[np.isfinite(values)]
        below, above = bool(x.size and x.min() < lo), bool(x.size and x.max() > hi)
        extend = "both" if below and above else "min" if below else "max" if above else "neither"
    cm = matplotlib.colormaps[cmap].with_extremes(bad="0.82")
    ffc = D.ffc_ticks(data)
    fig = _figure(9.0, 4.6, layout=None)
    ax = fig.add_axes((0.08, 0.17, 0.78, 0.64))
    cax = fig.add_axes((0.875, 0.17, 0.018, 0.64))
    s0, s1 = float(data.s[0]), float(data.s[-1])
    ds = (s1 - s0) / max(1, data.n_stations - 1)
    im = ax.imshow(shown, origin="lower", aspect="auto", interpolation="nearest", cmap=cm, vmin=lo, vmax=hi,
                   extent=(t0, t1, s0 - 0.5 * ds, s1 + 0.5 * ds))
    _mark_snaps(ax, D.transitions(data))
    ax.set_xlabel("loop time t (s)")
    ax.set_ylabel("material station s (L)")
    ax.set_title(title, loc="left", fontsize=10, pad=22 if ffc.any() else 6)
    cb = fig.colorbar(im, cax=cax, extend=extend)
    cb.set_label(label)
    handles, names = ax.get_legend_handles_labels()
    ffc_ax, patches = None, []
    period = float(np.median(np.diff(t))) if t.size > 1 else 0.111
    if ffc.any():
        ffc_ax = fig.add_axes((0.08, 0.815, 0.78, 0.03), sharex=ax)
        patches = _mark_ffc(ffc_ax, t, ffc, period)
        ffc_ax.set_yticks([])
        ffc_ax.set_ylabel("FFC", rotation=0, ha="right", va="center", fontsize=8)
        ffc_ax.tick_params(axis="x", labelbottom=False, length=0)
        for side in ("top", "right", "left"):
            ffc_ax.spines[side].set_visible(False)
        handles.append(Patch(color=FFC_COLOUR, label="thermal FFC"))
        names.append("thermal FFC")
    ax.set_xlim(t0, t1)
    legend = None
    if handles:
        legend = fig.legend(handles, names, loc="lower right", bbox_to_anchor=(0.86, 0.86), ncol=len(handles),
                            fontsize=8, frameon=False, borderaxespad=0.0)
    notes = []
    if np.isnan(values).any():
        notes.append("grey: not valid")
    if ffc.any():
        notes.append(ffc_note(data, ffc))
    if notes:
        fig.text(0.08, 0.01, "; ".join(notes), fontsize=7, color="0.3", va="bottom", ha="left", wrap=True)
    return fig, {"ax": ax, "legend": legend, "ffc_ax": ffc_ax, "ffc_patches": patches, "image": im}


def _kymograph(data: SessionData, out_dir: Path, stem: str, values: np.ndarray, title: str, label: str,
               cmap: str, extra: dict[str, np.ndarray], symmetric: bool = False,
               limits: tuple[float, float] | None = None, stored: np.ndarray | None = None) -> list[Path]:
    """Draw one kymograph (:func:`draw_kymograph`) and save it with its NPZ (which holds
    ``stored`` if given, e.g. the bool map behind a 0/1 float image, else ``values``, and the
    per-tick ``ffc`` flags)."""
    npz = out_dir / f"{stem}.npz"
    # uncompressed: zlib would cost ~0.3 s per map of 5000 x 201 float32 and save only ~30 %
    np.savez(npz, t_s=data.t_s, tick=data["tick"], s_L=data.s, ffc=D.ffc_ticks(data),
             **{stem.split("kymograph_", 1)[-1]: values if stored is None else stored}, **extra)
    fig, _parts = draw_kymograph(data, values, title, label, cmap, symmetric, limits)
    return [_save(fig, out_dir / f"{stem}.png"), npz]


# -- the figures ------------------------------------------------------------------------------
THEORY_STYLE = {"ideal": dict(color="k", lw=1.0, ls="-", alpha=0.75),
                "realisable": dict(color="#9467bd", lw=1.2, ls="--", alpha=0.9)}
#: a realisable threshold this close to the ideal one (1/L) is drawn once, as both
SAME_THRESHOLD_PER_L = 1e-3


def _theory_lines(ax, thresholds: list[D.Threshold], axis: str = "x") -> list:
    """Draw each threshold as a line at its alpha (vertical for axis "x", horizontal for "y");
    each line's gid is "theory:<kind>:<profile index>:<alpha>" (kind "ideal", "realisable" or
    "ideal+realisable" when the two coincide). Returns the lines."""
    lines = []
    ideal = [t for t in thresholds if t.kind == "ideal"]
    for t in thresholds:
        kind = t.kind
        if kind == "realisable" and any(i.profile_index == t.profile_index and
                                        abs(i.alpha_per_L - t.alpha_per_L) < SAME_THRESHOLD_PER_L for i in ideal):
            continue
        if kind == "ideal" and any(r.kind == "realisable" and r.profile_index == t.profile_index and
                                   abs(r.alpha_per_L - t.alpha_per_L) < SAME_THRESHOLD_PER_L for r in thresholds):
            kind = "ideal+realisable"
        style = THEORY_STYLE["ideal" if kind.startswith("ideal") else "realisable"]
        draw = ax.axvline if axis == "x" else ax.axhline
        ln = draw(t.alpha_per_L, zorder=2, **style)
        ln.set_gid(f"theory:{kind}:{t.profile_index}:{t.alpha_per_L:.6g}")
        lines.append(ln)
    return lines


def _theory_legend_handles(thresholds: list[D.Threshold], lines: list) -> list:
    """Legend entries for the theory lines drawn (one per kind, with its values)."""
    from matplotlib.lines import Line2D

    out = []
    for kind, what in (("ideal", "theory, profile as given"), ("realisable", "theory, as the rig applies it")):
        drawn = [ln for ln in lines if ln.get_gid().split(":")[1].startswith(kind) or
                 (kind == "realisable" and "+realisable" in ln.get_gid())]
        if not drawn:
            continue
        values = sorted({float(ln.get_gid().rsplit(":", 1)[1]) for ln in drawn})
        model = next((t.model for t in thresholds if t.kind == kind), "shallow")
        out.append(Line2D([], [], **THEORY_STYLE[kind],
                          label=f"{what} ({model}): " + ", ".join(f"{v:+.3f}" for v in values) + "/L"))
    return out


def separate_labels(fig, texts: list, pad_px: float = 2.0) -> None:
    """Move text annotations (``textcoords="offset points"``) apart so that their boxes do not
    overlap: taken from the lowest up, each label is lifted just above every label already
    placed that it overlaps (labels only move up, so each stays above its own point's
    height and the pass ends)."""
    if len(texts) < 2:
        return
    to_pt = 72.0 / fig.dpi
    order = sorted(range(len(texts)), key=lambda i: label_boxes(fig, [texts[i]])[0].y0)
    placed: list = []
    for i in order:
        box = label_boxes(fig, [texts[i]])[0]
        lift = 0.0
        moved = True
        while moved:
            moved = False
            for other in placed:
                if box.x1 + pad_px <= other.x0 or other.x1 + pad_px <= box.x0 or \
                        box.y1 + lift + pad_px <= other.y0 or other.y1 + pad_px <= box.y0 + lift:
                    continue
                lift = max(lift, other.y1 + pad_px - box.y0)
                moved = True
        if lift:
            dx, dy = texts[i].xyann
            texts[i].xyann = (dx, dy + lift * to_pt)
            box = label_boxes(fig, [texts[i]])[0]
        placed.append(box)


def label_boxes(fig, texts: list) -> list:
    """The display-space boxes of the text of ``texts`` (an Annotation's own extent would
    include its leader line, which grows as the text moves away)."""
    from matplotlib.text import Text

    renderer = fig.canvas.get_renderer()
    return [Text.get_window_extent(t, renderer) for t in texts]


def _loop_panel(fig, ax, x: np.ndarray, h: np.ndarray, t: np.ndarray, snaps: list[D.Snap],
                snap_x: list[float], xlabel: str, title: str, colourbar: bool,
                thresholds: list[D.Threshold] = ()) -> list:
    """One hysteresis panel: h against x as a line coloured by time, each snap an arrow from
    its height before to after at ``snap_x``, labelled with its t and x, and the theory's
    threshold lines. Returns the snap labels (Annotations)."""
    from matplotlib.collections import LineCollection

    ok = np.isfinite(x) & np.isfinite(h)
    if ok.sum() >= 2:
        pts = np.stack([x, h], axis=1)
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        good = ok[:-1] & ok[1:]
        lc = LineCollection(seg[good], cmap="viridis", linewidths=1.4)
        lc.set_array(t[:-1][good])
        lc.set_clim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)
        ax.add_collection(lc)
        if colourbar:
            cb = fig.colorbar(lc, ax=ax, pad=0.01)
            cb.set_label("loop time t (s)")
        ax.plot(x[ok], h[ok], ".", ms=1.5, color="0.3", alpha=0.4, zorder=1)
    labels = []
    for sn, sx in zip(snaps, snap_x):
        if not np.isfinite(sx):
            continue
        c = SNAP_COLOURS[sn.direction]
        if sn.kind == "snap" and np.isfinite([sn.h_before_L, sn.h_after_L]).all():
            ax.annotate("", xy=(sx, sn.h_after_L), xytext=(sx, sn.h_before_L),
                        arrowprops=dict(arrowstyle="->", color=c, lw=1.6))
        y = sn.h_before_L if sn.kind == "snap" and np.isfinite(sn.h_before_L) else \
            (h[sn.tick] if np.isfinite(h[sn.tick]) else 0.0)
        ax.plot([sx], [y], marker="o" if sn.kind == "snap" else "D", color=c, ms=6, zorder=5)
        right = sx > 0
        labels.append(ax.annotate(
            f"{sn.kind} {sn.direction}\nt = {sn.t_s:.1f} s\nα = {sx:+.3f}/L", xy=(sx, y),
            xytext=(-10 if right else 10, 0), textcoords="offset points", ha="right" if right else "left",
            va="center", fontsize=8, color=c, bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8),
            arrowprops=dict(arrowstyle="-", color=c, lw=0.6, alpha=0.6), zorder=6))
    fin_x = np.concatenate([x[ok], [v for v in snap_x if np.isfinite(v)]])
    drawn = _theory_lines(ax, list(thresholds))
    th_x = [ln.get_xdata()[0] for ln in drawn]
    if fin_x.size:
        lo, hi = float(np.min(np.concatenate([fin_x, th_x]))), float(np.max(np.concatenate([fin_x, th_x])))
        pad_x = 0.05 * max(1e-9, hi - lo) or 0.1
        ax.set_xlim(lo - pad_x, hi + pad_x)
    if ok.any():
        pad_h = 0.08 * max(1e-9, np.ptp(h[ok])) or 0.01
        ax.set_ylim(h[ok].min() - pad_h, h[ok].max() + pad_h)
    ax.axhline(0.0, color="0.6", lw=0.6)
    ax.axvline(0.0, color="0.6", lw=0.6)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("centre height h (L)")
    ax.set_title(title, fontsize=10)
    handles = _theory_legend_handles(list(thresholds), drawn)
    if handles:
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.14), fontsize=7, frameon=False)
    return labels


def weights_vary(data: SessionData) -> bool:
    """Whether the programme moved the profile weights (a morph): then alpha alone does not
    say where the programme is, and the hysteresis figure shows the route instead."""
    if not data.has("weights"):
        return False
    w = data["weights"].astype(float).reshape(data.n_ticks, -1)
    return w.shape[1] > 1 and bool(np.any(np.nanmax(w, axis=0) - np.nanmin(w, axis=0) > 1e-6))


def programme_progress(data: SessionData) -> tuple[np.ndarray, list[str]]:
    """(n_ticks,) where each tick is in the programme: the recorded segment index plus the
    fraction of the segment elapsed since its first tick (so segment k spans [k, k+1)), and
    one short name per segment ("ramp 3", "morph", "hold"...; from the protocol, else "seg k").

    The fraction is of the segment's planned length (the protocol's timeline; a segment ended
    early by an event stops short of 1); without a protocol, of its recorded ticks' span. A
    tick's progress depends only on the ticks up to it, so a truncated session's is a prefix."""
    seg = data["segment"].astype(np.int64) if data.has("segment") else np.zeros(data.n_ticks, np.int64)
    t = data.t_s
    prog = np.zeros(data.n_ticks)
    n_seg = int(seg.max()) + 1 if seg.size else 0
    segs = data.protocol.program.segments if data.protocol is not None else ()
    planned = [t1 - t0 for t0, t1, *_ in data.protocol.program.timeline()] if segs else []
    for k in range(n_seg):
        idx = np.flatnonzero(seg == k)
        if idx.size == 0:
            continue
        t0 = t[idx[0]]
        length = planned[k] if k < len(planned) and np.isfinite(planned[k]) and planned[k] > 0 else \
            (t[idx[-1]] - t0 if not segs else 0.0)
        prog[idx] = k + (np.clip((t[idx] - t0) / length, 0.0, 0.999) if length > 0 else 0.0)
    names = []
    for k in range(n_seg):
        if k < len(segs):
            sg = segs[k]
            extra = f" {sg.target_alpha_per_L:g}" if sg.kind == "ramp" and sg.target_alpha_per_L is not None else ""
            names.append(sg.kind + extra)
        elif segs and k == len(segs):
            names.append("end")  # the tick after the last segment (the programme finished)
        else:
            names.append(f"seg {k}")
    return prog, names


def draw_hysteresis(data: SessionData):
    """The hysteresis Figure (see :func:`fig_hysteresis`), or None without alpha and h.

    Returns (figure, {"snap_labels": [Annotation], "theory_lines": [Line2D], "axes": [...]})."""
    if not data.has("alpha_per_L", "centre_height_L"):
        return None
    t = data.t_s
    a = data["alpha_per_L"].astype(float)
    am = data["alpha_measured_per_L"].astype(float) if data.has("alpha_measured_per_L") else \
        np.full(data.n_ticks, np.nan)
    h = data["centre_height_L"].astype(float)
    snaps = D.transitions(data)
    n_snaps = sum(x.kind == "snap" for x in snaps)
    counted = f"{n_snaps} snap{'s' * (n_snaps != 1)}" + (f", {len(snaps) - n_snaps} continuous" if
                                                         len(snaps) > n_snaps else "")
    thresholds, note = D.theory(data)
    if weights_vary(data):
        return _draw_route(data, a, h, t, snaps, thresholds, note, counted)
    measured = bool(np.isfinite(am).any())
    fig = _figure(13.0 if measured else 7.5, 5.8)
    axs = fig.subplots(1, 2, sharey=True) if measured else [fig.add_subplot()]
    labels = _loop_panel(fig, axs[0], a, h, t, snaps, [s.alpha_per_L for s in snaps], "programme amplitude α (1/L)",
                         "against the programme's α", colourbar=not measured, thresholds=thresholds)
    if measured:
        labels += _loop_panel(fig, axs[1], am, h, t, snaps, [s.alpha_measured_per_L for s in snaps],
                              "measured amplitude α_meas of kbar on the profile (1/L)", "against the measured α",
                              colourbar=True, thresholds=thresholds)
    fig.suptitle(f"Hysteresis loop: centre height against α ({counted})" + (f"\n{note}" if note else ""), fontsize=11)
    fig.canvas.draw()  # lay out first: label boxes are measured in the final layout
    fig.set_layout_engine("none")
    separate_labels(fig, labels)
    lines = [ln for ax in axs for ln in ax.lines if (ln.get_gid() or "").startswith("theory:")]
    return fig, {"snap_labels": labels, "theory_lines": lines, "axes": list(axs)}


def _draw_route(data: SessionData, a, h, t, snaps, thresholds, note, counted):
    """The hysteresis figure of a programme that morphs profiles: left, the route in the plane
    of the first two profiles' amplitudes (α w_0, α w_1), coloured by the centre height, with
    each profile's theory thresholds on its own axis; right, h against programme progress."""
    from matplotlib.collections import LineCollection

    w = data["weights"].astype(float).reshape(data.n_ticks, -1)
    comp = a[:, None] * w  # (n, n_profiles) the amplitude given to each profile, 1/L
    names = [p.label for p in data.protocol.profiles] if data.protocol is not None else \
        [f"profile {i}" for i in range(w.shape[1])]
    fig = _figure(13.0, 5.8)
    fig.get_layout_engine().set(wspace=0.08)
    ax0, ax1 = fig.subplots(1, 2)
    x, y = comp[:, 0], comp[:, 1]
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(h)
    hmax = float(np.nanmax(np.abs(h))) if np.isfinite(h).any() else 1.0
    if ok.sum() >= 2:
        pts = np.stack([x, y], axis=1)
        seg = np.stack([pts[:-1], pts[1:]], axis=1)
        good = ok[:-1] & ok[1:]
        lc = LineCollection(seg[good], cmap="coolwarm", linewidths=2.0)
        lc.set_array(h[:-1][good])
        lc.set_clim(-hmax, hmax)
        ax0.add_collection(lc)
        cb = fig.colorbar(lc, ax=ax0, pad=0.01)
        cb.set_label("centre height h (L)")
    lines = []
    for axis, i in (("x", 0), ("y", 1)):
        lines += _theory_lines(ax0, [th for th in thresholds if th.profile_index == i], axis=axis)
    labels = []
    for sn in snaps:
        c = SNAP_COLOURS[sn.direction]
        ax0.plot([x[sn.tick]], [y[sn.tick]], "o" if sn.kind == "snap" else "D", color=c, ms=6, zorder=5)
        labels.append(ax0.annotate(f"{sn.kind} {sn.direction}\nt = {sn.t_s:.1f} s", xy=(x[sn.tick], y[sn.tick]),
                                   xytext=(8, 0), textcoords="offset points", fontsize=8, color=c, va="center",
                                   bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8)))
    vals = np.concatenate([x[ok], y[ok]])
    ths = [th.alpha_per_L for th in thresholds if th.profile_index in (0, 1)]
    allv = np.concatenate([vals, ths]) if vals.size else np.asarray(ths, float)
    if allv.size:
        lo, hi = float(np.min(allv)), float(np.max(allv))
        pad = 0.06 * max(hi - lo, 1e-9) or 0.1
        ax0.set_xlim(lo - pad, hi + pad)
        ax0.set_ylim(lo - pad, hi + pad)
    ax0.set_aspect("equal", adjustable="box")
    ax0.axhline(0.0, color="0.6", lw=0.6)
    ax0.axvline(0.0, color="0.6", lw=0.6)
    ax0.set_xlabel(f"α w_0: amplitude on {names[0]} (1/L)")
    ax0.set_ylabel(f"α w_1: amplitude on {names[1]} (1/L)")
    ax0.set_title("the programme's route (colour: centre height)", fontsize=10)
    handles = _theory_legend_handles(thresholds, lines)
    if handles:
        ax0.legend(handles=handles, loc="upper left", bbox_to_anchor=(0.0, -0.14), fontsize=7, frameon=False,
                   title="each profile's threshold on its own axis", title_fontsize=7)
    prog, seg_names = programme_progress(data)
    okp = np.isfinite(h)
    ax1.plot(prog[okp], h[okp], color="k", lw=1.2)
    for k, name in enumerate(seg_names):
        ax1.axvline(k, color="0.8", lw=0.6)
        ax1.text(k + 0.5, 1.0, name, transform=ax1.get_xaxis_transform(), ha="center", va="bottom", fontsize=7,
                 rotation=30)
    for sn in snaps:
        ax1.plot([prog[sn.tick]], [h[sn.tick]], "o" if sn.kind == "snap" else "D", color=SNAP_COLOURS[sn.direction],
                 ms=6)
        labels.append(ax1.annotate(f"{sn.kind} {sn.direction}", xy=(prog[sn.tick], h[sn.tick]), xytext=(6, 6),
                                   textcoords="offset points", fontsize=8, color=SNAP_COLOURS[sn.direction],
                                   bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="none", alpha=0.8)))
    ax1.axhline(0.0, color="0.6", lw=0.6)
    ax1.set_xlim(0, max(1, len(seg_names)))
    ax1.set_xticks(np.arange(len(seg_names)) + 0.5, [str(k) for k in range(len(seg_names))], fontsize=8)
    ax1.set_xlabel("programme progress (segment k runs from k to k+1 over its planned length)")
    ax1.set_ylabel("centre height h (L)")
    ax1.set_title("centre height along the programme", fontsize=10, pad=28)
    fig.suptitle(f"The programme's route: α held while the profile morphs ({counted})"
                 + (f"\n{note}" if note else ""), fontsize=11)
    fig.canvas.draw()
    fig.set_layout_engine("none")
    separate_labels(fig, labels)
    return fig, {"snap_labels": labels, "theory_lines": lines, "axes": [ax0, ax1]}


def fig_hysteresis(data: SessionData, out_dir: Path) -> list[Path]:
    """Centre height against alpha, coloured by time, snaps marked with their t and alpha, and
    the theory's thresholds for the arch that ran (:func:`labctl.report.data.theory`); when
    the session records it, a second panel against the measured amplitude (what the material
    realised: the programme's alpha minus the thermal lag). A programme that morphs profiles
    (alpha held while the weights change) is shown as its route instead (:func:`_draw_route`).

    Data: hysteresis.csv (per tick: tick, t_s, alpha_per_L, alpha_measured_per_L,
    centre_height_L, shape_state, progress, and alpha_w<i>_per_L: the amplitude on each
    profile), hysteresis_snaps.csv (every transition: tick, t_s, alpha_per_L,
    alpha_measured_per_L, direction, h_before_L, h_after_L, kind "snap" or "continuous") and
    hysteresis_theory.csv (profile_index, profile, kind, alpha_per_L, transition, model).
    """
    drawn = draw_hysteresis(data)
    if drawn is None:
        return []
    fig, _parts = drawn
    t = data.t_s
    a = data["alpha_per_L"].astype(float)
    am = data["alpha_measured_per_L"].astype(float) if data.has("alpha_measured_per_L") else \
        np.full(data.n_ticks, np.nan)
    h = data["centre_height_L"].astype(float)
    state = data["shape_state"].astype(np.int64) if data.has("shape_state") else np.zeros(data.n_ticks, np.int64)
    prog, _names = programme_progress(data)
    cols = [("tick", data["tick"]), ("t_s", t), ("alpha_per_L", a), ("alpha_measured_per_L", am),
            ("centre_height_L", h), ("shape_state", state), ("progress", prog)]
    if data.has("weights"):
        w = data["weights"].astype(float).reshape(data.n_ticks, -1)
        cols += [(f"alpha_w{i}_per_L", a * w[:, i]) for i in range(w.shape[1])]
    snaps = D.transitions(data)
    thresholds, _note = D.theory(data)
    p1 = write_csv(out_dir / "hysteresis.csv", cols)
    p2 = write_csv(out_dir / "hysteresis_snaps.csv", [
        ("tick", np.array([s.tick for s in snaps], dtype=np.int64)),
        ("t_s", np.array([s.t_s for s in snaps], dtype=float)),
        ("alpha_per_L", np.array([s.alpha_per_L for s in snaps], dtype=float)),
        ("alpha_measured_per_L", np.array([s.alpha_measured_per_L for s in snaps], dtype=float)),
        ("direction", np.array([s.direction for s in snaps], dtype=str)),
        ("h_before_L", np.array([s.h_before_L for s in snaps], dtype=float)),
        ("h_after_L", np.array([s.h_after_L for s in snaps], dtype=float)),
        ("kind", np.array([s.kind for s in snaps], dtype=str))])
    p3 = write_csv(out_dir / "hysteresis_theory.csv", [
        ("profile_index", np.array([x.profile_index for x in thresholds], dtype=np.int64)),
        ("profile", np.array([x.profile.replace(",", ";") for x in thresholds], dtype=str)),
        ("kind", np.array([x.kind for x in thresholds], dtype=str)),
        ("alpha_per_L", np.array([x.alpha_per_L for x in thresholds], dtype=float)),
        ("transition", np.array([x.transition for x in thresholds], dtype=str)),
        ("model", np.array([x.model for x in thresholds], dtype=str))])
    return [_save(fig, out_dir / "hysteresis.png"), p1, p2, p3]


def fig_kymographs(data: SessionData, out_dir: Path) -> list[Path]:
    """T(S, t), kbar(S, t), kbar*(S, t), kbar - kbar* and the lit stations as kymographs.

    Data: kymograph_<name>.npz with t_s (n,), tick (n,), s_L (m,) and the (n, m) map (NaN where
    invalid; float32 as recorded): temp_c (invalid: temp_valid False), kbar_per_L (kbar_valid
    False), target_kbar_per_L (never NaN; ``reachable`` beside it), error_per_L (kbar not valid
    or station not tracked), lit / on (bool). About 4 MB per map for 5000 ticks x 201 stations.
    """
    out: list[Path] = []
    if data.n_stations == 0:
        return out
    if data.has("temp_c"):
        T = data["temp_c"].astype(np.float32)
        valid = data["temp_valid"] if data.has("temp_valid") else np.ones(T.shape, bool)
        T = np.where(valid, T, np.nan)
        out += _kymograph(data, out_dir, "kymograph_temp_c", T, "Temperature T(s, t) at the material stations",
                          "T (°C)", "inferno", {"valid": valid})
    kb = tg = None
    if data.has("kbar_per_L"):
        kvalid = data["kbar_valid"] if data.has("kbar_valid") else np.ones(data["kbar_per_L"].shape, bool)
        kb = np.where(kvalid, data["kbar_per_L"].astype(np.float32), np.nan)
    if data.has("target_kbar_per_L"):
        tg = data["target_kbar_per_L"].astype(np.float32)
    both = [x for x in (kb, tg) if x is not None]
    lim = None
    if both:
        lo, hi, _ = _robust_limits(np.concatenate([x.ravel() for x in both]))
        lim = (lo, hi)
    if kb is not None:
        out += _kymograph(data, out_dir, "kymograph_kbar_per_L", kb,
                          "Reconstructed preferred curvature kbar(s, t)", "kbar (1/L)", "viridis",
                          {"valid": kvalid}, limits=lim)
    if tg is not None:
        reach = data["reachable"] if data.has("reachable") else np.ones(tg.shape, bool)
        out += _kymograph(data, out_dir, "kymograph_target_kbar_per_L", tg,
                          "Target preferred curvature kbar*(s, t)", "kbar* (1/L)", "viridis",
                          {"reachable": reach}, limits=lim)
    if kb is not None and tg is not None:
        tvalid = data["track_valid"] if data.has("track_valid") else np.ones(kb.shape, bool)
        err = np.where(tvalid, kb - tg, np.nan).astype(np.float32)
        out += _kymograph(data, out_dir, "kymograph_error_per_L", err,
                          "Tracking error kbar - kbar* (s, t)", "kbar - kbar* (1/L)", "RdBu_r",
                          {"valid": np.isfinite(err)}, symmetric=True)
    if data.has("lit"):
        lit = data["lit"].astype(bool)
        extra = {"on": data["on"].astype(bool)} if data.has("on") else {}
        out += _kymograph(data, out_dir, "kymograph_lit", lit.astype(np.float32),
                          "Lit stations (after the interlocks)", "lit (1) / dark (0)", "gray", extra,
                          limits=(0.0, 1.0), stored=lit)
    return out


def fig_modes(data: SessionData, out_dir: Path) -> list[Path]:
    """Top: alpha(t) and the centre height; bottom: the mode amplitudes over time.

    Data: modes.csv (tick, t_s, alpha_per_L, alpha_measured_per_L, centre_height_L, a0 ... a{m-1}).
    """
    if not data.has("mode_amplitudes"):
        return []
    t = data.t_s
    m = data["mode_amplitudes"].astype(float).reshape(data.n_ticks, -1)
    a = data["alpha_per_L"].astype(float) if data.has("alpha_per_L") else np.full(data.n_ticks, np.nan)
    h = data["centre_height_L"].astype(float) if data.has("centre_height_L") else np.full(data.n_ticks, np.nan)
    am = data["alpha_measured_per_L"].astype(float) if data.has("alpha_measured_per_L") else \
        np.full(data.n_ticks, np.nan)
    cols = [("tick", data["tick"]), ("t_s", t), ("alpha_per_L", a), ("alpha_measured_per_L", am),
            ("centre_height_L", h)]
    cols += [(f"a{i}", m[:, i]) for i in range(m.shape[1])]
    p = write_csv(out_dir / "modes.csv", cols)
    snaps = D.transitions(data)
    fig = _figure(9.0, 6.0)
    ax0, ax1 = fig.subplots(2, 1, sharex=True, height_ratios=[1, 1.6])
    ax0.plot(t, a, color="k", lw=1.2, label="α (programme)")
    if data.has("alpha_measured_per_L"):
        ax0.plot(t, data["alpha_measured_per_L"].astype(float), color="k", lw=0.9, ls="--", alpha=0.7,
                 label="α measured")
        ax0.legend(loc="lower left", fontsize=8)
    ax0.set_ylabel("α (1/L)")
    ax0b = ax0.twinx()
    ax0b.plot(t, h, color="#2ca02c", lw=1.0, label="h")
    ax0b.set_ylabel("centre height h (L)", color="#2ca02c")
    ax0b.tick_params(axis="y", colors="#2ca02c")
    _mark_snaps(ax0, snaps, label=False)
    ax0.set_title("Programme, centre height and mode amplitudes")
    for i in range(m.shape[1]):
        kind = "symmetric" if i % 2 == 0 else "antisymmetric"
        ax1.plot(t, m[:, i], lw=1.0, label=f"a{i} ({kind})")
    _mark_snaps(ax1, snaps)
    ax1.axhline(0.0, color="0.6", lw=0.6)
    ax1.set_xlabel("loop time t (s)")
    ax1.set_ylabel("mode amplitude a_i of θ (rad)")
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return [_save(fig, out_dir / "modes.png"), p]


def _binned(t: np.ndarray, series: list[np.ndarray], per: int, how) -> tuple[np.ndarray, list[np.ndarray]]:
    """Bins of ``per`` ticks: their mean time and ``how`` (e.g. np.nanmedian) of each series."""
    if per == 1:
        return t, [np.nan_to_num(v) for v in series]
    nb = t.size // per
    tb = t[:nb * per].reshape(nb, per).mean(axis=1)
    return tb, [how(np.nan_to_num(v)[:nb * per].reshape(nb, per), axis=1) for v in series]


def draw_timing(data: SessionData):
    """The timing Figure, or None without stage times: (figure, {"budget": axes, "stages":
    axes, "period_s": the median tick period}).

    Top ("budget"): the stacked stage times and acquire + compute + show against the tick
    period (a horizontal line at it; the axis always reaches it). Bottom ("stages"): the
    same stack zoomed to the compute times, rare spikes counted above the axis."""
    st = D.stage_ms(data)
    if not st:
        return None
    t = data.t_s
    comp = D.compute_ms(data)
    lat = D.latency_ms(data)
    late = data["late"].astype(bool) if data.has("late") else np.zeros(data.n_ticks, bool)
    period_s = float(np.median(np.diff(t))) if t.size > 1 else 0.111
    period_ms = 1e3 * period_s
    per = max(1, math.ceil(t.size / MAX_TIMING_BINS))
    how = f" (medians over {per} ticks)" if per > 1 else ""
    fig = _figure(9.0, 6.6)
    ax0, ax1 = fig.subplots(2, 1, sharex=True, height_ratios=[1, 1.3])
    tb, med = _binned(t, list(st.values()), per, np.nanmedian)
    for ax in (ax0, ax1):
        ax.stackplot(tb, *med, labels=list(st) if ax is ax1 else (), lw=0, step="mid")
    if per > 1:
        _tb, (cmax,) = _binned(t, [comp], per, np.nanmax)
        ax1.plot(tb, cmax, color="k", lw=0.5, alpha=0.6, drawstyle="steps-mid", label=f"max of {per} ticks")
    if np.isfinite(lat).any():
        _tb, (lmax,) = _binned(t, [lat], per, np.nanmax)
        ax0.plot(tb, lmax, color="#ff7f0e", lw=0.8, drawstyle="steps-mid",
                 label="acquire + compute + show" + (f" (max of {per} ticks)" if per > 1 else ""))
    ax0.axhline(period_ms, color="#d62728", lw=1.2, ls="--", label=f"tick period {period_ms:.0f} ms")
    lat_top = float(np.nanmax(lat)) if np.isfinite(lat).any() else 0.0
    top0 = 1.15 * max(period_ms, min(lat_top, 3 * period_ms))
    ax0.set_ylim(0, top0)
    if late.any():
        ax0.plot(t[late], np.full(int(late.sum()), 0.95 * top0), "v", color="#d62728", ms=5,
                 label=f"late tick ({int(late.sum())})")
    ax0.set_ylabel("time per tick (ms)")
    ax0.set_title(f"Tick time against the {period_ms:.0f} ms period{how}", fontsize=10)
    ax0.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ylim = _robust_top(comp)
    above = comp > ylim
    if above.any():
        ax1.plot(t[above], np.full(int(above.sum()), 0.97 * ylim), "^", color="k", ms=4, mfc="none",
                 label=f"above the axis ({int(above.sum())}, max {np.nanmax(comp):.0f} ms)")
    ax1.set_ylim(0, ylim)
    ax1.set_xlabel("loop time t (s)")
    ax1.set_ylabel("compute time (ms)")
    ax1.set_title("compute per pipeline stage, stacked (zoomed)", fontsize=10)
    ax1.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, title="stage", title_fontsize=8)
    ax1.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1)
    return fig, {"budget": ax0, "stages": ax1, "period_s": period_s}


def fig_timing(data: SessionData, out_dir: Path) -> list[Path]:
    """The pipeline's compute time per stage, stacked, over time, against the tick period
    (:func:`draw_timing`); late ticks marked.

    Data: timing.csv (tick, t_s, acquire_ms, stage_ms_<stage>..., show_ms, compute_ms,
    latency_ms, late).
    """
    drawn = draw_timing(data)
    if drawn is None:
        return []
    fig, _parts = drawn
    st = D.stage_ms(data)
    late = data["late"].astype(bool) if data.has("late") else np.zeros(data.n_ticks, bool)
    acq = data["acquire_ms"].astype(float) if data.has("acquire_ms") else np.full(data.n_ticks, np.nan)
    show = data["show_ms"].astype(float) if data.has("show_ms") else np.full(data.n_ticks, np.nan)
    cols = [("tick", data["tick"]), ("t_s", data.t_s), ("acquire_ms", acq)]
    cols += [(f"stage_ms_{k}", v) for k, v in st.items()]
    cols += [("show_ms", show), ("compute_ms", D.compute_ms(data)), ("latency_ms", D.latency_ms(data)),
             ("late", late)]
    p = write_csv(out_dir / "timing.csv", cols)
    return [_save(fig, out_dir / "timing.png"), p]


def _robust_top(x: np.ndarray) -> float:
    """An axis limit that shows the bulk of positive timings and leaves rare spikes above it:
    the 99.5th percentile, but at most 3 x the 95th (spikes are counted, not drawn)."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 1.0
    top = min(float(np.percentile(x, 99.5)), 3.0 * float(np.percentile(x, 95)))
    return 1.1 * top if top > 0 else 1.0


def _hist(ax, x: np.ndarray, color: str, label: str | None = None, bins: int = 60, hi: float | None = None) -> int:
    """Histogram of the finite values from min(0, min) up to ``hi`` (default :func:`_robust_top`);
    returns how many lie beyond."""
    x = x[np.isfinite(x)]
    if x.size == 0:
        return 0
    hi = _robust_top(x) if hi is None else hi
    lo = float(min(0.0, x.min()))
    if hi <= lo:
        hi = lo + 1.0
    ax.hist(np.clip(x, lo, None), bins=np.linspace(lo, hi, bins + 1), color=color, alpha=0.7, label=label)
    return int(np.sum(x > hi))


def fig_latency(data: SessionData, out_dir: Path) -> list[Path]:
    """Histograms: compute time, acquire + compute + show, and the device-timestamp age of the
    frames used (when the device clock is comparable with the loop clock).

    Data: latency.csv (tick, t_s, compute_ms, latency_ms, visible_age_ms, thermal_age_ms; the
    ages NaN when not comparable).
    """
    comp = D.compute_ms(data)
    lat = D.latency_ms(data)
    if not (np.isfinite(comp).any() or np.isfinite(lat).any()):
        return []
    ages, notes = {}, {}
    for stream in ("visible", "thermal"):
        age, ref = D.frame_age_s(data, stream)
        ages[stream] = np.full(data.n_ticks, np.nan) if age is None else 1e3 * age
        notes[stream] = ref
    p = write_csv(out_dir / "latency.csv", [("tick", data["tick"]), ("t_s", data.t_s), ("compute_ms", comp),
                                            ("latency_ms", lat), ("visible_age_ms", ages["visible"]),
                                            ("thermal_age_ms", ages["thermal"])])
    fig = _figure(11.0, 3.8)
    axs = fig.subplots(1, 3)
    for ax, x, title, c in ((axs[0], comp, "compute (sum of stages)", "#1f77b4"),
                            (axs[1], lat, "acquire + compute + show", "#ff7f0e")):
        beyond = _hist(ax, x, c)
        fin = x[np.isfinite(x)]
        if fin.size:
            med, p99 = np.median(fin), np.percentile(fin, 99)
            ax.axvline(med, color="k", lw=1, label=f"median {med:.2f} ms")
            if p99 <= _robust_top(fin):
                ax.axvline(p99, color="k", lw=1, ls=":", label=f"p99 {p99:.2f} ms")
            else:
                ax.plot([], [], " ", label=f"p99 {p99:.2f} ms (off the axis)")
            ax.legend(fontsize=8)
        ax.set_title(title + (f" ({beyond} beyond)" if beyond else ""), fontsize=10)
        ax.set_xlabel("time per tick (ms)")
        ax.set_ylabel("ticks")
    ax = axs[2]
    drawn = False
    both = np.concatenate([ages["visible"], ages["thermal"]])
    hi = _robust_top(both)
    for stream, c in (("visible", "#2ca02c"), ("thermal", "#d62728")):
        x = ages[stream]
        if np.isfinite(x).any():
            _hist(ax, x, c, label=f"{stream} (median {np.nanmedian(x):.1f} ms)", hi=hi)
            drawn = True
    if drawn:
        refs = sorted({r for s, r in notes.items() if np.isfinite(ages[s]).any()})
        ax.legend(fontsize=8)
        ax.set_title(f"frame age at tick start ({', '.join(refs)} - t_device)", fontsize=10)
    else:
        ax.text(0.5, 0.5, "device clocks not comparable\nwith the loop clock", ha="center", va="center",
                transform=ax.transAxes, color="0.4")
        ax.set_title("frame age at tick start", fontsize=10)
    ax.set_xlabel("age of the frame used (ms)")
    ax.set_ylabel("ticks")
    fig.suptitle("Tick timing and latency")
    return [_save(fig, out_dir / "latency.png"), p]


def fig_lit_fraction(data: SessionData, out_dir: Path) -> list[Path]:
    """Fraction of stations lit (after the interlocks) and switched on by the controller.

    Data: lit_fraction.csv (tick, t_s, lit_fraction, on_fraction, dark).
    """
    if not data.has("lit"):
        return []
    t = data.t_s
    lit = data["lit"].mean(axis=1) if data.n_stations else np.zeros(data.n_ticks)
    on = data["on"].mean(axis=1) if data.has("on") and data.n_stations else np.full(data.n_ticks, np.nan)
    dark = data["dark"].astype(bool) if data.has("dark") else np.zeros(data.n_ticks, bool)
    p = write_csv(out_dir / "lit_fraction.csv", [("tick", data["tick"]), ("t_s", t), ("lit_fraction", lit),
                                                 ("on_fraction", on), ("dark", dark)])
    fig = _figure(9.0, 3.6)
    ax = fig.add_subplot()
    ax.plot(t, on, color="0.55", lw=1.0, drawstyle="steps-mid", label="switched on (controller)")
    ax.plot(t, lit, color="#ff7f0e", lw=1.2, drawstyle="steps-mid", label="lit (after the interlocks)")
    if dark.any():
        ax.fill_between(t, 0, 1, where=dark, step="mid", color="k", alpha=0.15, lw=0, label="projector dark")
    ffc = D.ffc_ticks(data)
    if ffc.any():
        period = float(np.median(np.diff(t))) if t.size > 1 else 0.111
        for i, patch in enumerate(_mark_ffc(ax, t, ffc, period)):
            patch.set_alpha(0.35)
            patch.set_label("thermal FFC (T not measured)" if i == 0 else None)
    _mark_snaps(ax, D.transitions(data))
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("loop time t (s)")
    ax.set_ylabel("fraction of stations")
    ax.set_title("Illuminated fraction of the strip")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return [_save(fig, out_dir / "lit_fraction.png"), p]


def fig_safety(data: SessionData, out_dir: Path) -> list[Path]:
    """Which interlock was active when (one row per reason), and when the projector was dark.

    Data: safety.csv (tick, t_s, safety_bits, dark, one 0/1 column per reason).
    """
    if not data.has("safety_bits"):
        return []
    from matplotlib.colors import ListedColormap

    t = data.t_s
    names, active = D.safety_matrix(data)
    dark = data["dark"].astype(bool) if data.has("dark") else active.any(axis=0)
    cols = [("tick", data["tick"]), ("t_s", t), ("safety_bits", data["safety_bits"]), ("dark", dark)]
    cols += [(n, row) for n, row in zip(names, active)]
    p = write_csv(out_dir / "safety.csv", cols)
    rows = np.vstack([active, dark[None, :]]).astype(float)
    labels = [f"{n} ({int(r.sum())})" for n, r in zip(names, active)] + [f"projector dark ({int(dark.sum())})"]
    idx, _c, t0, t1 = time_columns(t)
    shown = column_any(rows > 0, t, idx, t0, t1).astype(float)
    fig = _figure(9.0, 3.8)
    ax = fig.add_subplot()
    cm = ListedColormap(["#f4f4f4", "#d62728"]).with_extremes(bad="white")
    ax.imshow(shown, aspect="auto", interpolation="nearest", cmap=cm, vmin=0, vmax=1,
              extent=(t0, t1, len(labels) - 0.5, -0.5))
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.axhline(len(names) - 0.5, color="k", lw=0.8)
    ax.set_xlabel("loop time t (s)")
    ax.set_title("Safety interlocks (red: active; ticks active in brackets)")
    return [_save(fig, out_dir / "safety.png"), p]


#: (name, function) in the order the report draws them
FIGURES: tuple[tuple[str, Callable[[SessionData, Path], list[Path]]], ...] = (
    ("hysteresis", fig_hysteresis),
    ("kymographs", fig_kymographs),
    ("modes", fig_modes),
    ("timing", fig_timing),
    ("latency", fig_latency),
    ("lit fraction", fig_lit_fraction),
    ("safety", fig_safety),
)


def render_figures(data: SessionData, out_dir: str | Path,
                   progress: Callable[[str], None] | None = None) -> list[Path]:
    """Draw every figure of :data:`FIGURES` into out_dir; returns the files written.

    progress: called with each figure's name after it is drawn.
    """
    require_matplotlib()
    out_dir = Path(out_dir)
    files: list[Path] = []
    if data.n_ticks == 0:
        return files
    for name, fn in FIGURES:
        files += fn(data, out_dir)
        if progress is not None:
            progress(name)
    return files
