"""Notebook use: ``AnglesTable.to_pandas`` and ``AnglesTable.plot``, and docs/notebook.md's cells run
in order as one notebook."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import matplotlib
import numpy as np
import pytest

from accmocap.errors import MissingDependencyError
from accmocap.io.tables import AnglesTable

matplotlib.use("Agg")

DOC = Path(__file__).resolve().parents[1] / "docs" / "notebook.md"


def _table(n=30, sd=True):
    t = np.arange(n) / 10.0
    q = np.column_stack([np.sin(t), 0.5 * np.cos(t)])
    s = np.full_like(q, np.radians(2.0)) if sd else None
    return AnglesTable(t, q, ["a_1", "b_1"], s, {"a_flags": np.arange(n) % 3})


def test_to_pandas_is_degrees_on_a_time_index():
    pd = pytest.importorskip("pandas", reason="pandas is not installed: pip install pandas")
    tab = _table()
    df = tab.to_pandas()
    assert isinstance(df, pd.DataFrame)
    assert df.index.name == "time_s"
    np.testing.assert_array_equal(df.index.to_numpy(), tab.time_s)
    assert list(df.columns) == ["a_1", "b_1", "a_1_sd", "b_1_sd", "a_flags"]
    # degrees: the analytic values, independent of the conversion code
    np.testing.assert_allclose(df["a_1"].to_numpy(), np.sin(tab.time_s) * 180 / np.pi, rtol=1e-15)
    np.testing.assert_allclose(df["b_1_sd"].to_numpy(), 2.0, rtol=1e-12)
    assert df["a_flags"].dtype.kind == "i"
    assert df.attrs["units"]["a_1"] == "deg" and df.attrs["units"]["time_s"] == "s"
    assert list(tab.to_pandas(sd=False, extra=False).columns) == ["a_1", "b_1"]
    # flags read back from a CSV are floats: to_pandas gives them as integers again
    tab.extra["a_flags"] = tab.extra["a_flags"].astype(float)
    assert tab.to_pandas()["a_flags"].dtype.kind == "i"


def test_to_pandas_without_pandas_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)       # import pandas now raises ImportError
    with pytest.raises(MissingDependencyError, match="pip install pandas"):
        _table().to_pandas()


def test_plot_draws_angles_and_sd_bands_in_degrees():
    tab = _table()
    truth = AnglesTable(tab.time_s, tab.q_rad + 0.01, tab.dof_names)
    fig = tab.plot(truth=truth, label="est")
    axes = fig.axes
    assert [ax.get_ylabel() for ax in axes] == ["a_1 [deg]", "b_1 [deg]"]
    for k, ax in enumerate(axes):
        lines = {ln.get_label(): ln for ln in ax.get_lines()}
        assert set(lines) == {"truth", "est"}
        np.testing.assert_allclose(lines["est"].get_ydata(), np.degrees(tab.q_rad[:, k]))
        np.testing.assert_allclose(lines["truth"].get_ydata(), np.degrees(truth.q_rad[:, k]))
        # the band: one filled polygon spanning angle -+ 1.96 sd (sd = 2 deg)
        (band,) = ax.collections
        verts = band.get_paths()[0].vertices
        y = np.degrees(tab.q_rad[:, k])
        assert verts[:, 1].min() == pytest.approx((y - 1.96 * 2.0).min(), abs=1e-9)
        assert verts[:, 1].max() == pytest.approx((y + 1.96 * 2.0).max(), abs=1e-9)
        assert band.get_facecolor()[0][:3] == pytest.approx(matplotlib.colors.to_rgb(lines["est"].get_color()))
    assert axes[-1].get_xlabel() == "time [s]"
    # no sd: no band
    assert not _table(sd=False).plot().axes[0].collections
    import matplotlib.pyplot as plt
    plt.close("all")


def test_docs_notebook_runs(tmp_path, monkeypatch):
    pytest.importorskip("pandas", reason="pandas is not installed: pip install pandas")
    cells = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(cells) >= 4, "docs/notebook.md lost its cells"
    monkeypatch.chdir(tmp_path)
    env: dict = {}
    for i, cell in enumerate(cells):
        exec(compile(cell, f"docs/notebook.md cell {i + 1}", "exec"), env)
    # what the notebook computes is checked here too: the dual method follows the arm swing
    assert (tmp_path / "arm-swing-dual.png").stat().st_size > 10_000
    rmse = env["rmse_deg"]
    assert set(rmse.index) == set(env["model"].dof_names)
    # measured 0.9, 1.9, 2.8 deg (shoulder_1, shoulder_2, elbow_1); gravity alone is off by about 20 deg
    # at the elbow on this motion (README), so 8 deg tells a working capture from a broken one
    assert np.all(np.isfinite(rmse.to_numpy())) and rmse.max() < 8.0
    import matplotlib.pyplot as plt
    plt.close("all")
