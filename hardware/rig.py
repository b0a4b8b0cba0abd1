"""Build a real rig's devices from the ``devices`` section of a rig file, or probe them.

    devices:
      visible:   {driver: v4l2, device: /dev/video0, fourcc: GREY, width: 1920, height: 1080, fps: 50}
      thermal:   {driver: purethermal, device: /dev/video2}     # or driver: y16 with scale_c, offset_c
      projector: {output: {kind: kms, card: /dev/dri/card0, connector: HDMI-A-1},
                  control: {bus: /dev/i2c-1, address: 0x1B}, led_current: [0, 0, 1000]}

Every field is validated before any device is touched (ConfigError naming file, field and
value). :func:`open_devices` opens the projector first (it starts dark) and closes what it
opened if a later device fails. :func:`probe` opens each device, reads back its mode,
identity and temperature, and never lights anything: the LEDs are never enabled (and are
switched off if found on).

Tests inject fakes through :class:`Transports`; the defaults are the real ones.
"""

from __future__ import annotations

import math
from contextlib import suppress
from dataclasses import asdict, dataclass, field
from typing import Any, Callable

import numpy as np

from hardware import dlpc347x as cmd
from hardware.dlpc_control import SUPPORTED_CONTROLLERS, Dlpc347xControl, video_format_problem
from hardware.lepton import LinearY16, TelemetryLocation
from hardware.linux_io import Syscalls
from hardware.uvc_capture import stream_start_hint
from labctl.config import Section
from labctl.errors import ConfigError, DeviceError, LabctlError

VISIBLE_DRIVERS = ("v4l2",)
THERMAL_DRIVERS = ("purethermal", "y16")
OUTPUT_KINDS = ("kms", "fbdev")
FOURCCS = ("GREY", "Y16", "YUYV", "MJPG")
#: a thermal camera's default exposure_offset_s (labctl.frames, "Exposure time"), s: a
#: PureThermal board sends a frame after reading it whole from the Lepton and uvcvideo
#: stamps its first USB packet, at least one sensor frame (~37 ms at ~26 Hz) after the
#: exposure, whose content lags the scene by the bolometer's time constant (~12 ms);
#: unverified on the rig (docs/hardware.md: how to measure it)
DEFAULT_THERMAL_EXPOSURE_OFFSET_S = -0.05


def default_visible_exposure_offset_s(fps: float) -> float:
    """A visible camera's default exposure_offset_s, s: uvcvideo stamps the start of exposure
    (HARDWARE.md), the exposure's middle is half an exposure later, and the exposure is
    taken as half the frame period (0.25 / fps, 5 ms at 50 fps; an error of at most that)."""
    return 0.25 / fps


@dataclass
class Transports:
    """Where the drivers get their OS access; tests replace these with fakes."""

    capture_factory: Callable | None = None  # cv2.VideoCapture-like
    syscalls: Syscalls | None = None  # for DRM/KMS, fbdev and i2c-dev
    exists: Callable[[str], bool] | None = None  # device-node existence (reconnection)
    sysfs_root: str = "/"  # for USB-bandwidth hints


# --------------------------------------------------------------------------------------
# specifications (validated, nothing opened)
# --------------------------------------------------------------------------------------
def _stream_options(sec: Section) -> dict:
    opts = {
        "open_timeout_s": sec.number("open_timeout_s", 5.0, min=0.1),
        "first_frame_timeout_s": sec.number("first_frame_timeout_s", 3.0, min=0.1),
        "reconnect_timeout_s": sec.number("reconnect_timeout_s", 5.0, min=0.0),
        "read_timeout_s": sec.number("read_timeout_s", 1.0, min=0.05),
    }
    if sec.has("stale_after_s"):
        opts["stale_after_s"] = sec.number("stale_after_s", min=0.0, min_inclusive=False)
    if sec.has("buffers"):
        opts["buffer_count"] = sec.integer("buffers", min=1, max=10)
    return opts


@dataclass
class VisibleSpec:
    device: str
    fourcc: str
    width: int
    height: int
    fps: float
    options: dict = field(default_factory=dict)
    exposure_offset_s: float = 0.0  # the exposure's middle minus the frame's stamp (labctl.frames)


