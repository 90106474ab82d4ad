"""Commands ``calibrate`` (reference-pose, multi-position, mounting) and ``check``."""

from __future__ import annotations

import json

import click
import numpy as np

from .. import G0_MPS2, load_model, read_angles_csv, read_recording_csv
from ..calibrate import (calibrate_mounting, calibrate_multi_position, calibrate_reference_poses, check_recording,
                         from_imucal, g_norm_spread, find_static_stretches, load_calibrations, read_sensor_csv,
                         write_calibration)
from ..errors import CalibrationError

from . import cli


def _csv_list(s):
    return None if not s else [c.strip() for c in s.split(",") if c.strip()]


@cli.command(context_settings={"max_content_width": 100})
@click.argument("args", nargs=-1, metavar="[MODEL] RECORDING")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="calibration file to write (JSON)")
@click.option("--reference", type=click.Path(), default=None,
              help="angles CSV (truth.csv format) of the known poses: reference-pose or mounting calibration")
@click.option("--multi-position", is_flag=True, help="reference-free: the unit held still in many orientations")
@click.option("--mounting", is_flag=True, help="mounting rotations R_attach from body poses of known angles")
@click.option("--geometry", is_flag=True,
              help="joint centres and unit lever arms from free motion, with standard errors (gyroscope columns "
                   "where the recording has them, else accelerometers only)")
@click.option("--params", default=None,
              help="reference-pose: full (K and b, default) or psi (the seed's 6 angles); "
                   "multi-position: auto (default), full or bias-scale")
@click.option("--calibration", "calibrations", multiple=True, type=click.Path(),
              help="--mounting, --geometry: intrinsics to apply first (repeatable)")
@click.option("--prior-acc-bias-mg", type=float, default=2.0, show_default=True,
              help="--geometry: sd of the accelerometer bias left after the intrinsics, mg per axis (in the standard errors)")
@click.option("--prior-acc-scale-pct", type=float, default=0.3, show_default=True,
              help="--geometry: sd of the accelerometer scale error left, % per axis")
@click.option("--prior-gyro-bias-dps", type=float, default=0.3, show_default=True,
              help="--geometry: sd of the gyroscope bias left, deg/s per axis")
@click.option("--prior-gyro-scale-pct", type=float, default=0.3, show_default=True,
              help="--geometry: sd of the gyroscope scale error left, % per axis")
@click.option("--no-functional", is_flag=True, help="--mounting: use static poses only")
@click.option("--columns", default=None, help="multi-position: reading columns x,y,z per unit, e.g. acc_x,acc_y,acc_z")
@click.option("--time-column", default=None, help="multi-position: time column in seconds (default 'time')")
@click.option("--rate", type=float, default=None, help="multi-position: sampling rate, Hz, when there is no time column")
@click.option("--units", "units", type=click.Choice(["g", "m/s2", "counts"]), default="g", show_default=True,
              help="units of the readings")
@click.option("--counts-per-g", type=float, default=None, help="with --units counts: counts for 1 g (first guess)")
@click.option("--unit-name", "unit_names", default=None, help="multi-position: names for the units (comma-separated)")
@click.option("--compare-imucal", type=click.Path(), default=None,
              help="multi-position: an imucal calibration JSON of the same session, to compare |g| spreads")
@click.option("--static-window-s", type=float, default=0.5, show_default=True, help="window deciding 'still', s")
@click.option("--min-static-s", type=float, default=1.0, show_default=True, help="shortest static stretch used, s")
@click.option("--static-tol-g", type=float, default=None,
              help="largest moving sd counted as still, g (default: max(0.01, 3 x quietest noise))")
