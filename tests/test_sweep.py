"""labctl sweep: sweep files, Dask (a local cluster and a separately started one), the table,
killed workers and drivers, and the report (issue 19).

Theory points (a fraction of a second each) carry the Dask tests; one small sweep of very
short simulated runs checks the sim-perception model end to end. No timing assertions.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("distributed")
pytest.importorskip("pyarrow")

from labctl.cli import main  # noqa: E402
from labctl.errors import ConfigError  # noqa: E402
from labctl.sweep import store  # noqa: E402
from labctl.sweep.runner import run_sweep  # noqa: E402
from labctl.sweep.spec import get_path, load_sweep, parse_path, set_path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
#: how long any wait in these tests may take before it counts as hung (not a timing assertion)
HUNG_S = 240.0

THEORY_SWEEP = """\
name: theory-grid
base:
  model: theory
  theory: {{profile: rect, width: 0.7, bc: clamped, eps: 0.012, method: nonlinear}}
parameters:
  grid:
    theory.eps: {eps}
    theory.width: {width}
figures:
  alpha: threshold.alpha
  alpha_per_sqrt_eps: threshold.alpha_per_sqrt_eps
  transition: threshold.transition
"""
EPS_24 = "[0.008, 0.012, 0.02]"
WIDTH_8 = "[0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]"
EPS_4 = "[0.008, 0.012, 0.02, 0.03]"
WIDTH_12 = "[0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0]"

SHORT_PROTOCOL = """\
protocol: short
profiles: [{name: rect, width: 0.7}]
program:
  - {hold: 0.5}
  - {ramp_to: 1.5, rate: 1.0}
  - {hold: 1.0}
"""


def write_theory_sweep(folder: Path, eps: str = EPS_24, width: str = WIDTH_8) -> Path:
    path = folder / "sweep.yaml"
    path.write_text(THEORY_SWEEP.format(eps=eps, width=width))
    return path


def comparable(table):
    """The table without the columns that depend on where and when a point ran."""
    return table.drop_columns(["wall_s"])


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The 24-point theory sweep on a LocalCluster of 2 processes: (sweep file, DIR, table)."""
    folder = tmp_path_factory.mktemp("sweep_ref")
    path = write_theory_sweep(folder)
    out = folder / "out"
    outcome = run_sweep(load_sweep(path), out, workers=2)
    assert (outcome.total, outcome.ran, outcome.failed) == (24, 24, 0)
    return path, out, store.read_table(out)


# -- sweep files ------------------------------------------------------------------------------


def test_paths_set_and_select():
    assert parse_path("protocol.program[3].rate", filters=False) == ("protocol", "program", 3, "rate")
    steps = parse_path("snaps[direction=up].alpha", filters=True)
    data = {"snaps": [{"direction": "down", "alpha": 2.3}, {"direction": "up", "alpha": -3.0}]}
    assert get_path(data, steps) == -3.0
    assert get_path({"snaps": []}, steps) is None
    with pytest.raises(ValueError):
        parse_path("snaps[direction=up]", filters=False)
    base = {"program": [{"hold": 1}]}
    set_path(base, ("program", 0, "hold"), 2.0)
    set_path(base, ("limits", "max_temp_c"), 70.0)
    assert base == {"program": [{"hold": 2.0}], "limits": {"max_temp_c": 70.0}}
    with pytest.raises(ValueError, match="the list has 1 entries"):
        set_path(base, ("program", 4, "hold"), 1.0)


def test_grid_points_and_seeded_random(tmp_path):
    sweep = load_sweep(write_theory_sweep(tmp_path))
    assert len(sweep.points) == 24 and sweep.parameters == ("theory.eps", "theory.width")
    assert sweep.points[1] == {"theory.eps": 0.008, "theory.width": 0.4}  # the last path varies fastest
    rnd = tmp_path / "random.yaml"
    text = ("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  random:\n    n: 5\n    seed: SEED\n"
            "    ranges:\n      theory.width: [0.3, 0.9]\n      theory.bc: {choices: [clamped, pinned]}\n"
            "figures: [threshold.alpha]\n")
    rnd.write_text(text.replace("SEED", "3"))
    a, b = load_sweep(rnd), load_sweep(rnd)
    assert a.points == b.points and a.sample_seed == 3
    assert all(0.3 <= p["theory.width"] <= 0.9 and p["theory.bc"] in ("clamped", "pinned") for p in a.points)
    rnd.write_text(text.replace("SEED", "4"))
    assert load_sweep(rnd).points != a.points


