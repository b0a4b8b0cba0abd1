"""The short summary of a session: a JSON document for programs and the same as text for people.

:func:`summarize` computes it from :class:`~labctl.report.data.SessionData`;
:func:`summary_text` formats it; :func:`write_summary` writes ``summary.json`` and
``summary.txt``. Definitions (the same as the loop's own accounting in
:class:`labctl.loop.RunResult`, where it has one):

- ticks: whole, intact ticks; duration_s: loop time of the last of them (s since the start).
- tick_compute_ms: the pipeline's compute time per tick (sum of the stage times), median, p99
  and max; latency_ms: acquire + compute + show.
- frame_age_ms: loop clock minus the device timestamp of the frame each tick used, when the
  clocks are comparable (see :func:`labctl.report.data.frame_age_s`), else null.
- late_ticks: ticks flagged late by the loop; late_commits: ticks the recorder committed late.
- snaps: every ``events`` bit with its tick, t, programme alpha, measured alpha, direction and
  centre height before and after (:class:`labctl.report.data.Snap`).
- safety: per interlock reason, the ticks it was active, its episodes (rising edges) and when
  it first tripped; safety_ticks: {reason: ticks} of the reasons that occurred.
- tracking_error: RMS of kbar - kbar* over the hold ticks and the stations with kbar valid,
  tracked, reachable and outside the clamp keep-out, 1/L.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from labctl.report import data as D
from labctl.report.data import SessionData


def _f(x: Any) -> float | None:
    """A JSON number, or None for NaN/inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def _stats(x: np.ndarray, scale: float = 1.0) -> dict[str, float | None] | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)] * scale
    if x.size == 0:
        return None
    return {"median": _f(np.median(x)), "p99": _f(np.percentile(x, 99)), "max": _f(np.max(x))}


def tracking_error(data: SessionData) -> dict[str, Any]:
    """The RMS of kbar - kbar* in the holds (see the module docstring), with its sample counts."""
    hold, how = D.hold_ticks(data)
    allowed, info = D.allowed_stations(data)
    out: dict[str, Any] = {"rms_per_L": None, "hold_ticks": int(hold.sum()), "samples": 0, "holds_from": how,
                           **info}
    need = ("kbar_per_L", "target_kbar_per_L", "kbar_valid", "track_valid", "reachable")
    if not data.has(*need):
        out["note"] = "not computed: the session lacks " + ", ".join(n for n in need if not data.has(n))
        return out
    ok = data["kbar_valid"] & data["track_valid"] & data["reachable"] & allowed[None, :] & hold[:, None]
    err = data["kbar_per_L"].astype(float)[ok] - data["target_kbar_per_L"].astype(float)[ok]
    out["samples"] = int(err.size)
    if err.size:
        out["rms_per_L"] = _f(np.sqrt(np.mean(err * err)))
    return out


def _counter_gaps(counter: np.ndarray) -> int:
    """Frames the device produced that no tick used: sum of (counter step - 1) over steps > 1."""
    if counter.size < 2:
        return 0
    d = np.diff(counter.astype(np.int64))
    return int(np.sum(d[d > 1] - 1))


def summarize(data: SessionData) -> dict[str, Any]:
    """The summary of one session as a JSON-ready dict (see the module docstring)."""
    n = data.n_ticks
    t = data.t_s
    out: dict[str, Any] = {
        "session": str(data.path),
        "software_version": data.software_version,
        "created_utc": data.created_utc,
        "state": data.state,
        "exit_status": data.exit_status,
        "exit_message": data.exit_message,
        "crashed": data.crashed,
        "opened_as": data.opened_as,
        "warnings": list(data.warnings),
        "ticks": n,
        "duration_s": _f(t[-1]) if n else 0.0,
        "stations": data.n_stations,
        "tick_period_s": _f(np.median(np.diff(t))) if n > 1 else None,
    }
    out["tick_compute_ms"] = _stats(D.compute_ms(data))
    out["stage_ms_median"] = {k: _f(np.nanmedian(v)) if np.isfinite(v).any() else None
                              for k, v in D.stage_ms(data).items()}
    out["latency_ms"] = _stats(D.latency_ms(data))
    ages = {}
    for stream in ("visible", "thermal"):
        age, ref = D.frame_age_s(data, stream)
        st = None if age is None else _stats(age, 1e3)
        ages[stream] = None if st is None else {**st, "clock": ref}
    out["frame_age_ms"] = ages
    out["late_ticks"] = int(data["late"].sum()) if data.has("late") else None
    out["late_commits"] = data.late_commits
    out["frames"] = {name: {"stored": info.n_frames, "intact": data.intact_frames.get(name, 0),
                            "dropped": info.dropped_count} for name, info in data.streams.items()}
    out["visible_frames_skipped"] = _counter_gaps(data["visible_counter"]) if data.has("visible_counter") else None
    out["thermal_stale_ticks"] = int((~data["thermal_fresh"]).sum()) if data.has("thermal_fresh") else None
    out["snaps"] = [{"tick": s.tick, "t_s": s.t_s, "alpha_per_L": _f(s.alpha_per_L),
                     "alpha_measured_per_L": _f(s.alpha_measured_per_L), "direction": s.direction,
                     "h_before_L": _f(s.h_before_L), "h_after_L": _f(s.h_after_L)} for s in D.snaps(data)]
    names, active = D.safety_matrix(data)
    reasons = {}
    for name, row in zip(names, active):
        starts = D.episodes(row)
        reasons[name] = {"ticks": int(row.sum()), "episodes": int(starts.size),
                         "first_t_s": _f(t[starts[0]]) if starts.size else None}
    out["safety"] = {"dark_ticks": int(data["dark"].sum()) if data.has("dark") else None, "reasons": reasons}
    out["safety_ticks"] = {k: v["ticks"] for k, v in reasons.items() if v["ticks"]}
    out["lit_fraction_mean"] = _f(data["lit"].mean()) if data.has("lit") and n else None
    out["tracking_error"] = tracking_error(data)
    return out


