"""Stages 2-6 of the tick, composed: two frames in, a decision and a projector image out.

:class:`Pipeline` runs track -> shape -> thermal sample -> kbar -> programme -> target ->
controller -> safety -> mask on plain data. Every stage is a pure function of its inputs and
of the state the pipeline carries from tick to tick (previous tracks, thermal state,
controller state, programme position, interlock state, the light of the last cycle and the
heating rate for a flat-field-correction hold); a pipeline never touches a device, a
clock or a file. The same code therefore runs live, in simulation and in replay, and replay
of recorded frames with the same configuration reproduces the same decisions exactly.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from labctl.calibration_files import CalibrationSet
from labctl.control import Controller, make_controller
from labctl.frames import ThermalFrame, VisibleFrame, exposure_time_s
from labctl.mask import MaskCanvas
from labctl.perception import (PerceptionConfig, measure_shape, reconstruct_kbar, sample_temperature, track)
from labctl.perception.thermal import ThermalSample, ThermalState
from labctl.perception.tracking import track_world_mm
from labctl.program import ProgramRunner
from labctl.protocol import Protocol
from labctl.safety import SafetyInputs, SafetyLimits, SafetyState, evaluate, predicted_temperatures
from labctl.strip import StripGeometry
from labctl.targets import (measured_temperatures, mode0_amplitude, realise, realise_holding_mode0, station_widths,
                            trim_mode0)
from labctl.tick import TickOutput, event_bits
from labctl.transitions import TransitionState, detect as detect_transition, nominal_height_L
from labctl.track import Track


@dataclass(frozen=True)
class StationLight:
    """What a tick lights, station by station, in material coordinates (for a simulated
    projector that takes it in place of the mask image, sim.devices.SimProjector).

    s: (n,) the stations, units of L. level: (n,) uint8 projector code of each station (0:
    off; its footprint is the mask's, from midpoint to midpoint with its neighbours).
    half_width_mm: half the lit width across the centreline, mm.
    """

    s: np.ndarray
    level: np.ndarray
    half_width_mm: float

@dataclass(frozen=True)
class PipelineSettings:
    """Settings of the pipeline that are not the protocol's.

    ambient_c: the strip's temperature with nothing lit, C (sets kbar_cold of the target).
    max_stale_s: a camera with no new frame for this long trips the interlock, s.
    min_track_quality: below this tracking counts as lost.
    visible_exposure_offset_s, thermal_exposure_offset_s: each camera's stated middle of
        the exposure minus its frames' ``t_device_s``, s (labctl.frames, "Exposure time"):
        the thermal frame is sampled, and its registration checked, on the visible track
        interpolated to the thermal exposure's time (:func:`track_at`).
    ffc_hold_s: (the protocol's ``limits.ffc_hold_s``) through a flat-field correction that
        the last fresh thermal frame announced ("imminent"), the projector is not darkened
        for up to this long after the freeze begins (HARDWARE.md: a freeze lasts 1-3 s);
        instead the last
        :data:`FFC_HOLD_CYCLE_TICKS` ticks' light is shown again in turn, with the
        over-temperature interlock on labctl.safety.predicted_temperatures (the largest
        heating rate measured in the run x :data:`FFC_HEATING_MARGIN`). Longer freezes,
        unannounced ones, and ones before any heating rate was measured go dark
        (thermal-stale). 0: every freeze goes dark. docs/loop.md, "Through the flat-field
        correction".
    """

    ambient_c: float = 22.0
    max_stale_s: float = 0.5
    min_track_quality: float = 0.5
    visible_exposure_offset_s: float = 0.0
    thermal_exposure_offset_s: float = 0.0
    ffc_hold_s: float = 3.0


@dataclass
class PipelineState:
    """What the pipeline carries from one tick to the next (all of it: no stage keeps state
    elsewhere).

    prev_track: last tick's track (the tracker follows from it; None: acquire from scratch).
    visible_tracks: the last :data:`TRACK_HISTORY` visible tracks with the middle of their
        frame's exposure, ((t_exposure_s, track), ...) oldest first, device clock, s: the
        thermal frame is sampled on them interpolated to its own exposure (:func:`track_at`).
    thermal_state: thermal sampling's frame bookkeeping (last fresh sample, stale count).
    last_sample: the last sample of a fresh thermal frame (control uses it while frames are
        stale). controller_state: (n,) the controller's per-station memory (bang-bang
        hysteresis). safety_state: the interlocks' timers.
    last_visible_counter, last_visible_new_t_s, last_thermal_new_t_s: the newest frames seen
        and when (loop time, s): the interlocks judge staleness from them.
    transitions: the transition detector's state (labctl.transitions: the last definite
        up/down state and when the arch left it).
    paused_total_s, paused_since_t_s, pause_requested: the programme's clock is loop time
        less the time paused (it stops while the operator has paused the run,
        :meth:`Pipeline.pause`).
    """

    prev_track: Track | None = None
    visible_tracks: tuple[tuple[float, Track], ...] = ()
    thermal_state: ThermalState | None = None
    last_sample: ThermalSample | None = None
    controller_state: np.ndarray | None = None
    safety_state: SafetyState | None = None
    last_visible_counter: int | None = None
    last_visible_new_t_s: float = 0.0
    last_thermal_new_t_s: float = 0.0
    transitions: TransitionState = TransitionState()
    #: loop time spent paused before the current pause, s
    paused_total_s: float = 0.0
    #: loop time at which the current pause began, s (None: running)
    paused_since_t_s: float | None = None
    #: control.mode0_trim_s: the trim's mode-0 amplitude (1/L) and the loop time of its last step
    mode0_trim_per_L: float = 0.0
    mode0_trim_t_s: float | None = None
    #: the operator asked for a pause (taken at the next tick) / a resume
    pause_requested: bool = False
    #: the last FFC_HOLD_CYCLE_TICKS ticks' light outside an FFC hold, oldest first ((n,) bool each)
    recent_lit: tuple[np.ndarray, ...] = ()
    #: the previous tick's light and loop time, s
    prev_lit: np.ndarray | None = None
    prev_t_s: float | None = None
    #: (n,) each station's lit time since the last fresh thermal sample, s; (n,) lit on every tick since
    lit_since_fresh_s: np.ndarray | None = None
    lit_throughout: np.ndarray | None = None
    #: the largest heating rate measured on a lit station, K/s (NaN: none yet)
    heating_bound_k_per_s: float = math.nan
    #: the loop time the current thermal freeze began (None: no freeze) and its held ticks
    ffc_hold_since_t_s: float | None = None
    ffc_hold_ticks: int = 0


class Pipeline:
    """The pure part of the loop, with the state it carries between ticks.

    protocol: the validated protocol. profiles_at_stations: (k, n) each protocol profile
    evaluated at the stations (normalised, mirrored/inverted as the protocol says).
    calibration: mappings between devices and the kbar(T) curve. geometry: the strip.
    perception: perception settings (stations, refinement, ...). projector_shape: (H, W).
    """

    def __init__(self, protocol: Protocol, profiles_at_stations: np.ndarray, calibration: CalibrationSet,
                 geometry: StripGeometry, perception: PerceptionConfig, projector_shape: tuple[int, int],
                 settings: PipelineSettings = PipelineSettings(), controller: Controller | None = None,
                 perceive=None, draw_mask: bool = True):
        self.protocol = protocol
        #: draw the projector image every tick (False: TickOutput.mask is None, and the
        #: projector takes :meth:`station_light` instead; nothing may then need the image)
        self.draw_mask = draw_mask
        #: stages 2-3 from somewhere other than the frames (None: track and sample the frames):
        #: perceive(visible, thermal, prev_track, thermal_state) -> (track, shape measures,
        #: thermal sample, thermal state), e.g. sim.truth_perception for scenes that render none
        self.perceive = perceive
        self.calibration = calibration
        self.geometry = geometry
        self.perception = perception
        self.settings = settings
        #: (n,) the stations' material coordinates s, L; read-only (every tick's StationLight
        #: hands this array to the projector, which may keep it)
        self.stations = geometry.stations(perception.n_stations)
        self.stations.setflags(write=False)
        self.profiles = check_profiles(protocol, profiles_at_stations, self.stations)
        self.controller = controller or make_controller(protocol.control.controller, protocol.control.hysteresis_k,
                                                        protocol.control.mirror, protocol.control.switch_spread_k)
        self.runner = ProgramRunner(protocol.program)
        curve = calibration.kbar_curve
        self.kbar_cold = float(curve.kbar(settings.ambient_c).value)
        self.kbar_hot = float(curve.kbar(protocol.limits.max_temp_c - protocol.target.headroom_k).value)
        keepout_L = protocol.control.clamp_keepout_mm / geometry.length_mm
        self.allowed = np.abs(self.stations) <= 0.5 - keepout_L
        self.limits = SafetyLimits(max_temp_c=protocol.limits.max_temp_c,
                                   max_on_time_s=protocol.limits.max_on_time_s,
                                   max_stale_s=settings.max_stale_s,
                                   min_track_quality=settings.min_track_quality,
                                   max_run_s=protocol.limits.max_run_s or float("inf"))
        #: the nominal arch height (L): the scale of a snap's jump in centre height
        self.height_scale_L = nominal_height_L(geometry.eps)
        ctl = protocol.control
        self.mask_value = max(1, round(255 * ctl.power))
        #: (n,) uint8 projector level of each station when lit: max(power, clamp_power)
        #: within clamp_zone_mm of a clamp (their heat sink), power elsewhere
        clamp_zone_L = ctl.clamp_zone_mm / geometry.length_mm
        clamp_value = max(self.mask_value, round(255 * ctl.clamp_power))
        self.levels = np.where(np.abs(self.stations) > 0.5 - clamp_zone_L, clamp_value,
                               self.mask_value).astype(np.uint8)
        self.open_loop_ends = ctl.end_zones == "open-loop"
        #: (n,) the clamped arch's mode-0 curvature at the stations (control.hold_mode0), else None
        self.kappa0 = None
        if ctl.hold_mode0:
            from labctl.modes import mode_table

            self.kappa0 = mode_table(protocol.bc, 1).kappa(self.stations)[0]
        self._widths = station_widths(self.stations)
        self._canvas = MaskCanvas(projector_shape, self.mask_value)
        #: the projector image (the same array every tick, redrawn in place)
        self.mask = self._canvas.image
        self._last_target: tuple[np.ndarray, np.ndarray] | None = None  # (kbar*, T*) of the last tick
        n = self.stations.size
        self.state = PipelineState(controller_state=self.controller.initial_state(n),
                                   safety_state=SafetyState.initial(n))

    # -- one tick -------------------------------------------------------------------------
    def step(self, t_s: float, visible: VisibleFrame, thermal: ThermalFrame,
             extra_safety_bits: int = 0) -> TickOutput:
        """Run stages 2-6 on this tick's frames at loop time ``t_s`` (s since the run began).

        extra_safety_bits: interlock reasons found outside the pipeline (watchdog, interrupt).
        """
        st = self.state
        cal, geo, cfg = self.calibration, self.geometry, self.perception
        ms: dict[str, float] = {}
        clock = time.perf_counter

        t0 = clock()
        if self.perceive is not None:
            tr, shape, sample, st.thermal_state = self.perceive(visible, thermal, st.prev_track, st.thermal_state)
            t1 = t2 = t3 = clock()
            ms["track"] = 1e3 * (t1 - t0)
            ms["shape"] = ms["sample"] = 0.0
        else:
            tr = track(visible.image, st.prev_track, geo, cal.visible, cfg)
            t1 = clock(); ms["track"] = 1e3 * (t1 - t0)
            shape = measure_shape(tr, geo, cal.visible, cfg)
            t2 = clock(); ms["shape"] = 1e3 * (t2 - t1)
            st.visible_tracks = remember_track(st.visible_tracks,
                                               exposure_time_s(visible, self.settings.visible_exposure_offset_s), tr)
            sample, st.thermal_state = sample_temperature(thermal, self.thermal_track(thermal), cal, geo, cfg,
                                                          st.thermal_state)
            t3 = clock(); ms["sample"] = 1e3 * (t3 - t2)
        self._account_heating(t_s, sample)
        if sample.fresh:
            st.last_sample = sample
            st.last_thermal_new_t_s = t_s
        use = st.last_sample if st.last_sample is not None else sample
        holding = self._ffc_hold(t_s, sample)
        recon = reconstruct_kbar(use, cal.kbar_curve)
        t4 = clock(); ms["reconstruct"] = 1e3 * (t4 - t3)

        if st.last_visible_counter is None or visible.counter != st.last_visible_counter:
            st.last_visible_counter = visible.counter
            st.last_visible_new_t_s = t_s

        st.transitions, events = detect_transition(st.transitions, t_s, shape.state, shape.centre_height_L, tr.found,
                                                   self.height_scale_L)
        if st.pause_requested and st.paused_since_t_s is None:
            st.paused_since_t_s = t_s
        elif not st.pause_requested and st.paused_since_t_s is not None:
            st.paused_total_s += t_s - st.paused_since_t_s
            st.paused_since_t_s = None
        paused = st.paused_since_t_s is not None
        programme_t_s = (st.paused_since_t_s if paused else t_s) - st.paused_total_s
        prog = self.runner.state(programme_t_s, () if paused else events)
        seg_index = self.runner.segment_index  # after state(): a transition tick is the new segment's
        weights = np.asarray(prog.weights, dtype=float)
        q = weights @ self.profiles
        usable = self.allowed & tr.valid & use.valid
        if self.kappa0 is None:
            tgt = realise(prog.alpha_per_L, q, self.stations, self.kbar_cold, self.kbar_hot,
                          base=self.protocol.target.base, affine=self.protocol.target.affine)
        else:
            if self.protocol.control.mode0_trim_s and sample.fresh:
                self._step_mode0_trim(t_s, prog.alpha_per_L, q, use.temp_c, usable)
            tgt = realise_holding_mode0(prog.alpha_per_L, q, self.stations, self.kbar_cold, self.kbar_hot, usable,
                                        self.kappa0, base=self.protocol.target.base,
                                        affine=self.protocol.target.affine, trim_alpha0_per_L=st.mode0_trim_per_L)
        target_temp = self._target_temperature(tgt.kbar_per_L)
        alpha_measured = measured_amplitude(recon.kbar_per_L, q, recon.valid & self.allowed)
        safety_temp = use.temp_c
        if holding:
            # an announced FFC freeze: the last cycle of decisions again, the interlock on a
            # conservative prediction (PipelineSettings.ffc_hold_s)
            on = st.recent_lit[st.ffc_hold_ticks % len(st.recent_lit)] & self.allowed & tr.valid
            st.ffc_hold_ticks += 1
            ahead_s = t_s - st.prev_t_s  # this tick's light, for about one period
            safety_temp = predicted_temperatures(use.temp_c, st.lit_since_fresh_s + on * ahead_s,
                                                 FFC_HEATING_MARGIN * st.heating_bound_k_per_s)
        else:
            on, st.controller_state = self.controller.decide(use.temp_c, target_temp, usable, st.controller_state)
            if self.open_loop_ends:
                on = light_end_zones(on, usable, self.allowed & tr.valid)
        verdict, st.safety_state = evaluate(SafetyInputs(
            t_s=t_s, temp_c=safety_temp, temp_valid=use.valid, track_found=tr.found, track_quality=tr.quality,
            visible_age_s=t_s - st.last_visible_new_t_s, thermal_age_s=t_s - st.last_thermal_new_t_s,
            thermal_frozen=bool(thermal.frozen), on=on,
            extra_bits=extra_safety_bits, ffc_hold=holding), st.safety_state, self.limits)
        lit = on if not verdict.dark else np.zeros_like(on)
        if not holding:
            st.recent_lit = (st.recent_lit + (lit,))[-FFC_HOLD_CYCLE_TICKS:]
        st.prev_lit, st.prev_t_s = lit, t_s
        t5 = clock(); ms["decide"] = 1e3 * (t5 - t4)

        if self.draw_mask and tr.found:
            half_width_px = 0.5 * tr.width_px + self.protocol.control.mask_margin_mm * _px_per_mm(cal, tr)
            self._canvas.draw(lit, tr.xy_px, half_width_px, cal.visible_to_projector, self.levels)
        elif self.draw_mask:
            self._canvas.clear()
        ms["mask"] = 1e3 * (clock() - t5)
        st.prev_track = tr

        seg_kind = self.protocol.program.segments[min(seg_index, len(self.protocol.program.segments) - 1)].kind
        return TickOutput(
            t_s=t_s, alpha_per_L=prog.alpha_per_L, alpha_measured_per_L=alpha_measured, weights=weights,
            segment=seg_index, segment_kind=seg_kind,
            events=event_bits(events), track=tr, centre_height_L=shape.centre_height_L, shape_state=shape.state,
            mode_amplitudes=shape.mode_amplitudes, curvature_per_L=shape.curvature_per_L,
            temp_c=use.temp_c, temp_valid=use.valid, thermal_fresh=sample.fresh,
            registration_drift_px=float(sample.registration_drift_px),
            kbar_per_L=recon.kbar_per_L, kbar_valid=recon.valid, target_kbar_per_L=tgt.kbar_per_L,
            target_temp_c=target_temp, reachable=tgt.reachable, on=on, lit=lit,
            safety_bits=verdict.bits, dark=verdict.dark, abort=verdict.abort, stage_ms=ms,
            mask=self.mask if self.draw_mask else None)

    def thermal_track(self, thermal: ThermalFrame) -> Track:
        """The visible track the thermal frame is sampled on: the kept tracks
        (``state.visible_tracks``) at the thermal exposure's time (:func:`track_at`); the
        last track when none is kept (perception on the world's truth)."""
        if not self.state.visible_tracks:
            return self.state.prev_track
        return track_at(self.state.visible_tracks,
                        exposure_time_s(thermal, self.settings.thermal_exposure_offset_s))

    def station_light(self, out: TickOutput) -> StationLight:
        """The light of a tick's lit stations (``out.lit`` at :attr:`levels`) in material
        coordinates, over the strip's apparent width plus the mask margin on each side: what
        the mask draws along a perfect track."""
        level = np.where(out.lit, self.levels, np.uint8(0))
        return StationLight(self.stations, level,
                            0.5 * self.geometry.band_width_mm + self.protocol.control.mask_margin_mm)

    @property
    def finished(self) -> bool:
        return self.runner.finished

    def pause(self) -> None:
        """Hold the programme where it is from the next tick on (control goes on: the strip is
        held at the current target); :meth:`resume` carries on from there."""
        self.state.pause_requested = True

    def resume(self) -> None:
        self.state.pause_requested = False

    @property
    def paused(self) -> bool:
        return self.state.paused_since_t_s is not None

    def _account_heating(self, t_s: float, sample: ThermalSample) -> None:
        """Each station's lit time since the last fresh thermal sample (the previous tick's
        light, for the time since that tick), and on a fresh sample the largest heating rate
        yet measured: (T_new - T_old) / dt over the stations valid in both samples and lit on
        every tick between them (a lower estimate of the rate while lit: the frames lag the
        light). What :meth:`_ffc_hold`'s prediction needs."""
        st = self.state
        n = self.stations.size
        if st.lit_since_fresh_s is None:
            st.lit_since_fresh_s = np.zeros(n)
            st.lit_throughout = np.zeros(n, dtype=bool)
        if st.prev_lit is not None and st.prev_t_s is not None:
            st.lit_since_fresh_s = st.lit_since_fresh_s + st.prev_lit * (t_s - st.prev_t_s)
            st.lit_throughout = st.lit_throughout & st.prev_lit
        if not sample.fresh:
            return
        last = st.last_sample
        dt = t_s - st.last_thermal_new_t_s
        if last is not None and dt > 0 and last.temp_c.shape == sample.temp_c.shape:
            both = st.lit_throughout & last.valid & sample.valid
            if both.any():
                rate = float(np.max(sample.temp_c - last.temp_c, where=both, initial=-np.inf)) / dt
                if not math.isfinite(st.heating_bound_k_per_s) or rate > st.heating_bound_k_per_s:
                    st.heating_bound_k_per_s = rate
        # the last tick's light may postdate this frame's exposure: count it as not yet seen
        last_tick_s = 0.0 if st.prev_t_s is None else t_s - st.prev_t_s
        st.lit_since_fresh_s = np.zeros(n) if st.prev_lit is None else st.prev_lit * last_tick_s
        st.lit_throughout = np.ones(n, dtype=bool)

    def _ffc_hold(self, t_s: float, sample: ThermalSample) -> bool:
        """Whether this tick holds the decisions through an announced flat-field correction
        (PipelineSettings.ffc_hold_s): the frame is frozen (FFC in progress or the device's
        freeze flag), the last fresh frame announced the FFC ("ffc-imminent"), the freeze
        began at most ``ffc_hold_s`` ago, the heating rate has been measured, and there is a
        cycle of decisions to hold."""
        st = self.state
        frozen = not sample.fresh and sample.stale_reason in ("frozen", "ffc-in-progress")
        if not frozen:
            st.ffc_hold_since_t_s = None
            st.ffc_hold_ticks = 0
            return False
        if st.ffc_hold_since_t_s is None:
            st.ffc_hold_since_t_s = t_s
        announced = st.last_sample is not None and "ffc-imminent" in st.last_sample.flags
        return bool(announced and self.settings.ffc_hold_s > 0
                    and t_s - st.ffc_hold_since_t_s <= self.settings.ffc_hold_s
                    and math.isfinite(st.heating_bound_k_per_s) and st.heating_bound_k_per_s > 0 and st.recent_lit
                    and st.prev_t_s is not None)

    def _step_mode0_trim(self, t_s: float, alpha_per_L: float, q: np.ndarray, temp_c: np.ndarray,
                         measured: np.ndarray) -> None:
        """control.mode0_trim_s: one step of the integral trim (labctl.targets.trim_mode0) on a
        fresh thermal sample: the plain target's mode-0 amplitude less that of the kbar the rig
        is measured to realise (the calibration curve at labctl.targets.measured_temperatures,
        the clamps at ambient)."""
        st = self.state
        if st.mode0_trim_t_s is not None and measured.any():
            plain = realise(alpha_per_L, q, self.stations, self.kbar_cold, self.kbar_hot,
                            base=self.protocol.target.base, affine=self.protocol.target.affine)
            temp = measured_temperatures(temp_c, measured, self.stations, self.settings.ambient_c)
            kbar = np.asarray(self.calibration.kbar_curve.kbar(temp).value, dtype=float)
            error = (mode0_amplitude(plain.kbar_per_L, self.kappa0, self._widths)
                     - mode0_amplitude(kbar, self.kappa0, self._widths))
            st.mode0_trim_per_L = trim_mode0(st.mode0_trim_per_L, error, t_s - st.mode0_trim_t_s,
                                             self.protocol.control.mode0_trim_s, MODE0_TRIM_LIMIT_PER_L)
        st.mode0_trim_t_s = t_s

    def _target_temperature(self, kbar_per_L: np.ndarray) -> np.ndarray:
        """T*(S_j) = the calibration curve's inverse at the target kbar*(S_j) (n,), C.

        Not evaluated again while the target stays the same (holds). Returns a read-only array.
        """
        last = self._last_target
        if last is not None and last[0].shape == kbar_per_L.shape and (last[0] == kbar_per_L).all():
            return last[1]
        temp = np.asarray(self.calibration.kbar_curve.temp(kbar_per_L).value, dtype=np.float64)  # (a new array)
        key = np.array(kbar_per_L, dtype=np.float64)
        temp.setflags(write=False)
        self._last_target = (key, temp)
        return temp


#: the largest mode-0 amplitude the trim (control.mode0_trim_s) may add, 1/L: a few times what
#: the hold's model misses on the default scene (docs/loop.md), far below a threshold's
#: mode-0 amplitude (1.05 sqrt(eps) = 0.11/L at eps = 1.2 %)
MODE0_TRIM_LIMIT_PER_L = 0.01


#: ticks of light an FFC hold shows again in turn (PipelineSettings.ffc_hold_s): ~1 s at 9 Hz,
#: about one bang-bang on/off cycle of a station, so each station keeps its duty
FFC_HOLD_CYCLE_TICKS = 9
#: the factor on the largest heating rate measured, for the prediction during an FFC hold:
#: the measured rate is low by the frames' lag behind the light
FFC_HEATING_MARGIN = 2.0

#: visible tracks kept for pairing with the thermal frame (PipelineState.visible_tracks): at
#: the loop's 9 Hz, 0.67 s, several times a thermal frame's age (one period, 0.115 s, plus
#: its latency)
TRACK_HISTORY = 6
#: the longest a thermal exposure may lie outside the kept tracks' span before the stamps are
#: taken as not on one clock (then the newest track is used), s
TRACK_TIME_TOLERANCE_S = 0.5


def check_profiles(protocol: Protocol, profiles_at_stations: np.ndarray, stations: np.ndarray) -> np.ndarray:
    """The protocol's profiles at the stations, (k, n) float, checked for a pipeline on these
    stations (n,): one row per protocol profile, and, with ``control.mirror``, mirror-symmetric
    profiles on mirror-symmetric stations (ConfigError naming control.mirror otherwise:
    mirror-paired decisions would change the stimulus). A dry run calls this to refuse what
    the run would refuse."""
    profiles = np.asarray(profiles_at_stations, dtype=float)
    if profiles.shape != (len(protocol.profiles), stations.size):
        raise ValueError(f"profiles_at_stations must have shape ({len(protocol.profiles)}, {stations.size}), "
                         f"got {profiles.shape}")
    if protocol.control.mirror:
        asym = float(np.max(np.abs(profiles - profiles[:, ::-1]))) if profiles.size else 0.0
        if asym > 1e-9 or not np.allclose(stations, -stations[::-1]):
            from labctl.errors import ConfigError

            raise ConfigError(protocol.source, "control.mirror", True,
                              f"the profiles are not mirror-symmetric (|p(s) - p(-s)| up to {asym:.3g}); "
                              "mirrored decisions would change the stimulus")
    return profiles


def remember_track(history: tuple[tuple[float, Track], ...], t_exposure_s: float,
                   tr: Track) -> tuple[tuple[float, Track], ...]:
    """``history`` with ``tr`` (whose frame's exposure is at ``t_exposure_s``) as its newest
    entry: it replaces the newest entry of the same exposure (the same frame tracked again),
    else it is appended and the history cut to :data:`TRACK_HISTORY` entries. A time that
    is not finite, or earlier than the newest entry's (a restarted device clock), starts the
    history again."""
    if history and history[-1][0] == t_exposure_s:
        return history[:-1] + ((t_exposure_s, tr),)
    if not math.isfinite(t_exposure_s) or (history and t_exposure_s < history[-1][0]):
        return ((t_exposure_s, tr),)
    return (history + ((t_exposure_s, tr),))[-TRACK_HISTORY:]


def track_at(history: tuple[tuple[float, Track], ...], t_s: float) -> Track:
    """The visible track at time ``t_s`` (device clock, s) from ``history`` ((t_exposure_s,
    track), ... oldest first, at least one entry): linear in time between the two tracks
    around t_s, station by station (the stations are material points), or the nearest track
    beyond the history's ends.

    Interpolated: ``xy_px``, ``world_mm``, ``half_width_px``, the tangent angles (the shorter
    way round) and ``width_px``; ``valid`` where both tracks are, ``quality`` the lower,
    ``flags`` both. Between a found and a lost track, or tracks of other stations, the
    nearer one. The newest track when t_s is not finite or lies more than
    :data:`TRACK_TIME_TOLERANCE_S` outside the history (the two cameras' stamps are then not
    on one clock).
    """
    times = np.array([t for t, _ in history])
    newest = history[-1][1]
    if not math.isfinite(t_s) or not (times[0] - TRACK_TIME_TOLERANCE_S <= t_s <= times[-1] + TRACK_TIME_TOLERANCE_S):
        return newest
    if t_s >= times[-1]:
        return newest
    if t_s <= times[0]:
        return history[0][1]
    i = int(np.searchsorted(times, t_s, side="right")) - 1
    (ta, a), (tb, b) = history[i], history[i + 1]
    lam = (t_s - ta) / (tb - ta)
    if not (a.found and b.found) or a.n != b.n or not np.array_equal(a.s, b.s):
        return a if lam < 0.5 else b

    def mix(x, y):
        return None if x is None or y is None else x + lam * (y - x)

    turn = np.angle(np.exp(1j * (b.tangent_rad - a.tangent_rad)))
    return Track(a.s, mix(a.xy_px, b.xy_px), a.tangent_rad + lam * turn, a.valid & b.valid,
                 float(mix(a.width_px, b.width_px)), min(a.quality, b.quality), True,
                 tuple(dict.fromkeys(a.flags + b.flags)), mix(a.world_mm, b.world_mm),
                 mix(a.half_width_px, b.half_width_px))


def light_end_zones(on: np.ndarray, measured: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """The decision with the stations beyond the outermost measured one at each end (the part
    of the strip next to a clamp that thermal sampling cannot see) lit as that outermost
    measured station is, where lighting is allowed (open-loop: nothing measures them).

    on, measured, allowed: (n,) bool. Returns a new (n,) bool array; unchanged when no
    station is measured.
    """
    first = int(measured.argmax())
    if not measured[first]:  # none measured
        return on
    last = measured.size - 1 - int(measured[::-1].argmax())
    out = on.copy()
    out[:first] = on[first] & allowed[:first]
    out[last + 1:] = on[last] & allowed[last + 1:]
    return out


def measured_amplitude(kbar_per_L: np.ndarray, q: np.ndarray, valid: np.ndarray) -> float:
    """The amplitude a of the least-squares fit kbar ~ c + a q over valid stations, 1/L.

    What the material actually realises of the programme's alpha q(s): compared with the
    programme's alpha it measures the thermal lag. NaN when q is flat over the valid stations.
    """
    qv, kv = q[valid], kbar_per_L[valid]
    if qv.size < 3 or qv.max() == qv.min():  # (np.ptp(qv) == 0)
        return float("nan")
    qc = qv - qv.sum() / qv.size
    return float(qc @ (kv - kv.sum() / kv.size) / (qc @ qc))


def _px_per_mm(cal: CalibrationSet, tr: Track) -> float:
    """Visible px per world mm at the strip's centre station (the scale of the mask margin):
    ``PlaneCamera.px_per_mm`` at the track's world position there."""
    return float(cal.visible.px_per_mm(track_world_mm(tr, cal.visible)[tr.n // 2]))
