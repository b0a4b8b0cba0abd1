"""labctl report: figures hold the session's data, the movie its frames, the summary its facts;
crashed and truncated sessions are reported from what is intact; bad input is one line, exit 2.

Sessions are synthetic (tests/report_sessions.py: a hysteresis loop with snaps at +-2.36/L,
written through the loop's own SessionRecorder), small (41 stations, 160 x 120 frames).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from labctl.cli import main
from labctl.report import load_session, render_report
from labctl.report import data as D
from labctl.report import movie as M
from tests.report_sessions import ALPHA_C, make_hysteresis_session

REPO = Path(__file__).resolve().parents[1]


def read_csv(path: str | Path) -> dict[str, np.ndarray]:
    """A CSV written by :func:`labctl.report.figures.write_csv` as {header: array} (numbers as float, else str)."""
    lines = Path(path).read_text().splitlines()
    names = lines[0].split(",")
    rows = [ln.split(",") for ln in lines[1:]]
    out = {}
    for j, name in enumerate(names):
        col = [r[j] for r in rows]
        try:
            out[name] = np.array([float(x) for x in col])
        except ValueError:
            out[name] = np.array(col)
    return out


PNGS = ("hysteresis", "kymograph_temp_c", "kymograph_kbar_per_L", "kymograph_target_kbar_per_L",
        "kymograph_error_per_L", "kymograph_lit", "modes", "timing", "latency", "lit_fraction", "safety")


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("report") / "session.h5"
    return make_hysteresis_session(path)


@pytest.fixture(scope="module")
def report(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("report_out")
    return render_report(session.path, out, progress=False)


def test_synthetic_session_is_what_the_tests_assume(session):
    # two snaps, at the shallow threshold to within one ramp step (rate 1/L/s x 0.111 s)
    assert [d for _k, d, _a in session.events] == ["down", "up"]
    for _k, d, a in session.events:
        assert abs(abs(a) - ALPHA_C) <= 0.111 + 1e-9 and (a > 0) == (d == "down")


def test_every_figure_is_a_png_with_its_data(report):
    out = report.out_dir
    for stem in PNGS:
        png = out / f"{stem}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", stem
        img = cv2.imread(str(png))
        assert img.shape[0] >= 400 and img.shape[1] >= 800, (stem, img.shape)
        data = [out / f"{stem}.csv", out / f"{stem}.npz"]
        assert any(p.exists() for p in data), stem
    assert {p.name for p in report.files} >= {f"{s}.png" for s in PNGS} | {"summary.json", "summary.txt",
                                                                         "movie.mp4", "movie.csv"}
    assert report.warnings == []


def test_hysteresis_data_holds_the_snaps_at_the_event_ticks(session, report):
    snaps = read_csv(report.out_dir / "hysteresis_snaps.csv")
    assert snaps["tick"].astype(int).tolist() == [k for k, _d, _a in session.events]
    assert snaps["direction"].tolist() == [d for _k, d, _a in session.events]
    np.testing.assert_allclose(snaps["alpha_per_L"], [a for _k, _d, a in session.events], rtol=1e-9)
    np.testing.assert_allclose(snaps["t_s"], session.t_s[snaps["tick"].astype(int)], rtol=1e-9)
    # the measured amplitude just before each snap (the synthetic tick before measures it)
    np.testing.assert_allclose(snaps["alpha_measured_per_L"],
                               session.alpha_measured[snaps["tick"].astype(int) - 1], rtol=1e-9)
    # a snap down goes from the up arch to the down arch, and back
    assert snaps["h_before_L"][0] > 0 > snaps["h_after_L"][0]
    assert snaps["h_before_L"][1] < 0 < snaps["h_after_L"][1]
    per_tick = read_csv(report.out_dir / "hysteresis.csv")
    assert per_tick["tick"].size == session.n_ticks
    np.testing.assert_allclose(per_tick["alpha_per_L"], session.alpha, rtol=1e-9)
    np.testing.assert_array_equal(np.isnan(per_tick["centre_height_L"]), np.isnan(session.h))
    fin = ~np.isnan(session.h)
    np.testing.assert_allclose(per_tick["centre_height_L"][fin], session.h[fin], rtol=1e-8)


def test_kymographs_have_every_tick_and_station_and_nan_where_invalid(session, report):
    out = report.out_dir
    shape = (session.n_ticks, session.n_stations)
    temp = np.load(out / "kymograph_temp_c.npz")
    assert temp["temp_c"].shape == shape
    np.testing.assert_array_equal(np.isnan(temp["temp_c"]), ~session.temp_valid)
    np.testing.assert_allclose(temp["t_s"], session.t_s)
    np.testing.assert_allclose(temp["s_L"], np.linspace(-0.5, 0.5, session.n_stations))
    kbar = np.load(out / "kymograph_kbar_per_L.npz")["kbar_per_L"]
    np.testing.assert_array_equal(np.isnan(kbar), ~session.kbar_valid)
    target = np.load(out / "kymograph_target_kbar_per_L.npz")["target_kbar_per_L"]
    assert target.shape == shape and np.isfinite(target).all()
    err = np.load(out / "kymograph_error_per_L.npz")["error_per_L"]
    np.testing.assert_array_equal(np.isnan(err), ~(session.kbar_valid & session.track_valid))
    ok = ~np.isnan(err)
    np.testing.assert_allclose(err[ok], (kbar - target)[ok], atol=1e-6)
    lit = np.load(out / "kymograph_lit.npz")
    assert lit["lit"].dtype == bool
    np.testing.assert_array_equal(lit["lit"], session.lit)


def test_timing_latency_safety_and_lit_data(session, report):
    out = report.out_dir
    timing = read_csv(out / "timing.csv")
    np.testing.assert_allclose(timing["compute_ms"], session.compute_ms, rtol=1e-5)
    np.testing.assert_array_equal(timing["late"].astype(bool), session.late)
    lat = read_csv(out / "latency.csv")
    # the synthetic visible frames are 10-40 ms old, thermal 0-111 ms (on the loop clock)
    assert 10.0 - 1e-6 <= lat["visible_age_ms"].min() and lat["visible_age_ms"].max() <= 40.0 + 1e-6
    assert 0.0 <= lat["thermal_age_ms"].min() and lat["thermal_age_ms"].max() <= 111.0 + 1e-6
    assert (lat["latency_ms"] > lat["compute_ms"]).all()
    safety = read_csv(out / "safety.csv")
    np.testing.assert_array_equal(safety["safety_bits"].astype(int), session.safety_bits)
    assert int(safety["tracking-lost"].sum()) == 5 and int(safety["thermal-stale"].sum()) == 3
    lit = read_csv(out / "lit_fraction.csv")
    np.testing.assert_allclose(lit["lit_fraction"], session.lit.mean(axis=1))


def test_summary_json_matches_the_session(session, report):
    s = json.loads((report.out_dir / "summary.json").read_text())
    assert s == report.summary
    assert s["ticks"] == session.n_ticks and s["exit_status"] == "completed" and not s["crashed"]
    assert s["exit_message"] == "programme finished"
    assert s["duration_s"] == pytest.approx(session.t_s[-1])
    assert [(x["tick"], x["direction"]) for x in s["snaps"]] == [(k, d) for k, d, _a in session.events]
    assert s["late_ticks"] == 2
    assert s["safety_ticks"] == {"tracking-lost": 5, "thermal-stale": 3}
    assert s["safety"]["reasons"]["tracking-lost"]["episodes"] == 1
    assert s["safety"]["dark_ticks"] == 8
    comp = session.compute_ms
    assert s["tick_compute_ms"]["median"] == pytest.approx(np.median(comp), rel=1e-5)
    assert s["tick_compute_ms"]["p99"] == pytest.approx(np.percentile(comp, 99), rel=1e-5)
    te = s["tracking_error"]
    assert te["holds_from"] == "protocol" and te["samples"] == session.hold_count
    assert te["rms_per_L"] == pytest.approx(math.sqrt(session.hold_err_sq_sum / session.hold_count), rel=1e-9)
    assert s["frames"]["visible"]["stored"] == session.n_ticks
    assert s["frames"]["thermal"]["stored"] == session.n_ticks - 3  # three frozen (repeated) thermal frames
    assert s["thermal_stale_ticks"] == 3
    assert s["visible_frames_skipped"] == 2 * (session.n_ticks - 1)  # the camera runs 3x the loop rate
    text = (report.out_dir / "summary.txt").read_text()
    assert "exit status: completed" in text and "snaps: 2" in text


def test_movie_has_one_frame_per_tick_at_the_frame_size(session, report):
    import av

    assert report.movie.kind == "mp4" and report.movie.n_frames == session.n_ticks
    with av.open(str(report.out_dir / "movie.mp4")) as c:
        frames = [f for f in c.decode(video=0)]
    # the visible frame (160 x 120) and the thermal frame (160 x 120) beside it
    assert {(f.width, f.height) for f in frames} == {(320, 120)}
    assert len(frames) == session.n_ticks
    index = read_csv(report.out_dir / "movie.csv")
    np.testing.assert_array_equal(index["tick"], np.arange(session.n_ticks))


def test_movie_max_frames_shows_every_kth_tick(session, tmp_path):
    data = load_session(session.path)
    res = M.render_movie(data, tmp_path, max_frames=20)
    stride = math.ceil(session.n_ticks / 20)
    assert res.stride == stride and res.n_frames == len(range(0, session.n_ticks, stride)) <= 20
    assert M.count_video_frames(res.path) == res.n_frames
    np.testing.assert_array_equal(read_csv(tmp_path / "movie.csv")["tick"], np.arange(0, session.n_ticks, stride))


def test_overlay_draws_the_lit_stations_along_the_centreline_and_the_invalid_ones():
    n = 21
    s = np.linspace(-0.5, 0.5, n)
    xy = np.stack([20 + (s + 0.5) * 120, np.full(n, 60.0)], axis=1)
    lit = np.abs(s) < 0.2
    valid = np.ones(n, bool)
    valid[-1] = False
    img = np.full((120, 160), 50, np.uint8)
    out = M.draw_overlay(img, xy_px=xy, valid=valid, lit=lit, width_px=4.0, scale=1.0, size_wh=(160, 120),
                         mask=None, text=[])
    b, g, r = (out[..., i].astype(int) for i in range(3))
    above = 57  # 3 px off the centreline, inside the lit band (half width 3 px)
    centre_x = int(round(xy[n // 2, 0]))
    assert r[above, centre_x] > g[above, centre_x] > b[above, centre_x] + 40  # orange
    far_x = int(round(xy[2, 0]))  # an unlit station: untouched grey off the line
    assert r[above, far_x] == g[above, far_x] == b[above, far_x] == 50
    assert g[60, far_x] > r[60, far_x] + 60  # the green centreline
    end = (int(round(xy[-1, 1])), int(round(xy[-1, 0])))
    assert r[end] > 150 and g[end] < 100  # the invalid end station is a red dot


def test_movie_falls_back_to_png_frames_without_an_encoder(session, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "av", None)  # PyAV not installed
    data = load_session(session.path)
    res = M.render_movie(data, tmp_path, max_frames=10)
    assert res.kind == "png-sequence" and "no H.264 encoder" in res.warning and "'.[report]'" in res.warning
    files = sorted(res.path.glob("frame_*.png"))
    assert len(files) == res.n_frames == len(range(0, session.n_ticks, math.ceil(session.n_ticks / 10)))
    assert cv2.imread(str(files[0])).shape == (120, 320, 3)
    assert not (tmp_path / "movie.mp4").exists()


def test_crashed_session_is_reported_from_its_intact_ticks(tmp_path, capsys):
    path = tmp_path / "crashed.h5"
    code = ("import sys; sys.path.insert(0, sys.argv[1]); from tests.report_sessions import make_hysteresis_session; "
            "make_hysteresis_session(sys.argv[2], kill_after_ticks=60)")
    res = subprocess.run([sys.executable, "-c", code, str(REPO), str(path)], capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == -9, res.stderr
    out = tmp_path / "out"
    assert main(["report", str(path), "--out", str(out), "--max-frames", "10"]) == 0
    err = capsys.readouterr().err
    assert "warning: the session has no exit status" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["crashed"] and s["exit_status"] is None and s["state"] == "incomplete"
    assert 59 <= s["ticks"] <= 60  # SIGKILL loses at most the last tick
    assert any("no exit status" in w for w in s["warnings"])
    snaps = read_csv(out / "hysteresis_snaps.csv")
    assert snaps["tick"].astype(int).tolist() == [32]  # the snap down happened before the crash
    assert np.load(out / "kymograph_temp_c.npz")["temp_c"].shape == (s["ticks"], 41)
    assert M.count_video_frames(out / "movie.mp4") == 10


def test_truncated_session_reports_what_is_intact_or_fails_in_one_line(session, report, tmp_path, capsys):
    size = session.path.stat().st_size
    for frac in (0.97, 0.5):
        cut = tmp_path / f"cut{frac}.h5"
        with open(session.path, "rb") as src, open(cut, "wb") as dst:
            dst.write(src.read(int(size * frac)))
        rc = main(["report", str(cut), "--out", str(tmp_path / f"out{frac}"), "--no-movie"])
        err = capsys.readouterr().err
        if rc == 0:
            assert "truncated" in err
            out = tmp_path / f"out{frac}"
            s = json.loads((out / "summary.json").read_text())
            n = s["ticks"]
            assert 0 < n <= session.n_ticks and any("truncated" in w for w in s["warnings"])
            # what is reported is the original's first n ticks, exactly
            cut_rows = (out / "hysteresis.csv").read_text().splitlines()
            full_rows = (report.out_dir / "hysteresis.csv").read_text().splitlines()
            assert len(cut_rows) == n + 1 and cut_rows == full_rows[:n + 1]
            assert np.load(out / "kymograph_temp_c.npz")["temp_c"].shape == (n, session.n_stations)
            assert [x["tick"] for x in s["snaps"]] == [k for k, _d, _a in session.events if k < n]
        else:
            assert rc == 2 and err.count("\n") == 1 and str(cut) in err, err


@pytest.mark.parametrize("kind", ["missing", "not-hdf5", "not-a-session", "empty"])
def test_bad_input_is_one_line_exit_2(kind, tmp_path, capsys):
    path = tmp_path / "bad.h5"
    if kind == "not-hdf5":
        path.write_bytes(b"this is not an HDF5 file\n" * 10)
    elif kind == "not-a-session":
        import h5py

        with h5py.File(path, "w") as f:
            f["x"] = np.arange(3)
    elif kind == "empty":
        path.write_bytes(b"")
    assert main(["report", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("labctl: error:") and str(path) in err, err


def test_bad_arguments_are_one_line_exit_2(session, tmp_path, capsys):
    assert main(["report", str(session.path), "--out", str(tmp_path), "--max-frames", "0"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--max-frames" in err
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["report", str(session.path), "--out", str(blocker)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_without_a_protocol_snapshot_holds_are_constant_programme_ticks(tmp_path):
    truth = make_hysteresis_session(tmp_path / "noproto.h5", frames=False, protocol_snapshot=False)
    data = load_session(truth.path)
    assert data.protocol is None and any("no protocol snapshot" in w for w in data.warnings)
    hold, how = D.hold_ticks(data)
    assert how == "constant-programme"
    a = truth.alpha
    np.testing.assert_array_equal(hold[1:], a[1:] == a[:-1])
    rep = render_report(truth.path, tmp_path / "out", figures=False, progress=False)
    assert rep.movie is None and any("no visible frames" in w for w in rep.warnings)
    te = rep.summary["tracking_error"]
    assert te["holds_from"] == "constant-programme" and te["hold_ticks"] == int(hold.sum())


def test_frame_ages_only_where_the_clocks_agree(session):
    data = load_session(session.path)
    age, ref = D.frame_age_s(data, "visible")
    assert ref == "t_loop_s" and 0.010 - 1e-9 <= age.min() and age.max() <= 0.040 + 1e-9
    shifted = dataclasses.replace(data, ticks={**data.ticks,
                                               "visible_t_device_s": data["visible_t_device_s"] + 1e5})
    age, why = D.frame_age_s(shifted, "visible")
    assert age is None and "not comparable" in why


def test_progress_is_plain_lines_when_not_a_terminal_and_a_copy_reports_the_same(session, report, tmp_path):
    # the report is a function of the file: the same data files from a copy elsewhere
    copy = tmp_path / "copy.h5"
    shutil.copy(session.path, copy)
    stream = io.StringIO()
    rep = render_report(copy, tmp_path / "out", movie=False, stream=stream, tty=False)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "report: figures: 0/7" and lines[-1].startswith("report: figures: 7/7 done")
    assert "\r" not in stream.getvalue()
    for name in ("hysteresis.csv", "timing.csv", "safety.csv", "latency.csv", "modes.csv"):
        assert (tmp_path / "out" / name).read_text() == (report.out_dir / name).read_text()
    a = {k: v for k, v in rep.summary.items() if k != "session"}
    b = {k: v for k, v in report.summary.items() if k != "session"}
    assert a == b


def test_missing_matplotlib_is_one_line_naming_the_extra(session, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    assert main(["report", str(session.path), "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "labctl[report]" in err and "matplotlib" in err


def test_movie_layout_scales_down_and_pads_to_even():
    for visible_hw, max_w, scale, size_wh in (((1080, 1920), 1280, 2 / 3, (1280, 720)),
                                             ((121, 161), 1280, 1.0, (162, 122)),
                                             ((120, 160), 0, 1.0, (160, 120))):
        lay = M.movie_layout(visible_hw, max_w)
        assert (lay.scale, lay.size_wh) == (scale, size_wh)
    # with a 640 x 480 thermal frame beside a 1080p one: 1920 + 1440 px scaled to 1280 wide
    lay = M.movie_layout((1080, 1920), 1280, (480, 640))
    assert lay.size_wh == (1280, 412) and lay.visible_wh == (731, 411) and lay.thermal_wh == (549, 411)


def test_progress_bar_on_a_terminal_counts_to_the_total():
    from labctl.progress import Progress

    stream = io.StringIO()
    with Progress(3, "movie", stream=stream, tty=True, unit="frame") as bar:
        for _ in range(3):
            bar.update(1)
    text = stream.getvalue()
    assert "movie" in text and "3/3" in text and "\r" in text  # tqdm redraws in place
    silent = io.StringIO()
    with Progress(3, "movie", stream=silent, enabled=False) as bar:
        bar.update(3)
    assert silent.getvalue() == "" and bar.n == 3


def test_display_grid_keeps_one_tick_episodes_and_blanks_gaps():
    from labctl.report.figures import column_any, time_columns

    t = np.arange(5000) * 0.111
    t[3000:] += 20.0  # a 20 s gap without ticks (a stalled loop)
    idx, centres, t0, t1 = time_columns(t, max_columns=1500)
    assert idx.size == 1500 and t0 < t[0] and t1 > t[-1]
    p = 0.111  # a column more than 1.5 periods from its nearest tick is a gap, the others show that tick
    gap = (centres > t[2999] + 1.5 * p) & (centres < t[3000] - 0.5 * p)
    assert gap.sum() > 40 and (idx[gap] == -1).all() and (idx[~gap] >= 0).all()
    ok = idx >= 0
    assert (np.abs(t[idx[ok]] - centres[ok]) <= 0.5 * p + 1e-9).all()
    active = np.zeros((1, t.size), bool)
    active[0, [17, 2500, 4999]] = True  # one-tick episodes: most would fall between columns
    shown = column_any(active, t, idx, t0, t1)[0]
    for k in (17, 2500, 4999):
        col = int((t[k] - t0) / (t1 - t0) * idx.size)
        assert shown[col], k
    assert shown.sum() <= 6


# -- a real simulated session (labctl sim on a small scene) ------------------------------------
SIM_SCENE = """\
version: 1
kind: scene
name: report-test
optics:
  visible: {width_px: 480, height_px: 270, px_per_mm: 10.0}
  projector: {px_per_mm: 12.0}
