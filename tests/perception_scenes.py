"""Scenes for the perception tests and bench: frames rendered from known shapes with the
simulator's renderers, and their ground truth at any material station.

Shapes are equilibria of the nonlinear elastica (sim.elastica), so they are the arches the
rig really holds: the unstimulated up and down states at any eps, and a "mid-snap" state
dominated by the antisymmetric mode (the equilibrium under a mode-1 curvature pattern at 90%
of the amplitude where the symmetric part vanishes, PHYSICS.md section 3: the shapes a snap
through the antisymmetric mode passes through). World frame as labctl.strip: mm, x along the
clamp line from the left clamp, y up; elastica positions (in L, centred) are shifted and
scaled into it.

Everything here is deterministic (seeded) and cached: renderers take ~0.3 s to build at
1080p, equilibria a few ms.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from labctl.calibration_files import CalibrationSet
from labctl.frames import FfcState, ThermalFrame
from labctl.geometry import PlaneCamera
from labctl.strip import StripGeometry
from labctl.modes import curvature_profile, mode_table
from sim.elastica import Equilibrium, Kbar, equilibrium_basic, flipped, solve
from sim.material import default_kbar_curve
from sim.centreline import project_stations
from sim.optics import ClampBlock, RigOptics, camera_from_pose, default_rig_optics, default_visible_pose
from sim.render_thermal import ThermalRenderer, ThermalSettings, ThermalSpot
from sim.render_visible import VisibleRenderer, VisibleSettings

L_MM = 40.0
EPS = 0.012
AMBIENT_C = 24.0

MIDSNAP_FRACTION = 0.9  # of the mode-1 amplitude at which the symmetric part vanishes
MODE1_ALPHA_PER_SQRT_EPS = 18.84  # PHYSICS.md section 3 table (kappa_1 profile, continuous)


def geometry(eps: float = EPS) -> StripGeometry:
    return StripGeometry(length_mm=L_MM, eps=eps)


@functools.lru_cache(maxsize=16)
def rig(eps: float = EPS, thermal_size: tuple[int, int] = (160, 120), clamp_overhang_mm: float = 0.0) -> RigOptics:
    """The lab's optics (sim.optics.default_rig_optics); clamp_overhang_mm > 0 makes the
    clamp blocks reach that far over the strip (hiding its ends from both cameras)."""
    r = default_rig_optics(L_MM, eps, thermal_size=thermal_size)
    if clamp_overhang_mm > 0:
        a, b = r.clamps
        clamps = (ClampBlock(a.x_min_mm, a.x_max_mm + clamp_overhang_mm, a.y_min_mm, a.y_max_mm),
                  ClampBlock(b.x_min_mm - clamp_overhang_mm, b.x_max_mm, b.y_min_mm, b.y_max_mm))
        r = replace(r, clamps=clamps)
    return r


@functools.lru_cache(maxsize=4)
def shifted_visible(shift_mm: float, eps: float = EPS) -> PlaneCamera:
    """The visible camera aimed ``shift_mm`` to the left of the strip's centre, so the
    strip's right end leaves the frame for shift_mm > ~4."""
    span = L_MM * (1.0 - eps)
    pose = default_visible_pose(span)
    return camera_from_pose(replace(pose, target_mm=(0.5 * span - shift_mm, 0.0)))


@functools.lru_cache(maxsize=16)
def arch(kind: str = "up", eps: float = EPS) -> Equilibrium:
    """An elastica equilibrium: "up", "down", "midsnap" (antisymmetric-dominated, up side
    first), "midsnap-down" (its mirror image) or "antisymmetric" (at the amplitude where the
    symmetric part vanishes: centre height 0, the middle of a snap)."""
    if kind in ("up", "down"):
        eq = equilibrium_basic("clamped", eps)
        return eq if kind == "up" else flipped(eq)
    if kind in ("midsnap", "midsnap-down", "antisymmetric"):
        prof = curvature_profile("clamped", 1)
        frac = 1.0 if kind == "antisymmetric" else MIDSNAP_FRACTION
        target = frac * MODE1_ALPHA_PER_SQRT_EPS * math.sqrt(eps)
        eq = equilibrium_basic("clamped", eps)
        for a in np.linspace(0.0, target, 10)[1:]:
            eq = solve(Kbar(prof, float(a)), "clamped", eps, eq)
        return flipped(eq) if kind == "midsnap-down" else eq
    raise ValueError(f"unknown arch kind {kind!r}")


def world_mm(eq: Equilibrium, s: np.ndarray) -> np.ndarray:
    """(n, 2) world positions (mm) of the material points s (in L, [-1/2, 1/2])."""
    smp = eq.sample(np.asarray(s, dtype=float))
    return np.stack([(smp.x + 0.5 * (1.0 - eq.eps)) * L_MM, smp.y * L_MM], axis=1)


def stations_mm(eq: Equilibrium, n: int = 401) -> np.ndarray:
    """The centreline the renderers draw: n evenly spaced material points."""
    return world_mm(eq, np.linspace(-0.5, 0.5, n))


def blend_mm(a: Equilibrium, b: Equilibrium, lam: float, n: int = 401) -> np.ndarray:
    """(1 - lam) a + lam b at n material points (a snap in progress, for motion blur)."""
    return (1.0 - lam) * stations_mm(a, n) + lam * stations_mm(b, n)


