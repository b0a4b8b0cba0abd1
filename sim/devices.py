"""Simulated devices on a virtual clock: the rig the loop runs against when ``backend: sim``.

:class:`SimRig` owns a :class:`sim.world.World`, a :class:`labctl.clock.VirtualClock` (or
any clock given), a :class:`sim.faults.FaultPlan` and three devices that implement
:mod:`labctl.devices` structurally:

- :class:`SimVisibleCamera` (``VisibleCamera``): frame k's exposure starts at
  ``phase_s + k / fps`` (the frame's ``t_device_s``; ``exposure_offset_s``, the exposure's
  middle after it, is half the exposure), lasts ``exposure_fraction / fps``, and
  the frame is available ``latency_s`` after the exposure ends (``t_host_s``). It is
  rendered from the world's state at the end of its exposure, with motion blur from the
  state one frame earlier and stray light from the projector image shown then
  (:class:`sim.render_visible.VisibleRenderer`).
- :class:`SimThermalCamera` (``ThermalCamera``): the same timing at 8.7 Hz, rendered by
  :class:`sim.render_thermal.ThermalRenderer` from the strip's true temperature, the clamps'
  temperature and the background (ambient, the scene's warm spots, the backdrop heated by
  the light that misses the strip). Flat-field corrections follow the scene's schedule:
  frames report ``FfcState.IMMINENT`` ``imminent_s`` ahead, and during the freeze they
  repeat the last live frame's image and counter with ``IN_PROGRESS`` and ``frozen=True``.
- :class:`SimProjector` (``Projector``): accepts exactly what a real one does, a
  (1080, 1920) bool or uint8 array (anything else is a :class:`~labctl.errors.DeviceError`),
  copies it, and puts it on the DMD at the first vblank (``refresh_hz``) at or after
  ``now + latency_s``; ``dark()`` turns the light off at once and never raises. For a scene
  that renders no frames it also takes the light station by station
  (:meth:`SimProjector.show_station_light`, :meth:`sim.world.World.set_station_light`) with
  the same timing: no image is drawn or sampled.

Time only moves when the loop's clock does; the world is stepped lazily, up to the clock's
time, whenever a device is called (or :meth:`SimRig.sync`). The world's heat is stepped
through every frame time and a snapshot kept per frame (a :class:`sim.world.WorldSample`, a
few kB: the temperatures, and the shape solved exactly for the frames ``latest`` may return
-- the newest available at the sync's time and those not available yet -- or interpolated
between the world's shape solves for the others), but a frame is *rendered* only when
``latest`` returns it (or ``frames_since`` asks for it), so a 9 Hz loop does not pay for
50 fps rendering. Frames the device produced that no call returned are counted in
``unused_frames``.

``latest(timeout_s)`` returns the newest available frame at the clock's time; only before
the first frame does it wait, by sleeping on the clock up to ``timeout_s`` (then
:class:`~labctl.errors.DeviceTimeout`). Every frame's noise comes from a generator seeded by
(scene seed, device, counter), so runs are deterministic whatever frames are rendered.

:func:`ideal_calibration` gives the true mappings and material curve as a
:class:`labctl.calibration_files.CalibrationSet`.
"""

from __future__ import annotations

import abc
import collections
import contextlib
import math
import threading
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from labctl.calibration_files import CalibrationSet, Header, now_iso
from labctl.clock import Clock, VirtualClock
from labctl.errors import DeviceError, DeviceTimeout
from labctl.frames import FfcState, ShownImage, ThermalFrame, VisibleFrame
from sim.faults import FaultPlan
from sim import coverage_kernels, visible_kernels
from sim.coverage import rect_coverage
from sim.optics import ClampBlock
from sim.projected_image import read_only_copy
from sim.render_thermal import ThermalRenderer
from sim.render_visible import VisibleRenderer
from sim.scene import Scene, build_optics, load_scene
from sim.world import Truth, World

__all__ = ["SimRig", "SimVisibleCamera", "SimThermalCamera", "SimProjector", "ideal_calibration"]

