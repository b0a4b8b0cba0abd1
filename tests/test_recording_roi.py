"""Region-of-interest frames: the writer stores a frame's blocks and the reader rebuilds the
full frame from them and the last keyframe; files of the previous layout (1.0) still read."""

import h5py
import numpy as np
import pytest

from labctl.recording import SessionReader, SessionWriter, StreamFrame
from labctl.recording import schema as S
from labctl.recording.schema import RecordingError, expand_blocks
from labctl.session import band_blocks

H, W, B = 40, 56, 8  # 5 x 7 blocks


def _img(i: int) -> np.ndarray:
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, (H, W), dtype=np.uint8)


def _roi(rows: slice, cols: slice) -> np.ndarray:
    r = np.zeros((H // B, W // B), bool)
    r[rows, cols] = True
    return r


def _write(path, frames, roi_block_px=B, dedupe=True):
    with SessionWriter(path, software_version="t") as w:
        w.declare_field("x", (), "f8")
        w.declare_stream("visible", (H, W), "u1", roi_block_px=roi_block_px, dedupe_counter=dedupe)
        w.start()
        for k, fr in enumerate(frames):
            w.append_tick({"x": float(k)}, frames={"visible": fr})


def test_roi_frames_are_rebuilt_from_their_blocks_and_the_last_keyframe(tmp_path):
    p = tmp_path / "roi.h5"
    rois = [None, _roi(slice(1, 3), slice(2, 5)), _roi(slice(0, 1), slice(0, 7)), None, _roi(slice(4, 5), slice(6, 7))]
    _write(p, [StreamFrame(_img(i), 0.02 * i, i, roi=r) for i, r in enumerate(rois)])
    with SessionReader(p) as r:
        assert r.streams["visible"].roi_block_px == B and r.n_frames("visible") == 5
        key = None
        for i, roi in enumerate(rois):
            got = r.frame("visible", i).image
            if roi is None:
                key = _img(i)
                expected = key
                assert r.frame_roi("visible", i) is None
            else:
                inside = expand_blocks(roi, B, (H, W))
                expected = np.where(inside, _img(i), key)
                np.testing.assert_array_equal(r.frame_roi("visible", i), roi)
            np.testing.assert_array_equal(got, expected)
        assert not r.verify(decode_frames=True).problems
        assert r.keyframes("visible").tolist() == [0, 3]
    with h5py.File(p, "r") as f:  # in the file: zero outside the blocks, the keyframe named
        raw = f["streams/visible/frames"][1]
        assert not raw[~expand_blocks(rois[1], B, (H, W))].any()
        assert f["streams/visible/keyframe"][:].tolist() == [0, 0, 0, 3, 3]
        assert f.attrs[S.ATTR_FORMAT_VERSION] == S.format_version_string() == "2.0"


def test_first_frame_and_all_block_regions_are_stored_whole(tmp_path):
    p = tmp_path / "first.h5"
    all_blocks = np.ones((H // B, W // B), bool)
    _write(p, [StreamFrame(_img(0), 0.0, 0, roi=_roi(slice(0, 2), slice(0, 2))),  # nothing to fill from yet
               StreamFrame(_img(1), 0.0, 1, roi=all_blocks)])
    with SessionReader(p) as r:
        for i in range(2):
            assert r.frame_roi("visible", i) is None
            np.testing.assert_array_equal(r.frame("visible", i).image, _img(i))


def test_a_repeated_frame_is_shared_only_when_it_holds_the_same_pixels(tmp_path):
    p = tmp_path / "dedupe.h5"
    a, b = _roi(slice(1, 2), slice(1, 3)), _roi(slice(2, 4), slice(1, 3))
    _write(p, [StreamFrame(_img(0), 0.0, 0), StreamFrame(_img(1), 0.02, 1, roi=a),
               StreamFrame(_img(1), 0.02, 1, roi=a),  # same frame, same blocks: shared
               StreamFrame(_img(1), 0.02, 1, roi=b),  # same frame, other blocks: stored again
               StreamFrame(_img(1), 0.02, 1, roi=None)])  # the whole frame: stored again
    with SessionReader(p) as r:
        assert r.frame_of_tick("visible").tolist() == [0, 1, 1, 2, 3]
        np.testing.assert_array_equal(r.frame_at_tick("visible", 3).image,
                                      np.where(expand_blocks(b, B, (H, W)), _img(1), _img(0)))


def test_a_bad_roi_is_refused_naming_the_stream(tmp_path):
    with SessionWriter(tmp_path / "bad.h5", software_version="t") as w:
        w.declare_field("x", (), "f8")
        w.declare_stream("visible", (H, W), "u1", roi_block_px=B)
        w.declare_stream("thermal", (6, 8), "f4")
        w.start()
        with pytest.raises(RecordingError, match=r"stream 'visible': roi shape \(2, 2\) is not the \(5, 7\) blocks"):
            w.append_tick({"x": 0.0}, frames={"visible": StreamFrame(_img(0), 0.0, 0, roi=np.ones((2, 2), bool))})
        with pytest.raises(RecordingError, match="stream 'thermal': a frame with a region of interest needs"):
            w.append_tick({"x": 0.0}, frames={"thermal": StreamFrame(np.zeros((6, 8), np.float32), 0.0, 0,
                                                                      roi=np.ones((1, 1), bool))})
    with pytest.raises(RecordingError, match="need a 2-D frame shape"):
        S.StreamSpec("v", (4, 4, 3), "u1", roi_block_px=4)


def test_a_file_of_the_previous_layout_still_reads(tmp_path):
    """Layout 1.0: full frames only, no roi_blocks/keyframe datasets and no roi_block_px
    attribute. Written by the writer with no region of interest, then given 1.0's marks."""
    p = tmp_path / "v1.h5"
    _write(p, [StreamFrame(_img(i), 0.02 * i, i) for i in range(3)], roi_block_px=0)
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_FORMAT_VERSION] = "1.0"
        del f["streams/visible"].attrs["roi_block_px"]
        assert S.ROI_BLOCKS not in f["streams/visible"]
    with SessionReader(p) as r:
        assert r.format_version == (1, 0) and r.streams["visible"].roi_block_px == 0
        for i in range(3):
            np.testing.assert_array_equal(r.frame("visible", i).image, _img(i))
            assert r.frame_roi("visible", i) is None
        assert not r.verify(decode_frames=True).problems


def _segment_distance(px: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    t = np.clip(((px - a) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
    return np.hypot(*(px - (a + t[:, None] * d)).T)


@pytest.mark.parametrize("block, cell", [(8, 2), (4, 1), (16, 4)])
def test_band_blocks_hold_every_pixel_within_the_radius(block, cell):
    rng = np.random.default_rng(block)
    shape = (120, 200)
    xs = np.linspace(10, 190, 12)
    line = np.stack([xs, 60 + 30 * np.sin(xs / 40) + rng.normal(0, 2, xs.size)], axis=1)
    line[5] = np.nan  # an untracked station is left out
    radius = 9.5
    blocks = band_blocks([line], radius, shape, block, cell)
    inside = expand_blocks(blocks, block, shape)
    vv, uu = np.mgrid[0:shape[0], 0:shape[1]]
    px = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(float)
    pts = line[np.isfinite(line).all(axis=1)]
    dist = np.min([_segment_distance(px, pts[i], pts[i + 1]) for i in range(len(pts) - 1)], axis=0)
    assert inside[(dist <= radius).reshape(shape)].all()
    # and not much more than the band: it is drawn at most 2 cells wider than the radius (one
    # by design, one of rounding to cells) and a block adds at most its diagonal
    far = (dist > radius + 3 * cell + np.sqrt(2) * block).reshape(shape)
    assert not inside[far].any()


@pytest.mark.parametrize("shape", [(40, 56), (42, 61)])
def test_paste_blocks_takes_the_pixels_inside_the_blocks(shape):
    rng = np.random.default_rng(3)
    blocks = rng.random((-(-shape[0] // B), -(-shape[1] // B))) < 0.4
    a = rng.normal(size=shape).astype(np.float32)
    b = np.full(shape, np.nan, np.float32)
    got = S.paste_blocks(blocks, B, a, b)
    inside = np.zeros(shape, bool)
    for i, j in zip(*np.nonzero(blocks)):
        inside[i * B:(i + 1) * B, j * B:(j + 1) * B] = True
    np.testing.assert_array_equal(got[inside], a[inside])
    assert np.isnan(got[~inside]).all() and got.dtype == np.float32
    assert (S.paste_blocks(blocks, B, a, 0)[~inside] == 0).all()


@pytest.mark.parametrize("shape, block_px, dtype", [((1080, 1920), 8, np.uint8), ((120, 160), 4, np.float32),
                                                    ((37, 53), 4, np.float64), ((9, 7), 4, np.uint16)])
def test_paste_blocks_takes_each_block_from_inside_and_the_rest_from_outside(shape, block_px, dtype):
    """Against a per-block loop; sides that are not multiples of the block size included."""
    rng = np.random.default_rng(1)
    by, bx = -(-shape[0] // block_px), -(-shape[1] // block_px)
    blocks = rng.random((by, bx)) > 0.6
    inside, outside = ((rng.random(shape) * 200).astype(dtype) for _ in range(2))
    expected_in = np.zeros(shape, bool)
    for i, j in zip(*np.nonzero(blocks)):
        expected_in[i * block_px:(i + 1) * block_px, j * block_px:(j + 1) * block_px] = True
    assert np.array_equal(expand_blocks(blocks, block_px, shape), expected_in)
    for out in (outside, 0):
        got = S.paste_blocks(blocks, block_px, inside, out)
        assert got.dtype == dtype and np.array_equal(got, np.where(expected_in, inside, out))
