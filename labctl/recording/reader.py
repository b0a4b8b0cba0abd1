"""SessionReader: read a session file that is complete, crashed, still being written, or damaged.

How a file is opened depends on its superblock (read here directly, before HDF5 sees it):

- closed normally: plain read-only.
- open for SWMR writing, writer alive (same host and its pid exists, heartbeat recent): SWMR
  read mode; :meth:`SessionReader.refresh` follows the run as it grows.
- open for writing but the writer is gone (SIGKILL, power cut of the process): read through an
  in-memory copy of the superblock with the "open for write" flags cleared (what ``h5clear -s``
  does on disk, without touching the file). SWMR guaranteed the file is consistent.
- truncated (shorter than the end-of-file address its superblock records) with no live
  writer: the same, with the recorded end of file lowered to the real size, so reads of
  anything in the missing part fail at once with an error instead of returning zeros or
  retrying (which SWMR read mode does). (A live writer's file can be shorter than that
  address for a moment, space allocated but not yet written: the writer is asked about
  first, and such a file is opened live.)

In every case only whole ticks (rows below ``/session/ticks_complete``) and whole frames are
returned; :attr:`SessionReader.problems` lists what is wrong with the file and
:meth:`SessionReader.verify` finds how much of it is intact.
"""

from __future__ import annotations

import hashlib
import io
import os
import socket
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labctl.recording import schema as S
from labctl.recording.schema import FieldSpec, SessionFileError

try:  # registers the Blosc/Zstd/LZ4 filters with HDF5 so compressed frames can be read
    import hdf5plugin  # noqa: F401
except ImportError:  # pragma: no cover - exercised by a subprocess test
    hdf5plugin = None

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_SB_FLAG_WRITE = 0x01
_SB_FLAG_SWMR_WRITE = 0x04


# -- Bob Jenkins' lookup3 hashlittle(): the checksum of HDF5 metadata ----------------------
def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def lookup3(data: bytes, initval: int = 0) -> int:
    """Jenkins' lookup3 ``hashlittle`` (32 bit), which HDF5 uses to checksum its metadata."""
    m = 0xFFFFFFFF
    n = len(data)
    a = b = c = (0xDEADBEEF + n + initval) & m
    i = 0
    while n > 12:
        a = (a + int.from_bytes(data[i:i + 4], "little")) & m
        b = (b + int.from_bytes(data[i + 4:i + 8], "little")) & m
        c = (c + int.from_bytes(data[i + 8:i + 12], "little")) & m
        a = (a - c) & m; a ^= _rot(c, 4); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 6); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 8); b = (b + a) & m  # noqa: E702
        a = (a - c) & m; a ^= _rot(c, 16); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 19); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 4); b = (b + a) & m  # noqa: E702
        n -= 12
        i += 12
    if n == 0:
        return c
    tail = data[i:i + n] + bytes(12 - n)
    a = (a + int.from_bytes(tail[0:4], "little")) & m
    b = (b + int.from_bytes(tail[4:8], "little")) & m
    c = (c + int.from_bytes(tail[8:12], "little")) & m
    c ^= b; c = (c - _rot(b, 14)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 11)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 25)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 16)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 4)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 14)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 24)) & m  # noqa: E702
    return c


@dataclass(frozen=True)
class Superblock:
    """The part of an HDF5 version 2/3 superblock that decides how to open the file.

    offset: byte position of the superblock (0 unless the file has a user block).
    version: superblock version. flags: file consistency flags (1: open for write, 4: SWMR write).
    eof_address: end-of-file address recorded by the writer, bytes (relative to base_address).
    raw: the superblock's bytes including its checksum.
    """

    offset: int
    version: int
    flags: int
    base_address: int
    eof_address: int
    raw: bytes

    @property
    def open_for_write(self) -> bool:
        return bool(self.flags & (_SB_FLAG_WRITE | _SB_FLAG_SWMR_WRITE))

    def patched(self, eof_address: int) -> bytes:
        """The superblock with the write flags cleared and another end-of-file address."""
        out = bytearray(self.raw)
        out[11] = 0
        struct.pack_into("<Q", out, 28, eof_address)
        struct.pack_into("<I", out, 44, lookup3(bytes(out[:44])))
        return bytes(out)


