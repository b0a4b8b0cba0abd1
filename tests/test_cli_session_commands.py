"""The session commands a new user meets (replay, info, view, design, calibrate, sim --live):
each either does what it says or ends with one line naming the option, the file and the
value, exit 2 (docs/exit-codes.md), never a traceback. Sessions: conftest's short_session, or
`labctl sim --out` on short protocols."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from labctl.cli import main
from labctl.recording import SessionReader

ROOT = Path(__file__).resolve().parents[1]


# -- replay --set tracking.stations=N ---------------------------------------------------------

def test_replay_on_another_station_count_compares_on_the_recorded_stations(short_session, capsys):
    with SessionReader(short_session) as r:
        n_recorded = int(r.metadata["n_stations"])
        n_ticks = r.n_ticks
    assert n_recorded != 301
    code = main(["replay", str(short_session), "--json", "--quiet", "--set", "tracking.stations=301"])
    cap = capsys.readouterr()
    assert code == 0, cap.err
    report = json.loads(cap.out)
    assert report["ticks"] == n_ticks and report["overrides"] == ["tracking.stations=301"]
    # T and kbar are compared at the nearest replayed station, not skipped
    assert report["max_temp_difference_c"] > 0.0 and report["max_kbar_difference_per_L"] > 0.0
    if not report["decisions_match"]:
        lo, hi = report["where_s"]
        assert -0.5 <= lo <= hi <= 0.5


def test_replay_on_the_recorded_station_count_matches_every_decision(short_session, capsys):
    with SessionReader(short_session) as r:
        n_recorded = int(r.metadata["n_stations"])
    assert main(["replay", str(short_session), "--json", "--quiet", "--set", f"tracking.stations={n_recorded}"]) == 0
    report = json.loads(capsys.readouterr().out)
    # T is stored as float32: equal to its rounding (about 1e-5 C at 100 C)
    assert report["decisions_match"] and report["max_temp_difference_c"] < 1e-4


@pytest.mark.parametrize("n_rec, n_new", [(201, 301), (301, 201), (201, 64), (5, 7)])
def test_comparer_pairs_each_recorded_station_with_the_nearest_replayed_one(n_rec, n_new):
    from labctl.replay import DecisionComparer
    from labctl.strip import StripGeometry

    geometry = StripGeometry()
    rec, new = geometry.stations(n_rec), geometry.stations(n_new)
    comparer = DecisionComparer({}, rec, new, lambda k: None, None)
    idx = comparer._nearest_replayed()
    distance = np.abs(rec - new[idx])
    brute = np.min(np.abs(rec[:, None] - new[None, :]), axis=1)
    assert np.allclose(distance, brute, rtol=0.0, atol=1e-15)


# -- replay of a session without frames: the message says why --------------------------------

@pytest.mark.parametrize("scene, frames, why", [
    ("examples/scenes/theory_only.yaml", "true", "scene 'theory-only' renders none (render: false"),
    (None, "false", "the protocol's recording.frames was off"),
])
def test_replay_without_frames_says_why(tmp_path, short_protocol_file, scene, frames, why, capsys):
    proto = tmp_path / "p.yaml"
    proto.write_text(short_protocol_file.read_text().replace("frames: true", f"frames: {frames}"))
    out = tmp_path / "s.h5"
    assert main(["sim", str(proto), "--out", str(out), "--quiet",
                 *(["--scene", str(ROOT / scene)] if scene else [])]) == 0
    capsys.readouterr()
    assert main(["replay", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and why in err and str(out) in err, err
    if frames == "true":
        assert "recording.frames was off" not in err


# -- calibrate --rig: the rig file is read as labctl run reads it ----------------------------

def _rig_with(tmp_path: Path, extra: str) -> Path:
    rig = tmp_path / "badrig.yaml"
    rig.write_text(f"rig: sim-default\nbackend: sim\nscene: {ROOT / 'examples/scenes/default.yaml'}\n{extra}")
    return rig


def test_calibrate_refuses_an_unknown_rig_field_as_run_does(tmp_path, short_protocol_file, capsys):
    rig = _rig_with(tmp_path, "foo: 1\n")
    assert main(["run", str(short_protocol_file), "--rig", str(rig), "--dry-run"]) == 2
    run_err = capsys.readouterr().err
    out = tmp_path / "cal1"
    assert main(["calibrate", "projector", "--rig", str(rig), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "foo: unknown field" in err and str(rig) in err, err
    assert err == run_err
    assert not out.exists()  # refused before anything is written


# -- design: output paths are checked before the search -------------------------------------

@pytest.mark.parametrize("argv, option", [
    (["--objective", "min-threshold", "--protocol", "{missing}/p.yaml"], "--protocol"),
    (["--objective", "min-threshold", "--out", "{missing}/p.yaml"], "--out"),
    (["--objective", "min-threshold", "--out", "{tmp}/ok.yaml", "--protocol", "{missing}/p.yaml"], "--protocol"),
    (["--objective", "min-threshold", "--protocol", "{tmp}/folder/p.yaml"], "--protocol (its profile file)"),
    (["map", "--family", "offset-rect", "--out", "{tmp}/file.txt"], "--out"),
])
def test_design_refuses_an_unwritable_output_before_the_search(tmp_path, monkeypatch, capsys, argv, option):
    import sim.design

    def no_search(*a, **k):
        raise AssertionError("the search ran before the output paths were checked")

    monkeypatch.setattr(sim.design, "design", no_search)
    (tmp_path / "folder").mkdir()
    (tmp_path / "folder" / "p_profile.yaml").mkdir()  # where --protocol's profile file would go
    (tmp_path / "file.txt").write_text("")
    argv = [a.format(missing=tmp_path / "no" / "dir", tmp=tmp_path) for a in argv]
    assert main(["design", *argv]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"labctl: error: {option} ") and "Traceback" not in err, err
    assert not (tmp_path / "ok.yaml").exists()


# -- info on a damaged session: what it can, and what is damaged -----------------------------

def _truncated_at_t_loop(short_session: Path, tmp_path: Path) -> Path:
    """A copy of the session cut where /ticks/t_loop_s is stored: no tick time reads back."""
    import h5py

    with h5py.File(short_session, "r") as f:
        offset = f["ticks"]["t_loop_s"].id.get_chunk_info(0).byte_offset
    bad = tmp_path / "truncated.h5"
    bad.write_bytes(short_session.read_bytes()[:offset + 1])
    return bad


def test_info_on_a_truncated_session_says_what_it_can_and_what_is_damaged(short_session, tmp_path, capsys):
    bad = _truncated_at_t_loop(short_session, tmp_path)
    with SessionReader(short_session) as r:
        n_committed = r.n_ticks
    assert main(["info", str(bad), "--json"]) == 0
    cap = capsys.readouterr()
    info = json.loads(cap.out)
    assert "Traceback" not in cap.err
    assert info["protocol"] == "short" and info["exit_status"] == "completed"
    assert info["ticks_committed"] == n_committed and info["ticks"] < n_committed
    assert any("file is truncated" in line for line in info["damage"]), info["damage"]
    assert any("t_loop_s" in line for line in info["damage"]) or info["ticks"] == 0
    assert main(["info", str(bad)]) == 0
    text = capsys.readouterr().out
    assert f"of {n_committed} committed ticks intact" in text and "  damaged: file is truncated" in text


def test_info_counts_only_the_intact_part_of_a_file_cut_at_60_percent(short_session, tmp_path, capsys):
    bad = tmp_path / "cut.h5"
    raw = short_session.read_bytes()
    bad.write_bytes(raw[:len(raw) * 6 // 10])
    assert main(["info", str(bad), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["damage"] and info["ticks"] <= info["ticks_committed"]
    for name, st in info["streams"].items():
        assert st["frames"] <= st.get("frames_committed", st["frames"])
    assert any(st.get("frames_committed") for st in info["streams"].values()), info["streams"]


def test_info_on_a_file_that_is_no_session_is_one_line_exit_2(short_session, tmp_path, capsys):
    bad = tmp_path / "stub.h5"
    bad.write_bytes(short_session.read_bytes()[:512])
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(bad) in err, err


# -- view --port / sim --live: a bad or busy port is one line naming the option --------------

@pytest.fixture()
def busy_port():
    import socket

    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    sock.listen()
    yield sock.getsockname()[1]
    sock.close()


def _no_thread_started(monkeypatch):
    import threading

    started = []
    real_start = threading.Thread.start

    def start(self):
        started.append(self.name)
        return real_start(self)

    monkeypatch.setattr(threading.Thread, "start", start)
    return started


@pytest.mark.parametrize("port", ["99999", "-1"])
def test_view_with_a_port_out_of_range_is_one_line_naming_port(short_session, port, monkeypatch, capsys):
    started = _no_thread_started(monkeypatch)
    assert main(["view", str(short_session), "--port", port]) == 2
    err = capsys.readouterr().err
    assert err == f"labctl: error: --port {port}: must be 0-65535\n"
    assert "labctl-live" not in started


def test_view_on_a_busy_port_is_one_line_naming_port(short_session, busy_port, monkeypatch, capfd):
    started = _no_thread_started(monkeypatch)
    assert main(["view", str(short_session), "--port", str(busy_port)]) == 2
    cap = capfd.readouterr()  # also what uvicorn would log on the file descriptors
    assert cap.err == f"labctl: error: --port {busy_port}: address already in use\n", cap.err
    assert "labctl-live" not in started and "viewing" not in cap.out


def test_sim_live_on_a_busy_port_is_one_line_naming_live(short_protocol_file, busy_port, capfd):
    assert main(["sim", str(short_protocol_file), "--live", str(busy_port), "--quiet"]) == 2
    cap = capfd.readouterr()
    assert cap.err == f"labctl: error: --live 127.0.0.1:{busy_port}: address already in use\n", cap.err


def test_sim_live_with_a_port_out_of_range_is_one_line_naming_live(short_protocol_file, capfd):
    assert main(["sim", str(short_protocol_file), "--live", "99999", "--quiet"]) == 2
    err = capfd.readouterr().err
    assert err.count("\n") == 1 and err.startswith("labctl: error: --live 99999:"), err


def test_live_server_in_a_process_that_cannot_bind_names_live(busy_port):
    """The server's process finding the port taken (between the check and its bind): the
    message is its own, naming --live, not wrapped twice."""
    from labctl.errors import UsageError
    from labctl.live.buffer import RunInfo
    from labctl.live.process import LiveProcess
    from labctl.loop import OperatorCommands

    stations = np.linspace(-0.5, 0.5, 11)
    live = LiveProcess(RunInfo("p", 1.0, stations, np.ones(11, bool)), OperatorCommands(), None,
                       "127.0.0.1", busy_port)
    live._port = 0  # skip the parent's check: the child meets the busy port itself
    with pytest.raises(UsageError) as err:
        live.start()
    assert str(err.value) == f"--live 127.0.0.1:{busy_port}: address already in use"


def test_view_serves_the_session_on_a_free_port(short_session):
    import subprocess
    import sys
    import urllib.request

    labctl = Path(sys.executable).with_name("labctl")
    proc = subprocess.Popen([str(labctl), "view", str(short_session), "--port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.startswith(f"viewing {short_session}"), (line, proc.stderr.read() if proc.poll() else "")
        url = line.rsplit(" at ", 1)[1].strip()
        info = json.loads(urllib.request.urlopen(url + "api/info", timeout=30).read())
        assert info["protocol"] == "short"
    finally:
        proc.terminate()
        proc.wait(30)


def test_view_on_a_host_it_cannot_listen_on_names_host_and_port(short_session, capsys):
    assert main(["view", str(short_session), "--host", "no.such.host.invalid", "--port", "8124"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(
        "labctl: error: --host no.such.host.invalid --port 8124: cannot listen on no.such.host.invalid"), err