_DEVICE_IDS = {"visible": 1, "thermal": 2}

_CV_DEPTH = threading.local()


@contextlib.contextmanager
def _opencv_single_threaded():
    """OpenCV single-threaded while the simulated devices work, as it was on the way out.

    The rig's OpenCV calls are small (blocks of the strip's band, 160 x 120 frames): waking
    the worker threads costs more than it saves, and on a shared 2-core machine they compete
    with everything else (a 9 Hz tick of the default scene, bench/sim.py: 11.4 ms of wall and
    CPU time single-threaded, 13.9 ms wall and 15.5 ms CPU with OpenCV's 2 threads). The
    caller's setting is restored for its own code."""
    depth = getattr(_CV_DEPTH, "n", 0)
    saved = cv2.getNumThreads() if depth == 0 else None
    if depth == 0 and saved != 1:
        cv2.setNumThreads(1)
    _CV_DEPTH.n = depth + 1
    try:
        yield
    finally:
        _CV_DEPTH.n = depth
        if depth == 0 and saved != 1:
            cv2.setNumThreads(saved)


class _FixedSample:
    """A world state known in full when it is taken (worlds without :meth:`World.sample`)."""

    __slots__ = ("_truth",)

    def __init__(self, truth: Truth):
        self._truth = truth

    def truth(self) -> Truth:
        return self._truth

    @property
    def xy_mm(self) -> np.ndarray | None:
        return self._truth.xy_mm

    @property
    def station_temp_c(self) -> np.ndarray:
        return self._truth.temp_c


@dataclass(eq=False)
class _Snapshot:
    """The world at one frame's end of exposure (everything its frame is rendered from).

    sample: the world's state then (:class:`sim.world.WorldSample`: shape resolved on
    first use); previous: the state one frame interval earlier (motion blur), or None."""

    index: int
    counter: int
    t_device_s: float
    t_shape_s: float
    t_avail_s: float
    sample: object
    previous: object | None
    projector_image: np.ndarray | None = None
    projector_image_serial: int | None = None  # the world's number for projector_image
    background_c: np.ndarray | float | None = None
    clamp_temp_c: tuple[float, float] | None = None
    ffc_state: FfcState = FfcState.COMPLETE
    live: bool = True
    frozen_flag: bool = False
    source: "_Snapshot | None" = None  # for repeated frames: the live snapshot repeated
    frame: object = None

    @property
    def truth(self) -> Truth:
        """Ground truth at the end of the exposure (no pixel projections)."""
        return self.sample.truth()

    @property
    def previous_mm(self) -> np.ndarray | None:
        """(n, 2) centreline one frame interval earlier, world mm (None: no motion blur)."""
        return None if self.previous is None else self.previous.xy_mm


