"""An MP4 of the visible frames the loop used, with what it saw and did drawn on them.

Each movie frame is one tick's visible frame (mono, shown in grey) with

- the tracked centreline (``track_xy_px``) through the valid stations, in green; stations
  not valid that tick as red dots;
- the lit stations (``lit``, after the interlocks) as a translucent orange band along the
  centreline, drawn with the same footprint rule as the projector mask
  (:func:`labctl.mask.band_edges` across the tracked strip width) but in visible pixels, so
  it is exact whatever the visible->projector registration;
- the recorded projector image (the ``mask`` stream, in projector pixels) as a small inset
  in the top right corner;
- a text line: loop time, alpha, centre height, and the interlocks when any is active.

Frames are written with ``cv2.VideoWriter`` (fourcc 'mp4v'); if that cannot open or writes
nothing (no MP4 encoder in this OpenCV build), the frames are written as a PNG sequence
instead, with a warning. ``movie.csv`` beside the movie maps movie frames to ticks.
Frames wider than ``max_width_px`` are scaled down; odd sizes are padded by one pixel (MPEG-4
needs even sizes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from labctl.mask import band_edges, lit_runs
from labctl.recording import SessionReader
from labctl.report.data import SessionData
from labctl.report.figures import write_csv
from labctl.safety import reasons_from_bits

FOURCC = "mp4v"
MOVIE_NAME = "movie.mp4"
SEQUENCE_DIR = "movie_frames"
CENTRELINE_BGR = (60, 220, 60)
INVALID_BGR = (40, 40, 230)
LIT_BGR = (0, 165, 255)
LIT_OPACITY = 0.6


@dataclass(frozen=True)
class MovieResult:
    """What :func:`render_movie` wrote.

    path: the MP4 file, or the folder of PNG frames. kind: "mp4" or "png-sequence".
    n_frames: frames written. size_wh: (width, height) px. fps: frame rate (1 / the median tick
    period: real time when every tick is shown). stride: every stride-th tick with a frame is
    shown. ticks: (n_frames,) the tick of each movie frame. warning: "" or what went wrong.
    """

    path: Path
    kind: str
    n_frames: int
    size_wh: tuple[int, int]
    fps: float
    stride: int
    ticks: np.ndarray
    warning: str = ""


def movie_ticks(data: SessionData, frame_of_tick: np.ndarray, max_frames: int | None) -> tuple[np.ndarray, int]:
    """Ticks to show: those whose visible frame is intact, every stride-th so that at most
    max_frames remain (None: all). Returns (ticks, stride)."""
    n_ok = data.intact_frames.get("visible", 0)
    usable = np.flatnonzero((frame_of_tick >= 0) & (frame_of_tick < n_ok))
    stride = 1 if not max_frames or usable.size <= max_frames else math.ceil(usable.size / max_frames)
    return usable[::stride], stride


def movie_size(frame_hw: tuple[int, int], max_width_px: int) -> tuple[float, tuple[int, int]]:
    """(scale, (width, height)) of the movie for visible frames of (height, width)."""
    h, w = frame_hw
    scale = min(1.0, max_width_px / w) if max_width_px else 1.0
    sw, sh = max(2, round(w * scale)), max(2, round(h * scale))
    return scale, (sw + sw % 2, sh + sh % 2)


def _to_bgr(image: np.ndarray) -> np.ndarray:
    img = image
    if img.dtype != np.uint8:
        hi = float(np.iinfo(img.dtype).max) if img.dtype.kind in "ui" else float(np.nanmax(img)) or 1.0
        img = np.clip(img.astype(np.float32) * (255.0 / hi), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        return cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    return img.copy()


def draw_overlay(image: np.ndarray, *, xy_px: np.ndarray, valid: np.ndarray, lit: np.ndarray,
                 width_px: float, scale: float, size_wh: tuple[int, int], mask: np.ndarray | None,
                 text: list[str]) -> np.ndarray:
    """One movie frame: the (H, W) visible image scaled by ``scale`` onto a (h, w) = size_wh[::-1]
    BGR canvas, with the centreline, lit band, mask inset and text drawn (see the module docstring)."""
    w, h = size_wh
    src = image
    if scale != 1.0:  # scale the mono frame before making it colour: a third of the work
        src = cv2.resize(src, (round(image.shape[1] * scale), round(image.shape[0] * scale)),
                         interpolation=cv2.INTER_AREA)
    src = _to_bgr(src)
    canvas = np.zeros((h, w, 3), np.uint8)
    canvas[:src.shape[0], :src.shape[1]] = src
    xy = np.asarray(xy_px, dtype=float) * scale
    finite = np.all(np.isfinite(xy), axis=1)
    shift = 4
    if lit.any() and finite.all() and xy.shape[0] >= 2:
        half = max(1.5, 0.5 * float(width_px) * scale + 1.0) if math.isfinite(width_px) else 2.0
        plus, minus = band_edges(xy, half)
        polys = [np.round(np.concatenate([plus[a:b + 1], minus[a:b + 1][::-1]]) * (1 << shift)).astype(np.int32)
                 for a, b in lit_runs(lit)]
        layer = canvas.copy()
        cv2.fillPoly(layer, polys, LIT_BGR, lineType=cv2.LINE_AA, shift=shift)
        cv2.addWeighted(layer, LIT_OPACITY, canvas, 1.0 - LIT_OPACITY, 0.0, dst=canvas)
    good = valid & finite
    line_px = max(1, w // 640)
    for a, b in lit_runs(good):
        if b - a >= 2:
            pts = np.round(xy[a:b] * (1 << shift)).astype(np.int32)
            cv2.polylines(canvas, [pts], False, CENTRELINE_BGR, line_px, lineType=cv2.LINE_AA, shift=shift)
    for j in np.flatnonzero(~valid & finite):
        cv2.circle(canvas, (int(round(xy[j, 0])), int(round(xy[j, 1]))), line_px, INVALID_BGR, -1)
    if mask is not None:
        inset_w = max(16, w // 4)
        inset_h = max(1, round(mask.shape[0] * inset_w / mask.shape[1]))
        if inset_h < h // 2:
            small = cv2.resize(mask.astype(np.uint8), (inset_w, inset_h), interpolation=cv2.INTER_AREA)
            x0, y0 = w - inset_w - 2, 2
            roi = canvas[y0:y0 + inset_h, x0:x0 + inset_w]
            roi[...] = (roi * 0.3).astype(np.uint8)
            roi[small > 0] = LIT_BGR
            cv2.rectangle(canvas, (x0 - 1, y0 - 1), (x0 + inset_w, y0 + inset_h), (200, 200, 200), 1)
    if text:
        font, font_scale = cv2.FONT_HERSHEY_SIMPLEX, max(0.3, min(0.6, w / 1600))
        sizes = [cv2.getTextSize(line, font, font_scale, 1) for line in text]
        line_h = max(hh + base for (_ww, hh), base in sizes) + 2
        box_w = max(ww for (ww, _hh), _b in sizes) + 6
        y0 = h - line_h * len(text) - 2
        roi = canvas[max(0, y0):h, 0:min(w, box_w)]
        roi[...] = (roi * 0.35).astype(np.uint8)  # darken behind the text so it reads on any frame
        for i, line in enumerate(text):
            y = y0 + (i + 1) * line_h - sizes[i][1] - 1
            cv2.putText(canvas, line, (3, y), font, font_scale, (255, 255, 255), 1, cv2.LINE_AA)
    return canvas


def _tick_text(data: SessionData, k: int, stride: int, narrow: bool) -> list[str]:
    t = float(data.t_s[k])
    a = float(data["alpha_per_L"][k]) if data.has("alpha_per_L") else math.nan
    h = float(data["centre_height_L"][k]) if data.has("centre_height_L") else math.nan
    hs = f"{h:+.4f} L" if math.isfinite(h) else "n/a"
    speed = f" x{stride}" if stride > 1 else ""
    first = f"t {t:.1f} s{speed}  alpha {a:+.3f}/L  h {hs}"
    lines = [f"t {t:.1f} s{speed}", f"alpha {a:+.3f}/L h {hs}"] if narrow else [first]
    bits = int(data["safety_bits"][k]) if data.has("safety_bits") else 0
    if bits:
        lines.append("DARK: " + ",".join(reasons_from_bits(bits)))
    return lines


def open_mp4_writer(path: Path, fps: float, size_wh: tuple[int, int]):
    """cv2.VideoWriter for an MP4 (fourcc 'mp4v'), or None if it does not open."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*FOURCC), float(fps), size_wh)
    if not writer.isOpened():
        writer.release()
        return None
    return writer


