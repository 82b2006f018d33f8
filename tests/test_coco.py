"""COCO writer and dataset reader: exact round trip, pycocotools load, COCOeval GT vs GT."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from robcompose.dataset import MANIFEST_FORMAT, DatasetInfo, annotation_file, image_path
from robcompose.errors import InputError
from robcompose.export import get_exporter
from robcompose.export.coco import COCOExporter, iter_samples, read_dataset
from robcompose.geometry import mask_to_box
from robcompose.records import Instance, Sample

W, H = 64, 48
INFO = DatasetInfo(
    categories=("sphero", "copter"),
    identities={"sphero": ("red", "blue"), "copter": ("A",)},
    splits=("train", "val"),
    image_width=W,
    image_height=H,
    seed=3,
)


def _instance(robot_type: str, identity: str, x: int, y: int, w: int, h: int) -> Instance:
    mask = np.zeros((H, W), np.uint8)
    mask[y : y + h, x : x + w] = 1
    mask[y, x] = 0  # not a plain rectangle: the box must still be tight
    rle = mask_utils.encode(np.asfortranarray(mask))
    rle["counts"] = rle["counts"].decode("ascii")
    box = mask_to_box(mask)
    assert box is not None
    return Instance(
        robot_type=robot_type,
        identity=identity,
        heading_deg=float(17.25 * (x + 1) % 360),
        bbox=box,
        amodal_bbox=(float(x) - 1.5, float(y), float(w) + 1.5, float(h)),
        area=int(mask.sum()),
        segmentation=rle,
        visible_fraction=0.75,
        crop_id=f"{robot_type}_{identity}_00000",
    )


def _samples() -> list[Sample]:
    out = []
    for i in range(5):
        split = "val" if i == 3 else "train"
        insts = tuple(
            _instance(t, ident, 3 + 9 * k + i, 2 + 7 * k, 6 + k, 5 + i)
            for k, (t, ident) in enumerate([("sphero", "red"), ("copter", "A"), ("sphero", "blue")])
        )[: 1 + i % 3]
        out.append(
            Sample(
                index=i,
                split=split,
                file_name=f"{i:06d}.jpg",
                width=W,
                height=H,
                background_source="lab",
                background_file=f"floor_{i}.png",
                instances=insts,
            )
        )
    return out


def _write(root: Path, samples: list[Sample]) -> None:
    (root / "manifest.json").parent.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").write_text(
        json.dumps({"format": MANIFEST_FORMAT, "dataset_info": INFO.to_json()})
    )
    with COCOExporter(root, INFO) as exporter:
        for s in samples:
            exporter.add(s)


def test_registered() -> None:
    assert get_exporter("coco") is COCOExporter


def test_round_trip_exact(tmp_path: Path) -> None:
    samples = _samples()
    _write(tmp_path, samples)
    info, splits = read_dataset(tmp_path)
    assert info == INFO
    assert list(splits) == ["train", "val"]
    back = sorted([s for split in splits.values() for s in split], key=lambda s: s.index)
    assert back == samples
    assert list(iter_samples(tmp_path)) == samples
    assert len(splits["val"]) == 1
    # No temporary parts left behind.
    assert sorted(p.name for p in (tmp_path / "annotations").iterdir()) == [
        "instances_train.json",
        "instances_val.json",
    ]


def test_fields_and_ids(tmp_path: Path) -> None:
    _write(tmp_path, _samples())
    train = json.loads(annotation_file(tmp_path, "train").read_text())
    val = json.loads(annotation_file(tmp_path, "val").read_text())
    assert [im["id"] for im in train["images"]] == [1, 2, 3, 5]
    # The COCO 2017 layout: bare names, the split's frames in images/<split>/.
    assert [im["file_name"] for im in val["images"]] == ["000003.jpg"]
    assert image_path(tmp_path, "val", "000003.jpg") == tmp_path / "images" / "val" / "000003.jpg"
    assert [im["id"] for im in val["images"]] == [4]
    ids = [a["id"] for a in train["annotations"]] + [a["id"] for a in val["annotations"]]
    assert sorted(ids) == list(range(1, len(ids) + 1))
    assert train["categories"][1] == {"id": 2, "name": "copter", "supercategory": "robot"}
    ann = train["annotations"][0]
    assert ann["iscrowd"] == 0
    assert isinstance(ann["segmentation"]["counts"], str)
    assert set(ann["attributes"]) == {"identity", "heading_deg", "visible_fraction"}
    # area is the mask's pixel count, bbox its tight box, both from the decoded RLE.
    m = mask_utils.decode(
        {"size": ann["segmentation"]["size"], "counts": ann["segmentation"]["counts"].encode()}
    )
    assert ann["area"] == int(m.sum())
    # The tight box measured on the pixels (not with the mask_to_box the exporter used).
    ys, xs = np.nonzero(m)
    tight = [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1)]
    assert ann["bbox"] == [*tight, float(ys.max() - ys.min() + 1)]


def test_byte_identical(tmp_path: Path) -> None:
    _write(tmp_path / "a", _samples())
    _write(tmp_path / "b", _samples())
    for split in ("train", "val"):
        assert annotation_file(tmp_path / "a", split).read_bytes() == (
            annotation_file(tmp_path / "b", split).read_bytes()
        )


def test_pycocotools_loads_and_gt_vs_gt_ap_is_one(tmp_path: Path) -> None:
    _write(tmp_path, _samples())
    path = annotation_file(tmp_path, "train")
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(path))
        assert len(gt.getAnnIds()) == sum(
            len(s.instances) for s in _samples() if s.split == "train"
        )
        dets = [
            {
                "image_id": a["image_id"],
                "category_id": a["category_id"],
                "bbox": a["bbox"],
                "segmentation": a["segmentation"],
                "score": 1.0,
            }
            for a in gt.dataset["annotations"]
        ]
        for iou_type in ("bbox", "segm"):
            ev = COCOeval(gt, gt.loadRes(dets), iou_type)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
            assert ev.stats[0] == pytest.approx(1.0)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not a robcompose dataset"):
        read_dataset(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "other"}')
    with pytest.raises(InputError, match="manifest"):
        read_dataset(tmp_path)
    with pytest.raises(InputError, match="not found"):
        read_dataset(tmp_path / "missing")


def test_file_name_with_a_folder_is_refused(tmp_path: Path) -> None:
    """The layout of earlier robcompose versions (``train/000000.jpg``) is named, not
    followed into ``images/train/train/``."""
    _write(tmp_path, _samples())
    path = annotation_file(tmp_path, "train")
    data = json.loads(path.read_text())
    data["images"][0]["file_name"] = "train/000000.jpg"
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"instances_train\.json.*not a bare file name"):
        list(iter_samples(tmp_path))


def test_missing_annotation_file(tmp_path: Path) -> None:
    _write(tmp_path, _samples())
    annotation_file(tmp_path, "val").unlink()
    with pytest.raises(InputError, match=r"instances_val\.json"):
        read_dataset(tmp_path)


def test_out_of_order_samples_rejected(tmp_path: Path) -> None:
    s = _samples()
    ex = COCOExporter(tmp_path, INFO)
    ex.add(s[1])
    with pytest.raises(ValueError, match="increasing index"):
        ex.add(s[0])
