"""Simulated calibration targets: the worlds the simulated rig shows while it is calibrated.

The simulated devices (:mod:`sim.devices`: SimVisibleCamera, SimThermalCamera, SimProjector
on a :class:`labctl.clock.VirtualClock`) render whatever world their :class:`sim.devices.SimRig`
holds. A calibration bench is such a rig with a different world in front of the devices:

- :class:`CardWorld` ("card"): a flat printed dot card in the strip's plane, behind the
  rig's clamps (:class:`CardSpec`). The visible camera sees the printed dots
  (:class:`CardVisibleRenderer`: dark dots on white, illumination gradient, vignetting, the
  clamps in front, the projector's light reflected by the card with the card's own
  reflectance, Gaussian blur, shot and read noise, quantisation). Projector light heats the
  card: its temperature rise on the thermal camera's pixels relaxes (first order, time
  constant ``heating_time_constant_s``) towards gain x the absorbed irradiance blurred by
  ``heating_spread_mm`` (a thin dark card), which the thermal camera renders through its
  usual background path (the same model as the rig's backdrop, :class:`sim.world.Backdrop`,
  without the strip's shadow).
- :class:`CantileverWorld` ("cantilever"): the scene's strip held only by the left clamp,
  free at the other end (:class:`calibration.kbar_curve.Cantilever`). Heat: the scene's
  1-D model (:class:`sim.heat.HeatModel`) with the clamp contact at S = 0 and an insulated
  free end; light from the projector image on the strip's current footprint
  (:func:`sim.irradiance.sample_strip`). Shape: with no load on a free end the bending
  moment vanishes everywhere, so the curvature equals the preferred curvature pointwise,
  kappa(S) = kbar(T(S)) / L, and the strip is the exact piecewise-circular curve through
  the cells (:func:`calibration.kbar_curve.arc_positions`), quasi-static (the bending time,
  0.18 s, is far below the thermal one). The backdrop warms under the light as in the run's
  world. The visible camera draws it with the scene's renderer but with the strip's
  straight continuation only into the clamp (:class:`_CantileverVisibleRenderer`); the
  thermal camera draws the strip without clamps (the clamp sits at ambient, as the backdrop
  does; the strip's part inside it is not drawn).
- "run": the scene's own world (the arch between both clamps), for the drift check.

:class:`SimTargets` builds the benches. It knows the truth (:attr:`SimTargets.optics`, the
scene's curve) for tests; the procedures never see it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from calibration import TARGETS, Bench
from calibration.kbar_curve import Cantilever, arc_positions
from calibration.patterns import CardLayout, default_card_layout
from labctl.clock import VirtualClock
from labctl.geometry import Homography, PlaneCamera
from sim.heat import HeatModel
from sim.irradiance import sample_strip
from sim.projected_image import ProjectedImage
from sim.centreline import Centreline, max_px_per_mm, refine_centreline, refinement_factor
from sim.coverage import rect_coverage
from sim.optics import PlaneRemap, RigOptics
from sim.render_thermal import ThermalRenderer, ThermalSettings
from sim.render_visible import VisibleRenderer, VisibleSettings
from sim.scene import Scene, build_optics
from sim.world import Backdrop, Truth, thermal_backdrop

__all__ = ["CardSpec", "CardWorld", "CardVisibleRenderer", "CantileverWorld", "SimTargets"]


@dataclass(frozen=True)
class CardSpec:
    """The simulated dot card (plausible values, not measurements of a real card).

    layout: the printed dots (world mm). white_level, dot_level: reflectance x illumination
    of the white card and of the printed dots at the frame centre, fractions of full scale.
    stray_white: light the camera sees from the white card under the full projector, fraction
    of full scale (the dots reflect dot_level / white_level of it).
    heating_gain_k_per_w_m2, heating_time_constant_s, heating_spread_mm: the card's
    temperature rise under projector light (module docstring): 2.5e-3 K per W/m^2 gives
    19 K under the full 7500 W/m^2.
    """

    layout: CardLayout = field(default_factory=default_card_layout)
    white_level: float = 0.60
    dot_level: float = 0.08
    stray_white: float = 0.30
    heating_gain_k_per_w_m2: float = 2.5e-3
    heating_time_constant_s: float = 2.0
    heating_spread_mm: float = 0.6

    def __post_init__(self) -> None:
        if not (0 <= self.dot_level < self.white_level <= 1 and 0 <= self.stray_white <= 1):
            raise ValueError(f"CardSpec: need 0 <= dot_level < white_level <= 1 and 0 <= stray_white <= 1, got "
                             f"{self.dot_level!r}, {self.white_level!r}, {self.stray_white!r}")
        if not (self.heating_gain_k_per_w_m2 >= 0 and self.heating_time_constant_s > 0 and self.heating_spread_mm >= 0):
            raise ValueError("CardSpec: heating gain and spread must be >= 0 and the time constant > 0")


def _world_of_pixels(camera: PlaneCamera) -> tuple[np.ndarray, np.ndarray]:
    """(x_mm, y_mm) float32 (H, W) world coordinates of every pixel centre, through
    :class:`sim.optics.PlaneRemap`'s block-interpolated maps (2.4e-4 px-accurate at 1080p)."""
    scale = 20.0  # texture px per mm
    off = 2000.0
    tex = PlaneCamera(Homography(np.array([[scale, 0.0, off], [0.0, scale, off], [0.0, 0.0, 1.0]])), 4000, 4000)
    mx, my = PlaneRemap(tex, camera).maps()
    return (mx - np.float32(off)) * np.float32(1.0 / scale), (my - np.float32(off)) * np.float32(1.0 / scale)


