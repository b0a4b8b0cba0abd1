"""Why the simulated loop differs from theory: run a protocol closed-loop on a scene and read
the world's truth at every tick (docs/loop.md, "Why the simulated loop is wider than theory").

    python bench/loop_causes.py [PROTOCOL] [--scene SCENE] [--json OUT]

The controller sees only the simulated cameras (as ``labctl sim``); this script also keeps,
per tick, the world's true kbar(s) at the pipeline's stations. At each snap of the world (its
shallow branch lost, the rod takes over) it takes the true kbar profile of the last tick
before the snap and asks the shallow theory (sim.shallow.analyse) for that pattern's
threshold. That splits "the rig realised a different pattern" (the realised pattern's own
threshold differs from the ideal profile's) from "lag" (the programme alpha runs ahead of the
amplitude actually realised).

Printed per world snap: t_s, programme alpha; the realised pattern's amplitude as the
least-squares amplitude A on the protocol's profile (the pipeline's "measured amplitude", here
from the truth) and its peak-to-peak; the realised pattern's shallow threshold in the same
two units (A_c = A * ptp_c / ptp: the amplitude on the profile at which the realised pattern,
scaled uniformly, loses the state); its transition type; and its modal content alpha_0,
alpha_1 (1/L). For a run without a world snap (a continuous transition) the same is printed
at the tick where the true centre height changes sign.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# run as a script, bench/ comes first on sys.path and bench/sim.py would shadow the sim package
sys.path[:] = [str(ROOT)] + [p for p in sys.path if Path(p or ".").resolve() != ROOT / "bench"]
from bench._common import machine  # noqa: E402


class TruthSink:
    """Keeps, per tick, the programme alpha, the pipeline's measured amplitude and the world's
    truth at the pipeline's stations (kbar 1/L, temperature C, centre height mm, world snaps)."""

    def __init__(self, sim_rig, stations: np.ndarray):
        self.sim_rig = sim_rig
        self.s = np.asarray(stations, dtype=float)
        self.rows: list[dict] = []

    def tick(self, k, out, timing, vis, th) -> None:
        # Read the heat model and the shape as last solved, without asking the world to solve
        # (World.shape would solve at this tick, an extra solve the run would not otherwise make).
        world = self.sim_rig.world
        shape = world._shape
        kbar = np.interp(self.s, world.knots, world.kbar_nodes())
        temp = world.heat.temp_at_mm((self.s + 0.5) * world.length_mm)
        self.rows.append({"t_s": out.t_s, "alpha": out.alpha_per_L, "alpha_measured": out.alpha_measured_per_L,
                          "weights": np.array(out.weights, dtype=float), "kbar": kbar, "temp": temp,
                          "valid": np.array(out.kbar_valid, dtype=bool),
                          "temp_measured": np.array(out.temp_c, dtype=float),
                          "target_kbar": np.array(out.target_kbar_per_L, dtype=float),
                          "h_mm": shape.state.centre_height * world.length_mm,
                          "world_snaps": shape.report.snaps, "model": shape.report.in_use,
                          "lit_fraction": float(np.mean(out.lit)), "lit": np.array(out.lit, dtype=bool),
                          "target_temp": np.array(out.target_temp_c, dtype=float),
                          "track_found": bool(out.track.found), "track_valid": int(np.sum(out.track.valid)),
                          "temp_valid": int(np.sum(out.temp_valid)), "h_measured_L": float(out.centre_height_L),
                          "registration_drift_px": float(out.registration_drift_px)})

    def close(self) -> None:
        pass


def ls_amplitude(kbar: np.ndarray, q: np.ndarray) -> float:
    """Least-squares amplitude a of kbar ~ c + a q (q the profile blend at the stations)."""
    m = np.column_stack([np.ones_like(q), q])
    return float(np.linalg.lstsq(m, kbar, rcond=None)[0][1])


