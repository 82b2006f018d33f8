"""The ``robcompose`` command line: the top-level group, its sub-commands and ``main``.

One module per command group (crop, generate/preview/recipe, export, calibrate, train/evaluate/
localize, app); each command parses its options, calls one library function and reports.

Errors a user can cause print as one line ``error: <where>: <message>`` and exit 1;
``robcompose --debug ...`` re-raises them with the full traceback instead.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import click

from robcompose import __version__
from robcompose.cli.app import app_command
from robcompose.cli.calibrate import calibrate_command
from robcompose.cli.crop import crop
from robcompose.cli.export import export_command
from robcompose.cli.generate import generate_command, preview_command, recipe_group
from robcompose.cli.train import evaluate_command, localize_command, train_group
from robcompose.errors import RobcomposeError


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="robcompose")
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """Synthetic, exactly labelled training data for robot localization."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


for _command in (
    crop,
    generate_command,
    preview_command,
    recipe_group,
    calibrate_command,
    app_command,
    export_command,
    train_group,
    evaluate_command,
    localize_command,
):
    cli.add_command(_command)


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
