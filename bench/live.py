"""What the live view costs the loop: tick compute, loop CPU and late ticks with 0 and 3 viewers.

    python bench/live.py [--seconds 40] [--repeats 2] [--modes none,live0,browsers] [--viewers 3]
                         [--browser-cpus 1] [--browser-args "..."] [--driver none|playwright]
                         [--threads] [--compare /path/to/other/python]

Runs ``labctl sim`` on a ramp-and-hold protocol paced to the wall clock (``--realtime``: the
loop at 9 Hz, as on the rig), in each of the chosen modes, alternating, and prints per run
the tick compute median / p99 (the pipeline's wall time per tick, ms), the loop process's
CPU per tick over the period (the live view's server is another process), the late ticks,
and the CPU per tick period of the server process and of the viewers (sampled from /proc).

Modes:

- ``none``: no ``--live``.
- ``live0``: ``--live``, nobody looking.
- ``http``: ``--live`` and three Python clients doing what the page does (the status every
  100 ms; a new tick's arrays and two frames), at the lowest priority: the server's and the
  loop's share of serving three viewers, with no browser drawing anything.
- ``browsers``: ``--live`` and three headless chromium pages (Debian's chromium) at the lowest
  priority, each in a window of its own of one browser, on the same cores as the loop unless
  ``--browser-cpus`` pins them (``taskset``), standing in for a laptop in the lab. With
  ``--driver none`` (the default) the pages are opened through the browser's DevTools port
  and left alone, as an operator's browser is: nothing is attached to them, the ticks they
  drew are the server's count of ticks sent (``/api/status``'s ``pages``; a page draws each
  tick it is sent). With ``--driver playwright`` Playwright drives them throughout, as the
  tests do: its instrumentation of every request (the DevTools network events to its node
  process) is then part of the viewers' CPU, and a page's main-thread time is read too.

The default (``--modes none,browsers``) alternates no viewer and three pages and ends with
the tick compute median of each and their ratio. For the viewing runs it prints too what
the pages cost, sampled from their first drawn tick on: the CPU (% of one core, per page)
of chromium's processes by kind (browser, renderer, gpu-process, utility: the network
service; "driver" is Playwright's), the server process's per page, the ticks each page drew
per second and the viewers' CPU per drawn tick (which does not depend on how much a loaded
machine starved the pages), and a page's main-thread time per drawn tick (Chromium's
Performance.getMetrics: wall time of its tasks, and of them style and layout).
``--threads`` adds the pages' busiest threads. ``--browser-args`` adds chromium flags.

``--compare PYTHON`` runs every mode with that interpreter's labctl too (a "before"
checkout), alternating with this one.

``--handoff`` measures instead the loop process's own CPU per tick for the live view: one
real tick handed to ``LiveProcess.tick`` 400 times at 50 Hz, a page asking for every tick or
nobody asking; the call's thread time plus every other thread of the process (a queue's
feeder thread pickles in the loop's process). With ``--compare`` for the other checkout too.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

PROTOCOL = """protocol: live-bench
profiles: [{name: rect, width: 0.7}]
program:
  - {ramp_to: 2.0, duration: %(ramp)s}
  - {hold: %(hold)s}