def _num(x: float | None, fmt: str) -> str:
    return "n/a" if x is None else format(x, fmt)


def summary_text(s: dict[str, Any], *, warnings: bool = True) -> str:
    """The summary as a few lines of text (with its warnings unless ``warnings`` is False)."""
    lines = [f"session {s['session']}"]
    status = s["exit_status"] or ("none yet (still being written)" if s["state"] == "running"
                                  else "none (the writer crashed or was killed)")
    lines.append(f"exit status: {status}" + (f": {s['exit_message']}" if s["exit_message"] else ""))
    for w in s["warnings"] if warnings else ():
        lines.append(f"warning: {w}")
    period = s["tick_period_s"]
    lines.append(f"ticks: {s['ticks']} over {s['duration_s']:.2f} s"
                 + (f" (period {1e3 * period:.1f} ms)" if period else "") + f", {s['stations']} stations")
    c = s["tick_compute_ms"]
    if c:
        lines.append(f"tick compute: median {c['median']:.2f} ms, p99 {c['p99']:.2f} ms, max {c['max']:.2f} ms")
    lat = s["latency_ms"]
    if lat:
        lines.append(f"latency (acquire + compute + show): median {lat['median']:.2f} ms, p99 {lat['p99']:.2f} ms")
    for stream, a in s["frame_age_ms"].items():
        if a:
            lines.append(f"{stream} frame age at tick start ({a['clock']}): median {a['median']:.1f} ms, "
                         f"p99 {a['p99']:.1f} ms")
    lines.append(f"late ticks: {s['late_ticks'] if s['late_ticks'] is not None else 'n/a'}; "
                 f"late commits: {s['late_commits']}")
    frames = ", ".join(f"{k} {v['intact']}/{v['stored']}" + (f" ({v['dropped']} dropped)" if v["dropped"] else "")
                       for k, v in s["frames"].items())
    if frames:
        lines.append(f"frames stored (intact/stored): {frames}")
    if s["snaps"]:
        lines.append(f"snaps: {len(s['snaps'])}")
        for sn in s["snaps"]:
            lines.append(f"  tick {sn['tick']:6d}  t {sn['t_s']:9.2f} s  alpha {_num(sn['alpha_per_L'], '+.4f')}/L "
                         f"(measured {_num(sn['alpha_measured_per_L'], '+.4f')}/L)  {sn['direction']:4s}  "
                         f"h {_num(sn['h_before_L'], '+.4f')} -> {_num(sn['h_after_L'], '+.4f')} L")
    else:
        lines.append("snaps: none")
    active = {k: v for k, v in s["safety"]["reasons"].items() if v["ticks"]}
    if active:
        lines.append(f"safety: projector dark {s['safety']['dark_ticks']} ticks")
        for k, v in active.items():
            lines.append(f"  {k}: {v['ticks']} ticks in {v['episodes']} episode(s), first at {v['first_t_s']:.2f} s")
    else:
        lines.append("safety: no interlock tripped")
    te = s["tracking_error"]
    rms = "n/a" if te["rms_per_L"] is None else f"{te['rms_per_L']:.4f}/L"
    lines.append(f"tracking error in holds: kbar - kbar* RMS {rms} over "
                 f"{te['hold_ticks']} hold ticks ({te['samples']} samples; holds from {te['holds_from']})")
    return "\n".join(lines) + "\n"


def write_summary(data: SessionData, out_dir: str | Path) -> tuple[dict[str, Any], list[Path]]:
    """Write ``summary.json`` and ``summary.txt`` into out_dir; returns (summary, [paths])."""
    out_dir = Path(out_dir)
    s = summarize(data)
    pj, pt = out_dir / "summary.json", out_dir / "summary.txt"
    pj.write_text(json.dumps(s, indent=2, allow_nan=False) + "\n")
    pt.write_text(summary_text(s))
    return s, [pj, pt]
