"""The composed projector (KMS output + DLPC347x control) on the fake card and the fake bus:
dark at start-up, LEDs only after a lit image is on screen, dark on every fault and at exit."""

import time

import numpy as np
import pytest

from hardware import dlpc347x as d
from hardware.dlpc_control import Dlpc347xControl
from hardware.i2c import I2cDevice
from hardware.kms import DarkCheck, KmsOutput
from hardware.projector import DmdProjector, _dark_all_at_exit
from hwfake_drm import FakeDrmCard
from hwfake_i2c import FakeDlpc347x, FakeI2cSyscalls
from labctl.devices import Projector
from labctl.errors import DeviceError, DeviceTimeout

H, W = 1080, 1920
T = 2.0  # show() deadline where the deadline is not what is tested


def build(led=(0, 0, 1000), dlpc_id=0x0B, card=None, dlpc=None):
    card = card or FakeDrmCard()
    dlpc = dlpc or FakeDlpc347x(dlpc_id)
    bus = FakeI2cSyscalls({0x1B: dlpc})
    out = KmsOutput(card.path, "HDMI-A-1", syscalls=card)
    # generous deadlines: the machine running the tests is shared; the deadlines themselves are
    # tested where a fake hangs
    ctl = Dlpc347xControl(I2cDevice("/dev/i2c-1", 0x1B, name="projector", syscalls=bus), timeout_s=1.0,
                          settle_s=0.5)
    return card, dlpc, bus, DmdProjector(out, ctl, d.LedCurrent(*led), dark_timeout_s=0.3)


def lit_image():
    img = np.zeros((H, W), np.uint8)
    img[500:600, 100:1800] = 255
    return img


def test_start_up_leaves_it_dark_and_configured():
    card, dlpc, bus, proj = build()
    try:
        assert isinstance(proj, Projector) and proj.size_px == (W, H)
        assert not dlpc.emitting and dlpc.curtain_on and not card.scanout().any()
        assert proj.report["controller"] == "DLPC3478" and proj.report["dark_check"]["ok"]
        assert proj.report["dark_check"]["rgb_range"] == "full"
        assert proj.report["led_current"] == (0, 0, 1000) and proj.report["temperature_c"] == pytest.approx(35.2)
        assert not proj.lit
    finally:
        proj.close()


def test_leds_come_on_only_after_a_lit_image_is_on_screen():
    card, dlpc, bus, proj = build()
    seen_when_enabled = []
    original = dlpc.write

    def spy(data):
        if data[0] == 0x52 and data[1]:
            seen_when_enabled.append(card.scanout().copy())
        original(data)

    dlpc.write = spy
    try:
        proj.show(np.zeros((H, W), np.uint8), T)
        assert not dlpc.emitting and not proj.lit  # an all-dark image does not light anything
        img = lit_image()
        shown = proj.show(img, T)
        assert dlpc.leds == (False, False, True)  # only the LED with a non-zero current
        assert dlpc.emitting and proj.lit and shown.sequence > 0
        assert len(seen_when_enabled) == 1
        np.testing.assert_array_equal(seen_when_enabled[0], img.astype(np.uint32) * 0x010101)
        proj.show(img, T)
        assert len(seen_when_enabled) == 1  # no LED traffic per frame
    finally:
        proj.close()


def test_dark_turns_everything_off():
    card, dlpc, bus, proj = build()
    try:
        proj.show(lit_image(), T)
        proj.dark()
        assert not dlpc.emitting and dlpc.leds == (False, False, False) and dlpc.curtain_on
        assert not card.scanout().any() and not proj.lit and proj.last_dark_errors == []
        assert proj.verify_dark() == {"leds": (False, False, False), "buffer_zero": True}
        proj.show(lit_image(), T)  # and it lights again
        assert dlpc.emitting
    finally:
        proj.close()


def test_a_flip_timeout_darkens_before_the_error_propagates():
    card, dlpc, bus, proj = build()
    try:
        proj.show(lit_image(), T)
        card.flip_never_completes = True
        with pytest.raises(DeviceTimeout):
            proj.show(lit_image(), 0.05)
        assert not dlpc.emitting and not card.scanout().any()
    finally:
        card.flip_never_completes = False
        proj.close()


