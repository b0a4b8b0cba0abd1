"""The session file's layout: format version, names, declarations and compression settings.

Everything the writer and the reader must agree on lives here, so the two cannot drift apart.
The layout itself is described for humans in ``docs/session-format.md``; a change to anything
below that an old reader would misread must bump :data:`FORMAT_VERSION`'s major number.

Layout (one HDF5 file per run, ``libver='latest'``, written in SWMR mode)::

    /                          attrs: format_name, format_version, software_version, ...
    /config/<name>             uint8 (n_bytes,): a configuration file's bytes; attrs source_path, sha256
    /metadata                  attrs: free-form run metadata (rig name, seed, ...)
    /ticks/<field>             (n_rows, *shape) one row per tick; attrs unit, description
    /ticks/tick                (n_rows,) int64: the row's tick index, written with the row
    /ticks/t_append_s          (n_rows,) float64: writer clock when the loop appended the tick, s
    /streams/<name>/frames     (n_frames, *shape) one frame per chunk, compressed
    /streams/<name>/t_device_s, counter, t_host_s, tick    (n_frames,) per-frame metadata
    /streams/<name>/frame_of_tick   (n_rows,) int64: frame index each tick used, -1 for none
    /streams/<name>/frames_complete () int64: number of whole frames (commit marker)
    /streams/<name>/roi_blocks     (n_frames, BY, BX) uint8: ROI streams only, 1 for each block of
                                   roi_block_px x roi_block_px pixels the frame holds
    /streams/<name>/keyframe       (n_frames,) int64: ROI streams only, the full frame whose pixels
                                   stand outside the frame's blocks (the frame itself when full)
    /streams/<name>/dropped_count   () int64; dropped_counter (n,) int64
    /session/ticks_complete    () int64: number of whole ticks (the commit marker)
    /session/heartbeat_unix_s  () float64: wall clock of the last commit or idle beat
    /session/exit_status       () fixed-length string: "" while running, then one of EXIT_STATUSES
    /session/exit_message, end_utc, end_unix_s, late_commits

Rows at or beyond a commit marker may be half written (a crash between writing and committing)
and must be ignored by readers.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from labctl.errors import BadInput, LabctlError

FORMAT_NAME = "labctl-session"
#: (major, minor). Readers refuse a major they do not know; a minor bump only adds things old
#: readers ignore. 2.0: frame streams may hold region-of-interest frames (only the blocks listed
#: in ``roi_blocks`` are the frame's pixels; the rest is zero in the file and is the keyframe's).
FORMAT_VERSION = (2, 0)
#: the major versions this labctl reads (1.x files have full frames only)
READABLE_MAJORS = (1, 2)

# -- groups -------------------------------------------------------------------------------
CONFIG = "config"
METADATA = "metadata"
TICKS = "ticks"
STREAMS = "streams"
SESSION = "session"

# -- root attributes (all written before SWMR starts; attributes cannot change afterwards) --
ATTR_FORMAT_NAME = "format_name"
ATTR_FORMAT_VERSION = "format_version"  # "MAJOR.MINOR"
ATTR_SOFTWARE_VERSION = "software_version"
ATTR_CREATED_UTC = "created_utc"  # ISO 8601
ATTR_CREATED_UNIX_S = "created_unix_s"
ATTR_WRITER_PID = "writer_pid"
ATTR_WRITER_HOST = "writer_host"
ATTR_LIBRARY_VERSIONS = "library_versions"  # "python=..; numpy=..; h5py=..; hdf5=..; hdf5plugin=.."
ATTR_READING_FRAMES = "reading_frames"  # how plain h5py reads the compressed frames
READING_FRAMES = ("the frame streams are Blosc/LZ4-compressed (HDF5 filters): `import hdf5plugin` "
                  "(pip install hdf5plugin) before h5py reads them")

# -- built-in per-tick datasets in /ticks -------------------------------------------------
TICK_INDEX = "tick"
TICK_T_APPEND = "t_append_s"
BUILTIN_TICK_FIELDS = (TICK_INDEX, TICK_T_APPEND)

# -- per-stream datasets in /streams/<name> -----------------------------------------------
FRAMES = "frames"
FRAME_T_DEVICE = "t_device_s"
FRAME_COUNTER = "counter"
FRAME_T_HOST = "t_host_s"
FRAME_TICK = "tick"  # tick index a frame was recorded with; -1 for free-running streams
FRAME_OF_TICK = "frame_of_tick"
FRAMES_COMPLETE = "frames_complete"
DROPPED_COUNT = "dropped_count"
DROPPED_COUNTER = "dropped_counter"
ROI_BLOCKS = "roi_blocks"  # ROI streams: which blocks of the frame are stored
KEYFRAME = "keyframe"  # ROI streams: the full frame that fills the rest

# -- /session datasets (pre-created: nothing may be created once SWMR has started) -------
TICKS_COMPLETE = "ticks_complete"
HEARTBEAT = "heartbeat_unix_s"
EXIT_STATUS = "exit_status"
EXIT_MESSAGE = "exit_message"
END_UTC = "end_utc"
END_UNIX_S = "end_unix_s"
LATE_COMMITS = "late_commits"

EXIT_STATUSES = ("completed", "aborted", "failed")
EXIT_STATUS_BYTES = 16
EXIT_MESSAGE_BYTES = 4096
END_UTC_BYTES = 40

#: per-tick datasets aim at chunks of about this many bytes. Every flush rewrites the whole
#: partially filled chunk of every field, so small chunks keep the per-tick write volume low.
TICK_CHUNK_TARGET_BYTES = 16 * 1024
TICK_CHUNK_MAX_ROWS = 1024
#: chunk length of the 1-D per-frame metadata datasets
FRAME_META_CHUNK_ROWS = 1024

#: what a stream without an explicit setting uses (chosen from bench/recording.py)
DEFAULT_FRAME_COMPRESSION = "blosc-lz4-bitshuffle"

_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
_SNAPSHOT_NAME_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.\-]*$")


class RecordingError(LabctlError):
    """The session writer was misused (bad declaration or record) or could not write."""


class SessionFileError(BadInput):
    """A session file cannot be read as such. The message names the file and what is wrong."""

    def __init__(self, path: str, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


def format_version_string(version: tuple[int, int] = FORMAT_VERSION) -> str:
    return f"{version[0]}.{version[1]}"


def parse_format_version(text: Any) -> tuple[int, int] | None:
    """``"1.0"`` -> (1, 0); None if the text is not of that form."""
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    m = re.fullmatch(r"\s*(\d+)\.(\d+)\s*", str(text))
    return (int(m.group(1)), int(m.group(2))) if m else None


# -- declarations --------------------------------------------------------------------------
def _check_dtype(dtype: Any, what: str) -> np.dtype:
    try:
        dt = np.dtype(dtype)
    except TypeError as exc:
        raise RecordingError(f"{what}: dtype {dtype!r} is not a numpy dtype ({exc})") from None
    if dt.kind not in "biuf":
        raise RecordingError(
            f"{what}: dtype {dt} is not supported (bool, signed/unsigned integers and floats are)"
        )
    return dt


def _check_shape(shape: Any, what: str, allow_scalar: bool) -> tuple[int, ...]:
    try:
        shp = tuple(int(n) for n in shape)
    except TypeError:
        raise RecordingError(f"{what}: shape {shape!r} is not a tuple of integers") from None
    if any(n < 1 for n in shp) or (not shp and not allow_scalar):
        raise RecordingError(f"{what}: shape {shape!r} must be a tuple of positive integers")
    return shp


@dataclass(frozen=True)
class FieldSpec:
    """One per-tick quantity, declared before the run starts.

    name: dataset name under ``/ticks`` (letters, digits, underscores; starts with a letter).
    shape: shape of one tick's value, () for a scalar (e.g. (201,) for T at 201 stations).
    dtype: numpy dtype of the stored values (bool, integer or float).
    unit: physical unit ("s", "degC", "1/m", "px", "1" for dimensionless, "count", "bool").
    description: what the quantity is, for people reading the file later.
    """

    name: str
    shape: tuple[int, ...] = ()
    dtype: Any = "f8"
    unit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise RecordingError(
                f"tick field name {self.name!r}: use letters, digits and underscores, starting with a letter"
            )
        if self.name in BUILTIN_TICK_FIELDS:
            raise RecordingError(f"tick field name {self.name!r} is reserved (built-in field)")
        object.__setattr__(self, "shape", _check_shape(self.shape, f"tick field {self.name!r}", True))
        object.__setattr__(self, "dtype", _check_dtype(self.dtype, f"tick field {self.name!r}"))
        if not isinstance(self.unit, str) or not isinstance(self.description, str):
            raise RecordingError(f"tick field {self.name!r}: unit and description must be strings")

    @property
    def row_bytes(self) -> int:
        return int(np.prod(self.shape, dtype=np.int64)) * self.dtype.itemsize

    @property
    def chunk_rows(self) -> int:
        return max(1, min(TICK_CHUNK_MAX_ROWS, TICK_CHUNK_TARGET_BYTES // max(1, self.row_bytes)))


STREAM_MODES = ("tick", "free")


@dataclass(frozen=True)
class StreamSpec:
    """One stream of frames (images) stored one frame per chunk, compressed.

    name: group name under ``/streams``.
    shape: shape of one frame, e.g. (1080, 1920) for a mono camera (rows, columns).
    dtype: uint8/uint16 for cameras, float32 for thermal (degC), bool or uint8 for masks.
    mode: "tick" - frames are handed over with each tick (``append_tick(frames=...)``) and
        written as part of that tick; "free" - frames are offered at their own rate
        (``offer_frame``) through a bounded queue and dropped, counted and listed when the
        disk cannot keep up (the 50 fps visible stream).
    compression: a key of :data:`COMPRESSIONS`.
    capacity_frames: queue length of a "free" stream; memory is bounded by this many frames.
    dedupe_counter: "tick" streams only - a frame whose counter equals the previous stored
        frame's counter is not stored again (the tick points at the earlier copy).
    unit, description: as for :class:`FieldSpec` (unit of the pixel values).
    roi_block_px: 0 (every frame is stored whole), or the side of the square blocks a frame's
        region of interest is made of (2-D streams): a frame handed over with ``roi`` (a bool
        block mask, see :class:`StreamFrame`) is stored with the pixels outside its blocks set
        to zero (they compress to almost nothing), a frame without one is a full frame (a
        keyframe); the reader rebuilds a region-of-interest frame as the last keyframe with
        the frame's blocks pasted in.
    """

    name: str
    shape: tuple[int, ...]
    dtype: Any
    mode: str = "tick"
    compression: str = DEFAULT_FRAME_COMPRESSION
    capacity_frames: int = 32
    dedupe_counter: bool = True
    unit: str = ""
    description: str = ""
    roi_block_px: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME_RE.match(self.name):
            raise RecordingError(
                f"stream name {self.name!r}: use letters, digits and underscores, starting with a letter"
            )
        what = f"stream {self.name!r}"
        object.__setattr__(self, "shape", _check_shape(self.shape, what, False))
        object.__setattr__(self, "dtype", _check_dtype(self.dtype, what))
        if self.mode not in STREAM_MODES:
            raise RecordingError(f"{what}: mode {self.mode!r} is not one of {STREAM_MODES}")
        if self.compression not in COMPRESSIONS:
            raise RecordingError(
                f"{what}: compression {self.compression!r} is not one of {sorted(COMPRESSIONS)}"
            )
        if not isinstance(self.capacity_frames, int) or self.capacity_frames < 1:
            raise RecordingError(f"{what}: capacity_frames {self.capacity_frames!r} must be an integer >= 1")
        if not isinstance(self.roi_block_px, int) or self.roi_block_px < 0:
            raise RecordingError(f"{what}: roi_block_px {self.roi_block_px!r} must be an integer >= 0")
        if self.roi_block_px and len(self.shape) != 2:
            raise RecordingError(f"{what}: region-of-interest frames need a 2-D frame shape, not {self.shape}")

    @property
    def roi_grid(self) -> tuple[int, int]:
        """(BY, BX): the number of ROI blocks down and across a frame (ROI streams only)."""
        b = self.roi_block_px
        return (-(-self.shape[0] // b), -(-self.shape[1] // b))


@dataclass(frozen=True, slots=True)
class StreamFrame:
    """A frame handed to the writer: the image and where it came from.

    image: array of the stream's shape; not copied by default, so the producer must not write
        to it afterwards (the contract of :mod:`labctl.frames`).
    t_device_s: device timestamp, s (NaN if the device has none).
    counter: device frame counter (or the loop's own sequence number for masks).
    t_host_s: host clock time the frame reached labctl, s (NaN if unknown).
    roi: for a stream with ``roi_block_px``: (BY, BX) bool, the blocks of ``image`` to store
        (the region of interest); None stores the whole frame (a keyframe).
    """

    image: np.ndarray
    t_device_s: float
    counter: int
    t_host_s: float = math.nan
    roi: np.ndarray | None = None


def check_snapshot_name(name: Any) -> str:
    if not isinstance(name, str) or not _SNAPSHOT_NAME_RE.match(name):
        raise RecordingError(
            f"snapshot name {name!r}: use letters, digits, '_', '.', '-', starting with a letter or digit"
        )
    return name


# -- compression ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Compression:
    """A named lossless filter setting for frame datasets.

    name: the key users write ("blosc-zstd-1").
    needs_hdf5plugin: the filter is registered by importing ``hdf5plugin``.
    """

    name: str
    needs_hdf5plugin: bool
    description: str = field(default="", compare=False)


COMPRESSIONS: dict[str, Compression] = {
    c.name: c
    for c in (
        Compression("none", False, "no filter"),
        Compression("lzf", False, "h5py's built-in LZF"),
        Compression("gzip-1", False, "deflate level 1 (built into HDF5)"),
        Compression("blosc-lz4", True, "Blosc LZ4 level 5, byte shuffle"),
        Compression("blosc-zstd-1", True, "Blosc Zstd level 1, byte shuffle"),
        Compression("blosc-lz4-bitshuffle", True, "Blosc LZ4 level 5, bit shuffle"),
        Compression("blosc-zstd-1-bitshuffle", True, "Blosc Zstd level 1, bit shuffle"),
    )
}
#: what replaces an hdf5plugin filter when hdf5plugin cannot be imported
FALLBACK_COMPRESSION = "lzf"


def hdf5plugin_available() -> bool:
    """True when importing hdf5plugin works (the import registers its filters with HDF5)."""
    try:
        import hdf5plugin  # noqa: F401
    except ImportError:
        return False
    return True


def resolve_compression(name: str) -> tuple[str, dict[str, Any]]:
    """The setting actually used for ``name`` and the h5py ``create_dataset`` keywords.

    Falls back to :data:`FALLBACK_COMPRESSION` when ``name`` needs hdf5plugin and it is not
    importable; the returned name says which was used (stored in the dataset's attributes).
    """
    if name not in COMPRESSIONS:
        raise RecordingError(f"compression {name!r} is not one of {sorted(COMPRESSIONS)}")
    if COMPRESSIONS[name].needs_hdf5plugin and not hdf5plugin_available():
        name = FALLBACK_COMPRESSION
    if name == "none":
        return name, {}
    if name == "lzf":
        return name, {"compression": "lzf"}
    if name == "gzip-1":
        return name, {"compression": "gzip", "compression_opts": 1}
    import hdf5plugin

    cname, level = ("zstd", 1) if "zstd" in name else ("lz4", 5)
    shuffle = hdf5plugin.Blosc.BITSHUFFLE if name.endswith("bitshuffle") else hdf5plugin.Blosc.SHUFFLE
    return name, dict(hdf5plugin.Blosc(cname=cname, clevel=level, shuffle=shuffle))


def expand_blocks(blocks: np.ndarray, block_px: int, shape: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: the pixels of a frame of ``shape`` inside the (BY, BX) ``blocks``."""
    import cv2

    b = int(block_px)
    blocks = np.asarray(blocks, dtype=bool)
    # nearest-neighbour scaling by a whole factor repeats each block b x b times, exactly
    full = cv2.resize(blocks.view(np.uint8), (blocks.shape[1] * b, blocks.shape[0] * b),
                      interpolation=cv2.INTER_NEAREST)
    return full[:shape[0], :shape[1]].view(bool)


def paste_blocks(blocks: np.ndarray, block_px: int, inside: np.ndarray, outside: np.ndarray | float) -> np.ndarray:
    """A new (H, W) array of ``inside``'s dtype: ``inside``'s pixels within the (BY, BX)
    ``blocks`` of ``block_px``, ``outside``'s (an array of the same shape, or a scalar)
    elsewhere."""
    import cv2

    inside = np.ascontiguousarray(inside)
    if np.isscalar(outside):
        out = np.full(inside.shape, outside, dtype=inside.dtype)
    else:
        out = np.array(outside, dtype=inside.dtype, copy=True, order="C")
    # the block mask at full resolution, then one masked copy (OpenCV: 4x faster on a 1080p
    # frame than numpy's where over a (BY, b, BX, b) view)
    return cv2.copyTo(inside, expand_blocks(blocks, block_px, inside.shape).view(np.uint8), out)
