"""The ``robcompose`` command line: parse, call the public API, report.

Errors a user can cause print as one line ``error: <where>: <message>`` and exit 1;
``robcompose --debug ...`` re-raises them with the full traceback instead.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from robcompose import __version__
from robcompose.errors import OptionalDependencyError, RobcomposeError

if TYPE_CHECKING:
    from robcompose.crops import CropLibrary, CropRun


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
    no_progress: bool,
) -> None:
    """Generate the dataset of RECIPE (YAML): images, COCO annotations, manifest.json."""
    from robcompose.pipeline import generate
    from robcompose.recipe import load_recipe

    recipe = load_recipe(recipe_path, check_assets=False)  # generate() checks the assets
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


# ---- calibrate: floor homography for perspective-aware placement (docs/realism.md) --------


@cli.command("calibrate")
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


# ---- app: the web workbench (apps/workbench) ---------------------------------------------


@cli.command("app")
@click.option(
    "--project",
    "project_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("workbench-project"),
    show_default=True,
    help="Project folder holding uploads, masks, the crop library, recipes and previews.",
)
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", type=click.IntRange(0, 65535), default=None, help="Port (default: free).")
@click.option(
    "--max-upload-mb",
    type=click.IntRange(1, 4096),
    default=50,
    show_default=True,
    help="Largest accepted upload, in MiB.",
)
def app_command(project_dir: Path, host: str, port: int | None, max_upload_mb: int) -> None:
    """Start the web workbench (cropping, heading alignment, recipe preview) on HOST:PORT."""
    import importlib.util

    if importlib.util.find_spec("gradio") is None:
        raise OptionalDependencyError("gradio", "app", "robcompose app")
    from apps.workbench.app import launch
    from apps.workbench.project import Project

    project = Project.open(project_dir, max_upload_bytes=max_upload_mb * 1024 * 1024)
    launch(project, host=host, port=port)


# ---- export: more formats for an existing dataset ----------------------------------------


@cli.command("export")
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


# ---- train: adapters for the paper's two networks (robcompose[train]) ---------------------


def _require_train() -> None:
    """torch, torchvision and albumentations, or a one-line install hint (exit 1)."""
    import importlib.util

    import robcompose.train  # noqa: F401  (keeps albumentations offline)

    for package in ("torch", "torchvision", "albumentations", "matplotlib"):
        try:
            found = importlib.util.find_spec(package) is not None
        except (ImportError, ValueError):  # ValueError: sys.modules[package] is None
            found = False
        if not found:
            raise OptionalDependencyError(package, "train", "robcompose train")


def _parse_stage2_runs(values: Sequence[str]) -> dict[str, Path]:
    runs: dict[str, Path] = {}
    for value in values:
        robot_type, sep, run = value.partition("=")
        if not sep or not robot_type or not run:
            raise click.BadParameter(f"expected TYPE=RUN, got {value!r}", param_hint="--stage2")
        runs[robot_type] = Path(run)
    return runs


def _train_options(**kw: Any) -> Any:
    from robcompose.train.engine import TrainOptions, pick_device

    return TrainOptions(
        epochs=int(kw["epochs"]),
        batch_size=int(kw["batch"]),
        lr=float(kw["lr"]),
        seed=int(kw["seed"]),
        device=pick_device(kw["device"]),
        max_steps=kw["max_steps"],
        progress=not kw["no_progress"],
        augment=not kw["no_augment"],
        lr_drop_steps=tuple(sorted(kw["lr_drop_step"])),
        workers=int(kw["workers"]),
    )


def _common_train_options(f: Callable[..., Any]) -> Callable[..., Any]:
    for option in reversed(
        [
            click.argument("dataset", type=click.Path(path_type=Path)),
            click.option("--epochs", type=click.IntRange(min=1), default=25, show_default=True),
            click.option(
                "--lr",
                type=click.FloatRange(min=0, min_open=True),
                default=None,
                help="Learning rate (stage 1: RMSprop 0.004; stage 2: Adam 0.0004).",
            ),
            click.option(
                "--weights",
                type=click.Path(path_type=Path),
                default=None,
                help="Local weights file (checkpoint or state dict) to start from.",
            ),
            click.option(
                "--lr-drop-step",
                type=click.IntRange(min=1),
                multiple=True,
                help="Step after which the learning rate drops 10x (repeatable).",
            ),
            click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True),
            click.option(
                "--device", default=None, help="cpu, cuda, ... (default: CUDA if present)."
            ),
            click.option(
                "--max-steps",
                type=click.IntRange(min=1),
                default=None,
                help="Cap on optimizer steps per epoch.",
            ),
            click.option(
                "--workers",
                type=click.IntRange(min=0),
                default=0,
                show_default=True,
                help="Data-loading worker processes.",
            ),
            click.option("--no-augment", is_flag=True, help="Train without augmentation."),
            click.option("--no-progress", is_flag=True, help="Hide the progress bar."),
            click.option(
                "--out",
                "out_dir",
                type=click.Path(file_okay=False, path_type=Path),
                required=True,
                help="Run folder (checkpoints, metrics.json).",
            ),
        ]
    ):
        f = option(f)
    return f


def _alpha_option(*, default: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--alpha`` of both train commands; only the default differs between the stages."""
    return click.option(
        "--alpha",
        type=click.Choice(["0.25", "0.5", "0.75", "1.0"]),
        default=default,
        show_default=True,
        help="MobileNetV2 width multiplier.",
    )