def truth_px(camera: PlaneCamera, eq: Equilibrium, s: np.ndarray) -> np.ndarray:
    """(n, 2) projected truth of material points s in ``camera``."""
    return camera.world_to_pixel(world_mm(eq, s))


def truth_visible(camera: PlaneCamera, eq: Equilibrium, s: np.ndarray, clamps=()) -> np.ndarray:
    """(n,) bool: station visible in ``camera`` (in frame and not behind a clamp)."""
    return project_stations(camera, world_mm(eq, s), 0.6, clamps).visible


def truth_mode_amplitudes(eq: Equilibrium, n_modes: int, n_quad: int = 4001) -> np.ndarray:
    """Projections a_i = <theta theta_i> / 2 of the true tangent angle on the clamped modes
    (labctl.modes, <theta_i theta_j> = 2 delta_ij), Simpson's rule on n_quad points."""
    s = np.linspace(-0.5, 0.5, n_quad)
    theta = eq.sample(s).theta
    w = np.ones(n_quad)
    w[1:-1:2] = 4.0
    w[2:-1:2] = 2.0
    w *= (s[1] - s[0]) / 3.0
    return (mode_table("clamped", n_modes).theta(s) * theta) @ w / 2.0


# -- renderers -------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def visible_renderer(settings: VisibleSettings = VisibleSettings(), eps: float = EPS,
                     clamp_overhang_mm: float = 0.0, camera: PlaneCamera | None = None) -> VisibleRenderer:
    r = rig(eps, clamp_overhang_mm=clamp_overhang_mm)
    return VisibleRenderer(camera or r.visible, r.clamps, settings, projector=r.projector)


def render_visible(shape_mm: np.ndarray | None, seed: int = 0, settings: VisibleSettings = VisibleSettings(),
                   eps: float = EPS, previous_mm: np.ndarray | None = None, projector_image: np.ndarray | None = None,
                   clamp_overhang_mm: float = 0.0, camera: PlaneCamera | None = None) -> np.ndarray:
    """One visible frame (uint8, noise on by default) of the centreline ``shape_mm`` (n, 2)."""
    vr = visible_renderer(settings, eps, clamp_overhang_mm, camera)
    if shape_mm is None:
        return vr.render(None, np.random.default_rng(seed)) if settings.noise else vr.render(None)
    return vr.render(shape_mm, np.random.default_rng(seed), previous_mm=previous_mm, projector_image=projector_image)


@functools.lru_cache(maxsize=8)
def thermal_renderer(thermal_size: tuple[int, int] = (160, 120), settings: ThermalSettings = ThermalSettings(),
                     eps: float = EPS, clamp_overhang_mm: float = 0.0) -> ThermalRenderer:
    r = rig(eps, thermal_size, clamp_overhang_mm)
    return ThermalRenderer(r.thermal, r.clamps, settings, projector=r.projector)


def bump_temperature(s: np.ndarray, peak_c: float = 48.0, centre: float = 0.1, width: float = 0.15,
                     ambient_c: float = AMBIENT_C) -> np.ndarray:
    """A smooth heated region: ambient + (peak - ambient) exp(-(s - centre)^2 / (2 width^2))."""
    s = np.asarray(s, dtype=float)
    return ambient_c + (peak_c - ambient_c) * np.exp(-0.5 * ((s - centre) / width) ** 2)


@dataclass(frozen=True)
class ThermalScene:
    """What the thermal renderer needs for a frame besides the shape."""

    background_c: float | np.ndarray = AMBIENT_C
    clamp_temp_c: float | None = None
    spots: tuple[ThermalSpot, ...] = ()


def render_thermal(eq: Equilibrium, temp_fn, seed: int = 0, thermal_size: tuple[int, int] = (160, 120),
                   settings: ThermalSettings = ThermalSettings(), scene: ThermalScene = ThermalScene(),
                   eps: float = EPS, counter: int = 1, frozen: bool = False, ffc: FfcState = FfcState.COMPLETE,
                   n: int = 401, background_c: np.ndarray | None = None) -> ThermalFrame:
    """A ThermalFrame of ``eq`` with strip temperature temp_fn(s) (C) at n material points."""
    tr = thermal_renderer(thermal_size, settings, eps)
    s = np.linspace(-0.5, 0.5, n)
    bg = tr.background(AMBIENT_C if np.ndim(scene.background_c) == 0 else 0.0, scene.spots)
    if np.ndim(scene.background_c) == 0:
        bg = bg + np.float32(float(scene.background_c) - AMBIENT_C)
    else:
        bg = bg + np.asarray(scene.background_c, dtype=np.float32)
    if background_c is not None:
        bg = np.asarray(background_c, dtype=np.float32)
    rng = np.random.default_rng(seed)
    img = tr.render(stations_mm(eq, n), temp_fn(s), bg, rng if settings.noise else None, scene.clamp_temp_c)
    return ThermalFrame(temp_c=img.astype(np.float32), t_device_s=counter / 8.7, counter=counter, ffc_state=ffc,
                        frozen=frozen)


def calibration(eps: float = EPS, thermal_size: tuple[int, int] = (160, 120)) -> CalibrationSet:
    """The exact calibration of the simulated rig (its cameras as the calibration files would hold them)."""
    r = rig(eps, thermal_size)
    return CalibrationSet(r.visible, r.thermal, r.projector, default_kbar_curve())


def rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else math.nan
