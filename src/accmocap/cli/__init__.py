"""The ``accmocap`` command line (click).  Uses only the public API.

Every command lives in its own module and registers itself on :data:`cli`; errors derived from
:class:`accmocap.AccmocapError` print one line (``error: ...``) and exit with status 2.
"""

from __future__ import annotations

import sys
import warnings

import click

from ..errors import AccmocapError, AccmocapWarning

__all__ = ["cli", "main"]


@click.group(context_settings={"help_option_names": ["-h", "--help"], "max_content_width": 100})
@click.version_option(package_name="accmocap")
def cli():
    """accmocap: joint angles, with uncertainty, from body-worn accelerometer units.

    Start with `accmocap demo`.  Models: a preset (pendulum, link2dof, arm, fullbody) or a TOML file.
    Conventions: docs/conventions.md; file formats: docs/formats.md.
    """
    _show_library_warnings(click.get_current_context())


def _show_library_warnings(ctx: click.Context) -> None:
    """While a command runs, the library's warnings are shown as one "warning: ..." line each (once per
    place in the code), whatever filters the caller has set; other warnings follow the caller's filters."""
    ctx.with_resource(warnings.catch_warnings())
    warnings.simplefilter("default", AccmocapWarning)
    warnings.showwarning = _show_warning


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


def _cli_advice(exc: AccmocapError, argv) -> str:
    """The command-line flag of the library option an error names (``exc.option``), if the command has one."""
    if not getattr(exc, "option", None):
        return ""
    words = [a for a in argv if not str(a).startswith("-")]
    command = cli
    while isinstance(command, click.Group) and words:
        command = command.commands.get(words.pop(0))
    for param in getattr(command, "params", []):
        if param.name == exc.option and isinstance(param, click.Option):
            return f" (command line: {param.opts[0]})"
    return ""


def main(argv=None) -> int:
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
        click.echo(f"error: {exc}{_cli_advice(exc, sys.argv[1:] if argv is None else argv)}", err=True)
        return 2
    except KeyboardInterrupt:
        click.echo("interrupted", err=True)
        return 130
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