def count_video_frames(path: Path) -> int:
    """Frames a video file holds, read back with cv2.VideoCapture (0 if it does not open)."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return 0
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        return max(n, 0)
    finally:
        cap.release()


def _frames(data: SessionData, r: SessionReader, ticks: np.ndarray, stride: int, scale: float,
            size: tuple[int, int]):
    """Yield the overlay frame of each tick in ``ticks`` (BGR, size_wh = size)."""
    fot = r.frame_of_tick("visible")[:data.n_ticks]
    mask_fot = r.frame_of_tick("mask")[:data.n_ticks] if "mask" in r.streams else None
    n_mask = data.intact_frames.get("mask", 0)
    n_st = data.n_stations
    xy_all = data["track_xy_px"] if data.has("track_xy_px") else None
    valid_all = data["track_valid"] if data.has("track_valid") else None
    lit_all = data["lit"] if data.has("lit") else None
    width_all = data["track_width_px"] if data.has("track_width_px") else None
    narrow = size[0] < 480
    last_vis, last_img = -1, None
    for k in ticks:
        vi = int(fot[k])
        if vi != last_vis:  # a repeated (deduplicated) frame is decoded once
            last_img, last_vis = r.frame("visible", vi).image, vi
        mask = None
        if mask_fot is not None and 0 <= mask_fot[k] < n_mask:
            mask = r.frame("mask", int(mask_fot[k])).image
        yield draw_overlay(
            last_img,
            xy_px=xy_all[k] if xy_all is not None else np.zeros((0, 2)),
            valid=valid_all[k] if valid_all is not None else np.ones(n_st, bool),
            lit=lit_all[k] if lit_all is not None else np.zeros(n_st, bool),
            width_px=float(width_all[k]) if width_all is not None else math.nan,
            scale=scale, size_wh=size, mask=mask, text=_tick_text(data, int(k), stride, narrow))


def _write_sequence(frames, seq_dir: Path, progress: Callable[[int], None] | None) -> int:
    seq_dir.mkdir(parents=True, exist_ok=True)
    n = 0
    for i, frame in enumerate(frames):
        if not cv2.imwrite(str(seq_dir / f"frame_{i:06d}.png"), frame):
            raise OSError(f"{seq_dir}: cannot write frame_{i:06d}.png")
        n += 1
        if progress is not None:
            progress(1)
    return n


def render_movie(data: SessionData, out_dir: str | Path, *, max_frames: int | None = None,
                 max_width_px: int = 1280, progress: Callable[[int], None] | None = None,
                 on_start: Callable[[int], None] | None = None) -> MovieResult | None:
    """Write the movie of the session's visible frames into out_dir (see the module docstring).

    max_frames: show at most this many ticks (every stride-th; None: all). max_width_px: scale
    wider frames down to this width. progress: called with 1 after each frame; on_start:
    called once with the number of frames to come. Returns None (nothing written) when the
    session recorded no visible frames.
    """
    out_dir = Path(out_dir)
    if "visible" not in data.streams or data.intact_frames.get("visible", 0) == 0 or data.n_ticks == 0:
        return None
    with SessionReader(data.path, live=False) as r:
        fot = r.frame_of_tick("visible")[:data.n_ticks]
        ticks, stride = movie_ticks(data, fot, max_frames)
        if ticks.size == 0:
            return None
        if on_start is not None:
            on_start(int(ticks.size))
        scale, size = movie_size(tuple(data.streams["visible"].shape[:2]), max_width_px)
        period = float(np.median(np.diff(data.t_s))) if data.n_ticks > 1 else 0.111
        fps = round(1.0 / period, 3) if period > 0 else 9.0
        mp4, seq_dir = out_dir / MOVIE_NAME, out_dir / SEQUENCE_DIR
        writer = open_mp4_writer(mp4, fps, size)
        warning, kind, path = "", "mp4", mp4
        if writer is None:
            warning = (f"no MP4 encoder available (cv2.VideoWriter with fourcc '{FOURCC}' did not open): "
                       f"wrote the movie as PNG frames in {seq_dir}")
            _write_sequence(_frames(data, r, ticks, stride, scale, size), seq_dir, progress)
            kind, path = "png-sequence", seq_dir
        else:
            try:
                for frame in _frames(data, r, ticks, stride, scale, size):
                    writer.write(frame)
                    if progress is not None:
                        progress(1)
            finally:
                writer.release()
            got = count_video_frames(mp4)
            if got == 0:
                mp4.unlink(missing_ok=True)
                warning = (f"the MP4 encoder ('{FOURCC}') wrote no frames: wrote the movie as PNG frames in "
                           f"{seq_dir}")
                _write_sequence(_frames(data, r, ticks, stride, scale, size), seq_dir, None)
                kind, path = "png-sequence", seq_dir
            elif got != ticks.size:
                warning = f"{mp4} holds {got} frames but {ticks.size} were written"
    write_csv(out_dir / "movie.csv", [("frame", np.arange(ticks.size)), ("tick", ticks),
                                      ("t_s", data.t_s[ticks]), ("visible_frame", fot[ticks])])
    return MovieResult(path, kind, int(ticks.size), size, fps, stride, ticks, warning)