class _SimCamera(abc.ABC):
    """Timing, snapshots, ``latest`` and counting shared by both cameras."""

    name = "camera"
    #: solve the shape at the frames ``latest`` may return (else interpolate between solves)
    exact_shape = True

    def __init__(self, rig: "SimRig", renderer_class):
        """The camera the scene names ``self.name`` (its spec, its optics, and a
        ``renderer_class`` renderer when the scene renders its frames)."""
        self.rig = rig
        spec = getattr(rig.scene, self.name)
        self.spec = spec
        optics = rig.optics
        self.camera = getattr(optics, self.name)
        self.renderer = (renderer_class(self.camera, optics.clamps, spec.settings, optics.projector)
                         if spec.render else None)
        self.period_s = 1.0 / spec.fps
        self.exposure_s = spec.settings.exposure_fraction * self.period_s
        self._k = 0
        extra = int(math.ceil(spec.latency_s / self.period_s)) + 2
        self._history: collections.deque[_Snapshot] = collections.deque(maxlen=spec.history_frames + extra)
        self._appended = 0
        self._returned = 0
        self._last_snap: _Snapshot | None = None
        self._closed = False
        self._previous = None
        self._seed = rig.scene.seed

    @property
    def size_px(self) -> tuple[int, int]:
        return (self.camera.width_px, self.camera.height_px)

    # -- timing ----------------------------------------------------------------------------
    def t_start(self, k: int) -> float:
        return self.spec.phase_s + k * self.period_s

    @property
    def exposure_offset_s(self) -> float:
        """The middle of a frame's exposure minus its ``t_device_s``, s (labctl.frames,
        "Exposure time"): the stamp is the exposure's start, and the image is the strip over
        the exposure (rendered at its end, blurred back over it), so half an exposure."""
        return 0.5 * self.exposure_s

    @property
    def next_event_s(self) -> float:
        """World time of the next snapshot (the end of the next frame's exposure)."""
        return self.t_start(self._k) + self.exposure_s

    def on_event(self, t_s: float, now_s: float | None = None) -> None:
        """Take frame k's snapshot at the end of its exposure, world time t_s.

        now_s: the clock's time the rig is syncing to. The world's shape is solved exactly
        for the frames that may be returned by ``latest`` at now_s or later (the newest one
        available at now_s and those not yet available); the older ones, which only
        ``frames_since`` or ``truth_for`` can ask for, get the shape interpolated between
        the solves around them (:class:`sim.world.WorldSample`)."""
        k = self._k
        self._k += 1
        t_dev = self.t_start(k)
        t_avail = t_s + self.spec.latency_s
        world = self.rig.world
        sampler = getattr(world, "sample", None)
        if sampler is None:
            sample = _FixedSample(world.truth(pixels=False))
        else:
            sample = sampler(self.exact_shape and (now_s is None or t_avail + self.period_s > now_s))
        snap = self._snapshot(k, t_dev, t_s, t_avail, sample)
        self._previous = sample
        if snap is not None:
            self._history.append(snap)
            self._appended += 1

    @abc.abstractmethod
    def _snapshot(self, k: int, t_dev: float, t_shape: float, t_avail: float, sample) -> _Snapshot | None:
        """The snapshot of frame k (None: the device does not deliver it, e.g. a stale fault)."""

    # -- what the loop calls ---------------------------------------------------------------
    def _check(self, now: float) -> None:
        if self._closed:
            raise DeviceError(self.name, "the device is closed")
        self.rig.faults.raise_if_failing(self.name, now)

    def _newest(self, now: float) -> _Snapshot | None:
        for snap in reversed(self._history):
            if snap.t_avail_s <= now:
                return snap
        return None

    def _latest_snapshot(self, timeout_s: float) -> _Snapshot:
        clock = self.rig.clock
        now = clock.now_s()
        self._check(now)
        self.rig.sync()
        snap = self._newest(now)
        if snap is None:
            # No frame delivered yet: wait (on the clock) for the first one, at most timeout_s.
            deadline = now + max(float(timeout_s), 0.0)
            waiting = [s.t_avail_s for s in self._history if s.t_avail_s > now]
            first = min(waiting) if waiting else self.next_event_s + self.spec.latency_s
            if self._last_snap is None and first <= deadline:
                clock.sleep_until(first)
                self.rig.sync()
                snap = self._newest(clock.now_s())
            if snap is None:
                clock.sleep_until(deadline)
                raise DeviceTimeout(self.name, f"no frame within {timeout_s:g} s")
        if snap is not self._last_snap:
            self._returned += 1
            self._last_snap = snap
        return snap

    @property
    def unused_frames(self) -> int:
        """Frames the device delivered (by the clock's time) that no ``latest`` call returned."""
        self.rig.sync()
        now = self.rig.clock.now_s()
        pending = sum(1 for s in self._history if s.t_avail_s > now)
        return max(0, self._appended - pending - self._returned)

    def sample_for(self, frame):
        """The world's state at the end of ``frame``'s exposure, as the device keeps it
        (:class:`sim.world.WorldSample`: ``xy_mm`` and ``station_temp_c`` at the scene's stations,
        ``temp_at``, ``truth()``); matched as :meth:`truth_for` matches."""
        for snap in reversed(self._history):
            if snap.t_device_s == frame.t_device_s:
                return (snap.source or snap).sample
        raise KeyError(f"{self.name}: no snapshot of the frame at t = {frame.t_device_s!r} s in the history")

    def truth_for(self, frame, pixels: bool = True) -> Truth:
        """The ground truth (with pixel projections unless ``pixels`` is False) at the end of
        ``frame``'s exposure.

        frame: a frame this device returned (matched by its device timestamp) still within
        the device's history. For a repeated (frozen) thermal frame, the truth of the frame
        whose image it repeats.
        """
        for snap in reversed(self._history):
            if snap.t_device_s == frame.t_device_s:
                src = snap.source or snap
                tr = src.truth
                return Truth(tr.t_s, tr.s, tr.xy_mm, tr.theta, tr.temp_c, tr.kbar_per_L, tr.centre_height_mm,
                             tr.state, tr.model, self.rig.optics.truth(tr.xy_mm) if pixels else None)
        raise KeyError(f"{self.name}: no snapshot of the frame at t = {frame.t_device_s!r} s in the history")

    def close(self) -> None:
        self._closed = True


