"""How ``labctl sim`` and ``labctl run`` run an experiment, and what they share with ``labctl
replay``: the pipeline built for a protocol, the run's checks, the loop with its recorder,
status line and live view, and the end-of-run summary. The theory's predictions and the
dry-run report are :mod:`labctl.cli._predictions`; the session file's size estimate
:mod:`labctl.cli._session_space`; the configuration a session keeps
:mod:`labctl.cli._snapshots`.

This is the composition root's side of the dependency rule (``labctl/__init__.py``): the
simulated rig is imported here only for a simulated run, ``labctl sim`` or ``labctl run`` on
a ``backend: sim`` rig (:func:`truth_perception_for`).
"""

from __future__ import annotations

import logging
from typing import Any

from labctl.cli._predictions import limit_warnings, predictions, profiles_at, uniform_kbar_lines
from labctl.cli._session_space import check_session_space, expected_session_bytes
from labctl.cli._snapshots import calibration_snapshot, pipeline_snapshot
from labctl.protocol import Protocol

log = logging.getLogger(__name__)


def print_summary(summary: dict[str, Any], out=None, *, simulated: bool = True) -> None:
    """The end-of-run summary of ``labctl sim`` and ``labctl run`` (a RunResult's summary with
    ``theory`` from :func:`predictions`) on stdout; ``out``: the session file, if recorded."""
    snaps = ", ".join(f"{s['direction']} at t = {s['t_s']:.1f} s, alpha = {s['alpha']:+.3f}/L"
                      for s in summary["snaps"])
    how = f"simulated in {summary['wall_s']:.1f} s" if simulated else f"in {summary['wall_s']:.1f} s of wall time"
    print(f"{summary['exit_status']}: {summary['message']}; {summary['ticks']} ticks, {summary['duration_s']:.1f} s "
          f"{how} ({summary['realtime_factor']}x real time)")
    print(f"tick compute: median {summary['tick_compute_ms']['median']:.2f} ms, p99 "
          f"{summary['tick_compute_ms']['p99']:.2f} ms; late ticks {summary['late_ticks']}")
    print(f"snaps: {snaps or 'none'}")
    slow = [t for t in summary.get("transitions", []) if t["kind"] != "snap"]
    if slow:
        print("continuous transitions: " + ", ".join(f"{t['direction']} at t = {t['t_s']:.1f} s, "
                                                   f"alpha = {t['alpha']:+.3f}/L" for t in slow))
    if summary.get("final_state"):
        last = (summary.get("transitions") or [{}])[-1]
        # a continuous departure is listed when the arch leaves its state; a return to the
        # same state, without reaching the other, is not a transition
        back = (f" (it returned to {summary['final_state']} after leaving it continuously at "
                f"t = {last['t_s']:.1f} s, without reaching {last['direction']})"
                if last.get("kind") == "continuous" and last.get("direction") not in (None, summary["final_state"])
                else "")
        print(f"final state: {summary['final_state']}{back}")
    for row in summary.get("theory", []):
        model = row.get("model", "shallow")
        th = row.get(model)
        arch = f"eps {row['eps']:g}, {row['bc']}" if "eps" in row else "the protocol's arch"
        if th:
            print(f"theory ({model}, {arch}) {row['profile']}: {th['transition']} at "
                  f"+-{th['alpha_per_L']:.3f}/L (ideal profile)")
        elif model in row:
            print(f"theory ({model}, {arch}) {row['profile']}: no threshold")
        real = [v for v in (row.get("realisable") or {}).values() if v]
        if real:
            print("  as the rig applies it (heating only, clamp keep-out; shallow): "
                  + ", ".join(f"{v['alpha_per_L']:+.3f}/L" for v in real))
    for line in uniform_kbar_lines(summary.get("theory", [])):
        print(line)
    err = summary["tracking_error_kbar_rms"]
    print(f"kbar tracking error in holds: {err if err is None else f'{err:.3f}/L'} rms")
    if out:
        print(f"session: {out}")


# -- running ------------------------------------------------------------------------------

DEFAULT_PROTOCOL = "central70_hysteresis.yaml"


def default_protocol_path():
    """The built-in protocol ``labctl sim`` runs with no arguments (the central-70% loop)."""
    from importlib.resources import files

    return files("labctl") / "data" / DEFAULT_PROTOCOL


