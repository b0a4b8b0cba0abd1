"""SessionWriter: one crash-safe HDF5 file per run.

Use::

    w = SessionWriter("run.h5", software_version=__version__)
    w.declare_field("t_loop_s", (), "f8", "s", "loop clock at the start of the tick")
    w.declare_field("temp_c", (201,), "f4", "degC", "T(S_j) at the tracked stations")
    w.declare_stream("visible", (1080, 1920), "u1", unit="DN", description="frame the loop used")
    w.declare_stream("visible50", (1080, 1920), "u1", mode="free", capacity_frames=32)
    w.add_snapshot("protocol", "protocol.yaml")
    w.start()                                  # creates every dataset, then enters SWMR mode
    for ...:                                   # the loop, one thread
        w.append_tick({"t_loop_s": t, "temp_c": T}, frames={"visible": vis_frame})
    ...                                        # a camera thread: w.offer_frame("visible50", f)
    w.close("completed")                       # or "aborted"/"failed" with a message

Crash safety. The file is created with ``libver='latest'``; every dataset the run will ever
need (per-tick fields, frame streams, commit markers, the exit status) is created before
``swmr_mode = True``, because nothing can be created and no attribute changed once SWMR writing
has started. A tick is committed as: write its rows and frames, ``flush``, write the commit
markers (``/session/ticks_complete`` and each stream's ``frames_complete``), ``flush``. Rows
beyond a marker may be torn by a crash and are ignored by the reader. ``append_tick`` first
waits (normally not at all) until the previous tick is committed, so a SIGKILL at any moment
loses at most the tick being appended. A power cut is not covered: nothing calls fsync.

Threads. One recorder thread owns the file and performs every HDF5 call (h5py releases the GIL
while HDF5 writes, ctypes while c-blosc compresses a frame: see :mod:`labctl.recording.chunks`,
whose two c-blosc threads share that work). ``append_tick`` validates and copies the small per-tick
values, queues the tick and returns: it costs tens of microseconds on the loop's side.
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import hashlib
import resource
import struct
import math
import os
import platform
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

import numpy as np
from h5py import h5s

from labctl.recording import schema as S
from labctl.recording.chunks import BloscChunkWriter
from labctl.recording.framequeue import FrameQueue, RecorderBacklog, RecorderFailed, RecorderThread
from labctl.errors import BadInput
from labctl.recording.schema import FieldSpec, RecordingError, StreamFrame, StreamSpec

#: a run is refused when less than this may be written where its session file goes, bytes
MIN_FREE_TO_START_BYTES = 8 * 1024 * 1024
#: writing stops (the run ends "failed", the file closed cleanly) when less than this plus
#: four times the largest tick written so far is left, bytes: room for the exit status and
#: HDF5's closing metadata
MIN_RESERVE_BYTES = 2 * 1024 * 1024


#: rows a tick field or a frame-metadata dataset is extended by when it is full (cut to the
#: rows written when the file is closed; a crashed file keeps the unwritten rows past its
#: markers, which readers never take)
GROW_ROWS = 256

#: each dataset's chunk cache in the writer: two of the largest tick-field chunks
CHUNK_CACHE_BYTES = 2 * S.TICK_CHUNK_TARGET_BYTES

#: allocations of at least this many bytes get their own mapping (glibc's M_MMAP_THRESHOLD)
MALLOC_MMAP_THRESHOLD_BYTES = 256 * 1024


def fix_malloc_mmap_threshold(threshold_bytes: int = MALLOC_MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold for this process; True if set (False: not glibc).

    Needed while a frame stream is written through HDF5's filter pipeline (lzf, gzip, or Blosc
    without hdf5plugin's library to call directly): each frame then makes frame-sized
    buffers (the filter's input and output) that glibc, once its dynamic threshold has risen
    past them, carves from the heap, where the small blocks allocated between them keep the
    freed space from being returned (docs/session-format.md, "Memory while recording"). A
    fixed threshold gives each large buffer its own mapping, returned when freed; the price
    is a page fault per page of every large buffer of the process, the simulator's and the
    pipeline's included (docs/speed.md, "Recording"). Blosc streams written by
    :class:`labctl.recording.chunks.BloscChunkWriter` do not need it.
    """
    import ctypes

    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # pragma: no cover - not glibc
        return False
    M_MMAP_THRESHOLD = -3
    return bool(mallopt(M_MMAP_THRESHOLD, int(threshold_bytes)))


class SessionInUse(RecordingError, BadInput):
    """The session file is being written by a live process; nothing was touched."""


_HDF5_LEFT_UNCLOSABLE: list[str] = []  # sessions whose HDF5 write failed in this process


def hdf5_left_unclosable() -> list[str]:
    """The sessions of this process whose writing HDF5 failed mid-write (not a refusal of
    labctl's, such as DiskFull): the process must then leave without HDF5's exit handler
    (``os._exit`` once everything else is closed), which would crash on them."""
    return list(_HDF5_LEFT_UNCLOSABLE)


class DiskFull(RecordingError):
    """Too little space is left for the session file (disk, quota or file-size limit)."""


def space_left_bytes(path: str | os.PathLike, current_size: int | None = None) -> tuple[int, str]:
    """(bytes that may still be written to the file ``path``, what limits it): the least of the
    free space of its filesystem (for this user) and this process's file-size limit
    (``ulimit -f``) less the file's size."""
    path = Path(path)
    folder = path.parent if not path.is_dir() else path
    st = os.statvfs(folder)
    left, why = st.f_bavail * st.f_frsize, f"free space on {folder}"
    soft, _hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    if soft != resource.RLIM_INFINITY:
        if current_size is None:
            try:
                current_size = path.stat().st_size
            except OSError:
                current_size = 0
        if soft - current_size < left:
            left, why = max(0, soft - current_size), "the file-size limit (ulimit -f)"
    return left, why


