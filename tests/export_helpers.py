"""Hand-made datasets for the export tests: frames drawn here, labels known exactly.

Each robot is an asymmetric arrow (tip at the front, notched back) drawn with OpenCV's
sub-pixel polygon fill at a known centre and heading. Later robots occlude earlier ones;
each instance's visible mask is its own pixels minus those of robots drawn after it, and its
box, area and RLE come from that mask. A dataset folder gets the frames, the COCO files
(robcompose's own COCO writer) and a manifest, so ``robcompose export`` can read it back.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray
from pycocotools import mask as mask_utils

from robcompose.dataset import MANIFEST_FORMAT, DatasetInfo
from robcompose.export.base import Exporter
from robcompose.export.coco import COCOExporter
from robcompose.geometry import mask_to_box
from robcompose.images import write_image
from robcompose.records import Instance, Sample

W, H = 96, 64
INFO = DatasetInfo(
    categories=("sphero", "copter"),
    identities={"sphero": ("red", "green"), "copter": ("A",)},
    splits=("train", "val"),
    image_width=W,
    image_height=H,
    seed=11,
    image_format="png",
)
COLORS = {"red": (40, 40, 230), "green": (40, 210, 60), "A": (230, 120, 30)}  # BGR


@dataclass(frozen=True)
class Robot:
    robot_type: str
    identity: str
    center: tuple[float, float]
    heading_deg: float
    length: float = 24.0
    width: float = 12.0


def arrow_polygon(robot: Robot) -> NDArray[np.float64]:
    """Arrow corners (pixel-corner frame): tip, right back, notch, left back."""
    h = math.radians(robot.heading_deg)
    front = np.array([math.cos(h), -math.sin(h)])
    right = np.array([math.sin(h), math.cos(h)])  # robot's right, seen from the camera
    half_l, half_w = robot.length / 2, robot.width / 2
    local = [(half_l, 0.0), (-half_l, half_w), (-half_l / 3, 0.0), (-half_l, -half_w)]
    c = np.array(robot.center)
    return np.array([c + a * front + b * right for a, b in local])


def arrow_mask(robot: Robot, width: int = W, height: int = H) -> NDArray[np.bool_]:
    """Pixels whose centre lies in the arrow, ``(height, width)`` bool."""
    canvas = np.zeros((height, width), np.uint8)
    # OpenCV puts pixel (c, r) at the point (c, r); ours is at (c + 0.5, r + 0.5).
    pts = np.round((arrow_polygon(robot) - 0.5) * 16).astype(np.int32)
    cv2.fillPoly(canvas, [pts], 255, lineType=cv2.LINE_8, shift=4)
    return canvas > 0


def background(width: int = W, height: int = H) -> NDArray[np.uint8]:
    """A gradient floor (BGR), so a misplaced crop window shows in the pixels."""
    yy, xx = np.mgrid[0:height, 0:width]
    frame = np.empty((height, width, 3), np.uint8)
    frame[..., 0] = (xx * 2) % 256
    frame[..., 1] = (yy * 3) % 256
    frame[..., 2] = 90
    return frame


def encode_rle(mask: NDArray[np.bool_]) -> dict[str, Any]:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(v) for v in rle["size"]], "counts": rle["counts"].decode("ascii")}


@dataclass(frozen=True)
class Built:
    root: Path
    info: DatasetInfo
    samples: list[Sample]
    masks: list[list[NDArray[np.bool_]]]  # visible mask of each instance, per sample
    frames: list[NDArray[np.uint8]]


def build_dataset(
    root: Path,
    frames: Sequence[tuple[str, Sequence[Robot]]],
    info: DatasetInfo = INFO,
    *,
    suffix: str = ".png",
    export_options: Mapping[str, Any] | None = None,
) -> Built:
    """Draw ``(split, robots)`` frames into ``root/images/<split>``, write COCO and the
    manifest."""
    samples, masks, pictures = [], [], []
    for index, (split, robots) in enumerate(frames):
        frame = background(info.image_width, info.image_height)
        full = [arrow_mask(r, info.image_width, info.image_height) for r in robots]
        for robot, m in zip(robots, full, strict=True):
            frame[m] = COLORS[robot.identity]
        instances, visible_masks = [], []
        for k, robot in enumerate(robots):
            visible = full[k].copy()
            for later in full[k + 1 :]:
                visible &= ~later
            box = mask_to_box(visible) or (0.0, 0.0, 0.0, 0.0)
            instances.append(
                Instance(
                    robot_type=robot.robot_type,
                    identity=robot.identity,
                    heading_deg=robot.heading_deg,
                    bbox=box,
                    amodal_bbox=mask_to_box(full[k]) or box,
                    area=int(visible.sum()),
                    segmentation=encode_rle(visible),
                    visible_fraction=float(visible.sum()) / max(1, int(full[k].sum())),
                    crop_id=f"{robot.robot_type}-{robot.identity}",
                )
            )
            visible_masks.append(visible)
        file_name = f"{index:06d}{suffix}"
        write_image(root / "images" / split / file_name, frame)
        samples.append(
            Sample(
                index=index,
                split=split,
                file_name=file_name,
                width=info.image_width,
                height=info.image_height,
                background_source="gradient",
                background_file="",
                instances=tuple(instances),
            )
        )
        masks.append(visible_masks)
        pictures.append(frame)
    run_exporters(root, info, samples, [COCOExporter(root, info)])
    manifest = {
        "format": MANIFEST_FORMAT,
        "dataset_info": info.to_json(),
        "recipe": {"export_options": dict(export_options or {})},
    }
    (root / "manifest.json").write_text(json.dumps(manifest, sort_keys=True), encoding="utf-8")
    return Built(root, info, samples, masks, pictures)


def run_exporters(
    root: Path, info: DatasetInfo, samples: Sequence[Sample], exporters: Sequence[Exporter]
) -> None:
    """Feed samples in order to every exporter, as the pipeline does."""
    for exporter in exporters:
        exporter.__enter__()
    for sample in samples:
        for exporter in exporters:
            exporter.add(sample)
    for exporter in exporters:
        exporter.__exit__(None, None, None)


STANDARD_FRAMES: list[tuple[str, list[Robot]]] = [
    (
        "train",
        [
            Robot("sphero", "red", (20.0, 18.0), 0.0),
            Robot("copter", "A", (60.0, 30.0), 123.0, length=30.0, width=16.0),
        ],
    ),
    # Overlap: the green sphero hides part of the red one.
    (
        "train",
        [
            Robot("sphero", "red", (40.0, 32.0), 215.0),
            Robot("sphero", "green", (50.0, 36.0), 300.0),
        ],
    ),
    ("val", []),  # an image without robots
    # At the frame border: the arrow is cut by the right and top edges.
    ("val", [Robot("copter", "A", (90.0, 4.0), 45.0, length=30.0, width=16.0)]),
    ("train", [Robot("sphero", "green", (30.0, 40.0), 77.5)]),
]
"""Five frames: plain, overlapping, empty, border-cut, and a lone robot."""