def test_an_i2c_fault_while_lighting_darkens_the_image():
    card, dlpc, bus, proj = build()
    try:
        bus.fault(0x16, "nack")  # the curtain-off write fails
        with pytest.raises(DeviceError, match="no ACK"):
            proj.show(lit_image(), T)
        assert not card.scanout().any() and not dlpc.emitting
    finally:
        proj.close()


def test_a_bad_image_is_a_value_error_after_darkening():
    card, dlpc, bus, proj = build()
    try:
        proj.show(lit_image(), T)
        with pytest.raises(ValueError, match="shape"):
            proj.show(np.zeros((H, W - 1), np.uint8), T)
        assert not dlpc.emitting and not card.scanout().any()
    finally:
        proj.close()


def test_dark_never_raises_and_is_bounded_even_with_both_channels_broken():
    card, dlpc, bus, proj = build()
    proj.show(lit_image(), T)
    bus.fault(0x52, "hang")
    card.gone = True
    t0 = time.monotonic()
    proj.dark()
    assert time.monotonic() - t0 < 2.0  # the fake bus hangs for 5 s: dark() gave up on it
    assert any(e.startswith("LEDs off") for e in proj.last_dark_errors)
    assert any(e.startswith("image") for e in proj.last_dark_errors)
    card.gone = False  # the card is back, the bus is still hung
    with pytest.raises(DeviceError, match="darkness is not confirmed"):
        proj.close()
    assert card.disabled_while_lit is False  # the image side did go dark before release
    bus.release.set()


def test_close_is_dark_verified_and_final():
    card, dlpc, bus, proj = build()
    proj.show(lit_image(), T)
    proj.close()
    assert not dlpc.emitting and card.fbs == {} and not card.master and bus.fds_open == 0
    assert card.disabled_while_lit is False
    with pytest.raises(DeviceError, match="closed"):
        proj.show(lit_image(), T)
    proj.close()  # idempotent


def test_wrong_controller_at_start_up_releases_and_stays_dark():
    card = FakeDrmCard()
    dlpc = FakeDlpc347x(0x05)
    with pytest.raises(DeviceError, match="DLPC3438"):
        build(card=card, dlpc=dlpc)
    assert not card.master and card.fbs == {}
    assert dlpc.leds == (False, False, False)  # the failing start-up still switched the LEDs off


class NotDarkOutput:
    kind = "fake"
    size_px = (W, H)

    def __init__(self):
        self.closed = False
        self.darkened = 0

    def describe(self):
        return {"kind": "fake"}

    def verify_dark(self):
        return DarkCheck(ok=False, buffer_zero=False, rgb_range="limited", details={})

    def dark(self, timeout_s):
        self.darkened += 1

    def show(self, image, timeout_s):
        raise AssertionError("must not be called")

    def close(self):
        self.closed = True


def test_an_output_that_is_not_verifiably_dark_is_refused():
    out = NotDarkOutput()
    with pytest.raises(DeviceError, match="not verifiably dark"):
        DmdProjector(out, None, d.LedCurrent(0, 0, 0))
    assert out.darkened == 1 and out.closed


def test_without_a_control_channel_only_the_image_is_switched():
    card = FakeDrmCard()
    proj = DmdProjector(KmsOutput(card.path, "HDMI-A-1", syscalls=card), None, d.LedCurrent(0, 0, 0))
    try:
        assert "cannot be switched off" in proj.report["control"]
        proj.show(lit_image(), T)
        assert card.scanout().any() and not proj.lit
        proj.dark()
        assert not card.scanout().any()
    finally:
        proj.close()


def test_interpreter_exit_darkens_open_projectors():
    card, dlpc, bus, proj = build()
    proj.show(lit_image(), T)
    _dark_all_at_exit()
    assert not dlpc.emitting and not card.scanout().any()
    proj.close()
