"""Stage-2 crop sets (the paper's second stage): per robot type, square crops around each
instance's ground-truth visible box, labelled with identity and heading.

Layout (read by the training adapters)::

    stage2/<type>/classes.json                 ["red", "green", ...]  identity index = position
    stage2/<type>/<split>/index.jsonl          one JSON object per crop, sorted keys
    stage2/<type>/<split>/images/<annotation id>_<crop>.png

How a crop is cut, for the visible box ``[x, y, w, h]`` of an instance:

1. **Jitter.** Each side moves independently by ``f * w`` (left, right) or ``f * h`` (top,
   bottom), ``f`` uniform in ``jitter_range`` (default [-0.10, +0.15]; negative = inward),
   then the window is rounded to whole pixels (at least 1 x 1). ``box_xywh`` in the index is
   that window in source-frame pixels; it may reach beyond the frame.
2. **Pad to square.** The window is centred on a square of side ``max(width, height)``;
   everything in the square that is not window content inside the frame -- the bands that
   make it square *and* any part of the window beyond the frame border -- is ``pad_color``
   (RGB, default black). Context outside the jittered window is never shown.
3. **Resize** the square isotropically to ``size x size`` (INTER_AREA when shrinking,
   INTER_LINEAR when enlarging). No stretching, so the heading in the crop is the robot's
   true ``heading_deg`` unchanged.

Randomness: instance ``a`` of image ``i`` draws from child ``a`` of
``rng.image_rng(seed, i, Stream.EXPORT).spawn(n_instances)``; its crop ``j`` uses that
child's ``j``-th four draws (left, top, right, bottom). Crops therefore depend on
``(seed, i, a, j)`` only, not on workers or on how many crops other instances get.

How many crops: ``crops_per_instance`` (default 1) per instance with a visible pixel; or
``crops_per_identity``, balanced exactly per (type, split, identity): with ``n`` instances of
an identity in the split and a quota ``Q``, if ``n >= Q`` the first ``Q`` instances in image
order give one crop each; otherwise every instance gives ``Q // n`` crops and the first
``Q % n`` one more, so each identity has exactly ``Q`` crops. An identity with no instance
in a split with a quota is an error (it cannot be balanced).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, NonNegativeInt, PositiveInt, model_validator

from robcompose.errors import OutputError
from robcompose.export.base import Exporter
from robcompose.geometry import heading_to_bin
from robcompose.images import Image, read_image, write_bytes_atomic, write_image
from robcompose.records import Box, Sample
from robcompose.rng import Stream, image_rng

FOLDER = "stage2"
CLASSES_NAME = "classes.json"
INDEX_NAME = "index.jsonl"


class Stage2Options(BaseModel):
    """``export_options.stage2``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    size: PositiveInt = 128
    """Side of the square output crops, pixels (the paper's MobileNet input: 128)."""
    jitter_range: tuple[float, float] = (-0.10, 0.15)
    """Per-side jitter as a fraction of the box side; negative = inward."""
    crops_per_instance: PositiveInt | None = None
    """Crops of every instance (default 1); not with ``crops_per_identity``."""
    crops_per_identity: PositiveInt | dict[str, NonNegativeInt] | None = None
    """Exact crops per identity in each split (one number for every split, or per split
    name; splits not named get ``crops_per_instance``)."""
    image_format: Literal["png"] = "png"
    pad_color: tuple[int, int, int] = Field(default=(0, 0, 0))
    """RGB colour of the padding (square bands and beyond the frame border)."""

    @model_validator(mode="after")
    def _check(self) -> Stage2Options:
        lo, hi = self.jitter_range
        if not (-0.5 < lo <= hi):
            raise ValueError(f"jitter_range must satisfy -0.5 < min <= max, got [{lo}, {hi}]")
        if self.crops_per_instance is not None and self.crops_per_identity is not None:
            raise ValueError("give either crops_per_instance or crops_per_identity, not both")
        if not all(0 <= c <= 255 for c in self.pad_color):
            raise ValueError(f"pad_color must be 3 values in 0..255, got {self.pad_color}")
        return self

    def quota(self, split: str) -> int | None:
        """Crops per identity in ``split``, or None for per-instance mode."""
        if isinstance(self.crops_per_identity, dict):
            return self.crops_per_identity.get(split)
        return self.crops_per_identity


