"""An MP4 of the frames the loop used, with what it saw and did drawn on them.

Each movie frame is one tick: on the left its visible frame (mono, shown in grey) with

- the tracked centreline (``track_xy_px``) through the valid stations, in green; stations
  not valid that tick as red dots;
- the lit stations (``lit``, after the interlocks) as a translucent orange band along the
  centreline, drawn with the same footprint rule as the projector mask
  (:func:`labctl.mask.band_edges` across the tracked strip width) but in visible pixels, so
  it is exact whatever the visible->projector registration;
- the recorded projector image (the ``mask`` stream, in projector pixels) as a small inset
  in the top right corner, labelled "projector mask";
- a text line: loop time, alpha, centre height, and the interlocks when any is active;

on the right, when the session recorded it, the tick's thermal frame (deg C, the inferno
colour map over fixed limits for the whole movie, printed on the panel with a colour bar),
scaled to the visible frame's height and marked "FFC" on ticks whose thermal frame was
frozen by the camera's flat-field correction.

The file is H.264 (libx264 through PyAV, the ``report`` extra), yuv420p with even
dimensions, and its index (the ``moov`` atom) before the data (``movflags +faststart``), so
browsers play it and can start before the whole file has arrived. Without PyAV or its
H.264 encoder the frames are written as a PNG sequence instead, with a warning.
``movie.csv`` beside the movie maps movie frames to ticks. Frames wider than
``max_width_px`` are scaled down; odd sizes are padded by one pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from labctl.mask import band_edges, lit_runs
from labctl.recording import SessionReader
from labctl.report import data as D
from labctl.report.data import SessionData
from labctl.report.figures import write_csv
from labctl.safety import reasons_from_bits

CODEC = "libx264"
PIX_FMT = "yuv420p"
#: libx264's constant-rate factor (23 is its default) and speed preset
X264_OPTIONS = {"crf": "23", "preset": "veryfast"}
MOVIE_NAME = "movie.mp4"
SEQUENCE_DIR = "movie_frames"
CENTRELINE_BGR = (60, 220, 60)
INVALID_BGR = (40, 40, 230)
LIT_BGR = (0, 165, 255)
LIT_OPACITY = 0.6
LABEL_BGR = (230, 230, 230)
#: thermal frames sampled (evenly over the movie) to fix the colour limits
THERMAL_LIMIT_SAMPLES = 24


@dataclass(frozen=True)
class MovieResult:
    """What :func:`render_movie` wrote.

    path: the MP4 file, or the folder of PNG frames. kind: "mp4" or "png-sequence".
    n_frames: frames written. size_wh: (width, height) px. fps: frame rate (1 / the median tick
    period: real time when every tick is shown). stride: every stride-th tick with a frame is
    shown. ticks: (n_frames,) the tick of each movie frame. warning: "" or what went wrong.
    thermal_limits_c: the thermal panel's colour limits (lo, hi) in deg C, None without one.
    """

    path: Path
    kind: str
    n_frames: int
    size_wh: tuple[int, int]
    fps: float
    stride: int
    ticks: np.ndarray
    warning: str = ""
    thermal_limits_c: tuple[float, float] | None = None


@dataclass(frozen=True)
class Layout:
    """Where the panels go on a movie frame.

    scale: visible px -> movie px. visible_wh: the scaled visible panel (at x = 0).
    thermal_wh: the thermal panel (at x = visible_wh[0]; (0, 0) without one), as tall as the
    visible panel. size_wh: the whole frame, both sides even (yuv420p needs it).
    """

    scale: float
    visible_wh: tuple[int, int]
    thermal_wh: tuple[int, int]
    size_wh: tuple[int, int]


def movie_ticks(data: SessionData, frame_of_tick: np.ndarray, max_frames: int | None) -> tuple[np.ndarray, int]:
    """Ticks to show: those whose visible frame is intact, every stride-th so that at most
    max_frames remain (None: all). Returns (ticks, stride)."""
    n_ok = data.intact_frames.get("visible", 0)
    usable = np.flatnonzero((frame_of_tick >= 0) & (frame_of_tick < n_ok))
    stride = 1 if not max_frames or usable.size <= max_frames else math.ceil(usable.size / max_frames)
    return usable[::stride], stride


def movie_layout(visible_hw: tuple[int, int], max_width_px: int,
                 thermal_hw: tuple[int, int] | None = None) -> Layout:
    """The layout of movie frames for visible frames of (height, width) and, if given,
    thermal frames of (height, width) beside them at the same height; the whole frame is
    scaled down to at most ``max_width_px`` wide (0: no limit)."""
    h, w = visible_hw
    tw_unscaled = 0.0 if thermal_hw is None else thermal_hw[1] * h / thermal_hw[0]
    total = w + tw_unscaled
    scale = min(1.0, max_width_px / total) if max_width_px else 1.0
    sw, sh = max(2, round(w * scale)), max(2, round(h * scale))
    tw = round(tw_unscaled * scale) if thermal_hw is not None else 0
    width, height = sw + tw, sh
    return Layout(scale, (sw, sh), (tw, sh) if tw else (0, 0), (width + width % 2, height + height % 2))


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
            _label(canvas, "projector mask", (x0, y0 + inset_h + 2), max(0.3, min(0.5, w / 1600)))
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


def _label(canvas: np.ndarray, text: str, xy_top_left: tuple[int, int], font_scale: float) -> tuple[int, int]:
    """Write ``text`` with its top left at xy on a darkened box (readable on any image);
    returns the box's (width, height) px."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (tw, th), base = cv2.getTextSize(text, font, font_scale, 1)
    x, y = xy_top_left
    x = max(0, min(x, canvas.shape[1] - tw - 4))
    roi = canvas[max(0, y):min(canvas.shape[0], y + th + base + 4), x:min(canvas.shape[1], x + tw + 4)]
    roi[...] = (roi * 0.35).astype(np.uint8)
    cv2.putText(canvas, text, (x + 2, y + th + 2), font, font_scale, LABEL_BGR, 1, cv2.LINE_AA)
    return tw + 4, th + base + 4