class SimVisibleCamera(_SimCamera):
    """The simulated visible camera (labctl.devices.VisibleCamera)."""

    name = "visible"

    def __init__(self, rig: "SimRig"):
        super().__init__(rig, VisibleRenderer)
        self._occluders: dict[tuple, np.ndarray] = {}
        self.dtype = np.dtype(self.spec.settings.dtype)

    def _snapshot(self, k, t_dev, t_shape, t_avail, sample):
        if self.rig.faults.active("stale", self.name, t_avail):
            return None
        return _Snapshot(k, k, t_dev, t_shape, t_avail, sample, self._previous,
                         projector_image=self.rig.world.projector_image,
                         projector_image_serial=self.rig.world.projector_image_serial)

    def _render(self, snap: _Snapshot) -> VisibleFrame:
        if snap.frame is None:
            if self.renderer is None:
                image = np.empty((0, 0), dtype=self.dtype)
            else:
                rng = np.random.default_rng([self._seed, _DEVICE_IDS[self.name], snap.counter])
                image = self.renderer.render(snap.sample.xy_mm, rng, snap.previous_mm, snap.projector_image,
                                             projector_key=snap.projector_image_serial)
                image = self._apply_faults(image, snap.t_shape_s)
            image.setflags(write=False)
            snap.frame = VisibleFrame(image, snap.t_device_s, snap.counter, snap.t_avail_s)
        return snap.frame

    def _apply_faults(self, image: np.ndarray, t_s: float) -> np.ndarray:
        full = 255.0 if image.dtype == np.uint8 else 65535.0
        for f in self.rig.faults.active("occlude", self.name, t_s):
            key = tuple(f.rect_mm)
            cov = self._occluders.get(key)
            if cov is None:
                cov = rect_coverage(self.camera, ClampBlock(*key))
                self._occluders[key] = cov
            mixed = image.astype(np.float32) * (1.0 - cov) + np.float32(f.level * full) * cov
            image = np.clip(np.rint(mixed), 0, full).astype(image.dtype)
        for f in self.rig.faults.active("blank", self.name, t_s):
            image = np.full(image.shape, round(f.level * full), dtype=image.dtype)
        return image

    def latest(self, timeout_s: float) -> VisibleFrame:
        """The newest frame at the clock's time (DeviceTimeout if none arrives within timeout_s)."""
        with _opencv_single_threaded():
            return self._render(self._latest_snapshot(timeout_s))

    def frames_since(self, counter: int) -> list[VisibleFrame]:
        """Every delivered frame with a counter above ``counter`` still in the history (oldest
        first), rendered as needed: for high-rate recording. Does not change ``unused_frames``."""
        now = self.rig.clock.now_s()
        self._check(now)
        with _opencv_single_threaded():
            self.rig.sync()
            return [self._render(s) for s in self._history if s.counter > counter and s.t_avail_s <= now]


