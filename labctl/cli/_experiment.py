"""What ``labctl sim``, ``labctl run`` and ``labctl replay`` share: a protocol's profiles at
the stations, the theory's predictions for it, and the dry-run report.

This is the composition root's side of the dependency rule: only the CLI may import ``sim``.
The predictions import only the arch theory (:mod:`sim.shallow`, :mod:`sim.continuation`),
never the simulated rig.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from labctl.profiles import cell_averages, from_samples, resolve
from labctl.protocol import Protocol, describe
from labctl.targets import find_unreachable

log = logging.getLogger(__name__)


def profiles_at(protocol: Protocol, stations: np.ndarray) -> np.ndarray:
    """(k, n) every protocol profile at the stations s_j, as its mean over each station's cell."""
    return np.stack([cell_averages(resolve(p, protocol.bc, protocol.source), stations)
                     for p in protocol.profiles])


def realisable_thresholds(profile, bc: str, eps: float, keepout_L: float, n: int = 4001,
                          hold_mode0: bool = False) -> dict[str, Any]:
    """Thresholds of the stimulation the rig can actually apply, for each sign of alpha.

    Heating only raises kbar, and stations within ``keepout_L`` of a clamp are never lit: with
    alpha > 0 the heated pattern is q - min q, with alpha < 0 it is max q - q, each zero in the
    keep-out zones. On clamped ends the edge pattern of a top-hat loses exactly the curvature
    near the clamps that matters most for the way back (top-hat 0.7 at 1.2%: 2.36/L ideal,
    3.02/L with a 1 mm keep-out), so this, not the ideal profile, is what a run is compared
    with. ``hold_mode0`` (the protocol's control.hold_mode0, clamped ends): the controller adds
    g kappa0 to the lit part so that the pattern's mode-0 content is that of the pattern
    without the keep-out (:func:`_hold_mode0`). Returns {"positive": {...}, "negative":
    {...}} with alpha_per_L signed."""
    from sim.shallow import analyse

    s = np.linspace(-0.5, 0.5, n)
    q = cell_averages(profile, s)  # mirror-exact, unlike point values at a jump
    allowed = np.abs(s) <= 0.5 - keepout_L + 1e-12
    out: dict[str, Any] = {}
    for name, full, sign in (("positive", q - q.min(), 1.0), ("negative", q.max() - q, -1.0)):
        pattern = np.where(allowed, full, 0.0)
        if hold_mode0 and np.ptp(pattern) > 0.0:
            pattern = _hold_mode0(full, s, allowed, bc)
        if np.ptp(pattern) == 0.0:
            out[name] = None
            continue
        scale = float(np.ptp(pattern) / max(np.ptp(q), 1e-300))  # kbar contrast per unit alpha
        res = analyse(from_samples(s, pattern), bc, eps)
        th = res.threshold
        out[name] = None if th is None else {
            "alpha_per_L": sign * th.alpha / scale, "transition": th.transition.value,
            "opposes": res.extras.get("opposes")}
    return out


def _hold_mode0(full: np.ndarray, s: np.ndarray, allowed: np.ndarray, bc: str) -> np.ndarray:
    """(n,) what ``control.hold_mode0`` realises of the heating-only pattern ``full`` (n, >= 0,
    lit everywhere) on the grid s (n,) when only ``allowed`` (n bool) is lit: the controller's
    own correction (:func:`labctl.targets.realise_holding_mode0`, the lit part plus g kappa0
    with the mode-0 content of ``full``) through its model of the unlit ends
    (:func:`labctl.targets.end_zone_model`, at ambient: 0 here). Its fixed point is iterated
    to 1e-14 of the span (the controller's 4 iterations leave ~1e-7 there)."""
    from labctl.targets import end_zone_model, realise_holding_mode0
    from sim.modes import mode_table

    kappa0 = mode_table(bc, 1).kappa(s)[0]
    held = realise_holding_mode0(1.0, full, s, 0.0, math.inf, allowed, kappa0, iterations=30)
    return end_zone_model(held.kbar_per_L, allowed, 0.0)