def analyse_realised(s: np.ndarray, kbar: np.ndarray, q: np.ndarray, bc: str, eps: float,
                     imperfection_per_L: float) -> dict:
    """The shallow theory of the realised pattern kbar(s) (imperfection removed)."""
    from labctl import profiles as P
    from sim.shallow import analyse
    from sim.shallow_projection import project

    pattern = kbar - imperfection_per_L * np.sin(2 * np.pi * s)
    ptp = float(np.ptp(pattern))
    amp = ls_amplitude(pattern, q)
    prof = P.from_samples(s, pattern)
    res = analyse(prof, bc, eps)
    th = res.threshold
    proj = project(prof, bc, 8)
    out = {"ptp": ptp, "A": amp, "alpha0": float(ptp * proj.a[0]), "alpha1": float(ptp * proj.a[1]),
           "ptp_c": None, "A_c": None, "transition": None, "opposes": res.extras.get("opposes")}
    if th is not None:
        out.update(ptp_c=float(th.alpha), A_c=float(amp * th.alpha / ptp), transition=th.transition.value)
    # The antisymmetric part alone (the stations are mirror-symmetric): for an odd profile
    # (mode 1) this is what the rig realised of it, the even rest being what the rig added.
    odd = 0.5 * (pattern - pattern[::-1])
    from bench.loop_steady import state_jump

    out["jump"] = state_jump(s, pattern, bc, eps)
    out["odd_fraction"] = float(np.ptp(odd) / ptp)
    out["odd_A_c"] = out["odd_transition"] = None
    if np.ptp(odd) > 0.1 * ptp:
        th_odd = analyse(P.from_samples(s, odd), bc, eps).threshold
        if th_odd is not None:
            out["odd_A_c"] = float(ls_amplitude(odd, q) * th_odd.alpha / np.ptp(odd))
            out["odd_transition"] = th_odd.transition.value
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("protocol", nargs="?", help="protocol file (default: the built-in central-70%% loop)")
    ap.add_argument("--scene", help="scene file (default: examples/scenes/default.yaml)")
    ap.add_argument("--json", help="write the events as JSON here")
    ap.add_argument("--rows-out", help="write every tick's programme alpha, true kbar, measured-station mask, "
                                       "lit stations and true centre height here (.npz)")
    ap.add_argument("--profiles-out", help="write the realised kbar at each event as YAML profile files "
                                           "with this prefix (for labctl theory --profile-file)")
    args = ap.parse_args(argv)

    import cv2

    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.loop import Loop, Rig
    from labctl.protocol import load_protocol
    from sim.devices import SimRig
    from sim.scene import default_scene, load_scene

    cv2.setNumThreads(1)
    proto_path = Path(args.protocol) if args.protocol else X.default_protocol_path()
    protocol = load_protocol(proto_path)
    scene = load_scene(args.scene) if args.scene else default_scene()
    sim_rig = SimRig(scene)
    rig = Rig(scene.name, sim_rig.visible, sim_rig.thermal, sim_rig.projector, sim_rig.clock, sim_rig.close,
              info={"backend": "sim", "scene": scene.name})
    # as labctl sim builds it (run_experiment): the cameras' stated exposure offsets included
    pipeline = X.build_pipeline(protocol, sim_rig.calibration, scene.geometry, rig.projector.size_px,
                                ambient_c=scene.heat.ambient_c, exposure_offsets_s=X.exposure_offsets(rig))
    s = np.asarray(pipeline.stations, dtype=float)
    profiles = _predictions.profiles_at(protocol, s)  # (n_profiles, n)
    sink = TruthSink(sim_rig, s)
    result = Loop(rig, pipeline, sinks=(sink,)).run()
    rows = sink.rows
    print(machine())
    print(f"{proto_path.name} on {args.scene or 'default scene'}: {result.exit_status}, {result.ticks} ticks; "
          f"pipeline snaps: " + (", ".join(f"{d} at alpha {a:+.3f}" for _, a, d, _ in result.snaps) or "none")
          + f"; world snaps {sim_rig.world.report.snaps}")
    summary = result.summary()
    print("transitions: " + (", ".join(f"{r['kind']} {r['direction']} at alpha {r['alpha']:+.3f} (t {r['t_s']:.1f} s)"
                                       for r in summary["transitions"]) or "none")
          + f"; final state {summary['final_state']}")

    events = []
    for i in range(1, len(rows)):
        snap = rows[i]["world_snaps"] > rows[i - 1]["world_snaps"]
        crossing = np.sign(rows[i]["h_mm"]) != np.sign(rows[i - 1]["h_mm"])
        if snap or (crossing and rows[i - 1]["model"] != "rod" and not any(
                e["kind"] == "world snap" and rows[i]["t_s"] - e["t_s"] < 5.0 for e in events)):
            j = i - 1  # the last tick on the old branch
            q = rows[j]["weights"] @ profiles
            real = analyse_realised(s, rows[j]["kbar"], q, protocol.bc, scene.eps, scene.imperfection_per_L)
            valid = rows[j]["valid"]
            events.append({"kind": "world snap" if snap else "sign change", "t_s": rows[j]["t_s"],
                           "A_valid": ls_amplitude(rows[j]["kbar"][valid], q[valid]),
                           "n_valid": int(valid.sum()),
                           "valid_s_range": [float(s[valid].min()), float(s[valid].max())] if valid.any() else None,
                           "alpha": rows[j]["alpha"], "alpha_measured": rows[j]["alpha_measured"],
                           "h_mm_before": rows[j]["h_mm"], "lit_fraction": rows[j]["lit_fraction"],
                           "max_temp_c": float(rows[j]["temp"].max()),
                           "edge_temp_c": [float(rows[j]["temp"][0]), float(rows[j]["temp"][-1])], **real})
            if args.profiles_out:
                p = Path(f"{args.profiles_out}{len(events)}.yaml")
                pat = rows[j]["kbar"] - scene.imperfection_per_L * np.sin(2 * np.pi * s)
                p.write_text(json.dumps({"s": s.tolist(), "p": pat.tolist()}) + "\n")
    if args.rows_out:
        np.savez_compressed(args.rows_out, s=s, t_s=[r["t_s"] for r in rows], alpha=[r["alpha"] for r in rows],
                            kbar=np.array([r["kbar"] for r in rows]), valid=np.array([r["valid"] for r in rows]),
                            lit_fraction=[r["lit_fraction"] for r in rows], h_mm=[r["h_mm"] for r in rows],
                            weights=np.array([r["weights"] for r in rows]), profiles=profiles,
                            temp=np.array([r["temp"] for r in rows]),
                            temp_measured=np.array([r["temp_measured"] for r in rows]),
                            target_kbar=np.array([r["target_kbar"] for r in rows]),
                            lit=np.array([r["lit"] for r in rows]),
                            target_temp=np.array([r["target_temp"] for r in rows]),
                            track_found=[r["track_found"] for r in rows], track_valid=[r["track_valid"] for r in rows],
                            temp_valid=[r["temp_valid"] for r in rows],
                            h_measured_L=[r["h_measured_L"] for r in rows],
                            registration_drift_px=[r["registration_drift_px"] for r in rows])
    for e in events:
        a_c = "n/a" if e["A_c"] is None else f"{e['A_c']:+.3f}"
        ptp_c = "n/a" if e["ptp_c"] is None else f"{e['ptp_c']:.3f}"
        print(f"{e['kind']}: t {e['t_s']:.1f} s, programme alpha {e['alpha']:+.3f}/L, pipeline measured "
              f"{e['alpha_measured']:+.3f}/L; true pattern: A {e['A']:+.3f}/L "
              f"(on the valid stations {e['A_valid']:+.3f}/L), ptp {e['ptp']:.3f}/L, "
              f"alpha0 {e['alpha0']:+.3f}, alpha1 {e['alpha1']:+.3f}; its threshold A_c {a_c}/L "
              f"(ptp {ptp_c}/L, {e['transition']}); lit {e['lit_fraction']:.2f}, "
              f"T max {e['max_temp_c']:.1f} C, ends {e['edge_temp_c'][0]:.1f}/{e['edge_temp_c'][1]:.1f} C; "
              f"{e['n_valid']} valid stations, s in {e['valid_s_range']}; "
              f"mode-0 amplitude / sqrt(eps) at its threshold "
              + ("n/a" if e["jump"] is None else f"{e['jump'][0]:+.2f} -> {e['jump'][1]:+.2f}")
              + ("" if e["odd_A_c"] is None else f"; its odd part alone: A_c {e['odd_A_c']:+.3f}/L "
                 f"({e['odd_transition']}, ptp {e['odd_fraction']:.2f} of the whole)"))
    if args.json:
        Path(args.json).write_text(json.dumps({"protocol": str(proto_path), "scene": args.scene,
                                               "pipeline_snaps": result.snaps,
                                               "transitions": summary["transitions"],
                                               "final_state": summary["final_state"],
                                               "world_snaps": sim_rig.world.report.snaps,
                                               "events": events}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
