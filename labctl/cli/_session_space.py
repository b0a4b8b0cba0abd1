"""How large a run's session file will be, and whether the disk holds it: the estimate
``labctl sim/run --out`` checks before starting and prints in a dry run.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labctl.protocol import Protocol


# -- the session's size -------------------------------------------------------------------

#: stored bytes per pixel, measured on the simulated rig's frames (docs/session-format.md,
#: "Session size"): visible mono8 frames with 2.5 DN of noise, Blosc Zstd 1 bit shuffle, in a
#: region of interest (0.68) and whole (0.56); LZ4 bit shuffle whole (0.60); float32 thermal
#: frames (2.7 either way); projector masks, mostly zeros (0.0018 Zstd, 0.0052 LZ4)
_BYTES_PER_PX = {"visible_roi": 0.68, "visible_full_zstd": 0.56, "visible_full": 0.60, "thermal": 2.7,
                 "mask_zstd": 0.0018, "mask": 0.0052}
#: the tick period the session size is estimated for, s
PERIOD_S = 0.111


def expected_session_bytes(protocol: Protocol, calibration, geometry, *, n_stations: int, n_modes: int,
                           full_frames: bool = False, frames: bool | None = None,
                           perception=None) -> dict[str, Any]:
    """The session file a run of ``protocol`` is expected to write, bytes, by part: ``ticks``
    (the per-tick fields), ``visible``, ``thermal``, ``mask`` and ``total``; ``n_ticks`` for
    the protocol's longest duration at one tick per :data:`PERIOD_S`. Region-of-interest
    frames (``full_frames`` False) are estimated as the band of
    :class:`labctl.session.FrameRegions` along the flat strip (the clamp line, as long as the
    strip's image between the clamps) plus a keyframe every KEYFRAME_INTERVAL_S; the bytes per
    pixel are :data:`_BYTES_PER_PX`. ``frames``: record the visible and thermal frames (None:
    the protocol's ``recording.frames``). ``perception``: the PerceptionConfig (None: the
    defaults)."""
    from labctl.perception import PerceptionConfig
    from labctl.recording.schema import DEFAULT_FRAME_COMPRESSION
    from labctl.session import (KEYFRAME_INTERVAL_S, THERMAL_ROI_BLOCK_PX, THERMAL_ROI_CELL_PX, VISIBLE_ROI_BLOCK_PX,
                                VISIBLE_ROI_CELL_PX, roi_reach_px, tick_fields)

    frames = protocol.recording.frames if frames is None else frames
    n_ticks = int(math.ceil(protocol.duration_s / PERIOD_S)) + 1
    row = 16 + sum(int(np.prod(shape, dtype=np.int64)) * np.dtype(dt).itemsize
                   for _n, shape, dt, _u, _d in tick_fields(n_stations, n_modes, len(protocol.profiles)))
    out: dict[str, Any] = {"n_ticks": n_ticks, "ticks": n_ticks * row, "full_frames": bool(full_frames)}
    zstd = not full_frames and protocol.recording.compression == DEFAULT_FRAME_COMPRESSION
    ph, pw = calibration.projector.shape
    out["mask"] = int(n_ticks * ph * pw * _BYTES_PER_PX["mask_zstd" if zstd else "mask"])
    vh, vw = calibration.visible.shape
    th, tw = calibration.thermal.shape
    if not frames:
        out["visible"] = out["thermal"] = 0
    elif full_frames:
        out["visible"] = int(n_ticks * vh * vw * _BYTES_PER_PX["visible_full"])
        out["thermal"] = int(n_ticks * th * tw * _BYTES_PER_PX["thermal"])
    else:
        n_key = int(math.ceil(protocol.duration_s / KEYFRAME_INTERVAL_S)) + 1
        x = np.linspace(geometry.left_clamp_mm[0], geometry.right_clamp_mm[0], 101)
        line_mm = np.stack([x, np.zeros_like(x)], axis=1)

        def band_px(camera, radius_px: float, block_px: int, cell_px: int) -> float:
            # the band drawn one cell wider than the radius, rounded out to whole blocks
            px, jac = camera.world_to_pixel_with_jacobian(line_mm)
            length_px = float(np.sum(np.hypot(*np.diff(px, axis=0).T)))
            half_w = 0.5 * geometry.band_width_mm * float(np.max(np.abs(jac)))
            return length_px * (2.0 * (radius_px + half_w + cell_px + block_px))

        reach_vis, reach_th = roi_reach_px(perception or PerceptionConfig())
        vis_px = min(vh * vw, band_px(calibration.visible, reach_vis, VISIBLE_ROI_BLOCK_PX, VISIBLE_ROI_CELL_PX))
        th_px = min(th * tw, band_px(calibration.thermal, reach_th, THERMAL_ROI_BLOCK_PX, THERMAL_ROI_CELL_PX))
        out["visible"] = int((n_ticks - n_key) * vis_px * _BYTES_PER_PX["visible_roi"]
                             + n_key * vh * vw * _BYTES_PER_PX["visible_full_zstd" if zstd else "visible_full"])
        out["thermal"] = int(((n_ticks - n_key) * th_px + n_key * th * tw) * _BYTES_PER_PX["thermal"])
    out["total"] = out["ticks"] + out["mask"] + out["visible"] + out["thermal"]
    return out


#: a run is refused unless the disk holds its expected session plus this fraction of it (the
#: estimate's margin) plus the writer's own minimum (labctl.recording.writer.MIN_FREE_TO_START_BYTES)
SPACE_RESERVE_FRACTION = 0.25


def _mb(n_bytes: float) -> str:
    if n_bytes < 10e9:
        return f"{n_bytes / 1e6:,.0f} MB"
    if n_bytes < 1e15:
        return f"{n_bytes / 1e9:,.1f} GB"
    return f"{n_bytes / 1e9:.1e} GB"  # a programme no disk holds (e.g. a ramp that never ends)


def _count(n: int) -> str:
    return f"{n}" if n < 10**15 else f"{float(n):.1e}"


def session_space(out, estimate: dict[str, Any]) -> dict[str, Any]:
    """What the session ``out`` needs against what may be written where it goes: {"need",
    "reserve", "left", "why", "folder", "fits"} (bytes; ``why`` what limits ``left``, see
    :func:`labctl.recording.writer.space_left_bytes`)."""
    from pathlib import Path

    from labctl.recording.writer import MIN_FREE_TO_START_BYTES, space_left_bytes

    path = Path(out) if out is not None else Path("session.h5")
    folder = path.parent if str(path.parent) else Path(".")
    reserve = int(SPACE_RESERVE_FRACTION * estimate["total"]) + MIN_FREE_TO_START_BYTES
    where = folder
    while not where.is_dir() and where != where.parent:  # a folder the run creates: its parent's disk
        where = where.parent
    left, why = space_left_bytes(where / path.name, 0)
    need = estimate["total"] + reserve
    return {"need": need, "reserve": reserve, "left": left, "why": why, "folder": str(folder), "fits": left >= need}


def check_session_space(out, estimate: dict[str, Any]) -> None:
    """UsageError (exit 2), one line naming the path, the need and the free space, when the
    disk cannot hold the expected session plus the reserve (:func:`session_space`)."""
    from labctl.errors import UsageError

    sp = session_space(out, estimate)
    if not sp["fits"]:
        raise UsageError(f"--out {out}: the run needs {_mb(sp['need'])} (a session of ~{_mb(estimate['total'])} plus "
                         f"{_mb(sp['reserve'])} in reserve) but only {_mb(sp['left'])} may be written there "
                         f"({sp['why']})")


def session_size_lines(out, estimate: dict[str, Any], full_estimate: dict[str, Any] | None = None) -> list[str]:
    """The dry run's lines on the session: its expected size by part, the size with whole
    frames (``full_estimate``), and the space where it goes."""
    how = "whole frames" if estimate["full_frames"] else "region-of-interest frames and keyframes"
    parts = ", ".join(f"{k} {_mb(estimate[k])}" for k in ("visible", "thermal", "mask", "ticks"))
    lines = [f"session: expected size ~{_mb(estimate['total'])} for at most {_count(estimate['n_ticks'])} ticks "
             f"({how}: {parts})"]
    if full_estimate is not None and not estimate["full_frames"]:
        lines.append(f"  with --full-frames: ~{_mb(full_estimate['total'])}")
    sp = session_space(out, estimate)
    lines.append(f"  {_mb(sp['left'])} may be written in {sp['folder']} ({sp['why']}); the run needs {_mb(sp['need'])}"
                 + ("" if sp["fits"] else " and would be refused"))
    return lines
