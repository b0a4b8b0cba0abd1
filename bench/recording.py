"""Session recording throughput per frame compression setting.

    python bench/recording.py                 # every setting, 8 s runs, 3 repeats (~5 min)
    python bench/recording.py --quick         # 4 s runs, 1 repeat
    python bench/recording.py --settings blosc-zstd-1,none --seconds 20

Three measurements per setting (one compression for every frame stream), medians over repeats:

0. the codec on each kind of frame (visible mono8, thermal float32, bool mask): compression
   ratio and the CPU time to write and read one frame, h5py directly, single-threaded. CPU
   time, unlike wall time, barely depends on what else the machine is running.

1. capacity: 1920 x 1080 mono8 frames handed to a tick stream as fast as the recorder takes
   them (no pacing): the frame rate and MB/s the recorder can absorb at most.
2. the lab workload, paced in real time: a camera thread offers 1920 x 1080 mono8 at 50 fps
   to a free-running stream (bounded queue of 32 frames), and a 9 Hz loop thread computes for
   ~10 ms (numpy), then appends a tick of 16 fields (scalars and 201-station arrays) with a
   1080p visible frame, a 160 x 120 float32 thermal frame and a 1080p bool projector mask.
   Reported: input MB/s (raw bytes handed over), frames dropped, late commits, the loop-side
   cost of append_tick (median / p99 / max), the loop's compute time (p99, to see the
   recorder's interference), the process's peak RSS growth, file size and compression ratio,
   and the time close() + fsync take at the end. The setting "off" runs the same threads
   without a recorder: the baseline for the loop's compute time.

3. region-of-interest frames (``--roi``; ``--roi-only`` runs this alone): 1080p mono8 frames
   written with a region of interest (the blocks of labctl.session.band_blocks within 20.5 px
   of the arch's centreline, what the loop's session keeps, and a whole keyframe every 500
   frames: 10 s at 50 fps) against whole frames: the frame rate the recorder sustains unpaced
   (a tick stream, as the loop's visible frames), and a camera thread offering them at 50 fps
   to a free-running stream (queue of 32): frames written per second and dropped. Each with
   blosc-zstd-1-bitshuffle (the region-of-interest default) and blosc-lz4-bitshuffle.

Frames are synthetic but realistic: a smooth vignetted background, a bright strip band along
an arch and Gaussian noise (sigma 2.5 DN), the noise being what limits lossless compression.
Runs write to --dir (default: the system temp dir) and delete their files. Writes go through
the page cache; the fsync column shows what the disk itself then needs.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import machine as _machine  # noqa: E402
from labctl.recording import SessionWriter, StreamFrame  # noqa: E402
from labctl.recording import schema as S  # noqa: E402

H, W = 1080, 1920
TH_H, TH_W = 120, 160
N_ST = 201
FPS_FREE = 50.0
TICK_HZ = 9.0
POOL = 8
SETTINGS = ("none", "lzf", "gzip-1", "blosc-lz4", "blosc-zstd-1", "blosc-lz4-bitshuffle", "blosc-zstd-1-bitshuffle")




# -- synthetic data --------------------------------------------------------------------------
def arch_centre_row(x: np.ndarray, phase: float) -> np.ndarray:
    """Row of the strip's centreline at column x: a shallow arch, slowly moving with phase."""
    return H * (0.62 - 0.25 * np.sin(np.pi * x / W) * (1 + 0.05 * np.sin(phase)))


