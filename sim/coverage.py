"""Exact pixel-area coverage of the strip's band in a camera image.

- :func:`band_coverage` rasterises a band given by its two edge curves: the exact fraction
  of each pixel's area between the edges, for edges that are straight within each
  (sub-)column of pixels. Optionally it also integrates a value carried along the band
  (the strip's temperature), which is what a thermal pixel measures;
- :func:`column_windows` leaves the band as each edge's window of rows per column
  (:class:`ColumnWindows`), for a renderer that fills only parts of its bounding box;
- :func:`rect_coverage` rasterises a clamp block.

Both renderers rasterise the band every frame, a few thousand window cells; in numpy that is
~150 array operations on small arrays, each costing more in call overhead than in arithmetic,
so by default the windows and their assembly run as compiled loops
(:mod:`sim.coverage_kernels`: the same formulas, equal to round-off; :data:`COMPILED` False
selects the numpy here). Edge curves in pixels: :func:`sim.centreline.band_edges_px`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from labctl.geometry import PlaneCamera
from sim.coverage_kernels import MISSES, TOO_TALL, assemble_kernel, column_windows_kernel

if TYPE_CHECKING:
    from sim.optics import ClampBlock

__all__ = ["Coverage", "band_coverage", "ColumnWindows", "column_windows", "rect_coverage", "COMPILED"]

#: compute the edge windows and their assembly with :mod:`sim.coverage_kernels` (False: numpy)
COMPILED = True


@dataclass(frozen=True)
class Coverage:
    """A rasterised band: ``cov[i, j]`` is the covered fraction of image pixel
    (row0 + i, col0 + j); ``weighted`` (same shape, or None) the integral over the covered
    part of the value carried along the band, per pixel area (so weighted / cov is the mean
    value over the covered part). ``extent`` (2, ncol) int64, or None: per column, the first
    image row that may be covered and one past the last (``cov`` is zero outside), for
    callers that work on the band only."""

    row0: int
    col0: int
    cov: np.ndarray
    weighted: np.ndarray | None = None
    extent: np.ndarray | None = None

    @property
    def rows(self) -> slice:
        return slice(self.row0, self.row0 + self.cov.shape[0])

    @property
    def cols(self) -> slice:
        return slice(self.col0, self.col0 + self.cov.shape[1])


_NO_CENTRE = np.empty((0, 2))  # the kernel's value arguments when there are no values
_NO_VALUES = np.empty(0)


def _sum_sub_columns(a: np.ndarray) -> np.ndarray:
    """(..., n_sub, ncol, ...) -> sum over the sub-column axis (axis 1), as a loop over it."""
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        out += a[:, j]
    return out


def _column_windows_numpy(
    ea: np.ndarray, eb: np.ndarray, width: int, height: int, n_sub: int,
    centre: np.ndarray | None, values: np.ndarray | None, iso: np.ndarray | None = None,
) -> "ColumnWindows | None":
    """:func:`_column_windows` in numpy, on (edge, sub-column) arrays."""
    u_lo = max(ea[0, 0], eb[0, 0], -0.5)
    u_hi = min(ea[-1, 0], eb[-1, 0], width - 0.5)
    if not u_hi > u_lo:
        return None
    j0 = int(math.floor(u_lo + 0.5))
    j1 = min(int(math.floor(u_hi + 0.5)), width - 1)
    if u_hi <= j1 - 0.5:  # ends exactly on a column boundary
        j1 -= 1
    ncol = j1 - j0 + 1
    ns = n_sub
    bc = (j0 - 0.5) + np.arange(ncol * ns + 1, dtype=np.float64) * (1.0 / ns)
    np.minimum(bc, u_hi, out=bc)
    np.maximum(bc, u_lo, out=bc)
    w = bc[1:] - bc[:-1]  # sub-column widths, px (column j's are j ns .. (j + 1) ns - 1)
    # Edge heights at the sub-column boundaries, (edge, boundary); edge 0 the upper (smaller v).
    va = np.interp(bc, ea[:, 0], ea[:, 1])
    vb = np.interp(bc, eb[:, 0], eb[:, 1])
    edges = np.empty((2, bc.size))
    np.minimum(va, vb, out=edges[0])
    np.maximum(va, vb, out=edges[1])
    e0, e1 = edges[:, :-1], edges[:, 1:]
    d = e1 - e0  # (edge, sub-column)
    hi = np.maximum(e0, e1)
    ad = np.abs(d)
    # Rows each edge touches in each pixel column: the sub-columns' extremes.
    if ns == 1:
        c_min, c_max = hi - ad, hi
    else:
        c_min = (hi - ad).reshape(2, ncol, ns).min(axis=2)
        c_max = hi.reshape(2, ncol, ns).max(axis=2)
    lo = np.floor(c_min + 0.5).astype(np.int64)  # first row each edge touches, (edge, column)
    k = int((np.floor(c_max + 0.5) - lo).max()) + 1
    separate = bool(np.all(lo[1] >= lo[0] + k))
    if int(lo.max()) + k - int(lo[0].min()) >= 32767:
        raise ValueError(f"band_coverage: the band spans {int(lo.max()) + k - int(lo[0].min())} rows; "
                         "at most 32766 are supported")
    with_values = values is not None
    # The k + 1 row lines of each edge's window, (edge, 1, column, line), against the
    # sub-columns' chords, (edge, sub-column, column, 1).
    lines = (lo - 0.5)[:, None, :, None] + np.arange(k + 1, dtype=np.float64)

    def per_sub(x):  # (edge or 1, ncol * ns) -> (edge or 1, ns, ncol, 1)
        return x.reshape(x.shape[0], ncol, ns).transpose(0, 2, 1)[..., None]

    # Per line y of each window: p = max(E0, E1) - y, and s = clip(p / |d|, 0, 1), the part
    # of the sub-column where the chord is below the line (see the docstring).
    p = per_sub(hi) - lines
    s = p * per_sub(1.0 / np.maximum(ad, 1e-300))
    np.minimum(s, 1.0, out=s)
    np.maximum(s, 0.0, out=s)
    wt = per_sub(w[None])
    # w phi = s (w p - (w |d| / 2) s), summed over the sub-columns before the difference
    # between consecutive lines (the lines are shared by a column's sub-columns).
    wphi = wt * p
    wphi -= per_sub(0.5 * w * ad) * s
    wphi *= s
    phi_sum = wphi[:, 0] if ns == 1 else _sum_sub_columns(wphi)
    area_w = phi_sum[..., :-1] - phi_sum[..., 1:]  # (edge, column, row in window): part above the edge
    wsum = w if ns == 1 else w.reshape(ncol, ns).sum(axis=1)
    if with_values:
        mids = 0.5 * (bc[:-1] + bc[1:])
        cu = centre[:, 0]
        val_b = np.interp(bc, cu, values)
        vc_b = np.interp(bc, cu, centre[:, 1])
        val = np.interp(mids, cu, values)
        v_mid = np.interp(mids, cu, centre[:, 1])
        q = np.interp(mids, cu, iso)
        inv_w = 1.0 / np.maximum(w, 1e-12)
        slope = (vc_b[1:] - vc_b[:-1]) * inv_w
        grad_c = (val_b[1:] - val_b[:-1]) * inv_w
        # The value is constant along the projected isolines (the images of the world
        # normals, du/dv = q), which under perspective are not the image normals.
        g = -grad_c * q / (1.0 - q * slope)
        grad_u = grad_c - g * slope
        # The integral over the part of a window cell above its edge, times the sub-column's
        # width, is w [G(y) - G(y + 1)] with G = A phi + g psi + gu w omega and
        # A(y) = val + g (y - v_mid) (the cell's top row line y): A(y) (phi(y) - phi(y + 1))
        # + g (psi(y) - psi(y + 1) - phi(y + 1)) + gu w (omega(y) - omega(y + 1)). In p and s,
        # with a0 = val + g (max(E0, E1) - v_mid) and h = gu w sign(d),
        # G = s (p (a0 + h / 2 - g p / 2) + s (-|d| (a0 / 2 + h / 4) - h p / 2 + s |d| (g |d| / 6 + h / 3))),
        # evaluated by Horner's rule with the coefficients (times w) per sub-column.
        a0 = val + g * (hi - v_mid)  # (edge, sub-column)
        h = (w * grad_u) * np.sign(d)
        c1 = w * (a0 + 0.5 * h)
        c2 = w * (-0.5 * g)
        c3 = w * (-ad * (0.5 * a0 + 0.25 * h))
        c4 = w * (-0.5 * h)
        c5 = w * (ad * (g * ad * (1.0 / 6.0) + h * (1.0 / 3.0)))
        gl = per_sub(c5) * s
        gl += per_sub(c4) * p
        gl += per_sub(c3)
        gl *= s
        t = per_sub(c2[None]) * p
        t += per_sub(c1)
        t *= p
        gl += t
        gl *= s
        g_sum = gl[:, 0] if ns == 1 else _sum_sub_columns(gl)
        above_w = g_sum[..., :-1] - g_sum[..., 1:]
        # ... and over a whole cell of row r: sum over sub-columns of w (val + g (r - v_mid)).
        if ns == 1:
            base = w * (val - g * v_mid)
            grad = w * g
        else:
            base = (w * (val - g * v_mid)).reshape(ncol, ns).sum(axis=1)
            grad = (w * g).reshape(ncol, ns).sum(axis=1)
    if not with_values:
        above_w = base = grad = None
    return ColumnWindows(j0, height, k, lo, wsum, area_w, separate, above_w, base, grad)


def _column_windows(
    ea: np.ndarray, eb: np.ndarray, width: int, height: int, n_sub: int,
    centre: np.ndarray | None, values: np.ndarray | None, iso: np.ndarray | None = None,
) -> "ColumnWindows | None":
    """The edge windows (:class:`ColumnWindows`) of the region between edge curves ``ea`` and
    ``eb`` ((m, 2), u increasing), each a function v(u), over pixel columns; the band is cut
    square (in u) where the
    shorter edge ends. With ``values`` (m,) given at the ``centre`` points (m, 2), u
    increasing, also the integral of the value carried along the band; iso (m,) is the
    slope du/dv of the value's isolines at the centre points (the chord from ``eb`` to
    ``ea`` at the same index: the image of the world normal).

    In each sub-column an edge is the chord between its heights at the sub-column's
    boundaries. The part of a pixel cell (rows y .. y + 1) above an edge is
    phi(y) - phi(y + 1), with phi(y) the integral over the sub-column of the edge's depth
    below the line y, so each edge needs phi only at the k + 1
    row lines of the k rows it crosses in the column, and the covered area of each cell is
    exact. A value carried along the band varies across it too (the material at the band's
    edge at column u is not the material on the centreline at u): linearised within a
    sub-column, value(u, v) = val + g (v - v_mid) + gu (u - u_mid), constant along the
    isolines, so g = -val' q / (1 - q slope) and gu = val' - g slope (val' = d value / du
    along the centre, slope = d v / du of the centre, q = iso), and its integral over a
    cell needs the covered area and both first moments: across, the integral of
    clip(X, 0, 1)^2 / 2 = psi(y) - psi(y + 1) - phi(y + 1), and along, the integral of
    (t - 1/2) clip(X, 0, 1) = omega(y) - omega(y + 1).

    With the chord E(t) = E0 + d t across the sub-column (t in [0, 1]), X(t) = E(t) - y,
    p = max(E0, E1) - y and s = clip(p / |d|, 0, 1) the part of the sub-column where X > 0
    (an interval of length s at the deeper end):

        phi   = int max(X, 0) dt            = s (p - |d| s / 2)
        psi   = int max(X, 0)^2 / 2 dt      = s / 2 (p^2 - |d| s (p - |d| s / 3))
        omega = int (t - 1/2) max(X, 0) dt  = sign(d) (p s (1 - s) / 2 - |d| s^2 (1/4 - s / 3))

    which divide by nothing but |d| inside the clipped s, so they stay exact for flat chords
    (s is then 0 or 1). Exact for a straight band carrying a linear value.
    Computed by :func:`sim.coverage_kernels.column_windows_kernel` (one compiled pass) when
    :data:`COMPILED` is true, else in numpy (:func:`_column_windows_numpy`); the same
    formulas, equal to round-off.
    """
    if not COMPILED:
        return _column_windows_numpy(ea, eb, width, height, n_sub, centre, values, iso)
    with_values = values is not None
    if with_values:
        centre, values, iso = (np.ascontiguousarray(x, dtype=np.float64) for x in (centre, values, iso))
    else:
        centre, values, iso = _NO_CENTRE, _NO_VALUES, _NO_VALUES
    status, j0, k, lo, wsum, area_w, separate, above_w, base, grad = column_windows_kernel(
        np.ascontiguousarray(ea, dtype=np.float64), np.ascontiguousarray(eb, dtype=np.float64), int(width),
        int(height), int(n_sub), centre, values, iso, with_values)
    if status == MISSES:
        return None
    if status == TOO_TALL:
        rows = int(lo.max()) + k - int(lo[0].min())
        raise ValueError(f"band_coverage: the band spans {rows} rows; at most 32766 are supported")
    if not with_values:
        above_w = base = grad = None
    return ColumnWindows(j0, height, k, lo, wsum, area_w, bool(separate), above_w, base, grad)


@dataclass(frozen=True, eq=False)
class ColumnWindows:
    """A band over pixel columns as each edge's window of rows, before it is assembled into
    a :class:`Coverage` (what :func:`column_windows` returns for renderers that fill only
    parts of the band's bounding box).

    col0: first image column; height: the image's height. In column col0 + j, edge e
    (0 the upper, smaller v) crosses rows lo[e, j] .. lo[e, j] + k - 1 (image rows, possibly
    outside the image); area_w[e, j, i] (float64, px^2) is the part of the cell in row
    lo[e, j] + i above (smaller v than) that edge, wsum[j] the column's width inside the
    band's ends (1 but at the two end columns). separate: the windows do not overlap
    (lo[1] >= lo[0] + k everywhere); then the rows lo[0] + k .. lo[1] - 1 are fully covered,
    the upper window's cells are covered by wsum - area_w[0], the lower's by area_w[1].
    above_w, base, grad: the value integrals (band_coverage with values), else None.
    """

    col0: int
    height: int
    k: int
    lo: np.ndarray
    wsum: np.ndarray
    area_w: np.ndarray
    separate: bool
    above_w: np.ndarray | None = None
    base: np.ndarray | None = None
    grad: np.ndarray | None = None

    @property
    def ncol(self) -> int:
        return int(self.lo.shape[1])

    def extent(self) -> np.ndarray:
        """(2, ncol) int64: per column the first image row that may be covered and one past
        the last, clipped to the image."""
        out = np.empty((2, self.ncol), dtype=np.int64)
        np.maximum(self.lo[0], 0, out=out[0])
        np.minimum(out[0], self.height, out=out[0])
        np.add(self.lo[1], self.k, out=out[1])
        np.maximum(out[1], 0, out=out[1])
        np.minimum(out[1], self.height, out=out[1])
        return out

    def coverage(self) -> Coverage | None:
        """The assembled :class:`Coverage` over the band's bounding box (cropped to the
        image), None when it misses the image.

        Separate windows: the rows between them are fully covered (the end columns by their
        width inside the band), the upper window's cells by wsum - area_w[0], the lower's by
        area_w[1], and the value integral alike (base + grad r over whole cells, base + grad r
        - above_w[0] and above_w[1] in the windows). Overlapping windows (a band a few pixels
        wide): per edge the part of every cell above it (whole cells above its window, none
        below), and their difference. Computed by
        :func:`sim.coverage_kernels.assemble_kernel` when :data:`COMPILED` is true, else in
        numpy (:meth:`_coverage_numpy`)."""
        if not COMPILED:
            return self._coverage_numpy()
        with_values = self.above_w is not None
        empty = _NO_VALUES.reshape(2, 0, 0) if not with_values else None
        row0, cov, weighted = assemble_kernel(
            self.height, self.k, self.lo, self.wsum, self.area_w, self.separate,
            self.above_w if with_values else empty, self.base if with_values else _NO_VALUES,
            self.grad if with_values else _NO_VALUES, with_values)
        if cov.shape[0] == 0:
            return None
        return Coverage(int(row0), self.col0, cov, weighted if with_values else None, self.extent())

    def _coverage_numpy(self) -> Coverage | None:
        """:meth:`coverage` in numpy."""
        lo, k, wsum, area_w, height = self.lo, self.k, self.wsum, self.area_w, self.height
        ncol = self.ncol
        j0 = self.col0
        separate = self.separate
        with_values = self.above_w is not None
        above_w, base, grad = self.above_w, self.base, self.grad
        row0 = int(lo[0].min())
        nrow = int(lo.max()) + k - row0
        rows = lo[:, :, None] + np.arange(k)  # (edge, column, row in window): image rows
        flat = (rows - row0) * ncol  # the same cells as flat indices into a (nrow, ncol) array
        flat += np.arange(ncol)[:, None]
        if with_values:
            rr = np.arange(row0, row0 + nrow, dtype=np.float64)[:, None]
        if separate:
            # Rows strictly between the windows are fully covered: row - first < count in
            # wrapping uint16 arithmetic, one comparison over the region.
            first = (lo[0] + k - row0).astype(np.uint16)
            count = (lo[1] - lo[0] - k).astype(np.uint16)
            cov = ((np.arange(nrow, dtype=np.uint16)[:, None] - first) < count).astype(np.float32)
            weighted = None
            if with_values:
                # base and grad already carry the columns' widths
                weighted = (cov * (base + grad * rr)).astype(np.float32)
                wflat = weighted.reshape(-1)
                wflat[flat[0]] = (base[:, None] + grad[:, None] * rows[0]) - above_w[0]
                wflat[flat[1]] = above_w[1]
            if wsum[0] < 1.0 - 1e-12 or wsum[-1] < 1.0 - 1e-12:
                cov[:, [0, -1]] *= wsum[[0, -1]].astype(np.float32)
            # upper window: the cell minus its part above the upper edge; lower: the part above.
            cflat = cov.reshape(-1)
            cflat[flat[0]] = wsum[:, None] - area_w[0]
            cflat[flat[1]] = area_w[1]
        else:
            # The windows overlap (a band a few pixels wide): per edge, the part of every cell
            # above it (whole cells above its window, none below), then their difference.
            rr_i = np.arange(row0, row0 + nrow)[:, None]
            above = (rr_i[None] < lo[:, None, :]).astype(np.float32)  # (edge, row, column)
            cells = above * wsum.astype(np.float32)
            edge_idx = (np.broadcast_to(np.arange(2)[:, None, None], rows.shape), rows - row0,
                        np.broadcast_to(np.arange(ncol)[:, None], rows.shape))
            cells[edge_idx] = area_w
            cov = cells[1] - cells[0]
            weighted = None
            if with_values:
                integ = above * (base + grad * rr).astype(np.float32)
                integ[edge_idx] = above_w
                weighted = integ[1] - integ[0]
        # Crop to the image.
        r_a = max(0, -row0)
        r_b = min(nrow, height - row0)
        if r_b <= r_a:
            return None
        cov = cov[r_a:r_b]
        if with_values:
            weighted = weighted[r_a:r_b]
        else:
            weighted = None
        # (the windows' rows clipped to the crop [row0 + r_a, row0 + r_b) are those clipped to the image)
        return Coverage(row0 + r_a, j0, cov, weighted, self.extent())


def _column_coverage(
    ea: np.ndarray, eb: np.ndarray, width: int, height: int, n_sub: int,
    centre: np.ndarray | None, values: np.ndarray | None, iso: np.ndarray | None = None,
) -> Coverage | None:
    """:func:`_column_windows` assembled into a :class:`Coverage`."""
    win = _column_windows(ea, eb, width, height, n_sub, centre, values, iso)
    return None if win is None else win.coverage()


def column_windows(edge_a_px: np.ndarray, edge_b_px: np.ndarray, shape: tuple[int, int]) -> ColumnWindows | None:
    """:func:`band_coverage` (one sub-column, no values) left as edge windows, for a band
    that is a graph over image columns (both edges monotone in u); None otherwise (use
    band_coverage) or when the band misses the image's columns."""
    a = np.asarray(edge_a_px, dtype=np.float64)
    b = np.asarray(edge_b_px, dtype=np.float64)
    if a.ndim != 2 or a.shape[1:] != (2,) or a.shape != b.shape or a.shape[0] < 2:
        raise ValueError(f"column_windows: edges must both be (m >= 2, 2), got {a.shape}, {b.shape}")
    ua = a[1:, 0] - a[:-1, 0]
    ub = b[1:, 0] - b[:-1, 0]
    if (ua > 0).all() and (ub > 0).all():
        pass
    elif (ua < 0).all() and (ub < 0).all():
        a, b = a[::-1], b[::-1]
    else:
        return None
    return _column_windows(a, b, int(shape[1]), int(shape[0]), 1, None, None)


