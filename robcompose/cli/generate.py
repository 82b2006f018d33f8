"""``robcompose generate``, ``preview`` and ``recipe schema``: recipe -> dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from robcompose.errors import RobcomposeError

if TYPE_CHECKING:
    pass


@click.command("generate")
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
@click.option(
    "--resume",
    is_flag=True,
    help="Continue the interrupted run of --out (same recipe, seed and version).",
)
@click.option(
    "--executor",
    type=click.Choice(["local", "ray"]),
    default=None,
    help="What runs the shards (default: the recipe's executor, else local processes).",
)
@click.option(
    "--ray-address",
    default=None,
    metavar="ADDRESS",
    help="Ray cluster to run on (default: start a local Ray instance).",
)
@click.option(
    "--shard-size",
    type=click.IntRange(min=1),
    default=None,
    help="Images per shard (default: up to 256). Output does not depend on it.",
)
@click.option(
    "--background-cache",
    "background_cache_mb",
    type=click.FloatRange(min=0),
    default=None,
    metavar="MIB",
    help="Per-worker budget of decoded backgrounds, MiB (default: the recipe's, 256).",
)
@click.option("--no-progress", is_flag=True, help="Hide the progress bar.")
def generate_command(
    recipe_path: Path,
    out_dir: Path | None,
    count: int | None,
    seed: int | None,
    workers: int | None,
    overwrite: bool,
    resume: bool,
    executor: str | None,
    ray_address: str | None,
    shard_size: int | None,
    background_cache_mb: float | None,
    no_progress: bool,
) -> None:
    """Generate the dataset of RECIPE (YAML): images, COCO annotations, manifest.json."""
    from robcompose.pipeline import generate
    from robcompose.recipe import load_recipe

    recipe = load_recipe(recipe_path)  # generate() runs the pre-flight checks
    if background_cache_mb is not None:
        recipe = recipe.model_copy(update={"background_cache_mb": background_cache_mb})
    out = out_dir if out_dir is not None else Path("datasets") / recipe_path.stem
    result = generate(
        recipe,
        out,
        count=count,
        seed=seed,
        workers=workers,
        overwrite=overwrite,
        progress=not no_progress,
        resume=resume,
        executor=executor,
        ray_address=ray_address,
        shard_size=shard_size,
    )
    c = result.counts
    click.echo(
        f"generated {c.images} images with {c.instances} robots"
        + (f" ({c.dropped} robots left out: no placement)" if c.dropped else "")
    )
    if result.stats is not None:
        click.echo(result.stats.summary())
    for f in result.annotation_files:
        click.echo(f"  COCO: {f}")
    click.echo(f"dataset: {result.out_dir}")
    if result.export_failures:
        name, error = next(iter(result.export_failures.items()))
        raise RobcomposeError(
            f"export {name} failed: {error}; the images, COCO and manifest are kept without "
            f"it: fix export_options.{name} in the recipe, then run robcompose export "
            f"{result.out_dir} --format {name} --options {recipe_path}",
            where=f"export_options.{name}",
        )


@click.command("preview")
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


@click.group("recipe")
def recipe_group() -> None:
    """Inspect the recipe format."""


@recipe_group.command("schema")
def recipe_schema_command() -> None:
    """Print the recipe's JSON Schema."""
    from robcompose.recipe import recipe_schema_json

    click.echo(recipe_schema_json())
