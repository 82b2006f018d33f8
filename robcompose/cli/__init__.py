"""The ``robcompose`` command line: the top-level group, its sub-commands and ``main``.

One module per command group (crop, generate/preview/recipe, export, calibrate, train/evaluate/
localize, app); each command parses its options, calls one library function and reports.

Errors a user can cause print as one line ``error: <where>: <message>`` and exit 1;
``robcompose --debug ...`` re-raises them with the full traceback instead.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Sequence
from typing import Any

import click

from robcompose import __version__
from robcompose.cli.app import app_command
from robcompose.cli.calibrate import calibrate_command
from robcompose.cli.crop import crop
from robcompose.cli.export import export_command
from robcompose.cli.generate import generate_command, preview_command, recipe_group
from robcompose.cli.report import report_command
from robcompose.cli.train import evaluate_command, localize_command, train_group
from robcompose.errors import RecipeError, RobcomposeError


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
    report_command,
):
    cli.add_command(_command)


def _flag_names(command: click.Command) -> dict[str, str]:
    """Python parameter name -> what the user typed: ``shard_size`` -> ``--shard-size``,
    an argument -> its metavar (``DATASET``)."""
    names: dict[str, str] = {}
    for param in command.params:
        if param.name is None:
            continue
        if isinstance(param, click.Option):
            names[param.name] = max(param.opts, key=len)
        else:
            names[param.name] = param.human_readable_name
    return names


def _name_flags_in_errors(command: click.Command) -> None:
    """Wrap ``command`` (and its sub-commands) so a library error whose ``where`` is one of
    its parameter names (library code names parameters, never flags) names the flag."""
    if isinstance(command, click.Group):
        for sub in command.commands.values():
            _name_flags_in_errors(sub)
        return
    callback = command.callback
    if callback is None:
        return
    flags = _flag_names(command)

    @functools.wraps(callback)
    def wrapped(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except RobcomposeError as exc:
            # A recipe file's field (``seed:`` in the YAML) is not the flag ``--seed``.
            in_recipe = isinstance(exc, RecipeError) and exc.in_recipe
            if exc.where in flags and not in_recipe:
                exc.where = flags[exc.where]
                exc.args = (str(exc),)
            raise

    command.callback = wrapped


_name_flags_in_errors(cli)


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
    except OSError as exc:
        # A path the user gave that the OS refused (a file where a folder must be, no
        # permission, disk full): one line naming it, as for robcompose's own errors.
        if debug:
            raise
        where = exc.filename if exc.filename is not None else ""
        reason = exc.strerror or str(exc)
        click.echo(f"error: {where}: {reason}" if where else f"error: {reason}", err=True)
        return 1
    return 0