class SimThermalCamera(_SimCamera):
    """The simulated radiometric thermal camera (labctl.devices.ThermalCamera)."""

    name = "thermal"
    # A thermal pixel is 0.29 mm; the shape interpolated between solves is within ~1e-3 mm
    # (bench/sim.py), so the thermal frames need no solve of their own (~0.3 ms a tick).
    exact_shape = False

    def __init__(self, rig: "SimRig"):
        super().__init__(rig, ThermalRenderer)
        self._static_bg = None
        if self.renderer is not None:
            self._static_bg = self.renderer.background(rig.scene.heat.ambient_c, self.spec.spots)
        self._live_counter = -1
        self._last_live: _Snapshot | None = None

    def _snapshot(self, k, t_dev, t_shape, t_avail, sample):
        faults = self.rig.faults
        if faults.active("stale", self.name, t_avail):
            return None
        ffc = self.spec.ffc.state_at(t_dev)
        frozen_faults = faults.active("frozen", self.name, t_avail)
        repeat = ffc is FfcState.IN_PROGRESS or bool(frozen_faults)
        if repeat and self._last_live is not None:
            flagged = ffc is FfcState.IN_PROGRESS or any(f.flagged for f in frozen_faults)
            state = FfcState.IN_PROGRESS if flagged else ffc
            src = self._last_live
            return _Snapshot(k, src.counter, t_dev, t_shape, t_avail, sample, None, ffc_state=state, live=False,
                             frozen_flag=flagged, source=src)
        self._live_counter += 1
        world = self.rig.world
        bg = None
        if self.renderer is not None:
            rise = world.backdrop_rise_k()
            if rise is not None and rise.any():
                bg = self._static_bg + rise
            else:  # a uniform background renders faster as a scalar
                bg = self._static_bg if self.spec.spots else float(self.rig.scene.heat.ambient_c)
        snap = _Snapshot(k, self._live_counter, t_dev, t_shape, t_avail, sample, self._previous,
                         background_c=bg, clamp_temp_c=world.heat.clamp_temp_c,
                         ffc_state=ffc)
        self._last_live = snap
        return snap

    def _image(self, snap: _Snapshot) -> np.ndarray:
        if snap.source is not None:
            return self._image(snap.source)
        if snap.frame is not None:
            return snap.frame.temp_c
        if self.renderer is None:
            img = np.empty((0, 0), dtype=np.float32)
        else:
            rng = np.random.default_rng([self._seed, _DEVICE_IDS[self.name], snap.counter])
            smp = snap.sample  # (the positions and temperatures only: the rest of its truth is not drawn)
            img = self.renderer.render(smp.xy_mm, smp.station_temp_c, snap.background_c, rng, snap.clamp_temp_c,
                                       snap.previous_mm)
        img.setflags(write=False)
        snap.frame = ThermalFrame(img, snap.t_device_s, snap.counter, snap.ffc_state, False, snap.t_avail_s)
        return img

    def _render(self, snap: _Snapshot) -> ThermalFrame:
        if snap.source is None:
            self._image(snap)
            return snap.frame
        if snap.frame is None:
            snap.frame = ThermalFrame(self._image(snap.source), snap.t_device_s, snap.counter, snap.ffc_state,
                                      snap.frozen_flag, snap.t_avail_s)
        return snap.frame

    def latest(self, timeout_s: float) -> ThermalFrame:
        """The newest frame at the clock's time; repeated counter and image while frozen."""
        with _opencv_single_threaded():
            return self._render(self._latest_snapshot(timeout_s))


