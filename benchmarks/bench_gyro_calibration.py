"""Gyroscope calibration beside imucal on imucal's own Ferraris sessions (accuracy, not speed).

For each session in ``../shared/data/imucal_ferraris/``: our calibration (``accmocap.calibrate.gyro``:
the accelerometer from the six labelled poses, then the gyroscope's bias, g-sensitivity and K from
the static stretches and the three labelled turns; and once more with no labels at all, turns found
between static stretches) and imucal's ``FerrarisCalibration`` of the same data, run here, plus for
the annotated session the reference file imucal's tests keep.  Compared per axis: the scale (raw
units per deg/s, row norms: frame-independent) and the bias as a rate (bias / scale, deg/s).

    pip install imucal        # optional; the project does not depend on it
    OPENBLAS_NUM_THREADS=1 PYTHONPATH=src python benchmarks/bench_gyro_calibration.py
"""

from __future__ import annotations

import json
import sys
import warnings
from pathlib import Path

import numpy as np

from accmocap.calibrate.gyro import (FERRARIS_TURNS, accel_from_labelled_poses, calibrate_gyro, compare_with_imucal,
                                     labels_from_sections, read_imu_csv)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "imucal_ferraris"

SESSIONS = {
    "annotated_session": dict(csv="annotated_session.csv", rate=204.8, sort="samples", label="part",
                              acc_units="counts", counts_per_g=2048, gyr_units="counts", counts_per_dps=16.4,
                              imucal_units=("a.u.", "a.u."), reference="annotated_session_reference_cal.json"),
    "example_ferraris_session": dict(csv="example_ferraris_session.csv", rate=102.4, sort="n_samples",
                                     sections="example_ferraris_session_list.json", acc_units="m/s2",
                                     gyr_units="deg/s", counts_per_dps=None, imucal_units=("m/s^2", "deg/s")),
}


def _ours(d, s, labelled=True):
    rec, lab = read_imu_csv(d / s["csv"], acc_columns=["acc_x", "acc_y", "acc_z"], gyr_columns=["gyr_x", "gyr_y", "gyr_z"],
                            rate_hz=s["rate"], sort_column=s["sort"], label_column=s.get("label"),
                            acc_units=s["acc_units"], counts_per_g=s.get("counts_per_g"), gyr_units=s["gyr_units"],
                            counts_per_dps=s.get("counts_per_dps"))
    if lab is None:
        lab = labels_from_sections(len(rec), json.loads((d / s["sections"]).read_text()))
    acc = {"imu": accel_from_labelled_poses(rec, lab)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kw = dict(labels=lab, turn_labels=FERRARIS_TURNS) if labelled else {}
        return calibrate_gyro(rec, accel=acc, **kw).units["imu"], rec, lab


def _imucal(d, s, tmp):
    import pandas as pd
    from imucal import FerrarisCalibration, ferraris_regions_from_df, ferraris_regions_from_section_list
    df = pd.read_csv(d / s["csv"])
    if "label" in s:
        df = df.sort_values(s["sort"]).set_index([s["label"], s["sort"]])
        df.index.names = ["part", "sample"]
        regions = ferraris_regions_from_df(df)
    else:
        df = df.set_index(s["sort"])
        sl = pd.DataFrame(json.loads((d / s["sections"]).read_text())).T
        regions = ferraris_regions_from_section_list(df, sl)
    cal = FerrarisCalibration().compute(regions, sampling_rate_hz=s["rate"], from_acc_unit=s["imucal_units"][0],
                                        from_gyr_unit=s["imucal_units"][1])
    p = tmp / f"{s['csv']}.imucal.json"
    cal.to_json_file(p)
    return p


def main():
    if not DATA.is_dir():
        sys.exit(f"no imucal sessions at {DATA}")
    try:
        import imucal  # noqa: F401
        have_imucal = True
    except ImportError:
        have_imucal = False
        print("imucal is not installed: comparing with the stored reference only (pip install imucal)")
    import tempfile
    tmp = Path(tempfile.mkdtemp())
    print("| session | ours | against | scale diff % (x, y, z) | bias diff deg/s (x, y, z) |")
    print("| --- | --- | --- | --- | --- |")
    for name, s in SESSIONS.items():
        per_dps = s["counts_per_dps"] or 1.0
        refs = []
        if "reference" in s:
            refs.append(("imucal reference file", DATA / s["reference"]))
        if have_imucal:
            refs.append(("imucal run here", _imucal(DATA, s, tmp)))
        for labelled in (True, False):
            if not labelled and "label" in s:
                continue    # the annotated session is cut into its sections: no turn lies between two stretches
            c, _, _ = _ours(DATA, s, labelled)
            for what, p in refs:
                cmp = compare_with_imucal(c, p, gyr_reading_per_dps=per_dps)
                print(f"| {name} | {'labelled' if labelled else 'no labels'} | {what} | "
                      + ", ".join(f"{v:+.3f}" for v in cmp["scale_diff_pct"]) + " | "
                      + ", ".join(f"{v:+.4f}" for v in cmp["bias_diff_dps"]) + " |")


if __name__ == "__main__":
    main()
