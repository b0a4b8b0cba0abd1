"""labctl.progress and labctl.status: one progress implementation for every command. A run
whose until: segments end it early ends at 100 %; the status has no stray comma and no nan
tick rate; not on a terminal it is plain lines."""

import io
import logging
from types import SimpleNamespace

import numpy as np

from labctl.cli import main
from labctl.progress import Progress, StepLog
from labctl.status import StatusLine


def _out(t_s: float, temp_c=(30.0, 41.5), thermal_fresh: bool = True) -> SimpleNamespace:
    """The TickOutput fields the status line reads."""
    temp = np.asarray(temp_c, float)
    return SimpleNamespace(t_s=t_s, compute_ms=5.0, temp_c=temp, temp_valid=np.isfinite(temp), safety_bits=0,
                           alpha_per_L=1.25, centre_height_L=0.07, thermal_fresh=thermal_fresh)


def _tick(t_wall_s: float) -> SimpleNamespace:
    return SimpleNamespace(t_wall_s=t_wall_s)


def _frames(stream: io.StringIO) -> list[str]:
    """What a terminal shows after each redraw (tqdm redraws in place with \\r)."""
    return [f for f in stream.getvalue().replace("\n", "\r").split("\r") if f.strip()]


def test_a_run_ended_early_by_until_ends_the_bar_at_100_percent():
    stream = io.StringIO()
    line = StatusLine(625.0, stream=stream, tty=True, refresh_s=0.0, label="central70", at_most=True)
    for k in range(4460):  # the programme's snaps end it at 494.9 s of the at most 625 s
        line(_out(round(k * 0.111, 3)), _tick(k * 0.05))
    assert "/625.0 s at most" in _frames(stream)[-1]
    line.close(finished=True)
    last = _frames(stream)[-1]
    assert "100%" in last and "494.9/494.9 s [" in last and "at most" not in last, last


def test_a_stopped_run_stays_where_it_stopped():
    stream = io.StringIO()
    line = StatusLine(625.0, stream=stream, tty=True, refresh_s=0.0, at_most=True)
    line(_out(0.0), _tick(0.0))
    line(_out(100.0), _tick(1.0))
    line.close(finished=False)
    last = _frames(stream)[-1]
    assert " 16%" in last and "100.0/625.0 s at most" in last, last


def test_the_status_has_no_stray_comma_and_no_nan_rate():
    stream = io.StringIO()
    line = StatusLine(10.0, stream=stream, tty=True, refresh_s=0.0)
    line(_out(0.0, temp_c=(np.nan, np.nan)), _tick(0.0))
    first = _frames(stream)[-1]
    assert "nan" not in first and "-- ticks/s" in first and "Tmax   -- C" in first, first
    for k in range(1, 11):
        line(_out(0.111 * k), _tick(0.1 * k))
    later = _frames(stream)[-1]
    assert " 10.0 ticks/s" in later and "Tmax  41.5 C" in later, later
    line.close()
    text = stream.getvalue()
    assert "] ," not in text and ", ," not in text and "nan" not in text
    # a frozen thermal frame (the camera's flat-field correction) is said as such
    assert "Tmax   -- C (no fresh thermal frame)" in line.text(_out(2.0, (np.nan, np.nan), thermal_fresh=False))
    # the status sits in tqdm's own brackets after the times: "[00:00<00:00, 10.0 ticks/s | ...]"
    assert "<00:00, " in _frames(stream)[-1]


def test_not_on_a_terminal_a_run_is_plain_lines_from_start_to_done():
    stream = io.StringIO()
    line = StatusLine(625.0, stream=stream, tty=False, refresh_s=0.0, log_every_s=0.0, label="central70",
                      at_most=True)
    for k in range(3):
        line(_out(100.0 * k), _tick(float(k)))
    line.close(finished=True)
    lines = stream.getvalue().splitlines()
    assert "\r" not in stream.getvalue()
    assert lines[0] == "central70: 0.0/625.0 s at most (0%)"
    assert lines[2].startswith("central70: 100.0/625.0 s at most (16%) |   1.0 ticks/s | compute  5.00 ms")
    assert lines[-1].startswith("central70: 200.0/200.0 s done in ")


def test_counted_steps_plain_and_silent():
    stream = io.StringIO()
    with Progress(7, "report: figures", stream=stream, tty=False, every_s=0.0, unit="figure") as bar:
        for name in ("hysteresis", "timing"):
            bar.update(1, name)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "report: figures: 0/7" and lines[1] == "report: figures: 1/7 | hysteresis"
    assert lines[-1].startswith("report: figures: 2/7 done in ")
    silent = io.StringIO()
    with Progress(3, "movie", stream=silent, enabled=False) as bar:
        bar.update(3)
    assert silent.getvalue() == "" and bar.n == 3


def test_step_log_is_info_records_with_the_elapsed_time(caplog):
    with caplog.at_level(logging.INFO, logger="calibration.test"):
        StepLog("calibration.test")("visible: 120 card dots detected")
    (rec,) = caplog.records
    assert rec.levelno == logging.INFO and rec.getMessage().endswith("s] visible: 120 card dots detected")
    assert rec.getMessage().startswith("[")


def test_calibrate_quiet_and_verbose_set_the_log_level(tmp_path, capsys):
    # a rig file naming no scene file: the error comes after logging is configured
    assert main(["calibrate", "drift", "--rig", str(tmp_path / "none.yaml"), "--out", str(tmp_path), "--quiet"]) == 2
    assert logging.getLogger("labctl").level == logging.WARNING
    assert main(["calibrate", "drift", "--rig", str(tmp_path / "none.yaml"), "--out", str(tmp_path), "-v"]) == 2
    assert logging.getLogger("labctl").level == logging.DEBUG
    assert main(["calibrate", "drift", "--rig", str(tmp_path / "none.yaml"), "--out", str(tmp_path)]) == 2
    assert logging.getLogger("calibration").level == logging.INFO
    logging.getLogger("labctl.cli.sim").warning("the scene's arch is what runs")
    logging.getLogger("labctl.cli.sim").info("compiled the kernels")
    err = capsys.readouterr().err
    assert "labctl: warning: the scene's arch is what runs\n" in err and "compiled the kernels\n" in err
