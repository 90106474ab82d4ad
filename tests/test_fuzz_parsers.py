"""Property tests of every parser (issue 14): on mutated valid files, a clean error or a valid result,
never a traceback.  The mutations are those of the long fuzz run (benchmarks/fuzz_parsers.py, 10,000
cases per parser, which also times each case to catch hangs); here a bounded number per parser keeps
the suite fast.  Hypothesis' deadline is off: a slow case on a shared machine is not a failure (time
is measured by the benchmark, never asserted in a test)."""

from __future__ import annotations

import random
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from _fuzz_cases import RUNNERS, mutate, seed_files

SEEDS = seed_files()
_SETTINGS = settings(max_examples=60, deadline=None, derandomize=True,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def _check(name: str, rnd: random.Random):
    if name not in SEEDS:
        pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    data = mutate(SEEDS[name], rnd)
    with tempfile.TemporaryDirectory() as d:
        assert RUNNERS[name](data, Path(d)) in ("ok", "error")


@pytest.mark.parametrize("name", sorted(RUNNERS))
def test_unmutated_seed_is_read(name):
    if name not in SEEDS:
        pytest.importorskip("pyarrow", reason="Parquet needs the optional pyarrow (pip install \"accmocap[parquet]\")")
    with tempfile.TemporaryDirectory() as d:
        assert RUNNERS[name](SEEDS[name], Path(d)) == "ok"     # the property's "valid result" branch is reachable


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_model_toml_never_crashes(rnd):
    _check("model_toml", rnd)


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_recording_csv_never_crashes(rnd):
    _check("recording_csv", rnd)


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_calibration_json_never_crashes(rnd):
    _check("calibration_json", rnd)


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_stream_lines_never_crash(rnd):
    _check("stream_lines", rnd)


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_angles_csv_never_crashes(rnd):
    _check("angles_csv", rnd)


@_SETTINGS
@given(rnd=st.randoms(use_true_random=False))
def test_parquet_never_crashes(rnd):
    _check("parquet", rnd)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(line=st.one_of(st.text(max_size=200), st.binary(max_size=200)))
def test_any_single_line_is_a_frame_or_counted(line):
    import accmocap as am
    from accmocap.stream.protocol import LineParser
    p = LineParser(am.load_model("arm"), "fuzz")
    before = p.malformed + p.comments + p.headers
    got = p.parse(line)
    if got is not None:
        import math
        assert math.isfinite(got.time_s) and len(got.values_g) == 12
        assert got.seq is None or 0 <= got.seq < 2 ** 63
    else:
        assert p.malformed + p.comments + p.headers >= before
