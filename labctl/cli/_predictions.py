"""What the theory predicts for a protocol, and what its targets ask of the strip: the
protocol's profiles at the stations, the thresholds as the rig can apply them, reachability
and the dry-run report's lines (``labctl sim``, ``labctl run``, ``labctl replay``).

The predictions import only the arch theory (:mod:`sim.shallow`, :mod:`sim.continuation`),
never the simulated rig, and only when called: ``labctl run`` on hardware loads no simulator.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from labctl.cli.theory import SHALLOW_EPS_LIMIT
from labctl.profiles import cell_averages, from_samples, resolve
from labctl.protocol import Protocol, describe
from labctl.targets import find_unreachable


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
    from labctl.modes import mode_table

    kappa0 = mode_table(bc, 1).kappa(s)[0]
    held = realise_holding_mode0(1.0, full, s, 0.0, math.inf, allowed, kappa0, iterations=30)
    return end_zone_model(held.kbar_per_L, allowed, 0.0)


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
    return [f"limits.max_temp_c {t_max:g} C is above the kbar(T) curve's calibrated range "
            f"({_range_c(lo, hi, t_max)} C): the loop knows no kbar(T) above {_temp_c(hi, t_max)} C; "
            f"calibrate up to the cut-off (labctl calibrate kbar --kbar-t-max) or lower max_temp_c "
            f"(the LCE's nematic-isotropic transition is ~{LCE_TRANSITION_C:g} C: kbar is ~0 above it)"]


#: the dry run's one line when it has no kbar(T) curve (no calibration set)
NO_CURVE_LINE = ("material: no kbar(T) curve (no calibration set accepted): the targets' temperatures, "
                 "max_temp_c against the material and the programme's reachability cannot be checked")


def limits_lines(protocol: Protocol, curve) -> list[str]:
    """The safety limits and what the material allows (the kbar(T) curve's range, the LCE's
    transition, :func:`limit_warnings`), as lines. With no curve (None) one line says what
    cannot be checked: the targets' temperatures come from the curve, so none is stated."""
    lim = protocol.limits
    run = f"{lim.max_run_s:g} s" if lim.max_run_s is not None else "none (the programme's end stops the run)"
    hottest = "" if curve is None else f"; hottest target {lim.max_temp_c - protocol.target.headroom_k:g} C"
    lines = [f"safety limits: max_temp_c {lim.max_temp_c:g} C (projector dark above{hottest}), "
             f"max_on_time_s {lim.max_on_time_s:g} s, max_run_s {run}"]
    lines.append("thermal camera's flat-field correction: " + (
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
    lines += _theory_lines(protocol, preds, None if reach is None else reach["span_per_L"])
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


def unreached_threshold_notes(protocol: Protocol, preds: list[dict[str, Any]],
                              span_per_L: float | None = None) -> list[str]:
    """Notes on the predicted thresholds (:func:`predictions`) the programme's amplitude never
    reaches: the ideal profile's in the model that applies and the realisable ones, as the rig
    applies it. The arch starts up: a note when the programme stops short of a threshold for
    leaving the up state (the theory then predicts no transition at all), and, when the
    programme then turns to the other sign to come back, when it stops short of one for
    leaving the down state. Notes, not errors (a protocol may mean it: a hold below threshold,
    a one-way programme). Only for a programme on one profile at fixed weight
    (:func:`single_profile_amplitude`). ``span_per_L``: the material's largest kbar contrast
    (:func:`reachability`), beyond which no ramp can go."""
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
        nearest = min(abs(a) for alphas in leaves["up"].values() for a in alphas)
        beyond = span_per_L is not None and nearest > span_per_L
        advice = (f"the material's contrast, up to {span_per_L:.3f}/L, cannot reach any of them" if beyond
                  else "fine for a sub-threshold protocol; otherwise ramp further")
        notes.append(f"{where}, short of the predicted threshold(s) for leaving the up state {', '.join(up)}: "
                     f"the theory predicts the arch stays up ({advice})")
    away = [a for alphas in leaves["up"].values() for a in alphas if reached(a)]
    returns = any((a > 0 and lo < 0) or (a < 0 and hi > 0) for a in away)  # it turns to the other sign
    down = short("down")
    if returns and down:
        notes.append(f"{where}, short of the predicted threshold(s) for leaving the down state {', '.join(down)}: "
                     "the theory predicts the arch stays down once it has left the up state")
    return notes


#: why a pinned or mixed arch need not follow these thresholds (PHYSICS.md section 2)
UNIFORM_KBAR_NOTE = ("note: pinned and mixed ends feel every part of kbar, the strip's uniform natural curvature "
                     "at ambient too (the kbar(T) curve's value there), which these thresholds leave out (they take "
                     "kbar = alpha p): such an arch can have other states and thresholds than these")


def uniform_kbar_lines(rows: list[dict[str, Any]], bc: str = "clamped") -> list[str]:
    """[UNIFORM_KBAR_NOTE] when any theory row (:func:`predictions`; ``bc`` for a row that
    does not say) is for pinned or mixed ends, else []."""
    return [UNIFORM_KBAR_NOTE] if any(row.get("bc", bc) != "clamped" for row in rows) else []


def _theory_lines(protocol: Protocol, preds: list[dict[str, Any]], span_per_L: float | None = None) -> list[str]:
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
    lines += uniform_kbar_lines(preds, protocol.bc)
    lines += unreached_threshold_notes(protocol, preds, span_per_L)
    return lines
