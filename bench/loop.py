"""Speed against error of the whole closed loop: ``labctl sim`` end to end, per scene choice.

    python bench/loop.py [--quick] [--repeats N] [--only NAME ...] [--checkout DIR ...] [--record]

Each row runs ``labctl sim PROTOCOL --scene SCENE --quiet --summary-json F`` in a fresh
process (so imports, start-up and the theory's predictions are paid as a user pays them) and
reads its summary. Speed: the real-time factor (simulated seconds per wall second, rendering
and perception included: issue 6 asks for >= 10) and process CPU per tick / the 111 ms tick
period (steadier than the wall-clock factor on a shared machine), medians of ``--repeats``
runs; the pipeline's median and p99 compute per tick. Error: the protocol amplitudes at the
snaps against the shallow theory's thresholds as the rig can apply them (``labctl sim
--dry-run``: +2.357/L down; -3.015/L up, heating only with the 1 mm clamp keep-out), the kbar
tracking error in holds, and for the cheaper scene choices the shift of each snap from the
lab-rig row (the cheaper choice's error against the full model on the same protocol).

With ``--checkout DIR`` (repeatable) each row is run with every checkout's own interpreter
(``DIR/.venv/bin/python -m labctl`` from DIR), the checkouts alternating within each repeat so
that they share the machine's load; the table has a row per scene choice and checkout.
``--record`` adds ``--out`` (a session file in a temporary folder: the recorder's threads, the
HDF5 writes and the allocator settings a recording process runs with).

The default protocol is the built-in central-70% hysteresis loop (~494 s simulated, about a
minute and a half per run); ``--quick`` uses bench/protocols/central70_fast.yaml (ramps five
times faster: ~170 s, more thermal lag, the same theory).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench._common import machine  # noqa: E402

FAST_PROTOCOL = ROOT / "bench" / "protocols" / "central70_fast.yaml"

#: scene choices, as overrides of the default scene (the lab's rig); the first is the reference
CONFIGS: dict[str, dict] = {
    "lab-rig": {},
    "no-stray-light": {"visible": {"rendering": {"stray_background": 0.0, "stray_strip": 0.0}}},
    "max-dt-50ms": {"world": {"max_dt_s": 0.05}},
    "coarse-model": {"shape": {"n_modes": 32}, "heat": {"n_cells": 100}},
}

DESCRIPTIONS = {
    "lab-rig": "default scene (examples/scenes/default.yaml)",
    "no-stray-light": "visible.rendering.stray_* = 0",
    "max-dt-50ms": "world.max_dt_s 0.05 (default 0.02)",
    "coarse-model": "shape.n_modes 32, heat.n_cells 100 (64, 200)",
}


def _theory(protocol: Path | None) -> tuple[float, float]:
    """The realisable shallow thresholds (down, up) in 1/L for the protocol's first profile."""
    from labctl.cli import _experiment as X
    from labctl.cli import _predictions
    from labctl.protocol import load_protocol

    proto = load_protocol(protocol or X.default_protocol_path())
    pred = _predictions.predictions(proto)[0]["realisable"]
    return pred["positive"]["alpha_per_L"], pred["negative"]["alpha_per_L"]


def run_once(protocol: Path | None, overrides: dict, workdir: Path, tag: str, checkout: Path = ROOT,
             record: bool = False) -> dict:
    """One ``labctl sim`` process on the default scene with ``overrides``; its summary dict.
    checkout: the source tree whose interpreter (``.venv/bin/python``, else this one) runs it."""
    scene = workdir / f"{tag}.yaml"
    scene.write_text(yaml.safe_dump({"version": 1, "kind": "scene", "name": tag, **overrides}))
    summary = workdir / f"{tag}.json"
    python = checkout / ".venv" / "bin" / "python"
    cmd = [str(python) if python.exists() else sys.executable, "-m", "labctl", "sim", "--scene", str(scene),
           "--quiet", "--summary-json", str(summary)]
    if protocol is not None:
        cmd.insert(4, str(protocol))
    if record:
        cmd += ["--out", str(workdir / f"{tag}.h5"), "--overwrite"]
    done = subprocess.run(cmd, cwd=checkout, capture_output=True, text=True)
    (workdir / f"{tag}.h5").unlink(missing_ok=True)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(summary.read_text())


