"""Stage 2 of the tick: the visible frame -> the strip's centreline at material stations.

Pure functions of (image, previous track, strip geometry, visible camera, settings).

Following (a previous track exists)
-----------------------------------
Each refinement pass takes the current estimate of the centreline at the stations and
samples thin strips of pixels across the band along its normals (``cv2.remap`` on a float32
copy of the box of the frame the profiles cover: never a whole-frame filter).
``lines_per_profile`` parallel lines per station are averaged into one profile across the
strip. In each profile:

1. the band is located by a matched edge pair: the centre c maximising
   +-(D(c + h) - D(c - h)) within +-``search_px``, D the central-difference derivative of the
   profile and h the band's expected apparent half-width (the geometry's band width at the
   local scale of the camera). The sign is the polarity (dark strip on a bright backdrop, or
   bright on dark; "auto" picks the stronger every frame);
2. each edge is the extremum of D within +-``edge_window_px`` of c -+ h, located to sub-pixel
   by a three-point Gaussian fit of D (exact for a Gaussian-blurred step). The fit also gives
   the edge's step height (for the signal-to-noise test) and its spread (motion blur);
3. the centreline point is the midpoint of the two edges. A constant or linearly varying
   background (illumination gradient, vignetting, stray light), a different contrast on each
   side and structure a few pixels away from the edges do not move the extrema of D.

A station is measured when both edges pass the tests of :class:`TrackingConfig` (signal to
noise, equal step heights, width, sharpness, inside the frame, not an outlier from its
neighbours). The measured points are mapped to the world plane (``visible.pixel_to_world``,
undoing lens distortion and perspective), joined by a C1 cubic Hermite curve anchored at the
two clamp points with the clamps' tangent (flat clamps), and the stations are placed on it
by arc length: s_j = S_j / L - 1/2 with S_j measured from the left clamp. When the whole strip
was seen, arc length is normalised by the measured length (so a uniformly stretched strip
keeps its labels); when a long part was not seen (out of frame, occluded), stations are
placed at the nominal S_j = (s_j + 1/2) L from the better-seen clamp.

Acquisition (no previous track, or the follow failed)
-----------------------------------------------------
The frame is halved (area average) and rectified onto a world grid between the clamps
(columns along x, rows along y every ``acquire_step_mm``, both cached per camera and
geometry). A box matched filter across the band (mean of the two flanks minus the band)
gives a response per grid cell, normalised by its robust noise; dynamic programming finds the
best path from the left clamp point to the right one with a bounded slope. Columns with a
strong response seed the curve, which the refinement passes then take to sub-pixel
accuracy. Cost: ~8-30 ms at 1080p (bench/perception.py); the follow ~0.9 ms of one core
(201 stations, one pass).

Outputs: :class:`labctl.track.Track` (what control consumes) and, from
:func:`track_with_details`, a :class:`TrackDetails` with per-station status bits, world
positions, per-station widths and edge figures. The track carries the stations' world
positions (``Track.world_mm``, mm) and the band's apparent half widths
(``Track.half_width_px``): the shape measures and the thermal sampling read the former
(:func:`track_world_mm`), and the next tick's follow starts from both. Flags on the track (never silent garbage):

- "lost": the strip was not found (``found`` is False, nothing else is meaningful);
- "reacquired": following failed this frame and the strip was found again from scratch;
- "partly-out": stations outside the frame; "occluded": unmeasured stations next to a clamp;
- "gap": a run of unmeasured stations elsewhere; "motion-blur": blurred edges;
- "poor-fit": outliers or a residual well above the noise; "nominal-length": stations placed
  at the nominal arc length because part of the strip was not seen.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from labctl.arrays import frozen_float64, median, robust_sigma
from labctl.geometry import PlaneCamera
from labctl.perception.config import PerceptionConfig, TrackingConfig, part
from labctl.perception.curve import dot_rows, hermite_curve, hermite_curve_from_chords
from labctl.strip import StripGeometry
from labctl.track import Track

__all__ = [
    "track",
    "track_with_details",
    "TrackDetails",
    "ST_CLAMP",
    "ST_OUT_OF_FRAME",
    "ST_NO_EDGES",
    "ST_WIDTH",
    "ST_ASYMMETRIC",
    "ST_BLURRED",
    "ST_OUTLIER",
    "ST_SEARCH_LIMIT",
    "ST_INTERPOLATED",
    "ST_GAP",
    "station_reasons",
    "unit_tangents",
    "apparent_half_width_px",
    "track_world_mm",
]

# Per-station status bits (TrackDetails.station_flags). 0: measured this frame.
ST_CLAMP = 1 << 0  # inside the clamp margin: position from the clamp anchor (valid)
ST_OUT_OF_FRAME = 1 << 1  # the profile leaves the image
ST_NO_EDGES = 1 << 2  # no edge pair above the noise
ST_WIDTH = 1 << 3  # edge distance does not match the band's width
ST_ASYMMETRIC = 1 << 4  # the two edges' step heights differ too much
ST_BLURRED = 1 << 5  # an edge is too spread (motion blur)
ST_OUTLIER = 1 << 6  # off the smooth curve through its neighbours
ST_SEARCH_LIMIT = 1 << 7  # best match at the end of the search range
ST_INTERPOLATED = 1 << 8  # not measured, bridged between measured neighbours (valid)
ST_GAP = 1 << 9  # in a run of unmeasured stations (invalid)

_REASONS = {
    ST_CLAMP: "clamp",
    ST_OUT_OF_FRAME: "out-of-frame",
    ST_NO_EDGES: "no-edges",
    ST_WIDTH: "width",
    ST_ASYMMETRIC: "asymmetric",
    ST_BLURRED: "blurred",
    ST_OUTLIER: "outlier",
    ST_SEARCH_LIMIT: "search-limit",
    ST_INTERPOLATED: "interpolated",
    ST_GAP: "gap",
}
_FAILED = ST_OUT_OF_FRAME | ST_NO_EDGES | ST_WIDTH | ST_ASYMMETRIC | ST_BLURRED | ST_OUTLIER | ST_SEARCH_LIMIT


def station_reasons(bits: int) -> tuple[str, ...]:
    """Names of the status bits set in ``bits``."""
    return tuple(name for bit, name in _REASONS.items() if bits & bit)


@dataclass(frozen=True)
class TrackDetails:
    """What tracking knows besides the :class:`Track`.

    mode: "follow", "acquire" (no usable prior) or "reacquire" (the follow failed).
    station_flags: (n,) uint16 status bits (ST_*; 0 = measured this frame).
    world_mm: (n, 2) station positions on the world plane, mm.
    length_mm: arc length of the centreline between the clamps, mm (NaN if lost).
    labelling: "normalised" (stations by measured arc length / measured length) or
        "nominal-left" / "nominal-right" / "nominal-both" (by nominal length from that clamp,
        or from each clamp up to the unseen part).
    polarity: +1 dark strip on a brighter surround, -1 bright strip, 0 unknown.
    width_px: (n,) measured edge distance per station (NaN where unmeasured), visible px.
    expected_width_px: (n,) the band's apparent width from the geometry, visible px.
    edge_snr: (n,) smaller edge step / profile noise. edge_spread_px: (n,) larger edge spread.
    noise_dn: robust noise of one averaged profile sample, image units.
    residual_px: RMS of the measured centres about the local curve through their
        neighbours, px (NaN with fewer than 3 measured stations).
    passes: refinement passes run.
    """

    mode: str
    station_flags: np.ndarray
    world_mm: np.ndarray
    length_mm: float
    labelling: str
    polarity: int
    width_px: np.ndarray
    expected_width_px: np.ndarray
    edge_snr: np.ndarray
    edge_spread_px: np.ndarray
    noise_dn: float
    residual_px: float
    passes: int


# --------------------------------------------------------------------------------------
# Small helpers
# --------------------------------------------------------------------------------------

_X_AXIS = np.array([1.0, 0.0])
_X_AXIS.setflags(write=False)
#: the normal (-t_y, t_x) of a tangent t is t[::-1] * _NORMAL_SIGNS
_NORMAL_SIGNS = np.array([-1.0, 1.0])
_NORMAL_SIGNS.setflags(write=False)


@functools.lru_cache(maxsize=16)
def _stations(geometry: StripGeometry, n: int) -> np.ndarray:
    """``geometry.stations(n)``, read-only and made once (tracks share it)."""
    s = np.array(geometry.stations(n), dtype=np.float64)
    s.setflags(write=False)
    return s


def track_world_mm(trk: Track, camera: PlaneCamera) -> np.ndarray:
    """(n, 2) float64 world positions (mm) of a track's stations: ``trk.world_mm`` when the
    track carries them (the tracks :func:`track` returns), else
    ``camera.pixel_to_world(trk.xy_px)``."""
    if trk.world_mm is not None:
        return trk.world_mm
    return camera.pixel_to_world(trk.xy_px)


def unit_tangents(points: np.ndarray) -> np.ndarray:
    """(n, 2) unit tangents of an ordered polyline (n >= 2, 2): central differences,
    one-sided at the ends."""
    d = np.empty_like(points, dtype=np.float64)
    d[1:-1] = 0.5 * (points[2:] - points[:-2])
    d[0] = points[1] - points[0]
    d[-1] = points[-1] - points[-2]
    return d / np.maximum(np.sqrt(dot_rows(d, d)), 1e-300)[:, None]


def apparent_half_width_px(camera: PlaneCamera, world_mm: np.ndarray, band_width_mm: float) -> np.ndarray:
    """(n,) half the apparent width, in ``camera`` px across the image of the centreline,
    of a band ``band_width_mm`` wide around the ordered world centreline (n, 2) mm."""
    t = unit_tangents(world_mm)
    nrm = np.stack([-t[:, 1], t[:, 0]], axis=1)
    jac = camera.jacobian(world_mm)
    jt = np.einsum("nij,nj->ni", jac, t)
    jn = np.einsum("nij,nj->ni", jac, nrm)
    jt_len = np.maximum(np.sqrt(dot_rows(jt, jt)), 1e-300)
    return 0.5 * band_width_mm * np.abs(jt[:, 0] * jn[:, 1] - jt[:, 1] * jn[:, 0]) / jt_len


def _as_mono(image: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"track: image must be a (H, W) mono frame, got shape {img.shape}")
    if img.shape != shape:
        raise ValueError(f"track: image shape {img.shape} differs from the visible camera's {shape}")
    if img.dtype not in (np.uint8, np.uint16, np.float32):
        img = img.astype(np.float32)
    return img


# --------------------------------------------------------------------------------------
# Edge measurement along the normals
# --------------------------------------------------------------------------------------


@dataclass
class _Profiles:
    offset: np.ndarray  # (n,) centre offset along the normal, px
    width: np.ndarray  # (n,) edge distance, px
    status: np.ndarray  # (n,) uint16
    snr: np.ndarray  # (n,)
    spread: np.ndarray  # (n,)
    noise: float
    polarity: int
    residual: float = math.nan


def _gauss_peak(g: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sub-sample peak offset, sigma and peak value of samples g (3, m) = (g-, g0, g+) at
    -1, 0, +1 (each (m,), in sample units and the samples' units).

    Three-point Gaussian fit (exact for a sampled Gaussian): the logarithms lie on a
    parabola. NaN offset, sigma and peak where the samples are not a positive peak. Where
    they are not, the logarithms and the exponent may be infinite or NaN: call it under
    ``np.errstate(divide="ignore", invalid="ignore", over="ignore")``.
    """
    lm, l0, lp = np.log(g)
    denom = lm - 2.0 * l0 + lp
    delta = 0.5 * (lm - lp) / denom
    sigma2 = -1.0 / denom
    peak = g[1] * np.exp(0.5 * delta * delta / sigma2)
    # A sample <= 0 (or NaN) makes its logarithm -inf (or NaN): then denom is NaN or +inf
    # (not < 0), or denom is -inf and delta NaN; so these two tests also require g > 0.
    bad = ~((denom < 0) & (np.abs(delta) <= 0.5))
    if bad.any():
        for a in (delta, sigma2, peak):
            np.copyto(a, np.nan, where=bad)
    return delta, np.sqrt(sigma2), peak


