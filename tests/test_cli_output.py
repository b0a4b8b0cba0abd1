"""Where command output goes: what a user asked for on stdout, notes and warnings through
logging on stderr (labctl/cli/__init__.py), for the replay verdict (the sweep's plan and progress:
tests/test_sweep.py)."""

from __future__ import annotations

from labctl.cli import configure_logging
from labctl.cli import replay as R


def _report(match: bool, notes: list[str]) -> dict:
    rep = {"ticks": 12, "decisions_match": match, "notes": notes, "mismatched_ticks": 0 if match else 3,
           "max_temp_difference_c": 0.0, "max_kbar_difference_per_L": 0.0}
    if not match:
        rep.update(first_mismatch={"tick": 4, "t_s": 0.444, "stations_differing": 2, "mask_pixels_differing": 9},
                   where_s=[-0.1, 0.1], when_s=[0.4, 0.7], stations_differing_total=5,
                   mask_pixels_differing_total=20)
    return rep


def test_replay_verdict_on_stdout_and_its_notes_as_warnings_on_stderr(capsys):
    configure_logging()
    R._print(_report(True, ["the session has no mask stream: the projector images are not compared"]))
    cap = capsys.readouterr()
    assert cap.out == "replayed 12 ticks: every decision matches the recording\n"
    assert cap.err == "labctl: warning: the session has no mask stream: the projector images are not compared\n"


def test_replay_mismatch_details_stay_on_stdout_and_quiet_keeps_warnings(capsys):
    configure_logging(quiet=True)
    R._print(_report(False, ["replay stopped early: boom"]))
    cap = capsys.readouterr()
    assert cap.out.startswith("replayed 12 ticks: 3 differ from the recording\n  first at tick 4")
    assert cap.err == "labctl: warning: replay stopped early: boom\n"
    configure_logging()


def test_replay_mismatch_of_mask_pixels_only_says_no_station_differs(capsys):
    configure_logging()
    rep = _report(False, [])
    rep["where_s"] = None  # only the projector's pixels differed
    R._print(rep)
    out = capsys.readouterr().out
    assert "  where: no station decision differs, when: t in [0.4, 0.7] s\n" in out and "None" not in out
