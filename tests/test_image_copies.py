"""sim.projected_image.read_only_copy: the simulated projector's read-only copies of its images."""

from __future__ import annotations

import numpy as np
import pytest

from sim.projected_image import lit_box, read_only_copy


def _random_image(rng: np.random.Generator, dtype) -> np.ndarray:
    """A (60, 80) mask: dark, full, one lit box, or scattered pixels."""
    img = np.zeros((60, 80), dtype=dtype)
    kind = int(rng.integers(4))
    on = True if dtype == np.bool_ else 255
    if kind == 1:
        img[:] = on
    elif kind == 2:
        r0, c0 = (int(v) for v in rng.integers(0, 50, 2))
        img[r0 : r0 + int(rng.integers(1, 10)), c0 : c0 + int(rng.integers(1, 30))] = on
    elif kind == 3:
        img[rng.random(img.shape) < 0.01] = on if dtype == np.bool_ else rng.integers(1, 256)
    return img


@pytest.mark.parametrize("dtype", [np.uint8, np.bool_])
def test_copies_equal_their_sources_and_keep_their_values(dtype):
    """Random sequences of masks drawn in one buffer (as the loop's canvas): every copy equals
    the source when made, is read-only, knows its lit box (the definition's, from
    np.nonzero) and keeps its values while the source is redrawn."""
    rng = np.random.default_rng(5)
    canvas = np.zeros((60, 80), dtype=dtype)
    held: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(200):
        canvas[...] = _random_image(rng, dtype)
        copy = read_only_copy(canvas)
        assert copy.dtype == canvas.dtype and not copy.flags.writeable
        assert not np.shares_memory(copy, canvas)
        np.testing.assert_array_equal(copy, canvas)
        rows, cols = np.nonzero(canvas)
        expected = (0, 0, 0, 0) if rows.size == 0 else (int(rows.min()), int(rows.max()) + 1, int(cols.min()),
                                                         int(cols.max()) + 1)
        assert lit_box(copy) == expected
        held.append((copy, canvas.copy()))
        del held[:-5]
        for c, source in held:
            np.testing.assert_array_equal(c, source)