def _snap(summary: dict, direction: str) -> float | None:
    alphas = [s["alpha"] for s in summary["snaps"] if s["direction"] == direction]
    return alphas[0] if len(alphas) == 1 else None


def _fmt(x: float | None, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n", 1)[0])
    ap.add_argument("--quick", action="store_true", help="the fast-ramp protocol (~170 s simulated)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", nargs="+", choices=sorted(CONFIGS), help="run only these rows")
    ap.add_argument("--checkout", action="append", type=Path,
                    help="a source tree to run (repeatable; default: this one)")
    ap.add_argument("--record", action="store_true", help="record each run (--out)")
    args = ap.parse_args()
    checkouts = [c.resolve() for c in args.checkout] if args.checkout else [ROOT]
    protocol = FAST_PROTOCOL if args.quick else None
    names = [n for n in CONFIGS if not args.only or n in args.only]
    down_theory, up_theory = _theory(protocol)

    print(f"## closed loop, labctl sim {protocol.relative_to(ROOT) if protocol else '(built-in protocol)'}")
    print(machine("scipy", "cv2"))
    print(f"theory as the rig applies it: down +{down_theory:.3f}/L, up {up_theory:.3f}/L; "
          f"medians of {args.repeats} runs{'; recorded (--out)' if args.record else ''}\n")
    print("| scene choice | checkout | realtime factor | CPU per tick / period | pipeline median / p99 ms | "
          "snap down alpha (vs theory) | snap up alpha (vs theory) | shift from lab-rig (down, up) | "
          "kbar rms in holds /L |")
    print("|---|---|---|---|---|---|---|---|---|")
    reference: dict[Path, tuple[float | None, float | None]] = {}  # each checkout's lab-rig snaps
    with tempfile.TemporaryDirectory(prefix="labctl-bench-loop-") as tmp:
        for name in names:
            runs: dict[Path, list[dict]] = {c: [] for c in checkouts}
            for k in range(args.repeats):
                for j, c in enumerate(checkouts):
                    runs[c].append(run_once(protocol, CONFIGS[name], Path(tmp), f"{name}-{j}-{k}", c, args.record))
            for c in checkouts:
                _row(name, c, runs[c], down_theory, up_theory, reference)
                if name == "lab-rig" and c not in reference:
                    reference[c] = _snaps(name, runs[c])


def _snaps(name: str, runs: list[dict]) -> tuple[float | None, float | None]:
    # runs are seeded: the snaps are the same in every repeat (checked, not assumed)
    snaps = {(_snap(r, "down"), _snap(r, "up")) for r in runs}
    if len(snaps) != 1:
        raise SystemExit(f"{name}: repeats disagree on the snaps {snaps}: the run is not deterministic")
    return snaps.pop()


def _row(name: str, checkout: Path, runs: list[dict], down_theory: float, up_theory: float,
         reference: dict) -> None:
    rf = statistics.median(r["realtime_factor"] for r in runs)
    cpu = statistics.median(r["cpu_per_tick_over_period"] for r in runs)
    med = statistics.median(r["tick_compute_ms"]["median"] for r in runs)
    p99 = statistics.median(r["tick_compute_ms"]["p99"] for r in runs)
    down, up = _snaps(name, runs)
    ref = reference.get(checkout)
    shift = "-"
    if ref is not None and name != "lab-rig" and None not in (down, up, *ref):
        shift = f"{down - ref[0]:+.3f}, {up - ref[1]:+.3f}"
    rms = statistics.median(r["tracking_error_kbar_rms"] for r in runs)
    down_s = "-" if down is None else f"{down:+.3f} ({100 * (down / down_theory - 1):+.1f}%)"
    up_s = "-" if up is None else f"{up:+.3f} ({100 * (up / up_theory - 1):+.1f}%)"
    print(f"| {name}: {DESCRIPTIONS[name]} | {checkout} | {rf:.2f}x | {cpu:.3f} | {med:.2f} / {p99:.1f} | "
          f"{down_s} | {up_s} | {shift} | {_fmt(rms, '.3f')} |", flush=True)


if __name__ == "__main__":
    main()
