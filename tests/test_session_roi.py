"""The loop's session with region-of-interest frames: what is stored, that replay still
reproduces every decision (also when a region falls back to a full frame), the expected size,
and the refusal of a run the disk cannot hold."""

import json
import resource
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import labctl.session as session_mod
from labctl.cli import main
from labctl.recording.reader import SessionReader

ROOT = Path(__file__).resolve().parents[1]
SHORT = """
protocol: short-roi
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 0.5}
  - {ramp_to: 1.5, rate: 1.0}
  - {hold: 1.5}
"""  # no snap: the tracker follows the strip throughout (a snap re-acquires it: a full frame)


def _sim(tmp_path, name, *extra):
    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    out = tmp_path / f"{name}.h5"
    assert main(["sim", str(proto), "--out", str(out), "--quiet", *extra]) == 0
    return out


def _replay(out, capsys) -> dict:
    capsys.readouterr()
    assert main(["replay", str(out), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_default_session_stores_regions_of_interest_and_replays_every_decision(tmp_path, capsys):
    out = _sim(tmp_path, "roi")
    with SessionReader(out) as r:
        for stream in ("visible", "thermal"):
            info = r.streams[stream]
            assert info.roi_block_px > 0
            n = r.n_frames(stream)
            rois = [r.frame_roi(stream, i) for i in range(n)]
            assert rois[0] is None  # the first frame is a keyframe
            assert sum(x is not None for x in rois) >= n - 2  # the rest hold the strip's blocks only
            kept = np.mean([x.mean() for x in rois if x is not None])
            assert 0.0 < kept < (0.15 if stream == "visible" else 0.5)
            assert r.frame(stream, n - 1).image.shape == tuple(info.shape)  # rebuilt full size
        pipe = json.loads(r.snapshot("pipeline").data)
        assert (pipe["stations"]["unit"] == "L"
                and len(pipe["stations"]["s"]) == pipe["perception"]["tracking"]["n_stations"])
        assert pipe["stations"]["s"][0] == -0.5 and pipe["stations"]["s"][-1] == 0.5
    from labctl.cli.info import session_info

    info = session_info(out)
    assert info["format_version"] == "2.0" and info["streams"]["visible"]["region_of_interest"]
    assert info["streams"]["visible"]["keyframes"] == 1 and info["streams"]["mask"] == {
        **info["streams"]["mask"], "frames": info["ticks"]}
    report = _replay(out, capsys)
    assert report["decisions_match"] and report["mismatched_ticks"] == 0
    # T and kbar are recorded as float32: the replayed float64 values equal them to its rounding
    # (half an ulp: 4e-6 C at 64 C, 1e-7/L at 2/L)
    assert report["max_temp_difference_c"] <= 4e-6 and report["max_kbar_difference_per_L"] <= 2e-7


def test_a_region_that_misses_what_perception_reads_falls_back_to_the_full_frame(tmp_path, capsys, monkeypatch):
    # regions without the band's edges (visible: the centreline's blocks only) and without the
    # thermal sampler's flanks: the check sees a different track or sample and the full frame
    # is stored instead; replay must still match exactly
    monkeypatch.setattr(session_mod, "roi_reach_px", lambda perception: (0.0, 0.0))
    monkeypatch.setattr(session_mod.FrameRegions, "_visible_radius_px", lambda self, trk: 0.0)
    made = []
    real = session_mod.FrameRegions.__init__

    def spy(self, *a, **k):
        real(self, *a, **k)
        made.append(self)

    monkeypatch.setattr(session_mod.FrameRegions, "__init__", spy)
    out = _sim(tmp_path, "fallback")
    assert made and made[0].fallbacks["visible"] > 0 and made[0].fallbacks["thermal"] > 0, made[0].fallbacks
    with SessionReader(out) as r:
        full = sum(r.frame_roi("visible", i) is None for i in range(r.n_frames("visible")))
        assert full >= made[0].fallbacks["visible"]
    report = _replay(out, capsys)
    assert report["decisions_match"] and report["max_temp_difference_c"] <= 4e-6


def test_full_frames_on_request(tmp_path, capsys):
    out = _sim(tmp_path, "full", "--full-frames")
    with SessionReader(out) as r:
        assert r.streams["visible"].roi_block_px == 0 and r.streams["thermal"].roi_block_px == 0
    assert _replay(out, capsys)["decisions_match"]


def test_the_expected_size_is_close_to_what_a_run_writes(tmp_path):
    from labctl.cli import _session_space
    from labctl.perception import PerceptionConfig
    from labctl.protocol import load_protocol
    from sim.devices import ideal_calibration
    from sim.scene import default_scene

    proto = tmp_path / "long.yaml"
    proto.write_text(SHORT.replace("{hold: 1.5}", "{hold: 24.0}"))  # 27.5 s: 3 keyframes
    out = tmp_path / "long.h5"
    assert main(["sim", str(proto), "--out", str(out), "--quiet"]) == 0
    scene = default_scene()
    cfg = PerceptionConfig()
    est = _session_space.expected_session_bytes(load_protocol(proto), ideal_calibration(scene), scene.geometry,
                                   n_stations=cfg.n_stations, n_modes=cfg.shape.basis_size)
    # the estimate plans disk space: within 25 % of the file (the reserve a run keeps is 25 %)
    assert est["total"] == pytest.approx(out.stat().st_size, rel=0.25)


def _limited(limit_bytes: int):
    def pre():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, resource.RLIM_INFINITY))
    return pre


def test_a_run_the_disk_cannot_hold_is_refused_before_it_starts(tmp_path):
    proto = tmp_path / "short.yaml"
    proto.write_text(SHORT)
    out = tmp_path / "refused.h5"
    cmd = [sys.executable, "-m", "labctl", "sim", str(proto), "--out", str(out), "--quiet"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, preexec_fn=_limited(9_000_000), timeout=300)
    assert res.returncode == 2, res.stderr
    err = res.stderr.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "needs" in err[0] and "may be written there" in err[0]
    assert "file-size limit" in err[0] and not out.exists()
    dry = subprocess.run(cmd + ["--dry-run"], capture_output=True, text=True, cwd=ROOT,
                         preexec_fn=_limited(9_000_000), timeout=300)
    assert "session: expected size ~" in dry.stdout and "would be refused" in dry.stdout


def test_replay_uses_the_recorded_scene_and_calibration_not_the_current_defaults(tmp_path, capsys, monkeypatch):
    out = _sim(tmp_path, "recorded")
    with SessionReader(out) as r:
        scene = json.loads(r.snapshot("scene_used").data)["scene"]
        cal = json.loads(r.snapshot("used_calibration").data)
    # the built-in default scene, every value written out
    assert scene["name"] == "lab-default" and scene["geometry"]["eps"] == 0.012 and scene["bc"] == "clamped"
    assert scene["visible"]["fps"] == 50.0 and "homography_mm_to_px" in cal["visible"]
    # were replay to rebuild the default scene from the code, a changed default would change
    # the calibration and every decision; it uses the recorded one
    import sim.scene

    changed = sim.scene.scene_from_mapping({"strip": {"eps": 0.02}})
    monkeypatch.setattr(sim.scene, "default_scene", lambda: changed)
    report = _replay(out, capsys)
    assert report["decisions_match"] and report["mismatched_ticks"] == 0
