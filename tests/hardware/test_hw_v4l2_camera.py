"""The visible camera against the fake UVC camera: mode negotiation, latest-frame reading,
timestamps and counters, dropped and unused frames, flattened frames, disconnects, ENOSPC."""

import threading
import time

import numpy as np
import pytest

from hardware.uvc_capture import fourcc_code, fourcc_text, raw_frame_to_array, FrameFormatError
from hardware.v4l2_camera import V4l2Camera
from hwfake_capture import FakeUvcDevice, Mode
from labctl.devices import VisibleCamera
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout

MODES = [Mode("GREY", 1920, 1080, 50.0), Mode("GREY", 1920, 1080, 30.0), Mode("GREY", 640, 480, 100.0),
         Mode("YUYV", 640, 480, 30.0), Mode("Y16 ", 640, 480, 30.0)]
FAST = dict(open_timeout_s=1.0, first_frame_timeout_s=1.0, read_timeout_s=0.1, reconnect_timeout_s=0.6)


def small_frame(k, mode):
    """Frames whose content encodes k, at a reduced size (the tests need content, not pixels)."""
    if mode.fourcc == "Y16 ":
        return np.full((mode.height, mode.width), 1000 + k, np.uint16)
    if mode.fourcc == "YUYV":
        out = np.full((mode.height, mode.width, 2), 77, np.uint8)
        out[:, :, 0] = k % 256
        return out
    img = np.zeros((mode.height, mode.width), np.uint8)
    img[0, 0] = k % 256
    img[-1, -1] = (k // 256) % 256
    return img


def open_cam(dev, fourcc="GREY", w=640, h=480, fps=100.0, **kw):
    opts = dict(FAST, capture_factory=dev.open, exists=dev.exists)
    opts.update(kw)
    return V4l2Camera(dev.path, fourcc, w, h, fps, **opts)


@pytest.fixture
def dev():
    return FakeUvcDevice("/dev/video0", MODES, small_frame)


def frame_k(frame):
    return int(frame.image[0, 0]) + 256 * int(frame.image[-1, -1])


def test_fourcc_codes_match_opencv_and_v4l2():
    import cv2

    for text in ("GREY", "Y16 ", "YUYV", "MJPG"):
        assert fourcc_code(text) == cv2.VideoWriter_fourcc(*text)
        assert fourcc_text(fourcc_code(text)) == text
    assert fourcc_code("GREY") == 0x59455247  # V4L2_PIX_FMT_GREY


def test_opens_at_the_requested_mode_and_satisfies_the_protocol(dev):
    cam = open_cam(dev)
    try:
        assert isinstance(cam, VisibleCamera)
        assert cam.size_px == (640, 480)
        assert cam.describe()["negotiated"] == {"fourcc": "GREY", "width": 640, "height": 480, "fps": 100.0,
                                                "convert_rgb": 0.0}
        f = cam.latest(1.0)
        assert f.image.shape == (480, 640) and f.image.dtype == np.uint8
        assert not f.image.flags.writeable
    finally:
        cam.close()


def test_properties_are_set_in_the_order_that_survives_the_stream_reset(dev):
    cam = open_cam(dev)
    cam.close()
    props = [p for p, _ in dev.captures[0].set_log]
    # FOURCC, W, H, FPS, CONVERT
    assert props.index(6) < props.index(3) < props.index(4) < props.index(5) < props.index(16)


def test_the_fake_models_the_convert_rgb_ordering_pitfall(dev):
    """Setting CONVERT_RGB before FOURCC gives colour frames: the driver's order matters."""
    cap = dev.open(dev.path, 200)
    cap.set(16, 0)
    cap.set(6, fourcc_code("GREY"))
    cap.set(3, 640)
    cap.set(4, 480)
    ok, frame = cap.read()
    assert ok and frame.shape == (480, 640, 3)
    with pytest.raises(FrameFormatError, match="CONVERT_RGB"):
        raw_frame_to_array(frame, "GREY", 640, 480)


@pytest.mark.parametrize("want, problem", [
    (("GREY", 1280, 720, 50.0), "size 640x480"),       # no 1280x720: the driver picks the nearest size
    (("GREY", 1920, 1080, 60.0), "50 fps"),            # no 60 fps
    (("MJPG", 640, 480, 30.0), "FOURCC 'GREY'"),       # no MJPG at all
])
def test_a_silently_substituted_mode_is_a_clear_error(dev, want, problem):
    with pytest.raises(DeviceError) as err:
        open_cam(dev, *want)
    msg = str(err.value)
    assert problem in msg and "asked for" in msg and "/dev/video0" in msg


def test_latest_returns_the_newest_frame_and_counts_the_unused(dev):
    cam = open_cam(dev)
    try:
        first = cam.latest(1.0)
        assert frame_k(first) == 0 and first.counter == 0
        dev.emit(5, wait_consumed=True)
        dev.wait_consumed(6)
        time.sleep(0.02)
        f = cam.latest(1.0)
        assert frame_k(f) == 5 and f.counter == 5
        assert cam.unused_frames == 4  # frames 1-4 replaced before anyone asked
        # timestamps are the buffers' device timestamps, 10 ms apart at 100 fps
        assert f.t_device_s == pytest.approx((dev.t0_ms + 5 * 10.0) / 1000.0)
        assert f.t_host_s >= first.t_host_s
        again = cam.latest(1.0)  # nothing new: the same frame, not a stale queue
        assert again is f and cam.unused_frames == 4
    finally:
        cam.close()


def test_an_on_demand_reader_gets_stale_buffers_the_driver_does_not(dev):
    # Naive: read only when needed. The queue holds the 4 oldest frames; frames after are dropped.
    cap = dev.open(dev.path, 200)
    for prop, v in ((6, fourcc_code("GREY")), (3, 640), (4, 480), (5, 100), (16, 0)):
        cap.set(prop, v)
    with dev.cond:
        dev.streaming = cap  # streaming, but nobody dequeues until the loop asks
    dev.emit(10)
    ok, frame = cap.read()
    assert ok and frame[0, 0] == 0  # frame 0 while frame 9 is the newest: 9 periods stale
    assert dev.dropped == 6
    cap.release()
    # The driver drains continuously, so the newest frame is what it returns.
    dev2 = FakeUvcDevice("/dev/video0", MODES, small_frame)
    cam = open_cam(dev2)
    try:
        for _ in range(10):
            dev2.emit(1, wait_consumed=True)
        dev2.wait_consumed(11)
        time.sleep(0.02)
        assert frame_k(cam.latest(1.0)) == 10
    finally:
        cam.close()


def test_frames_dropped_by_the_driver_show_as_counter_gaps(dev):
    cam = open_cam(dev)
    try:
        cam.latest(1.0)
        dev.stalled = True  # the reader cannot dequeue: the queue fills, later frames drop
        dev.emit(10)
        assert dev.dropped == 6
        dev.stalled = False
        dev.wait_consumed(5)
        dev.emit(1, wait_consumed=True)
        dev.wait_consumed(6)
        time.sleep(0.02)
        f = cam.latest(1.0)
        assert frame_k(f) == 11 and f.counter == 11  # the counter counts device frames
        assert cam.stats["dropped_frames"] == 6
        assert cam.unused_frames == 6 + 4  # 6 dropped + frames 1-4 superseded unread
    finally:
        cam.close()


@pytest.mark.parametrize("layout", ["flat_words", "flat_bytes"])
def test_flattened_raw_frames_are_reshaped(layout):
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame, layout=layout)
    cam = open_cam(dev)
    try:
        dev.emit(3, wait_consumed=True)
        dev.wait_consumed(4)
        time.sleep(0.02)
        f = cam.latest(1.0)
        assert f.image.shape == (480, 640) and frame_k(f) == 3
    finally:
        cam.close()


