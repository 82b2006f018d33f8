"""Inputs of the croppers: frame sequences (image files or one video), per-frame headings
from CSV, and ``--tag key=value`` options, each checked with a one-line error naming the file
or option.

Frames of a video ``clip.avi`` are named ``clip_000000.png``, ``clip_000001.png``, ... (0-based
frame index; the name ``--save-masks`` uses) and cite ``clip.avi#000012`` as their source.
Image files keep their file name and cite their path.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from robcompose.errors import InputError
from robcompose.geometry import normalize_heading
from robcompose.images import (
    VIDEO_SUFFIXES,
    Image,
    count_video_frames,
    iter_video_frames,
    read_image,
)

MAX_BACKGROUND_FRAMES = 25
"""More empty-scene frames than this add little to the model: evenly spaced ones are used."""


@dataclass(frozen=True)
class Frame:
    """One frame: ``name`` (file name for its mask PNG), ``source`` (what the crop record
    cites as its source frame) and the BGR ``uint8`` ``(H, W, 3)`` pixels."""

    name: str
    source: str
    image: Image


class FrameSequence:
    """An ordered sequence of frames, decoded one at a time while iterating (so a long video
    never sits in memory); ``names`` and ``sources`` are known without decoding. ``images``
    takes increasing positions in the sequence and returns an iterator over their pixels."""

    def __init__(
        self,
        names: Sequence[str],
        sources: Sequence[str],
        images: Callable[[Sequence[int]], Iterable[Image]],
    ) -> None:
        self.names = tuple(names)
        self.sources = tuple(sources)
        self._images = images

    def __len__(self) -> int:
        return len(self.names)

    def __iter__(self) -> Iterator[Frame]:
        return self._frames(range(len(self)))

    def sample(self, count: int) -> list[Frame]:
        """At most ``count`` frames, evenly spaced from the first to the last, decoded."""
        n = len(self)
        if n <= count:
            return list(self)
        picks = sorted({round(i * (n - 1) / max(1, count - 1)) for i in range(count)})
        return list(self._frames(picks))

    def _frames(self, positions: Sequence[int]) -> Iterator[Frame]:
        pixels = iter(self._images(positions))
        for i in positions:
            image = next(pixels, None)
            if image is None:  # a video that decodes fewer frames than it counted
                raise InputError("cannot decode this frame", where=self.sources[i])
            yield Frame(self.names[i], self.sources[i], image)


def open_frames(
    paths: Sequence[str | Path], *, option: str = "frames", every: int = 1
) -> FrameSequence:
    """Frames from image files (decoded when iterated) or from exactly one video file; with
    ``every`` = N only the 1st, (N+1)th, ... frame (video frames keep their own index in
    their names).

    Raises :class:`InputError` naming the file for a missing one, or naming ``option`` when
    the list is empty, mixes a video with other files, or two frames share a file name (their
    masks would overwrite each other).
    """
    if every < 1:
        raise InputError(f"must be >= 1, got {every}", where="every")
    files = [Path(p) for p in paths]
    if not files:
        raise InputError("no frames given", where=option)
    for f in files:
        if not f.exists():
            raise InputError("file not found", where=f)
        if not f.is_file():
            raise InputError("not a file", where=f)
    videos = [f for f in files if f.suffix.lower() in VIDEO_SUFFIXES]
    if videos:
        if len(files) > 1:
            raise InputError("give either one video file or image files, not both", where=option)
        video = files[0]
        indices = range(0, count_video_frames(video), every)
        names = [f"{video.stem}_{i:06d}.png" for i in indices]
        sources = [f"{video}#{i:06d}" for i in indices]
        return FrameSequence(
            names, sources, lambda picks: iter_video_frames(video, [indices[i] for i in picks])
        )
    files = files[::every]
    names = [f.name for f in files]
    seen: dict[str, Path] = {}
    for f in files:  # masks are saved as <stem>.png
        if f.stem in seen:
            raise InputError(
                f"two frames share the name {f.stem!r} ({seen[f.stem]} and {f}); "
                "their masks would collide",
                where=option,
            )
        seen[f.stem] = f
    sources = [str(f) for f in files]
    return FrameSequence(
        names,
        sources,
        lambda picks: (read_image(files[i], opaque=True, recording=True) for i in picks),
    )


def frames_from_images(
    images: Sequence[Image], names: Sequence[str] | None = None
) -> FrameSequence:
    """Frames already in memory (the app's uploads); default names ``frame_000000.png``..."""
    labels = (
        list(names) if names is not None else [f"frame_{i:06d}.png" for i in range(len(images))]
    )
    if len(labels) != len(images):
        raise ValueError(f"{len(images)} images but {len(labels)} names")
    return FrameSequence(labels, labels, lambda picks: (images[i] for i in picks))


def load_backgrounds(paths: Sequence[str | Path], *, option: str = "backgrounds") -> list[Image]:
    """Decode the empty-scene frames (image files or one video); all must share one size.

    Of more than ``MAX_BACKGROUND_FRAMES`` frames, that many evenly spaced ones are decoded.
    """
    sequence = open_frames(paths, option=option)
    n, most = len(sequence), MAX_BACKGROUND_FRAMES
    # Evenly spaced; distinct because the step (n - 1) / (most - 1) exceeds 1.
    keep = list(range(n)) if n <= most else [round(i * (n - 1) / (most - 1)) for i in range(most)]
    sources = [sequence.sources[i] for i in keep]
    video = Path(paths[0])
    if video.suffix.lower() in VIDEO_SUFFIXES:  # open_frames allows one video only
        images = list(iter_video_frames(video, keep))
    else:
        images = [read_image(s, opaque=True, recording=True) for s in sources]
    for image, source in zip(images[1:], sources[1:], strict=True):
        if image.shape != images[0].shape:
            raise InputError(
                f"background is {image.shape[1]}x{image.shape[0]} but {sources[0]} is "
                f"{images[0].shape[1]}x{images[0].shape[0]}",
                where=source,
            )
    return images


def _frame_lookup(names: Sequence[str]) -> dict[str, str]:
    """How a CSV may name a frame of the sequence: its file name, its stem or its 0-based
    index -> the frame's name (the first frame wins a shared stem)."""
    lookup: dict[str, str] = {}
    for i, name in enumerate(names):
        for key in (name, Path(name).stem, str(i)):
            lookup.setdefault(key, name)
    return lookup


def csv_rows(
    reader: Iterator[list[str]], header: Sequence[str], path: Path
) -> Iterator[tuple[str, dict[str, str]]]:
    """The data rows of a CSV whose header was read: ``(file:line, {column: stripped
    cell})``; blank rows are skipped, a row with another number of columns is an
    InputError naming its line."""
    for lineno, row in enumerate(reader, start=2):
        if not row or not "".join(row).strip():
            continue
        where = f"{path}:{lineno}"
        if len(row) != len(header):
            raise InputError(f"expected {len(header)} columns, got {len(row)}", where=where)
        yield where, dict(zip(header, (c.strip() for c in row), strict=True))


def read_headings_csv(path: str | Path, names: Sequence[str]) -> dict[str, float]:
    """Per-frame headings from a CSV with the header ``frame,heading_deg``.

    ``frame`` is the frame's file name (``frame_003.png``), its stem (``frame_003``) or its
    0-based index in the sequence; ``heading_deg`` a number of degrees (wrapped to [0, 360)).
    Every frame needs exactly one row. Returns ``{frame name: heading}``.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    lookup = _frame_lookup(names)
    headings: dict[str, float] = {}
    with p.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if header is None or [h.strip() for h in header] != ["frame", "heading_deg"]:
            raise InputError(
                "the first line must be the header 'frame,heading_deg'", where=f"{p}:1"
            )
        for where, cells in csv_rows(reader, ["frame", "heading_deg"], p):
            key, value = cells["frame"], cells["heading_deg"]
            if key not in lookup:
                raise InputError(f"no frame named {key!r} in the sequence", where=where)
            try:
                heading = float(value)
            except ValueError:
                raise InputError(f"heading {value!r} is not a number", where=where) from None
            if not math.isfinite(heading):
                raise InputError(f"heading {value!r} is not finite", where=where)
            name = lookup[key]
            if name in headings:
                raise InputError(f"a second heading for frame {name!r}", where=where)
            headings[name] = float(normalize_heading(heading))
    missing = [n for n in names if n not in headings]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise InputError(f"no heading for frame(s) {', '.join(missing[:3])}{more}", where=p)
    return headings


def parse_tags(items: Sequence[str], *, option: str = "tags") -> dict[str, str]:
    """``["lighting=lamp", "floor=green"]`` -> ``{"floor": "green", "lighting": "lamp"}``."""
    tags: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip() or not value.strip():
            raise InputError(f"expected key=value, got {item!r}", where=option)
        if key.strip() in tags:
            raise InputError(f"tag {key.strip()!r} given twice", where=option)
        tags[key.strip()] = value.strip()
    return dict(sorted(tags.items()))


def check_heading(value: float, *, option: str = "heading") -> float:
    """A finite heading wrapped to [0, 360)."""
    if not math.isfinite(value):
        raise InputError(f"heading must be a finite number, got {value}", where=option)
    return float(normalize_heading(value))


@dataclass(frozen=True)
class RobotLabel:
    """One robot of a frame from a labels CSV: its position ``(x, y)`` (frame pixels, the
    robot's centre or any point on it) and what is known of it (None: the run's option)."""

    x: float
    y: float
    robot_type: str | None = None
    identity: str | None = None
    heading_deg: float | None = None
    where: str = ""


LABEL_COLUMNS = ("frame", "x", "y", "type", "identity", "heading_deg")


def read_labels_csv(path: str | Path, names: Sequence[str]) -> dict[str, list[RobotLabel]]:
    """Robots per frame from a CSV with the header ``frame,x,y`` and any of ``type``,
    ``identity``, ``heading_deg`` (in this order; an empty cell leaves the run's option).

    ``frame`` is a frame's file name, stem or 0-based index (as in :func:`read_headings_csv`);
    ``x, y`` a point of the robot in frame pixels (each robot of a frame takes the nearest
    row). Frames without rows are allowed (with ``--track`` only the first needs rows).
    Returns ``{frame name: [RobotLabel, ...]}``; a bad row is an :class:`InputError` naming
    ``file:line``.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    lookup = _frame_lookup(names)
    out: dict[str, list[RobotLabel]] = {}
    with p.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = [h.strip() for h in next(reader, [])]
        optional = [c for c in header[3:]]
        if (
            header[:3] != ["frame", "x", "y"]
            or not optional
            or any(c not in LABEL_COLUMNS[3:] for c in optional)
            or optional != sorted(optional, key=LABEL_COLUMNS.index)
            or len(set(optional)) != len(optional)
        ):
            raise InputError(
                "the first line must be 'frame,x,y' and then any of 'type,identity,heading_deg'",
                where=f"{p}:1",
            )
        for where, cells in csv_rows(reader, header, p):
            if cells["frame"] not in lookup:
                raise InputError(f"no frame named {cells['frame']!r} in the sequence", where=where)
            x, y = (_number(cells[k], k, where) for k in ("x", "y"))
            heading = cells.get("heading_deg", "")
            out.setdefault(lookup[cells["frame"]], []).append(
                RobotLabel(
                    x,
                    y,
                    cells.get("type") or None,
                    cells.get("identity") or None,
                    check_heading(_number(heading, "heading_deg", where), option=where)
                    if heading
                    else None,
                    where,
                )
            )
    if not out:
        raise InputError("no label rows", where=p)
    return out


def _number(text: str, column: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise InputError(f"{column} {text!r} is not a number", where=where) from None
    if not math.isfinite(value):
        raise InputError(f"{column} {text!r} is not finite", where=where)
    return value
