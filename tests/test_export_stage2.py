"""Stage-2 crops: layout and labels against COCO, jitter bounds, heading measured from the
crop pixels, square padding, exact balance, determinism from (seed, index) only."""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from export_helpers import (
    COLORS,
    INFO,
    STANDARD_FRAMES,
    Built,
    Robot,
    background,
    build_dataset,
    run_exporters,
)
from pycocotools.coco import COCO
from pydantic import ValidationError

from robcompose.dataset import DatasetInfo, annotation_file
from robcompose.errors import OutputError, RecipeError
from robcompose.export.stage2 import Stage2Exporter, Stage2Options, cut_square_crop, read_index


def export(built: Built, info: DatasetInfo | None = None, **options: object) -> Path:
    info = info or built.info
    exporter = Stage2Exporter(built.root, info, Stage2Options(**options))  # type: ignore[arg-type]
    run_exporters(built.root, info, built.samples, [exporter])
    return built.root / "stage2"


@pytest.fixture
def built(tmp_path: Path) -> Built:
    return build_dataset(tmp_path / "ds", STANDARD_FRAMES)


def check_stage2_export(built: Built, folder: Path, size: int = 128) -> int:
    """Every crop's labels against the COCO annotations; returns the number of crops."""
    anns = {}
    for split in built.info.splits:
        coco = COCO(str(annotation_file(built.root, split)))
        anns.update({a["id"]: (split, a) for a in coco.dataset["annotations"]})
    total = 0
    for robot_type, identities in built.info.identities.items():
        classes = json.loads((folder / robot_type / "classes.json").read_text())
        assert classes == list(identities)
        for split in built.info.splits:
            for row in read_index(folder / robot_type / split / "index.jsonl"):
                ann_split, ann = anns[row["annotation_id"]]
                assert ann_split == split
                assert row["image_id"] == ann["image_id"]
                assert built.info.categories[ann["category_id"] - 1] == robot_type
                assert row["identity"] == ann["attributes"]["identity"]
                assert classes[row["identity_index"]] == row["identity"]
                assert row["heading_deg"] == ann["attributes"]["heading_deg"]
                assert row["heading_bin"] == math.floor(row["heading_deg"] + 0.5) % 360
                crop = cv2.imread(str(folder / robot_type / split / row["file"]))
                assert crop.shape == (size, size, 3)
                total += 1
    return total


def test_layout_and_labels_match_coco(built: Built) -> None:
    folder = export(built)
    n_visible = sum(1 for s in built.samples for i in s.instances if i.bbox[2] > 0)
    assert check_stage2_export(built, folder) == n_visible
    rows = read_index(folder / "sphero" / "train" / "index.jsonl")
    assert list(rows[0]) == sorted(rows[0])  # sorted keys
    assert set(rows[0]) >= {
        "file",
        "identity",
        "identity_index",
        "heading_deg",
        "heading_bin",
        "image_id",
        "annotation_id",
        "box_xywh",
    }
    assert rows[0]["file"] == f"images/{rows[0]['annotation_id']:08d}_0000.png"
    # Every type/split has its index, even when empty (no sphero in val).
    assert (folder / "sphero" / "val" / "index.jsonl").read_text() == ""


def test_jitter_per_side_within_bounds(built: Built) -> None:
    folder = export(built, crops_per_instance=40)
    boxes = {
        a["id"]: a["bbox"]
        for s in built.info.splits
        for a in COCO(str(annotation_file(built.root, s))).dataset["annotations"]
    }
    fractions = []
    for robot_type in built.info.categories:
        for split in built.info.splits:
            for row in read_index(folder / robot_type / split / "index.jsonl"):
                x, y, w, h = boxes[row["annotation_id"]]
                cx, cy, cw, ch = row["box_xywh"]
                sides = [(x - cx) / w, (y - cy) / h, (cx + cw - x - w) / w, (cy + ch - y - h) / h]
                for frac, length in zip(sides, (w, h, w, h), strict=True):
                    slack = 0.5 / length + 1e-9  # windows are rounded to whole pixels
                    assert -0.10 - slack <= frac <= 0.15 + slack
                fractions.append(sides)
    f = np.array(fractions)
    assert len(f) == 40 * 6
    assert f.min() < -0.07
    assert f.max() > 0.12  # the whole range is used
    # Sides are drawn independently: left and right jitter are uncorrelated.
    assert abs(np.corrcoef(f[:, 0], f[:, 2])[0, 1]) < 0.3


