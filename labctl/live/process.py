"""The live view of a running loop, served from a process of its own.

The server's work (HTTP, JSON, PNG) is Python that holds the GIL; in the loop's process it
would take the loop's time whenever a browser asks. Here the loop's side of a tick is a few
stores into shared memory, and nothing at all for the frames unless the server asked:

- The history (t_s, alpha, alpha measured, centre height) is one row a tick, written into a
  shared (HISTORY_TICKS, 4) float64 array; the server reads the rows it has not served.
- The view (scalars, per-station arrays, the visible frame at 1/FRAME_STRIDE and the thermal
  frame) is one slot of shared memory with a sequence number. The slot belongs to whoever
  the ``want`` word says: the server sets it when a page has asked for something and it
  has finished reading the slot; the loop, seeing it at its next tick, copies that tick in
  (one ``np.copyto`` per array, no pickling, no allocation) and clears it. So the loop
  copies at most one view a tick, none while nobody asks, and never waits: a slow
  server just means the slot is not asked for.
- Encoding (JSON, PNG, JPEG) and the thermal colour map are the server's, never the loop's.
- The page's controls come back through a queue that a thread of the loop's process drains
  into its :class:`~labctl.loop.OperatorCommands` (pause, resume, stop: nothing can light);
  transitions and the run's end go the other way through a queue (a few per run).
"""

from __future__ import annotations

import asyncio
import math
import multiprocessing as mp
import queue
import threading
import time
from dataclasses import dataclass
from multiprocessing import shared_memory

import numpy as np

from labctl.errors import UsageError
from labctl.live.buffer import HISTORY_TICKS, RunInfo, ViewSource
from labctl.live.view import FRAME_STRIDE, TickView
from labctl.tick import event_names

_START_TIMEOUT_S = 60.0
#: a request finding the view older than this waits (up to a few ticks) for a fresh one, s
FRESH_S = 0.3

# the header: int64 words shared by both sides
_SEQ, _WANT, _N_HIST, _LAYOUT = range(4)
# the view slot's scalars (float64), by index
_SCALARS = ("tick", "t_s", "alpha_per_L", "alpha_measured_per_L", "centre_height_L", "state", "segment",
            "events", "safety_bits", "dark", "compute_ms", "late", "late_ticks", "frames_dropped",
            "has_visible", "has_thermal")
_S = {name: i for i, name in enumerate(_SCALARS)}
#: the per-station fields: (n,) float32 rows, then (n,) bool rows (track_xy_px is two rows)
_FLOAT_FIELDS = ("temp_c", "kbar_per_L", "target_kbar_per_L", "target_temp_c")
_BOOL_FIELDS = ("temp_valid", "kbar_valid", "lit", "track_valid")
_KIND_BYTES = 32


@dataclass(frozen=True)
class SlotLayout:
    """Where each part of a view lies in the slot's shared memory (pickled to the server).

    name: the SharedMemory block. generation: counts the layouts made this run. n: stations.
    visible_shape: (h, w) of the downscaled uint8 frame, or None; thermal_shape: (H, W) of
    the float32 C frame, or None.
    """

    name: str
    generation: int
    n: int
    visible_shape: tuple[int, int] | None
    thermal_shape: tuple[int, int] | None

    def parts(self) -> list[tuple[str, tuple, type]]:
        parts = [("scalars", (len(_SCALARS),), np.float64), ("kind", (_KIND_BYTES,), np.uint8),
                 ("floats", (len(_FLOAT_FIELDS) + 2, self.n), np.float32),
                 ("bools", (len(_BOOL_FIELDS), self.n), np.bool_)]
        if self.visible_shape:
            parts.append(("visible", self.visible_shape, np.uint8))
        if self.thermal_shape:
            parts.append(("thermal", self.thermal_shape, np.float32))
        return parts

    def size(self) -> int:
        return sum(_aligned(int(np.prod(shape)) * np.dtype(dt).itemsize) for _, shape, dt in self.parts())

    def arrays(self, buf) -> dict[str, np.ndarray]:
        out, offset = {}, 0
        for key, shape, dt in self.parts():
            out[key] = np.ndarray(shape, dt, buffer=buf, offset=offset)
            offset += _aligned(int(np.prod(shape)) * np.dtype(dt).itemsize)
        return out


def _aligned(n: int) -> int:
    return (n + 63) // 64 * 64