def band_coverage(
    edge_a_px: np.ndarray,
    edge_b_px: np.ndarray,
    shape: tuple[int, int],
    n_sub: int = 1,
    centre_px: np.ndarray | None = None,
    values: np.ndarray | None = None,
) -> Coverage | None:
    """Exact pixel-area coverage of the band between two edge curves in an image of ``shape``.

    edge_a_px, edge_b_px: (m, 2) pixel positions of the band's two edges, ordered along the
    band (the same ordering for both). The band must be a graph over image columns (both
    edges monotone in u), or, failing that, over rows; ValueError otherwise.
    shape: (height, width). n_sub: sub-columns per pixel column; coverage is exact for any
    n_sub when the edges are straight within each sub-column (they are taken as the chords
    between sub-column boundaries; the error for a curved edge is ~curvature * (1 / n_sub)^2 / 8
    px of edge position, 1e-4 px for the arch at n_sub = 1), and values are integrated
    with the midpoint rule per sub-column.
    centre_px, values: optional (m, 2) centre curve and (m,) values on it to integrate.
    Returns None when the band misses the image.
    """
    a = np.asarray(edge_a_px, dtype=np.float64)
    b = np.asarray(edge_b_px, dtype=np.float64)
    if a.ndim != 2 or a.shape[1:] != (2,) or a.shape != b.shape or a.shape[0] < 2:
        raise ValueError(f"band_coverage: edges must both be (m >= 2, 2), got {a.shape}, {b.shape}")
    if int(n_sub) != n_sub or n_sub < 1:
        raise ValueError(f"band_coverage: n_sub must be a positive integer, got {n_sub!r}")
    height, width = int(shape[0]), int(shape[1])
    curves = [a, b]
    vals = None
    if values is not None:
        if centre_px is None:
            raise ValueError("band_coverage: values need centre_px")
        centre = np.asarray(centre_px, dtype=np.float64)
        vals = np.asarray(values, dtype=np.float64)
        if centre.shape != a.shape or vals.shape != (a.shape[0],):
            raise ValueError(f"band_coverage: centre_px {centre.shape} and values {vals.shape} "
                             f"must match the edges {a.shape}")
        curves.append(centre)
    stacked = np.stack(curves)  # (curve, point, coordinate)
    # Prefer the axis along which the band runs.
    span_u = abs(a[-1, 0] - a[0, 0]) + abs(b[-1, 0] - b[0, 0])
    span_v = abs(a[-1, 1] - a[0, 1]) + abs(b[-1, 1] - b[0, 1])
    for axis in ((0, 1) if span_u >= span_v else (1, 0)):
        coord = stacked[:, :, axis]
        step = coord[:, 1:] - coord[:, :-1]
        if (step > 0).all():
            oriented, vals_o = stacked, vals
        elif (step < 0).all():
            oriented, vals_o = stacked[:, ::-1], (None if vals is None else vals[::-1])
        else:
            continue
        if axis == 1:
            oriented = oriented[:, :, ::-1]
            width_a, height_a = height, width
        else:
            width_a, height_a = width, height
        iso = None
        if vals is not None:
            # du/dv of the chords edge b -> edge a (images of the world normals)
            chord = oriented[0] - oriented[1]
            iso = chord[:, 0] / np.where(chord[:, 1] == 0.0, 1e-300, chord[:, 1])
        res = _column_coverage(oriented[0], oriented[1], width_a, height_a, int(n_sub),
                               oriented[2] if vals is not None else None, vals_o, iso)
        if res is None or axis == 0:
            return res
        return Coverage(res.col0, res.row0, res.cov.T.copy(),
                        None if res.weighted is None else res.weighted.T.copy())
    raise ValueError("band_coverage: the band folds back in both image axes; the renderer needs a band that is a "
                     "graph over image columns or rows")