def visible_pool(rng: np.random.Generator) -> list[np.ndarray]:
    """POOL mono8 frames: vignetted background + strip band + noise (sigma 2.5 DN)."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float32)
    vignette = 55 + 35 * np.exp(-(((x - W / 2) / (0.7 * W)) ** 2 + ((y - H / 2) / (0.7 * H)) ** 2))
    out = []
    for k in range(POOL):
        centre = arch_centre_row(x[0], 0.8 * k)[None, :]
        band = np.exp(-0.5 * ((y - centre) / 18.0) ** 2)
        img = vignette + 140 * band + rng.normal(0, 2.5, (H, W)).astype(np.float32)
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    return out


def mask_pool() -> list[np.ndarray]:
    """POOL bool masks: lit segments of the band along the arch (what the projector shows)."""
    y, x = np.mgrid[0:H, 0:W]
    out = []
    for k in range(POOL):
        centre = arch_centre_row(x[0].astype(float), 0.8 * k)[None, :]
        on_band = np.abs(y - centre) < 20
        station = (x * N_ST) // W
        lit = ((station + k) % 7) < 3
        out.append(on_band & lit)
    return out


def thermal_pool(rng: np.random.Generator) -> list[np.ndarray]:
    y, x = np.mgrid[0:TH_H, 0:TH_W].astype(np.float32)
    base = 24 + 20 * np.exp(-(((y - 70) / 12) ** 2)) * (0.6 + 0.4 * np.sin(np.pi * x / TH_W))
    return [(base + rng.normal(0, 0.05, base.shape)).astype(np.float32) for _ in range(POOL)]


def tick_fields() -> list[tuple[str, tuple[int, ...], str, str]]:
    f = [("t_loop_s", (), "f8", "s"), ("t_vis_device_s", (), "f8", "s"), ("t_th_device_s", (), "f8", "s"),
         ("vis_counter", (), "i8", "count"), ("th_counter", (), "i8", "count"), ("alpha", (), "f8", "1"),
         ("safety", (), "i4", "code"), ("centre_height_px", (), "f8", "px")]
    f += [("xy_px", (N_ST, 2), "f4", "px"), ("valid", (N_ST,), "bool", "bool"), ("temp_c", (N_ST,), "f4", "degC"),
          ("kbar", (N_ST,), "f4", "1"), ("target_kbar", (N_ST,), "f4", "1"), ("on", (N_ST,), "bool", "bool"),
          ("stage_s", (8,), "f8", "s"), ("modes", (6,), "f8", "1")]
    return f


def tick_values(i: int, rng: np.random.Generator) -> dict:
    v = {}
    for name, shape, dtype, _unit in tick_fields():
        if dtype == "bool":
            v[name] = rng.random(shape) < 0.5
        else:
            v[name] = (rng.random(shape) * 100 if shape else float(i)) if dtype[0] == "f" else np.full(shape, i)
    return v


def stored_bytes(stats: dict) -> float:
    """Raw bytes of the frames the recorder stored (dropped frames excluded)."""
    sizes = {"visible": H * W, "mask": H * W, "visible50": H * W, "thermal": TH_H * TH_W * 4}
    return float(sum(sizes[k] * v.get("frames_written", 0) for k, v in stats["streams"].items()))


def rss_mb() -> float:
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6
    except (OSError, ValueError):
        return float("nan")


def fsync_path(path: Path) -> float:
    t0 = time.perf_counter()
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return time.perf_counter() - t0


# -- 0: the codecs on each kind of frame -------------------------------------------------------
def codec(setting: str, frames: list[np.ndarray], directory: Path) -> tuple[float, float, float]:
    """(compression ratio, CPU ms to write one frame, CPU ms to read one back) for frames of one
    kind written one per chunk with h5py directly (SWMR, flush per frame), single-threaded."""
    import h5py

    path = directory / f"codec-{setting}.h5"
    _used, kwargs = S.resolve_compression(setting)
    shape = frames[0].shape
    with h5py.File(path, "w", libver="latest") as f:
        d = f.create_dataset("f", (0, *shape), frames[0].dtype, maxshape=(None, *shape), chunks=(1, *shape), **kwargs)
        f.swmr_mode = True
        cpu0 = time.process_time()
        for i, fr in enumerate(frames):
            d.resize(i + 1, axis=0)
            d[i] = fr
            f.flush()
        write_ms = (time.process_time() - cpu0) / len(frames) * 1e3
        stored = sum(d.id.get_chunk_info(i).size for i in range(len(frames)))
    with h5py.File(path, "r") as f:
        d = f["f"]
        cpu0 = time.process_time()
        for i in range(len(frames)):
            d[i]
        read_ms = (time.process_time() - cpu0) / len(frames) * 1e3
    path.unlink()
    return sum(fr.nbytes for fr in frames) / stored, write_ms, read_ms


# -- 1: capacity ---------------------------------------------------------------------------
def capacity(setting: str, vis: list[np.ndarray], directory: Path, n_frames: int) -> tuple[float, float, float]:
    """(frames/s, MB/s of raw frames, process CPU ms per frame) the recorder absorbs with no pacing."""
    path = directory / f"cap-{setting}.h5"
    w = SessionWriter(path, commit_wait_s=10.0, max_pending_ticks=4, overwrite=True)
    w.declare_stream("visible", (H, W), "u1", compression=setting)
    w.start()
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    for i in range(n_frames):
        w.append_tick({}, frames={"visible": StreamFrame(vis[i % POOL], i * 0.02, i)})
    w.close()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    path.unlink()
    return n_frames / dt, n_frames * H * W / dt / 1e6, cpu / n_frames * 1e3


# -- 3: region-of-interest frames -------------------------------------------------------------
ROI_BLOCK_PX, ROI_CELL_PX, ROI_RADIUS_PX, ROI_KEY_EVERY = 8, 2, 20.5, 500


def roi_pool(vis: list[np.ndarray]) -> list[np.ndarray]:
    """The (BY, BX) blocks within ROI_RADIUS_PX of each pool frame's strip centreline."""
    from labctl.session import band_blocks

    x = np.arange(0, W, 8, dtype=float)
    return [band_blocks([np.stack([x, arch_centre_row(x, 0.8 * k)], axis=1)], ROI_RADIUS_PX, (H, W), ROI_BLOCK_PX,
                        ROI_CELL_PX) for k in range(len(vis))]


