"""How long `labctl report` takes, against the session's length and frame size.

    python bench/report.py                  # 500 / 2000 / 5000 ticks, 3 repeats, movies
    python bench/report.py --quick          # 500 / 5000 ticks, 1 repeat, small movie only
    python bench/report.py --ticks 5000 --repeats 5 --no-movie

Sessions are synthetic hysteresis loops (tests/report_sessions.py: the loop's own
SessionRecorder, 201 stations, 8 modes), written once into --dir and reused. Each row is the
median over repeats of the wall time of each phase of labctl.report.render_report in a fresh
process (so matplotlib's import is counted, as a user running the command pays it):

    load      reading the intact ticks (SessionReader) into arrays
    summary   summary.json / summary.txt
    figures   every figure and its CSV/NPZ
    movie     the MP4 (frames decoded from the session, overlay drawn, H.264 encoded with PyAV)
    total     the whole command, process start to exit

Movie rows add the encoded frame rate. The machine is shared: numbers are taken under
whatever load the other processes put on it (the table says the load average).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

PERIOD_S = 0.111


def rate_for_ticks(n_ticks: int) -> float:
    """The ramp rate (1/L per s) that makes the synthetic programme last about n_ticks."""
    ramp_s = n_ticks * PERIOD_S - 5.0  # 1 s + 2 x 2 s of holds
    return (2.36 + 2 * 2.36) / max(ramp_s, 1.0)


def make(dir_: Path, n_ticks: int, shape: tuple[int, int], frames: bool) -> Path:
    from tests.report_sessions import make_hysteresis_session

    path = dir_ / f"bench_{n_ticks}_{shape[1]}x{shape[0]}_{'frames' if frames else 'noframes'}.h5"
    if not path.exists():
        t0 = time.perf_counter()
        truth = make_hysteresis_session(path, n_stations=201, n_modes=8, shape=shape,
                                        projector_shape=(shape[0] * 3 // 4, shape[1]),
                                        rate_per_L_per_s=rate_for_ticks(n_ticks), frames=frames)
        print(f"# wrote {path.name}: {truth.n_ticks} ticks in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return path


CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
sys.path.insert(0, sys.argv[1])
from labctl.report import render_report
rep = render_report(sys.argv[2], sys.argv[3], movie=sys.argv[4] == "1", progress=False,
                    max_frames=int(sys.argv[5]) or None)
out = dict(rep.elapsed_s)
out["ticks"] = rep.summary["ticks"]
out["frames"] = rep.movie.n_frames if rep.movie is not None else 0
out["in_process"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def run_once(path: Path, out: Path, movie: bool, max_frames: int) -> dict:
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", CHILD, str(REPO), str(path), str(out), "1" if movie else "0",
                          str(max_frames)], capture_output=True, text=True, check=True)
    row = json.loads(res.stdout.strip().splitlines()[-1])
    row["total"] = time.perf_counter() - t0
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, nargs="*", default=None, help="session lengths (default 500 2000 5000)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-movie", action="store_true")
    ap.add_argument("--dir", default=os.path.join(tempfile.gettempdir(), "labctl_bench_report"))
    args = ap.parse_args()
    ticks = args.ticks or ([500, 5000] if args.quick else [500, 2000, 5000])
    repeats = args.repeats or (1 if args.quick else 3)
    d = Path(args.dir)
    d.mkdir(parents=True, exist_ok=True)
    cases = [(n, (120, 160), False, False, 0) for n in ticks]
    if not args.no_movie:
        cases += [(500, (120, 160), True, True, 0)]
        if not args.quick:
            cases += [(300, (1080, 1920), True, True, 0), (5000, (120, 160), True, True, 500)]
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"median of {repeats} repeat(s), wall seconds")
    print(f"{'ticks':>6} {'frame':>10} {'movie':>12} | {'load':>6} {'summary':>7} {'figures':>7} {'movie':>7} "
          f"{'total':>7} | {'movie fps':>9}")
    for n, shape, frames, movie, max_frames in cases:
        path = make(d, n, shape, frames)
        rows = [run_once(path, d / "out", movie, max_frames) for _ in range(repeats)]
        med = {k: statistics.median(r[k] for r in rows) for k in ("load", "summary", "figures", "movie", "total")}
        nf = rows[0]["frames"]
        fps = f"{nf / med['movie']:9.0f}" if movie and med["movie"] > 0 else f"{'-':>9}"
        mv = (f"{nf} frames" if movie else "none")
        print(f"{rows[0]['ticks']:6d} {shape[1]:>4}x{shape[0]:<5} {mv:>12} | {med['load']:6.2f} {med['summary']:7.2f} "
              f"{med['figures']:7.2f} {med['movie']:7.2f} {med['total']:7.2f} | {fps}")
    print(f"load average at end: {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
