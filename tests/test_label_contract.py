"""The label contract end to end: every export says what the output PIXELS show.

One tiny dataset is generated through ``robcompose.pipeline.generate`` with every export
(coco, tfrecord, yolo, yolo_obb, stage2). Its robots are asymmetric arrows whose tail colour
is their identity (blue = ``a``, green = ``b``) and whose head is red, plus yellow discs,
one robot per frame on black backgrounds, some cut by the frame border. For every instance
the heading, the visible box, the type and the identity are measured from the written frames
(and the stage-2 crops) with plain numpy -- never with robcompose's formulas -- and compared
with what each export says (CONVENTIONS.md):

- heading: 0 = +x, counter-clockwise on screen (y down), measured tail centroid -> head
  centroid; heading bin k holds [k - 0.5, k + 0.5);
- COCO ``bbox``: [x, y, w, h] tight around the visible pixels; TFRecord boxes are the same
  box normalised (x by width, y by height); YOLO ``xc yc w h`` likewise;
- YOLO OBB: the corners hold every visible pixel and the first edge (corner 1 -> 2) is the
  robot's front: the heading points from the rectangle's centre to that edge's middle;
- ids: COCO/TFRecord category = position + 1, YOLO class = position, image id = index + 1
  (TFRecord ``source_id`` too), annotation ids 1..N in image order, stage-2 identity index =
  position in ``classes.json``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml
from composekit import arrow_crop, disc_crop, make_backgrounds, recipe_from

from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.export.tfrecord import read_tfrecord
from robcompose.pipeline import generate

W, H = 160, 120
N = 48  # frames, one robot each
TAILS = {"a": (255, 0, 0), "b": (0, 255, 0)}  # BGR tail colour = identity
DISC = (0, 255, 255)  # yellow: no red-head and no tail weight


def _library(root: Path) -> Path:
    lib = CropLibrary.open(root, create=True)
    crops = []
    for ident, tail in TAILS.items():
        rgba = arrow_crop(60, 24)
        # Straight (not premultiplied) colour at the anti-aliased edges: every pixel with
        # alpha then has one channel at 255, so on black "max channel > 127" is exactly the
        # "alpha above one half" visible mask, pixel for pixel.
        alpha = rgba[..., 3:4].astype(np.float64)
        straight = rgba[..., :3] * 255.0 / np.maximum(alpha, 1.0)
        rgba[..., :3] = np.where(alpha > 0, np.clip(np.round(straight), 0, 255), 0).astype(np.uint8)
        blue = (rgba[..., 0] > 0) & (rgba[..., 1] == 0) & (rgba[..., 2] == 0)
        rgba[blue, :3] = tail
        crops.append(_new_crop(rgba, "arrow", ident))
    crops.append(_new_crop(disc_crop(20, DISC), "disc", "x"))
    lib.add(crops)
    return root


def _new_crop(rgba: np.ndarray, robot_type: str, identity: str) -> NewCrop:
    return NewCrop(
        rgba=rgba,
        robot_type=robot_type,
        identity=identity,
        method="manual",
        source_frame=f"test/{robot_type}_{identity}.png",
        source_box=(0.0, 0.0, float(rgba.shape[1]), float(rgba.shape[0])),
        source_heading_deg=0.0,
        tags={},
    )


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("contract")
    _library(tmp / "lib")
    make_backgrounds(tmp / "bg", "black", 2, (W, H))
    data: dict[str, Any] = {
        "seed": 3,
        "count": N,
        "image_size": [W, H],
        "library": "lib",
        "backgrounds": [{"name": "black", "path": "bg", "weight": 1}],
        "robots_per_image": [1, 1],
        "robot_types": {"arrow": {"size_px": [44, 64]}, "disc": {"size_px": [16, 22]}},
        "splits": {"train": 0.5, "val": 0.5},
        "image_format": "png",
        "allow_truncation": True,
        "max_truncated_fraction": 0.4,
        "exports": ["coco", "tfrecord", "yolo", "yolo_obb", "stage2"],
        # No jitter: the stage-2 crop shows the whole visible robot, nothing of the frame.
        "export_options": {"stage2": {"jitter_range": [0.0, 0.0], "size": 64}},
    }
    out = tmp / "ds"
    generate(recipe_from(tmp, data), out, workers=1, progress=False)
    return out


# --------------------------------------------------------------------------------------------
# Measuring from pixels (independent of robcompose)
# --------------------------------------------------------------------------------------------


def _centroid(weight: np.ndarray) -> np.ndarray:
    rows, cols = np.indices(weight.shape)
    total = float(weight.sum())
    # Pixel (c, r) covers [c, c+1) x [r, r+1): its centre is (c + 0.5, r + 0.5).
    return np.array([((cols + 0.5) * weight).sum(), ((rows + 0.5) * weight).sum()]) / total


def _measure(image: np.ndarray) -> dict[str, Any]:
    """Type, identity, heading (screen CCW from +x) and tight box of the one robot shown
    on black (the largest 8-connected blob of ``max channel > 127``)."""
    f = image.astype(np.float64)
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    on = (image.max(axis=2) > 127).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(on, connectivity=8)
    assert n >= 2, "no robot pixels"
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    blob = labels == k
    ys, xs = np.nonzero(blob)
    box = (int(xs.min()), int(ys.min()), int(np.ptp(xs)) + 1, int(np.ptp(ys)) + 1)
    near = cv2.dilate(blob.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0  # soft edge too
    head = np.clip(r - np.maximum(g, b), 0, None) * near
    tail = np.clip(np.maximum(b, g) - r, 0, None) * near
    yellow = np.clip(np.minimum(r, g) - b, 0, None) * blob  # a disc
    white = np.minimum(np.minimum(r, g), b) * blob  # an arrow's shaft
    # Pixels at exactly 128 hold alpha 128/255: above one half, the tie level of 8 bits.
    ties = int((blob & (image.max(axis=2) == 128)).sum())
    out: dict[str, Any] = {"box": box, "pixels": int(blob.sum()), "ties": ties, "mask": blob}
    out["type"] = "disc" if yellow.sum() > head.sum() + tail.sum() + white.sum() else "arrow"
    if out["type"] == "arrow" and tail.sum() > 20 * 255:
        out["identity"] = "a" if float((tail * (b - g)).sum()) > 0 else "b"
        if head.sum() > 20 * 255:
            d = _centroid(head) - _centroid(tail)
            out["heading"] = math.degrees(math.atan2(-d[1], d[0])) % 360.0  # y points down
    return out


def _angle(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def _touches_border(box: tuple[int, int, int, int], w: int, h: int) -> bool:
    x, y, bw, bh = box
    return x == 0 or y == 0 or x + bw == w or y + bh == h


# --------------------------------------------------------------------------------------------
# Reading the exports back (as their consumers would)
# --------------------------------------------------------------------------------------------


def _imread(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert image is not None, path
    return np.asarray(image, np.uint8)


def _text(value: object) -> str:
    assert isinstance(value, bytes), value
    return value.decode("utf-8")


def _coco(dataset: Path) -> dict[str, dict[str, Any]]:
    return {
        s: json.loads((dataset / "annotations" / f"instances_{s}.json").read_text())
        for s in ("train", "val")
    }


def _instances(dataset: Path) -> list[dict[str, Any]]:
    """Per annotation: the COCO records, the frame and what its pixels show."""
    out = []
    for split, coco in _coco(dataset).items():
        images = {im["id"]: im for im in coco["images"]}
        names = {c["id"]: c["name"] for c in coco["categories"]}
        for ann in coco["annotations"]:
            image = images[ann["image_id"]]
            frame = _imread(dataset / "images" / split / image["file_name"])
            assert frame.shape == (image["height"], image["width"], 3)
            out.append(
                {
                    "split": split,
                    "ann": ann,
                    "image": image,
                    "type": names[ann["category_id"]],
                    "measured": _measure(frame),
                }
            )
    return out


# --------------------------------------------------------------------------------------------
# Tests
# --------------------------------------------------------------------------------------------


def test_coco_matches_pixels(dataset: Path) -> None:
    instances = _instances(dataset)
    assert len(instances) == N  # one robot per frame
    kinds = {(i["type"], i["measured"].get("identity")) for i in instances}
    assert {("arrow", "a"), ("arrow", "b"), ("disc", None)} <= kinds, kinds
    cut = [i for i in instances if _touches_border(i["measured"]["box"], W, H)]
    assert cut, "no robot cut by the border: the clipping path is not exercised"
    errors = []
    for inst in instances:
        ann, m = inst["ann"], inst["measured"]
        assert inst["type"] == m["type"], (ann, m["type"])
        # Within the 8-bit tie level (see test_visible_mask_keeps_alpha_128).
        assert np.abs(np.array(ann["bbox"]) - np.array(m["box"])).max() <= 1.0, (ann, m["box"])
        assert m["pixels"] - m["ties"] <= ann["area"] <= m["pixels"], (ann, m)
        if "identity" in m:
            assert ann["attributes"]["identity"] == m["identity"], ann
            if not _touches_border(m["box"], W, H):
                errors.append(_angle(ann["attributes"]["heading_deg"], m["heading"]))
    assert len(errors) >= 8
    assert max(errors) <= 2.5, errors


def test_visible_mask_keeps_alpha_128(dataset: Path) -> None:
    """CONVENTIONS.md: visible = alpha *above* the mask threshold (0.5). On black, a pixel
    of colour 255 x alpha shows 128 for alpha 128/255 > 0.5: it is visible."""
    for inst in _instances(dataset):
        ann, m = inst["ann"], inst["measured"]
        assert ann["bbox"] == [float(v) for v in m["box"]], (ann, m["box"])
        assert ann["area"] == m["pixels"], (ann, m["pixels"])


def test_coco_ids(dataset: Path) -> None:
    info = json.loads((dataset / "manifest.json").read_text())["dataset_info"]
    categories = list(info["categories"])
    assert set(categories) == {"arrow", "disc"}
    pairs = []
    for coco in _coco(dataset).values():
        assert [(c["id"], c["name"]) for c in coco["categories"]] == [
            (k + 1, name) for k, name in enumerate(categories)
        ]
        for image in coco["images"]:
            # Image id = index + 1; the frame is named after the index.
            assert int(Path(image["file_name"]).stem) == image["id"] - 1, image
        pairs += [(a["image_id"], a["id"]) for a in coco["annotations"]]
    pairs.sort()
    assert [p[0] for p in pairs] == list(range(1, N + 1))
    # Annotation ids: 1..N over all splits, in image order.
    assert [p[1] for p in pairs] == list(range(1, N + 1))


def test_tfrecord_matches_pixels(dataset: Path) -> None:
    info = json.loads((dataset / "manifest.json").read_text())["dataset_info"]
    by_image = {i["image"]["id"]: i for i in _instances(dataset)}
    files = sorted((dataset / "tfrecord").glob("*.tfrecord"))
    assert files
    seen = 0
    for file in files:
        for ex in read_tfrecord(file):
            image_id = int(_text(ex["image/source_id"][0]))
            inst = by_image[image_id]
            w, h = int(ex["image/width"][0]), int(ex["image/height"][0])
            assert (w, h) == (W, H)
            x, y, bw, bh = inst["measured"]["box"]
            got = np.array(
                [
                    ex["image/object/bbox/xmin"][0] * w,
                    ex["image/object/bbox/ymin"][0] * h,
                    ex["image/object/bbox/xmax"][0] * w,
                    ex["image/object/bbox/ymax"][0] * h,
                ]
            )
            # float32 features: 1e-3 px of slack, far below a pixel.
            assert np.abs(got - np.array([x, y, x + bw, y + bh])).max() <= 1e-3, (got, inst)
            label = int(ex["image/object/class/label"][0])
            assert info["categories"][label - 1] == inst["measured"]["type"]
            assert _text(ex["image/object/class/text"][0]) == inst["measured"]["type"]
            if "identity" in inst["measured"]:
                assert _text(ex["image/object/robot/identity"][0]) == inst["measured"]["identity"]
                heading = float(ex["image/object/robot/heading_deg"][0])
                assert heading == pytest.approx(inst["ann"]["attributes"]["heading_deg"], abs=1e-4)
            seen += 1
    assert seen == N


def _yolo_label(dataset: Path, folder: str, inst: dict[str, Any]) -> list[float]:
    stem = Path(inst["image"]["file_name"]).stem
    lines = (dataset / folder / "labels" / inst["split"] / f"{stem}.txt").read_text().splitlines()
    assert len(lines) == 1, lines
    return [float(v) for v in lines[0].split()]


def test_yolo_matches_pixels(dataset: Path) -> None:
    names = yaml.safe_load((dataset / "yolo" / "data.yaml").read_text())["names"]
    for inst in _instances(dataset):
        cls, xc, yc, w, h = _yolo_label(dataset, "yolo", inst)
        assert names[int(cls)] == inst["measured"]["type"]  # 0-based
        x, y, bw, bh = inst["measured"]["box"]
        got = np.array([xc * W, yc * H, w * W, h * H])
        want = np.array([x + bw / 2, y + bh / 2, bw, bh])
        assert np.abs(got - want).max() <= 1e-3, (got, want)  # 6 decimals of the side


def test_yolo_obb_front_edge_is_heading(dataset: Path) -> None:
    names = yaml.safe_load((dataset / "yolo_obb" / "data.yaml").read_text())["names"]
    errors = []
    for inst in _instances(dataset):
        values = _yolo_label(dataset, "yolo_obb", inst)
        m = inst["measured"]
        assert names[int(values[0])] == m["type"]
        if _touches_border(m["box"], W, H):
            continue  # corners clipped to the frame: no longer a rectangle
        corners = np.array(values[1:]).reshape(4, 2) * np.array([W, H])
        # Every visible pixel centre lies inside the quadrilateral.
        ys, xs = np.nonzero(m["mask"])
        poly = corners.astype(np.float32).reshape(-1, 1, 2)
        inside = [
            cv2.pointPolygonTest(poly, (c + 0.5, r + 0.5), True)
            for r, c in zip(ys, xs, strict=True)
        ]
        assert min(inside) >= -0.01, min(inside)
        if m["type"] != "arrow":
            continue
        d = (corners[0] + corners[1]) / 2 - corners.mean(axis=0)
        errors.append(_angle(math.degrees(math.atan2(-d[1], d[0])) % 360.0, m["heading"]))
        # Corner order clockwise on screen (y down): positive shoelace sum in pixel coords.
        x, y = corners[:, 0], corners[:, 1]
        assert float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) > 0
    assert len(errors) >= 8
    assert max(errors) <= 2.5, errors


def test_stage2_crops_match_pixels(dataset: Path) -> None:
    anns = {i["ann"]["id"]: i for i in _instances(dataset)}
    errors = []
    rows_seen = 0
    for robot_type in ("arrow", "disc"):
        classes = json.loads((dataset / "stage2" / robot_type / "classes.json").read_text())
        for split in ("train", "val"):
            folder = dataset / "stage2" / robot_type / split
            for line in (folder / "index.jsonl").read_text().splitlines():
                row = json.loads(line)
                rows_seen += 1
                inst = anns[row["annotation_id"]]
                assert row["image_id"] == inst["image"]["id"]
                assert inst["measured"]["type"] == robot_type
                crop = _imread(folder / row["file"])
                assert crop.shape == (64, 64, 3)
                m = _measure(crop)
                # Isotropic resize: the robot keeps its aspect ratio.
                _, _, fw, fh = inst["measured"]["box"]
                _, _, cw, ch = m["box"]
                scale = 64 / max(fw, fh)
                assert abs(cw - fw * scale) <= 2 + 0.05 * cw, (cw, fw, scale)
                assert abs(ch - fh * scale) <= 2 + 0.05 * ch, (ch, fh, scale)
                k = row["heading_bin"]
                offset = (row["heading_deg"] - k + 180.0) % 360.0 - 180.0
                assert -0.5 <= offset < 0.5, row  # bin k holds [k - 0.5, k + 0.5)
                assert classes[row["identity_index"]] == row["identity"]
                if "identity" in m:
                    assert m["identity"] == row["identity"]
                    if not _touches_border(inst["measured"]["box"], W, H):
                        errors.append(_angle(row["heading_deg"], m["heading"]))
    assert rows_seen == N
    assert len(errors) >= 8
    assert max(errors) <= 3.0, errors