def _inside_interval(starts: np.ndarray, direction: np.ndarray, width: int, height: int) -> np.ndarray:
    """(n, 2) [lo, hi] of t for which start + t * direction lies in the image for every one
    of the m starts (n, m, 2) of a station (direction (n, 2)); lo > hi when never."""
    d = direction[:, None, :]
    top = np.array([width - 1.0, height - 1.0])
    with np.errstate(divide="ignore", invalid="ignore"):
        a = -starts / d
        b = (top - starts) / d
    lo = np.minimum(a, b)
    hi = np.maximum(a, b)
    # d == 0: the line runs along the other axis: inside for all t or for none
    flat = d == 0.0
    if flat.any():
        inside = (starts >= 0.0) & (starts <= top)
        lo = np.where(flat, np.where(inside, -np.inf, np.inf), lo)
        hi = np.where(flat, np.where(inside, np.inf, -np.inf), hi)
    # the largest lo and the smallest hi over the starts and the two axes (elementwise over
    # the m * 2 columns: a reduction along a short axis costs more)
    n = starts.shape[0]
    lo = lo.reshape(n, -1)
    hi = hi.reshape(n, -1)
    out = np.empty((n, 2))
    np.copyto(out[:, 0], lo[:, 0])
    np.copyto(out[:, 1], hi[:, 0])
    for j in range(1, lo.shape[1]):
        np.maximum(out[:, 0], lo[:, j], out=out[:, 0])
        np.minimum(out[:, 1], hi[:, j], out=out[:, 1])
    return out


