"""The loop's session record: what every tick writes to the HDF5 session file.

:class:`SessionRecorder` declares the per-tick fields and frame streams of a run on a
:class:`~labctl.recording.writer.SessionWriter` and appends one record per tick. The field
list below is the per-tick part of the session format (docs/session-format.md); replay
reads the same names back.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from labctl.tick import STAGES, TickOutput
from labctl.recording.schema import DEFAULT_FRAME_COMPRESSION, StreamFrame, paste_blocks
from labctl.recording.writer import SessionWriter

SESSION_KIND = "labctl-run"


def tick_fields(n: int, n_modes: int, n_profiles: int) -> list[tuple[str, tuple[int, ...], str, str, str]]:
    """(name, shape, dtype, unit, description) of every per-tick field."""
    f = [
        ("t_loop_s", (), "f8", "s", "loop clock at the start of the tick, since the run began"),
        ("t_wall_s", (), "f8", "s", "host monotonic clock at the start of the tick"),
        ("visible_t_device_s", (), "f8", "s", "device timestamp of the visible frame used"),
        ("visible_counter", (), "i8", "", "device frame counter of the visible frame used"),
        ("thermal_t_device_s", (), "f8", "s", "device timestamp of the thermal frame used"),
        ("thermal_counter", (), "i8", "", "device frame counter of the thermal frame used"),
        ("thermal_frozen", (), "?", "", "the thermal camera reported a frozen (FFC) frame"),
        ("thermal_ffc_state", (), "u1", "", "flat-field-correction state with the frame (labctl.frames.FfcState)"),
        ("thermal_fresh", (), "?", "", "the thermal frame was new data (not stale)"),
        ("acquire_ms", (), "f4", "ms", "time to get both frames"),
        ("show_ms", (), "f4", "ms", "time to hand the mask to the projector"),
        ("late", (), "?", "", "the tick ran past its deadline"),
        ("alpha_per_L", (), "f8", "1/L", "programme amplitude"),
        ("alpha_measured_per_L", (), "f8", "1/L", "least-squares amplitude of the measured kbar on the target profile"),
        ("weights", (n_profiles,), "f8", "", "programme profile weights"),
        ("segment", (), "i4", "", "programme segment index"),
        ("events", (), "u1", "",
         "transitions detected: bit 1 snap-down, 2 snap-up, 4 continuous-down, 8 continuous-up"),
        ("track_xy_px", (n, 2), "f4", "px", "tracked centreline at the stations, visible px"),
        ("track_valid", (n,), "?", "", "station tracked and trusted"),
        ("track_quality", (), "f4", "", "tracking quality in [0, 1]"),
        ("track_found", (), "?", "", "strip found"),
        ("track_width_px", (), "f4", "px", "apparent strip width"),
        ("centre_height_L", (), "f8", "L", "measured centre height"),
        ("shape_state", (), "i1", "", "+1 up, -1 down, 0 uncertain"),
        ("mode_amplitudes", (n_modes,), "f8", "rad", "tangent-angle amplitudes in the clamped basis"),
        ("curvature_per_L", (n,), "f4", "1/L", "measured curvature"),
        ("temp_c", (n,), "f4", "degC", "T(S_j) used for control"),
        ("temp_valid", (n,), "?", "", "temperature valid"),
        ("registration_drift_px", (), "f4", "px", "visible->thermal registration drift"),
        ("kbar_per_L", (n,), "f4", "1/L", "reconstructed preferred curvature"),
        ("kbar_valid", (n,), "?", "", "kbar valid"),
        ("target_kbar_per_L", (n,), "f4", "1/L", "target preferred curvature"),
        ("target_temp_c", (n,), "f4", "degC", "target temperature"),
        ("reachable", (n,), "?", "", "target within the material's range"),
        ("on", (n,), "?", "", "controller decision"),
        ("lit", (n,), "?", "", "stations actually lit (after the interlocks)"),
        ("safety_bits", (), "u2", "", "active interlock reasons (labctl.safety.REASONS)"),
        ("dark", (), "?", "", "projector forced dark this tick"),
    ]
    f += [(f"stage_ms_{s}", (), "f4", "ms", f"compute time of stage {s}") for s in STAGES]
    return f


#: a full visible and thermal frame (a keyframe) is recorded at least this often, s of loop
#: time: a frame of the whole scene for reports and videos every 10 s costs ~6 MB per minute
#: at 1080p (1.25 MB a frame), a tenth of what region-of-interest frames save
KEYFRAME_INTERVAL_S = 10.0
#: side of the blocks region-of-interest frames are made of, px, and of the cells the band is
#: drawn on (visible; thermal). Measured on the default run's frames (1080p, band of 34.5 px
#: radius): 8 px blocks keep 148 000 px and take 1.6 ms to find, 16 px blocks 164 000 px
#: (1.0 ms); drawn on 1 px cells 138 000 px in 4.6 ms.
VISIBLE_ROI_BLOCK_PX, VISIBLE_ROI_CELL_PX = 8, 2
THERMAL_ROI_BLOCK_PX, THERMAL_ROI_CELL_PX = 4, 1
#: the filter of region-of-interest streams when the protocol keeps the default one: on a
#: region-of-interest frame (zeros outside its blocks) Blosc Zstd 1 with bit shuffle stores
#: 90 kB where LZ4 stores 115 kB, in less CPU time (4.7 against 6.7 ms), and 2 MB of zeros in
#: 1.7 kB where LZ4 needs 8.4 kB (the masks)
ROI_COMPRESSION = "blosc-zstd-1-bitshuffle"


def _same(a: Any, b: Any) -> bool:
    """a and b are equal, field by field for dataclasses, NaN equal to NaN."""
    if dataclasses.is_dataclass(a) and type(a) is type(b):
        return all(_same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            return False
        return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def band_blocks(lines_px: list[np.ndarray], radius_px: float, shape: tuple[int, int], block_px: int,
                cell_px: int = 1) -> np.ndarray:
    """(BY, BX) bool: the blocks of ``block_px`` that hold a pixel within ``radius_px`` of
    one of the polylines ``lines_px`` (each (n, 2) u, v in px; non-finite points are left
    out) of a frame of ``shape`` (H, W). Conservative: the band is drawn on a grid of
    ``cell_px`` px cells (a divisor of ``block_px``), one cell wider than ``radius_px``."""
    import cv2

    h, w = shape
    by, bx = -(-h // block_px), -(-w // block_px)
    q = min(int(cell_px), block_px)
    per = -(-block_px // q)
    grid = np.zeros((by * per, bx * per), dtype=np.uint8)
    r_cells = int(math.ceil(max(0.0, radius_px) / q)) + 1
    for pts in lines_px:
        pts = np.asarray(pts, dtype=np.float64)
        pts = pts[np.isfinite(pts).all(axis=1)]
        if pts.shape[0] == 0:
            continue
        # cell coordinates with 4 fractional bits; pixel centres at integer px
        fixed = np.rint((pts / q) * 16.0).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(grid, [fixed], False, 1, thickness=2 * r_cells + 1, lineType=cv2.LINE_8, shift=4)
        for x, y in fixed.reshape(-1, 2)[[0, -1]]:  # round caps at the ends
            cv2.circle(grid, (int(x), int(y)), r_cells * 16, 1, thickness=-1, lineType=cv2.LINE_8, shift=4)
    return grid.reshape(by, per, bx, per).any(axis=(1, 3))


def roi_reach_px(perception) -> tuple[float, float]:
    """How far beyond the band's apparent half width a region of interest reaches, (visible
    px, thermal px), for a :class:`~labctl.perception.PerceptionConfig`.

    Visible: out to the edge windows, ceil(edge_window_px) px beyond the edges, plus 2 px
    of the profiles' smoothing and derivative, (lines_per_profile - 1) / 2 x
    line_spacing_px along the strip and 1 px of bilinear reads. The track is made of the
    two edges of each profile (an extremum of the derivative within the edge windows and a
    three-point fit around it); the profiles reach further, search_px on either side, but
    there only the static backdrop lies, the same in the keyframe, and it decides nothing
    as long as the edge pair stands out (the check of :class:`FrameRegions` stores the full
    frame of any tick where it did). Thermal: all the sampler reads,
    integrate_margin_px + background_px + registration_search_px along the normal and
    along_half_px along the strip, plus 1 px of bilinear reads (the background fitted on the
    flanks sets T, so nothing there may come from another frame)."""
    tr, th = perception.tracking, perception.thermal
    visible = math.ceil(tr.edge_window_px) + 2 + 0.5 * (tr.lines_per_profile - 1) * tr.line_spacing_px + 1.0
    thermal = th.integrate_margin_px + th.background_px + th.registration_search_px + th.along_half_px + 1.0
    return float(visible), float(thermal)


class FrameRegions:
    """Which part of each tick's visible and thermal frames the session stores.

    The loop's perception reads the visible frame only near the strip when it follows it
    (profiles across the band around the previous track: :mod:`labctl.perception.tracking`),
    and the thermal frame only near the stations. A region-of-interest frame holds the
    blocks within :func:`roi_reach_px` (plus the band's half width) of the previous and the
    current track, and nothing else; a full frame (a
    keyframe) is stored at the start, every ``keyframe_interval_s`` of loop time, and whenever
    the tracker acquired the strip from scratch (it then reads the whole frame) or lost it.

    Every region-of-interest frame is checked before it is handed over: the tracker (and the
    thermal sampler) run again on the frame as the reader will rebuild it (the last keyframe
    with the region pasted in) and must give exactly the track (sample) the loop got; where
    they do not, the full frame is stored. So replay reproduces every tick's perception, and
    thus every decision, by construction. ``fallbacks`` counts those ticks.

    calibration, geometry, perception: the pipeline's. pipeline: the running pipeline (its
    thermal state before each tick is what the check of the thermal frame starts from).
    """

    def __init__(self, pipeline, keyframe_interval_s: float = KEYFRAME_INTERVAL_S):
        self.pipeline = pipeline
        self.keyframe_interval_s = float(keyframe_interval_s)
        self._visible_reach_px, self._thermal_reach_px = roi_reach_px(pipeline.perception)
        self._prev_track = None
        self._prev_thermal_state = None
        self._visible_key = None  # (image) of the last visible keyframe handed over
        self._thermal_key = None
        self._last_key_t_s = -math.inf
        self.fallbacks = {"visible": 0, "thermal": 0}
        self.keyframes = {"visible": 0, "thermal": 0}

    def _visible_radius_px(self, trk) -> float:
        half_w = trk.half_width_px if trk.half_width_px is not None else np.array([0.5 * trk.width_px])
        hw = float(np.nanmax(half_w)) if np.isfinite(half_w).any() else 0.0
        return self._visible_reach_px + math.ceil(hw)

    def frames(self, t_s: float, out: TickOutput, visible, thermal) -> tuple[StreamFrame, StreamFrame]:
        """The visible and thermal StreamFrames to record for this tick (each with its roi,
        None for a full frame)."""
        from labctl.perception import sample_temperature, track

        pl = self.pipeline
        cal, geo, cfg = pl.calibration, pl.geometry, pl.perception
        prev, cur = self._prev_track, out.track
        prev_state = self._prev_thermal_state
        self._prev_track = cur
        self._prev_thermal_state = pl.state.thermal_state
        key_due = t_s - self._last_key_t_s >= self.keyframe_interval_s
        followed = (prev is not None and prev.found and prev.n >= 4 and cur.found and "reacquired" not in cur.flags
                    and self._visible_key is not None and self._thermal_key is not None)
        vis_roi = th_roi = None
        if followed and not key_due:
            shape = visible.image.shape
            blocks = band_blocks([prev.xy_px, cur.xy_px], max(self._visible_radius_px(prev),
                                                              self._visible_radius_px(cur)),
                                 shape, VISIBLE_ROI_BLOCK_PX, VISIBLE_ROI_CELL_PX)
            rebuilt = paste_blocks(blocks, VISIBLE_ROI_BLOCK_PX, np.asarray(visible.image), self._visible_key)
            if blocks.all():
                pass  # the region is the whole frame: a keyframe
            elif _same(track(rebuilt, prev, geo, cal.visible, cfg), cur):
                vis_roi = blocks
            else:
                self.fallbacks["visible"] += 1
            th_img = np.asarray(thermal.temp_c)
            th_lines, th_half_px = [], 0.0
            on_track = pl.thermal_track(thermal)  # what the pipeline sampled this frame on
            for trk in (prev, cur, on_track):
                world = trk.world_mm if trk.world_mm is not None else cal.visible.pixel_to_world(trk.xy_px)
                px, jac = cal.thermal.world_to_pixel_with_jacobian(world)
                th_lines.append(px)
                th_half_px = max(th_half_px, 0.5 * geo.band_width_mm * float(np.nanmax(np.abs(jac))))
            tblocks = band_blocks(th_lines, th_half_px + self._thermal_reach_px, th_img.shape, THERMAL_ROI_BLOCK_PX,
                                  THERMAL_ROI_CELL_PX)
            th_rebuilt = paste_blocks(tblocks, THERMAL_ROI_BLOCK_PX, th_img, self._thermal_key)
            frame = dataclasses.replace(thermal, temp_c=th_rebuilt)
            # what the loop got from this frame: the pipeline's own sample when the frame was
            # fresh this tick, else sampled again from the same state
            if pl.state.last_thermal_new_t_s == t_s and pl.state.last_sample is not None:
                got = pl.state.last_sample
            else:
                got = sample_temperature(thermal, on_track, cal, geo, cfg, prev_state)[0]
            if not tblocks.all() and _same(sample_temperature(frame, on_track, cal, geo, cfg, prev_state)[0], got):
                th_roi = tblocks
            elif not tblocks.all():
                self.fallbacks["thermal"] += 1
        if key_due or not followed:
            self._last_key_t_s = t_s
        if vis_roi is None:
            self._visible_key = visible.image
            self.keyframes["visible"] += 1
        if th_roi is None:
            self._thermal_key = np.asarray(thermal.temp_c)
            self.keyframes["thermal"] += 1
        return (StreamFrame(visible.image, visible.t_device_s, visible.counter, getattr(visible, "t_host_s", math.nan),
                            vis_roi),
                StreamFrame(thermal.temp_c, thermal.t_device_s, thermal.counter, getattr(thermal, "t_host_s", math.nan),
                            th_roi))


class SessionRecorder:
    """A TickSink writing each tick (and the frames it used) to a session file.

    path: the .h5 file to create. n_stations, n_modes, n_profiles: array sizes of the run.
    visible_shape, thermal_shape, projector_shape: (H, W) of each stream. frames: record the
    visible and thermal frames the loop used (always the masks). compression: frame filter.
    snapshots: {name: path or bytes} of configuration files. metadata: run attributes.
    regions: a :class:`FrameRegions` over the running pipeline: record region-of-interest
    visible and thermal frames with keyframes (None: every frame whole).
    """

    def __init__(self, path: str | Path, *, n_stations: int, n_modes: int, n_profiles: int,
                 visible_shape: tuple[int, int], visible_dtype: Any, thermal_shape: tuple[int, int],
                 projector_shape: tuple[int, int], frames: bool = True, compression: str = "blosc-lz4-bitshuffle",
                 snapshots: Mapping[str, Any] | None = None, metadata: Mapping[str, Any] | None = None,
                 overwrite: bool = False, high_rate_visible: bool = False, high_rate_capacity: int = 32,
                 regions: FrameRegions | None = None):
        self.writer = SessionWriter(path, snapshots=snapshots, metadata={"kind": SESSION_KIND, **(metadata or {})},
                                    overwrite=overwrite)
        for name, shape, dtype, unit, desc in tick_fields(n_stations, n_modes, n_profiles):
            self.writer.declare_field(name, shape, dtype, unit, desc)
        self.frames = frames
        self.regions = regions if frames else None
        roi = self.regions is not None
        if roi and compression == DEFAULT_FRAME_COMPRESSION:
            compression = ROI_COMPRESSION
        if frames:
            self.writer.declare_stream("visible", visible_shape, visible_dtype, compression=compression,
                                       unit="DN", description="visible frame each tick used"
                                       + (" (region of interest and keyframes)" if roi else ""),
                                       roi_block_px=VISIBLE_ROI_BLOCK_PX if roi else 0)
            self.writer.declare_stream("thermal", thermal_shape, "f4", compression=compression,
                                       unit="degC", description="thermal frame each tick used"
                                       + (" (region of interest and keyframes)" if roi else ""),
                                       roi_block_px=THERMAL_ROI_BLOCK_PX if roi else 0)
        self.writer.declare_stream("mask", projector_shape, "u1", compression=compression,
                                   description="projector image each tick showed (0 when dark)", dedupe_counter=False)
        self.high_rate = high_rate_visible
        if high_rate_visible:
            self.writer.declare_stream("visible_hr", visible_shape, visible_dtype, mode="free",
                                       compression=compression, capacity_frames=high_rate_capacity, unit="DN",
                                       description="every visible frame (high-rate recording; drops counted)")
        self.writer.start()
        self._mask_counter = 0

    def tick(self, k: int, out: TickOutput, timing, visible, thermal) -> None:
        tr = out.track
        values = {
            "t_loop_s": timing.t_loop_s, "t_wall_s": timing.t_wall_s,
            "visible_t_device_s": visible.t_device_s, "visible_counter": visible.counter,
            "thermal_t_device_s": thermal.t_device_s, "thermal_counter": thermal.counter,
            "thermal_frozen": bool(thermal.frozen), "thermal_ffc_state": np.uint8(int(thermal.ffc_state)),
            "thermal_fresh": out.thermal_fresh,
            "acquire_ms": timing.acquire_ms, "show_ms": timing.show_ms, "late": timing.late,
            "alpha_per_L": out.alpha_per_L, "alpha_measured_per_L": out.alpha_measured_per_L, "weights": out.weights,
            "segment": out.segment, "events": np.uint8(out.events),
            "track_xy_px": tr.xy_px, "track_valid": tr.valid, "track_quality": tr.quality,
            "track_found": tr.found, "track_width_px": tr.width_px,
            "centre_height_L": out.centre_height_L, "shape_state": out.shape_state,
            "mode_amplitudes": out.mode_amplitudes, "curvature_per_L": out.curvature_per_L,
            "temp_c": out.temp_c, "temp_valid": out.temp_valid,
            "registration_drift_px": out.registration_drift_px,
            "kbar_per_L": out.kbar_per_L, "kbar_valid": out.kbar_valid,
            "target_kbar_per_L": out.target_kbar_per_L, "target_temp_c": out.target_temp_c,
            "reachable": out.reachable, "on": out.on, "lit": out.lit,
            "safety_bits": np.uint16(out.safety_bits), "dark": out.dark,
        }
        values.update({f"stage_ms_{s}": out.stage_ms.get(s, np.nan) for s in STAGES})
        mask = out.mask if not out.dark else np.zeros_like(out.mask)
        frames: dict[str, Any] = {"mask": StreamFrame(mask.copy(), timing.t_loop_s, self._mask_counter)}
        self._mask_counter += 1
        if self.regions is not None:
            frames["visible"], frames["thermal"] = self.regions.frames(timing.t_loop_s, out, visible, thermal)
        elif self.frames:
            frames["visible"] = visible
            frames["thermal"] = thermal
        self.writer.append_tick(values, frames)

    def offer_high_rate(self, frame) -> bool:
        """Queue one frame of the high-rate visible stream (any thread; never blocks)."""
        return self.writer.offer_frame("visible_hr", frame)

    def close(self, status: str, message: str = "") -> None:
        self.writer.close(status, message)
