"""Training and evaluation loops for both stages (needs the ``[train]`` extra).

A run folder holds ``config.json`` (model config + training options), ``last.pt`` (after
every epoch), ``best.pt`` (the epoch with the best validation score: stage 1 mAP@0.5, stage 2
identity accuracy minus heading MAE / 360), and ``metrics.json``: a list with one object per
epoch (``epoch``, ``steps``, ``train_loss``, ``val`` metrics when the dataset has the
validation split), rewritten after each epoch.

Randomness: model initialisation, dropout and the sampler draw from torch generators seeded
from ``seed`` inside ``torch.random.fork_rng``, so a run is reproducible and the caller's
global torch state is left as it was; augmentation uses albumentations pipelines seeded
from ``seed``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader
from tqdm import tqdm

from robcompose.dataset import annotation_file
from robcompose.errors import InputError, OutputError
from robcompose.images import write_bytes_atomic
from robcompose.train.augment import apply_stage2, stage1_transform, stage2_transform
from robcompose.train.datasets import (
    CocoDetection,
    Stage2Crops,
    detection_collate,
    read_classes,
    stage2_export_options,
    stage2_folder,
)
from robcompose.train.metrics import evaluate_detections, heading_errors, stage2_metrics
from robcompose.train.models import (
    HeadingMode,
    Stage1Arch,
    Stage1Config,
    Stage2Config,
    build_stage1,
    build_stage2,
    decode_heading,
    save_checkpoint,
    stage2_loss,
)


@dataclass(frozen=True)
class TrainOptions:
    """Loop settings (paper defaults: stage 1 RMSprop 0.004, batch 16; stage 2 Adam 0.0004,
    batch 32). ``max_steps`` caps optimizer steps per epoch (tests, smoke runs)."""

    epochs: int = 25
    batch_size: int = 32
    lr: float = 4e-4
    seed: int = 0
    device: str = "cpu"
    max_steps: int | None = None
    train_split: str = "train"
    val_split: str | None = "val"
    progress: bool = True
    augment: bool = True
    lr_drop_steps: tuple[int, ...] = ()
    """Global steps after which the learning rate is multiplied by 0.1 (the paper's stage 1:
    0.004 -> 0.0004 after 15k steps)."""
    workers: int = 0
    """DataLoader worker processes (0: load in the main process)."""


def pick_device(name: str | None) -> str:
    """``name`` or CUDA when present, else CPU."""
    if name:
        return name
    return "cuda" if torch.cuda.is_available() else "cpu"


def _prepare_out(out_dir: Path) -> None:
    if (out_dir / "metrics.json").exists():
        raise OutputError(
            "run folder already holds a run (metrics.json); pick another", where=out_dir
        )
    out_dir.mkdir(parents=True, exist_ok=True)


def _write_json(path: Path, data: Any) -> None:
    write_bytes_atomic(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def _steps(loader: DataLoader[Any], max_steps: int | None) -> Iterator[Any]:
    for i, batch in enumerate(loader):
        if max_steps is not None and i >= max_steps:
            return
        yield batch


def _reseed_worker(worker_id: int) -> None:
    """Give each loader worker its own augmentation stream.

    Workers start with copies of the same seeded albumentations pipeline, so without this
    they would draw identical augmentations. torch derives ``info.seed`` from the loader's
    seeded generator, per worker and epoch, so runs stay reproducible.
    """
    info = torch.utils.data.get_worker_info()
    if info is None:
        return
    transform = getattr(info.dataset, "transform", None)
    pipeline: Any = getattr(transform, "pipeline", transform)
    if hasattr(pipeline, "set_random_seed"):
        pipeline.set_random_seed(info.seed % 2**32)


def _loader(dataset: Any, opts: TrainOptions, collate: Any = None) -> DataLoader[Any]:
    return DataLoader(
        dataset,
        batch_size=opts.batch_size,
        shuffle=True,
        collate_fn=collate,
        # Batch norm needs 2+ samples: never end an epoch on a batch of one.
        drop_last=len(dataset) > opts.batch_size,
        generator=torch.Generator().manual_seed(opts.seed),
        num_workers=opts.workers,
        worker_init_fn=_reseed_worker if opts.workers else None,
    )


class Stage2Augment:
    """Picklable ``(image, heading) -> (image, heading)`` over a stage-2 pipeline."""

    def __init__(self, pipeline: Any) -> None:
        self.pipeline = pipeline

    def __call__(self, image: np.ndarray, heading_deg: float) -> tuple[np.ndarray, float]:
        return apply_stage2(self.pipeline, image, heading_deg)


def _optional_val(make: Any, split: str | None, marker: Path | None) -> Any:
    """The validation dataset, or None when the dataset has no such split (``marker``, its
    index file, is absent). A split that exists but is malformed is an error, never skipped."""
    if split is None or marker is None or not marker.is_file():
        return None
    return make(split)


# --------------------------------------------------------------------------------------------
# Stage 2
# --------------------------------------------------------------------------------------------


def _train_epochs(
    model: nn.Module,
    config: Any,
    optimizer: torch.optim.Optimizer,
    schedule: torch.optim.lr_scheduler.LRScheduler,
    loader: DataLoader[Any],
    opts: TrainOptions,
    out: Path,
    desc: str,
    batch_loss: Callable[[Any], torch.Tensor],
    validate: Callable[[float], tuple[dict[str, Any], float]] | None,
) -> list[dict[str, Any]]:
    """The epoch loop both stages share: ``batch_loss`` turns one loader batch into the loss
    to step on; ``validate`` (None without a validation set) takes the default score (minus
    the mean training loss) and returns the validation metrics and the epoch's score. Writes
    ``last.pt``, ``best.pt`` (highest score) and ``metrics.json`` after every epoch."""
    history: list[dict[str, Any]] = []
    best = -math.inf
    for epoch in range(1, opts.epochs + 1):
        model.train()
        losses: list[float] = []
        bar = tqdm(
            _steps(loader, opts.max_steps),
            desc=f"{desc} epoch {epoch}",
            disable=not opts.progress,
            leave=False,
            total=min(len(loader), opts.max_steps or len(loader)),
        )
        for batch in bar:
            loss = batch_loss(batch)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            schedule.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{losses[-1]:.3f}")
        record: dict[str, Any] = {
            "epoch": epoch,
            "steps": len(losses),
            "train_loss": float(np.mean(losses)) if losses else None,
            "step_losses": losses,
            "lr": float(optimizer.param_groups[0]["lr"]),
        }
        score = -float(np.mean(losses)) if losses else -math.inf
        if validate is not None:
            record["val"], score = validate(score)
        history.append(record)
        save_checkpoint(out / "last.pt", model, config, epoch=epoch)
        if score > best:
            best = score
            save_checkpoint(out / "best.pt", model, config, epoch=epoch)
        _write_json(out / "metrics.json", history)
    return history


@torch.no_grad()
def predict_stage2(
    model: nn.Module, config: Stage2Config, images: torch.Tensor
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Identity index, identity probability, heading degrees and heading confidence per crop.

    ``images``: ``(N, 3, S, S)`` float32 in [0, 1]. Heading confidence: the probability mass
    within the decode window (bins) or the length of ``(cos, sin)`` (regression).
    """
    out = model(images)
    probs = torch.softmax(out["identity"], dim=1)
    score, identity = probs.max(dim=1)
    heading = decode_heading(out["heading"], config.heading, config.decode_window)
    if config.heading == "bins":
        hp = torch.softmax(out["heading"], dim=1).cpu().numpy()
        k = hp.argmax(axis=1)
        offsets = np.arange(-config.decode_window, config.decode_window + 1)
        idx = (k[:, None] + offsets[None, :]) % hp.shape[1]
        heading_conf = np.take_along_axis(hp, idx, axis=1).sum(axis=1)
    else:
        heading_conf = torch.linalg.vector_norm(out["heading"], dim=1).cpu().numpy()
    return identity.cpu().numpy(), score.cpu().numpy(), heading, heading_conf


