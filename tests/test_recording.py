"""Session files: declaration, round trip, validation, drops, damaged files, the recorder thread."""

from __future__ import annotations

import math
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from labctl.frames import ThermalFrame, VisibleFrame
from labctl.recording import (
    FieldSpec,
    RecordingError,
    SessionFileError,
    SessionReader,
    SessionWriter,
    StreamFrame,
    StreamSpec,
)
from labctl.recording import schema as S
from labctl.recording.framequeue import FrameQueue, RecorderBacklog, RecorderFailed, RecorderThread
from labctl.recording.reader import lookup3, read_superblock

REPO = Path(__file__).resolve().parents[1]
N_ST = 21  # stations in the test records


def _declare(w: SessionWriter, free: bool = False, vis_shape=(24, 32)) -> None:
    w.declare_field("t_loop_s", (), "f8", "s", "loop clock at tick start")
    w.declare_field("temp_c", (N_ST,), "f4", "degC", "T(S_j)")
    w.declare_field("valid", (N_ST,), bool, "bool", "track validity per station")
    w.declare_field("decision", (N_ST,), "u1", "bool", "on/off per station")
    w.declare_field("safety", (), "i4", "code", "safety state code")
    w.declare_field("xy_px", (N_ST, 2), "f8", "px", "tracked positions")
    w.declare_stream("visible", vis_shape, "u1", unit="DN", description="visible frame the loop used")
    w.declare_stream("thermal", (6, 8), "f4", unit="degC")
    w.declare_stream("mask", vis_shape, bool, description="projector mask")
    if free:
        w.declare_stream("visible50", vis_shape, "u1", mode="free", capacity_frames=3)


def _values(i: int) -> dict:
    j = np.arange(N_ST)
    return {
        "t_loop_s": i * 0.111,
        "temp_c": (20 + i + j * 0.5).astype(np.float32),
        "valid": (j + i) % 3 != 0,
        "decision": ((j + i) % 2).astype(np.uint8),
        "safety": i % 4,
        "xy_px": np.stack([j * 10.0 + i, j * 0.5 - i], axis=1),
    }


def _vis(i: int, shape=(24, 32)) -> np.ndarray:
    return ((np.arange(shape[0] * shape[1]).reshape(shape) + 7 * i) % 251).astype(np.uint8)


