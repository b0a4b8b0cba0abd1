"""The simulated world (sim.world, sim.shape_model): energy, truth, branches, snaps both ways.

References are independent of the code under test: sim.shallow.ShallowModel's thresholds
(the spectrum of the profile actually realised), sim.continuation.nonlinear_threshold, the
heat model's exact absorbed power for uniform light, and the inextensibility of the strip.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from labctl.mask import draw_mask
from labctl.modes import curvature_profile
from sim.continuation import nonlinear_threshold
from sim.devices import SimRig
from sim.irradiance import sample_strip
from labctl.profiles import PiecewiseLinearProfile, symmetric_snap, top_hat
from sim.scene import ShapeSpec, scene_from_mapping
from sim.shallow import ShallowModel
from sim.nonlinear_branch import NonlinearBranch
from sim.shallow_branch import ShallowBranch
from sim.shape_model import ShapeModel
from sim.world import World

N_CELLS = 200
CELLS = (np.arange(N_CELLS) + 0.5) / N_CELLS - 0.5
KNOTS = np.concatenate([[-0.5], CELLS, [0.5]])
COLD = -5.2
HEADLESS = {"thermal": {"render": False}, "visible": {"render": False, "fps": 9.0}}


def _scene(**sections):
    data = {k: dict(v) for k, v in HEADLESS.items()}
    for k, v in sections.items():
        data.setdefault(k, {}).update(v)
    return scene_from_mapping(data, "test.yaml")


def _shallow_threshold(v: np.ndarray, eps: float) -> tuple[float, str]:
    """Shallow theory (sim.shallow) threshold, in peak-to-peak kbar, of the profile v on KNOTS."""
    th = ShallowModel(PiecewiseLinearProfile(KNOTS, v[:-1], v[1:]), "clamped", n_modes=64).threshold()
    return th.alpha_per_sqrt_eps * math.sqrt(eps), th.opposes


# -- branches of the shallow and nonlinear models -------------------------------------------------


@pytest.mark.parametrize("profile, lost", [
    (top_hat(0.7), True),            # asymmetric snap at the branch point f_1
    (symmetric_snap(), True),        # fold: symmetric snap
    (curvature_profile("clamped", 1), False),  # mode-1 curvature: continuous, never lost
])
def test_shallow_branch_is_lost_exactly_at_the_theory_threshold(profile, lost):
    eps = 0.012
    p = profile(KNOTS)
    p = (p - p.min()) / (p.max() - p.min())
    th = ShallowModel(PiecewiseLinearProfile(KNOTS, p[:-1], p[1:]), "clamped", n_modes=64).threshold()
    sign = 1.0 if th.opposes == "up" else -1.0
    alpha_c = th.alpha_per_sqrt_eps * math.sqrt(eps)
    b = ShallowBranch("clamped", eps, KNOTS)
    b.start(np.full(KNOTS.size, COLD), up=True)
    for a in np.linspace(0.0, 0.999 * alpha_c, 25):
        assert b.track(COLD + sign * a * p) is not None, a / alpha_c
    assert b.state.centre_height > 0
    beyond = b.track(COLD + sign * 1.001 * alpha_c * p)
    if lost:
        assert beyond is None
    else:  # continuous: the arch flattens onto the antisymmetric shape and stays on its branch
        assert beyond is not None and abs(beyond.centre_height) < 1e-6
        assert b.track(COLD + sign * 1.3 * alpha_c * p) is not None


def test_shallow_hysteresis_and_the_down_state():
    """Below threshold the up and down states both exist (bistable); the down state is kept
    when the stimulation is removed, and the mirrored stimulation's threshold is the same."""
    eps = 0.012
    p = top_hat(0.7)(KNOTS)
    alpha_c, _ = _shallow_threshold(COLD + p, eps)
    b = ShallowBranch("clamped", eps, KNOTS)
    b.start(np.full(KNOTS.size, COLD), up=False)
    assert b.state.centre_height < 0
    # the down state is natural for the central stimulation: it never loses it
    for a in np.linspace(0, 1.5 * alpha_c, 10):
        assert b.track(COLD + a * p) is not None and b.state.centre_height < 0
    for a in np.linspace(1.5 * alpha_c, 0, 10):
        assert b.track(COLD + a * p) is not None and b.state.centre_height < 0
    # the edges (1 - p, the mirrored stimulation) push it up at the same threshold
    q = 1.0 - p
    for a in np.linspace(0, 0.999 * alpha_c, 20):
        assert b.track(COLD + a * q) is not None
    assert b.track(COLD + 1.001 * alpha_c * q) is None
    both = ShallowBranch("clamped", eps, KNOTS).equilibria(COLD + 0.5 * alpha_c * p)
    assert sorted(e.kind for e in both) == ["natural", "opposed"]
    assert {math.copysign(1, e.c[0]) for e in both} == {1.0, -1.0}


