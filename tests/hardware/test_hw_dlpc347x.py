"""Golden bytes for every DLPC347x command this driver sends, and for decoding every reply.

The expected bytes are written out by hand from TI's generated library layout (opcode, then
little-endian parameters; bit fields LSB first; fixed point int(value * scale))."""

import pytest

from hardware import dlpc347x as d


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


WRITES = [
    (d.write_operating_mode(d.OperatingMode.EXTERNAL_VIDEO), "05 00"),
    (d.write_operating_mode(d.OperatingMode.TEST_PATTERN), "05 01"),
    (d.write_operating_mode(d.OperatingMode.SPLASH_SCREEN), "05 02"),
    (d.write_operating_mode(d.OperatingMode.INTERNAL_PATTERN_STREAMING), "05 04"),
    (d.write_operating_mode(d.OperatingMode.STANDBY), "05 ff"),
    (d.write_led_control_method(d.LedControlMethod.MANUAL), "50 00"),
    (d.write_led_control_method(d.LedControlMethod.AUTOMATIC), "50 01"),
    (d.write_led_enable(False, False, False), "52 00"),
    (d.write_led_enable(True, False, False), "52 01"),
    (d.write_led_enable(False, True, False), "52 02"),
    (d.write_led_enable(False, False, True), "52 04"),
    (d.write_led_enable(True, True, True), "52 07"),
    (d.write_led_current(0, 0, 1000), "54 00 00 00 00 e8 03"),  # the example in HARDWARE.md
    (d.write_led_current(0x234, 0x1CD, 1), "54 34 02 cd 01 01 00"),
    (d.write_led_current(1023, 0, 0), "54 ff 03 00 00 00 00"),  # the largest 10-bit code
    (d.write_led_max_current(0, 0, 1000), "5c 00 00 00 00 e8 03"),
    (d.write_labb(d.LabbControl.DISABLED), "80 00 00"),
    (d.write_labb(d.LabbControl.MANUAL, 2, 0x40), "80 21 40"),
    (d.write_labb(d.LabbControl.AUTOMATIC, 15, 255), "80 f2 ff"),
    (d.write_caic(**d.CAIC_OFF), "84 00 1f 00"),
    (d.write_caic(2.0, 1.0, gain_display_enable=True, gain_display_scale_512=True), "84 c0 3e 3f"),
    (d.write_caic(1.5, 2 / 3, gain_display_enable=True), "84 80 2e 2a"),  # int(46.5), int(42.0)
    (d.write_image_freeze(False), "1a 00"),
    (d.write_image_freeze(True), "1a 01"),
    (d.write_curtain(False), "16 00"),
    (d.write_curtain(True), "16 01"),
    (d.write_curtain(True, d.Color.WHITE), "16 0f"),
    (d.write_curtain(True, d.Color.BLUE), "16 07"),
    (d.write_input_image_size(1920, 1080), "2e 80 07 38 04"),
]


@pytest.mark.parametrize("got, want", WRITES, ids=[w for _, w in WRITES])
def test_write_golden_bytes(got, want):
    assert got == hx(want)


READS = [
    (d.READ_OPERATING_MODE, "06", 1), (d.READ_LED_CONTROL_METHOD, "51", 1), (d.READ_LED_ENABLE, "53", 1),
    (d.READ_LED_CURRENT, "55", 6), (d.READ_LED_MAX_CURRENT, "5d", 6), (d.READ_LABB, "81", 3),
    (d.READ_CAIC, "85", 3), (d.READ_IMAGE_FREEZE, "1b", 1), (d.READ_CURTAIN, "17", 1),
    (d.READ_INPUT_IMAGE_SIZE, "2f", 4), (d.READ_SHORT_STATUS, "d0", 1), (d.READ_SYSTEM_STATUS, "d1", 4),
    (d.READ_SOFTWARE_VERSION, "d2", 4), (d.READ_COMMUNICATION_STATUS, "d3 02", 2),
    (d.READ_CONTROLLER_ID, "d4", 1), (d.READ_TEMPERATURE, "d6", 2),
]


@pytest.mark.parametrize("command, request_hex, n", READS, ids=[r[1] for r in READS])
def test_read_requests_and_reply_lengths(command, request_hex, n):
    assert command.request == hx(request_hex) and command.reply_length == n
    with pytest.raises(d.DecodeError, match=f"expected {n} reply bytes"):
        command.decode(bytes(n + 1))


def test_decode_operating_mode_and_led_method():
    assert d.READ_OPERATING_MODE.decode(hx("00")) is d.OperatingMode.EXTERNAL_VIDEO
    assert d.READ_OPERATING_MODE.decode(hx("ff")) is d.OperatingMode.STANDBY
    with pytest.raises(d.DecodeError, match="0x07"):
        d.READ_OPERATING_MODE.decode(hx("07"))
    assert d.READ_LED_CONTROL_METHOD.decode(hx("00")) is d.LedControlMethod.MANUAL
    assert d.READ_LED_CONTROL_METHOD.decode(hx("01")) is d.LedControlMethod.AUTOMATIC


