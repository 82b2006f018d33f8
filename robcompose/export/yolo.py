"""Ultralytics YOLO exports: axis-aligned detection (``yolo``) and oriented boxes
(``yolo_obb``). Both write the Ultralytics layout into their own folder::

    yolo/data.yaml                    names (class id = category position, from 0), splits
    yolo/images/<split>/<frame>       hard links to DATASET/images/<split>/<frame> (a copy
                                      where linking fails); never re-encoded
    yolo/labels/<split>/<stem>.txt    one line per instance with a visible pixel

``yolo`` lines: ``cls xc yc w h``, the visible box's centre and size divided by the frame
width / height. ``yolo_obb`` lines: ``cls x1 y1 x2 y2 x3 y3 x4 y4``, the corners of the
tightest rectangle around the instance's visible-mask pixels with sides along and across
its heading (:func:`robcompose.geometry.mask_to_oriented_box`), divided by the frame size.
Corner order (DOTA's, clockwise on screen): front-left, front-right, back-right, back-left,
so the first edge (1 -> 2) is the robot's front and the heading points from the rectangle's
centre to the middle of that edge. A rotated rectangle may reach past the frame although its
pixels do not; Ultralytics rejects label files with coordinates beyond [0, 1] (1 %
tolerance), so each corner coordinate is clipped to [0, 1] (near the border the written
quadrilateral is then the rectangle cut by the frame edge, no longer a rectangle).
Numbers are written with 6 decimals (1e-6 of the frame side).

In ``robcompose generate`` the label files and image links are made by the workers, in their
shard's folder (:meth:`_UltralyticsExporter.shard_part`); the assembly hard-links them into
the dataset with the frames, so the parent writes no per-image file of its own.

``data.yaml`` has no ``path:`` key: Ultralytics' ``check_det_dataset`` then takes the folder
of the YAML file itself as the dataset root, so the export can be moved or read from any
working directory (a *relative* ``path:`` would be resolved against Ultralytics'
``datasets_dir`` setting instead). ``train:`` is the split named ``train`` (else the first
split), ``val:`` the split named ``val`` (else the next split, else the train split), and
``test:`` the split named ``test`` when there is one.
"""

from __future__ import annotations

import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pycocotools import mask as mask_utils
from pydantic import BaseModel, ConfigDict

from robcompose.dataset import link_or_copy, split_roles
from robcompose.errors import InputError, OutputError
from robcompose.export.base import Exporter
from robcompose.geometry import BoxFormat, convert_boxes, mask_to_oriented_box
from robcompose.images import write_bytes_atomic
from robcompose.records import Instance, Sample

DATA_YAML = "data.yaml"
DECIMALS = 6


