"""The list-based bool reductions of the small-chunk path (``accmocap.angles.solve._any`` / ``_all``) agree
with numpy's ``any`` / ``all`` for every shape, including 2-D arrays and both sides of the size switch."""

from __future__ import annotations

import numpy as np
import pytest

from accmocap.angles.solve import _all, _any


@pytest.mark.parametrize("shape", [(0,), (1,), (3,), (1, 2), (2, 2), (4, 4), (1, 2, 3), (5, 4), (40,)])
def test_small_reductions_equal_numpy(shape):
    rng = np.random.default_rng(0)
    cases = [np.zeros(shape, bool), np.ones(shape, bool)]
    size = int(np.prod(shape))
    for _ in range(20):
        cases.append(rng.random(shape) < 0.5)
    if size > 1:
        one = np.ones(shape, bool).reshape(-1)
        one[-1] = False                  # all but the last element: a nested list would still look "all True"
        cases.append(one.reshape(shape))
        cases.append(~one.reshape(shape))
    for b in cases:
        assert _any(b) == bool(b.any())
        assert _all(b) == bool(b.all())
