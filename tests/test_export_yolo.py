"""YOLO and YOLO-OBB exports: labels against COCO, data.yaml, linked images, oriented
rectangles against rectangles drawn and measured from mask pixels, corner order."""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from export_helpers import STANDARD_FRAMES, Built, Robot, build_dataset, run_exporters
from hypothesis import given, settings
from hypothesis import strategies as st
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pydantic import ValidationError

from robcompose.dataset import annotation_file
from robcompose.export.yolo import YOLOExporter, YOLOOBBExporter, YOLOOptions, oriented_corners
from robcompose.geometry import mask_to_box, mask_to_oriented_box

TOL = 5e-7 + 1e-12  # labels carry 6 decimals (half a unit of the last one)


def export(built: Built, cls: type = YOLOExporter, **options: object) -> Path:
    exporter = cls(built.root, built.info, YOLOOptions(**options))  # type: ignore[arg-type]
    run_exporters(built.root, built.info, built.samples, [exporter])
    return built.root / cls.folder


@pytest.fixture
def built(tmp_path: Path) -> Built:
    return build_dataset(tmp_path / "ds", STANDARD_FRAMES)


def parse_labels(path: Path) -> list[tuple[int, list[float]]]:
    """Ultralytics' reading: whitespace-separated numbers, class first."""
    rows = []
    for line in path.read_text().splitlines():
        parts = line.split()
        rows.append((int(parts[0]), [float(v) for v in parts[1:]]))
    return rows


def coco_by_image(built: Built, split: str) -> tuple[COCO, dict[str, list[dict]]]:
    coco = COCO(str(annotation_file(built.root, split)))
    out = {}
    for image in coco.dataset["images"]:
        anns = sorted(coco.imgToAnns[image["id"]], key=lambda a: a["id"])
        out[image["file_name"]] = [a for a in anns if a["bbox"][2] > 0 and a["bbox"][3] > 0]
    return coco, out


def check_layout(built: Built, folder: Path) -> None:
    data = yaml.safe_load((folder / "data.yaml").read_text())
    assert "path" not in data
    assert data["names"] == dict(enumerate(built.info.categories))
    assert data["nc"] == len(built.info.categories)
    assert data["train"] == "images/train"
    assert data["val"] == "images/val"
    for split in built.info.splits:
        for image in (folder / "images" / split).iterdir():
            src = built.root / "images" / split / image.name
            assert image.read_bytes() == src.read_bytes()  # never re-encoded
            # Ultralytics finds the label by swapping /images/ for /labels/ and the suffix.
            label = Path(str(image).replace("/images/", "/labels/")).with_suffix(".txt")
            assert label.is_file()


def check_yolo_export(built: Built, folder: Path) -> None:
    """Every label line against the COCO visible boxes."""
    check_layout(built, folder)
    w, h = built.info.image_width, built.info.image_height
    for split in built.info.splits:
        _, anns_of = coco_by_image(built, split)
        for file_name, anns in anns_of.items():
            rows = parse_labels(folder / "labels" / split / f"{Path(file_name).stem}.txt")
            assert [c for c, _ in rows] == [a["category_id"] - 1 for a in anns]
            for (_, values), ann in zip(rows, anns, strict=True):
                x, y, bw, bh = ann["bbox"]
                expected = [(x + bw / 2) / w, (y + bh / 2) / h, bw / w, bh / h]
                np.testing.assert_allclose(values, expected, rtol=0, atol=TOL)


def test_yolo_round_trip_against_coco(built: Built) -> None:
    folder = export(built)
    assert yaml.safe_load((folder / "data.yaml").read_text())["names"] == {0: "sphero", 1: "copter"}
    check_yolo_export(built, folder)
    assert (folder / "labels" / "val" / "000002.txt").read_text() == ""  # no robots


def test_images_are_hard_links_or_copies(built: Built) -> None:
    linked = export(built)
    src = built.root / "images" / "train" / "000000.png"
    assert os.stat(linked / "images" / "train" / "000000.png").st_ino == os.stat(src).st_ino
    built2 = build_dataset(built.root.parent / "copy", STANDARD_FRAMES)
    copied = export(built2, images="copy")
    dst = copied / "images" / "train" / "000000.png"
    src2 = built2.root / "images" / "train" / "000000.png"
    assert os.stat(dst).st_ino != os.stat(src2).st_ino
    assert dst.read_bytes() == src2.read_bytes()


