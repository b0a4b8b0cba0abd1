"""Radiometric Y16 frames: raw-to-degrees conversion and FLIR Lepton telemetry. Pure.

Raw to degrees C is a linear map ``T = raw * scale_c + offset_c``. Lepton radiometry in
TLinear mode gives kelvin x 100 (high resolution, 0.01 K) or kelvin x 10 (0.1 K), so
``T = (v - 27315) / 100`` or ``T = (v - 2731.5) / 10``.

Telemetry (FLIR Lepton engineering datasheet, "Telemetry Row A"): 80 16-bit words; 32-bit
values are two words, least significant word first. Through a PureThermal board with
telemetry enabled the Y16 frame gains two rows (160 x 122 for a Lepton 3.x): the firmware
puts the telemetry lines at the footer, row A in the first 80 words of the first extra row.

Row A words used here: 0 revision; 1-2 uptime ms; 3-4 status bits (bit 3 FFC desired,
bits 4-5 FFC state, bit 12 AGC on, bit 15 shutter lockout, bit 20 over-temperature shutdown
imminent); 20-21 frame counter; 22 frame mean; 24 FPA temperature K x 100; 26 housing
temperature K x 100 (Lepton 2.x; reserved on 3.x); 29 FPA temperature at the last FFC;
30-31 uptime at the last FFC, ms.

Row C (words 160-239 of the telemetry, after rows A and B) words used here: 48 TLinear
enable state (0 off, 1 on), 49 TLinear resolution (FLIR SDK ``LEP_RAD_TLINEAR_RESOLUTION_E``:
0 = 0.1 K, 1 = 0.01 K per count). Both arrive with every frame, so whether a frame is a
temperature at all, and at which scale, is read from the frame itself (:func:`parse_tlinear`).
The PureThermal firmware does not switch TLinear on; its state is the Lepton's own.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from labctl.frames import FfcState

ZERO_C_IN_CENTIKELVIN = 27315
TELEMETRY_ROW_WORDS = 80

STATUS_FFC_DESIRED = 1 << 3
STATUS_FFC_STATE_SHIFT = 4
STATUS_AGC_ON = 1 << 12
STATUS_SHUTTER_LOCKOUT = 1 << 15
STATUS_OVERTEMP_SHUTDOWN_IMMINENT = 1 << 20


def centikelvin_to_celsius(raw: np.ndarray) -> np.ndarray:
    """Lepton TLinear (0.01 K): T[C] = (v - 27315) / 100, as float32, same shape."""
    return ((np.asarray(raw, dtype=np.float64) - ZERO_C_IN_CENTIKELVIN) / 100.0).astype(np.float32)


@dataclass(frozen=True, slots=True)
class LinearY16:
    """Raw counts to degrees C: ``T = raw * scale_c + offset_c`` (float32 out)."""

    scale_c: float
    offset_c: float

    def __post_init__(self):
        if not (np.isfinite(self.scale_c) and self.scale_c != 0 and np.isfinite(self.offset_c)):
            raise ValueError(f"scale_c must be finite and non-zero and offset_c finite "
                             f"(got {self.scale_c!r}, {self.offset_c!r})")

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        return (np.asarray(raw, dtype=np.float64) * self.scale_c + self.offset_c).astype(np.float32)

    @classmethod
    def tlinear(cls, resolution_k: float = 0.01) -> "LinearY16":
        """Lepton TLinear at 0.01 K or 0.1 K per count."""
        if resolution_k not in (0.01, 0.1):
            raise ValueError(f"Lepton TLinear resolution is 0.01 or 0.1 K (got {resolution_k!r})")
        return cls(resolution_k, -ZERO_C_IN_CENTIKELVIN / 100.0)


class TelemetryLocation(enum.Enum):
    HEADER = "header"
    FOOTER = "footer"


def split_telemetry(frame: np.ndarray, image_rows: int,
                    location: TelemetryLocation = TelemetryLocation.FOOTER) -> tuple[np.ndarray, np.ndarray]:
    """Split a (image_rows + k, W) uint16 frame into the image (image_rows, W) and the
    telemetry words (k * W,) in transmission order. ValueError if there are no extra rows."""
    frame = np.asarray(frame)
    extra = frame.shape[0] - image_rows
    if frame.ndim != 2 or extra < 1 or extra * frame.shape[1] < TELEMETRY_ROW_WORDS:
        raise ValueError(f"a frame of shape {frame.shape} has no telemetry rows beyond {image_rows} image rows")
    if location is TelemetryLocation.FOOTER:
        return frame[:image_rows], frame[image_rows:].reshape(-1)
    return frame[extra:], frame[:extra].reshape(-1)


@dataclass(frozen=True, slots=True)
class LeptonTelemetry:
    revision: int
    uptime_ms: int
    status_bits: int
    frame_counter: int
    frame_mean: int
    fpa_temp_c: float
    housing_temp_c: float  # Lepton 2.x only; meaningless (reserved word) on 3.x
    fpa_temp_at_last_ffc_c: float
    uptime_at_last_ffc_ms: int

    @property
    def ffc_state(self) -> FfcState:
        return FfcState((self.status_bits >> STATUS_FFC_STATE_SHIFT) & 0x3)

    @property
    def ffc_desired(self) -> bool:
        return bool(self.status_bits & STATUS_FFC_DESIRED)

    @property
    def agc_on(self) -> bool:
        return bool(self.status_bits & STATUS_AGC_ON)

    @property
    def shutter_lockout(self) -> bool:
        return bool(self.status_bits & STATUS_SHUTTER_LOCKOUT)

    @property
    def overtemp_shutdown_imminent(self) -> bool:
        return bool(self.status_bits & STATUS_OVERTEMP_SHUTDOWN_IMMINENT)

    @property
    def ms_since_last_ffc(self) -> int:
        return (self.uptime_ms - self.uptime_at_last_ffc_ms) & 0xFFFFFFFF


TELEMETRY_ROW_C_START = 2 * TELEMETRY_ROW_WORDS
ROW_C_TLINEAR_ENABLE = 48
ROW_C_TLINEAR_RESOLUTION = 49
TLINEAR_RESOLUTION_K = {0: 0.1, 1: 0.01}


@dataclass(frozen=True, slots=True)
class TLinearState:
    """Telemetry row C words 48-49 of one frame. resolution_k is None for a code that is
    neither 0 (0.1 K) nor 1 (0.01 K)."""

    enabled: bool
    resolution_code: int
    resolution_k: float | None

    def problem(self, expected_resolution_k: float) -> str | None:
        """None when the frame is TLinear at ``expected_resolution_k``, else why it is not a
        temperature at the configured scale."""
        if not self.enabled:
            return ("telemetry row C says TLinear is off: the pixels are not kelvin-linear (radiometry "
                    "off or AGC/raw counts); switch TLinear on in the Lepton (it is not the PureThermal default)")
        if self.resolution_k is None:
            return f"telemetry row C gives an unknown TLinear resolution code {self.resolution_code}"
        if self.resolution_k != expected_resolution_k:
            return (f"telemetry row C says TLinear resolution {self.resolution_k:g} K per count, the rig file "
                    f"says resolution_k {expected_resolution_k:g}")
        return None


def parse_tlinear(words: np.ndarray) -> TLinearState:
    """TLinear state from the telemetry words in transmission order (rows A, B, C, ...).
    ValueError when row C is not there (fewer than 240 words)."""
    words = np.asarray(words)
    need = TELEMETRY_ROW_C_START + ROW_C_TLINEAR_RESOLUTION + 1
    if words.ndim != 1 or words.size < need:
        raise ValueError(f"TLinear state is in telemetry row C words 48-49: needs {need} words "
                         f"(got shape {words.shape})")
    enable = int(words[TELEMETRY_ROW_C_START + ROW_C_TLINEAR_ENABLE])
    code = int(words[TELEMETRY_ROW_C_START + ROW_C_TLINEAR_RESOLUTION])
    return TLinearState(enable == 1, code, TLINEAR_RESOLUTION_K.get(code))


def _u32(words: np.ndarray, i: int) -> int:
    return int(words[i]) | (int(words[i + 1]) << 16)


def _ck_to_c(value: int) -> float:
    return (int(value) - ZERO_C_IN_CENTIKELVIN) / 100.0


def parse_telemetry_row_a(words: np.ndarray) -> LeptonTelemetry:
    """Decode telemetry row A from its first 80 words (uint16, host order)."""
    words = np.asarray(words)
    if words.ndim != 1 or words.size < TELEMETRY_ROW_WORDS:
        raise ValueError(f"telemetry row A needs {TELEMETRY_ROW_WORDS} words (got shape {words.shape})")
    return LeptonTelemetry(
        revision=int(words[0]), uptime_ms=_u32(words, 1), status_bits=_u32(words, 3),
        frame_counter=_u32(words, 20), frame_mean=int(words[22]), fpa_temp_c=_ck_to_c(words[24]),
        housing_temp_c=_ck_to_c(words[26]), fpa_temp_at_last_ffc_c=_ck_to_c(words[29]),
        uptime_at_last_ffc_ms=_u32(words, 30),
    )