class CardVisibleRenderer:
    """Visible frames of the dot card (module docstring); the render() signature of
    :class:`sim.render_visible.VisibleRenderer` (strip arguments ignored: no strip)."""

    def __init__(self, camera: PlaneCamera, projector: PlaneCamera, clamps, settings: VisibleSettings, card: CardSpec):
        self.camera = camera
        self.projector = projector
        self.settings = settings
        self.card = card
        s = settings
        h, w = camera.shape
        fs = s.full_scale_dn
        x, y = _world_of_pixels(camera)
        lay = card.layout
        g = lay.grid
        ppm = float(np.median(camera.px_per_mm(np.stack([x[::60, ::60], y[::60, ::60]], axis=-1).reshape(-1, 2))))
        # nearest printed dot of every pixel and its distance, mm (float32: 4e-6 mm at 50 mm)
        x = x.astype(np.float32)
        y = y.astype(np.float32)
        i = np.clip(np.rint((x - np.float32(g.origin[0])) * np.float32(1.0 / g.pitch[0])), 0, g.columns - 1)
        j = np.clip(np.rint((y - np.float32(g.origin[1])) * np.float32(1.0 / g.pitch[1])), 0, g.rows - 1)
        dist = cv2.magnitude(x - (np.float32(g.origin[0]) + i * np.float32(g.pitch[0])),
                             y - (np.float32(g.origin[1]) + j * np.float32(g.pitch[1])))
        radius = np.full(dist.shape, 0.5 * lay.dot_diameter_mm, dtype=np.float32)
        for mi, mj in g.marker_indices():
            radius[(i == mi) & (j == mj)] = 0.5 * lay.marker_diameter_mm
        # pixel-area coverage of the dot's edge, linear across one pixel (symmetric about the edge)
        dot_cov = np.clip(np.float32(0.5) + (radius - dist) * np.float32(ppm), 0.0, 1.0)
        rel = 1.0 - (1.0 - card.dot_level / card.white_level) * dot_cov  # reflectance relative to white
        uu = (np.arange(w, dtype=np.float32) - 0.5 * (w - 1)) / w
        vv = (np.arange(h, dtype=np.float32) - 0.5 * (h - 1)) / h
        light = (1.0 + s.gradient_x * uu)[None, :] + (s.gradient_y * vv)[:, None]
        r2 = (uu[None, :] ** 2 + (vv[:, None] * h / w) ** 2) / (0.25 + 0.25 * (h / w) ** 2)
        self._vignette = (1.0 - s.vignetting * r2).astype(np.float32)
        light = (light * self._vignette).astype(np.float32)
        clamp = np.zeros((h, w), dtype=np.float32)
        for blk in clamps:
            clamp += rect_coverage(camera, blk)
        np.clip(clamp, 0.0, 1.0, out=clamp)
        scene = card.white_level * rel * (1.0 - clamp) + s.clamp_level * clamp
        self._base = self._blur(light * scene * fs)
        # Projector light seen per unit level: the card's (relative) reflectance, the clamps'
        # (their level relative to the white card's).
        self._stray = ((card.stray_white * (rel * (1.0 - clamp) + (s.clamp_level / card.white_level) * clamp))
                       * self._vignette * fs).astype(np.float32)
        self._remap = PlaneRemap(projector, camera)
        rng = np.random.default_rng([s.seed, 0xCA4D])
        m = s.noise_bank_margin_px
        self._bank = rng.standard_normal((h + 2 * m, w + 2 * m), dtype=np.float32)
        self.px_per_mm = ppm

    def _blur(self, img: np.ndarray) -> np.ndarray:
        sig = self.settings.psf_sigma_px
        img = np.asarray(img, dtype=np.float32)
        return img if sig <= 0 else cv2.GaussianBlur(img, (0, 0), sig, borderType=cv2.BORDER_REPLICATE)

    def render_expected(self, projector_image: np.ndarray | None = None) -> np.ndarray:
        """The noise-free frame, (H, W) float32 DN."""
        out = self._base.copy()
        if projector_image is None:
            return out
        img = np.asarray(projector_image)
        if img.dtype == bool:
            img = img.astype(np.uint8) * np.uint8(255)
        x, y, bw, bh = cv2.boundingRect((img > 0).astype(np.uint8))
        if bw == 0 or bh == 0:
            return out
        corners = np.array([[x - 1, y - 1], [x + bw, y - 1], [x - 1, y + bh], [x + bw, y + bh],
                            [x + 0.5 * bw, y - 1], [x + 0.5 * bw, y + bh],
                            [x - 1, y + 0.5 * bh], [x + bw, y + 0.5 * bh]],
                           dtype=np.float64)
        cam = self.camera.world_to_pixel(self.projector.pixel_to_world(corners))
        h, w = self.camera.shape
        pad = int(math.ceil(4.0 * self.settings.psf_sigma_px)) + 4
        c0 = max(0, int(math.floor(cam[:, 0].min())) - pad)
        c1 = min(w, int(math.ceil(cam[:, 0].max())) + pad + 1)
        r0 = max(0, int(math.floor(cam[:, 1].min())) - pad)
        r1 = min(h, int(math.ceil(cam[:, 1].max())) + pad + 1)
        if c1 <= c0 or r1 <= r0:
            return out
        lit = self._remap(img, slice(r0, r1), slice(c0, c1)) * np.float32(1.0 / 255.0)
        out[r0:r1, c0:c1] += self._blur(lit * self._stray[r0:r1, c0:c1])
        return out

    def render(self, stations_mm=None, rng: np.random.Generator | None = None, previous_mm=None,
               projector_image: np.ndarray | None = None, exposure_fraction: float | None = None,
               projector_key: int | None = None) -> np.ndarray:
        """One frame (H, W) uint8/uint16: the expected image plus shot and read noise
        (projector_key, the world's number for the image, is not needed: nothing is kept)."""
        s = self.settings
        expected = self.render_expected(projector_image)
        depth = cv2.CV_8U if s.dtype == "uint8" else cv2.CV_16U
        if not s.noise:
            return cv2.add(expected, 0.0, dtype=depth)
        if rng is None:
            raise ValueError("CardVisibleRenderer.render: a numpy Generator is required when settings.noise is on")
        e_per_dn = s.full_well_e / s.full_scale_dn
        sigma = np.sqrt(np.maximum(expected, 0.0) * np.float32(e_per_dn) + np.float32(s.read_noise_e**2))
        sigma *= np.float32(1.0 / e_per_dn)
        h, w = self.camera.shape
        m = s.noise_bank_margin_px
        dy, dx = (int(v) for v in rng.integers(0, 2 * m + 1, size=2))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        noise = cv2.multiply(sigma, self._bank[dy : dy + h, dx : dx + w], scale=sign)
        return cv2.add(expected, noise, dtype=depth)


