"""The paper's metrics, in numpy and pycocotools only (no torch).

- Stage 1: Pascal VOC 2010 average precision at IoU 0.5 per robot type and their mean
  (mAP@0.5). Detections are matched to ground truth by pycocotools' ``COCOeval`` at the single
  IoU threshold 0.5 (greedy by score; a detection takes the best-IoU ground-truth box not yet
  taken, ties at IoU = 0.5 count as a match; ``iscrowd``/``ignore`` ground truth neither
  counts nor penalises; a ground-truth box of zero size, an instance with no visible pixel,
  is no ground truth, as in every export but COCO). The precision/recall curve is then
  integrated exactly as VOC 2010 does ("all-point" interpolation): precision is made
  monotonically non-increasing from the right and summed over every recall step, instead
  of COCO's 101-point sampling.
- Stage 2: identity accuracy and heading mean absolute error (smallest angle difference,
  :func:`robcompose.geometry.heading_difference`, degrees).
- Whole framework (the paper's Table III): mAP@0.5 over (type, identity) classes, and heading
  MAE of the correctly detected robots (true positives of that matching).

Boxes are COCO ``[x, y, w, h]`` in pixels; pycocotools computes box IoU without the "+1"
pixel of the VOC devkit, which matches robcompose's pixel-corner frame.
"""

from __future__ import annotations

import contextlib
import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from robcompose.geometry import heading_difference

IOU_THRESHOLD = 0.5


def voc_all_point_ap(recall: ArrayLike, precision: ArrayLike) -> float:
    """VOC 2010 all-point interpolated AP of one precision/recall curve.

    ``recall``/``precision``: shape ``(D,)``, one point per detection in descending score
    order (cumulative). Returns the exact area under the interpolated curve in [0, 1].
    """
    rec = np.concatenate([[0.0], np.asarray(recall, dtype=np.float64), [1.0]])
    prec = np.concatenate([[0.0], np.asarray(precision, dtype=np.float64), [0.0]])
    # Interpolated precision at recall r = max precision at any recall >= r.
    prec = np.maximum.accumulate(prec[::-1])[::-1]
    steps = np.flatnonzero(rec[1:] != rec[:-1])
    return float(np.sum((rec[steps + 1] - rec[steps]) * prec[steps + 1]))


@dataclass(frozen=True)
class ClassCurve:
    """Matching result of one class: the PR curve and which ground truth each detection took.

    ``scores``, ``precision``, ``recall``, ``matched_gt``: shape ``(D,)`` over the class's
    non-ignored detections in descending score order; ``matched_gt`` is the position (in
    ``ground_truth["annotations"]``) of the box a detection matched, -1 for a false
    positive. ``detection_ids`` are the ids of those detections in the result list
    (1-based, as pycocotools' ``loadRes`` numbers them: position + 1). ``num_gt``:
    non-ignored ground-truth boxes.
    """

    name: str
    num_gt: int
    scores: NDArray[np.float64]
    precision: NDArray[np.float64]
    recall: NDArray[np.float64]
    matched_gt: NDArray[np.int64]
    detection_ids: NDArray[np.int64]

    @property
    def ap(self) -> float | None:
        """VOC 2010 AP, or None when the class has no ground truth (left out of the mean)."""
        if self.num_gt == 0:
            return None
        if self.scores.size == 0:
            return 0.0
        return voc_all_point_ap(self.recall, self.precision)


@dataclass(frozen=True)
class DetectionResult:
    """Per-class curves and APs; ``mean_ap`` averages the classes that have ground truth."""

    curves: tuple[ClassCurve, ...]
    per_class_ap: dict[str, float | None] = field(default_factory=dict)
    iou_threshold: float = IOU_THRESHOLD

    @property
    def mean_ap(self) -> float | None:
        values = [v for v in self.per_class_ap.values() if v is not None]
        return float(np.mean(values)) if values else None

    def to_json(self) -> dict[str, Any]:
        return {
            "iou_threshold": self.iou_threshold,
            "map": self.mean_ap,
            "ap": dict(self.per_class_ap),
            "num_gt": {c.name: c.num_gt for c in self.curves},
            "num_detections": {c.name: int(c.scores.size) for c in self.curves},
        }


