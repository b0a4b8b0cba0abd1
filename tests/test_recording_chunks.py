"""Frames the writer compresses itself (labctl.recording.chunks) are the chunks HDF5's Blosc
filter would have stored, byte for byte, and read back through that filter."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from labctl.recording import SessionWriter, StreamFrame
from labctl.recording import schema as S
from labctl.recording.chunks import BloscChunkWriter

pytest.importorskip("hdf5plugin")

BLOSC = [name for name, c in S.COMPRESSIONS.items() if c.needs_hdf5plugin]


def _frames(shape, dtype, n, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        if np.dtype(dtype).kind == "f":
            img = (20 + 5 * rng.standard_normal(shape)).astype(dtype)
        else:
            img = np.zeros(shape, dtype)
            img[k * 7 % shape[0]:, : shape[1] // 3] = 200
            img += rng.integers(0, 3, shape, dtype=dtype)
        out.append(img)
    out.append(rng.integers(0, 256, shape, dtype=np.uint8).view(dtype).reshape(shape)
               if np.dtype(dtype).itemsize == 1 else rng.random(shape).astype(dtype))  # incompressible
    return out


@pytest.mark.parametrize("compression", BLOSC)
@pytest.mark.parametrize("shape, dtype", [((48, 64), "u1"), ((30, 40), "f4"), ((7, 5), "u2")])
def test_a_direct_chunk_is_the_filters_chunk(tmp_path, compression, shape, dtype):
    _used, kwargs = S.resolve_compression(compression)
    frames = _frames(shape, dtype, 4)
    with h5py.File(tmp_path / "f.h5", "w", libver="latest") as f:
        opts = dict(shape=(0, *shape), maxshape=(None, *shape), chunks=(1, *shape), dtype=dtype, **kwargs)
        by_filter = f.create_dataset("filter", **opts)
        direct = f.create_dataset("direct", **opts)
        writer = BloscChunkWriter.for_dataset(direct)
        assert writer is not None
        for i, img in enumerate(frames):
            by_filter.resize(i + 1, axis=0)
            by_filter[i] = img
            direct.resize(i + 1, axis=0)
            writer.write(i, img)
        for i, img in enumerate(frames):
            mask_f, raw_f = by_filter.id.read_direct_chunk((i, 0, 0))
            mask_d, raw_d = direct.id.read_direct_chunk((i, 0, 0))
            assert (mask_d, raw_d) == (mask_f, raw_f), f"frame {i}"
            np.testing.assert_array_equal(direct[i], img)


def test_only_single_blosc_filtered_frame_chunks_are_written_directly(tmp_path):
    with h5py.File(tmp_path / "f.h5", "w") as f:
        blosc = S.resolve_compression("blosc-lz4")[1]
        assert BloscChunkWriter.for_dataset(f.create_dataset("lzf", (0, 4, 4), "u1", maxshape=(None, 4, 4),
                                                             chunks=(1, 4, 4), compression="lzf")) is None
        assert BloscChunkWriter.for_dataset(f.create_dataset("raw", (0, 4, 4), "u1", maxshape=(None, 4, 4),
                                                             chunks=(1, 4, 4))) is None
        assert BloscChunkWriter.for_dataset(f.create_dataset("two", (0, 4, 4), "u1", maxshape=(None, 4, 4),
                                                             chunks=(2, 4, 4), **blosc)) is None
        w = BloscChunkWriter.for_dataset(f.create_dataset("one", (1, 4, 4), "u1", maxshape=(None, 4, 4),
                                                          chunks=(1, 4, 4), **blosc))
        with pytest.raises(S.RecordingError, match="not the dataset's"):
            w.write(0, np.zeros((4, 5), np.uint8))


@pytest.mark.parametrize("compression, direct", [("blosc-lz4-bitshuffle", True), ("lzf", False), ("none", False)])
def test_a_session_reads_back_whatever_path_its_frames_took(tmp_path, compression, direct):
    from labctl.recording import SessionReader

    path = tmp_path / "s.h5"
    w = SessionWriter(path, commit_wait_s=5.0)
    w.declare_field("x", (), "f8")
    w.declare_stream("mask", (40, 64), "u1", compression=compression, dedupe_counter=False)
    w.declare_stream("thermal", (12, 16), "f4", compression=compression)
    w.start()
    assert (w._sink.chunk_writers["mask"] is not None) == direct
    assert w._sink.filtered_by_hdf5() == ([] if direct or compression == "none" else ["mask", "thermal"])
    masks, temps = _frames((40, 64), "u1", 5), _frames((12, 16), "f4", 5, seed=1)
    for i, (m, t) in enumerate(zip(masks, temps)):
        w.append_tick({"x": float(i)}, {"mask": StreamFrame(m, 0.1 * i, i), "thermal": StreamFrame(t, 0.1 * i, i)})
    w.close("completed")
    with SessionReader(path) as r:
        for i, (m, t) in enumerate(zip(masks, temps)):
            np.testing.assert_array_equal(r.frame("mask", i).image, m)
            np.testing.assert_array_equal(r.frame("thermal", i).image, t)