@dataclass(frozen=True)
class _ProfileLayout:
    """Index arrays of the profile samples that depend only on the sizes (made once per set
    of sizes, read-only). Samples are stored (K, n): sample k of station i at flat index
    k n + i.

    t: (K,) float64 offsets along the normal, px; t32: the same, float32; t_ends: (2, 1, 1)
    the first and last offsets; along: (nl,) the lines' offsets along the tangent, px;
    centre_at: (C, n) flat index of the candidate centres of each station (k = reach -
    search .. reach + search); window: (W, 1) the edge window's sample offsets;
    station2: (2n,) the station of each edge (falling edges, then rising edges), its first
    n the stations 0 .. n - 1; neighbours: (3, 1) flat offsets of the samples before, at and after
    an extremum; edge_sign: (2, 2n) float32 the sign of each edge's derivative, -1 for the
    first n and +1 for the others (row 1), or the opposite (row 0): row (polarity > 0).
    """

    t: np.ndarray
    t32: np.ndarray
    t_ends: np.ndarray
    along: np.ndarray
    centre_at: np.ndarray
    window: np.ndarray
    station2: np.ndarray
    neighbours: np.ndarray
    edge_sign: np.ndarray


@functools.lru_cache(maxsize=16)
def _profile_layout(n: int, reach: int, search: int, edge_window: int, lines: int,
                    line_spacing_px: float) -> _ProfileLayout:
    t = np.arange(-reach, reach + 1, dtype=np.float64)
    stations = np.arange(n)
    centre_k = reach + np.arange(-search, search + 1)
    layout = _ProfileLayout(
        t=t, t32=t.astype(np.float32), t_ends=t[[0, -1], None, None],
        along=(np.arange(lines) - 0.5 * (lines - 1)) * line_spacing_px,
        centre_at=centre_k[:, None] * n + stations,
        window=np.arange(-edge_window, edge_window + 1)[:, None],
        station2=np.concatenate([stations, stations]),
        neighbours=np.array([[-n], [0], [n]]),
        edge_sign=np.repeat(np.array([[1.0, -1.0], [-1.0, 1.0]], dtype=np.float32), n, axis=1))
    for a in vars(layout).values():
        a.setflags(write=False)
    return layout


def _set_bit(flags: np.ndarray, bit: int, where: np.ndarray) -> None:
    """flags (uint16) |= bit where ``where`` (bool), in place."""
    flags |= where * np.uint16(bit)


def _out_of_frame(n: int) -> _Profiles:
    """The profiles of n stations none of which is in the frame."""
    nan = np.full(n, np.nan)
    return _Profiles(nan, nan.copy(), np.full(n, ST_OUT_OF_FRAME, dtype=np.uint16), nan.copy(), nan.copy(),
                     math.nan, 0)