def test_decode_leds():
    assert d.READ_LED_ENABLE.decode(hx("05")) == d.LedEnable(True, False, True)
    assert d.READ_LED_ENABLE.decode(hx("f8")) == d.LedEnable(False, False, False)  # reserved bits ignored
    assert d.READ_LED_CURRENT.decode(hx("e8 03 00 00 0a 00")) == d.LedCurrent(1000, 0, 10)
    assert d.READ_LED_MAX_CURRENT.decode(hx("00 00 00 00 ff 03")).as_tuple() == (0, 0, 1023)


def test_decode_labb_caic_freeze_curtain_size():
    assert d.READ_LABB.decode(hx("21 40 10")) == d.LabbState(d.LabbControl.MANUAL, 2, 0x40, 0x10)
    assert d.READ_LABB.decode(hx("00 00 00")).control is d.LabbControl.DISABLED
    caic = d.READ_CAIC.decode(hx("c0 1f 3f"))
    assert caic == d.CaicState(True, True, 1.0, 1.0)
    assert d.READ_CAIC.decode(hx("00 3e 00")).max_lumens_gain == 2.0
    assert d.READ_IMAGE_FREEZE.decode(hx("01")) is True and d.READ_IMAGE_FREEZE.decode(hx("00")) is False
    with pytest.raises(d.DecodeError):
        d.READ_IMAGE_FREEZE.decode(hx("02"))
    assert d.READ_CURTAIN.decode(hx("0f")) == d.Curtain(True, d.Color.WHITE)
    assert d.READ_CURTAIN.decode(hx("00")) == d.Curtain(False, d.Color.BLACK)
    assert d.READ_INPUT_IMAGE_SIZE.decode(hx("80 07 38 04")) == d.ImageSize(1920, 1080)


def test_decode_status_words():
    ok = d.READ_SHORT_STATUS.decode(hx("81"))
    assert ok.system_initialized and ok.main_application and ok.flash_erase_complete and ok.errors == []
    bad = d.READ_SHORT_STATUS.decode(hx("0a"))  # not initialised, comm error, system error, boot app
    assert bad.errors == ["system not initialised", "communication error", "system error",
                          "boot application running (no main application)"]
    assert not d.READ_SHORT_STATUS.decode(hx("91")).flash_erase_complete  # bit 4 set = not complete
    sysst = d.READ_SYSTEM_STATUS.decode(hx("01 3c 1c 3c"))
    assert sysst.dmd_device_error and not sysst.dmd_interface_error
    assert sysst.led_enabled == d.LedEnable(False, False, True)
    assert sysst.red_led_error and sysst.green_led_error and sysst.blue_led_error
    assert sysst.supply_voltage_low and sysst.sensing_error == 3
    assert sysst.dual_controller and sysst.slave and sysst.product_configuration_error and sysst.watchdog_timeout
    assert d.READ_SYSTEM_STATUS.decode(hx("00 07 00 00")).errors == []
    comm = d.READ_COMMUNICATION_STATUS.decode(hx("41 54"))
    assert comm.invalid_command and comm.bus_timeout_by_display and comm.aborted_opcode == 0x54
    assert comm.errors == ["invalid command", "bus timeout by display", "aborted opcode 0x54"]
    assert d.READ_COMMUNICATION_STATUS.decode(hx("00 00")).errors == []


def test_decode_identity_version_temperature():
    assert d.READ_CONTROLLER_ID.decode(hx("0b")) == "DLPC3478"
    assert d.READ_CONTROLLER_ID.decode(hx("0c")) == "DLPC3479"
    with pytest.raises(d.DecodeError, match="0x0D"):
        d.READ_CONTROLLER_ID.decode(hx("0d"))
    assert str(d.READ_SOFTWARE_VERSION.decode(hx("07 00 01 08"))) == "8.1.7"
    assert d.READ_TEMPERATURE.decode(hx("60 01")) == pytest.approx(35.2)
    assert d.READ_TEMPERATURE.decode(hx("00 00")) == 0.0


@pytest.mark.parametrize("call", [
    lambda: d.write_led_current(0, 0, 65536), lambda: d.write_led_current(0, 0, 1024),
    lambda: d.write_led_current(-1, 0, 0), lambda: d.write_led_max_current(2000, 0, 0),
    lambda: d.write_led_current(True, 0, 0), lambda: d.write_led_current(0.5, 0, 0),
    lambda: d.write_led_enable(1, 0, 0), lambda: d.write_caic(9.0, 0.0), lambda: d.write_caic(1.0, -0.1),
    lambda: d.write_labb(d.LabbControl.MANUAL, 16, 0), lambda: d.write_labb(d.LabbControl.MANUAL, 0, 256),
    lambda: d.write_operating_mode(7), lambda: d.write_input_image_size(70000, 1),
])
def test_out_of_range_parameters_are_rejected(call):
    with pytest.raises(ValueError):
        call()