@cli.group("train")
def train_group() -> None:
    """Train the paper's networks on a robcompose dataset (needs robcompose[train])."""


@train_group.command("stage1")
@_common_train_options
@click.option("--batch", type=click.IntRange(min=2), default=16, show_default=True)
@_alpha_option(default="1.0")
@click.option(
    "--arch",
    type=click.Choice(["ssd_mobilenet_v2", "ssdlite320_mobilenet_v3_large"]),
    default="ssd_mobilenet_v2",
    show_default=True,
)
@click.option("--input-size", default="400x300", show_default=True, help="WIDTHxHEIGHT.")
@click.option(
    "--min-scale",
    type=click.FloatRange(0.01, 0.9),
    default=0.2,
    show_default=True,
    help="Smallest default box, fraction of the input (smaller for tiny robots).",
)
def train_stage1_command(**kw: Any) -> None:
    """Stage 1: SSD + MobileNetV2 robot detector on annotations/instances_train.json."""
    _require_train()
    from robcompose.train.engine import train_stage1

    try:
        w, h = (int(v) for v in str(kw["input_size"]).lower().split("x"))
    except ValueError:
        raise click.BadParameter("expected WIDTHxHEIGHT", param_hint="--input-size") from None
    kw["lr"] = 4e-3 if kw["lr"] is None else kw["lr"]
    history = train_stage1(
        kw["dataset"],
        kw["out_dir"],
        arch=kw["arch"],
        alpha=float(kw["alpha"]),
        input_size=(w, h),
        min_scale=float(kw["min_scale"]),
        weights=kw["weights"],
        options=_train_options(**kw),
    )
    last = history[-1]
    click.echo(
        f"stage 1: {len(history)} epochs, last train loss {last['train_loss']:.4f}, "
        f"val {last.get('val', {}).get('map')} -> {kw['out_dir']}"
    )


@train_group.command("stage2")
@_common_train_options
@click.option("--type", "robot_type", required=True, help="Robot type (stage2/<type>/).")
@click.option("--batch", type=click.IntRange(min=2), default=32, show_default=True)
@_alpha_option(default="0.5")
@click.option(
    "--heading",
    type=click.Choice(["bins", "regression"]),
    default="bins",
    show_default=True,
    help="360 one-degree bins or (cos, sin) regression.",
)
@click.option("--flips", is_flag=True, help="Also flip crops (off: mirrored markers do not exist).")
def train_stage2_command(**kw: Any) -> None:
    """Stage 2: one type's identity + heading MobileNetV2 on stage2/<type>/train."""
    _require_train()
    from robcompose.train.engine import train_stage2

    kw["lr"] = 4e-4 if kw["lr"] is None else kw["lr"]
    history = train_stage2(
        kw["dataset"],
        str(kw["robot_type"]),
        kw["out_dir"],
        alpha=float(kw["alpha"]),
        heading=kw["heading"],
        weights=kw["weights"],
        options=_train_options(**kw),
        flips=bool(kw["flips"]),
    )
    last = history[-1]
    click.echo(
        f"stage 2 {kw['robot_type']}: {len(history)} epochs, last train loss "
        f"{last['train_loss']:.4f}, val {last.get('val')} -> {kw['out_dir']}"
    )


