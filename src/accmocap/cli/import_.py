"""``accmocap import``: real files -> a recording CSV the pipeline reads (``docs/import.md``)."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import InputFileError
from ..io.importer import import_recording, load_import_spec, shipped_specs, write_imported_csv, write_report
from . import cli


@cli.command("import")
@click.argument("spec", required=False)
@click.argument("inputs", nargs=-1, type=click.Path())
@click.option("--out", type=click.Path(dir_okay=False), default=None, help="recording CSV to write (specific force in g)")
@click.option("--model-out", type=click.Path(dir_okay=False), default=None,
              help="also write the model TOML that ships with the spec (its units match the recording)")
@click.option("--report", "report_path", type=click.Path(dir_okay=False), default=None,
              help="write what was done (rows read, dropped, merged, resampled) as JSON")
@click.option("--delimiter", default=None, help="column delimiter, overriding the spec (',', ';', 'tab', ' ')")
@click.option("--resample", "resample_hz", type=click.FloatRange(min=0, min_open=True), default=None,
              help="resample onto a uniform grid at this rate, Hz (linear interpolation)")
@click.option("--units", type=click.Choice(["g", "m/s^2", "counts"]), default=None,
              help="units of the acceleration columns, overriding the spec")
@click.option("--counts-per-g", type=click.FloatRange(min=0, min_open=True), default=None,
              help="with --units counts: the reading of 1 g")
@click.option("--gyro/--no-gyro", default=True, show_default=True,
              help="write <unit>_gx,_gy,_gz (rad/s, unit frame) for the units whose gyroscope columns the spec "
                   "maps (--no-gyro: accelerometer columns only)")
@click.option("--list", "list_specs", is_flag=True, help="list the import specs that ship with accmocap")
def import_(spec, inputs, out, model_out, report_path, delimiter, resample_hz, units, counts_per_g, gyro, list_specs):
    """Import SPEC-described files INPUTS (a folder or files) into a recording CSV.

    SPEC is a shipped spec name (see --list) or a TOML file (docs/import.md):

      accmocap import repoimu ../shared/data/repoimu_pendulum --out rec.csv --model-out model.toml
    """
    if list_specs:
        for name in shipped_specs():
            sp = load_import_spec(name)
            click.echo(f"{name:18s} {sp.description}")
        return
    if spec is None or not inputs or out is None:
        raise click.UsageError("give SPEC, the INPUTS and --out (or --list)")
    sp = load_import_spec(spec)
    delim = {"tab": "\t", "\\t": "\t", "space": " "}.get(delimiter, delimiter)
    res = import_recording(sp, list(inputs), delimiter=delim, resample_hz=resample_hz, units=units,
                           counts_per_g=counts_per_g)
    write_imported_csv(out, res, gyro=gyro)
    for line in res.report.lines():
        click.echo(line)
    click.echo(f"  wrote {out}" + (" (with gyroscope columns)" if gyro and res.gyro_radps is not None else ""))
    if report_path:
        write_report(report_path, res.report)
        click.echo(f"  wrote {report_path}")
    if model_out:
        mp = sp.model_path()
        if mp is None:
            raise InputFileError(f"spec '{sp.name}' names no model to write (model = \"...\" in the spec)")
        Path(model_out).write_text(Path(str(mp)).read_text() if not hasattr(mp, "read_text") else mp.read_text())
        click.echo(f"  wrote {model_out} (model '{sp.model}')")
