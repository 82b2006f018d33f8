"""A cropping run: per-frame results of ``crop auto`` / ``crop manual`` held in memory, then
saved to the library (and masks to a folder) only once every frame has been read.

So bad input anywhere in a sequence (a corrupt frame, a frame of the wrong size) raises before
anything is written, and a run that succeeded is written as a whole.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robcompose.crops.align import align_crop, rotation_between
from robcompose.crops.background import (
    AutoCropParams,
    BackgroundModel,
    FrameSegmentation,
    Status,
    segment_frame,
)
from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.crops.sequence import Frame, check_heading, open_frames
from robcompose.errors import InputError, OutputError
from robcompose.images import Image, encode_image, write_bytes_atomic
from robcompose.records import CropMethod, CropRecord

MASK_THRESHOLD = 0.5
"""Alpha fraction (alpha / 255) from which a crop pixel is robot; stored in every record."""


@dataclass(frozen=True)
class FrameResult:
    """What one frame gave: ``status`` (``ok`` or why it was skipped), a one-line
    ``message``, the segmentation (its ``mask`` is the full-size bool mask), the heading the
    robot had (``None`` when skipped) and the aligned crop to add (``None`` when skipped)."""

    name: str
    source: str
    segmentation: FrameSegmentation
    heading_deg: float | None = None
    crop: NewCrop | None = None

    @property
    def status(self) -> Status:
        return self.segmentation.status

    @property
    def message(self) -> str:
        return self.segmentation.message

    @property
    def mask(self) -> NDArray[np.bool_]:
        return self.segmentation.mask


@dataclass(frozen=True)
class CropRun:
    """All frames of one run, in input order, plus run-level warnings."""

    method: CropMethod
    robot_type: str
    identity: str
    results: tuple[FrameResult, ...]
    warnings: tuple[str, ...] = ()

    @property
    def crops(self) -> list[NewCrop]:
        return [r.crop for r in self.results if r.crop is not None]

    def summary(self) -> dict[str, Any]:
        """``{"frames": n, "crops": n, "skipped": {status: n}}``."""
        skipped = Counter(r.status for r in self.results if r.crop is None)
        return {
            "frames": len(self.results),
            "crops": len(self.crops),
            "skipped": dict(sorted(skipped.items())),
        }

    def skipped(self) -> list[FrameResult]:
        return [r for r in self.results if r.crop is None]


@dataclass(frozen=True)
class HeadingPlan:
    """Where headings come from: one ``heading_deg`` for every frame (a still robot), the
    same as the heading of the first cropped frame with ``track`` (later frames registered
    against it), or a ``per_frame`` mapping frame name -> heading (a CSV)."""

    heading_deg: float | None = None
    track: bool = False
    per_frame: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.heading_deg is None) == (not self.per_frame):
            raise InputError("give either one heading or per-frame headings", where="heading")
        if self.track and self.heading_deg is None:
            raise InputError("tracking needs the first frame's heading", where="track")


class _Headings:
    """Stateful heading source over one run (tracking keeps the first crop)."""

    def __init__(self, plan: HeadingPlan) -> None:
        self.plan = plan
        self.reference: Image | None = None

    def heading(self, frame: Frame, crop: Image) -> float:
        if self.plan.per_frame:
            if frame.name not in self.plan.per_frame:
                raise InputError("no heading given for this frame", where=frame.source)
            return self.plan.per_frame[frame.name]
        first = check_heading(float(self.plan.heading_deg))  # type: ignore[arg-type]
        if not self.plan.track:
            return first
        if self.reference is None:
            self.reference = crop
            return first
        return check_heading(first + rotation_between(self.reference, crop))


def cropped_result(
    frame: Frame,
    seg: FrameSegmentation,
    heading: float | Callable[[Image], float],
    *,
    robot_type: str,
    identity: str,
    method: CropMethod,
    tags: Mapping[str, str],
) -> FrameResult:
    """The result of a frame with one robot: its crop (``seg.crop_bgra()``, cut from
    ``seg.box``) aligned with ``heading``, a number or a function of the unaligned crop
    (tracking)."""
    unaligned = seg.crop_bgra()
    if unaligned is None or seg.box is None:
        raise ValueError(f"frame {frame.name} has no single robot ({seg.status})")
    heading_deg = heading(unaligned) if callable(heading) else heading
    crop = NewCrop(
        rgba=align_crop(unaligned, heading_deg),
        robot_type=robot_type,
        identity=identity,
        method=method,
        source_frame=frame.source,
        source_box=tuple(float(v) for v in seg.box),  # type: ignore[arg-type]
        source_heading_deg=heading_deg,
        mask_threshold=MASK_THRESHOLD,
        tags=dict(tags),
    )
    return FrameResult(frame.name, frame.source, seg, heading_deg, crop)


def as_frames(frames: Iterable[Frame] | Sequence[str | Path]) -> Iterable[Frame]:
    """Frames as given, or opened from a list of image paths / one video path."""
    if isinstance(frames, Sequence) and all(isinstance(f, (str, Path)) for f in frames):
        return open_frames(frames)
    return frames  # type: ignore[return-value]


def auto_crop(
    model: BackgroundModel,
    frames: Iterable[Frame] | Sequence[str | Path],
    *,
    robot_type: str,
    identity: str,
    headings: HeadingPlan,
    params: AutoCropParams | None = None,
    tags: Mapping[str, str] | None = None,
) -> CropRun:
    """Background-subtraction crops of every frame (``crop auto``).

    ``frames``: :class:`Frame` objects or image / video paths. Frames must have the
    background's size (:class:`InputError` naming the frame otherwise).
    Frames without exactly one robot are kept as skipped results with their status. With a
    still robot (one heading, no tracking) a warning names frames whose robot moved by more
    than a quarter of its size from the first cropped frame.
    """
    p = params or AutoCropParams()
    source = _Headings(headings)
    results: list[FrameResult] = []
    for frame in as_frames(frames):
        try:
            seg = segment_frame(model, frame.image, p)
        except InputError as exc:
            raise InputError(exc.message, where=frame.source) from exc
        if seg.status != "ok":
            results.append(FrameResult(frame.name, frame.source, seg))
            continue
        result = cropped_result(
            frame,
            seg,
            partial(source.heading, frame),
            robot_type=robot_type,
            identity=identity,
            method="auto",
            tags=tags or {},
        )
        results.append(result)
    warnings = _still_warnings(results) if not headings.track and not headings.per_frame else []
    return CropRun("auto", robot_type, identity, tuple(results), tuple(warnings))


def _still_warnings(results: list[FrameResult]) -> list[str]:
    """Names of frames whose robot centre moved > 1/4 of its size from the first crop's."""
    boxes = [(r.name, r.segmentation.box) for r in results if r.crop is not None]
    if len(boxes) < 2 or boxes[0][1] is None:
        return []
    x, y, w, h = boxes[0][1]
    cx, cy, size = x + w / 2, y + h / 2, max(w, h)
    moved = [
        name
        for name, b in boxes[1:]
        if b is not None and np.hypot(b[0] + b[2] / 2 - cx, b[1] + b[3] / 2 - cy) > size / 4
    ]
    if not moved:
        return []
    listed = ", ".join(moved[:3]) + (f" and {len(moved) - 3} more" if len(moved) > 3 else "")
    return [
        f"the robot moved in {listed} but one heading was given for all frames: "
        "use --track or --headings if it also turned"
    ]