#: PHYSICS.md: the shallow theory is good to a few percent up to eps ~ 5%; above, the nonlinear model
SHALLOW_EPS_LIMIT = 0.05


def predictions(protocol: Protocol, *, eps: float | None = None, bc: str | None = None,
                nonlinear: bool | None = None, keepout_L: float | None = None) -> list[dict[str, Any]]:
    """The theory's thresholds for each protocol profile on the arch that runs: ``eps`` and
    ``bc`` (None: the protocol's; pass the scene's or the rig's when they differ). The shallow
    theory always; the nonlinear one (:mod:`sim.continuation`) too when ``nonlinear`` (None:
    when eps > :data:`SHALLOW_EPS_LIMIT`, where the shallow one is no longer accurate). Each
    row says its ``eps``, ``bc`` and ``model`` (the one to compare a run with).

    The arch starts up; the stimulation +alpha p opposes it. For clamped ends the down state
    under -alpha p is the mirror image, so the way back up is at -alpha_c for the ideal
    profile; ``realisable`` gives both directions (shallow theory) for what the rig can apply
    (:func:`realisable_thresholds`, keep-out from the protocol's clamp_keepout_mm on a 40 mm
    strip unless ``keepout_L`` says otherwise)."""
    from sim.shallow import analyse

    eps = protocol.eps if eps is None else float(eps)
    bc = protocol.bc if bc is None else str(bc)
    if nonlinear is None:
        nonlinear = eps > SHALLOW_EPS_LIMIT
    if keepout_L is None:
        keepout_L = protocol.control.clamp_keepout_mm / 40.0
    out = []
    for spec in protocol.profiles:
        prof = resolve(spec, bc, protocol.source)
        row: dict[str, Any] = {"profile": spec.label, "eps": eps, "bc": bc,
                               "model": "nonlinear" if nonlinear else "shallow"}
        res = analyse(prof, bc, eps)
        th = res.threshold
        row["opposes"] = res.extras.get("opposes")
        row["shallow"] = None if th is None else {
            "alpha_per_L": th.alpha, "alpha_per_sqrt_eps": th.alpha_per_sqrt_eps, "f": th.f,
            "transition": th.transition.value}
        row["realisable"] = realisable_thresholds(prof, bc, eps, keepout_L,
                                                  hold_mode0=protocol.control.hold_mode0 and bc == "clamped")
        if nonlinear:
            from sim.continuation import analyse as nl_analyse

            nth = nl_analyse(prof, bc, eps).threshold
            row["nonlinear"] = None if nth is None else {
                "alpha_per_L": nth.alpha, "alpha_per_sqrt_eps": nth.alpha_per_sqrt_eps, "f": nth.f,
                "transition": nth.transition.value}
        out.append(row)
    return out


def reachability(protocol: Protocol, curve, ambient_c: float, stations: np.ndarray, profiles: np.ndarray,
                 samples_per_segment: int = 200) -> dict[str, Any]:
    """The material's reachable kbar range and where/when the programme leaves it."""
    kbar_cold = float(curve.kbar(ambient_c).value)
    t_hot = protocol.limits.max_temp_c - protocol.target.headroom_k
    kbar_hot = float(curve.kbar(t_hot).value)
    times = []
    for t0, t1, *_ in protocol.program.timeline():
        times.append(np.linspace(t0, t1, samples_per_segment) if t1 > t0 else np.array([t0]))
    t = np.concatenate(times) if times else np.zeros(1)
    alpha, weights = protocol.program.sample(t)
    bad = find_unreachable(t, alpha, weights, profiles, stations, kbar_cold, kbar_hot,
                           base=protocol.target.base, affine=protocol.target.affine)
    return {"ambient_c": ambient_c, "hottest_target_c": t_hot, "kbar_cold_per_L": kbar_cold,
            "kbar_hot_per_L": kbar_hot, "span_per_L": abs(kbar_hot - kbar_cold),
            "unreachable": [u.describe() for u in bad]}


