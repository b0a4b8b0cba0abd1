"""Two SIGINTs close together, as real processes, at start-up, during the loop and while the
run is ending: one line on the terminal, exit 130 (or 3 when Python delivered the two as one),
no traceback, and a recording that is closed, ends on a dark tick and replays."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from labctl.recording import SessionReader
from tests.live_runs import ENV, ROOT, long_protocol


def _ticks(path: Path) -> int:
    try:
        with SessionReader(path) as r:
            return r.n_ticks
    except Exception:  # noqa: BLE001 - not yet in SWMR mode
        return 0


def _maps(pid: int, name: str) -> bool:
    """Whether the process has a shared object whose path contains ``name`` mapped."""
    try:
        return name in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


def _double_sigint(tmp_path, frames: bool, after_ticks: int | None, gap_s: float, startup_s: float = 0.0):
    proto = long_protocol(tmp_path / "p.yaml", frames=frames)
    out = tmp_path / "s.h5"
    proc = subprocess.Popen([sys.executable, "-m", "labctl", "sim", str(proto), "--out", str(out), "--quiet"],
                            cwd=ROOT, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if after_ticks is None:
        # start-up proper: labctl's SIGINT handling is in place (installed before anything
        # imports numpy) and the command is building its run; Python's own start-up before that
        # is not labctl's to handle
        deadline = time.monotonic() + 300
        while not _maps(proc.pid, "_multiarray_umath") and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        time.sleep(startup_s)
    else:
        deadline = time.monotonic() + 300
        while _ticks(out) < after_ticks and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    assert proc.poll() is None
    proc.send_signal(signal.SIGINT)
    time.sleep(gap_s)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "Exception ignored" not in err, err
    assert err.count("\n") <= 1, err
    return proc.returncode, err, out


def test_double_sigint_during_start_up_exits_130_with_one_line(tmp_path):
    rc, err, out = _double_sigint(tmp_path, False, None, 0.002, startup_s=0.2)
    assert rc == 130 and err == "labctl: interrupted\n", (rc, err)


@pytest.mark.parametrize("gap_s", [0.002, 0.3])
def test_double_sigint_during_the_run_ends_dark_closed_and_replayable(tmp_path, gap_s):
    rc, err, out = _double_sigint(tmp_path, True, 5, gap_s)
    # 2 ms apart, Python may run the handler once for both (its signal flag is set twice
    # before the main thread looks); 300 ms apart, the run may have ended and the command
    # finished before the second: then the run ends "aborted" at the next tick (3)
    assert rc in (130, 3), (rc, err)
    if rc == 130:
        assert err == "labctl: interrupted\n", err
    with SessionReader(out) as r:
        assert r.opened_as == "closed" and r.state == "aborted", r.exit_message
        last = r.ticks(r.n_ticks - 1)
        assert bool(last["dark"][-1]) and not last["lit"][-1].any()
        assert r.verify(decode_frames=True).ok
    replay = subprocess.run([sys.executable, "-m", "labctl", "replay", str(out)], cwd=ROOT, env=ENV,
                            capture_output=True, text=True, timeout=600)
    assert replay.returncode == 0, replay.stdout[-2000:] + replay.stderr[-2000:]


def _python(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    """Run ``code`` as ``python -m`` does ``labctl`` (``-c`` and a script file exit through
    another path of CPython's, which never kills the process by the signal)."""
    (tmp_path / "probe.py").write_text(code)
    env = {**ENV, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"}
    return subprocess.run([sys.executable, "-m", "probe"], cwd=tmp_path, env=env, capture_output=True, text=True,
                          timeout=120)


HANDLED_INSIDE_A_STRING_EXEC = """
import sys
from labctl import _interrupt
try:
    exec("raise KeyboardInterrupt")  # as a Ctrl-C inside dataclasses' generated methods
except KeyboardInterrupt:
    %s
sys.exit(130)
"""


def test_a_handled_interrupt_that_passed_a_string_exec_still_exits_with_its_code(tmp_path):
    # CPython marks that KeyboardInterrupt unhandled and kills the process by SIGINT at exit
    assert _python(HANDLED_INSIDE_A_STRING_EXEC % "pass", tmp_path).returncode == -signal.SIGINT
    done = _python(HANDLED_INSIDE_A_STRING_EXEC % "_interrupt.forget_unhandled_interrupt()", tmp_path)
    assert done.returncode == 130 and done.stderr == "", done.stderr


def test_an_interrupt_dropped_inside_a_finaliser_is_raised_again_in_the_main_thread(tmp_path):
    code = """
import signal, sys
from labctl import _interrupt
_interrupt.install()
class Finalised:
    def __del__(self):
        signal.raise_signal(signal.SIGINT)  # the Ctrl-C lands inside __del__
try:
    Finalised()
    import time
    time.sleep(60)
except KeyboardInterrupt:
    print("interrupted")
    sys.exit(0)
print("the interrupt was lost")
sys.exit(1)
"""
    done = _python(code, tmp_path)
    assert done.returncode == 0 and done.stdout == "interrupted\n" and done.stderr == "", (done.stdout, done.stderr)


def test_a_second_sigint_while_the_first_travels_up_is_dropped(tmp_path):
    code = """
import signal, sys
from labctl import _interrupt
_interrupt.install()
try:
    signal.raise_signal(signal.SIGINT)
except KeyboardInterrupt:
    signal.raise_signal(signal.SIGINT)  # a second Ctrl-C inside the first one's handling
    print("handled once")
"""
    done = _python(code, tmp_path)
    assert done.returncode == 0 and done.stdout == "handled once\n", (done.stdout, done.stderr)


def test_an_interrupt_wrapped_by_another_error_ends_the_command_as_interrupted(monkeypatch, capsys):
    import labctl.cli as cli

    def build_parser():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:  # as type.__new__ wraps an error in __set_name__
            raise RuntimeError("Error calling __set_name__") from exc

    monkeypatch.setattr(cli, "build_parser", build_parser)
    assert cli.main(["sim", "--dry-run"]) == 130
    assert capsys.readouterr().err == "labctl: interrupted\n"

    def failing_parser():
        raise RuntimeError("a real failure")

    monkeypatch.setattr(cli, "build_parser", failing_parser)
    with pytest.raises(RuntimeError, match="a real failure"):
        cli.main(["sim", "--dry-run"])