def test_nonlinear_branch_is_lost_at_the_continuation_threshold():
    eps = 0.15
    p = top_hat(0.7)(KNOTS)
    prof = PiecewiseLinearProfile(KNOTS, p[:-1], p[1:])
    ref = nonlinear_threshold(prof, "clamped", eps, energy=False, passive=False).alpha
    b = NonlinearBranch("clamped", eps, KNOTS)
    b.start(np.full(KNOTS.size, COLD), up=True)
    for a in np.linspace(0.0, 0.999 * ref, 12):
        assert b.track(COLD + a * p) is not None
    assert b.track(COLD + 0.9995 * ref * p) is not None
    assert b.track(COLD + 1.0005 * ref * p) is None


@pytest.mark.parametrize("bc", ["clamped", "pinned", "mixed"])
def test_shallow_and_nonlinear_agree_as_eps_goes_to_zero(bc):
    """Same kbar, every boundary condition: the shallow shape converges to the elastica's at
    first order in eps (PHYSICS.md section 4: h error ~ eps / 3)."""
    v = -0.5 + 0.3 * np.sin(3.0 * KNOTS)
    errs = []
    for eps in (0.002, 0.012):
        a = ShallowBranch(bc, eps, KNOTS).start(v, True)
        b = NonlinearBranch(bc, eps, KNOTS).start(v, True)
        err = a.centre_height / b.centre_height - 1.0
        assert 0.0 < err < eps / 2.0
        assert a.distance(b) < eps / 2.0
        assert abs(a.y[-1]) < 1e-12 and a.x[-1] == pytest.approx(1.0 - eps, abs=1e-12)
        errs.append(err)
    assert errs[1] / errs[0] > 3.0


def test_shape_model_snaps_with_the_rod_and_hands_back():
    eps = 0.012
    p = top_hat(0.7)(KNOTS)
    alpha_c, _ = _shallow_threshold(COLD + p, eps)
    model = ShapeModel("clamped", eps, KNOTS, np.full(KNOTS.size, COLD), ShapeSpec(model="shallow"),
                       bending_time_s=0.177)
    t = 0.0
    for a in np.linspace(0, 0.99 * alpha_c, 10):
        t += 0.05
        model.advance(COLD + a * p, 0.05, t)
    assert not model.dynamic and model.state.centre_height > 0
    # step past the threshold and hold: the rod carries the snap, then hands back
    v = COLD + 1.02 * alpha_c * p
    for _ in range(80):
        t += 0.05
        model.advance(v, 0.05, t)
        if model.report.handbacks:
            break
    r = model.report
    assert r.snaps == 1 and r.handbacks == 1 and [e[1] for e in r.events] == ["lost", "handback"]
    assert r.events[1][3] <= model.handback_tolerance
    assert model.state.centre_height < 0 and r.in_use == "shallow"
    assert 0.1 < r.dynamic_s < 4.0
    # the handed-back state is the shallow down state of this kbar
    down = [e for e in model.qs.equilibria(v) if e.c[0] < 0]
    assert len(down) == 1 and np.allclose(model.qs._current.c, down[0].c)


# -- the world --------------------------------------------------------------------------------


