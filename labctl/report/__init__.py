"""Reports of a session file: figures, a movie and a summary a physicist can read without code.

    from labctl.report import render_report
    rep = render_report("run.h5", "run_report/")        # figures, movie.mp4, summary.json/.txt
    rep.summary["snaps"], rep.files, rep.warnings

Modules: :mod:`~labctl.report.data` (the session's intact ticks as arrays and what is derived
from them), :mod:`~labctl.report.summary` (summary.json / summary.txt),
:mod:`~labctl.report.figures` (PNG figures with their CSV/NPZ data; matplotlib, the
``report`` extra, imported only there), :mod:`~labctl.report.movie` (movie.mp4, H.264
through PyAV, of the visible frames with the track and the lit stations beside the thermal
frames); its progress bar is :mod:`labctl.progress`, as every command's. What each file
shows: docs/reports.md. Command line: ``labctl report``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from labctl.report.data import SessionData, Snap, load_session, snaps
from labctl.report.summary import summarize, summary_text, write_summary

__all__ = ["Report", "SessionData", "Snap", "load_session", "render_report", "snaps", "summarize",
           "summary_text", "write_summary"]


@dataclass
class Report:
    """What :func:`render_report` wrote.

    summary: the summary dict (as in summary.json). files: every file written. warnings: one
    line each (crashed session, missing fields, movie fallback...). movie: the MovieResult or
    None. elapsed_s: {phase: wall time, s} for "load", "summary", "figures", "movie".
    """

    out_dir: Path
    summary: dict[str, Any]
    files: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    movie: Any = None
    elapsed_s: dict[str, float] = field(default_factory=dict)


def render_report(session: str | Path, out_dir: str | Path, *, movie: bool = True, figures: bool = True,
                  max_frames: int | None = None, max_width_px: int = 1280, progress: bool = True,
                  stream: IO[str] | None = None, tty: bool | None = None) -> Report:
    """Read ``session`` and write its report into ``out_dir`` (created if missing).

    movie / figures: draw them (the summary is always written). max_frames: at most this many
    movie frames (every stride-th tick). max_width_px: movie frames are scaled down to this
    width. progress: show progress on ``stream`` (default stderr; tqdm when ``tty``, else
    plain lines). Raises SessionFileError when the session cannot be read at all and
    ReportDependencyError when matplotlib is missing and figures are asked for.
    """
    from labctl.progress import Progress

    if figures:
        from labctl.report.figures import require_matplotlib

        require_matplotlib()
    t0 = time.perf_counter()
    data = load_session(session, decode_frames=not movie)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t1 = time.perf_counter()
    summary, files = write_summary(data, out)
    rep = Report(out, summary, list(files), list(data.warnings))
    t2 = time.perf_counter()
    rep.elapsed_s = {"load": t1 - t0, "summary": t2 - t1}
    if data.n_ticks == 0:
        rep.warnings.append("the session holds no intact tick: only the summary is written")
        return rep
    if figures:
        from labctl.report.figures import FIGURES, render_figures

        with Progress(len(FIGURES), "report: figures", stream=stream, tty=tty, enabled=progress, unit="figure") as bar:
            rep.files += render_figures(data, out, progress=lambda name: bar.update(1, name))
    t3 = time.perf_counter()
    rep.elapsed_s["figures"] = t3 - t2
    if movie:
        from labctl.report.movie import render_movie

        holder: dict[str, Progress] = {}

        def start(n: int) -> None:
            holder["bar"] = Progress(n, "report: movie", stream=stream, tty=tty, enabled=progress, unit="frame")

        try:
            res = render_movie(data, out, max_frames=max_frames, max_width_px=max_width_px,
                               progress=lambda n: holder["bar"].update(n), on_start=start)
        finally:
            if "bar" in holder:
                holder["bar"].close()
        rep.movie = res
        if res is None:
            rep.warnings.append("the session recorded no visible frames: no movie")
        else:
            rep.files += [res.path, out / "movie.csv"]
            if res.warning:
                rep.warnings.append(res.warning)
    rep.elapsed_s["movie"] = time.perf_counter() - t3
    return rep