@pytest.mark.parametrize("layout", ["2d", "flat_words", "flat_bytes"])
def test_y16_and_yuyv_visible_modes(layout):
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame, layout=layout)
    cam = open_cam(dev, "Y16", 640, 480, 30.0)
    try:
        f = cam.latest(1.0)
        assert f.image.dtype == np.uint16 and f.image.shape == (480, 640) and int(f.image[3, 3]) == 1000
    finally:
        cam.close()
    cam = open_cam(FakeUvcDevice("/dev/video0", MODES, small_frame, layout=layout), "YUYV", 640, 480, 30.0)
    try:
        f = cam.latest(1.0)
        assert f.image.dtype == np.uint8 and f.image.shape == (480, 640) and int(f.image[5, 5]) == 0
    finally:
        cam.close()


def test_wrong_sized_frames_are_rejected():
    with pytest.raises(FrameFormatError, match="GREY frame has 100 bytes"):
        raw_frame_to_array(np.zeros((1, 100), np.uint8), "GREY", 640, 480)
    with pytest.raises(FrameFormatError, match="Y16 frame"):
        raw_frame_to_array(np.zeros((480, 640), np.uint8), "Y16 ", 640, 480)


def test_only_the_reader_thread_touches_the_capture_object(dev):
    cam = open_cam(dev)
    dev.emit(3, wait_consumed=True)
    cam.latest(1.0)
    cam.close()
    assert len(dev.captures[0].threads) == 1
    assert threading.get_ident() not in dev.captures[0].threads
    assert dev.captures[0].released


def test_a_stalled_camera_times_out_instead_of_hanging(dev):
    cam = open_cam(dev, stale_after_s=0.05)
    try:
        cam.latest(1.0)
        dev.stalled = True
        time.sleep(0.08)
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout, match="old"):
            cam.latest(0.1)
        assert time.monotonic() - t0 < 1.5  # the fake read blocks until its read timeout
    finally:
        cam.close()


def test_reconnects_after_an_unplug_and_keeps_counting(dev):
    cam = open_cam(dev, reconnect_timeout_s=2.0)
    try:
        cam.latest(1.0)
        dev.emit(2, wait_consumed=True)
        dev.unplug()
        time.sleep(0.1)
        dev.replug()  # the new capture sends a frame as soon as it streams
        deadline = time.monotonic() + 2.0
        while cam.stats["reconnects"] == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cam.stats["reconnects"] == 1
        f = cam.latest(1.0)
        assert f.counter == 3  # +1 across the reconnect, no phantom drops
        assert len(dev.captures) == 2 and dev.captures[0].released
    finally:
        cam.close()


