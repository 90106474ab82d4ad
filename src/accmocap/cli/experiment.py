"""``accmocap experiment NAME``: the seed's experiments, reproduced in simulation."""

from __future__ import annotations

from . import cli


@cli.group()
def experiment():
    """Reproduce the seed paper's experiments (tables and figures) in simulation."""