def _roi_frame(vis, rois, i: int, roi: bool) -> StreamFrame:
    use = roi and i % ROI_KEY_EVERY != 0
    return StreamFrame(vis[i % POOL], i * 0.02, i, roi=rois[i % POOL] if use else None)


def roi_capacity(setting: str, vis, rois, roi: bool, directory: Path, n_frames: int) -> tuple[float, float, float]:
    """(frames/s, MB of file per 1000 frames, process CPU ms per frame) a tick stream absorbs unpaced."""
    path = directory / f"roicap-{setting}.h5"
    w = SessionWriter(path, commit_wait_s=10.0, max_pending_ticks=4, overwrite=True)
    w.declare_stream("visible", (H, W), "u1", compression=setting, roi_block_px=ROI_BLOCK_PX)
    w.start()
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    for i in range(n_frames):
        w.append_tick({}, frames={"visible": _roi_frame(vis, rois, i, roi)})
    w.close()
    dt = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    size = path.stat().st_size
    path.unlink()
    return n_frames / dt, size / n_frames * 1000 / 1e6, cpu / n_frames * 1e3


def roi_paced(setting: str, vis, rois, roi: bool, directory: Path, seconds: float) -> tuple[float, int, int]:
    """(frames written per s, frames dropped, frames offered): a camera thread offering 1080p
    frames at 50 fps to a free-running stream (queue of 32)."""
    path = directory / f"roi50-{setting}.h5"
    w = SessionWriter(path, overwrite=True)
    w.declare_stream("visible50", (H, W), "u1", mode="free", compression=setting, capacity_frames=32,
                     roi_block_px=ROI_BLOCK_PX)
    w.start()
    t0 = time.perf_counter()
    n = int(seconds * FPS_FREE)
    for i in range(n):
        delay = t0 + i / FPS_FREE - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        w.offer_frame("visible50", _roi_frame(vis, rois, i, roi))
    st = w.stats()["streams"]["visible50"]
    w.close()
    dt = time.perf_counter() - t0  # until everything offered is written
    path.unlink()
    return (n - st["dropped"]) / dt, int(st["dropped"]), int(st["offered"])


