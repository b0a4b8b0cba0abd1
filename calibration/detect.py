"""Sub-pixel dot detection and robust matching of detected dots to a marked grid.

Detection (:func:`detect_blobs`)
--------------------------------
The input is a float image in which the dots are positive on a background near zero: a
normalised difference of projector frames (:func:`normalised_difference`), a temperature
rise, or an inverted card image (:func:`card_darkness`). Pixels above ``threshold`` are
grouped with ``cv2.connectedComponentsWithStats`` (8-connected); each component of plausible
area that does not touch the image border is then measured on the image itself, not on the
binary mask:

1. a disc window of radius sqrt(area / pi) + ``pad_px`` around the component's centroid,
   its edge tapered over one pixel (pixel-area coverage, so the window is symmetric about a
   sub-pixel centre);
2. the local background is the median of an annulus just outside the window;
3. the centroid is the first moment of (image - background) over the window, and the window
   is re-centred on it and the moment recomputed (three passes), so the result does not
   depend on the threshold or on the mask's pixel staircase. The blur and noise tails are included
   without clipping (clipping negative noise would bias the centroid towards the window's
   centre).

Second moments give each blob's size and elongation (a half-occluded dot is elongated and
shifted; the fits reject it as an outlier, :mod:`calibration.fit`).

Matching (:func:`match_marked_grid`)
------------------------------------
The three largest blobs (by integrated signal) must form the marker "L" of a
:class:`calibration.patterns.MarkedGrid` (sides 2 and 1 pitches, checked against each
other within ``l_tolerance``): their distances identify each marker, which fixes an affine
map from grid indices to the image. Matching then grows outwards from the markers: grid
points within a radius (in grid units) are predicted through the current map, each takes the
nearest detection within ``match_fraction`` of the local pitch if that detection's nearest
grid point is the same one (mutual nearest neighbours), and the map is refitted (affine
below 8 matches, a homography after), the radius growing by ``grow_step`` each round. So
perspective and lens distortion, invisible over a few pitches, never mislead a prediction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from calibration.fit import apply_matrix
from calibration.patterns import MarkedGrid

__all__ = [
    "Blobs",
    "detect_blobs",
    "normalised_difference",
    "card_darkness",
    "GridMatch",
    "match_marked_grid",
    "MatchError",
]


class MatchError(ValueError):
    """The markers were not found, or too few dots could be matched to the grid."""


@dataclass(frozen=True)
class Blobs:
    """Detected blobs.

    xy_px: (n, 2) float64 sub-pixel centroids (u, v). area_px: (n,) thresholded area, px.
    mass: (n,) integrated background-subtracted signal (image units x px). sigma_px: (n,)
    RMS radius sqrt((l1 + l2) / 2) of the second moments, px. elongation: (n,)
    sqrt(l1 / l2) >= 1 of the second moments' eigenvalues. peak: (n,) largest image value
    above the background.
    """

    xy_px: np.ndarray
    area_px: np.ndarray
    mass: np.ndarray
    sigma_px: np.ndarray
    elongation: np.ndarray
    peak: np.ndarray

    @property
    def n(self) -> int:
        return int(self.xy_px.shape[0])

    def subset(self, keep: np.ndarray) -> "Blobs":
        k = np.asarray(keep)
        return Blobs(self.xy_px[k], self.area_px[k], self.mass[k], self.sigma_px[k], self.elongation[k], self.peak[k])


def normalised_difference(lit: np.ndarray, dark: np.ndarray, flat: np.ndarray, min_contrast: float) -> np.ndarray:
    """(lit - dark) / (flat - dark) as float32, 0 where flat - dark < min_contrast.

    lit, dark, flat: (H, W) mean images (any real dtype) with the pattern, with the projector
    dark, and with it fully on. The ratio removes the surface's reflectance, the
    illumination and vignetting: a projected dot reads ~1 inside, ~0 outside.
    """
    lit = np.asarray(lit, dtype=np.float32)
    dark = np.asarray(dark, dtype=np.float32)
    contrast = np.asarray(flat, dtype=np.float32) - dark
    if lit.shape != dark.shape or contrast.shape != dark.shape:
        raise ValueError(f"normalised_difference: shapes differ: {lit.shape}, {dark.shape}, {contrast.shape}")
    ok = contrast >= float(min_contrast)
    out = np.zeros(lit.shape, dtype=np.float32)
    np.divide(lit - dark, contrast, out=out, where=ok)
    return out


def card_darkness(image: np.ndarray, white_px: int = 31) -> np.ndarray:
    """A card image (dark dots on white) as float32 darkness: 1 - image / local white level.

    The local white level is a grey-scale closing (max then min over ``white_px``, larger
    than a dot) of the image, so dots read ~(1 - dot reflectance / white) and the white
    card ~0, whatever the illumination's gradient.
    """
    import cv2

    img = np.asarray(image, dtype=np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (white_px, white_px))
    white = cv2.morphologyEx(img, cv2.MORPH_CLOSE, k)
    white = cv2.blur(white, (white_px, white_px))
    out = np.zeros_like(img)
    np.divide(white - img, white, out=out, where=white > 0)
    return out


def _moments(img: np.ndarray, cu: float, cv: float, radius: float, pad: float):
    """(u, v, mass, sigma, elongation, peak) of one blob: disc window of ``radius`` around (cu,
    cv), background from the annulus [radius + 1, radius + 1 + pad]."""
    h, w = img.shape
    r_out = radius + 1.0 + pad
    u0 = int(math.floor(cu - r_out))
    u1 = int(math.ceil(cu + r_out))
    v0 = int(math.floor(cv - r_out))
    v1 = int(math.ceil(cv + r_out))
    if u0 < 0 or v0 < 0 or u1 >= w or v1 >= h:
        return None
    patch = img[v0 : v1 + 1, u0 : u1 + 1].astype(np.float64)
    uu = np.arange(u0, u1 + 1, dtype=np.float64)[None, :]
    vv = np.arange(v0, v1 + 1, dtype=np.float64)[:, None]
    for _ in range(3):
        d = np.sqrt((uu - cu) ** 2 + (vv - cv) ** 2)
        # the window's edge tapers linearly over one pixel (its pixel-area coverage): a hard
        # disc of whole pixels is not symmetric about a sub-pixel centre and truncates the
        # tails unevenly (a 0.01 px bias for a sigma-2 blob in a 3-sigma window)
        taper = np.clip(radius + 0.5 - d, 0.0, 1.0)
        ring = (d > radius + 1.0) & (d <= r_out)
        if not ring.any() or not (taper > 0).any():
            return None
        bg = float(np.median(patch[ring]))
        wgt = taper * (patch - bg)
        mass = float(wgt.sum())
        if not mass > 0:
            return None
        cu = float((wgt * uu).sum() / mass)
        cv = float((wgt * vv).sum() / mass)
    du = uu - cu
    dv = vv - cv
    suu = float((wgt * du * du).sum() / mass)
    svv = float((wgt * dv * dv).sum() / mass)
    suv = float((wgt * du * dv).sum() / mass)
    tr = suu + svv
    disc = math.sqrt(max(0.25 * (suu - svv) ** 2 + suv * suv, 0.0))
    l1 = 0.5 * tr + disc
    l2 = max(0.5 * tr - disc, 1e-12)
    return cu, cv, mass, math.sqrt(max(0.5 * tr, 0.0)), math.sqrt(max(l1, 0.0) / l2), float(wgt.max())


def detect_blobs(image: np.ndarray, threshold: float, *, min_area_px: float = 4.0, max_area_px: float = math.inf,
                 pad_px: float = 3.0, border_px: int = 2) -> Blobs:
    """Bright blobs in a float image (module docstring).

    image: (H, W) real array, blobs positive on a background near 0. threshold: level
    above which pixels belong to a blob. min_area_px, max_area_px: component areas kept.
    pad_px: how far beyond the component's equivalent radius the centroid window reaches
    (the blur's tails). border_px: components closer than this to the image border are
    dropped (cut-off dots).
    """
    import cv2

    img = np.asarray(image, dtype=np.float32)
    if img.ndim != 2:
        raise ValueError(f"detect_blobs: expected a (H, W) image, got shape {img.shape}")
    mask = (img > float(threshold)).astype(np.uint8)
    n, _, stats, cents = cv2.connectedComponentsWithStats(mask, connectivity=8)
    h, w = img.shape
    rows = []
    for k in range(1, n):
        x, y, bw, bh, area = (int(v) for v in stats[k])
        if area < min_area_px or area > max_area_px:
            continue
        if x < border_px or y < border_px or x + bw > w - border_px or y + bh > h - border_px:
            continue
        radius = math.sqrt(area / math.pi) + pad_px
        m = _moments(img, float(cents[k, 0]), float(cents[k, 1]), radius, pad_px)
        if m is None:
            continue
        rows.append((m[0], m[1], float(area), m[2], m[3], m[4], m[5]))
    if not rows:
        e = np.zeros(0)
        return Blobs(np.zeros((0, 2)), e, e.copy(), e.copy(), e.copy(), e.copy())
    a = np.asarray(rows, dtype=np.float64)
    return Blobs(a[:, :2].copy(), a[:, 2].copy(), a[:, 3].copy(), a[:, 4].copy(), a[:, 5].copy(), a[:, 6].copy())


# -- matching ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class GridMatch:
    """Dots matched to a grid.

    grid_index: (m,) index into the grid's dots (MarkedGrid.positions() order). blob_index:
    (m,) index into the blobs. xy_px: (m, 2) the matched blobs' centroids.
    positions: (m, 2) the matched dots' grid positions (the grid's unit).
    """

    grid_index: np.ndarray
    blob_index: np.ndarray
    xy_px: np.ndarray
    positions: np.ndarray

    @property
    def n(self) -> int:
        return int(self.grid_index.size)


def _find_markers(xy: np.ndarray, score: np.ndarray, grid: MarkedGrid, tol: float) -> np.ndarray:
    """Blob indices (3,) of the markers in the order of grid.marker_indices(): corner, far
    (+2 along i), near (+1 along j)."""
    if xy.shape[0] < 3:
        raise MatchError(f"need at least 3 blobs to find the markers, got {xy.shape[0]}")
    order = np.argsort(-score)
    top = order[:3]
    # The markers must stand out: the third largest clearly above the fourth.
    if xy.shape[0] > 3 and not score[order[2]] > 1.3 * score[order[3]]:
        raise MatchError(f"the marker dots do not stand out (3rd/4th largest signal "
                         f"{score[order[2]]:.3g} / {score[order[3]]:.3g}); are they hidden or out of view?")
    p = xy[top]
    d = np.array([np.linalg.norm(p[1] - p[2]), np.linalg.norm(p[0] - p[2]), np.linalg.norm(p[0] - p[1])])
    # The side opposite the corner is the longest (the hypotenuse).
    corner = int(np.argmax(d))
    others = [k for k in range(3) if k != corner]
    da = np.linalg.norm(p[others[0]] - p[corner])
    db = np.linalg.norm(p[others[1]] - p[corner])
    far, near = (others[0], others[1]) if da > db else (others[1], others[0])
    # Check the L's shape against the grid's.
    want_far = 2.0 * abs(grid.pitch[0])
    want_near = abs(grid.pitch[1])
    ratio = max(da, db) / max(min(da, db), 1e-12)
    want = max(want_far, want_near) / min(want_far, want_near)
    hyp = d[corner] / math.hypot(max(da, db), min(da, db))
    if abs(ratio / want - 1.0) > tol or abs(hyp - 1.0) > tol:
        raise MatchError(f"the three largest dots do not form the marker L (side ratio {ratio:.3f}, expected "
                         f"{want:.3f}; right-angle check {hyp:.3f})")
    if want_far < want_near:  # then the "far" marker (+2 along i) is the nearer one in the image
        far, near = near, far
    return top[[corner, far, near]]


def _fit_map(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """(3, 3) least-squares map src -> dst: affine below 8 points, homography from 8 on."""
    n = src.shape[0]
    if n >= 8:
        import cv2

        h, _ = cv2.findHomography(src.astype(np.float64), dst.astype(np.float64), 0)
        if h is not None:
            return h
    a = np.c_[src, np.ones(n)]
    sol, *_ = np.linalg.lstsq(a, dst, rcond=None)
    return np.vstack([sol.T, [0.0, 0.0, 1.0]])


def match_marked_grid(blobs: Blobs, grid: MarkedGrid, *, marker_score: str = "mass", match_fraction: float = 0.3,
                      grow_step: float = 2.0, l_tolerance: float = 0.15, min_matches: int = 8) -> GridMatch:
    """Match detected blobs to the dots of a marked grid (module docstring).

    marker_score: "mass" or "area", the blob property that singles out the three markers.
    match_fraction: a detection must lie within this fraction of the local pitch (in the
    image) of its predicted position. grow_step: radius increment per round, grid units.
    l_tolerance: relative tolerance of the marker L's shape. min_matches: fewer is an error.
    MatchError when the markers cannot be found or too few dots match.
    """
    from scipy.spatial import cKDTree

    if blobs.n < 3:
        raise MatchError(f"only {blobs.n} dots were detected")
    score = blobs.mass if marker_score == "mass" else blobs.area_px
    markers = _find_markers(blobs.xy_px, score, grid, l_tolerance)
    ij_all = grid.indices().astype(np.float64)
    m_ij = grid.marker_indices().astype(np.float64)
    cols = grid.columns
    marker_k = (m_ij[:, 1] * cols + m_ij[:, 0]).astype(np.int64)
    matched = dict(zip(marker_k.tolist(), markers.tolist()))  # grid index -> blob index
    tree = cKDTree(blobs.xy_px)
    centre = m_ij.mean(axis=0)
    dist_ij = np.max(np.abs(ij_all - centre), axis=1)
    radius = grow_step
    max_radius = float(dist_ij.max()) + grow_step
    rounds_left = int(math.ceil(max_radius / grow_step)) + 6  # growth, then a few settling rounds
    while rounds_left > 0:
        rounds_left -= 1
        g = np.fromiter(matched.keys(), dtype=np.int64)
        b = np.fromiter(matched.values(), dtype=np.int64)
        m = _fit_map(ij_all[g], blobs.xy_px[b])
        cand = np.flatnonzero(dist_ij <= radius)
        ij = ij_all[cand]
        pred = apply_matrix(m, ij)
        # local pitch in the image: the map's Jacobian along i and j at each candidate
        step_i, step_j = (np.linalg.norm(apply_matrix(m, ij + d) - apply_matrix(m, ij - d), axis=1)
                          for d in ([0.5, 0.0], [0.0, 0.5]))
        tol = match_fraction * np.minimum(step_i, step_j)
        ok = np.isfinite(pred).all(axis=1)
        dist, nearest = tree.query(np.where(ok[:, None], pred, 0.0))
        new: dict[int, int] = {}
        for k, gk in enumerate(cand):
            if not ok[k] or dist[k] > tol[k]:
                continue
            new[int(gk)] = int(nearest[k])
        # mutual nearest: a blob claimed by two grid points goes to the closer
        by_blob: dict[int, tuple[float, int]] = {}
        for gk, bk in new.items():
            d = float(np.linalg.norm(blobs.xy_px[bk] - pred[np.searchsorted(cand, gk)]))
            if bk not in by_blob or d < by_blob[bk][0]:
                by_blob[bk] = (d, gk)
        updated = {gk: bk for bk, (_, gk) in by_blob.items()}
        for gk, bk in zip(marker_k.tolist(), markers.tolist()):
            updated[gk] = bk
        done = radius >= max_radius
        if updated == matched and done:
            break
        matched = updated
        radius = min(radius + grow_step, max_radius)  # at the full radius: settle the final map
    if len(matched) < min_matches:
        raise MatchError(f"only {len(matched)} dots matched the grid (need {min_matches})")
    g = np.fromiter(matched.keys(), dtype=np.int64)
    b = np.fromiter(matched.values(), dtype=np.int64)
    order = np.argsort(g)
    g, b = g[order], b[order]
    return GridMatch(g, b, blobs.xy_px[b], grid.positions()[g])