@dataclass
class ThermalSpec:
    driver: str
    device: str
    width: int
    height: int
    fps: float
    telemetry: TelemetryLocation | None
    to_celsius: Any  # LinearY16 or the centikelvin function
    conversion: str
    options: dict = field(default_factory=dict)
    tlinear_resolution_k: float | None = None  # checked against each frame's telemetry row C
    exposure_offset_s: float = DEFAULT_THERMAL_EXPOSURE_OFFSET_S  # the exposure's middle minus the stamp


@dataclass
class OutputSpec:
    kind: str
    path: str  # card or fbdev device
    connector: str | None
    width: int
    height: int
    refresh_hz: int
    require_full_range: bool


@dataclass
class ControlSpec:
    bus: str
    address: int
    timeout_s: float
    repeated_start: bool
    expected_controllers: tuple[str, ...]
    adapter_timeout_s: float | None = None  # I2C_TIMEOUT for the whole adapter, only if asked
    adapter_retries: int | None = None  # I2C_RETRIES for the whole adapter, only if asked


@dataclass
class ProjectorSpec:
    output: OutputSpec
    control: ControlSpec | None
    led_current: cmd.LedCurrent | None
    dark_timeout_s: float


@dataclass
class RigDevices:
    visible: VisibleSpec
    thermal: ThermalSpec
    projector: ProjectorSpec


def _device_path(sec: Section, key: str = "device") -> str:
    value = sec.raw(key)
    if isinstance(value, bool) or not isinstance(value, (str, int)) or (isinstance(value, str) and not value):
        raise sec.error(key, value, "must be a device path such as /dev/video0 (or its index)")
    if isinstance(value, int):
        if value < 0:
            raise sec.error(key, value, "a device index must be >= 0")
        return f"/dev/video{value}"
    if not value.startswith("/dev/"):
        raise sec.error(key, value, "must be a path under /dev/")
    return value


def parse_visible(sec: Section) -> VisibleSpec:
    sec.choice("driver", VISIBLE_DRIVERS)
    spec = VisibleSpec(
        device=_device_path(sec),
        fourcc=sec.choice("fourcc", FOURCCS + ("Y16 ",), "GREY").strip().ljust(4),
        width=sec.integer("width", min=1, max=16384), height=sec.integer("height", min=1, max=16384),
        fps=sec.number("fps", min=0.0, min_inclusive=False, max=1000.0),
        options=_stream_options(sec),
    )
    spec.exposure_offset_s = sec.number("exposure_offset_s", default_visible_exposure_offset_s(spec.fps),
                                        min=-1.0, max=1.0)
    sec.reject_unknown()
    return spec


def parse_thermal(sec: Section) -> ThermalSpec:
    driver = sec.choice("driver", THERMAL_DRIVERS)
    device = _device_path(sec)
    options = _stream_options(sec)
    options["freeze_after_s"] = sec.number("freeze_after_s", 0.5, min=0.0, min_inclusive=False)
    if driver == "purethermal":
        where = sec.choice("telemetry", ("footer", "header", "off"), "footer")
        res = sec.number("resolution_k", 0.01)
        if res not in (0.01, 0.1):
            raise sec.error("resolution_k", res, "Lepton TLinear resolution is 0.01 or 0.1 (K per count)")
        from hardware.lepton import centikelvin_to_celsius

        to_c = centikelvin_to_celsius if res == 0.01 else LinearY16.tlinear(0.1)
        conversion = "T = (v - 27315) / 100" if res == 0.01 else "T = (v - 2731.5) / 10"
        options["fps_tolerance"] = sec.number("fps_tolerance", 0.15, min=0.0, max=1.0)
        from hardware.thermal_camera import purethermal_mode_hint

        options["mode_hint"] = purethermal_mode_hint
        spec = ThermalSpec(driver, device, 160, 120, sec.number("fps", 9.0, min=0.0, min_inclusive=False),
                           None if where == "off" else TelemetryLocation(where), to_c, conversion, options,
                           None if where == "off" else res)
    else:
        scale = sec.number("scale_c")
        if scale == 0:
            raise sec.error("scale_c", scale, "must not be zero (degrees C per count)")
        offset = sec.number("offset_c")
        spec = ThermalSpec(driver, device, sec.integer("width", min=1, max=16384),
                           sec.integer("height", min=1, max=16384),
                           sec.number("fps", min=0.0, min_inclusive=False, max=1000.0), None,
                           LinearY16(scale, offset), f"T = raw * {scale:g} + {offset:g}", options)
    spec.exposure_offset_s = sec.number("exposure_offset_s", DEFAULT_THERMAL_EXPOSURE_OFFSET_S, min=-1.0, max=1.0)
    sec.reject_unknown()
    return spec


