"""Sessions end to end: `labctl sim --out` records, `labctl replay` reproduces every decision,
overrides report differences, and a run killed with SIGKILL leaves a readable file."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from labctl.cli import main
from labctl.recording.reader import SessionReader

ROOT = Path(__file__).resolve().parents[1]
SHORT = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 0.5}
  - {ramp_to: 2.0, rate: 1.0}
  - {hold: 1.5}
"""


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    d = tmp_path_factory.mktemp("session")
    proto = d / "short.yaml"
    proto.write_text(SHORT)
    out = d / "run.h5"
    code = main(["sim", str(proto), "--out", str(out), "--summary-json", str(d / "summary.json"), "--quiet"])
    assert code == 0
    return out, json.loads((d / "summary.json").read_text())


def test_session_holds_every_tick_and_its_configuration(session):
    out, summary = session
    with SessionReader(out) as r:
        assert r.state == "completed" and r.n_ticks == summary["ticks"]
        assert {"protocol", "pipeline"} <= set(r.snapshot_names)
        assert r.n_frames("visible") > 0 and r.n_frames("thermal") > 0 and r.n_frames("mask") == r.n_ticks
        lit = r.tick_field("lit")
        assert lit.any()


def test_summary_has_the_documented_keys(session):
    _, summary = session
    for key in ("exit_status", "ticks", "duration_s", "realtime_factor", "cpu_per_tick_over_period",
                "tick_compute_ms", "late_ticks",
                "tracking_error_kbar_rms", "snaps"):
        assert key in summary
    assert set(summary["tick_compute_ms"]) >= {"median", "p99"}