#: the LCE's nematic-isotropic transition, C (PHYSICS.md section 1): kbar(T) falls to ~0 by here
LCE_TRANSITION_C = 65.0


def unreachable_targets(protocol: Protocol, curve, ambient_c: float, geometry) -> list[str]:
    """The programme's unreachable targets (:func:`reachability`, described) at ``ambient_c`` on
    the kbar(T) ``curve`` the run uses, at the pipeline's stations of ``geometry`` (empty: all
    reachable, or no curve to judge by)."""
    from labctl.perception import PerceptionConfig

    if curve is None:
        return []
    stations = geometry.stations(PerceptionConfig().n_stations)
    return reachability(protocol, curve, ambient_c, stations, profiles_at(protocol, stations))["unreachable"]


def refuse_unreachable(source, unreachable: list[str]) -> None:
    """Refuse a run whose programme asks for targets the material cannot reach
    (:func:`unreachable_targets`; nothing when the list is empty): UsageError naming the
    protocol file ``source``, the first such target and ``--allow-unreachable``."""
    from labctl.errors import UsageError

    if unreachable:
        raise UsageError(f"{source}: the programme asks for targets the material cannot reach "
                         f"({unreachable[0]}{'; ...' if len(unreachable) > 1 else ''}); see --dry-run, or run it "
                         "anyway with --allow-unreachable")


def _temp_c(temp_c: float, below_c: float | None = None) -> str:
    """A temperature as text, to 0.1 C (the thermal camera's accuracy is ~0.5 K): 75.0087 ->
    ``75``, 22.06 -> ``22.1``. below_c: a temperature above temp_c that the text must still
    read as above it (more decimals where 0.1 C would round up to it: 84.96 below 85 -> 84.96)."""
    for digits in (1, 2, 3, 4):
        text = f"{round(float(temp_c), digits):g}"
        if below_c is None or float(text) < below_c:
            return text
    return f"{float(temp_c):g}"


def _range_c(lo_c: float, hi_c: float, below_c: float | None = None) -> str:
    """A temperature range as text, ``lo-hi`` each to 0.1 C: 22.0072, 75.0087 -> ``22-75``
    (below_c: as in :func:`_temp_c`, for hi)."""
    return f"{_temp_c(lo_c)}-{_temp_c(hi_c, below_c)}"


def limit_warnings(protocol: Protocol, curve) -> list[str]:
    """What the material says against the protocol's max_temp_c, as warnings (empty: nothing).
    ``curve``: the strip's kbar(T) curve (None: unknown, one warning saying so). A limit above
    the curve's calibrated range lets the strip heat where the loop knows no kbar(T)."""
    t_max = protocol.limits.max_temp_c
    if curve is None:
        return [f"limits.max_temp_c {t_max:g} C: no kbar(T) curve to check it against"]
    lo, hi = curve.temp_range_c
    if t_max <= hi:
        return []
    return [f"limits.max_temp_c {t_max:g} C is above the kbar(T) curve's calibrated range ({_range_c(lo, hi, t_max)} C): "
            f"the loop knows no kbar(T) above {_temp_c(hi, t_max)} C; calibrate up to the cut-off (labctl calibrate kbar "
            f"--kbar-t-max) or lower max_temp_c (the LCE's nematic-isotropic transition is ~{LCE_TRANSITION_C:g} C: "
            f"kbar is ~0 above it)"]


#: the dry run's one line when it has no kbar(T) curve (no calibration set)
NO_CURVE_LINE = ("material: no kbar(T) curve (no calibration set accepted): the targets' temperatures, max_temp_c against "
                 "the material and the programme's reachability cannot be checked")


