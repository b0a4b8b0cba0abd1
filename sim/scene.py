"""Scene files: the simulated world a ``backend: sim`` rig runs (schema, defaults, loader).

A scene (YAML, read through :class:`labctl.config.Section`, so every error names the file,
the dotted field and the value) describes the strip, its material and calibration curve,
the heat and shape models, the optics of the three devices, the cameras' and projector's
timing and image formation, noise, seeds and injected faults. Every field is optional; the
defaults are the lab's rig (PHYSICS.md section 1, HARDWARE.md). ``examples/scenes/default.yaml``
spells them all out; docs/sim.md is the reference.

    version: 1
    kind: scene
    name: lab-default
    seed: 0                       # seeds the renderers' noise banks and every frame's noise
    strip:                        # PHYSICS.md section 1
      length_mm: 40.0             # free length L between the clamps
      thickness_mm: 0.6           # in the plane of bending (the band the cameras see)
      width_mm: 3.5               # along the line of sight
      apparent_width_mm: null     # band width seen side-on (null: the thickness)
      eps: 0.012                  # end shortening; the clamps are L (1 - eps) apart
      bc: clamped                 # clamped | pinned | mixed (clamped left, pinned right)
      initial_state: up           # up | down: the pre-buckled arch (y > 0 at the centre is up)
      imperfection_per_L: 1.0e-5  # persistent kbar delta sin(2 pi s) added in every model
    material:
      kbar_curve: default         # default | a curve file (YAML/CSV) | an embedded curve mapping
      heated_depth_mm: 0.6        # sim.material.StripThermal (sources in its docstring)
      density_kg_m3: 1100.0
      specific_heat_j_kgk: 1150.0
      conductivity_w_mk: 0.2
      absorptance: 0.9
      loss_coefficient_w_m2k: 12.0
      clamp_conductance_w_k: 3.6e-3
      youngs_modulus_pa: 3.0e+6   # bending time T_b = 0.177 s (sim.rod_units)
      zeta_air: 0.01              # damping ratios of the first mode (sim.rod_units.Damping)
      zeta_material: 0.04
    heat:
      n_cells: 200                # finite-volume cells along the strip (0.2 mm)
      scheme: tr-bdf2             # tr-bdf2 | backward-euler | crank-nicolson
      ambient_c: 22.0
      clamp_temp_c: null          # null: ambient; one value or [left, right]
      initial_temp_c: null        # null: ambient
    shape:
      model: auto                 # auto | shallow | nonlinear | rod (sim.shape_model)
      auto_tolerance: 0.01        # auto: shallow while its expected error is below this
      n_modes: 64                 # shallow modal model
      rod_segments: 100
      rod_dt: 0.002               # rod time step, bending times
      branch_change: 0.3          # larger relative shape change = branch lost (elastica.track)
      handback_tolerance: null    # rod -> quasi-static when within this (null: automatic)
      settle_speed: 1.0e-3        # rod rms node speed (L/T_b) below which hand-back is tried
      grid_points: 401            # shape grid (uniform in s, ends included)
      stations: 201               # stations drawn by the renderers and returned as truth
    world:
      max_dt_s: 0.02              # longest world step
      time_quantum_s: 1.0e-4      # world times are whole multiples of this
    optics:
      clamp_length_mm: 5.0
      clamp_height_mm: 4.0
      visible:   {width_px: 1920, height_px: 1080, ...}   # sim.optics.CameraPose fields
      thermal:   {width_px: 160, height_px: 120, ...}
      projector: {...}                                   # 1920 x 1080 over 40 x 22.5 mm
    projector:
      full_power_w_m2: 7500.0     # code 255 (or True)
      gamma: 1.0
      refresh_hz: 60.0
      latency_s: 0.0167           # show() -> first vblank at or after now + latency (one frame)
    visible:
      fps: 50.0
      phase_s: 0.0                # first exposure starts here
      latency_s: 0.005            # end of exposure -> frame available
      render: true                # false: frames carry an empty image (truth-only runs)
      history_frames: 16          # snapshots kept for frames_since() (high-rate recording)
      rendering: {...}            # sim.render_visible.VisibleSettings fields (not seed/width)
    thermal:
      fps: 8.7
      phase_s: 0.0
      latency_s: 0.03
      render: true
      history_frames: 8
      rendering: {...}            # sim.render_thermal.ThermalSettings fields (not seed/width)
      spots: []                   # [{x_mm, y_mm, sigma_mm, delta_k}] warm background patches
      background_heating: {gain_k_per_w_m2: 2.0e-3, time_constant_s: 10.0, spread_mm: 1.0}
      ffc: {times_s: [], period_s: 180.0, first_s: 180.0, duration_s: 2.0, imminent_s: 2.0,
            startup: false}
    faults: []                    # sim.faults (one mapping per fault)

:func:`load_scene` reads a file, :func:`scene_from_mapping` a dict (tests), :func:`default_scene`
gives the defaults. :func:`build_optics` turns a scene into the rig's
:class:`sim.optics.RigOptics`, the single source of truth for where everything is.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labctl.config import Section, load_yaml
from labctl.errors import ConfigError
from labctl.frames import FfcState
from labctl.kbar_curve import KbarCurve, load_kbar_curve
from labctl.strip import StripGeometry
from labctl.bc import BC
from sim.faults import parse_faults
from sim.heat import Scheme
from sim.material import ROOM_TEMP_C, StripThermal, default_kbar_curve
from sim.optics import (CameraPose, RigOptics, camera_from_pose, default_clamps, default_projector_pose,
                        default_thermal_pose, default_visible_pose)
from sim.projected_image import ProjectorLight
from sim.render_thermal import ThermalSettings, ThermalSpot
from sim.render_visible import VisibleSettings
from sim.rod import DT_MAX
from sim.rod_units import Damping, StripMaterial

__all__ = [
    "SCENE_VERSION", "SHAPE_MODELS", "INITIAL_STATES", "HeatSpec", "ShapeSpec", "WorldSpec", "OpticsSpec",
    "ProjectorSpec", "FfcSchedule", "BackgroundHeating", "VisibleSpec", "ThermalSpec", "Scene", "load_scene",
    "scene_from_mapping", "default_scene", "build_optics",
]

SCENE_VERSION = 1
SCENE_KIND = "scene"
SHAPE_MODELS = ("auto", "shallow", "nonlinear", "rod")
INITIAL_STATES = ("up", "down")


# --------------------------------------------------------------------------------------
# The parts of a scene
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HeatSpec:
    """The heat model's grid, scheme and boundary temperatures (sim.heat.HeatModel).

    n_cells: finite-volume cells along the strip. scheme: time integration.
    ambient_c: air temperature, C. clamp_temp_c: (left, right) clamp temperatures, C.
    initial_temp_c: uniform initial strip temperature, C.
    """

    n_cells: int = 200
    scheme: str = Scheme.TR_BDF2.value
    ambient_c: float = ROOM_TEMP_C
    clamp_temp_c: tuple[float, float] = (ROOM_TEMP_C, ROOM_TEMP_C)
    initial_temp_c: float = ROOM_TEMP_C


@dataclass(frozen=True)
class ShapeSpec:
    """Which shape model runs and its resolution (see :mod:`sim.shape_model`).

    model: "auto", "shallow", "nonlinear" or "rod". auto_tolerance: the largest expected
    relative error ``auto`` accepts from the shallow model. n_modes: modes of the shallow
    model. rod_segments, rod_dt (T_b): the discrete rod. branch_change: relative RMS change
    of theta beyond which a quasi-static solve counts as having left its branch.
    handback_tolerance: relative RMS theta difference between the settled rod and the
    quasi-static equilibrium that hands back (None: automatic, from the model's expected error).
    settle_speed: rms node speed of the rod (L / T_b) below which hand-back is tried.
    grid_points: points of the shape grid (uniform in s, ends included).
    stations: stations drawn and reported as truth (uniform in s, ends included).
    """

    model: str = "auto"
    auto_tolerance: float = 0.01
    n_modes: int = 64
    rod_segments: int = 100
    rod_dt: float = 2e-3
    branch_change: float = 0.3
    handback_tolerance: float | None = None
    settle_speed: float = 1e-3
    grid_points: int = 401
    stations: int = 201


@dataclass(frozen=True)
class WorldSpec:
    """Time stepping of the world: longest step and the time quantum (s)."""

    max_dt_s: float = 0.02
    time_quantum_s: float = 1e-4


@dataclass(frozen=True)
class OpticsSpec:
    """Device poses (sim.optics.CameraPose) and the clamps' size, mm."""

    visible: CameraPose
    thermal: CameraPose
    projector: CameraPose
    clamp_length_mm: float = 5.0
    clamp_height_mm: float = 4.0


@dataclass(frozen=True)
class ProjectorSpec:
    """The projector: radiometry, refresh and the latency from show() to the DMD."""

    light: ProjectorLight = field(default_factory=ProjectorLight)
    refresh_hz: float = 60.0
    latency_s: float = 0.0167


@dataclass(frozen=True)
class FfcSchedule:
    """When the thermal camera runs its flat-field corrections (HARDWARE.md: at start-up,
    about every 3 minutes; the video freezes for 1-3 s; "imminent" ~2 s ahead).

    times_s: explicit start times, s. period_s / first_s: a periodic schedule as well
    (period None: none). duration_s: length of each freeze. imminent_s: how long before each
    start the camera flags "imminent". startup: an FFC at t = 0 (otherwise the start-up FFC
    is taken as done before the run, and the state starts as COMPLETE).
    """

    times_s: tuple[float, ...] = ()
    period_s: float | None = 180.0
    first_s: float = 180.0
    duration_s: float = 2.0
    imminent_s: float = 2.0
    startup: bool = False

    def starts_until(self, t_max_s: float) -> list[float]:
        """Sorted FFC start times <= t_max_s (explicit, periodic and start-up)."""
        out = set(t for t in self.times_s if t <= t_max_s)
        if self.startup:
            out.add(0.0)
        if self.period_s is not None:
            k = 0
            while self.first_s + k * self.period_s <= t_max_s:
                out.add(self.first_s + k * self.period_s)
                k += 1
        return sorted(out)

    def state_at(self, t_s: float) -> FfcState:
        """The FFC state the camera reports at time t_s (COMPLETE outside the freezes and their
        "imminent" lead: the start-up correction is done before t = 0 unless ``startup``)."""
        for start in self.starts_until(t_s + self.imminent_s):
            if start <= t_s < start + self.duration_s:
                return FfcState.IN_PROGRESS
            if start - self.imminent_s <= t_s < start:
                return FfcState.IMMINENT
        return FfcState.COMPLETE


@dataclass(frozen=True)
class BackgroundHeating:
    """The backdrop warming where projector light misses the strip.

    Each thermal pixel's background rises towards gain x (absorbed-light irradiance blurred
    by ``spread_mm``) with first-order lag ``time_constant_s``. Defaults are plausible (a
    dark card behind the strip: 15 K under full power, over ~10 s, spread by 1 mm), not
    measurements of the rig.
    """

    gain_k_per_w_m2: float = 2e-3
    time_constant_s: float = 10.0
    spread_mm: float = 1.0


@dataclass(frozen=True)
class VisibleSpec:
    """The visible camera's timing and image formation.

    fps: frame rate. phase_s: start of the first exposure. latency_s: from the end of the
    exposure to the frame being available. render: False gives frames with an empty image
    (0 x 0; truth-only runs). history_frames: snapshots kept for ``frames_since``.
    settings: :class:`sim.render_visible.VisibleSettings` (seed and width from the scene).
    """

    fps: float = 50.0
    phase_s: float = 0.0
    latency_s: float = 0.005
    render: bool = True
    history_frames: int = 16
    settings: VisibleSettings = field(default_factory=VisibleSettings)


@dataclass(frozen=True)
class ThermalSpec:
    """The thermal camera: timing, image formation, background and FFC schedule."""

    fps: float = 8.7
    phase_s: float = 0.0
    latency_s: float = 0.03
    render: bool = True
    history_frames: int = 8
    settings: ThermalSettings = field(default_factory=ThermalSettings)
    spots: tuple[ThermalSpot, ...] = ()
    background_heating: BackgroundHeating = field(default_factory=BackgroundHeating)
    ffc: FfcSchedule = field(default_factory=FfcSchedule)


@dataclass(frozen=True)
class Scene:
    """A complete simulated world (see the module docstring for every field's meaning)."""

    name: str
    seed: int
    geometry: StripGeometry
    bc: BC
    initial_state: str
    imperfection_per_L: float
    thermal_props: StripThermal
    mechanics: StripMaterial
    damping: Damping
    kbar_curve: KbarCurve
    kbar_curve_source: str
    heat: HeatSpec
    shape: ShapeSpec
    world: WorldSpec
    optics: OpticsSpec
    projector: ProjectorSpec
    visible: VisibleSpec
    thermal: ThermalSpec
    faults: tuple = ()
    file: str | None = None

    @property
    def eps(self) -> float:
        return self.geometry.eps

    @property
    def span_mm(self) -> float:
        return self.geometry.length_mm * (1.0 - self.geometry.eps)

    def with_changes(self, **sections: Any) -> "Scene":
        """A copy with whole parts replaced (e.g. ``visible=replace(scene.visible, render=False)``)."""
        return dataclasses.replace(self, **sections)


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------


def _dataclass_error(sec: Section, cls: type, exc: ValueError, value: Any) -> ConfigError:
    """A ConfigError for a dataclass's own validation message, naming the field it names."""
    msg = str(exc)
    for f in dataclasses.fields(cls):
        if f"{cls.__name__}.{f.name}" in msg:
            return ConfigError(sec.file, sec.field(f.name), sec.data.get(f.name, value), msg)
    return ConfigError(sec.file, sec.field(""), value, msg)


def _read_fields(sec: Section, cls: type, skip: tuple[str, ...] = (), **fixed: Any):
    """Build dataclass ``cls`` from the keys of ``sec`` whose names are its fields.

    Each value is read with the accessor matching the type of the field's default (number,
    whole number, true/false, text, a pair of numbers); ``fixed`` values are set by the
    scene and may not appear in the file; ``skip`` fields keep their defaults.
    """
    kwargs: dict[str, Any] = dict(fixed)
    defaults = cls()  # every class read here has defaults for all fields
    for f in dataclasses.fields(cls):
        if f.name in fixed or f.name in skip or f.name.startswith("_"):
            continue
        default = getattr(defaults, f.name)
        if not (isinstance(default, (bool, int, float, str)) or (
                isinstance(default, tuple) and len(default) == 2 and all(isinstance(v, float) for v in default))):
            continue  # not a field a scene sets
        if sec.has(f.name):
            kwargs[f.name] = sec.like(f.name, default)
        else:
            sec.accept(f.name)
    for name in fixed:
        if sec.has(name):
            raise sec.error(name, sec.data[name], "set by the scene elsewhere; remove it here")
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise _dataclass_error(sec, cls, exc, None) from None


def _positive(sec: Section, key: str, default: float) -> float:
    return sec.number(key, default, min=0.0, min_inclusive=False)


def _pair_or_number(sec: Section, key: str, default: tuple[float, float]) -> tuple[float, float]:
    raw = sec.raw(key, None)
    if raw is None:
        return default
    if isinstance(raw, (list, tuple)):
        a = sec.array(key, length=2)
        return float(a[0]), float(a[1])
    v = sec.number(key)
    return v, v


def _read_strip(sec: Section) -> tuple[StripGeometry, BC, str, float]:
    length = _positive(sec, "length_mm", 40.0)
    thickness = _positive(sec, "thickness_mm", 0.6)
    width = _positive(sec, "width_mm", 3.5)
    apparent = sec.raw("apparent_width_mm", None)
    if apparent is not None:
        apparent = _positive(sec, "apparent_width_mm", 0.6)
    eps = sec.number("eps", 0.012, min=0.0, max=0.5, min_inclusive=False, max_inclusive=False)
    bc = BC.parse(sec.choice("bc", tuple(b.value for b in BC), default=BC.CLAMPED.value))
    state = sec.choice("initial_state", INITIAL_STATES, default="up")
    imperfection = sec.number("imperfection_per_L", 1e-5, min=-1.0, max=1.0)
    sec.reject_unknown()
    return StripGeometry(length, thickness, width, eps, apparent), bc, state, imperfection


def _read_curve(sec: Section) -> tuple[KbarCurve, str]:
    raw = sec.raw("kbar_curve", "default")
    if raw == "default":
        return default_kbar_curve(), "default (sim.material.default_kbar_curve)"
    if isinstance(raw, dict):
        return KbarCurve.from_section(sec.section("kbar_curve")), f"embedded in {sec.file or 'the scene'}"
    path = sec.path_value("kbar_curve")
    return load_kbar_curve(path), str(path)


def _read_material(sec: Section, geometry: StripGeometry
                   ) -> tuple[StripThermal, StripMaterial, tuple[float, float], KbarCurve, str]:
    """(thermal properties, mechanical material, (zeta_air, zeta_material), curve, curve source)."""
    curve, source = _read_curve(sec)
    thermal = _read_fields(sec, StripThermal, geometry=geometry)
    e_mod = _positive(sec, "youngs_modulus_pa", 3.0e6)
    zeta_air = sec.number("zeta_air", 0.01, min=0.0, max=2.0)
    zeta_mat = sec.number("zeta_material", 0.04, min=0.0, max=2.0)
    sec.reject_unknown()
    mech = StripMaterial(geometry.length_mm * 1e-3, geometry.width_mm * 1e-3, geometry.thickness_mm * 1e-3,
                         e_mod, thermal.density_kg_m3)
    return thermal, mech, (zeta_air, zeta_mat), curve, source


def _read_heat(sec: Section) -> HeatSpec:
    n = sec.integer("n_cells", 200, min=4, max=20000)
    scheme = sec.choice("scheme", tuple(s.value for s in Scheme), default=Scheme.TR_BDF2.value)
    ambient = sec.number("ambient_c", ROOM_TEMP_C, min=-50.0, max=200.0)
    clamps = _pair_or_number(sec, "clamp_temp_c", (ambient, ambient))
    for i, v in enumerate(clamps):
        if not -50.0 <= v <= 400.0:
            raise ConfigError(sec.file, f"{sec.field('clamp_temp_c')}[{i}]" if isinstance(sec.raw("clamp_temp_c"), list)
                              else sec.field("clamp_temp_c"), v, "must be within -50 .. 400 C")
    init = sec.raw("initial_temp_c", None)
    init_c = ambient if init is None else sec.number("initial_temp_c", min=-50.0, max=400.0)
    sec.reject_unknown()
    return HeatSpec(n, scheme, ambient, clamps, init_c)


def _read_shape(sec: Section) -> ShapeSpec:
    model = sec.choice("model", SHAPE_MODELS, default="auto")
    tol = sec.number("auto_tolerance", 0.01, min=0.0, min_inclusive=False, max=1.0)
    n_modes = sec.integer("n_modes", 64, min=4, max=400)
    segs = sec.integer("rod_segments", 100, min=8, max=2000)
    rod_dt = sec.number("rod_dt", 2e-3, min=0.0, min_inclusive=False, max=DT_MAX)
    change = sec.number("branch_change", 0.3, min=0.0, min_inclusive=False, max=2.0)
    hb = sec.raw("handback_tolerance", None)
    handback = None if hb is None else sec.number("handback_tolerance", min=0.0, min_inclusive=False, max=1.0)
    settle = sec.number("settle_speed", 1e-3, min=0.0, min_inclusive=False)
    grid = sec.integer("grid_points", 401, min=17, max=20001)
    stations = sec.integer("stations", 201, min=4, max=20001)
    sec.reject_unknown()
    return ShapeSpec(model, tol, n_modes, segs, rod_dt, change, handback, settle, grid, stations)


def _read_world(sec: Section) -> WorldSpec:
    quantum = sec.number("time_quantum_s", 1e-4, min=1e-7, max=0.01)
    max_dt = sec.number("max_dt_s", 0.02, min=quantum, max=1.0)
    sec.reject_unknown()
    return WorldSpec(max_dt, quantum)


_POSE_FIELDS = ("width_px", "height_px", "px_per_mm", "distance_mm", "yaw_deg", "pitch_deg", "roll_deg",
                "k1", "k2", "k3", "p1", "p2")


def _read_pose(sec: Section, default: CameraPose, sized: Any | None) -> CameraPose:
    """A CameraPose: ``sized(width, height)`` gives the default pose for a chosen image size."""
    if sized is not None and (sec.has("width_px") or sec.has("height_px")):
        w = sec.integer("width_px", default.width_px, min=8, max=20000)
        h = sec.integer("height_px", default.height_px, min=8, max=20000)
        default = sized(w, h)
    sec.accept(*(n for n in _POSE_FIELDS if sized is not None or n not in ("width_px", "height_px")), "target_mm")
    changes: dict[str, Any] = {}
    for name in _POSE_FIELDS:
        if not sec.has(name):
            continue
        if name in ("width_px", "height_px"):
            if sized is None:
                raise sec.error(name, sec.data[name], "the projector's size is fixed by projector.light (1920 x 1080)")
            continue
        changes[name] = sec.number(name)
    if sec.has("target_mm"):
        t = sec.array("target_mm", length=2)
        changes["target_mm"] = (float(t[0]), float(t[1]))
    sec.reject_unknown()
    try:
        return dataclasses.replace(default, **changes)
    except ValueError as exc:
        raise _dataclass_error(sec, CameraPose, exc, None) from None


def _read_optics(sec: Section, span_mm: float) -> OpticsSpec:
    vis = _read_pose(sec.section("visible"), default_visible_pose(span_mm),
                     lambda w, h: default_visible_pose(span_mm, w, h))
    th = _read_pose(sec.section("thermal"), default_thermal_pose(span_mm),
                    lambda w, h: default_thermal_pose(span_mm, w, h))
    pr = _read_pose(sec.section("projector"), default_projector_pose(span_mm), None)
    cl = _positive(sec, "clamp_length_mm", 5.0)
    ch = _positive(sec, "clamp_height_mm", 4.0)
    sec.reject_unknown()
    return OpticsSpec(vis, th, pr, cl, ch)


def _read_projector(sec: Section) -> ProjectorSpec:
    power = sec.number("full_power_w_m2", 7500.0, min=0.0)
    gamma = sec.number("gamma", 1.0, min=0.0, min_inclusive=False, max=10.0)
    refresh = sec.number("refresh_hz", 60.0, min=1.0, max=1000.0)
    latency = sec.number("latency_s", 0.0167, min=0.0, max=1.0)
    sec.reject_unknown()
    return ProjectorSpec(ProjectorLight(power, gamma), refresh, latency)


def _read_timing(sec: Section, fps: float, latency: float, history: int) -> dict[str, Any]:
    return {
        "fps": sec.number("fps", fps, min=0.01, max=10000.0),
        "phase_s": sec.number("phase_s", 0.0, min=0.0, max=3600.0),
        "latency_s": sec.number("latency_s", latency, min=0.0, max=10.0),
        "render": sec.boolean("render", True),
        "history_frames": sec.integer("history_frames", history, min=1, max=100000),
    }


def _read_visible(sec: Section, seed: int, width_mm: float) -> VisibleSpec:
    timing = _read_timing(sec, 50.0, 0.005, 16)
    rsec = sec.section("rendering")
    settings = _read_fields(rsec, VisibleSettings, seed=seed, apparent_width_mm=width_mm)
    rsec.reject_unknown()
    sec.reject_unknown()
    return VisibleSpec(settings=settings, **timing)


def _read_ffc(sec: Section) -> FfcSchedule:
    sec.accept("times_s")
    times = tuple(float(t) for t in sec.array("times_s", [])) if sec.has("times_s") else ()
    for i, t in enumerate(times):
        if t < 0:
            raise ConfigError(sec.file, f"{sec.field('times_s')}[{i}]", t, "must be >= 0")
    period = sec.raw("period_s", 180.0)
    period_s = None if period is None else sec.number("period_s", 180.0, min=1.0)
    first = sec.number("first_s", 180.0 if period_s is None else period_s, min=0.0)
    duration = sec.number("duration_s", 2.0, min=0.0, min_inclusive=False, max=60.0)
    imminent = sec.number("imminent_s", 2.0, min=0.0, max=60.0)
    startup = sec.boolean("startup", False)
    if period_s is not None and period_s <= duration + imminent:
        raise sec.error("period_s", period_s, f"must exceed duration_s + imminent_s ({duration + imminent:g} s)")
    sec.reject_unknown()
    return FfcSchedule(times, period_s, first, duration, imminent, startup)


def _read_thermal(sec: Section, seed: int, width_mm: float) -> ThermalSpec:
    timing = _read_timing(sec, 8.7, 0.03, 8)
    rsec = sec.section("rendering")
    settings = _read_fields(rsec, ThermalSettings, skip=("band_um",), seed=seed + 1, apparent_width_mm=width_mm)
    rsec.accept("band_um")
    if rsec.has("band_um"):
        band = rsec.array("band_um", length=2)
        try:
            settings = dataclasses.replace(settings, band_um=(float(band[0]), float(band[1])))
        except ValueError as exc:
            raise rsec.error("band_um", band.tolist(), str(exc)) from None
    rsec.reject_unknown()
    spots = []
    for s in sec.sections("spots", []):
        try:
            spots.append(ThermalSpot(s.number("x_mm"), s.number("y_mm"), _positive(s, "sigma_mm", 1.0),
                                     s.number("delta_k", min=-100.0, max=300.0)))
        except ValueError as exc:
            raise s.error("sigma_mm", s.data.get("sigma_mm"), str(exc)) from None
        s.reject_unknown()
    bsec = sec.section("background_heating")
    heating = BackgroundHeating(bsec.number("gain_k_per_w_m2", 2e-3, min=0.0, max=1.0),
                                _positive(bsec, "time_constant_s", 10.0),
                                bsec.number("spread_mm", 1.0, min=0.0, max=50.0))
    bsec.reject_unknown()
    ffc = _read_ffc(sec.section("ffc"))
    sec.reject_unknown()
    return ThermalSpec(settings=settings, spots=tuple(spots), background_heating=heating, ffc=ffc, **timing)


def scene_from_mapping(data: dict, file: str | None = None) -> Scene:
    """A validated :class:`Scene` from a mapping (the parsed YAML); ConfigError on any problem."""
    sec = Section(data, file, "")
    version = sec.integer("version", SCENE_VERSION, min=1)
    if version > SCENE_VERSION:
        raise sec.error("version", version,
                        f"written for a newer labctl (this one reads scene version {SCENE_VERSION})")
    sec.choice("kind", (SCENE_KIND,), default=SCENE_KIND)
    name = sec.string("name", Path(file).stem if file else "lab-default")
    seed = sec.integer("seed", 0, min=0, max=2**63 - 1)
    geometry, bc, state, imperfection = _read_strip(sec.section("strip"))
    thermal_props, mech, zetas, curve, source = _read_material(sec.section("material"), geometry)
    try:
        damping = Damping.from_ratios(zetas[0], zetas[1], bc=bc)
    except ValueError as exc:
        raise ConfigError(file, "material.zeta_air", zetas, str(exc)) from None
    heat = _read_heat(sec.section("heat"))
    shape = _read_shape(sec.section("shape"))
    world = _read_world(sec.section("world"))
    span = geometry.length_mm * (1.0 - geometry.eps)
    optics = _read_optics(sec.section("optics"), span)
    projector = _read_projector(sec.section("projector"))
    width = geometry.band_width_mm
    visible = _read_visible(sec.section("visible"), seed, width)
    thermal = _read_thermal(sec.section("thermal"), seed, width)
    faults = parse_faults(sec.sections("faults", []))
    sec.reject_unknown()
    return Scene(name, seed, geometry, bc, state, imperfection, thermal_props, mech, damping, curve, source, heat,
                 shape, world, optics, projector, visible, thermal, faults, file)


def load_scene(path: str | Path) -> Scene:
    """Read and validate a scene file (ConfigError naming file, field and value on any problem)."""
    sec = load_yaml(path, what="scene")
    return scene_from_mapping(sec.data, str(path))


def default_scene() -> Scene:
    """The lab's rig with every default (what an empty scene file gives)."""
    return scene_from_mapping({}, None)


def build_optics(scene: Scene) -> RigOptics:
    """The rig's optics for a scene: the three devices' PlaneCameras, the clamps, the band width."""
    span = scene.span_mm
    o = scene.optics
    return RigOptics(
        visible=camera_from_pose(o.visible),
        thermal=camera_from_pose(o.thermal),
        projector=camera_from_pose(o.projector),
        clamps=default_clamps(span, o.clamp_length_mm, o.clamp_height_mm),
        span_mm=span,
        apparent_width_mm=scene.geometry.band_width_mm,
    )