def thermal_limits(r: SessionReader, frame_of_tick: np.ndarray, n_frames: int) -> tuple[float, float]:
    """Colour limits (lo, hi) in deg C of the thermal panel, fixed for the whole movie: the
    0.5th and 99.9th percentiles of THERMAL_LIMIT_SAMPLES frames spread over the ticks."""
    used = frame_of_tick[(frame_of_tick >= 0) & (frame_of_tick < n_frames)]
    if used.size == 0:
        return 0.0, 1.0
    pick = np.unique(used[np.linspace(0, used.size - 1, min(THERMAL_LIMIT_SAMPLES, used.size)).astype(int)])
    values = np.concatenate([np.asarray(r.frame("thermal", int(i)).image, dtype=np.float32).ravel() for i in pick])
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0.0, 1.0
    lo, hi = (float(v) for v in np.percentile(values, [0.5, 99.9]))
    return (lo, hi) if hi > lo else (lo - 0.5, lo + 0.5)


def draw_thermal(image: np.ndarray, panel_wh: tuple[int, int], limits_c: tuple[float, float],
                 frozen: bool, unit: str = "C") -> np.ndarray:
    """The (h, w, 3) BGR thermal panel: the (H, W) thermal frame (deg C, or the stream's
    ``unit``) scaled to panel_wh, coloured with inferno between limits_c, with a colour bar
    and its limits, and "FFC" when the camera's flat-field correction froze the frame."""
    w, h = panel_wh
    lo, hi = limits_c
    t = np.nan_to_num(np.asarray(image, dtype=np.float32), nan=lo)
    grey = np.clip((t - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
    grey = cv2.resize(grey, (w, h), interpolation=cv2.INTER_AREA if w < image.shape[1] else cv2.INTER_NEAREST)
    panel = cv2.applyColorMap(grey, cv2.COLORMAP_INFERNO)
    fs = max(0.3, min(0.5, w / 900))
    _bw, bh = _label(panel, f"thermal {lo:.0f} - {hi:.0f} {unit}", (2, 2), fs)
    bar_w, bar_h = max(16, w // 4), max(3, h // 60)
    ramp = np.linspace(0, 255, bar_w).astype(np.uint8)[None, :].repeat(bar_h, axis=0)
    y0 = 2 + bh + 2
    if y0 + bar_h < h and bar_w + 4 < w:
        panel[y0:y0 + bar_h, 4:4 + bar_w] = cv2.applyColorMap(ramp, cv2.COLORMAP_INFERNO)
    if frozen:
        _label(panel, "FFC: frame frozen", (2, h - bh - 4), fs)
    return panel


def _tick_text(data: SessionData, k: int, stride: int, narrow: bool) -> list[str]:
    t = float(data.t_s[k])
    a = float(data["alpha_per_L"][k]) if data.has("alpha_per_L") else math.nan
    h = float(data["centre_height_L"][k]) if data.has("centre_height_L") else math.nan
    hs = f"{h:+.4f} L" if math.isfinite(h) else "n/a"
    speed = f" x{stride}" if stride > 1 else ""
    w = ""
    if data.has("weights") and data["weights"].ndim == 2 and data["weights"].shape[1] > 1:
        w = " w " + "/".join(f"{x:.2f}" for x in data["weights"][k])  # the profile weights (a morph)
    first = f"t {t:.1f} s{speed}  alpha {a:+.3f}/L{w}  h {hs}"
    lines = [f"t {t:.1f} s{speed}", f"alpha {a:+.3f}/L{w} h {hs}"] if narrow else [first]
    bits = int(data["safety_bits"][k]) if data.has("safety_bits") else 0
    if bits:
        lines.append("DARK: " + ",".join(reasons_from_bits(bits)))
    return lines


class H264Writer:
    """An H.264 MP4 written through PyAV: ``write(bgr_frame)`` each frame, then ``close()``.

    Frames are (h, w, 3) uint8 BGR of size_wh; they are encoded by libx264 as yuv420p at
    ``fps`` (a constant rate, one frame per tick shown) with the index first (faststart).
    """

    def __init__(self, path: Path, fps: float, size_wh: tuple[int, int]):
        import av

        if size_wh[0] % 2 or size_wh[1] % 2:
            raise ValueError(f"{path}: yuv420p needs even frame sizes, got {size_wh}")
        self.path = path
        self._av = av
        self._c = av.open(str(path), mode="w", container_options={"movflags": "+faststart"})
        try:
            self._s = self._c.add_stream(CODEC, rate=Fraction(fps).limit_denominator(1000))
            self._s.width, self._s.height = size_wh
            self._s.pix_fmt = PIX_FMT
            self._s.options = dict(X264_OPTIONS)
        except BaseException:
            self._c.close()
            raise
        self.n = 0

    def write(self, frame_bgr: np.ndarray) -> None:
        vf = self._av.VideoFrame.from_ndarray(np.ascontiguousarray(frame_bgr), format="bgr24")
        for packet in self._s.encode(vf):
            self._c.mux(packet)
        self.n += 1

    def close(self) -> None:
        try:
            for packet in self._s.encode():  # flush the encoder's delayed frames
                self._c.mux(packet)
        finally:
            self._c.close()


def open_mp4_writer(path: Path, fps: float, size_wh: tuple[int, int]) -> tuple[H264Writer | None, str]:
    """(an :class:`H264Writer`, "") or (None, why not: PyAV missing or without libx264)."""
    try:
        import av
    except ImportError:
        return None, "PyAV (the 'report' extra: pip install '.[report]') is not installed"
    try:
        av.codec.Codec(CODEC, "w")
    except Exception:  # noqa: BLE001 - PyAV raises its own UnknownCodecError
        return None, f"this PyAV build has no {CODEC} (H.264) encoder"
    return H264Writer(path, fps, size_wh), ""


def count_video_frames(path: Path) -> int:
    """Frames a video file holds, counted by decoding it with PyAV (0 if it does not open)."""
    try:
        import av

        with av.open(str(path)) as c:
            return sum(1 for _ in c.decode(video=0))
    except Exception:  # noqa: BLE001 - missing, damaged or not a video
        return 0


def _frames(data: SessionData, r: SessionReader, ticks: np.ndarray, stride: int, lay: Layout,
            thermal_limits_c: tuple[float, float] | None):
    """Yield the movie frame of each tick in ``ticks`` (BGR, lay.size_wh): the visible panel
    with its overlay and, with thermal_limits_c, the thermal panel beside it."""
    fot = r.frame_of_tick("visible")[:data.n_ticks]
    mask_fot = r.frame_of_tick("mask")[:data.n_ticks] if "mask" in r.streams else None
    n_mask = data.intact_frames.get("mask", 0)
    th_fot = r.frame_of_tick("thermal")[:data.n_ticks] if thermal_limits_c is not None else None
    n_th = data.intact_frames.get("thermal", 0)
    frozen_all = D.ffc_ticks(data) if th_fot is not None else None
    unit = {"degC": "C", "": "C"}.get(data.streams["thermal"].unit, data.streams["thermal"].unit) \
        if th_fot is not None else ""
    n_st = data.n_stations
    xy_all = data["track_xy_px"] if data.has("track_xy_px") else None
    valid_all = data["track_valid"] if data.has("track_valid") else None
    lit_all = data["lit"] if data.has("lit") else None
    width_all = data["track_width_px"] if data.has("track_width_px") else None
    narrow = lay.visible_wh[0] < 480
    w, h = lay.size_wh
    last_vis, last_img = -1, None
    last_th, last_panel = (-1, False), None
    for k in ticks:
        vi = int(fot[k])
        if vi != last_vis:  # a repeated (deduplicated) frame is decoded once
            last_img, last_vis = r.frame("visible", vi).image, vi
        mask = None
        if mask_fot is not None and 0 <= mask_fot[k] < n_mask:
            mask = r.frame("mask", int(mask_fot[k])).image
        vis = draw_overlay(
            last_img,
            xy_px=xy_all[k] if xy_all is not None else np.zeros((0, 2)),
            valid=valid_all[k] if valid_all is not None else np.ones(n_st, bool),
            lit=lit_all[k] if lit_all is not None else np.zeros(n_st, bool),
            width_px=float(width_all[k]) if width_all is not None else math.nan,
            scale=lay.scale, size_wh=lay.visible_wh, mask=mask, text=_tick_text(data, int(k), stride, narrow))
        if th_fot is None and lay.size_wh == lay.visible_wh:
            yield vis
            continue
        frame = np.zeros((h, w, 3), np.uint8)
        frame[:vis.shape[0], :vis.shape[1]] = vis
        if th_fot is not None and 0 <= th_fot[k] < n_th:
            key = (int(th_fot[k]), bool(frozen_all[k]) if frozen_all is not None else False)
            if key != last_th:
                last_panel = draw_thermal(r.frame("thermal", key[0]).image, lay.thermal_wh, thermal_limits_c, key[1],
                                          unit)
                last_th = key
            x0 = lay.visible_wh[0]
            frame[:last_panel.shape[0], x0:x0 + last_panel.shape[1]] = last_panel
        yield frame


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
    """Write the movie of the session's visible (and thermal) frames into out_dir (see the
    module docstring).

    max_frames: show at most this many ticks (every stride-th; None: all). max_width_px: scale
    wider frames down to this width. progress: called with 1 after each frame; on_start:
    called once with the number of frames to come. Returns None (nothing written) when the
    session recorded no visible frames.
    """
    out_dir = Path(out_dir)
    if "visible" not in data.streams or data.intact_frames.get("visible", 0) == 0 or data.n_ticks == 0:
        return None
    with SessionReader(data.path) as r:
        fot = r.frame_of_tick("visible")[:data.n_ticks]
        ticks, stride = movie_ticks(data, fot, max_frames)
        if ticks.size == 0:
            return None
        if on_start is not None:
            on_start(int(ticks.size))
        limits = None
        th = data.streams.get("thermal")
        if th is not None and th.mode == "tick" and data.intact_frames.get("thermal", 0) > 0 and len(th.shape) == 2:
            limits = thermal_limits(r, r.frame_of_tick("thermal")[:data.n_ticks], data.intact_frames["thermal"])
        lay = movie_layout(tuple(data.streams["visible"].shape[:2]), max_width_px,
                           tuple(th.shape[:2]) if limits is not None else None)
        period = float(np.median(np.diff(data.t_s))) if data.n_ticks > 1 else 0.111
        fps = round(1.0 / period, 3) if period > 0 else 9.0
        mp4, seq_dir = out_dir / MOVIE_NAME, out_dir / SEQUENCE_DIR
        writer, why = open_mp4_writer(mp4, fps, lay.size_wh)
        warning, kind, path = "", "mp4", mp4
        if writer is None:
            warning = f"no H.264 encoder ({why}): wrote the movie as PNG frames in {seq_dir}"
            _write_sequence(_frames(data, r, ticks, stride, lay, limits), seq_dir, progress)
            kind, path = "png-sequence", seq_dir
        else:
            try:
                for frame in _frames(data, r, ticks, stride, lay, limits):
                    writer.write(frame)
                    if progress is not None:
                        progress(1)
            finally:
                writer.close()
            got = count_video_frames(mp4)
            if got != ticks.size:
                warning = f"{mp4} holds {got} frames but {ticks.size} were written"
    write_csv(out_dir / "movie.csv", [("frame", np.arange(ticks.size)), ("tick", ticks),
                                      ("t_s", data.t_s[ticks]), ("visible_frame", fot[ticks])])
    return MovieResult(path, kind, int(ticks.size), lay.size_wh, fps, stride, ticks, warning, limits)
