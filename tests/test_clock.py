import time

from labctl.clock import VirtualClock, WallClock


def test_virtual_clock_jumps_without_waiting():
    c = VirtualClock()
    t = time.monotonic()
    c.sleep_until(1000.0)
    # (a wall-clock wait would take 1000 s; 10 s leaves room for any stall of a loaded machine)
    assert c.now_s() == 1000.0 and time.monotonic() - t < 10.0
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


def test_paced_clock_counts_from_its_first_sleep_not_from_its_construction():
    # building a rig (compiling, loading) may take long before the run starts: a paced clock
    # must not race through the first seconds of the run to catch up with it
    c = VirtualClock(paced=True)
    time.sleep(0.3)
    c.sleep_until(0.0001)  # the first sleep anchors virtual to wall time
    t0 = time.monotonic()
    c.sleep_until(0.2001)
    assert time.monotonic() - t0 >= 0.19