def parse_projector(sec: Section) -> ProjectorSpec:
    out_sec = sec.section("output")
    kind = out_sec.choice("kind", OUTPUT_KINDS)
    if kind == "kms":
        output = OutputSpec("kms", out_sec.string("card"), out_sec.string("connector"),
                            out_sec.integer("width", 1920, min=1), out_sec.integer("height", 1080, min=1),
                            out_sec.integer("refresh_hz", 60, min=1, max=1000),
                            out_sec.choice("rgb_range", ("full", "unchecked"), "full") == "full")
    else:
        output = OutputSpec("fbdev", out_sec.string("device"), None, out_sec.integer("width", 1920, min=1),
                            out_sec.integer("height", 1080, min=1), 0, False)
    out_sec.reject_unknown()

    control = None
    if sec.has("control") and sec.raw("control") is not None:
        c = sec.section("control")
        expected = c.raw("expected_controllers", list(SUPPORTED_CONTROLLERS))
        if (not isinstance(expected, list) or not expected
                or any(e not in cmd.CONTROLLER_IDS.values() for e in expected)):
            raise c.error("expected_controllers", expected,
                          f"must be a list of controller names from "
                          f"{', '.join(sorted(set(cmd.CONTROLLER_IDS.values())))}")
        control = ControlSpec(c.string("bus"), c.integer("address", 0x1B, min=0x03, max=0x77),
                              c.number("timeout_s", 0.1, min=0.001), c.boolean("repeated_start", False),
                              tuple(expected),
                              c.number("adapter_timeout_s", min=0.01, max=10.0) if c.has("adapter_timeout_s") else None,
                              c.integer("adapter_retries", min=0, max=10) if c.has("adapter_retries") else None)
        c.reject_unknown()
    else:
        sec.raw("control", None)

    led = None
    if sec.has("led_current"):
        codes = sec.array("led_current", length=3)
        for i, c in enumerate(codes):
            if c != int(c) or not 0 <= c <= cmd.LED_DAC_MAX:
                raise ConfigError(sec.file, f"{sec.field('led_current')}[{i}]", sec.raw("led_current")[i],
                                  f"must be a whole LED DAC code 0..{cmd.LED_DAC_MAX} (the DLPC's LED DACs are "
                                  f"10 bit; the list is R, G, B)")
        if control is None:
            raise sec.error("led_current", sec.raw("led_current"), "needs a control channel (projector.control) "
                                                                    "to be set")
        led = cmd.LedCurrent(*(int(c) for c in codes))
    elif control is not None:
        raise sec.error("led_current", None, "required with a control channel: three LED DAC codes [R, G, B]")
    spec = ProjectorSpec(output, control, led, sec.number("dark_timeout_s", 0.05, min=0.001))
    sec.reject_unknown()
    return spec


def parse_devices(devices: Section) -> RigDevices:
    """Validate the whole ``devices`` section (ConfigError on the first problem)."""
    rig = RigDevices(parse_visible(devices.section("visible")), parse_thermal(devices.section("thermal")),
                     parse_projector(devices.section("projector")))
    devices.reject_unknown()
    return rig


# --------------------------------------------------------------------------------------
# opening
# --------------------------------------------------------------------------------------
def _stream_kwargs(spec_options: dict, t: Transports) -> dict:
    kw = dict(spec_options)
    if t.capture_factory is not None:
        kw["capture_factory"] = t.capture_factory
    if t.exists is not None:
        kw["exists"] = t.exists

    def hint(device: str) -> str:
        from hardware.discovery import usb_bus_neighbours

        text = stream_start_hint(device)
        bus, others = usb_bus_neighbours(device, t.sysfs_root)
        if bus is not None and others:
            text += f" ({device} shares USB bus {bus} with {', '.join(others)})"
        return text

    kw["hint_for_stream_start"] = hint
    return kw


def open_visible(spec: VisibleSpec, t: Transports | None = None):
    from hardware.v4l2_camera import V4l2Camera

    t = t or Transports()
    return V4l2Camera(spec.device, spec.fourcc, spec.width, spec.height, spec.fps, name="visible",
                      exposure_offset_s=spec.exposure_offset_s, **_stream_kwargs(spec.options, t))


