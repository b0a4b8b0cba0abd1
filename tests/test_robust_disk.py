"""A full disk that arrives between two free-space checks, as real processes.

The run's free-space check (statvfs and ``ulimit -f``, before every tick) is blinded here,
as it is when another process takes the space right after the check: what must still hold
is the space the writer reserved in the session file itself. Under ``ulimit -f`` at several
sizes every run ends with the reason on one line, exit 1, no crash and no "Exception ignored"
spam: below the space a session holds at its start the run is refused and leaves no file;
above it the run ends ``failed`` and the ticks before the failure are readable.
"""

from __future__ import annotations

import resource
import signal
import subprocess
import sys

import pytest

from labctl.recording import SessionReader
from tests.live_runs import ENV, ROOT

PROTOCOL = """
protocol: short
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 0.5}
  - {ramp_to: 2.0, rate: 1.0}
  - {hold: 30}
recording: {frames: true}
"""
BLIND = """
import sys
import labctl.recording.writer as W
W.space_left_bytes = lambda path, current_size=None: (1 << 60, "blinded")
from labctl.cli import main
sys.exit(main(sys.argv[1:]))
"""


def _limited(limit_bytes: int):
    def pre():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))
    return pre


@pytest.mark.parametrize("limit_kib", [64, 1024, 8192, 20480])
def test_a_write_refused_between_two_checks_ends_failed_never_a_crash(tmp_path, limit_kib):
    proto = tmp_path / "p.yaml"
    proto.write_text(PROTOCOL)
    out = tmp_path / "df.h5"
    proc = subprocess.run([sys.executable, "-c", BLIND, "sim", str(proto), "--out", str(out), "--quiet"], cwd=ROOT,
                          env=ENV, capture_output=True, text=True, timeout=600, preexec_fn=_limited(limit_kib << 10))
    err = proc.stderr
    assert proc.returncode == 1, err
    for bad in ("Segmentation", "Fatal", "Exception ignored", "Traceback", "Can't"):
        assert bad not in err, err
    assert err.count("\n") == 1, err
    if limit_kib < 8192:  # below the space a session holds at its start (writer.MIN_FREE_TO_START_BYTES)
        assert "a session needs to start could not be held (File too large)" in err, err
        assert not out.exists()  # refused before anything was recorded: no empty session left
        return
    assert "kept in reserve could not be held (File too large)" in err, err
    with SessionReader(out) as r:
        assert r.state == "failed" and r.opened_as == "closed", r.exit_message
        assert "reserve" in r.exit_message
        if limit_kib >= 8192:
            assert r.n_ticks >= 1
        assert r.verify(decode_frames=True).ok
    assert out.stat().st_size <= limit_kib << 10


BLIND_RESERVE_TOO = """
import sys
import labctl.recording.writer as W
W.space_left_bytes = lambda path, current_size=None: (1 << 60, "blinded")
W._H5Sink.check_space = lambda self, *a, **k: None  # as a write failing for a reason no reserve covers
from labctl.cli import main
sys.argv = ["labctl", *sys.argv[1:]]
sys.exit(main())
"""


def test_a_write_that_fails_inside_hdf5_ends_with_the_reason_never_a_crash(tmp_path):
    # HDF5 cannot close a file after a failed write and its exit handler segfaults on what is
    # left (exit 139 before): the process leaves without it, the ticks before stay readable
    proto = tmp_path / "p.yaml"
    proto.write_text(PROTOCOL)
    out = tmp_path / "df.h5"
    proc = subprocess.run([sys.executable, "-c", BLIND_RESERVE_TOO, "sim", str(proto), "--out", str(out), "--quiet"],
                          cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=600,
                          preexec_fn=_limited(20480 << 10))
    err = proc.stderr
    assert proc.returncode == 1, (proc.returncode, err)
    for bad in ("Segmentation", "Fatal", "Exception ignored", "Traceback"):
        assert bad not in err, err
    assert err.count("\n") == 1 and "recording failed" in err and "File too large" in err, err
    replay = subprocess.run([sys.executable, "-m", "labctl", "replay", str(out)], cwd=ROOT, env=ENV,
                            capture_output=True, text=True, timeout=600)
    assert replay.returncode == 0, replay.stdout[-2000:] + replay.stderr[-2000:]
    assert "every decision matches the recording" in replay.stdout, replay.stdout
