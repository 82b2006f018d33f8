"""The ``robcompose`` command line: parse, call the public API, report.

Errors a user can cause print as one line ``error: <where>: <message>`` and exit 1;
``robcompose --debug ...`` re-raises them with the full traceback instead.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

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


# ---- compose: recipe -> dataset (generate, preview, recipe schema) ------------------------


@cli.command("generate")
@click.argument("recipe_path", metavar="RECIPE", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_dir",
    type=click.Path(path_type=Path),
    default=None,
    help="Dataset folder to create (default: datasets/<recipe file name without suffix>).",
)
@click.option("--count", type=click.IntRange(min=1), default=None, help="Override count.")
@click.option("--seed", type=click.IntRange(min=0), default=None, help="Override seed.")
@click.option(
    "--workers",
    type=click.IntRange(min=1),
    default=None,
    help="Worker processes (default: the CPU count). Output does not depend on it.",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing non-empty output folder.")
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
def generate_command(
    recipe_path: Path,
    out_dir: Path | None,
    count: int | None,
    seed: int | None,
    workers: int | None,
    overwrite: bool,
    no_progress: bool,
) -> None:
    """Generate the dataset of RECIPE (YAML): images, COCO annotations, manifest.json."""
    from robcompose.pipeline import generate
    from robcompose.recipe import load_recipe

    recipe = load_recipe(recipe_path)
    out = out_dir if out_dir is not None else Path("datasets") / recipe_path.stem
    result = generate(
        recipe,
        out,
        count=count,
        seed=seed,
        workers=workers,
        overwrite=overwrite,
        progress=not no_progress,
    )
    c = result.counts
    click.echo(
        f"generated {c.images} images with {c.instances} robots"
        + (f" ({c.dropped} robots left out: no placement)" if c.dropped else "")
    )
    for f in result.annotation_files:
        click.echo(f"  COCO: {f}")
    click.echo(f"dataset: {result.out_dir}")


@cli.command("preview")
@click.argument("recipe_path", metavar="RECIPE", type=click.Path(path_type=Path))
@click.option("--count", type=click.IntRange(1, 256), default=16, show_default=True)
@click.option("--start", type=click.IntRange(min=0), default=0, help="First image index.")
@click.option("--columns", type=click.IntRange(1, 16), default=4, show_default=True)
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path), required=True)
def preview_command(
    recipe_path: Path, count: int, start: int, columns: int, out_path: Path
) -> None:
    """Write a contact sheet of RECIPE's first images with boxes, labels and heading arrows."""
    from robcompose.errors import OutputError
    from robcompose.images import write_image
    from robcompose.preview import contact_sheet
    from robcompose.recipe import load_recipe

    if out_path.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise OutputError("contact sheet must be a .png or .jpg file", where="--out")
    sheet = contact_sheet(load_recipe(recipe_path), count, start=start, columns=columns)
    write_image(out_path, sheet)
    click.echo(f"preview: {out_path}")


@cli.group("recipe")
def recipe_group() -> None:
    """Inspect the recipe format."""


@recipe_group.command("schema")
def recipe_schema_command() -> None:
    """Print the recipe's JSON Schema."""
    from robcompose.recipe import recipe_schema_json

    click.echo(recipe_schema_json())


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