class _Temps:
    """What the thermal camera reads from a world's ``heat``: the clamps' temperatures."""

    def __init__(self, clamp_temp_c: tuple[float, float], temp_c: np.ndarray):
        self.clamp_temp_c = clamp_temp_c
        self.temp_c = temp_c


class CardWorld:
    """The dot card in front of the rig's devices (module docstring); the parts of the
    :class:`sim.world.World` interface the simulated devices use."""

    def __init__(self, scene: Scene, optics: RigOptics, card: CardSpec):
        self.scene = scene
        self.optics = optics
        self.card = card
        self.light = scene.projector.light
        amb = scene.heat.ambient_c
        self.heat = _Temps(tuple(scene.heat.clamp_temp_c), np.array([amb]))
        self._t = 0.0
        self._image: np.ndarray | None = None
        self.projector_image_serial = 0  # images set_projector_image has taken (names the one shown)
        self._level = 0.0
        self._mapper = ThermalRenderer(optics.thermal, (), ThermalSettings(), optics.projector)
        cam = optics.thermal
        hh, ww = cam.shape
        grid = np.stack(np.meshgrid(np.arange(ww, dtype=np.float64), np.arange(hh, dtype=np.float64)), axis=-1)
        scale = float(np.median(cam.px_per_mm(cam.pixel_to_world(grid[::8, ::8].reshape(-1, 2)))))
        self._sigma_px = card.heating_spread_mm * scale
        self._rise = np.zeros((hh, ww), dtype=np.float32)
        self._target = np.zeros((hh, ww), dtype=np.float32)

    @property
    def t_s(self) -> float:
        return self._t

    def _relax(self, t_s: float) -> None:
        dt = t_s - self._t
        if dt < -1e-12:
            raise ValueError(f"advance_to: t = {t_s!r} s is before the card world's time {self._t!r} s")
        if dt > 0:
            decay = np.float32(math.exp(-dt / self.card.heating_time_constant_s))
            self._rise = self._target + (self._rise - self._target) * decay
            self._t = float(t_s)

    def advance_to(self, t_s: float) -> None:
        self._relax(float(t_s))

    @property
    def projector_image(self) -> np.ndarray | None:
        return self._image

    @property
    def projector_level(self) -> float:
        """Mean irradiance of the image shown, as a fraction of full power (0 when dark)."""
        return self._level

    def set_projector_image(self, image: np.ndarray | None) -> None:
        if image is not None and not np.asarray(image).any():
            image = None
        self._image = image
        self._level = 0.0
        if image is None:
            self._target = np.zeros_like(self._target)
            return
        self.projector_image_serial += 1
        if self.light.full_power_w_m2 > 0:
            self._level = ProjectedImage(image, self.light).mean_irradiance_w_m2 / self.light.full_power_w_m2
        img = np.asarray(image)
        if self.light.gamma != 1.0 and img.dtype != bool:
            img = (255.0 * (img.astype(np.float32) / 255.0) ** self.light.gamma).astype(np.float32)
        level = self._mapper.projector_light(img)  # mean level 0..1 over each thermal pixel
        e = level * np.float32(self.light.full_power_w_m2 * self.card.heating_gain_k_per_w_m2)
        if self._sigma_px > 0:
            e = cv2.GaussianBlur(e, (0, 0), self._sigma_px, borderType=cv2.BORDER_REPLICATE)
        self._target = e.astype(np.float32)

    def backdrop_rise_k(self) -> np.ndarray:
        """(H, W) float32 card temperature rise on the thermal pixels now, K."""
        return self._rise.copy()

    def truth(self, s: np.ndarray | None = None, *, pixels: bool = True) -> Truth:
        """No strip: empty truth (the devices only need its absence)."""
        e = np.zeros(0)
        return Truth(self._t, e, None, e, None, e, math.nan, "none", "card", None)


