"""Driving a sweep's points on Dask (dask.distributed) and keeping each row as it finishes.

Without a scheduler address a :class:`distributed.LocalCluster` of worker processes (one
thread each: a point is a CPU-bound Python task, and the simulator's kernels are not
thread-safe to share) runs on this machine; with one (``tcp://HOST:PORT``, or a scheduler file
written by ``dask scheduler --scheduler-file F``) the same tasks go to that cluster. Each
point is one task (:func:`labctl.sweep.points.run_point`) that carries its base files as text.
When a worker dies, the scheduler hands its tasks to another; a task that kills every worker
it lands on (distributed's ``allowed-failures``) becomes a failed row. Rows are written by the
driver as they arrive (:mod:`labctl.sweep.store`), so a killed driver loses no finished point.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from labctl.progress import Progress
from labctl.sweep import store
from labctl.sweep.points import PointTask, run_point, tasks_of

log = logging.getLogger(__name__)


@dataclass
class SweepOutcome:
    """What a run of ``labctl sweep`` did: points in the sweep, already done before (resume),
    run now, failed among all rows, and the dashboard address (None without one)."""

    total: int
    skipped: int
    ran: int
    failed: int
    dashboard: str | None


def open_client(scheduler: str | None, workers: int | None):
    """(client, cluster): a Client of the scheduler at ``scheduler`` (an address or a scheduler
    file), or of a new LocalCluster of ``workers`` processes (default: the cores)."""
    from distributed import Client, LocalCluster

    if scheduler:
        if os.path.isfile(scheduler):
            return Client(scheduler_file=scheduler), None
        return Client(scheduler), None
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0")
    return Client(cluster), cluster


def _scheduler_has_bokeh() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def dashboard_address(client) -> str | None:
    """The Dask dashboard's address, if the scheduler serves one (its status pages need bokeh
    on the scheduler's machine; without it the address serves only /health and /metrics)."""
    try:
        if "dashboard" not in client.scheduler_info().get("services", {}):
            return None
        if not client.run_on_scheduler(_scheduler_has_bokeh):
            return None
        return client.dashboard_link
    except Exception:  # noqa: BLE001 - a missing dashboard is not an error
        return None


def _failed_row(task: PointTask, reason: str) -> dict[str, Any]:
    from labctl._version import __version__

    row: dict[str, Any] = {"point": task.index, "point_id": task.point_id, **task.values}
    for fig in task.figures:
        row[fig.name] = None
        if fig.theory:
            row[f"{fig.name}.theory"] = None
    row.update(status=f"failed: {reason}", model=task.model, labctl_version=__version__, seed=None,
               sample_seed=task.sample_seed, wall_s=None)
    return row


def run_sweep(sweep, out: str | Path, *, scheduler: str | None = None, workers: int | None = None,
              resume: bool = False, stream: TextIO | None = None) -> SweepOutcome:
    """Run every point of ``sweep`` that has no part in ``out`` yet; returns the outcome.

    ``workers`` applies to the local cluster only (an existing cluster has its own). The plan
    and the cluster are logged (logger ``labctl.sweep.runner``); the points' progress is a
    :class:`labctl.progress.Progress` on ``stream`` (default stderr)."""
    out = Path(out)
    store.prepare(out, sweep, resume=resume)
    tasks = tasks_of(sweep)
    done = store.done_ids(out)
    todo = [t for t in tasks if t.point_id not in done]
    skipped = len(tasks) - len(todo)
    log.info("sweep %s: %d points (%s), %d already done, %d to run", sweep.name, len(tasks), sweep.model, skipped,
             len(todo))
    dashboard = None
    if todo:
        progress = Progress(len(tasks), f"sweep {sweep.name}", unit="point", stream=stream)
        progress.set(skipped)
        dashboard = _run_tasks(todo, out, scheduler, workers, progress)
    store.write_results(out)
    table = store.read_table(out)
    failed = sum(1 for s in table.column("status").to_pylist() if s != "ok") if table.num_rows else 0
    return SweepOutcome(len(tasks), skipped, len(todo), failed, dashboard)


def _run_tasks(todo: list[PointTask], out: Path, scheduler: str | None, workers: int | None,
               progress: Progress) -> str | None:
    from distributed import as_completed

    client, cluster = open_client(scheduler, workers)
    try:
        n_workers = len(client.scheduler_info().get("workers", {}))
        where = f"scheduler {client.scheduler.address}" if scheduler else "a local cluster"
        log.info("on %s with %d worker(s)", where, n_workers)
        dashboard = dashboard_address(client)
        if dashboard:
            log.info("dashboard: %s", dashboard)
        futures = {client.submit(run_point, t, key=f"labctl-sweep-{t.point_id}", pure=False): t for t in todo}
        failed = 0
        try:
            for future in as_completed(futures):
                task = futures.pop(future)
                try:
                    row = future.result()
                except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the point kept killing workers
                    row = _failed_row(task, f"{type(exc).__name__}: {' '.join(str(exc).split())}")
                store.write_part(out, row)
                failed += row["status"] != "ok"
                progress.update(1, f"{failed} failed")
                future.release()
        except BaseException:
            progress.close(finished=False)
            raise
        else:
            progress.close()
        finally:
            if futures:
                client.cancel(list(futures))
        return dashboard
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