"""

CLK_TCK = os.sysconf("SC_CLK_TCK")
VIEWERS = 3
THREADS = False  # --threads
BROWSER_ARGS: list[str] = []  # --browser-args
DRIVER = "none"  # --driver


def viewer_launcher(cpus: str | None) -> Path:
    """A chromium wrapper at the lowest priority (pinned to ``cpus`` if given).

    Chromium sets its own threads' priorities: run as root it puts its compositor and IO
    threads at nice -8 and the rest at 0, whatever nice it was started with. Without
    CAP_SYS_NICE (dropped here with setpriv) it cannot, and stays at 19.
    """
    path = Path(tempfile.gettempdir()) / f"labctl-bench-chromium-{cpus or 'any'}"
    pin = f"taskset -c {cpus} " if cpus else ""
    nocap = "setpriv --bounding-set=-sys_nice --inh-caps=-sys_nice " if os.geteuid() == 0 else ""
    path.write_text(f'#!/bin/sh\nexec {pin}{nocap}nice -n 19 {shutil.which("chromium")} "$@"\n')
    path.chmod(0o755)
    return path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class TreeCPU:
    """Samples the CPU (s) of every process below the given roots once a second; the last
    sample of each pid is its total (a process's CPU is only readable while it lives)."""

    def __init__(self):
        self.last: dict[int, tuple[str, float]] = {}
        self.first: dict[int, float] = {}  # CPU already spent when sampling began (start-up)
        self.roots: dict[int, str] = {}
        self.thread_last: dict[tuple, float] = {}
        self.thread_first: dict[tuple, float] = {}
        self.started_threads = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    started = False

    def start(self):
        self.started = True
        self.t0 = time.monotonic()
        self._sample()
        self.first = {pid: cpu for pid, (_, cpu) in self.last.items()}
        self.started_threads = True
        self._thread.start()
        return self

    def stop(self) -> dict[str, float]:
        """CPU s per s of the sampled period, by label; "viewers" is the sum of "viewers:*".
        The first call ends the period; later ones return the same."""
        if self._stop.is_set():
            return self.shares
        self._sample()
        wall_s = time.monotonic() - self.t0
        self._stop.set()
        self._thread.join()
        out: dict[str, float] = {}
        for pid, (label, cpu) in self.last.items():
            out[label] = out.get(label, 0.0) + cpu - self.first.get(pid, 0.0)
            if label.startswith("viewers:"):
                out["viewers"] = out.get("viewers", 0.0) + cpu - self.first.get(pid, 0.0)
        self.wall_s = wall_s
        self.shares = {k: v / wall_s for k, v in out.items()}
        return self.shares

    def _run(self):
        while not self._stop.wait(1.0):
            self._sample()

    def _sample(self):
        parent, cpu = {}, {}
        for d in os.listdir("/proc"):
            if not d.isdigit():
                continue
            try:
                stat = Path(f"/proc/{d}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()
            parent[int(d)] = int(fields[1])
            cpu[int(d)] = (int(fields[11]) + int(fields[12])) / CLK_TCK
        for pid in cpu:
            if pid in self.roots:
                continue  # the loop (its own summary says its CPU) and this script
            p, label = parent.get(pid, 0), None
            while p > 1 and label is None:
                label = self.roots.get(p)
                p = parent.get(p, 0)
            if label is not None:
                if label == "viewers":
                    label = "viewers:" + process_kind(pid)
                    if self.threads:
                        self._sample_threads(pid, label[8:])
                self.last[pid] = (label, cpu[pid])

    threads = False  # also sample the viewers' threads (``thread_cpu``: "kind/thread name" -> CPU s)

    def _sample_threads(self, pid: int, kind: str) -> None:
        try:
            tids = os.listdir(f"/proc/{pid}/task")
        except OSError:
            return
        for tid in tids:
            try:
                stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
            except OSError:
                continue
            name = stat[stat.index("(") + 1:stat.rindex(")")]
            f = stat[stat.rindex(")") + 2:].split()
            key = (int(tid), f"{kind}/{name.rstrip('0123456789')}")
            self.thread_last[key] = (int(f[11]) + int(f[12])) / CLK_TCK
            self.thread_first.setdefault(key, self.thread_last[key] if not self.started_threads else 0.0)

    def thread_cpu(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for (tid, key), cpu in self.thread_last.items():
            out[key] = out.get(key, 0.0) + cpu - self.thread_first.get((tid, key), 0.0)
        return out


def process_kind(pid: int) -> str:
    """A viewer process's kind: chromium's ``--type`` (renderer, gpu-process, utility, ...),
    "browser" for chromium's main process, else "driver" (Playwright's node, HTTP clients)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").split()  # chromium rewrites its title
    except OSError:
        return "gone"
    kinds = [a[7:].decode() for a in argv if a.startswith(b"--type=")]
    if kinds:
        return kinds[0]
    exe = Path(argv[0].decode(errors="replace")).name if argv and argv[0] else ""
    return "browser" if "chrom" in exe else "driver"


def status(base: str) -> dict:
    with urllib.request.urlopen(f"{base}/api/status", timeout=10) as r:
        return json.loads(r.read())


def open_undriven_pages(launcher: Path, base: str, n: int):
    """n pages of the view, each in a window of its own of one headless chromium, opened through
    its DevTools port and then left alone (Playwright connects, opens them, disconnects).
    Returns the server's count of ticks sent once every page has drawn, and the browser."""
    from playwright.sync_api import sync_playwright

    profile = Path(tempfile.mkdtemp(prefix="labctl-bench-profile-"))
    browser = subprocess.Popen([str(launcher), "--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                                "--disable-background-networking", "--window-size=1280,720",
                                # as Playwright launches it: a window without the focus is not throttled
                                "--disable-background-timer-throttling", "--disable-backgrounding-occluded-windows",
                                "--disable-renderer-backgrounding",
                                "--remote-debugging-port=0", f"--user-data-dir={profile}", *BROWSER_ARGS,
                                "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    port_file = profile / "DevToolsActivePort"
    t0 = time.monotonic()
    while not (port_file.exists() and port_file.read_text().strip()):
        if browser.poll() is not None or time.monotonic() - t0 > 60:
            raise RuntimeError("chromium did not open its DevTools port")
        time.sleep(0.1)
    with sync_playwright() as pw:
        connected = pw.chromium.connect_over_cdp(f"http://127.0.0.1:{int(port_file.read_text().split()[0])}")
        cdp = connected.new_browser_cdp_session()
        for _ in range(n):  # a window each: a background tab is hidden, and a hidden page asks for nothing
            cdp.send("Target.createTarget", {"url": base + "/", "newWindow": True})
        connected.close()  # disconnects; the browser and its pages go on
    t0 = time.monotonic()
    while True:
        st = status(base)
        if "pages" not in st:  # a labctl whose server does not count the pages: CPU only, no draws
            time.sleep(10)
            return None, browser
        if st["pages"]["viewing"] >= n and st["pages"]["ticks_sent"] >= 2 * n:
            return st["pages"]["ticks_sent"], browser
        if time.monotonic() - t0 > 120:
            raise RuntimeError(f"the pages did not all draw: {st['pages']}")
        time.sleep(0.5)


def watch_pages(base: str, proc, sent0: int) -> tuple[int, int]:
    """Polls the server's page count until the run's end is near; (ticks sent since sent0,
    fewest pages viewing seen)."""
    drawn, viewing = 0, 10 ** 6
    while proc.poll() is None:
        try:
            st = status(base)
        except OSError:
            break
        if st["finished"]:
            break
        drawn, viewing = st["pages"]["ticks_sent"] - sent0, min(viewing, st["pages"]["viewing"])
        time.sleep(1.0)
    return drawn, viewing


def main_thread(cdp) -> dict[str, float]:
    """A page's renderer main thread so far (s): all its tasks, and of them script, style,
    layout (Chromium's Performance.getMetrics)."""
    m = {x["name"]: x["value"] for x in cdp.send("Performance.getMetrics")["metrics"]}
    return {"task": m["TaskDuration"], "script": m["ScriptDuration"], "style": m["RecalcStyleDuration"],
            "layout": m["LayoutDuration"]}


def http_viewer(base: str, stop: threading.Event) -> None:
    """What the page asks for: the status every 100 ms; a new tick's arrays and frames."""
    seen, since = None, 0
    while not stop.is_set():
        try:
            with urllib.request.urlopen(f"{base}/api/status?since={since}", timeout=10) as r:
                st = json.loads(r.read())
            since += len(st["history"]["rows"])
            if st["tick"] is not None and st["tick"] != seen:
                with urllib.request.urlopen(f"{base}/api/tick/latest", timeout=10) as r:
                    tick = json.loads(r.read())["tick"]
                for which in ("visible", "thermal"):
                    with urllib.request.urlopen(f"{base}/api/frame/{which}.png?tick={tick}", timeout=10) as r:
                        r.read()
                seen = st["tick"]
        except OSError:
            pass
        stop.wait(0.1)


def run(python: str, protocol: Path, mode: str, out: Path, launcher: Path, shot: Path | None,
        viewers: int = VIEWERS) -> dict:
    port = free_port()
    cmd = [python, "-m", "labctl", "sim", str(protocol), "--realtime", "--quiet", "--summary-json", str(out)]
    if mode != "none":
        cmd += ["--live", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    cpu = TreeCPU()
    cpu.threads = THREADS
    # below the sim: its server process; anything else below this script: the viewers (the
    # HTTP clients, or Playwright's driver and chromium)
    cpu.roots.update({proc.pid: "server", os.getpid(): "viewers"})
    browser = pw = browser_proc = None
    pages, drawn, main, viewing = [], 0, {}, None
    stop = threading.Event()
    clients = []
    try:
        if mode != "none":
            while "live view:" not in (line := proc.stdout.readline()):
                if not line and proc.poll() is not None:
                    raise RuntimeError("labctl sim ended before the live view started")
        if mode != "browsers":
            cpu.start()
        if mode == "http":
            script = ("import sys, threading; sys.path.insert(0, %r); import live as b; s = threading.Event(); "
                      "ts = [threading.Thread(target=b.http_viewer, args=(%r, s)) for _ in range(%d)]; "
                      "[t.start() for t in ts]; sys.stdin.read(); s.set()"
                      % (str(Path(__file__).parent), f"http://127.0.0.1:{port}", viewers))
            viewer = subprocess.Popen(["nice", "-n", "19", sys.executable, "-c", script], stdin=subprocess.PIPE)
            clients.append(viewer)
        elif mode == "browsers" and DRIVER == "none":
            sent0, browser_proc = open_undriven_pages(launcher, f"http://127.0.0.1:{port}", viewers)
            cpu.start()
        elif mode == "browsers":
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            browser = pw.chromium.launch(executable_path=str(launcher), headless=True, args=[
                "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run", *BROWSER_ARGS])
            pages = [browser.new_page() for _ in range(viewers)]
            for page in pages:
                page.goto(f"http://127.0.0.1:{port}/")
            for page in pages:  # sampled from the first drawn tick on: the pages' steady cost
                page.wait_for_function("Number(document.body.dataset.images || 0) >= 1", timeout=120_000)
            cpu.start()
            drawn0 = [int(p.evaluate("Number(document.body.dataset.images || 0)")) for p in pages]
            cdps = [p.context.new_cdp_session(p) for p in pages]
            for c in cdps:
                c.send("Performance.enable")
            main0 = [main_thread(c) for c in cdps]
            if shot is not None:
                time.sleep(float(os.environ.get("BENCH_SHOT_AFTER_S", "30")))
                pages[0].screenshot(path=str(shot), full_page=True)
        if browser_proc is not None and sent0 is not None:  # the server's count, just before the run ends
            drawn, viewing = watch_pages(f"http://127.0.0.1:{port}", proc, sent0)
            cpu.stop()  # the period of the count
        proc.wait()
        if pages:  # the frames each page drew while sampled: CPU per drawn tick does not depend on starving
            drawn = sum(int(p.evaluate("Number(document.body.dataset.images || 0)")) - d for p, d in zip(pages, drawn0))
            main = {k: sum(main_thread(c)[k] - m0[k] for c, m0 in zip(cdps, main0)) for k in main0[0]}
    finally:
        stop.set()
        for c in clients:
            c.stdin.close()
            c.wait(10)
        shares = cpu.stop() if cpu.started else {}
        threads = {k: v / cpu.wall_s for k, v in cpu.thread_cpu().items()} if cpu.started else {}
        if browser is not None:
            browser.close()
            pw.stop()
        if browser_proc is not None:
            browser_proc.terminate()
            browser_proc.wait(10)
        if proc.poll() is None:
            proc.kill()
    summary = json.loads(out.read_text())
    summary["cpu_share"] = shares  # CPU s per s of the sampled period (after start-up)
    summary["thread_share"] = threads
    if viewing is not None:
        summary["pages_viewing"] = viewing  # the server's count of pages asking, near the end
    if drawn:
        summary["draws_per_s"] = drawn / cpu.wall_s  # all pages together
        summary["viewers_ms_per_draw"] = 1e3 * shares.get("viewers", 0.0) / summary["draws_per_s"]
        summary["main_thread_ms_per_draw"] = {k: 1e3 * v / drawn for k, v in main.items()}
    return summary


def threads_cpu(skip: int) -> dict[str, float]:
    """CPU (s) of each thread of this process but ``skip`` (a native thread id), by tid."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == skip:
            continue
        try:
            st = Path(f"/proc/self/task/{tid}/stat").read_text()
        except OSError:
            continue
        f = st[st.rindex(")") + 2:].split()
        out[tid] = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    return out


def handoff(asking: bool, n: int = 400) -> dict:
    """One line of --handoff (see the module docstring)."""
    here = Path(__file__).resolve().parent  # bench/sim.py would hide the sim package
    sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != here]
    from labctl.cli._experiment import build_pipeline
    from labctl.config import Section
    from labctl.live.buffer import RunInfo
    from labctl.live import process as lp
    from labctl.loop import OperatorCommands, TickTiming
    from labctl.protocol import parse_protocol
    from sim.devices import SimRig
    from sim.scene import default_scene

    proto = parse_protocol(Section({"protocol": "m", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"ramp_to": 1.0, "duration": 10}]}, "m.yaml"))
    rig = SimRig(default_scene())
    pipe = build_pipeline(proto, rig.calibration, rig.scene.geometry, rig.projector.size_px,
                          ambient_c=rig.scene.heat.ambient_c)
    vis, th = rig.visible.latest(1.0), rig.thermal.latest(1.0)
    out = pipe.step(0.5, vis, th)
    timing = TickTiming(0.5, 0.0, 0.1, 3.0, 0.1, False)
    live = lp.LiveProcess(RunInfo("m", 10.0, pipe.stations, pipe.allowed), OperatorCommands(), rig.calibration,
                          "127.0.0.1", free_port()).start()
    me = threading.get_native_id()
    new = hasattr(lp, "_WANT")  # the shared-memory hand-over; else the one-slot queue's viewer clock
    total = 0.0
    before = threads_cpu(me)
    for k in range(n):
        if asking:
            if new:
                live._header[lp._WANT] = 1
            else:
                live._last_viewer.value = time.monotonic()
        t0 = time.thread_time()
        live.tick(k, out, timing, vis, th)
        total += time.thread_time() - t0
        time.sleep(0.02)
    time.sleep(0.5)
    after = threads_cpu(me)
    others = sum(after[t] - before[t] for t in after if t in before) + sum(after[t] for t in after if t not in before)
    live.close("completed")
    return {"python": sys.executable, "asking": asking, "calls": n,
            "tick_call_ms": round(1e3 * total / n, 4), "other_threads_ms_per_call": round(1e3 * others / n, 4),
            "loop_process_ms_per_call": round(1e3 * (total + others) / n, 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=40.0, help="experiment length of each run, s")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--modes", default="none,browsers", help="comma-separated: none, live0, http, browsers")
    ap.add_argument("--browser-cpus", default=None, help="taskset CPU list for the browsers (default: any)")
    ap.add_argument("--viewers", type=int, default=VIEWERS, help="pages (or HTTP clients) of a viewing run")
    ap.add_argument("--browser-args", default="", help="more chromium flags for the pages (space-separated)")
    ap.add_argument("--driver", choices=("none", "playwright"), default="none",
                    help="pages left alone after opening (none) or driven by Playwright throughout")
    ap.add_argument("--threads", action="store_true", help="print the viewers' busiest threads too")
    ap.add_argument("--compare", default=None, help="another interpreter whose labctl runs alternately")
    ap.add_argument("--screenshot", default=None, help="save one page's screenshot here (a browsers run)")
    ap.add_argument("--handoff", action="store_true", help="the loop process's CPU per tick for the view")
    ap.add_argument("--handoff-one", choices=("asking", "nobody"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.handoff_one:
        print(json.dumps(handoff(args.handoff_one == "asking")))
        return
    if args.handoff:
        for r in range(args.repeats):
            for python in [sys.executable] + ([args.compare] if args.compare else []):
                for how in ("nobody", "asking"):  # a process each: the other checkout's labctl
                    res = subprocess.run([python, __file__, "--handoff-one", how], capture_output=True, text=True,
                                         cwd=tempfile.gettempdir())
                    print(res.stdout.strip().splitlines()[-1] if res.returncode == 0 else res.stderr[-500:], flush=True)
        return
    global THREADS, BROWSER_ARGS, DRIVER
    THREADS, BROWSER_ARGS, DRIVER = args.threads, args.browser_args.split(), args.driver
    launcher = viewer_launcher(args.browser_cpus)
    tmp = Path(tempfile.mkdtemp(prefix="labctl-bench-live-"))
    proto = tmp / "p.yaml"
    proto.write_text(PROTOCOL % {"ramp": args.seconds / 2, "hold": args.seconds / 2})
    modes = args.modes.split(",")
    pythons = {"this": sys.executable, **({"compare": args.compare} if args.compare else {})}
    rows: dict[tuple[str, str], list[dict]] = {}
    shot = Path(args.screenshot) if args.screenshot else None
    for r in range(args.repeats):
        for mode in modes:
            for label, python in pythons.items():
                s = run(python, proto, mode, tmp / f"s_{label}_{mode}_{r}.json", launcher,
                        shot if (mode == "browsers" and label == "this" and r == 0) else None, args.viewers)
                rows.setdefault((label, mode), []).append(s)
                extra = ""
                if "draws_per_s" in s:
                    extra = (f", {s['draws_per_s'] / args.viewers:.2f} ticks drawn per s per page, "
                             f"{s['viewers_ms_per_draw']:.1f} ms viewers' CPU per drawn tick")
                if "pages_viewing" in s:
                    extra += f", pages viewing >= {s['pages_viewing']}"
                print(f"  {label} {mode} run {r} ({time.strftime('%H:%M:%S')}): "
                      f"median {s['tick_compute_ms']['median']:.3f} ms, "
                      f"late {s['late_ticks']}, loop CPU/period {s['cpu_per_tick_over_period']:.4f}{extra}, "
                      f"{os.getloadavg()[0]:.1f} load", file=sys.stderr, flush=True)
    print(f"# bench/live.py: {args.seconds:g} s paced runs, {args.repeats} each, alternating; browsers on "
          f"CPUs {args.browser_cpus or 'any'} at nice 19, driver {args.driver}; {time.strftime('%Y-%m-%d %H:%M')}; "
          f"load (1, 5, 15 min) {', '.join(f'{x:.1f}' for x in os.getloadavg())}; {os.cpu_count()} CPUs")
    print("| labctl | mode | tick compute median (ms) | p99 (ms) | loop CPU per tick / period | late ticks | "
          "server CPU share | viewers' CPU share | ticks |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (label, mode), runs in rows.items():
        def share(key):
            return ", ".join(f"{s['cpu_share'].get(key, 0.0):.3f}" for s in runs)
        def each(get, fmt):
            return ", ".join(format(get(s), fmt) for s in runs)
        print(f"| {label} | {mode} | {each(lambda s: s['tick_compute_ms']['median'], '.3f')} | "
              f"{each(lambda s: s['tick_compute_ms']['p99'], '.2f')} | "
              f"{each(lambda s: s['cpu_per_tick_over_period'], '.4f')} | {each(lambda s: s['late_ticks'], 'd')} | "
              f"{share('server')} | {share('viewers')} | {runs[0]['ticks']} |")
    kinds = sorted({k for runs in rows.values() for s in runs for k in s["cpu_share"] if k.startswith("viewers:")})
    if kinds:
        print(f"\nThe viewers' CPU (% of one core) per page ({args.viewers} pages), by process, "
              "and the server's per page:")
        print("| labctl | mode | " + " | ".join(k.split(":", 1)[1] for k in kinds)
              + " | all, per page | server per page | ticks drawn per s per page | viewers' CPU ms per drawn tick |")
        print("|---|---|" + "---|" * (len(kinds) + 4))
        for (label, mode), runs in rows.items():
            if mode == "none":
                continue
            def pct(key):
                return ", ".join(f"{100 * s['cpu_share'].get(key, 0.0) / args.viewers:.1f}" for s in runs)
            draws = ", ".join(f"{s.get('draws_per_s', 0.0) / args.viewers:.2f}" for s in runs)
            per = ", ".join(f"{s.get('viewers_ms_per_draw', math.nan):.1f}" for s in runs)
            print(f"| {label} | {mode} | " + " | ".join(pct(k) for k in kinds)
                  + f" | {pct('viewers')} | {pct('server')} | {draws} | {per} |")
    for (label, mode), runs in rows.items():
        per = [s["main_thread_ms_per_draw"] for s in runs if s.get("main_thread_ms_per_draw")]
        if per:
            print(f"{label} {mode}: a page's main thread per drawn tick (ms): "
                  + "; ".join(", ".join(f"{k} {v:.2f}" for k, v in m.items()) for m in per))
    if args.threads:
        for (label, mode), runs in rows.items():
            total: dict[str, float] = {}
            for s in runs:
                for k, v in s["thread_share"].items():
                    total[k] = total.get(k, 0.0) + v / len(runs)
            top = sorted(total.items(), key=lambda kv: -kv[1])[:12]
            if top:
                print(f"\n{label} {mode}: the viewers' busiest threads, % of one core per page: "
                      + ", ".join(f"{k} {100 * v / args.viewers:.1f}" for k, v in top))
    print()
    for label in pythons:
        base = rows.get((label, modes[0]))
        if not base:
            continue
        m0 = statistics.median(s["tick_compute_ms"]["median"] for s in base)
        c0 = statistics.median(s["cpu_per_tick_over_period"] for s in base)
        for mode in modes[1:]:
            runs = rows[(label, mode)]
            m = statistics.median(s["tick_compute_ms"]["median"] for s in runs)
            c = statistics.median(s["cpu_per_tick_over_period"] for s in runs)
            print(f"{label}: {mode} against {modes[0]}: tick compute {m0:.3f} -> {m:.3f} ms "
                  f"({100 * (m / m0 - 1):+.1f} %), "
                  f"loop CPU per tick / period {c0:.4f} -> {c:.4f} ({100 * (c / c0 - 1):+.1f} %)")
            changes = paired_changes([s["tick_compute_ms"]["median"] for s in base],
                                     [s["tick_compute_ms"]["median"] for s in runs])
            print(f"{label}: {mode}, each run against the {modes[0]} runs either side of it: tick compute "
                  + ", ".join(f"{100 * x:+.1f} %" for x in changes)
                  + f" (median {100 * statistics.median(changes):+.1f} %)")


def paired_changes(base: list[float], other: list[float]) -> list[float]:
    """Relative change of each run of ``other`` against the mean of the ``base`` runs either
    side of it in the alternation (base run r before it, base run r + 1 after it when there
    is one): the machine's drift over minutes cancels to first order, as it does not in a
    ratio of medians over the whole series."""
    out = []
    for r, x in enumerate(other):
        around = base[r:r + 2]
        out.append(x / (sum(around) / len(around)) - 1.0)
    return out


if __name__ == "__main__":
    main()