def polygon_area_y_down(p: np.ndarray) -> float:
    """Shoelace sum in pixel coordinates: positive = clockwise as seen on the screen."""
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def check_yolo_obb_export(built: Built, folder: Path) -> None:
    """Every OBB against the instance's visible mask and heading."""
    check_layout(built, folder)
    w, h = built.info.image_width, built.info.image_height
    for split in built.info.splits:
        _, anns_of = coco_by_image(built, split)
        for file_name, anns in anns_of.items():
            rows = parse_labels(folder / "labels" / split / f"{Path(file_name).stem}.txt")
            assert [c for c, _ in rows] == [a["category_id"] - 1 for a in anns]
            for (_, values), ann in zip(rows, anns, strict=True):
                assert len(values) == 8
                assert min(values) >= 0.0
                assert max(values) <= 1.0
                corners = np.array(values).reshape(4, 2) * [w, h]
                check_obb(corners, mask_utils.decode(ann["segmentation"]), ann)


def check_obb(corners: np.ndarray, mask: np.ndarray, ann: dict) -> None:
    heading = ann["attributes"]["heading_deg"]
    ys, xs = np.nonzero(mask)
    clipped = bool(np.any(corners <= 1e-9)) or bool(
        np.any(corners >= np.array(mask.shape[::-1]) - 1e-9)
    )
    assert polygon_area_y_down(corners) > 0  # clockwise on screen
    if clipped:
        return  # corners moved onto the frame edge: no longer the rectangle (see docs)
    # Every visible pixel centre lies inside the rectangle (tolerance: 6 decimals).
    poly = corners.astype(np.float32).reshape(-1, 1, 2)
    for x, y in zip(xs, ys, strict=True):
        assert cv2.pointPolygonTest(poly, (float(x + 0.5), float(y + 0.5)), True) >= -0.01
    # A rectangle whose first edge is the front: centre -> middle of edge 1-2 = heading.
    e1, e2 = corners[1] - corners[0], corners[2] - corners[1]
    assert abs(float(np.dot(e1, e2))) < 1e-3 * np.linalg.norm(e1) * np.linalg.norm(e2) + 1e-4
    front = (corners[0] + corners[1]) / 2 - corners.mean(axis=0)
    measured = math.degrees(math.atan2(-front[1], front[0])) % 360
    assert abs((measured - heading + 180) % 360 - 180) < 1e-3
    # Tight: each side touches the mask within one pixel (pixel squares reach 0.71 px).
    pts = np.stack([xs + 0.5, ys + 0.5], axis=1)
    for k in range(4):
        a, b = corners[k], corners[(k + 1) % 4]
        edge = (b - a) / np.linalg.norm(b - a)
        inward = np.array([-edge[1], edge[0]])  # clockwise on screen: inside is to the right
        inward = inward if np.dot(corners.mean(axis=0) - a, inward) > 0 else -inward
        distance = (pts - a) @ inward
        assert distance.min() < 0.75


def test_yolo_obb_round_trip(built: Built) -> None:
    check_yolo_obb_export(built, export(built, YOLOOBBExporter))


@pytest.mark.parametrize("heading", [0.0, 30.0, 90.0, 161.0, 245.0, 300.0])
def test_obb_matches_a_drawn_rectangle(tmp_path: Path, heading: float) -> None:
    """A rectangular robot drawn at a known pose: the OBB is that rectangle to ~1 px, with
    its front edge first, and never smaller than OpenCV's minimum-area rectangle."""
    length, width, centre = 30.0, 14.0, np.array([48.0, 32.0])
    t = math.radians(heading)
    front, right = np.array([math.cos(t), -math.sin(t)]), np.array([math.sin(t), math.cos(t)])
    drawn = np.array(
        [
            centre + length / 2 * front - width / 2 * right,  # front-left
            centre + length / 2 * front + width / 2 * right,  # front-right
            centre - length / 2 * front + width / 2 * right,  # back-right
            centre - length / 2 * front - width / 2 * right,  # back-left
        ]
    )
    built = build_dataset(tmp_path / "r", [("train", [Robot("sphero", "red", (48.0, 32.0), 0)])])
    # Rasterise by pixel centres: pixel (c, r) is robot when (c + .5, r + .5) is inside.
    yy, xx = np.mgrid[0:64, 0:96]
    rel = np.stack([xx + 0.5, yy + 0.5], axis=-1) - centre
    inside = (np.abs(rel @ front) <= length / 2) & (np.abs(rel @ right) <= width / 2)
    mask = inside.astype(np.uint8)
    rle = mask_utils.encode(np.asfortranarray(mask))
    inst = built.samples[0].instances[0]
    from dataclasses import replace

    ys, xs = np.nonzero(mask)
    box = (float(xs.min()), float(ys.min()), float(np.ptp(xs) + 1), float(np.ptp(ys) + 1))
    new = replace(
        inst,
        heading_deg=heading,
        bbox=box,
        area=int(mask.sum()),
        segmentation={"size": list(rle["size"]), "counts": rle["counts"].decode()},
    )
    sample = replace(built.samples[0], instances=(new,))
    exporter = YOLOOBBExporter(built.root, built.info)
    run_exporters(built.root, built.info, [sample], [exporter])
    [(cls, values)] = parse_labels(built.root / "yolo_obb" / "labels" / "train" / "000000.txt")
    corners = np.array(values).reshape(4, 2) * [96, 64]
    assert cls == 0
    np.testing.assert_allclose(corners, drawn, atol=1.0)
    check_obb(corners, mask, {"attributes": {"heading_deg": heading}})
    (rw, rh) = cv2.minAreaRect(np.stack([xs, ys], 1).astype(np.float32))[1]
    ours = abs(polygon_area_y_down(corners))
    assert ours >= (rw + 1) * (rh + 1) - 2.0  # minAreaRect spans pixel centres: +1 px sides


