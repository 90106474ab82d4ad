"""One of each: the flag families, the flag counter, the angles-CSV writer and the exception tree."""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import accmocap
from accmocap import errors, flags
from accmocap.flags import Flag, FlagCounter, Status, StreamFlag
from accmocap.io.tables import AnglesCsvWriter, AnglesTable, read_angles_csv, write_angles_csv

SRC = Path(accmocap.__file__).parent


def test_flag_values_are_those_of_the_file_formats():
    # the numbers are written into angles CSVs (docs/formats.md): they must never change
    assert {m.name: m.value for m in Flag} == {"SINGULAR": 1, "AMBIGUOUS": 2, "OUT_OF_LIMITS": 4,
                                               "UNIT_EXCLUDED": 8, "NO_DATA": 16, "MOTION": 32, "RESET": 64,
                                               "DISAGREE": 128, "DRIFT": 256}
    assert {m.name: m.value for m in Status} == {"SATURATED": 1, "MISSING": 2, "FLAGGED": 4, "IMPLAUSIBLE": 8}
    assert Status.OK == 0
    assert {m.name: m.value for m in StreamFlag} == {"GAP": 1, "REJECTED_BEFORE": 2, "UNIT_MISSING": 4}
    doc = (SRC.parents[1] / "docs" / "formats.md").read_text()
    for m in list(Flag) + [m for m in Status if m.value]:
        assert m.name.lower() in doc, f"docs/formats.md does not name the flag {m.name.lower()}"


@pytest.mark.parametrize("module, names", [
    ("accmocap.angles", ["FLAG_SINGULAR", "FLAG_AMBIGUOUS", "FLAG_OUT_OF_LIMITS", "FLAG_UNIT_EXCLUDED",
                         "FLAG_NO_DATA", "FLAG_MOTION", "FLAG_NAMES"]),
    ("accmocap.angles.solve", ["FLAG_SINGULAR", "FLAG_MOTION", "FLAG_NAMES"]),
    ("accmocap.capture", ["STATUS_OK", "STATUS_SATURATED", "STATUS_MISSING", "STATUS_FLAGGED"]),
    ("accmocap.capture.pipeline", ["STATUS_MISSING"]),
    ("accmocap.stream", ["STREAM_GAP", "STREAM_REJECTED_BEFORE", "STREAM_UNIT_MISSING", "STREAM_FLAG_NAMES"]),
    ("accmocap.stream.runner", ["STREAM_GAP"]),
])
def test_old_constant_names_still_import(module, names):
    mod = importlib.import_module(module)
    for name in names:
        assert getattr(mod, name) == getattr(flags, name), f"{module}.{name}"


def test_flag_names_follow_the_enum():
    assert flags.FLAG_NAMES == {1: "singular", 2: "ambiguous", 4: "out_of_limits", 8: "unit_excluded",
                                16: "no_data", 32: "motion", 64: "reset", 128: "disagree", 256: "drift"}
    assert flags.STREAM_FLAG_NAMES == {1: "gap", 2: "rejected_before", 4: "unit_missing"}
    assert flags.flag_names(Status) == {1: "saturated", 2: "missing", 4: "flagged", 8: "implausible"}


@pytest.mark.parametrize("batch", [1, 3, 256])
def test_flag_counter_matches_a_plain_count(batch):
    rng = np.random.default_rng(5)
    cols = {"elbow_flags": Flag, "u_status": Status, "stream_flags": StreamFlag}
    counter = FlagCounter(cols, batch=batch)
    chunks = []
    for n in (1, 7, 0, 40, 1, 1, 13):
        chunk = {"elbow_flags": rng.integers(0, 64, n), "u_status": rng.integers(0, 8, n),
                 "stream_flags": rng.integers(0, 8, n), "other": rng.integers(0, 99, n)}
        chunks.append(chunk)
        counter.add(chunk)
    got = counter.counts()
    for col, family in cols.items():
        values = [int(v) for ch in chunks for v in ch[col]]
        for m in family:
            if m.value:
                # the reference: one Python test per entry and bit
                want = sum(1 for v in values if v & m.value)
                assert got[col][m.name.lower()] == want, (col, m.name)
    assert set(got) == set(cols)
    assert counter.seen == set(cols)


def test_capture_and_stream_count_alike():
    from accmocap import CapturePipeline, IDEAL, load_model, make_motion, simulate
    from accmocap.stream import SimSource, StreamRunner
    m = load_model("arm")
    sim = simulate(m, make_motion("arm-swing", m), duration_s=1.0, rate_hz=100.0, errors=IDEAL, seed=1)
    batch = CapturePipeline(m, method="gravity").run(sim.recording).summary
    runner = StreamRunner(CapturePipeline(m, method="gravity"), SimSource(m, "arm-swing", rate_hz=100.0,
                          duration_s=1.0, realtime=False, errors=IDEAL, seed=1), max_chunk=7)
    streamed = runner.run().capture
    assert streamed["joint_flags"] == batch["joint_flags"]
    assert streamed["units_excluded"] == batch["units_excluded"]
    assert sum(sum(c.values()) for c in batch["joint_flags"].values()) > 0   # something was counted


def _table(n, rng):
    return AnglesTable(np.arange(n) * 0.01, rng.normal(size=(n, 2)), ["a_1", "a_2"], np.abs(rng.normal(size=(n, 2))),
                       {"a_flags": rng.integers(0, 64, n), "score": rng.normal(size=n), "ok": rng.random(n) > 0.5})