def limits_lines(protocol: Protocol, curve) -> list[str]:
    """The safety limits and what the material allows (the kbar(T) curve's range, the LCE's
    transition, :func:`limit_warnings`), as lines. With no curve (None) one line says what
    cannot be checked: the targets' temperatures come from the curve, so none is stated."""
    lim = protocol.limits
    run = f"{lim.max_run_s:g} s" if lim.max_run_s is not None else "none (the programme's end stops the run)"
    hottest = "" if curve is None else f"; hottest target {lim.max_temp_c - protocol.target.headroom_k:g} C"
    lines = [f"safety limits: max_temp_c {lim.max_temp_c:g} C (projector dark above{hottest}), "
             f"max_on_time_s {lim.max_on_time_s:g} s, max_run_s {run}"]
    lines.append(f"thermal camera's flat-field correction: " + (
        f"the last cycle of decisions held through an announced one, at most ffc_hold_s {lim.ffc_hold_s:g} s "
        f"(over-temperature judged on a prediction meanwhile)" if lim.ffc_hold_s > 0 else
        "the projector dark through it (ffc_hold_s 0)"))
    if curve is None:
        lines.append(NO_CURVE_LINE)
        return lines
    lo, hi = curve.temp_range_c
    line = (f"material: kbar(T) calibrated over {_range_c(lo, hi)} C "
            f"(kbar {float(curve.kbar(lo).value):+.3f} -> {float(curve.kbar(hi).value):+.3f}/L); "
            f"the LCE's nematic-isotropic transition is ~{LCE_TRANSITION_C:g} C")
    t_top = min(lim.max_temp_c - protocol.target.headroom_k, hi)
    if t_top > LCE_TRANSITION_C:
        k_tr, k_top = float(curve.kbar(LCE_TRANSITION_C).value), float(curve.kbar(t_top).value)
        line += f"; {LCE_TRANSITION_C:g}-{_temp_c(t_top)} C adds {abs(k_top - k_tr):.3f}/L of kbar"
    lines.append(line)
    lines += [f"WARNING: {w}" for w in limit_warnings(protocol, curve)]
    return lines


def dry_run_lines(protocol: Protocol, preds: list[dict[str, Any]], reach: dict[str, Any] | None,
                  curve=None) -> list[str]:
    """The programme, its safety limits against the material (:func:`limits_lines`; ``curve``
    the kbar(T) curve or None), what the material can reach of it (:func:`reachability`; None:
    no kbar(T) curve to tell, which the limits' lines say) and the theory's thresholds
    (:func:`predictions`), as lines."""
    lines = describe(protocol)
    lines += limits_lines(protocol, curve)
    if reach is not None:
        lines += _reach_lines(reach)
    lines += _theory_lines(protocol, preds)
    return lines


def _reach_lines(reach: dict[str, Any]) -> list[str]:
    lines = [f"reachable: kbar from {reach['kbar_cold_per_L']:+.3f}/L (ambient {reach['ambient_c']:.1f} C) "
             f"to {reach['kbar_hot_per_L']:+.3f}/L ({reach['hottest_target_c']:.1f} C): "
             f"contrast up to {reach['span_per_L']:.3f}/L"]
    if reach["unreachable"]:
        lines.append("UNREACHABLE targets:")
        lines += [f"  {u}" for u in reach["unreachable"]]
    else:
        lines.append("every target of the programme is reachable")
    return lines


def single_profile_amplitude(protocol: Protocol) -> tuple[int, float, float] | None:
    """(k, lo, hi): the programme stimulates profile k alone, its amplitude alpha w_k (1/L)
    within [lo, hi]; None when the weights change or mix profiles (the theory's per-profile
    thresholds do not describe such a programme)."""
    prog = protocol.program
    states = [prog.initial] + [row[3] for row in prog.timeline()]
    weights = {tuple(st.weights) for st in states}
    if len(weights) != 1:
        return None
    (w,) = weights
    active = [k for k, wk in enumerate(w) if wk != 0.0]
    if len(active) != 1:
        return None
    k = active[0]
    lo, hi = prog.alpha_range()
    return k, min(lo * w[k], hi * w[k]), max(lo * w[k], hi * w[k])