"""
SIM_PROTOCOL = """\
protocol: report-test
bc: clamped
eps: 0.012
profiles:
  - {name: rect, width: 0.7}
program:
  - {hold: 0.5}
  - {ramp_to: 3.5, rate: 1.0, until: snap-down}
  - {hold: 1.5}
limits: {max_temp_c: 85, max_on_time_s: 900}
control: {controller: bang-bang, hysteresis_k: 0.2}
recording: {frames: true}
"""


@pytest.fixture(scope="module")
def sim_session(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    (d / "scene.yaml").write_text(SIM_SCENE)
    (d / "protocol.yaml").write_text(SIM_PROTOCOL)
    res = subprocess.run([sys.executable, "-m", "labctl", "sim", str(d / "protocol.yaml"), "--scene",
                          str(d / "scene.yaml"), "--out", str(d / "run.h5"), "--summary-json", str(d / "run.json"),
                          "--quiet"], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return d / "run.h5", json.loads((d / "run.json").read_text())


def test_report_of_a_simulated_session_agrees_with_the_loop(sim_session, tmp_path, capsys):
    from labctl.recording import SessionReader

    path, loop = sim_session
    out = tmp_path / "out"
    assert main(["report", str(path), "--out", str(out), "--max-frames", "20"]) == 0
    assert capsys.readouterr().err.count("warning") == 0
    s = json.loads((out / "summary.json").read_text())
    assert (s["ticks"], s["exit_status"], s["exit_message"]) == (loop["ticks"], loop["exit_status"], loop["message"])
    assert s["duration_s"] == pytest.approx(loop["duration_s"], abs=1e-6)
    assert s["late_ticks"] == loop["late_ticks"] and s["safety_ticks"] == loop["safety_ticks"]
    # compute times are stored as float32: equal to the loop's to its rounding (4 decimals)
    for k in ("median", "p99"):
        assert s["tick_compute_ms"][k] == pytest.approx(loop["tick_compute_ms"][k], abs=2e-4)
    assert s["tracking_error"]["holds_from"] == "protocol"
    assert s["tracking_error"]["rms_per_L"] == pytest.approx(loop["tracking_error_kbar_rms"], rel=1e-4)
    assert len(loop["snaps"]) >= 1
    assert [x["direction"] for x in s["snaps"]] == [x["direction"] for x in loop["snaps"]]
    for ours, theirs in zip(s["snaps"], loop["snaps"]):
        assert ours["t_s"] == pytest.approx(theirs["t_s"], abs=1e-4)
        assert ours["alpha_per_L"] == pytest.approx(theirs["alpha"], abs=1e-6)
        if theirs["alpha_measured"] is not None:
            assert ours["alpha_measured_per_L"] == pytest.approx(theirs["alpha_measured"], abs=1e-5)
    with SessionReader(path) as r:
        events = r.tick_field("events")
        n_st = r.fields["temp_c"].shape[0]
        vis_hw = r.streams["visible"].shape
    snaps = read_csv(out / "hysteresis_snaps.csv")
    assert snaps["tick"].astype(int).tolist() == np.flatnonzero(events).tolist()
    assert np.load(out / "kymograph_temp_c.npz")["temp_c"].shape == (s["ticks"], n_st)
    with SessionReader(path) as r:
        th_hw = r.streams["thermal"].shape
    lay = M.movie_layout(vis_hw, 1280, th_hw)
    cap = cv2.VideoCapture(str(out / "movie.mp4"))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    assert size == lay.size_wh and size[0] <= 1280
    assert lay.visible_wh[1] == lay.thermal_wh[1] == size[1]
    assert M.count_video_frames(out / "movie.mp4") == len(range(0, s["ticks"], math.ceil(s["ticks"] / 20)))
    # the theory lines are for the scene that ran, read from the session's scene_used record
    assert load_session(path).arch["from"] == "the session's scene"


def test_the_arch_is_the_recorded_scenes_else_the_strips_else_the_protocols():
    """The theory lines are for the arch that ran: a simulated session's scene_used record
    (every value of its scene, as labctl sim writes it), else the pipeline record's strip
    eps with the scene file's bc, else the protocol's eps and bc; damaged records are passed
    over."""
    import dataclasses
    import json
    from types import SimpleNamespace

    from labctl.cli._snapshots import scene_snapshot
    from labctl.recording import SessionReader
    from sim.scene import default_scene

    class Reader:
        def __init__(self, **records):
            self.records = records
            self.snapshot_names = list(records)

        def snapshot(self, name):
            return SimpleNamespace(text=self.records[name])

        snapshot_mapping = SessionReader.snapshot_mapping  # the real reading of a record

    protocol = SimpleNamespace(eps=0.012, bc="clamped")
    base = default_scene()
    pinned = dataclasses.replace(base, geometry=dataclasses.replace(base.geometry, eps=0.02),
                                 bc=type(base.bc)("pinned"))
    used = scene_snapshot(pinned).decode()
    assert D._arch_from_snapshots(Reader(scene_used=used), protocol) == {"eps": 0.02, "bc": "pinned",
                                                                         "from": "the session's scene"}
    # sessions without scene_used: the strip the pipeline ran on, bc from the scene file
    pipeline = json.dumps({"geometry": {"eps": 0.03, "length_mm": 40.0}})
    assert D._arch_from_snapshots(Reader(pipeline=pipeline, scene="strip: {bc: mixed}\n"), protocol) == {
        "eps": 0.03, "bc": "mixed", "from": "the session's strip and scene file"}
    assert D._arch_from_snapshots(Reader(pipeline=pipeline, scene="strip: {eps: 0.03}\n"), protocol) == {
        "eps": 0.03, "bc": "clamped", "from": "the session's strip, the protocol's bc"}
    # damaged records are passed over
    from_protocol = {"eps": 0.012, "bc": "clamped", "from": "the protocol"}
    for damaged in ("{not json", json.dumps({"scene": {"geometry": {"eps": "x"}, "bc": "pinned"}}),
                    json.dumps({"scene": {"geometry": {"eps": 0.02}, "bc": "hinged"}})):
        assert D._arch_from_snapshots(Reader(scene_used=damaged), protocol) == from_protocol
    assert D._arch_from_snapshots(Reader(pipeline=json.dumps({"geometry": {"eps": 0.7}})), protocol) == from_protocol
    assert D._arch_from_snapshots(Reader(), None) is None
