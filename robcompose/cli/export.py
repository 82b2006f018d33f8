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
def export_command(dataset: Path, formats: tuple[str, ...], overwrite: bool) -> None:
    """Write more export formats into DATASET (made by robcompose generate)."""
    from robcompose.export.existing import export_dataset

    for folder in export_dataset(dataset, formats, overwrite=overwrite):
        click.echo(f"wrote {folder}")