def measure_heading(crop: np.ndarray, bgr: tuple[int, int, int]) -> float:
    """Heading of an arrow of colour ``bgr`` from pixels alone: principal axis of its
    pixels, pointing to the side that reaches farther from the centroid (the tip)."""
    mask = (np.abs(crop.astype(int) - np.array(bgr)).max(axis=2) < 60).astype(np.uint8)
    m = cv2.moments(mask, binaryImage=True)
    cx, cy = m["m10"] / m["m00"], m["m01"] / m["m00"]
    angle = 0.5 * math.atan2(2 * m["mu11"], m["mu20"] - m["mu02"])
    dx, dy = math.cos(angle), math.sin(angle)
    ys, xs = np.nonzero(mask)
    proj = (xs - cx) * dx + (ys - cy) * dy
    if -proj.min() > proj.max():
        dx, dy = -dx, -dy
    return math.degrees(math.atan2(-dy, dx)) % 360  # y points down


def test_heading_measured_from_crop_pixels(tmp_path: Path) -> None:
    headings = [0.0, 33.0, 90.0, 147.5, 200.0, 271.0, 333.3]
    frames = [
        ("train", [Robot("sphero", "red", (48.0, 32.0), h, length=44.0, width=20.0)])
        for h in headings
    ]
    built = build_dataset(tmp_path / "h", frames)
    folder = export(built, crops_per_instance=4, size=96)
    rows = read_index(folder / "sphero" / "train" / "index.jsonl")
    assert len(rows) == 4 * len(headings)
    for row in rows:
        crop = cv2.imread(str(folder / "sphero" / "train" / row["file"]))
        measured = measure_heading(crop, COLORS["red"])
        error = abs((measured - row["heading_deg"] + 180) % 360 - 180)
        assert error < 4.0, (row, measured)


def test_cut_square_crop_pads_bands_and_outside_frame() -> None:
    frame = background(20, 10)
    pad = (255, 0, 255)
    # A 6 x 4 window hanging 2 px above the frame: square side 6, 1 px bands above/below.
    crop = cut_square_crop(frame, (3, -2, 6, 4), size=6, pad_bgr=pad)
    expected = np.empty((6, 6, 3), np.uint8)
    for r in range(6):
        for c in range(6):
            fy, fx = -2 + (r - 1), 3 + c  # square row r shows window row r - 1
            inside = 0 <= r - 1 < 4 and 0 <= fy < 10
            expected[r, c] = frame[fy, fx] if inside else pad
    np.testing.assert_array_equal(crop, expected)
    # Resizing keeps the square: a 2x shrink of a 12 x 12 square is 6 x 6, not stretched.
    small = cut_square_crop(frame, (0, 0, 12, 6), size=6, pad_bgr=pad)
    assert small.shape == (6, 6, 3)
    assert np.all(small[0] == pad)  # the top band
    assert np.all(small[-1] == pad)  # the bottom band


def test_border_crop_is_padded_beyond_the_frame(built: Built) -> None:
    folder = export(built, crops_per_instance=8, pad_color=(255, 0, 255))
    pad_bgr = (255, 0, 255)  # RGB (255, 0, 255) is the same in BGR
    width = built.info.image_width
    checked = 0
    for row in read_index(folder / "copter" / "val" / "index.jsonl"):
        x, y, w, h = (int(v) for v in row["box_xywh"])
        crop = cv2.imread(str(folder / "copter" / "val" / row["file"]))
        side = max(w, h)
        scale = 128 / side
        ox, oy = (side - w) // 2, (side - h) // 2
        if y < 0:  # rows of the window above the frame are padding
            last = int((oy - y - 1) * scale) - 1  # minus a blended source row
            assert np.all(crop[: max(last, 1)] == pad_bgr)
            checked += 1
        if x + w > width:  # columns right of the frame edge are padding
            first = int(np.ceil((ox + width - x + 1) * scale)) + 1
            assert np.all(crop[:, first:] == pad_bgr)
            checked += 1
    assert checked >= 3