def _visible(annotation: Mapping[str, Any]) -> bool:
    """Whether a ground-truth box has any visible pixel (width and height above 0)."""
    return float(annotation["bbox"][2]) > 0 and float(annotation["bbox"][3]) > 0


def _quiet_coco(dataset: Mapping[str, Any]) -> COCO:
    """A pycocotools COCO object over an in-memory dataset dict (its prints silenced)."""
    coco = COCO()
    coco.dataset = dict(dataset)
    with contextlib.redirect_stdout(io.StringIO()):
        coco.createIndex()
    return coco


def evaluate_detections(
    ground_truth: Mapping[str, Any],
    detections: Sequence[Mapping[str, Any]],
    *,
    max_detections: int = 100,
    iou_threshold: float = IOU_THRESHOLD,
) -> DetectionResult:
    """Match ``detections`` to ``ground_truth`` with COCOeval at IoU 0.5 (``iou_threshold``:
    another single threshold, e.g. 0.3 for boxes that are not tight) and compute VOC AP.

    ``ground_truth``: a COCO detection dict (``images``, ``annotations``, ``categories``).
    ``detections``: COCO result dicts ``{"image_id", "category_id", "bbox": [x, y, w, h],
    "score"}`` (pixels). At most ``max_detections`` per image and class are kept (by score),
    as pycocotools does.
    """
    categories = sorted(ground_truth["categories"], key=lambda c: int(c["id"]))
    names = {int(c["id"]): str(c["name"]) for c in categories}
    gt = _quiet_coco(
        {
            "images": ground_truth["images"],
            # New dicts (COCOeval writes "ignore" into them), without the masks (bbox IoU
            # only) and with ids = position + 1: COCOeval marks "no match" as 0, so an id 0
            # would vanish. An instance with no visible pixel (zero-size box: COCO keeps it,
            # every other export leaves it out) is no ground truth at all. pycocotools
            # overwrites "ignore" with "iscrowd", so an ignored box is passed as a crowd one
            # (detections on it are ignored too, never false positives).
            "annotations": [
                {
                    **{k: v for k, v in a.items() if k != "segmentation"},
                    "id": i + 1,
                    "iscrowd": 1 if a.get("iscrowd", 0) or a.get("ignore", 0) else 0,
                    "area": a.get("area", a["bbox"][2] * a["bbox"][3]),
                }
                for i, a in enumerate(ground_truth["annotations"])
                if _visible(a)
            ],
            "categories": categories,
        }
    )
    num_gt = {
        cid: sum(
            1
            for a in ground_truth["annotations"]
            if int(a["category_id"]) == cid
            and _visible(a)
            and not a.get("iscrowd", 0)
            and not a.get("ignore", 0)
        )
        for cid in names
    }
    if not detections:
        empty_f, empty_i = np.zeros(0, np.float64), np.zeros(0, np.int64)
        curves = tuple(
            ClassCurve(names[c], num_gt[c], empty_f, empty_f, empty_f, empty_i, empty_i)
            for c in names
        )
        return DetectionResult(curves, {c.name: c.ap for c in curves}, iou_threshold)

    results = [
        {
            "image_id": d["image_id"],
            "category_id": int(d["category_id"]),
            "bbox": [float(v) for v in d["bbox"]],
            "score": float(d["score"]),
        }
        for d in detections
    ]
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, iouType="bbox")
        ev.params.iouThrs = np.array([iou_threshold])
        ev.params.maxDets = [max_detections]
        ev.params.areaRng = [[0.0, 1e10]]
        ev.params.areaRngLbl = ["all"]
        ev.evaluate()

    per_cat: dict[int, list[dict[str, Any]]] = {cid: [] for cid in names}
    for entry in ev.evalImgs:
        if entry is not None:
            per_cat[int(entry["category_id"])].append(entry)
    curves_list = []
    for cid in names:
        entries = per_cat[cid]
        if entries:
            scores = np.concatenate([np.asarray(e["dtScores"], np.float64) for e in entries])
            matches = np.concatenate([np.asarray(e["dtMatches"][0]) for e in entries])
            ignored = np.concatenate([np.asarray(e["dtIgnore"][0], bool) for e in entries])
            dt_ids = np.concatenate([np.asarray(e["dtIds"], np.int64) for e in entries])
        else:
            scores = matches = dt_ids = np.zeros(0)
            ignored = np.zeros(0, bool)
        keep = ~ignored
        scores, matches, dt_ids = scores[keep], matches[keep].astype(np.int64), dt_ids[keep]
        # Stable sort, as COCOeval.accumulate does, so equal scores keep image order.
        order = np.argsort(-scores, kind="mergesort")
        scores, matches, dt_ids = scores[order], matches[order], dt_ids[order].astype(np.int64)
        tp = np.cumsum(matches > 0)
        fp = np.cumsum(matches == 0)
        matches = matches - 1  # internal id -> position in ground_truth["annotations"]
        recall = tp / num_gt[cid] if num_gt[cid] else np.zeros_like(tp, dtype=np.float64)
        precision = tp / np.maximum(tp + fp, 1)
        curves_list.append(
            ClassCurve(
                names[cid],
                num_gt[cid],
                scores,
                precision.astype(np.float64),
                recall.astype(np.float64),
                matches,
                dt_ids,
            )
        )
    curves = tuple(curves_list)
    return DetectionResult(curves, {c.name: c.ap for c in curves}, iou_threshold)


