"""Command ``calibrate-gyro``: gyroscope intrinsics, mounting from the gyroscope, time offsets."""

from __future__ import annotations

import json

import click
import numpy as np

from .. import load_model, read_angles_csv, read_recording_csv
from ..calibrate import (FERRARIS_POSES, FERRARIS_TURNS, CalibrationResult, accel_from_labelled_poses,
                         calibrate_gyro, compare_with_imucal, labels_from_sections, load_calibrations,
                         mounting_from_gyro, read_imu_csv, time_offset_by_rate_norm, write_calibration)
from ..errors import CalibrationError
from . import cli


def _list(s):
    return None if not s else [c.strip() for c in s.split(",") if c.strip()]


@cli.command("calibrate-gyro", context_settings={"max_content_width": 100})
@click.argument("args", nargs=-1, metavar="[MODEL] RECORDING")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="calibration file to write (JSON)")
@click.option("--mounting", is_flag=True, help="R_attach of each gyroscope unit from a functional motion (needs --reference)")
@click.option("--time-offset", is_flag=True,
              help="each unit's time offset from angular-rate norms: against --reference angles, or --reference-unit")
@click.option("--reference", type=click.Path(), default=None, help="angles CSV of the motion (--mounting, --time-offset)")
@click.option("--reference-unit", default=None, help="--time-offset: align every unit with this unit")
@click.option("--max-offset-s", type=float, default=0.5, show_default=True, help="--time-offset: largest offset searched, s")
@click.option("--calibration", "calibrations", multiple=True, type=click.Path(),
              help="calibration(s) to apply first (accelerometer intrinsics; gyroscope for --mounting)")
@click.option("--acc-columns", default=None, help="any CSV: accelerometer columns x,y,z (e.g. acc_x,acc_y,acc_z)")
@click.option("--gyr-columns", default=None, help="any CSV: gyroscope columns x,y,z (e.g. gyr_x,gyr_y,gyr_z)")
@click.option("--time-column", default=None, help="any CSV: time in seconds")
@click.option("--rate", type=float, default=None, help="any CSV: sampling rate, Hz, when there is no time column")
@click.option("--sort-column", default=None, help="any CSV: sample-number column to order the rows by (time = it / rate)")
@click.option("--acc-units", type=click.Choice(["g", "m/s2", "counts"]), default="g", show_default=True)
@click.option("--gyr-units", type=click.Choice(["deg/s", "rad/s", "counts"]), default="deg/s", show_default=True)
@click.option("--counts-per-g", type=float, default=None, help="--acc-units counts: counts for 1 g (a first guess)")
@click.option("--counts-per-dps", type=float, default=None, help="--gyr-units counts: counts per deg/s (a first guess)")
@click.option("--unit-name", default="imu", show_default=True, help="any CSV: the unit's name in the calibration file")
@click.option("--label-column", default=None, help="column naming each sample's section (imucal: part)")
@click.option("--sections", type=click.Path(), default=None, help="imucal section list JSON {label: {start, end}}")
@click.option("--ferraris", is_flag=True,
              help="labels are imucal's: x_p..z_a static poses (also calibrate the accelerometer), x_rot, y_rot, z_rot turns")