def test_energy_balance_in_the_world():
    """Uniform full-power light: the absorbed power is exactly absorptance x 7500 W/m^2 x band
    width x L (every cell's footprint is lit whatever the shape); the ledger closes."""
    sc = _scene(world={"max_dt_s": 0.05})
    w = World(sc)
    w.set_projector_image(np.full((1080, 1920), 255, np.uint8))
    w.advance_to(3.0)
    ledger = w.energy()
    power = sc.thermal_props.absorptance * 7500.0 * sc.geometry.band_width_mm * 1e-3 * sc.geometry.length_mm * 1e-3
    assert ledger.absorbed_j == pytest.approx(power * 3.0, rel=1e-9)
    closed = ledger.stored_change_j + ledger.lost_to_air_j + sum(ledger.lost_to_clamps_j)
    assert abs(ledger.residual_j) < 1e-12 * ledger.absorbed_j
    assert closed == pytest.approx(ledger.absorbed_j, rel=1e-12)
    # initial heating rate ~8.9 K/s (sim.material): the middle rose by ~3 x 8.9 minus losses
    mid = w.temp_at(np.array([0.0]))[0] - 22.0
    assert 0.8 * 3 * 8.9 < mid < 3 * 8.9
    # a partial mask: the ledger still closes and the heat lands where the light is
    w.set_projector_image(None)
    img = np.zeros((1080, 1920), np.uint8)
    img[:, :960] = 200
    w.advance_to(3.5)
    w.set_projector_image(img)
    w.advance_to(5.0)
    ledger = w.energy()
    assert abs(ledger.residual_j) < 1e-12 * ledger.absorbed_j
    t = w.temp_at(np.array([-0.3, 0.3]))
    assert t[0] > t[1] + 5.0


