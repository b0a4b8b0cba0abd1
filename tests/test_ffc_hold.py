"""Through an announced flat-field correction (PipelineSettings.ffc_hold_s, labctl.safety
"Through an announced flat-field correction"): the pipeline shows its last cycle of light
again instead of going dark, for at most the stated duration, with the over-temperature
interlock on a conservative prediction; an unannounced or too long freeze goes dark.

Canned frames of a static up arch (tests/perception_scenes.py) whose uniform temperature
rises 0.3 K per tick while the stations are lit (a measured heating rate of 2.7 K/s)."""

from dataclasses import replace

import numpy as np
import pytest

import perception_scenes as ps
from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.errors import BadInput
from labctl.frames import FfcState, VisibleFrame
from labctl.pipeline import FFC_HEATING_MARGIN, FFC_HOLD_CYCLE_TICKS, PipelineSettings
from labctl.protocol import parse_protocol
from labctl.safety import REASONS

TICK_S = 0.111
FRESH_TICKS = 12
RISE_K = 0.3  # per tick


def protocol(limits: dict):
    return parse_protocol(Section({"protocol": "ffc", "profiles": [{"name": "rect", "width": 0.7}],
                                   "program": [{"step_to": 2.0}, {"hold": 60.0}], "limits": limits}, "ffc.yaml"))


def pipeline(max_temp_c: float = 85.0, ffc_hold_s: float | None = None):
    limits = {"max_temp_c": max_temp_c} | ({} if ffc_hold_s is None else {"ffc_hold_s": ffc_hold_s})
    return build_pipeline(protocol(limits), ps.calibration(), ps.geometry(), (1920, 1080), ambient_c=ps.AMBIENT_C)


@pytest.fixture(scope="module")
def frames():
    eq = ps.arch("up")
    image = ps.render_visible(ps.stations_mm(eq), seed=1)
    thermal = [ps.render_thermal(eq, lambda s, t=30.0 + RISE_K * k: np.full_like(s, t), seed=k + 1, counter=k + 1)
               for k in range(FRESH_TICKS)]
    return image, thermal


def run(pipe, frames, announced: bool, freeze_ticks: int, patterns=None):
    """FRESH_TICKS fresh ticks (the last two announcing the FFC when ``announced``), then
    ``freeze_ticks`` ticks of the last frame frozen (FFC in progress). ``patterns``: the
    light cycle to put in the pipeline's state before the freeze. Returns the outputs."""
    image, thermal = frames
    outs = []
    for k in range(FRESH_TICKS + freeze_ticks):
        vis = VisibleFrame(image, t_device_s=k * TICK_S, counter=k + 1)
        if k < FRESH_TICKS:
            th = thermal[k]
            if announced and k >= FRESH_TICKS - 2:
                th = replace(th, ffc_state=FfcState.IMMINENT)
        else:
            th = replace(thermal[-1], ffc_state=FfcState.IN_PROGRESS, frozen=True)
        if k == FRESH_TICKS and patterns is not None:
            pipe.state.recent_lit = tuple(patterns)
        outs.append(pipe.step(k * TICK_S, vis, th))
    return outs


def test_an_announced_freeze_shows_the_last_cycle_again_for_its_stated_duration(frames):
    pipe = pipeline()
    rng = np.random.default_rng(3)
    usable = pipe.allowed
    patterns = [usable & (rng.random(usable.size) < 0.5) for _ in range(FFC_HOLD_CYCLE_TICKS)]
    freeze = 35  # 3.9 s: beyond the 3 s hold
    outs = run(pipe, frames, True, freeze, patterns)
    fresh, frozen = outs[:FRESH_TICKS], outs[FRESH_TICKS:]
    assert all(not o.dark for o in fresh) and fresh[-1].lit.any()
    # the measured heating rate: RISE_K per tick on the lit stations, plus the largest of the
    # frames' noise over the stations (~0.1 K per frame: the bound errs high, the safe side)
    assert RISE_K / TICK_S <= pipe.state.heating_bound_k_per_s <= (RISE_K + 0.5) / TICK_S
    held = [o for o in frozen if o.t_s - frozen[0].t_s <= pipe.settings.ffc_hold_s + 1e-9]
    assert len(held) == 28
    for j, o in enumerate(held):
        assert not o.dark and np.array_equal(o.lit, patterns[j % len(patterns)] & o.track.valid)
    # beyond the stated duration: dark, thermal-stale
    for o in frozen[len(held):]:
        assert o.dark and o.safety_bits & REASONS["thermal-stale"] and not o.lit.any()


def test_an_unannounced_freeze_goes_dark_at_once(frames):
    outs = run(pipeline(), frames, False, 5)
    for o in outs[FRESH_TICKS:]:
        assert o.dark and o.safety_bits & REASONS["thermal-stale"]


def test_no_hold_when_switched_off(frames):
    outs = run(pipeline(ffc_hold_s=0.0), frames, True, 5)
    assert all(o.dark for o in outs[FRESH_TICKS:])


def test_the_prediction_ends_the_hold_before_it_could_pass_the_limit(frames):
    # last measured 33.3 C, the bound 2 x the measured rate on stations lit all the time:
    # the prediction passes 40 C within the hold; from that tick on, dark (thermal-stale, not
    # a latched over-temperature: nothing was measured over the limit)
    max_temp_c = 40.0
    pipe = pipeline(max_temp_c=max_temp_c)
    outs = run(pipe, frames, True, 25)
    frozen = outs[FRESH_TICKS:]
    tripped = [k for k, o in enumerate(frozen) if o.dark]
    assert tripped, "the prediction must end the hold"
    first = tripped[0]
    assert first > 0 and all(not o.dark for o in frozen[:first]) and all(o.dark for o in frozen[first:])
    assert all(o.safety_bits == REASONS["thermal-stale"] for o in frozen[first:])
    # the prediction at held tick j: the last measured temperature + the bound x the lit time
    # (the tick before the last fresh one, the last fresh one, j held ticks and the one ahead)
    bound = FFC_HEATING_MARGIN * pipe.state.heating_bound_k_per_s
    hottest = float(np.max(frozen[0].temp_c[frozen[0].temp_valid]))
    assert abs(hottest - (30.0 + RISE_K * (FRESH_TICKS - 1))) < 0.5
    predicted = [hottest + bound * (j + 3) * TICK_S for j in (first - 1, first)]
    assert predicted[0] <= max_temp_c < predicted[1]


def test_the_protocol_sets_the_hold_and_bad_values_are_refused_by_name():
    assert PipelineSettings().ffc_hold_s == 3.0  # HARDWARE.md: a freeze lasts 1-3 s
    assert pipeline().settings.ffc_hold_s == 3.0 and pipeline(ffc_hold_s=1.5).settings.ffc_hold_s == 1.5
    for bad in (-1.0, 11.0, "long"):
        with pytest.raises(BadInput, match=r"ffc\.yaml.*limits\.ffc_hold_s"):
            protocol({"ffc_hold_s": bad})


def test_the_dry_run_says_what_happens_through_an_ffc():
    from labctl.cli._predictions import limits_lines

    held = [ln for ln in limits_lines(protocol({}), None) if "flat-field" in ln]
    dark = [ln for ln in limits_lines(protocol({"ffc_hold_s": 0}), None) if "flat-field" in ln]
    assert len(held) == 1 and "at most ffc_hold_s 3 s" in held[0]
    assert dark == ["thermal camera's flat-field correction: the projector dark through it (ffc_hold_s 0)"]
