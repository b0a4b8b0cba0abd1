"""The transition detector (labctl.transitions): a snap is a fast jump of the centre height
between the definite states, a continuous transition a slow departure or crossing; one event
per transition, never chatter."""

import math

import numpy as np

from labctl.transitions import TransitionConfig, TransitionState, detect, nominal_height_L

H0 = nominal_height_L(0.012)  # 0.0697 L
PERIOD = 0.111


def run(heights, states=None, found=None, cfg=TransitionConfig()):
    """Events per tick of a sequence of centre heights (state from the sign beyond a dead band
    of 0.3 H0 unless given)."""
    st = TransitionState()
    events = []
    for k, h in enumerate(heights):
        s = states[k] if states is not None else (1 if h > 0.3 * H0 else -1 if h < -0.3 * H0 else 0)
        st, ev = detect(st, k * PERIOD, s, h, True if found is None else found[k], H0, cfg)
        events.append(ev)
    return st, events


def fired(events):
    return [(k, e) for k, ev in enumerate(events) for e in ev]


def test_nominal_height_is_the_shallow_arch():
    assert math.isclose(nominal_height_L(0.012), 2 * math.sqrt(0.012) / math.pi)  # PHYSICS.md section 4
    assert math.isclose(nominal_height_L(0.012), 0.069738, rel_tol=1e-5)


def test_a_jump_within_a_few_ticks_is_one_snap_on_the_first_tick_in_the_new_state():
    h = [H0] * 20 + [0.5 * H0, 0.0, -0.6 * H0] + [-H0] * 20
    st, ev = run(h)
    assert fired(ev) == [(22, "snap-down")]
    assert st.definite == -1 and not st.departed
    _, ev = run([-x for x in h])
    assert fired(ev) == [(22, "snap-up")]


def test_a_slow_vanishing_of_the_height_is_one_continuous_transition_and_its_return_none():
    # the mode-1 case: h -> 0 over tens of seconds, stays near 0 (noise), comes back up
    rng = np.random.default_rng(1)
    down = np.linspace(H0, 0.0, 200)
    flat = 0.02 * H0 * rng.standard_normal(300)
    h = np.concatenate([down, flat, down[::-1]])
    st, ev = run(h)
    events = fired(ev)
    assert len(events) == 1 and events[0][1] == "continuous-down"
    k_last_up = int(np.argmax(h < 0.3 * H0)) - 1  # the last tick in the up state
    # decided on the first tick more than snap_max_s = 1 s after it
    assert events[0][0] == k_last_up + math.floor(1.0 / PERIOD) + 1
    assert st.definite == 1 and not st.departed  # back up, nothing more reported


def test_a_slow_crossing_to_the_other_state_is_one_continuous_transition():
    h = np.linspace(H0, -H0, 400)  # 44 s through zero
    st, ev = run(h)
    assert [e for _, e in fired(ev)] == ["continuous-down"]
    assert st.definite == -1


def test_a_small_quick_flip_across_zero_is_not_a_snap():
    # undecided shape at h ~ 0 whose state flickers up/down faster than snap_max_s
    h = [H0] * 10 + list(np.linspace(H0, 0.05 * H0, 100)) + [0.05 * H0, -0.05 * H0] * 20 + [-H0] * 5
    states = [1] * 110 + [1, -1] * 20 + [-1] * 5
    _, ev = run(h, states=states)
    assert all(e.startswith("continuous") for _, e in fired(ev)) and len(fired(ev)) == 1


def test_flicker_while_undecided_does_not_chatter():
    h = [H0] * 10 + [0.0] * 20 + [0.35 * H0, 0.0] * 30 + [0.0] * 10
    _, ev = run(h)
    assert [e for _, e in fired(ev)] == ["continuous-down"]