def evaluate_stage2(
    model: nn.Module,
    config: Stage2Config,
    dataset: Stage2Crops,
    *,
    batch_size: int = 64,
    device: str = "cpu",
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """Identity accuracy and heading MAE on a crop set; also the raw arrays (for plots)."""
    model.eval()
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    pred_id, true_id, pred_h, true_h = [], [], [], []
    for images, target in loader:
        ident, _, heading, _ = predict_stage2(model, config, images.to(device))
        pred_id.append(ident)
        pred_h.append(heading)
        true_id.append(target["identity"].numpy())
        true_h.append(target["heading_deg"].numpy().astype(np.float64))
    if not pred_id:
        raise InputError("crop set is empty", where=dataset.folder / "index.jsonl")
    arrays = {
        "pred_identity": np.concatenate(pred_id),
        "true_identity": np.concatenate(true_id),
        "pred_heading": np.concatenate(pred_h),
        "true_heading": np.concatenate(true_h),
    }
    metrics = stage2_metrics(
        arrays["pred_identity"],
        arrays["true_identity"],
        arrays["pred_heading"],
        arrays["true_heading"],
    )
    return metrics, arrays


def train_stage2(
    dataset_root: str | Path,
    robot_type: str,
    out_dir: str | Path,
    *,
    alpha: float = 0.5,
    heading: HeadingMode = "bins",
    weights: str | Path | None = None,
    options: TrainOptions | None = None,
    flips: bool = False,
) -> list[dict[str, Any]]:
    """Train one type's stage-2 network on ``stage2/<type>/<train split>``; returns the
    per-epoch metrics (also in ``out_dir/metrics.json``) with each step's loss under
    ``step_losses``."""
    opts = options or TrainOptions()
    out = Path(out_dir)
    identities = tuple(read_classes(dataset_root, robot_type))
    # The export settings that define the crop travel with the model, so inference cuts
    # detections exactly as these crops were cut (size, padding colour, centred window).
    export = stage2_export_options(dataset_root)
    size = int(export.size)
    aug = stage2_transform(opts.seed, flips=flips, fill=export.pad_color) if opts.augment else None
    train_set = Stage2Crops(
        dataset_root,
        robot_type,
        opts.train_split,
        transform=None if aug is None else Stage2Augment(aug),
        size=size,
    )
    val_index = None
    if opts.val_split is not None:
        val_index = stage2_folder(dataset_root, robot_type) / opts.val_split / "index.jsonl"
    val_set = _optional_val(
        lambda s: Stage2Crops(dataset_root, robot_type, s, size=size), opts.val_split, val_index
    )
    if len(train_set) < 2:
        raise InputError("need at least 2 training crops", where=train_set.folder)
    _first = train_set[0]  # a crop of another size than the manifest's fails here, early
    config = Stage2Config(
        robot_type,
        identities,
        alpha,
        heading,
        size,
        pad_rgb=export.pad_color,
        jitter_range=export.jitter_range,
    )
    _prepare_out(out)
    _write_json(
        out / "config.json",
        {
            "model": config.to_json(),
            "train": vars_of(opts),
            "dataset": str(dataset_root),
            "flips": flips,
        },
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(opts.seed)  # scoped: init + dropout of this run only
        model = build_stage2(config, weights).to(opts.device)
        optimizer = torch.optim.Adam(model.parameters(), lr=opts.lr)
        schedule = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(opts.lr_drop_steps), 0.1)
        loader = _loader(train_set, opts)

        def batch_loss(batch: Any) -> torch.Tensor:
            images, target = batch
            target = {k: v.to(opts.device) for k, v in target.items()}
            output = model(images.to(opts.device))
            loss, _parts = stage2_loss(output, target, heading)
            return loss

        def validate(_score: float) -> tuple[dict[str, Any], float]:
            val, _ = evaluate_stage2(model, config, val_set, device=opts.device)
            return val, val["identity_accuracy"] - val["heading_mae_deg"] / 360.0

        history = _train_epochs(
            model,
            config,
            optimizer,
            schedule,
            loader,
            opts,
            out,
            f"stage2 {robot_type}",
            batch_loss,
            validate if val_set is not None and len(val_set) else None,
        )
    return history


# --------------------------------------------------------------------------------------------
# Stage 1
# --------------------------------------------------------------------------------------------


@torch.no_grad()
def detect(
    model: nn.Module,
    config: Stage1Config,
    images: Iterable[torch.Tensor],
    scales: Iterable[tuple[float, float]],
) -> list[dict[str, np.ndarray]]:
    """Run the detector on resized frames; boxes come back as XYXY in *original* pixels.

    ``scales``: per frame the (x, y) factor from original to resized pixels.
    """
    model.eval()
    outputs = model(list(images))
    result = []
    for out, (sx, sy) in zip(outputs, scales, strict=True):
        boxes = out["boxes"].cpu().numpy().astype(np.float64) / np.array([sx, sy, sx, sy])
        result.append(
            {
                "boxes": boxes,
                "labels": out["labels"].cpu().numpy(),
                "scores": out["scores"].cpu().numpy().astype(np.float64),
            }
        )
    return result


def evaluate_stage1(
    model: nn.Module,
    config: Stage1Config,
    dataset: CocoDetection,
    *,
    device: str = "cpu",
    batch_size: int = 8,
) -> tuple[dict[str, Any], Any]:
    """VOC 2010 mAP@0.5 of the detector on a COCO split (boxes compared in original pixels)."""
    detections = []
    for start in range(0, len(dataset), batch_size):
        idx = list(range(start, min(start + batch_size, len(dataset))))
        frames, scales = [], []
        for i in idx:
            image, scale = dataset.load_resized(i)
            frames.append(
                torch.from_numpy(image.transpose(2, 0, 1).copy()).float().div(255).to(device)
            )
            scales.append(scale)
        for i, det in zip(idx, detect(model, config, frames, scales), strict=True):
            image_id = dataset.images[i]["id"]
            for box, label, score in zip(det["boxes"], det["labels"], det["scores"], strict=True):
                x0, y0, x1, y1 = (float(v) for v in box)
                detections.append(
                    {
                        "image_id": image_id,
                        "category_id": int(label),
                        "bbox": [x0, y0, x1 - x0, y1 - y0],
                        "score": float(score),
                    }
                )
    result = evaluate_detections(dataset.coco, detections)
    return result.to_json(), result


def train_stage1(
    dataset_root: str | Path,
    out_dir: str | Path,
    *,
    arch: Stage1Arch = "ssd_mobilenet_v2",
    alpha: float = 1.0,
    input_size: tuple[int, int] = (400, 300),
    min_scale: float = 0.2,
    weights: str | Path | None = None,
    options: TrainOptions | None = None,
) -> list[dict[str, Any]]:
    """Train the detector on ``annotations/instances_<train split>.json``; returns the
    per-epoch metrics (also in ``out_dir/metrics.json``)."""
    opts = options or TrainOptions(batch_size=16, lr=4e-3)
    out = Path(out_dir)
    if arch == "ssdlite320_mobilenet_v3_large":
        input_size = (320, 320)
    aug = stage1_transform(opts.seed) if opts.augment else None
    train_set = CocoDetection(dataset_root, opts.train_split, size=input_size, transform=aug)
    val_file = None
    if opts.val_split is not None:
        val_file = annotation_file(dataset_root, opts.val_split)
    val_set = _optional_val(
        lambda s: CocoDetection(dataset_root, s, size=input_size), opts.val_split, val_file
    )
    if len(train_set) < 2:
        raise InputError(
            "need at least 2 training frames", where=Path(dataset_root) / "annotations"
        )
    config = Stage1Config(tuple(train_set.categories), arch, alpha, input_size, min_scale=min_scale)
    _prepare_out(out)
    _write_json(
        out / "config.json",
        {"model": config.to_json(), "train": vars_of(opts), "dataset": str(dataset_root)},
    )
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(opts.seed)
        model = build_stage1(config, weights).to(opts.device)
        optimizer = torch.optim.RMSprop(
            model.parameters(), lr=opts.lr, alpha=0.9, momentum=0.9, eps=1.0
        )
        schedule = torch.optim.lr_scheduler.MultiStepLR(optimizer, list(opts.lr_drop_steps), 0.1)
        loader = _loader(train_set, opts, detection_collate)

        def batch_loss(batch: Any) -> torch.Tensor:
            images, targets = batch
            images = [im.to(opts.device) for im in images]
            targets = [{k: v.to(opts.device) for k, v in t.items()} for t in targets]
            parts = model(images, targets)
            return parts["bbox_regression"] + parts["classification"]

        def validate(score: float) -> tuple[dict[str, Any], float]:
            val, _ = evaluate_stage1(model, config, val_set, device=opts.device)
            return val, val["map"] if val["map"] is not None else score

        history = _train_epochs(
            model,
            config,
            optimizer,
            schedule,
            loader,
            opts,
            out,
            "stage1",
            batch_loss,
            validate if val_set is not None and len(val_set) else None,
        )
    return history


def vars_of(opts: TrainOptions) -> dict[str, Any]:
    return {k: getattr(opts, k) for k in opts.__dataclass_fields__}


def heading_error_array(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Per-crop heading errors (degrees) from :func:`evaluate_stage2`'s arrays."""
    return heading_errors(arrays["pred_heading"], arrays["true_heading"])
