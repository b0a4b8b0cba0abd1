"""Stimulation profiles p(s): the shape of the preferred-curvature change along the strip.

A profile is a function of the material arc length s in [-1/2, 1/2]. The target preferred
curvature is ``kbar(s) = base + alpha * p(s)``, with p normalised to peak-to-peak 1 so that
alpha is the peak-to-peak amplitude of kbar in 1/L (PHYSICS.md section 3).

Two representations cover every profile users run:

- :class:`PiecewiseLinearProfile`: piecewise-linear with possible jumps at the knots. Binary
  (top-hat, Heaviside-sum) profiles are the special case of constant pieces, and sampled
  profiles (arrays, files) are their linear interpolant. Models integrate these exactly piece
  by piece and split their meshes at :attr:`jumps`, never smoothing a step.
- :class:`FunctionProfile`: a smooth analytic function (e.g. a buckling-mode curvature),
  with optional interior breakpoints.

Both are immutable and evaluate on arrays: ``p(s)`` takes any array of s and returns float64
of the same shape.

Profiles are the protocols' language: the named ones (PHYSICS.md section 5, :data:`NAMES`,
:func:`get_profile`), the one a protocol entry names (:func:`resolve`), their names as every
command prints them (:func:`profile_label`), and their means over the stations' cells
(:func:`cell_averages`). The arch theory (``sim``) takes them from here. The ``mode<i>``
profiles are the buckling modes' curvatures (:mod:`labctl.modes`, imported when such a profile
is asked for: that module builds its profiles with this one's types).
"""

from __future__ import annotations

import csv
import io
import logging
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np

from labctl.errors import ConfigError

log = logging.getLogger(__name__)

#: the part of the strip at either end a profile file may leave without samples before
#: reading it warns (2 mm of a 40 mm strip): p is held at its end value there
END_GAP_WARN_L = 0.05
_WARNED_GAPS: set[str] = set()

S_MIN, S_MAX = -0.5, 0.5


@runtime_checkable
class Profile(Protocol):
    """Anything that evaluates p(s) on arrays and says where it is not smooth."""

    name: str

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        """p at arc lengths ``s`` (any shape, float64 in [-1/2, 1/2])."""
        ...

    @property
    def breakpoints(self) -> np.ndarray:
        """Sorted interior points of (-1/2, 1/2) where p or p' may be discontinuous, shape (m,)."""
        ...