BAD_SWEEPS = [
    # (sweep file text, field named, value named)
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    scene.material.clamp_conductanc_w_k: [1.0e-3]\n"
     "figures: [ticks]\n", "parameters.scene.material.clamp_conductanc_w_k", "0.001"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    protocol.program[7].rate: [0.1]\nfigures: [ticks]\n",
     "parameters.protocol.program[7].rate", "0.1"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    strip.eps: [0.01]\nfigures: [ticks]\n",
     "parameters.grid.strip.eps", "'strip.eps'"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    scene.strip.eps: []\nfigures: [ticks]\n",
     "parameters.grid.scene.strip.eps", "[]"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid: {}\nfigures: [ticks]\n", "parameters.grid", "{}"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    scene.strip.eps: [0.012, -0.01]\nfigures: [ticks]\n",
     "parameters.scene.strip.eps (point 1)", "-0.01"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    scene.heat.scheme: [tr-bdf2, leapfrog]\n"
     "figures: [ticks]\n", "parameters.scene.heat.scheme (point 1)", "'leapfrog'"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    protocol.program[1].rate: [0.5, -1]\n"
     "figures: [ticks]\n", "parameters.protocol.program[1].rate (point 1)", "-1.0"),
    ("base: {protocol: p.yaml}\nparameters:\n  grid:\n    scene.seed: [0]\nfigures: [tiks]\n", "figures[0]", "'tiks'"),
    ("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  grid:\n    theory.width: [0.5, 1.5]\n"
     "figures: [threshold.alpha]\n", "parameters.theory.width (point 1)", "1.5"),
    ("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  grid:\n    theory.bc: [clamped, glued]\n"
     "figures: [threshold.alpha]\n", "parameters.theory.bc (point 1)", "'glued'"),
    ("base: {theory: {profile: rect, width: 0.7}}\nparameters:\n  grid:\n    theory.width: [0.5]\n"
     "figures: {alpha: threshold.alfa}\n", "figures.alpha: unknown figure: threshold has alpha, alpha_per_sqrt_eps",
     "'threshold.alfa'"),
    ("base: {protocol: p.yaml, scene: ../scenes/theory_only.yaml}\nparameters:\n  grid:\n    scene.seed: [0]\n"
     "figures: [ticks]\n", "visible.render", "False"),
]