def test_one_angles_writer_chunked_equals_whole(tmp_path):
    rng = np.random.default_rng(2)
    t = _table(50, rng)
    write_angles_csv(tmp_path / "whole.csv", t)
    w = AnglesCsvWriter(tmp_path / "chunks.csv")
    for a, b in ((0, 1), (1, 1), (1, 20), (20, 50)):
        w.write(AnglesTable(t.time_s[a:b], t.q_rad[a:b], t.dof_names, t.sd_rad[a:b],
                            {k: v[a:b] for k, v in t.extra.items()}))
    w.close()
    assert (tmp_path / "whole.csv").read_bytes() == (tmp_path / "chunks.csv").read_bytes()
    back = read_angles_csv(tmp_path / "whole.csv", dof_names=["a_1", "a_2"])
    # 6 decimals of a degree in the file: 5e-7 deg rounding, as radians
    np.testing.assert_allclose(back.q_rad, t.q_rad, atol=np.radians(5.1e-7), rtol=0)
    np.testing.assert_array_equal(back.extra["a_flags"], t.extra["a_flags"])


def test_writer_refuses_changed_columns(tmp_path):
    rng = np.random.default_rng(3)
    w = AnglesCsvWriter(tmp_path / "a.csv")
    w.write(_table(3, rng))
    t = _table(3, rng)
    del t.extra["score"]
    with pytest.raises(errors.RecordingFormatError, match="columns changed"):
        w.write(t)
    w.close()


def _all_modules():
    for m in pkgutil.walk_packages(accmocap.__path__, "accmocap."):
        if not m.name.endswith("__main__"):
            yield importlib.import_module(m.name)


def test_every_exception_and_warning_class_is_in_errors_py():
    outside = []
    for mod in _all_modules():
        for name, obj in vars(mod).items():
            if inspect.isclass(obj) and issubclass(obj, (BaseException, Warning)) \
                    and obj.__module__.startswith("accmocap") and obj.__module__ != "accmocap.errors":
                outside.append(f"{obj.__module__}.{name}")
    assert not outside, f"exception/warning classes outside accmocap/errors.py: {sorted(set(outside))}"
    for name in errors.__all__:
        obj = getattr(errors, name)
        if inspect.isclass(obj) and issubclass(obj, errors.AccmocapError) and obj is not errors.AccmocapError:
            # catchable both as accmocap's and as the built-in a caller expects
            assert len([b for b in obj.__mro__ if b.__module__ == "builtins" and b is not object]) >= 3, name


def _raises(tree):
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
            yield node


def test_library_raises_only_its_own_errors_and_gives_no_cli_advice():
    bare, advice = [], []
    builtin = {"ValueError", "TypeError", "RuntimeError", "KeyError", "IndexError", "OSError",
               "FileNotFoundError", "Exception"}
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC)
        if rel.parts[0] == "cli":
            continue
        tree = ast.parse(path.read_text())
        warns = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", getattr(n.func, "attr", ""))
                 in ("warn", "note")]
        for node in warns:
            for sub in ast.walk(node):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and " --" in f" {sub.value}" \
                        and any(f"--{c}" in sub.value for c in "abcdefghijklmnopqrstuvwxyz"):
                    advice.append(f"{rel}:{node.lineno} (warning) {sub.value!r}")
        for node in _raises(tree):
            func = node.exc.func
            if isinstance(func, ast.Name) and func.id in builtin:
                bare.append(f"{rel}:{node.lineno} {func.id}")
            for sub in ast.walk(node.exc):
                if isinstance(sub, ast.Constant) and isinstance(sub.value, str) and " --" in f" {sub.value}" \
                        and any(f"--{c}" in sub.value for c in "abcdefghijklmnopqrstuvwxyz"):
                    advice.append(f"{rel}:{node.lineno} {sub.value!r}")
    assert not bare, f"library raises a built-in exception (use a class of errors.py): {bare}"
    assert not advice, f"library error messages name command-line flags (the CLI adds those): {advice}"


def test_cli_adds_the_flag_of_the_option_an_error_names(tmp_path, capsys):
    from accmocap.cli import main
    rc = main(["experiment", "broad", "--data", str(tmp_path / "nowhere")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "pass data_dir" in err and err.rstrip().endswith("(command line: --data)")


@pytest.mark.parametrize("range_g", [None, 2.0, {"ua_near": 1.5}])
def test_unit_status_by_its_definition(range_g):
    """Per reading, by the rule of docs/formats.md: NaN on any axis -> missing; |axis| >= 99.9 % of the
    unit's range (an infinite axis too) -> saturated; the source's bad mask -> flagged."""
    from accmocap import CapturePipeline, load_model
    m = load_model("arm")
    pipe = CapturePipeline(m, method="gravity", range_g=range_g)
    rng = np.random.default_rng(5)
    f = rng.normal(scale=1.2, size=(60, len(m.units), 3))
    f[3, 0, 1] = np.nan
    f[4, 1] = [np.inf, -np.inf, 0.0]
    f[5, 2] = [np.nan, 5.0, 0.0]
    f[6, 3, 2] = -np.inf
    f[7, 0] = [30.0, 0.0, 0.0]              # beyond the plausible 20 g, and saturated
    f[8, 1] = [1e300, 0.0, 0.0]
    bad = rng.random((60, len(m.units))) < 0.1
    for b in (None, bad):
        got = pipe.unit_status(f, b)
        for n in range(60):
            for k in range(len(m.units)):
                x = f[n, k]
                want = (Status.MISSING if any(v != v for v in x) else 0) \
                    | (Status.SATURATED if any(abs(v) >= 0.999 * pipe.range_g[k] for v in x if v == v) else 0) \
                    | (Status.IMPLAUSIBLE if sum(float(v) ** 2 for v in x if abs(v) < 1e150) > pipe.plausible_g ** 2
                       or any(1e150 <= abs(v) for v in x) else 0) \
                    | (Status.FLAGGED if b is not None and b[n, k] else 0)
                assert got[n, k] == want, (n, k, x, got[n, k], want)
