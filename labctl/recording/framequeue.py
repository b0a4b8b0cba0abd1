"""Bounded frame queues and the one thread that owns the session file.

HDF5 is not thread-safe for concurrent writes, and a write of a compressed 1080p frame takes
milliseconds, so the loop must not write itself. Instead a single :class:`RecorderThread`
owns the file and does every write; other threads only hand it work:

- tick jobs (the loop, 9 Hz): never dropped. Served first. The submitter may wait for the
  previous ticks to be committed, which is what makes "a SIGKILL loses at most the last tick"
  true (see :meth:`RecorderThread.submit_tick`).
- frames of free-running streams (a camera thread, 50 fps): offered to a :class:`FrameQueue`
  of fixed capacity. When it is full the offered frame is dropped, counted, and its counter
  listed, so memory never grows past ``capacity`` frames per stream however slow the disk is.

The thread talks to the file through a *sink* (see :class:`Sink`), so this module knows
nothing about HDF5 and is tested on its own.
"""

from __future__ import annotations

import collections
import threading
import time
from array import array
from typing import Any, Protocol

from labctl.recording.schema import RecordingError


class Sink(Protocol):
    """What the recorder thread drives. Every method is called from the recorder thread only."""

    def write_tick(self, job: Any) -> None:
        """Write one tick's rows and frames (not yet committed)."""

    def write_stream_frame(self, stream: str, item: Any) -> None:
        """Write one frame of a free-running stream (not yet committed)."""

    def commit(self, drops: dict[str, tuple[list[int], int]], late_commits: int) -> None:
        """Make everything written so far durable and visible: data, then the commit markers.

        drops: per free-running stream, (counters dropped since the last commit, total dropped).
        late_commits: ticks submitted so far while an earlier one was still uncommitted.
        """

    def heartbeat(self) -> None:
        """Nothing to write for a while: refresh the liveness mark."""


