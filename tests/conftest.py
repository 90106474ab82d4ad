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
