"""The theory-only scene's closed loop (examples/scenes/theory_only.yaml, nothing rendered):
speed, where the CPU goes per tick, and the snaps.

    python bench/theory_only.py [--repeats N] [--protocol FILE] [--scene FILE]

Each repeat runs the built-in central-70% hysteresis protocol in this process (the loop
``labctl sim --scene examples/scenes/theory_only.yaml --quiet`` runs, start-up excluded) and
reports the realtime factor (simulated s per wall s) and the process CPU per tick
(``time.process_time``: steadier than wall time on a shared machine), medians of the
repeats, with a per-stage CPU breakdown of one tick: the world (heat steps, quasi-static
shape solves, the rod while a snap runs, the light on the strip), truth perception (its
shape measures, labctl.perception.measure_shape, apart), the pipeline (kbar reconstruction,
target temperatures, safety, the rest of decide), the projector mask, the projector call
(and the station light handed to it instead of the mask, sim.world.World.set_station_light)
and the loop's own bookkeeping (status, sinks, clock). The stages are timed by wrapping the
methods in ``time.process_time`` counters (one counter per call: a few microseconds each,
included in the stage they wrap). ``--calls`` also counts the Python-level calls per tick
(cProfile, one more run): with ~1 us of interpreter and numpy dispatch each, their number is
the floor of the tick's CPU.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine  # noqa: E402

SCENE = ROOT / "examples" / "scenes" / "theory_only.yaml"


class _Counters:
    """process_time accumulated per stage; nested stages are subtracted from their parent."""

    def __init__(self):
        self.cpu_s: dict[str, float] = {}
        self._stack: list[list] = []

    def wrap(self, obj, name: str, stage: str) -> None:
        fn = getattr(obj, name)
        counters = self

        def timed(*a, **k):
            frame = [stage, time.process_time(), 0.0]
            counters._stack.append(frame)
            try:
                return fn(*a, **k)
            finally:
                counters._stack.pop()
                dt = time.process_time() - frame[1]
                counters.cpu_s[stage] = counters.cpu_s.get(stage, 0.0) + dt - frame[2]
                if counters._stack:
                    counters._stack[-1][2] += dt

        setattr(obj, name, timed)


def run_once(scene_path: Path, protocol_path: Path | None, stages: bool):
    from labctl.cli import _experiment as X
    from labctl.protocol import load_protocol
    from sim.devices import SimRig
    from sim.scene import load_scene

    scene = load_scene(scene_path)
    from labctl.loop import Rig

    protocol = load_protocol(protocol_path or X.default_protocol_path())
    sim_rig = SimRig(scene)
    rig = Rig(scene.name, sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close)
    truth = X.truth_perception_for(scene, sim_rig)
    counters = _Counters()
    if stages:
        w = sim_rig.world
        for name in ("advance_to", "solve", "set_projector_image", "set_station_light"):
            if hasattr(w, name):
                counters.wrap(w, name, {"advance_to": "world heat", "solve": "world shape"}.get(name, "world light"))
        counters.wrap(w.heat, "step", "world heat")
        counters.wrap(w._shape, "advance", "world rod (snaps)")  # (advance_steps hands the rod's steps to it)
        for cam in (sim_rig.visible, sim_rig.thermal):
            counters.wrap(cam, "latest", "acquire")
        counters.wrap(sim_rig.projector, "show", "projector")
        if hasattr(sim_rig.projector, "show_station_light"):
            counters.wrap(sim_rig.projector, "show_station_light", "projector")
        orig_build = X.build_pipeline
        import labctl.pipeline as pipeline_module

        modules = [(pipeline_module, name, stage) for name, stage in (
            ("reconstruct_kbar", "pipeline kbar"), ("evaluate", "pipeline safety"))
            if hasattr(pipeline_module, name)]
        import sim.truth_perception as truth_module

        if hasattr(truth_module, "measure_shape"):
            modules.append((truth_module, "measure_shape", "truth shape measures"))
        for mod, name, stage in modules:
            counters.wrap(mod, name, stage)

        def build(*a, **k):
            p = orig_build(*a, **k)
            counters.wrap(p, "step", "pipeline rest")
            if p.perceive is not None:
                counters.wrap(p, "perceive", "truth perception")
            counters.wrap(p._canvas, "draw", "mask")
            if hasattr(p, "_target_temperature"):
                counters.wrap(p, "_target_temperature", "pipeline target T")
            if hasattr(p, "station_light"):
                counters.wrap(p, "station_light", "projector")
            return p

        X.build_pipeline = build
    else:
        orig_build = None
        modules = []
    originals = [(mod, name, getattr(mod, name)) for mod, name, _ in modules]
    try:
        cpu0, wall0 = time.process_time(), time.perf_counter()
        result = X.run_experiment(protocol, rig, sim_rig.calibration, scene.geometry, ambient_c=scene.heat.ambient_c,
                                  status=False, truth_perception=truth)
        cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        if orig_build is not None:
            X.build_pipeline = orig_build
        for mod, name, fn in originals:
            setattr(mod, name, fn)
    return result, cpu, wall, counters.cpu_s, sim_rig.world


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scene", type=Path, default=SCENE)
    ap.add_argument("--protocol", type=Path, default=None)
    ap.add_argument("--calls", action="store_true", help="also count the Python-level calls per tick (cProfile)")
    args = ap.parse_args()
    print(machine("scipy"))
    rtf, cpu_tick = [], []
    for r in range(args.repeats):
        result, cpu, wall, _, world = run_once(args.scene, args.protocol, stages=False)
        rtf.append(result.duration_s / wall)
        cpu_tick.append(cpu / result.ticks)
        snaps = ", ".join(f"{d} {a:+.3f}" for _, a, d, _ in result.snaps)
        print(f"run {r}: {result.ticks} ticks, {result.duration_s:.1f} s simulated, realtime {rtf[-1]:.1f}x, "
              f"CPU {1e3 * cpu_tick[-1]:.3f} ms/tick (realtime by CPU {result.duration_s / cpu:.0f}x); "
              f"heat steps {world.steps / result.ticks:.2f}/tick, shape solves {world.solves / result.ticks:.2f}/tick; "
              f"snaps {snaps}")
    print(f"median: realtime {statistics.median(rtf):.1f}x, CPU {1e3 * statistics.median(cpu_tick):.3f} ms/tick "
          f"(500x needs {1e3 * 0.111 / 500:.3f} ms/tick)")
    result, cpu, wall, stages, _ = run_once(args.scene, args.protocol, stages=True)
    n = result.ticks
    print(f"\nper-stage CPU per tick (one instrumented run, {1e3 * cpu / n:.3f} ms/tick with the counters):")
    accounted = 0.0
    for name, s in sorted(stages.items(), key=lambda kv: -kv[1]):
        accounted += s
        print(f"  {name:22s} {1e3 * s / n:7.3f} ms")
    print(f"  {'loop and rest':22s} {1e3 * (cpu - accounted) / n:7.3f} ms")
    if args.calls:
        import cProfile
        import pstats

        prof = cProfile.Profile()
        prof.enable()
        result = run_once(args.scene, args.protocol, stages=False)[0]
        prof.disable()
        calls = sum(v[1] for v in pstats.Stats(prof).stats.values())
        print(f"\nPython-level calls per tick (cProfile): {calls / result.ticks:.0f}")


if __name__ == "__main__":
    main()