class FrameQueue:
    """A bounded FIFO of frames for one free-running stream, with drop accounting.

    capacity: most frames held at once; an offer to a full queue is dropped (the newest frame
        is the one lost, so what is queued stays in order and is written).
    lock: the condition shared with the recorder thread (offers wake it up).
    max_listed_drops: most dropped counters kept in memory between two commits; drops beyond
        it are still counted (``dropped_count``) but their counters are not listed.
    """

    def __init__(self, name: str, capacity: int, lock: threading.Condition, max_listed_drops: int = 100_000):
        if capacity < 1:
            raise ValueError(f"frame queue {name!r}: capacity must be >= 1, got {capacity}")
        self.name = name
        self.capacity = int(capacity)
        self._cond = lock
        self._items: collections.deque = collections.deque()
        self._pending_drops = array("q")
        self._max_listed = int(max_listed_drops)
        self.offered = 0
        self.dropped_count = 0
        self.unlisted_drops = 0
        self.high_water = 0
        self.closed = False

    def offer(self, item: Any, counter: int) -> bool:
        """Queue ``item`` if there is room; otherwise drop it and note ``counter``. Never blocks
        (beyond the short lock). Returns True if queued."""
        with self._cond:
            self.offered += 1
            if self.closed or len(self._items) >= self.capacity:
                self.dropped_count += 1
                if len(self._pending_drops) < self._max_listed:
                    self._pending_drops.append(int(counter))
                else:
                    self.unlisted_drops += 1
                self._cond.notify_all()
                return False
            self._items.append(item)
            self.high_water = max(self.high_water, len(self._items))
            self._cond.notify_all()
            return True

    def _pop_locked(self) -> Any | None:
        return self._items.popleft() if self._items else None

    def _take_drops_locked(self) -> tuple[list[int], int]:
        drops = self._pending_drops.tolist()
        self._pending_drops = array("q")
        return drops, self.dropped_count

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class RecorderThread:
    """The single thread that writes the session file through ``sink``.

    frame_queues: the free-running streams' queues (created with :meth:`make_queue`).
    max_pending_ticks: tick jobs held at most; a submitter blocks beyond it (ticks are never
        dropped), for at most ``backlog_timeout_s`` before :class:`RecorderBacklog` is raised.
    commit_interval_s: free-running frames written without a tick are committed at least this
        often (a crash loses at most this much of them, plus what was still queued).
    heartbeat_s: with nothing to write, ``sink.heartbeat()`` is called this often.
    """

    def __init__(
        self,
        sink: Sink,
        *,
        max_pending_ticks: int = 16,
        commit_interval_s: float = 0.1,
        heartbeat_s: float = 1.0,
        name: str = "labctl-recorder",
    ):
        self._sink = sink
        self._cond = threading.Condition()
        self._ticks: collections.deque = collections.deque()
        self._queues: dict[str, FrameQueue] = {}
        self._max_pending = int(max_pending_ticks)
        self._commit_interval_s = float(commit_interval_s)
        self._heartbeat_s = float(heartbeat_s)
        self._submitted = 0
        self._committed = 0
        self._uncommitted_frames = False
        self._stopping = False
        self.error: BaseException | None = None
        self.late_commits = 0
        self.frames_written: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)

    # -- set-up ------------------------------------------------------------------------
    def make_queue(self, stream: str, capacity: int) -> FrameQueue:
        if self._thread.is_alive():
            raise RuntimeError("queues must be made before the recorder thread starts")
        q = FrameQueue(stream, capacity, self._cond)
        self._queues[stream] = q
        self.frames_written[stream] = 0
        return q

    def start(self) -> None:
        self._thread.start()

    # -- producer side -----------------------------------------------------------------
    @property
    def committed_ticks(self) -> int:
        with self._cond:
            return self._committed

    def submit_tick(self, job: Any, *, wait_prev_s: float, backlog_timeout_s: float) -> bool:
        """Hand one tick to the recorder thread.

        First waits up to ``wait_prev_s`` for every earlier tick to be committed: normally they
        already are (a tick takes a few ms to write) and this costs a lock and a comparison.
        Returns False (and counts a late commit) if they were not, in which case a SIGKILL now
        could lose more than the last tick. Raises :class:`RecorderFailed` if the thread has
        failed, :class:`RecorderBacklog` if ``max_pending_ticks`` stay queued for
        ``backlog_timeout_s``.
        """
        with self._cond:
            self._raise_if_failed()
            on_time = True
            if self._committed < self._submitted:
                deadline = time.monotonic() + wait_prev_s
                while self._committed < self._submitted and self.error is None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    self._cond.wait(left)
                self._raise_if_failed()
                if self._committed < self._submitted:
                    on_time = False
                    self.late_commits += 1
            if len(self._ticks) >= self._max_pending:
                deadline = time.monotonic() + backlog_timeout_s
                while len(self._ticks) >= self._max_pending and self.error is None:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        raise RecorderBacklog(
                            f"the recorder is {len(self._ticks)} ticks behind for {backlog_timeout_s:g} s "
                            "(the disk cannot keep up)"
                        )
                    self._cond.wait(left)
                self._raise_if_failed()
            if self._stopping:
                raise RecorderFailed("the recorder is closing; no more ticks are accepted")
            self._ticks.append(job)
            self._submitted += 1
            self._cond.notify_all()
            return on_time

    def wait_committed(self, n_ticks: int, timeout_s: float) -> bool:
        """Wait until at least ``n_ticks`` ticks are committed; False on timeout or failure."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._committed < n_ticks and self.error is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return self._committed >= n_ticks

    def stop(self, timeout_s: float) -> bool:
        """Stop accepting work, write everything queued, commit, and end the thread.

        Returns True if the thread ended within ``timeout_s`` (it may still be writing if not).
        """
        with self._cond:
            self._stopping = True
            for q in self._queues.values():
                q.closed = True
            self._cond.notify_all()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        return not self._thread.is_alive()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def _raise_if_failed(self) -> None:
        if self.error is not None:
            raise RecorderFailed(f"recording failed: {type(self.error).__name__}: {self.error}") from self.error

    # -- recorder side -----------------------------------------------------------------
    def _next_frame_locked(self) -> tuple[str, Any] | None:
        # the fullest queue first, so one busy stream cannot starve another
        best = None
        for q in self._queues.values():
            if q._items and (best is None or len(q._items) > len(best._items)):
                best = q
        if best is None:
            return None
        return best.name, best._pop_locked()

    def _commit(self) -> None:
        with self._cond:
            drops = {name: q._take_drops_locked() for name, q in self._queues.items()}
        self._sink.commit(drops, self.late_commits)

    def _run(self) -> None:
        last_commit = time.monotonic()
        try:
            while True:
                with self._cond:
                    while True:
                        if self._ticks:
                            work = ("tick", self._ticks.popleft())
                            break
                        frame = self._next_frame_locked()
                        if frame is not None:
                            work = ("frame", frame)
                            break
                        if self._stopping:
                            work = ("stop", None)
                            break
                        if self._uncommitted_frames or any(q._pending_drops for q in self._queues.values()):
                            work = ("commit", None)
                            break
                        if time.monotonic() - last_commit >= self._heartbeat_s:
                            work = ("beat", None)
                            break
                        self._cond.wait(self._heartbeat_s)
                kind, payload = work
                if kind == "tick":
                    self._sink.write_tick(payload)
                    self._commit()
                    self._uncommitted_frames = False
                    last_commit = time.monotonic()
                    with self._cond:
                        self._committed += 1
                        self._cond.notify_all()
                elif kind == "frame":
                    stream, item = payload
                    self._sink.write_stream_frame(stream, item)
                    self.frames_written[stream] += 1
                    self._uncommitted_frames = True
                    if time.monotonic() - last_commit >= self._commit_interval_s:
                        self._commit()
                        self._uncommitted_frames = False
                        last_commit = time.monotonic()
                elif kind == "commit":
                    self._commit()
                    self._uncommitted_frames = False
                    last_commit = time.monotonic()
                elif kind == "beat":
                    self._sink.heartbeat()
                    last_commit = time.monotonic()
                else:  # stop: everything queued has been written above
                    self._commit()
                    return
        except BaseException as exc:  # noqa: BLE001 - reported to the producers, never lost
            with self._cond:
                self.error = exc
                for q in self._queues.values():
                    q.closed = True
                self._cond.notify_all()


class RecorderFailed(RecordingError):
    """The recorder thread stopped on an error; the message says which."""


class RecorderBacklog(RecordingError):
    """Ticks have been queued faster than the disk takes them for too long."""
