"""The methods table experiment and its soft-tissue wobble error source."""

import json

import numpy as np
from click.testing import CliRunner

from accmocap.cli import cli
from accmocap.experiments.methods_table import Case, run_methods_table
from accmocap.experiments.softtissue import Wobble, simulate_with_wobble
from accmocap.model import load_model
from accmocap.simulate import IDEAL, simulate
from accmocap import make_motion


def test_wobble_rotates_readings_and_nothing_else():
    model = load_model("arm")
    motion = make_motion("arm-swing", model)
    ref = simulate(model, motion, duration_s=2.0, errors=IDEAL, seed=0)
    plain = simulate_with_wobble(model, motion, 2.0, 100.0, IDEAL, None, seed=0)
    np.testing.assert_allclose(plain.recording.f_g, ref.recording.f_g, atol=1e-12)
    wob = simulate_with_wobble(model, motion, 2.0, 100.0, IDEAL, Wobble(2.0, (3.0, 6.0)), seed=0)
    # a rotation about the unit's centre: same magnitude, direction off by at most the amplitude
    np.testing.assert_allclose(np.linalg.norm(wob.recording.f_g, axis=2), np.linalg.norm(ref.recording.f_g, axis=2),
                               atol=1e-12)
    c = np.einsum("nki,nki->nk", wob.recording.f_g, ref.recording.f_g) / np.linalg.norm(ref.recording.f_g, axis=2) ** 2
    ang = np.degrees(np.arccos(np.clip(c, -1, 1)))
    assert ang.max() <= 2.0 + 1e-9 and ang.max() > 0.9


def test_methods_table_seed_motions():
    cases = [Case("arm-swing", "arm", "arm-swing"), Case("pendulum", "pendulum", "pendulum")]
    rows = run_methods_table(duration_s=3.0, cases=cases, methods=["gravity", "model", "model-rts"])
    assert len(rows) == 2 * 2 * 3
    by = {(r["case"], r["condition"], r["method"]): r for r in rows}
    for case in ("arm-swing", "pendulum"):
        for cond in ("noise", "realistic"):
            g, m = by[(case, cond, "gravity")], by[(case, cond, "model")]
            assert g["error"] is None and m["error"] is None
            assert m["worst_rmse_deg"] < 0.3 * g["worst_rmse_deg"]
    assert by[("arm-swing", "noise", "model")]["worst_rmse_deg"] < 0.5


def test_cli_methods_reports_missing_data(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(cli, ["experiment", "methods", "--out", str(out), "--duration", "1",
                                   "--condition", "noise", "--method", "model", "--data", str(tmp_path / "none")])
    assert res.exit_code == 0, res.output
    data = json.loads((out / "methods.json").read_text())
    errs = [r for r in data["rows"] if r["error"]]
    assert errs and all("motion unavailable" in r["error"] for r in errs)   # counted, not dropped
    assert "arm-swing" in (out / "methods.md").read_text()
    assert (out / "methods.csv").read_text().startswith("case,model,condition,method,dof")


def test_cli_convert_motion_round_trip(tmp_path, shared_data):
    out = tmp_path / "angles.csv"
    res = CliRunner().invoke(cli, ["convert-motion", "opensim:arm26", "--out", str(out), "--data", str(shared_data)])
    assert res.exit_code == 0, res.output
    from accmocap.io.tables import read_angles_csv
    tab = read_angles_csv(out, load_model("arm"))
    assert abs(np.degrees(tab.q_rad[:, 2]).max() - 90) < 3


def test_cli_errors_exit_2(capsys):
    from accmocap.cli import main
    assert main(["convert-motion", "nope.txt", "--out", "x.csv"]) == 2
    assert "unknown human motion 'nope.txt'" in capsys.readouterr().err


def test_methods_table_smoother_row_beats_filter():
    rows = run_methods_table(duration_s=3.0, cases=[Case("arm-swing", "arm", "arm-swing")], conditions=["noise"],
                             methods=["model", "model-rts"])
    by = {r["method"]: r for r in rows}
    assert by["model-rts"]["error"] is None
    assert by["model-rts"]["worst_rmse_deg"] < by["model"]["worst_rmse_deg"]


def test_methods_table_with_gyroscopes():
    """``gyro=True``: every unit carries a gyroscope; the methods that use one (imu, its smoother, the
    model-based filter) run and follow the pendulum far better than gravity does (measured, 3 s, seed
    0: gravity 15.9 deg worst, imu 1.6, imu-smooth 1.5, model 0.12)."""
    rows = run_methods_table(duration_s=3.0, cases=[Case("pendulum", "pendulum", "pendulum")], conditions=["noise"],
                             methods=["gravity", "imu", "imu-smooth", "model"], gyro=True)
    by = {r["method"]: r for r in rows}
    assert set(by) == {"gravity", "imu", "imu-smooth", "model"}
    assert all(r["error"] is None for r in rows), [r["error"] for r in rows]
    g = by["gravity"]["worst_rmse_deg"]
    for m in ("imu", "imu-smooth", "model"):
        assert by[m]["worst_rmse_deg"] < 0.3 * g, (m, by[m]["worst_rmse_deg"], g)
    # without gyroscopes the imu methods cannot run: the table says why instead of dropping them
    plain = {r["method"]: r for r in run_methods_table(duration_s=1.0, cases=[Case("pendulum", "pendulum", "pendulum")],
                                                        conditions=["noise"], methods=["imu"])}
    assert plain["imu"]["error"]
