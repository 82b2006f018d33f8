"""Training augmentation with albumentations 2: heading-exact for stage 2, SSD-style for stage 1.

Stage 1 (paper: "random horizontal and vertical flips and SSD random crop"): flips plus
:class:`SSDRandomCrop`, the TF Object Detection API's ``ssd_random_crop``. Boxes are in
``pascal_voc`` pixels ``[x0, y0, x1, y1]``. A box that leaves the crop is clipped to it and
kept only when at least the sampled overlap threshold of its area stays inside (the same
threshold that chose the crop; see :class:`SSDRandomCrop`); boxes under 1 px in width or
height after clipping are dropped.

Stage 2: albumentations' own angle handling differs between transforms, so the heading is
carried as two plain keypoints (the crop centre and a "nose" point ahead of it along the
heading) and recomputed with :func:`robcompose.geometry.vector_to_heading` after the
transform. A difference of two transformed points is independent of any half-pixel
convention, so the heading stays exact. Flips are opt-in for stage 2: a mirrored letter
marker or LED pattern is a robot that does not exist.

Randomness: each pipeline is an ``A.Compose`` with an explicit ``seed`` (albumentations keeps
its own generators per pipeline, no global state).
"""

from __future__ import annotations

from typing import Any

import albumentations as A
import cv2
import numpy as np
from albumentations.augmentations.crops.transforms import BaseCrop
from numpy.typing import NDArray

from robcompose.geometry import heading_to_vector, vector_to_heading

# TF OD API ssd_random_crop defaults: min object coverage choices (0.0 = no constraint, as
# in its first option) and the same values as box-keeping thresholds.
SSD_MIN_COVERED = (0.0, 0.1, 0.3, 0.5, 0.7, 0.9, 1.0)


class SSDRandomCrop(BaseCrop):
    """SSD random crop (Liu et al. 2016, as in the TF OD API's ``ssd_random_crop``).

    Per image: keep the whole image with probability ``keep_original``; otherwise pick a
    threshold ``c`` from :data:`SSD_MIN_COVERED` and sample up to ``max_trials`` windows with
    area in ``area_range`` of the image and aspect ratio (w/h) in ``aspect_range`` until one
    covers at least ``c`` of some box's area. Boxes of the chosen window keep their clipped
    part when at least ``c`` of their area is inside, else they are dropped. When no window
    qualifies, the image is left whole.
    """

    def __init__(
        self,
        area_range: tuple[float, float] = (0.1, 1.0),
        aspect_range: tuple[float, float] = (0.5, 2.0),
        keep_original: float = 0.15,
        max_trials: int = 50,
        p: float = 1.0,
    ) -> None:
        super().__init__(p=p)
        self.area_range = area_range
        self.aspect_range = aspect_range
        self.keep_original = keep_original
        self.max_trials = max_trials

    def get_params_dependent_on_data(
        self, params: dict[str, Any], data: dict[str, Any]
    ) -> dict[str, Any]:
        height, width = params["shape"][:2]
        whole = {"crop_coords": (0, 0, width, height), "min_covered": 0.0}
        if self.py_random.random() < self.keep_original:
            return whole
        threshold = float(self.py_random.choice(SSD_MIN_COVERED))
        # data["bboxes"]: albumentations' normalised [x0, y0, x1, y1, ...labels] rows.
        boxes = np.asarray(data.get("bboxes", np.zeros((0, 4))), dtype=np.float64)[:, :4]
        boxes = boxes * np.array([width, height, width, height])
        for _ in range(self.max_trials):
            area = self.py_random.uniform(*self.area_range) * width * height
            aspect = self.py_random.uniform(*self.aspect_range)
            w = round(float(np.sqrt(area * aspect)))
            h = round(float(np.sqrt(area / aspect)))
            if not (1 <= w <= width and 1 <= h <= height):
                continue
            x0 = self.py_random.randint(0, width - w)
            y0 = self.py_random.randint(0, height - h)
            if boxes.size == 0 or threshold == 0.0:
                return {"crop_coords": (x0, y0, x0 + w, y0 + h), "min_covered": threshold}
            covered = _coverage(boxes, (x0, y0, x0 + w, y0 + h))
            if np.any(covered >= threshold):
                return {"crop_coords": (x0, y0, x0 + w, y0 + h), "min_covered": threshold}
        return whole

    def apply_to_bboxes(
        self, bboxes: NDArray[np.float64], crop_coords: tuple[int, int, int, int], **params: Any
    ) -> NDArray[np.float64]:
        if len(bboxes) == 0:
            return bboxes
        height, width = params["shape"][:2]
        pixel = np.asarray(bboxes[:, :4], np.float64) * np.array([width, height, width, height])
        keep = _coverage(pixel, crop_coords) >= max(params["min_covered"], 1e-9)
        cropped = super().apply_to_bboxes(bboxes, crop_coords, **params)
        return cropped[keep]