def read_superblock(path: str | os.PathLike) -> Superblock | None:
    """The version 2/3 superblock of an HDF5 file, None for an older superblock version.

    Raises SessionFileError if the file cannot be read, is not HDF5, or its superblock is damaged.
    """
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            offset = 0
            while offset == 0 or offset < size:
                fh.seek(offset)
                head = fh.read(48)
                if head[:8] == HDF5_SIGNATURE:
                    break
                offset = 512 if offset == 0 else offset * 2
            else:
                raise SessionFileError(str(path), f"not an HDF5 file ({size} bytes, no HDF5 signature)")
    except OSError as exc:
        raise SessionFileError(str(path), f"cannot read: {exc.strerror or exc}") from None
    if len(head) < 12:
        raise SessionFileError(str(path), "truncated inside the HDF5 superblock")
    version = head[8]
    if version < 2:
        return None
    if len(head) < 48 or head[9] != 8:
        raise SessionFileError(str(path), "truncated inside the HDF5 superblock or unexpected address size")
    base, _ext, eof, _root = struct.unpack_from("<4Q", head, 12)
    (stored,) = struct.unpack_from("<I", head, 44)
    if lookup3(head[:44]) != stored:
        raise SessionFileError(str(path), "the HDF5 superblock is corrupted (checksum mismatch)")
    return Superblock(offset, version, head[11], base, eof, bytes(head[:48]))


class _PatchedFile(io.RawIOBase):
    """A read-only view of a file whose superblock bytes are replaced (for h5py's fileobj driver)."""

    def __init__(self, path: str | os.PathLike, offset: int, superblock: bytes):
        super().__init__()
        self._fh = open(path, "rb")
        self._size = os.fstat(self._fh.fileno()).st_size
        self._start, self._patch = offset, superblock
        self._pos = 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, pos: int, whence: int = 0) -> int:
        self._pos = pos if whence == 0 else self._pos + pos if whence == 1 else self._size + pos
        return self._pos

    def tell(self) -> int:
        return self._pos

    def readinto(self, buf) -> int:
        self._fh.seek(self._pos)
        n = self._fh.readinto(buf)
        lo, hi = max(self._pos, self._start), min(self._pos + n, self._start + len(self._patch))
        if lo < hi:
            view = memoryview(buf).cast("B")
            view[lo - self._pos:hi - self._pos] = self._patch[lo - self._start:hi - self._start]
        self._pos += n
        return n

    def close(self) -> None:
        self._fh.close()
        super().close()


# -- what the reader returns ----------------------------------------------------------------
@dataclass(frozen=True)
class Snapshot:
    """A stored configuration file. data: its bytes; intact: its SHA-256 matches the stored one."""

    name: str
    data: bytes
    source_path: str
    sha256: str
    intact: bool

    @property
    def text(self) -> str:
        return self.data.decode("utf-8")


@dataclass(frozen=True)
class StreamInfo:
    """A stored frame stream. n_frames: whole frames; dropped_count: frames the writer dropped;
    roi_block_px: 0 when every frame is stored whole, else the block size of its
    region-of-interest frames (:meth:`SessionReader.frame` rebuilds them full size)."""

    name: str
    shape: tuple[int, ...]
    dtype: np.dtype
    mode: str
    compression: str
    n_frames: int
    dropped_count: int
    unit: str
    description: str
    roi_block_px: int = 0


@dataclass(frozen=True)
class StoredFrame:
    """One frame read back. image: (*shape) array; tick: tick it was recorded with, -1 if none."""

    image: np.ndarray
    t_device_s: float
    counter: int
    t_host_s: float
    tick: int
    index: int


def _readable_rows(ds, n: int) -> tuple[int, int, Exception | None]:
    """(a, b, error) of the first chunk of rows [a, b) of ``ds``'s first n that does not
    read back (checksums are checked), or (n, n, None) when all of them do."""
    step = ds.chunks[0] if ds.chunks else max(n, 1)
    for a in range(0, n, step):
        b = min(a + step, n)
        try:
            ds[a:b]
        except (OSError, ValueError, RuntimeError) as exc:  # h5py raises RuntimeError past the EOA
            return a, b, exc
    return n, n, None


def _unplaced(stream: str, a: int, b: int, exc: Exception) -> str:
    """The problem of a stream whose frame index (frame_of_tick) does not read back from row a."""
    return (f"stream {stream!r} frame_of_tick rows {a}:{b} are unreadable ({exc}): the frames of ticks from {a} "
            f"on cannot be matched to them")


