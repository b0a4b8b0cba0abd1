"""i2c-dev transport and DLPC347x control against the fake bus: the bytes on the wire, the
transaction shapes, every fault mapped to a typed error, deadlines, verified settings."""

import errno
import time

import pytest

from hardware import dlpc347x as d
from hardware.dlpc_control import Dlpc347xControl
from hardware.i2c import I2cDevice
from hwfake_i2c import FakeDlpc347x, FakeI2cSyscalls
from labctl.errors import DeviceDisconnected, DeviceError, DeviceTimeout


def make(repeated_start=False, controller_id=0x0B, address=0x1B, timeout_s=1.0, **kw):
    dlpc = FakeDlpc347x(controller_id)
    sys_ = FakeI2cSyscalls({0x1B: dlpc}, **kw)
    bus = I2cDevice("/dev/i2c-1", address, name="projector", repeated_start=repeated_start, syscalls=sys_)
    return dlpc, sys_, bus, Dlpc347xControl(bus, timeout_s=timeout_s, settle_s=0.3)


def test_a_write_is_one_message_with_the_command_bytes():
    dlpc, sys_, bus, ctl = make()
    ctl.write(d.write_led_current(0, 0, 1000), "LED current")
    assert sys_.rdwr_calls[-1] == [("w", 0x1B, bytes.fromhex("54 00 00 00 00 e8 03"))]
    assert dlpc.regs[0x54] == bytes.fromhex("00 00 00 00 e8 03")
    assert sys_.settings == {}  # the adapter's timeout and retries are left alone unless asked
    bus.close()
    assert sys_.fds_open == 0


def test_reads_as_two_transactions_or_with_a_repeated_start():
    dlpc, sys_, bus, ctl = make()
    assert ctl.controller_id() == "DLPC3478"
    assert sys_.rdwr_calls[-2:] == [[("w", 0x1B, b"\xd4")], [("r", 0x1B, 1, b"\x0b")]]
    bus.close()
    dlpc, sys_, bus, ctl = make(repeated_start=True)
    assert ctl.temperature_c() == pytest.approx(35.2)
    assert sys_.rdwr_calls[-1] == [("w", 0x1B, b"\xd6"), ("r", 0x1B, 2, bytes.fromhex("60 01"))]
    bus.close()


def test_nack_timeout_and_unplug_are_typed():
    dlpc, sys_, bus, ctl = make()
    sys_.fault(0xD4, "nack", "timeout", "gone", "eio")
    with pytest.raises(DeviceError, match="no ACK"):
        ctl.controller_id()
    with pytest.raises(DeviceTimeout, match="adapter timed out"):
        ctl.controller_id()
    with pytest.raises(DeviceDisconnected, match="bus went away"):
        ctl.controller_id()
    with pytest.raises(DeviceError, match="EIO"):
        ctl.controller_id()
    assert ctl.controller_id() == "DLPC3478"
    bus.close()


def test_wrong_address_is_a_nack_naming_the_address():
    dlpc, sys_, bus, ctl = make(address=0x1A)
    with pytest.raises(DeviceError) as err:
        ctl.controller_id()
    assert "0x1A" in str(err.value) and "no ACK" in str(err.value)
    bus.close()


def test_a_hung_bus_returns_within_the_deadline_and_fails_fast_until_it_recovers():
    dlpc, sys_, bus, ctl = make(timeout_s=1.0)
    sys_.fault(0xD4, "hang")  # the fake ioctl blocks for 5 s unless released
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="no answer"):
        ctl.controller_id()
    assert 1.0 <= time.monotonic() - t0 < 3.0
    # failing fast: well inside the 1 s a second wait for the deadline would take, whatever
    # the machine's load
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="still blocked"):
        ctl.temperature_c()
    assert time.monotonic() - t0 < 0.5
    sys_.release.set()
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        try:
            assert ctl.controller_id() == "DLPC3478"
            break
        except DeviceTimeout:
            time.sleep(0.01)
    else:
        pytest.fail("the bus did not recover after the hang ended")
    bus.close()


def test_open_errors_and_smbus_only_adapters():
    sys_ = FakeI2cSyscalls({})
    with pytest.raises(DeviceDisconnected, match="no I2C bus /dev/i2c-7"):
        I2cDevice("/dev/i2c-7", 0x1B, syscalls=sys_)
    sys_.open_error = errno.EACCES
    with pytest.raises(DeviceError, match="permission denied"):
        I2cDevice("/dev/i2c-1", 0x1B, syscalls=sys_)
    smbus = FakeI2cSyscalls({}, funcs=0x0EFF0008)  # no I2C_FUNC_I2C
    with pytest.raises(DeviceError, match="SMBus only"):
        I2cDevice("/dev/i2c-1", 0x1B, syscalls=smbus)
    assert smbus.fds_open == 0
    with pytest.raises(ValueError):
        I2cDevice("/dev/i2c-1", 0x80, syscalls=FakeI2cSyscalls({}))