@click.option("--turn-deg", type=float, default=360.0, show_default=True, help="size of each turn, deg (0: bias only)")
@click.option("--g-sensitivity", type=click.Choice(["auto", "fit", "none"]), default="auto", show_default=True)
@click.option("--compare-imucal", type=click.Path(), default=None, help="an imucal calibration JSON of the same session")
def calibrate_gyro_cmd(args, out_path, mounting, time_offset, reference, reference_unit, max_offset_s, calibrations,
                       acc_columns, gyr_columns, time_column, rate, sort_column, acc_units, gyr_units, counts_per_g,
                       counts_per_dps, unit_name, label_column, sections, ferraris, turn_deg, g_sensitivity,
                       compare_imucal):
    """Gyroscope calibration into the one calibration file (read by `capture --calibration`).

    \b
    accmocap calibrate-gyro MODEL REC --out CAL                        (bias; scale, axes from turns found)
    accmocap calibrate-gyro SESSION.csv --acc-columns .. --gyr-columns .. --ferraris --label-column part --out CAL
    accmocap calibrate-gyro MODEL REC --mounting --reference ANGLES.csv --calibration CAL --out MOUNT
    accmocap calibrate-gyro MODEL REC --time-offset --reference ANGLES.csv --out OFFS
    """
    if len(args) not in (1, 2):
        raise click.UsageError("give MODEL RECORDING (a recording CSV with <unit>_gx,_gy,_gz) or one CSV with "
                               "--acc-columns and --gyr-columns")
    if mounting and time_offset:
        raise click.UsageError("choose --mounting or --time-offset, not both")
    cal = load_calibrations(list(calibrations)) if calibrations else None
    model = None
    labels = None
    gyr_per_dps = 1.0
    if len(args) == 2:
        model = load_model(args[0])
        rec = read_recording_csv(args[1], model)
        if cal is not None:
            cal = load_calibrations(list(calibrations), model)
    else:
        if not (acc_columns and gyr_columns):
            raise click.UsageError("a CSV without a model needs --acc-columns and --gyr-columns (x,y,z each)")
        acc, gyr = _list(acc_columns), _list(gyr_columns)
        if len(acc) != 3 or len(gyr) != 3:
            raise click.UsageError("--acc-columns and --gyr-columns take three names each (x,y,z)")
        rec, labels = read_imu_csv(args[0], acc_columns=acc, gyr_columns=gyr, time_column=time_column, rate_hz=rate,
                                   acc_units=acc_units, gyr_units=gyr_units, counts_per_g=counts_per_g,
                                   counts_per_dps=counts_per_dps, label_column=label_column,
                                   sort_column=sort_column, unit_name=unit_name)
        gyr_per_dps = counts_per_dps if gyr_units == "counts" else (1.0 if gyr_units == "deg/s" else np.pi / 180)
    if sections:
        try:
            sec = json.loads(open(sections).read())
        except (OSError, ValueError) as exc:
            raise CalibrationError(f"--sections {sections}: cannot read a JSON section list ({exc})") from None
        labels = labels_from_sections(len(rec), sec)
    source = {"recording": args[-1], "calibrations": list(calibrations)}

    if mounting or time_offset:
        if model is None:
            raise click.UsageError("--mounting and --time-offset need MODEL RECORDING")
        if mounting:
            if reference is None:
                raise click.UsageError("--mounting needs --reference ANGLES.csv (the motion's joint angles)")
            q, qd = _reference_rates(reference, model, rec.time_s)
            result = mounting_from_gyro(model, rec, q, qd, calibration=cal)
        else:
            result = _time_offsets(model, rec, reference, reference_unit, max_offset_s)
        write_calibration(out_path, result, model=model.name, source=source)
        for name, u in result.units.items():
            click.echo(f"  {name}: {json.dumps(result.report.get(name, {}))}")
        click.echo(f"wrote {out_path}")
        return

    accel = None if cal is None else cal
    if ferraris:
        if labels is None:
            raise click.UsageError("--ferraris needs the labels: --label-column or --sections")
        if accel is None:
            accel = {u: accel_from_labelled_poses(rec, labels, FERRARIS_POSES, unit=k)
                     for k, u in enumerate(rec.unit_names) if rec.has_gyro[k]}
    result = calibrate_gyro(rec, accel=accel, labels=labels, turn_labels=FERRARIS_TURNS if ferraris else None,
                            turn_deg=turn_deg or None, g_sensitivity=g_sensitivity)
    units = dict(result.units)
    if ferraris and cal is None:    # the accelerometer calibrated from the six poses goes in the same file
        units = {u: accel[u].merged(c) for u, c in units.items()}
    out = CalibrationResult("gyro (Ferraris)" if ferraris else "gyro", units, result.report, result.warnings)
    write_calibration(out_path, out, model=None if model is None else model.name, source=source)
    for name, c in units.items():
        r = result.report[name]
        line = f"  {name}: {r['static_stretches']} static stretches, {r['turns']} turns; bias " \
               + ", ".join(f"{v:+.4f}" for v in r["bias_dps"]) + " deg/s"
        if c.gyro_K is not None:
            se = c.std_errors
            line += "; scale " + ", ".join(f"{v:.5f}" for v in np.linalg.norm(c.gyro_K, axis=1)) \
                + " (se " + ", ".join(f"{v:.3f}" for v in se["gyro_scale_pct"]) + " %)" \
                + f"; acc-gyro misalignment {c.residuals['acc_gyro_misalignment_deg']:.2f} deg"
        click.echo(line)
        if compare_imucal:
            cmp = compare_with_imucal(c, compare_imucal, gyr_reading_per_dps=gyr_per_dps)
            click.echo("    vs imucal: bias diff " + ", ".join(f"{v:+.4f}" for v in cmp["bias_diff_dps"])
                       + " deg/s; scale diff " + ", ".join(f"{v:+.3f}" for v in cmp["scale_diff_pct"]) + " %")
    click.echo(f"wrote {out_path}")


def _reference_rates(path, model, t):
    """Joint angles and rates (N, ndof) at the recording's times from an angles CSV (smoothing spline)."""
    from ..simulate import TableMotion
    tab = read_angles_csv(path, model)
    mot = TableMotion(tab.time_s, tab.q_rad)
    q, qd, _ = mot.evaluate(np.clip(t, tab.time_s[0], tab.time_s[-1]))
    return q, qd


def _time_offsets(model, rec, reference, reference_unit, max_offset_s):
    from ..calibrate import UnitCalibration
    from ..kinematics.forward import sensor_model
    if (reference is None) == (reference_unit is None):
        raise click.UsageError("--time-offset needs one of --reference ANGLES.csv or --reference-unit NAME")
    gy = [k for k in range(len(rec.unit_names)) if rec.has_gyro[k]]
    if reference is not None:
        q, qd = _reference_rates(reference, model, rec.time_s)
        w_ref = sensor_model(model, q, qd, np.zeros_like(q)).omega_unit_radps
        refs = {k: w_ref[:, k] for k in gy}
        what = f"reference angles {reference}"
    else:
        if reference_unit not in rec.unit_names or not rec.has_gyro[rec.unit_names.index(reference_unit)]:
            raise CalibrationError(f"--reference-unit {reference_unit}: not a unit with a gyroscope in the recording "
                                   f"(units with one: {', '.join(rec.gyro_units)})")
        r = rec.unit_names.index(reference_unit)
        refs = {k: rec.omega_radps[:, r] for k in gy}
        what = f"unit {reference_unit}"
    units, report = {}, {}
    for k in gy:
        d, se, c = time_offset_by_rate_norm(rec.time_s, refs[k], rec.time_s, rec.omega_radps[:, k],
                                            max_offset_s=max_offset_s)
        name = rec.unit_names[k]
        units[name] = UnitCalibration(name, time_offset_s=d, method=f"time offset (rate norms vs {what})",
                                      std_errors={"time_offset_ms": 1e3 * se}, residuals={"peak_correlation": c})
        report[name] = {"time_offset_ms": 1e3 * d, "se_ms": 1e3 * se, "peak_correlation": c}
    return CalibrationResult("time offset", units, report)