class CantileverWorld:
    """The strip clamped at one end and free at the other (module docstring); the parts of
    the :class:`sim.world.World` interface the simulated devices use.

    fixture: where the clamp is and the free length. n_cells: heat cells along the free
    length. max_dt_s: the world's step. Nothing here is faster than the heat (time constant
    21 s; TR-BDF2 is L-stable), so the state advances in whole steps of max_dt_s and the
    devices see the state of the last whole step (at most max_dt_s old; the shape is
    quasi-static anyway): the rig asks for the world at every camera frame, and stepping
    the heat and the shape 14 times a second through a 40-minute procedure would only cost
    time. stations: positions the renderers draw (spline-refined between them).
    """

    def __init__(self, scene: Scene, optics: RigOptics, fixture: Cantilever, n_cells: int = 60,
                 max_dt_s: float = 0.5, stations: int = 101):
        self.scene = scene
        self.optics = optics
        self.fixture = fixture
        g = scene.geometry
        props = scene.thermal_props
        strip = dataclasses.replace(props,
                                    geometry=dataclasses.replace(props.geometry, length_mm=fixture.free_length_mm))
        h = scene.heat
        self.heat = HeatModel(strip, n_cells, ambient_c=h.ambient_c, clamp_temp_c=h.clamp_temp_c,
                              clamp_conductance_w_k=(props.clamp_conductance_w_k, 0.0), scheme=h.scheme,
                              initial_temp_c=h.ambient_c)
        self.curve = scene.kbar_curve
        self.light = scene.projector.light
        self.absorptance = props.absorptance
        self.band_width_mm = g.band_width_mm
        self.reference_length_mm = fixture.reference_length_mm
        self.quantum_s = scene.world.time_quantum_s
        self.max_steps = max(1, int(round(max_dt_s / self.quantum_s)))
        self._tick = 0
        self._requested = 0
        self._image: np.ndarray | None = None
        self.projector_image_serial = 0  # images set_projector_image has taken (names the one shown)
        self._projected: ProjectedImage | None = None
        self.station_s = np.linspace(-0.5, 0.5, int(stations))
        self._truth: Truth | None = None
        self.cell_s_mm = self.heat.cell_centres_mm
        self._shape_temps: np.ndarray | None = None
        self._lit: tuple | None = None  # (image, cell positions, absorbed W/m^2) of the last irradiance
        self._update_shape()
        self._shadow_t = -math.inf
        self.backdrop: Backdrop | None = thermal_backdrop(scene, optics, self.band_width_mm)

    # -- state ----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._tick * self.quantum_s

    def _nodes_temp_c(self) -> np.ndarray:
        """Temperature at the cell boundaries (m + 1,): the clamp face, midpoints, the free end."""
        t = self.heat.temp_c
        left, _ = self.heat.clamp_face_temps_c()
        return np.concatenate([[left], 0.5 * (t[:-1] + t[1:]), [t[-1]]])

    def _update_shape(self) -> None:
        """theta at the cell boundaries from kappa = kbar(T) / L, constant over each cell
        (skipped while no cell's temperature has moved by 1e-6 K: nothing would change)."""
        temps = self.heat.temp_c
        if self._shape_temps is not None and np.max(np.abs(temps - self._shape_temps)) < 1e-6:
            return
        self._shape_temps = temps.copy()
        kappa = self.curve.kbar(temps).value / self.reference_length_mm  # 1/mm per cell
        h = self.fixture.free_length_mm / kappa.size
        self._theta_nodes = self.fixture.angle_rad + np.concatenate([[0.0], np.cumsum(kappa * h)])
        self._cells_mm = self.positions_mm_at(self.cell_s_mm)

    def positions_mm_at(self, s_mm: np.ndarray) -> np.ndarray:
        """(n, 2) world mm at material lengths s_mm from the clamp face."""
        return arc_positions(self._theta_nodes, self.fixture.free_length_mm, np.asarray(self.fixture.clamp_mm), s_mm)

    def advance_to(self, t_s: float) -> None:
        """Advance by whole steps of max_dt_s up to t_s (class docstring)."""
        target = int(round(float(t_s) / self.quantum_s))
        if target < self._requested:
            raise ValueError(f"advance_to: t = {t_s!r} s is before the world's time "
                             f"{self._requested * self.quantum_s!r} s")
        self._requested = target
        while self._tick + self.max_steps <= target:
            n = self.max_steps
            dt = n * self.quantum_s
            self._truth = None
            if self._projected is not None:
                self.heat.step(dt, self._absorbed_w_m2())
            else:
                self.heat.step(dt, 0.0)
            self._tick += n
            self._update_shape()
            if (self.backdrop is not None and self.t_s - self._shadow_t >= 1.0
                    and self.backdrop.needs_new_shadow(self._cells_mm)):
                self.backdrop.set_light(self.t_s, self._projected, self.optics.projector, self._cells_mm)
                self._shadow_t = self.t_s

    def _absorbed_w_m2(self) -> np.ndarray:
        """Absorbed irradiance per cell; recomputed only when the image changed or a cell moved
        by more than 1 um (the light on a cell does not change otherwise)."""
        lit = self._lit
        if lit is None or lit[0] is not self._projected or np.max(np.abs(self._cells_mm - lit[1])) > 1e-3:
            irr = sample_strip(self._projected, self.optics.projector, self._cells_mm, self.band_width_mm)
            absorbed = self.absorptance * np.maximum(irr.irradiance_w_m2, 0.0)
            self._lit = lit = (self._projected, self._cells_mm.copy(), absorbed)
        return lit[2]

    @property
    def projector_image(self) -> np.ndarray | None:
        return self._image

    @property
    def projector_level(self) -> float:
        """Mean irradiance of the image shown, as a fraction of full power (0 when dark)."""
        if self._projected is None or self.light.full_power_w_m2 == 0:
            return 0.0
        return self._projected.mean_irradiance_w_m2 / self.light.full_power_w_m2

    def set_projector_image(self, image: np.ndarray | None) -> None:
        if image is not None and not np.asarray(image).any():
            image = None
        self._image = image
        self._projected = None if image is None else ProjectedImage(image, self.light)
        self.projector_image_serial += int(image is not None)
        if self.backdrop is not None:
            self.backdrop.set_light(self.t_s, self._projected, self.optics.projector, self._cells_mm)
            self._shadow_t = self.t_s

    def backdrop_rise_k(self) -> np.ndarray | None:
        return None if self.backdrop is None else self.backdrop.rise_k(self.t_s)

    def temp_at_mm(self, s_mm: np.ndarray) -> np.ndarray:
        nodes = self._nodes_temp_c()
        return np.interp(np.asarray(s_mm, dtype=float), np.linspace(0.0, self.fixture.free_length_mm, nodes.size),
                         nodes)

    def truth(self, s: np.ndarray | None = None, *, pixels: bool = True) -> Truth:
        """Ground truth at stations s in [-1/2, 1/2] of the free length (default: the drawn
        stations; that one is cached per step)."""
        if s is None and not pixels and self._truth is not None:
            return self._truth
        default = s is None
        s = self.station_s if s is None else np.asarray(s, dtype=float)
        s_mm = (s + 0.5) * self.fixture.free_length_mm
        xy = self.positions_mm_at(s_mm)
        th_nodes = self._theta_nodes
        theta = np.interp(s_mm, np.linspace(0.0, self.fixture.free_length_mm, th_nodes.size), th_nodes)
        temp = self.temp_at_mm(s_mm)
        kbar = self.curve.kbar(temp).value
        px = self.optics.truth(xy) if pixels else None
        out = Truth(self.t_s, s, xy, theta, temp, kbar, math.nan, "free", "cantilever", px)
        if default and not pixels:
            self._truth = out
        return out

    def curvature_per_L(self, s_mm: np.ndarray) -> np.ndarray:
        """True curvature at material lengths s_mm (the cell's constant value), 1/L."""
        kappa = np.diff(self._theta_nodes) * (self._theta_nodes.size - 1) / self.fixture.free_length_mm
        k = np.minimum((np.asarray(s_mm) / self.fixture.free_length_mm * kappa.size).astype(np.int64), kappa.size - 1)
        return kappa[k] * self.reference_length_mm