@dataclass(frozen=True)
class _Ref:
    """One instance that may give crops: where it is and its labels."""

    index: int  # image index
    position: int  # instance position within the image (its RNG child)
    annotation_id: int
    split: str
    robot_type: str
    identity: str
    heading_deg: float
    bbox: Box


def jitter_window(bbox: Box, fractions: np.ndarray) -> tuple[int, int, int, int]:
    """The jittered crop window ``(x, y, w, h)`` in whole pixels.

    ``fractions`` = (left, top, right, bottom), each a fraction of the box side, positive
    outward. Edges are rounded to the nearest pixel edge; the window keeps at least 1 px.
    """
    x, y, w, h = bbox
    left, top, right, bottom = (float(v) for v in fractions)
    x0 = int(np.floor(x - left * w + 0.5))
    x1 = int(np.floor(x + w + right * w + 0.5))
    y0 = int(np.floor(y - top * h + 0.5))
    y1 = int(np.floor(y + h + bottom * h + 0.5))
    return x0, y0, max(1, x1 - x0), max(1, y1 - y0)


def cut_square_crop(
    frame: Image, window: tuple[int, int, int, int], size: int, pad_bgr: tuple[int, int, int]
) -> Image:
    """Cut ``window`` (x, y, w, h in frame pixels, may exceed the frame) from a BGR frame
    ``(H, W, 3)`` uint8, centre it on a square of side ``max(w, h)`` filled with ``pad_bgr``
    (also where the window leaves the frame), and resize isotropically to ``(size, size, 3)``.
    """
    x, y, w, h = window
    side = max(w, h)
    square = np.empty((side, side, 3), dtype=np.uint8)
    square[:] = np.asarray(pad_bgr, dtype=np.uint8)
    ox, oy = (side - w) // 2, (side - h) // 2  # window's place in the square
    fh, fw = frame.shape[:2]
    sx0, sy0 = max(x, 0), max(y, 0)
    sx1, sy1 = min(x + w, fw), min(y + h, fh)
    if sx1 > sx0 and sy1 > sy0:
        square[oy + sy0 - y : oy + sy1 - y, ox + sx0 - x : ox + sx1 - x] = frame[sy0:sy1, sx0:sx1]
    if side == size:
        return square
    interpolation = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return np.asarray(cv2.resize(square, (size, size), interpolation=interpolation), dtype=np.uint8)