def open_thermal(spec: ThermalSpec, t: Transports | None = None):
    from hardware.thermal_camera import Y16ThermalCamera

    t = t or Transports()
    return Y16ThermalCamera(spec.device, to_celsius=spec.to_celsius, width=spec.width, height=spec.height,
                            fps=spec.fps, telemetry=spec.telemetry, telemetry_rows=2,
                            tlinear_resolution_k=spec.tlinear_resolution_k, name="thermal",
                            driver=spec.driver, exposure_offset_s=spec.exposure_offset_s,
                            **_stream_kwargs(spec.options, t))


def open_output(spec: OutputSpec, t: Transports | None = None):
    t = t or Transports()
    if spec.kind == "kms":
        from hardware.kms import KmsOutput

        return KmsOutput(spec.path, spec.connector, spec.width, spec.height, spec.refresh_hz, name="projector",
                         require_full_range=spec.require_full_range, syscalls=t.syscalls)
    from hardware.fbdev import FbdevOutput

    return FbdevOutput(spec.path, spec.width, spec.height, name="projector", syscalls=t.syscalls)


def open_control(spec: ControlSpec, t: Transports | None = None) -> Dlpc347xControl:
    from hardware.i2c import I2cDevice

    t = t or Transports()
    bus = I2cDevice(spec.bus, spec.address, name="projector", repeated_start=spec.repeated_start,
                    adapter_timeout_s=spec.adapter_timeout_s, adapter_retries=spec.adapter_retries,
                    syscalls=t.syscalls)
    return Dlpc347xControl(bus, name="projector", timeout_s=spec.timeout_s)


def open_projector(spec: ProjectorSpec, t: Transports | None = None):
    from hardware.projector import DmdProjector

    output = open_output(spec.output, t)
    control = None
    try:
        if spec.control is not None:
            control = open_control(spec.control, t)
        return DmdProjector(output, control, spec.led_current or cmd.LedCurrent(0, 0, 0), name="projector",
                            expected_controllers=spec.control.expected_controllers if spec.control else (),
                            dark_timeout_s=spec.dark_timeout_s)
    except BaseException:
        # DmdProjector darkens and releases what it was given; this covers a failure before it.
        if control is not None:
            control.transport.close()
        with suppress(Exception):
            output.close()
        raise


def open_devices(devices_section: Section, *, transports: Transports | None = None):
    """Open the rig's (visible, thermal, projector). The projector is opened first and left
    dark; if a camera fails, everything already opened is closed and the error propagates."""
    rig = parse_devices(devices_section)
    t = transports or Transports()
    projector = open_projector(rig.projector, t)
    opened: list = [projector]
    try:
        visible = open_visible(rig.visible, t)
        opened.append(visible)
        thermal = open_thermal(rig.thermal, t)
    except BaseException:
        for dev in reversed(opened):
            with suppress(LabctlError):
                dev.close()
        raise
    return visible, thermal, projector


# --------------------------------------------------------------------------------------
# probing
# --------------------------------------------------------------------------------------
@dataclass
class DeviceReport:
    """What probing one device found. ok is False when it could not be opened or checked."""

    name: str
    driver: str
    ok: bool
    details: dict = field(default_factory=dict)
    error: str | None = None

    def to_dict(self) -> dict:
        return asdict(self)

    def text(self) -> str:
        if not self.ok:
            return f"{self.name} ({self.driver}): FAILED: {self.error}"
        shown = ", ".join(f"{k}={v}" for k, v in self.details.items())
        return f"{self.name} ({self.driver}): ok: {shown}"


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else round(float(value), 4)
    if isinstance(value, (np.integer,)):
        return int(value)
    return value


def _probe_camera(name: str, driver: str, opener, timeout_s: float) -> DeviceReport:
    try:
        cam = opener()
    except DeviceError as exc:
        return DeviceReport(name, driver, False, error=exc.problem)
    try:
        frame = cam.latest(timeout_s)
        details = dict(cam.describe())
        details["frame_counter"] = frame.counter
        # uvcvideo stamps the first USB packet's arrival (not exposure): this is how long the
        # rest of the frame and the reader took after that, not the exposure-to-host latency
        details["stamp_to_arrival_s"] = frame.t_host_s - frame.t_device_s
        if hasattr(frame, "temp_c"):
            t = frame.temp_c
            details.update(temp_min_c=float(t.min()), temp_median_c=float(np.median(t)), temp_max_c=float(t.max()),
                           frame_ffc_state=frame.ffc_state.name, frozen=frame.frozen)
        else:
            details.update(frame_shape=list(frame.image.shape), frame_dtype=str(frame.image.dtype),
                           mean_level=float(frame.image.mean()))
        return DeviceReport(name, driver, True, _jsonable(details))
    except DeviceError as exc:
        return DeviceReport(name, driver, False, error=exc.problem)
    finally:
        cam.close()