def roi_table(pools: dict, directory: Path, repeats: int, seconds: float, n_frames: int) -> None:
    vis, rois = pools["vis"], roi_pool(pools["vis"])
    kept = np.mean([r.mean() for r in rois])
    cases = [(s, roi) for s in ("blosc-zstd-1-bitshuffle", "blosc-lz4-bitshuffle") for roi in (True, False)]
    res: dict = {c: [] for c in cases}
    for _ in range(repeats):
        for c in cases:  # interleaved
            res[c].append((*roi_capacity(c[0], vis, rois, c[1], directory, n_frames),
                           *roi_paced(c[0], vis, rois, c[1], directory, seconds)))
    print(f"\nregion of interest: {100 * kept:.1f} % of the 1080p frame's {ROI_BLOCK_PX} px blocks, a keyframe every "
          f"{ROI_KEY_EVERY} frames; median of {repeats} (50 fps: {seconds:g} s runs, dropped per repeat)\n")
    print("| frames | setting | capacity fps (unpaced) | CPU ms / frame | MB per 1000 frames | 50 fps: written fps "
          "| 50 fps: dropped |")
    print("|---|---|---|---|---|---|---|")
    for (setting, roi), rows in res.items():
        med = np.median(np.array([r[:4] for r in rows], dtype=float), axis=0)
        dropped = "/".join(f"{r[4]} of {r[5]}" for r in rows)
        print(f"| {'region of interest' if roi else 'whole'} | {setting} | {med[0]:.0f} | {med[2]:.1f} | {med[1]:.0f} "
              f"| {med[3]:.1f} | {dropped} |")
    print("\nCPU ms / frame: process CPU time per frame unpaced (all threads), which depends much less on the "
          "machine's load than the rates.")


# -- 2: the lab workload ---------------------------------------------------------------------
class _NoRecorder:
    """Stands in for the writer in the baseline run (setting "off"): the same threads, no file."""

    def offer_frame(self, stream, frame) -> bool:
        return True

    def append_tick(self, values, frames=None) -> int:
        return 0

    def stats(self) -> dict:
        return {"late_commits": 0, "streams": {"visible50": {"offered": 0, "dropped": 0}}}


def workload(setting: str, pools: dict, directory: Path, seconds: float) -> dict:
    path = directory / f"lab-{setting}.h5"
    rng = np.random.default_rng(7)
    if setting == "off":
        return _workload(_NoRecorder(), None, pools, rng, seconds)
    w = SessionWriter(path, overwrite=True)
    for name, shape, dtype, unit in tick_fields():
        w.declare_field(name, shape, dtype, unit)
    w.declare_stream("visible", (H, W), "u1", compression=setting)
    w.declare_stream("thermal", (TH_H, TH_W), "f4", compression=setting)
    w.declare_stream("mask", (H, W), bool, compression=setting)
    w.declare_stream("visible50", (H, W), "u1", mode="free", capacity_frames=32, compression=setting)
    w.start()
    return _workload(w, path, pools, rng, seconds)