class SimProjector:
    """The simulated DMD projector (labctl.devices.Projector)."""

    name = "projector"

    def __init__(self, rig: "SimRig"):
        self.rig = rig
        spec = rig.scene.projector
        self.light = spec.light
        self.refresh_hz = spec.refresh_hz
        self.latency_s = spec.latency_s
        self._pending: list[tuple[float, int, np.ndarray]] = []
        self._closed = False
        self.shown_count = 0  # images accepted by show()
        self.flip_count = 0  # images that reached the DMD
        self.dark_count = 0  # dark() calls
        self.rejected_count = 0  # images refused (DeviceError)
        # (t_flip_s, sequence, mean irradiance as a fraction of full power) of the last flips
        self.log: collections.deque = collections.deque(maxlen=10000)
        self.last_image: np.ndarray | None = None

    @property
    def size_px(self) -> tuple[int, int]:
        return (self.light.width_px, self.light.height_px)

    @property
    def next_event_s(self) -> float:
        return self._pending[0][0] if self._pending else math.inf

    def on_event(self, t_s: float, now_s: float | None = None) -> None:
        t_flip, seq, shown = self._pending.pop(0)
        if isinstance(shown, np.ndarray):
            self.rig.world.set_projector_image(shown)
            self.last_image = shown
        else:
            self.rig.world.set_station_light(shown)
            self.last_image = None
        self.flip_count += 1
        self.log.append((t_flip, seq, self.rig.world.projector_level))

    def show(self, image: np.ndarray, timeout_s: float) -> ShownImage:
        """Queue ``image`` ((1080, 1920) bool or uint8) for the next vblank; returns its flip time."""
        now = self.rig.clock.now_s()
        if self._closed:
            raise DeviceError(self.name, "the projector is closed")
        self.rig.faults.raise_if_failing(self.name, now)
        shape = (self.light.height_px, self.light.width_px)
        if not isinstance(image, np.ndarray):
            self.rejected_count += 1
            raise DeviceError(self.name, f"image must be a numpy array, got {type(image).__name__}")
        if image.shape != shape or image.dtype not in (np.bool_, np.uint8):
            self.rejected_count += 1
            raise DeviceError(self.name, f"image must be {shape[0]} x {shape[1]} bool or uint8, "
                                         f"got {'x'.join(map(str, image.shape))} {image.dtype}")
        return self._queue(now, read_only_copy(image))  # its lit box known to the world and the renderers

    def show_station_light(self, light, timeout_s: float) -> ShownImage:
        """Queue the light of each station, in material coordinates, for the next vblank
        (:meth:`sim.world.World.set_station_light`: ``light.s``, ``light.level`` uint8,
        ``light.half_width_mm``), in place of an image: what a mask drawn along a perfect track
        would light, for a scene that renders no frames. Returns its flip time as
        :meth:`show` does. DeviceError when the world cannot take it (a modelled backdrop)."""
        now = self.rig.clock.now_s()
        if self._closed:
            raise DeviceError(self.name, "the projector is closed")
        self.rig.faults.raise_if_failing(self.name, now)
        if self.rig.world.backdrop is not None:
            raise DeviceError(self.name, "station light needs a scene without the projector-heated backdrop "
                                         "(thermal.render false)")
        return self._queue(now, light)

    def _queue(self, now: float, shown) -> ShownImage:
        seq = int(math.ceil((now + self.latency_s) * self.refresh_hz - 1e-9))
        t_flip = seq / self.refresh_hz
        if self._pending and self._pending[-1][1] == seq:
            self._pending[-1] = (t_flip, seq, shown)  # one flip per vblank: the newer image wins
        else:
            self._pending.append((t_flip, seq, shown))
        self.shown_count += 1
        return ShownImage(t_flip, seq)

    def dark(self) -> None:
        """Light off now (pending images dropped). Never raises."""
        try:
            self.rig.sync()
        except Exception:  # noqa: BLE001 - dark() must work whatever else is failing
            pass
        self._pending.clear()
        self.rig.world.set_projector_image(None)
        self.last_image = None
        self.dark_count += 1

    @property
    def is_dark(self) -> bool:
        return self.rig.world.projector_image is None and not self._pending

    def close(self) -> None:
        self.dark()
        self._closed = True