class Stage2Exporter(Exporter):
    """Per robot type, jittered square crops with identity and heading labels."""

    name = "stage2"
    folder = FOLDER
    Options = Stage2Options

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._opts = Stage2Options.model_validate(self.options.model_dump())
        self._refs: list[_Ref] = []
        self._samples: dict[int, Sample] = {}
        self._n_instances: dict[int, int] = {}
        self._next_annotation_id = 1  # as the COCO exporter: 1-based, in image order
        self._last_index = -1

    def add(self, sample: Sample) -> None:
        if sample.index <= self._last_index:
            raise ValueError(
                f"samples must arrive in increasing index order, got {sample.index} "
                f"after {self._last_index}"
            )
        self._last_index = sample.index
        if sample.split not in self.info.splits:
            raise ValueError(f"sample split {sample.split!r} is not one of {self.info.splits}")
        for position, inst in enumerate(sample.instances):
            annotation_id = self._next_annotation_id
            self._next_annotation_id += 1
            if inst.bbox[2] <= 0 or inst.bbox[3] <= 0:
                continue  # nothing visible to crop
            if inst.identity not in self.info.identities.get(inst.robot_type, ()):
                raise OutputError(
                    f"identity {inst.identity!r} of type {inst.robot_type!r} is not in the "
                    f"dataset's identities {list(self.info.identities.get(inst.robot_type, ()))}",
                    where=self.image_path(sample),
                )
            self._refs.append(
                _Ref(
                    index=sample.index,
                    position=position,
                    annotation_id=annotation_id,
                    split=sample.split,
                    robot_type=inst.robot_type,
                    identity=inst.identity,
                    heading_deg=float(inst.heading_deg),
                    bbox=inst.bbox,
                )
            )
        # Only what close() needs to find and re-read the frame.
        self._samples[sample.index] = Sample(
            index=sample.index,
            split=sample.split,
            file_name=sample.file_name,
            width=sample.width,
            height=sample.height,
            background_source="",
            background_file="",
        )
        self._n_instances[sample.index] = len(sample.instances)

    # -- planning ----------------------------------------------------------------------------

    def crop_counts(self) -> list[int]:
        """Crops of each recorded instance (same order as the instances were added)."""
        if isinstance(self._opts.crops_per_identity, dict):
            unknown = sorted(set(self._opts.crops_per_identity) - set(self.info.splits))
            if unknown:
                raise OutputError(
                    f"unknown split(s) {unknown} (the dataset's: {list(self.info.splits)})",
                    where="export_options.stage2.crops_per_identity",
                )
        per_instance = self._opts.crops_per_instance or 1
        counts = [per_instance] * len(self._refs)
        groups: dict[tuple[str, str, str], list[int]] = {}
        for k, ref in enumerate(self._refs):
            groups.setdefault((ref.robot_type, ref.split, ref.identity), []).append(k)
        for split in self.info.splits:
            quota = self._opts.quota(split)
            if quota is None:
                continue
            for robot_type in self.info.categories:
                for identity in self.info.identities.get(robot_type, ()):
                    members = groups.get((robot_type, split, identity), [])
                    if not members and quota > 0:
                        raise OutputError(
                            f"cannot give {quota} crops of {robot_type}/{identity} in split "
                            f"{split!r}: it has no visible instance (generate more images or "
                            "lower the quota)",
                            where="export_options.stage2.crops_per_identity",
                        )
                    n = len(members)
                    for rank, k in enumerate(members):
                        if n >= quota:  # enough instances: the first `quota` in image order
                            counts[k] = 1 if rank < quota else 0
                        else:  # too few: extra jittered crops, the earliest get one more
                            counts[k] = quota // n + (1 if rank < quota % n else 0)
        return counts

    # -- writing -----------------------------------------------------------------------------

    def close(self) -> None:
        counts = self.crop_counts()
        lo, hi = self._opts.jitter_range
        r, g, b = self._opts.pad_color
        rows: dict[tuple[str, str], list[dict[str, Any]]] = {
            (t, s): [] for t in self.info.categories for s in self.info.splits
        }
        frame: Image | None = None
        frame_index = -1
        children: list[np.random.Generator] = []
        for ref, count in zip(self._refs, counts, strict=True):
            if count == 0:
                continue
            if ref.index != frame_index:
                frame_index = ref.index
                frame = read_image(self.image_path(self._samples[ref.index]))
                base = image_rng(self.info.seed, ref.index, Stream.EXPORT)
                children = base.spawn(self._n_instances[ref.index])
            assert frame is not None
            draws = children[ref.position].uniform(lo, hi, size=(count, 4))
            identities = self.info.identities[ref.robot_type]
            folder = self.out_dir / ref.robot_type / ref.split
            for j in range(count):
                window = jitter_window(ref.bbox, draws[j])
                crop = cut_square_crop(frame, window, self._opts.size, (b, g, r))
                file = f"images/{ref.annotation_id:08d}_{j:04d}.png"
                write_image(folder / file, crop)
                rows[(ref.robot_type, ref.split)].append(
                    {
                        "file": file,
                        "identity": ref.identity,
                        "identity_index": identities.index(ref.identity),
                        "heading_deg": ref.heading_deg,
                        "heading_bin": int(heading_to_bin(ref.heading_deg)),
                        "image_id": ref.index + 1,
                        "annotation_id": ref.annotation_id,
                        "crop_index": j,
                        "box_xywh": [float(v) for v in window],
                    }
                )
        for robot_type in self.info.categories:
            classes = list(self.info.identities.get(robot_type, ()))
            write_bytes_atomic(
                self.out_dir / robot_type / CLASSES_NAME,
                (json.dumps(classes, ensure_ascii=False) + "\n").encode("utf-8"),
            )
            for split in self.info.splits:
                lines = [
                    json.dumps(row, sort_keys=True) + "\n" for row in rows[(robot_type, split)]
                ]
                (self.out_dir / robot_type / split / "images").mkdir(parents=True, exist_ok=True)
                write_bytes_atomic(
                    self.out_dir / robot_type / split / INDEX_NAME, "".join(lines).encode("utf-8")
                )


def read_index(path: str | Path) -> list[Mapping[str, Any]]:
    """The rows of a stage-2 ``index.jsonl``."""
    with Path(path).open(encoding="utf-8") as f:
        return [json.loads(line) for line in f if line.strip()]
