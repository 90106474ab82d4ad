"""``accmocap export``: angles to BVH, OpenSim .mot/.sto, OpenSense orientations, CSV or Parquet."""

from __future__ import annotations

import click

from . import cli

_LENGTH = {"m": 1.0, "cm": 100.0, "mm": 1000.0}


@cli.command()
@click.argument("angles", type=click.Path())
@click.option("--model", required=True, help="preset or TOML file the angles belong to")
@click.option("--format", "fmt", type=click.Choice(["bvh", "mot", "sto", "opensense", "csv", "parquet"]), default=None,
              help="output format (default: from the --out suffix)")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="output file")
@click.option("--length-unit", type=click.Choice(list(_LENGTH)), default="m", show_default=True,
              help="BVH: unit of the skeleton's lengths")
@click.option("--bvh-minimal", is_flag=True,
              help="BVH: only each joint's own rotation channels (default: always three, unused ones 0)")
@click.option("--map", "map_path", type=click.Path(dir_okay=False), default=None,
              help="mot/sto/opensense: TOML mapping accmocap DOFs and segments to an OpenSim model's "
                   "coordinates and bodies (docs/exports.md)")
@click.option("--force", is_flag=True, help="replace the output file if it exists (default: refuse)")
def export(angles, model, fmt, out_path, length_unit, bvh_minimal, map_path, force):
    """Export ANGLES (an angles CSV or Parquet file, as `capture` writes it) for other tools.

    `--format opensense --out X_orientations.sto` writes each segment's orientation as quaternions
    for OpenSim's IMU inverse kinematics (docs/exports.md).  An existing output file is replaced only
    with --force."""
    from ..export import export_angles, format_from_suffix, read_angles
    from ..model.load import load_model
    fmt = fmt or format_from_suffix(out_path)
    if fmt is None:
        raise click.UsageError(f"cannot tell the format from '{out_path}': pass --format bvh|mot|sto|csv|parquet")
    m = load_model(model)
    from pathlib import Path
    if Path(out_path).exists() and not force:
        from ..errors import OutputFileError
        raise OutputFileError(f"'{out_path}' already exists; pass --force to replace it, or choose another --out")
    table = read_angles(angles, m)
    opts = {"length_scale": _LENGTH[length_unit], "pad": not bvh_minimal} if fmt == "bvh" else {}
    if map_path is not None:
        if fmt not in ("mot", "sto", "opensense"):
            raise click.UsageError("--map applies to --format mot, sto and opensense only")
        from ..export import read_osim_names
        opts["names"] = read_osim_names(map_path)
    p = export_angles(table, m, fmt, out_path, force=force, **opts)
    click.echo(f"wrote {len(table)} frames of '{m.name}' as {fmt}: {p}")
