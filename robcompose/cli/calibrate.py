"""``robcompose calibrate``: floor homography from typed point pairs."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from robcompose.errors import RobcomposeError

if TYPE_CHECKING:
    pass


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
    from robcompose.compose.camera import (
        camera_block_yaml,
        draw_floor_grid,
        homography_from_points,
        parse_point_pair,
        reprojection_errors,
        reprojection_summary,
    )
    from robcompose.images import read_image, write_image

    pairs = []
    for i, text in enumerate(points):
        try:
            pairs.append(parse_point_pair(text))
        except ValueError as exc:
            raise RobcomposeError(str(exc), where=f"--point #{i + 1}") from None
    if height_cm is not None and not height_cm > 0:
        raise RobcomposeError(f"must be > 0, got {height_cm}", where="--height-cm")
    if (image_path is None) != (out_path is None):
        raise RobcomposeError("give --image and --out together", where="--out")
    image = read_image(image_path) if image_path is not None else None
    image_px = [p[0] for p in pairs]
    floor_cm = [p[1] for p in pairs]
    try:
        h = homography_from_points(image_px, floor_cm)
    except ValueError as exc:
        raise RobcomposeError(str(exc), where="--point") from None
    click.echo(camera_block_yaml(h, height_cm), nl=False)
    click.echo("# " + reprojection_summary(reprojection_errors(h, image_px, floor_cm)))
    if image is not None and out_path is not None:
        write_image(out_path, draw_floor_grid(image, h, floor_cm, image_px, grid_cm))
        click.echo(f"# check image: {out_path}")