class YOLOOptions(BaseModel):
    """``export_options.yolo`` / ``export_options.yolo_obb``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    images: Literal["link", "copy"] = "link"
    """``link``: hard links (copies where the file system refuses); ``copy``: always copy."""


def _fmt(values: Sequence[float]) -> str:
    return " ".join(f"{v:.{DECIMALS}f}" for v in values)


class _UltralyticsExporter(Exporter):
    """Shared layout of the two Ultralytics exports; subclasses format one label line."""

    Options = YOLOOptions

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._opts = YOLOOptions.model_validate(self.options.model_dump())

    def label_line(self, inst: Instance, sample: Sample) -> str | None:
        """One label line (no newline) or None to leave the instance out."""
        raise NotImplementedError

    def image_target(self, sample: Sample) -> Path:
        return self.out_dir / "images" / sample.split / sample.file_name

    def label_target(self, sample: Sample) -> Path:
        return self.out_dir / "labels" / sample.split / f"{Path(sample.file_name).stem}.txt"

    def add(self, sample: Sample) -> None:
        self.add_part(sample, self.shard_part(sample))

    def add_part(self, sample: Sample, part: bytes) -> None:
        """Nothing left to do: :meth:`shard_part` wrote the sample's files."""
        self._check_split(sample)

    def _check_split(self, sample: Sample) -> None:
        if sample.split not in self.info.splits:
            raise ValueError(f"sample split {sample.split!r} is not one of {self.info.splits}")

    def shard_part(self, sample: Sample) -> bytes:
        """Write the sample's label file and image link under :attr:`out_dir` (in a generate
        worker: the shard's folder, which the assembly links into the dataset as it is);
        the part itself is empty."""
        self._check_split(sample)
        lines = []
        for inst in sample.instances:
            if inst.bbox[2] <= 0 or inst.bbox[3] <= 0:
                continue  # no visible pixel: not a labelled object
            line = self.label_line(inst, sample)
            if line is not None:
                lines.append(line + "\n")
        self._place_image(sample)
        # An image without robots still gets its (empty) label file: explicit background.
        write_bytes_atomic(self.label_target(sample), "".join(lines).encode("utf-8"))
        return b""

    def _place_image(self, sample: Sample) -> None:
        src, dst = self.image_path(sample), self.image_target(sample)
        if not src.is_file():
            raise InputError("frame not found", where=src)
        if dst.exists():
            raise OutputError("two frames of the split have the same file name", where=dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        if self._opts.images == "link":
            link_or_copy(src, dst)
        else:
            shutil.copyfile(src, dst)

    def close(self) -> None:
        for split in self.info.splits:
            (self.out_dir / "images" / split).mkdir(parents=True, exist_ok=True)
            (self.out_dir / "labels" / split).mkdir(parents=True, exist_ok=True)
        data: dict[str, Any] = {
            "names": dict(enumerate(self.info.categories)),
            "nc": len(self.info.categories),
        }
        for role, split in split_roles(self.info.splits).items():
            data[role] = f"images/{split}"
        header = (
            f"# robcompose {self.name} export. No `path:` key on purpose: Ultralytics then\n"
            "# uses this file's folder as the dataset root, wherever it is run from.\n"
        )
        text = header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
        write_bytes_atomic(self.out_dir / DATA_YAML, text.encode("utf-8"))


class YOLOExporter(_UltralyticsExporter):
    """Ultralytics detection: ``cls xc yc w h`` of the visible box, normalised."""

    name = "yolo"
    folder = "yolo"

    def label_line(self, inst: Instance, sample: Sample) -> str | None:
        cx, cy, w, h = convert_boxes(inst.bbox, BoxFormat.XYWH, BoxFormat.CXCYWH)
        scale = np.array([sample.width, sample.height, sample.width, sample.height], float)
        values = np.clip(np.array([cx, cy, w, h]) / scale, 0.0, 1.0)
        return f"{self.info.categories.index(inst.robot_type)} {_fmt(values.tolist())}"


class YOLOOBBExporter(_UltralyticsExporter):
    """Ultralytics OBB: the heading-aligned rectangle of the visible mask, 4 corners."""

    name = "yolo_obb"
    folder = "yolo_obb"

    def label_line(self, inst: Instance, sample: Sample) -> str | None:
        corners = oriented_corners(inst)
        if corners is None:
            return None
        norm = np.clip(corners / np.array([sample.width, sample.height], float), 0.0, 1.0)
        return f"{self.info.categories.index(inst.robot_type)} {_fmt(norm.reshape(-1).tolist())}"


def oriented_corners(inst: Instance) -> np.ndarray | None:
    """Pixel corners ``(4, 2)`` of the instance's heading-aligned visible-mask rectangle
    (front-left, front-right, back-right, back-left), or None for an empty mask."""
    rle = {"size": list(inst.segmentation["size"]), "counts": inst.segmentation["counts"]}
    mask = mask_utils.decode(rle)
    # The visible box holds the mask: projecting only its pixels is ~30x faster on big
    # frames. Fall back to the whole mask if the box and area disagree with it.
    x, y, w, h = inst.bbox
    x0, y0 = max(int(x) - 1, 0), max(int(y) - 1, 0)
    region = mask[y0 : int(y + h) + 2, x0 : int(x + w) + 2]
    if int(np.count_nonzero(region)) != inst.area:
        region, x0, y0 = mask, 0, 0
    corners = mask_to_oriented_box(region, inst.heading_deg)
    return None if corners is None else corners + np.array([x0, y0], dtype=np.float64)
