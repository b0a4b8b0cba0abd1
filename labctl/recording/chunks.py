"""Frames written as whole chunks, compressed into a buffer the writer owns.

A frame dataset has one frame per chunk. Written through HDF5's filter pipeline with glibc's
dynamic mmap threshold, a process recording a 1 MB mask per tick kept ~10 MB more heap after
1500 ticks (docs/session-format.md, "Memory while recording"): c-blosc, compressing with one
thread, takes a scratch buffer of two blocks (~256 kB) from ``posix_memalign`` for every
call and frees it; glibc's memalign asks for the size plus the alignment, so a freed buffer
never fits the next one, and the small blocks HDF5 allocates in between keep the holes from
merging. :class:`BloscChunkWriter` compresses each frame with c-blosc's pooled threads,
which keep their scratch buffers from call to call, into one preallocated output buffer, and
hands the bytes to ``H5Dwrite_chunk`` (h5py's ``write_direct_chunk``). The stored chunk is
byte for byte what the dataset's Blosc filter stores (any HDF5 reader decompresses it with
that filter), and nothing frame-sized is allocated per frame.
"""

from __future__ import annotations

import ctypes
import os

import numpy as np

from labctl.recording.schema import RecordingError

#: Blosc's HDF5 filter id (hdf5plugin.BLOSC_ID)
BLOSC_FILTER_ID = 32001
#: the filter-mask bit of a chunk stored without its (optional) first filter: a frame Blosc
#: cannot shrink is stored as is, as the Blosc filter does
SKIP_FIRST_FILTER = 0x1
#: c-blosc's threads: with one, every call allocates and frees its scratch buffers (see above);
#: with two or more the pool keeps them. Set for the process's c-blosc (the HDF5 filter's too).
BLOSC_THREADS = 2

_LIB: ctypes.CDLL | None = None


def _blosc_library() -> ctypes.CDLL | None:
    """The Blosc library inside hdf5plugin's Blosc filter (the one HDF5 decompresses with),
    or None when hdf5plugin or its filter is not installed."""
    global _LIB
    if _LIB is None:
        try:
            import hdf5plugin

            lib = ctypes.CDLL(os.path.join(hdf5plugin.PLUGIN_PATH, "libh5blosc.so"))
            compress, set_compressor = lib.blosc_compress, lib.blosc_set_compressor
            set_threads, get_threads = lib.blosc_set_nthreads, lib.blosc_get_nthreads
            to_name = lib.blosc_compcode_to_compname
        except (ImportError, OSError, AttributeError):
            return None
        compress.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_void_p,
                             ctypes.c_void_p, ctypes.c_size_t]
        compress.restype = ctypes.c_int
        set_compressor.argtypes = [ctypes.c_char_p]
        set_compressor.restype = ctypes.c_int
        set_threads.argtypes = [ctypes.c_int]
        set_threads.restype = ctypes.c_int
        get_threads.restype = ctypes.c_int
        to_name.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_char_p)]
        to_name.restype = ctypes.c_int
        _LIB = lib
    return _LIB


class BloscChunkWriter:
    """Writes frames into a Blosc-filtered dataset of shape (N, *frame_shape), chunks
    (1, *frame_shape), one chunk per frame, through one preallocated output buffer.

    Use :meth:`for_dataset`, which returns None when the dataset's chunks do not go through
    Blosc alone (another filter, several filters, a chunk other than one frame) or the Blosc
    library cannot be loaded; the caller then writes through HDF5's filter pipeline.
    Not thread-safe: one writer per dataset, used by the recorder thread only.
    """

    def __init__(self, ds, clevel: int, shuffle: int, typesize: int, compressor: bytes):
        self.ds = ds
        self.frame_shape = tuple(ds.shape[1:])
        self.dtype = ds.dtype
        self.frame_bytes = int(np.prod(self.frame_shape)) * self.dtype.itemsize
        self.clevel, self.shuffle, self.typesize, self.compressor = clevel, shuffle, typesize, compressor
        self._out = np.empty(self.frame_bytes, np.uint8)
        self._view = memoryview(self._out)
        self._offset_tail = (0,) * len(self.frame_shape)
        self._lib = _blosc_library()

    @classmethod
    def for_dataset(cls, ds) -> "BloscChunkWriter | None":
        if ds.chunks != (1, *ds.shape[1:]):
            return None
        dcpl = ds.id.get_create_plist()
        if dcpl.get_nfilters() != 1:
            return None
        filter_id, _flags, cd, _name = dcpl.get_filter(0)
        lib = _blosc_library()
        if filter_id != BLOSC_FILTER_ID or len(cd) < 7 or lib is None:
            return None
        name = ctypes.c_char_p()
        if lib.blosc_compcode_to_compname(int(cd[6]), ctypes.byref(name)) < 0:
            return None
        # cd: filter revision, Blosc version, type size, chunk bytes, level, shuffle, compressor
        return cls(ds, clevel=int(cd[4]), shuffle=int(cd[5]), typesize=int(cd[2]), compressor=name.value)

    def write(self, index: int, frame: np.ndarray) -> int:
        """Store ``frame`` (the dataset's frame shape and dtype) as frame ``index`` (< the
        dataset's length); returns the bytes stored."""
        frame = np.ascontiguousarray(frame)
        if frame.shape != self.frame_shape or frame.dtype != self.dtype:
            raise RecordingError(f"{self.ds.name}: frame {frame.shape} {frame.dtype} is not the dataset's "
                                 f"{self.frame_shape} {self.dtype}")
        from h5py._objects import phil  # h5py's lock around every HDF5 call, its filters' included

        lib = self._lib
        # c-blosc's compressor and thread count are process-wide: set and used under h5py's
        # lock, so no other writer or HDF5 filter call changes them in between
        with phil:
            if lib.blosc_get_nthreads() < BLOSC_THREADS:
                lib.blosc_set_nthreads(BLOSC_THREADS)
            if lib.blosc_set_compressor(self.compressor) < 0:
                raise RecordingError(f"{self.ds.name}: Blosc has no compressor {self.compressor!r}")
            n = lib.blosc_compress(self.clevel, self.shuffle, self.typesize, self.frame_bytes, frame.ctypes.data,
                                   self._out.ctypes.data, self._out.nbytes)
        if n < 0:
            raise RecordingError(f"{self.ds.name}: Blosc failed to compress frame {index} (code {n})")
        offset = (int(index), *self._offset_tail)
        if n == 0:  # not smaller than the frame
            self.ds.id.write_direct_chunk(offset, frame.reshape(-1).view(np.uint8), SKIP_FIRST_FILTER)
            return self.frame_bytes
        self.ds.id.write_direct_chunk(offset, self._view[:n], 0)
        return n