def _probe_control(control: Dlpc347xControl) -> dict:
    """Read-only state of the DLPC (LEDs switched off if they were on, nothing else written)."""
    d: dict = {"controller": control.controller_id(), "software_version": str(control.software_version())}
    short = control.short_status()
    d["status_errors"] = short.errors + control.system_status().errors
    d["temperature_c"] = control.temperature_c()
    d["operating_mode"] = control.operating_mode().name
    d["external_video_format"] = control.external_video_format().name
    d["led_control_method"] = control.led_control_method().name
    leds = control.led_enable()
    d["leds_enabled"] = [leds.red, leds.green, leds.blue]
    if leds.any:
        control.set_led_enable(cmd.LedEnable(False, False, False))
        d["leds_switched_off"] = True
    d["led_current"] = list(control.led_current().as_tuple())
    d["led_max_current"] = list(control.led_max_current().as_tuple())
    d["labb"] = control.labb().control.name
    d["caic_max_lumens_gain"] = control.caic().max_lumens_gain
    d["image_freeze"] = control.image_freeze()
    size = control.input_image_size()
    d["input_image_size"] = [size.width, size.height]
    return d


def _probe_projector(spec: ProjectorSpec, t: Transports) -> DeviceReport:
    driver = spec.output.kind + ("+dlpc347x" if spec.control else "")
    details: dict = {}
    problems: list[str] = []
    try:
        output = open_output(spec.output, t)
    except DeviceError as exc:
        return DeviceReport("projector", driver, False, error=exc.problem)
    try:
        details["output"] = output.describe()
        check = output.verify_dark()
        details["dark_check"] = {"ok": check.ok, "buffer_zero": check.buffer_zero, "rgb_range": check.rgb_range}
        if not check.ok:
            problems.append(f"output not verifiably dark (buffer zero {check.buffer_zero}, range {check.rgb_range})")
    finally:
        output.close()
    if spec.control is not None:
        control = None
        try:
            control = open_control(spec.control, t)
            details.update(_probe_control(control))
            if details["controller"] not in spec.control.expected_controllers:
                problems.append(f"controller {details['controller']} is not one of "
                                f"{', '.join(spec.control.expected_controllers)}")
            if details["status_errors"]:
                problems.append("DLPC status: " + ", ".join(details["status_errors"]))
            video_problem = video_format_problem(cmd.ExternalVideoFormat[details["external_video_format"]])
            if video_problem:
                problems.append(video_problem)
            over = [v > m for v, m in zip(spec.led_current.as_tuple(), details["led_max_current"])]
            if any(over):
                problems.append(f"led_current {list(spec.led_current.as_tuple())} exceeds the board maximum "
                                f"{details['led_max_current']}")
        except DeviceError as exc:
            problems.append(exc.problem)
        finally:
            if control is not None:
                control.transport.close()
    else:
        details["control"] = "none (LEDs cannot be switched from here)"
    return DeviceReport("projector", driver, not problems, _jsonable(details),
                        "; ".join(problems) if problems else None)


def probe(devices_section: Section, *, transports: Transports | None = None,
          frame_timeout_s: float = 3.0) -> list[DeviceReport]:
    """Open each device in turn, read back what it is and how it is set, close it again.

    Returns one report per device (visible, thermal, projector); device failures are
    reported, not raised. ConfigError (a bad rig file) is raised before anything is opened.
    """
    rig = parse_devices(devices_section)
    t = transports or Transports()
    reports = [_probe_projector(rig.projector, t)]
    reports.append(_probe_camera("visible", "v4l2", lambda: open_visible(rig.visible, t), frame_timeout_s))
    reports.append(_probe_camera("thermal", rig.thermal.driver, lambda: open_thermal(rig.thermal, t),
                                 frame_timeout_s))
    reports[2].details.setdefault("conversion", rig.thermal.conversion)
    return reports


__all__ = ["open_devices", "probe", "parse_devices", "DeviceReport", "Transports", "RigDevices"]
