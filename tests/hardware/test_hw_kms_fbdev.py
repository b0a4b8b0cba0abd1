"""DRM/KMS and fbdev image outputs on memory-mapped temporary files with faked ioctls: what
is scanned out is checked pixel by pixel, from the file, with the fake's own layout."""

import math
import struct
import time

import numpy as np
import pytest

from hardware.fbdev import FbdevOutput
from hardware.kms import KmsOutput, connector_name, parse_drm_events
from hwfake_drm import EVENT, FakeDrmCard, mode
from hwfake_fbdev import FakeFbdev
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout

T = 2.0  # deadline where the deadline is not what is tested (the test machine is shared)


def kms(card=None, **kw):
    card = card or FakeDrmCard()
    return card, KmsOutput(card.path, "HDMI-A-1", 1920, 1080, 60, syscalls=card, **kw)


def test_start_up_is_dark_full_range_and_on_the_right_crtc():
    card, out = kms()
    try:
        assert out.crtc_id == 41  # found through the encoder's possible_crtcs bitmask (index 1)
        assert card.crtc["mode"]["vrefresh"] == 60 and card.crtc["mode"]["type"] & 0x8  # the preferred mode
        assert card.broadcast == "Full"  # was "Automatic", which means limited for CEA modes
        assert not card.scanout().any()
        check = out.verify_dark()
        assert check.ok and check.buffer_zero and check.rgb_range == "full"
        assert out.describe()["timestamps"] == "CLOCK_MONOTONIC"
    finally:
        out.close()


def test_show_puts_exactly_the_image_on_screen_at_a_vblank():
    card, out = kms(FakeDrmCard(pitch_align=1024))  # a padded pitch: 8192 bytes for 1920 pixels
    try:
        rng = np.random.default_rng(0)
        img = rng.integers(0, 256, (1080, 1920), dtype=np.uint8)
        t0 = time.monotonic()
        shown = out.show(img, T)
        seen = card.scanout()
        np.testing.assert_array_equal(seen, img.astype(np.uint32) * 0x010101)  # XRGB8888 grey, X = 0
        assert t0 <= shown.t_flip_s <= time.monotonic() + 1e-3
        assert shown.t_flip_s / card.period_s == pytest.approx(round(shown.t_flip_s / card.period_s), abs=1e-3)
        second = out.show(np.zeros_like(img), T)
        assert second.sequence == shown.sequence + 1 and second.t_flip_s > shown.t_flip_s
        assert not card.scanout().any()
        mask = np.zeros((1080, 1920), bool)
        mask[100:200, 300:900] = True
        out.show(mask, T)
        seen = card.scanout()
        assert (seen[mask] == 0x00FFFFFF).all() and not seen[~mask].any()
        assert out.flips_done == 3 and card.flips == 3
    finally:
        out.close()


def test_dark_after_show():
    card, out = kms()
    try:
        out.show(np.full((1080, 1920), 200, np.uint8), T)
        assert card.scanout().any()
        out.dark(T)
        assert not card.scanout().any() and out.verify_dark().ok
    finally:
        out.close()


def test_a_flip_that_never_completes_times_out_and_dark_falls_back_to_a_modeset():
    card, out = kms()
    try:
        out.show(np.full((1080, 1920), 255, np.uint8), T)
        card.flip_never_completes = True
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeout, match="no page-flip event"):
            out.show(np.full((1080, 1920), 100, np.uint8), 0.1)
        assert time.monotonic() - t0 < 1.0
        card.flip_never_completes = False
        shown = out.dark(0.1)  # the stuck flip blocks flipping: dark sets the zero buffer directly
        assert math.isnan(shown.t_flip_s) and shown.sequence == -1
        assert not card.scanout().any()
    finally:
        out.close()


def test_busy_flips_and_an_unplugged_card_are_typed():
    card, out = kms()
    card.flip_ebusy = True
    with pytest.raises(DeviceError, match="EBUSY"):
        out.show(np.zeros((1080, 1920), np.uint8), 0.1)
    card.flip_ebusy = False
    card.gone = True
    with pytest.raises(DeviceDisconnected, match="went away"):
        out.show(np.zeros((1080, 1920), np.uint8), 0.1)
    out.close()


@pytest.mark.parametrize("card_kw, connector, match", [
    (dict(other_master=True), "HDMI-A-1", "another program"),
    (dict(connection=2), "HDMI-A-1", "is disconnected"),
    (dict(modes=[mode(1280, 720, 60, preferred=True), mode(1920, 1080, 30)]), "HDMI-A-1",
     r"does not offer 1920x1080@60 \(it offers: 1280x720@60, 1920x1080@30\)"),
    (dict(), "HDMI-A-2", r"no connector HDMI-A-2 \(it has: DP-1, HDMI-A-1\)"),
    (dict(broadcast_rgb="Limited 16:235", broadcast_rgb_stuck=True), "HDMI-A-1", "could not be set to 'Full'"),
])
def test_start_up_failures_say_why(card_kw, connector, match):
    card = FakeDrmCard(**card_kw)
    with pytest.raises(DeviceError, match=match):
        KmsOutput(card.path, connector, syscalls=card)
    assert not card.master  # released on failure


