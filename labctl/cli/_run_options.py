"""The options ``labctl sim`` and ``labctl run`` share: what a run records, and how it is watched."""

from __future__ import annotations


def add_run_options(p) -> None:
    """Add to the argparse parser ``p``: --allow-unreachable, --overwrite, --full-frames,
    --summary-json, --quiet, --operator, --sample, --note and --live."""
    p.add_argument("--allow-unreachable", action="store_true",
                   help="run a programme whose targets the material cannot reach (refused otherwise)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing session file")
    p.add_argument("--full-frames", action="store_true",
                   help="record every visible and thermal frame whole (default: the strip's region of interest, "
                        "with a whole frame every 10 s; see docs/session-format.md)")
    p.add_argument("--summary-json", metavar="F", help="write the run summary as JSON to F")
    p.add_argument("--quiet", action="store_true", help="no status line")
    p.add_argument("--operator", help="who ran it (stored in the session's /metadata; labctl info shows it)")
    p.add_argument("--sample", help="the sample's id (stored in /metadata)")
    p.add_argument("--note", help="a free-text note (stored in /metadata)")
    p.add_argument("--live", metavar="[HOST:]PORT",
                   help="serve the live view of the run on this address "
                        "(127.0.0.1 unless HOST says; other hosts need the printed token)")
