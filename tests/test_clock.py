import time

from labctl.clock import VirtualClock, WallClock


def test_virtual_clock_jumps_without_waiting():
    c = VirtualClock()
    t = time.monotonic()
    c.sleep_until(1000.0)
    assert c.now_s() == 1000.0 and time.monotonic() - t < 0.1
    c.sleep_until(10.0)  # the past: no change
    assert c.now_s() == 1000.0


def test_paced_virtual_clock_follows_wall_time():
    c = VirtualClock(paced=True)
    t = time.monotonic()
    c.sleep_until(0.05)
    assert time.monotonic() - t >= 0.045


def test_wall_clock_sleeps():
    c = WallClock()
    t0 = c.now_s()
    c.sleep_until(t0 + 0.02)
    assert c.now_s() >= t0 + 0.02