def _flock_bytes(kind: int) -> bytes:
    # struct flock: l_type, l_whence, l_start, l_len, l_pid (0 for open-file-description locks)
    return struct.pack("hhqqi", kind, os.SEEK_SET, 0, 0, 0)


def _writer_pid_of(path: Path) -> str:
    """The pid a live session file's writer recorded, as text ("unknown" if unreadable)."""
    try:
        import h5py

        with h5py.File(path, "r", swmr=True) as f:
            return str(int(f.attrs[S.ATTR_WRITER_PID]))
    except Exception:  # noqa: BLE001 - the file may be mid-creation
        return "unknown"


def lock_session_file(path: str | os.PathLike, overwrite: bool) -> int:
    """Open (create unless ``overwrite``) the session file and hold an exclusive lock on it.

    Returns the file descriptor; the lock lasts until it is closed. The lock is an
    open-file-description lock (``F_OFD_SETLK``): a second writer, in this or another process,
    is refused with :class:`SessionInUse` naming the live writer's pid; readers are not
    affected (they take no such lock), nor is HDF5's own ``flock``. Without ``overwrite`` an
    existing file is refused (created with O_EXCL: no race between checking and creating).
    Symbolic links are not followed.
    """
    path = Path(path)
    flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOFOLLOW", 0)
    if not overwrite:
        flags |= os.O_EXCL
    try:
        fd = os.open(path, flags, 0o644)
    except FileExistsError:
        raise RecordingError(f"{path}: file exists; refusing to overwrite another run's record") from None
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise RecordingError(f"{path}: is a symbolic link; refusing to write a session through it") from None
        raise RecordingError(f"{path}: cannot create the session file: {exc.strerror or exc}") from None
    cmd = getattr(fcntl, "F_OFD_SETLK", None)
    try:
        if cmd is not None:
            fcntl.fcntl(fd, cmd, _flock_bytes(fcntl.F_WRLCK))
        else:  # pragma: no cover - not Linux: a per-process POSIX lock
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        os.close(fd)
        if exc.errno in (errno.EAGAIN, errno.EACCES):
            raise SessionInUse(
                f"{path}: another labctl process (pid {_writer_pid_of(path)}) is recording into this file; "
                "a live session is never overwritten") from None
        if exc.errno not in (errno.EINVAL, errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP):
            raise RecordingError(f"{path}: cannot lock the session file: {exc.strerror or exc}") from None
        fd = os.open(path, os.O_RDWR | getattr(os, "O_CLOEXEC", 0))  # a filesystem without locks
    return fd


def check_session_output(path: str | os.PathLike, overwrite: bool) -> None:
    """Everything about a session file's path that can be checked before a run starts: its
    folder exists and is writable, an existing file is only replaced with ``overwrite`` and
    never while its writer is alive, and enough space is left (see
    ``MIN_FREE_TO_START_BYTES``). Raises :class:`BadInput` subclasses (exit 2)."""
    from labctl.errors import UsageError

    path = Path(path)
    folder = path.parent
    if not folder.is_dir():
        raise UsageError(f"--out {path}: the folder {folder} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise UsageError(f"--out {path}: the folder {folder} is not writable")
    if path.is_symlink():
        raise UsageError(f"--out {path}: is a symbolic link; give the real path")
    if path.exists():
        if not overwrite:
            raise UsageError(f"--out {path}: the file exists (a run never replaces another's record; "
                             "use --overwrite to replace it)")
        if path.is_dir():
            raise UsageError(f"--out {path}: is a folder")
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_CLOEXEC", 0))
        try:
            cmd = getattr(fcntl, "F_OFD_GETLK", None)
            if cmd is not None:
                got = fcntl.fcntl(fd, cmd, _flock_bytes(fcntl.F_WRLCK))
                if struct.unpack("hhqqi", got)[0] != fcntl.F_UNLCK:
                    raise SessionInUse(f"--out {path}: another labctl process (pid {_writer_pid_of(path)}) is "
                                       "recording into this file; a live session is never overwritten")
        finally:
            os.close(fd)
    left, why = space_left_bytes(path, 0)
    if left < MIN_FREE_TO_START_BYTES:
        raise UsageError(f"--out {path}: only {left / 1e6:.1f} MB may be written there ({why}); a session needs "
                         f"at least {MIN_FREE_TO_START_BYTES / 1e6:.0f} MB")


def as_stream_frame(obj: Any, what: str) -> StreamFrame:
    """A :class:`StreamFrame` from a StreamFrame, a :class:`labctl.frames.VisibleFrame` or
    :class:`~labctl.frames.ThermalFrame` (anything with image/temp_c, t_device_s and counter)."""
    if isinstance(obj, StreamFrame):
        return obj  # keeps its roi
    image = getattr(obj, "image", None)
    if image is None:
        image = getattr(obj, "temp_c", None)
    if image is None or not hasattr(obj, "t_device_s") or not hasattr(obj, "counter"):
        raise RecordingError(
            f"{what}: expected a StreamFrame, VisibleFrame or ThermalFrame, got {type(obj).__name__}"
        )
    return StreamFrame(image, obj.t_device_s, obj.counter, getattr(obj, "t_host_s", math.nan))


def _utc_iso(unix_s: float) -> str:
    return _dt.datetime.fromtimestamp(unix_s, _dt.timezone.utc).isoformat(timespec="milliseconds")


def _fit_utf8(text: str, n_bytes: int) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) <= n_bytes:
        return raw
    return raw[:n_bytes].decode("utf-8", "ignore").encode("utf-8")


def _one_line(error: BaseException) -> str:
    """An error's text on one line (HDF5's write errors span two)."""
    return " ".join(str(error).split())


def library_versions() -> str:
    import h5py

    parts = [
        f"python={platform.python_version()}",
        f"numpy={np.__version__}",
        f"h5py={h5py.version.version}",
        f"hdf5={h5py.version.hdf5_version}",
    ]
    try:
        import hdf5plugin

        parts.append(f"hdf5plugin={hdf5plugin.version}")
    except ImportError:
        parts.append("hdf5plugin=missing")
    return "; ".join(parts)


