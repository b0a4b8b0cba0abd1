"""A session file under contention and on a full disk, as real processes: a second writer never
touches a live session, and running out of space ends the run "failed" with the reason and a
readable file, never a crash."""

from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys

import pytest

from labctl.recording import SessionReader
from labctl.recording.writer import SessionInUse, SessionWriter, lock_session_file
from tests.live_runs import ENV, ROOT, long_protocol, wait_for_ticks


def _sim(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "labctl", "sim", *map(str, args), "--quiet"], cwd=ROOT, env=ENV,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def test_second_writer_with_overwrite_is_refused_naming_the_live_pid(tmp_path):
    proto = long_protocol(tmp_path / "p.yaml")  # outlives the second process, however slow its start
    out = tmp_path / "b.h5"
    first = _sim(proto, "--out", out)
    try:
        wait_for_ticks(out, 5, first)
        second = _sim(proto, "--out", out, "--overwrite")
        _, err2 = second.communicate(timeout=300)
        assert first.poll() is None, "the first run ended before the second tried"
        assert second.returncode == 2, err2
        assert f"pid {first.pid}" in err2 and err2.count("\n") == 1, err2
        first.send_signal(signal.SIGINT)  # the operator's stop: a clean "aborted" end
        _, err1 = first.communicate(timeout=300)
        assert first.returncode == 3, err1  # EXIT_ABORTED
    finally:
        if first.poll() is None:
            first.kill()
    with SessionReader(out) as r:
        assert r.state == "aborted" and r.opened_as == "closed" and r.problems == []
        assert r.n_ticks >= 5 and r.verify(decode_frames=True).ok


def test_lock_is_held_for_the_whole_session_in_this_process_too(tmp_path):
    path = tmp_path / "s.h5"
    w = SessionWriter(path)
    w.declare_field("x", (), "f8")
    w.start()
    try:
        with pytest.raises(SessionInUse, match=f"pid {os.getpid()}"):
            lock_session_file(path, overwrite=True)
        with SessionReader(path) as r:  # a reader opening and closing the file keeps the lock
            assert r.live
        with pytest.raises(SessionInUse):
            lock_session_file(path, overwrite=True)
        w.append_tick({"x": 1.0})
    finally:
        w.close("completed")
    os.close(lock_session_file(path, overwrite=True))  # free again once closed


def test_a_symbolic_link_is_never_written_through(tmp_path):
    target = tmp_path / "victim"
    target.write_text("keep me")
    link = tmp_path / "s.h5"
    link.symlink_to(target)
    w = SessionWriter(link, overwrite=True)
    w.declare_field("x", (), "f8")
    with pytest.raises(Exception, match="symbolic link"):
        w.start()
    assert target.read_text() == "keep me"


def _limited(limit_bytes: int):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return pre


def test_full_disk_ends_failed_with_the_reason_and_a_readable_file(tmp_path):
    proto = long_protocol(tmp_path / "p.yaml", hold_s=600, frames=True)
    out = tmp_path / "df.h5"
    # the disk fills while the run goes on (a run the disk cannot hold from the start is refused
    # before it starts, below): once the session is written, its writer's file-size limit is
    # lowered to 20 MB beyond what it holds
    proc = _sim(proto, "--out", out)
    wait_for_ticks(out, 3, proc)
    limit = out.stat().st_size + (20 << 20)
    resource.prlimit(proc.pid, resource.RLIMIT_FSIZE, (limit, resource.RLIM_INFINITY))
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 1, err
    assert ("Segmentation" not in err and "Fatal" not in err and "Exception ignored" not in err
            and "Traceback" not in err)
    assert "left (the file-size limit (ulimit -f))" in err and err.count("\n") == 1, err
    assert out.stat().st_size <= limit
    with SessionReader(out) as r:
        assert r.state == "failed" and "reserve" in r.exit_message and r.opened_as == "closed"
        assert r.n_ticks >= 1 and r.verify(decode_frames=True).ok


def test_too_little_space_refuses_the_run_before_it_starts(tmp_path):
    out = tmp_path / "df.h5"
    proc = _sim("--out", out, preexec_fn=_limited(1 << 20))
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 2, err
    assert "only 1.0 MB may be written there" in err and err.count("\n") == 1 and "Exception" not in err, err
    assert not out.exists()