def test_truth_is_consistent():
    sc = _scene(shape={"model": "nonlinear"}, strip={"eps": 0.05})
    w = World(sc)
    w.set_projector_image(np.full((1080, 1920), 128, np.uint8))
    w.advance_to(1.0)
    tr = w.truth()
    L = sc.geometry.length_mm
    np.testing.assert_allclose(tr.xy_mm[0], [0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(tr.xy_mm[-1], [sc.span_mm, 0.0], atol=1e-9)
    # inextensible: equal material spacing between stations (the chords are a hair shorter)
    seg = np.linalg.norm(np.diff(tr.xy_mm, axis=0), axis=1)
    np.testing.assert_allclose(seg, L / (tr.s.size - 1), rtol=2e-4)
    # tangent angle = direction of the centreline (the chord's angle is theta at the interval's
    # middle to h^2 theta'' / 24 ~ 2e-5)
    mid = w.theta_at(0.5 * (tr.s[1:] + tr.s[:-1]))
    chord = np.arctan2(np.diff(tr.xy_mm[:, 1]), np.diff(tr.xy_mm[:, 0]))
    np.testing.assert_allclose(chord, mid, atol=3e-5)
    np.testing.assert_allclose(tr.temp_c, w.heat.temp_at_mm((tr.s + 0.5) * L))
    expect_k = sc.kbar_curve.kbar(tr.temp_c).value + sc.imperfection_per_L * np.sin(2 * np.pi * tr.s)
    np.testing.assert_allclose(tr.kbar_per_L, expect_k, atol=2e-3)  # interpolation of kbar(T) vs kbar(interp T)
    assert tr.state == "up" and tr.centre_height_mm > 0 and tr.model == "nonlinear"
    vis = tr.px["visible"]
    np.testing.assert_allclose(vis.xy_px, w.optics.visible.world_to_pixel(tr.xy_mm))
    # shallow model: positions to the shallow approximation (arc length error ~theta^4 / 8)
    ws = World(_scene())
    seg = np.linalg.norm(np.diff(ws.truth(pixels=False).xy_mm, axis=0), axis=1)
    np.testing.assert_allclose(seg, L / 200, rtol=3e-4)


def test_world_rejects_bad_images_and_going_back():
    w = World(_scene())
    with pytest.raises(ValueError, match="projector image"):
        w.set_projector_image(np.zeros((1080, 1920), np.float32))
    with pytest.raises(ValueError, match="projector image"):
        w.set_projector_image(np.zeros((720, 1280), np.uint8))
    w.advance_to(0.1)
    with pytest.raises(ValueError, match="before"):
        w.advance_to(0.05)


def test_rod_model_world_stays_on_the_quasi_static_shape():
    """shape.model rod: the rod runs all the time; under slow heating its shape stays within
    the shallow model's expected error of the quasi-static equilibrium."""
    w_rod = World(_scene(shape={"model": "rod"}, world={"max_dt_s": 0.05}))
    w_qs = World(_scene(shape={"model": "nonlinear"}, world={"max_dt_s": 0.05}))
    img = np.zeros((1080, 1920), np.uint8)
    img[:, 700:1300] = 60
    for w in (w_rod, w_qs):
        w.set_projector_image(img)
        w.advance_to(1.0)
    assert w_rod.report.in_use == "rod" and w_rod.report.dynamic_s == pytest.approx(1.0)
    d = w_qs.shape_state.distance(w_rod.shape_state)
    assert d < 2e-3
    assert w_rod.centre_height_mm() == pytest.approx(w_qs.centre_height_mm(), rel=1e-3)


# -- the done-when: heat the centre until it snaps down, then the edges until it snaps back -------------


def _steady_contrast(w: World) -> float:
    """Peak-to-peak kbar the current image would give at steady state (shape held)."""
    if w._projected is None:
        return 0.0
    lit = sample_strip(w._projected, w.optics.projector, w._cells_mm, w.band_width_mm)
    temp = w.heat.steady_state_c(w.absorptance * np.maximum(lit.irradiance_w_m2, 0.0))
    k = w.curve.kbar(temp).value
    return float(k.max() - k.min())


def test_heating_the_centre_snaps_down_and_heating_the_edges_snaps_back():
    """The rig as the loop sees it: a 9 Hz loop draws a top-hat mask with labctl.mask.draw_mask
    along the true shape through the true cameras (ideal_calibration) and ramps its power.

    Checked at every world step (0.05 s): the arch keeps its state while the realised kbar's
    peak-to-peak is below the shallow theory's threshold *for the profile realised then*
    (sim.shallow, an independent implementation) and loses it on the first step past it; the
    rod then carries it over within ~2 T_b. The realised central profile (conduction smooths
    the top-hat, the cold clamps pin its ends) has its threshold within 4% of the ideal top-hat's
    2.36/L. The thermal lag (steady-state contrast of the image shown reaching the threshold ->
    snap) is measured and must be positive and below 1.5 cooling times.
    """
    sc = _scene(world={"max_dt_s": 0.05})
    rig = SimRig(sc)
    cal = rig.calibration
    w = rig.world
    eps = sc.eps
    out = np.zeros((1080, 1920), np.uint8)
    lut = np.zeros(256, np.uint8)
    half_px = 0.5 * sc.geometry.band_width_mm * 40.0 + 2.0
    records = []  # (t, ptp, v, centre height, steady contrast)
    phase, t_phase, rate = "centre", 0.0, (0.03, 0.04)
    tick = 1.0 / 9.0
    k = 0
    while rig.clock.now_s() < 90.0:
        tr = rig.truth()
        on = np.abs(tr.s) < 0.35 if phase == "centre" else np.abs(tr.s) > 0.35
        draw_mask(on, tr.px["visible"].xy_px, half_px, cal.visible_to_projector, out)
        level = min(1.0, rate[phase != "centre"] * (rig.clock.now_s() - t_phase))
        lut[255] = round(255 * level)
        rig.projector.show(lut[out], 0.1)
        k += 1
        steady = _steady_contrast(w)
        while rig.clock.now_s() < k * tick - 1e-9:
            rig.clock.sleep_until(min(k * tick, rig.clock.now_s() + 0.05))
            rig.sync()
            v = w.kbar_nodes()
            records.append((w.t_s, v.max() - v.min(), v, w.centre_height_mm(), steady, len(w.report.events)))
        if phase == "centre" and w.report.handbacks == 1:
            phase, t_phase = "edges", rig.clock.now_s()
        if w.report.handbacks == 2:
            break
    events = w.report.events
    assert [e[1] for e in events] == ["lost", "handback", "lost", "handback"], events
    lost = [e for e in events if e[1] == "lost"]
    cool = sc.thermal_props.cooling_time_s
    summary = []
    for n, (t_lost, _, h_before, _) in enumerate(lost):
        opposes = "up" if h_before > 0 else "down"
        assert opposes == ("up", "down")[n]
        i = next(j for j, r in enumerate(records) if r[5] > 2 * n)  # first record after the loss
        before, at = records[i - 1], records[i]
        th_before, opp_b = _shallow_threshold(before[2], eps)
        th_at, opp_a = _shallow_threshold(at[2], eps)
        assert opp_b == opp_a == opposes
        # still stable one step before, past the threshold at the loss (the state was kept)
        assert before[1] < th_before and at[1] >= th_at * (1 - 1e-6), (before[1], th_before, at[1], th_at)
        assert all(np.sign(r[3]) == np.sign(h_before) for r in records[:i] if r[0] > (lost[n - 1][0] + 3 if n else 0))
        # the rod takes it over: the centre height changes sign within 2 bending times... plus the slow start
        t_over = next(r[0] for r in records[i:] if np.sign(r[3]) != np.sign(h_before))
        assert t_over - t_lost < 0.6
        # thermal lag: the steady-state contrast of the image shown reached the threshold earlier
        start = 0.0 if n == 0 else lost[0][0] + 1.0
        t_ss = next(r[0] for r in records if r[0] > start and r[4] >= th_at)
        lag = t_lost - t_ss
        assert 0.0 < lag < 1.5 * cool
        summary.append((opposes, th_at, at[1], lag, t_over - t_lost))
    # the central top-hat as realised: within 4% of the ideal top-hat's 2.36 /L
    assert summary[0][1] == pytest.approx(21.5138 * math.sqrt(eps), rel=0.04)
    assert w.centre_height_mm() > 0
    print("\nsnap summary (state opposed, realised threshold /L, ptp at loss /L, thermal lag s, time to cross s):")
    for row in summary:
        print("  ", row)


# -- lazy shape solves ------------------------------------------------------------------------------


def _oscillating_ramp(alpha_c: float, p: np.ndarray, n: int = 400) -> list[np.ndarray]:
    """kbar node values ramping up through the threshold with a bang-bang-like wobble, so the
    contrast crosses alpha_c several times before it stays above it."""
    t = np.arange(n)
    a = alpha_c * (0.97 + 0.05 * t / n + 0.012 * np.sin(2.0 * np.pi * t / 7.0))
    start = np.linspace(0.0, a[0], 40, endpoint=False)  # from the cold arch
    return [COLD + ak * p for ak in np.concatenate([start, a])]


def test_advance_steps_loses_the_branch_on_the_step_a_call_per_step_does():
    """ShapeModel.advance_steps over runs of steps (intermediate ones proven or tracked, not
    built) against one advance per step: the same loss time, the rod started from the same
    state, the same shapes after."""
    eps = 0.012
    p = top_hat(0.7)(KNOTS)
    alpha_c, _ = _shallow_threshold(COLD + p, eps)
    vs = _oscillating_ramp(alpha_c, p)
    dt = 0.02
    ref = ShapeModel("clamped", eps, KNOTS, vs[0], ShapeSpec(model="shallow"), bending_time_s=0.177)
    for k, v in enumerate(vs):
        ref.advance(v, dt, (k + 1) * dt)
    for run in (2, 5, 11):
        lazy = ShapeModel("clamped", eps, KNOTS, vs[0], ShapeSpec(model="shallow"), bending_time_s=0.177)
        built = []
        for k0 in range(0, len(vs), run):
            chunk = [(v, dt, (k + 1) * dt) for k, v in enumerate(vs[k0 : k0 + run], start=k0)]
            lazy.advance_steps(chunk, lambda k: built.append(k))
        assert [e[1] for e in lazy.report.events] == [e[1] for e in ref.report.events]
        assert lazy.report.events[0][0] == ref.report.events[0][0] > 60 * dt  # lost on the same step, past the ramp
        assert sum(k not in built for k in range(len(vs))) > 0.4 * len(vs)  # most steps were not built
        assert lazy.report.events[0][2] == pytest.approx(ref.report.events[0][2], abs=1e-12)
        assert lazy.state.distance(ref.state) < 1e-9
        assert lazy.report.snaps == ref.report.snaps == 1


def test_keeps_branch_is_a_proof():
    """Whenever ShallowBranch.keeps_branch says the branch survives kbar v, tracking v keeps it;
    it says so for most steps of a slow ramp, and never past the threshold."""
    eps = 0.012
    p = top_hat(0.7)(KNOTS)
    alpha_c, _ = _shallow_threshold(COLD + p, eps)
    b = ShallowBranch("clamped", eps, KNOTS)
    b.start(np.full(KNOTS.size, COLD), up=True)
    proven = 0
    for v in _oscillating_ramp(alpha_c, p, 200)[:160]:
        kept = b.keeps_branch(v)
        st = b.track(v)
        if kept:
            proven += 1
            assert st is not None
        if st is None:
            break
    assert proven > 60
    assert not b.keeps_branch(COLD + 1.01 * alpha_c * p)


def test_world_samples_between_solves_match_a_solve_per_step():
    """A world solving lazily against the same world solving at every step (QS_SOLVE_INTERVAL_S
    tiny): exact samples equal the truth then; samples between solves are interpolated to well
    under a micrometre; the temperature is the same but for the light falling on a shape up to
    one projector image old (a few mK)."""
    import sim.world as world_module

    sc = _scene()
    img = np.zeros((1080, 1920), np.uint8)
    img[:, 700:1300] = 90
    img.setflags(write=False)
    worlds = []
    for interval in (world_module.QS_SOLVE_INTERVAL_S, 1e-9):
        saved = world_module.QS_SOLVE_INTERVAL_S
        world_module.QS_SOLVE_INTERVAL_S = interval
        try:
            w = World(sc)
        finally:
            world_module.QS_SOLVE_INTERVAL_S = saved
        w.set_projector_image(img)
        samples = []
        for k in range(1, 60):
            w.advance_to(k * 0.02)
            samples.append(w.sample(exact=(k % 5 == 0)))
        w.advance_to(1.3)
        worlds.append((w, samples))
    (lazy, s_lazy), (every, s_every) = worlds
    assert lazy.solves < 0.4 * every.solves
    err = {True: 0.0, False: 0.0}
    for a, b in zip(s_lazy, s_every):
        assert b.exact
        err[a.exact] = max(err[a.exact], float(np.abs(a.truth().xy_mm - b.truth().xy_mm).max()))
        np.testing.assert_allclose(a.truth().temp_c, b.truth().temp_c, rtol=0, atol=5e-3)
    print(f"\nlazy vs per-step world: exact samples {err[True]:.1e} mm, interpolated {err[False]:.1e} mm")
    assert err[True] < 1e-7 and err[False] < 2e-5  # mm (the exact ones differ through the mK temperature difference)
    assert abs(lazy.energy().residual_j) < 1e-12 * lazy.energy().absorbed_j


# -- the thermal backdrop ------------------------------------------------------------------------------


def _mask_along(w: World, on: np.ndarray, level: int) -> np.ndarray:
    """A projector image lighting the stations ``on`` along the world's true shape, 0.3 mm margin."""
    tr = w.truth()
    out = np.zeros((1080, 1920), np.uint8)
    draw_mask(on, tr.xy_mm, 0.5 * w.band_width_mm + 0.3, w.optics.projector.world_to_pixel, out, value=level)
    out.setflags(write=False)
    return out


def test_backdrop_on_blocks_equals_the_thermal_map_relaxed_per_image():
    """The backdrop kept on the projector's blocks and mapped to the thermal pixels only when
    asked for is the first-order lag of every image's blurred thermal-pixel map (the direct
    construction, written out here), to float32 round-off; with shadow_tolerance_mm = 0 the
    shadow is cut again whenever the cells move, as the direct construction does."""
    import cv2

    from sim.background_light import background_irradiance
    from sim.projected_image import ProjectedImage
    from sim.world import Backdrop, thermal_backdrop

    sc = scene_from_mapping({}, "test.yaml")
    w = World(sc)
    ref_bd = thermal_backdrop(sc, w.optics, w.band_width_mm)
    bd = Backdrop(ref_bd.points_mm, ref_bd.sigma_px / sc.thermal.background_heating.spread_mm,
                  sc.thermal.background_heating, w.band_width_mm, shadow_tolerance_mm=0.0, tolerance_k=0.0)
    held = Backdrop(ref_bd.points_mm, ref_bd.sigma_px / sc.thermal.background_heating.spread_mm,
                    sc.thermal.background_heating, w.band_width_mm, shadow_tolerance_mm=0.0, tolerance_k=0.02)
    assert ref_bd.tolerance_k == pytest.approx(0.1 * sc.thermal.settings.netd_k)
    heating = sc.thermal.background_heating
    s = w.station_s
    masks = [_mask_along(w, np.abs(s) < 0.35, 255), _mask_along(w, (np.abs(s) < 0.35) & (np.abs(s) > 0.1), 120),
             _mask_along(w, np.abs(s) > 0.3, 200)]
    proj = w.optics.projector
    cells = w._cells_mm
    moved = cells + np.array([0.0, 0.04])  # the strip 40 um higher: a new shadow
    events = [(0.0, masks[0], cells), (0.7, masks[1], cells), (1.9, None, cells), (2.5, masks[2], moved),
              (4.0, masks[0], moved)]
    queries = [0.3, 0.7, 1.2, 2.2, 3.3, 6.0, 30.0]
    # the direct construction: each image's map on the thermal pixels, relaxed in float64
    rise = np.zeros(ref_bd.points_mm.shape[:2])
    target = np.zeros_like(rise)
    t_prev = 0.0
    expected, got = [], []
    timeline = sorted([(ev[0], 0, ev) for ev in events] + [(t, 1, None) for t in queries], key=lambda x: x[:2])
    for t, kind, ev in timeline:
        decay = math.exp(-(t - t_prev) / heating.time_constant_s)
        rise = target + (rise - target) * decay
        t_prev = t
        if kind == 0:
            _, image, centres = ev
            if image is None:
                target = np.zeros_like(rise)
                bd.set_light(t, None, proj, centres)
                held.set_light(t, None, proj, centres)
            else:
                p = ProjectedImage(image, w.light)
                bg = background_irradiance(p, proj, centres, w.band_width_mm)
                e = bg.at_world(ref_bd.points_mm).astype(np.float32)
                e = cv2.GaussianBlur(e, (0, 0), ref_bd.sigma_px, borderType=cv2.BORDER_REPLICATE)
                target = e.astype(np.float64) * heating.gain_k_per_w_m2
                bd.set_light(t, p, proj, centres)
                held.set_light(t, p, proj, centres)
        else:
            expected.append(rise.copy())
            got.append(bd.rise_k(t))
            # a map handed out again is within its tolerance of the exact one
            assert float(np.abs(held.rise_k(t) - rise).max()) <= 0.02 + 2e-6 * max(1.0, float(rise.max()))
    peak = max(float(e.max()) for e in expected)
    assert peak > 0.5  # K: the backdrop does heat
    for e, g in zip(expected, got):
        assert g.dtype == np.float32 and g.shape == e.shape
        np.testing.assert_allclose(g, e, rtol=0, atol=2e-6 * peak)
    # only the pixels near the lit margins (the blur's reach) are computed; the rest stay 0
    assert np.count_nonzero(got[-1]) < 0.6 * got[-1].size and np.all(got[-1] >= 0.0)
    # the held map was handed out again at least once (slow relaxation between 6 s and 30 s
    # moves it by more than 0.02 K; between closer queries it does not)
    t0 = 40.0
    first = held.rise_k(t0)
    again = held.rise_k(t0 + 0.05)
    assert np.array_equal(again, first) and held._made[1] is held._map[1]  # handed out again
    exact = bd.rise_k(t0 + 0.05)
    assert 0.0 < float(np.abs(again - exact).max()) <= 0.02


def test_backdrop_shadow_is_cut_again_only_beyond_its_tolerance():
    from sim.projected_image import ProjectedImage
    from sim.world import SHADOW_TOLERANCE_MM, Backdrop

    sc = scene_from_mapping({}, "test.yaml")
    w = World(sc)
    assert isinstance(w.backdrop, Backdrop) and w.backdrop.shadow_tolerance_mm == SHADOW_TOLERANCE_MM == 0.01
    img = ProjectedImage(_mask_along(w, np.abs(w.station_s) < 0.35, 255), w.light)
    bd = w.backdrop
    proj = w.optics.projector
    cells = w._cells_mm.copy()
    bd.set_light(0.0, img, proj, cells)
    first = bd._shadow
    bd.set_light(0.1, img, proj, cells + 0.6 * SHADOW_TOLERANCE_MM)
    assert bd._shadow is first  # within the tolerance: the same shadow
    assert not bd.needs_new_shadow(cells + 0.6 * SHADOW_TOLERANCE_MM, tol_mm=0.05)
    bd.set_light(0.2, img, proj, cells + 1.5 * SHADOW_TOLERANCE_MM)
    assert bd._shadow is not first
    np.testing.assert_array_equal(bd._shadow_ref, cells + 1.5 * SHADOW_TOLERANCE_MM)


def test_projector_image_keeps_the_lit_box_it_carries():
    """An image from the projector's show() (sim.projected_image.read_only_copy) carries its lit box;
    the world takes that box instead of scanning the 1080 x 1920 image again, and the light it
    samples is the light of the box's pixels."""
    from sim.projected_image import lit_box, read_only_copy

    w = World(_scene())
    img = np.zeros((1080, 1920), np.uint8)
    img[500:560, 600:1400] = 200
    shown = read_only_copy(img)
    w.set_projector_image(shown)
    assert w._projected.lit_box is shown.lit_box_px  # (a scan would make a new tuple)
    assert w._projected.lit_box == lit_box(np.asarray(img)) == (500, 560, 600, 1400)
    plain = World(_scene())
    plain.set_projector_image(img.copy())
    w.advance_to(0.5)
    plain.advance_to(0.5)
    np.testing.assert_array_equal(w.heat.temp_c, plain.heat.temp_c)
