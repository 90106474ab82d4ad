"""Compiled kernels, optional: numba where it is installed, the plain numpy path where it is not.

Why optional.  The core stays numpy, scipy, click, matplotlib and tqdm: numba ships wheels for the
common platforms but follows each new CPython by some months, and a library whose accelerometer
path must always work cannot make its install depend on that.  ``pip install "accmocap[fast]"``
adds numba; every compiled kernel has a numpy twin that is the reference, and the suite checks the
two agree (to 1e-12 on random inputs, unless a test states another tolerance and why).

Use::

    from .._jit import njit, jit_enabled

    @njit
    def _kernel(...):          # plain Python/numpy loops; compiled on first call, cached on disk
        ...

    if jit_enabled():
        _kernel(...)
    else:
        ...                    # the numpy path

``njit`` compiles with ``cache=True`` (the machine code is kept beside the source, or in numba's
user cache where that is read-only), ``nogil=True`` and no fast-math, so results follow IEEE
arithmetic.  Without numba it returns the function unchanged (it still runs, slowly: the tests use
that to check a kernel's logic where numba is absent).

``ACCMOCAP_JIT=0`` in the environment turns the compiled path off for a whole process; the
:func:`jit_disabled` context manager does it for a block (the agreement tests use it).
"""

from __future__ import annotations

import contextlib
import os

try:  # numba is the optional extra "fast"
    import numba as _numba
except ImportError:  # pragma: no cover - exercised by the core-only CI pass
    _numba = None

__all__ = ["HAVE_NUMBA", "njit", "jit_enabled", "jit_disabled"]

HAVE_NUMBA = _numba is not None
"""Whether numba could be imported."""

_enabled = HAVE_NUMBA and os.environ.get("ACCMOCAP_JIT", "1").strip() not in ("0", "false", "no", "off")


def njit(fn=None, **options):
    """``numba.njit(cache=True, nogil=True, **options)`` where numba is installed; the function as
    it is otherwise.  Usable bare (``@njit``) or with options (``@njit(parallel=True)``)."""
    def wrap(f):
        if not HAVE_NUMBA:
            return f
        opts = dict(cache=True, nogil=True)
        opts.update(options)
        return _numba.njit(**opts)(f)
    return wrap(fn) if fn is not None else wrap


def jit_enabled() -> bool:
    """True where the compiled kernels are used: numba installed, ``ACCMOCAP_JIT`` not 0, and not
    inside :func:`jit_disabled`."""
    return _enabled


@contextlib.contextmanager
def jit_disabled():
    """Within the block every caller of :func:`jit_enabled` takes its numpy path."""
    global _enabled
    before = _enabled
    _enabled = False
    try:
        yield
    finally:
        _enabled = before