# --------------------------------------------------------------------------------------------
# Stage 2
# --------------------------------------------------------------------------------------------


def identity_accuracy(predicted: ArrayLike, truth: ArrayLike) -> float:
    """Fraction of equal entries of two index arrays of shape ``(N,)`` (N > 0)."""
    p, t = np.asarray(predicted), np.asarray(truth)
    if p.shape != t.shape or p.size == 0:
        raise ValueError(f"need two non-empty arrays of one shape, got {p.shape} and {t.shape}")
    return float(np.mean(p == t))


def heading_errors(predicted_deg: ArrayLike, truth_deg: ArrayLike) -> NDArray[np.float64]:
    """Smallest angle differences in [0, 180] degrees, shape ``(N,)``."""
    return np.atleast_1d(np.asarray(heading_difference(predicted_deg, truth_deg), np.float64))


def heading_mae(predicted_deg: ArrayLike, truth_deg: ArrayLike) -> float:
    """Mean absolute heading error (smallest angle difference), degrees; NaN when empty."""
    errors = heading_errors(predicted_deg, truth_deg)
    return float(np.mean(errors)) if errors.size else float("nan")


def stage2_metrics(
    predicted_identity: ArrayLike,
    true_identity: ArrayLike,
    predicted_heading_deg: ArrayLike,
    true_heading_deg: ArrayLike,
) -> dict[str, float]:
    """``{"identity_accuracy", "heading_mae_deg", "count"}`` over N crops."""
    return {
        "identity_accuracy": identity_accuracy(predicted_identity, true_identity),
        "heading_mae_deg": heading_mae(predicted_heading_deg, true_heading_deg),
        "count": float(np.asarray(true_identity).size),
    }


# --------------------------------------------------------------------------------------------
# Whole framework (Table III)
# --------------------------------------------------------------------------------------------


def _class_name(robot_type: str, identity: str) -> str:
    return f"{robot_type}/{identity}"


def evaluate_two_stage(
    ground_truth: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    *,
    heading_min_score: float = 0.0,
    max_detections: int = 100,
) -> dict[str, Any]:
    """The report of :func:`evaluate_two_stage_details` (JSON-ready)."""
    return evaluate_two_stage_details(
        ground_truth, records, heading_min_score=heading_min_score, max_detections=max_detections
    )[0]


