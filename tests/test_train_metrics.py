"""Metrics against hand-worked examples (no torch needed)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest

from robcompose.train.metrics import (
    evaluate_detections,
    evaluate_two_stage,
    heading_mae,
    identity_accuracy,
    voc_all_point_ap,
)


def _gt(annotations: list[dict[str, Any]], categories: list[str]) -> dict[str, Any]:
    return {
        "images": [{"id": 1, "width": 100, "height": 100}, {"id": 2, "width": 100, "height": 100}],
        "annotations": [{"id": i + 1, "iscrowd": 0, **a} for i, a in enumerate(annotations)],
        "categories": [{"id": i + 1, "name": n} for i, n in enumerate(categories)],
    }


def _det(image_id: int, bbox: list[float], score: float, cat: int = 1) -> dict[str, Any]:
    return {"image_id": image_id, "category_id": cat, "bbox": bbox, "score": score}


def test_voc_ap_hand_worked_curve() -> None:
    # TP FP FP TP TP with 3 ground-truth boxes: precision 1, 1/2, 1/3, 1/2, 3/5 at recall
    # 1/3, 1/3, 1/3, 2/3, 1. Interpolated: 1 on (0, 1/3], 3/5 on (1/3, 1] -> 2.2/3.
    ap = voc_all_point_ap([1 / 3, 1 / 3, 1 / 3, 2 / 3, 1.0], [1.0, 0.5, 1 / 3, 0.5, 0.6])
    assert ap == pytest.approx(2.2 / 3, abs=1e-12)


def test_detection_map_hand_worked_with_cocoeval_matching() -> None:
    gt = _gt(
        [
            {"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100},
            {"image_id": 1, "category_id": 1, "bbox": [20, 20, 10, 10], "area": 100},
            {"image_id": 2, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100},
            {"image_id": 2, "category_id": 2, "bbox": [40, 40, 10, 10], "area": 100},
        ],
        ["copter", "sphero", "youbot"],
    )
    dets = [
        _det(1, [0, 0, 10, 10], 0.9),  # TP
        _det(1, [1, 0, 10, 10], 0.8),  # IoU 0.82 with a box already taken -> FP
        _det(2, [50, 50, 10, 10], 0.7),  # FP
        _det(2, [0, 0, 10, 10], 0.6),  # TP
        _det(1, [20, 20, 10, 10], 0.5),  # TP
        _det(2, [45, 40, 10, 10], 0.9, cat=2),  # IoU 50/150 = 1/3 -> FP, sphero AP 0
    ]
    result = evaluate_detections(gt, dets)
    assert result.per_class_ap["copter"] == pytest.approx(2.2 / 3, abs=1e-12)
    assert result.per_class_ap["sphero"] == 0.0
    assert result.per_class_ap["youbot"] is None  # no ground truth: left out of the mean
    assert result.mean_ap == pytest.approx(1.1 / 3, abs=1e-12)


def test_iou_exactly_half_is_a_match() -> None:
    # [0,0,10,10] vs [0,0,10,5]... IoU = 50/100 = 0.5 exactly.
    gt = _gt([{"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100}], ["a"])
    assert evaluate_detections(gt, [_det(1, [0, 0, 10, 5], 0.3)]).mean_ap == 1.0
    assert evaluate_detections(gt, [_det(1, [0, 0, 10, 4.9], 0.3)]).mean_ap == 0.0


def test_no_detections_gives_zero_and_perfect_gives_one() -> None:
    gt = _gt(
        [
            {"image_id": 1, "category_id": 1, "bbox": [5, 5, 10, 20], "area": 200},
            {"image_id": 2, "category_id": 2, "bbox": [30, 5, 8, 8], "area": 64},
        ],
        ["a", "b"],
    )
    assert evaluate_detections(gt, []).mean_ap == 0.0
    perfect = [_det(a["image_id"], a["bbox"], 1.0, a["category_id"]) for a in gt["annotations"]]
    assert evaluate_detections(gt, perfect).mean_ap == 1.0


def test_zero_size_ground_truth_is_no_ground_truth() -> None:
    """COCO keeps instances with no visible pixel (box 0 wide or high); every other export
    leaves them out, and so does the evaluation: perfect detections of the rest give 1.0."""
    gt = _gt(
        [
            {"image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "area": 400},
            {"image_id": 1, "category_id": 1, "bbox": [50, 50, 0, 0], "area": 0},
            {"image_id": 2, "category_id": 1, "bbox": [30, 30, 10, 0], "area": 0},
            {"image_id": 2, "category_id": 2, "bbox": [60, 60, 0, 8], "area": 0},
        ],
        ["a", "b"],
    )
    result = evaluate_detections(gt, [_det(1, [10, 10, 20, 20], 0.9)])
    assert result.per_class_ap == {"a": 1.0, "b": None}  # b: no visible ground truth
    assert result.to_json()["num_gt"] == {"a": 1, "b": 0}
    two = evaluate_two_stage(
        {
            **gt,
            "annotations": [
                {**a, "attributes": {"identity": "x", "heading_deg": 10.0}}
                for a in gt["annotations"]
            ],
        },
        [
            {"image_id": 1, "type": "a", "identity": "x", "heading_deg": 10.0, "score": 0.9,
             "bbox": [10, 10, 20, 20]},
        ],
    )  # fmt: skip
    assert two["map"] == 1.0
    assert two["heading_mae_deg"] == 0.0


def test_ignored_ground_truth_neither_counts_nor_penalises() -> None:
    """``ignore: 1`` (pycocotools itself only honours ``iscrowd``): a detection on it is
    neither a true nor a false positive, and it is not a box to find."""
    gt = _gt(
        [
            {"image_id": 1, "category_id": 1, "bbox": [10, 10, 20, 20], "area": 400},
            {"image_id": 1, "category_id": 1, "bbox": [60, 60, 20, 20], "area": 400, "ignore": 1},
        ],
        ["a"],
    )
    dets = [_det(1, [60, 60, 20, 20], 0.95), _det(1, [10, 10, 20, 20], 0.9)]
    result = evaluate_detections(gt, dets)
    assert result.per_class_ap == {"a": 1.0}
    (curve,) = result.curves
    assert curve.recall.tolist() == [1.0]  # the detection on the ignored box is dropped


def test_identity_accuracy_and_heading_mae_use_smallest_angle() -> None:
    assert identity_accuracy([0, 1, 1, 0], [0, 1, 0, 0]) == 0.75
    # 359 vs 1 is 2 degrees apart, 90 vs 270 is 180, 10 vs 10 is 0.
    assert heading_mae([359.0, 90.0, 10.0], [1.0, 270.0, 10.0]) == pytest.approx(182 / 3)
    assert math.isnan(heading_mae([], []))
    with pytest.raises(ValueError, match="shape"):
        identity_accuracy([0, 1], [0])


def test_two_stage_map_over_type_identity_and_heading_of_true_positives() -> None:
    def ann(image_id: int, cat: int, bbox: list[float], identity: str, heading: float) -> Any:
        attrs = {"identity": identity, "heading_deg": heading, "visible_fraction": 1.0}
        return {
            "image_id": image_id,
            "category_id": cat,
            "bbox": bbox,
            "area": 1,
            "attributes": attrs,
        }

    gt = _gt(
        [
            ann(1, 1, [0, 0, 10, 10], "red", 10.0),
            ann(1, 1, [50, 50, 10, 10], "blue", 350.0),
            ann(2, 2, [0, 0, 10, 10], "A", 90.0),
        ],
        ["copter", "youbot"],
    )

    def rec(image_id: int, t: str, ident: str, bbox: list[float], h: float, s: float) -> Any:
        return {
            "image_id": image_id,
            "type": t,
            "identity": ident,
            "bbox": bbox,
            "heading_deg": h,
            "score": s,
        }

    perfect = [
        rec(1, "copter", "red", [0, 0, 10, 10], 10.0, 0.9),
        rec(1, "copter", "blue", [50, 50, 10, 10], 350.0, 0.8),
        rec(2, "youbot", "A", [0, 0, 10, 10], 90.0, 0.7),
    ]
    out = evaluate_two_stage(gt, perfect)
    assert out["map"] == 1.0
    assert out["heading_mae_deg"] == 0.0
    assert out["true_positives"] == 3

    # Red found with heading 14 (error 4), blue's box called "red" (an FP of red, and blue
    # missed), youbot found with heading 80 (error 10), an unknown identity dropped.
    noisy = [
        rec(1, "copter", "red", [0, 0, 10, 10], 14.0, 0.9),
        rec(1, "copter", "red", [50, 50, 10, 10], 350.0, 0.8),
        rec(2, "youbot", "A", [0, 0, 10, 10], 80.0, 0.7),
        rec(2, "youbot", "Z", [0, 0, 10, 10], 80.0, 0.7),
    ]
    out = evaluate_two_stage(gt, noisy)
    assert out["ap"] == {"copter/blue": 0.0, "copter/red": 1.0, "youbot/A": 1.0}
    assert out["map"] == pytest.approx(2 / 3)
    assert out["per_type"]["copter"]["heading_mae_deg"] == pytest.approx(4.0)
    assert out["per_type"]["youbot"]["heading_mae_deg"] == pytest.approx(10.0)
    assert out["heading_mae_deg"] == pytest.approx(7.0)


def test_train_commands_without_torch_print_an_install_hint(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Any
) -> None:
    import sys

    from robcompose.cli import main

    monkeypatch.setitem(sys.modules, "torch", None)  # import torch -> ImportError
    code = main(["train", "stage2", str(tmp_path), "--type", "x", "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 1
    assert err.count("\n") == 1
    assert "pip install 'robcompose[train]'" in err


def test_stage2_metrics_on_perfect_predictions() -> None:
    from robcompose.train.metrics import stage2_metrics

    headings = [0.0, 359.9, 180.0, 42.5]
    out = stage2_metrics([0, 1, 2, 1], [0, 1, 2, 1], headings, headings)
    assert out == {"identity_accuracy": 1.0, "heading_mae_deg": 0.0, "count": 4.0}


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


@pytest.mark.skipif(not (REALDATA / "coco2017-ccby").is_dir(), reason="no ../shared/realdata")
def test_voc_map_agrees_with_cocoeval_ap50_on_real_coco_annotations() -> None:
    """Real COCO ground truth (66 classes, crowd regions): our all-point AP at IoU 0.5 and
    pycocotools' own 101-point AP50 differ only by the interpolation (well under 0.02)."""
    import contextlib
    import io
    import json

    import numpy as np
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    gt_dict = json.loads((REALDATA / "coco2017-ccby" / "instances_subset.json").read_text())
    rng = np.random.default_rng(np.random.SeedSequence(7))
    dets = []
    for a in gt_dict["annotations"]:
        x, y, w, h = a["bbox"]
        if a["iscrowd"] or rng.random() < 0.2:  # 20 % missed
            continue
        jitter = rng.normal(0, 0.12, 4) * [w, h, w, h]
        dets.append(
            _det(
                a["image_id"],
                [x + jitter[0], y + jitter[1], w + jitter[2], h + jitter[3]],
                float(rng.random()),
                a["category_id"],
            )
        )
    for _ in range(150):  # false positives anywhere
        im = gt_dict["images"][int(rng.integers(len(gt_dict["images"])))]
        cat = gt_dict["categories"][int(rng.integers(len(gt_dict["categories"])))]["id"]
        dets.append(
            _det(
                im["id"],
                [float(rng.uniform(0, 300)), float(rng.uniform(0, 200)), 60.0, 40.0],
                float(rng.random() * 0.7),
                cat,
            )
        )
    ours = evaluate_detections(gt_dict, dets)
    assert ours.mean_ap is not None

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = json.loads(json.dumps(gt_dict))
        gt.createIndex()
        ev = COCOeval(gt, gt.loadRes([dict(d) for d in dets]), "bbox")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    coco_ap50 = float(ev.stats[1])
    assert 0.3 < coco_ap50 < 0.95  # a non-trivial case
    assert ours.mean_ap == pytest.approx(coco_ap50, abs=0.02)
    assert ours.mean_ap != coco_ap50  # really the other integration, not COCO's number
