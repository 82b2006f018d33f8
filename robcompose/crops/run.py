"""A cropping run: per-frame results of ``crop auto`` / ``crop manual`` held in memory, then
saved to the library (and masks to a folder) only once every frame has been read.

So bad input anywhere in a sequence (a corrupt frame, a frame of the wrong size) raises before
anything is written, and a run that succeeded is written as a whole.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robcompose.crops.align import align_crop, rotation_between
from robcompose.crops.background import (
    AutoCropParams,
    BackgroundModel,
    FrameSegmentation,
    SceneSegmentation,
    Status,
    adapted_min_area,
    robot_area_seen,
    segment_robots,
)
from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.crops.params import ADAPT_FRACTION, ADAPT_SAMPLE_FRAMES
from robcompose.crops.sequence import (
    Frame,
    FrameSequence,
    RobotLabel,
    check_heading,
    open_frames,
)
from robcompose.errors import InputError, OutputError
from robcompose.images import Image, encode_image, write_bytes_atomic
from robcompose.records import CropMethod, CropRecord

MASK_THRESHOLD = 0.5
"""Alpha fraction (alpha / 255) from which a crop pixel is robot; stored in every record."""


@dataclass(frozen=True)
class FrameResult:
    """What one robot of a frame gave (or the whole frame, when it gave none): ``status``
    (``ok`` or why it was skipped), a one-line ``message``, the segmentation (its ``mask`` is
    the full-size bool mask), the heading the robot had (``None`` when skipped) and the
    aligned crop to add (``None`` when skipped). ``robot`` is the robot's index in its frame
    (0 for a frame without robots), ``track`` its track number with ``--track``."""

    name: str
    source: str
    segmentation: FrameSegmentation
    heading_deg: float | None = None
    crop: NewCrop | None = None
    robot: int = 0
    track: int | None = None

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
    """All frames of one run, in input order, plus run-level warnings and notes (settings
    the run chose from what it saw)."""

    method: CropMethod
    robot_type: str
    identity: str
    results: tuple[FrameResult, ...]
    warnings: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def crops(self) -> list[NewCrop]:
        return [r.crop for r in self.results if r.crop is not None]

    def summary(self) -> dict[str, Any]:
        """``{"frames": n, "crops": n, "skipped": {status: n}}`` (skipped robots, or frames
        without any)."""
        skipped = Counter(r.status for r in self.results if r.crop is None)
        return {
            "frames": len({r.name for r in self.results}),
            "crops": len(self.crops),
            "skipped": dict(sorted(skipped.items())),
        }

    def skipped(self) -> list[FrameResult]:
        return [r for r in self.results if r.crop is None]


@dataclass(frozen=True)
class HeadingPlan:
    """Where headings come from: one ``heading_deg`` for every frame (a still robot), the
    same as the heading of the first cropped frame with ``track`` (later frames registered
    against it), or a ``per_frame`` mapping frame name -> heading (a CSV). With
    ``from_labels`` the robots' rows of a labels CSV give them (``heading_deg`` then only
    serves robots whose row leaves it empty; with ``track``, later frames are registered
    against a track's labelled crop)."""

    heading_deg: float | None = None
    track: bool = False
    per_frame: Mapping[str, float] = field(default_factory=dict)
    from_labels: bool = False

    def __post_init__(self) -> None:
        if self.from_labels:
            if self.per_frame:
                raise InputError("give either labels or per-frame headings", where="headings_csv")
            return
        if (self.heading_deg is None) == (not self.per_frame):
            raise InputError("give either one heading or per-frame headings", where="heading")
        if self.track and self.heading_deg is None:
            raise InputError("tracking needs the first frame's heading", where="track")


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
    labels: Mapping[str, Sequence[RobotLabel]] | None = None,
) -> CropRun:
    """Background-subtraction crops of every frame (``crop auto``).

    ``frames``: :class:`Frame` objects or image / video paths. Frames must have the
    background's size (:class:`InputError` naming the frame otherwise). ``params.robots``
    says how many robots a frame holds (1, N or None for any); each becomes its own crop.
    ``labels`` (:func:`read_labels_csv`): per frame name, robots' positions with their type,
    identity and heading, matched to the nearest robot. Frames and robots that give no crop
    are kept as skipped results with their status. With one still robot (one heading, no
    tracking) a warning names frames whose robot moved by more than a quarter of its size
    from the first cropped frame.

    Without ``min_area_px`` and ``robot_size_px``, and with a count of robots, the smallest
    robot is set from what the frames show (:func:`adapt_min_area`), so floor speckle and
    flicker smaller than a quarter of the robot are not robots; the run's ``notes`` say so.
    """
    p = params or AutoCropParams()
    p.excluded(model.shape[:2])  # --roi / --ignore checked against the frames' size first
    sequence = as_frames(frames)
    p, notes = adapt_min_area(model, sequence, p)
    tracker = _Tracker(headings, single=p.robots == 1)
    results: list[FrameResult] = []
    for frame in sequence:
        try:
            scene = segment_robots(model, frame.image, p)
        except InputError as exc:
            raise InputError(exc.message, where=frame.source) from exc
        if scene.status != "ok":
            results.append(FrameResult(frame.name, frame.source, _frame_failure(scene)))
            continue
        rows = list(labels.get(frame.name, ())) if labels is not None else []
        matched = _match_labels(scene.robots, rows)
        assigned = tracker.assign(scene.robots, matched)
        for i, seg in enumerate(scene.robots):
            if seg.status != "ok":
                results.append(FrameResult(frame.name, frame.source, seg, robot=i))
                continue
            label = matched[i]
            track_of = assigned[i]
            if label is None and track_of is not None:  # a tracked robot keeps its label
                label = tracker.tracks[track_of].label
            kind = (label.robot_type if label else None) or robot_type
            who = (label.identity if label else None) or identity
            unaligned = seg.crop_bgra()
            assert unaligned is not None  # an ok robot has its crop
            heading, track, why = tracker.heading(frame, i, unaligned, label, assigned[i])
            if heading is None:
                unlabelled = replace(seg, status="unlabelled", message=why)
                results.append(FrameResult(frame.name, frame.source, unlabelled, robot=i))
                continue
            result = cropped_result(
                frame, seg, heading, robot_type=kind, identity=who, method="auto", tags=tags or {}
            )
            results.append(replace(result, robot=i, track=track))
    still = p.robots == 1 and not headings.track and not headings.per_frame
    warnings = _still_warnings(results) if still and labels is None else []
    if labels is not None:
        names = {r.name for r in results}
        unused = sorted(n for n in labels if n not in names)
        if unused:
            warnings.append(f"labels name frames that are not in the run: {', '.join(unused[:3])}")
    return CropRun("auto", robot_type, identity, tuple(results), tuple(warnings), notes)


