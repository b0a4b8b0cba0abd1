"""Loop-back latency: flash a patch and time until the visible camera sees it.

What the loop needs to know is how old the shape it acts on is by the time its mask is
lit; the loop-back measures the whole chain once: ``show()`` -> the DMD flips (vblank) ->
the first visible exposure that sees it ends -> the frame reaches the host.

1. A reference: the mean image with the projector dark and with the patch on; the patch's
   region in the image is where the difference exceeds half its robust maximum (no
   calibration needed).
2. Each flash: dark for a random time (``gap_s``, seeded: the phase against the camera's
   frames and the projector's vblanks is random), then ``show(patch)`` at t_cmd; the
   camera is polled and the first new frame whose mean over the region has risen by at
   least half the reference step is the one that saw it. Its latency is its arrival time on
   the host (``t_host_s``; the clock's time at the poll when the device gives none) minus
   t_cmd. The projector's flip time gives the display part (flip - t_cmd) and the camera
   part (arrival - flip).

What the camera's timestamp is: ``t_device_s`` is the driver's buffer timestamp. On a UVC
camera (uvcvideo without its ``hwtimestamps`` option) that is the host's CLOCK_MONOTONIC when
the frame's first USB packet arrived, not the start (or end) of exposure; a PureThermal
thermal camera buffers a whole sensor frame before sending, so its stamp lags exposure by at
least one sensor frame. So the latency is never computed from that stamp as if it were the
exposure; the stamp only splits the camera part into flip -> stamp (exposure, readout,
the camera's own buffering, up to the first packet: ``stamp_s``) and stamp -> arrival (the
rest of the transfer, the driver's queue, the reader: ``transfer_s``). Both are NaN where
the stamp is not on the bench clock (a stamp before the command, or none).

The distribution (median, 5th/95th percentiles, mean, max, every sample) goes to
``latency.yaml`` (header kind "latency"; ``median_s`` is what
:func:`labctl.calibration_files.load_calibration_set` reads). The file is refused when more
than ``max_missed_fraction`` of the flashes were never seen, or when the largest latency
exceeds ``max_latency_s`` (something in the chain is queueing frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from calibration import Bench, Progress, mean_image, quiet
from labctl.calibration_files import CalibrationRejected, Header, check_header, now_iso, write_text_atomic
from calibration.patterns import rect_image

__all__ = ["LatencySettings", "LatencyResult", "LATENCY_LIMITS", "measure_latency"]

LATENCY_LIMITS = {"missed_fraction": 0.1, "max_s": 0.5}


@dataclass(frozen=True)
class LatencySettings:
    """How the latency procedure runs.

    flashes: number of flashes. patch_px: (u0, v0, u1, v1) projector rectangle (default: a
    240 x 240 px patch near the image centre). level: its code. gap_s: (min, max) dark time
    before each flash (uniform, seeded). timeout_s: how long to wait for a flash to be seen.
    poll_s: how often the camera is asked for a new frame. reference_frames: frames
    averaged for the reference images. seed: the gaps' generator.
    """

    flashes: int = 30
    patch_px: tuple[int, int, int, int] = (840, 420, 1080, 660)
    level: int = 255
    gap_s: tuple[float, float] = (0.15, 0.35)
    timeout_s: float = 1.0
    poll_s: float = 0.001
    reference_frames: int = 2
    seed: int = 0


@dataclass(frozen=True)
class LatencyResult:
    """The measured distribution.

    samples_s: (n,) loop-back latency of each seen flash, s. display_s: (n,) show -> flip.
    camera_s: (n,) flip -> frame on the host. commanded_s: (n,) clock time of each show().
    frame_stamp_s: (n,) the driver's timestamp of the frame that saw each flash (UVC: its
    first USB packet's arrival, not its exposure). stamp_s: (n,) flip -> that stamp.
    transfer_s: (n,) stamp -> arrival on the host. missed: flashes never seen.
    header: the file's header.
    """

    samples_s: np.ndarray
    display_s: np.ndarray
    camera_s: np.ndarray
    commanded_s: np.ndarray
    frame_stamp_s: np.ndarray
    stamp_s: np.ndarray
    transfer_s: np.ndarray
    missed: int
    header: Header
    stats: dict = field(default_factory=dict)

    @property
    def median_s(self) -> float:
        return float(self.stats["median_s"])

    def check(self) -> None:
        check_header(self.header, "latency calibration")

    def save(self, folder: str | Path) -> Path:
        """Check, then write ``folder/latency.yaml``; a refused measurement writes nothing."""
        import yaml

        self.check()
        path = Path(folder) / "latency.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        out = self.header.to_dict()
        out.update({k: float(v) for k, v in self.stats.items()})
        out["samples_s"] = [float(v) for v in self.samples_s]
        return write_text_atomic(path, yaml.safe_dump(out, sort_keys=False))


def _stats(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {k: math.nan for k in ("median_s", "p05_s", "p95_s", "mean_s", "std_s", "min_s", "max_s")}
    return {"median_s": float(np.median(x)), "p05_s": float(np.percentile(x, 5)),
            "p95_s": float(np.percentile(x, 95)), "mean_s": float(np.mean(x)), "std_s": float(np.std(x)),
            "min_s": float(np.min(x)), "max_s": float(np.max(x))}


def _mean_after(bench: Bench, n: int, t_on_s: float) -> np.ndarray:
    """(H, W) float32 mean of ``n`` visible frames wholly exposed after ``t_on_s``.

    A frame stamped at or after ``t_on_s`` may still have been exposing before it (a UVC
    stamp is its first USB packet's arrival, after exposure and readout), so the first such
    frame is dropped: the next one's exposure starts a period later, after ``t_on_s``
    whenever exposure plus readout fit in one frame period."""
    return mean_image([f.image for f in bench.visible_frames(n + 1, t_on_s)[1:]])


def measure_latency(bench: Bench, *, settings: LatencySettings = LatencySettings(), limits: dict | None = None,
                    progress: Progress = quiet) -> LatencyResult:
    """Measure the loop-back latency distribution (module docstring)."""
    limits = dict(LATENCY_LIMITS if limits is None else limits)
    s = settings
    w, h = bench.projector.size_px
    patch = rect_image(*s.patch_px, level=s.level, size_px=(w, h))
    progress("latency: reference images")
    dark = _mean_after(bench, s.reference_frames, bench.blank())
    lit = _mean_after(bench, s.reference_frames, bench.show(patch))
    diff = lit - dark
    top = float(np.percentile(diff, 99.9))
    region = diff > 0.5 * top
    if not top > 0 or region.sum() < 20:
        raise CalibrationRejected(None, "latency", top, "the camera does not see the projector's patch")
    base = float(dark[region].mean())
    step = float(lit[region].mean()) - base
    rng = np.random.default_rng(s.seed)
    clock = bench.clock
    samples, display, camera, commanded, stamps, to_stamp, transfer = [], [], [], [], [], [], []
    missed = 0
    for k in range(s.flashes):
        t_dark = bench.blank()
        clock.sleep_until(max(clock.now_s(), t_dark) + float(rng.uniform(*s.gap_s)))
        last = bench.visible.latest(bench.timeout_s).counter
        t_cmd = clock.now_s()
        shown = bench.projector.show(patch, bench.timeout_s)
        seen = None
        while clock.now_s() - t_cmd < s.timeout_s:
            f = bench.visible.latest(bench.timeout_s)
            if f.counter != last:
                last = f.counter
                if float(f.image[region].mean()) - base >= 0.5 * step:
                    seen = f
                    break
            clock.sleep_until(clock.now_s() + s.poll_s)
        if seen is None:
            missed += 1
            continue
        t_arrive = seen.t_host_s if math.isfinite(seen.t_host_s) else clock.now_s()
        samples.append(t_arrive - t_cmd)
        flip = shown.t_flip_s
        display.append(flip - t_cmd if math.isfinite(flip) else math.nan)
        camera.append(t_arrive - flip if math.isfinite(flip) else math.nan)
        commanded.append(t_cmd)
        stamp = float(seen.t_device_s)
        stamps.append(stamp)
        on_clock = math.isfinite(stamp) and math.isfinite(flip) and t_cmd <= stamp <= t_arrive
        to_stamp.append(stamp - flip if on_clock else math.nan)
        transfer.append(t_arrive - stamp if on_clock else math.nan)
    bench.blank()
    x = np.asarray(samples)
    st = _stats(x)
    missed_fraction = missed / max(s.flashes, 1)
    if x.size == 0:
        raise CalibrationRejected(None, "latency", s.flashes, "no flash was seen by the visible camera")
    residuals = {"missed_fraction": missed_fraction, "max_s": st["max_s"]}
    disp = np.asarray(display)
    cam = np.asarray(camera)
    st_arr, tr_arr = np.asarray(to_stamp), np.asarray(transfer)

    def nanmedian(a: np.ndarray) -> float:
        return float(np.nanmedian(a)) if np.isfinite(a).any() else math.nan

    summary = {"flashes": s.flashes, "seen": int(x.size), "missed": missed,
               "patch_px": list(s.patch_px), "level": s.level, "gap_s": list(s.gap_s),
               "display_median_s": nanmedian(disp), "camera_median_s": nanmedian(cam),
               "stamp_median_s": nanmedian(st_arr), "transfer_median_s": nanmedian(tr_arr),
               "definition": "show() call -> first visible frame that sees the patch reaches the host",
               "frame_timestamp": "the driver's buffer timestamp: on uvcvideo the host clock at the frame's first "
                                  "USB packet, not its exposure (stamp_median_s = flip -> stamp)"}
    header = Header("latency", "latency", now_iso(), bench.rig, residuals, limits, summary)
    progress(f"latency: {x.size} flashes, median {st['median_s'] * 1e3:.1f} ms, 5-95% "
             f"{st['p05_s'] * 1e3:.1f}-{st['p95_s'] * 1e3:.1f} ms, {missed} missed")
    return LatencyResult(x, disp, cam, np.asarray(commanded), np.asarray(stamps), st_arr, tr_arr, missed, header, st)