def _write_run(path: Path, n: int = 12, **kw) -> None:
    with SessionWriter(path, software_version="9.9.9-test", metadata={"rig": "sim", "seed": 5}, **kw) as w:
        _declare(w)
        w.add_snapshot("protocol", b"alpha: [0, 1]\n", source_path="/lab/protocol.yaml")
        w.start()
        for i in range(n):
            frames = {
                # the visible camera repeats a frame every other tick: stored once (dedupe)
                "visible": VisibleFrame(_vis(i // 2), t_device_s=0.2 * (i // 2), counter=100 + i // 2),
                "thermal": ThermalFrame(np.full((6, 8), 30.0 + i, np.float32), t_device_s=0.11 * i, counter=i),
            }
            if i != 3:  # tick 3 shows no mask
                frames["mask"] = StreamFrame(_vis(i) > 128, t_device_s=0.111 * i, counter=i)
            w.append_tick(_values(i), frames=frames)


# -- lookup3 and the superblock ------------------------------------------------------------
def test_lookup3_matches_published_vectors():
    # from the self-test in Bob Jenkins' lookup3.c
    assert lookup3(b"", 0) == 0xDEADBEEF
    assert lookup3(b"", 0xDEADBEEF) == 0xBD5B7DDE
    assert lookup3(b"Four score and seven years ago", 0) == 0x17770551
    assert lookup3(b"Four score and seven years ago", 1) == 0xCD628161


def test_superblock_checksum_matches_hdf5(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w", libver="latest") as f:
        f["a"] = np.arange(3)
    sb = read_superblock(p)  # raises if lookup3 disagrees with what HDF5 wrote
    assert sb.version == 3 and sb.flags == 0 and sb.eof_address == p.stat().st_size


# -- round trip ------------------------------------------------------------------------------
def test_round_trip_complete_file(tmp_path):
    p = tmp_path / "run.h5"
    cfg = tmp_path / "rig.yaml"
    cfg.write_text("camera: sim\n")
    with SessionWriter(p, software_version="9.9.9-test", metadata={"rig": "sim", "seed": 5},
                       snapshots={"rig": cfg}) as w:
        _declare(w)
        w.add_snapshot("protocol", b"alpha: [0, 1]\n", source_path="/lab/protocol.yaml")
        w.start()
        for i in range(12):
            frames = {
                "visible": VisibleFrame(_vis(i // 2), t_device_s=0.2 * (i // 2), counter=100 + i // 2,
                                        t_host_s=5.0 + i),
                "thermal": ThermalFrame(np.full((6, 8), 30.0 + i, np.float32), t_device_s=0.11 * i, counter=i),
            }
            if i != 3:
                frames["mask"] = StreamFrame(_vis(i) > 128, t_device_s=0.111 * i, counter=i)
            assert w.append_tick(_values(i), frames=frames) == i
    assert w.exit_status == "completed"

    with SessionReader(p) as r:
        assert r.state == "completed" and r.exit_status == "completed" and r.exit_message == ""
        assert r.opened_as == "closed" and not r.live and r.problems == []
        assert r.format_version == S.FORMAT_VERSION and r.software_version == "9.9.9-test"
        assert r.metadata == {"rig": "sim", "seed": 5}
        assert r.writer_pid == os.getpid() and abs(r.created_unix_s - time.time()) < 60
        assert r.n_ticks == 12
        assert set(r.fields) == {"t_loop_s", "temp_c", "valid", "decision", "safety", "xy_px"}
        assert r.fields["temp_c"] == FieldSpec("temp_c", (N_ST,), "f4", "degC", "T(S_j)")
        np.testing.assert_array_equal(r.tick_field("tick"), np.arange(12))
        for name in r.fields:
            want = np.stack([np.asarray(_values(i)[name]) for i in range(12)])
            got = r.tick_field(name)
            assert got.dtype == r.fields[name].dtype
            np.testing.assert_array_equal(got, want.astype(got.dtype))
        np.testing.assert_array_equal(r.tick_field("temp_c", 3, 5)[:, 0], [23, 24])
        # visible: 6 distinct frames for 12 ticks; every tick points at the frame it used
        assert r.n_frames("visible") == 6
        np.testing.assert_array_equal(r.frame_of_tick("visible"), np.arange(12) // 2)
        for i in range(12):
            fr = r.frame_at_tick("visible", i)
            np.testing.assert_array_equal(fr.image, _vis(i // 2))
            assert fr.counter == 100 + i // 2 and fr.tick == 2 * (i // 2) and fr.t_host_s == 5.0 + 2 * (i // 2)
        assert r.frame_at_tick("mask", 3) is None and r.frame_of_tick("mask")[3] == -1
        m = r.frame_at_tick("mask", 4)
        assert m.image.dtype == bool and np.array_equal(m.image, _vis(4) > 128)
        th = r.frame("thermal", -1)
        assert th.image.dtype == np.float32 and th.image[0, 0] == 41.0 and th.counter == 11 and th.index == 11
        assert math.isnan(th.t_host_s)
        table = r.frame_table("thermal")
        np.testing.assert_allclose(table["t_device_s"], 0.11 * np.arange(12))
        info = r.streams["visible"]
        assert info.shape == (24, 32) and info.dtype == np.uint8 and info.mode == "tick" and info.unit == "DN"
        assert info.compression == S.DEFAULT_FRAME_COMPRESSION
        snap = r.snapshot("protocol")
        assert snap.data == b"alpha: [0, 1]\n" and snap.source_path == "/lab/protocol.yaml" and snap.intact
        assert r.snapshot("rig").text == "camera: sim\n" and r.snapshot("rig").source_path == str(cfg.resolve())
        assert r.verify(decode_frames=True).ok
        with pytest.raises(IndexError, match="6 whole frames"):
            r.frame("visible", 6)
        with pytest.raises(KeyError, match="no tick field 'nope'"):
            r.tick_field("nope")
    with h5py.File(p, "r") as f:  # the layout the docs describe
        assert f["ticks/temp_c"].chunks[0] == S.FieldSpec("x", (N_ST,), "f4").chunk_rows
        assert f["streams/visible/frames"].chunks == (1, 24, 32)
        assert f["ticks/temp_c"].attrs["unit"] == "degC"


def test_declarations_in_the_constructor(tmp_path):
    p = tmp_path / "c.h5"
    w = SessionWriter(p, fields=[FieldSpec("alpha", (), "f8", "1", "amplitude")],
                      streams=[StreamSpec("th", (2, 3), "f4", unit="degC")], snapshots={"scene": b"seed: 1\n"})
    assert set(w.fields) == {"alpha"} and set(w.streams) == {"th"}
    w.start()
    for i in range(3):
        w.append_tick({"alpha": 0.1 * i}, frames={"th": StreamFrame(np.full((2, 3), i, np.float32), i, i)})
    w.close()
    with SessionReader(p) as r:
        np.testing.assert_allclose(r.tick_field("alpha"), [0.0, 0.1, 0.2])
        assert r.streams["th"].unit == "degC" and r.frame("th", 2).image.sum() == 12
        assert r.snapshot_names == ["scene"] and r.snapshots()["scene"].text == "seed: 1\n"


@pytest.mark.parametrize("name", sorted(S.COMPRESSIONS))
def test_every_compression_is_lossless(tmp_path, name):
    p = tmp_path / f"{name}.h5"
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (40, 50), dtype=np.uint8) for _ in range(3)]
    temps = [rng.normal(30, 5, (6, 8)).astype(np.float32) for _ in range(3)]
    with SessionWriter(p) as w:
        w.declare_stream("vis", (40, 50), "u1", compression=name)
        w.declare_stream("th", (6, 8), "f4", compression=name)
        w.start()
        for i in range(3):
            w.append_tick({}, frames={"vis": StreamFrame(frames[i], i, i), "th": StreamFrame(temps[i], i, i)})
    with SessionReader(p) as r:
        assert r.streams["vis"].compression == name
        for i in range(3):
            np.testing.assert_array_equal(r.frame("vis", i).image, frames[i])
            np.testing.assert_array_equal(r.frame("th", i).image, temps[i])


def test_fallback_to_lzf_without_hdf5plugin(tmp_path):
    code = f"""
import sys; sys.modules['hdf5plugin'] = None  # make 'import hdf5plugin' fail
sys.path.insert(0, {str(REPO)!r})
import numpy as np, h5py
from labctl.recording import SessionWriter, SessionReader, StreamFrame
with SessionWriter({str(tmp_path / 'nb.h5')!r}) as w:
    w.declare_stream('vis', (8, 9), 'u1', compression='blosc-zstd-1')
    w.start()
    w.append_tick({{}}, frames={{'vis': StreamFrame(np.arange(72, dtype='u1').reshape(8, 9), 0.0, 1)}})
with h5py.File({str(tmp_path / 'nb.h5')!r}, 'r') as f:
    print(f['streams/vis/frames'].compression, f['streams/vis'].attrs['compression'])
with SessionReader({str(tmp_path / 'nb.h5')!r}) as r:
    print(int(r.frame('vis', 0).image.sum()))
"""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["lzf", "lzf", str(sum(range(72)))]


# -- validation ------------------------------------------------------------------------------
def test_bad_declarations_are_refused(tmp_path):
    w = SessionWriter(tmp_path / "a.h5")
    w.declare_field("x", (), "f8")
    with pytest.raises(RecordingError, match="declared twice"):
        w.declare_field("x")
    with pytest.raises(RecordingError, match="reserved"):
        w.declare_field("tick")
    with pytest.raises(RecordingError, match="letters, digits"):
        w.declare_field("T(S)")
    with pytest.raises(RecordingError, match="not supported"):
        w.declare_field("s", (), "U8")
    with pytest.raises(RecordingError, match="positive integers"):
        w.declare_field("v", (0,), "f8")
    with pytest.raises(RecordingError, match="compression 'zip'"):
        w.declare_stream("vis", (4, 4), "u1", compression="zip")
    with pytest.raises(RecordingError, match="mode 'fast'"):
        w.declare_stream("vis", (4, 4), "u1", mode="fast")
    with pytest.raises(RecordingError, match="cannot read"):
        w.add_snapshot("rig", tmp_path / "missing.yaml")
    with pytest.raises(RecordingError, match="snapshot name"):
        w.add_snapshot("../x", b"")
    with pytest.raises(RecordingError, match="metadata"):
        w.set_metadata("k", [1, 2])


def test_existing_file_is_not_overwritten(tmp_path):
    p = tmp_path / "a.h5"
    p.write_bytes(b"another run")
    with pytest.raises(RecordingError, match="refusing to overwrite"):
        SessionWriter(p).start()
    assert p.read_bytes() == b"another run"
    SessionWriter(p, overwrite=True).start().close()
    assert SessionReader(p).state == "completed"


def test_bad_records_name_the_field(tmp_path):
    p = tmp_path / "a.h5"
    with SessionWriter(p) as w:
        _declare(w, free=True)
        w.start()
        good = _values(0)
        with pytest.raises(RecordingError, match="field 'safety' is missing"):
            w.append_tick({k: v for k, v in good.items() if k != "safety"})
        with pytest.raises(RecordingError, match=r"\['extra'\] were not declared"):
            w.append_tick({**good, "extra": 1.0})
        with pytest.raises(RecordingError, match=r"'temp_c': shape \(20,\)"):
            w.append_tick({**good, "temp_c": np.zeros(20)})
        with pytest.raises(RecordingError, match="'safety': dtype float64 cannot be stored as int32"):
            w.append_tick({**good, "safety": 1.5})
        with pytest.raises(RecordingError, match="'visible50' is not a declared tick stream"):
            w.append_tick(good, frames={"visible50": StreamFrame(_vis(0), 0, 0)})
        with pytest.raises(RecordingError, match=r"frame shape \(24, 31\)"):
            w.append_tick(good, frames={"visible": StreamFrame(np.zeros((24, 31), np.uint8), 0, 0)})
        with pytest.raises(RecordingError, match="expected a StreamFrame"):
            w.append_tick(good, frames={"visible": np.zeros((24, 32), np.uint8)})
        with pytest.raises(RecordingError, match="not a declared free-running stream"):
            w.offer_frame("visible", StreamFrame(_vis(0), 0, 0))
        with pytest.raises(RecordingError, match="only possible before start"):
            w.declare_field("late")
        assert w.append_tick(good) == 0  # the refused records consumed no tick index
        src = _values(1)
        w.append_tick(src)
        src["temp_c"][:] = -1  # values were copied at append time
    with SessionReader(p) as r:
        assert r.n_ticks == 2 and r.tick_field("temp_c")[1, 0] == 21
    with pytest.raises(RecordingError, match="exit status 'ok'"):
        w.close("ok")


def test_context_manager_records_failure_and_abort(tmp_path):
    with pytest.raises(ZeroDivisionError):
        with SessionWriter(tmp_path / "f.h5") as w:
            w.start()
            w.append_tick({})
            1 / 0
    with SessionReader(tmp_path / "f.h5") as r:
        assert r.state == "failed" and r.exit_message == "ZeroDivisionError: division by zero" and r.n_ticks == 1
    with pytest.raises(KeyboardInterrupt):
        with SessionWriter(tmp_path / "k.h5") as w:
            w.start()
            raise KeyboardInterrupt
    with SessionReader(tmp_path / "k.h5") as r:
        assert r.state == "aborted" and "KeyboardInterrupt" in r.exit_message
    w = SessionWriter(tmp_path / "m.h5").start()
    w.close("aborted", "safety: strip temperature 95 degC > limit 90 degC " + "x" * 5000)
    with SessionReader(tmp_path / "m.h5") as r:
        assert r.state == "aborted" and r.exit_message.startswith("safety: strip temperature 95")
        assert len(r.exit_message.encode()) == S.EXIT_MESSAGE_BYTES and r.end_utc


def test_recorder_failure_reaches_the_loop_and_the_file(tmp_path):
    p = tmp_path / "fail.h5"
    w = SessionWriter(p)
    w.declare_field("x")
    w.start()
    w.append_tick({"x": 1.0})
    assert w._thread.wait_committed(1, 10)

    def disk_full(job):
        raise OSError(28, "No space left on device")

    w._sink.write_tick = disk_full
    w.append_tick({"x": 2.0})  # accepted: the failure happens on the recorder thread
    assert not w._thread.wait_committed(2, 10)
    with pytest.raises(RecordingError, match="No space left on device"):
        w.append_tick({"x": 3.0})
    with pytest.raises(RecordingError, match="recording failed"):
        w.close("completed")
    with SessionReader(p) as r:
        assert r.state == "failed" and "No space left on device" in r.exit_message
        assert r.n_ticks == 1 and r.tick_field("x").tolist() == [1.0]


# -- free-running stream: bounded, drops accounted --------------------------------------------
def test_free_stream_drops_are_counted_and_listed(tmp_path):
    p = tmp_path / "drops.h5"
    shape = (270, 480)
    images = [np.random.default_rng(k).integers(0, 256, shape, dtype=np.uint8) for k in range(4)]
    w = SessionWriter(p)
    w.declare_stream("v50", shape, "u1", mode="free", capacity_frames=3, compression="gzip-1")
    w.start()
    queued = [w.offer_frame("v50", StreamFrame(images[c % 4], c * 0.02, c)) for c in range(300)]
    stats = w.stats()["streams"]["v50"]
    w.close()
    assert w.offer_frame("v50", StreamFrame(images[0], 9.0, 999)) is False  # a camera racing close()
    assert stats["high_water"] <= 3 and stats["offered"] == 300
    with SessionReader(p) as r:
        dropped, listed = r.dropped("v50")
        stored = r.frame_table("v50")["counter"]
        # a burst of 300 gzip-compressed frames cannot be written as fast as it is offered
        assert dropped > 0 and dropped == 300 - sum(queued) == len(listed)
        assert sorted(stored.tolist() + listed.tolist()) == list(range(300))
        assert set(stored.tolist()) == {c for c, ok in enumerate(queued) if ok}
        for i in (0, len(stored) - 1):
            fr = r.frame("v50", i)
            assert np.array_equal(fr.image, images[fr.counter % 4]) and fr.tick == -1


def test_frame_queue_bounds_and_accounting():
    q = FrameQueue("s", 2, threading.Condition(), max_listed_drops=3)
    assert [q.offer(c, c) for c in range(7)] == [True, True, False, False, False, False, False]
    assert len(q) == 2 and q.dropped_count == 5 and q.unlisted_drops == 2 and q.high_water == 2
    with q._cond:
        assert q._take_drops_locked() == ([2, 3, 4], 5)
        assert q._pop_locked() == 0
    assert q.offer(9, 9) and q._take_drops_locked() == ([], 5)


class _FakeSink:
    def __init__(self, write_s=0.0):
        self.write_s = write_s
        self.log = []
        self.commits = 0

    def write_tick(self, job):
        time.sleep(self.write_s)
        self.log.append(("tick", job))

    def write_stream_frame(self, stream, item):
        self.log.append(("frame", item))

    def commit(self, drops, late):
        self.commits += 1

    def heartbeat(self):
        pass


def test_recorder_thread_orders_ticks_and_counts_late_commits():
    sink = _FakeSink(write_s=0.2)
    t = RecorderThread(sink, max_pending_ticks=100)
    t.start()
    assert t.submit_tick(0, wait_prev_s=0.0, backlog_timeout_s=1)  # nothing earlier to wait for
    assert not t.submit_tick(1, wait_prev_s=0.0, backlog_timeout_s=1)  # tick 0 still being written
    assert t.submit_tick(2, wait_prev_s=5.0, backlog_timeout_s=1)  # waits for ticks 0 and 1
    assert t.late_commits == 1
    assert t.stop(5) and [j for k, j in sink.log if k == "tick"] == [0, 1, 2] and t.committed_ticks == 3
    with pytest.raises(RecorderFailed, match="closing"):
        t.submit_tick(3, wait_prev_s=0, backlog_timeout_s=0)


def test_recorder_thread_backlog_and_failure():
    sink = _FakeSink(write_s=0.3)
    t = RecorderThread(sink, max_pending_ticks=1)
    t.start()
    t.submit_tick(0, wait_prev_s=0, backlog_timeout_s=1)
    time.sleep(0.05)  # tick 0 is being written, the queue is empty
    t.submit_tick(1, wait_prev_s=0, backlog_timeout_s=1)
    with pytest.raises(RecorderBacklog, match="1 ticks behind"):
        t.submit_tick(2, wait_prev_s=0, backlog_timeout_s=0.05)
    t.stop(5)

    class Broken(_FakeSink):
        def write_tick(self, job):
            raise ValueError("bad row")

    t = RecorderThread(Broken())
    q = t.make_queue("v", 2)
    t.start()
    t.submit_tick(0, wait_prev_s=0, backlog_timeout_s=1)
    assert not t.wait_committed(1, 2)
    with pytest.raises(RecorderFailed, match="ValueError: bad row"):
        t.submit_tick(1, wait_prev_s=0, backlog_timeout_s=1)
    assert q.offer("frame", 1) is False  # a failed recorder drops (and counts) frames
    assert q.dropped_count == 1


# -- damaged files ---------------------------------------------------------------------------
def test_unknown_major_version_is_refused(tmp_path):
    p = tmp_path / "v3.h5"
    _write_run(p, n=2)
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_FORMAT_VERSION] = "3.0"
    with pytest.raises(SessionFileError, match=r"v3\.h5: session format version 3\.0 is not supported"):
        SessionReader(p)
    with h5py.File(p, "r+") as f:
        f.attrs[S.ATTR_FORMAT_VERSION] = "2.7"  # a newer minor version is read
    assert SessionReader(p).n_ticks == 2


def test_not_a_session_file(tmp_path):
    with pytest.raises(SessionFileError, match="no such file"):
        SessionReader(tmp_path / "none.h5")
    (tmp_path / "t.h5").write_text("hello")
    with pytest.raises(SessionFileError, match=r"t\.h5: not an HDF5 file"):
        SessionReader(tmp_path / "t.h5")
    with h5py.File(tmp_path / "o.h5", "w") as f:
        f["x"] = 1
    with pytest.raises(SessionFileError, match="not a labctl session file"):
        SessionReader(tmp_path / "o.h5")


def test_truncated_file_exposes_what_is_intact(tmp_path):
    p = tmp_path / "trunc.h5"
    shape = (120, 160)
    rng = np.random.default_rng(0)
    with SessionWriter(p) as w:
        w.declare_field("x", (), "f8", "1")
        w.declare_stream("vis", shape, "u1", compression="none")
        w.start()
        for i in range(20):
            w.append_tick({"x": float(i)},
                          frames={"vis": StreamFrame(rng.integers(0, 255, shape, dtype=np.uint8), i, i)})
    full = p.read_bytes()
    with SessionReader(p) as r:
        want = [r.frame("vis", i).image for i in range(20)]
    p.write_bytes(full[: int(len(full) * 0.6)])
    t0 = time.monotonic()
    with SessionReader(p) as r:
        assert r.opened_as == "truncated" and "truncated" in r.problems[0]
        rep = r.verify(decode_frames=True)
        assert 0 < rep.intact_frames["vis"] < 20 and not rep.ok
        assert f"stream 'vis' frame {rep.intact_frames['vis']} is unreadable" in rep.problems[-1]
        for i in range(rep.intact_frames["vis"]):
            np.testing.assert_array_equal(r.frame("vis", i).image, want[i])
        with pytest.raises(SessionFileError,
                           match=rf"trunc\.h5: stream 'vis' frame {rep.intact_frames['vis']} is unreadable"):
            r.frame("vis", rep.intact_frames["vis"])
    assert time.monotonic() - t0 < 10  # SWMR read mode would retry for minutes here


def test_a_truncated_file_keeps_the_frames_whose_metadata_chunks_are_whole(tmp_path):
    """A truncation that takes the last chunk of a stream's per-frame metadata (its compressed
    chunks move to the end of the file as they grow) loses only the frames of that chunk:
    the 1024 frames of the first chunk stay intact and readable, not none of them."""
    p = tmp_path / "trunc.h5"
    rng = np.random.default_rng(0)
    n = S.FRAME_META_CHUNK_ROWS + 276
    images = rng.integers(0, 255, (n, 8, 8), dtype=np.uint8)
    with SessionWriter(p) as w:
        w.declare_field("x", (), "f8", "1")
        w.declare_stream("vis", (8, 8), "u1", compression="none")
        w.start()
        for i in range(n):
            w.append_tick({"x": float(i)}, frames={"vis": StreamFrame(images[i], i, i)})
    full = p.read_bytes()
    p.write_bytes(full[: int(len(full) * 0.85)])
    with SessionReader(p) as r:
        rep = r.verify()
        assert rep.intact_ticks == n
        assert S.FRAME_META_CHUNK_ROWS <= rep.intact_frames["vis"] < n
        assert any(q.startswith(f"stream 'vis' per-frame ") and f"of frames {rep.intact_frames['vis']}:{n}" in q
                   for q in rep.problems), rep.problems
        for i in (0, rep.intact_frames["vis"] - 1):
            np.testing.assert_array_equal(r.frame("vis", i).image, images[i])


def test_a_truncated_frame_index_keeps_the_ticks_it_still_places(tmp_path):
    """A truncation that takes the last chunk of a stream's frame_of_tick leaves the ticks of
    the chunks before it matched to their frames (-1 after, a problem noted), not none."""
    p = tmp_path / "trunc.h5"
    rng = np.random.default_rng(0)
    n = S.TICK_CHUNK_MAX_ROWS + 276
    with SessionWriter(p) as w:
        w.declare_field("x", (), "f8", "1")
        w.declare_stream("vis", (8, 8), "u1", compression="none")
        w.start()
        for i in range(n):
            w.append_tick({"x": float(i)}, frames={"vis": StreamFrame(rng.integers(0, 255, (8, 8), np.uint8), i, i)})
    full = p.read_bytes()
    p.write_bytes(full[: int(len(full) * 0.5)])
    with SessionReader(p) as r:
        rep = r.verify()
        assert rep.placed_ticks["vis"] == S.TICK_CHUNK_MAX_ROWS and rep.intact_frames["vis"] > 0
        fot = r.frame_of_tick("vis")
        placed = rep.placed_ticks["vis"]
        assert fot.shape == (r.n_ticks,) and np.array_equal(fot[:placed], np.arange(placed))
        assert np.all(fot[placed:] == -1)
        assert any(f"frame_of_tick rows {placed}:" in q for q in r.problems), r.problems


def test_a_torn_rewrite_of_a_growing_chunk_keeps_its_committed_rows(tmp_path):
    """A growing chunk is rewritten in place at each commit; a SIGKILL mid-write leaves its
    tail (rows beyond the marker) garbage. The committed rows of that chunk must still read
    back: no checksum over the whole chunk may turn them unreadable."""
    p = tmp_path / "torn.h5"
    w = SessionWriter(p)
    w.declare_field("v", (1000,), "f8", "1")  # 2 rows per chunk
    w.start()
    for i in range(5):
        w.append_tick({"v": np.full(1000, float(i))})
    w.close("completed")
    with h5py.File(p, "r+") as f:  # a sixth row half written into chunk 2, marker still at 5
        f["ticks/v"].resize(6, axis=0)
        f["ticks/v"][5] = np.full(1000, 5.0)
    with h5py.File(p, "r") as f:
        info = f["ticks/v"].id.get_chunk_info_by_coord((4, 0))  # rows 4 and 5
    raw = bytearray(p.read_bytes())
    start = info.byte_offset + info.size // 2 + 800  # the torn part: inside row 5 only
    raw[start:info.byte_offset + info.size] = bytes(info.byte_offset + info.size - start)
    p.write_bytes(bytes(raw))
    with SessionReader(p) as r:
        assert r.n_ticks == 5
        np.testing.assert_array_equal(r.tick_field("v")[:, 0], np.arange(5.0))
        assert r.verify().ok


def test_corrupted_superblock_is_named(tmp_path):
    p = tmp_path / "sb.h5"
    _write_run(p, n=1)
    raw = bytearray(p.read_bytes())
    raw[30] ^= 0x01  # inside the end-of-file address
    p.write_bytes(bytes(raw))
    with pytest.raises(SessionFileError, match=r"sb\.h5: the HDF5 superblock is corrupted"):
        SessionReader(p)