def test_configure_from_the_power_up_state():
    dlpc, sys_, bus, ctl = make()
    assert dlpc.emitting and dlpc.regs[0x50] == b"\x01"  # power-up: LEDs on, CAIC automatic
    assert ctl.check_identity() == "DLPC3478"
    report = ctl.configure_fixed_irradiance(d.LedCurrent(0, 0, 1000))
    writes = [e[1] for e in dlpc.log if e[0] == "w" and e[1][0] in (0x05, 0x16, 0x1A, 0x50, 0x52, 0x54, 0x80, 0x84)]
    assert writes[0] == b"\x52\x00"  # the very first thing written: LEDs off
    assert dlpc.leds == (False, False, False) and dlpc.curtain_on and not dlpc.emitting
    assert dlpc.regs[0x05] == b"\x00" and dlpc.regs[0x50] == b"\x00" and dlpc.regs[0x1A] == b"\x00"
    assert dlpc.regs[0x80][0] & 0x3 == 0 and dlpc.regs[0x84] == bytes.fromhex("00 1f 00")
    assert dlpc.regs[0x54] == bytes.fromhex("00 00 00 00 e8 03")
    assert report["led_current"] == (0, 0, 1000) and report["led_max_current"] == (0, 0, 1023)
    bus.close()


def test_a_setting_that_does_not_stick_is_an_error():
    dlpc, sys_, bus, ctl = make()
    sys_.fault(0x50, "ignore", "ignore", "ignore", "ignore", "ignore")
    with pytest.raises(DeviceError, match="LED control method reads back"):
        ctl.set_led_control_method(d.LedControlMethod.MANUAL)
    bus.close()


def test_wrong_controller_current_above_maximum_and_flagged_commands():
    dlpc, sys_, bus, ctl = make(controller_id=0x05)
    with pytest.raises(DeviceError, match="DLPC3438"):
        ctl.check_identity()
    bus.close()
    dlpc, sys_, bus, ctl = make()
    with pytest.raises(DeviceError, match="exceeds the board maximum"):
        ctl.configure_fixed_irradiance(d.LedCurrent(0, 0, 2000))
    dlpc.write(b"\x99")  # an opcode the controller does not know
    with pytest.raises(DeviceError, match="invalid command, aborted opcode 0x99"):
        ctl.check_communication()
    bus.close()


def test_status_errors_fail_the_identity_check():
    dlpc, sys_, bus, ctl = make()
    dlpc.short_status = 0b0000_1001  # initialised, system error, boot application
    with pytest.raises(DeviceError, match="system error"):
        ctl.check_identity()
    bus.close()


def test_a_garbled_reply_is_a_device_error():
    dlpc, sys_, bus, ctl = make()
    dlpc.controller_id = 0x0D
    with pytest.raises(DeviceError, match="bad reply"):
        ctl.controller_id()
    bus.close()


def test_adapter_timeout_and_retries_only_when_asked():
    """linux/i2c-dev.h: I2C_RETRIES (0x0701) 'number of times a device address should be polled
    when not acknowledging' and I2C_TIMEOUT (0x0702) 'set timeout in units of 10 ms' are set on
    the adapter (drivers/i2c/i2c-dev.c stores them in client->adapter), so they change the bus
    for every device and program: set only when the rig file asks."""
    sys_ = FakeI2cSyscalls({0x1B: FakeDlpc347x()})
    bus = I2cDevice("/dev/i2c-1", 0x1B, adapter_timeout_s=0.25, adapter_retries=3, syscalls=sys_)
    assert sys_.settings == {0x0702: 25, 0x0701: 3}
    bus.close()
    sys_ = FakeI2cSyscalls({0x1B: FakeDlpc347x()})
    bus = I2cDevice("/dev/i2c-1", 0x1B, adapter_timeout_s=0.25, syscalls=sys_)
    assert sys_.settings == {0x0702: 25}
    bus.close()


@pytest.mark.parametrize("fmt", [0x40, 0x60, 0x00])
def test_a_video_format_the_mask_cannot_be_shown_in_is_refused(fmt):
    """TI dlpc347x.h DLPC347X_ExternalVideoFormat_e (read 08h): RGB565 (0x40), YCbCr 4:2:2
    (0x60) and DSI (0x00) do not carry an 8-bit grey as R = G = B; configure refuses them and
    names the accepted formats."""
    dlpc, sys_, bus, ctl = make()
    dlpc.regs[0x07] = bytes([fmt])
    with pytest.raises(DeviceError, match=r"accepted: PARALLEL_RGB888_BW24 \(0x43\), PARALLEL_RGB888_BW8 \(0x42\)"):
        ctl.configure_fixed_irradiance(d.LedCurrent(0, 0, 1000))
    assert not dlpc.emitting
    bus.close()


def test_the_video_format_is_reported():
    dlpc, sys_, bus, ctl = make()
    assert ctl.configure_fixed_irradiance(d.LedCurrent(0, 0, 1000))["external_video_format"] == "PARALLEL_RGB888_BW24"
    bus.close()
