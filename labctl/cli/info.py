"""``labctl info``: what a session file holds, in a few lines.

    labctl info SESSION.h5 [--json]

What (protocol, backend, scene or rig), when (created, ended), who (operator, sample, notes:
``labctl sim/run --operator --sample --note``), how long, how it ended, the transitions, the
size, and whether the writer is still recording. Reads the file only: a live session is
read as it stands.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ORDER = 42


def register(subparsers) -> None:
    p = subparsers.add_parser("info", help="what a session file holds, in a few lines",
                              description=__doc__.split("\n\n", 1)[0])
    p.add_argument("session", metavar="SESSION.h5")
    p.add_argument("--json", action="store_true", help="print the facts as JSON")
    p.set_defaults(handler=run)


def session_info(path: str | Path) -> dict:
    """The facts ``labctl info`` prints, as a dict (see the module docstring)."""
    import numpy as np

    from labctl.recording import SessionReader
    from labctl.tick import event_names

    path = Path(path)
    with SessionReader(path) as r:
        n = int(r.n_ticks)
        t = r.tick_field("t_loop_s", 0, n) if n else np.zeros(0)
        transitions = []
        if n and "events" in r.fields:
            events = r.tick_field("events", 0, n).astype(np.int64)
            alpha = r.tick_field("alpha_per_L", 0, n)
            for k in np.flatnonzero(events):
                for name in event_names(int(events[k])):
                    transitions.append({"event": name, "t_s": round(float(t[k]), 3),
                                        "alpha_per_L": round(float(alpha[k]), 4)})
        meta = dict(r.metadata)
        frames = {}
        for name, st in r.streams.items():
            entry = {"frames": st.n_frames, "shape": list(st.shape), "compression": st.compression}
            if st.roi_block_px:
                entry.update(region_of_interest=True, block_px=st.roi_block_px,
                             keyframes=int(r.keyframes(name).size))
            frames[name] = entry
        return {
            "session": str(path), "size_bytes": path.stat().st_size, "state": r.state,
            "exit_status": r.exit_status, "message": r.exit_message,
            "protocol": meta.get("protocol"), "backend": meta.get("backend"),
            "scene": meta.get("scene"), "rig": meta.get("rig"),
            "created_utc": r.created_utc, "ended_utc": r.end_utc or None,
            "operator": meta.get("operator"), "sample": meta.get("sample"), "note": meta.get("note"),
            "ticks": n, "duration_s": round(float(t[-1]), 3) if n else 0.0,
            "transitions": transitions, "software_version": r.software_version,
            "format_version": f"{r.format_version[0]}.{r.format_version[1]}", "streams": frames,
            "problems": list(r.problems),
        }


def run(args: argparse.Namespace) -> int:
    info = session_info(args.session)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    size_mb = info["size_bytes"] / 1e6
    what = ", ".join(f"{k} {info[k]}" for k in ("backend", "scene", "rig") if info[k])
    print(f"{info['session']}: {info['protocol'] or 'unknown protocol'} ({what}); {size_mb:.1f} MB")
    ended = info["ended_utc"] or ("still recording" if info["state"] == "running" else "never closed")
    print(f"  when: {info['created_utc']} -> {ended}; {info['ticks']} ticks, {info['duration_s']:.1f} s of experiment")
    who = [f"{k} {info[k]}" for k in ("operator", "sample") if info[k]]
    if who or info["note"]:
        print(f"  who: {', '.join(who) or '-'}" + (f"; note: {info['note']}" if info["note"] else ""))
    print(f"  ended: {info['state']}" + (f" ({info['message']})" if info["message"] else ""))
    events = ", ".join(f"{e['event']} at {e['t_s']:.1f} s, alpha {e['alpha_per_L']:+.3f}/L" for e in info["transitions"])
    print(f"  transitions: {events or 'none'}")
    parts = []
    for name, st in info["streams"].items():
        how = (f"region of interest ({st['block_px']} px blocks), {st['keyframes']} keyframes"
               if st.get("region_of_interest") else "whole")
        parts.append(f"{name} {st['frames']} ({how})")
    print(f"  frames: {'; '.join(parts) or 'none'} (format {info['format_version']})")
    for problem in info["problems"]:
        print(f"  problem: {problem}")
    return 0