def build_pipeline(protocol: Protocol, calibration, geometry, projector_size_px: tuple[int, int], *,
                   ambient_c: float, perception=None, perceive=None, draw_mask: bool = True,
                   exposure_offsets_s: tuple[float, float] = (0.0, 0.0)):
    """The pipeline for a protocol on a rig: stations, profiles at the stations, settings.

    exposure_offsets_s: the (visible, thermal) cameras' stated exposure offsets
    (:func:`exposure_offsets`; labctl.frames, "Exposure time")."""
    from labctl.perception import PerceptionConfig
    from labctl.pipeline import Pipeline, PipelineSettings

    cfg = perception or PerceptionConfig()
    stations = geometry.stations(cfg.n_stations)
    w, h = projector_size_px
    settings = PipelineSettings(ambient_c=ambient_c, visible_exposure_offset_s=float(exposure_offsets_s[0]),
                                thermal_exposure_offset_s=float(exposure_offsets_s[1]),
                                ffc_hold_s=protocol.limits.ffc_hold_s)
    return Pipeline(protocol, profiles_at(protocol, stations), calibration, geometry, cfg, (h, w),
                    settings, perceive=perceive, draw_mask=draw_mask)


def check_run(protocol: Protocol, geometry, *, perception=None, live: str | None = None, out=None,
              truth_perception: bool = False) -> None:
    """Refuse what a run of ``protocol`` on the strip ``geometry`` would refuse of its settings,
    before any device opens; a dry run makes the same checks by calling this. The profiles at
    the stations of ``perception`` (None: the defaults) as the pipeline takes them
    (:func:`labctl.pipeline.check_profiles`: control.mirror); the live view's address ``live``
    (:func:`labctl.live.server.parse_address`); with a session (``out``) on a scene that
    renders no frames (``truth_perception``), no recording.high_rate_visible_fps. Raises
    ConfigError or UsageError."""
    from labctl.errors import ConfigError
    from labctl.perception import PerceptionConfig
    from labctl.pipeline import check_profiles

    stations = geometry.stations((perception or PerceptionConfig()).n_stations)
    check_profiles(protocol, profiles_at(protocol, stations), stations)
    if live is not None:
        from labctl.live.server import parse_address

        parse_address(live)
    if truth_perception and out is not None and protocol.recording.high_rate_visible_fps is not None:
        raise ConfigError(protocol.source, "recording.high_rate_visible_fps", protocol.recording.high_rate_visible_fps,
                          "the scene renders no frames (render: false): there is no visible stream to record; "
                          "remove the field or use a scene that renders")


def exposure_offsets(rig) -> tuple[float, float]:
    """(visible, thermal) ``exposure_offset_s`` the rig's cameras state (labctl.frames,
    "Exposure time"); 0 for a camera that states none (its stamps taken as the exposure's
    middle)."""
    return (float(getattr(rig.visible, "exposure_offset_s", 0.0)),
            float(getattr(rig.thermal, "exposure_offset_s", 0.0)))


def renders_no_frames(scene) -> bool:
    """True when the simulated scene renders neither camera's frames (the loop then perceives
    the world's truth), False when it renders both; UsageError when it renders one only."""
    from labctl.errors import UsageError

    if scene.visible.render and scene.thermal.render:
        return False
    if scene.visible.render or scene.thermal.render:
        raise UsageError(f"scene {scene.name}: render is false for one camera only; the loop perceives either "
                         "both cameras' frames or the world's truth (set render the same for both)")
    return True


def truth_perception_for(scene, sim_rig):
    """For a scene that renders no frames: the loop's perception from the simulated world's
    truth (a factory ``(calibration, geometry, config) -> perceive``); None when it renders
    both cameras. UsageError when it renders one only."""
    if not renders_no_frames(scene):
        return None
    from sim.truth_perception import TruthPerception

    log.info("scene %s renders no frames: the loop perceives the world's truth and lights the strip "
             "station by station (perfect tracking, thermal sampling and mask; frames are not recorded)",
             scene.name)
    return lambda cal, geo, cfg: TruthPerception(sim_rig, cal, geo, cfg)


class HighRateTap:
    """A TickSink that hands a simulated camera's every frame since the last tick to the
    session's high-rate stream (the real camera pushes them from its reader thread instead)."""

    def __init__(self, camera, recorder):
        self.camera = camera
        self.recorder = recorder
        self.last_counter = -1

    def tick(self, k, out, timing, visible, thermal) -> None:
        for frame in self.camera.frames_since(self.last_counter):
            self.recorder.offer_high_rate(frame)
            self.last_counter = frame.counter


