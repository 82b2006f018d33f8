"""Small frozen records shared by every stage, with their invariants checked on construction.

Boxes are ``[x, y, w, h]`` in pixels of the frame named next to them; headings are degrees
in [0, 360) per CONVENTIONS.md (see :mod:`robcompose.geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

CropMethod = Literal["auto", "manual", "imported"]
CROP_METHODS = ("auto", "manual", "imported")
Box = tuple[float, float, float, float]


def _check_box(name: str, box: Box) -> None:
    if len(box) != 4 or not all(math.isfinite(v) for v in box):
        raise ValueError(f"{name} must be 4 finite numbers [x, y, w, h], got {box!r}")
    if box[2] < 0 or box[3] < 0:
        raise ValueError(f"{name} must have w, h >= 0, got {box!r}")


def _check_heading(name: str, heading_deg: float) -> None:
    if not (math.isfinite(heading_deg) and 0.0 <= heading_deg < 360.0):
        raise ValueError(f"{name} must be in [0, 360), got {heading_deg!r}")


@dataclass(frozen=True)
class CropRecord:
    """One aligned RGBA crop of the library (front along +x, heading 0).

    ``source_box`` is the crop's box in the *source frame* before alignment and
    ``source_heading_deg`` the heading the robot had there, so the unrotated crop can be
    reproduced. ``file`` is relative to the library folder; ``width``/``height`` are the
    aligned PNG's size in pixels. ``provenance`` says where an ``imported`` crop came from
    (``format``, ``file``, ``row`` or ``annotation_id``); empty for the croppers' own crops
    and then not written.
    """

    id: str
    robot_type: str
    identity: str
    method: CropMethod
    file: str
    width: int
    height: int
    source_frame: str
    source_box: Box
    source_heading_deg: float
    mask_threshold: float | None = None
    tags: Mapping[str, str] = field(default_factory=dict)
    provenance: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("id", "robot_type", "identity", "file"):
            if not getattr(self, name):
                raise ValueError(f"CropRecord.{name} must be non-empty")
        if self.method not in CROP_METHODS:
            raise ValueError(
                f"CropRecord.method must be one of {', '.join(CROP_METHODS)}, got {self.method!r}"
            )
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"CropRecord size must be positive, got {self.width}x{self.height}")
        _check_box("CropRecord.source_box", self.source_box)
        _check_heading("CropRecord.source_heading_deg", self.source_heading_deg)
        object.__setattr__(self, "source_box", tuple(float(v) for v in self.source_box))
        object.__setattr__(self, "tags", dict(sorted(self.tags.items())))
        object.__setattr__(self, "provenance", dict(sorted(self.provenance.items())))

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (keys as on disk in the library index)."""
        data: dict[str, Any] = {
            "id": self.id,
            "robot_type": self.robot_type,
            "identity": self.identity,
            "method": self.method,
            "file": self.file,
            "width": self.width,
            "height": self.height,
            "source_frame": self.source_frame,
            "source_box": list(self.source_box),
            "source_heading_deg": self.source_heading_deg,
            "mask_threshold": self.mask_threshold,
            "tags": dict(self.tags),
        }
        if self.provenance:
            data["provenance"] = dict(self.provenance)
        return data

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> CropRecord:
        """Inverse of :meth:`to_json`; raises ``KeyError``/``ValueError`` on bad records."""
        return cls(
            id=str(data["id"]),
            robot_type=str(data["robot_type"]),
            identity=str(data["identity"]),
            method=data["method"],
            file=str(data["file"]),
            width=int(data["width"]),
            height=int(data["height"]),
            source_frame=str(data["source_frame"]),
            source_box=tuple(float(v) for v in data["source_box"]),  # type: ignore[arg-type]
            source_heading_deg=float(data["source_heading_deg"]),
            mask_threshold=(
                None if data.get("mask_threshold") is None else float(data["mask_threshold"])
            ),
            tags={str(k): str(v) for k, v in dict(data.get("tags", {})).items()},
            provenance={str(k): str(v) for k, v in dict(data.get("provenance", {})).items()},
        )