def adapt_min_area(
    model: BackgroundModel, frames: Iterable[Frame], params: AutoCropParams
) -> tuple[AutoCropParams, tuple[str, ...]]:
    """``params`` with ``min_area_px`` set from the robot area that up to
    ``ADAPT_SAMPLE_FRAMES`` evenly spaced frames of ``frames`` show (a :class:`FrameSequence`;
    other iterables cannot be read twice and keep the default), and a note saying so.
    Unchanged when ``min_area_px`` or ``robot_size_px`` is given, ``robots`` is None, or too
    few frames show the robots."""
    if (
        params.min_area_px is not None
        or params.robot_size_px is not None
        or not isinstance(frames, FrameSequence)
    ):
        return params, ()
    source = ""

    def images() -> Iterator[Image]:
        nonlocal source
        for frame in frames.sample(ADAPT_SAMPLE_FRAMES):
            source = frame.source
            yield frame.image

    try:
        seen = robot_area_seen(model, images(), params)
    except InputError as exc:  # a frame of another size, named as the main loop names it
        raise InputError(exc.message, where=exc.where or source) from exc
    if seen is None:
        return params, ()
    area, count = seen
    least = adapted_min_area(area)
    if params.max_area_px is not None and least > params.max_area_px:
        return params, ()
    note = (
        f"smallest robot {least} px: {ADAPT_FRACTION:g} of the {area}-px robot "
        f"{count} sampled frames show (give --min-area or --size to set it)"
    )
    return replace(params, min_area_px=least), (note,)


