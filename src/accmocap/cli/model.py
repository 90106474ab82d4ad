"""``accmocap model``: body models from other tools (``model from-osim``)."""

from __future__ import annotations

from pathlib import Path

import click

from . import cli


@cli.group()
def model():
    """Body models: convert from other tools' formats."""


@model.command("from-osim")
@click.argument("osim_path", metavar="MODEL.osim", type=click.Path(dir_okay=False))
@click.option("--units", "units_path", type=click.Path(dir_okay=False), default=None,
              help="TOML file saying where each unit sits, in the OpenSim bodies' frames (docs/exports.md)")
@click.option("--out", "out_path", required=True, type=click.Path(dir_okay=False), help="the accmocap model TOML")
@click.option("--map-out", "map_path", type=click.Path(dir_okay=False), default=None,
              help="mapping file accmocap DOF -> OpenSim coordinate, for `export --map` "
                   "(default: <out stem>_osim_map.toml next to --out)")
@click.option("--name", default=None, help="model name (default: the OpenSim model's)")
def from_osim(osim_path, units_path, out_path, map_path, name):
    """Convert an OpenSim MODEL.osim (bodies, joints, coordinate ranges) into an accmocap model.

    Prints one line for each thing accmocap cannot represent and how it was approximated."""
    from ..io.files import replacing
    from ..io.osim_model import model_from_osim, read_units_toml
    units = read_units_toml(units_path) if units_path else None
    conv = model_from_osim(osim_path, units, name=name)
    out = Path(out_path)
    mp = Path(map_path) if map_path else out.with_name(out.stem + "_osim_map.toml")
    header = [f"# converted from {Path(osim_path).name} by `accmocap model from-osim`"]
    header += [f"# not represented: {n}" for n in conv.notes]
    with replacing(out) as tmp:
        tmp.write_text("\n".join(header) + "\n" + conv.model.to_toml(), encoding="utf-8")
    with replacing(mp) as tmp:
        tmp.write_text(conv.mapping_toml(), encoding="utf-8")
    m = conv.model
    for n in conv.notes:
        click.echo(f"not represented: {n}", err=True)
    if not units:
        click.echo("note: no --units: the model has no units yet (add them with --units UNITS.toml)", err=True)
    click.echo(f"wrote '{m.name}': {len(m.joints)} joints, {m.ndof} DOF, {len(m.units)} units, "
               f"{len(conv.notes)} thing(s) not represented: {out}")
    click.echo(f"mapping to the OpenSim coordinates: {mp}")