def live_thresholds(protocol: Protocol, arch: dict[str, Any] | None = None) -> dict[str, float]:
    """Theory's thresholds of each profile, label -> alpha (1/L), for the live view's lines;
    ``arch``: {"eps", "bc"} of the arch that runs (None: the protocol's)."""
    out = {}
    for row in predictions(protocol, **(arch or {})):
        th = row.get(row["model"])
        if th:
            out[f"{row['profile']} (theory)"] = th["alpha_per_L"]
    return out


def start_live_view(address: str, protocol: Protocol, pipeline, calibration, rig, arch=None):
    """The live view of a run about to start on ``address`` ([HOST:]PORT), served from a
    process of its own (labctl.live.process): the tick sink the loop feeds, with the
    OperatorCommands its controls reach."""
    from labctl.live.buffer import RunInfo
    from labctl.live.process import LiveProcess
    from labctl.live.server import parse_address
    from labctl.loop import OperatorCommands

    host, port = parse_address(address)
    info = RunInfo(protocol.name, protocol.duration_s, pipeline.stations, pipeline.allowed,
                   live_thresholds(protocol, arch))
    view = LiveProcess(info, OperatorCommands(), calibration, host, port,
                       frames_dropped=lambda: int(getattr(rig.visible, "unused_frames", 0))
                       + int(getattr(rig.thermal, "unused_frames", 0))).start()
    print(f"live view: {view.url}" + ("  (the token is required from other machines)" if view.token else ""),
          flush=True)
    return view


def run_experiment(protocol: Protocol, rig, calibration, geometry, *, ambient_c: float, out=None,
                   snapshots: dict | None = None, metadata: dict | None = None, overwrite: bool = False,
                   status: bool = True, perception=None, live: str | None = None, truth_perception=None,
                   arch: dict[str, Any] | None = None, full_frames: bool = False):
    """Run a protocol closed-loop on an opened rig; returns the loop's RunResult.

    ``full_frames``: record every visible and thermal frame whole (default: region-of-interest
    frames with a keyframe every :data:`labctl.session.KEYFRAME_INTERVAL_S`, see
    :class:`labctl.session.FrameRegions`).

    ``arch``: {"eps", "bc"} of the arch that runs, for the live view's theory lines (None:
    the protocol's).

    The projector is dark and the rig closed when this returns or raises; the session file
    (``out``) is closed with the run's exit status.
    """
    import sys

    from labctl.errors import UsageError
    from labctl.loop import Loop, install_signal_handlers, StopRequest
    from labctl.session import FrameRegions, SessionRecorder
    from labctl.status import StatusLine

    import cv2

    # The loop's OpenCV calls are small (thin remaps, polygon fills): thread hand-offs cost more
    # than they save (measured: median tick compute 5.1-5.6 ms -> 4.8-5.0 ms, sim 5.3-5.6x -> 5.8-6.0x).
    cv2.setNumThreads(1)
    try:
        check_run(protocol, geometry, perception=perception, live=live, out=out,
                  truth_perception=truth_perception is not None)
    except BaseException:
        try:
            rig.projector.dark()
        finally:
            rig.close()
        raise
    for w in limit_warnings(protocol, getattr(calibration, "kbar_curve", None)):
        log.warning("%s", w)
    perceive = None
    if truth_perception is not None:  # a scene that renders no frames: perception from its truth
        from labctl.perception import PerceptionConfig

        if out is not None and protocol.recording.frames:
            log.info("recording.frames: the scene renders no frames; the session records every tick "
                     "(the world's truth as perceived, decisions, masks) without frames")

        perceive = truth_perception(calibration, geometry, perception or PerceptionConfig())
    # on the world's truth the projector takes the lit stations (sim.world.World.set_station_light);
    # the mask image is drawn only for the session record and the live view
    station_light = truth_perception is not None and hasattr(rig.projector, "show_station_light")
    pipeline = build_pipeline(protocol, calibration, geometry, rig.projector.size_px, ambient_c=ambient_c,
                              perception=perception, perceive=perceive,
                              draw_mask=not station_light or out is not None or live is not None,
                              exposure_offsets_s=exposure_offsets(rig))
    snapshots = {**(snapshots or {}), "pipeline": pipeline_snapshot(pipeline),
                 "used_calibration": calibration_snapshot(calibration)}
    recorder = None
    line = None
    live_view = None
    stop = StopRequest()
    restore = install_signal_handlers(stop)
    try:
        if out is not None:
            record_frames = protocol.recording.frames and truth_perception is None
            check_session_space(out, expected_session_bytes(
                protocol, calibration, geometry, n_stations=int(pipeline.stations.size),
                n_modes=pipeline.perception.shape.basis_size, full_frames=full_frames, frames=record_frames,
                perception=pipeline.perception))
            vw, vh = rig.visible.size_px
            tw, th = rig.thermal.size_px
            pw, ph = rig.projector.size_px
            recorder = SessionRecorder(
                out, n_stations=pipeline.stations.size, n_modes=pipeline.perception.shape.basis_size,
                n_profiles=len(protocol.profiles), visible_shape=(vh, vw), visible_dtype="u1",
                thermal_shape=(th, tw), projector_shape=(ph, pw), frames=record_frames,
                compression=protocol.recording.compression, snapshots=snapshots,
                metadata={"n_stations": int(pipeline.stations.size), "strip_length_mm": float(geometry.length_mm),
                          "period_s": 0.111, **(metadata or {})},
                overwrite=overwrite, high_rate_visible=protocol.recording.high_rate_visible_fps is not None,
                regions=None if full_frames else FrameRegions(pipeline))
        sinks = (recorder,) if recorder else ()
        if recorder is not None and recorder.high_rate:
            if hasattr(rig.visible, "set_frame_sink"):  # a real camera pushes every frame
                rig.visible.set_frame_sink(recorder.offer_high_rate)
            elif hasattr(rig.visible, "frames_since"):  # the simulated one is asked each tick
                sinks = sinks + (HighRateTap(rig.visible, recorder),)
            else:
                raise UsageError("recording.high_rate_visible_fps: this visible camera cannot deliver every frame")
        if live is not None:
            live_view = start_live_view(live, protocol, pipeline, calibration, rig, arch)
            sinks = sinks + (live_view,)
        if status:
            line = StatusLine(protocol.duration_s, label=protocol.name,
                              at_most=any(seg.until is not None for seg in protocol.program.segments))
        loop = Loop(rig, pipeline, sinks=sinks, status=line, stop=stop,
                    commands=live_view.commands if live_view is not None else None, station_light=station_light)
        try:
            result = loop.run()
        except BaseException:
            result = getattr(loop, "result", None)
            raise
        return result
    finally:
        stop.ending = True  # a signal from here on is only noted: nothing interrupts the closing
        try:
            rig.projector.dark()
        finally:
            if line is not None:
                res = locals().get("result")
                line.close(finished=res is not None and res.exit_status == "completed")
            if live_view is not None:
                res = locals().get("result")
                live_view.close(res.exit_status if res is not None else "failed")
            rig.close()
            if recorder is not None:
                res = locals().get("result")
                if recorder.regions is not None:
                    log.info("%s", session_frames_line(recorder.regions))
                if res is None:
                    recorder.close("failed", "the run stopped before its first tick completed")
                else:
                    recorder.close(res.exit_status, res.message)
            sys.stderr.flush()
            restore()
        if stop.hard:  # a second SIGINT while the run was ending: the command ends "interrupted"
            raise KeyboardInterrupt