@pytest.mark.parametrize("text, field, value", BAD_SWEEPS)
def test_bad_sweep_files_fail_before_any_task(tmp_path, capsys, monkeypatch, text, field, value):
    folder = tmp_path / "sweeps"
    folder.mkdir()
    (folder / "p.yaml").write_text(SHORT_PROTOCOL)
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    (scenes / "theory_only.yaml").write_text((REPO / "examples/scenes/theory_only.yaml").read_text())
    bad = folder / "bad.yaml"
    bad.write_text(text)
    started = []
    import labctl.sweep.runner as R

    monkeypatch.setattr(R, "open_client", lambda *a, **k: started.append(a) or pytest.fail("a cluster started"))
    out = tmp_path / "out"
    assert main(["sweep", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0, err
    assert field in err and f"(got {value})" in err, err
    assert ("bad.yaml" in err) or ("theory_only.yaml" in err), err
    assert not out.exists() and not started


def test_example_sweeps_validate():
    for path in sorted((REPO / "examples/sweeps").glob("*.yaml")):
        sweep = load_sweep(path)
        assert len(sweep.points) >= 12, path


# -- Dask ----------------------------------------------------------------------------------------


class ExternalCluster:
    """``dask scheduler`` and ``dask worker`` processes on 127.0.0.1, started and stopped here."""

    def __init__(self, folder: Path, n_workers: int):
        self.file = folder / "scheduler.json"
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
        self.scheduler = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--dashboard-address", ":0",
             "--scheduler-file", str(self.file)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.workers: list[subprocess.Popen] = []
        deadline = time.monotonic() + HUNG_S
        while not self.file.exists():
            assert self.scheduler.poll() is None, "dask scheduler exited"
            assert time.monotonic() < deadline, "dask scheduler did not start"
            time.sleep(0.1)
        for _ in range(n_workers):
            self.workers.append(subprocess.Popen(
                [str(BIN / "dask"), "worker", "--scheduler-file", str(self.file), "--host", "127.0.0.1",
                 "--nthreads", "1", "--no-nanny", "--no-dashboard"], env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from distributed import Client

        with Client(scheduler_file=str(self.file)) as client:
            client.wait_for_workers(n_workers, timeout=HUNG_S)

    def stop(self) -> None:
        for proc in [*self.workers, self.scheduler]:
            if proc.poll() is None:
                proc.terminate()
        for proc in [*self.workers, self.scheduler]:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def wait_for_parts(out: Path, n: int, done: threading.Event | subprocess.Popen) -> int:
    deadline = time.monotonic() + HUNG_S
    while True:
        k = len(store.done_ids(out))
        finished = done.is_set() if isinstance(done, threading.Event) else done.poll() is not None
        if k >= n or finished:
            return k
        assert time.monotonic() < deadline, "the sweep made no progress"
        time.sleep(0.01)


def test_local_table_is_tidy(reference):
    path, out, table = reference
    assert table.num_rows == 24
    assert table.column("point").to_pylist() == list(range(24))
    assert set(table.column("status").to_pylist()) == {"ok"}
    assert set(table.column("model").to_pylist()) == {"theory/nonlinear"}
    cols = set(table.column_names)
    assert {"theory.eps", "theory.width", "alpha", "alpha_per_sqrt_eps", "transition", "labctl_version",
            "seed", "sample_seed"} <= cols
    # PHYSICS.md / docs/theory.md: the clamped centred top-hat 0.7 at eps 1.2% thresholds at
    # 21.5 sqrt(eps) = 2.36/L (nonlinear 2.355/L); 1% tolerance
    row = next(r for r in table.to_pylist() if r["theory.eps"] == 0.012 and r["theory.width"] == 0.7)
    assert row["alpha"] == pytest.approx(2.36, rel=0.01)
    assert store.read_table(out).equals(table)  # the parts are the truth; results.parquet the same rows
    import pyarrow.parquet as pq

    assert pq.read_table(out / store.RESULTS).equals(table)


def test_external_cluster_same_table_and_a_killed_worker(tmp_path, reference):
    path, _, ref = reference
    cluster = ExternalCluster(tmp_path, 2)
    try:
        out = tmp_path / "external"
        assert main(["sweep", str(path), "--out", str(out), "--scheduler", str(cluster.file)]) == 0
        assert comparable(store.read_table(out)).equals(comparable(ref))

        # a larger sweep, with one worker SIGKILLed while points are in flight
        (tmp_path / "big").mkdir()
        big = write_theory_sweep(tmp_path / "big", EPS_4, WIDTH_12)
        out2 = tmp_path / "killed"
        finished = threading.Event()
        result = {}

        def drive():
            try:
                result["outcome"] = run_sweep(load_sweep(big), out2, scheduler=str(cluster.file))
            finally:
                finished.set()

        driver = threading.Thread(target=drive)
        driver.start()
        at_kill = wait_for_parts(out2, 2, finished)
        cluster.workers[0].send_signal(signal.SIGKILL)
        driver.join(HUNG_S)
        assert not driver.is_alive()
        assert at_kill < 48, "the sweep finished before the worker could be killed"
        outcome = result["outcome"]
        assert (outcome.total, outcome.failed) == (48, 0)
        table = store.read_table(out2)
        assert table.column("point").to_pylist() == list(range(48))
        assert set(table.column("status").to_pylist()) == {"ok"}
        # the killed worker's points were re-run elsewhere, with the same results
        local = tmp_path / "big_local"
        run_sweep(load_sweep(big), local, workers=1)
        assert comparable(table).equals(comparable(store.read_table(local)))
    finally:
        cluster.stop()


def test_resume_after_killing_the_driver(tmp_path, capsys):
    path = write_theory_sweep(tmp_path, EPS_4, WIDTH_12)
    out = tmp_path / "out"
    driver = subprocess.Popen([str(BIN / "labctl"), "sweep", str(path), "--out", str(out), "--workers", "1"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for_parts(out, 3, driver)
    finally:
        os.killpg(driver.pid, signal.SIGKILL)  # the driver and its local cluster's processes
        driver.wait()
    parts = {p.name: p.stat().st_mtime_ns for p in (out / store.PARTS).glob("*.parquet")}
    assert 3 <= len(parts) < 48, "the sweep finished before the driver could be killed"

    assert main(["sweep", str(path), "--out", str(out)]) == 2  # without --resume DIR is not reused
    assert "--resume" in capsys.readouterr().err
    assert main(["sweep", str(path), "--out", str(out), "--resume", "--workers", "1"]) == 0
    said = capsys.readouterr().err  # the plan is a diagnostic (logging, stderr)
    assert f"48 points (theory), {len(parts)} already done, {48 - len(parts)} to run" in said, said
    after = {p.name: p.stat().st_mtime_ns for p in (out / store.PARTS).glob("*.parquet")}
    assert len(after) == 48
    assert all(after[name] == mtime for name, mtime in parts.items())  # the finished points were not re-run
    table = store.read_table(out)
    assert table.column("point").to_pylist() == list(range(48))
    assert set(table.column("status").to_pylist()) == {"ok"}
    assert main(["sweep", str(path), "--out", str(out), "--resume"]) == 0
    assert "48 already done, 0 to run" in capsys.readouterr().err

    other = tmp_path / "other.yaml"
    other.write_text(path.read_text().replace("0.008", "0.009"))
    assert main(["sweep", str(other), "--out", str(out), "--resume"]) == 2
    assert "different sweep" in capsys.readouterr().err


def test_simulated_runs(tmp_path):
    (tmp_path / "p.yaml").write_text(SHORT_PROTOCOL)
    path = tmp_path / "sim.yaml"
    path.write_text("""\
name: short-runs
base:
  model: sim-perception
  protocol: p.yaml
parameters:
  points:
    - {scene.seed: 0, "protocol.program[2].hold": 0.5}
    - {scene.seed: 7, "protocol.program[2].hold": 1.5}
figures:
  duration_s: duration_s
  final_state: final_state
  world_model: world.model
  up_alpha: {path: "snaps[direction=up].alpha", theory: "theory[0].realisable.negative.alpha_per_L"}
""")
    out = tmp_path / "out"
    outcome = run_sweep(load_sweep(path), out, workers=2)
    assert (outcome.total, outcome.failed) == (2, 0)
    rows = store.read_table(out).to_pylist()
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert [r["seed"] for r in rows] == [0, 7]  # the scene's seed, as set by the sweep
    assert all(r["model"] == f"sim-perception/{r['world_model']}" for r in rows)
    assert [r["final_state"] for r in rows] == ["up", "up"]  # alpha 1.5/L is below the 2.36/L threshold
    assert rows[0]["up_alpha"] is None  # no snap: a null figure, not a failure
    # the protocol's hold, as set by the sweep: 1 s longer (to a tick, 0.111 s)
    assert rows[1]["duration_s"] - rows[0]["duration_s"] == pytest.approx(1.0, abs=0.12)
    # _predictions.realisable_thresholds: the way back of the top-hat 0.7 at 1.2% with a 1 mm
    # keep-out is at -3.02/L (1%)
    assert rows[0]["up_alpha.theory"] == pytest.approx(-3.02, rel=0.01)

    pytest.importorskip("matplotlib")
    from labctl.sweep.report import render_report

    files = render_report(out)
    assert {f.name for f in files} >= {"duration_s.png", "duration_s.csv", "up_alpha.png"}


def test_report_heat_maps(reference, capsys):
    pytest.importorskip("matplotlib")
    _, out, _ = reference
    assert main(["sweep", "report", str(out)]) == 0
    names = {Path(line).name for line in capsys.readouterr().out.split()}
    assert {"alpha.png", "alpha.csv", "transition.png"} <= names
    csv = (out / "report" / "alpha.csv").read_text().splitlines()
    assert csv[0].split(",")[:3] == ["theory.eps", "theory.width", "alpha"] and len(csv) == 25
    with pytest.raises(ConfigError):
        load_sweep(out / "missing.yaml")


def test_truth_runs_render_nothing_and_say_so(tmp_path):
    (tmp_path / "p.yaml").write_text(SHORT_PROTOCOL)
    path = tmp_path / "truth.yaml"
    path.write_text("""\
name: truth-runs
base:
  model: sim-truth
  protocol: p.yaml
parameters:
  points:
    - {scene.seed: 0}
figures: [final_state, world.model]
""")
    out = tmp_path / "out"
    outcome = run_sweep(load_sweep(path), out, workers=1)
    rows = store.read_table(out).to_pylist()
    assert (outcome.total, outcome.failed) == (1, 0) and rows[0]["status"] == "ok"
    assert rows[0]["model"].startswith("sim-truth/") and rows[0]["final_state"] == "up"


def test_the_theory_figure_keys_are_those_of_theory_json():
    """The keys a theory sweep's figures are checked against are those every
    ``labctl theory --json`` result has (a result with no threshold keeps them all)."""
    import math

    from labctl.sweep.spec import THEORY_KEYS, THEORY_NESTED_KEYS
    from sim.theory_result import TheoryResult

    out = TheoryResult("clamped", 0.012, "shallow", "p", None, math.nan, math.nan, math.nan).to_json()
    nested = {k: tuple(v) for k, v in out.items() if isinstance(v, dict)}
    assert nested == THEORY_NESTED_KEYS and set(out) <= set(THEORY_KEYS)
