import os
from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture
def shared_data():
    """../shared/data; tests that need it skip with a message where it is absent (a user's machine).
    In CI (CI=true) its absence is an error, not a skip."""
    if not SHARED_DATA.is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but the real-data folder {SHARED_DATA} is missing")
        pytest.skip(f"real data folder {SHARED_DATA} is absent; these checks need ../shared/data")
    return SHARED_DATA


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture
def compiled():
    """For tests that run the model-based smoother tens of times (the accelerometer-only geometry fit:
    about 30 s with numba's kernels, 4-8 minutes on the numpy path).  The numpy path computes the same
    numbers (tests/test_estimate_jit.py), so these skip where numba is missing or ``ACCMOCAP_JIT=0``
    (CI's core-only job); in CI's full job (CI=true; the test extra installs numba) that is an error."""
    from accmocap._jit import jit_enabled
    if not jit_enabled():
        if os.environ.get("CI") == "true" and not os.environ.get("ACCMOCAP_CORE_ONLY"):
            pytest.fail("CI=true but numba (test extra) is missing or ACCMOCAP_JIT=0")
        pytest.skip("this fit takes minutes without numba's compiled kernels: pip install numba (or '.[test]')")