def save_crops(library: CropLibrary, run: CropRun, *, replace: bool = False) -> list[CropRecord]:
    """Add the run's crops to ``library`` (append-only). With ``replace``, crops already in the
    library from the same source frames, robot type and identity are removed first (the
    explicit overwrite of a re-cropped sequence). Returns the new records."""
    if replace:
        sources = {r.source for r in run.results}
        old = [
            rec.id
            for rec in library.select(run.robot_type, run.identity)
            if rec.source_frame in sources
        ]
        if old:
            library.remove(old)
    return library.add(run.crops) if run.crops else []


def already_cropped(library: CropLibrary, run: CropRun) -> int:
    """How many library crops of this type and identity come from the run's source frames."""
    sources = {r.source for r in run.results}
    return sum(
        1 for rec in library.select(run.robot_type, run.identity) if rec.source_frame in sources
    )


def save_masks(directory: str | Path, run: CropRun) -> list[Path]:
    """Write every frame's full-size binary mask (0 / 255 PNG) as ``directory/<frame name>``
    (a ``.png`` suffix replaces another one). Skipped frames get the mask that was found.
    Nothing is written if a mask would overwrite its own frame (``--save-masks`` pointing at
    the frames' folder)."""
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise OutputError("not a folder", where=out)
    paths = []
    encoded = []
    for r in run.results:
        target = out / (Path(r.name).stem + ".png")
        if target.exists() and target.resolve() == Path(r.source).resolve():
            raise OutputError("the mask would overwrite its own frame", where=target)
        encoded.append((target, encode_image(r.mask.astype(np.uint8) * 255, ".png")))
        paths.append(target)
    for target, data in encoded:
        write_bytes_atomic(target, data)
    return paths
