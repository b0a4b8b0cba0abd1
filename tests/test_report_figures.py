"""The report's figures, checked on the figure objects (the artists drawn, their data and
boxes), not on pixels: the theory's threshold lines at the published values, a morphing
programme drawn against its route, transition labels that do not overprint, legends off the
data, FFC periods marked where the camera froze, and the timing axis reaching the tick period.

References: PHYSICS.md's shallow theory for a clamped arch at eps = 1.2 %: a centred top-hat
of width 0.7 snaps at alpha_c = 21.51 sqrt(eps) = 2.357/L ("2.36/L ideal, 3.02/L with a 1 mm
keep-out" as the rig applies it); the binarised mode-1 pattern's critical point is at
14.45 sqrt(eps) = 1.583/L (examples/protocols/continuous_switching.yaml).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from labctl.config import Section, parse_yaml_text
from labctl.protocol import parse_protocol
from labctl.recording import SessionReader
from labctl.report import data as D
from labctl.report import figures as F
from labctl.report import load_session
from tests.report_sessions import make_hysteresis_session

REPO = Path(__file__).resolve().parents[1]
SQRT_EPS = math.sqrt(0.012)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    return make_hysteresis_session(tmp_path_factory.mktemp("figures") / "session.h5")


@pytest.fixture()
def data(session):
    return load_session(session.path)


def _theory_x(lines) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {}
    for ln in lines:
        _, kind, _i, _a = ln.get_gid().split(":")
        out.setdefault(kind, []).append(float(ln.get_xdata()[0]))
    return {k: sorted(v) for k, v in out.items()}


def test_hysteresis_draws_the_theory_thresholds_of_the_arch_that_ran(data):
    fig, parts = F.draw_hysteresis(data)
    xs = _theory_x(l for l in parts["theory_lines"] if l.axes is parts["axes"][0])
    # the ideal threshold coincides with the realisable one on the snap-down side: one line for both
    assert xs["ideal+realisable"] == pytest.approx([21.51 * SQRT_EPS], abs=0.005)
    assert xs["ideal"] == pytest.approx([-21.51 * SQRT_EPS], abs=0.005)
    assert xs["realisable"] == pytest.approx([-3.02], abs=0.01)
    lo, hi = parts["axes"][0].get_xlim()
    assert lo < -3.02 and hi > 2.357  # every line is inside the axis
    assert any("theory" in t.get_text() for t in parts["axes"][0].get_legend().get_texts())


def test_hysteresis_theory_follows_the_scene_eps_not_the_protocol(data):
    # an arch of eps 0.02 (as a scene snapshot would say): alpha_c scales with sqrt(eps)
    other = dataclasses.replace(data, arch={"eps": 0.02, "bc": "clamped", "from": "the session's scene"},
                                _theory=None)
    ths, note = D.theory(other)
    ideal = sorted(t.alpha_per_L for t in ths if t.kind == "ideal")
    assert ideal == pytest.approx([-21.51 * math.sqrt(0.02), 21.51 * math.sqrt(0.02)], rel=0.003)
    assert "eps 0.02" in note and "scene" in note


def _continuous_switching(data):
    """The synthetic session's ticks driven by examples/protocols/continuous_switching.yaml's
    programme: alpha ramps to 3 on profile 0, is held while the weights morph to profile 1,
    and ramps down."""
    text = (REPO / "examples/protocols/continuous_switching.yaml").read_text()
    proto = parse_protocol(Section(parse_yaml_text(text), "continuous_switching.yaml"))
    n = data.n_ticks
    third = n // 3
    alpha = np.concatenate([np.linspace(0, 3, third), np.full(third, 3.0), np.linspace(3, 0, n - 2 * third)])
    w1 = np.concatenate([np.zeros(third), np.linspace(0, 1, third), np.ones(n - 2 * third)])
    seg = np.concatenate([np.full(third, 1), np.full(third, 3), np.full(n - 2 * third, 5)]).astype(np.int32)
    ticks = dict(data.ticks, alpha_per_L=alpha.astype(np.float32), segment=seg,
                 weights=np.stack([1 - w1, w1], axis=1).astype(np.float32))
    return dataclasses.replace(data, ticks=ticks, protocol=proto,
                               arch={"eps": 0.012, "bc": "clamped", "from": "the protocol"}, _theory=None)


def test_a_morphing_programme_is_drawn_against_its_route_not_one_alpha(data):
    cs = _continuous_switching(data)
    assert F.weights_vary(cs)
    fig, parts = F.draw_hysteresis(cs)
    route = parts["axes"][0]
    (lc,) = route.collections
    xy = np.concatenate([seg for seg in lc.get_segments()])
    # the held-alpha morph runs from (3, 0) to (0, 3): the points are spread along both axes
    assert xy[:, 0].max() == pytest.approx(3.0, abs=1e-3) and xy[:, 1].max() == pytest.approx(3.0, abs=1e-3)
    assert np.ptp(xy[:, 0]) > 2.9 and np.ptp(xy[:, 1]) > 2.9
    held = np.flatnonzero(cs["alpha_per_L"] == 3.0)
    assert np.unique(np.round(xy[held[1:-1], 0], 3)).size > 10  # not one x for the whole morph
    # each profile's thresholds on its own axis: vertical lines for profile 0, horizontal for profile 1
    vert = {ln.get_gid() for ln in parts["theory_lines"] if np.ptp(ln.get_xdata()) == 0 and
            ln.get_gid().split(":")[2] == "0"}
    horiz = [ln for ln in parts["theory_lines"] if ln.get_gid().split(":")[2] == "1"]
    xs0 = sorted(float(g.rsplit(":", 1)[1]) for g in vert if g.split(":")[1].startswith("ideal"))
    assert xs0 == pytest.approx([-14.45 * SQRT_EPS, 14.45 * SQRT_EPS], abs=0.005)
    assert horiz and all(np.ptp(ln.get_ydata()) == 0 for ln in horiz)
    # the progress panel: one x per tick, increasing through the programme
    prog_line = parts["axes"][1].lines[0]
    assert np.all(np.diff(prog_line.get_xdata()) >= 0)


def _boxes_overlap(a, b) -> bool:
    return not (a.x1 <= b.x0 or b.x1 <= a.x0 or a.y1 <= b.y0 or b.y1 <= a.y0)


def test_transition_labels_never_overprint(data):
    # three transitions on neighbouring ticks of the down state (h and alpha nearly equal):
    # their labels start at nearly the same place
    ev = data["events"].copy()
    ev[:] = 0
    ev[60], ev[61], ev[62] = 8, 4, 8
    assert np.isfinite(data["centre_height_L"][60:63]).all()
    close = dataclasses.replace(data, ticks=dict(data.ticks, events=ev))
    fig, parts = F.draw_hysteresis(close)
    labels = parts["snap_labels"]
    first = [t for t in labels if t.axes is parts["axes"][0]]
    assert len(first) == 3  # the measured panel labels those with a measured alpha before them
    assert [t.get_text().split("\n")[0] for t in first] == ["continuous up", "continuous down", "continuous up"]
    boxes = F.label_boxes(fig, labels)
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not _boxes_overlap(boxes[i], boxes[j]), (labels[i].get_text(), labels[j].get_text())


def test_kymograph_legend_is_off_the_data_and_ffc_periods_are_marked(session, data):
    T = np.where(data["temp_valid"], data["temp_c"], np.nan)
    fig, parts = F.draw_kymograph(data, T, "T", "T (C)", "inferno")
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    legend_box = parts["legend"].get_window_extent(r)
    assert not _boxes_overlap(legend_box, parts["ax"].get_window_extent(r))
    labels = [t.get_text() for t in parts["legend"].get_texts()]
    assert "thermal FFC" in labels and "snap down" in labels
    with SessionReader(session.path) as rd:
        frozen = rd.tick_field("thermal_frozen")[:data.n_ticks].astype(bool)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], frozen.astype(int), [0]])))
    want = [f"ffc:{a}:{b - 1}" for a, b in zip(edges[::2], edges[1::2])]
    assert want and [p.get_gid() for p in parts["ffc_patches"]] == want
    t = data.t_s
    for p, (a, b) in zip(parts["ffc_patches"], zip(edges[::2], edges[1::2] - 1)):
        x0, x1 = p.get_x(), p.get_x() + p.get_width()  # axvspan: a Rectangle in data x
        assert x0 < t[a] and x1 > t[b]  # the shading covers the frozen ticks
    note = " ".join(t.get_text() for t in fig.texts)
    assert "flat-field correction" in note and "T was not measured" in note


def test_kymograph_without_ffc_has_no_ffc_strip(data):
    ticks = dict(data.ticks, thermal_frozen=np.zeros(data.n_ticks, bool),
                 thermal_ffc_state=np.full(data.n_ticks, 3, np.uint8))
    quiet = dataclasses.replace(data, ticks=ticks)
    fig, parts = F.draw_kymograph(quiet, quiet["temp_c"].astype(float), "T", "T (C)", "inferno")
    assert parts["ffc_ax"] is None and parts["ffc_patches"] == []


def test_timing_axis_reaches_the_tick_period(data):
    fig, parts = F.draw_timing(data)
    period_ms = 1e3 * float(np.median(np.diff(data.t_s)))
    assert period_ms == pytest.approx(111.0, abs=0.5)
    ax = parts["budget"]
    assert ax.get_ylim()[0] == 0 and ax.get_ylim()[1] >= period_ms
    flat = [ln for ln in ax.lines if np.ptp(ln.get_ydata()) == 0 and ln.get_ydata()[0] == pytest.approx(period_ms)]
    assert flat and "tick period 111 ms" in [t.get_text() for t in ax.get_legend().get_texts()]
