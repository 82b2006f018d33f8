"""``robcompose crop auto|manual|align|list``: setup recordings -> crop library."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import click

if TYPE_CHECKING:
    from robcompose.crops import CropLibrary, CropRun


@click.group()
def crop() -> None:
    """Cut aligned RGBA robot crops from setup recordings into a crop library."""


class _GreedyCommand(click.Command):
    """A command whose list options take several values after one flag, so a shell glob
    works: ``--frames a.png b.png c.png`` is read as ``--frames a.png --frames b.png ...``
    (values run until the next argument that starts with ``-``)."""

    greedy: tuple[str, ...] = ("--background", "--frames")

    def parse_args(self, ctx: click.Context, args: list[str]) -> list[str]:
        out: list[str] = []
        current: str | None = None
        first_value = False
        for arg in args:
            if arg in self.greedy:
                current, first_value = arg, True
                out.append(arg)
            elif current is not None and not arg.startswith("-"):
                out.extend([arg] if first_value else [current, arg])
                first_value = False
            else:
                current = None
                out.append(arg)
        return super().parse_args(ctx, out)


def _crop_common(func: Callable[..., None]) -> Callable[..., None]:
    """Options shared by ``crop auto`` and ``crop manual``."""
    options = [
        click.option(
            "--frames",
            "frames",
            multiple=True,
            required=True,
            type=click.Path(path_type=Path),
            metavar="IMG...",
            help="Frames with the robot: image files (a glob is fine) or ONE video.",
        ),
        click.option("--type", "robot_type", required=True, help="Robot type, e.g. sphero."),
        click.option("--identity", required=True, help="Identity within the type, e.g. red."),
        click.option(
            "--heading",
            type=float,
            metavar="DEG",
            default=None,
            help="Robot heading in the frames (deg, CCW on screen, 0 = +x).",
        ),
        click.option(
            "--out",
            "out",
            required=True,
            type=click.Path(path_type=Path),
            help="Crop library folder (created if absent; crops are appended).",
        ),
        click.option(
            "--save-masks",
            "masks_dir",
            type=click.Path(path_type=Path),
            default=None,
            help="Also write each frame's full-size binary mask PNG into this folder.",
        ),
        click.option(
            "--tag",
            "tags",
            multiple=True,
            metavar="KEY=VALUE",
            help="Free tag of every crop (repeatable): lighting=lamp, floor=green.",
        ),
        click.option(
            "--every",
            type=click.IntRange(min=1),
            default=1,
            metavar="N",
            help="Use only every Nth frame (long recordings give near-identical crops).",
        ),
        click.option(
            "--replace",
            is_flag=True,
            help="Remove this type/identity's crops of the same frames first.",
        ),
    ]
    for option in reversed(options):
        func = option(func)
    return func


def _open_output(out: Path, masks_dir: Path | None) -> CropLibrary:
    """Check the outputs before any work: the library folder and the masks folder."""
    from robcompose.crops import CropLibrary
    from robcompose.errors import OutputError

    if masks_dir is not None and masks_dir.exists() and not masks_dir.is_dir():
        raise OutputError("not a folder", where="--save-masks")
    return CropLibrary.open(out, create=True)


def _finish(run: CropRun, library: CropLibrary, replace: bool, masks_dir: Path | None) -> None:
    """Write the run (library, masks) and print the summary."""
    from robcompose.crops import already_cropped, save_crops, save_masks

    earlier = 0 if replace else already_cropped(library, run)
    if masks_dir is not None:  # first: it refuses to overwrite the input frames
        save_masks(masks_dir, run)
    records = save_crops(library, run, replace=replace)
    summary = run.summary()
    skipped = ", ".join(f"{k} {v}" for k, v in summary["skipped"].items()) or "none"
    click.echo(
        f"{run.robot_type}/{run.identity}: added {len(records)} crops to {library.root} "
        f"from {summary['frames']} frames (skipped: {skipped})"
    )
    for r in run.skipped():
        click.echo(f"  skipped {r.name}: {r.status}: {r.message}")
    if masks_dir is not None:
        click.echo(f"masks: {masks_dir}")
    for warning in run.warnings:
        click.echo(f"warning: {warning}", err=True)
    if earlier:
        click.echo(
            f"note: the library already had {earlier} crops of these frames; they were kept "
            "(use --replace to overwrite them)",
            err=True,
        )


@crop.command("auto", cls=_GreedyCommand)
@click.option(
    "--background",
    "backgrounds",
    multiple=True,
    required=True,
    type=click.Path(path_type=Path),
    metavar="IMG...",
    help="Frames of the empty scene (several: noise is measured across them).",
)
@_crop_common
@click.option(
    "--headings",
    "headings_csv",
    type=click.Path(path_type=Path),
    default=None,
    help="CSV 'frame,heading_deg' with every frame's heading (instead of --heading).",
)
@click.option(
    "--track",
    is_flag=True,
    help="The robot moves: --heading is the first frame's; later ones are tracked.",
)
@click.option(
    "--noise-k",
    type=click.FloatRange(min=0.5),
    default=None,
    help="Threshold in measured noise sigmas [default 4].",
)
@click.option(
    "--shadow-min-ratio",
    type=click.FloatRange(0.01, 0.99),
    default=None,
    help="Darkest brightness ratio still taken as shadow [default 0.5].",
)
@click.option(
    "--shadow-max-chroma",
    type=click.FloatRange(min=0.0),
    default=None,
    help="Largest chroma change of a shadow, relative [default 0.1].",
)
@click.option(
    "--morph-radius",
    type=click.IntRange(min=0),
    default=None,
    help="Closing radius bridging gaps in the mask, px [default 2].",
)
@click.option(
    "--min-area",
    type=click.IntRange(min=1),
    default=None,
    help="Smallest robot, px [default 150].",
)
@click.option(
    "--max-area",
    type=click.IntRange(min=1),
    default=None,
    help="Largest robot (px; default a quarter of the frame).",
)
def crop_auto_command(
    backgrounds: tuple[Path, ...],
    frames: tuple[Path, ...],
    robot_type: str,
    identity: str,
    heading: float | None,
    out: Path,
    masks_dir: Path | None,
    tags: tuple[str, ...],
    every: int,
    replace: bool,
    headings_csv: Path | None,
    track: bool,
    noise_k: float | None,
    shadow_min_ratio: float | None,
    shadow_max_chroma: float | None,
    morph_radius: int | None,
    min_area: int | None,
    max_area: int | None,
) -> None:
    """Crop a robot from frames by background subtraction against the empty scene."""
    from robcompose.crops import (
        AutoCropParams,
        BackgroundModel,
        HeadingPlan,
        auto_crop,
        load_backgrounds,
        open_frames,
        parse_tags,
        read_headings_csv,
    )
    from robcompose.crops.sequence import check_heading
    from robcompose.errors import InputError

    tag_map = parse_tags(tags)
    d = AutoCropParams()  # options left out keep its defaults
    try:
        params = AutoCropParams(
            noise_k=d.noise_k if noise_k is None else noise_k,
            shadow_min_ratio=d.shadow_min_ratio if shadow_min_ratio is None else shadow_min_ratio,
            shadow_max_chroma=d.shadow_max_chroma
            if shadow_max_chroma is None
            else shadow_max_chroma,
            morph_radius_px=d.morph_radius_px if morph_radius is None else morph_radius,
            min_area_px=d.min_area_px if min_area is None else min_area,
            max_area_px=max_area,
        )
    except ValueError as exc:  # the one cross-option rule: max area >= min area
        raise InputError(str(exc), where="--max-area") from exc
    library = _open_output(out, masks_dir)
    sequence = open_frames(frames, every=every)
    if (heading is None) == (headings_csv is None):
        raise InputError("give exactly one of --heading DEG and --headings CSV", where="--heading")
    if headings_csv is not None:
        if track:
            raise InputError("--track needs --heading, not --headings", where="--track")
        plan = HeadingPlan(per_frame=read_headings_csv(headings_csv, sequence.names))
    else:
        plan = HeadingPlan(heading_deg=check_heading(float(heading)), track=track)  # type: ignore[arg-type]
    model = BackgroundModel.fit(load_backgrounds(backgrounds))
    click.echo(
        f"background: {len(backgrounds)} frames, measured noise {model.noise_sigma:.2f} DN "
        f"(threshold {params.noise_k:g} sigma)"
    )
    run = auto_crop(
        model,
        sequence,
        robot_type=robot_type,
        identity=identity,
        headings=plan,
        params=params,
        tags=tag_map,
    )
    _finish(run, library, replace, masks_dir)


@crop.command("manual", cls=_GreedyCommand)
@click.option(
    "--mask",
    "mask_path",
    required=True,
    type=click.Path(path_type=Path),
    metavar="MASK",
    help="Mask PNG of the frames' size: nonzero (or alpha) = robot.",
)
@_crop_common
@click.option(
    "--moved-fraction",
    type=click.FloatRange(0.001, 0.999),
    default=0.05,
    show_default=True,
    help="Share of changed mask-edge pixels that means 'moved'.",
)
def crop_manual_command(
    mask_path: Path,
    frames: tuple[Path, ...],
    robot_type: str,
    identity: str,
    heading: float | None,
    out: Path,
    masks_dir: Path | None,
    tags: tuple[str, ...],
    every: int,
    replace: bool,
    moved_fraction: float,
) -> None:
    """Crop a still robot from frames with one hand-painted mask."""
    from robcompose.crops import ManualCropParams, load_mask, manual_crop, open_frames, parse_tags
    from robcompose.crops.sequence import check_heading
    from robcompose.errors import InputError

    tag_map = parse_tags(tags)
    if heading is None:
        raise InputError("the robot's heading in the frames is required", where="--heading")
    head = check_heading(heading)
    library = _open_output(out, masks_dir)
    sequence = open_frames(frames, every=every)
    mask = load_mask(mask_path)
    run = manual_crop(
        mask,
        sequence,
        robot_type=robot_type,
        identity=identity,
        heading_deg=head,
        params=ManualCropParams(moved_fraction=moved_fraction),
        tags=tag_map,
        mask_name=str(mask_path),
    )
    _finish(run, library, replace, masks_dir)


@crop.command("align")
@click.argument("library_path", metavar="LIBRARY", type=click.Path(path_type=Path))
@click.option("--crop", "crop_id", required=True, help="Id of the crop to correct.")
@click.option(
    "--heading",
    type=float,
    required=True,
    help="The robot's true heading in its source frame (deg).",
)
def crop_align_command(library_path: Path, crop_id: str, heading: float) -> None:
    """Correct a crop's source heading and re-rotate it so its front is along +x."""
    from robcompose.crops import load_library, realign_crop

    library = load_library(library_path)
    old = library.get(crop_id).source_heading_deg
    record = realign_crop(library, crop_id, heading)
    click.echo(
        f"{record.id}: source heading {old:g} -> {record.source_heading_deg:g} deg; "
        f"crop now {record.width}x{record.height}"
    )


@crop.command("list")
@click.argument("library_path", metavar="LIBRARY", type=click.Path(path_type=Path))
def crop_list_command(library_path: Path) -> None:
    """Print the library's crop counts per type, identity, method and tag."""
    from robcompose.crops import load_library

    summary = load_library(library_path).summary()
    click.echo(f"{summary['crops']} crops in {library_path}")
    for title, key in (
        ("type", "types"),
        ("identity", "identities"),
        ("method", "methods"),
        ("tag", "tags"),
    ):
        for name, count in summary[key].items():
            click.echo(f"  {title:<9} {name:<30} {count}")