def test_ticks_without_a_track_change_nothing():
    h = [H0] * 10 + [math.nan] * 30 + [-H0] * 5
    found = [True] * 10 + [False] * 30 + [True] * 5
    st, ev = run(h, states=[1] * 10 + [0] * 30 + [-1] * 5, found=found)
    # 3.3 s without a track, then down: the passage took too long for a snap
    assert [e for _, e in fired(ev)] == ["continuous-down"]
    st, ev = run([H0] * 5 + [math.nan] * 3 + [-H0] * 5, states=[1] * 5 + [0] * 3 + [-1] * 5,
                 found=[True] * 5 + [False] * 3 + [True] * 5)
    assert [e for _, e in fired(ev)] == ["snap-down"]


def _pitchfork_chatter(rng):
    """Mode 1 at a critical point (the ramp back down through it, docs/loop.md "Chatter at a
    critical point"): a continuous departure from down, then the bang-bang ripple swinging a
    weakly curved arch between +-0.35..0.55 H0 every 0.4-0.9 s for 10 s, then a slow rise to
    the up state."""
    h = list(np.linspace(-H0, -0.1 * H0, 60)) + [0.0] * 30
    sign = 1
    while len(h) < 90 + 90:
        sign = -sign
        h += [sign * rng.uniform(0.35, 0.55) * H0] * int(rng.integers(4, 9))
    return h + list(np.linspace(0.3 * H0, H0, 90)) + [H0] * 20


def test_ripple_between_small_heights_after_a_departure_is_no_transition():
    rng = np.random.default_rng(7)
    for _ in range(20):
        h = _pitchfork_chatter(rng)
        st, ev = run(h)
        assert [e for _, e in fired(ev)] == ["continuous-up"]  # the departure from down, only
        assert st.definite == 1 and not st.departed  # then settled up


def test_after_a_departure_a_state_counts_once_kept_for_settle_s():
    settle_ticks = math.ceil(TransitionConfig().settle_s / PERIOD)  # 10
    # departed from up; then the height beyond 0.5 H0 on the down side for one tick too few
    h = [H0] * 10 + [0.0] * 20 + [-0.6 * H0] * settle_ticks + [0.0]
    st, ev = run(h)
    assert [e for _, e in fired(ev)] == ["continuous-down"] and st.departed
    # kept one tick longer: down, with nothing more reported; a snap up from there is a snap
    h = [H0] * 10 + [0.0] * 20 + [-0.6 * H0] * (settle_ticks + 1) + [-H0] * 5 + [H0] * 5
    st, ev = run(h)
    assert [e for _, e in fired(ev)] == ["continuous-down", "snap-up"]
    assert st.definite == 1
    # a dip below 0.5 H0 starts the spell again
    h = [H0] * 10 + [0.0] * 20 + ([-0.6 * H0] * (settle_ticks - 2) + [-0.4 * H0]) * 3
    st, _ = run(h)
    assert st.departed


def test_ripple_before_a_departure_is_no_snap():
    # mode 1 on the truth path (examples/scenes/theory_only.yaml, 2026-12-25): the up arch at
    # 0.3 H0 near the critical point, swung to -0.35 H0 and back within 0.3 s by the ripple,
    # then undecided: one continuous transition, no snap pair
    h = [0.9 * H0] * 10 + [0.30 * H0] * 5 + [0.04 * H0, -0.35 * H0, -0.18 * H0, -0.06 * H0, 0.37 * H0]
    h += [0.2 * H0, -0.3 * H0, 0.1 * H0, -0.2 * H0, 0.22 * H0, 0.0] * 4
    _, ev = run(h, states=[1 if x > 0.25 * H0 else -1 if x < -0.25 * H0 else 0 for x in h])
    assert [e for _, e in fired(ev)] == ["continuous-down"]
    # the same swing landing on the far branch (0.96 H0 as a snap at a fold does) is a snap
    h = [0.9 * H0] * 10 + [0.30 * H0] * 5 + [0.04 * H0, -0.96 * H0] + [-H0] * 10
    _, ev = run(h)
    assert fired(ev) == [(16, "snap-down")]
