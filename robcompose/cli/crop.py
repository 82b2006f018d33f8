"""``robcompose crop auto|manual|import|align|list``: setup recordings -> crop library."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from robcompose.crops.params import TUNABLE, default_of
from robcompose.errors import InputError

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
        click.option(
            "--identity",
            "identity",
            multiple=True,
            required=True,
            help="Identity within the type, e.g. red (manual: once, or once per mask).",
        ),
        click.option(
            "--heading",
            "heading",
            type=float,
            multiple=True,
            metavar="DEG",
            help="Robot heading in the frames (deg, CCW on screen, 0 = +x); manual: once, "
            "or once per mask.",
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
            help="Replace the library's crops of the same robots (same frame, overlapping box).",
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
    for note in run.notes:
        click.echo(f"  {note}")
    for r in run.skipped():
        click.echo(f"  skipped {r.name}: {r.status}: {r.message}")
    if masks_dir is not None:
        click.echo(f"masks: {masks_dir}")
    for warning in run.warnings:
        click.echo(f"warning: {warning}", err=True)
    if earlier:
        click.echo(
            f"note: the library already had {earlier} crops of these robots in these frames; "
            "they were kept (use --replace to replace them)",
            err=True,
        )


def tunable_flag(name: str) -> str:
    """The flag of a :data:`~robcompose.crops.params.TUNABLE` setting: ``min_area_px`` ->
    ``--min-area``."""
    return "--" + name.removesuffix("_px").replace("_", "-")


def _tunable_options(command: Callable[..., Any]) -> Callable[..., Any]:
    """One option per tunable ``crop auto`` setting, built from its range, default and help
    in :mod:`robcompose.crops.params` (the parameter is the field's name)."""
    for t in reversed(TUNABLE):
        bound = t.bound
        kind: click.ParamType
        if t.kind is int:
            kind = click.IntRange(
                None if bound.lo is None else int(bound.lo),
                None if bound.hi is None else int(bound.hi),
                min_open=bound.lo_open,
                max_open=bound.hi_open,
            )
        else:
            kind = click.FloatRange(
                bound.lo, bound.hi, min_open=bound.lo_open, max_open=bound.hi_open
            )
        default = t.default_text or f"{default_of(t.name)}"
        command = click.option(
            tunable_flag(t.name),
            t.name,
            type=kind,
            default=None,
            help=f"{t.help} [default {default}]",
        )(command)
    return command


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
@_tunable_options
@click.option(
    "--robots",
    "robots",
    default="1",
    show_default=True,
    metavar="N|auto",
    help="Robots per frame: N exactly (another count is reported), or auto (any number).",
)
@click.option(
    "--size",
    "size_px",
    type=float,
    default=None,
    metavar="PX",
    help="The type's size, longest side in px: LED blobs within it are one robot.",
)
@click.option(
    "--labels",
    "labels_csv",
    type=click.Path(path_type=Path),
    default=None,
    help="CSV 'frame,x,y' + any of 'type,identity,heading_deg': each robot takes the "
    "nearest row of its frame.",
)
@click.option(
    "--ignore",
    "ignore",
    type=click.Path(path_type=Path),
    default=None,
    metavar="MASK",
    help="Mask PNG of the frames' size: nonzero pixels are never searched.",
)
@click.option(
    "--roi",
    "roi",
    default=None,
    metavar="X,Y,W,H",
    help="Search only this region of the frames (px).",
)
def crop_auto_command(
    backgrounds: tuple[Path, ...],
    frames: tuple[Path, ...],
    robot_type: str,
    identity: tuple[str, ...],
    heading: tuple[float, ...],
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
    morph_radius_px: int | None,
    min_area_px: int | None,
    max_area_px: int | None,
    robots: str,
    size_px: float | None,
    labels_csv: Path | None,
    ignore: Path | None,
    roi: str | None,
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
        read_labels_csv,
    )
    from robcompose.crops.manual import load_mask
    from robcompose.crops.sequence import check_heading
    from robcompose.errors import InputError

    tag_map = parse_tags(tags)
    one_identity = _one(identity, "--identity")
    one_heading = _one(heading, "--heading") if heading else None
    robot_count = _robots(robots)
    if size_px is not None and not (size_px >= 3 and size_px < 1e6):
        raise InputError(f"must be a size of 3 px or more, got {size_px:g}", where="--size")
    region = _roi(roi)
    ignored = load_mask(ignore) if ignore is not None else None
    given: dict[str, Any] = {
        "noise_k": noise_k,
        "shadow_min_ratio": shadow_min_ratio,
        "shadow_max_chroma": shadow_max_chroma,
        "morph_radius_px": morph_radius_px,
        "min_area_px": min_area_px,
        "max_area_px": max_area_px,
    }
    try:  # options left out keep AutoCropParams' defaults
        params = AutoCropParams(
            **{k: v for k, v in given.items() if v is not None},
            robots=robot_count,
            robot_size_px=size_px,
            roi=region,
            ignore=ignored,
        )
    except ValueError as exc:  # the one cross-option rule: max area >= min area
        raise InputError(str(exc), where="max_area_px") from exc
    library = _open_output(out, masks_dir)
    sequence = open_frames(frames, every=every)
    labels = read_labels_csv(labels_csv, sequence.names) if labels_csv is not None else None
    if headings_csv is not None and (one_heading is not None or labels is not None):
        raise InputError("give one of --heading, --headings and --labels", where="--headings")
    if one_heading is None and headings_csv is None and labels is None:
        raise InputError(
            "give --heading DEG, --headings CSV or --labels CSV with headings", where="--heading"
        )
    if headings_csv is not None:
        if track:
            raise InputError("--track needs --heading or --labels, not --headings", where="--track")
        if robot_count != 1:
            raise InputError(
                "--headings is per frame: use --labels with --robots", where="--headings"
            )
        plan = HeadingPlan(per_frame=read_headings_csv(headings_csv, sequence.names))
    else:
        plan = HeadingPlan(
            heading_deg=None if one_heading is None else check_heading(one_heading),
            track=track,
            from_labels=labels is not None,
        )
    model = BackgroundModel.fit(load_backgrounds(backgrounds))
    click.echo(
        f"background: {len(backgrounds)} frames, measured noise {model.noise_sigma:.2f} DN "
        f"(threshold {params.noise_k:g} sigma)"
    )
    run = auto_crop(
        model,
        sequence,
        robot_type=robot_type,
        identity=one_identity,
        headings=plan,
        params=params,
        tags=tag_map,
        labels=labels,
    )
    _finish(run, library, replace, masks_dir)


def _one(values: tuple[Any, ...], option: str) -> Any:
    if len(values) != 1:
        raise InputError(f"give it once here, not {len(values)} times", where=option)
    return values[0]


def _robots(text: str) -> int | None:
    """``--robots``: a count >= 1 or ``auto`` (None)."""
    if text.strip().lower() == "auto":
        return None
    try:
        count = int(text)
    except ValueError:
        raise InputError(
            f"must be a number of robots or 'auto', got {text!r}", where="--robots"
        ) from None
    if count < 1:
        raise InputError(f"must be 1 or more, or 'auto', got {count}", where="--robots")
    return count


def _roi(text: str | None) -> tuple[int, int, int, int] | None:
    """``--roi X,Y,W,H`` in pixels."""
    if text is None:
        return None
    parts = text.split(",")
    try:
        x, y, w, h = (int(v) for v in parts)
    except ValueError:
        raise InputError(f"expected X,Y,W,H in whole pixels, got {text!r}", where="--roi") from None
    if x < 0 or y < 0 or w < 1 or h < 1:
        raise InputError(f"expected X, Y >= 0 and W, H >= 1, got {text!r}", where="--roi")
    return x, y, w, h


@crop.command("manual", cls=_GreedyCommand)
@click.option(
    "--mask",
    "mask",
    required=True,
    multiple=True,
    type=click.Path(path_type=Path),
    metavar="MASK",
    help="Mask PNG of the frames' size: nonzero (or alpha) = robot; repeat for several robots.",
)
@click.option(
    "--mask-labels",
    is_flag=True,
    help="Each --mask is a label image: 0 = floor, each other grey value one robot.",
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
    mask: tuple[Path, ...],
    mask_labels: bool,
    frames: tuple[Path, ...],
    robot_type: str,
    identity: tuple[str, ...],
    heading: tuple[float, ...],
    out: Path,
    masks_dir: Path | None,
    tags: tuple[str, ...],
    every: int,
    replace: bool,
    moved_fraction: float,
) -> None:
    """Crop still robots from frames with hand-painted masks (one per robot)."""
    from robcompose.crops import (
        ManualCropParams,
        load_label_masks,
        load_mask,
        manual_crop,
        open_frames,
        parse_tags,
    )
    from robcompose.crops.sequence import check_heading

    tag_map = parse_tags(tags)
    if not heading:
        raise InputError("the robot's heading in the frames is required", where="--heading")
    heads = [check_heading(h) for h in heading]
    masks, names = [], []
    for path in mask:
        found = load_label_masks(path) if mask_labels else [load_mask(path)]
        masks += found
        names += [str(path)] * len(found)
    for values, option in ((heads, "--heading"), (identity, "--identity")):
        if len(values) not in (1, len(masks)):
            raise InputError(
                f"given {len(values)} times for {len(masks)} masks: give it once, or once per "
                "mask (label images: in ascending label order)",
                where=option,
            )
    library = _open_output(out, masks_dir)
    sequence = open_frames(frames, every=every)
    run = manual_crop(
        masks,
        sequence,
        robot_type=robot_type,
        identity=list(identity),
        heading_deg=heads,
        params=ManualCropParams(moved_fraction=moved_fraction),
        tags=tag_map,
        mask_name=names,
    )
    _finish(run, library, replace, masks_dir)


@crop.command("align")
@click.argument("library_path", metavar="LIBRARY", type=click.Path(path_type=Path))
@click.option("--crop", "crop_ids", multiple=True, help="Id of the crop to correct (repeatable).")
@click.option(
    "--heading",
    type=float,
    default=None,
    help="The robot's true heading in its source frame (deg).",
)
@click.option(
    "--from-reference",
    is_flag=True,
    help="Find the heading by registration against the other aligned crops of the type.",
)
@click.option(
    "--type",
    "robot_type",
    default=None,
    help="With --from-reference and no --crop: every crop of this type.",
)
@click.option("--identity", default=None, help="With --type: only this identity.")
def crop_align_command(
    library_path: Path,
    crop_ids: tuple[str, ...],
    heading: float | None,
    from_reference: bool,
    robot_type: str | None,
    identity: str | None,
) -> None:
    """Correct crop headings (given, or by registration) and re-rotate them to +x."""
    from robcompose.crops import align_from_reference, load_library, realign_crop

    library = load_library(library_path)
    if not from_reference:
        if heading is None:
            raise InputError("give --heading DEG, or --from-reference", where="--heading")
        crop_id = _one(crop_ids, "--crop")
        old = library.get(crop_id).source_heading_deg
        record = realign_crop(library, crop_id, heading)
        click.echo(
            f"{record.id}: source heading {old:g} -> {record.source_heading_deg:g} deg; "
            f"crop now {record.width}x{record.height}"
        )
        return
    if heading is not None:
        raise InputError("give either --heading or --from-reference", where="--heading")
    if crop_ids and robot_type is not None:
        raise InputError("give either --crop IDs or --type", where="--type")
    if crop_ids:
        targets = [library.get(c).id for c in crop_ids]
    elif robot_type is not None:
        targets = [r.id for r in library.select(robot_type, identity)]
        if not targets:
            raise InputError(f"no crop of type {robot_type!r} in {library_path}", where="--type")
    else:
        raise InputError("give --crop ID (repeatable) or --type T", where="--crop")
    # The crops being corrected are no reference for each other when named by --crop.
    others = tuple(targets) if crop_ids else ()
    refused = 0
    for crop_id in targets:
        old = library.get(crop_id).source_heading_deg
        suggestion, aligned = align_from_reference(library, crop_id, exclude=others)
        if aligned is None:
            refused += 1
            choices = ", ".join(f"{c:g}" for c in suggestion.candidates)
            click.echo(f"{crop_id}: not changed: {suggestion.reason} (candidates {choices} deg)")
            continue
        click.echo(
            f"{crop_id}: source heading {old:g} -> {aligned.source_heading_deg:.1f} deg "
            f"(confidence {suggestion.confidence:.2f}; {suggestion.reason})"
        )
    click.echo(f"aligned {len(targets) - refused} of {len(targets)} crops; refused {refused}")


@crop.command("import")
@click.argument("source", metavar="SOURCE", type=click.Path(path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Crop library folder.")
@click.option(
    "--csv",
    "csv_path",
    type=click.Path(path_type=Path),
    default=None,
    help="CSV 'file' + any of 'type,identity,heading_deg' (COCO: file = annotation id).",
)
@click.option("--images", type=click.Path(path_type=Path), default=None, help="COCO: image folder.")
@click.option("--type", "robot_type", default=None, help="Type of crops the CSV/COCO leaves open.")
@click.option("--identity", default=None, help="Identity of crops the CSV/COCO leaves open.")
@click.option("--heading", type=float, default=None, help="Heading of crops left open (deg).")
@click.option("--tag", "tags", multiple=True, metavar="KEY=VALUE", help="Free tag (repeatable).")
def crop_import_command(
    source: Path,
    out: Path,
    csv_path: Path | None,
    images: Path | None,
    robot_type: str | None,
    identity: str | None,
    heading: float | None,
    tags: tuple[str, ...],
) -> None:
    """Import crops made elsewhere: RGBA cut-outs, image+mask pairs, or a COCO file."""
    from robcompose.crops import (
        CropLibrary,
        ImportLabel,
        import_coco,
        import_folder,
        parse_tags,
        read_import_csv,
    )
    from robcompose.crops.sequence import check_heading

    tag_map = parse_tags(tags)
    defaults = ImportLabel(
        robot_type, identity, None if heading is None else check_heading(heading)
    )
    labels = read_import_csv(csv_path) if csv_path is not None else None
    library = CropLibrary.open(out, create=True)
    if source.suffix.lower() == ".json":
        crops = import_coco(source, images=images, labels=labels, defaults=defaults, tags=tag_map)
    else:
        if images is not None:
            raise InputError("only for a COCO .json source", where="--images")
        crops = import_folder(source, labels=labels, defaults=defaults, tags=tag_map)
    records = library.add(crops)
    click.echo(f"imported {len(records)} crops into {library.root} (method imported)")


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