def _workload(w, path: Path | None, pools: dict, rng: np.random.Generator, seconds: float) -> dict:
    rss0 = rss_mb()
    rss_peak = [rss0]
    stop = threading.Event()
    offered_bytes = [0]

    def camera() -> None:
        t_start = time.perf_counter()
        c = 0
        while not stop.is_set():
            due = t_start + c / FPS_FREE
            delay = due - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            w.offer_frame("visible50", StreamFrame(pools["vis"][c % POOL], due, c))
            offered_bytes[0] += H * W
            c += 1
            if c % 10 == 0:
                rss_peak.append(rss_mb())

    cam = threading.Thread(target=camera, daemon=True)
    work = np.random.default_rng(1).random(200_000)
    append_s, compute_s = [], []
    t_start = time.perf_counter()
    cpu0 = time.process_time()
    cam.start()
    i = 0
    while time.perf_counter() - t_start < seconds:
        due = t_start + i / TICK_HZ
        delay = due - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
        t0 = time.perf_counter()
        for _ in range(3):  # ~10 ms of numpy: the loop's perception and control
            np.sort(work)
        compute_s.append(time.perf_counter() - t0)
        values = tick_values(i, rng)
        frames = {
            "visible": StreamFrame(pools["vis"][(i * 3) % POOL], due, i),
            "thermal": StreamFrame(pools["th"][i % POOL], due, i),
            "mask": StreamFrame(pools["mask"][i % POOL], due, i),
        }
        t1 = time.perf_counter()
        w.append_tick(values, frames=frames)
        append_s.append(time.perf_counter() - t1)
        offered_bytes[0] += 2 * H * W + TH_H * TH_W * 4
        i += 1
    stop.set()
    cam.join()
    elapsed = time.perf_counter() - t_start
    cores = (time.process_time() - cpu0) / elapsed
    stats = w.stats()
    close_s = sync_s = 0.0
    size = float("nan")
    if path is not None:
        t0 = time.perf_counter()
        w.close()
        close_s = time.perf_counter() - t0
        sync_s = fsync_path(path)
        size = path.stat().st_size
        path.unlink()
    s50 = stats["streams"]["visible50"]
    a = np.array(append_s) * 1e6
    return {
        "mb_s": offered_bytes[0] / elapsed / 1e6,
        "offered": s50["offered"],
        "dropped": s50["dropped"],
        "late": stats["late_commits"],
        "ticks": i,
        "append_med_us": float(np.median(a)),
        "append_p99_us": float(np.percentile(a, 99)),
        "append_max_us": float(a.max()),
        "compute_p99_ms": float(np.percentile(compute_s, 99)) * 1e3,
        "compute_med_ms": float(np.median(compute_s)) * 1e3,
        "rss_mb": max(rss_peak) - rss0,
        "size_mb": size / 1e6,
        "ratio": stored_bytes(stats) / size,
        "close_fsync_s": close_s + sync_s,
        "cores": cores,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="length of each paced run, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--capacity-frames", type=int, default=100)
    ap.add_argument("--settings", default=",".join(("off",) + SETTINGS),
                    help="comma-separated compression settings; 'off' runs the same threads without recording")
    ap.add_argument("--dir", default=tempfile.gettempdir())
    ap.add_argument("--quick", action="store_true", help="4 s runs, 1 repeat, 40 capacity frames")
    ap.add_argument("--roi", action="store_true", help="also measure region-of-interest frames (table 3)")
    ap.add_argument("--roi-only", action="store_true", help="measure region-of-interest frames only")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.repeats, args.capacity_frames = 4.0, 1, 40
    settings = [s.strip() for s in args.settings.split(",") if s.strip()]
    for s in settings:
        if s not in S.COMPRESSIONS and s != "off":
            ap.error(f"--settings: {s!r} is not one of {sorted(S.COMPRESSIONS)}")
    directory = Path(args.dir)
    rng = np.random.default_rng(2024)
    pools = {"vis": visible_pool(rng), "mask": mask_pool(), "th": thermal_pool(rng)}
    raw = FPS_FREE * H * W + TICK_HZ * (2 * H * W + TH_H * TH_W * 4)
    print(f"# bench/recording.py - {_machine('h5py')}")
    print(f"# workload: {FPS_FREE:g} fps 1080p mono8 free stream + {TICK_HZ:g} Hz ticks (1080p visible, "
          f"1080p bool mask, {TH_W}x{TH_H} float32 thermal, 16 fields): {raw / 1e6:.0f} MB/s raw; "
          f"{args.seconds:g} s runs, median of {args.repeats}; dir {directory}\n")
    if args.roi_only:
        roi_table(pools, directory, args.repeats, args.seconds, args.capacity_frames)
        return

    codec_settings = [s for s in settings if s != "off"]
    kinds = {"visible": pools["vis"], "thermal": pools["th"], "mask": pools["mask"]}
    res = {s: {k: [codec(s, fr, directory) for _ in range(args.repeats)] for k, fr in kinds.items()}
           for s in codec_settings}
    print("| setting | visible ratio | visible write / read CPU ms | thermal ratio | thermal write CPU ms "
          "| mask ratio | mask write CPU ms |")
    print("|---|---|---|---|---|---|---|")
    for s in codec_settings:
        med = {k: np.median(np.array(v), axis=0) for k, v in res[s].items()}
        print(f"| {s} | {med['visible'][0]:.2f} | {med['visible'][1]:.1f} / {med['visible'][2]:.1f} "
              f"| {med['thermal'][0]:.2f} | {med['thermal'][1]:.2f} | {med['mask'][0]:.0f} | {med['mask'][1]:.1f} |")
    print("\nratio: raw bytes / stored chunk bytes; CPU ms: process CPU time per frame (1080p mono8 visible, "
          f"{TH_W}x{TH_H} float32 thermal, 1080p bool mask), h5py writing directly, one frame per chunk.\n")

    cap: dict[str, list] = {s: [] for s in settings}
    lab: dict[str, list] = {s: [] for s in settings}
    for rep in range(args.repeats):
        for s in settings:  # interleaved, so load changes from other work spread over settings
            cap[s].append(capacity(s, pools["vis"], directory, args.capacity_frames) if s != "off"
                          else (np.nan, np.nan, np.nan))
            lab[s].append(workload(s, pools, directory, args.seconds))
            print(f"  repeat {rep + 1}/{args.repeats} {s}: {lab[s][-1]['dropped']} dropped", file=sys.stderr)

    print("| setting | capacity fps | capacity MB/s | CPU ms / frame | lab input MB/s | lab CPU cores "
          "| 50 fps frames dropped | late commits | append_tick med / p99 / max (us) | loop compute med / p99 (ms) "
          "| RSS growth MB | file MB/s | ratio | close+fsync s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    def fmt(x: float, spec: str) -> str:
        return "-" if not np.isfinite(x) else format(x, spec)

    for s in settings:
        fps = np.median([c[0] for c in cap[s]])
        mbs = np.median([c[1] for c in cap[s]])
        cpu_frame = np.median([c[2] for c in cap[s]])
        m = {k: float(np.median([r[k] for r in lab[s]])) for k in lab[s][0]}
        dropped = "/".join(str(r["dropped"]) for r in lab[s])
        offered = int(np.median([r["offered"] for r in lab[s]]))
        print(f"| {s} | {fmt(fps, '.0f')} | {fmt(mbs, '.0f')} | {fmt(cpu_frame, '.1f')} | {m['mb_s']:.0f} "
              f"| {m['cores']:.2f} "
              f"| {dropped} of {offered} | {m['late']:.0f} "
              f"| {m['append_med_us']:.0f} / {m['append_p99_us']:.0f} / {m['append_max_us']:.0f} "
              f"| {m['compute_med_ms']:.1f} / {m['compute_p99_ms']:.1f} | {m['rss_mb']:.0f} "
              f"| {fmt(m['size_mb'] / args.seconds, '.0f')} | {fmt(m['ratio'], '.2f')} | {m['close_fsync_s']:.1f} |")
    print("\nCPU ms / frame: process CPU time per 1080p frame in the capacity run; lab CPU cores: process CPU "
          "time / run length (all threads: loop, camera, recorder); file MB/s: file size / run length (the disk "
          "bandwidth the run needs); ratio: raw bytes / file size; dropped: per repeat.")
    if args.roi:
        roi_table(pools, directory, args.repeats, args.seconds, args.capacity_frames)


if __name__ == "__main__":
    main()