def _measure_profiles(img: np.ndarray, centres_px: np.ndarray, normals_px: np.ndarray, half_w: np.ndarray,
                      search_px: float, cfg: TrackingConfig, polarity_hint: int,
                      noise: float | None = None) -> _Profiles:
    """Locate the band along each station's normal (module docstring, steps 1-3).

    noise: the profile noise if already known (a previous pass on the same frame)."""
    n = centres_px.shape[0]
    height, width = img.shape
    ew = max(1, int(math.ceil(cfg.edge_window_px)))
    h_int = np.maximum(1, np.rint(half_w).astype(np.int64))
    search = max(1, int(math.ceil(search_px)))
    h_max = int(h_int.max())
    reach = search + h_max + ew + 6
    nl = cfg.lines_per_profile
    lay = _profile_layout(n, reach, search, ew, nl, float(cfg.line_spacing_px))
    t = lay.t
    k_len = t.size
    if not (np.isfinite(centres_px).all() and np.isfinite(normals_px).all()):
        return _out_of_frame(n)
    tang = normals_px[:, ::-1] * -_NORMAL_SIGNS  # (n_y, -n_x)
    # Centre of each sample line (nl, n, 2); sample k of a line is base + t[k] * normal.
    base = centres_px[None] + lay.along[:, None, None] * tang[None]
    # The corners of every station's patch (the outer lines' end samples) (2, 2, n, 2): the
    # patch is convex, so they decide whether it lies in the image, and their bounding box
    # is the region the samples cover.
    corners = base[::max(1, nl - 1), None] + lay.t_ends * normals_px
    # (a whole-array reduction of each coordinate: one along the short last axis costs more)
    lo_xy = (corners[..., 0].min(), corners[..., 1].min())
    hi_xy = (corners[..., 0].max(), corners[..., 1].max())
    # Inside the image along each line: the interval of t where both coordinates are in; the
    # outer two lines decide for all lines. When every corner is in the image every sample is.
    all_inside = bool(lo_xy[0] >= 0.0 and lo_xy[1] >= 0.0 and hi_xy[0] <= width - 1.0 and hi_xy[1] <= height - 1.0)
    t_in = None if all_inside else _inside_interval(base[[0, -1]].transpose(1, 0, 2), normals_px, width, height)
    # Remap from a float32 copy of that box only (one conversion of the box costs less than
    # converting only the parts of it near the strip, block by block).
    c0 = max(0, int(math.floor(lo_xy[0])) - 1)
    c1 = min(width, int(math.ceil(hi_xy[0])) + 2)
    r0 = max(0, int(math.floor(lo_xy[1])) - 1)
    r1 = min(height, int(math.ceil(hi_xy[1])) + 2)
    if c1 <= c0 or r1 <= r0:
        return _out_of_frame(n)
    # (OpenCV's conversion: vectorised, where numpy's cast from uint8 is not)
    roi = cv2.add(img[r0:r1, c0:c1], 0.0, dtype=cv2.CV_32F)
    # The remap's (x, y) map (nl, K, n, 2), float32: each line's start (float64, relative to
    # the box, cast) plus the offsets t[k] * normal (float32).
    start = (base - np.array([c0, r0], dtype=np.float64)).astype(np.float32)
    steps = np.multiply.outer(lay.t32, normals_px.astype(np.float32))  # (K, n, 2)
    xy = np.add(start[:, None], steps[None])
    samples = cv2.remap(roi, xy.reshape(nl * k_len, n, 2), None, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE).reshape(nl, k_len, n)
    # float32 is exact enough for image levels (24-bit mantissa) and halves the traffic;
    # the lines summed in order (a sum over a leading axis adds them one by one)
    prof = samples.sum(axis=0)
    prof *= np.float32(1.0 / nl)
    # Noise of one averaged profile sample, from the spread between the outer lines (they
    # see the same band; every 4th station is enough) or, with one line, from second
    # differences.
    sub = slice(None, None, 4)
    if noise is None:
        # (K, n / 4): the samples inside the image
        inside = None if t_in is None else (t[:, None] >= t_in[sub, 0]) & (t[:, None] <= t_in[sub, 1])
        if nl >= 2:
            # The outer lines see the same band: their difference is noise, except at the few
            # samples on edges (robust: the 68th percentile of |difference| is sqrt(2) sigma).
            diff = np.abs(samples[0, :, sub] - samples[-1, :, sub])
            diff = diff.ravel() if inside is None else diff[inside]
            if diff.size:
                k = int(0.6827 * (diff.size - 1))
                noise = float(np.partition(diff, k)[k]) / math.sqrt(2.0) / math.sqrt(nl)
            else:
                noise = math.nan
        else:
            d2 = prof[2:, sub] - 2.0 * prof[1:-1, sub] + prof[:-2, sub]
            noise = robust_sigma(d2.ravel() if inside is None else d2[inside[1:-1]]) / math.sqrt(6.0)
    noise = max(noise, 1e-6) if math.isfinite(noise) else 1e-6
    deriv = np.zeros(prof.shape, dtype=np.float32)  # 0 beyond the filter's reach (never read by the searches)
    if cfg.smooth_profiles:
        # A smoothing derivative: the antisymmetric 6-tap filter
        # D[k] = ((p[k+3] - p[k-3]) + 3 (p[k+2] - p[k-2]) + 2 (p[k+1] - p[k-1])) / 32
        # (~1 px of smoothing; on a linear ramp it gives 22/32 of the slope, and the edge
        # SNR threshold is set with that gain). A near-matched filter for a ~1 px blurred
        # edge: it halves the noise of D and keeps the edge's derivative near-Gaussian for
        # the three-point fit. Computed in place, on whole rows of samples:
        core = deriv[3:-3]
        tmp = np.empty_like(core)
        np.subtract(prof[6:], prof[:-6], out=core)
        np.subtract(prof[5:-1], prof[1:-5], out=tmp)
        tmp *= np.float32(3.0)
        core += tmp
        np.subtract(prof[4:-2], prof[2:-4], out=tmp)
        tmp *= np.float32(2.0)
        core += tmp
        core *= np.float32(1.0 / 32.0)
    else:
        deriv[1:-1] = np.float32(0.5) * (prof[2:] - prof[:-2])  # D at t[k]
    flat = deriv.ravel()  # gathers below index it at k n + station
    # 1. Matched edge pair: score(c) = D(c + h) - D(c - h) (dark strip: falling then rising),
    # stored (C, n); the searches run along C on its transpose.
    h0 = int(h_int[0])
    if int(h_int.min()) == h_max == h0:
        # one half width for every station (a band of uniform apparent width): two blocks
        # of whole rows
        c_lo = reach - search
        c_hi = c_lo + lay.centre_at.shape[0]
        score_cn = deriv[c_lo + h0:c_hi + h0] - deriv[c_lo - h0:c_hi - h0]
    else:
        h_flat = h_int * n
        score_cn = flat[lay.centre_at + h_flat] - flat[lay.centre_at - h_flat]
    score = score_cn.T  # (n, C)
    # each station's best centre for either polarity (argmax / argmin point at the first
    # NaN of a row that holds one, and at an infinity: the value there tells a row with
    # non-finite samples, NaN / inf pixels of a float frame)
    best_dark_k = score.argmax(axis=1)
    best_bright_k = score.argmin(axis=1)
    if cfg.polarity == "dark":
        pol = 1
    elif cfg.polarity == "bright":
        pol = -1
    else:
        # each station's best score of either sign, summed; a station whose profile holds
        # non-finite samples does not vote
        stations = lay.station2[:n]
        top = score_cn.ravel()[best_dark_k * n + stations]
        bottom = score_cn.ravel()[best_bright_k * n + stations]
        best_dark = float(np.maximum(top, 0.0).sum())
        best_bright = -float(np.minimum(bottom, 0.0).sum())
        if not (math.isfinite(best_dark) and math.isfinite(best_bright)):
            finite = np.isfinite(top) & np.isfinite(bottom)
            best_dark = np.maximum(np.where(finite, top, 0.0), 0.0).sum()
            best_bright = np.maximum(np.where(finite, -bottom, 0.0), 0.0).sum()
        pol = 1 if best_dark >= best_bright else -1
        if polarity_hint and best_dark == best_bright:
            pol = polarity_hint
    best = best_dark_k if pol > 0 else best_bright_k  # the first maximum of -score is the first minimum
    at_limit = best % (score.shape[1] - 1) == 0  # the first or the last candidate
    c_k = reach - search + best
    # 2. Each edge: extremum of the (signed) derivative near its predicted place. Both
    # edges at once: rows 0 .. n-1 the falling (-pol) edge at c - h, n .. 2n-1 the other.
    centre = np.concatenate([c_k - h_int, c_k + h_int])
    # (W, 2n) sample index, with the filter's reach inside the profile: c_k is within
    # reach -+ search and h <= max(h), so 6 <= idx <= K - 7 (reach's margin of 6)
    idx = lay.window + centre
    vals = flat[(idx * n + lay.station2).T]  # (2n, W)
    # the first extremum of the signed derivative: D's first minimum where the sign is -1
    if pol > 0:
        best_w = np.concatenate([vals[:n].argmin(axis=1), vals[n:].argmax(axis=1)])
    else:
        best_w = np.concatenate([vals[:n].argmax(axis=1), vals[n:].argmin(axis=1)])
    m = best_w + (centre - ew)  # idx at the extremum
    at = m * n + lay.station2
    # the signed derivative at the extremum and its two neighbours (3, 2n), float64
    g = np.multiply(flat[at + lay.neighbours], lay.edge_sign[int(pol > 0)], dtype=np.float64)
    # (non-finite or non-positive samples give NaN or infinite intermediates: set to NaN or
    # failing the tests below)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        delta, sigma, peak = _gauss_peak(g)
        ha, hb = (peak * math.sqrt(2.0 * math.pi) * sigma).reshape(2, n)  # each edge's step height
        smaller = np.minimum(ha, hb)
        snr = smaller / noise
        asym = np.maximum(ha, hb) / smaller
    pos = t[m] + delta
    spread2 = sigma * math.sqrt(2.0 * math.pi)
    pa, pb = pos[:n], pos[n:]
    ma, mb = m[:n], m[n:]
    offset = 0.5 * (pa + pb)
    width_m = pb - pa
    spread = np.maximum(spread2[:n], spread2[n:])
    # 3. Tests. Out of frame: a sample the edges used (from 3 before the first edge's peak to
    # 3 after the second's) or the centre lies outside the image's interval of t.
    found = np.isfinite(offset) & (snr >= cfg.min_edge_snr)  # not ST_NO_EDGES
    # The tests of stations with both edges found (where the edges' figures are finite),
    # then cleared elsewhere.
    exp_w = 2.0 * half_w
    status = ~(np.abs(width_m - exp_w) <= cfg.width_tolerance * exp_w) * np.uint16(ST_WIDTH)
    _set_bit(status, ST_ASYMMETRIC, asym > cfg.max_edge_asymmetry)
    _set_bit(status, ST_BLURRED, spread > cfg.max_edge_spread_px)
    _set_bit(status, ST_SEARCH_LIMIT, at_limit)
    if t_in is None:
        status *= found
        _set_bit(status, ST_NO_EDGES, ~found)
    else:
        used_out = (ma - 3 <= mb + 3) & ((t[ma - 3] < t_in[:, 0]) | (t[mb + 3] > t_in[:, 1]))
        out = used_out | ~((t_in[:, 0] <= 0.0) & (0.0 <= t_in[:, 1]))
        status *= found & ~out
        _set_bit(status, ST_NO_EDGES, ~found & ~out)
        _set_bit(status, ST_OUT_OF_FRAME, out)
    return _Profiles(offset, width_m, status, snr, spread, noise, pol)