def test_range_unknown_without_the_property_and_unchecked_when_allowed():
    card, out = kms(FakeDrmCard(broadcast_rgb=None))
    assert out.verify_dark().ok and out.verify_dark().rgb_range.startswith("unknown")
    out.close()
    card = FakeDrmCard(broadcast_rgb="Limited 16:235", broadcast_rgb_stuck=True)
    out = KmsOutput(card.path, "HDMI-A-1", syscalls=card, require_full_range=False)
    assert out.verify_dark().rgb_range == "limited 16:235"
    out.close()


def test_close_releases_everything():
    card, out = kms()
    out.close()
    assert card.fbs == {} and card.dumbs == {} and not card.master and card.log[-1] == "close"
    out.close()  # idempotent


def test_missing_card():
    with pytest.raises(DeviceDisconnected, match="no DRM card /dev/dri/card1"):
        KmsOutput("/dev/dri/card1", "HDMI-A-1", syscalls=FakeDrmCard())


def test_event_parsing():
    flip = EVENT.pack(2, 32, 7, 12, 500_000, 99, 41)
    vbl = EVENT.pack(1, 32, 8, 13, 0, 100, 41)
    other = struct.pack("<II", 0x80000000, 12) + b"\x00" * 4
    events = parse_drm_events(flip + other + vbl)
    assert [(e.type, e.user_data, e.sequence) for e in events] == [(2, 7, 99), (1, 8, 100)]
    assert events[0].t_s == pytest.approx(12.5)
    with pytest.raises(ValueError, match="claims length"):
        parse_drm_events(flip[:20])
    assert (connector_name(11, 1) == "HDMI-A-1" and connector_name(10, 2) == "DP-2"
            and connector_name(99, 1) == "Unknown-1")


@pytest.mark.parametrize("bpp, shifts", [(32, (0, 0, 0)), (24, (0, 0, 0)), (16, (3, 2, 3))])
def test_fbdev_writes_grey_in_the_reported_layout(bpp, shifts):
    fb = FakeFbdev(bpp=bpp, width=640, height=480, line_pad=96, yoffset=16)
    out = FbdevOutput(fb.path, 640, 480, syscalls=fb)
    try:
        assert out.verify_dark().ok and out.verify_dark().rgb_range.startswith("unknown")
        img = np.random.default_rng(1).integers(0, 256, (480, 640), dtype=np.uint8)
        shown = out.show(img, 0.1)
        assert math.isnan(shown.t_flip_s) and shown.sequence == -1
        ch = fb.channels()
        for c, s in enumerate(shifts):
            np.testing.assert_array_equal(ch[..., c], img >> s)
        assert fb.padding_untouched()
        out.show(np.ones((480, 640), bool), 0.1)
        assert (fb.channels()[..., 0] == (255 >> shifts[0])).all()
        out.dark(0.1)
        assert not fb.channels().any() and out.verify_dark().buffer_zero
        assert fb.blank_calls == [0]  # unblanked at start
    finally:
        out.close()


def test_fbdev_refuses_a_wrong_mode_or_visual():
    with pytest.raises(DeviceError, match="is 1280x720, the rig asks for 1920x1080"):
        FbdevOutput("/dev/fb0", syscalls=FakeFbdev(width=1280, height=720))
    with pytest.raises(DeviceError, match="unsupported framebuffer type"):
        FbdevOutput("/dev/fb0", 1920, 1080, syscalls=FakeFbdev(visual=3))  # pseudo-colour
    with pytest.raises(DeviceDisconnected):
        FbdevOutput("/dev/fb1", syscalls=FakeFbdev())


def test_wrong_image_shapes_are_value_errors():
    card, out = kms()
    with pytest.raises(ValueError, match="shape"):
        out.show(np.zeros((1080, 1919), np.uint8), 0.1)
    with pytest.raises(ValueError, match="dtype"):
        out.show(np.zeros((1080, 1920), np.float32), 0.1)
    out.close()


def test_set_master_eacces_is_not_blamed_on_another_program():
    """Linux drivers/gpu/drm/drm_auth.c, drm_setmaster_ioctl / drm_master_check_perm (since
    5.8): a caller without CAP_SYS_ADMIN gets EACCES unless its file was master before (it is
    when opened while no other program held the card); EBUSY means another file is master."""
    card = FakeDrmCard()
    card.unprivileged_never_master = True
    with pytest.raises(DeviceError) as err:
        KmsOutput(card.path, "HDMI-A-1", syscalls=card)
    text = str(err.value)
    assert "EACCES" in text and "not root" in text and "CAP_SYS_ADMIN" in text and "5.8" in text
    assert "is master of this card" not in text
    card = FakeDrmCard(other_master=True)
    with pytest.raises(DeviceError, match=r"EBUSY.*another program .* is master of this card"):
        KmsOutput(card.path, "HDMI-A-1", syscalls=card)