class _CantileverVisibleRenderer(VisibleRenderer):
    """The scene's visible renderer with the strip continued straight only into the clamp
    (the free end stops at the material's end)."""

    def __init__(self, *args, clamp_extension_mm: float, **kwargs):
        super().__init__(*args, **kwargs)
        self._clamp_extension_mm = float(clamp_extension_mm)
        self._scale_px_per_mm = max_px_per_mm(self.camera)

    def centreline(self, stations_mm: np.ndarray, factor: int | None = None):
        if factor is None:
            factor = refinement_factor(stations_mm, self._scale_px_per_mm, self.settings.refine_tol_px)
        line = refine_centreline(stations_mm, factor, (self._clamp_extension_mm, 0.0))
        if self._clamp_extension_mm > 0:
            # refine_centreline adds both continuations once either is non-zero: the free
            # end's is a repeat of the last station; drop it
            line = Centreline(line.points_mm[:-1], line.tangent_mm[:-1], line.index[:-1])
        return line


class _FreeStripThermalRenderer(ThermalRenderer):
    """The scene's thermal renderer without clamps (and so without straight continuations
    beyond the strip's ends); clamp temperatures passed by the camera are not used."""

    def render(self, stations_mm, temp_c, background_c, rng=None, clamp_temp_c=None, previous_mm=None,
               exposure_fraction=None):
        return super().render(stations_mm, temp_c, background_c, rng, None, previous_mm, exposure_fraction)


