"""The kbar(T) calibration curve: interpolant, exact inverse, range policy, files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import PchipInterpolator

from labctl.errors import ConfigError
from labctl.kbar_curve import KbarCurve, load_kbar_curve
from sim.material import default_kbar_curve, default_kbar_formula

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "calibration"


def _random_curve(seed: int, increasing: bool, n: int = 12) -> KbarCurve:
    rng = np.random.default_rng(seed)
    temps = 15.0 + np.cumsum(rng.uniform(0.3, 9.0, n))
    steps = rng.uniform(0.01, 1.5, n - 1) * rng.choice([1.0, 1e-3], n - 1, p=[0.8, 0.2])
    kbars = -5.0 + np.concatenate([[0.0], np.cumsum(steps)])
    return KbarCurve(temps, kbars if increasing else -kbars, strip_id=f"random-{seed}")


# A curve whose PCHIP end slopes are exactly 0 (the one-sided end formula changes sign):
# the cubic is locally quadratic there, the hard case for the inverse.
FLAT_ENDS = KbarCurve([20.0, 30.0, 35.0, 40.0, 50.0], [-5.0, -4.99, -4.0, -1.0, 0.0], strip_id="flat-ends")

CURVES = [default_kbar_curve(), FLAT_ENDS, KbarCurve([20.0, 60.0], [-5.2, 0.0])] + [
    _random_curve(seed, inc) for seed in range(4) for inc in (True, False)
]


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: c.strip_id)
def test_interpolant_is_scipy_pchip_through_the_points_and_monotone(curve: KbarCurve):
    t = np.linspace(curve.temp_min_c, curve.temp_max_c, 20001)
    k = curve.kbar(t).value
    ref = PchipInterpolator(curve.temps_c, curve.kbars_per_L)(t)
    assert np.max(np.abs(k - ref)) <= 1e-13 * 6
    np.testing.assert_array_equal(curve.kbar(curve.temps_c[:-1]).value, curve.kbars_per_L[:-1])
    assert abs(curve.kbar(curve.temp_max_c).value - curve.kbars_per_L[-1]) <= 1e-14 * 6
    step = np.diff(k) * (1.0 if curve.increasing else -1.0)
    assert np.all(step >= 0.0)
    assert np.count_nonzero(step == 0.0) <= 2  # only where a flat end is sampled twice


def test_default_curve_matches_physics_md_shape():
    c = default_kbar_curve()
    assert c.increasing
    assert c.kbar(22.0).value == pytest.approx(-5.2, abs=1e-12)
    assert c.kbar(30.0).value < -5.0  # still ~ the room value at 30 C
    assert -0.15 < c.kbar(65.0).value < 0.0  # ~0 above ~65 C
    t = np.linspace(10.0, 100.0, 9001)
    assert np.max(np.abs(c.kbar(t).value - default_kbar_formula(t))) < 2e-4


@pytest.mark.parametrize("curve", CURVES, ids=lambda c: c.strip_id)
def test_inverse_round_trips(curve: KbarCurve):
    lo, hi = curve.kbar_range_per_L
    span = hi - lo
    # Dense in kbar, plus points crowding onto both ends (where a flat end makes T(kbar) steep).
    ends = np.logspace(-15, -1, 60) * span
    k = np.concatenate([np.linspace(lo, hi, 100001), lo + ends, hi - ends])
    t, out = curve.temp(k)
    assert not out.any()
    assert np.all((t >= curve.temp_min_c) & (t <= curve.temp_max_c))
    assert np.max(np.abs(curve.kbar(t).value - k)) <= 1e-12
    # T -> kbar -> T is exact up to the conditioning of the curve: |dT| <= eps |kbar| / |slope|.
    temps = np.linspace(curve.temp_min_c, curve.temp_max_c, 50001)
    back = curve.temp(curve.kbar(temps).value).value
    slope = np.abs(curve.dkbar_dtemp(temps).value)
    allowed = 1e-12 + 8 * np.finfo(float).eps * (abs(lo) + abs(hi)) / np.maximum(slope, 1e-300)
    assert np.all(np.abs(back - temps) <= allowed)
    steep = slope > 1e-2 * span / (curve.temp_max_c - curve.temp_min_c)
    assert np.max(np.abs(back - temps)[steep]) <= 1e-12 * max(1.0, curve.temp_max_c)


def test_inverse_of_the_knots_is_exact():
    c = _random_curve(7, True)
    t, out = c.temp(c.kbars_per_L)
    assert not out.any()
    np.testing.assert_allclose(t, c.temps_c, rtol=0, atol=1e-11)


def test_out_of_range_is_clamped_and_flagged_never_extrapolated():
    c = default_kbar_curve()
    t = np.array([[-40.0, 9.999], [10.0, 55.0], [100.0, 150.0]])
    k, out = c.kbar(t)
    np.testing.assert_array_equal(out, [[True, True], [False, False], [False, True]])
    assert k[0, 0] == k[0, 1] == c.kbar_at_min_temp_per_L
    assert k[2, 1] == k[2, 0]
    assert k.shape == t.shape
    d, dout = c.dkbar_dtemp(t)
    np.testing.assert_array_equal(dout, out)
    assert d[0, 0] == 0.0 and d[2, 1] == 0.0 and d[1, 1] > 0.0
    lo, hi = c.kbar_range_per_L
    temps, tout = c.temp(np.array([lo - 1.0, lo, 0.5 * (lo + hi), hi, hi + 0.1]))
    np.testing.assert_array_equal(tout, [True, False, False, False, True])
    assert temps[0] == c.temp_min_c and temps[-1] == c.temp_max_c
    # NaN is out of range and stays NaN.
    v, o = c.kbar(np.array([np.nan, 30.0]))
    assert np.isnan(v[0]) and o[0] and not o[1]
    v, o = c.temp(np.array([np.nan]))
    assert np.isnan(v[0]) and o[0]


def test_decreasing_curve_inverse_and_range():
    c = KbarCurve([20.0, 40.0, 60.0], [3.0, 1.0, 0.5])
    assert not c.increasing
    assert c.kbar_range_per_L == (0.5, 3.0)
    t, out = c.temp([3.5, 0.1])
    np.testing.assert_array_equal(out, [True, True])
    np.testing.assert_array_equal(t, [20.0, 60.0])


def test_derivative_matches_finite_differences():
    c = _random_curve(3, False)
    t = np.linspace(c.temp_min_c + 1e-3, c.temp_max_c - 1e-3, 4001)
    h = 1e-6
    fd = (c.kbar(t + h).value - c.kbar(t - h).value) / (2 * h)
    np.testing.assert_allclose(c.dkbar_dtemp(t).value, fd, rtol=0, atol=1e-6)


# -- files ---------------------------------------------------------------------------------
def test_example_files_are_the_default_curve():
    ref = default_kbar_curve()
    for name in ("kbar_T_default.yaml", "kbar_T_default.csv"):
        c = load_kbar_curve(EXAMPLES / name)
        np.testing.assert_array_equal(c.temps_c, ref.temps_c)
        np.testing.assert_array_equal(c.kbars_per_L, ref.kbars_per_L)
        assert c.strip_id == ref.strip_id and c.date == ref.date and c.notes == ref.notes


@pytest.mark.parametrize("suffix", [".yaml", ".csv"])
def test_save_load_round_trip_is_exact(tmp_path, suffix):
    c = _random_curve(11, True)
    c = KbarCurve(c.temps_c, c.kbars_per_L, "strip-7", "2024-03-14", "two\nlines",
                  np.linspace(-1e-3, 1e-3, c.n_points))
    back = load_kbar_curve(c.save(tmp_path / f"curve{suffix}"))
    np.testing.assert_array_equal(back.temps_c, c.temps_c)
    np.testing.assert_array_equal(back.kbars_per_L, c.kbars_per_L)
    np.testing.assert_array_equal(back.residuals_kbar_per_L, c.residuals_kbar_per_L)
    assert (back.strip_id, back.date) == ("strip-7", "2024-03-14")
    assert back.notes == ("two\nlines" if suffix == ".yaml" else "two lines")
    assert back.source == str(tmp_path / f"curve{suffix}")


def test_saving_needs_a_date():
    with pytest.raises(ValueError, match="date"):
        KbarCurve([20.0, 60.0], [-5.2, 0.0]).to_yaml()


GOOD_YAML = """version: 1
kind: kbar_curve
strip_id: A7
date: 2024-03-14
temperatures_c: [20, 30, 40, 50, 60]
kbar_per_L: [-5.2, -5.0, -3.0, -0.5, -0.1]
"""


def _yaml_error(tmp_path, text: str) -> ConfigError:
    path = tmp_path / "curve.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_kbar_curve(path)
    assert info.value.file == str(path)
    return info.value


def test_good_yaml_loads(tmp_path):
    path = tmp_path / "curve.yaml"
    path.write_text(GOOD_YAML)
    c = load_kbar_curve(path)
    assert c.strip_id == "A7" and c.date == "2024-03-14" and c.n_points == 5


@pytest.mark.parametrize("old, new, field, value", [
    ("[20, 30, 40, 50, 60]", "[20, 30, 30, 50, 60]", "temperatures_c[2]", 30.0),
    ("[20, 30, 40, 50, 60]", "[20, 30, 25, 50, 60]", "temperatures_c[2]", 25.0),
    ("[-5.2, -5.0, -3.0, -0.5, -0.1]", "[-5.2, -5.0, -3.0, -3.5, -0.1]", "kbar_per_L[3]", -3.5),
    ("[-5.2, -5.0, -3.0, -0.5, -0.1]", "[-5.2, -5.0, -5.0, -0.5, -0.1]", "kbar_per_L[2]", -5.0),
    ("[-5.2, -5.0, -3.0, -0.5, -0.1]", "[-5.2, -5.0, .nan, -0.5, -0.1]", "kbar_per_L[2]", None),
    ("[-5.2, -5.0, -3.0, -0.5, -0.1]", "[-5.2, -5.0, -3.0, -0.5]", "kbar_per_L", 4),
    ("[20, 30, 40, 50, 60]", "[20]", "temperatures_c", [20]),
    ("[20, 30, 40, 50, 60]", "[20, 30, warm, 50, 60]", "temperatures_c[2]", "warm"),
    ("version: 1", "version: 2", "version", 2),
    ("kind: kbar_curve", "kind: kbar", "kind", "kbar"),
    ("date: 2024-03-14", "date: yesterday", "date", "yesterday"),
    ("date: 2024-03-14\n", "", "date", None),
    ("strip_id: A7\n", "", "strip_id", None),
    ("kbar_per_L:", "kbar_per_l:", "kbar_per_L", None),
])
def test_bad_yaml_names_file_field_value(tmp_path, old, new, field, value):
    assert old in GOOD_YAML
    err = _yaml_error(tmp_path, GOOD_YAML.replace(old, new))
    if field == "kbar_per_L" and value is None:  # misspelt key: missing field (asked first), the misspelling named
        assert err.field == "kbar_per_L" and "the file has 'kbar_per_l': a misspelling?" in str(err)
        return
    assert err.field == field
    if value is not None:
        assert err.value == value
    assert field in str(err) and "curve.yaml" in str(err)


def test_unknown_yaml_field_is_an_error(tmp_path):
    err = _yaml_error(tmp_path, GOOD_YAML + "temperature_unit: F\n")
    assert err.field == "temperature_unit" and err.value == "F"


GOOD_CSV = """# version: 1
# kind: kbar_curve
# strip_id: A7
# date: 2024-03-14
temp_c,kbar_per_L
20,-5.2
30,-5.0
40,-3.0
50,-0.5
"""


def _csv_error(tmp_path, text: str) -> ConfigError:
    path = tmp_path / "curve.csv"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_kbar_curve(path)
    assert info.value.file == str(path)
    return info.value


def test_good_csv_loads(tmp_path):
    path = tmp_path / "curve.csv"
    path.write_text(GOOD_CSV)
    c = load_kbar_curve(path)
    np.testing.assert_array_equal(c.temps_c, [20, 30, 40, 50])


@pytest.mark.parametrize("old, new, field, value", [
    ("40,-3.0", "40,-5.5", "kbar_per_L (line 8)", -5.5),
    ("40,-3.0", "25,-3.0", "temp_c (line 8)", 25.0),
    ("40,-3.0", "40,hot", "kbar_per_L (line 8)", "hot"),
    ("40,-3.0", "40,-3.0,1", "line 8", "40,-3.0,1"),
    ("temp_c,kbar_per_L", "T,kbar", "header (line 5)", "T,kbar"),
    ("# version: 1\n", "", "version", None),
    ("# version: 1", "# version: 3", "version", 3),
    ("# kind: kbar_curve", "# kind: other", "kind", "other"),
    ("# date: 2024-03-14", "# date: 14/03/2024", "date", "14/03/2024"),
    ("# strip_id: A7", "# strip: A7", "line 3", "# strip: A7"),
])
def test_bad_csv_names_file_field_value(tmp_path, old, new, field, value):
    assert old in GOOD_CSV
    err = _csv_error(tmp_path, GOOD_CSV.replace(old, new))
    assert err.field == field
    if value is not None:
        assert err.value == value


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="cannot read"):
        load_kbar_curve(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_kbar_curve(tmp_path / "nope.csv")