def test_led_current_codes_are_10_bit():
    """TI DLPU075B (DLPC3470/DLPC3478) and DLPU081B (DLPC3479) programmer's guides, Write RGB
    LED Current (54h) / Read RGB LED Current (55h): each colour is a 10-bit DAC code in a
    16-bit field, LSB first, unused MSBs 0; so 0..1023, and 1023 is 'ff 03'."""
    assert d.LED_DAC_MAX == 1023
    assert d.write_led_current(1023, 1023, 1023).hex(" ") == "54 ff 03 ff 03 ff 03"
    with pytest.raises(ValueError, match=r"0\.\.1023"):
        d.write_led_current(0, 0, 2000)
    with pytest.raises(d.DecodeError, match="10-bit"):
        d.READ_LED_CURRENT.decode(hx("00 04 00 00 00 00"))  # 1024: an MSB that must read 0 is set


@pytest.mark.parametrize("reply, want_c", [("32 80", -5.0), ("32 00", 5.0), ("60 01", 35.2), ("00 00", 0.0),
                                           ("00 80", 0.0), ("90 81", -40.0), ("fa 04", 127.4)])
def test_system_temperature_is_signed_magnitude(reply, want_c):
    """DLPU075B/DLPU081B, Read System Temperature (D6h): a 16-bit word, bit 15 the sign,
    bits 14:12 zero, bits 11:0 the magnitude in tenths of a degree C. -5.0 C is 0x8032
    (bytes '32 80'), which read unsigned would be 3282.6 / ~209.8 C after truncation."""
    assert d.READ_TEMPERATURE.decode(hx(reply)) == pytest.approx(want_c)


def test_system_temperature_with_bits_14_12_set_is_not_a_reading():
    """DLPU075B/DLPU081B, Read System Temperature (D6h): bits 14:12 are zero."""
    with pytest.raises(d.DecodeError, match="bits 14:12"):
        d.READ_TEMPERATURE.decode(hx("32 90"))


@pytest.mark.parametrize("byte, name", [("0b", "DLPC3478"), ("1b", "DLPC3478"), ("fc", "DLPC3479"),
                                        ("ef", "DLPC3470"), ("40", "DLPC3430")])
def test_controller_id_is_bits_3_to_0(byte, name):
    """DLPU075B/DLPU081B, Read Controller Device ID (D4h): the ID is bits 3:0 of the byte
    (0xB DLPC3478, 0xC DLPC3479, 0xF DLPC3470); the upper bits are not part of it. The other
    names come from TI's library enum DLPC347X_ControllerDeviceId_e only."""
    assert d.READ_CONTROLLER_ID.decode(hx(byte)) == name
    assert set(d.CONTROLLER_IDS_FROM_GUIDES) <= set(d.CONTROLLER_IDS.values())


def test_external_video_source_format_read_0x08():
    """TI's generated library dlpc347x.c/.h: Read External Video Source Format Select is
    opcode 0x08 with a 1-byte reply, values DLPC347X_ExternalVideoFormat_e (0x43 parallel
    RGB888 24-bit bus, 0x42 RGB888 8-bit bus x3 clocks, 0x40 RGB565, 0x60 YCbCr 4:2:2 ...); the
    DLPU081B command table lists 07h write / 08h read."""
    assert d.READ_EXTERNAL_VIDEO_FORMAT.request.hex() == "08" and d.READ_EXTERNAL_VIDEO_FORMAT.reply_length == 1
    assert d.READ_EXTERNAL_VIDEO_FORMAT.decode(hx("43")) is d.ExternalVideoFormat.PARALLEL_RGB888_BW24
    assert d.READ_EXTERNAL_VIDEO_FORMAT.decode(hx("a0")) is d.ExternalVideoFormat.BT656
    with pytest.raises(d.DecodeError, match="0x44"):
        d.READ_EXTERNAL_VIDEO_FORMAT.decode(hx("44"))
    from hardware.dlpc_control import video_format_problem

    assert video_format_problem(d.ExternalVideoFormat.PARALLEL_RGB888_BW24) is None
    assert video_format_problem(d.ExternalVideoFormat.PARALLEL_RGB888_BW8) is None
    for fmt in (d.ExternalVideoFormat.PARALLEL_RGB565_BW16, d.ExternalVideoFormat.PARALLEL_YCBCR422_BW16,
                d.ExternalVideoFormat.DSI):
        text = video_format_problem(fmt)
        assert fmt.name in text and "PARALLEL_RGB888_BW24 (0x43)" in text and "PARALLEL_RGB888_BW8 (0x42)" in text