def _mark_outliers(offset_px: np.ndarray, status: np.ndarray, cfg: TrackingConfig) -> tuple[np.ndarray, float]:
    """Flag measured stations far from the median of their four nearest measured neighbours.

    Returns (status (the same array when no station is flagged), RMS residual of the kept
    stations about that local median, px).
    """
    good = np.flatnonzero(status & _FAILED == 0)
    if good.size < 5:
        return status, math.nan
    d = offset_px[good]
    # Second differences of the offsets' local trend: compare with the mean of the two
    # neighbours on each side (robust median of four).
    pad = np.concatenate([d[:1].repeat(2), d, d[-1:].repeat(2)])
    # The linear trend through the four neighbours at the centre is their mean for uniform
    # spacing; the median (mean of the middle two) guards against a neighbouring outlier.
    # The middle two of the four by a sorting network's compare-exchanges (elementwise: a
    # sort along a 4-long axis costs twice as much).
    a, b, c, e = pad[0:-4], pad[1:-3], pad[3:-1], pad[4:]
    low = np.maximum(np.minimum(a, b), np.minimum(c, e))  # the larger of the two minima
    high = np.minimum(np.maximum(a, b), np.maximum(c, e))  # the smaller of the two maxima
    resid = d - 0.5 * (low + high)
    sig = robust_sigma(resid)
    dev = np.abs(resid)
    bad = (dev > cfg.outlier_px) & (dev > cfg.outlier_mad * max(sig, 1e-9))
    if not bad.any():
        return status, math.sqrt(float((resid * resid).sum() / resid.size))
    status = status.copy()
    status[good[bad]] |= ST_OUTLIER
    kept = resid[~bad]
    rms = math.sqrt(float((kept * kept).sum() / kept.size)) if kept.size else math.nan
    return status, rms


# --------------------------------------------------------------------------------------
# Stations from measured points
# --------------------------------------------------------------------------------------


@dataclass
class _Stations:
    world_mm: np.ndarray  # (n, 2)
    valid: np.ndarray  # (n,) bool
    flags: np.ndarray  # (n,) uint16 (measurement bits of the stations + ST_CLAMP/INTERPOLATED/GAP)
    length_mm: float
    labelling: str


def _place_stations(points_mm: np.ndarray, measured: np.ndarray, station_flags: np.ndarray,
                    geometry: StripGeometry, s: np.ndarray, cfg: TrackingConfig) -> _Stations | None:
    """Curve through the measured points (n, 2) world mm (rows with ``measured``) and the
    clamp anchors; stations at arc lengths (module docstring). None if the points do not
    form a curve running from clamp to clamp."""
    n = s.size
    left = geometry.left_clamp_mm
    right = geometry.right_clamp_mm
    L = geometry.length_mm
    flags = station_flags.copy()
    span = float(right[0] - left[0])
    in_margin = measured & ((points_mm[:, 0] - left[0] < cfg.clamp_margin_mm)
                            | (right[0] - points_mm[:, 0] < cfg.clamp_margin_mm))
    use = measured & ~in_margin
    idx = np.flatnonzero(use)
    pts = points_mm[idx]
    # Drop points that step backwards along the strip (profiles crossing where the strip is
    # sharply bent, a stray match): the curve must progress from clamp to clamp.
    knots = np.concatenate([left[None], pts, right[None]])
    keep = np.ones(knots.shape[0], dtype=bool)
    kk = np.arange(knots.shape[0])  # the kept knots kn = knots[kk]
    kn = knots
    checked = None  # (chords, their lengths) of kn when every step of kn progresses
    for _ in range(4):
        chord = kn[1:] - kn[:-1]
        length = np.sqrt(dot_rows(chord, chord))
        ref = unit_tangents(kn)
        # progress along the mean of the two knots' tangents > a quarter of the step (both
        # sides doubled)
        progress2 = dot_rows(chord, ref[:-1] + ref[1:])
        bad = ~(progress2 > 0.5 * length) | (length <= 1e-9)
        if not bad.any():
            checked = chord, length
            break
        drop = kk[1:][bad]
        drop = np.where(drop == knots.shape[0] - 1, kk[:-1][bad], drop)
        keep[drop] = False
        keep[0] = keep[-1] = True
        kk = np.flatnonzero(keep)
        kn = knots[kk]
    if not keep.all():
        flags[idx[~keep[1:-1]]] |= ST_OUTLIER
        idx = idx[keep[1:-1]]
    knots = kn
    if idx.size < 2:
        return None
    tangent = _X_AXIS if cfg.clamp_tangent else None
    if checked is not None:
        curve = hermite_curve_from_chords(knots, checked[0], checked[1], tangent, tangent)
    else:
        try:
            curve = hermite_curve(knots, tangent, tangent)
        except ValueError:
            return None
    total = curve.length
    if not (0.5 * span < total < 3.0 * L):
        return None
    # Unobserved parts: segments longer than the gap limit. One at either end, next to a
    # clamp that fixes the tangent, is bridged reliably when short (the strip leaves a flat
    # clamp straight); any other is unseen, and arc length cannot be counted across it.
    gap_len = cfg.max_gap_L * L + 2.0 * cfg.clamp_margin_mm
    long_seg = curve.seg_len > gap_len
    unseen = long_seg.copy()
    if cfg.clamp_tangent:
        for e in (0, -1):
            if long_seg[e] and curve.seg_len[e] <= cfg.clamp_bridge_L * L:
                unseen[e] = False  # bridged
    from_side = None  # every station counted from the clamps' ends of the curve
    if not unseen.any():
        labelling = "normalised"
        target = (s + 0.5) * total
    else:
        # Count arc length from each clamp up to the first unseen part: nominal length.
        first = int(np.flatnonzero(unseen)[0])
        last = int(np.flatnonzero(unseen)[-1])
        gap_start = float(curve.cum_len[first])
        gap_end = float(curve.cum_len[last + 1])
        from_left_len = (s + 0.5) * L
        from_right_len = total - (0.5 - s) * L
        left_ok = from_left_len <= gap_start
        right_ok = (from_right_len >= gap_end) & ~left_ok
        from_side = left_ok | right_ok
        target = np.where(left_ok, from_left_len, from_right_len)
        if (~from_side).any() and from_side.any():
            # stations in the unseen part: spread monotonically between the known ones
            j = np.arange(n)
            target[~from_side] = np.interp(j[~from_side], j[from_side], target[from_side])
        labelling = {(True, False): "nominal-left", (False, True): "nominal-right",
                     (True, True): "nominal-both"}.get((bool(left_ok.any()), bool(right_ok.any())), "nominal-left")
    world, seg = curve.points_at(target)
    # Validity: measured stations, isolated failures between measured neighbours, and the
    # stations near the clamps bridged from the clamp anchors; never stations in a long gap.
    failed = (flags & _FAILED) != 0
    valid = ~failed | in_margin
    is_measured = np.zeros(n, dtype=bool)
    is_measured[idx] = True
    # single unmeasured station between two measured ones
    lone = np.zeros(n, dtype=bool)
    np.logical_and(is_measured[:-2], is_measured[2:], out=lone[1:-1])
    lone &= ~is_measured
    _set_bit(flags, ST_INTERPOLATED, lone)
    valid |= lone
    near_clamp = (s - s[0] <= cfg.clamp_margin_mm / L + 1e-12) | (s[-1] - s <= cfg.clamp_margin_mm / L + 1e-12)
    _set_bit(flags, ST_CLAMP, near_clamp)
    valid |= near_clamp
    # stations beyond the measured curve's end (clipped targets) are extrapolated
    in_gap = (target < 0.0) | (target > total)
    if long_seg.any():
        in_gap |= long_seg[seg] & ~near_clamp
    if from_side is not None:
        in_gap |= ~from_side
    if in_gap.any():
        _set_bit(flags, ST_GAP, in_gap)
        valid &= ~in_gap
    return _Stations(world, valid, flags, total, labelling)