def _downscaled_shape(shape) -> tuple[int, int]:
    return (-(-shape[0] // FRAME_STRIDE), -(-shape[1] // FRAME_STRIDE))


class LiveProcess:
    """Tick sink and commands of a loop whose live view runs in a child process.

    info: the run's RunInfo. commands: the loop's OperatorCommands (the page's controls are
    submitted to it). calibration: places the stations on the thermal frame (pickled to the
    child). host, port, token: as :class:`labctl.live.server.LiveServer`. frames_dropped: a
    callable giving the devices' unused frame count, or None.
    """

    def __init__(self, info: RunInfo, commands, calibration=None, host: str = "127.0.0.1", port: int = 8765,
                 token: str | None = "auto", frames_dropped=None):
        self.info = info
        self.commands = commands
        self._frames_dropped = frames_dropped or (lambda: None)
        ctx = mp.get_context("spawn")  # a clean interpreter: no inherited threads or locks
        self._shared = shared_memory.SharedMemory(create=True, size=8 * (8 + 4 * HISTORY_TICKS))
        self._header = np.ndarray((8,), np.int64, buffer=self._shared.buf)
        self._header[:] = 0
        self._history = np.ndarray((HISTORY_TICKS, 4), np.float64, buffer=self._shared.buf, offset=64)
        self._slot: shared_memory.SharedMemory | None = None
        self._layout: SlotLayout | None = None
        self._arrays: dict[str, np.ndarray] = {}
        self._events = ctx.Queue()      # layouts, transitions, the end: a few messages a run
        self._controls = ctx.Queue(maxsize=64)
        self._ready = ctx.Queue(maxsize=1)
        self._proc = ctx.Process(target=_serve, name="labctl-live", daemon=True,
                                 args=(info, calibration, host, port, token, self._shared.name,
                                       self._events, self._controls, self._ready))
        self._host, self._port, self._where = host, port, f"--live {host}:{port}"
        self.late_ticks = 0
        self._last = None
        self.url = self.token = None
        self._drain = threading.Thread(target=self._take_controls, name="labctl-live-controls", daemon=True)
        self._closed = threading.Event()

    def start(self) -> "LiveProcess":
        from labctl.live.server import listen_socket

        if self._port:  # a busy or unusable address is said before the server's process starts
            try:
                listen_socket(self._host, self._port, self._where).close()
            except UsageError:
                self._release()
                raise
        self._proc.start()
        try:
            kind, *rest = self._ready.get(timeout=_START_TIMEOUT_S)
        except queue.Empty:
            self._proc.terminate()
            self._release()
            raise UsageError(f"--live: the live view did not start within {_START_TIMEOUT_S:g} s") from None
        if kind != "ok":
            self._proc.join(5)
            self._release()
            # the server's own UsageError names --live and the address; anything else is wrapped
            raise UsageError(rest[0] if kind == "usage"
                             else f"{self._where}: the live view could not start ({rest[0]})")
        self.url, self.token = rest
        self._drain.start()
        return self

    # -- the loop's side -------------------------------------------------------------------
    def tick(self, k: int, out, timing, visible, thermal) -> None:
        """A few stores a tick; the view is copied into the slot only when the server asked."""
        late = bool(getattr(timing, "late", False))
        self.late_ticks += late
        header = self._header
        if k < HISTORY_TICKS:
            self._history[k] = (out.t_s, out.alpha_per_L, out.alpha_measured_per_L, out.centre_height_L)
            header[_N_HIST] = k + 1
        if out.events:
            self._events.put(("transitions", [{"t_s": round(out.t_s, 3), "alpha_per_L": round(out.alpha_per_L, 4),
                                                "event": name} for name in event_names(out.events)]))
        self._last = (k, out, late, visible, thermal)
        if header[_WANT]:
            self._write(k, out, late, visible, thermal)

    def _write(self, k: int, out, late: bool, visible, thermal) -> None:
        """Copy tick k's view into the slot (the server owns it again once _WANT is 0)."""
        vis = getattr(visible, "image", None) if visible is not None else None
        th = getattr(thermal, "temp_c", None) if thermal is not None else None
        vis = vis if vis is not None and np.size(vis) else None
        th = th if th is not None and np.size(th) else None
        n = len(out.temp_c)
        vis_shape = _downscaled_shape(vis.shape) if vis is not None else None
        th_shape = tuple(th.shape) if th is not None else None
        lay = self._layout
        if lay is None or (lay.n, lay.visible_shape, lay.thermal_shape) != (n, vis_shape, th_shape):
            self._new_layout(n, vis_shape, th_shape)
        a = self._arrays
        s = a["scalars"]
        dropped = self._frames_dropped()
        s[:] = (k, out.t_s, out.alpha_per_L, out.alpha_measured_per_L, out.centre_height_L, out.shape_state,
                out.segment, out.events, out.safety_bits, out.dark, out.compute_ms, late, self.late_ticks,
                math.nan if dropped is None else dropped, vis is not None, th is not None)
        kind = out.segment_kind.encode()[:_KIND_BYTES]
        a["kind"][:] = 0
        a["kind"][:len(kind)] = np.frombuffer(kind, np.uint8)
        f, b = a["floats"], a["bools"]
        for i, name in enumerate(_FLOAT_FIELDS):
            f[i] = getattr(out, name)
        f[len(_FLOAT_FIELDS):] = np.asarray(out.track.xy_px).T
        b[0], b[1], b[2], b[3] = out.temp_valid, out.kbar_valid, out.lit, out.track.valid
        if vis is not None:
            src = vis[::FRAME_STRIDE, ::FRAME_STRIDE]
            if src.dtype == np.uint8:
                np.copyto(a["visible"], src)
            else:  # 16-bit cameras: the top byte
                np.right_shift(src, 8, out=a["visible"], casting="unsafe")
        if th is not None:
            np.copyto(a["thermal"], th, casting="unsafe")
        self._header[_SEQ] += 1
        self._header[_WANT] = 0

    def _new_layout(self, n, vis_shape, th_shape) -> None:
        gen = (self._layout.generation + 1) if self._layout else 1
        probe = SlotLayout("", gen, n, vis_shape, th_shape)
        slot = shared_memory.SharedMemory(create=True, size=probe.size())
        old = self._slot
        self._slot, self._layout = slot, SlotLayout(slot.name, gen, n, vis_shape, th_shape)
        self._arrays = self._layout.arrays(slot.buf)
        self._events.put(("layout", self._layout))
        self._header[_LAYOUT] = gen
        if old is not None:  # the server attached to it already, or never will: it can go
            old.close()
            old.unlink()

    def close(self, exit_status: str) -> None:
        """The run ended: the last tick's view, then the end, to the page; stop the server."""
        self._events.put(("ending", None))
        t0 = time.monotonic()
        while self._last is not None and not self._header[_WANT] and self._proc.is_alive() \
                and time.monotonic() - t0 < 2.0:
            time.sleep(0.01)  # the server takes the slot back for the last view
        if self._last is not None and self._header[_WANT]:
            self._write(*self._last)
        self._events.put(("end", exit_status))
        self._closed.set()
        self._proc.join(3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(2.0)
        self._release()

    def _release(self) -> None:
        self._arrays = {}
        self._header = self._history = None
        for shm in (self._slot, self._shared):
            if shm is not None:
                shm.close()
                shm.unlink()
        self._slot = None

    def _take_controls(self) -> None:
        while not self._closed.is_set():
            try:
                name = self._controls.get(timeout=0.2)
            except queue.Empty:
                continue
            except (EOFError, OSError):
                return
            self.commands.submit(name, who="operator (live view)")

    # -- what the loop's summary may want --------------------------------------------------
    @property
    def alive(self) -> bool:
        return self._proc.is_alive()


class SharedViewSource(ViewSource):
    """The server process's view source: reads the loop's shared history and view slot.

    shared: the header-and-history SharedMemory. submit: hands a control back to the loop.
    Each request (:meth:`touch`) takes the slot's new view, if any, and asks for the next.
    """

    def __init__(self, info: RunInfo, calibration, submit, shared: shared_memory.SharedMemory):
        super().__init__(info, calibration, submit, None)
        self._shared = shared
        self._header = np.ndarray((8,), np.int64, buffer=shared.buf)
        self._shared_history = np.ndarray((HISTORY_TICKS, 4), np.float64, buffer=shared.buf, offset=64)
        self._layouts: dict[int, SlotLayout] = {}
        self._slot = None
        self._slot_arrays: dict[str, np.ndarray] = {}
        self._slot_gen = 0
        self._seen_seq = 0
        self._taken_at = -math.inf
        self._take_lock = threading.Lock()
        self.ending = False

    # fed by the events queue (the server's own thread)
    def add_layout(self, layout: SlotLayout) -> None:
        with self._take_lock:
            self._layouts[layout.generation] = layout

    def add_transitions(self, items: list[dict]) -> None:
        with self._lock:
            self.transitions = (self.transitions + items)[-200:]

    def end(self, exit_status: str) -> None:
        self.take_view()
        with self._lock:
            self.finished, self.exit_status = True, exit_status

    # what the server calls
    def touch(self) -> None:
        """A viewer asked for something: take the slot's new view, ask for the next one."""
        if not self.finished:
            self.take_view()

    async def fresh(self) -> None:
        """Wait (a few ticks at most) for a view newer than FRESH_S, if the run still goes."""
        t0 = time.monotonic()
        while (not self.finished and time.monotonic() - self._taken_at > FRESH_S
               and time.monotonic() - t0 < 3 * FRESH_S):
            await asyncio.sleep(0.01)
            self.take_view()

    def take_view(self) -> None:
        """If the loop has written a new view, copy it out; then hand the slot back (_WANT)."""
        with self._take_lock:
            h = self._header
            if h[_WANT] == 0 and h[_SEQ] != self._seen_seq:
                view = self._read()
                if view is not None:
                    self._seen_seq = int(h[_SEQ])
                    self._taken_at = time.monotonic()
                    with self._lock:
                        self._keep(view)
            if h[_WANT] == 0 and (h[_SEQ] == self._seen_seq):
                h[_WANT] = 1

    def _read(self) -> TickView | None:
        gen = int(self._header[_LAYOUT])
        if gen != self._slot_gen:
            layout = self._layouts.get(gen)
            if layout is None:  # its message is still on the way
                return None
            if self._slot is not None:
                self._slot_arrays = {}
                self._slot.close()
            self._slot = shared_memory.SharedMemory(name=layout.name)
            self._slot_arrays, self._slot_gen = layout.arrays(self._slot.buf), gen
        a = self._slot_arrays
        s = a["scalars"].copy()
        f, b = a["floats"].copy(), a["bools"].copy()
        stations = {name: f[i] for i, name in enumerate(_FLOAT_FIELDS)}
        stations.update({name: b[i] for i, name in enumerate(_BOOL_FIELDS)})
        stations["track_xy_px"] = np.ascontiguousarray(f[len(_FLOAT_FIELDS):].T)
        kind = bytes(a["kind"]).rstrip(b"\0").decode()
        vis = a["visible"].copy() if s[_S["has_visible"]] else None
        th = a["thermal"].copy() if s[_S["has_thermal"]] else None
        dropped = s[_S["frames_dropped"]]
        v = {name: s[i] for i, name in enumerate(_SCALARS)}
        return TickView(int(v["tick"]), float(v["t_s"]), float(v["alpha_per_L"]), float(v["alpha_measured_per_L"]),
                        float(v["centre_height_L"]), int(v["state"]), int(v["segment"]), kind, int(v["events"]),
                        int(v["safety_bits"]), bool(v["dark"]), float(v["compute_ms"]), bool(v["late"]),
                        stations, vis, th, extra={"late_ticks": int(v["late_ticks"]),
                                                  "frames_dropped": None if math.isnan(dropped) else int(dropped)})

    def history(self, since: int = 0) -> np.ndarray:
        n = int(self._header[_N_HIST])
        return self._shared_history[max(0, since):n].copy()

    def n_ticks(self) -> int:
        return int(self._header[_N_HIST])

    def close(self) -> None:
        self._slot_arrays = {}
        self._header = self._shared_history = None
        for shm in (self._slot, self._shared):
            if shm is not None:
                shm.close()


def _serve(info, calibration, host, port, token, shared_name, events, controls, ready) -> None:
    """The server process: the app over a SharedViewSource, until the run ends."""
    import os

    from labctl.live.server import LiveServer

    try:  # the loop has the machine first: the view takes what is left
        os.nice(10)
    except OSError:
        pass
    shared = shared_memory.SharedMemory(name=shared_name)
    source = SharedViewSource(info, calibration, controls.put_nowait, shared)
    try:
        server = LiveServer(source, host, port, token=token).start()
    except UsageError as exc:  # names --live and the address: reported as it is, exit 2
        ready.put(("usage", str(exc)))
        return
    except Exception as exc:  # noqa: BLE001 - reported to the loop's process, which exits 2
        ready.put(("error", str(exc)))
        return
    ready.put(("ok", server.url, server.token))
    while True:
        try:
            kind, payload = events.get(timeout=0.5)
        except queue.Empty:
            continue
        except (EOFError, OSError):
            break
        if kind == "layout":
            source.add_layout(payload)
        elif kind == "transitions":
            source.add_transitions(payload)
        elif kind == "ending":
            source.take_view()  # hands the slot back for the last tick's view
        elif kind == "end":
            source.end(payload)
            break
    time.sleep(0.5)  # let open pages see the ending
    server.stop()
    source.close()
