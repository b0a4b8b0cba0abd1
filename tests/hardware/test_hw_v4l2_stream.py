"""The mmap streaming capture (hardware.v4l2_stream) against the fake V4L2 node: the ioctl
sequence, per-buffer sequence numbers and timestamps, drops counted from sequence gaps, a
driver queue that filled up while the reader was held off, staleness judged from the buffer
timestamp, error buffers, ENOSPC at STREAMON, unplug and replug. Structure sizes and request
numbers are checked against the kernel's values in test_hw_uapi.py."""

import time

import numpy as np
import pytest

from hardware import v4l2_stream as vs
from hardware.thermal_camera import open_purethermal
from hardware.v4l2_camera import V4l2Camera
from hwfake_capture import Mode
from hwfake_lepton import FakeLepton
from hwfake_v4l2 import DQBUF, QBUF, QUERYBUF, REQBUFS, S_FMT, S_PARM, STREAMON, FakeV4l2Camera
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout

MODES = [Mode("GREY", 640, 480, 100.0), Mode("GREY", 1920, 1080, 50.0), Mode("Y16 ", 640, 480, 30.0)]
# read_timeout_s well above the tests' pauses: a read timeout after frames have flowed counts
# as a lost device and reopens it
OPTS = dict(open_timeout_s=1.0, first_frame_timeout_s=1.0, read_timeout_s=1.0, reconnect_timeout_s=1.0)


def tagged(seq, mode):
    img = np.zeros((mode.height, mode.width), np.uint16 if mode.fourcc == "Y16 " else np.uint8)
    img[0, 0] = seq % 256
    img[0, 1] = seq // 256
    return img


def open_cam(fake, fourcc="GREY", w=640, h=480, fps=100.0, **kw):
    opts = dict(OPTS, exists=fake.exists,
                capture_factory=lambda path, api: vs.V4l2MmapCapture(path, api, syscalls=fake))
    opts.update(kw)
    return V4l2Camera(fake.path, fourcc, w, h, fps, **opts)


def seq_of(frame):
    return int(frame.image[0, 0]) + 256 * int(frame.image[0, 1])


def settle(fake, cam, received):
    fake.wait_dequeued()
    deadline = time.monotonic() + 2.0
    while cam.stats["frames_received"] < received and time.monotonic() < deadline:
        time.sleep(0.002)


@pytest.fixture
def fake():
    return FakeV4l2Camera("/dev/video0", MODES, tagged, max_buffers=4)


def test_streaming_uses_the_mmap_ioctls_in_order(fake):
    """videodev2.h streaming I/O (memory mapping): S_FMT, S_PARM, REQBUFS(MMAP), QUERYBUF and
    mmap per buffer, QBUF each, STREAMON, then DQBUF/QBUF per frame."""
    cam = open_cam(fake)
    try:
        f = cam.latest(1.0)
        assert f.image.shape == (480, 640) and f.image.dtype == np.uint8 and seq_of(f) == 0
        log = fake.ioctls
        first = {r: log.index(r) for r in (S_FMT, S_PARM, REQBUFS, QUERYBUF, QBUF, STREAMON, DQBUF)}
        assert first[S_FMT] < first[S_PARM] < first[REQBUFS] < first[QUERYBUF] < first[QBUF] < first[STREAMON] \
            < first[DQBUF]
        assert log.count(QUERYBUF) == 4
        assert cam.describe()["negotiated"] == {"fourcc": "GREY", "width": 640, "height": 480, "fps": 100.0,
                                                "convert_rgb": 0.0}
    finally:
        cam.close()


def test_counter_is_the_driver_sequence_and_gaps_are_drops(fake):
    """uvcvideo (commit 'Generate discontinuous sequence numbers when frames are lost', Linux
    2.6.37): v4l2_buffer.sequence advances for every frame, so a gap of n is n lost frames."""
    cam = open_cam(fake)
    try:
        cam.latest(1.0)
        fake.emit(1)
        settle(fake, cam, 2)
        fake.lose(3)  # three frames discarded in the driver
        fake.emit(1)
        settle(fake, cam, 3)
        f = cam.latest(1.0)
        assert seq_of(f) == 5 and f.counter == 5
        assert cam.stats["dropped_frames"] == 3 and cam.unused_frames >= 3
    finally:
        cam.close()


def test_a_queue_that_filled_up_is_drained_to_the_newest_and_counted(fake):
    """vb2 with 4 buffers: while the reader is held off, 4 frames fill the 4 buffers and the next
    2 find none (dropped, sequence still advancing). The reader then dequeues all 4 at once,
    keeps the newest (sequence 4), gives 3 back unread; the drops are the sequence gap 4 -> 7."""
    cam = open_cam(fake)
    try:
        cam.latest(1.0)  # sequence 0, its buffer requeued
        fake.stalled = True
        fake.emit(6)  # sequences 1-4 fill the buffers, 5 and 6 are dropped
        assert fake.dropped_no_buffer == 2
        fake.stalled = False
        with fake.cond:
            fake.cond.notify_all()
        settle(fake, cam, 2)
        f = cam.latest(1.0)
        assert seq_of(f) == 4 and f.counter == 4
        assert cam.stats["queue_skipped_frames"] == 3
        fake.emit(1)  # sequence 7
        settle(fake, cam, 3)
        f = cam.latest(1.0)
        assert seq_of(f) == 7 and f.counter == 7 and cam.stats["dropped_frames"] == 2
    finally:
        cam.close()