def unreached_threshold_notes(protocol: Protocol, preds: list[dict[str, Any]]) -> list[str]:
    """Notes on the predicted thresholds (:func:`predictions`) the programme's amplitude never
    reaches: the ideal profile's in the model that applies and the realisable ones, as the rig
    applies it. The arch starts up: a note when the programme stops short of a threshold for
    leaving the up state (the theory then predicts no transition at all), and, when the
    programme then turns to the other sign to come back, when it stops short of one for
    leaving the down state. Notes, not errors (a protocol may mean it: a hold below threshold,
    a one-way programme). Only for a programme on one profile at fixed weight
    (:func:`single_profile_amplitude`)."""
    single = single_profile_amplitude(protocol)
    if single is None:
        return []
    k, lo, hi = single
    row = preds[k]
    model = row.get("model", "shallow")
    th = row.get(model)
    # state -> what predicts it -> the signed thresholds (1/L) any one of which leaves it
    leaves: dict[str, dict[str, list[float]]] = {"up": {}, "down": {}}
    if th is not None:
        first = row.get("opposes") or "up"
        leaves[first].setdefault(model, []).append(th["alpha_per_L"])
        if row.get("bc") == "clamped":  # the mirror image
            leaves["down" if first == "up" else "up"].setdefault(model, []).append(-th["alpha_per_L"])
    for v in (row.get("realisable") or {}).values():
        if v:
            for state in ((v["opposes"],) if v["opposes"] else ("up", "down")):
                leaves[state].setdefault("as the rig applies it, shallow", []).append(v["alpha_per_L"])

    def reached(a: float) -> bool:
        return (a > 0 and a <= hi) or (a < 0 and a >= lo)

    def short(state: str) -> list[str]:
        """Each prediction none of whose thresholds for leaving ``state`` the programme reaches."""
        return [" or ".join(f"{a:+.3f}/L" for a in alphas) + f" ({how})"
                for how, alphas in leaves[state].items() if not any(reached(a) for a in alphas)]

    notes = []
    where = f"NOTE: {row['profile']}: the programme's amplitude stays within [{lo:+.3f}, {hi:+.3f}]/L"
    up = short("up")
    if up:
        notes.append(f"{where}, short of the predicted threshold(s) for leaving the up state {', '.join(up)}: "
                     "the theory predicts the arch stays up (fine for a sub-threshold protocol; otherwise ramp "
                     "further)")
    away = [a for alphas in leaves["up"].values() for a in alphas if reached(a)]
    returns = any((a > 0 and lo < 0) or (a < 0 and hi > 0) for a in away)  # it turns to the other sign
    down = short("down")
    if returns and down:
        notes.append(f"{where}, short of the predicted threshold(s) for leaving the down state {', '.join(down)}: "
                     "the theory predicts the arch stays down once it has left the up state")
    return notes


def _theory_lines(protocol: Protocol, preds: list[dict[str, Any]]) -> list[str]:
    lines = []
    if preds:
        r0 = preds[0]
        lines.append(f"theory for the arch that runs: eps {r0['eps']:g}, bc {r0['bc']}; model {r0['model']}"
                     + (f" (eps > {SHALLOW_EPS_LIMIT:g}: the shallow theory is not accurate there)"
                        if r0["model"] == "nonlinear" else ""))
    for row in preds:
        for method in ("shallow", "nonlinear"):
            th = row.get(method)
            if method not in row:
                continue
            if th is None:
                lines.append(f"theory ({method}) {row['profile']}: no threshold (the profile cannot move the arch)")
                continue
            state = row.get("opposes") or "up"
            other = "down" if state == "up" else "up"
            back = (f"; from the {other} state at -{th['alpha_per_L']:.3f}/L (mirror image)"
                    if row.get("bc", protocol.bc) == "clamped" else "")
            lines.append(f"theory ({method}) {row['profile']}: leaves the {state} state by {th['transition']} at "
                         f"alpha = +{th['alpha_per_L']:.3f}/L ({th['alpha_per_sqrt_eps']:.2f} sqrt(eps), "
                         f"f = {th['f']:.2f}){back}")
        real = row.get("realisable") or {}
        parts = [f"{v['alpha_per_L']:+.3f}/L ({v['transition']}, from "
                 + (f"the {v['opposes']} state)" if v["opposes"] else "either state)") for v in real.values() if v]
        if parts:
            lines.append("  as the rig can apply it (heating only, clamp keep-out; shallow): " + ", ".join(parts))
    lines += unreached_threshold_notes(protocol, preds)
    return lines