class SimTargets:
    """Calibration benches on the simulated rig of a scene (module docstring).

    scene: the :class:`sim.scene.Scene`. rig: the rig's name for the files. card: the dot
    card. cantilever: the kbar(T) fixture. paced: follow the wall clock. cantilever_fps:
    the visible camera's frame rate on the cantilever bench (a scene that changes over tens
    of seconds: simulating 50 frames per second through the procedure's ~40 minutes would
    only cost time; a real camera can be slowed the same way).
    The first :meth:`bench` call for a target builds a :class:`sim.devices.SimRig` (its own
    virtual clock from t = 0) with the target's world; later calls return the same bench
    (the target stays mounted). :attr:`rigs` keeps the rigs by target.
    """

    def __init__(self, scene: Scene, rig: str = "sim", *, card: CardSpec | None = None,
                 cantilever: Cantilever | None = None, paced: bool = False, cantilever_fps: float = 5.0):
        self.scene = scene
        self.rig = rig
        self.card = card if card is not None else CardSpec()
        g = scene.geometry
        self.cantilever = cantilever if cantilever is not None else Cantilever(
            reference_length_mm=g.length_mm, band_width_mm=g.band_width_mm)
        self.paced = paced
        self.cantilever_fps = float(cantilever_fps)
        self.optics = build_optics(scene)  # the truth: for tests and reports, never for the procedures
        self.rigs: dict[str, object] = {}
        self._benches: dict[str, Bench] = {}

    @property
    def card_layout(self) -> CardLayout:
        return self.card.layout

    @property
    def kbar_curve(self):
        """The scene's true material curve (truth)."""
        return self.scene.kbar_curve

    def _hidden_extension_mm(self, optics: RigOptics) -> float:
        """How far the strip continues straight back into the clamp block that holds it
        before it would come out of the block (the part that is drawn hidden)."""
        p = np.asarray(self.cantilever.clamp_mm)
        d = -self.cantilever.tangent
        best = 0.0
        for blk in optics.clamps:
            if not blk.contains(p + 1e-6 * d):
                continue
            exits = []
            for lo, hi, pc, dc in ((blk.x_min_mm, blk.x_max_mm, p[0], d[0]), (blk.y_min_mm, blk.y_max_mm, p[1], d[1])):
                if dc > 0:
                    exits.append((hi - pc) / dc)
                elif dc < 0:
                    exits.append((lo - pc) / dc)
            best = max(best, min(exits) - 0.05)
        return max(best, 0.0)

    def bench(self, target: str) -> Bench:
        from sim.devices import SimRig

        if target not in TARGETS:
            raise ValueError(f"unknown calibration target {target!r}; expected one of {', '.join(TARGETS)}")
        if target in self._benches:
            return self._benches[target]
        sc = self.scene
        if target == "card":
            sc = sc.with_changes(visible=dataclasses.replace(sc.visible, render=False))
        elif target == "cantilever":
            sc = sc.with_changes(visible=dataclasses.replace(sc.visible, fps=min(sc.visible.fps, self.cantilever_fps)))
        rig = SimRig(sc, clock=VirtualClock(0.0, paced=self.paced))
        o = rig.optics
        if target == "card":
            rig.world = CardWorld(sc, o, self.card)
            rig.visible.renderer = CardVisibleRenderer(o.visible, o.projector, o.clamps, sc.visible.settings, self.card)
        elif target == "cantilever":
            rig.world = CantileverWorld(sc, o, self.cantilever)
            rig.visible.renderer = _CantileverVisibleRenderer(o.visible, o.clamps, sc.visible.settings, o.projector,
                                                              clamp_extension_mm=self._hidden_extension_mm(o))
            rig.thermal.renderer = _FreeStripThermalRenderer(o.thermal, (), sc.thermal.settings, o.projector)
        self.rigs[target] = rig
        self._benches[target] = Bench(rig.visible, rig.thermal, rig.projector, rig.clock, self.rig)
        return self._benches[target]

    def close(self) -> None:
        for rig in self.rigs.values():
            rig.close()
