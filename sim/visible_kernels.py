"""The visible renderer's per-frame loops, compiled (numba): the coverage canvas's update,
and one pass per block from the canvas and the stray light to the quantised, noisy frame.

:meth:`sim.render_visible.VisibleRenderer._block` and the noise step of ``render`` do, per
block of the changed region, about fifteen OpenCV calls on arrays of ~100 x 190 pixels
(the strip's contrast times the coverage, the stray light's reflectance and product, the
Gaussian blur, the base added, the noise's standard deviation, the bank's noise, the
quantisation), each costing more in call overhead and temporary arrays than in arithmetic:
about 2.5 ms of a 1080p frame against ~0.6 ms here (docs/rendering.md).
:func:`render_blocks_kernel` does all blocks of a frame in one call, writing into the frame.
:func:`fill_canvas_kernel` writes the cells of the coverage canvas that change from one
band to the next (``_fill_canvas_numpy`` does it in ~14 numpy calls and index arrays:
~0.25 ms more a frame).

The arithmetic is the OpenCV path's in float32 (the blur: OpenCV's separable Gaussian with
its taps, :func:`gaussian_taps`, row pass then column pass, border replicated); OpenCV's
vector code fuses some multiply-adds and this one lets LLVM choose, so the two agree to
float32 round-off (expected DN to ~1e-5 relative; a quantised pixel by at most 1 DN where
the expected value sits on a rounding boundary). tests/test_visible_kernels.py checks both
paths against the frame's physics (the strip's integrated contrast, the blur's moments) and
each other within those tolerances.

``nogil=True``: releases the GIL; ``cache=True``: compiled once per installation
(:func:`warm_up`, called when a rendering SimRig is built). No compiled function of another
module is called, so numba's per-file cache cannot go stale.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["render_blocks_kernel", "fill_canvas_kernel", "gaussian_taps", "MODE_EXPECTED", "MODE_QUANTISE",
           "MODE_NOISY", "warm_up"]

#: render_blocks_kernel's modes: the expected DN (float32), quantised without noise, noisy and quantised
MODE_EXPECTED = 0
MODE_QUANTISE = 1
MODE_NOISY = 2


def gaussian_taps(sigma_px: float) -> np.ndarray:
    """The float32 taps cv2.GaussianBlur uses on a float32 image for ``sigma_px`` (its
    kernel size round(8 sigma + 1), made odd)."""
    import cv2

    ksize = int(round(sigma_px * 4 * 2 + 1)) | 1
    return cv2.getGaussianKernel(ksize, sigma_px, cv2.CV_32F).ravel().astype(np.float32)


@njit(cache=True, nogil=True)
def _blur_rows(src, taps, col0, col1, out):
    """The Gaussian's row pass of src (R, W) float32 for output columns col0..col1 - 1 into
    out (R, col1 - col0), border replicated."""
    rows, width = src.shape
    r = taps.shape[0] // 2
    n = col1 - col0
    # pad[m]: input column col0 - r + m, border replicated
    pad = np.empty(n + 2 * r, np.float32)
    lo = min(max(col0 - r, 0), width)
    hi = max(min(col1 + r, width), lo)
    n_left = lo - (col0 - r)
    for i in range(rows):
        row = src[i]
        for j in range(hi - lo):
            pad[n_left + j] = row[lo + j]
        for m in range(n_left):
            pad[m] = row[0]
        for m in range(n_left + (hi - lo), n + 2 * r):
            pad[m] = row[width - 1]
        dst = out[i]
        for j in range(n):
            dst[j] = pad[j] * taps[0]
        for t in range(1, 2 * r + 1):
            kt = taps[t]
            for j in range(n):
                dst[j] += pad[j + t] * kt


@njit(cache=True, nogil=True)
def _blur_column(tmp, i, taps, acc):
    """The Gaussian's (symmetric) column pass for output row i of the row-filtered tmp
    (R, n) into acc (n,), border replicated."""
    rows, n = tmp.shape
    r = taps.shape[0] // 2
    kc = taps[r]
    centre = tmp[i]
    for j in range(n):
        acc[j] = centre[j] * kc
    for t in range(1, r + 1):
        kt = taps[r + t]
        below = tmp[min(i + t, rows - 1)]
        above = tmp[max(i - t, 0)]
        for j in range(n):
            acc[j] += (below[j] + above[j]) * kt


@njit(cache=True, nogil=True)
def render_blocks_kernel(blocks, strip, canvas, strip_delta, lights, light_rects, stray_delta, stray_bg, taps, base,
                         mode, gain, offset, clamp_var, bank, dy, dx, sign, out, out_max):
    """The changed region's blocks of a visible frame, into ``out``.

    blocks: (nb, 6) int64 rows (br0, br1, ic0, ic1, bc0, bc1): a block's rows, its input
        columns (its own and those within the blur's reach) and its own columns.
    strip: draw the strip (coverage in ``canvas``, (H, W) float32) with ``strip_delta``.
    lights: float32 flat, the stray light of each block's lit rectangle, row-major at
        light_rects[b] = (a0, a1, c0, c1, offset) (image rows a0..a1, columns c0..c1 inside
        the block's input; empty when a1 <= a0); stray_delta, stray_bg (H, W) float32: the
        strip's and the backdrop's reflectance of it.
    taps: float32 Gaussian taps (gaussian_taps), base (H, W) float32 the static scene.
    mode: MODE_EXPECTED writes the expected DN (out float32), MODE_QUANTISE rounds it
        (half to even) and saturates to 0..out_max, MODE_NOISY adds the noise first:
        sigma = sqrt(gain expected + offset) (the variance at least ``offset`` if
        clamp_var) times sign x bank[dy + row, dx + column].
    out: (H, W) float32, uint8 or uint16; NaN saturates to out_max (as OpenCV does).

    The arithmetic is VisibleRenderer._block's and render's OpenCV calls' (module
    docstring)."""
    for b in range(blocks.shape[0]):
        br0, br1, ic0, ic1, bc0, bc1 = (blocks[b, 0], blocks[b, 1], blocks[b, 2], blocks[b, 3], blocks[b, 4],
                                        blocks[b, 5])
        nr = br1 - br0
        width = ic1 - ic0
        dyn = np.zeros((nr, width), np.float32)
        if strip:
            for i in range(nr):
                d = dyn[i]
                delta = strip_delta[br0 + i, ic0:ic1]
                cov = canvas[br0 + i, ic0:ic1]
                for j in range(width):
                    d[j] = delta[j] * cov[j]
        a0, a1, c0, c1, off = (light_rects[b, 0], light_rects[b, 1], light_rects[b, 2], light_rects[b, 3],
                               light_rects[b, 4])
        if a1 > a0 and c1 > c0:
            lw = c1 - c0
            for y in range(a0, a1):
                light = lights[off + (y - a0) * lw : off + (y - a0 + 1) * lw]
                bg = stray_bg[y, c0:c1]
                d = dyn[y - br0, c0 - ic0 : c1 - ic0]
                if strip:
                    sdelta = stray_delta[y, c0:c1]
                    cov = canvas[y, c0:c1]
                    for j in range(lw):
                        d[j] += light[j] * (sdelta[j] * cov[j] + bg[j])
                else:
                    for j in range(lw):
                        d[j] += light[j] * bg[j]
        n = bc1 - bc0
        j0 = bc0 - ic0
        tmp = np.empty((nr, n), np.float32)
        _blur_rows(dyn, taps, j0, j0 + n, tmp)
        acc = np.empty(n, np.float32)
        for i in range(nr):
            _blur_column(tmp, i, taps, acc)
            y = br0 + i
            base_row = base[y, bc0:bc1]
            dst = out[y, bc0:bc1]
            if mode == MODE_EXPECTED:
                for j in range(n):
                    dst[j] = acc[j] + base_row[j]
                continue
            if mode == MODE_NOISY:
                normals = bank[dy + y, dx + bc0 : dx + bc1]
                for j in range(n):
                    e = acc[j] + base_row[j]
                    var = e * gain + offset
                    if clamp_var:
                        var = max(var, offset)
                    acc[j] = np.rint(np.sqrt(var) * normals[j] * sign + e)  # sign +-1: an exact negation
            else:
                for j in range(n):
                    acc[j] = np.rint(acc[j] + base_row[j])
            # saturate (NaN to out_max, as OpenCV does), written as selects so the loop vectorises
            for j in range(n):
                v = acc[j]
                dst[j] = out_max if not v < out_max else (v if v > 0 else np.float32(0.0))


@njit(cache=True, nogil=True)
def fill_canvas_kernel(canvas, old_cells, first0, end0, old_end_cols, lo, k, j0, wsum, area_w):
    """Update the visible renderer's coverage canvas from the previous band's edge windows to
    a new one's (:meth:`sim.render_visible.VisibleRenderer._fill_canvas`, windows path; its
    numpy version is ``_fill_canvas_numpy``).

    canvas: (H, W) float32, holding the previous band (its window cells at the flat indices
    ``old_cells``, 1 on rows first0[c] .. end0[c] - 1 of each column c between its windows,
    other values on the end columns ``old_end_cols``) and zero elsewhere. lo (2, n), k, j0,
    wsum (n,), area_w (2, n, k): the new band's separate windows
    (:class:`sim.coverage.ColumnWindows`). Only the cells that change are written: the rows that
    stop or start being between the windows, the end columns of both bands whole, then the
    new window cells (the upper edge's wsum - area_w[0], the lower's area_w[1], float32).

    Returns (first1, end1, end_cols, end_vals, cells): the new band's rows between its windows
    per image column, its end columns narrower than a pixel and their float32 values, and the
    flat indices of its window cells inside the image.
    """
    h = canvas.shape[0]
    w = canvas.shape[1]
    flat = canvas.reshape(-1)
    for i in range(old_cells.shape[0]):
        flat[old_cells[i]] = 0.0
    n = lo.shape[1]
    first1 = np.zeros(w, np.int64)
    end1 = np.zeros(w, np.int64)
    for j in range(n):
        f = min(max(lo[0, j] + k, 0), h)
        first1[j0 + j] = f
        end1[j0 + j] = max(min(max(lo[1, j], 0), h), f)
    # end columns narrower than a pixel (the band's square-cut ends)
    n_ends = 0
    end_cols = np.empty(2, np.int64)
    end_vals = np.empty(2, np.float32)
    for jj in range(1 if n == 1 else 2):
        j = 0 if jj == 0 else n - 1
        if wsum[j] < 1.0 - 1e-12:
            end_cols[n_ends] = j0 + j
            end_vals[n_ends] = np.float32(wsum[j])
            n_ends += 1
    end_cols = end_cols[:n_ends]
    end_vals = end_vals[:n_ends]
    special = np.zeros(w, np.bool_)
    for c in old_end_cols:
        special[c] = True
    for c in end_cols:
        special[c] = True
    for c in range(w):
        if special[c]:
            for r in range(first0[c], end0[c]):
                canvas[r, c] = 0.0
    for c in range(w):
        if special[c]:
            continue
        f0, e0, f1, e1 = first0[c], end0[c], first1[c], end1[c]
        for r in range(f0, min(e0, f1)):  # rows no longer between the windows
            canvas[r, c] = 0.0
        for r in range(max(f0, e1), e0):
            canvas[r, c] = 0.0
        for r in range(f1, min(e1, f0)):  # rows now between them
            canvas[r, c] = 1.0
        for r in range(max(f1, e0), e1):
            canvas[r, c] = 1.0
    for c in range(w):
        if special[c]:
            value = np.float32(1.0)
            for i in range(n_ends):
                if end_cols[i] == c:
                    value = end_vals[i]
            for r in range(first1[c], end1[c]):
                canvas[r, c] = value
    cells = np.empty(2 * n * k, np.int64)
    m = 0
    for e in range(2):
        for j in range(n):
            for i in range(k):
                r = lo[e, j] + i
                if 0 <= r < h:
                    idx = r * w + j0 + j
                    flat[idx] = np.float32(wsum[j] - area_w[0, j, i]) if e == 0 else np.float32(area_w[1, j, i])
                    cells[m] = idx
                    m += 1
    return first1, end1, end_cols, end_vals, cells[:m]


def warm_up(frame_dtype: str = "uint8") -> float:
    """Compile (or load from numba's cache) the kernels for the argument types the visible
    renderer passes for frames of ``frame_dtype`` ("uint8" or "uint16"; render_expected's
    float32 frames compile on first use). Returns the seconds it took."""
    import time

    t0 = time.perf_counter()
    taps = gaussian_taps(1.0)
    taps.setflags(write=False)  # the renderer's taps are read-only (a distinct numba type)
    blocks = np.array([[0, 3, 0, 4, 1, 3]], np.int64)
    rects = np.array([[0, 2, 0, 2, 0]], np.int64)
    z = np.zeros((3, 4), np.float32)
    bank = np.zeros((5, 6), np.float32)
    lights = np.zeros(4, np.float32)
    out = np.zeros((3, 4), np.dtype(frame_dtype))
    render_blocks_kernel(blocks, True, z, z, lights, rects, z, z, taps, z, MODE_NOISY, np.float32(0.02),
                         np.float32(0.06), False, bank, 1, 1, np.float32(1.0), out,
                         np.float32(np.iinfo(out.dtype).max))
    canvas = np.zeros((6, 4), np.float32)
    no_cells = np.zeros(0, np.int64)
    rows = np.zeros(4, np.int64)
    lo = np.array([[0, 0], [3, 3]], np.int64)
    fill_canvas_kernel(canvas, no_cells, rows, rows, no_cells, lo, 2, 1, np.array([0.5, 1.0]), np.zeros((2, 2, 2)))
    return time.perf_counter() - t0
