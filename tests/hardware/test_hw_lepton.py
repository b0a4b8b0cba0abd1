"""Pure Y16 radiometry and Lepton telemetry decoding, against independently encoded words."""

import numpy as np
import pytest

from hardware.lepton import (LinearY16, TelemetryLocation, centikelvin_to_celsius, parse_telemetry_row_a,
                             split_telemetry)
from hwfake_lepton import FakeLepton
from labctl.frames import FfcState


def test_centikelvin_reference_points():
    raw = np.array([0, 27315, 29815, 31015, 37315, 65535], np.uint16)
    want = np.array([-273.15, 0.0, 25.0, 37.0, 100.0, 382.2], np.float32)
    got = centikelvin_to_celsius(raw)
    assert got.dtype == np.float32
    np.testing.assert_allclose(got, want, atol=1e-4)  # float32 rounding of the results only


def test_tlinear_factories_and_generic_scale_offset():
    v = np.arange(20000, 40000, 7, dtype=np.uint16)
    np.testing.assert_allclose(LinearY16.tlinear(0.01)(v), (v.astype(np.float64) - 27315) / 100, atol=2e-5 * 400)
    np.testing.assert_allclose(LinearY16.tlinear(0.1)(np.array([2731, 2981], np.uint16)), [-0.05, 24.95], atol=1e-4)
    # Optris-style raw: T = (raw - 1000) / 10
    optris = LinearY16(0.1, -100.0)
    np.testing.assert_allclose(optris(np.array([1000, 1250, 2000], np.uint16)), [0.0, 25.0, 100.0], atol=1e-5)
    with pytest.raises(ValueError):
        LinearY16(0.0, 1.0)
    with pytest.raises(ValueError):
        LinearY16.tlinear(0.05)


def test_split_telemetry_footer_and_header():
    frame = np.arange(122 * 160, dtype=np.uint16).reshape(122, 160)
    img, words = split_telemetry(frame, 120, TelemetryLocation.FOOTER)
    assert img.shape == (120, 160) and words.shape == (320,) and words[0] == 120 * 160
    img, words = split_telemetry(frame, 120, TelemetryLocation.HEADER)
    assert img[0, 0] == 2 * 160 and words[0] == 0
    with pytest.raises(ValueError, match="no telemetry rows"):
        split_telemetry(frame[:120], 120)


def test_row_a_fields_from_the_fake_encoder():
    lep = FakeLepton()
    words = lep.telemetry_rows(counter=0x0001_2345, state=2, uptime_ms=0x00AB_CDEF).reshape(-1)
    tel = parse_telemetry_row_a(words)
    assert tel.frame_counter == 0x12345  # least significant word first
    assert tel.uptime_ms == 0xABCDEF
    assert tel.ffc_state is FfcState.IN_PROGRESS
    assert tel.agc_on and not tel.ffc_desired and not tel.shutter_lockout
    assert tel.fpa_temp_c == pytest.approx(30.0) and tel.fpa_temp_at_last_ffc_c == pytest.approx(29.0)
    assert tel.ms_since_last_ffc == 60_000
    assert tel.revision == 0x0E


@pytest.mark.parametrize("bits, state", [(0b00, FfcState.NEVER), (0b01, FfcState.IMMINENT),
                                         (0b10, FfcState.IN_PROGRESS), (0b11, FfcState.COMPLETE)])
def test_ffc_state_is_status_bits_4_and_5(bits, state):
    words = np.zeros(80, np.uint16)
    words[3] = (bits << 4) | 0b1000_1111  # neighbouring bits set, must not leak in
    words[4] = 0x0010  # bit 20: overtemp shutdown imminent
    tel = parse_telemetry_row_a(words)
    assert tel.ffc_state is state and tel.ffc_desired and tel.overtemp_shutdown_imminent


def test_short_telemetry_is_an_error():
    with pytest.raises(ValueError, match="80 words"):
        parse_telemetry_row_a(np.zeros(79, np.uint16))
