"""The DMD projector: an image output (DRM/KMS or fbdev) and, optionally, its DLPC347x
control channel, composed into one :class:`labctl.devices.Projector`.

Safety rules, all enforced here:

- start-up leaves it dark and checks that: the displayed buffer reads back all zero and the
  link is full-range RGB where that can be known; LEDs disabled (read back), black curtain;
- the LEDs are enabled only when a non-dark image is first shown, after the image is up;
- ``dark()`` (LEDs off, curtain on, zero image) never raises and is called on every fault:
  any exception inside ``show`` darkens the projector before it propagates;
- ``close()`` and interpreter exit leave it dark.
"""

from __future__ import annotations

import atexit
import weakref
from contextlib import suppress
from typing import Protocol

import numpy as np

from hardware import dlpc347x as cmd
from hardware.dlpc_control import SUPPORTED_CONTROLLERS, Dlpc347xControl
from hardware.kms import DarkCheck
from labctl.errors import DeviceError
from labctl.frames import ShownImage


class ImageOutput(Protocol):
    """What the projector needs from a video output (KmsOutput, FbdevOutput)."""

    kind: str

    @property
    def size_px(self) -> tuple[int, int]: ...

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage: ...

    def dark(self, timeout_s: float) -> ShownImage: ...

    def verify_dark(self) -> DarkCheck: ...

    def describe(self) -> dict: ...

    def close(self) -> None: ...


_OPEN: "weakref.WeakSet[DmdProjector]" = weakref.WeakSet()


@atexit.register
def _dark_all_at_exit() -> None:
    for projector in list(_OPEN):
        projector.dark()


class DmdProjector:
    """A DLP projector heating the strip.

    output: the image output, already open (it starts dark). control: the DLPC347x channel,
    or None for a projector whose LEDs only its own firmware controls (then ``dark`` can only
    zero the image, and the start-up report says so). led_current: DAC codes used while lit;
    LEDs with code 0 stay disabled. dark_timeout_s: deadline of each step of ``dark``.
    """

    def __init__(self, output: ImageOutput, control: Dlpc347xControl | None, led_current: cmd.LedCurrent,
                 *, name: str = "projector", expected_controllers=SUPPORTED_CONTROLLERS,
                 dark_timeout_s: float = 0.05):
        self.output = output
        self.control = control
        self.name = name
        self.led_current = led_current
        self.dark_timeout_s = dark_timeout_s
        self._leds = cmd.LedEnable(led_current.red > 0, led_current.green > 0, led_current.blue > 0)
        self._lit = False
        self._closed = False
        self.last_dark_errors: list[str] = []
        self.report: dict = {"output": output.describe()}
        try:
            check = output.verify_dark()
            self.report["dark_check"] = {"ok": check.ok, "buffer_zero": check.buffer_zero,
                                         "rgb_range": check.rgb_range, **check.details}
            if not check.ok:
                raise DeviceError(name, f"the output is not verifiably dark at start-up: buffer zero = "
                                        f"{check.buffer_zero}, RGB range {check.rgb_range}, {check.details}")
            if control is None:
                self.report["control"] = "none: LEDs cannot be switched off from here, only the image"
            else:
                ident = control.check_identity(expected_controllers)
                self.report["controller"] = ident
                self.report["software_version"] = str(control.software_version())
                self.report.update(control.configure_fixed_irradiance(led_current))
                self.report["temperature_c"] = control.temperature_c()
                size = control.input_image_size()
                self.report["dlpc_input_size"] = (size.width, size.height)
                if (size.width, size.height) != tuple(output.size_px):
                    self.report["warning"] = (f"DLPC input image size {size.width}x{size.height} differs from the "
                                              f"output mode {output.size_px[0]}x{output.size_px[1]}")
        except BaseException:
            self.dark()
            self._release()
            raise
        _OPEN.add(self)

    @property
    def size_px(self) -> tuple[int, int]:
        return tuple(self.output.size_px)

    @property
    def lit(self) -> bool:
        """True while the LEDs are enabled (from the first non-dark image to the next dark)."""
        return self._lit

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        """Display ``image`` ((height, width) bool or uint8); on any failure the projector is
        darkened before the error propagates."""
        if self._closed:
            raise DeviceError(self.name, "show() on a closed projector")
        try:
            shown = self.output.show(image, timeout_s)
            if self.control is not None and not self._lit and np.any(image):
                self.control.set_curtain(False)
                self.control.set_led_enable(self._leds)
                self._lit = True
            return shown
        except (DeviceError, ValueError):
            self.dark()
            raise
        except BaseException as exc:
            self.dark()
            if isinstance(exc, Exception):
                raise DeviceError(self.name, f"unexpected {type(exc).__name__} while showing: {exc}") from exc
            raise

    def dark(self) -> None:
        """LEDs off, black curtain, zero image; never raises (failures go to last_dark_errors)."""
        errors = []
        if self.control is not None:
            try:
                self.control.leds_off(self.dark_timeout_s)
            except Exception as exc:  # noqa: BLE001 - the safety path must go on
                errors.append(f"LEDs off: {exc}")
            try:
                self.control.write(cmd.write_curtain(True), "curtain on", self.dark_timeout_s)
            except Exception as exc:  # noqa: BLE001
                errors.append(f"curtain: {exc}")
        self._lit = False
        try:
            self.output.dark(self.dark_timeout_s)
        except Exception as exc:  # noqa: BLE001
            errors.append(f"image: {exc}")
        self.last_dark_errors = errors

    def verify_dark(self) -> dict:
        """Read back that the projector is dark: LEDs disabled, buffer zero. DeviceError if not."""
        out = {}
        problems = []
        if self.control is not None:
            leds = self.control.led_enable()
            out["leds"] = (leds.red, leds.green, leds.blue)
            if leds.any:
                problems.append(f"LED enable reads {out['leds']}")
        check = self.output.verify_dark()
        out["buffer_zero"] = check.buffer_zero
        if not check.buffer_zero:
            problems.append("the displayed buffer is not all zero")
        if problems:
            raise DeviceError(self.name, "not dark: " + "; ".join(problems))
        return out

    def _release(self) -> None:
        if self.control is not None:
            with suppress(Exception):
                self.control.transport.close()
        with suppress(Exception):
            self.output.close()

    def close(self) -> None:
        """Leave the projector dark (verified where possible) and release it. Raises
        DeviceError after releasing if darkness could not be confirmed."""
        if self._closed:
            return
        self._closed = True
        _OPEN.discard(self)
        self.dark()
        problem = None
        try:
            self.verify_dark()
        except DeviceError as exc:
            problem = exc
        self._release()
        if problem is not None or self.last_dark_errors:
            detail = "; ".join(self.last_dark_errors + ([problem.problem] if problem else []))
            raise DeviceError(self.name, f"closed, but darkness is not confirmed: {detail}")

    def __enter__(self) -> "DmdProjector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
