"""Small synthetic study sets for the batch tests (shared by test_batch*.py)."""

from __future__ import annotations

import csv
from pathlib import Path

from accmocap.batch import simulate_study


def make_study(root: Path, n: int = 4, duration_s: float = 2.0, rate_hz: float = 50.0) -> Path:
    """``n`` arm recordings (arm-swing and swing, realistic errors) with truth; returns the manifest."""
    return simulate_study("arm", n, root, motions=("arm-swing", "swing"), duration_s=duration_s, rate_hz=rate_hz,
                          seed=7)


def add_corrupt(root: Path, manifest: Path) -> dict[str, str]:
    """Append three broken recordings to a study's manifest; returns name -> expected error fragment."""
    good = (root / "rec_0000" / "recording.csv").read_text().splitlines()
    bad = {}
    d = root / "bad_columns"
    d.mkdir()
    (d / "recording.csv").write_text("\n".join([good[0].replace("ua_far_y", "ua_far_q")] + good[1:]) + "\n")
    bad["bad_columns"] = "column 6 is 'ua_far_q'; expected 'ua_far_y'"
    d = root / "has_nan"
    d.mkdir()
    rows = [r.split(",") for r in good]
    rows[4][3] = "nan"
    (d / "recording.csv").write_text("\n".join(",".join(r) for r in rows) + "\n")
    bad["has_nan"] = "row 5, column 'ua_near_z': is 'nan'"
    d = root / "wrong_model"
    d.mkdir()
    (d / "recording.csv").write_text("time,u1_x,u1_y,u1_z\n0.0,0,1,0\n0.02,0,1,0\n")
    bad["wrong_model"] = "recording has 4 columns, expected 13"
    with open(manifest, "a", newline="") as fh:
        w = csv.writer(fh)
        ncol = len(next(csv.reader(Path(manifest).read_text().splitlines())))
        for name in bad:
            w.writerow([f"{name}/recording.csv", "", "", name] + [""] * (ncol - 4))
    return bad
