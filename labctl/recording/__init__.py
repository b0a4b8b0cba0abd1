"""Session recording: one crash-safe HDF5 file per run, and reading it back.

- :class:`SessionWriter` - declare per-tick fields and frame streams, then append one record
  per tick (and offer frames of free-running streams); SWMR mode, committed every tick.
- :class:`SessionReader` - open a complete, crashed, live or damaged file; whole ticks only.
- :mod:`labctl.recording.schema` - the layout and format version both agree on.

The file layout is documented in ``docs/session-format.md``.
"""

from labctl.recording.reader import SessionReader, Snapshot, StoredFrame, StreamInfo, VerifyReport
from labctl.recording.schema import (
    FORMAT_VERSION,
    FieldSpec,
    RecordingError,
    SessionFileError,
    StreamFrame,
    StreamSpec,
)
from labctl.recording.writer import SessionWriter

__all__ = [
    "FORMAT_VERSION",
    "FieldSpec",
    "RecordingError",
    "SessionFileError",
    "SessionReader",
    "SessionWriter",
    "Snapshot",
    "StoredFrame",
    "StreamFrame",
    "StreamInfo",
    "StreamSpec",
    "VerifyReport",
]