def session_frames_line(regions) -> str:
    """The end-of-run line on a session's region-of-interest frames (a
    :class:`labctl.session.FrameRegions`' counts, per camera): how many whole keyframes were
    stored, and how many ticks' region failed its check and was stored whole instead."""
    def per_camera(counts: dict[str, int]) -> str:
        return ", ".join(f"{counts.get(cam, 0)} {cam}" for cam in ("visible", "thermal"))

    fallbacks = regions.fallbacks
    fell_back = ("every region-of-interest frame passed its check" if not any(fallbacks.values()) else
                 f"stored whole where the region-of-interest check failed: {per_camera(fallbacks)}")
    return f"session frames: whole keyframes {per_camera(regions.keyframes)}; {fell_back}"


def drift_check(rig, calibration, rig_name: str, limit_px: float = 1.0) -> str:
    """Flash a few dots through the calibration before a run and compare where the visible
    camera sees them with where the calibration puts them (calibration.drift). Refuses the run
    (CalibrationRejected) when the projector<->camera mapping has drifted beyond ``limit_px``;
    returns the one-line result otherwise. The projector is dark afterwards."""
    from calibration import Bench
    from calibration.drift import check_drift
    from labctl.calibration_files import CalibrationRejected

    try:
        result = check_drift(Bench(rig.visible, rig.thermal, rig.projector, rig.clock, rig_name), calibration,
                             limit_px=limit_px)
    finally:
        rig.projector.dark()
    if result.exceeded:
        where = str(calibration.folder) if calibration.folder is not None else None
        raise CalibrationRejected(where, "projector", f"{result.max_px:.2f} px",
                                  f"drift check failed: {result.message}; recalibrate (labctl calibrate projector)")
    return result.message