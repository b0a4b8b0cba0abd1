"""The measured calibration curve kbar(T) of one strip: preferred curvature against temperature.

PHYSICS.md section 1: kbar is about -5.2/L at room temperature and about 0 above ~65 C, smooth
and monotone in between. It is a per-strip measurement, so it lives in a file (YAML or CSV)
and is represented here as the measured points joined by a monotone interpolant:

- **Interpolant.** PCHIP (Fritsch-Carlson / Fritsch-Butland piecewise cubic Hermite, exactly
  :class:`scipy.interpolate.PchipInterpolator`'s coefficients). It passes through every
  measured point, is C1, and is monotone on every interval by construction for monotone
  data, so it never invents a wiggle between points (a cubic spline can). The data must be
  strictly monotone (temperatures strictly increasing, kbar strictly increasing or strictly
  decreasing); anything else is a :class:`~labctl.errors.ConfigError` naming the file, the
  field and the value.
- **Inverse.** :meth:`KbarCurve.temp` is the exact inverse of the same piecewise cubic (not a
  second interpolant through swapped points): a monotone lookup table of the cubic (a few
  dozen sub-points per interval, refined geometrically towards knots where the slope
  vanishes) brackets the root, and three safeguarded Newton steps on the cubic itself finish
  it. The result satisfies ``kbar(temp(k)) == k`` to ~1e-15/L.
- **Out of range.** The curve is known only on the calibrated range [temp_min_c, temp_max_c].
  Every evaluation clamps its argument to the range (so the value is the end value, never an
  extrapolation) and returns, next to the values, a boolean mask of the samples that were out
  of range (NaN inputs are out of range and give NaN). Callers decide what a flagged sample
  means (perception marks the station invalid; the simulator accepts the end value).

Speed (``python bench/heat.py``): evaluation and inverse take tens of microseconds for 400
stations, so perception and control can call them every tick.

File formats (both are written by :meth:`KbarCurve.save` and read by :func:`load_kbar_curve`):

YAML::

    version: 1
    kind: kbar_curve
    strip_id: LCE-2024-03-A        # which strip this is
    date: '2024-03-14'             # when it was measured (ISO date)
    temperatures_c: [22.0, 30.0, ...]   # strictly increasing, C
    kbar_per_L: [-5.2, -5.0, ...]       # preferred curvature, 1/L, strictly monotone
    residuals_kbar_per_L: [...]    # optional: fit residual per point, 1/L
    notes: free text               # optional

CSV: optional ``# key: value`` metadata lines (the same keys: version, kind, strip_id, date,
notes), then the header ``temp_c,kbar_per_L`` (optionally ``,residual_kbar_per_L``), then one
row per point.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from labctl.arrays import frozen_float64
from labctl.config import Section, load_yaml
from labctl.errors import ConfigError

__all__ = ["CurveValues", "KbarCurve", "load_kbar_curve", "FILE_KIND", "FILE_VERSION"]

FILE_KIND = "kbar_curve"
FILE_VERSION = 1

_CSV_TEMP = "temp_c"
_CSV_KBAR = "kbar_per_L"
_CSV_RESID = "residual_kbar_per_L"
_META_KEYS = ("version", "kind", "strip_id", "date", "notes")

# Inverse lookup table: sub-intervals per data interval, and how far to refine
# geometrically towards a knot whose slope is small compared with the neighbouring secant.
_SUBDIVISIONS = 32
_GEOMETRIC_LEVELS = 40
_SMALL_SLOPE_RATIO = 0.25
_NEWTON_STEPS = 3


class CurveValues(NamedTuple):
    """Values of a curve evaluation and which inputs were outside the calibrated range.

    value: float64, the shape of the input.
    out_of_range: bool, the shape of the input; True where the input was outside the
        calibrated range (the value is then the end value; NaN inputs give NaN).
    """

    value: np.ndarray
    out_of_range: np.ndarray


@dataclass(frozen=True, eq=False)
class KbarCurve:
    """kbar(T) of one strip: measured points and their monotone (PCHIP) interpolant.

    temps_c: (n,) float64, n >= 2, strictly increasing measurement temperatures, C.
    kbars_per_L: (n,) float64, strictly monotone preferred curvature at those temperatures, 1/L.
    strip_id: which strip was measured. date: ISO date of the measurement (required in files;
    None allowed in memory).
    notes: free text. residuals_kbar_per_L: optional (n,) fit residuals of the points, 1/L.
    source: the file the curve came from (named in error messages), or None.

    Immutable; evaluation methods take any array shape and return that shape.
    """

    temps_c: np.ndarray
    kbars_per_L: np.ndarray
    strip_id: str = "unnamed"
    date: str | None = None
    notes: str = ""
    residuals_kbar_per_L: np.ndarray | None = None
    source: str | None = None

    def __post_init__(self) -> None:
        temps = _check_points(self.temps_c, self.source, "temperatures_c")
        kbars = _check_points(self.kbars_per_L, self.source, "kbar_per_L")
        if temps.size != kbars.size:
            raise ConfigError(self.source, "kbar_per_L", int(kbars.size),
                              f"must have as many values as temperatures_c ({temps.size})")
        if temps.size < 2:
            raise ConfigError(self.source, "temperatures_c", temps.tolist(), "needs at least 2 points")
        step = np.diff(temps)
        bad = np.flatnonzero(~(step > 0))
        if bad.size:
            i = int(bad[0]) + 1
            raise ConfigError(self.source, f"temperatures_c[{i}]", float(temps[i]),
                              f"temperatures must be strictly increasing (previous {temps[i - 1]!r})")
        dk = np.diff(kbars)
        sign = 1.0 if dk[0] > 0 else -1.0
        bad = np.flatnonzero(~(sign * dk > 0))
        if bad.size:
            i = int(bad[0]) + 1
            way = "increasing" if sign > 0 else "decreasing"
            raise ConfigError(self.source, f"kbar_per_L[{i}]", float(kbars[i]),
                              f"kbar must be strictly monotone (the curve starts {way}; previous {kbars[i - 1]!r})")
        resid = self.residuals_kbar_per_L
        if resid is not None:
            resid = _check_points(resid, self.source, "residuals_kbar_per_L")
            if resid.size != temps.size:
                raise ConfigError(self.source, "residuals_kbar_per_L", int(resid.size),
                                  f"must have one value per point ({temps.size})")
            resid = frozen_float64(resid)
        if not isinstance(self.strip_id, str) or not self.strip_id:
            raise ConfigError(self.source, "strip_id", self.strip_id, "must be a non-empty string")
        object.__setattr__(self, "temps_c", frozen_float64(temps))
        object.__setattr__(self, "kbars_per_L", frozen_float64(kbars))
        object.__setattr__(self, "residuals_kbar_per_L", resid)
        object.__setattr__(self, "date", _check_date(self.date, self.source))
        object.__setattr__(self, "_sign", sign)
        self._build_tables()

    # -- construction of the interpolant and the inverse table -----------------------------
    def _build_tables(self) -> None:
        from scipy.interpolate import PchipInterpolator

        temps, kbars = self.temps_c, self.kbars_per_L
        pchip = PchipInterpolator(temps, kbars, extrapolate=False)
        c = np.asarray(pchip.c, dtype=np.float64)  # (4, n-1), power basis in (T - T_i), highest first
        coef = np.ascontiguousarray(c[::-1].T)  # (n-1, 4): c0 + c1 x + c2 x^2 + c3 x^3
        # Pin the interval ends to the data exactly (the cubic passes through them anyway).
        coef[:, 0] = kbars[:-1]
        slopes = coef[:, 1]  # derivative at the left knot of each interval
        end_slope = float(pchip.derivative()(temps[-1]))
        knot_slopes = np.append(slopes, end_slope)  # (n,) derivative at every knot
        object.__setattr__(self, "_coef", coef)
        object.__setattr__(self, "_knot_slopes", frozen_float64(knot_slopes))
        object.__setattr__(self, "_t_inner", np.ascontiguousarray(temps[1:-1]))
        object.__setattr__(self, "_temp_lo", float(temps[0]))
        object.__setattr__(self, "_temp_hi", float(temps[-1]))
        # (5, n-1): each piece's start T_i, then c0..c3: one gather (take along axis 1) gives
        # every sample's piece as contiguous rows
        object.__setattr__(self, "_pieces", np.ascontiguousarray(np.vstack([temps[:-1], coef.T])))

        # Inverse table: sub-points of every interval (uniform, plus a geometric refinement
        # towards a knot whose slope is small, where the cubic looks locally quadratic and a
        # uniform table would give Newton a poor start).
        sign = self._sign
        sub_t: list[np.ndarray] = []
        uniform = np.arange(_SUBDIVISIONS) / _SUBDIVISIONS
        geometric = 0.5 ** np.arange(1, _GEOMETRIC_LEVELS + 1) / _SUBDIVISIONS
        for k in range(temps.size - 1):
            h = temps[k + 1] - temps[k]
            secant = (kbars[k + 1] - kbars[k]) / h
            frac = [uniform]
            if abs(knot_slopes[k]) < _SMALL_SLOPE_RATIO * abs(secant):
                frac.append(geometric)
            if abs(knot_slopes[k + 1]) < _SMALL_SLOPE_RATIO * abs(secant):
                frac.append(1.0 - geometric)
            f = np.unique(np.concatenate(frac))
            sub = temps[k] + f * h
            sub_t.append(sub[(sub < temps[k + 1]) & ((f == 0.0) | (sub > temps[k]))])
        t_tab = np.concatenate(sub_t + [temps[-1:]])
        y_tab = self.kbar(t_tab).value
        is_knot = np.isin(t_tab, temps)
        # Keep only strictly monotone entries: a geometric sub-point may round onto the value
        # of its knot, and then the knot is kept (segments must never straddle a knot).
        keep: list[int] = [0]
        for i in range(1, t_tab.size):
            while is_knot[i] and not is_knot[keep[-1]] and sign * (y_tab[i] - y_tab[keep[-1]]) <= 0:
                keep.pop()
            if sign * (y_tab[i] - y_tab[keep[-1]]) > 0:
                keep.append(i)
        keep_arr = np.asarray(keep)
        t_tab, y_tab = t_tab[keep_arr], y_tab[keep_arr]
        # Segment j of the table spans [t_tab[j], t_tab[j+1]] inside data interval seg_k[j].
        seg_k = np.minimum(np.searchsorted(temps, t_tab[:-1], side="right") - 1, temps.size - 2)
        ys = sign * y_tab
        # The range of the cubic itself (equal to the end points' data to an ulp), so that
        # kbar(temp_max_c) is never flagged by the inverse.
        ends = (float(y_tab[0]), float(y_tab[-1]))
        object.__setattr__(self, "_kbar_lo_hi", (min(ends), max(ends)))
        t_ends = (self.temp_min_c, self.temp_max_c) if sign > 0 else (self.temp_max_c, self.temp_min_c)
        object.__setattr__(self, "_temp_at_lo_hi", t_ends)
        # Per table segment j: its start t0, width, the secant's dT/dkbar for the first guess,
        # and the cubic of its data interval re-centred on t0 (Taylor shift), so that Newton
        # works in x = T - t0 in [0, width].
        t0 = t_tab[:-1]
        x = t0 - temps[seg_k]
        c0, c1, c2, c3 = (coef[seg_k, i] for i in range(4))
        d0 = y_tab[:-1]  # == the cubic at t0 (it was evaluated there)
        d1 = c1 + x * (2.0 * c2 + x * 3.0 * c3)
        d2 = c2 + x * 3.0 * c3
        width = np.diff(t_tab)
        inv = (t0, width, d0, width / np.diff(y_tab), d1, d2, c3, 2.0 * d2, 3.0 * c3)
        object.__setattr__(self, "_inv_y_inner", np.ascontiguousarray(ys[1:-1]))
        object.__setattr__(self, "_inv", np.ascontiguousarray(np.vstack(inv)))  # (9, segments)

    # -- the calibrated range ------------------------------------------------------------
    @property
    def n_points(self) -> int:
        return int(self.temps_c.size)

    @property
    def temp_min_c(self) -> float:
        return float(self.temps_c[0])

    @property
    def temp_max_c(self) -> float:
        return float(self.temps_c[-1])

    @property
    def temp_range_c(self) -> tuple[float, float]:
        """(lowest, highest) calibrated temperature, C."""
        return (self.temp_min_c, self.temp_max_c)

    @property
    def kbar_range_per_L(self) -> tuple[float, float]:
        """(smallest, largest) kbar on the calibrated range, 1/L (sorted, whatever the direction)."""
        return self._kbar_lo_hi

    @property
    def kbar_at_min_temp_per_L(self) -> float:
        return float(self.kbars_per_L[0])

    @property
    def kbar_at_max_temp_per_L(self) -> float:
        return float(self.kbars_per_L[-1])

    @property
    def increasing(self) -> bool:
        """True when kbar rises with temperature (the LCE's case: -5.2/L cold -> ~0 hot)."""
        return self._sign > 0

    # -- evaluation ----------------------------------------------------------------------
    def _segments(self, temp_c: np.ndarray | float):
        """(T float64, T clipped to the calibrated range, the rows (5, ...) of its cubic
        piece: start T_i and c0..c3 (:attr:`_pieces`), T - T_i), each of ``temp_c``'s shape."""
        t = np.asarray(temp_c, dtype=np.float64)
        tc = np.minimum(np.maximum(t, self._temp_lo), self._temp_hi)  # (np.clip: NaN stays NaN)
        rows = self._pieces.take(np.searchsorted(self._t_inner, tc, side="right"), axis=1)
        return t, tc, rows, tc - rows[0]

    def kbar(self, temp_c: np.ndarray | float) -> CurveValues:
        """kbar at temperatures ``temp_c`` (any shape, C): (kbar_per_L, out_of_range).

        Outside the calibrated range the value is the end value and ``out_of_range`` is True.
        """
        t, tc, (_, c0, c1, c2, c3), x = self._segments(temp_c)
        value = c3 * x
        value += c2
        value *= x
        value += c1
        value *= x
        value += c0
        return CurveValues(value, t != tc)  # clipped, or NaN

    def dkbar_dtemp(self, temp_c: np.ndarray | float) -> CurveValues:
        """d kbar / dT at ``temp_c`` (any shape): (1/L per K, out_of_range).

        Outside the calibrated range the derivative of the clamped curve, 0, is returned (and
        flagged). At an interior knot the (continuous) derivative of the interpolant.
        """
        t, tc, (_, _, c1, c2, c3), x = self._segments(temp_c)
        value = c1 + x * (2.0 * c2 + x * (3.0 * c3))
        out = t != tc  # clipped, or NaN
        value = np.where(out & (tc == tc), 0.0, value)  # flat outside the range; NaN stays NaN
        return CurveValues(value, out)

    def temp(self, kbar_per_L: np.ndarray | float) -> CurveValues:
        """The temperature at which the curve takes the value ``kbar_per_L`` (any shape, 1/L).

        Returns (temp_c, out_of_range). The exact inverse of :meth:`kbar` (the same piecewise
        cubic). A kbar outside the curve's range gives the temperature of the nearer end and
        is flagged.
        """
        y = np.asarray(kbar_per_L, dtype=np.float64)
        lo, hi = self._kbar_lo_hi
        yc = np.minimum(np.maximum(y, lo), hi)  # (np.clip: NaN stays NaN)
        j = np.searchsorted(self._inv_y_inner, yc if self._sign > 0 else -yc, side="right")
        # Per segment: start t0, width, d0 (the cubic at t0), secant dT/dkbar, and the cubic's
        # Taylor coefficients at t0 (with 2 d2 and 3 d3 for its slope).
        t0, width, d0, dt_dk, d1, d2, d3, d2x2, d3x3 = self._inv.take(j, axis=1)  # one gather
        target = yc - d0  # the cubic's rise from t0 that we need
        x = target * dt_dk
        for _ in range(_NEWTON_STEPS):
            resid = x * (d1 + x * (d2 + x * d3)) - target
            slope = d1 + x * (d2x2 + x * d3x3)
            # slope is 0 only exactly on a flat knot, where the current x is already the root.
            step = np.divide(resid, slope, out=np.zeros_like(resid), where=slope != 0.0)
            x = np.minimum(np.maximum(x - step, 0.0), width)  # (np.clip, without its overhead)
        t = t0 + x
        # The ends of the kbar range are the ends of the temperature range exactly (a flat end
        # of the cubic would otherwise leave any T within an ulp of kbar there).
        t = np.where(yc == lo, self._temp_at_lo_hi[0], np.where(yc == hi, self._temp_at_lo_hi[1], t))
        out = y != yc  # clipped, or NaN
        return CurveValues(t, out)

    # -- files ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The YAML mapping (plain Python types; floats round-trip exactly).

        ValueError if the curve has no date (files must say when the curve was measured).
        """
        if self.date is None:
            raise ValueError(f"kbar curve {self.strip_id!r}: a date is required to write a curve file")
        d: dict[str, Any] = {
            "version": FILE_VERSION,
            "kind": FILE_KIND,
            "strip_id": self.strip_id,
            "date": self.date,
            "temperatures_c": [float(v) for v in self.temps_c],
            "kbar_per_L": [float(v) for v in self.kbars_per_L],
        }
        if self.residuals_kbar_per_L is not None:
            d["residuals_kbar_per_L"] = [float(v) for v in self.residuals_kbar_per_L]
        if self.notes:
            d["notes"] = self.notes
        return d

    def to_yaml(self) -> str:
        import yaml

        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=None, width=100)

    def to_csv(self) -> str:
        """The CSV text (ValueError without a date, as :meth:`to_dict`)."""
        if self.date is None:
            raise ValueError(f"kbar curve {self.strip_id!r}: a date is required to write a curve file")
        buf = io.StringIO()
        buf.write(f"# version: {FILE_VERSION}\n# kind: {FILE_KIND}\n# strip_id: {self.strip_id}\n")
        buf.write(f"# date: {self.date}\n")
        if self.notes:
            buf.write(f"# notes: {' '.join(self.notes.split())}\n")
        cols = [_CSV_TEMP, _CSV_KBAR] + ([_CSV_RESID] if self.residuals_kbar_per_L is not None else [])
        buf.write(",".join(cols) + "\n")
        for i in range(self.n_points):
            row = [repr(float(self.temps_c[i])), repr(float(self.kbars_per_L[i]))]
            if self.residuals_kbar_per_L is not None:
                row.append(repr(float(self.residuals_kbar_per_L[i])))
            buf.write(",".join(row) + "\n")
        return buf.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write the curve to ``path``: CSV if it ends in .csv, YAML otherwise."""
        path = Path(path)
        text = self.to_csv() if path.suffix.lower() == ".csv" else self.to_yaml()
        path.write_text(text)
        return path

    @classmethod
    def from_section(cls, sec: Section) -> "KbarCurve":
        """A curve from a validated mapping (a curve file, or a curve embedded in a scene)."""
        version = sec.integer("version")
        if version != FILE_VERSION:
            raise sec.error("version", version, f"unsupported version (this labctl reads version {FILE_VERSION})")
        sec.choice("kind", (FILE_KIND,))
        strip_id = _strip_id(sec.raw("strip_id"), sec.file, sec.field("strip_id"))
        raw_date = sec.raw("date")
        if raw_date is None:
            raise sec.error("date", None, "must be an ISO date (YYYY-MM-DD)")
        date = _check_date(raw_date, sec.file, sec.field("date"))
        temps = sec.array("temperatures_c", min_length=2)
        kbars = sec.array("kbar_per_L", min_length=2)
        resid = sec.array("residuals_kbar_per_L") if sec.has("residuals_kbar_per_L") else None
        notes = sec.raw("notes", "")
        if notes is None:
            notes = ""
        if not isinstance(notes, str):
            raise sec.error("notes", notes, "must be text")
        sec.reject_unknown()
        prefix = f"{sec.path}." if sec.path else ""
        try:
            return cls(temps, kbars, strip_id, date, notes, resid, sec.file)
        except ConfigError as exc:
            if prefix:
                raise ConfigError(exc.file, prefix + exc.field, exc.value, exc.problem) from None
            raise


def load_kbar_curve(path: str | Path) -> KbarCurve:
    """Read a curve file: CSV if the name ends in .csv, YAML otherwise. ConfigError if invalid."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _load_csv(path)
    return KbarCurve.from_section(load_yaml(path, what="kbar curve"))


# -- helpers ---------------------------------------------------------------------------------
def _check_points(values: Any, file: str | None, field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64) if not isinstance(values, np.ndarray) else values.astype(np.float64)
    if arr.ndim != 1:
        raise ConfigError(file, field, list(np.shape(arr)), "must be a flat list of numbers")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        raise ConfigError(file, f"{field}[{i}]", float(arr[i]), "must be a finite number")
    return arr


def _check_date(value: Any, file: str | None, field: str = "date") -> str | None:
    if value is None:
        return None
    if isinstance(value, _dt.datetime):
        return value.date().isoformat()
    if isinstance(value, _dt.date):
        return value.isoformat()
    if isinstance(value, str):
        try:
            return _dt.date.fromisoformat(value.strip()).isoformat()
        except ValueError:
            pass
    raise ConfigError(file, field, value, "must be an ISO date (YYYY-MM-DD)")


def _strip_id(value: Any, file: str | None, field: str) -> str:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = str(value)
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(file, field, value, "must be a non-empty string")
    return value.strip()


def _load_csv(path: Path) -> KbarCurve:
    from labctl.config import read_config_text

    src = str(path)
    text = read_config_text(path, "kbar curve")  # UTF-8 and bounded, or a one-line ConfigError
    meta: dict[str, str] = {}
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            body = stripped[1:].strip()
            if not body:
                continue
            key, sep, value = body.partition(":")
            key = key.strip()
            if not sep or key not in _META_KEYS:
                raise ConfigError(src, f"line {lineno}", stripped,
                                  f"a comment line must be '# key: value' with key one of {', '.join(_META_KEYS)}")
            if key in meta:
                raise ConfigError(src, key, value.strip(), f"given twice (line {lineno})")
            meta[key] = value.strip()
            continue
        rows.append((lineno, next(csv.reader([line]))))
    if not rows:
        raise ConfigError(src, "header", None, f"missing: expected '{_CSV_TEMP},{_CSV_KBAR}'")
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    if header not in ([_CSV_TEMP, _CSV_KBAR], [_CSV_TEMP, _CSV_KBAR, _CSV_RESID]):
        raise ConfigError(src, f"header (line {header_line})", ",".join(header),
                          f"must be '{_CSV_TEMP},{_CSV_KBAR}' or '{_CSV_TEMP},{_CSV_KBAR},{_CSV_RESID}'")
    ncol = len(header)
    data = np.empty((len(rows) - 1, ncol))
    for r, (lineno, cells) in enumerate(rows[1:]):
        if len(cells) != ncol:
            raise ConfigError(src, f"line {lineno}", ",".join(cells), f"expected {ncol} comma-separated values")
        for c, cell in enumerate(cells):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise ConfigError(src, f"{header[c]} (line {lineno})", cell.strip(), "must be a finite number")
            data[r, c] = v
    if "version" not in meta:
        raise ConfigError(src, "version", None, "required field is missing (a '# version: 1' line)")
    try:
        version = int(meta["version"])
    except ValueError:
        raise ConfigError(src, "version", meta["version"], "must be a whole number") from None
    if version != FILE_VERSION:
        raise ConfigError(src, "version", version, f"unsupported version (this labctl reads version {FILE_VERSION})")
    if meta.get("kind") != FILE_KIND:
        raise ConfigError(src, "kind", meta.get("kind"), f"must be {FILE_KIND}")
    if "strip_id" not in meta:
        raise ConfigError(src, "strip_id", None, "required field is missing (a '# strip_id: ...' line)")
    strip_id = _strip_id(meta["strip_id"], src, "strip_id")
    if "date" not in meta:
        raise ConfigError(src, "date", None, "required field is missing (a '# date: YYYY-MM-DD' line)")
    date = _check_date(meta["date"], src)
    # Point errors name CSV columns and lines, not the YAML field names.
    try:
        return KbarCurve(data[:, 0], data[:, 1], strip_id, date, meta.get("notes", ""),
                         data[:, 2] if ncol == 3 else None, src)
    except ConfigError as exc:
        raise _csv_field(exc, rows[1:], header) from None


def _csv_field(exc: ConfigError, rows: list[tuple[int, list[str]]], header: list[str]) -> ConfigError:
    names = {"temperatures_c": _CSV_TEMP, "kbar_per_L": _CSV_KBAR, "residuals_kbar_per_L": _CSV_RESID}
    field = exc.field
    base, _, rest = field.partition("[")
    if base in names and rest.endswith("]") and rest[:-1].isdigit():
        i = int(rest[:-1])
        if 0 <= i < len(rows):
            field = f"{names[base]} (line {rows[i][0]})"
    elif base in names:
        field = names[base]
    return ConfigError(exc.file, field, exc.value, exc.problem)