# --------------------------------------------------------------------------------------
# Acquisition
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _AcquireGrid:
    x_mm: np.ndarray  # (C,)
    y_mm: np.ndarray  # (R,)
    map_x: np.ndarray  # (R, C) float32, half-resolution image coordinates
    map_y: np.ndarray
    inside: np.ndarray  # (R, C) bool


@functools.lru_cache(maxsize=8)
def _acquire_grid(camera: PlaneCamera, geometry: StripGeometry, columns: int, step_mm: float,
                  max_height_L: float) -> _AcquireGrid:
    span = float(geometry.right_clamp_mm[0] - geometry.left_clamp_mm[0])
    x = np.linspace(geometry.left_clamp_mm[0], geometry.left_clamp_mm[0] + span, columns)
    y_max = max_height_L * geometry.length_mm
    n_half = int(math.ceil(y_max / step_mm))
    y = np.arange(-n_half, n_half + 1) * step_mm
    grid = np.stack(np.meshgrid(x, y), axis=-1)  # (R, C, 2)
    px = camera.world_to_pixel(grid)
    h, w = camera.shape
    inside = np.isfinite(px).all(axis=-1) & (px[..., 0] >= 0) & (px[..., 0] <= w - 1) & (px[..., 1] >= 0) & (
        px[..., 1] <= h - 1)
    half = (px + 0.5) / 2.0 - 0.5
    half[~inside] = -1e4
    return _AcquireGrid(x, y, half[..., 0].astype(np.float32), half[..., 1].astype(np.float32), inside)