def rect_coverage(camera: PlaneCamera, block: "ClampBlock", samples_per_edge: int = 256) -> np.ndarray:
    """(H, W) float32 coverage of ``camera``'s pixels by a world rectangle.

    The product of the coverage of the band between its bottom and top edges and that of
    the band between its left and right edges: exact on every pixel crossed by one edge,
    approximate (a few percent of one pixel) on the four corner pixels.
    """
    h, w = camera.shape
    out = np.zeros((h, w), dtype=np.float32)
    x0, x1, y0, y1 = block.x_min_mm, block.x_max_mm, block.y_min_mm, block.y_max_mm
    # Extend each band beyond the rectangle so its square-cut ends never matter.
    pad_x = 0.5 * (x1 - x0) + 1.0
    pad_y = 0.5 * (y1 - y0) + 1.0
    xs = np.linspace(x0 - pad_x, x1 + pad_x, samples_per_edge)
    ys = np.linspace(y0 - pad_y, y1 + pad_y, samples_per_edge)
    horiz = band_coverage(camera.world_to_pixel(np.c_[xs, np.full_like(xs, y0)]),
                          camera.world_to_pixel(np.c_[xs, np.full_like(xs, y1)]), (h, w))
    vert = band_coverage(camera.world_to_pixel(np.c_[np.full_like(ys, x0), ys]),
                         camera.world_to_pixel(np.c_[np.full_like(ys, x1), ys]), (h, w))
    if horiz is None or vert is None:
        return out
    hz = np.zeros((h, w), dtype=np.float32)
    hz[horiz.rows, horiz.cols] = horiz.cov
    out[vert.rows, vert.cols] = vert.cov
    out *= hz
    return out