def _frame_failure(scene: SceneSegmentation) -> FrameSegmentation:
    """A frame without robots as one segmentation (its blobs, for inspection)."""
    if scene.blobs is not None:
        return scene.blobs
    return FrameSegmentation(
        scene.status, scene.message, scene.frame_shape, gain=scene.gain,
        noise_scale=scene.noise_scale,
    )  # fmt: skip


def _match_labels(
    robots: Sequence[FrameSegmentation], rows: Sequence[RobotLabel]
) -> list[RobotLabel | None]:
    """Each robot's label row: the nearest row whose point lies within the robot's box
    (grown by half its size), nearest pairs first; a row labels one robot at most."""
    out: list[RobotLabel | None] = [None] * len(robots)
    pairs = []
    for i, seg in enumerate(robots):
        centre = seg.centre
        if centre is None or seg.box is None:
            continue
        reach = max(seg.box[2], seg.box[3])
        for j, row in enumerate(rows):
            d = float(np.hypot(row.x - centre[0], row.y - centre[1]))
            if d <= reach:
                pairs.append((d, i, j))
    used: set[int] = set()
    for _, i, j in sorted(pairs):
        if out[i] is None and j not in used:
            out[i] = rows[j]
            used.add(j)
    return out


@dataclass
class _Track:
    centre: tuple[float, float]
    reference: Image | None
    heading_deg: float | None
    reach: float
    label: RobotLabel | None = None


class _Tracker:
    """Heading sources over one run: fixed, per frame, from labels, and tracks (each robot
    followed by nearest centre; its heading registered against the track's first crop)."""

    def __init__(self, plan: HeadingPlan, *, single: bool) -> None:
        self.plan = plan
        self.single = single
        self.tracks: list[_Track] = []

    def assign(
        self, robots: Sequence[FrameSegmentation], labels: Sequence[RobotLabel | None]
    ) -> list[int | None]:
        """Track index of each robot (``--track`` only; a labelled robot starts a new
        track, an unmatched one too on the run's first frame with robots)."""
        out: list[int | None] = [None] * len(robots)
        if not self.plan.track:
            return out
        first = not self.tracks
        pairs = []
        for i, seg in enumerate(robots):
            if seg.centre is None or labels[i] is not None or seg.status != "ok":
                continue
            for t, track in enumerate(self.tracks):
                d = float(
                    np.hypot(seg.centre[0] - track.centre[0], seg.centre[1] - track.centre[1])
                )
                if self.single or d <= track.reach:
                    pairs.append((d, i, t))
        used: set[int] = set()
        for _, i, t in sorted(pairs):
            if out[i] is None and t not in used:
                out[i] = t
                used.add(t)
        for i, seg in enumerate(robots):
            starts = labels[i] is not None or (first and self.plan.heading_deg is not None)
            if seg.status != "ok" or not starts:
                continue
            if out[i] is None and seg.centre is not None and seg.box is not None:
                self.tracks.append(_Track(seg.centre, None, None, max(seg.box[2:]), labels[i]))
                out[i] = len(self.tracks) - 1
        for i, seg in enumerate(robots):
            assigned = out[i]
            if assigned is not None and seg.centre is not None:
                self.tracks[assigned].centre = seg.centre
        return out

    def heading(
        self,
        frame: Frame,
        index: int,
        crop: Image,
        label: RobotLabel | None,
        track: int | None,
    ) -> tuple[float | None, int | None, str]:
        """The robot's heading, its track, and why there is none (for ``unlabelled``)."""
        plan = self.plan
        if plan.per_frame:
            if frame.name not in plan.per_frame:
                raise InputError("no heading given for this frame", where=frame.source)
            return plan.per_frame[frame.name], None, ""
        given = label.heading_deg if label is not None else None
        if not plan.track:
            heading = given if given is not None else plan.heading_deg
            if heading is None:
                return None, None, "no label row (with a heading) near this robot in --labels"
            return check_heading(heading), None, ""
        if track is None:
            return None, None, "a robot no track knows: give it a row in --labels"
        t = self.tracks[track]
        if t.reference is None:
            start = given if given is not None else plan.heading_deg
            if start is None:
                return None, track, "this track's first crop has no heading in --labels"
            t.reference, t.heading_deg = crop, check_heading(start)
            return t.heading_deg, track, ""
        assert t.heading_deg is not None
        return check_heading(t.heading_deg + rotation_between(t.reference, crop)), track, ""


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