def evaluate_two_stage_details(
    ground_truth: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    *,
    heading_min_score: float = 0.0,
    max_detections: int = 100,
) -> tuple[dict[str, Any], DetectionResult, NDArray[np.float64]]:
    """The paper's Table III on a COCO ground truth with ``attributes``.

    ``records``: one dict per localized robot ``{"image_id", "type", "identity",
    "heading_deg", "bbox": [x, y, w, h], "score"}``. Classes are the (type, identity) pairs
    of the ground truth (``attributes.identity``); a record of a pair absent from the
    ground truth is a false positive of no class and is dropped. Returns
    ``{"map", "ap": {"type/identity": AP}, "per_type": {type: {"map", "heading_mae_deg",
    "true_positives"}}, "heading_mae_deg", "true_positives"}``; heading MAE is over the true
    positives (IoU >= 0.5, right type and identity) with ``score >= heading_min_score``.
    Also returns the per-class curves and those true positives' heading errors (degrees).
    """
    type_names = {int(c["id"]): str(c["name"]) for c in ground_truth["categories"]}
    pairs: list[tuple[str, str]] = sorted(
        {
            (type_names[int(a["category_id"])], str(a["attributes"]["identity"]))
            for a in ground_truth["annotations"]
        }
    )
    pair_id = {p: i + 1 for i, p in enumerate(pairs)}
    gt_heading = [float(a["attributes"]["heading_deg"]) for a in ground_truth["annotations"]]
    gt_pairs = {
        "images": ground_truth["images"],
        "annotations": [
            {
                **a,
                "category_id": pair_id[
                    (type_names[int(a["category_id"])], str(a["attributes"]["identity"]))
                ],
            }
            for a in ground_truth["annotations"]
        ],
        "categories": [{"id": pair_id[p], "name": _class_name(*p)} for p in pairs],
    }
    kept = [r for r in records if (str(r["type"]), str(r["identity"])) in pair_id]
    detections = [
        {
            "image_id": r["image_id"],
            "category_id": pair_id[(str(r["type"]), str(r["identity"]))],
            "bbox": r["bbox"],
            "score": r["score"],
        }
        for r in kept
    ]
    result = evaluate_detections(gt_pairs, detections, max_detections=max_detections)

    errors_by_type: dict[str, list[float]] = {t: [] for t in type_names.values()}
    for (robot_type, _identity), curve in zip(pairs, result.curves, strict=True):
        for det_id, gt_index in zip(curve.detection_ids, curve.matched_gt, strict=True):
            record = kept[int(det_id) - 1]
            if gt_index >= 0 and float(record["score"]) >= heading_min_score:
                truth = gt_heading[int(gt_index)]
                errors_by_type[robot_type].append(
                    float(heading_difference(float(record["heading_deg"]), truth))
                )
    per_type: dict[str, Any] = {}
    for robot_type, errors in sorted(errors_by_type.items()):
        type_aps = [result.per_class_ap[_class_name(*p)] for p in pairs if p[0] == robot_type]
        aps = [ap for ap in type_aps if ap is not None]
        per_type[robot_type] = {
            "map": float(np.mean(aps)) if aps else None,
            "heading_mae_deg": float(np.mean(errors)) if errors else None,
            "true_positives": len(errors),
        }
    all_errors = [e for errs in errors_by_type.values() for e in errs]
    report = {
        "iou_threshold": IOU_THRESHOLD,
        "map": result.mean_ap,
        "ap": dict(result.per_class_ap),
        "per_type": per_type,
        "heading_mae_deg": float(np.mean(all_errors)) if all_errors else None,
        "true_positives": len(all_errors),
        "heading_min_score": heading_min_score,
    }
    return report, result, np.asarray(all_errors, dtype=np.float64)