def test_replay_reproduces_every_decision(session, capsys):
    out, summary = session
    assert main(["replay", str(out), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == {**report, "ticks": summary["ticks"], "decisions_match": True, "mismatched_ticks": 0}


def test_replay_with_an_override_reports_where_and_how(session, capsys):
    out, _ = session
    assert main(["replay", str(out), "--json", "--set", "control.hysteresis_k=2.0"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert not report["decisions_match"] and report["mismatched_ticks"] > 0
    assert report["first_mismatch"]["stations_differing"] > 0
    lo, hi = report["where_s"]
    assert -0.5 <= lo <= hi <= 0.5


def test_replay_bad_override_is_one_line_exit_2(session, capsys):
    out, _ = session
    assert main(["replay", str(out), "--set", "tracking.no_such=1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    # the known settings include the README's alias tracking.stations (for n_stations)
    known = err.split("(known: ", 1)[1].rstrip(")\n").split(", ")
    assert "stations" in known and "n_stations" in known


def test_replay_of_a_truncated_file_replays_what_is_intact(session, tmp_path, capsys):
    out, summary = session
    cut = tmp_path / "cut.h5"
    data = out.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    code = main(["replay", str(cut), "--json"])
    captured = capsys.readouterr()
    if code == 0:
        report = json.loads(captured.out)
        assert 0 < report["ticks"] < summary["ticks"] and report["notes"]
        assert report["decisions_match"] is False or report["ticks"] < summary["ticks"]
    else:  # nothing intact: a clear one-line error naming the file
        assert code in (1, 2) and str(cut) in captured.err and captured.err.count("\n") == 1
    # cut inside the first ticks' chunks: no tick to replay, and the error says what stops it
    short = tmp_path / "short.h5"
    short.write_bytes(data[: int(len(data) * 0.05)])
    code = main(["replay", str(short)])
    err = capsys.readouterr().err
    assert code in (1, 2) and err.startswith(f"labctl: error: {short}: no tick can be replayed: ") and \
        err.count("\n") == 1 and "unreadable" in err, err


def test_sigkill_mid_run_leaves_a_readable_file(tmp_path):
    proto = tmp_path / "long.yaml"
    proto.write_text(SHORT.replace("{hold: 1.5}", "{hold: 60}"))
    out = tmp_path / "killed.h5"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "labctl", "sim", str(proto), "--out", str(out), "--quiet"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        seen = 0
        deadline = time.monotonic() + 120
        while seen < 15 and time.monotonic() < deadline:
            time.sleep(0.5)
            if out.exists():
                try:
                    with SessionReader(out) as live:
                        seen = live.n_ticks
                except Exception:  # noqa: BLE001 - the file may not be in SWMR mode yet
                    pass
        assert seen >= 15, "the run never got going"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with SessionReader(out) as r:
        assert r.state == "incomplete" or r.exit_status is None
        assert r.n_ticks >= seen  # every tick committed before the kill is there
        ticks = r.ticks()
        assert (ticks["t_loop_s"][1:] > ticks["t_loop_s"][:-1]).all()


def test_high_rate_visible_stream_records_every_frame(tmp_path):
    proto = tmp_path / "hr.yaml"
    proto.write_text(SHORT.replace("{hold: 1.5}", "{hold: 0.5}") + "recording: {high_rate_visible_fps: 50}\n")
    out = tmp_path / "hr.h5"
    assert main(["sim", str(proto), "--out", str(out), "--quiet"]) == 0
    with SessionReader(out) as r:
        n_hr = r.n_frames("visible_hr")
        dropped, _ = r.dropped("visible_hr")
        duration = float(r.tick_field("t_loop_s")[-1])
        counters = r.frame_table("visible_hr")["counter"]
    # 50 fps over the run: every frame is either stored or counted as dropped, none twice
    assert n_hr + dropped == pytest.approx(50 * duration, abs=8)
    assert (np.diff(counters) > 0).all()


def test_a_sim_session_records_where_its_protocol_came_from_and_its_units(tmp_path):
    from labctl.cli import main
    from labctl.recording import SessionReader

    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: p\nprofiles: [{name: rect, width: 0.7}]\nprogram:\n  - {ramp_to: 0.5, duration: 1}\n")
    out = tmp_path / "s.h5"
    assert main(["sim", str(proto), "--quiet", "--out", str(out)]) == 0
    with SessionReader(out) as r:
        snap = r.snapshot("protocol")
        assert snap.source_path == str(proto.resolve()) and snap.text == proto.read_text()
        assert r.fields["mode_amplitudes"].unit == "rad"  # tangent-angle amplitudes


def test_labctl_info_says_what_when_who_how_it_ended_and_how_plain_h5py_reads_frames(tmp_path, capsys):
    import h5py

    from labctl.cli import main
    from labctl.cli.info import session_info

    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: short-info\nprofiles: [{name: rect, width: 0.7}]\n"
                     "program:\n  - {ramp_to: 0.5, duration: 1}\n")
    out = tmp_path / "s.h5"
    assert main(["sim", str(proto), "--quiet", "--out", str(out), "--operator", "A. Lab", "--sample", "LCE-07",
                 "--note", "first strip"]) == 0
    capsys.readouterr()
    info = session_info(out)
    assert (info["protocol"], info["backend"], info["exit_status"]) == ("short-info", "sim", "completed")
    assert (info["operator"], info["sample"], info["note"]) == ("A. Lab", "LCE-07", "first strip")
    assert info["ticks"] > 5 and abs(info["duration_s"] - 0.111 * (info["ticks"] - 1)) < 1e-6
    assert info["size_bytes"] == out.stat().st_size and info["transitions"] == []
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "short-info" in text and "operator A. Lab" in text and "ended: completed" in text
    with h5py.File(out, "r") as f:
        assert "import hdf5plugin" in f.attrs["reading_frames"]


def test_a_session_ended_by_a_device_error_records_its_final_dark_and_replays(tmp_path, capsys):
    import json

    from labctl.cli import main
    from labctl.recording import SessionReader
    from labctl.safety import REASONS

    scene = tmp_path / "fails.yaml"
    scene.write_text("version: 1\nkind: scene\nname: thermal-fails\n"
                     "faults:\n  - {kind: error, device: thermal, at_s: 2.0, error: timeout}\n")
    proto = tmp_path / "p.yaml"
    proto.write_text("protocol: fault\nprofiles: [{name: rect, width: 0.7}]\nprogram:\n  - {step_to: 1.5}\n"
                     "  - {hold: 5}\n")
    out = tmp_path / "s.h5"
    assert main(["sim", str(proto), "--scene", str(scene), "--quiet", "--out", str(out)]) == 1  # failed
    with SessionReader(out) as r:
        n = r.n_ticks
        lit, dark, bits = r.tick_field("lit", 0, n), r.tick_field("dark", 0, n), r.tick_field("safety_bits", 0, n)
    assert lit[:-1].any() and not lit[-1].any() and dark[-1] and bits[-1] & REASONS["device-error"]
    capsys.readouterr()
    assert main(["replay", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["decisions_match"] and rep["ticks"] == n


def test_a_stream_that_recorded_no_frame_does_not_stop_the_replayable_ticks(tmp_path):
    """A stream declared but never given a frame (frame_of_tick all -1, e.g. a run that ended
    before its first thermal frame) limits nothing: every tick whose rows read back counts."""
    from labctl.recording.writer import SessionWriter, StreamFrame
    from labctl.replay import replayable_ticks

    p = tmp_path / "no_thermal.h5"
    with SessionWriter(p) as w:
        w.declare_field("x", (), "f8", "1")
        w.declare_stream("thermal", (4, 4), "f4", compression="none")
        w.declare_stream("mask", (4, 4), "u1", compression="none")
        w.start()
        for i in range(20):
            w.append_tick({"x": float(i)}, frames={"mask": StreamFrame(np.zeros((4, 4), np.uint8), i, i)})
    with SessionReader(p) as r:
        assert r.streams["thermal"].n_frames == 0
        assert replayable_ticks(r) == (20, [])
