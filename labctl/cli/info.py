"""``labctl info``: what a session file holds, in a few lines.

    labctl info SESSION.h5 [--json]

What (protocol, backend, scene or rig), when (created, ended), who (operator, sample, notes:
``labctl sim/run --operator --sample --note``), how long, how it ended, the transitions, the
size, and whether the writer is still recording. Reads the file only: a live session is
read as it stands. A damaged, truncated or crashed file is read as ``labctl report`` reads it:
what reads back is counted, and what does not is said (``damaged:`` lines).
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
    """The facts ``labctl info`` prints, as a dict (see the module docstring).

    The file is read as ``labctl report`` reads it (labctl.report.data.load_session): of a
    damaged, truncated or crashed session only the ticks and frames that read back are counted
    (``ticks``; ``ticks_committed`` is what the writer committed), and ``damage`` says what was
    left out. SessionFileError (exit 2) only when the file cannot be read as a session at all."""
    import numpy as np

    from labctl.errors import BadInput
    from labctl.recording import SessionReader
    from labctl.report.data import load_session
    from labctl.tick import event_names

    path = Path(path)
    data = load_session(path)
    n = data.n_ticks
    t = data.ticks["t_loop_s"] if n and "t_loop_s" in data.ticks else np.zeros(0)
    transitions = []
    if n and "events" in data.ticks and "alpha_per_L" in data.ticks:
        events = data.ticks["events"].astype(np.int64)
        alpha = data.ticks["alpha_per_L"]
        for k in np.flatnonzero(events):
            for name in event_names(int(events[k])):
                transitions.append({"event": name, "t_s": round(float(t[k]), 3),
                                    "alpha_per_L": round(float(alpha[k]), 4)})
    meta = data.metadata
    damage = list(data.warnings)
    frames = {}
    with SessionReader(path) as r:
        n_committed = int(r.n_ticks)
        for name, st in data.streams.items():
            entry = {"frames": data.intact_frames.get(name, 0), "shape": list(st.shape),
                     "compression": st.compression}
            if entry["frames"] < st.n_frames:
                entry["frames_committed"] = st.n_frames
            if st.roi_block_px:
                try:
                    keyframes = int(np.count_nonzero(r.keyframes(name) < entry["frames"])) if entry["frames"] else 0
                except BadInput as exc:
                    keyframes = None
                    damage.append(" ".join(str(exc).split()))
                entry.update(region_of_interest=True, block_px=st.roi_block_px, keyframes=keyframes)
            frames[name] = entry
        end_utc, format_version = r.end_utc, r.format_version
    return {
        "session": str(path), "size_bytes": path.stat().st_size, "state": data.state,
        "exit_status": data.exit_status, "message": data.exit_message,
        "protocol": meta.get("protocol"), "backend": meta.get("backend"),
        "scene": meta.get("scene"), "rig": meta.get("rig"),
        "created_utc": data.created_utc, "ended_utc": end_utc or None,
        "operator": meta.get("operator"), "sample": meta.get("sample"), "note": meta.get("note"),
        "ticks": n, "ticks_committed": n_committed, "duration_s": round(float(t[-1]), 3) if t.size else 0.0,
        "transitions": transitions, "software_version": data.software_version,
        "format_version": f"{format_version[0]}.{format_version[1]}", "streams": frames,
        "problems": list(data.problems), "damage": damage,
    }


#: damage lines printed by ``labctl info`` (``--json`` and ``labctl report`` give them all)
MAX_DAMAGE_LINES = 5


def run(args: argparse.Namespace) -> int:
    info = session_info(args.session)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    size_mb = info["size_bytes"] / 1e6
    what = ", ".join(f"{k} {info[k]}" for k in ("backend", "scene", "rig") if info[k])
    print(f"{info['session']}: {info['protocol'] or 'unknown protocol'} ({what}); {size_mb:.1f} MB")
    ended = info["ended_utc"] or ("still recording" if info["state"] == "running" else "never closed")
    ticks = (f"{info['ticks']} ticks" if info["ticks"] == info["ticks_committed"]
             else f"{info['ticks']} of {info['ticks_committed']} committed ticks intact")
    print(f"  when: {info['created_utc']} -> {ended}; {ticks}, {info['duration_s']:.1f} s of experiment")
    who = [f"{k} {info[k]}" for k in ("operator", "sample") if info[k]]
    if who or info["note"]:
        print(f"  who: {', '.join(who) or '-'}" + (f"; note: {info['note']}" if info["note"] else ""))
    print(f"  ended: {info['state']}" + (f" ({info['message']})" if info["message"] else ""))
    events = ", ".join(f"{e['event']} at {e['t_s']:.1f} s, alpha {e['alpha_per_L']:+.3f}/L"
                       for e in info["transitions"])
    print(f"  transitions: {events or 'none'}")
    parts = []
    for name, st in info["streams"].items():
        keyframes = "?" if st.get("keyframes") is None else st["keyframes"]
        how = (f"region of interest ({st['block_px']} px blocks), {keyframes} keyframes"
               if st.get("region_of_interest") else "whole")
        count = st["frames"] if "frames_committed" not in st else f"{st['frames']} of {st['frames_committed']} intact"
        parts.append(f"{name} {count} ({how})")
    print(f"  frames: {'; '.join(parts) or 'none'} (format {info['format_version']})")
    for line in info["damage"][:MAX_DAMAGE_LINES]:
        print(f"  damaged: {line}")
    if len(info["damage"]) > MAX_DAMAGE_LINES:
        print(f"  damaged: ... and {len(info['damage']) - MAX_DAMAGE_LINES} more (labctl info --json lists them all)")
    return 0
