"""``robcompose report``: the report of a dataset or a crop library (robcompose.report)."""

from __future__ import annotations

from pathlib import Path

import click


@click.command("report")
@click.argument("path", metavar="DATASET_OR_LIBRARY", type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out",
    required=True,
    type=click.Path(file_okay=False, path_type=Path),
    help="Report folder: index.html, report.json, figures/*.png.",
)
@click.option(
    "--real",
    "real_path",
    type=click.Path(path_type=Path),
    default=None,
    metavar="FRAMES_OR_COCO",
    help="Real camera frames (a folder or image) or a COCO .json with boxes, to compare with.",
)
@click.option("--overwrite", is_flag=True, help="Replace an existing report folder.")
@click.option("--no-progress", is_flag=True, help="Hide the progress bars.")
def report_command(
    path: Path, out: Path, real_path: Path | None, overwrite: bool, no_progress: bool
) -> None:
    """What a dataset or crop library holds: counts against the recipe, headings, sizes,
    dropped robots, contact sheets, coverage warnings (detected from the folder)."""
    from robcompose.report import write_report

    numbers = write_report(
        path, out, real_path=real_path, overwrite=overwrite, progress=not no_progress
    )
    what = (
        f"{numbers['counts']['images']} images, {numbers['counts']['instances']} robots"
        if numbers["kind"] == "dataset"
        else f"{numbers['crops']} crops"
    )
    click.echo(f"report of {path} ({what}) -> {out / 'index.html'}")
    for warning in numbers["warnings"]:
        click.echo(f"  warning: {warning}")