@dataclass(slots=True)
class _TickJob:
    index: int
    t_append_s: float
    values: dict[str, np.ndarray]
    frames: dict[str, StreamFrame]


class _H5Sink:
    """The HDF5 side; every method runs on the recorder thread (after ``start``)."""

    def __init__(self, f, fields: dict[str, FieldSpec], streams: dict[str, StreamSpec], path: Path, fd: int):
        self.f = f
        self.path = path
        self.fd = fd  # the locked descriptor of the same file: its size, cheaply
        self.max_tick_bytes = 0
        self._size_before: int | None = None
        self._reserved_to = 0  # the session file's blocks are allocated up to here (bytes)
        ticks = f[S.TICKS]
        self.tick_ds = {name: ticks[name] for name in (*S.BUILTIN_TICK_FIELDS, *fields)}
        self.streams = streams
        self.sg = {name: f[S.STREAMS][name] for name in streams}
        self.stream_ds = {
            name: {k: g[k] for k in (S.FRAMES, S.FRAME_T_DEVICE, S.FRAME_COUNTER, S.FRAME_T_HOST, S.FRAME_TICK)
                   + ((S.ROI_BLOCKS, S.KEYFRAME) if streams[name].roi_block_px else ())}
            for name, g in self.sg.items()
        }
        # ROI streams: index of the last full frame, and the blocks of the last stored frame
        # (None: it was full)
        self.last_keyframe: dict[str, int] = {name: -1 for name in streams}
        self.last_roi: dict[str, np.ndarray | None] = {name: None for name in streams}
        self.n_frames = {name: 0 for name in streams}
        self.n_dropped_rows = {name: 0 for name in streams}
        self.last_counter: dict[str, int | None] = {name: None for name in streams}
        self.committed_frames = {name: 0 for name in streams}
        # Blosc frame streams: each frame compressed into a buffer of the writer's and written
        # as its chunk (None: through HDF5's filter pipeline; see labctl.recording.chunks)
        self.chunk_writers = {name: BloscChunkWriter.for_dataset(d[S.FRAMES]) for name, d in self.stream_ds.items()}
        self.n_ticks = 0
        sess = f[S.SESSION]
        self.ticks_complete = sess[S.TICKS_COMPLETE]
        self.heartbeat_ds = sess[S.HEARTBEAT]
        self.late_ds = sess[S.LATE_COMMITS]
        self.committed_late = 0

    def filtered_by_hdf5(self) -> list[str]:
        """The frame streams whose frames go through HDF5's filter pipeline (a filter other
        than Blosc, or Blosc without its library to call: see ``fix_malloc_mmap_threshold``)."""
        return [name for name, d in self.stream_ds.items()
                if self.chunk_writers[name] is None and d[S.FRAMES].id.get_create_plist().get_nfilters() > 0]

    @staticmethod
    def _append(ds, n: int, value) -> None:
        """Write row n of a growing dataset (a tick field, a frame's metadata). The dataset is
        extended GROW_ROWS rows at a time and trimmed to the rows written when the file is
        closed (:meth:`_trim`): a resize and a high-level write per row cost ~90 us of the
        writer's CPU each, ~5 ms a tick for the ~50 tick fields. Readers take only the rows
        below the markers (ticks_complete, frames_complete)."""
        file_space = ds.id.get_space()
        if file_space.shape[0] <= n:
            ds.resize(n + GROW_ROWS, axis=0)
            file_space = ds.id.get_space()
        row = np.ascontiguousarray(value, dtype=ds.id.dtype).reshape((1, *file_space.shape[1:]))
        file_space.select_hyperslab((n,) + (0,) * (row.ndim - 1), row.shape)
        ds.id.write(h5s.create_simple(row.shape), file_space, row)

    def _trim(self) -> None:
        """Cut every dataset :meth:`_append` grows to the rows written (before the file's exit
        status: a closed file's datasets hold exactly its ticks and frames)."""
        for ds in (*self.tick_ds.values(), *(g[S.FRAME_OF_TICK] for g in self.sg.values() if S.FRAME_OF_TICK in g)):
            if ds.shape[0] != self.n_ticks:
                ds.resize(self.n_ticks, axis=0)
        for name, d in self.stream_ds.items():
            for key, ds in d.items():
                if key != S.FRAMES and ds.shape[0] != self.n_frames[name]:
                    ds.resize(self.n_frames[name], axis=0)

    def _append_image(self, stream: str, n: int, image: np.ndarray) -> None:
        ds = self.stream_ds[stream][S.FRAMES]
        ds.resize(n + 1, axis=0)
        direct = self.chunk_writers[stream]
        if direct is None:
            ds[n] = image
        else:
            direct.write(n, image)

    def _append_frame(self, stream: str, fr: StreamFrame, tick: int) -> int:
        i = self.n_frames[stream]
        d = self.stream_ds[stream]
        spec = self.streams[stream]
        if spec.roi_block_px:
            roi = fr.roi
            if roi is not None and (roi.all() or self.last_keyframe[stream] < 0):
                roi = None  # every block, or nothing yet to fill the rest from: a full frame
            if roi is None:
                self._append_image(stream, i, fr.image)
                self._append(d[S.ROI_BLOCKS], i, np.ones(spec.roi_grid, dtype=np.uint8))
                self.last_keyframe[stream] = i
            else:
                self._append_image(stream, i, S.paste_blocks(roi, spec.roi_block_px, fr.image, 0))
                self._append(d[S.ROI_BLOCKS], i, roi.astype(np.uint8))
            self._append(d[S.KEYFRAME], i, self.last_keyframe[stream])
            self.last_roi[stream] = roi
        else:
            self._append_image(stream, i, fr.image)
        self._append(d[S.FRAME_T_DEVICE], i, fr.t_device_s)
        self._append(d[S.FRAME_COUNTER], i, fr.counter)
        self._append(d[S.FRAME_T_HOST], i, fr.t_host_s)
        self._append(d[S.FRAME_TICK], i, tick)
        self.n_frames[stream] = i + 1
        self.last_counter[stream] = int(fr.counter)
        return i

    def check_space(self) -> int:
        """Raise DiskFull unless the reserve (MIN_RESERVE_BYTES + 4 x the largest tick so far)
        is left, and hold that reserve: the blocks past HDF5's end of file are allocated in the
        session file itself (``posix_fallocate``), so another process filling the disk, or a
        quota, cannot take them before this tick's writes and the closing metadata land there.
        Returns HDF5's size of the file, bytes.

        A write that fails for want of space leaves HDF5 in a state it cannot close from (the
        failed close frees the file but leaves its datasets' ids, and the library's exit
        handler then closes those: a segfault), so writing stops while the reserve is held."""
        size = self.f.id.get_filesize()
        need = MIN_RESERVE_BYTES + 4 * self.max_tick_bytes
        on_disk = os.fstat(self.fd).st_size
        left, why = space_left_bytes(self.path, on_disk)
        left += max(0, on_disk - size)  # held already, in the file
        if left < need:
            raise DiskFull(f"only {left / 1e6:.1f} MB left ({why}), less than the {need / 1e6:.1f} MB kept in reserve; "
                           f"recording stopped after {self.n_ticks} ticks")
        if self._reserved_to < size + need:
            try:
                os.posix_fallocate(self.fd, size, need)
            except OSError as exc:
                if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
                    raise
                raise DiskFull(f"the {need / 1e6:.1f} MB kept in reserve could not be held ({exc.strerror}); "
                               f"recording stopped after {self.n_ticks} ticks") from None
            self._reserved_to = size + need
        return size

    def write_tick(self, job: _TickJob) -> None:
        self._size_before = self.check_space()
        n = job.index
        self._append(self.tick_ds[S.TICK_INDEX], n, n)
        self._append(self.tick_ds[S.TICK_T_APPEND], n, job.t_append_s)
        for name, value in job.values.items():
            self._append(self.tick_ds[name], n, value)
        for name, spec in self.streams.items():
            if spec.mode != "tick":
                continue
            fr = job.frames.get(name)
            if fr is None:
                idx = -1
            elif spec.dedupe_counter and self.last_counter[name] == int(fr.counter) and self._covers(name, fr.roi):
                idx = self.n_frames[name] - 1
            else:
                idx = self._append_frame(name, fr, n)
            self._append(self.sg[name][S.FRAME_OF_TICK], n, idx)
        self.n_ticks = n + 1

    def _covers(self, stream: str, roi: np.ndarray | None) -> bool:
        """The last stored frame of ``stream`` holds every pixel ``roi`` asks for."""
        if not self.streams[stream].roi_block_px:
            return True
        last = self.last_roi[stream]  # None: the full frame, which holds every pixel
        return last is None or (roi is not None and np.array_equal(roi, last))

    def write_stream_frame(self, stream: str, item: StreamFrame) -> None:
        self.check_space()
        self._append_frame(stream, item, -1)

    def commit(self, drops: dict[str, tuple[list[int], int]], late_commits: int) -> None:
        for name, (counters, _total) in drops.items():
            if counters:
                ds = self.sg[name][S.DROPPED_COUNTER]
                k = self.n_dropped_rows[name]
                ds.resize(k + len(counters), axis=0)
                ds[k:] = np.asarray(counters, dtype=np.int64)
                self.n_dropped_rows[name] = k + len(counters)
        self.f.flush()  # every row and frame is in the file before a marker says so
        # frame markers before the tick marker: a live reader reads ticks_complete first, so
        # every frame a whole tick points at is already whole when it reads frames_complete
        for name in self.streams:
            if self.n_frames[name] != self.committed_frames[name]:
                self.sg[name][S.FRAMES_COMPLETE][()] = self.n_frames[name]
                self.committed_frames[name] = self.n_frames[name]
        self.ticks_complete[()] = self.n_ticks
        for name, (_counters, total) in drops.items():
            self.sg[name][S.DROPPED_COUNT][()] = total
        if late_commits != self.committed_late:
            self.late_ds[()] = late_commits
            self.committed_late = late_commits
        self.heartbeat_ds[()] = time.time()
        self.f.flush()
        if self._size_before is not None:
            self.max_tick_bytes = max(self.max_tick_bytes, self.f.id.get_filesize() - self._size_before)
            self._size_before = None

    def heartbeat(self) -> None:
        self.heartbeat_ds[()] = time.time()
        self.f.flush()

    def finalize(self, status: str, message: str) -> None:
        self._trim()
        sess = self.f[S.SESSION]
        now = time.time()
        sess[S.EXIT_MESSAGE][()] = _fit_utf8(message, S.EXIT_MESSAGE_BYTES)
        sess[S.END_UNIX_S][()] = now
        sess[S.END_UTC][()] = _fit_utf8(_utc_iso(now), S.END_UTC_BYTES)
        self.f.flush()
        sess[S.EXIT_STATUS][()] = status.encode("ascii")  # last: its presence means "closed"
        self.f.flush()


