"""What the live page shows of one tick, as plain JSON-ready data.

:class:`TickView` is built from a :class:`~labctl.tick.TickOutput` (live) or from a
session's recorded fields (replayed view), so the page cannot tell them apart. Arrays are
per station (n,); frames are downscaled copies (the page needs no more).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from labctl.safety import reasons_from_bits
from labctl.tick import event_names

#: visible frames are shown at 1 / FRAME_STRIDE of their size (480 x 270 for 1080p)
FRAME_STRIDE = 4

STATE_NAMES = {1: "up", -1: "down", 0: "undecided"}


@dataclass
class TickView:
    """One tick as the page shows it.

    tick: row index. t_s: loop time, s. alpha_per_L, alpha_measured_per_L: programme and
    realised amplitude, 1/L. centre_height_L: L. state: +1 / -1 / 0. stations: name -> (n,)
    array (temp_c, temp_valid, kbar_per_L, kbar_valid, target_kbar_per_L, target_temp_c, lit,
    track_xy_px, track_valid). visible: (h, w) uint8 downscaled frame (or None), its stride;
    thermal: (H, W) float32 C (or None).
    """

    tick: int
    t_s: float
    alpha_per_L: float
    alpha_measured_per_L: float
    centre_height_L: float
    state: int
    segment: int
    segment_kind: str
    events: int
    safety_bits: int
    dark: bool
    compute_ms: float
    late: bool
    stations: dict[str, np.ndarray]
    visible: np.ndarray | None = None
    thermal: np.ndarray | None = None
    frame_stride: int = FRAME_STRIDE
    extra: dict = field(default_factory=dict)

    def scalars_json(self) -> dict:
        """The tick's scalar figures as JSON-ready data (what /api/status needs; cheap)."""
        return {
            "tick": self.tick, "t_s": _num(self.t_s), "alpha_per_L": _num(self.alpha_per_L),
            "alpha_measured_per_L": _num(self.alpha_measured_per_L), "centre_height_L": _num(self.centre_height_L),
            "state": STATE_NAMES.get(int(self.state), "undecided"), "segment": self.segment,
            "segment_kind": self.segment_kind, "events": list(event_names(self.events)),
            "safety": {"dark": bool(self.dark), "reasons": list(reasons_from_bits(self.safety_bits))},
            "compute_ms": _num(self.compute_ms), "late": bool(self.late),
        }

    def as_json(self, thermal_xy_px: np.ndarray | None = None) -> dict:
        """The tick as JSON-ready data (NaN -> None); thermal_xy_px: (n, 2) the stations in
        thermal pixels, if known."""
        st = {k: _list(v) for k, v in self.stations.items()}
        st["track_xy_px"] = _list(self.stations["track_xy_px"] / self.frame_stride)
        if thermal_xy_px is not None:
            st["thermal_xy_px"] = _list(thermal_xy_px)
        return {
            **self.scalars_json(), "stations": st,
            "frames": {"visible": self.visible is not None, "thermal": self.thermal is not None,
                       "visible_stride": self.frame_stride},
            **self.extra,
        }


def from_output(k: int, out, timing, visible, thermal, with_frames: bool) -> TickView:
    """A TickView of the loop's tick k (copies: the loop reuses its buffers)."""
    stations = {
        "temp_c": np.array(out.temp_c, dtype=np.float32), "temp_valid": np.array(out.temp_valid, dtype=bool),
        "kbar_per_L": np.array(out.kbar_per_L, dtype=np.float32), "kbar_valid": np.array(out.kbar_valid, dtype=bool),
        "target_kbar_per_L": np.array(out.target_kbar_per_L, dtype=np.float32),
        "target_temp_c": np.array(out.target_temp_c, dtype=np.float32), "lit": np.array(out.lit, dtype=bool),
        "track_xy_px": np.array(out.track.xy_px, dtype=np.float32),
        "track_valid": np.array(out.track.valid, dtype=bool),
    }
    vis = th = None
    if with_frames:
        if visible is not None and getattr(visible, "image", None) is not None and np.size(visible.image):
            vis = np.ascontiguousarray(np.asarray(visible.image)[::FRAME_STRIDE, ::FRAME_STRIDE])
            if vis.dtype != np.uint8:
                vis = (vis >> 8).astype(np.uint8)
        if thermal is not None and getattr(thermal, "temp_c", None) is not None and np.size(thermal.temp_c):
            th = np.array(thermal.temp_c, dtype=np.float32)
    return TickView(k, out.t_s, out.alpha_per_L, out.alpha_measured_per_L, out.centre_height_L, out.shape_state,
                    out.segment, out.segment_kind, out.events, out.safety_bits, out.dark, out.compute_ms,
                    bool(getattr(timing, "late", False)), stations, vis, th)


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _list(a: np.ndarray) -> list:
    """An array as nested lists, floats rounded to 5 decimals, NaN / inf as None (JSON null)."""
    a = np.asarray(a)
    if a.dtype == bool:
        return a.tolist()
    a = a.astype(np.float64)
    finite = np.isfinite(a)
    if finite.all():
        return np.round(a, 5).tolist()
    obj = np.round(np.where(finite, a, 0.0), 5).astype(object)
    obj[~finite] = None
    return obj.tolist()