@dataclass(frozen=True)
class Instance:
    """One robot as it appears in a composited frame.

    ``bbox`` is tight around the *visible* pixels (frame pixels, ``[x, y, w, h]``);
    ``amodal_bbox`` around the whole pasted crop, clipped to the frame. ``segmentation`` is
    the visible mask as a pycocotools RLE dict (``counts`` as str) of the frame's size;
    ``area`` its pixel count. ``visible_fraction`` = visible pixels / pasted crop pixels
    (including pixels cut off by the frame border).

    Realism options (None when not used, and then not exported): ``truncated`` (the frame
    border cuts the robot; set when the recipe allows truncation), ``floor_position_cm``
    ``(X, Y, altitude)`` and ``floor_heading_deg`` (degrees from floor +X towards +Y) on
    sources with a camera model.
    """

    robot_type: str
    identity: str
    heading_deg: float
    bbox: Box
    amodal_bbox: Box
    area: int
    segmentation: Mapping[str, Any]
    visible_fraction: float
    crop_id: str
    truncated: bool | None = None
    floor_position_cm: tuple[float, float, float] | None = None
    floor_heading_deg: float | None = None

    def __post_init__(self) -> None:
        _check_heading("Instance.heading_deg", self.heading_deg)
        _check_box("Instance.bbox", self.bbox)
        _check_box("Instance.amodal_bbox", self.amodal_bbox)
        if not 0.0 <= self.visible_fraction <= 1.0:
            raise ValueError(
                f"Instance.visible_fraction must be in [0, 1], got {self.visible_fraction}"
            )
        if self.area < 0:
            raise ValueError(f"Instance.area must be >= 0, got {self.area}")


@dataclass(frozen=True)
class Prediction:
    """One robot the two-stage localizer found in a frame (the counterpart of
    :class:`Instance`, without mask).

    ``bbox`` ``[x, y, w, h]`` in full-resolution frame pixels (pixel-corner frame,
    CONVENTIONS.md); ``robot_type`` and its detector ``type_score`` (stage 1); ``identity``,
    ``heading_deg`` (degrees in [0, 360), counter-clockwise on screen) and their scores from
    the type's stage-2 network, all None for a type without one. ``score`` ranks the robot
    for the two-stage mAP: ``type_score * identity_score``, or ``type_score`` alone.
    """

    bbox: Box
    robot_type: str
    type_score: float
    identity: str | None = None
    identity_score: float | None = None
    heading_deg: float | None = None
    heading_score: float | None = None

    def __post_init__(self) -> None:
        _check_box("Prediction.bbox", self.bbox)
        for name in ("type_score", "identity_score", "heading_score"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= value <= 1.0:
                raise ValueError(f"Prediction.{name} must be in [0, 1], got {value}")
        if self.heading_deg is not None:
            _check_heading("Prediction.heading_deg", self.heading_deg)
        if (self.identity is None) != (self.identity_score is None):
            raise ValueError("Prediction.identity and identity_score come together")

    @property
    def score(self) -> float:
        if self.identity_score is None:
            return self.type_score
        return self.type_score * self.identity_score

    def to_json(self) -> dict[str, Any]:
        """The record of ``robcompose localize``'s results.jsonl (and of two-stage
        evaluation): ``bbox``, ``type``, ``type_score``, ``identity``, ``identity_score``,
        ``heading_deg``, ``heading_score``, ``score``."""
        return {
            "bbox": [float(v) for v in self.bbox],
            "type": self.robot_type,
            "type_score": self.type_score,
            "identity": self.identity,
            "identity_score": self.identity_score,
            "heading_deg": self.heading_deg,
            "heading_score": self.heading_score,
            "score": self.score,
        }


@dataclass(frozen=True)
class Sample:
    """One composited frame and its labels.

    ``index`` is the image's position in the run (0-based; what its generators derive
    from); ``file_name`` is the frame's bare name (``000007.jpg``), the frame lying in
    ``DATASET/images/<split>/`` (:func:`robcompose.dataset.image_path`); ``background``
    names the background source and file.
    """

    index: int
    split: str
    file_name: str
    width: int
    height: int
    background_source: str
    background_file: str
    instances: tuple[Instance, ...] = ()

    def __post_init__(self) -> None:
        if self.index < 0:
            raise ValueError(f"Sample.index must be >= 0, got {self.index}")
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"Sample size must be positive, got {self.width}x{self.height}")
        if not self.file_name or Path(self.file_name).name != self.file_name:
            raise ValueError(f"Sample.file_name must be a bare file name, got {self.file_name!r}")
