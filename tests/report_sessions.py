"""Synthetic but physically plausible session files for the report tests and bench/report.py.

:func:`make_hysteresis_session` writes, through the loop's own :class:`labctl.session.SessionRecorder`,
the hysteresis loop of a flat-clamped arch at eps = 1.2 % under a centred top-hat of width
0.7: the programme (a real protocol, played by :class:`labctl.program.ProgramRunner` and
stored as the session's protocol snapshot) ramps alpha up until the arch snaps down at
alpha = +2.36/L (PHYSICS.md, shallow theory), holds, ramps down until it snaps back up at
-2.36/L, holds. Centre height +-h0 with h0 = 2 sqrt(eps)/pi, softening towards the
threshold; a bang-bang heater per station (heating 10 K/s where lit, cooling with a 20 s time
constant, a sigmoid kbar(T) from -5.2/L cold to 0 hot); one tracking-loss episode and one
thermal FFC freeze (both turn the projector dark); two late ticks; frames (visible mono8 with
the arch drawn, thermal float32, projector masks drawn with labctl.mask.draw_mask through a
visible->projector homography).

:class:`Truth` returns what was written, for the tests to compare the report with.
"""

from __future__ import annotations

import math
import os
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from labctl.geometry import Homography
from labctl.loop import TickTiming
from labctl.mask import draw_mask
from labctl.program import ProgramRunner
from labctl.protocol import parse_protocol
from labctl.config import Section
from labctl.safety import REASONS
from labctl.session import SessionRecorder
from labctl.tick import STAGES, TickOutput
from labctl.track import Track
from labctl.frames import ThermalFrame, VisibleFrame

EPS = 0.012
H0_L = 2.0 * math.sqrt(EPS) / math.pi
ALPHA_C = 2.36
PERIOD_S = 0.111
#: the strip spans this fraction of the visible frame's width
STRIP_WIDTH_FRACTION = 0.8125
AMBIENT_C = 22.0

PROTOCOL_YAML = """\
protocol: synthetic-hysteresis
bc: clamped
eps: 0.012
profiles:
  - {{name: rect, width: 0.7}}
program:
  - {{hold: {hold0}}}
  - {{ramp_to: 3.5, rate: {rate}, until: snap-down}}
  - {{hold: {hold}}}
  - {{ramp_to: -3.5, rate: {rate}, until: snap-up}}
  - {{hold: {hold}}}
limits: {{max_temp_c: 85, max_on_time_s: 900}}
control: {{controller: bang-bang, hysteresis_k: 0.0, clamp_keepout_mm: 1.0}}
"""


def kbar_of_temp(temp_c: np.ndarray) -> np.ndarray:
    """Synthetic calibration: -5.2/L cold, 0 hot, sigmoid around 47 C (1/L)."""
    return -5.2 / (1.0 + np.exp((np.asarray(temp_c, float) - 47.0) / 5.0))


def temp_of_kbar(kbar: np.ndarray) -> np.ndarray:
    k = np.clip(np.asarray(kbar, float), -5.2 + 1e-9, -1e-9)
    return 47.0 + 5.0 * np.log(-5.2 / k - 1.0)


@dataclass
class Truth:
    """What a synthetic session holds. events: [(tick, direction, alpha)]; the arrays are per tick."""

    path: Path
    n_ticks: int
    n_stations: int
    shape: tuple[int, int]
    events: list[tuple[int, str, float]] = field(default_factory=list)
    t_s: np.ndarray | None = None
    alpha: np.ndarray | None = None
    h: np.ndarray | None = None
    temp_valid: np.ndarray | None = None
    kbar_valid: np.ndarray | None = None
    track_valid: np.ndarray | None = None
    lit: np.ndarray | None = None
    late: np.ndarray | None = None
    safety_bits: np.ndarray | None = None
    compute_ms: np.ndarray | None = None
    alpha_measured: np.ndarray | None = None
    hold_err_sq_sum: float = 0.0
    hold_count: int = 0