@dataclass
class VerifyReport:
    """What :meth:`SessionReader.verify` found.

    intact_ticks: leading ticks whose rows read back (checksums pass) in every field.
    intact_frames: per stream, leading frames whose data lies inside the file (and decodes,
        when verify was asked to decode).
    problems: one line per problem found.
    placed_ticks: per stream kept per tick, the leading ticks whose frame index
        (frame_of_tick) reads back: the frames of later ticks cannot be matched to them.
    """

    intact_ticks: int
    intact_frames: dict[str, int]
    problems: list[str] = field(default_factory=list)
    placed_ticks: dict[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.problems


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    except OSError:
        return False
    return True


def _as_str(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray) and value.shape == ():
        return _as_str(value[()])
    return str(value)


class SessionReader:
    """Read one session file.

    path: the file. live: True to insist on SWMR read mode (following a run), False to never
        use it, None (default) to decide from the file (see the module docstring).
    stale_after_s: a writer whose heartbeat is older than this is taken as dead.
    """

    def __init__(self, path: str | os.PathLike, *, live: bool | None = None, stale_after_s: float = 30.0):
        import h5py

        self.path = Path(path)
        self.problems: list[str] = []
        self.live = False
        self._view: _PatchedFile | None = None
        p = str(self.path)
        if not self.path.is_file():
            raise SessionFileError(p, "no such file")
        size = self.path.stat().st_size
        sb = read_superblock(self.path)
        truncated = sb is not None and sb.base_address + sb.eof_address > size
        f = None
        if sb is not None and sb.open_for_write:
            # A live writer's file can be shorter than its superblock's end-of-file address
            # for a moment (space allocated, not yet written): so whether a writer is alive
            # is asked first, and only a file without one is judged truncated.
            try:
                f = h5py.File(self.path, "r", swmr=True)
            except OSError as exc:
                if not truncated:
                    raise SessionFileError(p, f"cannot open for SWMR reading: {exc}") from None
            if f is not None and (live is True or (live is None and self._writer_alive(f, stale_after_s))):
                self._f, self.live, self.opened_as = f, True, "live"
            elif f is not None:
                f.close()
        if self.live:
            pass
        elif truncated:
            self.problems.append(
                f"file is truncated: {size} of {sb.base_address + sb.eof_address} bytes present; "
                "anything stored in the missing part is unreadable"
            )
            self.opened_as = "truncated"
            self._f = self._open_patched(sb, size)
        elif sb is not None and sb.open_for_write:
            self.opened_as = "crashed"
            self._f = self._open_patched(sb, sb.base_address + sb.eof_address)
        else:
            try:
                self._f = h5py.File(self.path, "r")
            except OSError as exc:
                raise SessionFileError(p, f"not readable as HDF5: {exc}") from None
            self.opened_as = "closed"
        try:
            self._load_layout()
        except SessionFileError as exc:
            self.close()
            if self.opened_as == "truncated":  # what is missing explains the rest
                raise self._fail(f"{self.problems[0]}; {exc.problem}") from None
            raise
        except (KeyError, OSError, ValueError, TypeError, RuntimeError, IndexError, AttributeError) as exc:
            self.close()  # h5py's own errors on a damaged file: one line naming the file
            why = f"the session's structure is damaged ({' '.join(str(exc).split())})"
            raise self._fail(f"{self.problems[0]}; {why}" if self.opened_as == "truncated" else why) from None
        except BaseException:
            self.close()
            raise

    # -- opening -------------------------------------------------------------------------
    def _open_patched(self, sb: Superblock, eof_address: int):
        import h5py

        self._view = _PatchedFile(self.path, sb.offset, sb.patched(eof_address - sb.base_address))
        try:
            return h5py.File(self._view, "r")
        except OSError as exc:
            self._view.close()
            raise SessionFileError(str(self.path), f"the HDF5 structure is unreadable ({exc})") from None

    @staticmethod
    def _writer_alive(f, stale_after_s: float) -> bool:
        try:
            pid = int(f.attrs[S.ATTR_WRITER_PID])
            host = _as_str(f.attrs[S.ATTR_WRITER_HOST])
            beat = float(f[S.SESSION][S.HEARTBEAT][()])
        except (KeyError, OSError, ValueError, TypeError):
            return False
        recent = time.time() - beat < stale_after_s
        if host == socket.gethostname():
            return recent and _pid_alive(pid)
        return recent

    def _fail(self, problem: str) -> SessionFileError:
        return SessionFileError(str(self.path), problem)

    def _load_layout(self) -> None:
        import h5py

        f = self._f
        try:
            name = _as_str(f.attrs.get(S.ATTR_FORMAT_NAME, ""))
            version_text = _as_str(f.attrs.get(S.ATTR_FORMAT_VERSION, ""))
        except OSError as exc:
            raise self._fail(f"the root attributes are unreadable ({exc})") from None
        if name != S.FORMAT_NAME:
            raise self._fail(f"not a labctl session file (format_name is {name!r}, expected {S.FORMAT_NAME!r})")
        version = S.parse_format_version(version_text)
        if version is None:
            raise self._fail(f"format_version {version_text!r} is not of the form MAJOR.MINOR")
        if version[0] not in S.READABLE_MAJORS:
            raise self._fail(
                f"session format version {version_text} is not supported: this labctl reads "
                f"{' and '.join(f'{m}.x' for m in S.READABLE_MAJORS)} (use the labctl version that wrote the file)"
            )
        self.format_version = version
        for group in (S.TICKS, S.STREAMS, S.SESSION, S.CONFIG):
            if group not in f:
                raise self._fail(f"group /{group} is missing (damaged or not written by labctl)")
        attrs = dict(f.attrs)
        self.software_version = _as_str(attrs.get(S.ATTR_SOFTWARE_VERSION, ""))
        self.created_utc = _as_str(attrs.get(S.ATTR_CREATED_UTC, ""))
        self.created_unix_s = float(attrs.get(S.ATTR_CREATED_UNIX_S, np.nan))
        self.writer_pid = int(attrs.get(S.ATTR_WRITER_PID, -1))
        self.writer_host = _as_str(attrs.get(S.ATTR_WRITER_HOST, ""))
        self.library_versions = _as_str(attrs.get(S.ATTR_LIBRARY_VERSIONS, ""))
        self.metadata = {k: (v.item() if isinstance(v, np.generic) else _as_str(v) if isinstance(v, bytes) else v)
                         for k, v in f[S.METADATA].attrs.items()} if S.METADATA in f else {}

        ticks = f[S.TICKS]
        self.fields: dict[str, FieldSpec] = {}
        self._tick_ds = {}
        for key in ticks:
            ds = ticks[key]
            self._tick_ds[key] = ds
            if key not in S.BUILTIN_TICK_FIELDS:
                self.fields[key] = FieldSpec(key, ds.shape[1:], ds.dtype, _as_str(ds.attrs.get("unit", "")),
                                             _as_str(ds.attrs.get("description", "")))
        for key in S.BUILTIN_TICK_FIELDS:
            if key not in self._tick_ds:
                raise self._fail(f"dataset /{S.TICKS}/{key} is missing")
            if self._tick_ds[key].ndim != 1:
                raise self._fail(f"dataset /{S.TICKS}/{key} has shape {self._tick_ds[key].shape}, expected (n_ticks,)")
        for key, ds in self._tick_ds.items():
            if not isinstance(ds, h5py.Dataset) or ds.ndim < 1:
                raise self._fail(f"/{S.TICKS}/{key} is not a per-tick dataset")
        self._streams = {key: f[S.STREAMS][key] for key in f[S.STREAMS]}
        self._roi_block_px = {key: int(g.attrs.get("roi_block_px", 0)) for key, g in self._streams.items()}
        self._keyframe_cache: dict[str, tuple[int, np.ndarray]] = {}
        self._read_markers()

    def _scalar(self, ds, what: str):
        try:
            if self.live:
                ds.refresh()
            return ds[()]
        except OSError as exc:
            raise self._fail(f"{what} is unreadable ({exc})") from None

    def _read_markers(self) -> None:
        sess = self._f[S.SESSION]
        for key in (S.TICKS_COMPLETE, S.EXIT_STATUS, S.EXIT_MESSAGE, S.END_UTC, S.LATE_COMMITS, S.HEARTBEAT):
            if key not in sess:
                raise self._fail(f"dataset /{S.SESSION}/{key} is missing")
        for name, g in self._streams.items():
            for key in (S.FRAMES, S.FRAME_T_DEVICE, S.FRAME_COUNTER, S.FRAME_T_HOST, S.FRAME_TICK,
                        S.FRAMES_COMPLETE, S.DROPPED_COUNT, S.DROPPED_COUNTER) + self._roi_keys(name):
                if key not in g:
                    raise self._fail(f"dataset /{S.STREAMS}/{name}/{key} is missing")
        # markers first, extents after: the writer flushes data before it writes a marker (and
        # frame markers before the tick marker), so what the markers cover is already present
        marker = int(self._scalar(sess[S.TICKS_COMPLETE], f"/{S.SESSION}/{S.TICKS_COMPLETE}"))
        if marker < 0:
            raise self._fail(f"/{S.SESSION}/{S.TICKS_COMPLETE} is {marker}, not a number of ticks")
        frames_done = {name: int(self._scalar(g[S.FRAMES_COMPLETE], f"/{S.STREAMS}/{name}/{S.FRAMES_COMPLETE}"))
                       for name, g in self._streams.items()}
        if self.live:
            for ds in self._tick_ds.values():
                ds.refresh()
            for g in self._streams.values():
                for key in g:
                    g[key].refresh()
        rows = [(k, ds.shape[0]) for k, ds in self._tick_ds.items()]
        rows += [(f"{S.STREAMS}/{n}/{S.FRAME_OF_TICK}", g[S.FRAME_OF_TICK].shape[0])
                 for n, g in self._streams.items() if S.FRAME_OF_TICK in g]
        short = [(k, n) for k, n in rows if n < marker]
        self.n_ticks = min([marker] + [n for _k, n in short])
        for k, n in short:
            self._note(f"ticks_complete is {marker} but {k} has only {n} rows")
        self._n_frames: dict[str, int] = {}
        for name, g in self._streams.items():
            done = frames_done[name]
            if done < 0:
                raise self._fail(f"/{S.STREAMS}/{name}/{S.FRAMES_COMPLETE} is {done}, not a number of frames")
            have = min(g[k].shape[0]
                       for k in (S.FRAMES, S.FRAME_T_DEVICE, S.FRAME_COUNTER, S.FRAME_T_HOST, S.FRAME_TICK)
                       + self._roi_keys(name))
            if have < done:
                self._note(f"stream {name!r}: frames_complete is {done} but only {have} frames are stored")
            self._n_frames[name] = min(done, have)
        status = _as_str(self._scalar(sess[S.EXIT_STATUS], f"/{S.SESSION}/{S.EXIT_STATUS}")).strip()
        self.exit_status = status or None
        if self.exit_status is None and not self.live:
            self._note("no exit status: the writer did not close the file (it crashed or was killed)")
        self.exit_message = _as_str(self._scalar(sess[S.EXIT_MESSAGE], "exit message")) if status else ""
        self.end_utc = _as_str(self._scalar(sess[S.END_UTC], "end time")) if status else ""
        self.late_commits = int(self._scalar(sess[S.LATE_COMMITS], "late_commits"))
        self.heartbeat_unix_s = float(self._scalar(sess[S.HEARTBEAT], "heartbeat"))

    def _roi_keys(self, stream: str) -> tuple[str, ...]:
        return (S.ROI_BLOCKS, S.KEYFRAME) if self._roi_block_px.get(stream) else ()

    def _note(self, problem: str) -> None:
        if problem not in self.problems:
            self.problems.append(problem)

    def check_fields(self, expected: dict[str, tuple[tuple[int, ...], str]], required: tuple[str, ...] = ()) -> None:
        """SessionFileError naming the dataset if a per-tick field has another row shape or
        dtype kind than ``expected`` ({name: (row shape, numpy dtype kind such as "f", "b")}),
        or a ``required`` field is missing."""
        for name in required:
            if name not in self.fields:
                raise self._fail(f"dataset /{S.TICKS}/{name} is missing")
        for name, (shape, kind) in expected.items():
            spec = self.fields.get(name)
            if spec is None:
                continue
            if tuple(spec.shape) != tuple(shape) or np.dtype(spec.dtype).kind != kind:
                raise self._fail(f"dataset /{S.TICKS}/{name} has rows of shape {tuple(spec.shape)} and dtype "
                                 f"{np.dtype(spec.dtype)}; the session format says {tuple(shape)}, kind {kind!r}")

    # -- run-level information -----------------------------------------------------------
    @property
    def state(self) -> str:
        """'completed', 'aborted', 'failed' (the exit status), 'running' (live, no status yet)
        or 'incomplete' (no exit status and no live writer: crashed or killed)."""
        if self.exit_status:
            return self.exit_status
        return "running" if self.live else "incomplete"

    def refresh(self) -> int:
        """Live files: pick up what the writer committed since; returns the number of whole ticks."""
        if self.live:
            self._read_markers()
        return self.n_ticks

    @property
    def snapshot_names(self) -> list[str]:
        return list(self._f[S.CONFIG])

    def snapshot(self, name: str) -> Snapshot:
        """The stored configuration file ``name`` (KeyError naming the available ones)."""
        cfg = self._f[S.CONFIG]
        if name not in cfg:
            raise KeyError(f"{self.path}: no snapshot {name!r} (stored: {sorted(cfg)})")
        ds = cfg[name]
        try:
            data = np.asarray(ds[()]).tobytes()
        except (OSError, ValueError, TypeError, RuntimeError, AttributeError) as exc:
            raise self._fail(f"snapshot {name!r} is unreadable ({exc})") from None
        sha = _as_str(ds.attrs.get("sha256", ""))
        return Snapshot(name, data, _as_str(ds.attrs.get("source_path", "")), sha,
                        hashlib.sha256(data).hexdigest() == sha)

    def snapshot_mapping(self, name: str) -> dict | None:
        """The stored configuration ``name`` read as a mapping (its text is YAML or JSON), or
        None: the session has no such snapshot, or it does not read (damaged bytes, not valid
        YAML/JSON, not a mapping). For readers that fall back to another source when a record
        says nothing."""
        import yaml

        from labctl.config import parse_yaml_text
        from labctl.errors import BadInput

        if name not in self.snapshot_names:
            return None
        try:
            value = parse_yaml_text(self.snapshot(name).text)
        except (BadInput, ValueError, yaml.YAMLError):
            return None
        return value if isinstance(value, dict) else None

    def snapshots(self) -> dict[str, Snapshot]:
        return {name: self.snapshot(name) for name in self.snapshot_names}

    # -- per-tick data -------------------------------------------------------------------
    def _read(self, ds, sel, what: str):
        attempts = 3 if self.live else 1
        for attempt in range(attempts):
            try:
                return ds[sel]
            except (OSError, ValueError, TypeError, RuntimeError) as exc:
                # a live writer may be rewriting the chunk being read: try again shortly
                if attempt + 1 == attempts:
                    hint = ""
                    if "filter" in str(exc).lower() and hdf5plugin is None:
                        hint = " - reading it needs the hdf5plugin package"
                    raise self._fail(f"{what} is unreadable ({exc}){hint}") from None
                time.sleep(0.02)
                ds.refresh()

    def _tick_rows(self, start: int, stop: int | None) -> tuple[int, int]:
        stop = self.n_ticks if stop is None else min(int(stop), self.n_ticks)
        start = max(0, int(start))
        return start, max(start, stop)

    def tick_field(self, name: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` of field ``name``, whole ticks only: (n, *shape) of its dtype.

        ``name`` may also be a built-in field ("tick", "t_append_s").
        """
        if name not in self._tick_ds:
            raise KeyError(f"{self.path}: no tick field {name!r} (declared: {sorted(self.fields)})")
        a, b = self._tick_rows(start, stop)
        return self._read(self._tick_ds[name], np.s_[a:b], f"/{S.TICKS}/{name} rows {a}:{b}")

    def ticks(self, start: int = 0, stop: int | None = None) -> dict[str, np.ndarray]:
        """Every field (built-ins included) for rows ``start:stop`` of the whole ticks."""
        return {name: self.tick_field(name, start, stop) for name in self._tick_ds}

    # -- frames ----------------------------------------------------------------------------
    def _stream(self, name: str):
        if name not in self._streams:
            raise KeyError(f"{self.path}: no stream {name!r} (stored: {sorted(self._streams)})")
        return self._streams[name]

    @property
    def streams(self) -> dict[str, StreamInfo]:
        out = {}
        for name, g in self._streams.items():
            d = g[S.FRAMES]
            out[name] = StreamInfo(
                name, d.shape[1:], d.dtype, _as_str(g.attrs.get("mode", "")), _as_str(g.attrs.get("compression", "")),
                self._n_frames[name], int(self._scalar(g[S.DROPPED_COUNT], f"stream {name!r} dropped_count")),
                _as_str(d.attrs.get("unit", "")), _as_str(d.attrs.get("description", "")), self._roi_block_px[name])
        return out

    def n_frames(self, stream: str) -> int:
        self._stream(stream)
        return self._n_frames[stream]

    def frame_table(self, stream: str) -> dict[str, np.ndarray]:
        """Per-frame metadata of the whole frames: t_device_s, counter, t_host_s, tick arrays."""
        g = self._stream(stream)
        n = self._n_frames[stream]
        return {k: self._read(g[k], np.s_[:n], f"stream {stream!r} {k}")
                for k in (S.FRAME_T_DEVICE, S.FRAME_COUNTER, S.FRAME_T_HOST, S.FRAME_TICK)}

    def frame(self, stream: str, index: int) -> StoredFrame:
        """Frame ``index`` (negative counts from the end) of ``stream``."""
        g = self._stream(stream)
        n = self._n_frames[stream]
        i = int(index) + n if int(index) < 0 else int(index)
        if not 0 <= i < n:
            raise IndexError(f"{self.path}: stream {stream!r} has {n} whole frames; index {index} is out of range")
        what = f"stream {stream!r} frame {i}"
        image = self._read(g[S.FRAMES], i, what)
        roi = self.frame_roi(stream, i)
        if roi is not None:  # the frame's blocks over the keyframe it names
            key = int(self._read(g[S.KEYFRAME], i, what))
            if not 0 <= key < i:
                raise self._fail(f"{what}: its keyframe index {key} is not an earlier frame (damaged)")
            cached = self._keyframe_cache.get(stream)
            if cached is None or cached[0] != key:
                if self.frame_roi(stream, key) is not None:
                    raise self._fail(f"{what}: its keyframe {key} is not a full frame (damaged)")
                cached = (key, self._read(g[S.FRAMES], key, f"stream {stream!r} frame {key}"))
                self._keyframe_cache[stream] = cached
            image = S.paste_blocks(roi, self._roi_block_px[stream], image, cached[1])
        return StoredFrame(
            image,
            float(self._read(g[S.FRAME_T_DEVICE], i, what)),
            int(self._read(g[S.FRAME_COUNTER], i, what)),
            float(self._read(g[S.FRAME_T_HOST], i, what)),
            int(self._read(g[S.FRAME_TICK], i, what)),
            i,
        )

    def frame_roi(self, stream: str, index: int) -> np.ndarray | None:
        """(BY, BX) bool: the blocks of ``roi_block_px`` pixels frame ``index`` of ``stream``
        holds (the rest of :meth:`frame`'s image is its keyframe's); None for a full frame."""
        g = self._stream(stream)
        b = self._roi_block_px[stream]
        if not b:
            return None
        blocks = self._read(g[S.ROI_BLOCKS], int(index), f"stream {stream!r} roi_blocks[{index}]").astype(bool)
        return None if blocks.all() else blocks

    def keyframes(self, stream: str) -> np.ndarray:
        """(k,) int64: the indices of ``stream``'s full frames (every frame of a stream that
        stores whole frames only)."""
        g = self._stream(stream)
        n = self._n_frames[stream]
        if not self._roi_block_px[stream]:
            return np.arange(n, dtype=np.int64)
        keys = self._read(g[S.KEYFRAME], np.s_[:n], f"stream {stream!r} keyframe")
        return np.flatnonzero(keys == np.arange(n)).astype(np.int64)

    def frame_of_tick(self, stream: str) -> np.ndarray:
        """(n_ticks,) int64: index into ``stream`` of the frame each whole tick used, -1 for none
        (and for the ticks past a damaged chunk of the index, a problem noted)."""
        g = self._stream(stream)
        if S.FRAME_OF_TICK not in g:
            raise KeyError(f"{self.path}: stream {stream!r} is free-running; its frames belong to no tick")
        ds = g[S.FRAME_OF_TICK]
        try:
            return self._read(ds, np.s_[:self.n_ticks], f"stream {stream!r} frame_of_tick")
        except SessionFileError:
            a, b, exc = _readable_rows(ds, self.n_ticks)
            self._note(_unplaced(stream, a, b, exc))
            out = np.full(self.n_ticks, -1, dtype=np.int64)
            out[:a] = ds[:a]
            return out

    def frame_at_tick(self, stream: str, tick: int) -> StoredFrame | None:
        """The frame of ``stream`` that tick ``tick`` used, None if it used none."""
        if not 0 <= tick < self.n_ticks:
            raise IndexError(f"{self.path}: {self.n_ticks} whole ticks; tick {tick} is out of range")
        g = self._stream(stream)
        if S.FRAME_OF_TICK not in g:
            raise KeyError(f"{self.path}: stream {stream!r} is free-running; its frames belong to no tick")
        idx = int(self._read(g[S.FRAME_OF_TICK], tick, f"stream {stream!r} frame_of_tick[{tick}]"))
        return None if idx < 0 else self.frame(stream, idx)

    def dropped(self, stream: str) -> tuple[int, np.ndarray]:
        """(number of frames dropped, the counters of those listed) for a free-running stream."""
        g = self._stream(stream)
        total = int(self._scalar(g[S.DROPPED_COUNT], f"stream {stream!r} dropped_count"))
        ds = g[S.DROPPED_COUNTER]
        if self.live:
            ds.refresh()
        listed = self._read(ds, np.s_[:min(total, ds.shape[0])], f"stream {stream!r} dropped_counter")
        return total, listed

    # -- integrity -------------------------------------------------------------------------
    def verify(self, decode_frames: bool = False) -> VerifyReport:
        """Read every tick row (checksums are checked) and locate every frame's chunk.

        decode_frames: also decompress every frame (slow for long runs: ~10 ms per 1080p frame).
        Returns a :class:`VerifyReport`; the problems found are also added to :attr:`problems`.
        """
        problems: list[str] = []
        size = self.path.stat().st_size
        intact = self.n_ticks
        for name, ds in self._tick_ds.items():
            a, b, exc = _readable_rows(ds, self.n_ticks)
            if exc is not None:
                problems.append(f"/{S.TICKS}/{name} rows {a}:{b} are unreadable ({exc})")
                intact = min(intact, a)
        placed: dict[str, int] = {}
        for name, g in self._streams.items():
            if S.FRAME_OF_TICK in g:
                a, b, exc = _readable_rows(g[S.FRAME_OF_TICK], self.n_ticks)
                placed[name] = a
                if exc is not None:
                    problems.append(_unplaced(name, a, b, exc))
        frames_ok: dict[str, int] = {}
        for name, g in self._streams.items():
            n = self._n_frames[name]
            ok = n
            for k in (S.FRAME_T_DEVICE, S.FRAME_COUNTER, S.FRAME_T_HOST, S.FRAME_TICK) + self._roi_keys(name):
                a, b, exc = _readable_rows(g[k], ok)
                if exc is not None:
                    problems.append(f"stream {name!r} per-frame {k} of frames {a}:{b} is unreadable ({exc})")
                    ok = a
            d = g[S.FRAMES]
            zeros = (0,) * (d.ndim - 1)
            for i in range(ok):
                try:
                    info = d.id.get_chunk_info_by_coord((i, *zeros))
                    if info.byte_offset is None or info.byte_offset + info.size > size:
                        raise OSError(f"its chunk ends at byte {(info.byte_offset or 0) + info.size}, "
                                      f"beyond the end of the file ({size})")
                    if decode_frames:
                        d[i]
                except (OSError, ValueError, RuntimeError) as exc:  # h5py raises RuntimeError past the EOA
                    problems.append(f"stream {name!r} frame {i} is unreadable ({exc})")
                    ok = i
                    break
            frames_ok[name] = ok
        for p in problems:
            self._note(p)
        return VerifyReport(intact, frames_ok, problems, placed)

    # -- closing ---------------------------------------------------------------------------
    def close(self) -> None:
        f = getattr(self, "_f", None)
        if f is not None:
            try:
                f.close()
            finally:
                self._f = None
        if self._view is not None:
            self._view.close()
            self._view = None

    def __enter__(self) -> "SessionReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"SessionReader({str(self.path)!r}: {self.state}, {self.n_ticks} ticks, "
                f"streams {sorted(self._streams)}, opened {self.opened_as})")
