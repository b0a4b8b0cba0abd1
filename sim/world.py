"""The simulated world: the strip's temperature, preferred curvature and shape under the projector.

One :class:`World` per scene. Its state is the heat model's temperature on N cells along the
material (:class:`sim.heat.HeatModel`), the preferred curvature kbar(S) = curve(T(S)) (plus
the scene's persistent imperfection delta sin(2 pi s)), and the shape
(:class:`sim.shape_model.ShapeModel`). :meth:`World.advance_to` steps it, at most
``world.max_dt_s`` per step, under the projector image currently shown:

1. the light on each heat cell's footprint from the projector image
   (:func:`sim.irradiance.sample_strip`), times the absorptance, at the cells' positions of
   a recent shape solve: sampled once per image, and again when a solve finds a cell moved
   by more than ``LIGHT_TOLERANCE_MM`` (5 um = 1/4 projector pixel) since;
2. one heat step (TR-BDF2 by default; absorbed power, loss to air, conduction along the
   strip and into the clamps; exact energy ledger);
3. kbar at the knots (the two clamp faces and the cell centres) through the calibration
   curve; the shape follows (quasi-static branch, or the rod while a snap is under way).

Shape solves are lazy while the arch is quasi-static (its shape depends on kbar alone, not
on time): the heat is stepped to every event (frame times, projector flips, the clock), but
the shape is solved only when something needs it -- a frame that will be rendered
(:meth:`sample` with ``exact=True``), any query of the shape or the truth, a new projector
image when the last solve is more than ``LIGHT_MAX_AGE_S`` (50 ms) old, or at the latest
``QS_SOLVE_INTERVAL_S`` (0.1 s, one loop tick) after the previous solve. A solve tracks every
heat step since the previous one in order, as a solve per step would (the same warm
starts): the steps before the last are proven to keep the branch without solving
(:meth:`sim.shallow_branch.ShallowBranch.keeps_branch_run`, all of them in a few array
operations) or tracked without building their shapes, so a branch is lost on exactly the
step it would have been lost with a solve per step, and the rod starts there. While the rod
runs (a snap) every step is solved. The coupling is explicit: the light of a step falls on
the shape of a solve before it (the latest one, give or take 5 um, at most 0.1 s old while
quasi-static, and at most 50 ms older than the image; the step's start during a snap,
except the first <= 0.1 s of a snap replayed from the heat steps). Measured against a world
solving and sampling the light at every step (bench/sim.py): 1.9 mK while quasi-static.

Station light (:meth:`World.set_station_light`): a scene that renders no frames can be lit
station by station instead of by a projector image, the light given in material
coordinates (each station's level over its share of the strip,
:func:`sim.irradiance.station_footprints`, across the band as far as the lit half width
reaches). That is the light a mask drawn along a perfect track puts on the strip while the
arch is quasi-static, without its rasterisation (edges to 1/2 projector px = 0.01 mm) and
without the mask's one-frame lag behind a moving strip during a snap. The light then does
not depend on the shape, so the shape is solved only when something asks for it (at most
``STATION_LIGHT_SOLVE_INTERVAL_S`` apart, which bounds the heat steps kept for it).

Time is kept as a whole number of ``world.time_quantum_s`` (default 0.1 ms), so step lengths
come from a finite set and two runs of a scene take bit-identical steps.

Backdrop (:class:`Backdrop`): when the thermal camera renders and
``thermal.background_heating.gain_k_per_w_m2`` is non-zero, the world also keeps the
backdrop's temperature rise: the projector light that misses the strip
(:func:`sim.background_light.background_irradiance`, the strip's shadow cut out, on 0.5 mm
projector blocks), approached with time constant ``time_constant_s`` (exact exponential
between image changes) block by block, and mapped to the thermal camera's pixels, blurred by
``spread_mm`` and times ``gain`` when a thermal frame asks for it (the same rise as mapping
every image, by linearity; the shadow is cut again past ``SHADOW_TOLERANCE_MM``, and a map is
handed out again while it cannot be off by more than ``BACKDROP_TOLERANCE_NETD`` x NETD).

Ground truth: :meth:`World.truth` (T, kbar, theta, positions in mm and in each device's
pixels at any stations), :meth:`World.positions_mm`, :meth:`World.temp_at`,
:meth:`World.kbar_at`, :meth:`World.theta_at`, :meth:`World.energy`, :attr:`World.report`.
Cameras keep :class:`WorldSample` s (:meth:`World.sample`): the temperature at the frame's
time and the shape, exact when the frame is one that may be rendered, otherwise linearly
interpolated in time between the solves before and after it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from labctl.errors import ConfigError
from sim.background_light import StripShadow, background_irradiance
from sim.heat import EnergyLedger, HeatModel
from sim.irradiance import StripSampler, station_footprints
from sim.optics import ProjectedStations, RigOptics
from sim.projected_image import ProjectedImage
from sim.scene import Scene, build_optics
from sim.shape_model import ModelReport, ShapeModel
from sim.shape_state import HermiteBasis, ShapeState

__all__ = ["World", "WorldSample", "Truth", "Backdrop", "QS_SOLVE_INTERVAL_S", "STATION_LIGHT_SOLVE_INTERVAL_S",
           "LIGHT_TOLERANCE_MM",
           "SHADOW_TOLERANCE_MM", "BACKDROP_TOLERANCE_NETD"]

QS_SOLVE_INTERVAL_S = 0.1  # longest run of heat steps without a shape solve while quasi-static, s
STATION_LIGHT_SOLVE_INTERVAL_S = 1.0  # the same under station light (the light does not follow the shape), s
LIGHT_TOLERANCE_MM = 5e-3  # the light on the cells is sampled again when one moved more than this (1/4 px)
LIGHT_MAX_AGE_S = 0.05  # a new image's light falls on the latest solve's shape when it is at most this old
SHADOW_TOLERANCE_MM = 0.01  # the backdrop's strip shadow is cut again when a cell moved more than this (1/2 px)
BACKDROP_TOLERANCE_NETD = 0.1  # the backdrop's thermal map is made again when it may have moved by this x NETD


@dataclass(frozen=True, eq=False)
class Truth:
    """Ground truth at one time, at material stations s (units of L, -1/2 .. 1/2).

    t_s: world time. s: (n,). xy_mm: (n, 2) world mm. theta: (n,) tangent angle, rad.
    temp_c: (n,) strip temperature, C. kbar_per_L: (n,) preferred curvature (imperfection
    included), 1/L. centre_height_mm: y at s = 0. state: "up" or "down" (sign of the centre
    height). model: the shape model that produced it ("rod" during a snap).
    px: the stations projected into "visible", "thermal" and "projector"
    (:class:`sim.optics.ProjectedStations`), or None if not asked for.
    """

    t_s: float
    s: np.ndarray
    xy_mm: np.ndarray
    theta: np.ndarray
    temp_c: np.ndarray
    kbar_per_L: np.ndarray
    centre_height_mm: float
    state: str
    model: str
    px: dict[str, ProjectedStations] | None = None


class Backdrop:
    """Temperature rise of the backdrop on the thermal camera's pixels (module docstring).

    points_mm: (H, W, 2) world mm of the thermal pixel centres. px_per_mm: the thermal
    camera's scale there (for the blur). heating: :class:`sim.scene.BackgroundHeating`.
    band_width_mm: the strip's apparent width (its shadow). shadow_tolerance_mm: the strip's
    shadow is cut out again for a new image when a cell moved more than this since it was
    last cut (``SHADOW_TOLERANCE_MM``: half a projector pixel, the rasterisation's own
    resolution; 0: every time the cells move). tolerance_k: the thermal map last made is
    handed out again while no pixel of it can be off by more than this (0: made at every
    call; :func:`thermal_backdrop` uses ``BACKDROP_TOLERANCE_NETD`` x the camera's NETD).

    The state is kept on the projector's blocks (:func:`sim.background_light.background_irradiance`'s
    0.5 mm blocks): the light's block map is the target, the rise per block approaches it with
    the first-order lag, exactly between image changes. The thermal pixels' rise is that block
    rise interpolated at the pixels, blurred and times the gain, made only when asked for
    (:meth:`rise_k`, at thermal frame times) and only on the pixels that the blocks ever lit
    reach (the blur's reach around them): all three steps are linear and time-invariant, so
    this is the same rise as relaxing the thermal map of every image, to round-off. The map
    is also a contraction in the max norm (interpolation weights and blur kernel are
    non-negative and sum to at most 1), so while gain x max |block rise - block rise when the
    map was made| <= tolerance_k no pixel of that map is further than tolerance_k from the
    exact one, and it is handed out again.
    """

    def __init__(self, points_mm: np.ndarray, px_per_mm: float, heating, band_width_mm: float,
                 shadow_tolerance_mm: float | None = None, tolerance_k: float = 0.0):
        self.points_mm = points_mm
        self.heating = heating
        self.band_width_mm = band_width_mm
        self.shadow_tolerance_mm = SHADOW_TOLERANCE_MM if shadow_tolerance_mm is None else float(shadow_tolerance_mm)
        self.sigma_px = heating.spread_mm * px_per_mm
        # OpenCV's own kernel size for a float image, given explicitly so its reach is known
        self._ksize = (int(round(self.sigma_px * 8.0 + 1.0)) | 1) if self.sigma_px > 0 else 1
        self.shape = points_mm.shape[:2]
        self._rise: np.ndarray | None = None  # (nby, nbx) lagged background irradiance per projector block, W/m^2
        self._target: np.ndarray | None = None  # (nby, nbx) background irradiance of the image shown, W/m^2
        self._t_s = 0.0
        self._shadow_ref: np.ndarray | None = None
        self._sampler = None  # (projector, BlockSampler at points_mm)
        self._shadow = None  # the strip's shadow, and the centres it was cut at
        self._shadow_centres: np.ndarray | None = None
        self.tolerance_k = float(tolerance_k)
        self._map: tuple[float, np.ndarray] | None = None  # (t_s, thermal rise) last handed out
        self._made: tuple[np.ndarray, np.ndarray] | None = None  # (block rise, thermal map) of the last map made

    def advance(self, t_s: float) -> None:
        """Relax towards the current target up to t_s (exact for a constant target)."""
        dt = t_s - self._t_s
        if dt > 0.0:
            if self._rise is not None:
                decay = math.exp(-dt / self.heating.time_constant_s)
                if self._target is None:
                    self._rise *= decay
                else:
                    self._rise -= self._target
                    self._rise *= decay
                    self._rise += self._target
                self._map = None
            self._t_s = t_s

    def set_light(self, t_s: float, image: ProjectedImage | None, projector, centres_mm: np.ndarray) -> None:
        """A new projector image (or a moved shadow) from t_s on."""
        self.advance(t_s)
        if image is None:
            self._target = None
        else:
            shadow = self._shadow
            ref = self._shadow_centres
            if (shadow is None or shadow.projector is not projector
                    or (shadow.centres_mm is not centres_mm
                        and (centres_mm.shape != ref.shape
                             or not float(np.max(np.abs(centres_mm - ref))) <= self.shadow_tolerance_mm))):
                shadow = StripShadow(projector, centres_mm, self.band_width_mm, image.width_px, image.height_px)
                self._shadow = shadow
                self._shadow_centres = np.array(centres_mm, dtype=np.float64)
            bg = background_irradiance(image, projector, centres_mm, self.band_width_mm, shadow=shadow)
            if self._sampler is None or self._sampler[0] is not projector:
                self._sampler = (projector, bg.sampler_for_world(self.points_mm))
                self._rise = None  # (a new projector: its blocks)
            self._target = bg.irradiance_w_m2
            if self._rise is None:
                self._rise = np.zeros_like(self._target)
        self._shadow_ref = self._shadow_centres if image is not None else np.array(centres_mm, dtype=np.float64)

    def needs_new_shadow(self, centres_mm: np.ndarray, tol_mm: float = 0.05) -> bool:
        """True when the strip has moved more than tol_mm since the shadow was cut out."""
        if self._shadow_ref is None:
            return False
        return bool(np.max(np.abs(centres_mm - self._shadow_ref)) > tol_mm)

    def rise_k(self, t_s: float) -> np.ndarray:
        """(H, W) float32 temperature rise at t_s, K (a copy; within tolerance_k of the exact map)."""
        self.advance(t_s)
        if self._map is None or self._map[0] != self._t_s:
            made = self._made
            rise = self._rise
            if (made is not None and rise is not None and made[0].shape == rise.shape and self.tolerance_k > 0.0
                    and float(np.max(np.abs(rise - made[0]))) * self.heating.gain_k_per_w_m2 <= self.tolerance_k):
                out = made[1]
            else:
                out = self._thermal_map()
                self._made = None if rise is None else (rise.copy(), out)
            self._map = (self._t_s, out)
        return self._map[1].copy()

    def _thermal_map(self) -> np.ndarray:
        out = np.zeros(self.shape, dtype=np.float32)
        rise = self._rise
        if rise is None:
            return out
        rows = np.flatnonzero(rise.any(axis=1))
        if rows.size == 0:
            return out
        cols = np.flatnonzero(rise[rows[0]:rows[-1] + 1].any(axis=0))
        sampler = self._sampler[1]
        r0, r1, c0, c1 = sampler.support(int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1)
        if r0 >= r1 or c0 >= c1:
            return out
        # the blur's reach: beyond it the rise is exactly 0, so the window's replicated border
        # is the zeros around it (or the image's own replicated border where it is clipped)
        reach = self._ksize // 2
        hh, ww = self.shape
        r0, r1, c0, c1 = max(0, r0 - reach), min(hh, r1 + reach), max(0, c0 - reach), min(ww, c1 + reach)
        e = sampler.sample_rect(rise, r0, r1, c0, c1).astype(np.float32)
        if self.sigma_px > 0:
            e = cv2.GaussianBlur(e, (self._ksize, self._ksize), self.sigma_px, borderType=cv2.BORDER_REPLICATE)
        e *= np.float32(self.heating.gain_k_per_w_m2)
        out[r0:r1, c0:c1] = e
        return out


def thermal_backdrop(scene, optics, band_width_mm: float) -> "Backdrop | None":
    """The projector-heated backdrop as the thermal camera sees it (None when the scene
    renders no thermal frames or its backdrop does not heat)."""
    bh = scene.thermal.background_heating
    if not (scene.thermal.render and bh.gain_k_per_w_m2 > 0.0):
        return None
    cam = optics.thermal
    hh, ww = cam.shape
    grid = np.stack(np.meshgrid(np.arange(ww, dtype=np.float64), np.arange(hh, dtype=np.float64)), axis=-1)
    pts = cam.pixel_to_world(grid)
    scale = float(np.median(cam.px_per_mm(pts[::8, ::8].reshape(-1, 2))))
    settings = scene.thermal.settings
    netd = settings.netd_k if settings.noise else 0.0
    return Backdrop(pts, scale, bh, band_width_mm, tolerance_k=BACKDROP_TOLERANCE_NETD * netd)

class WorldSample:
    """The world at one time, as a camera snapshot keeps it (:meth:`World.sample`).

    Holds the heat model's temperatures at that time and the shape: exact when a solve was
    made at that time (``exact``), otherwise linearly interpolated in time between the
    shape solves just before and just after it (the world hands the later one over when it
    makes it). Everything is computed on first use and kept.

    t_s: world time, s.
    """

    __slots__ = ("_world", "tick", "t_s", "_temps", "_faces", "_a", "_b", "_xy", "_truth", "_kbar", "_station_temp")

    def __init__(self, world: "World", tick: int, temps: np.ndarray, faces: tuple[float, float],
                 solved: tuple[int, ShapeState], exact: bool):
        self._world = world
        self.tick = tick
        self.t_s = tick * world.quantum_s
        self._temps = temps
        self._faces = faces
        self._a = solved
        self._b = solved if exact else None
        self._xy = None
        self._truth = None
        self._kbar = None
        self._station_temp = None

    @property
    def exact(self) -> bool:
        """True when the shape was solved at this sample's time."""
        return self._b is not None and self._b[0] == self.tick and self._a[0] == self.tick

    @property
    def resolved(self) -> bool:
        """True once the shape at this time is known (exactly or between two solves)."""
        return self._b is not None

    def _resolve(self, tick: int, state: ShapeState) -> None:
        """The first shape solve at or after this sample's time (called by the world)."""
        if tick == self.tick:
            self._a = (tick, state)
        self._b = (tick, state)

    def _weights(self) -> tuple[ShapeState, ShapeState | None, float]:
        if self._b is None:
            self._world.solve()  # the world is at or past this time: its solve hands the shape over
        if self._b is None:
            raise RuntimeError("WorldSample: the shape after this time has not been solved yet")
        (ta, sa), (tb, sb) = self._a, self._b
        if tb == ta or sb is sa:
            return sa, None, 0.0
        return sa, sb, (self.tick - ta) / (tb - ta)

    def positions_mm(self, s: np.ndarray | HermiteBasis) -> np.ndarray:
        """(n, 2) world mm of the centreline at material arc lengths s (units of L)."""
        sa, sb, lam = self._weights()
        if not isinstance(s, HermiteBasis):
            s = np.asarray(s, dtype=float)
        out = self._world._positions_of(sa, s)
        if sb is not None:
            out += lam * (self._world._positions_of(sb, s) - out)
        return out

    @property
    def xy_mm(self) -> np.ndarray:
        """(n_stations, 2) world mm at the scene's stations (what the renderers draw)."""
        if self._xy is None:
            self._xy = self.positions_mm(self._world._station_basis)
        return self._xy

    def temp_at(self, s: np.ndarray) -> np.ndarray:
        """Temperature at material arc lengths s, C (as :meth:`World.temp_at`)."""
        w = self._world
        ts = np.concatenate([[self._faces[0]], self._temps, [self._faces[1]]])
        return np.interp((np.asarray(s, dtype=float) + 0.5) * w.length_mm, w._temp_xs_mm, ts)

    @property
    def station_temp_c(self) -> np.ndarray:
        """(n_stations,) temperature at the scene's stations, C (what the renderers draw)."""
        if self._station_temp is None:
            self._station_temp = self.temp_at(self._world.station_s)
        return self._station_temp

    def kbar_nodes(self) -> np.ndarray:
        if self._kbar is None:
            self._kbar = self._world._kbar_of(self._temps, self._faces)
        return self._kbar

    @property
    def model(self) -> str:
        """The shape model that produced the state ("rod" during a snap)."""
        sa, sb, lam = self._weights()
        return (sb if sb is not None and lam >= 0.5 else sa).model

    def truth(self) -> Truth:
        """The ground truth at the scene's stations (no pixel projections)."""
        if self._truth is None:
            w = self._world
            s = w.station_s
            sa, sb, lam = self._weights()
            theta = sa.theta_at(s)
            h = sa.centre_height * w.length_mm
            if sb is not None:
                theta += lam * (sb.theta_at(s) - theta)
                h += lam * (sb.centre_height * w.length_mm - h)
            kbar = np.interp(s, w.knots, self.kbar_nodes())
            self._truth = Truth(self.t_s, s, self.xy_mm, theta, self.station_temp_c, kbar, h,
                                "up" if h > 0 else "down", self.model, None)
        return self._truth


class World:
    """The strip under the projector (see the module docstring).

    scene: the :class:`sim.scene.Scene`. optics: the rig's optics (default
    :func:`sim.scene.build_optics` of the scene).
    """

    def __init__(self, scene: Scene, optics: RigOptics | None = None):
        self.scene = scene
        self.optics = optics if optics is not None else build_optics(scene)
        g = scene.geometry
        self.length_mm = g.length_mm
        h = scene.heat
        self.heat = HeatModel(scene.thermal_props, h.n_cells, ambient_c=h.ambient_c, clamp_temp_c=h.clamp_temp_c,
                              scheme=h.scheme, initial_temp_c=h.initial_temp_c)
        n = h.n_cells
        self.cell_s = (np.arange(n) + 0.5) / n - 0.5
        self._temp_xs_mm = np.concatenate([[0.0], self.heat.cell_centres_mm, [self.heat.strip.geometry.length_mm]])
        self.knots = np.concatenate([[-0.5], self.cell_s, [0.5]])
        self.curve = scene.kbar_curve
        self._imperfection = scene.imperfection_per_L * np.sin(2.0 * np.pi * self.knots)
        self.light = scene.projector.light
        self.band_width_mm = g.band_width_mm
        self.absorptance = scene.thermal_props.absorptance
        self.quantum_s = scene.world.time_quantum_s
        self.max_steps = max(1, int(round(scene.world.max_dt_s / self.quantum_s)))
        self._solve_every = max(1, int(round(QS_SOLVE_INTERVAL_S / self.quantum_s)))
        self._solve_every_station_light = max(1, int(round(STATION_LIGHT_SOLVE_INTERVAL_S / self.quantum_s)))
        self._tick = 0
        self.steps = 0  # heat steps
        self.solves = 0  # shape solves (quasi-static or rod steps)
        self._image: np.ndarray | None = None
        self.projector_image_serial = 0  # images set_projector_image has taken (names the one shown)
        self._projected: ProjectedImage | None = None
        self._absorbed: np.ndarray | None = None  # light absorbed per cell for the image and cells now, W/m^2
        self._dark = np.zeros(h.n_cells)
        self._station_light = None  # the station light shown (set_station_light), None when an image or dark
        self._light_by_stations = False  # lit by stations since the last image: the light never follows the shape
        self._footprints: tuple[np.ndarray, np.ndarray] | None = None  # (station s, station_footprints)
        self._dark.setflags(write=False)
        self.station_s = np.linspace(-0.5, 0.5, scene.shape.stations)
        try:
            self._shape = ShapeModel(scene.bc, g.eps, self.knots, self.kbar_nodes(), scene.shape,
                                     up=scene.initial_state == "up", bending_time_s=scene.mechanics.bending_time_s,
                                     damping=scene.damping)
        except ValueError as exc:
            raise ConfigError(scene.file, "strip.initial_state", scene.initial_state,
                              f"{exc} (bc {scene.bc.value}, eps {g.eps:g})") from None
        self._solved_tick = 0
        self._pending: list[tuple[int, int, np.ndarray, tuple[float, float]]] = []  # heat steps not yet solved
        self._waiting: list[WorldSample] = []  # samples waiting for the next solve
        grid = self._shape.state.s
        self._cell_basis = HermiteBasis(grid, self.cell_s)
        self._station_basis = HermiteBasis(grid, self.station_s)
        self._cells_mm = self._positions_of(self._shape.state, self._cell_basis)
        self._light_cells_mm = self._cells_mm  # where the light on the cells was last sampled
        self._light_sampler: StripSampler | None = None  # the footprints of those cells
        self.backdrop: Backdrop | None = thermal_backdrop(scene, self.optics, self.band_width_mm)

    # -- time ----------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        """World time, s."""
        return self._tick * self.quantum_s

    def ticks(self, t_s: float) -> int:
        """t_s as a whole number of time quanta (rounded to the nearest)."""
        return int(round(float(t_s) / self.quantum_s))

    def advance_to(self, t_s: float) -> None:
        """Step the world to time t_s (rounded to the time quantum); never backwards."""
        target = self.ticks(t_s)
        if target < self._tick:
            raise ValueError(f"advance_to: t = {t_s!r} s is before the world's time {self.t_s!r} s")
        while self._tick < target:
            n = min(self.max_steps, target - self._tick)
            self._step(n)

    def _step(self, n_ticks: int) -> None:
        dt = n_ticks * self.quantum_s
        if self._station_light is not None:
            self.heat.step(dt, self._absorbed)
        elif self._projected is not None:
            if self._absorbed is None:
                sampler = self._light_sampler
                if sampler is None or sampler.centres_mm is not self._light_cells_mm:
                    sampler = StripSampler(self.optics.projector, self._light_cells_mm, self.band_width_mm)
                    self._light_sampler = sampler
                lit = sampler(self._projected)
                # (the summed-area differences can come out a few ulp below zero on dark cells)
                absorbed = self.absorptance * np.maximum(lit.irradiance_w_m2, 0.0)
                absorbed.setflags(write=False)  # (the heat model then converts it once for all its steps)
                self._absorbed = absorbed
            self.heat.step(dt, self._absorbed)
        else:
            self.heat.step(dt, self._dark)
        self._tick += n_ticks
        self.steps += 1
        self._pending.append((self._tick, n_ticks, self.heat.temp_view_c, self.heat.clamp_face_temps_c()))
        every = self._solve_every_station_light if self._light_by_stations else self._solve_every
        if self._shape.dynamic or self._tick - self._solved_tick >= every:
            self.solve()

    # -- the shape -----------------------------------------------------------------------
    def solve(self) -> None:
        """Bring the shape up to the world's time (see the module docstring); a no-op when it is.

        Every heat step since the last solve is tracked in order, exactly as a solve per step
        would (the same warm starts, so a branch is lost on the very step it would be), but
        the quasi-static shapes of all but the last are not built."""
        pending = self._pending
        if not pending:
            return
        self._pending = []
        q = self.quantum_s
        kbar = self._kbar_rows([(temps, faces) for _, _, temps, faces in pending])
        steps = [(v, n * q, tick * q) for v, (tick, n, _, _) in zip(kbar, pending)]
        self._shape.advance_steps(steps, lambda k: self._solved(pending[k][0]))
        if self.backdrop is not None and self._shape.dynamic and self.backdrop.needs_new_shadow(self._cells_mm):
            self.backdrop.set_light(self.t_s, self._projected, self.optics.projector, self._cells_mm)

    def _solved(self, tick: int) -> None:
        """The shape was built at ``tick``: the cells' positions (for an image's light; not
        needed under station light), and the samples waiting for it."""
        self._solved_tick = tick
        self.solves += 1
        state = self._shape.state
        if not self._light_by_stations:
            cells = self._positions_of(state, self._cell_basis)
            self._cells_mm = cells
            if float(np.max(np.abs(cells - self._light_cells_mm))) > LIGHT_TOLERANCE_MM:
                self._light_cells_mm = cells
                self._absorbed = None
        if self._waiting:
            keep = []
            for smp in self._waiting:
                if smp.tick <= tick:
                    smp._resolve(tick, state)
                else:
                    keep.append(smp)
            self._waiting = keep

    def sample(self, exact: bool = True) -> WorldSample:
        """The world now, for a camera frame: the temperatures, and the shape solved now
        (``exact``) or interpolated later between the solves around now."""
        if exact:
            self.solve()
        smp = WorldSample(self, self._tick, self.heat.temp_view_c, self.heat.clamp_face_temps_c(),
                          (self._solved_tick, self._shape.state), exact or not self._pending)
        if not smp.resolved:
            self._waiting.append(smp)
        return smp

    @property
    def shape(self) -> ShapeModel:
        """The shape model, solved up to the world's time."""
        self.solve()
        return self._shape

    # -- the projector's light ---------------------------------------------------------------
    @property
    def projector_level(self) -> float:
        """Mean irradiance of the image shown, as a fraction of full power (0 when dark); under
        station light, the mean over the strip's cells."""
        if self._station_light is not None and self.light.full_power_w_m2 > 0:
            return float(self._absorbed.mean()) / (self.absorptance * self.light.full_power_w_m2)
        if self._projected is None or self.light.full_power_w_m2 == 0:
            return 0.0
        return self._projected.mean_irradiance_w_m2 / self.light.full_power_w_m2

    @property
    def projector_image(self) -> np.ndarray | None:
        """The image lighting the strip now ((H, W) bool/uint8, read-only), None when dark."""
        return self._image

    def set_projector_image(self, image: np.ndarray | None) -> None:
        """Light the strip with ``image`` from the current time on (None or all zero: dark).

        image: (height, width) bool or uint8 as the projector accepts it; kept by reference
        (the caller must not write to it again). ValueError for anything else.
        """
        if image is not None:
            img = np.asanyarray(image)  # (a LitImage keeps its lit box: the image is not scanned again)
            shape = (self.light.height_px, self.light.width_px)
            if img.shape != shape or img.dtype not in (np.bool_, np.uint8):
                raise ValueError(f"projector image: expected {shape} bool or uint8, got {img.shape} {img.dtype}")
            projected = ProjectedImage(img, self.light)
            if projected.dark:
                image = None
        if image is not None and self._light_by_stations:
            # the cells' positions were not kept under station light: the image falls on the shape of now
            self._light_by_stations = False
            self.solve()
            self._cells_mm = self._light_cells_mm = self._positions_of(self._shape.state, self._cell_basis)
        if not self._light_by_stations and ((self._tick - self._solved_tick) * self.quantum_s > LIGHT_MAX_AGE_S
                                            or self._shape.dynamic):
            self.solve()  # the new light falls on the shape of now (and the old light's steps are tracked first)
        self._absorbed = None
        self._station_light = None
        if image is None:
            self._image = None
            self._projected = None
        else:
            self._image = image
            self._projected = projected
            self.projector_image_serial += 1
        if self.backdrop is not None:
            self.backdrop.set_light(self.t_s, self._projected, self.optics.projector, self._light_cells_mm)

    def set_station_light(self, light) -> None:
        """Light the strip station by station from the current time on (module docstring).

        light: ``s`` (n,) increasing stations, units of L; ``level`` (n,) uint8 projector code
        of each station (0: off), mapped to irradiance as the projector maps an image's codes
        (:class:`sim.projected_image.ProjectorLight`); ``half_width_mm``: half the lit width across
        the centreline (the band is covered by min(1, 2 half_width / band width)). None or
        all levels 0: dark. Not with a modelled backdrop (it needs the image's light that
        misses the strip): ValueError.
        """
        if self.backdrop is not None:
            raise ValueError("station light: this world models the projector-heated backdrop, which needs "
                             "the projector's image (set_projector_image)")
        level = None if light is None else np.asarray(light.level)
        if level is None or not level.any():
            self.set_projector_image(None)
            return
        s = np.asarray(light.s, dtype=np.float64)
        if level.shape != s.shape:
            raise ValueError(f"station light: level {level.shape} and s {s.shape} differ in shape")
        fp = self._footprints
        same_s = fp is not None and fp[0].shape == s.shape and np.array_equal(fp[0], s)
        if not same_s:
            fp = (s.copy(), station_footprints(s, self.heat.n_cells))
            self._footprints = fp
        across = min(1.0, 2.0 * float(light.half_width_mm) / self.band_width_mm)
        last = self._station_light
        if (same_s and last is not None and last.half_width_mm == light.half_width_mm
                and np.array_equal(last.level, level)):
            # the same light as the previous one: the same absorbed array (the heat model's
            # right-hand side is then kept too)
            absorbed = self._absorbed
        else:
            absorbed = fp[1] @ self.light.irradiance_w_m2(level)
            absorbed *= self.absorptance * across
            absorbed.setflags(write=False)
        self._image = None
        self._projected = None
        self._absorbed = absorbed
        self._station_light = light
        self._light_by_stations = True

    # -- state and truth -----------------------------------------------------------------
    def _kbar_rows(self, states: list[tuple[np.ndarray, tuple[float, float]]]) -> np.ndarray:
        """(k, N + 2) kbar at the knots, 1/L, of k heat states (cell temperatures (N,) C,
        clamp face temperatures C), in one evaluation of the curve."""
        knot_t = np.empty((len(states), self.knots.size))
        for row, (temps, faces) in zip(knot_t, states):
            row[0], row[-1] = faces
            row[1:-1] = temps
        kbar = self.curve.kbar(knot_t).value
        kbar += self._imperfection
        return kbar

    def _kbar_of(self, temps: np.ndarray, faces: tuple[float, float]) -> np.ndarray:
        return self._kbar_rows([(temps, faces)])[0]

    def kbar_nodes(self) -> np.ndarray:
        """(N + 2,) kbar at the knots (left clamp face, cell centres, right clamp face), 1/L."""
        return self._kbar_of(self.heat.temp_view_c, self.heat.clamp_face_temps_c())

    @property
    def shape_state(self) -> ShapeState:
        return self.shape.state

    @property
    def report(self) -> ModelReport:
        """Which shape model runs, its expected error, snaps and hand-backs so far."""
        return self.shape.report

    def _positions_of(self, state: ShapeState, s: np.ndarray | HermiteBasis) -> np.ndarray:
        if isinstance(s, HermiteBasis) and not s.matches(state.s):
            s = self.cell_s if s is self._cell_basis else self.station_s
        x, y = state.positions(s)
        out = np.empty(x.shape + (2,))
        out[..., 0] = x * self.length_mm
        out[..., 1] = y * self.length_mm
        return out

    def positions_mm(self, s: np.ndarray) -> np.ndarray:
        """(n, 2) world mm of the centreline at material arc lengths s (units of L)."""
        return self._positions_of(self.shape.state, np.asarray(s, dtype=float))

    def stations_mm(self) -> np.ndarray:
        """(n_stations, 2) world mm at the scene's stations (what the renderers draw)."""
        return self.positions_mm(self.station_s)

    def temp_at(self, s: np.ndarray) -> np.ndarray:
        """True temperature at material arc lengths s, C (piecewise linear through the cell
        centres and the clamp faces)."""
        return self.heat.temp_at_mm((np.asarray(s, dtype=float) + 0.5) * self.length_mm)

    def kbar_at(self, s: np.ndarray) -> np.ndarray:
        """True preferred curvature at s, 1/L (the shape models' piecewise-linear kbar)."""
        return np.interp(np.asarray(s, dtype=float), self.knots, self.kbar_nodes())

    def theta_at(self, s: np.ndarray) -> np.ndarray:
        """True tangent angle at s, rad."""
        return self.shape.state.theta_at(np.asarray(s, dtype=float))

    def centre_height_mm(self) -> float:
        return self.shape.state.centre_height * self.length_mm

    def energy(self) -> EnergyLedger:
        """The heat model's energy ledger since the start (absorbed = stored change + losses)."""
        return self.heat.energy()

    def backdrop_rise_k(self) -> np.ndarray | None:
        """(H, W) backdrop temperature rise on the thermal pixels now, K (None when not modelled)."""
        return None if self.backdrop is None else self.backdrop.rise_k(self.t_s)

    def truth(self, s: np.ndarray | None = None, *, pixels: bool = True) -> Truth:
        """Ground truth now at stations s (default: the scene's stations)."""
        s = self.station_s if s is None else np.asarray(s, dtype=float)
        xy = self.positions_mm(s)
        h = self.centre_height_mm()
        px = self.optics.truth(xy) if pixels else None
        return Truth(self.t_s, s, xy, self.theta_at(s), self.temp_at(s), self.kbar_at(s), h,
                     "up" if h > 0 else "down", self.report.in_use, px)
