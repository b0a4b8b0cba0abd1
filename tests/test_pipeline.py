"""The pure pipeline's own bookkeeping (labctl.pipeline): the target temperature it derives
from kbar* through the calibration curve (its projector image is MaskCanvas's, tested in
test_mask.py, and the loop's and replay's tests)."""

import numpy as np

from labctl.cli._experiment import build_pipeline
from labctl.config import Section
from labctl.protocol import parse_protocol
from sim.devices import ideal_calibration
from sim.scene import default_scene


def pipeline():
    proto = parse_protocol(Section({"protocol": "test", "profiles": [{"name": "rect", "width": 0.7}],
                                    "program": [{"hold": 1.0}]}, "test.yaml"))
    scene = default_scene()
    return build_pipeline(proto, ideal_calibration(scene), scene.geometry, (1920, 1080), ambient_c=scene.heat.ambient_c)


def test_target_temperature_is_the_curve_inverse_at_every_station():
    pipe = pipeline()
    curve = pipe.calibration.kbar_curve
    s = pipe.stations
    lo, hi = pipe.kbar_cold, pipe.kbar_hot
    top_hat = np.where(np.abs(s) < 0.35, hi, lo)
    top_hat[[30, 170]] = 0.5 * (lo + hi)  # edge cells: cell means
    affine = lo + (hi - lo) * (s + 0.5)  # every value distinct
    with_nan = top_hat.copy()
    with_nan[[3, 90]] = np.nan
    beyond = np.where(np.abs(s) < 0.2, hi + 1.0, lo - 1.0)  # outside the curve's range: its ends
    for target in (top_hat, affine, top_hat, with_nan, beyond, top_hat.copy()):
        got = pipe._target_temperature(target)
        want = curve.temp(target).value
        assert np.array_equal(got, want, equal_nan=True)
        assert not got.flags.writeable