def _coverage(boxes_xyxy: NDArray[np.float64], window: tuple[int, int, int, int]) -> Any:
    """Fraction of each box's area inside ``window`` (all in pixels, xyxy), shape ``(N,)``."""
    x0, y0, x1, y1 = window
    iw = np.clip(np.minimum(boxes_xyxy[:, 2], x1) - np.maximum(boxes_xyxy[:, 0], x0), 0, None)
    ih = np.clip(np.minimum(boxes_xyxy[:, 3], y1) - np.maximum(boxes_xyxy[:, 1], y0), 0, None)
    area = (boxes_xyxy[:, 2] - boxes_xyxy[:, 0]) * (boxes_xyxy[:, 3] - boxes_xyxy[:, 1])
    return iw * ih / np.maximum(area, 1e-12)


def stage1_transform(seed: int, *, flips: bool = True, ssd_crop: bool = True) -> A.Compose:
    """Stage-1 training pipeline: image ``(H, W, 3)`` uint8 + ``bboxes`` pascal_voc pixels
    with label fields ``labels`` and ``indices`` (position of the box in the input)."""
    transforms: list[Any] = []
    if ssd_crop:
        transforms.append(SSDRandomCrop())
    if flips:
        transforms += [A.HorizontalFlip(p=0.5), A.VerticalFlip(p=0.5)]
    return A.Compose(
        transforms,
        bbox_params=A.BboxParams(
            format="pascal_voc",
            label_fields=["labels", "indices"],
            clip=True,
            min_width=1.0,
            min_height=1.0,
        ),
        seed=seed,
    )


def stage2_transform(
    seed: int,
    *,
    flips: bool = False,
    rotate90: bool = True,
    rotate_limit_deg: float = 10.0,
    photometric: bool = True,
    fill: tuple[int, int, int] = (0, 0, 0),
    shift: float = 0.0,
    scale: float = 0.0,
) -> A.Compose:
    """Stage-2 training pipeline for square crops; use :func:`apply_stage2`.

    ``rotate90``: exact quarter turns (no border). ``rotate_limit_deg``: small extra rotation
    (corners filled with ``fill``, the export's ``pad_color`` in the crops' channel order, so
    they look like the padding the network sees at inference: a reflected border would add
    mirrored marker parts; large angles would cut robot corners off the square).
    ``photometric``: brightness/contrast only, never hue (colour can be the identity).
    ``shift`` / ``scale``: box jitter as a detector's boxes have it: the crop moved by up to
    ``shift`` of its side along each axis (uniform) and scaled by a factor in ``[1 - scale,
    1 + scale]`` about its centre, uncovered parts filled with ``fill`` (translation and
    uniform scaling leave the heading unchanged; it is recomputed anyway).
    """
    transforms: list[Any] = []
    if shift > 0 or scale > 0:
        transforms.append(
            A.Affine(
                translate_percent={"x": (-shift, shift), "y": (-shift, shift)},
                scale=(1.0 - scale, 1.0 + scale),
                border_mode=cv2.BORDER_CONSTANT,
                fill=tuple(float(c) for c in fill),
                p=1.0,
            )
        )
    if flips:
        transforms += [A.HorizontalFlip(p=0.5), A.VerticalFlip(p=0.5)]
    if rotate90:
        transforms.append(A.RandomRotate90(p=1.0))
    if rotate_limit_deg > 0:
        transforms.append(
            A.Rotate(
                limit=rotate_limit_deg,
                border_mode=cv2.BORDER_CONSTANT,
                fill=tuple(float(c) for c in fill),
                p=1.0,
            )
        )
    if photometric:
        transforms.append(A.RandomBrightnessContrast(0.2, 0.2, p=0.5))
    return A.Compose(
        transforms,
        keypoint_params=A.KeypointParams(format="xy", remove_invisible=False),
        seed=seed,
    )


def apply_stage2(
    transform: A.Compose, image: NDArray[np.uint8], heading_deg: float
) -> tuple[NDArray[np.uint8], float]:
    """Transform one square crop ``(S, S, 3)`` and its heading (degrees, CONVENTIONS.md).

    The heading rides along as keypoints (centre, centre + S/4 * direction) and is
    recomputed from them after the transform.
    """
    size = image.shape[1], image.shape[0]
    centre = np.array([size[0] / 2.0, size[1] / 2.0])
    nose = centre + heading_to_vector(heading_deg) * (min(size) / 4.0)
    out = transform(image=image, keypoints=np.stack([centre, nose]))
    kp = np.asarray(out["keypoints"], dtype=np.float64)
    d = kp[1, :2] - kp[0, :2]
    return out["image"], float(vector_to_heading(d[0], d[1]))
