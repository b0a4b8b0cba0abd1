"""``labctl report``: figures, a movie and a summary of a session file.

    labctl report SESSION.h5 --out DIR [--no-movie] [--max-frames N] [--max-width PX] [--json] [--quiet]

Writes into DIR: the figures (PNG, each with its CSV/NPZ data), movie.mp4 (H.264: the visible
frames with the tracked centreline and the lit stations, beside the thermal frames),
summary.json and summary.txt; see docs/reports.md. Prints the text summary (or, with
``--json``, the summary JSON) on stdout; the progress (not with ``--quiet``) and any warning
(through :mod:`logging`) on stderr. A crashed session (no exit status) is reported from its
intact ticks, with a warning; a session whose writer is still running, from the ticks
committed so far. A missing or unreadable file is a one-line error, exit 2.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys

from labctl.errors import UsageError

log = logging.getLogger(__name__)

ORDER = 40
#: warnings printed on stderr; the rest are in summary.txt / summary.json
MAX_WARNINGS_SHOWN = 8


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "report",
        help="figures, movie and summary of a session file",
        description="Render a session file's report: the hysteresis loop (centre height against alpha, snaps "
                    "marked, the theory's thresholds drawn), kymographs of T, kbar, the target and the error, "
                    "mode amplitudes, tick timing and latency, lit fraction and safety state over time, an "
                    "H.264 MP4 of the visible frames with the tracked centreline and the lit stations beside "
                    "the thermal frames, and a text/JSON summary.",
    )
    p.add_argument("session", metavar="SESSION.h5", help="the session file (complete, crashed or truncated)")
    p.add_argument("--out", metavar="DIR", required=True, help="folder to write the report into (created if missing)")
    p.add_argument("--no-movie", action="store_true", help="skip the movie")
    p.add_argument("--max-frames", metavar="N", type=int, default=None,
                   help="at most N movie frames: every k-th tick is shown (default: every tick)")
    p.add_argument("--max-width", metavar="PX", type=int, default=1280,
                   help="scale wider visible frames down to this width in the movie (default 1280)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON instead of text")
    p.add_argument("--quiet", action="store_true", help="no progress (warnings are still shown)")
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from labctl.recording import SessionFileError
    from labctl.report import render_report, summary_text

    if args.max_frames is not None and args.max_frames < 1:
        raise UsageError(f"--max-frames: must be at least 1 (got {args.max_frames})")
    if args.max_width < 16:
        raise UsageError(f"--max-width: must be at least 16 px (got {args.max_width})")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: exists and is not a folder")
    try:
        rep = render_report(args.session, out, movie=not args.no_movie, max_frames=args.max_frames,
                            max_width_px=args.max_width, progress=not args.quiet)
    except SessionFileError as exc:
        raise UsageError(" ".join(str(exc).split())) from None
    except OSError as exc:
        raise UsageError(f"{exc.filename or out}: cannot write the report ({exc.strerror or exc})") from None
    shown = rep.warnings if len(rep.warnings) <= MAX_WARNINGS_SHOWN else rep.warnings[:MAX_WARNINGS_SHOWN - 1]
    for w in shown:
        log.warning("%s", w)
    if len(shown) < len(rep.warnings):
        log.warning("... and %d more (all in %s)", len(rep.warnings) - len(shown), out / "summary.txt")
    if args.json:
        print(json.dumps(rep.summary, indent=2, allow_nan=False))
    else:
        sys.stdout.write(summary_text(rep.summary, warnings=False))
        n_png = sum(1 for f in rep.files if str(f).endswith(".png"))
        movie = ""
        if rep.movie is not None:
            movie = f", {rep.movie.kind} of {rep.movie.n_frames} frames ({rep.movie.path.name})"
        print(f"report: {n_png} figures{movie} and the summary in {out}")
    return 0
