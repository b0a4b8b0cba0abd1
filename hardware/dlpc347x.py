"""DLPC3478/DLPC3479 command set: pure encoding of writes and decoding of read replies.

No I/O here. A write command is the opcode byte followed by its parameters, little-endian;
a read command is the opcode byte (plus parameters for a few reads), after which the host
reads ``reply_length`` bytes. Byte layouts follow TI's generated DLPC347x command library
(``dlpc347x.c``, command spec 1.0): multi-byte integers little-endian, bit fields packed
LSB first, fixed-point values ``int(value * scale)`` in the given number of bytes.

Ranges and meanings come from TI's programmer's guides where they say more than the library
(DLPU075B for DLPC3470/DLPC3478, DLPU081B for DLPC3479): LED current codes are 10 bit in a
u16 (0..1023, unused MSBs 0); the system temperature is signed magnitude; the controller ID
is bits 3:0 of its byte.

Example (the LED current command, three u16 fields holding 10-bit DAC codes, red-green-blue):

    >>> write_led_current(0, 0, 1000).hex(" ")
    '54 00 00 00 00 e8 03'

:class:`ReadCommand` objects pair a read request with its reply length and decoder:

    >>> READ_CONTROLLER_ID.request.hex(), READ_CONTROLLER_ID.reply_length
    ('d4', 1)
    >>> READ_CONTROLLER_ID.decode(b"\\x0b")
    'DLPC3478'
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass
from typing import Any, Callable


class DecodeError(ValueError):
    """A reply does not have the length or the values its command defines."""


class Opcode(enum.IntEnum):
    """Opcodes used here (write opcode; the read opcode is the next number unless noted)."""

    WRITE_OPERATING_MODE = 0x05
    READ_OPERATING_MODE = 0x06
    WRITE_EXTERNAL_VIDEO_FORMAT = 0x07
    READ_EXTERNAL_VIDEO_FORMAT = 0x08
    WRITE_TEST_PATTERN = 0x0B
    READ_TEST_PATTERN = 0x0C
    WRITE_IMAGE_CROP = 0x10
    READ_IMAGE_CROP = 0x11
    WRITE_DISPLAY_SIZE = 0x12
    READ_DISPLAY_SIZE = 0x13
    WRITE_ORIENTATION = 0x14
    READ_ORIENTATION = 0x15
    WRITE_CURTAIN = 0x16
    READ_CURTAIN = 0x17
    WRITE_IMAGE_FREEZE = 0x1A
    READ_IMAGE_FREEZE = 0x1B
    WRITE_INPUT_IMAGE_SIZE = 0x2E
    READ_INPUT_IMAGE_SIZE = 0x2F
    WRITE_LED_CONTROL_METHOD = 0x50
    READ_LED_CONTROL_METHOD = 0x51
    WRITE_LED_ENABLE = 0x52
    READ_LED_ENABLE = 0x53
    WRITE_LED_CURRENT = 0x54
    READ_LED_CURRENT = 0x55
    WRITE_LED_MAX_CURRENT = 0x5C
    READ_LED_MAX_CURRENT = 0x5D
    WRITE_LABB = 0x80
    READ_LABB = 0x81
    WRITE_CAIC = 0x84
    READ_CAIC = 0x85
    READ_SHORT_STATUS = 0xD0
    READ_SYSTEM_STATUS = 0xD1
    READ_SOFTWARE_VERSION = 0xD2
    READ_COMMUNICATION_STATUS = 0xD3
    READ_CONTROLLER_ID = 0xD4
    READ_TEMPERATURE = 0xD6


class OperatingMode(enum.IntEnum):
    EXTERNAL_VIDEO = 0x00
    TEST_PATTERN = 0x01
    SPLASH_SCREEN = 0x02
    EXTERNAL_PATTERN_STREAMING = 0x03
    INTERNAL_PATTERN_STREAMING = 0x04
    SPACE_CODED_PATTERN_STREAMING = 0x05
    STANDBY = 0xFF


class ExternalVideoFormat(enum.IntEnum):
    """External video source format (write 0x07, read 0x08; TI DLPC347X_ExternalVideoFormat_e)."""

    DSI = 0x00
    PARALLEL_RGB565_BW16 = 0x40
    PARALLEL_RGB666_BW18 = 0x41
    PARALLEL_RGB888_BW8 = 0x42
    PARALLEL_RGB888_BW24 = 0x43
    PARALLEL_YCBCR666_BW18 = 0x50
    PARALLEL_YCBCR888_BW24 = 0x51
    PARALLEL_YCBCR422_BW8 = 0x60
    PARALLEL_YCBCR422_BW16 = 0x61
    BT656 = 0xA0


#: Source formats the mask can be shown in: 8 bits per colour in RGB, so a grey level g sent as
#: (g, g, g) reaches the DMD unchanged and 0 stays 0. RGB565/666 truncate grey levels, the
#: YCbCr formats pass through a colour-space conversion (and usually limited range), and DSI
#: does not say its pixel format.
MASK_VIDEO_FORMATS = (ExternalVideoFormat.PARALLEL_RGB888_BW24, ExternalVideoFormat.PARALLEL_RGB888_BW8)


class LedControlMethod(enum.IntEnum):
    MANUAL = 0x00  # fixed DAC codes; disables the CAIC algorithm
    AUTOMATIC = 0x01  # CAIC: LED power follows image content


class LabbControl(enum.IntEnum):
    DISABLED = 0x00
    MANUAL = 0x01
    AUTOMATIC = 0x02


class Color(enum.IntEnum):
    BLACK = 0
    RED = 1
    GREEN = 2
    BLUE = 3
    CYAN = 4
    MAGENTA = 5
    YELLOW = 6
    WHITE = 7


#: Controller device IDs reported in bits 3:0 of read 0xD4 (TI DLPC347X_ControllerDeviceId_e).
#: The programmer's guides DLPU075B (DLPC3470/3478) and DLPU081B (DLPC3479) are the ones that
#: define the byte as bits 3:0 for their parts (0xF, 0xB, 0xC); every other entry rests on TI's
#: generated library enum alone.
CONTROLLER_ID_MASK = 0x0F
CONTROLLER_IDS_FROM_GUIDES = ("DLPC3470", "DLPC3478", "DLPC3479")
CONTROLLER_IDS: dict[int, str] = {
    0x0: "DLPC3430", 0x1: "DLPC3433", 0x2: "DLPC3432", 0x3: "DLPC3434", 0x4: "DLPC3435",
    0x5: "DLPC3438", 0x6: "DLPC3436", 0x7: "DLPC3437", 0x8: "DLPC3472", 0x9: "DLPC3439",
    0xA: "DLPC3440", 0xB: "DLPC3478", 0xC: "DLPC3479", 0xF: "DLPC3470",
}

# Fixed-point scales of TI's library (PackFloat/UnpackFloat).
CAIC_MAX_LUMENS_GAIN_SCALE = 31
CAIC_CLIPPING_THRESHOLD_SCALE = 63
TEMPERATURE_SCALE = 10
TEMPERATURE_SIGN_BIT = 1 << 15
TEMPERATURE_ZERO_BITS = 0x7000  # bits 14:12, zero in a valid reading

#: LED DAC codes are 10 bit (DLPU075B/DLPU081B, Write RGB LED Current 54h: unused MSBs 0).
LED_DAC_MAX = 1023


# --------------------------------------------------------------------------------------
# value types
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, slots=True)
class LedEnable:
    red: bool
    green: bool
    blue: bool

    @property
    def any(self) -> bool:
        return self.red or self.green or self.blue


@dataclass(frozen=True, slots=True)
class LedCurrent:
    """LED DAC codes, 10 bit (0-1023; not milliamps: the code-to-current map is the board's)."""

    red: int
    green: int
    blue: int

    def as_tuple(self) -> tuple[int, int, int]:
        return (self.red, self.green, self.blue)


@dataclass(frozen=True, slots=True)
class LabbState:
    control: LabbControl
    sharpness_strength: int  # 0-15
    strength_setting: int  # 0-255
    gain_value: int  # current LABB gain, read only


@dataclass(frozen=True, slots=True)
class CaicState:
    gain_display_scale_512: bool  # False: 100 % = 1024 pixels; True: 100 % = 512 pixels
    gain_display_enable: bool
    max_lumens_gain: float  # 1.0 = no content-adaptive gain
    clipping_threshold: float


@dataclass(frozen=True, slots=True)
class ShortStatus:
    system_initialized: bool
    communication_error: bool
    system_error: bool
    flash_erase_complete: bool
    flash_error: bool
    sensing_sequence_error: bool
    main_application: bool  # False: the boot application is running

    @property
    def errors(self) -> list[str]:
        out = []
        if not self.system_initialized:
            out.append("system not initialised")
        if self.communication_error:
            out.append("communication error")
        if self.system_error:
            out.append("system error")
        if self.flash_error:
            out.append("flash error")
        if self.sensing_sequence_error:
            out.append("sensing sequence error")
        if not self.main_application:
            out.append("boot application running (no main application)")
        return out


@dataclass(frozen=True, slots=True)
class SystemStatus:
    dmd_device_error: bool
    dmd_interface_error: bool
    dmd_training_error: bool
    led_enabled: LedEnable  # what the controller reports as actually on
    red_led_error: bool
    green_led_error: bool
    blue_led_error: bool
    sequence_abort_error: bool
    sequence_error: bool
    supply_voltage_low: bool
    sensing_error: int  # 0 none, 1-6 TI's DLPC347X_SensingError_e
    dual_controller: bool
    slave: bool
    product_configuration_error: bool
    watchdog_timeout: bool

    @property
    def errors(self) -> list[str]:
        names = ("dmd_device_error", "dmd_interface_error", "dmd_training_error", "red_led_error",
                 "green_led_error", "blue_led_error", "sequence_abort_error", "sequence_error",
                 "supply_voltage_low", "product_configuration_error", "watchdog_timeout")
        out = [n.replace("_", " ") for n in names if getattr(self, n)]
        if self.sensing_error:
            out.append(f"sensing error {self.sensing_error}")
        return out


@dataclass(frozen=True, slots=True)
class CommunicationStatus:
    invalid_command: bool
    invalid_parameter_value: bool
    command_processing_error: bool
    flash_batch_file_error: bool
    read_command_error: bool
    invalid_number_of_parameters: bool
    bus_timeout_by_display: bool
    aborted_opcode: int

    @property
    def errors(self) -> list[str]:
        names = ("invalid_command", "invalid_parameter_value", "command_processing_error",
                 "flash_batch_file_error", "read_command_error", "invalid_number_of_parameters",
                 "bus_timeout_by_display")
        out = [n.replace("_", " ") for n in names if getattr(self, n)]
        if out:
            out.append(f"aborted opcode 0x{self.aborted_opcode:02X}")
        return out


@dataclass(frozen=True, slots=True)
class SoftwareVersion:
    major: int
    minor: int
    patch: int

    def __str__(self) -> str:
        return f"{self.major}.{self.minor}.{self.patch}"


@dataclass(frozen=True, slots=True)
class ImageSize:
    width: int
    height: int


@dataclass(frozen=True, slots=True)
class Curtain:
    enabled: bool
    color: Color


@dataclass(frozen=True, slots=True)
class ReadCommand:
    """A read: send ``request``, read ``reply_length`` bytes, ``decode`` them."""

    name: str
    request: bytes
    reply_length: int
    decode: Callable[[bytes], Any]


# --------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------
def _uint(name: str, value: int, top: int) -> int:
    """``value`` if it is an int in 0..top, else ValueError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= top:
        raise ValueError(f"{name} must be an integer 0..{top} (got {value!r})")
    return value


def _dac10(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= LED_DAC_MAX:
        raise ValueError(f"{name} must be an integer LED DAC code 0..{LED_DAC_MAX} (10 bit; got {value!r})")
    return value


def _bool(name: str, value: bool) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be True or False (got {value!r})")
    return value


def _fixed_u8(name: str, value: float, scale: int) -> int:
    """TI's PackFloat(value, 1, scale): ``(int64)(value * scale)`` in one byte."""
    raw = int(value * scale)  # C cast: truncation toward zero
    if not 0 <= raw <= 0xFF:
        raise ValueError(f"{name} {value!r} is outside 0..{0xFF / scale:.3f}")
    return raw


def _check_length(name: str, reply: bytes, n: int) -> bytes:
    reply = bytes(reply)
    if len(reply) != n:
        raise DecodeError(f"{name}: expected {n} reply bytes, got {len(reply)} ({reply.hex(' ') or 'none'})")
    return reply


def _bit(byte: int, n: int) -> bool:
    return bool((byte >> n) & 1)


# --------------------------------------------------------------------------------------
# writes
# --------------------------------------------------------------------------------------
def write_operating_mode(mode: OperatingMode) -> bytes:
    return bytes([Opcode.WRITE_OPERATING_MODE, OperatingMode(mode)])


def write_led_control_method(method: LedControlMethod) -> bytes:
    return bytes([Opcode.WRITE_LED_CONTROL_METHOD, LedControlMethod(method)])


def write_led_enable(red: bool, green: bool, blue: bool) -> bytes:
    bits = int(_bool("red", red)) | int(_bool("green", green)) << 1 | int(_bool("blue", blue)) << 2
    return bytes([Opcode.WRITE_LED_ENABLE, bits])


def write_led_current(red: int, green: int, blue: int) -> bytes:
    """Three 10-bit DAC codes (0..1023) in u16 fields, red-green-blue, little-endian."""
    return bytes([Opcode.WRITE_LED_CURRENT]) + struct.pack(
        "<HHH", _dac10("red", red), _dac10("green", green), _dac10("blue", blue))


def write_led_max_current(red: int, green: int, blue: int) -> bytes:
    return bytes([Opcode.WRITE_LED_MAX_CURRENT]) + struct.pack(
        "<HHH", _dac10("red", red), _dac10("green", green), _dac10("blue", blue))


def write_labb(control: LabbControl, sharpness_strength: int = 0, strength_setting: int = 0) -> bytes:
    """Local-area brightness boost: byte 1 = control (bits 0-1) | sharpness (bits 4-7)."""
    first = (LabbControl(control) & 0x3) | (_uint("sharpness_strength", sharpness_strength, 15) << 4)
    return bytes([Opcode.WRITE_LABB, first, _uint("strength_setting", strength_setting, 0xFF)])


def write_caic(max_lumens_gain: float, clipping_threshold: float, *, gain_display_enable: bool = False,
               gain_display_scale_512: bool = False) -> bytes:
    """CAIC image processing control: flags (bit 6 scale, bit 7 display), gain x31, clip x63."""
    flags = int(_bool("gain_display_scale_512", gain_display_scale_512)) << 6 | \
        int(_bool("gain_display_enable", gain_display_enable)) << 7
    return bytes([Opcode.WRITE_CAIC, flags,
                  _fixed_u8("max_lumens_gain", max_lumens_gain, CAIC_MAX_LUMENS_GAIN_SCALE),
                  _fixed_u8("clipping_threshold", clipping_threshold, CAIC_CLIPPING_THRESHOLD_SCALE)])


#: CAIC with no content-adaptive gain: gain display off, maximum lumens gain 1.0, clip 0.
CAIC_OFF = dict(max_lumens_gain=1.0, clipping_threshold=0.0)


def write_image_freeze(enable: bool) -> bytes:
    return bytes([Opcode.WRITE_IMAGE_FREEZE, int(_bool("enable", enable))])


def write_curtain(enable: bool, color: Color = Color.BLACK) -> bytes:
    """Image curtain: bit 0 enable, bits 1-3 colour. Black curtain = the DMD shows black
    whatever the video input carries."""
    return bytes([Opcode.WRITE_CURTAIN, int(_bool("enable", enable)) | (Color(color) << 1)])


def write_input_image_size(width: int, height: int) -> bytes:
    return bytes([Opcode.WRITE_INPUT_IMAGE_SIZE]) + struct.pack("<HH", _uint("width", width, 0xFFFF),
                                                                _uint("height", height, 0xFFFF))


# --------------------------------------------------------------------------------------
# read decoders
# --------------------------------------------------------------------------------------
def _decode_enum(name: str, kind: type[enum.IntEnum], reply: bytes):
    """A one-byte reply as a member of ``kind`` (DecodeError naming ``name`` otherwise)."""
    (value,) = _check_length(name, reply, 1)
    try:
        return kind(value)
    except ValueError:
        raise DecodeError(f"{name}: unknown value 0x{value:02X}") from None


def decode_operating_mode(reply: bytes) -> OperatingMode:
    return _decode_enum("operating mode", OperatingMode, reply)


def decode_led_control_method(reply: bytes) -> LedControlMethod:
    return _decode_enum("LED control method", LedControlMethod, reply)


def decode_led_enable(reply: bytes) -> LedEnable:
    (value,) = _check_length("LED enable", reply, 1)
    return LedEnable(_bit(value, 0), _bit(value, 1), _bit(value, 2))


def decode_led_current(reply: bytes) -> LedCurrent:
    codes = struct.unpack("<HHH", _check_length("LED current", reply, 6))
    if max(codes) > LED_DAC_MAX:
        raise DecodeError(f"LED current: codes {codes} exceed the 10-bit DAC range 0..{LED_DAC_MAX} "
                          f"(the unused MSBs must read 0)")
    return LedCurrent(*codes)


def decode_external_video_format(reply: bytes) -> ExternalVideoFormat:
    return _decode_enum("external video source format", ExternalVideoFormat, reply)


def decode_labb(reply: bytes) -> LabbState:
    first, strength, gain = _check_length("LABB", reply, 3)
    try:
        control = LabbControl(first & 0x3)
    except ValueError:
        raise DecodeError(f"LABB: unknown control value {first & 0x3}") from None
    return LabbState(control, (first >> 4) & 0xF, strength, gain)


def decode_caic(reply: bytes) -> CaicState:
    flags, gain, clip = _check_length("CAIC", reply, 3)
    return CaicState(_bit(flags, 6), _bit(flags, 7), gain / CAIC_MAX_LUMENS_GAIN_SCALE,
                     clip / CAIC_CLIPPING_THRESHOLD_SCALE)


def decode_bool(name: str) -> Callable[[bytes], bool]:
    def decode(reply: bytes) -> bool:
        (value,) = _check_length(name, reply, 1)
        if value not in (0, 1):
            raise DecodeError(f"{name}: expected 0 or 1, got 0x{value:02X}")
        return bool(value)
    return decode


def decode_curtain(reply: bytes) -> Curtain:
    (value,) = _check_length("curtain", reply, 1)
    return Curtain(_bit(value, 0), Color((value >> 1) & 0x7))


def decode_image_size(reply: bytes) -> ImageSize:
    return ImageSize(*struct.unpack("<HH", _check_length("image size", reply, 4)))


def decode_short_status(reply: bytes) -> ShortStatus:
    (b,) = _check_length("short status", reply, 1)
    # TI: FlashErase bit 4 is 0 = complete, 1 = not complete.
    return ShortStatus(_bit(b, 0), _bit(b, 1), _bit(b, 3), not _bit(b, 4), _bit(b, 5), _bit(b, 6), _bit(b, 7))


def decode_system_status(reply: bytes) -> SystemStatus:
    b0, b1, b2, b3 = _check_length("system status", reply, 4)
    return SystemStatus(
        dmd_device_error=_bit(b0, 0), dmd_interface_error=_bit(b0, 1), dmd_training_error=_bit(b0, 2),
        led_enabled=LedEnable(_bit(b1, 0), _bit(b1, 1), _bit(b1, 2)),
        red_led_error=_bit(b1, 3), green_led_error=_bit(b1, 4), blue_led_error=_bit(b1, 5),
        sequence_abort_error=_bit(b2, 0), sequence_error=_bit(b2, 1), supply_voltage_low=_bit(b2, 2),
        sensing_error=(b2 >> 3) & 0x1F,
        dual_controller=_bit(b3, 2), slave=_bit(b3, 3), product_configuration_error=_bit(b3, 4),
        watchdog_timeout=_bit(b3, 5),
    )


def decode_communication_status(reply: bytes) -> CommunicationStatus:
    b0, aborted = _check_length("communication status", reply, 2)
    return CommunicationStatus(_bit(b0, 0), _bit(b0, 1), _bit(b0, 2), _bit(b0, 3), _bit(b0, 4), _bit(b0, 5),
                               _bit(b0, 6), aborted)


def decode_software_version(reply: bytes) -> SoftwareVersion:
    patch, minor, major = struct.unpack("<HBB", _check_length("software version", reply, 4))
    return SoftwareVersion(major, minor, patch)


def decode_controller_id(reply: bytes) -> str:
    """Bits 3:0 of the byte are the ID; the upper bits are not part of it."""
    (value,) = _check_length("controller ID", reply, 1)
    try:
        return CONTROLLER_IDS[value & CONTROLLER_ID_MASK]
    except KeyError:
        raise DecodeError(f"controller ID: unknown value 0x{value & CONTROLLER_ID_MASK:X} "
                          f"(byte 0x{value:02X})") from None


def decode_temperature_c(reply: bytes) -> float:
    """System temperature, degrees C: signed magnitude in a little-endian u16, bit 15 the
    sign, bits 14:12 zero, bits 11:0 the magnitude in 0.1 C (0x8032 = -5.0 C)."""
    (raw,) = struct.unpack("<H", _check_length("temperature", reply, 2))
    if raw & TEMPERATURE_ZERO_BITS:
        raise DecodeError(f"temperature: 0x{raw:04X} has bits 14:12 set (signed magnitude: they are zero)")
    magnitude = (raw & 0x0FFF) / TEMPERATURE_SCALE
    return -magnitude if raw & TEMPERATURE_SIGN_BIT else magnitude


READ_OPERATING_MODE = ReadCommand("operating mode", bytes([Opcode.READ_OPERATING_MODE]), 1, decode_operating_mode)
READ_EXTERNAL_VIDEO_FORMAT = ReadCommand("external video source format",
                                         bytes([Opcode.READ_EXTERNAL_VIDEO_FORMAT]), 1,
                                         decode_external_video_format)
READ_LED_CONTROL_METHOD = ReadCommand("LED control method", bytes([Opcode.READ_LED_CONTROL_METHOD]), 1,
                                      decode_led_control_method)
READ_LED_ENABLE = ReadCommand("LED enable", bytes([Opcode.READ_LED_ENABLE]), 1, decode_led_enable)
READ_LED_CURRENT = ReadCommand("LED current", bytes([Opcode.READ_LED_CURRENT]), 6, decode_led_current)
READ_LED_MAX_CURRENT = ReadCommand("LED max current", bytes([Opcode.READ_LED_MAX_CURRENT]), 6, decode_led_current)
READ_LABB = ReadCommand("LABB", bytes([Opcode.READ_LABB]), 3, decode_labb)
READ_CAIC = ReadCommand("CAIC", bytes([Opcode.READ_CAIC]), 3, decode_caic)
READ_IMAGE_FREEZE = ReadCommand("image freeze", bytes([Opcode.READ_IMAGE_FREEZE]), 1, decode_bool("image freeze"))
READ_CURTAIN = ReadCommand("curtain", bytes([Opcode.READ_CURTAIN]), 1, decode_curtain)
READ_INPUT_IMAGE_SIZE = ReadCommand("input image size", bytes([Opcode.READ_INPUT_IMAGE_SIZE]), 4, decode_image_size)
READ_SHORT_STATUS = ReadCommand("short status", bytes([Opcode.READ_SHORT_STATUS]), 1, decode_short_status)
READ_SYSTEM_STATUS = ReadCommand("system status", bytes([Opcode.READ_SYSTEM_STATUS]), 4, decode_system_status)
# 0x02 selects the command bus (I2C) status, as TI's library sends it.
READ_COMMUNICATION_STATUS = ReadCommand("communication status", bytes([Opcode.READ_COMMUNICATION_STATUS, 0x02]), 2,
                                        decode_communication_status)
READ_SOFTWARE_VERSION = ReadCommand("software version", bytes([Opcode.READ_SOFTWARE_VERSION]), 4,
                                    decode_software_version)
READ_CONTROLLER_ID = ReadCommand("controller ID", bytes([Opcode.READ_CONTROLLER_ID]), 1, decode_controller_id)
READ_TEMPERATURE = ReadCommand("temperature", bytes([Opcode.READ_TEMPERATURE]), 2, decode_temperature_c)
