"""``robcompose evaluate``: a trained network (or two-stage results) against a dataset split.

Writes ``eval.json`` (sorted keys) and ``eval.png`` (stage 1: PR curve per type; stage 2:
heading-error histogram; two-stage: PR curve per (type, identity) and the heading-error
histogram of the correctly detected robots) into the output folder.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.dataset import image_path, split_images_dir
from robcompose.errors import InputError
from robcompose.images import read_image, write_bytes_atomic
from robcompose.train.datasets import CocoDetection, Stage2Crops, load_coco
from robcompose.train.metrics import ClassCurve, evaluate_two_stage_details, heading_errors


def _write_json(path: Path, data: Any) -> None:
    write_bytes_atomic(path, (json.dumps(data, indent=2, sort_keys=True) + "\n").encode())


def _plot(path: Path, curves: Sequence[ClassCurve], errors: np.ndarray | None, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (1 if curves else 0) + (1 if errors is not None else 0)
    fig, axes = plt.subplots(1, max(panels, 1), figsize=(5 * max(panels, 1), 4), squeeze=False)
    k = 0
    if curves:
        ax = axes[0][k]
        for c in curves:
            if c.scores.size:
                # Raw curve from recall 0 (the first detection's precision holds there).
                ax.plot(
                    np.r_[0.0, c.recall],
                    np.r_[c.precision[0], c.precision],
                    drawstyle="steps-pre",
                    label=f"{c.name} AP={c.ap or 0:.3f}",
                )
        ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title=title)
        ax.legend(fontsize=7)
        k += 1
    if errors is not None:
        ax = axes[0][k]
        ax.hist(errors, bins=np.arange(0, 181, 5))
        ax.set(
            xlabel="heading error (deg, smallest angle)",
            ylabel="count",
            title=f"heading MAE {np.mean(errors) if errors.size else float('nan'):.2f} deg",
        )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def evaluate_model(
    model_path: Path, dataset: Path, split: str, out_dir: Path, *, device: str = "cpu"
) -> dict[str, Any]:
    """Stage 1: VOC mAP@0.5 per type; stage 2: identity accuracy and heading MAE."""
    from robcompose.train.engine import evaluate_stage1, evaluate_stage2
    from robcompose.train.models import Stage1Config, load_checkpoint

    model, config = load_checkpoint(model_path)
    model.to(device)
    out_dir.mkdir(parents=True, exist_ok=True)
    if isinstance(config, Stage1Config):
        data = CocoDetection(dataset, split, size=config.input_size)
        metrics, result = evaluate_stage1(model, config, data, device=device)
        report = {"stage": "stage1", "split": split, "dataset": str(dataset), **metrics}
        _plot(out_dir / "eval.png", result.curves, None, f"stage 1, {split}")
    else:
        crops = Stage2Crops(dataset, config.robot_type, split, size=config.input_size)
        metrics2, arrays = evaluate_stage2(model, config, crops, device=device)
        report = {
            "stage": "stage2",
            "type": config.robot_type,
            "split": split,
            "dataset": str(dataset),
            **metrics2,
        }
        errors = heading_errors(arrays["pred_heading"], arrays["true_heading"])
        _plot(out_dir / "eval.png", [], errors, "")
    _write_json(out_dir / "eval.json", report)
    return report


def read_results(path: Path) -> list[dict[str, Any]]:
    """Frames of a ``robcompose localize`` results file (one JSON object per line)."""
    if not path.is_file():
        raise InputError("results file not found", where=path)
    frames = []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if line.strip():
            try:
                frames.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise InputError(f"line {n}: not JSON ({exc.msg})", where=path) from exc
    return frames


def records_for_coco(
    frames: Sequence[Mapping[str, Any]], coco: Mapping[str, Any], images_root: Path
) -> list[dict[str, Any]]:
    """Attach COCO ``image_id`` to each robot record by the frame's image path.

    A frame matches the ground-truth image whose ``images_root / file_name`` is the same
    file; frames of other images are an error (they would silently count as nothing).
    """
    by_path = {(images_root / str(im["file_name"])).resolve(): im["id"] for im in coco["images"]}
    records = []
    for frame in frames:
        image_id = by_path.get(Path(str(frame["image"])).resolve())
        if image_id is None:
            raise InputError("frame is not an image of this split", where=frame["image"])
        for r in frame["robots"]:
            records.append({**r, "image_id": image_id})
    return records


def evaluate_two_stage_results(
    frames: Sequence[Mapping[str, Any]],
    dataset: Path,
    split: str,
    out_dir: Path,
    *,
    heading_min_score: float = 0.0,
) -> dict[str, Any]:
    """Table III (mAP over (type, identity), heading MAE of true positives) from results."""
    coco = load_coco(dataset, split)
    records = [
        r for r in records_for_coco(frames, coco, split_images_dir(dataset, split)) if r["identity"]
    ]
    report, result, errors = evaluate_two_stage_details(
        coco, records, heading_min_score=heading_min_score
    )
    latencies = [f["latency_ms"] for f in frames if "latency_ms" in f]
    if latencies:
        report["latency_ms"] = {k: float(np.mean([x[k] for x in latencies])) for k in latencies[0]}
    report.update({"stage": "two-stage", "split": split, "dataset": str(dataset)})
    out_dir.mkdir(parents=True, exist_ok=True)
    _write_json(out_dir / "eval.json", report)
    _plot(out_dir / "eval.png", result.curves, errors, f"two-stage, {split}")
    return report


def localize_split(localizer: Any, dataset: Path, split: str) -> list[dict[str, Any]]:
    """Run a :class:`~robcompose.train.localize.Localizer` over every frame of a split."""
    coco = load_coco(dataset, split)
    frames = []
    for im in sorted(coco["images"], key=lambda im: im["id"]):
        path = image_path(dataset, split, str(im["file_name"]))
        robots, latency = localizer(read_image(path))
        frames.append({"image": str(path), "robots": robots, "latency_ms": latency})
    return frames
