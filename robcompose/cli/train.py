"""``robcompose train stage1|stage2``, ``evaluate`` and ``localize``."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from robcompose.errors import OptionalDependencyError

if TYPE_CHECKING:
    pass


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


@click.group("train")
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


@click.command("evaluate")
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


@click.command("localize")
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
