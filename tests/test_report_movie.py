"""The report's movie is a file browsers play: H.264 (yuv420p, even sizes) with its index
(the moov atom) before the data, one frame per tick shown, the thermal frame beside the
visible one.

The container is checked by reading the MP4's top-level boxes here (ISO/IEC 14496-12: each box
is a 32-bit big-endian size, a 4-byte type, and a 64-bit size after the type when the first is 1),
not through the library that wrote it.
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from labctl.recording import SessionReader
from labctl.report import load_session
from labctl.report import movie as M
from tests.report_sessions import make_hysteresis_session

av = pytest.importorskip("av")


def top_level_boxes(path: Path) -> list[tuple[str, int]]:
    """[(type, size)] of the MP4's top-level boxes, in file order."""
    out = []
    size_total = path.stat().st_size
    with open(path, "rb") as f:
        pos = 0
        while pos < size_total:
            f.seek(pos)
            head = f.read(8)
            size, kind = struct.unpack(">I4s", head)
            if size == 1:
                size = struct.unpack(">Q", f.read(8))[0]
            elif size == 0:
                size = size_total - pos
            assert size >= 8, f"{path}: box {kind!r} at {pos} has size {size}"
            out.append((kind.decode("latin-1"), size))
            pos += size
    assert pos == size_total
    return out


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return make_hysteresis_session(tmp_path_factory.mktemp("movie") / "session.h5")


@pytest.fixture(scope="module")
def movie(session, tmp_path_factory):
    out = tmp_path_factory.mktemp("movie_out")
    data = load_session(session.path)
    return data, M.render_movie(data, out, max_frames=50)


def test_the_movie_is_h264_yuv420p_with_the_index_before_the_data(movie):
    _data, res = movie
    assert res.kind == "mp4" and res.warning == ""
    kinds = [k for k, _ in top_level_boxes(res.path)]
    assert kinds[0] == "ftyp" and "moov" in kinds and "mdat" in kinds
    assert kinds.index("moov") < kinds.index("mdat")  # faststart: playable while it downloads
    with av.open(str(res.path)) as c:
        v = c.streams.video[0]
        assert v.codec_context.name == "h264"
        assert v.codec_context.pix_fmt == "yuv420p"
        frames = list(c.decode(video=0))
    assert len(frames) == res.n_frames == M.count_video_frames(res.path)
    assert {(f.width, f.height) for f in frames} == {res.size_wh}
    assert res.size_wh[0] % 2 == 0 and res.size_wh[1] % 2 == 0


def test_frame_count_follows_max_frames_and_the_rate_is_the_tick_rate(session, movie):
    data, res = movie
    stride = math.ceil(session.n_ticks / 50)
    assert res.stride == stride and res.n_frames == len(range(0, session.n_ticks, stride))
    with av.open(str(res.path)) as c:
        rate = float(c.streams.video[0].average_rate)
    assert rate == pytest.approx(1.0 / np.median(np.diff(data.t_s)), rel=1e-3)


def test_odd_frame_sizes_are_padded_to_even(session, tmp_path):
    data = load_session(session.path)
    res = M.render_movie(data, tmp_path, max_frames=5, max_width_px=251)  # 125.5 + 125.5 px wide
    assert res.size_wh[0] % 2 == 0 and res.size_wh[1] % 2 == 0 and res.size_wh[0] <= 252
    with av.open(str(res.path)) as c:
        assert c.streams.video[0].codec_context.name == "h264"
    assert M.count_video_frames(res.path) == res.n_frames


def test_the_thermal_panel_shows_the_thermal_frame_on_fixed_limits(session, movie):
    data, res = movie
    lo, hi = res.thermal_limits_c
    with SessionReader(session.path) as r:
        frames = [r.frame("thermal", i).image for i in range(r.n_frames("thermal"))]
    allv = np.concatenate([f.ravel() for f in frames])
    # the limits bracket the recorded temperatures (sampled frames, 0.5th / 99.9th percentiles)
    assert allv.min() - 0.5 <= lo < hi <= allv.max() + 0.5
    assert hi > lo + 5.0  # the synthetic session heats the strip by tens of kelvin
    # the hottest tick's panel: where the frame is at hi the panel is inferno's bright end
    k = int(np.argmax([f.max() for f in frames]))
    panel = M.draw_thermal(frames[k], (160, 120), (lo, hi), frozen=False)
    y, x = np.unravel_index(np.argmax(frames[k]), frames[k].shape)
    b, g, r_ = (int(c) for c in panel[y, x])
    assert r_ > 200 and g > 150  # inferno's top is pale yellow
    cold = M.draw_thermal(np.full((120, 160), lo, np.float32), (160, 120), (lo, hi), frozen=False)
    assert cold[100, 80].max() < 20  # inferno's bottom is black


def test_the_ffc_label_appears_only_on_frozen_thermal_frames():
    img = np.full((120, 160), 30.0, np.float32)
    plain = M.draw_thermal(img, (160, 120), (20.0, 80.0), frozen=False)
    frozen = M.draw_thermal(img, (160, 120), (20.0, 80.0), frozen=True)
    differ = np.abs(frozen.astype(int) - plain).max(axis=2) > 60
    assert not differ[:90].any()  # the label sits at the bottom of the panel
    assert differ[90:].sum() > 30


def test_the_mask_inset_is_labelled():
    img = np.full((240, 320), 40, np.uint8)
    mask = np.zeros((90, 160), np.uint8)
    kw = dict(xy_px=np.zeros((0, 2)), valid=np.ones(0, bool), lit=np.zeros(0, bool), width_px=4.0, scale=1.0,
              size_wh=(320, 240), text=[])
    without = M.draw_overlay(img, mask=None, **kw)
    with_mask = M.draw_overlay(img, mask=mask, **kw)
    inset_h = round(90 * 80 / 160)
    differ = np.abs(with_mask.astype(int) - without).max(axis=2) > 60
    label = differ[2 + inset_h + 2:2 + inset_h + 20]  # the "projector mask" text under the inset
    assert label.sum() > 30 and not differ[2 + inset_h + 20:].any()