def make_hysteresis_session(path: str | Path, *, n_stations: int = 41, n_modes: int = 4,
                            shape: tuple[int, int] = (120, 160), projector_shape: tuple[int, int] = (90, 160),
                            rate_per_L_per_s: float = 1.0, hold_s: float = 2.0, frames: bool = True,
                            seed: int = 0, kill_after_ticks: int | None = None,
                            status: str = "completed", protocol_snapshot: bool = True) -> Truth:
    """Write a synthetic hysteresis session to ``path`` (see the module docstring).

    rate_per_L_per_s: ramp rate of alpha (1.0 gives ~110 ticks, 0.0125 ~5000).
    kill_after_ticks: SIGKILL this process right after appending that many ticks (use in a
        subprocess: it never returns); the file is left as a crash leaves it.
    status: the exit status to close with. protocol_snapshot: store the protocol as the
        session's "protocol" snapshot.
    """
    rng = np.random.default_rng(seed)
    text = PROTOCOL_YAML.format(hold0=1.0, hold=hold_s, rate=rate_per_L_per_s)
    import yaml

    protocol = parse_protocol(Section(yaml.safe_load(text), "synthetic"))
    runner = ProgramRunner(protocol.program)
    s = np.linspace(-0.5, 0.5, n_stations)
    p = (np.abs(s) < 0.35).astype(float)
    allowed = np.abs(s) <= 0.5 - 1.0 / 40.0
    H, W = shape
    px_per_L = STRIP_WIDTH_FRACTION * W
    x0_px, y0_px = 0.09375 * W, 2.0 * H / 3.0
    line_px = max(3, round(3 * W / 160))
    to_proj = Homography.from_affine([[projector_shape[1] / W, 0.0, 0.0], [0.0, projector_shape[0] / H, 0.0]])
    rec = SessionRecorder(path, n_stations=n_stations, n_modes=n_modes, n_profiles=1, visible_shape=shape,
                          visible_dtype=np.uint8, thermal_shape=shape, projector_shape=projector_shape,
                          frames=frames, snapshots={"protocol": text.encode()} if protocol_snapshot else None,
                          metadata={"rig": "synthetic", "seed": seed, "strip_length_mm": 40.0}, overwrite=True)
    truth = Truth(Path(path), 0, n_stations, shape)
    cols = {k: [] for k in ("t", "alpha", "h", "tv", "kv", "trv", "lit", "late", "bits", "comp", "am")}
    temp = np.full(n_stations, AMBIENT_C)
    state = 1
    vis_counter, th_counter = 0, 0
    k = 0
    kbar_cold = float(kbar_of_temp(AMBIENT_C))
    lost = range(-1, -1)
    frozen_ticks = range(15, 18)
    late_ticks = {12, 40}
    mask = np.zeros(projector_shape, np.uint8)
    prev_alpha = protocol.program.initial.alpha_per_L
    while not runner.finished:
        t = k * PERIOD_S
        seg_index = runner.segment_index
        # the programme as the previous tick left it decides whether this tick sees a snap
        a_now = prev_alpha
        events, names = 0, ()
        if state == 1 and a_now >= ALPHA_C:
            state, events, names = -1, 1, ("snap-down",)
            lost = range(k + 6, k + 11)
        elif state == -1 and a_now <= -ALPHA_C:
            state, events, names = 1, 2, ("snap-up",)
        prog = runner.state(t, names)
        alpha = prog.alpha_per_L
        prev_alpha = alpha
        if events:
            truth.events.append((k, "down" if events == 1 else "up", alpha))
        found = k not in lost
        soft = 1.0 - 0.3 * max(0.0, alpha * state) / ALPHA_C  # the stimulation opposing the state flattens it
        h = state * H0_L * soft + rng.normal(0, 2e-4) if found else math.nan
        w_shape = (h if found else 0.0) * 0.5 * (1.0 + np.cos(2 * np.pi * s))
        xy = np.stack([x0_px + (s + 0.5) * (1 - EPS) * px_per_L, y0_px - w_shape * px_per_L], axis=1)
        track_valid = np.full(n_stations, found)
        temp_valid = track_valid & (np.abs(s) < 0.5 - 0.04)
        frozen = k in frozen_ticks
        # target: heat the centre for alpha > 0, the edges for alpha < 0 (the complement)
        q = p if alpha >= 0 else 1.0 - p
        target_kbar = kbar_cold + abs(alpha) * q
        target_temp = temp_of_kbar(target_kbar)
        reachable = target_kbar < -1e-3
        measured = temp + rng.normal(0, 0.05, n_stations)
        on = (measured < target_temp) & allowed & track_valid & temp_valid
        bits = 0
        if not found:
            bits |= REASONS["tracking-lost"]
        if frozen:
            bits |= REASONS["thermal-stale"]
        dark = bits != 0
        lit = on & (not dark)
        temp = temp + PERIOD_S * (10.0 * lit - (temp - AMBIENT_C) / 20.0)
        kbar = kbar_of_temp(measured)
        a = np.zeros(n_modes)
        a[0] = math.sqrt(EPS) * (h / H0_L if found else math.nan)
        a[1:] = rng.normal(0, 1e-3, n_modes - 1)
        if events:
            a[1] = 0.05 * state
        stage = {st: float(rng.lognormal(math.log(m), 0.2)) for st, m in
                 zip(STAGES, (2.0, 0.5, 1.0, 0.1, 0.3, 0.4))}
        if k in late_ticks:
            stage["track"] = 150.0
        ok_meas = temp_valid & allowed
        qc = q[ok_meas] - q[ok_meas].mean() if ok_meas.sum() >= 3 else np.zeros(0)
        alpha_measured = float(np.dot(qc, kbar[ok_meas] - kbar[ok_meas].mean()) / np.dot(qc, qc)) \
            if qc.size and np.dot(qc, qc) > 0 else math.nan
        draw_mask(lit, xy, 0.5 * line_px + 1.0, to_proj.apply, mask) if found else mask.fill(0)
        track = Track(s, xy, np.zeros(n_stations), track_valid, float(line_px), 0.95 if found else 0.0, found)
        out = TickOutput(
            t_s=t, alpha_per_L=alpha, alpha_measured_per_L=alpha_measured, weights=np.asarray(prog.weights),
            segment=seg_index, segment_kind="",
            events=np.uint8(events), track=track, centre_height_L=h, shape_state=state if found else 0,
            mode_amplitudes=a, curvature_per_L=np.zeros(n_stations), temp_c=measured, temp_valid=temp_valid,
            thermal_fresh=not frozen, registration_drift_px=0.1, kbar_per_L=kbar, kbar_valid=temp_valid,
            target_kbar_per_L=target_kbar, target_temp_c=target_temp, reachable=reachable, on=on, lit=lit,
            safety_bits=np.uint16(bits), dark=dark, abort=False, stage_ms=stage, mask=mask)
        comp = sum(stage.values())
        vis_counter += 3
        if not frozen:
            th_counter += 1
        t_vis = t - rng.uniform(0.010, 0.040)
        t_th = t - rng.uniform(0.0, PERIOD_S)
        timing = TickTiming(t, 1000.0 + t, float(rng.uniform(5, 40)), comp, float(rng.uniform(0.5, 1.5)),
                            k in late_ticks)
        img = np.full(shape, 40, np.uint8)
        img = cv2.add(img, rng.integers(0, 6, shape, dtype=np.uint8))
        if found:
            cv2.polylines(img, [np.round(xy).astype(np.int32)], False, 210, line_px)
        therm = np.full(shape, AMBIENT_C, np.float32)
        for j in range(n_stations):
            cv2.circle(therm, (int(round(xy[j, 0])), int(round(xy[j, 1]))), line_px // 2 + 1, float(temp[j]), -1)
        rec.tick(k, out, timing, VisibleFrame(img, t_vis, vis_counter),
                 ThermalFrame(therm, t_th, th_counter, frozen=frozen))
        seg_kind_hold = protocol.program.segments[min(seg_index, len(protocol.program.segments) - 1)].kind == "hold"
        if seg_kind_hold:
            ok = temp_valid & track_valid & reachable & allowed
            err = kbar[ok].astype(np.float32).astype(float) - target_kbar[ok].astype(np.float32).astype(float)
            truth.hold_err_sq_sum += float(np.sum(err * err))
            truth.hold_count += int(err.size)
        for key, v in zip(cols, (t, alpha, h, temp_valid, temp_valid, track_valid, lit, k in late_ticks, bits, comp,
                                 alpha_measured)):
            cols[key].append(v)
        k += 1
        if kill_after_ticks is not None and k >= kill_after_ticks:
            # a crash of a run whose writer kept up (the loop waits only 50 ms for a commit, so on
            # a loaded machine the writer may be further behind; tests/test_recording_crash.py
            # holds the writer's own guarantee): what is tested here is reading the intact ticks
            deadline = time.monotonic() + 60.0
            while rec.writer.stats()["ticks_committed"] < k - 1 and time.monotonic() < deadline:
                time.sleep(0.005)
            os.kill(os.getpid(), signal.SIGKILL)
    rec.close(status, "programme finished" if status == "completed" else "synthetic abort")
    truth.n_ticks = k
    truth.t_s, truth.alpha, truth.h = (np.array(cols[c], float) for c in ("t", "alpha", "h"))
    truth.temp_valid, truth.kbar_valid, truth.track_valid, truth.lit = (
        np.array(cols[c]) for c in ("tv", "kv", "trv", "lit"))
    truth.late = np.array(cols["late"])
    truth.safety_bits = np.array(cols["bits"])
    truth.compute_ms = np.array(cols["comp"])
    truth.alpha_measured = np.array(cols["am"], float)
    return truth