def test_a_device_that_does_not_come_back_is_disconnected(dev):
    cam = open_cam(dev, reconnect_timeout_s=0.3, stale_after_s=0.05)
    try:
        cam.latest(1.0)
        dev.unplug()
        time.sleep(0.1)  # the last frame is now stale, so latest() waits for a new one
        with pytest.raises(DeviceDisconnected, match="could not be reopened within 0.3 s"):
            cam.latest(3.0)  # returns as soon as the reader gives up
    finally:
        cam.close()


def test_enospc_at_stream_start_is_named():
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame)
    dev.enospc = True
    t0 = time.monotonic()
    with pytest.raises(DeviceError) as err:
        open_cam(dev, first_frame_timeout_s=0.3)
    assert time.monotonic() - t0 >= 0.3  # retried until the first-frame deadline, not at the first failure
    assert "ENOSPC" in str(err.value) and "USB bandwidth" in str(err.value) and "/dev/video0" in str(err.value)


def test_missing_and_unopenable_devices():
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame)
    dev.present = False
    with pytest.raises(DeviceDisconnected, match="no such device /dev/video0"):
        open_cam(dev)
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame)
    dev.open_fails = True
    with pytest.raises(DeviceError, match="could not open /dev/video0"):
        open_cam(dev)


def test_a_slow_first_frame_is_not_mistaken_for_enospc():
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame)
    dev.frames_at_stream_start = 0
    threading.Timer(0.3, dev.emit).start()  # the first exposure takes 0.3 s; reads time out at 0.1 s
    cam = open_cam(dev, first_frame_timeout_s=2.0)
    try:
        assert frame_k(cam.latest(1.0)) == 0
    finally:
        cam.close()


def test_no_first_frame_is_a_timeout():
    dev = FakeUvcDevice("/dev/video0", MODES, small_frame)
    dev.frames_at_stream_start = 0
    t0 = time.monotonic()
    with pytest.raises(DeviceError):
        open_cam(dev, open_timeout_s=0.2, first_frame_timeout_s=0.2, read_timeout_s=0.1)
    assert time.monotonic() - t0 < 2.0


def test_property_ids_match_the_installed_opencv():
    import cv2

    from hardware import uvc_capture as u

    for name in ("CAP_V4L2", "CAP_PROP_POS_MSEC", "CAP_PROP_FRAME_WIDTH", "CAP_PROP_FRAME_HEIGHT", "CAP_PROP_FPS",
                 "CAP_PROP_FOURCC", "CAP_PROP_CONVERT_RGB", "CAP_PROP_BUFFERSIZE", "CAP_PROP_READ_TIMEOUT_MSEC"):
        assert getattr(u, name) == getattr(cv2, name), name


def test_a_real_opencv_capture_on_a_missing_device_fails_cleanly():
    """The real cv2.VideoCapture (no fake): a node that does not exist is a clear error."""
    with pytest.raises(DeviceDisconnected, match="no such device /dev/video97"):
        V4l2Camera("/dev/video97", "GREY", 640, 480, 30, open_timeout_s=1.0, first_frame_timeout_s=0.5)


def test_the_real_mmap_capture_on_a_file_that_is_not_a_camera(tmp_path):
    """The default capture on the real system calls: VIDIOC_QUERYCAP on a regular file fails
    with ENOTTY, which is named."""
    fake_node = tmp_path / "video0"
    fake_node.write_bytes(b"\0" * 64)
    with pytest.raises(DeviceError, match=r"not? .*V4L2 streaming capture device: ENOTTY|ENOTTY"):
        V4l2Camera(str(fake_node), "GREY", 640, 480, 30, open_timeout_s=2.0, first_frame_timeout_s=0.5)


def test_a_real_opencv_capture_on_a_file_that_is_not_a_camera(tmp_path):
    import cv2

    fake_node = tmp_path / "video0"
    fake_node.write_bytes(b"\0" * 64)
    with pytest.raises(DeviceError, match="could not open"):
        V4l2Camera(str(fake_node), "GREY", 640, 480, 30, open_timeout_s=2.0, first_frame_timeout_s=0.5,
                   capture_factory=cv2.VideoCapture)


def test_frame_sink_sees_every_frame_latest_skips(dev):
    got = []
    cam = open_cam(dev)
    try:
        cam.latest(1.0)
        cam.set_frame_sink(got.append)
        dev.emit(5, wait_consumed=True)
        dev.wait_consumed(6)
        time.sleep(0.02)
        assert cam.latest(1.0).counter == 5
        assert [f.counter for f in got] == [1, 2, 3, 4, 5]  # the high-rate stream misses none
        cam.set_frame_sink(None)
        dev.emit(1, wait_consumed=True)
        time.sleep(0.02)
        assert len(got) == 5
    finally:
        cam.close()
