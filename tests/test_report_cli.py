"""``labctl report`` as a user runs it: a session still being written is reported as running
(its writer is alive, a real process), not as crashed; ``--quiet`` silences the progress but
not the warnings; results go to stdout, diagnostics to stderr."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import pytest

from labctl.cli import main
from tests.live_runs import ENV, ROOT, long_protocol, wait_for_ticks
from tests.report_sessions import make_hysteresis_session


def test_a_session_with_a_live_writer_is_reported_as_running_not_crashed(tmp_path, capsys):
    proto = long_protocol(tmp_path / "p.yaml")
    session = tmp_path / "live.h5"
    writer = subprocess.Popen([sys.executable, "-m", "labctl", "sim", str(proto), "--out", str(session), "--quiet"],
                              cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_ticks(session, 10, writer)
        out = tmp_path / "out"
        assert main(["report", str(session), "--out", str(out), "--no-movie", "--quiet"]) == 0
        assert writer.poll() is None, "the writer ended before the report was made"
        err = capsys.readouterr().err
        assert "crashed" not in err and "killed" not in err
        assert f"still being written (its writer, pid {writer.pid}, is running)" in err
        s = json.loads((out / "summary.json").read_text())
        assert s["state"] == "running" and s["opened_as"] == "live" and not s["crashed"]
        assert s["exit_status"] is None and s["ticks"] >= 10
        assert "none yet (still being written)" in (out / "summary.txt").read_text()
        writer.send_signal(signal.SIGINT)  # the operator's stop: the writer closes the file
        writer.communicate(timeout=300)
        assert writer.returncode == 3  # EXIT_ABORTED
    finally:
        if writer.poll() is None:
            writer.kill()
            writer.wait()
    # the same file, closed by its writer: a plain completed-or-aborted report, no warning about it
    assert main(["report", str(session), "--out", str(tmp_path / "after"), "--no-movie", "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "still being written" not in err and "no exit status" not in err
    assert json.loads((tmp_path / "after" / "summary.json").read_text())["state"] == "aborted"


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return make_hysteresis_session(tmp_path_factory.mktemp("cli") / "session.h5")


def test_quiet_silences_the_progress_and_keeps_results_on_stdout(session, tmp_path, capsys):
    assert main(["report", str(session.path), "--out", str(tmp_path / "a"), "--max-frames", "5"]) == 0
    loud = capsys.readouterr()
    assert "report: figures" in loud.err and "report: movie" in loud.err  # progress lines (not a terminal)
    assert main(["report", str(session.path), "--out", str(tmp_path / "b"), "--max-frames", "5", "--quiet"]) == 0
    quiet = capsys.readouterr()
    assert "report: figures" not in quiet.err and "report: movie" not in quiet.err
    # the results a user asked for are the same, on stdout
    for cap in (loud, quiet):
        assert "exit status: completed" in cap.out and "figures, mp4 of 5 frames (movie.mp4)" in cap.out


def test_warnings_are_logged_on_stderr_even_when_quiet(tmp_path, capsys):
    path = tmp_path / "crashed.h5"
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from tests.report_sessions import make_hysteresis_session; "
            "make_hysteresis_session(sys.argv[2], kill_after_ticks=40)")
    res = subprocess.run([sys.executable, "-c", code, str(ROOT), str(path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == -9, res.stderr
    assert main(["report", str(path), "--out", str(tmp_path / "out"), "--no-movie", "--quiet"]) == 0
    cap = capsys.readouterr()
    assert "labctl: warning: the session has no exit status (the writer crashed or was killed)" in cap.err
    assert "labctl: warning" not in cap.out  # diagnostics never on stdout