def test_obb_corners_clipped_at_the_border(built: Built) -> None:
    folder = export(built, YOLOOBBExporter)
    [(cls, values)] = parse_labels(folder / "labels" / "val" / "000003.txt")
    assert cls == 1
    assert min(values) >= 0.0
    assert max(values) <= 1.0
    assert 1.0 in values  # the border-cut copter's rectangle reached past the right edge
    sample = built.samples[3]
    unclipped = oriented_corners(sample.instances[0]) / [sample.width, sample.height]
    np.testing.assert_allclose(values, np.clip(unclipped, 0, 1).reshape(-1), atol=TOL)
    assert unclipped.max() > 1.0


def test_bad_options() -> None:
    with pytest.raises(ValidationError):
        YOLOOptions(images="symlink")  # type: ignore[arg-type]
    with pytest.raises(ValidationError, match="extra"):
        YOLOOptions.model_validate({"path": "/x"})


def test_oriented_corners_use_the_whole_mask_when_the_box_disagrees(built: Built) -> None:
    from dataclasses import replace

    inst = built.samples[0].instances[1]
    mask = mask_utils.decode(dict(inst.segmentation))
    expected = mask_to_oriented_box(mask, inst.heading_deg)
    assert expected is not None
    np.testing.assert_allclose(oriented_corners(inst), expected, atol=1e-9)
    shrunk = replace(inst, bbox=(inst.bbox[0] + 4, inst.bbox[1] + 4, 3.0, 3.0))
    np.testing.assert_allclose(oriented_corners(shrunk), expected, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(
    cells=st.lists(st.tuples(st.integers(0, 11), st.integers(0, 15)), min_size=1, max_size=30),
    heading=st.floats(0.0, 359.999),
)
def test_oriented_box_encloses_every_pixel_square(
    cells: list[tuple[int, int]], heading: float
) -> None:
    """Property: all four corners of every mask pixel lie inside the oriented rectangle;
    heading 0 gives exactly the axis-aligned tight box; the front edge comes first."""
    mask = np.zeros((12, 16), bool)
    for r, c in cells:
        mask[r, c] = True
    corners = mask_to_oriented_box(mask, heading)
    assert corners is not None
    t = math.radians(heading)
    front = np.array([math.cos(t), -math.sin(t)])
    left = np.array([-math.sin(t), -math.cos(t)])
    along, across = corners @ front, corners @ left
    ys, xs = np.nonzero(mask)
    squares = np.concatenate([np.stack([xs + dx, ys + dy], 1) for dx in (0, 1) for dy in (0, 1)])
    assert (squares @ front).min() >= along.min() - 1e-9
    assert (squares @ front).max() <= along.max() + 1e-9
    assert (squares @ left).min() >= across.min() - 1e-9
    assert (squares @ left).max() <= across.max() + 1e-9
    # Tight: the extremes are reached by pixel corners.
    assert abs((squares @ front).max() - along.max()) < 1e-9
    assert abs((squares @ left).min() - across.min()) < 1e-9
    # Corners 1 and 2 are the front ones, 1 on the left.
    assert along[0] == pytest.approx(along.max())
    assert along[1] == pytest.approx(along.max())
    assert across[0] == pytest.approx(across.max())
    box = mask_to_oriented_box(mask, 0.0)
    x, y, w, h = mask_to_box(mask)  # type: ignore[misc]
    np.testing.assert_allclose(box, [[x + w, y], [x + w, y + h], [x, y + h], [x, y]], atol=1e-12)