@dataclass(frozen=True)
class PiecewiseLinearProfile:
    """p(s) linear on each piece [knots[i], knots[i+1]], possibly jumping at the knots.

    knots: (n+1,) float64, strictly increasing, knots[0] = -1/2 and knots[-1] = +1/2.
    left:  (n,) float64, value at the left end of piece i (the limit from the right).
    right: (n,) float64, value at the right end of piece i (the limit from the left).

    At an interior knot the profile takes the value of the piece on its right (right-
    continuous, like the Heaviside convention H(0) = 1); at s = +1/2 it takes ``right[-1]``.
    """

    knots: np.ndarray
    left: np.ndarray
    right: np.ndarray
    name: str = "piecewise-linear"

    def __post_init__(self) -> None:
        knots = np.asarray(self.knots, dtype=float)
        left = np.asarray(self.left, dtype=float)
        right = np.asarray(self.right, dtype=float)
        if knots.ndim != 1 or knots.size < 2:
            raise ValueError("knots must be a 1-D array of at least two points")
        if left.shape != (knots.size - 1,) or right.shape != left.shape:
            raise ValueError(f"left and right must have shape ({knots.size - 1},)")
        if not (np.all(np.isfinite(knots)) and np.all(np.isfinite(left)) and np.all(np.isfinite(right))):
            raise ValueError("profile knots and values must be finite")
        if not np.all(np.diff(knots) > 0):
            raise ValueError("profile knots must be strictly increasing")
        if abs(knots[0] - S_MIN) > 1e-12 or abs(knots[-1] - S_MAX) > 1e-12:
            raise ValueError("profile knots must run from -1/2 to +1/2")
        knots = knots.copy()
        knots[0], knots[-1] = S_MIN, S_MAX
        for name, arr in (("knots", knots), ("left", left), ("right", right)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # -- evaluation -------------------------------------------------------------------
    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        i = np.clip(np.searchsorted(self.knots, s, side="right") - 1, 0, self.left.size - 1)
        a, b = self.knots[i], self.knots[i + 1]
        u = (s - a) / (b - a)
        return self.left[i] + (self.right[i] - self.left[i]) * u

    @property
    def pieces(self) -> tuple[tuple[float, float, float, float], ...]:
        """(a, b, p(a+), p(b-)) for every piece, left to right."""
        return tuple(
            (float(a), float(b), float(pa), float(pb))
            for a, b, pa, pb in zip(self.knots[:-1], self.knots[1:], self.left, self.right)
        )

    @property
    def slopes(self) -> np.ndarray:
        """dp/ds on each piece, shape (n,)."""
        return (self.right - self.left) / np.diff(self.knots)

    @property
    def is_piecewise_constant(self) -> bool:
        return bool(np.all(self.left == self.right))

    @property
    def jumps(self) -> np.ndarray:
        """Interior knots where p itself jumps, shape (m,)."""
        interior = self.knots[1:-1]
        return interior[self.right[:-1] != self.left[1:]]

    @property
    def jump_sizes(self) -> np.ndarray:
        """p(knot+) - p(knot-) at each of :attr:`jumps`, shape (m,)."""
        mask = self.right[:-1] != self.left[1:]
        return (self.left[1:] - self.right[:-1])[mask]

    @property
    def breakpoints(self) -> np.ndarray:
        """Interior knots where p or its slope changes, shape (m,)."""
        interior = self.knots[1:-1]
        slopes = self.slopes
        kink = (self.right[:-1] != self.left[1:]) | (slopes[:-1] != slopes[1:])
        return interior[kink]

    # -- summaries --------------------------------------------------------------------
    @property
    def ptp(self) -> float:
        """Peak-to-peak amplitude max p - min p (exact: extrema sit at piece ends)."""
        values = np.concatenate([self.left, self.right])
        return float(values.max() - values.min())

    def mean(self) -> float:
        """<p> = integral of p over [-1/2, 1/2] (the strip has unit length)."""
        return float(np.sum(0.5 * (self.left + self.right) * np.diff(self.knots)))

    def scaled(self, factor: float, offset: float = 0.0, name: str | None = None) -> "PiecewiseLinearProfile":
        """factor * p + offset."""
        return PiecewiseLinearProfile(
            self.knots, factor * self.left + offset, factor * self.right + offset, name or self.name
        )

    def normalised(self) -> "PiecewiseLinearProfile":
        """p / ptp(p): peak-to-peak 1. A constant profile (ptp 0) is returned unchanged."""
        ptp = self.ptp
        return self if ptp == 0.0 else self.scaled(1.0 / ptp, name=self.name)

    def mirrored(self) -> "PiecewiseLinearProfile":
        """p(-s): the same pattern reflected about the centre of the strip."""
        return PiecewiseLinearProfile(-self.knots[::-1], self.right[::-1], self.left[::-1], self.name + "-mirrored")


@dataclass(frozen=True)
class FunctionProfile:
    """A smooth analytic profile p(s) = func(s).

    func: vectorised callable taking float64 s of any shape.
    breakpoints: interior points where p or p' is discontinuous (empty for smooth p).
    ptp_hint: exact peak-to-peak amplitude if known; otherwise :attr:`ptp` estimates it by
        dense sampling refined by bounded minimisation (accurate to ~1e-12 relative).
    """

    func: Callable[[np.ndarray], np.ndarray]
    name: str = "function"
    breakpoints: np.ndarray = field(default_factory=lambda: np.empty(0))
    ptp_hint: float | None = None

    def __post_init__(self) -> None:
        bp = np.sort(np.asarray(self.breakpoints, dtype=float).ravel())
        bp.setflags(write=False)
        object.__setattr__(self, "breakpoints", bp)

    def __call__(self, s: np.ndarray | float) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return np.asarray(self.func(s), dtype=float) * np.ones_like(s)

    @property
    def ptp(self) -> float:
        if self.ptp_hint is not None:
            return float(self.ptp_hint)
        return _sampled_extremum(self, +1) - _sampled_extremum(self, -1)

    def scaled(self, factor: float, offset: float = 0.0, name: str | None = None) -> "FunctionProfile":
        func = self.func
        hint = None if self.ptp_hint is None else abs(factor) * self.ptp_hint
        return FunctionProfile(lambda s: factor * func(s) + offset, name or self.name, self.breakpoints, hint)

    def normalised(self) -> "FunctionProfile":
        ptp = self.ptp
        return self if ptp == 0.0 else self.scaled(1.0 / ptp, name=self.name)

    def mirrored(self) -> "FunctionProfile":
        func = self.func
        return FunctionProfile(lambda s: func(-s), self.name + "-mirrored", -self.breakpoints[::-1], self.ptp_hint)


def _sampled_extremum(profile: FunctionProfile, sign: int) -> float:
    """max (sign=+1) or min (sign=-1) of a smooth profile on [-1/2, 1/2]."""
    from scipy.optimize import minimize_scalar

    edges = np.concatenate([[S_MIN], profile.breakpoints, [S_MAX]])
    best = -math.inf
    for a, b in zip(edges[:-1], edges[1:]):
        s = np.linspace(a, b, 2049)
        v = sign * profile(s)
        j = int(np.argmax(v))
        best = max(best, float(v[j]), float(v[0]), float(v[-1]))
        lo, hi = s[max(j - 1, 0)], s[min(j + 1, s.size - 1)]
        if hi > lo:
            res = minimize_scalar(lambda x: -sign * float(profile(x)), bounds=(lo, hi), method="bounded",
                                  options={"xatol": 1e-13})
            best = max(best, -float(res.fun))
    return sign * best


# -- constructors ---------------------------------------------------------------------


def from_steps(edges: Sequence[float], values: Sequence[float], name: str = "binary") -> PiecewiseLinearProfile:
    """Piecewise-constant profile: ``values[i]`` on [edges[i], edges[i+1]).

    edges: (n+1,) increasing, from -1/2 to +1/2. values: (n,). Adjacent equal values are merged.
    Not normalised.
    """
    edges = np.asarray(edges, dtype=float)
    values = np.asarray(values, dtype=float)
    keep = np.concatenate([[True], values[1:] != values[:-1]])
    knots = np.concatenate([edges[:-1][keep], [edges[-1]]])
    return PiecewiseLinearProfile(knots, values[keep], values[keep], name)


def from_heavisides(terms: Sequence[tuple[float, float]], name: str = "binary") -> PiecewiseLinearProfile:
    """sum of weight * H(s - s0) over ``terms`` = [(s0, weight), ...], on [-1/2, 1/2].

    Steps at or left of -1/2 act as constants; steps at or right of +1/2 are dropped.
    Not normalised.
    """
    inside = sorted((float(s0), float(w)) for s0, w in terms if S_MIN < s0 < S_MAX)
    base = sum(float(w) for s0, w in terms if s0 <= S_MIN)
    edges = [S_MIN] + [s0 for s0, _ in inside] + [S_MAX]
    values = np.cumsum([base] + [w for _, w in inside])
    # Steps at the same point merge; drop zero-length pieces.
    edges_arr = np.asarray(edges)
    keep = np.diff(edges_arr) > 0
    edges_arr = np.concatenate([edges_arr[:-1][keep], [S_MAX]])
    return from_steps(edges_arr, np.asarray(values)[keep], name)


def top_hat(width: float, offset: float = 0.0) -> PiecewiseLinearProfile:
    """p = 1 on |s - offset| < width/2 (clipped to the strip), else 0. Peak-to-peak 1.

    width in (0, 1]; offset in [-1/2, 1/2]. A top-hat covering the whole strip is the
    constant 1 (peak-to-peak 0: it bends nothing on clamped ends).
    """
    if not (0.0 < width <= 1.0) or not math.isfinite(width):
        raise ValueError(f"top-hat width must be in (0, 1], got {width!r}")
    if not (S_MIN <= offset <= S_MAX) or not math.isfinite(offset):
        raise ValueError(f"top-hat offset must be in [-1/2, 1/2], got {offset!r}")
    a, b = offset - width / 2, offset + width / 2
    if a <= S_MIN and b >= S_MAX:
        return from_steps([S_MIN, S_MAX], [1.0], name=rect_name(width, offset))
    return from_heavisides([(a, 1.0), (b, -1.0)], name=rect_name(width, offset))


def rect_name(width: float, offset: float = 0.0) -> str:
    """The name of the top-hat of ``width`` centred at ``offset``, as protocols spell it:
    ``rect(width=0.7,offset=0)``."""
    return f"rect(width={width:g},offset={offset:g})"


def max_energy() -> PiecewiseLinearProfile:
    """The "energy-maximising" pattern p = H(s + 0.158) - H(s - 0.293) (PHYSICS.md section 5)."""
    return from_heavisides([(-0.158, 1.0), (0.293, -1.0)], name="max-energy")


def min_threshold() -> PiecewiseLinearProfile:
    """The "threshold-minimising" pattern p = H(s + 0.311) - H(s - 0.091) + H(s - 0.446)."""
    return from_heavisides([(-0.311, 1.0), (0.091, -1.0), (0.446, 1.0)], name="min-threshold")


def symmetric_snap() -> PiecewiseLinearProfile:
    """The "symmetric snap" pattern p = H(|s| - 0.2) - H(|s| - 0.4): 1 on 0.2 < |s| < 0.4."""
    return from_steps([-0.5, -0.4, -0.2, 0.2, 0.4, 0.5], [0, 1, 0, 1, 0], name="symmetric")


def from_samples(s: Sequence[float], p: Sequence[float], name: str = "sampled",
                 source: str | None = None) -> PiecewiseLinearProfile:
    """The linear interpolant of samples (s_k, p_k), extended as constants to the strip's ends.

    s: (n,) strictly increasing arc lengths within [-1/2, 1/2]; p: (n,) finite values; n >= 2.
    Normalised to peak-to-peak 1 (unless constant). Errors name ``source`` (a file) and the field.
    """
    try:
        s_arr = np.asarray(s, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ConfigError(source, "s", s, "arc lengths must be numbers") from None
    try:
        p_arr = np.asarray(p, dtype=float).ravel()
    except (TypeError, ValueError):
        raise ConfigError(source, "p", p, "profile values must be numbers") from None
    if s_arr.size < 2:
        raise ConfigError(source, "s", s_arr.tolist(), "need at least two samples")
    if p_arr.shape != s_arr.shape:
        raise ConfigError(source, "p", f"{p_arr.size} values", f"need one value per arc length ({s_arr.size})")
    for fname, arr in (("s", s_arr), ("p", p_arr)):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise ConfigError(source, f"{fname}[{bad[0]}]", arr[bad[0]], "must be finite (no NaN or inf)")
    steps = np.diff(s_arr)
    if np.any(steps <= 0):
        k = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ConfigError(source, f"s[{k}]", s_arr[k], "arc lengths must be strictly increasing")
    if s_arr[0] < S_MIN - 1e-9 or s_arr[-1] > S_MAX + 1e-9:
        k = 0 if s_arr[0] < S_MIN - 1e-9 else s_arr.size - 1
        raise ConfigError(source, f"s[{k}]", s_arr[k], "arc lengths must lie in [-0.5, 0.5]")
    s_arr = np.clip(s_arr, S_MIN, S_MAX)
    knots, left, right = [S_MIN], [], []
    if s_arr[0] > S_MIN:
        knots.append(s_arr[0]); left.append(p_arr[0]); right.append(p_arr[0])
    for k in range(s_arr.size - 1):
        knots.append(s_arr[k + 1]); left.append(p_arr[k]); right.append(p_arr[k + 1])
    if s_arr[-1] < S_MAX:
        knots.append(S_MAX); left.append(p_arr[-1]); right.append(p_arr[-1])
    return PiecewiseLinearProfile(np.array(knots), np.array(left), np.array(right), name).normalised()


def from_file(path: str | Path) -> PiecewiseLinearProfile:
    """Read samples of p(s) from YAML (``{s: [...], p: [...]}``) or CSV (columns s, p).

    CSV: two numeric columns, optional header row, ``#`` comments. Errors name the file,
    the field (or line) and the value.
    """
    from labctl.config import read_config_text

    path = Path(path)
    src = str(path)
    text = read_config_text(path, "profile file")  # UTF-8 and bounded, or a one-line ConfigError
    if not text.strip():
        raise ConfigError(src, "file", "", "profile file is empty")
    if path.suffix.lower() in (".yaml", ".yml", ".json"):
        import yaml

        from labctl.config import parse_yaml_text

        try:
            data = parse_yaml_text(text)
        except yaml.YAMLError as exc:
            raise ConfigError(src, "file", path.name, f"not valid YAML: {exc}") from None
        if not isinstance(data, dict) or "s" not in data or "p" not in data:
            raise ConfigError(src, "file", type(data).__name__, "expected a mapping with keys 's' and 'p'")
        return _warn_on_end_gaps(from_samples(data["s"], data["p"], name=path.stem, source=src), data["s"], src)
    s_vals: list[float] = []
    p_vals: list[float] = []
    rows = csv.reader(io.StringIO(text))
    for lineno, row in enumerate(rows, start=1):
        cells = [c.strip() for c in row if c.strip()]
        if not cells or cells[0].startswith("#"):
            continue
        if len(cells) < 2:
            raise ConfigError(src, f"line {lineno}", ",".join(row), "expected two columns: s, p")
        try:
            s_val, p_val = float(cells[0]), float(cells[1])
        except ValueError:
            if not s_vals and not p_vals:  # a header row
                continue
            raise ConfigError(src, f"line {lineno}", ",".join(row), "non-numeric value") from None
        s_vals.append(s_val)
        p_vals.append(p_val)
    if not s_vals:
        raise ConfigError(src, "file", "", "no numeric samples found")
    return _warn_on_end_gaps(from_samples(s_vals, p_vals, name=path.stem, source=src), s_vals, src)


def _warn_on_end_gaps(profile: PiecewiseLinearProfile, s: Sequence[float], src: str) -> PiecewiseLinearProfile:
    """``profile``, with a warning when the samples ``s`` (already checked) leave more than
    END_GAP_WARN_L of the strip at an end, where the profile holds its end value."""
    lo, hi = float(min(s)), float(max(s))
    if (lo - S_MIN > END_GAP_WARN_L or S_MAX - hi > END_GAP_WARN_L) and src not in _WARNED_GAPS:
        _WARNED_GAPS.add(src)  # once per file: a sweep reads its protocol's profile file at every point
        log.warning("%s: the samples cover s in [%.3f, %.3f] of the strip's [-0.5, 0.5]; p is held at its end "
                    "values over the rest", src, lo, hi)
    return profile


# -- the named profiles (PHYSICS.md section 5) ----------------------------------------

FIXED = {
    "max-energy": max_energy,
    "min-threshold": min_threshold,
    "symmetric": symmetric_snap,
}
#: the names users type, in the order ``labctl theory --help`` lists them
NAMES = ("mode0", "mode1", "binary-mode0", "binary-mode1", "rect", "max-energy", "min-threshold", "symmetric", "file")
#: highest mode index accepted in ``mode<i>`` names
MAX_MODE_INDEX = 999

_MODE = re.compile(r"^(binary-)?mode(\d+)$")


class ProfileParameterError(ValueError):
    """A named profile's parameter out of range. key: the parameter ("width", "offset");
    value: what was given. The message names both."""

    def __init__(self, key: str, value: Any, message: str):
        super().__init__(message)
        self.key = key
        self.value = value


#: slack on |offset| + width/2 <= 1/2 for decimal inputs (0.15 + 0.7/2 is 0.5 + 1 ulp)
_STRIP_END_TOL = 1e-12


def _check_rect_within_strip(width: float, offset: float) -> None:
    """ProfileParameterError (on ``offset``) unless the top hat of ``width`` centred at
    ``offset`` lies within the strip, s in [-1/2, 1/2]: |offset| + width/2 <= 1/2. (The part
    past the end would be cut off silently: rect(width=0.7, offset=0.5) is the top hat on
    [0.15, 0.5], the same profile as rect(width=0.35, offset=0.325).)"""
    reach = abs(offset) + 0.5 * width
    if reach > S_MAX + _STRIP_END_TOL:
        a, b = offset - 0.5 * width, offset + 0.5 * width
        side = "+1/2" if offset > 0 else "-1/2"
        room = max(S_MAX - 0.5 * width, 0.0)
        raise ProfileParameterError(
            "offset", offset,
            f"rect offset {offset:g} with width {width:g} puts the top hat on s in [{a:g}, {b:g}], past the "
            f"strip's end at s = {side}: the profile must lie within s in [-1/2, 1/2] "
            f"(|offset| + width/2 <= 1/2; at width {width:g}, |offset| <= {room:g})")


def get_profile(name: str, *, bc: str = "clamped", width: float | None = None, offset: float | None = None,
                path: str | Path | None = None) -> Profile:
    """The profile called ``name``, normalised to peak-to-peak 1:

    - ``mode<i>`` (``mode0``, ``mode1``, ...): the curvature pattern of buckling mode i of the
      boundary condition, with the sign that opposes the +theta_i state (for mode 0 the
      pattern that pushes the up arch down; on clamped ends ``mode0`` is exactly
      p = cos(2 pi s)/2 as in PHYSICS.md; in :mod:`labctl.modes` terms -kappa_i / ptp(kappa_i));
    - ``binary-mode<i>``: 1 where ``mode<i>`` > 0, else 0, with the exact zero crossings (on
      clamped ends ``binary-mode0`` is the centred top-hat of width 1/2);
    - ``rect``: top-hat of ``width`` in (0, 1] centred at ``offset`` in [-1/2, 1/2], lying
      within the strip (|offset| + width/2 <= 1/2);
    - ``max-energy``, ``min-threshold``, ``symmetric``: the patterns of PHYSICS.md section 5;
    - ``file``: samples of p(s) from a YAML or CSV file (:func:`from_file`).

    bc: "clamped", "pinned" or "mixed", for the mode profiles only. width/offset: ``rect``
    only (offset defaults to 0). path: ``file`` only. Profile files raise ConfigError (file,
    field, value); everything else ValueError naming the parameter
    (:class:`ProfileParameterError`, with ``key``, for width and offset).
    """
    key = str(name).strip().lower()
    if key != "rect" and (width is not None or offset is not None):
        raise ValueError(f"width and offset apply to profile 'rect' only, not {name!r}")
    if key != "file" and path is not None:
        raise ValueError(f"a profile file goes with profile 'file', not {name!r}")
    if key == "rect":
        if width is None:
            raise ValueError("profile 'rect' needs a width")
        w = float(width)
        l = 0.0 if offset is None else float(offset)
        if not (math.isfinite(w) and 0.0 < w <= 1.0):
            raise ProfileParameterError("width", width, f"width must be in (0, 1], got {width!r}")
        if not (math.isfinite(l) and -0.5 <= l <= 0.5):
            raise ProfileParameterError("offset", offset, f"offset must be in [-0.5, 0.5], got {offset!r}")
        _check_rect_within_strip(w, l)
        return top_hat(w, l)
    if key in FIXED:
        return FIXED[key]()
    if key == "file":
        if path is None:
            raise ValueError("profile 'file' needs a path")
        return from_file(path)
    match = _MODE.match(key)
    if match:
        i = int(match.group(2))
        if i > MAX_MODE_INDEX:
            raise ValueError(f"mode index must be <= {MAX_MODE_INDEX}, got {i}")
        from labctl.modes import binary_curvature_profile, curvature_profile

        if match.group(1):
            return binary_curvature_profile(bc, i, sign=-1, name=f"binary-mode{i}")
        return curvature_profile(bc, i, sign=-1, name=f"mode{i}")
    raise ValueError(f"unknown profile {name!r}; expected one of {', '.join(NAMES)} (or mode<i>, binary-mode<i>)")


# -- a protocol's profiles -----------------------------------------------------------------


def profile_label(name: str, params: Mapping[str, float] | None = None, file: str | Path | None = None,
                  mirrored: bool = False, inverted: bool = False) -> str:
    """The name of the profile a protocol entry names, as :func:`resolve` names it and every
    command prints it: ``rect(width=0.7,offset=0)``, ``mode0``, the file's stem, with
    ``-mirrored`` and ``-inverted`` appended in that order."""
    params = params or {}
    if name == "rect":
        core = rect_name(float(params["width"]), float(params.get("offset", 0.0)))
    elif name == "file":
        core = Path(file).stem
    else:
        core = name
    return core + ("-mirrored" if mirrored else "") + ("-inverted" if inverted else "")


def resolve(spec, bc: str, source: str | None = None) -> Profile:
    """The profile a protocol entry (:class:`labctl.protocol.ProfileSpec`) names, normalised,
    with ``mirrored`` (p(-s)) and ``inverted`` (1 - p) applied; its name is ``spec.label``.
    An unusable entry raises ConfigError naming ``source`` and the entry's field."""
    try:
        prof = get_profile(spec.name, bc=bc, width=spec.params.get("width"),
                           offset=spec.params.get("offset") if spec.name == "rect" else None,
                           path=spec.file)
    except ProfileParameterError as exc:
        raise ConfigError(source, f"{spec.field or 'profiles'}.{exc.key}", exc.value, str(exc)) from None
    except ValueError as exc:
        raise ConfigError(source, spec.field or "profiles", spec.name, str(exc)) from None
    if spec.mirrored:
        prof = prof.mirrored()
    if spec.inverted:
        prof = prof.scaled(-1.0, 1.0, name=f"{prof.name}-inverted")
    return prof


def cell_averages(profile: Profile, stations: np.ndarray) -> np.ndarray:
    """The mean of p over each station's cell (midpoints to its neighbours; the end cells stop at
    the clamps), shape (n,). Point values would put a jump that falls on a station on one side
    of it, an asymmetry of a whole station that seeds the asymmetric mode of a symmetric
    stimulus; cell means are exact and mirror-symmetric. Piecewise-linear profiles are
    integrated exactly, smooth ones with 16-point Gauss-Legendre per cell."""
    s = np.asarray(stations, dtype=float)
    edges = np.concatenate([[S_MIN], 0.5 * (s[1:] + s[:-1]), [S_MAX]])
    if isinstance(profile, PiecewiseLinearProfile):
        knots = profile.knots
        # antiderivative at the knots, then at the edges (linear pieces integrate exactly)
        area = 0.5 * (profile.left + profile.right) * np.diff(knots)
        cum = np.concatenate([[0.0], np.cumsum(area)])
        i = np.clip(np.searchsorted(knots, edges, side="right") - 1, 0, knots.size - 2)
        u = edges - knots[i]
        slope = profile.slopes[i]
        big_f = cum[i] + profile.left[i] * u + 0.5 * slope * u * u
        return np.diff(big_f) / np.diff(edges)
    x, w = np.polynomial.legendre.leggauss(16)
    a, b = edges[:-1, None], edges[1:, None]
    pts = 0.5 * (a + b) + 0.5 * (b - a) * x[None, :]
    return (profile(pts) @ w) * 0.5