def print_summary(summary: dict[str, Any], out=None, *, simulated: bool = True) -> None:
    """The end-of-run summary of ``labctl sim`` and ``labctl run`` (a RunResult's summary with
    ``theory`` from :func:`predictions`) on stdout; ``out``: the session file, if recorded."""
    snaps = ", ".join(f"{s['direction']} at t = {s['t_s']:.1f} s, alpha = {s['alpha']:+.3f}/L" for s in summary["snaps"])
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
        print(f"final state: {summary['final_state']}")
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
    err = summary["tracking_error_kbar_rms"]
    print(f"kbar tracking error in holds: {err if err is None else f'{err:.3f}/L'} rms")
    if out:
        print(f"session: {out}")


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
    lines = [f"session: expected size ~{_mb(estimate['total'])} for at most {_count(estimate['n_ticks'])} ticks ({how}: {parts})"]
    if full_estimate is not None and not estimate["full_frames"]:
        lines.append(f"  with --full-frames: ~{_mb(full_estimate['total'])}")
    sp = session_space(out, estimate)
    lines.append(f"  {_mb(sp['left'])} may be written in {sp['folder']} ({sp['why']}); the run needs {_mb(sp['need'])}"
                 + ("" if sp["fits"] else " and would be refused"))
    return lines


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


def pipeline_snapshot(pipeline) -> bytes:
    """What replay needs besides the protocol and calibration to rebuild the same pipeline:
    the perception settings, the pipeline settings, the strip geometry and the stations s_j
    the run used, as JSON."""
    import dataclasses
    import json

    return json.dumps({
        "version": 1,
        "stations": {"s": [float(v) for v in pipeline.stations], "unit": "L",
                     "description": "material stations s_j = S_j / L - 1/2, S_j the arc length from the left "
                                    "clamp (the per-tick arrays of n values are at these)"},
        "perception": dataclasses.asdict(pipeline.perception),
        "settings": dataclasses.asdict(pipeline.settings),
        "geometry": dataclasses.asdict(pipeline.geometry),
        "projector_shape": list(pipeline.mask.shape),
    }, indent=1).encode()


def _plain(obj: Any) -> Any:
    """``obj`` as JSON values: dataclasses field by field, enums by value, arrays as lists,
    objects with ``to_dict`` (kbar curves) by it, paths as text."""
    import dataclasses
    import enum
    from pathlib import PurePath

    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, PurePath):
        return str(obj)
    if hasattr(obj, "to_dict"):
        return _plain(obj.to_dict())
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot record a {type(obj).__name__} in a session snapshot")


def scene_snapshot(scene) -> bytes:
    """The simulated world a run used, every value written out (the :class:`sim.scene.Scene`
    field by field, as JSON): also for the built-in default, which an empty scene file gives."""
    import json

    return json.dumps({"version": 1, "kind": "scene-values", "scene": _plain(scene)}, indent=1).encode()


def calibration_snapshot(calibration) -> bytes:
    """The calibration a run used, in full (the three plane cameras as their calibration files
    hold them, the kbar(T) curve, the latency), as JSON: also when it is the simulator's truth,
    built in memory. Replay rebuilds the run's calibration from it (labctl.replay.recorded_calibration)."""
    import json

    from labctl.calibration_files import Header, now_iso, plane_camera_to_dict

    cams = {}
    for name in ("visible", "thermal", "projector"):
        header = calibration.headers.get(name) or Header("plane-camera", name, now_iso(), "unknown", {}, {}, {})
        cams[name] = plane_camera_to_dict(getattr(calibration, name), header)
    latency = float(calibration.latency_s)
    return json.dumps({"version": 1, "folder": None if calibration.folder is None else str(calibration.folder),
                       **cams, "kbar_curve": calibration.kbar_curve.to_dict(),
                       "latency_s": latency if math.isfinite(latency) else None}, indent=1).encode()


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
