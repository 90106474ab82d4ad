"""The optional compiler (accmocap._jit): a compiled function computes what its Python source does,
and jit_disabled() turns the compiled path off for a block."""

import numpy as np

from accmocap import _jit


@_jit.njit
def _sum_sq(x):
    s = 0.0
    for i in range(x.shape[0]):
        s += x[i] * x[i]
    return s


def test_njit_computes_the_python_source():
    x = np.random.default_rng(0).normal(size=1000)
    # the reference is numpy's own dot product; the sum order differs, hence 1e-12 relative
    assert abs(_sum_sq(x) - float(x @ x)) <= 1e-12 * float(x @ x)
    assert _jit.HAVE_NUMBA == hasattr(_sum_sq, "py_func")


def test_jit_disabled_is_scoped():
    before = _jit.jit_enabled()
    with _jit.jit_disabled():
        assert _jit.jit_enabled() is False
    assert _jit.jit_enabled() is before