@cli.command("evaluate")
@click.argument("model", type=click.Path(path_type=Path))
@click.argument("dataset", type=click.Path(path_type=Path))
@click.option("--split", default="val", show_default=True)
@click.option(
    "--two-stage",
    is_flag=True,
    help="MODEL is a stage-1 run (with --stage2) or a localize results .jsonl.",
)
@click.option("--stage2", "stage2_runs", multiple=True, metavar="TYPE=RUN")
@click.option(
    "--score-threshold",
    type=click.FloatRange(0, 1),
    default=0.01,
    show_default=True,
    help="Two-stage: detections kept by stage 1 (low: mAP integrates over all scores).",
)
@click.option("--device", default=None)
@click.option(
    "--out",
    "out_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="Where eval.json/eval.png go (default: the run folder).",
)
def evaluate_command(
    model: Path,
    dataset: Path,
    split: str,
    two_stage: bool,
    stage2_runs: tuple[str, ...],
    score_threshold: float,
    device: str | None,
    out_dir: Path | None,
) -> None:
    """Paper metrics: stage 1 VOC mAP@0.5, stage 2 accuracy + heading MAE, or Table III."""
    _require_train()
    from robcompose.train import evaluate as ev
    from robcompose.train.engine import pick_device

    dev = pick_device(device)
    out = out_dir or (model if model.is_dir() else model.parent)
    if two_stage:
        if model.suffix == ".jsonl":
            frames = ev.read_results(model)
        else:
            from robcompose.train.localize import Localizer

            localizer = Localizer.from_runs(
                model, _parse_stage2_runs(stage2_runs), device=dev, score_threshold=score_threshold
            )
            frames = ev.localize_split(localizer, dataset, split)
        report = ev.evaluate_two_stage_results(frames, dataset, split, out)
        click.echo(
            f"two-stage {split}: mAP@0.5 {report['map']}, heading MAE "
            f"{report['heading_mae_deg']} deg -> {out / 'eval.json'}"
        )
        return
    report = ev.evaluate_model(model, dataset, split, out, device=dev)
    if report["stage"] == "stage1":
        click.echo(f"stage 1 {split}: mAP@0.5 {report['map']} -> {out / 'eval.json'}")
    else:
        click.echo(
            f"stage 2 {report['type']} {split}: identity accuracy "
            f"{report['identity_accuracy']:.4f}, heading MAE "
            f"{report['heading_mae_deg']:.2f} deg -> {out / 'eval.json'}"
        )


@cli.command("localize")
@click.option("--stage1", "stage1_run", type=click.Path(path_type=Path), required=True)
@click.option("--stage2", "stage2_runs", multiple=True, metavar="TYPE=RUN")
@click.argument("images", nargs=-1, required=True, type=click.Path(path_type=Path))
@click.option(
    "--out",
    "out_path",
    type=click.Path(dir_okay=False, path_type=Path),
    required=True,
    help="results.jsonl: one line per frame with its robots and latency.",
)
@click.option("--draw", "draw_dir", type=click.Path(file_okay=False, path_type=Path), default=None)
@click.option("--score-threshold", type=click.FloatRange(0, 1), default=0.5, show_default=True)
@click.option("--device", default=None)
def localize_command(
    stage1_run: Path,
    stage2_runs: tuple[str, ...],
    images: tuple[Path, ...],
    out_path: Path,
    draw_dir: Path | None,
    score_threshold: float,
    device: str | None,
) -> None:
    """Two-stage inference: detect at low resolution, identify + heading at full resolution."""
    _require_train()
    import json

    from robcompose.images import read_image, write_bytes_atomic, write_image
    from robcompose.train.engine import pick_device
    from robcompose.train.localize import Localizer, draw_records

    localizer = Localizer.from_runs(
        stage1_run,
        _parse_stage2_runs(stage2_runs),
        device=pick_device(device),
        score_threshold=score_threshold,
    )
    frames = [read_image(p) for p in images]  # every input checked before any output
    lines, totals = [], {"stage1_ms": 0.0, "stage2_ms": 0.0, "total_ms": 0.0}
    for path, frame in zip(images, frames, strict=True):
        robots, latency = localizer(frame)
        lines.append(
            json.dumps(
                {"image": str(path), "robots": robots, "latency_ms": latency}, sort_keys=True
            )
        )
        totals = {k: totals[k] + latency[k] for k in totals}
        if draw_dir is not None:
            draw_dir.mkdir(parents=True, exist_ok=True)
            write_image(draw_dir / (path.stem + ".png"), draw_records(frame, robots))
    write_bytes_atomic(out_path, ("\n".join(lines) + "\n").encode())
    n = len(images)
    click.echo(
        f"{n} frames -> {out_path}; mean ms per frame: stage 1 {totals['stage1_ms'] / n:.1f}, "
        f"stage 2 {totals['stage2_ms'] / n:.1f}, total {totals['total_ms'] / n:.1f}"
    )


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