class SimRig:
    """A simulated rig: world, clock, fault plan and the three devices.

    scene: a :class:`sim.scene.Scene`. clock: the loop's clock (default a new
    :class:`labctl.clock.VirtualClock` at 0, ``paced`` to follow the wall clock).
    faults: extra faults (added to the scene's).
    """

    def __init__(self, scene: Scene, *, clock: Clock | None = None, paced: bool = False, faults=()):
        self.scene = scene
        self.optics = build_optics(scene)
        self.world = World(scene, self.optics)
        self.clock = clock if clock is not None else VirtualClock(0.0, paced=paced)
        self.faults = FaultPlan(tuple(scene.faults) + tuple(faults))
        #: seconds spent compiling (first run after installation) or loading the renderers'
        #: kernels (sim.coverage_kernels, sim.visible_kernels; none when the scene does not render)
        self.kernel_warm_up_s = 0.0
        if scene.thermal.render or scene.visible.render:
            self.kernel_warm_up_s += coverage_kernels.warm_up()
        if scene.visible.render:
            self.kernel_warm_up_s += visible_kernels.warm_up(scene.visible.settings.dtype)
        self.visible = SimVisibleCamera(self)
        self.thermal = SimThermalCamera(self)
        self.projector = SimProjector(self)
        self._syncing = False

    @classmethod
    def from_scene_file(cls, path: str | Path, *, clock: Clock | None = None, paced: bool = False) -> "SimRig":
        """Load a scene file (ConfigError if invalid) and build its rig."""
        return cls(load_scene(path), clock=clock, paced=paced)

    def sync(self) -> None:
        """Step the world (and take every frame snapshot and projector flip on the way) up to
        the clock's time."""
        if self._syncing:
            return
        self._syncing = True
        try:
            t = self.clock.now_s()
            sources = (self.projector, self.visible, self.thermal)
            while True:
                nxt = min(sources, key=lambda d: d.next_event_s)
                t_next = nxt.next_event_s
                if t_next > t:
                    break
                self.world.advance_to(t_next)
                nxt.on_event(t_next, t)
            self.world.advance_to(t)
        finally:
            self._syncing = False

    @property
    def calibration(self) -> CalibrationSet:
        """:func:`ideal_calibration` of the scene (truth, not a measurement)."""
        return ideal_calibration(self.scene)

    def truth(self) -> Truth:
        """Ground truth now (after syncing the world to the clock)."""
        self.sync()
        return self.world.truth()

    def status(self) -> dict:
        """A summary for status lines and session records."""
        r = self.world.report
        return {
            "t_s": self.world.t_s, "model": r.chosen, "in_use": r.in_use, "expected_error": dict(r.expected_error),
            "snaps": r.snaps, "handbacks": r.handbacks, "dynamic_s": r.dynamic_s,
            "centre_height_mm": self.world.centre_height_mm(), "max_temp_c": float(self.world.heat.temp_c.max()),
            "visible_unused": self.visible.unused_frames, "thermal_unused": self.thermal.unused_frames,
            "projector_shown": self.projector.shown_count, "projector_flips": self.projector.flip_count,
        }

    def close(self) -> None:
        """Projector dark, devices closed."""
        self.projector.close()
        self.visible.close()
        self.thermal.close()


def ideal_calibration(scene: Scene) -> CalibrationSet:
    """The scene's TRUE mappings and material curve as a calibration set.

    This is ground truth, not a measurement: the three PlaneCameras are exactly the
    simulator's (sim.scene.build_optics), the curve is the one the world uses. A simulated
    run uses it when it is given no measured set: ``labctl sim`` without ``--calibration``,
    ``labctl run`` on a ``backend: sim`` rig without ``calibration.dir``, and ``labctl
    replay`` of such a session. Results obtained with it carry no calibration error.
    latency_s is the mean loop-back latency of the simulated devices: half an exposure plus
    the visible camera's latency, plus the projector's latency and half a refresh period.
    """
    optics = build_optics(scene)
    date = now_iso()
    rig = f"sim:{scene.name}"
    summary = {"source": "scene truth (sim.devices.ideal_calibration), not a measurement"}
    headers = {name: Header("plane-camera", name, date, rig, {}, {}, dict(summary))
               for name in ("visible", "thermal", "projector")}
    vis = scene.visible
    latency = (0.5 * vis.settings.exposure_fraction / vis.fps + vis.latency_s + scene.projector.latency_s
               + 0.5 / scene.projector.refresh_hz)
    return CalibrationSet(optics.visible, optics.thermal, optics.projector, scene.kbar_curve, latency, headers, None)