class SessionWriter:
    """Writes one session file; see the module docstring for the protocol.

    path: the file to create (its directory must exist). An existing file is refused unless
        ``overwrite`` is True: a run must never replace another run's record by accident.
    fields, streams: declarations, or use :meth:`declare_field` / :meth:`declare_stream`.
    snapshots: {name: path, bytes or str} of configuration files to store; see :meth:`add_snapshot`.
    metadata: {name: str | int | float | bool} stored as attributes of ``/metadata``.
    software_version: stored at the root; defaults to ``labctl.__version__``.
    clock: the loop's clock, used for each tick's ``t_append_s`` (s); default time.monotonic.
    commit_wait_s: how long ``append_tick`` waits for the previous tick to be committed before
        giving up the "at most the last tick" guarantee for this tick (counted in
        ``/session/late_commits``). The tick is never dropped either way.
    max_pending_ticks, backlog_timeout_s: at most this many ticks queued; beyond, append_tick
        blocks, and raises RecordingError after ``backlog_timeout_s``.
    commit_interval_s: free-running stream frames are committed at least this often.
    copy_frames: copy frame arrays on hand-over (default: no, the producer promises not to
        write to an array after handing it over, as :mod:`labctl.frames` requires).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        *,
        fields: Iterable[FieldSpec] = (),
        streams: Iterable[StreamSpec] = (),
        snapshots: Mapping[str, Any] | None = None,
        metadata: Mapping[str, Any] | None = None,
        software_version: str | None = None,
        overwrite: bool = False,
        clock: Callable[[], float] = time.monotonic,
        commit_wait_s: float = 0.05,
        max_pending_ticks: int = 16,
        backlog_timeout_s: float = 5.0,
        commit_interval_s: float = 0.1,
        copy_frames: bool = False,
    ):
        self.path = Path(path)
        self._fields: dict[str, FieldSpec] = {}
        self._streams: dict[str, StreamSpec] = {}
        self._snapshots: dict[str, tuple[bytes, str]] = {}
        self._metadata: dict[str, Any] = {}
        if software_version is None:
            from labctl import __version__ as software_version
        self.software_version = str(software_version)
        self._overwrite = bool(overwrite)
        self._clock = clock
        self._commit_wait_s = float(commit_wait_s)
        self._max_pending = int(max_pending_ticks)
        self._backlog_timeout_s = float(backlog_timeout_s)
        self._commit_interval_s = float(commit_interval_s)
        self._copy_frames = bool(copy_frames)
        self._state = "declaring"  # -> "running" -> "closed"
        self._file = None
        self._lock_fd: int | None = None
        self._sink: _H5Sink | None = None
        self._thread: RecorderThread | None = None
        self._queues: dict[str, FrameQueue] = {}
        self._n_appended = 0
        self.exit_status: str | None = None
        self.compression_used: dict[str, str] = {}
        for spec in fields:
            self._add_field(spec)
        for spec in streams:
            self._add_stream(spec)
        for name, source in (snapshots or {}).items():
            self.add_snapshot(name, source)
        for key, value in (metadata or {}).items():
            self.set_metadata(key, value)

    # -- declaration (before start) ----------------------------------------------------
    def _require(self, state: str, action: str) -> None:
        if self._state != state:
            when = {"declaring": "before start()", "running": "between start() and close()"}[state]
            raise RecordingError(f"{self.path}: {action} is only possible {when} (writer is {self._state})")

    def _add_field(self, spec: FieldSpec) -> None:
        self._require("declaring", "declaring a tick field")
        if not isinstance(spec, FieldSpec):
            raise RecordingError(f"{self.path}: fields must be FieldSpec, got {type(spec).__name__}")
        if spec.name in self._fields:
            raise RecordingError(f"{self.path}: tick field {spec.name!r} is declared twice")
        self._fields[spec.name] = spec

    def _add_stream(self, spec: StreamSpec) -> None:
        self._require("declaring", "declaring a stream")
        if not isinstance(spec, StreamSpec):
            raise RecordingError(f"{self.path}: streams must be StreamSpec, got {type(spec).__name__}")
        if spec.name in self._streams:
            raise RecordingError(f"{self.path}: stream {spec.name!r} is declared twice")
        self._streams[spec.name] = spec

    def declare_field(self, name: str, shape: tuple[int, ...] = (), dtype: Any = "f8", unit: str = "",
                      description: str = "") -> FieldSpec:
        """Declare a per-tick field (see :class:`~labctl.recording.schema.FieldSpec`)."""
        spec = FieldSpec(name, tuple(shape), dtype, unit, description)
        self._add_field(spec)
        return spec

    def declare_stream(self, name: str, shape: tuple[int, ...], dtype: Any, *, mode: str = "tick",
                       compression: str = S.DEFAULT_FRAME_COMPRESSION, capacity_frames: int = 32,
                       dedupe_counter: bool = True, unit: str = "", description: str = "",
                       roi_block_px: int = 0) -> StreamSpec:
        """Declare a frame stream (see :class:`~labctl.recording.schema.StreamSpec`)."""
        spec = StreamSpec(name, tuple(shape), dtype, mode, compression, capacity_frames, dedupe_counter,
                          unit, description, roi_block_px)
        self._add_stream(spec)
        return spec

    def add_snapshot(self, name: str, source: str | os.PathLike | bytes, *, source_path: str | None = None) -> None:
        """Store a configuration file's bytes as ``/config/<name>``.

        source: a path (str or PathLike; the file is read now, so later edits do not change the
            record), or the bytes themselves (e.g. a configuration after command-line overrides).
        source_path: the path to record; defaults to the absolute path read, or "<memory>".
        """
        self._require("declaring", "adding a snapshot")
        S.check_snapshot_name(name)
        if name in self._snapshots:
            raise RecordingError(f"{self.path}: snapshot {name!r} is added twice")
        if isinstance(source, (bytes, bytearray, memoryview)):
            data, where = bytes(source), source_path or "<memory>"
        elif isinstance(source, (str, os.PathLike)):
            p = Path(source)
            try:
                data = p.read_bytes()
            except OSError as exc:
                raise RecordingError(f"snapshot {name!r}: cannot read {p}: {exc.strerror or exc}") from None
            where = source_path or str(p.resolve())
        else:
            raise RecordingError(f"snapshot {name!r}: source must be a path or bytes, got {type(source).__name__}")
        self._snapshots[name] = (data, where)

    def set_metadata(self, key: str, value: Any) -> None:
        """Store a run attribute (str, int, float or bool) under ``/metadata``."""
        self._require("declaring", "setting metadata")
        if not isinstance(key, str) or not key:
            raise RecordingError(f"{self.path}: metadata key {key!r} must be a non-empty string")
        if not isinstance(value, (str, int, float, bool, np.integer, np.floating, np.bool_)):
            raise RecordingError(
                f"{self.path}: metadata {key!r}: value {value!r} must be a str, int, float or bool"
            )
        self._metadata[key] = value

    @property
    def fields(self) -> dict[str, FieldSpec]:
        return dict(self._fields)

    @property
    def streams(self) -> dict[str, StreamSpec]:
        return dict(self._streams)

    # -- start -------------------------------------------------------------------------
    def start(self) -> "SessionWriter":
        """Create the file with every dataset, enter SWMR mode and start the recorder thread."""
        self._require("declaring", "start()")
        import h5py

        if not self.path.parent.is_dir():
            raise RecordingError(f"{self.path}: directory {self.path.parent} does not exist")
        self._lock_fd = lock_session_file(self.path, self._overwrite)
        try:
            left, why = space_left_bytes(self.path, 0)
            if left < MIN_FREE_TO_START_BYTES:
                raise DiskFull(f"{self.path}: only {left / 1e6:.1f} MB may be written ({why}); a session needs "
                               f"at least {MIN_FREE_TO_START_BYTES / 1e6:.0f} MB")
            try:
                # the chunk cache of each dataset holds just the chunk being appended to (tick
                # fields: <= 16 kB): HDF5's default of 1 MB per dataset kept every chunk it had
                # written, which grew the process by ~40 MB per experiment-hour without --out
                # frames (the 8 kB chunks of a scalar field fill 1 MB in 4 hours)
                f = h5py.File(self.path, "w", libver="latest", rdcc_nbytes=CHUNK_CACHE_BYTES, rdcc_w0=1.0)
            except OSError as exc:
                raise RecordingError(f"{self.path}: cannot create the session file: {exc}") from None
            try:
                # hold the start's space in the file before HDF5 writes the layout and the
                # snapshots into it: a write that fails leaves HDF5 unable to close (see
                # _H5Sink.check_space)
                try:
                    os.posix_fallocate(self._lock_fd, 0, MIN_FREE_TO_START_BYTES)
                except OSError as exc:
                    if exc.errno not in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
                        raise
                    raise DiskFull(f"{self.path}: the {MIN_FREE_TO_START_BYTES / 1e6:.0f} MB a session needs to start "
                                   f"could not be held ({exc.strerror})") from None
                self._create_layout(f)
                f.flush()
                f.swmr_mode = True
            except BaseException:
                f.close()
                raise
        except BaseException:
            self.path.unlink(missing_ok=True)
            os.close(self._lock_fd)
            self._lock_fd = None
            raise
        self._file = f
        self._sink = _H5Sink(f, self._fields, self._streams, self.path, self._lock_fd)
        if self._sink.filtered_by_hdf5():
            fix_malloc_mmap_threshold()
        self._thread = RecorderThread(
            self._sink, max_pending_ticks=self._max_pending, commit_interval_s=self._commit_interval_s
        )
        for name, spec in self._streams.items():
            if spec.mode == "free":
                self._queues[name] = self._thread.make_queue(name, spec.capacity_frames)
        self._thread.start()
        self._state = "running"
        return self

    def _create_layout(self, f) -> None:
        import h5py

        now = time.time()
        f.attrs[S.ATTR_FORMAT_NAME] = S.FORMAT_NAME
        f.attrs[S.ATTR_FORMAT_VERSION] = S.format_version_string()
        f.attrs[S.ATTR_SOFTWARE_VERSION] = self.software_version
        f.attrs[S.ATTR_CREATED_UTC] = _utc_iso(now)
        f.attrs[S.ATTR_CREATED_UNIX_S] = now
        f.attrs[S.ATTR_WRITER_PID] = os.getpid()
        f.attrs[S.ATTR_WRITER_HOST] = socket.gethostname()
        f.attrs[S.ATTR_LIBRARY_VERSIONS] = library_versions()
        f.attrs[S.ATTR_READING_FRAMES] = S.READING_FRAMES

        cfg = f.create_group(S.CONFIG)
        for name, (data, where) in self._snapshots.items():
            ds = cfg.create_dataset(name, data=np.frombuffer(data, dtype=np.uint8))
            ds.attrs["source_path"] = where
            ds.attrs["sha256"] = hashlib.sha256(data).hexdigest()
            ds.attrs["size_bytes"] = len(data)

        meta = f.create_group(S.METADATA)
        for key, value in self._metadata.items():
            meta.attrs[key] = value

        ticks = f.create_group(S.TICKS)
        self._create_tick_dataset(ticks, S.TICK_INDEX, (), np.dtype("i8"), 1024, "count",
                                  "tick index (row number), written with the row")
        self._create_tick_dataset(ticks, S.TICK_T_APPEND, (), np.dtype("f8"), 1024, "s",
                                  "writer clock when the loop appended the tick")
        for name, spec in self._fields.items():
            self._create_tick_dataset(ticks, name, spec.shape, spec.dtype, spec.chunk_rows, spec.unit,
                                      spec.description)

        streams = f.create_group(S.STREAMS)
        for name, spec in self._streams.items():
            g = streams.create_group(name)
            used, kwargs = S.resolve_compression(spec.compression)
            self.compression_used[name] = used
            d = g.create_dataset(S.FRAMES, shape=(0, *spec.shape), maxshape=(None, *spec.shape),
                                 chunks=(1, *spec.shape), dtype=spec.dtype, **kwargs)
            d.attrs["unit"] = spec.unit
            d.attrs["description"] = spec.description
            d.attrs["compression"] = used
            g.attrs["mode"] = spec.mode
            g.attrs["compression_requested"] = spec.compression
            g.attrs["compression"] = used
            g.attrs["dedupe_counter"] = bool(spec.dedupe_counter)
            g.attrs["capacity_frames"] = int(spec.capacity_frames)
            g.attrs["roi_block_px"] = int(spec.roi_block_px)
            if spec.roi_block_px:
                by, bx = spec.roi_grid
                r = g.create_dataset(S.ROI_BLOCKS, shape=(0, by, bx), maxshape=(None, by, bx), chunks=(1, by, bx),
                                     dtype="u1", **kwargs)
                r.attrs["description"] = (f"1 for each {spec.roi_block_px} x {spec.roi_block_px} px block the frame "
                                          "holds; the other pixels are zero here and are the keyframe's")
                k = g.create_dataset(S.KEYFRAME, shape=(0,), maxshape=(None,), chunks=(S.FRAME_META_CHUNK_ROWS,),
                                     dtype="i8")
                k.attrs["description"] = "index of the full frame that fills the pixels outside roi_blocks"
            for key, dt, unit, desc in (
                (S.FRAME_T_DEVICE, "f8", "s", "device timestamp of the frame"),
                (S.FRAME_COUNTER, "i8", "count", "device frame counter"),
                (S.FRAME_T_HOST, "f8", "s", "host time the frame reached labctl"),
                (S.FRAME_TICK, "i8", "count", "tick the frame was recorded with (-1: free-running)"),
            ):
                m = g.create_dataset(key, shape=(0,), maxshape=(None,), chunks=(S.FRAME_META_CHUNK_ROWS,),
                                     dtype=dt)
                m.attrs["unit"] = unit
                m.attrs["description"] = desc
            if spec.mode == "tick":
                ft = g.create_dataset(S.FRAME_OF_TICK, shape=(0,), maxshape=(None,),
                                      chunks=(S.TICK_CHUNK_MAX_ROWS,), dtype="i8")
                ft.attrs["description"] = "index into frames of the frame each tick used; -1: none"
            g.create_dataset(S.FRAMES_COMPLETE, data=np.int64(0))
            g.create_dataset(S.DROPPED_COUNT, data=np.int64(0))
            g.create_dataset(S.DROPPED_COUNTER, shape=(0,), maxshape=(None,), chunks=(S.FRAME_META_CHUNK_ROWS,),
                             dtype="i8")

        sess = f.create_group(S.SESSION)
        sess.create_dataset(S.TICKS_COMPLETE, data=np.int64(0))
        sess.create_dataset(S.HEARTBEAT, data=np.float64(now))
        sess.create_dataset(S.LATE_COMMITS, data=np.int64(0))
        sess.create_dataset(S.EXIT_STATUS, data=b"", dtype=h5py.string_dtype("ascii", S.EXIT_STATUS_BYTES))
        sess.create_dataset(S.EXIT_MESSAGE, data=b"", dtype=h5py.string_dtype("utf-8", S.EXIT_MESSAGE_BYTES))
        sess.create_dataset(S.END_UTC, data=b"", dtype=h5py.string_dtype("ascii", S.END_UTC_BYTES))
        sess.create_dataset(S.END_UNIX_S, data=np.float64(np.nan))

    @staticmethod
    def _create_tick_dataset(group, name: str, shape: tuple[int, ...], dtype: np.dtype, chunk_rows: int,
                             unit: str, description: str) -> None:
        # No filter, not even fletcher32: a growing chunk is rewritten in place at every commit,
        # and a SIGKILL in the middle of that write leaves it half new, half old. Unfiltered, the
        # committed rows are rewritten with the bytes they already had, so they survive; with a
        # checksum over the chunk (or compression) the whole chunk, committed rows included,
        # became unreadable (seen under load: 1 file in ~20 kills, "filter returned failure").
        ds = group.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), chunks=(chunk_rows, *shape),
                                  dtype=dtype)
        ds.attrs["unit"] = unit
        ds.attrs["description"] = description

    # -- running -----------------------------------------------------------------------
    def _coerce_image(self, spec: StreamSpec, fr: StreamFrame) -> StreamFrame:
        img = np.asarray(fr.image)
        if img.shape != spec.shape:
            raise RecordingError(
                f"{self.path}: stream {spec.name!r}: frame shape {img.shape} is not the declared {spec.shape}"
            )
        if img.dtype != spec.dtype:
            if not np.can_cast(img.dtype, spec.dtype, "same_kind"):
                raise RecordingError(
                    f"{self.path}: stream {spec.name!r}: frame dtype {img.dtype} cannot be stored as {spec.dtype}"
                )
            img = img.astype(spec.dtype)
        elif self._copy_frames:
            img = img.copy()
        roi = fr.roi
        if roi is not None:
            if not spec.roi_block_px:
                raise RecordingError(f"{self.path}: stream {spec.name!r}: a frame with a region of interest needs a "
                                     "stream declared with roi_block_px")
            roi = np.array(roi, dtype=bool, copy=True)
            if roi.shape != spec.roi_grid:
                raise RecordingError(f"{self.path}: stream {spec.name!r}: roi shape {roi.shape} is not the "
                                     f"{spec.roi_grid} blocks of {spec.roi_block_px} px of its frames")
        return StreamFrame(img, float(fr.t_device_s), int(fr.counter), float(fr.t_host_s), roi)

    def append_tick(self, values: Mapping[str, Any], frames: Mapping[str, Any] | None = None) -> int:
        """Record one tick; returns its index (0, 1, ...). Call from one thread (the loop).

        values: {field name: value} for every declared field, each of the declared shape and a
            dtype that casts to the declared one ("same_kind": no float into an int field).
            Values are copied, so the caller may reuse its arrays.
        frames: {tick stream name: StreamFrame | VisibleFrame | ThermalFrame} used this tick;
            a stream left out records -1 (no frame) for this tick.
        """
        self._require("running", "append_tick()")
        rows: dict[str, np.ndarray] = {}
        for name, spec in self._fields.items():
            if name not in values:
                raise RecordingError(f"{self.path}: tick {self._n_appended}: field {name!r} is missing")
            arr = np.asarray(values[name])
            if arr.shape != spec.shape:
                raise RecordingError(
                    f"{self.path}: tick field {name!r}: shape {arr.shape} is not the declared {spec.shape}"
                )
            if arr.dtype != spec.dtype and not np.can_cast(arr.dtype, spec.dtype, "same_kind"):
                raise RecordingError(
                    f"{self.path}: tick field {name!r}: dtype {arr.dtype} cannot be stored as {spec.dtype} "
                    f"(value {values[name]!r})"
                )
            rows[name] = np.array(arr, dtype=spec.dtype, copy=True)
        if len(values) != len(rows):
            unknown = sorted(set(values) - set(self._fields))
            raise RecordingError(f"{self.path}: tick field(s) {unknown} were not declared")
        shown: dict[str, StreamFrame] = {}
        for name, obj in (frames or {}).items():
            spec = self._streams.get(name)
            if spec is None or spec.mode != "tick":
                raise RecordingError(f"{self.path}: {name!r} is not a declared tick stream")
            shown[name] = self._coerce_image(spec, as_stream_frame(obj, f"stream {name!r}"))
        job = _TickJob(self._n_appended, float(self._clock()), rows, shown)
        try:
            self._thread.submit_tick(job, wait_prev_s=self._commit_wait_s, backlog_timeout_s=self._backlog_timeout_s)
        except (RecorderFailed, RecorderBacklog) as exc:
            raise RecordingError(f"{self.path}: {exc}") from exc.__cause__
        self._n_appended += 1
        return job.index

    def offer_frame(self, stream: str, frame: Any) -> bool:
        """Queue a frame of a free-running stream; False if it was dropped (queue full, writer
        closing, closed or failed: a camera thread racing ``close`` is not an error). Never
        blocks. Safe to call from any thread."""
        spec = self._streams.get(stream)
        if spec is None or spec.mode != "free":
            raise RecordingError(f"{self.path}: {stream!r} is not a declared free-running stream")
        if self._state == "declaring":
            raise RecordingError(f"{self.path}: offer_frame() needs a started writer (call start() first)")
        fr = self._coerce_image(spec, as_stream_frame(frame, f"stream {stream!r}"))
        return self._queues[stream].offer(fr, fr.counter)

    def stats(self) -> dict[str, Any]:
        """Counters for a status line: ticks appended/committed, late commits, and per stream
        frames written, offered, dropped and the queue's high-water mark."""
        out: dict[str, Any] = {"ticks_appended": self._n_appended, "ticks_committed": 0, "late_commits": 0,
                               "streams": {}}
        if self._thread is None:
            return out
        out["ticks_committed"] = self._thread.committed_ticks
        out["late_commits"] = self._thread.late_commits
        for name, spec in self._streams.items():
            s: dict[str, Any] = {"frames_written": self._thread.frames_written.get(name, 0)}
            if spec.mode == "free":
                q = self._queues[name]
                s.update(offered=q.offered, dropped=q.dropped_count, high_water=q.high_water,
                         capacity=q.capacity)
            else:
                s["frames_written"] = self._sink.n_frames[name] if self._sink else 0
            out["streams"][name] = s
        return out

    # -- close -------------------------------------------------------------------------
    def close(self, status: str = "completed", message: str = "", timeout_s: float = 60.0) -> None:
        """Write everything queued, the exit status and message, and close the file.

        status: "completed", "aborted" (stopped by the operator or a safety interlock) or
            "failed" (an error). If the recorder itself failed, "failed" is written whatever
            ``status`` says, with the recorder's error in the message, and RecordingError is
            raised after closing. Closing twice is a no-op.
        """
        if status not in S.EXIT_STATUSES:
            raise RecordingError(f"{self.path}: exit status {status!r} is not one of {S.EXIT_STATUSES}")
        if self._state == "closed":
            return
        if self._state == "declaring":
            self._state = "closed"
            return
        self._state = "closed"
        if not self._thread.stop(timeout_s):
            raise RecordingError(
                f"{self.path}: the recorder did not finish writing within {timeout_s:g} s; the file is "
                "left without an exit status (it reads as crashed)"
            )
        error = self._thread.error
        if error is not None and not isinstance(error, RecordingError):
            # HDF5 itself failed mid-write: it cannot close this file any more, and its exit
            # handler would segfault closing what is left (h5py #914, #2160; HDF5 #6601)
            _HDF5_LEFT_UNCLOSABLE.append(str(self.path))
        if error is not None:
            status = "failed"
            why = f"recording failed: {type(error).__name__}: {_one_line(error)}"
            message = why + (f"; {message}" if message and why not in message else "")
        try:
            self._sink.finalize(status, message)
            self.exit_status = status
        except Exception as exc:  # noqa: BLE001 - the file must still be closed
            error = error or exc
        finally:
            try:
                self._file.close()
                self._release_reserve()
            except Exception as exc:  # noqa: BLE001
                error = error or exc
            finally:
                os.close(self._lock_fd)
                self._lock_fd = None
        if error is not None:
            raise RecordingError(f"{self.path}: recording failed: {type(error).__name__}: "
                                 f"{_one_line(error)}") from error

    def _release_reserve(self) -> None:
        """Give back the blocks reserved past HDF5's end of file (see ``_H5Sink.check_space``):
        the closed file ends at the end-of-file address its superblock records."""
        from labctl.recording.reader import read_superblock

        sb = read_superblock(self.path)
        if sb is not None and os.fstat(self._lock_fd).st_size > sb.base_address + sb.eof_address:
            os.ftruncate(self._lock_fd, sb.base_address + sb.eof_address)

    def __enter__(self) -> "SessionWriter":
        """``with SessionWriter(...) as w:`` declare, ``w.start()``, append; the exit status is
        written on leaving: "completed", "aborted" on KeyboardInterrupt, "failed" on an error."""
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close("completed")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("aborted", "interrupted (KeyboardInterrupt)")
        else:
            try:
                self.close("failed", f"{exc_type.__name__}: {exc}")
            except RecordingError:
                pass  # the original exception is the one to see