def test_crops_per_identity_balanced_exactly(built: Built) -> None:
    folder = export(built, crops_per_identity={"train": 5})
    train = read_index(folder / "sphero" / "train" / "index.jsonl")
    train += read_index(folder / "copter" / "train" / "index.jsonl")
    assert Counter(r["identity"] for r in train) == {"red": 5, "green": 5, "A": 5}
    # Two red instances: 3 + 2 crops, the earlier one gets the extra crop.
    red = Counter(r["annotation_id"] for r in train if r["identity"] == "red")
    assert sorted(red.items()) == [(1, 3), (3, 2)]
    # val has no quota: one crop per instance.
    assert len(read_index(folder / "copter" / "val" / "index.jsonl")) == 1


def test_quota_below_count_takes_first_instances(built: Built) -> None:
    folder = export(built, crops_per_identity={"train": 1})
    rows = read_index(folder / "sphero" / "train" / "index.jsonl")
    assert sorted((r["identity"], r["annotation_id"]) for r in rows) == [("green", 4), ("red", 1)]


def test_quota_for_a_missing_identity_is_an_error(built: Built) -> None:
    with pytest.raises(RecipeError, match=r"sphero/red in split 'val'") as err:
        export(built, crops_per_identity=3)
    assert "export_options.stage2.crops_per_identity" in str(err.value)
    with pytest.raises(RecipeError, match=r"unknown split\(s\) \['tran'\]"):
        export(built, crops_per_identity={"tran": 3})


def all_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_deterministic_and_seeded(tmp_path: Path) -> None:
    a = all_bytes(export(build_dataset(tmp_path / "a", STANDARD_FRAMES), crops_per_instance=2))
    b = all_bytes(export(build_dataset(tmp_path / "b", STANDARD_FRAMES), crops_per_instance=2))
    assert a == b
    other_seed = DatasetInfo(**{**INFO.__dict__, "seed": INFO.seed + 1})
    c_built = build_dataset(tmp_path / "c", STANDARD_FRAMES, other_seed)
    c = all_bytes(export(c_built, crops_per_instance=2))
    assert a.keys() == c.keys()
    assert a != c


def test_crops_of_an_image_depend_on_seed_and_index_only(built: Built, tmp_path: Path) -> None:
    full = export(built, crops_per_instance=3)
    # Image 4 alone (same index, so same generator) gives the same crops.
    alone_root = tmp_path / "alone"
    alone_root.mkdir()
    (alone_root / "images").symlink_to(built.root / "images")
    exporter = Stage2Exporter(alone_root, built.info, Stage2Options(crops_per_instance=3))
    run_exporters(alone_root, built.info, built.samples[4:], [exporter])

    def crops(folder: Path) -> dict[tuple[int, int], tuple[list[float], bytes]]:
        base = folder / "sphero" / "train"
        return {
            (r["image_id"], r["crop_index"]): (r["box_xywh"], (base / r["file"]).read_bytes())
            for r in read_index(base / "index.jsonl")
            if r["image_id"] == 5
        }

    assert crops(alone_root / "stage2") == crops(full)
    assert len(crops(full)) == 3


def test_bad_options() -> None:
    with pytest.raises(ValidationError, match="jitter_range"):
        Stage2Options(jitter_range=(0.2, 0.1))
    with pytest.raises(ValidationError, match="not both"):
        Stage2Options(crops_per_instance=2, crops_per_identity=10)
    with pytest.raises(ValidationError, match="extra"):
        Stage2Options.model_validate({"crop_size": 64})
    with pytest.raises(ValidationError):
        Stage2Options(size=0)


def test_unknown_identity_names_the_frame(built: Built) -> None:
    info = DatasetInfo(**{**INFO.__dict__, "identities": {"sphero": ("red",), "copter": ("A",)}})
    with pytest.raises(OutputError, match=r"'green'.*not in the dataset's identities"):
        export(built, info)
