"""`accmocap experiment fig6`: the calibration removes the misalignment's angle error (seed Fig. 6)."""

import json

from accmocap.cli import main


def test_fig6_runs_and_calibration_helps(tmp_path, capsys):
    out = tmp_path / "fig6"
    assert main(["experiment", "fig6", "--out", str(out), "--seed", "3"]) == 0
    s = json.loads((out / "fig6.json").read_text())
    assert (out / "fig6.png").stat().st_size > 10_000
    before = max(abs(v["mean_deg"]) for v in s["errors"]["before"].values())
    after = max(abs(v["mean_deg"]) for v in s["errors"]["after"].values())
    assert before > 0.5 and after < 0.05
