"""The ``accmocap`` command line (click).  Uses only the public API.

Every command lives in its own module and registers itself on :data:`cli`; errors derived from
:class:`accmocap.AccmocapError` print one line (``error: ...``) and exit with status 2.
"""

from __future__ import annotations

import sys
import warnings

import click

from ..errors import AccmocapError

__all__ = ["cli", "main"]


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="accmocap")
def cli():
    """accmocap: joint angles, with uncertainty, from body-worn accelerometer units.

    Start with `accmocap demo`.  Models: a preset (pendulum, link2dof, arm, fullbody) or a TOML file.
    Conventions: docs/conventions.md; file formats: docs/formats.md.
    """


def _show_warning(message, category, filename, lineno, file=None, line=None):
    click.echo(f"warning: {message}", err=True)


# each module adds its commands to `cli`
from . import core  # noqa: E402,F401
from . import experiment  # noqa: E402,F401
from . import calibrate  # noqa: E402,F401
from . import estimate  # noqa: E402,F401
from . import fusion  # noqa: E402,F401
from . import separate  # noqa: E402,F401
from . import stream  # noqa: E402,F401
from . import batch  # noqa: E402,F401
from . import export  # noqa: E402,F401
from . import import_  # noqa: E402,F401
from . import gyro  # noqa: E402,F401
from . import trust  # noqa: E402,F401
from . import model  # noqa: E402,F401


def main(argv=None) -> int:
    warnings.showwarning = _show_warning
    try:
        rc = cli.main(args=argv, prog_name="accmocap", standalone_mode=False)  # ctx.exit(n) returns n here
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return 130
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except AccmocapError as exc:
        click.echo(f"error: {exc}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
