"""A fake FLIR Lepton 3.x on a PureThermal board, as its Y16 UVC frames look: 160 x 122,
the image in TLinear counts (centikelvin at resolution code 1, decikelvin at 0), telemetry
rows A-D at the footer (rows 120-121).

Encoded here independently of hardware.lepton (the words are placed from the datasheet's
table): 32-bit fields least-significant word first; status bits 4-5 = FFC state.

Row C (words 160-239 of the footer) carries the radiometry state, per FLIR's datasheet
table "Telemetry Row C": word 48 TLinear enable state (1 on), word 49 TLinear resolution
(LEP_RAD_TLINEAR_RESOLUTION_E: 0 = 0.1 K, 1 = 0.01 K). ``tlinear`` / ``resolution_code``
set them; ``tlinear_off`` lists frames k sent with TLinear off.

Behaviour modelled: the sensor runs at ~26 Hz internally and the board forwards every third
frame (telemetry counter +3 per UVC frame, ~8.7 Hz); UVC duplicates (the same buffer content
twice, same counter); flat-field corrections: "imminent" for a while, then the video freezes
(image bit-identical, counter still advancing, state "in progress"), then "complete".
"""

from __future__ import annotations

import numpy as np

FFC_NEVER, FFC_IMMINENT, FFC_IN_PROGRESS, FFC_COMPLETE = 0, 1, 2, 3


#: TLinear counts per kelvin by resolution code (row C word 49: 0 = 0.1 K, 1 = 0.01 K)
COUNTS_PER_K = {0: 10.0, 1: 100.0}


def celsius_to_counts(t_c: np.ndarray, resolution_code: int) -> np.ndarray:
    """Y16 TLinear counts of temperatures t_c at the resolution a code gives."""
    return np.round((np.asarray(t_c, np.float64) + 273.15) * COUNTS_PER_K[resolution_code]).astype(np.uint16)


class FakeLepton:
    def __init__(self, seed: int = 0, base_c: float = 25.0, noise_c: float = 0.05,
                 initial_ffc_state: int = FFC_COMPLETE, telemetry: bool = True):
        self.rng = np.random.default_rng(seed)
        self.base_c = base_c
        self.noise_c = noise_c
        self.initial_state = initial_ffc_state
        self.telemetry = telemetry
        self.tlinear = True
        self.resolution_code = 1  # 0.01 K
        self.tlinear_off: set[int] = set()
        self.duplicates: set[int] = set()  # frame k repeats frame k-1 exactly
        self.ffc: list[tuple[int, int, int]] = []  # (first imminent k, imminent frames, frozen frames)
        self.truth: dict[int, dict] = {}
        self._last: np.ndarray | None = None
        self._frozen_image: np.ndarray | None = None
        self._counter = 1000

    def state_at(self, k: int) -> int:
        state = self.initial_state
        for start, n_imminent, n_frozen in self.ffc:
            if start <= k < start + n_imminent:
                return FFC_IMMINENT
            if start + n_imminent <= k < start + n_imminent + n_frozen:
                return FFC_IN_PROGRESS
            if k >= start + n_imminent + n_frozen:
                state = FFC_COMPLETE
        return state

    def scene_c(self) -> np.ndarray:
        x = np.linspace(0.0, 1.0, 160)[None, :]
        y = np.linspace(0.0, 1.0, 120)[:, None]
        return self.base_c + 10.0 * x + 2.0 * y + self.rng.normal(0.0, self.noise_c, (120, 160))

    def telemetry_rows(self, counter: int, state: int, uptime_ms: int, tlinear: bool = True,
                       resolution_code: int = 1) -> np.ndarray:
        w = np.zeros(320, np.uint16)
        w[160 + 48] = int(tlinear)  # row C word 48: TLinear enable state
        w[160 + 49] = resolution_code  # row C word 49: TLinear resolution
        w[0] = 0x000E  # telemetry revision

        def put32(i: int, v: int) -> None:
            w[i] = v & 0xFFFF
            w[i + 1] = (v >> 16) & 0xFFFF

        put32(1, uptime_ms)
        put32(3, (state << 4) | (1 << 12))  # FFC state, AGC bit set (as a distractor)
        put32(20, counter)
        w[22] = 30000
        w[24] = 30315  # FPA 30.00 C
        w[29] = 30215  # FPA at last FFC 29.00 C
        put32(30, max(0, uptime_ms - 60_000))
        return w.reshape(2, 160)

    def frame(self, k: int, mode) -> np.ndarray:
        rows = 122 if self.telemetry else 120
        assert (mode.fourcc, mode.width, mode.height) == ("Y16 ", 160, rows), mode
        if k in self.duplicates and self._last is not None:
            self.truth[k] = dict(self.truth[k - 1], duplicate=True)
            return self._last.copy()
        state = self.state_at(k)
        self._counter += 3
        if state == FFC_IN_PROGRESS:
            if self._frozen_image is None:
                self._frozen_image = self._last[:120].copy() if self._last is not None else \
                    celsius_to_counts(self.scene_c(), self.resolution_code)
            image = self._frozen_image
        else:
            self._frozen_image = None
            image = celsius_to_counts(self.scene_c(), self.resolution_code)
        out = np.empty((rows, 160), np.uint16)
        out[:120] = image
        if self.telemetry:
            on = self.tlinear and k not in self.tlinear_off
            out[120:] = self.telemetry_rows(self._counter, state, 1_000_000 + k * 115, on, self.resolution_code)
        self.truth[k] = dict(counter=self._counter, state=state, image_counts=image.copy(), duplicate=False)
        self._last = out
        return out.copy()
