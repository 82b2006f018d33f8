"""``robcompose export``: more export formats for an existing dataset."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    pass


@click.command("export")
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option(
    "--format",
    "formats",
    multiple=True,
    required=True,
    help="Export format (repeatable): tfrecord, stage2, yolo, yolo_obb, coco.",
)
@click.option("--overwrite", is_flag=True, help="Replace export folders that already exist.")
@click.option(
    "--options",
    "options_file",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="YAML with the export options to use instead of the dataset's recipe: a recipe"
    " (its export_options) or a mapping of format -> options.",
)
def export_command(
    dataset: Path, formats: tuple[str, ...], overwrite: bool, options_file: Path | None
) -> None:
    """Write more export formats into DATASET (made by robcompose generate)."""
    from robcompose.export.existing import export_dataset, read_export_options

    options = read_export_options(options_file) if options_file is not None else None
    for folder in export_dataset(
        dataset, formats, overwrite=overwrite, options=options, options_source=options_file
    ):
        click.echo(f"wrote {folder}")
