"""One point of a sweep: a self-contained task and the function that runs it.

A :class:`PointTask` carries everything a worker needs (the base files as text, the point's
values, the figures to keep), so a worker on another machine needs labctl installed and
nothing else. :func:`run_point` turns it into one row of the table; it never raises for a
point that fails (the row says ``failed: reason``), so one bad point does not stop a study.

The model is one field (:data:`POINT_MODELS`: name -> runner). A runner takes the point's
validated inputs and returns (output, model label, seed): the output is the mapping the
figures' paths point into, the label says in the table which model produced the row.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from typing import Any, Callable

from labctl._version import __version__
from labctl.sweep.spec import Figure, apply_point, check_point_data, get_path, parse_path


@dataclass(frozen=True)
class PointTask:
    """Point ``index`` of a sweep: ``model`` (spec.MODELS), ``base`` ({"protocol": text,
    "scene": text} or {"theory": query}), ``names`` (the base files' names, for messages),
    ``values`` (parameter path -> value), ``figures``, ``point_id`` and ``sample_seed``."""

    index: int
    point_id: str
    model: str
    base: dict
    names: dict
    values: dict
    figures: tuple[Figure, ...]
    sample_seed: int | None = None


def tasks_of(sweep) -> list[PointTask]:
    """Every point of a :class:`labctl.sweep.spec.Sweep` as a task, in order."""
    from labctl.sweep.spec import base_texts

    base = base_texts(sweep)
    names = {"protocol": sweep.protocol_name, "scene": sweep.scene_name}
    return [PointTask(i, sweep.point_id(i), sweep.model, base, names, dict(p), sweep.figures, sweep.sample_seed)
            for i, p in enumerate(sweep.points)]


def _run_sim(inputs, truth: bool) -> tuple[dict, str, int]:
    """A simulated run of a protocol on a scene, perceiving the rendered frames or (truth) the
    world's ground truth: the summary ``labctl sim --summary-json`` writes."""
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.cli.sim import _world_report
    from labctl.loop import Rig
    from sim.devices import SimRig
    from sim.truth_perception import TruthPerception

    protocol, scene = inputs
    sim_rig = SimRig(scene)
    rig = Rig(scene.name, sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close,
              info={"backend": "sim", "scene": scene.name})
    perceive = (lambda cal, geo, cfg: TruthPerception(sim_rig, cal, geo, cfg)) if truth else None
    result = X.run_experiment(protocol, rig, sim_rig.calibration, scene.geometry, ambient_c=scene.heat.ambient_c,
                              status=False, truth_perception=perceive)
    summary = result.summary()
    summary["theory"] = _predictions.predictions(protocol)
    summary["world"] = _world_report(sim_rig)
    return summary, f"{'sim-truth' if truth else 'sim-perception'}/{summary['world']['model']}", scene.seed


def _run_sim_perception(inputs) -> tuple[dict, str, int]:
    """A full simulated run: rendered frames, perception, the loop."""
    return _run_sim(inputs, truth=False)


def _run_sim_truth(inputs) -> tuple[dict, str, int]:
    """The loop on the world's truth: nothing rendered (sim.truth_perception)."""
    return _run_sim(inputs, truth=True)


def _run_theory(args) -> tuple[dict, str, None]:
    """``labctl theory --json`` of the query."""
    from labctl.cli import theory as T

    profile = T._load_profile(args)
    result = T.METHODS[args.method](profile, args.bc, args.eps, args)
    return result.to_json(), f"theory/{args.method}", None


#: model name -> runner(validated inputs) -> (output, model label, seed or None)
POINT_MODELS: dict[str, Callable[[Any], tuple[dict, str, int | None]]] = {
    "sim-perception": _run_sim_perception,
    "sim-truth": _run_sim_truth,
    "theory": _run_theory,
}


def figure_value(value: Any) -> Any:
    """A figure as a table cell: numbers as float, text and true/false as they are, null for
    absent or non-finite, anything structured as its JSON text."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, float)):
        return float(value) if math.isfinite(value) else None
    return json.dumps(value, sort_keys=True)


def run_point(task: PointTask) -> dict[str, Any]:
    """Run one point; its row: point, point_id, the parameters, the figures (and NAME.theory
    for those with a theory path), status ("ok" or "failed: reason"), model, labctl_version,
    seed, sample_seed, wall_s."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"point": task.index, "point_id": task.point_id, **task.values}
    output: dict | None = None
    model = task.model
    seed = None
    try:
        data = apply_point(task.base, task.values)
        inputs = check_point_data(task.model, data, task.names.get("protocol") or "protocol",
                                  task.names.get("scene") or "scene")
        if task.model != "theory":
            seed = inputs[1].seed
        output, model, seed = POINT_MODELS[task.model](inputs)
        status = "ok"
        if task.model != "theory" and output.get("exit_status") != "completed":
            status = f"failed: the run ended {output.get('exit_status')}: {output.get('message')}"
    except Exception as exc:  # noqa: BLE001 - a point's failure is a row, not the study's end
        status = f"failed: {type(exc).__name__}: {' '.join(str(exc).split())}"
    for fig in task.figures:
        row[fig.name] = figure_value(get_path(output, parse_path(fig.path, filters=True))) if output else None
        if fig.theory:
            row[f"{fig.name}.theory"] = (figure_value(get_path(output, parse_path(fig.theory, filters=True)))
                                         if output else None)
    row.update(status=status, model=model, labctl_version=__version__, seed=seed, sample_seed=task.sample_seed,
               wall_s=round(time.perf_counter() - t0, 4))
    return row