def _box_iou(a: Sequence[float], b: Sequence[float]) -> float:
    """Intersection over union of two ``(x, y, w, h)`` boxes."""
    ix = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = a[2] * a[3] + b[2] * b[3] - inter
    return inter / union if union > 0 else 0.0


SAME_CROP_IOU = 0.5
"""Box IoU from which a library crop of the same source frame is the same robot as a new
crop (what ``--replace`` replaces and the "already cropped" note counts)."""


def overlapping(library: CropLibrary, run: CropRun) -> list[CropRecord]:
    """Library crops that the run's crops would replace: the same source frame and a source
    box overlapping a new crop's by ``SAME_CROP_IOU`` or more (the same robot, cropped
    again), whatever their type and identity; other robots of those frames are not."""
    by_frame: dict[str, list[Sequence[float]]] = {}
    for crop in run.crops:
        by_frame.setdefault(crop.source_frame, []).append(crop.source_box)
    return [
        rec
        for rec in library.records
        if any(
            _box_iou(rec.source_box, b) >= SAME_CROP_IOU for b in by_frame.get(rec.source_frame, ())
        )
    ]


def save_crops(library: CropLibrary, run: CropRun, *, replace: bool = False) -> list[CropRecord]:
    """Add the run's crops to ``library`` (append-only). With ``replace``, the library crops
    the new ones replace (:func:`overlapping`: same source frame, same robot) are removed
    first; other crops of those frames stay. Removed ids are never given again. Returns the
    new records."""
    if replace:
        old = [rec.id for rec in overlapping(library, run)]
        if old:
            library.remove(old)
    return library.add(run.crops) if run.crops else []


def already_cropped(library: CropLibrary, run: CropRun) -> int:
    """How many library crops the run's crops would replace (:func:`overlapping`)."""
    return len(overlapping(library, run))


def save_masks(directory: str | Path, run: CropRun) -> list[Path]:
    """Write every frame's full-size binary mask (0 / 255 PNG; all its robots) as
    ``directory/<frame name>`` (a ``.png`` suffix replaces another one). Skipped frames get
    the mask that was found. Nothing is written if a mask would overwrite its own frame
    (``--save-masks`` pointing at the frames' folder)."""
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise OutputError("not a folder", where=out)
    masks: dict[str, tuple[str, NDArray[np.bool_]]] = {}
    for r in run.results:
        if r.name in masks:
            masks[r.name] = (r.source, masks[r.name][1] | r.mask)
        else:
            masks[r.name] = (r.source, r.mask)
    encoded = []
    for name, (source, mask) in masks.items():
        target = out / (Path(name).stem + ".png")
        if target.exists() and target.resolve() == Path(source).resolve():
            raise OutputError("the mask would overwrite its own frame", where=target)
        encoded.append((target, encode_image(mask.astype(np.uint8) * 255, ".png")))
    for target, data in encoded:
        write_bytes_atomic(target, data)
    return [t for t, _ in encoded]
