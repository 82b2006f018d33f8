"""``robcompose calibrate``: floor homography from typed point pairs."""

from __future__ import annotations

from pathlib import Path

import click

from robcompose.errors import RobcomposeError


@click.command("calibrate")
@click.option(
    "--point",
    "points",
    multiple=True,
    required=True,
    metavar="U,V=X,Y",
    help="A marked point: image pixel U,V = floor cm X,Y. At least four, no three collinear.",
)
@click.option("--height-cm", type=float, default=None, help="Camera height over the floor, cm.")
@click.option(
    "--image",
    "image_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="A background of this camera: draw the floor grid on it as a check.",
)
@click.option(
    "--out",
    "out_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Where to write the check image (with --image).",
)
@click.option("--grid-cm", type=click.FloatRange(min=0.1), default=50.0, show_default=True)
def calibrate_command(
    points: tuple[str, ...],
    height_cm: float | None,
    image_path: Path | None,
    out_path: Path | None,
    grid_cm: float,
) -> None:
    """Floor homography from typed point pairs; prints the recipe's camera block."""
    from robcompose.compose.calibration import (
        CalibrationError,
        camera_block_yaml,
        draw_fit,
        fit_marks,
        parse_point_pair,
        reprojection_summary,
    )
    from robcompose.images import read_image, write_image

    marks = []
    for i, text in enumerate(points):
        try:
            marks.append(parse_point_pair(text))
        except CalibrationError as exc:
            raise RobcomposeError(exc.message, where=f"--point #{i + 1}") from None
    if height_cm is not None and not height_cm > 0:
        raise RobcomposeError(f"must be > 0, got {height_cm}", where="--height-cm")
    if (image_path is None) != (out_path is None):
        raise RobcomposeError("give --image and --out together", where="--out")
    image = read_image(image_path) if image_path is not None else None
    fit = fit_marks(marks)  # its errors name "points", which the CLI shows as --point
    click.echo(camera_block_yaml(fit.h, height_cm), nl=False)
    click.echo("# " + reprojection_summary(fit.errors))
    if image is not None and out_path is not None:
        write_image(out_path, draw_fit(image, fit, grid_cm))
        click.echo(f"# check image: {out_path}")