def calibrate(args, out_path, reference, multi_position, mounting, geometry, params, calibrations, prior_acc_bias_mg,
              prior_acc_scale_pct, prior_gyro_bias_dps, prior_gyro_scale_pct, no_functional, columns,
              time_column, rate, units, counts_per_g, unit_names, compare_imucal, static_window_s, min_static_s,
              static_tol_g):
    """Find calibration parameters and write them to --out (read by `capture --calibration`).

    \b
    accmocap calibrate MODEL RECORDING --reference ANGLES.csv --out CAL     (seed IV: known poses)
    accmocap calibrate RECORDING --multi-position --out CAL                 (reference-free)
    accmocap calibrate MODEL RECORDING --mounting --reference ANGLES.csv [--calibration CAL] --out CAL2
    accmocap calibrate MODEL RECORDING --geometry --out GEOM                 (joint centres, lever arms)
    """
    modes = [m for m, on in (("--multi-position", multi_position), ("--mounting", mounting),
                             ("--geometry", geometry),
                             ("--reference", reference is not None and not mounting)) if on]
    if len(modes) != 1:
        raise click.UsageError("choose one of: --reference ANGLES.csv (reference poses), --multi-position, "
                               "--mounting --reference ANGLES.csv, or --geometry")
    if geometry:
        if len(args) != 2:
            raise click.UsageError("--geometry takes MODEL RECORDING")
        from ..calibrate.geometry import IntrinsicPriors, calibrate_geometry
        model = load_model(args[0])
        rec = read_recording_csv(args[1], model)
        if calibrations:
            rec = load_calibrations(calibrations, model).apply(rec)
        priors = IntrinsicPriors(prior_acc_bias_mg, prior_acc_scale_pct, prior_gyro_bias_dps, prior_gyro_scale_pct)
        def progress(i, change_m):
            click.echo(f"geometry from accelerometers alone: iteration {i}, largest change {1e3 * change_m:.2f} mm",
                       err=True)
        result = calibrate_geometry(model, rec, priors=priors, accel_options={"progress": progress})
        write_calibration(out_path, result, model=model.name,
                          source={"recording": args[1], "intrinsics": list(calibrations)})
        rp = result.report
        click.echo(f"geometry path: {rp['path']}" + (f" ({rp['iterations']} iterations)" if "iterations" in rp else ""))
        for jn, r in result.report["joints"].items():
            if "skipped" in r:
                click.echo(f"joint {jn}: skipped ({r['skipped']})")
                continue
            sd = r.get("origin_sd_m")
            click.echo(f"joint {jn}: origin {np.round(r['origin_m'], 4).tolist()} m"
                       + (f" +- {np.round(sd, 4).tolist()}" if sd else " (fixed base)")
                       + f"; {r['samples']} samples, rms residual {r['rms_residual_mps2']:.3f} m/s^2"
                       + ("" if r["axial"] else "; along the hinge axis: not observable (nearest point)"))
        for name, c in result.units.items():
            click.echo(f"  unit {name}: position {np.round(c.position_m, 4).tolist()} m +- "
                       f"{np.round(c.std_errors['position_m'], 4).tolist()}")
        click.echo(f"wrote {out_path}")
        return
    if mounting and reference is None:
        raise click.UsageError("--mounting needs --reference ANGLES.csv (the known joint angles of the body poses)")
    st_opts = dict(window_s=static_window_s, min_s=min_static_s, tol_g=static_tol_g)
    if multi_position:
        if len(args) not in (1, 2):
            raise click.UsageError("--multi-position takes RECORDING (any CSV, see --columns) or MODEL RECORDING")
        if len(args) == 2:
            model = load_model(args[0])
            rec = read_recording_csv(args[1], model)
        else:
            model = None
            rec = read_sensor_csv(args[0], columns=_csv_list(columns), time_column=time_column, rate_hz=rate,
                                  units=units, counts_per_g=counts_per_g, unit_names=_csv_list(unit_names))
        result = calibrate_multi_position(rec, params=params or "auto", **st_opts)
        write_calibration(out_path, result, model=None if model is None else model.name,
                          source={"recording": args[-1], "units": units, "counts_per_g": counts_per_g})
        for name, c in result.units.items():
            b, a = c.residuals["g_norm_before"], c.residuals["g_norm_after"]
            click.echo(f"unit {name}: {c.method}, {c.residuals['orientations']} orientations in "
                       f"{c.residuals['stretches']} static stretches")
            click.echo(f"  bias [mg] {np.round(1e3 * c.bias_g, 2).tolist()}  +- {np.round(c.std_errors['bias_mg'], 2).tolist()}")
            click.echo(f"  K {np.round(c.K, 5).tolist()}")
            click.echo(f"  |g| over static poses: before {b['mean']:.5f} g, sd {1e3 * b['sd_over_poses']:.3f} mg; "
                       f"after {a['mean']:.5f} g, sd {1e3 * a['sd_over_poses']:.4f} mg "
                       f"(sd over samples {1e3 * a['sd_over_samples']:.3f} mg)")
        if compare_imucal:
            raw_per_g = {"g": 1.0, "m/s2": G0_MPS2, "counts": counts_per_g}[units]
            for k, name in enumerate(rec.unit_names):
                ref = from_imucal(compare_imucal, name, raw_per_g)
                st = find_static_stretches(rec.f_g[:, k:k + 1], rec.rate_hz, **st_opts)
                s = g_norm_spread(rec.f_g[:, k:k + 1], st, ref)
                click.echo(f"  reference ({ref.method}, {compare_imucal}): |g| {s['mean']:.5f} g, sd over poses "
                           f"{1e3 * s['sd_over_poses']:.4f} mg (sd over samples {1e3 * s['sd_over_samples']:.3f} mg)")
        click.echo(f"wrote {out_path}")
        return
    if len(args) != 2:
        raise click.UsageError("give MODEL RECORDING")
    model = load_model(args[0])
    rec = read_recording_csv(args[1], model)
    ref = read_angles_csv(reference, model, allow_nan=True)   # gaps (NaN) are left out and counted
    if mounting:
        cal = load_calibrations(calibrations, model) if calibrations else None
        result = calibrate_mounting(model, rec, ref, cal, functional=not no_functional, **st_opts)
        write_calibration(out_path, result, model=model.name,
                          source={"recording": args[1], "reference": reference, "intrinsics": list(calibrations)})
        click.echo(f"mounting from {result.report['poses']} static poses and "
                   f"{len(result.report['functional_stretches'])} functional motion(s)")
        for name, r in result.report["units"].items():
            click.echo(f"  unit {name}: R_attach roll/pitch/yaw {np.round(r['rpy_deg'], 3).tolist()} deg, sd about "
                       f"unit axes {np.round(r['sd_deg'], 3).tolist()} deg, max residual {r['max_residual_deg']:.3f} deg"
                       + (f", UNOBSERVABLE about {[u['axis_segment'] for u in r['unobservable']]}" if r['unobservable'] else ""))
    else:
        if calibrations:
            raise click.UsageError("--calibration is for --mounting")
        result = calibrate_reference_poses(model, rec, ref, params=params or "full", **st_opts)
        write_calibration(out_path, result, model=model.name, source={"recording": args[1], "reference": reference})
        click.echo(f"{result.method} from {result.report['poses']} static poses")
        for name, c in result.units.items():
            r, s = c.residuals, c.std_errors
            click.echo(f"  unit {name}: residual rms {r['rms_mg']:.3f} mg (max {r['max_mg']:.3f}), condition "
                       f"{r['condition_number']:.3g}; axis direction sd {np.round(s['axis_direction_deg'], 4).tolist()} deg"
                       + (f"; bias {np.round(1e3 * c.bias_g, 2).tolist()} mg +- {np.round(s['bias_mg'], 3).tolist()}"
                          if c.bias_g is not None else ""))
    click.echo(f"wrote {out_path}")