def _box_mean(cum: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Mean over rows [lo, hi) of a column-wise cumulative sum (R + 1, C); lo, hi (R,)."""
    return (cum[hi] - cum[lo]) / (hi - lo)[:, None]


def _best_path(cost: np.ndarray, start_ok: np.ndarray, end_ok: np.ndarray, max_step: int) -> tuple[np.ndarray, float]:
    """Row per column maximising the summed cost, |row change| <= max_step per column.

    cost: (R, C); start_ok, end_ok: (R,) rows allowed in the first / last column.
    Returns (rows (C,), total cost).
    """
    from scipy.ndimage import maximum_filter1d

    r, c = cost.shape
    value = np.empty((r, c))
    value[:, 0] = np.where(start_ok, cost[:, 0], -np.inf)
    size = 2 * max_step + 1
    for j in range(1, c):
        value[:, j] = cost[:, j] + maximum_filter1d(value[:, j - 1], size, mode="constant", cval=-np.inf)
    last = np.where(end_ok, value[:, -1], -np.inf)
    rows = np.empty(c, dtype=np.int64)
    rows[-1] = int(np.argmax(last))
    total = float(last[rows[-1]])
    for j in range(c - 2, -1, -1):
        lo = max(0, rows[j + 1] - max_step)
        hi = min(r, rows[j + 1] + max_step + 1)
        rows[j] = lo + int(np.argmax(value[lo:hi, j]))
    return rows, total


def _acquire_seed(img: np.ndarray, geometry: StripGeometry, visible: PlaneCamera, cfg: TrackingConfig,
                  s: np.ndarray) -> tuple[np.ndarray | None, int]:
    """A coarse centreline at the stations (n, 2) world mm, and the polarity; (None, 0) if no
    strip-like path runs from clamp to clamp."""
    grid = _acquire_grid(visible, geometry, cfg.acquire_columns, cfg.acquire_step_mm, cfg.acquire_max_height_L)
    h, w = img.shape
    half = cv2.resize(img, (w // 2, h // 2), interpolation=cv2.INTER_AREA).astype(np.float32)
    rect = cv2.remap(half, grid.map_x, grid.map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(
        np.float64)
    rows = rect.shape[0]
    hb = max(1, int(round(0.5 * geometry.band_width_mm / cfg.acquire_step_mm)))
    g = hb
    cum = np.concatenate([np.zeros((1, rect.shape[1])), np.cumsum(rect, axis=0)])
    cum_in = np.concatenate([np.zeros((1, rect.shape[1])), np.cumsum(grid.inside, axis=0)])
    r = np.arange(rows)
    lo_o = np.clip(r - hb - g, 0, rows)
    lo_i = np.clip(r - hb, 0, rows)
    hi_i = np.clip(r + hb + 1, 0, rows)
    hi_o = np.clip(r + hb + g + 1, 0, rows)
    valid_rows = (r - hb - g >= 0) & (r + hb + g + 1 <= rows)
    def mean(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        lo = np.minimum(lo, rows - 1)
        return _box_mean(cum, lo, np.clip(hi, lo + 1, rows))

    band = mean(lo_i, hi_i)
    flank = 0.5 * (mean(lo_o, lo_i) + mean(hi_i, hi_o))
    full = (cum_in[hi_o] - cum_in[lo_o]) == (hi_o - lo_o)[:, None]
    usable = full & valid_rows[:, None]
    resp = np.where(usable, flank - band, 0.0)
    sig = robust_sigma(resp[usable])
    if not (math.isfinite(sig) and sig > 0):
        return None, 0
    resp /= sig
    y = grid.y_mm
    tol = max(cfg.acquire_step_mm, 0.1)
    start_ok = np.abs(y - geometry.left_clamp_mm[1]) <= tol
    end_ok = np.abs(y - geometry.right_clamp_mm[1]) <= tol
    dx = float(grid.x_mm[1] - grid.x_mm[0])
    max_step = max(1, int(math.ceil(cfg.acquire_max_slope * dx / cfg.acquire_step_mm)))
    cap = 4.0 * cfg.acquire_min_snr
    choices = {"dark": (1,), "bright": (-1,), "auto": (1, -1)}[cfg.polarity]
    best = None
    for pol in choices:
        # Saturating (but strictly increasing) cost: a few very strong features cannot pull
        # the path off the strip, and the band's peak stays resolved.
        r_pol = pol * resp
        cost = np.where(r_pol > 0, cap * np.tanh(r_pol / cap), np.maximum(r_pol, -cfg.acquire_min_snr))
        path, total = _best_path(cost, start_ok, end_ok, max_step)
        if best is None or total > best[1]:
            best = (path, total, pol)
    path, _, pol = best
    # The raw response's peak near the path, column by column.
    win = np.arange(-hb, hb + 1)
    near = np.clip(path[None, :] + win[:, None], 0, rows - 1)
    path = near[np.argmax(pol * resp[near, np.arange(path.size)[None, :]], axis=0), np.arange(path.size)]
    strength = pol * resp[path, np.arange(path.size)]
    strong = strength >= cfg.acquire_min_snr
    if strong.mean() < cfg.min_valid_fraction:
        return None, 0
    pts = np.stack([grid.x_mm[strong], y[path[strong]]], axis=1)
    measured = np.ones(pts.shape[0], dtype=bool)
    # A coarse curve through the strong columns (the anchors are added by _place_stations).
    coarse = _place_stations(pts, measured, np.zeros(pts.shape[0], dtype=np.uint16), geometry,
                             np.linspace(-0.5, 0.5, pts.shape[0]), _coarse_cfg(cfg))
    if coarse is None:
        return None, 0
    # Re-place at the requested stations: resample the coarse polyline by arc length.
    knots = coarse.world_mm
    keep = np.concatenate([[True], np.any(np.diff(knots, axis=0) != 0, axis=1)])
    curve = hermite_curve(knots[keep])
    world, _ = curve.points_at((s + 0.5) * curve.length)
    return world, pol


def _coarse_cfg(cfg: TrackingConfig) -> TrackingConfig:
    """Settings for placing the acquisition seed (its columns are far apart: no gaps)."""
    return replace(cfg, max_gap_L=0.5)


# --------------------------------------------------------------------------------------
# Refinement passes and the public API
# --------------------------------------------------------------------------------------


def _refine(img: np.ndarray, world_mm: np.ndarray, geometry: StripGeometry, visible: PlaneCamera,
            cfg: TrackingConfig, s: np.ndarray, first_search_px: float, polarity_hint: int, min_passes: int = 1,
            half_w: np.ndarray | None = None, prior_px: np.ndarray | None = None):
    """Run the refinement passes from a prior centreline (n, 2) world mm.

    min_passes: passes run even when converged earlier (2 after acquisition: the seed is
    rough, and the last pass's residual must be about a measured curve). half_w: the
    band's apparent half widths at the prior (n,) px, if known. prior_px: the prior's
    pixels ``visible.world_to_pixel(world_mm)``, if known (a previous track's).

    Returns (stations, profiles of the last pass, half widths, passes run, station pixels,
    their unit tangents) or (None, profiles, half widths, passes, None, None) when too few
    stations were measured.
    """
    search = first_search_px
    stations = None
    prof = None
    noise = None
    new_px = None
    new_tang = None
    passes = 0
    centres = prior_px
    tang = None
    for p in range(cfg.refine_passes):
        passes = p + 1
        if centres is None:
            centres = visible.world_to_pixel(world_mm)
        if tang is None:
            tang = unit_tangents(centres)
        normals = tang[:, ::-1] * _NORMAL_SIGNS
        if half_w is None:
            half_w = apparent_half_width_px(visible, world_mm, geometry.band_width_mm)
        prof = _measure_profiles(img, centres, normals, half_w, search, cfg, polarity_hint, noise)
        status, resid = _mark_outliers(prof.offset, prof.status, cfg)
        prof.status = status
        prof.residual = resid
        measured = (status & _FAILED) == 0
        n_measured = np.count_nonzero(measured)
        if n_measured / measured.size < cfg.min_valid_fraction:  # the mean of the bools
            return None, prof, half_w, passes, None, None
        every = n_measured == measured.size
        # (unmeasured stations keep their centres: offset 0)
        points_px = centres + (prof.offset if every else np.where(measured, prof.offset, 0.0))[:, None] * normals
        try:
            points_mm = visible.pixel_to_world(points_px)
        except ValueError:
            return None, prof, half_w, passes, None, None
        stations = _place_stations(points_mm, measured, status, geometry, s, cfg)
        if stations is None:
            return None, prof, half_w, passes, None, None
        # Converged when the profiles were centred well enough (the edge positions do not
        # depend on where in its window the band sits) and aimed along the new normals
        # (a profile crossing the band obliquely by a small angle gives the same midpoint).
        new_px = visible.world_to_pixel(stations.world_mm)
        new_tang = unit_tangents(new_px)
        turn = np.abs(tang[:, 0] * new_tang[:, 1] - tang[:, 1] * new_tang[:, 0])  # sin of the turn
        world_mm = stations.world_mm
        polarity_hint = prof.polarity
        noise = prof.noise
        if every:
            offset_max, turn_max = float(np.abs(prof.offset).max()), float(turn.max())
        else:
            offset_max, turn_max = float(np.abs(prof.offset[measured]).max()), float(turn[measured].max())
        if passes >= min_passes and offset_max <= cfg.converge_px and turn_max <= math.sin(cfg.converge_rad):
            break
        search = min(search, cfg.edge_window_px + cfg.converge_px)
        centres, tang = new_px, new_tang  # what the next pass would compute from world_mm
    return stations, prof, half_w, passes, new_px, new_tang


def _run_flags(bad: np.ndarray, s: np.ndarray) -> list[str]:
    """'occluded' for runs of unmeasured stations touching the clamp zones, 'gap' elsewhere."""
    out = []
    if not bad.any():
        return out
    padded = np.concatenate([[False], bad, [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    for a, b in zip(edges[0::2], edges[1::2]):
        if b - a < 2:
            continue
        near_end = s[a] - s[0] <= 0.1 or s[-1] - s[b - 1] <= 0.1
        out.append("occluded" if near_end else "gap")
    return sorted(set(out))


def _lost(n: int, s: np.ndarray, mode: str, geometry: StripGeometry, visible: PlaneCamera,
          prof: _Profiles | None, passes: int) -> tuple[Track, TrackDetails]:
    # Positions of a lost track: the straight line between the clamps (never used: found is False).
    world = np.stack([np.interp(s, [-0.5, 0.5], [geometry.left_clamp_mm[0], geometry.right_clamp_mm[0]]),
                      np.zeros(n)], axis=1)
    xy = visible.world_to_pixel(world)
    tang = unit_tangents(xy)
    flags = np.full(n, ST_NO_EDGES, dtype=np.uint16) if prof is None else prof.status
    trk = Track(s=s, xy_px=xy, tangent_rad=np.arctan2(tang[:, 1], tang[:, 0]), valid=np.zeros(n, dtype=bool),
                width_px=math.nan, quality=0.0, found=False, flags=("lost",))
    nan = np.full(n, np.nan)
    det = TrackDetails(mode=mode, station_flags=flags, world_mm=world, length_mm=math.nan, labelling="normalised",
                       polarity=0 if prof is None else prof.polarity, width_px=nan, expected_width_px=nan.copy(),
                       edge_snr=nan.copy(), edge_spread_px=nan.copy(),
                       noise_dn=math.nan if prof is None else prof.noise, residual_px=math.nan, passes=passes)
    return trk, det


def track_with_details(image: np.ndarray, prev: Track | None, geometry: StripGeometry, visible: PlaneCamera,
                       cfg: TrackingConfig | PerceptionConfig | None = None) -> tuple[Track, TrackDetails]:
    """:func:`track`, also returning the :class:`TrackDetails`."""
    cfg = part(cfg, "tracking", TrackingConfig)
    img = _as_mono(image, visible.shape)
    n = cfg.n_stations
    s = _stations(geometry, n)
    mode = "acquire"
    result = None
    if prev is not None and prev.found and prev.n >= 4:
        mode = "follow"
        # The previous track's world positions and apparent half widths when it carries
        # them (a track this function made: its pixels are the camera's image of them);
        # else its pixels mapped to the world plane.
        prior_half_w = prev.half_width_px if prev.half_width_px is not None and prev.half_width_px.shape == (n,) \
            else None
        prior_px = prev.xy_px if prev.world_mm is not None else None
        try:
            prior = track_world_mm(prev, visible)
        except ValueError:
            prior = None
        if prior is not None:
            if prev.n != n or not (np.array_equal(prev.s, s) or np.allclose(prev.s, s)):
                # a track with other stations: resample it by its own labels
                prior = np.stack([np.interp(s, prev.s, prior[:, 0]), np.interp(s, prev.s, prior[:, 1])], axis=1)
                prior_px = None
            result = _refine(img, prior, geometry, visible, cfg, s, cfg.search_px, 0, half_w=prior_half_w,
                             prior_px=prior_px)
            if result[0] is None:
                mode = "reacquire"
                result = None
    if result is None:
        seed, pol = _acquire_seed(img, geometry, visible, cfg, s)
        if seed is None:
            return _lost(n, s, mode, geometry, visible, None, 0)
        result = _refine(img, seed, geometry, visible, cfg, s, cfg.acquire_search_px, pol,
                         min_passes=min(2, cfg.refine_passes))
        if result[0] is None:
            return _lost(n, s, mode, geometry, visible, result[1], result[3])
    stations, prof, half_w, passes, xy, tang = result
    valid = stations.valid
    flags_st = stations.flags
    measured = (flags_st & _FAILED) == 0
    width_meas = np.where(measured, prof.width, np.nan)
    flags: list[str] = []
    if mode == "reacquire":
        flags.append("reacquired")
    seen_bits = int(np.bitwise_or.reduce(flags_st))  # every bit some station has
    if seen_bits & ST_OUT_OF_FRAME:
        flags.append("partly-out")
    if seen_bits & _FAILED:
        other_bad = ~measured & ((flags_st & (ST_OUT_OF_FRAME | ST_CLAMP)) == 0)
        flags.extend(_run_flags(other_bad, s))
    n_blur = int(np.count_nonzero(flags_st & ST_BLURRED)) if seen_bits & ST_BLURRED else 0
    if n_blur >= max(2, int(0.05 * n)):
        flags.append("motion-blur")
    n_out = int(np.count_nonzero(flags_st & ST_OUTLIER)) if seen_bits & ST_OUTLIER else 0
    resid = prof.residual
    if n_out >= max(2, int(0.05 * n)) or (math.isfinite(resid) and resid > 0.5 * cfg.outlier_px):
        flags.append("poor-fit")
    if stations.labelling != "normalised":
        flags.append("nominal-length")
    fit_factor = 1.0 if not math.isfinite(resid) else min(1.0, 0.25 * cfg.outlier_px / max(resid, 1e-12))
    n_good = np.count_nonzero(measured | ((flags_st & ST_CLAMP) != 0)) if seen_bits & _FAILED else n
    quality = n_good / n * fit_factor  # the mean of the bools
    trk = Track(s=s, xy_px=xy, tangent_rad=np.arctan2(tang[:, 1], tang[:, 0]), valid=valid,
                width_px=median(prof.width[measured]) if measured.any() else math.nan,
                quality=quality, found=True, flags=tuple(flags), world_mm=frozen_float64(stations.world_mm),
                half_width_px=frozen_float64(half_w))
    det = TrackDetails(mode=mode, station_flags=flags_st, world_mm=stations.world_mm, length_mm=stations.length_mm,
                       labelling=stations.labelling, polarity=prof.polarity, width_px=width_meas,
                       expected_width_px=2.0 * half_w, edge_snr=prof.snr, edge_spread_px=prof.spread,
                       noise_dn=prof.noise, residual_px=resid, passes=passes)
    return trk, det


def track(image: np.ndarray, prev: Track | None, geometry: StripGeometry, visible: PlaneCamera,
          cfg: TrackingConfig | PerceptionConfig | None = None) -> Track:
    """The strip's centreline at material stations in a visible frame.

    image: (H, W) uint8 / uint16 / float32 mono frame of the visible camera (row 0 at the top).
    prev: the previous tick's track (followed), or None / a track with found False (the
        strip is acquired from scratch). A follow that fails re-acquires in the same call.
    geometry: the clamps and the strip's size (world frame in mm). visible: the visible
        camera's calibration (world mm <-> px). cfg: :class:`TrackingConfig` (or a
    :class:`PerceptionConfig`, whose ``tracking`` part is used).
    Returns a :class:`~labctl.track.Track` with ``cfg.n_stations`` stations s_j in
    [-1/2, 1/2] (material arc length from the left clamp / L - 1/2), positions in visible px,
    image tangent angles, per-station validity, the median measured band width, a quality
    in [0, 1] (fraction of measured stations x a residual factor) and flags (module
    docstring). ValueError for an image that is not a mono frame of the camera's size.
    """
    return track_with_details(image, prev, geometry, visible, cfg)[0]