def test_frames_that_waited_in_the_queue_are_stale_by_their_timestamp(fake):
    """The buffer timestamp (CLOCK_MONOTONIC, V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) is when the
    frame arrived in the driver; frames that waited 0.3 s in the queue are 0.3 s old when the
    reader gets them, so latest() with stale_after_s 0.2 refuses them though they just reached
    the reader thread."""
    cam = open_cam(fake, stale_after_s=0.2)
    try:
        cam.latest(1.0)
        fake.stalled = True
        t_before = time.monotonic()
        fake.emit(2)
        t_after = time.monotonic()
        time.sleep(0.3)
        fake.stalled = False
        with fake.cond:
            fake.cond.notify_all()
        settle(fake, cam, 2)
        with pytest.raises(DeviceTimeout, match=r"the newest frame from /dev/video0 is \d\.\d\d s old"):
            cam.latest(0.05)
        assert t_before <= cam._stream._latest.t_device_s <= t_after  # stamped on arrival in the driver
        fake.emit(1)
        f = cam.latest(1.0)
        assert seq_of(f) == 3 and f.t_host_s >= f.t_device_s
    finally:
        cam.close()


def test_error_buffers_are_skipped(fake):
    """V4L2_BUF_FLAG_ERROR (0x40): the buffer's data may be corrupt; it is given back unread."""
    cam = open_cam(fake)
    try:
        cam.latest(1.0)
        fake.error_next = 1
        fake.emit(1)
        fake.wait_dequeued()
        fake.emit(1)
        settle(fake, cam, 2)
        f = cam.latest(1.0)
        assert seq_of(f) == 2 and cam._stream.frames_received == 2
        assert cam.stats["dropped_frames"] == 1  # the errored frame is lost: its sequence number is a gap
    finally:
        cam.close()


def test_enospc_at_streamon_is_named(fake):
    """VIDIOC_STREAMON fails with ENOSPC when the USB controller lacks bandwidth (uvcvideo)."""
    fake.enospc = True
    with pytest.raises(DeviceError, match=r"ENOSPC.*USB bandwidth"):
        V4l2Camera(fake.path, "GREY", 640, 480, 100.0, **dict(OPTS, first_frame_timeout_s=0.3), exists=fake.exists,
                   capture_factory=lambda path, api: vs.V4l2MmapCapture(path, api, syscalls=fake))
    assert not fake.open_fds


def test_unplug_and_replug_reopens_and_restarts_the_sequence_without_phantom_drops(fake):
    cam = open_cam(fake, reconnect_timeout_s=2.0)
    try:
        cam.latest(1.0)
        fake.emit(2)
        settle(fake, cam, 3)
        before = cam.latest(1.0).counter
        fake.unplug()
        time.sleep(0.1)
        fake.replug()  # the reopened stream's first frame comes at STREAMON
        deadline = time.monotonic() + 2.0
        while cam.stats["reconnects"] < 1 or cam.stats["frames_received"] < 4:
            assert time.monotonic() < deadline, cam.stats
            time.sleep(0.005)
        f = cam.latest(1.0)
        assert f.counter == before + 1 and cam.stats["dropped_frames"] == 0
    finally:
        cam.close()
    assert not fake.open_fds


def test_unplugged_for_good_is_disconnected(fake):
    cam = open_cam(fake, reconnect_timeout_s=0.3)
    try:
        cam.latest(1.0)
        fake.unplug()
        with pytest.raises(DeviceDisconnected):
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                cam.latest(0.1)
                time.sleep(0.01)
    finally:
        cam.close()


def test_y16_thermal_stream_through_mmap():
    """A PureThermal Lepton 3.x (Y16 160 x 122) streamed by the mmap capture: temperatures from
    the raw little-endian words, drops from the sequence."""
    lep = FakeLepton(seed=3)
    fake = FakeV4l2Camera("/dev/video2", [Mode("Y16 ", 160, 122, 9.0)], lambda seq, mode: lep.frame(seq, mode))
    cam = open_purethermal("/dev/video2", **OPTS, exists=fake.exists,
                           capture_factory=lambda path, api: vs.V4l2MmapCapture(path, api, syscalls=fake))
    try:
        f = cam.latest(1.0)
        truth = lep.truth[0]
        np.testing.assert_allclose(f.temp_c, (truth["image_counts"].astype(np.float64) - 27315) / 100, atol=1e-4)
        fake.lose(2)
        fake.emit(1)
        fake.wait_dequeued()
        deadline = time.monotonic() + 2.0
        while cam.stats["frames_received"] < 2 and time.monotonic() < deadline:
            time.sleep(0.002)
        assert cam.stats["dropped_frames"] == 2
    finally:
        cam.close()


def test_sequence_gap_wraps_at_32_bits():
    """v4l2_buffer.sequence is a __u32."""
    assert vs.sequence_gap(5, 6) == 0 and vs.sequence_gap(5, 9) == 3
    assert vs.sequence_gap(0xFFFFFFFF, 0) == 0 and vs.sequence_gap(0xFFFFFFFE, 1) == 2


def test_frame_interval_for_a_rate():
    assert vs.interval_for_rate(50) == (1, 50) and vs.interval_for_rate(8.7) == (1000, 8700)
    with pytest.raises(ValueError):
        vs.interval_for_rate(0)