@cli.command()
@click.argument("model")
@click.argument("recording", type=click.Path())
@click.option("--pose", default=None, help="joint angles of the static pose, degrees, comma-separated (one per DOF)")
@click.option("--tol-deg", type=float, default=10.0, show_default=True,
              help="largest direction difference accepted, degrees")
@click.option("--json", "as_json", is_flag=True, help="print the findings as JSON")
@click.pass_context
def check(ctx, model, recording, pose, tol_deg, as_json):
    """Check a static stretch of RECORDING for unit mix-ups: m/s^2 instead of g, an axis with the wrong sign,
    swapped axes, a unit on the wrong segment.  Exit status 2 when something is wrong."""
    m = load_model(model)
    rec = read_recording_csv(recording, m)
    pose_rad = None
    if pose:
        pose_rad = np.radians(m.parse_pose_deg(pose, what=f"--pose '{pose}'", example="0,0,90",
                                               error=CalibrationError))
    findings = check_recording(m, rec, pose_rad, tol_deg=tol_deg)
    if as_json:
        click.echo(json.dumps([f.__dict__ for f in findings], indent=1))
    else:
        for f in findings:
            click.echo(f"{f.severity}: {f.message}" + (f"\n  fix: {f.fix}" if f.fix else ""))
    if any(f.severity == "error" for f in findings):
        ctx.exit(2)


# ---------------------------------------------------------------------------- experiment fig6
from .experiment import experiment  # noqa: E402


@experiment.command("fig6")
@click.option("--out", "out_dir", default="fig6", show_default=True, type=click.Path(file_okay=False))
@click.option("--misalign-deg", type=float, default=3.0, show_default=True, help="misalignment angles up to +-this, deg")
@click.option("--bias-mg", type=float, default=0.0, show_default=True)
@click.option("--scale-pct", type=float, default=0.0, show_default=True)
@click.option("--params", type=click.Choice(["psi", "full"]), default="psi", show_default=True,
              help="psi: the seed's six angles; full: K and b")
@click.option("--seed", type=int, default=0, show_default=True)
def fig6(out_dir, misalign_deg, bias_mg, scale_pct, params, seed):
    """Joint angle at alpha = 30 deg before and after calibration (seed Fig 6; writes fig6.png)."""
    from ..experiments.fig6 import run_fig6
    s = run_fig6(out_dir, misalign_deg=misalign_deg, bias_mg=bias_mg, scale_pct=scale_pct, params=params, seed=seed)
    click.echo(f"link at alpha = {s['alpha_deg']:g} deg, misalignment up to +-{misalign_deg:g} deg, {params} calibration "
               f"from {s['bench_poses']} fixture poses")
    click.echo(f"  {'DOF':10s} {'before: mean err':>17s} {'after: mean err':>16s}  (deg)")
    for d in s["errors"]["before"]:
        b, a = s["errors"]["before"][d], s["errors"]["after"][d]
        click.echo(f"  {d:10s} {b['mean_deg']:17.3f} {a['mean_deg']:16.4f}")
    click.echo(f"wrote {s['plot']}")
