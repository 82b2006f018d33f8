"""The ``robcompose`` command line: parse, call the public API, report.

Errors a user can cause print as one line ``error: <where>: <message>`` and exit 1;
``robcompose --debug ...`` re-raises them with the full traceback instead.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import click

from robcompose import __version__
from robcompose.errors import RobcomposeError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="robcompose")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """Synthetic, exactly labelled training data for robot localization."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


# ---- crop: recordings -> crop library ---------------------------------------------------


@cli.group()
def crop() -> None:
    """Cut aligned RGBA robot crops from setup recordings into a crop library."""


# ---- main entry -------------------------------------------------------------------------


def main(argv: Sequence[str] | None = None) -> int:
    """Console-script entry point; returns the exit code (0 ok, 1 bad input)."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    try:
        cli.main(args=args, prog_name="robcompose", standalone_mode=False)
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except click.exceptions.Abort:
        click.echo("error: aborted", err=True)
        return 1
    except click.ClickException as exc:
        # Bad options (a heading that is not a number, a missing file option): one line, 1.
        if debug:
            raise
        click.echo(f"error: {exc.format_message()}", err=True)
        return 1
    except RobcomposeError as exc:
        if debug:
            raise
        click.echo(f"error: {exc}", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
