"""The public API: the README's Python example runs, docs/api.md and ``__all__`` name the same things,
and the calibration objects round-trip through their file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import accmocap as am

ROOT = Path(__file__).resolve().parents[1]


def _readme_python_blocks():
    text = (ROOT / "README.md").read_text()
    section = text.split("## In Python", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, re.S)


def test_readme_python_example_runs(tmp_path, monkeypatch, capsys):
    blocks = _readme_python_blocks()
    assert blocks, "README.md has no ```python block under '## In Python'"
    monkeypatch.chdir(tmp_path)
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    for name in ("recording.csv", "calibration.json", "angles.bvh"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "shoulder_1" in capsys.readouterr().out


def test_docs_api_lists_every_public_name():
    doc = (ROOT / "docs" / "api.md").read_text()
    top = doc.split("## `accmocap`", 1)[1].split("\n## ", 1)[0]
    named = set(re.findall(r"`([A-Za-z_][A-Za-z0-9_]*)", top))
    missing = [n for n in am.__all__ if n not in named and n not in ("calibrate", "stream", "export")]
    assert not missing, f"in accmocap.__all__ but not in docs/api.md: {missing}"
    for ns in ("calibrate", "stream", "export"):
        assert f"## `accmocap.{ns}`" in doc
    unknown = [n for n in named if n[0].isupper() and n not in am.__all__ and not hasattr(am, n)]
    assert not unknown, f"docs/api.md names top-level classes that accmocap does not export: {unknown}"


def test_internal_modules_are_not_in_all():
    for name in am.__all__:
        obj = getattr(am, name)
        if hasattr(obj, "__path__") or type(obj).__name__ == "module":
            assert name in ("calibrate", "stream", "export"), name
    for ns in (am.calibrate, am.stream, am.export):
        for name in ns.__all__:
            assert hasattr(ns, name), f"{ns.__name__}.__all__ names {name}, which it does not have"


def test_calibration_objects_save_load_apply(tmp_path):
    """save -> load gives the same numbers; apply() is K^-1 (reading - b) per unit, checked by hand."""
    from accmocap.calibrate import UnitCalibration
    rng = np.random.default_rng(3)
    m = am.load_model("arm")
    K = np.eye(3) + 0.01 * rng.normal(size=(3, 3))
    b = 0.02 * rng.normal(size=3)
    res = am.CalibrationResult("reference-poses", {"ua_near": UnitCalibration("ua_near", K=K, bias_g=b)})
    path = res.save(tmp_path / "c.json", model="arm")
    back = am.CalibrationResult.load(path)
    assert back.method == "reference-poses"
    np.testing.assert_array_equal(back.units["ua_near"].K, K)          # JSON keeps float64 exactly (repr)
    rec = am.Recording(np.arange(5) * 0.01, rng.normal(size=(5, len(m.units), 3)), m.unit_names)
    out = back.apply(rec)
    k = m.unit_names.index("ua_near")
    np.testing.assert_allclose(out.f_g[:, k], (np.linalg.inv(K) @ (rec.f_g[:, k] - b).T).T, rtol=0, atol=1e-14)
    others = [i for i in range(len(m.units)) if i != k]
    np.testing.assert_array_equal(out.f_g[:, others], rec.f_g[:, others])
    cs = am.CalibrationSet.load([path], m)
    np.testing.assert_array_equal(cs.apply(rec).f_g, out.f_g)
    cs.save(tmp_path / "merged.json", model="arm")
    np.testing.assert_array_equal(am.CalibrationSet.load(tmp_path / "merged.json").units["ua_near"].bias_g, b)


def test_read_recording_names_the_formats_it_reads(tmp_path):
    m = am.load_model("pendulum")
    with pytest.raises(am.RecordingFormatError, match="accmocap import"):
        am.read_recording(tmp_path / "x.bvh", m)
