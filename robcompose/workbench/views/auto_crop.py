"""Auto crop: background subtraction on a sequence against empty-scene frames.

Sliders recompute on release; every frame is shown with its mask tinted and its status
(ok, no robot, several blobs) and every crop that would be saved is shown aligned with its
heading arrow. Saving writes exactly the run Segment showed (kept in the page session; a
changed field asks for Segment again): its accepted crops go into the project's library,
except robots of frames already cut (:func:`robcompose.workbench.library_tools.save_run`),
and every frame's mask into ``masks/<set>/`` (:func:`robcompose.crops.save_masks`), as
``robcompose crop auto --save-masks``.

With several robots per frame (``robots`` N or auto: :func:`robcompose.crops.segment_robots`)
every robot of the run gets a number, drawn on its frame and in its close-up's caption; the
user picks a robot (a click on it in the frame picture, :func:`robot_at`; the dropdown; a
click on its close-up), sets its type, identity and heading (defaults: the view's type and
identity, the heading suggested by registration against the library's aligned crops of the
type, else the view's heading) and presses Assign, or Assign all (:func:`assign_all`: every
robot not assigned yet, each its own suggested heading). Save then writes the assigned
robots only (:class:`Assignment`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import gradio as gr
import numpy as np

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    CropRun,
    ExtraReference,
    HeadingPlan,
    align_crop,
    auto_crop,
    load_backgrounds,
    open_frames,
    parse_tags,
    save_masks,
    suggest_from_reference,
)
from robcompose.errors import InputError
from robcompose.images import Image, read_image
from robcompose.workbench.display import closeup, crop_tiles, fit_width, tint_mask, to_rgb
from robcompose.workbench.library_tools import save_run
from robcompose.workbench.mask_tools import focus_box
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import (
    LibraryHub,
    clear_problems,
    heading_field,
    need,
    reports,
    split_tags,
    ui_words,
)
from robcompose.workbench.views.frames import FramesPanel


def _frames(project: Project, set_name: str | None, what: str) -> list[Path]:
    paths = project.frames(need(set_name, what))
    if not paths:
        raise InputError("the set has no frames", where=f"{what} {set_name!r}")
    return paths


def params_from(
    noise_k: float,
    morph_radius_px: float,
    shadow_min_ratio: float,
    shadow_max_chroma: float,
    min_area_px: float,
    robots: str | int | None = "1",
    size_px: float | None = None,
) -> AutoCropParams:
    """The slider values, the robots-per-frame choice (:func:`robots_field`) and the robot
    size (px; None or 0: unknown) as :class:`AutoCropParams` (invalid: InputError). A
    smallest robot of 0 px is automatic (``min_area_px`` None: 2 % of the robot size
    squared when the size is given, else the cropper's default); any other value is used
    as given, with or without a size."""
    size = None if size_px is None or float(size_px) == 0 else float(size_px)
    if size is not None and not size >= 3:
        raise InputError(f"must be at least 3 px (or empty), got {size:g}", where="robot size")
    smallest = None if min_area_px is None or int(min_area_px) == 0 else int(min_area_px)
    try:
        return AutoCropParams(
            noise_k=float(noise_k),
            morph_radius_px=int(morph_radius_px),
            shadow_min_ratio=float(shadow_min_ratio),
            shadow_max_chroma=float(shadow_max_chroma),
            min_area_px=smallest,
            robots=robots_field(robots),
            robot_size_px=size,
        )
    except ValueError as exc:
        raise InputError(str(exc), where="auto-crop settings") from exc


ROBOT_CHOICES = ["1", "2", "3", "4", "5", "6", "8", "10", "auto"]


def robots_field(value: str | int | None) -> int | None:
    """Robots per frame as typed or picked: ``"auto"`` -> None (any number), else a whole
    number >= 1 (InputError naming the field otherwise)."""
    text = str(value if value is not None else "1").strip().lower()
    if text in ("auto", "any"):
        return None
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1 or str(n) != text:
        raise InputError(f"a number >= 1 or auto, got {value!r}", where="robots per frame")
    return n


def run_auto(
    project: Project,
    background_set: str | None,
    frame_set: str | None,
    robot_type: str,
    identity: str,
    heading_deg: float | None,
    tags: str,
    params: AutoCropParams,
    track: bool = False,
) -> CropRun:
    """``crop auto`` over the sets of the project (nothing is written)."""
    backgrounds = load_backgrounds(_frames(project, background_set, "empty-scene set"))
    frames = open_frames(_frames(project, frame_set, "sequence set"))
    heading = heading_field(heading_deg, "heading")
    return auto_crop(
        BackgroundModel.fit(backgrounds),
        frames,
        robot_type=need(robot_type, "type"),
        identity=need(identity, "identity"),
        # track: the heading is the first crop's; later frames are registered against it.
        headings=HeadingPlan(heading_deg=heading, track=bool(track)),
        params=params,
        tags=parse_tags(split_tags(tags), option="tags"),
    )


@dataclass(frozen=True)
class Assignment:
    """What the user set for one numbered robot: its type, identity and heading in the frame
    (degrees, CONVENTIONS.md)."""

    robot_type: str
    identity: str
    heading_deg: float


def numbered(run: CropRun) -> list[int]:
    """Indices into ``run.results`` of the robots that get a number (the number is the
    position in this list plus one): every robot found, cut by the edge or not; frames
    without robots (no robot, a count that does not fit) get none."""
    return [
        k
        for k, r in enumerate(run.results)
        if r.segmentation.box is not None and r.status in ("ok", "at_border")
    ]


def initial(run: CropRun, multi: bool) -> dict[int, Assignment]:
    """The assignments right after Segment: with one robot per frame every crop the run made
    (type, identity and heading of the form, as ``crop auto``); with several none (each
    robot is assigned by the user)."""
    if multi:
        return {}
    out = {}
    for number, k in enumerate(numbered(run), 1):
        r = run.results[k]
        if r.crop is not None and r.heading_deg is not None:
            out[number] = Assignment(r.crop.robot_type, r.crop.identity, r.heading_deg)
    return out


UNASSIGNED_BGR = (0, 255, 255)  # yellow numbers: robots not assigned (not saved)
ASSIGNED_BGR = (80, 255, 80)  # green numbers: assigned robots
PICKED_BGR = (255, 255, 0)  # cyan outline: the picked robot


def _label(
    image: Image,
    text: str,
    box: tuple[int, int, int, int],
    scale: float,
    colour: tuple[int, int, int] = UNASSIGNED_BGR,
) -> None:
    """Draw ``text`` (``colour`` on a black outline) just above ``box`` of ``image``, in
    place, kept inside the image."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(1, round(2 * scale))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x, y, _, h = box
    tx = int(min(max(0, x), image.shape[1] - tw))
    ty = int(y - 3 if y - 3 - th >= 0 else min(image.shape[0] - base, y + h + th + 3))
    cv2.putText(image, text, (tx, ty), font, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(image, text, (tx, ty), font, scale, colour, thick, cv2.LINE_AA)


NUMBERED_WIDTH = 640
"""Frames narrower than this (px) are shown enlarged when their robots are numbered."""


def numbered_size(frame_shape: tuple[int, ...]) -> tuple[int, int]:
    """Size ``(w, h)`` px of a numbered frame picture for a frame of ``(H, W, ...)``: the
    frame shrunk to at most 800 px wide (:func:`fit_width`), then enlarged by a whole factor
    (nearest) to at least :data:`NUMBERED_WIDTH` so its numbers stay legible."""
    h, w = frame_shape[:2]
    sw, sh = (w, h) if w <= 800 else (800, max(1, round(h * 800 / w)))
    up = max(1, -(-NUMBERED_WIDTH // sw))
    return sw * up, sh * up


def _tinted(run: CropRun, ks: list[int]) -> tuple[Image, Image]:
    """The frame of results ``ks`` (one frame's, BGR) and it with their masks tinted,
    shrunk to the view's width (:func:`fit_width`)."""
    frame = read_image(run.results[ks[0]].source)
    mask = np.zeros(frame.shape[:2], bool)
    for k in ks:
        mask |= run.results[k].mask
    return frame, fit_width(tint_mask(frame, mask))


def numbered_frame(
    run: CropRun,
    name: str,
    assigned: dict[int, Assignment] | None = None,
    picked: int | None = None,
) -> Image:
    """Frame ``name`` of ``run`` (BGR, :func:`numbered_size`) with its robots' masks tinted
    and each numbered robot's number drawn beside it (green: in ``assigned``, yellow: not);
    robot ``picked``'s box outlined."""
    numbers = {k: n for n, k in enumerate(numbered(run), 1)}
    ks = [k for k, r in enumerate(run.results) if r.name == name]
    frame, shown = _tinted(run, ks)
    size = numbered_size(frame.shape)
    if size != (shown.shape[1], shown.shape[0]):
        shown = np.asarray(cv2.resize(shown, size, interpolation=cv2.INTER_NEAREST))
    fx, fy = size[0] / frame.shape[1], size[1] / frame.shape[0]
    scale = max(0.5, size[0] / 400)  # digits ~6 % of the width: legible in a tile
    for k in (k for k in ks if k in numbers):
        box = run.results[k].segmentation.box
        assert box is not None  # numbered robots have one
        x, y, w, h = round(box[0] * fx), round(box[1] * fy), round(box[2] * fx), round(box[3] * fy)
        if numbers[k] == picked:
            pad = max(2, round(2 * fx))
            cv2.rectangle(shown, (x - pad, y - pad), (x + w + pad, y + h + pad), (0, 0, 0), 4)
            cv2.rectangle(shown, (x - pad, y - pad), (x + w + pad, y + h + pad), PICKED_BGR, 2)
        colour = ASSIGNED_BGR if assigned and numbers[k] in assigned else UNASSIGNED_BGR
        _label(shown, str(numbers[k]), (x, y, w, h), scale, colour)
    return np.ascontiguousarray(shown)


def gallery(
    project: Project, run: CropRun, multi: bool = False
) -> tuple[list[tuple[Any, str]], list[list[str]]]:
    """Per frame: (the frame RGB with its mask tinted, caption) and a status-table row
    ``[frame, status, message]`` per result. With ``multi`` every robot's number is drawn
    beside it and the caption counts the frame's robots."""
    items, rows = [], []
    numbers = {k: n for n, k in enumerate(numbered(run), 1)}
    by_frame: dict[str, list[int]] = {}
    for k, result in enumerate(run.results):
        by_frame.setdefault(result.name, []).append(k)
        status = result.status.replace("_", " ")
        rows.append([result.name, status, ui_words(result.message, UI_WORDS)])
    for name, ks in by_frame.items():
        first = run.results[ks[0]]
        mine = [k for k in ks if k in numbers]
        if multi and mine:
            shown = numbered_frame(run, name)
            listed = ", ".join(f"#{numbers[k]}" for k in mine)
            caption = f"{name}: {len(mine)} robot{'s' if len(mine) != 1 else ''} ({listed})"
        else:
            _, shown = _tinted(run, ks)
            caption = f"{name}: {first.status.replace('_', ' ')}"
        items.append((to_rgb(shown), caption))
    return items, rows


# The cropper's warnings name its command-line options; the view names its own controls.
UI_WORDS = (
    ("use --track or --headings if it also turned", "tick “Robot turns” if it also turned"),
    ("--track", "“Robot turns”"),
    ("use --robots N or --robots auto", "set “Robots per frame” to their number or auto"),
    ("give --size PX (the type's size)", "give the “Robot size”"),
    ("give --size PX", "give the “Robot size”"),
    ("a distractor? --ignore MASK or --roi X,Y,W,H", "a distractor? film it in the empty scene"),
    ("a distractor? --ignore/--roi", "a distractor? film it in the empty scene"),
    ("lower --min-area or give --size", "lower “Smallest robot” or give the “Robot size”"),
    ("raise --max-area or give --size", "give the “Robot size”"),
    ("raise --noise-k", "raise the threshold"),
    ("--roi/--ignore region", "excluded region"),
    ("give --min-area or --size to set it", "set “Smallest robot” or give the “Robot size”"),
    ("--min-area", "“Smallest robot”"),
)


def smallest_robot_line(params: AutoCropParams, run: CropRun) -> str:
    """What the run took as the smallest robot (px area) and why: as set, from the robot
    size, from the robots its frames show (the run's note, :func:`robcompose.crops.
    adapt_min_area`), or the default."""
    least = params.min_area()
    if params.min_area_px is not None:
        return f" Smallest robot {least} px (as set)."
    if params.robot_size_px is not None:
        size = params.robot_size_px
        return f" Smallest robot {least} px (automatic: 2 % of the robot size {size:g} px squared)."
    for note in run.notes:
        if note.startswith("smallest robot"):
            return (
                f" Smallest robot (automatic){ui_words(note, UI_WORDS)[len('smallest robot') :]}."
            )
    return f" Smallest robot {least} px (automatic: the default)."


def closeup_numbers(run: CropRun, multi: bool) -> list[int | None]:
    """The robot number of each close-up tile (None: a frame's blobs, not a robot)."""
    numbers = {k: n for n, k in enumerate(numbered(run), 1)}
    return [numbers.get(k) if multi else None for k, r in enumerate(run.results) if r.mask.any()]


def closeups(run: CropRun, multi: bool = False) -> list[tuple[Any, str]]:
    """Every robot (every frame with a blob), zoomed to its mask (three times the blobs' box,
    at least 64 px; :func:`robcompose.workbench.mask_tools.focus_box`) and enlarged by a
    whole factor: a 25-px robot fills the tile, so a floor ring or a cut rotor shows. With
    ``multi`` the caption starts with the robot's number."""
    items = []
    numbers = {k: n for n, k in enumerate(numbered(run), 1)}
    for k, result in enumerate(run.results):
        if not result.mask.any():
            continue
        frame = read_image(result.source)
        window = focus_box(result.mask, result.mask.shape)
        big, factor = closeup(frame, result.mask, window)
        status = result.status.replace("_", " ")
        prefix = f"#{numbers[k]} " if multi and k in numbers else ""
        if prefix:
            _label(big, prefix.strip(), (4, big.shape[0], 0, 0), 0.6)
        items.append((to_rgb(big), f"{prefix}{result.name}: {status} (x{factor})"))
    return items


def assigned_run(run: CropRun, assigned: dict[int, Assignment]) -> CropRun:
    """``run`` with exactly the assigned robots' crops: each re-aligned with its assigned
    heading and given its type and identity; every other result keeps no crop."""
    order = numbered(run)
    results = [replace(r, crop=None) for r in run.results]
    for number, a in assigned.items():
        k = order[number - 1]
        r = run.results[k]
        unaligned = r.segmentation.crop_bgra()
        if unaligned is None or r.segmentation.box is None:
            continue  # cut by the frame edge: refused at Assign already
        base = r.crop
        source_box = tuple(float(v) for v in r.segmentation.box)
        tags = dict(base.tags) if base is not None else {}
        crop = (
            replace(
                base,
                rgba=align_crop(unaligned, a.heading_deg),
                robot_type=a.robot_type,
                identity=a.identity,
                source_heading_deg=a.heading_deg,
                source_box=source_box,  # type: ignore[arg-type]
                tags=tags,
            )
            if base is not None
            else None
        )
        results[k] = replace(r, heading_deg=a.heading_deg, crop=crop)
    return replace(run, results=tuple(results))


def save(
    project: Project, frame_set: str, run: CropRun, assigned: dict[int, Assignment] | None = None
) -> str:
    """Append the run's new (assigned) crops to the library, write every frame's mask; a
    status line."""
    if assigned is not None:
        run = assigned_run(run, assigned)
    saved = save_run(project.library(), run)
    mask_dir = project.mask_dir(frame_set)
    save_masks(mask_dir, run)
    frames = len({r.name for r in run.results})
    return (
        f"{saved.message()} to `{project.relative(project.library_dir)}`; "
        f"{frames} masks to `{project.relative(mask_dir)}`."
    )


def crops_to_save(
    run: CropRun, assigned: dict[int, Assignment] | None = None, multi: bool = False
) -> list[tuple[object, str]]:
    """The aligned crops Save would write, enlarged with their arrow, captioned (with
    ``multi``: the robot's number, type and identity too)."""
    if assigned is not None:
        run = assigned_run(run, assigned)
    numbers = {k: n for n, k in enumerate(numbered(run), 1)}
    ok = [(k, r) for k, r in enumerate(run.results) if r.crop is not None]
    tiles = crop_tiles([r.crop.rgba for _, r in ok if r.crop is not None])
    out: list[tuple[object, str]] = []
    for tile, (k, r) in zip(tiles, ok, strict=True):
        assert r.crop is not None
        if multi:
            who = f"{r.crop.robot_type}/{r.crop.identity}"
            caption = f"#{numbers.get(k, '?')} {r.name}: {who}, {r.heading_deg:.0f}° in frame"
        else:
            caption = f"{r.name}: {r.heading_deg:.0f}° in frame"
        out.append((to_rgb(tile), caption))
    return out


def robot_rows(run: CropRun, assigned: dict[int, Assignment]) -> list[list[str]]:
    """``[#, frame, box, status, type, identity, heading]`` of every numbered robot (``box``
    ``x, y, w, h`` px in the frame; the last three empty while it is not assigned: it is
    not saved)."""
    rows = []
    for number, k in enumerate(numbered(run), 1):
        r = run.results[k]
        a = assigned.get(number)
        rows.append(
            [
                str(number),
                r.name,
                ", ".join(str(v) for v in r.segmentation.box or ()),
                r.status.replace("_", " "),
                a.robot_type if a else "",
                a.identity if a else "",
                f"{a.heading_deg:g}" if a else "",
            ]
        )
    return rows


def robot_choices(run: CropRun) -> list[tuple[str, int]]:
    """Dropdown choices ``("#3 frame_001.png", 3)`` of the numbered robots."""
    return [(f"#{n} {run.results[k].name}", n) for n, k in enumerate(numbered(run), 1)]


def pick(
    project: Project, run: CropRun, assigned: dict[int, Assignment], number: int | None,
    robot_type: str, identity: str, heading_deg: float | None,
) -> tuple[str, str, float, str]:  # fmt: skip
    """The fields for robot ``number`` and a status line: its assignment, else the view's
    type and identity and the heading suggested by registration against the library's
    aligned crops of that type (else the run's heading, the form's)."""
    k = _robot(run, number)
    r = run.results[k]
    a = assigned.get(int(number))  # type: ignore[arg-type]
    where = f"Robot #{number} ({r.name}, {r.status.replace('_', ' ')})"
    if a is not None:
        return a.robot_type, a.identity, a.heading_deg, f"{where}: assigned."
    kind = (robot_type or "").strip() or run.robot_type
    who = (identity or "").strip() or run.identity
    if r.segmentation.crop_bgra() is None:
        heading = _fallback(run, k, heading_deg)
        return kind, who, heading, f"{where}: touches the frame edge, its crop would be cut."
    heading, _, note = suggested_heading(project, run, k, kind, who, heading_deg, assigned)
    return kind, who, heading, f"{where}: {note}. Not saved until Assign and Save."


def _fallback(run: CropRun, k: int, heading_deg: float | None) -> float:
    """The heading of result ``k`` without a suggestion: the run's (the form's, or tracked),
    else ``heading_deg``, else 0."""
    fallback = run.results[k].heading_deg
    fallback = fallback if fallback is not None else heading_deg
    return float(fallback) if fallback is not None else 0.0


def suggested_heading(
    project: Project,
    run: CropRun,
    k: int,
    kind: str,
    who: str,
    heading_deg: float | None,
    assigned: dict[int, Assignment] | None = None,
) -> tuple[float, bool, str]:
    """Heading (degrees in the frame, to 0.1) of result ``k`` by registration against the
    library's aligned crops of ``kind`` and the robots of ``kind`` already ``assigned`` in
    this run (aligned with their assigned headings; ``who``'s when there are any), else
    :func:`_fallback`; whether registration gave it, and a note saying which."""
    unaligned = run.results[k].segmentation.crop_bgra()
    assert unaligned is not None  # callers refuse robots cut by the frame edge first
    order = numbered(run)
    extra = []
    for n, a in sorted((assigned or {}).items()):
        crop = run.results[order[n - 1]].segmentation.crop_bgra()
        if a.robot_type == kind and order[n - 1] != k and crop is not None:
            extra.append(ExtraReference(f"#{n}", a.identity, crop, a.heading_deg))
    s = suggest_from_reference(project.library(), unaligned, kind, who, extra=extra)
    if s.heading_deg is not None:
        session = sum(r.startswith("#") for r in s.references)
        against = f"{len(s.references) - session} aligned crops of {kind}"
        if session:
            against += f" and {session} assigned robot{'s' if session > 1 else ''}"
        return (
            round(s.heading_deg, 1),
            True,
            (
                f"heading {s.heading_deg:.1f}° suggested by registration against "
                f"{against} (confidence {s.confidence:.2f})"
            ),
        )
    note = f"the form's heading; no suggestion ({s.reason})"
    return _fallback(run, k, heading_deg), False, note


def robot_at(run: CropRun, number: int | None, index: Any) -> tuple[int, float]:
    """The numbered robot nearest to a click on :func:`numbered_frame` of robot ``number``'s
    frame: ``index`` is gradio's, in the sent picture's pixels (the browser's own scaling
    undone by its frontend), mapped back by :func:`numbered_size`. Returns the robot's
    number and the click's distance from its mask in frame pixels (0: on the robot, within
    the click's rounding to a sent pixel)."""
    if index is None or len(index) != 2:
        raise InputError("click inside the frame picture", where="robot")
    picked = run.results[_robot(run, number)]
    name, shape = picked.name, picked.mask.shape
    sw, sh = numbered_size(shape)
    # Pixel centres of the click and of the mask pixels, in frame px.
    x = (float(index[0]) + 0.5) * shape[1] / sw
    y = (float(index[1]) + 0.5) * shape[0] / sh
    best: tuple[float, int] | None = None
    for n, k in enumerate(numbered(run), 1):
        r = run.results[k]
        if r.name != name:
            continue
        ys, xs = np.nonzero(r.mask)
        d = float(np.hypot(xs + 0.5 - x, ys + 0.5 - y).min())
        if best is None or d < best[0]:
            best = (d, n)
    assert best is not None  # robot ``number`` is on this frame
    distance, hit = best
    return hit, 0.0 if distance <= 0.75 else distance


def _robot(run: CropRun, number: int | float | None) -> int:
    """Index into ``run.results`` of robot ``number`` (InputError if there is none)."""
    order = numbered(run)
    if number is None or not 1 <= int(number) <= len(order):
        raise InputError(f"pick a robot number (1 to {len(order)})", where="robot")
    return order[int(number) - 1]


def assign(
    run: CropRun, assigned: dict[int, Assignment], number: int | None,
    robot_type: str, identity: str, heading_deg: float | None,
) -> tuple[dict[int, Assignment], str]:  # fmt: skip
    """``assigned`` with robot ``number`` set (its fields checked) and a status line."""
    k = _robot(run, number)
    r = run.results[k]
    if r.segmentation.crop_bgra() is None:
        raise InputError(
            f"robot #{number} touches the frame edge: its crop would be cut", where="robot"
        )
    a = Assignment(
        need(robot_type, "robot type"),
        need(identity, "robot identity"),
        heading_field(heading_deg, "robot heading"),
    )
    out = {**assigned, int(number): a}  # type: ignore[arg-type]
    return out, (
        f"Robot #{number} ({r.name}): {a.robot_type}/{a.identity} at {a.heading_deg:g}°. "
        f"{len(out)} of {len(numbered(run))} robots assigned (only those are saved)."
    )


ASSIGN_SCOPES = ("every frame", "the picked robot's frame")


def assign_all(
    project: Project,
    run: CropRun,
    assigned: dict[int, Assignment],
    number: int | None,
    robot_type: str,
    identity: str,
    scope: str,
    heading_deg: float | None,
) -> tuple[dict[int, Assignment], str]:
    """``assigned`` plus every robot not assigned yet (of every frame, or of robot
    ``number``'s frame with ``scope`` the second of :data:`ASSIGN_SCOPES`) given ``robot_type`` and
    ``identity`` and each its own heading, suggested as :func:`pick` does (registration,
    else the form's heading ``heading_deg``); robots cut by the frame edge are left out.
    Returns the assignments and a status line."""
    kind, who = need(robot_type, "robot type"), need(identity, "robot identity")
    order = numbered(run)
    if scope == ASSIGN_SCOPES[1]:
        frame = run.results[_robot(run, number)].name
        numbers = [n for n, k in enumerate(order, 1) if run.results[k].name == frame]
        where = frame
    elif scope in (None, "", ASSIGN_SCOPES[0]):
        numbers, where = list(range(1, len(order) + 1)), "every frame"
    else:
        raise InputError(f"one of {', '.join(ASSIGN_SCOPES)}, got {scope!r}", where="assign all")
    out, done, cut, fallback = dict(assigned), [], [], 0
    for n in numbers:
        k = order[n - 1]
        if n in out:
            continue
        if run.results[k].segmentation.crop_bgra() is None:
            cut.append(f"#{n}")
            continue
        heading, registered, _ = suggested_heading(
            project, run, k, kind, who, heading_deg, assigned
        )
        fallback += not registered
        out[n] = Assignment(kind, who, heading)
        done.append(f"#{n} {heading:g}°")
    if not done:
        line = f"No robot of {where} left to assign."
    else:
        line = f"Assigned {len(done)} robots of {where} as {kind}/{who}: {', '.join(done)}"
        line += (
            f" ({fallback} without a registration suggestion took the form's heading: check them)."
            if fallback
            else " (headings by registration)."
        )
    if cut:
        line += f" Not assigned, cut by the frame edge: {', '.join(cut)}."
    return out, f"{line} {len(out)} of {len(order)} robots assigned (only those are saved)."


SLIDERS = (
    # (AutoCropParams field, label, minimum, maximum, step)
    ("noise_k", "Threshold (noise sigmas)", 1.0, 12.0, 0.5),
    ("morph_radius_px", "Morphology: closing radius (px)", 0, 10, 1),
    ("shadow_min_ratio", "Shadow: darkest brightness ratio", 0.05, 0.95, 0.05),
    ("shadow_max_chroma", "Shadow: largest chroma change", 0.0, 0.5, 0.01),
    ("min_area_px", "Smallest robot (px area; 0 = automatic)", 0, 5000, 10),
)


def build(project: Project, panel: FramesPanel, hub: LibraryHub) -> None:
    sets = project.frame_sets()
    defaults = AutoCropParams()
    with gr.Row():
        background_set = panel.register(
            gr.Dropdown(sets, label="Empty-scene set", elem_id="auto-background")
        )
        frame_set = panel.register(gr.Dropdown(sets, label="Sequence set", elem_id="auto-frames"))
    with gr.Row():
        robot_type = gr.Textbox(label="Type", placeholder="sphero", elem_id="auto-type")
        identity = gr.Textbox(label="Identity", placeholder="red", elem_id="auto-identity")
        heading = gr.Number(
            0, label="Heading in the frames (°, CCW, 0 = +x)", elem_id="auto-heading"
        )
        tags = gr.Textbox(label="Tags", placeholder="lighting=dim, floor=grey", elem_id="auto-tags")
        track = gr.Checkbox(
            False, label="Robot turns: track the heading from the first crop", elem_id="auto-track"
        )
    with gr.Row():
        robots = gr.Dropdown(
            ROBOT_CHOICES,
            value="1",
            allow_custom_value=True,
            label="Robots per frame (1, N or auto = any number)",
            elem_id="auto-robots",
        )
        size = gr.Number(
            None,
            label="Robot size (px, longest side; 0 = unknown)",
            elem_id="auto-size",
        )
    with gr.Row():
        sliders = [
            gr.Slider(
                lo,
                hi,
                value=0 if name == "min_area_px" else getattr(defaults, name),
                step=step,
                label=label,
                elem_id=f"auto-{name.replace('_', '-')}",
            )
            for name, label, lo, hi, step in SLIDERS
        ]
    with gr.Row():
        run_button = gr.Button("Segment", elem_id="auto-run")
        save_button = gr.Button("Save accepted crops", variant="primary", elem_id="auto-save")
    # Segment's and Save's status line, under their buttons (the robot panel has its own).
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="auto-status")
    frames_out = gr.Gallery(
        label="Mask (magenta) on every frame",
        format="png",
        columns=4,
        fit_columns=False,
        height=440,
        object_fit="contain",  # the frames' own aspect, nothing cut off
        elem_id="auto-gallery",
        elem_classes=["wb-tiles"],
    )
    zoom_out = gr.Gallery(
        label="Close-up of each robot (magenta: its mask; x k = enlargement)",
        format="png",
        columns=6,
        fit_columns=False,  # a few close-ups stay tile-sized, not stretched to the width
        height=330,
        object_fit="contain",
        elem_id="auto-zoom",
        elem_classes=["wb-tiles"],
    )
    crops_out = gr.Gallery(
        label="Crops to be saved (aligned: front to the right, arrow = heading 0)",
        format="png",
        columns=8,
        fit_columns=False,
        height=200,
        object_fit="contain",
        allow_preview=False,
        elem_id="auto-crops",
        elem_classes=["wb-tiles"],
    )
    with gr.Group(visible=False) as robot_panel:
        gr.Markdown(
            "**Several robots per frame:** pick a robot by clicking it on the frame (or by "
            "its number, or its close-up), set its type, identity and heading, press Assign. "
            "Assign all gives every robot not assigned yet the type and identity typed here, "
            "each its own heading by registration. Save writes the assigned robots only."
        )
        with gr.Row():
            with gr.Column(scale=3):
                frame_pick = gr.Image(
                    label="Click a robot to pick it (green: assigned, yellow: not; box: picked)",
                    type="numpy",
                    format="png",
                    interactive=False,
                    height=480,
                    elem_id="auto-pick-frame",
                )
            with gr.Column(scale=2):
                blob = gr.Dropdown([], value=None, label="Robot #", elem_id="auto-blob")
                blob_type = gr.Textbox(label="Its type", elem_id="auto-blob-type")
                blob_identity = gr.Textbox(label="Its identity", elem_id="auto-blob-identity")
                blob_heading = gr.Number(
                    0, label="Its heading in the frame (°)", elem_id="auto-blob-heading"
                )
                with gr.Row():
                    suggest_button = gr.Button("Suggest heading", elem_id="auto-suggest")
                    assign_button = gr.Button("Assign", variant="secondary", elem_id="auto-assign")
                    drop_button = gr.Button("Do not save it", elem_id="auto-unassign")
                scope = gr.Radio(
                    list(ASSIGN_SCOPES),
                    value=ASSIGN_SCOPES[0],
                    label="Assign all: the robots not assigned yet of",
                    elem_id="auto-assign-scope",
                )
                assign_all_button = gr.Button("Assign all", elem_id="auto-assign-all")
        robot_status = gr.Markdown(elem_classes=["wb-status"], elem_id="auto-robot-status")
        robot_table = gr.Dataframe(
            headers=["#", "frame", "box (x, y, w, h)", "status", "type", "identity", "heading"],
            value=[],
            interactive=False,
            label="Robots (type, identity, heading: assigned; empty: not saved)",
            elem_id="auto-robot-table",
        )
    table = gr.Dataframe(
        headers=["frame", "status", "message"],
        value=[],
        interactive=False,
        label="Per-frame status",
        elem_id="auto-table",
    )
    # (the form values, the CropRun, {robot number: Assignment}) of the last Segment
    shown = gr.State(None)

    def picture(run: CropRun, assigned: dict[int, Assignment], number: int | None) -> Any:
        """The frame of robot ``number`` (else the first with a robot) for picking; RGB."""
        order = numbered(run)
        if not order:
            return None
        k = order[int(number) - 1] if number is not None and 1 <= number <= len(order) else order[0]
        return to_rgb(numbered_frame(run, run.results[k].name, assigned, number))

    @reports(project.root, 14, status=4)
    def on_run(b: str, f: str, t: str, i: str, h: float, g: str, k: bool, *values: Any) -> Any:
        params = params_from(*values)
        multi = params.robots != 1
        run = run_auto(project, b, f, t, i, h, g, params, k)
        assigned = initial(run, multi)
        items, rows = gallery(project, run, multi)
        summary = run.summary()
        if multi:
            n = len(numbered(run))
            lines = [
                f"{n} robots in {summary['frames']} frames, numbered on the frames: click each "
                "(or pick its number), set its type, identity and heading, Assign, or Assign "
                "all (only assigned robots are saved)."
            ]
        else:
            lines = [f"{summary['crops']} of {summary['frames']} frames ok (only those are saved)."]
        lines[0] += smallest_robot_line(params, run)
        notes = [n for n in run.notes if not n.startswith("smallest robot")]
        said = [ui_words(w, UI_WORDS) for w in (*notes, *run.warnings)]
        text = "\n\n".join(lines + said)
        key = (b, f, t, i, h, g, k, *values)
        choices = robot_choices(run)
        first = choices[0][1] if multi and choices else None
        # Robot #1 is selected: its fields show what Assign would give it.
        fields_now = pick(project, run, assigned, first, t, i, h)[:3] if first else ("", "", h)
        return (
            items,
            closeups(run, multi),
            crops_to_save(run, assigned, multi),
            rows,
            text,
            gr.update(visible=multi),
            gr.update(choices=choices, value=first),
            *fields_now,
            robot_rows(run, assigned),
            (key, run, assigned),
            picture(run, assigned, first) if multi else None,
            "",  # the robot panel's line: a new run, nothing picked by hand yet
        )

    def current(last: Any) -> tuple[Any, CropRun, dict[int, Assignment]]:
        if last is None:
            raise InputError("press Segment first", where="robot")
        key, run, assigned = last
        return key, run, dict(assigned)

    def picked(
        run: CropRun, assigned: dict[int, Assignment], number: int, t: str, i: str, h: float,
        note: str = "",
    ) -> tuple[Any, ...]:  # fmt: skip
        """(number, its fields, status line, frame picture) after robot ``number`` is picked."""
        kind, who, heading, line = pick(project, run, assigned, number, t, i, h)
        return number, kind, who, heading, line + note, picture(run, assigned, number)

    @reports(project.root, 5, status=3)
    def on_pick(last: Any, number: int | None, t: str, i: str, h: float) -> Any:
        _, run, assigned = current(last)
        _robot(run, number)
        return picked(run, assigned, int(number), t, i, h)[1:]  # type: ignore[arg-type]

    # Gradio passes the select event only to a parameter annotated gr.SelectData.
    @reports(project.root, 6, status=4)
    def on_tile(last: Any, t: str, i: str, h: float, evt: gr.SelectData) -> Any:
        _, run, assigned = current(last)
        index = evt.index if isinstance(evt.index, int) else evt.index[0]
        tiles = closeup_numbers(run, True)
        number = tiles[index] if 0 <= index < len(tiles) else None
        if number is None:
            raise InputError("this close-up is a frame's blobs, not a robot", where="robot")
        return picked(run, assigned, number, t, i, h)

    @reports(project.root, 2, status=1)
    def on_suggest(last: Any, number: int | None, t: str, i: str, h: float) -> Any:
        """The heading of the picked robot by registration against crops of the type and
        identity typed for it (after a pick suggested one for the view's type)."""
        _, run, assigned = current(last)
        k = _robot(run, number)
        if run.results[k].segmentation.crop_bgra() is None:
            raise InputError(f"robot #{number} touches the frame edge", where="robot")
        kind, who = need(t, "robot type"), need(i, "robot identity")
        heading, registered, note = suggested_heading(project, run, k, kind, who, h, assigned)
        if not registered:
            return gr.skip(), f"Robot #{number}: heading field kept; as {kind}/{who}: {note}."
        return heading, f"Robot #{number} as {kind}/{who}: {note}. Not saved until Assign."

    @reports(project.root, 6, status=4)
    def on_frame_tile(last: Any, t: str, i: str, h: float, evt: gr.SelectData) -> Any:
        """A click on a frame of the gallery: its first robot not assigned yet (else its
        first) is picked, and the frame shown for clicking (one robot per frame: nothing, the
        tile only opens the gallery's preview)."""
        key, run, assigned = current(last)
        if params_from(*key[7:]).robots == 1:
            return tuple(gr.skip() for _ in range(6))
        index = evt.index if isinstance(evt.index, int) else evt.index[0]
        names = list(dict.fromkeys(r.name for r in run.results))
        name = names[index] if 0 <= index < len(names) else None
        mine = [n for n, k in enumerate(numbered(run), 1) if run.results[k].name == name]
        if not mine:
            raise InputError(f"no numbered robot on {name}", where="robot")
        number = next((n for n in mine if n not in assigned), mine[0])
        return picked(run, assigned, number, t, i, h)

    @reports(project.root, 6, status=4)
    def on_frame_click(
        last: Any, number: int | None, t: str, i: str, h: float, evt: gr.SelectData
    ) -> Any:
        _, run, assigned = current(last)
        hit, distance = robot_at(run, number, evt.index)
        note = f" (the robot nearest the click, {distance:.0f} px away)" if distance else ""
        return picked(run, assigned, hit, t, i, h, note)

    def changed(
        key: Any, run: CropRun, assigned: dict[int, Assignment], number: Any, line: str
    ) -> tuple[Any, ...]:
        """(crops to save, robot table, status line, state, frame picture) after a change."""
        shown_number = int(number) if number is not None else None
        return (
            crops_to_save(run, assigned, True),
            robot_rows(run, assigned),
            line,
            (key, run, assigned),
            picture(run, assigned, shown_number),
        )

    def changed_assignments(fn: Any) -> Any:
        @reports(project.root, 5, status=2)
        def handler(last: Any, number: int | None, t: str, i: str, h: float) -> Any:
            key, run, assigned = current(last)
            assigned, message = fn(run, assigned, number, t, i, h)
            return changed(key, run, assigned, number, message)

        return handler

    @reports(project.root, 5, status=2)
    def on_assign_all(last: Any, number: int | None, t: str, i: str, where: str, h: float) -> Any:
        key, run, assigned = current(last)
        assigned, message = assign_all(project, run, assigned, number, t, i, where, h)
        return changed(key, run, assigned, number, message)

    def unassign(
        run: CropRun, assigned: dict[int, Assignment], number: int | None, *_: Any
    ) -> tuple[dict[int, Assignment], str]:
        _robot(run, number)
        assigned.pop(int(number), None)  # type: ignore[arg-type]
        return assigned, f"Robot #{number} will not be saved; {len(assigned)} assigned."

    @reports(project.root, 1)
    def on_save(last: Any, b: str, f: str, t: str, i: str, h: float, g: str, k: bool,
                *values: Any) -> str:  # fmt: skip
        if last is None:
            raise InputError("press Segment first: Save writes what Segment showed", where="save")
        key, run, assigned = last
        if tuple(key) != (b, f, t, i, h, g, k, *values):
            raise InputError(
                "a field changed since Segment: press Segment again to see what will be saved",
                where="save",
            )
        if numbered(run) and not assigned and params_from(*values).robots != 1:
            raise InputError(
                "no robot assigned: pick a robot number, set its labels, press Assign",
                where="save",
            )
        return save(project, f, run, dict(assigned))

    run_inputs = [
        background_set, frame_set, robot_type, identity, heading, tags, track, *sliders,
        robots, size,
    ]  # fmt: skip
    run_outputs = [
        frames_out, zoom_out, crops_out, table, status, robot_panel, blob,
        blob_type, blob_identity, blob_heading, robot_table, shown, frame_pick, robot_status,
    ]  # fmt: skip
    run_button.click(on_run, run_inputs, run_outputs, api_name="auto_segment")
    for slider in sliders:
        slider.release(on_run, run_inputs, run_outputs)
    # The robot panel's actions write its own line and clear a problem shown in Segment's
    # and Save's line; Save clears one in the panel's (Segment rewrites both).
    fields = [blob_type, blob_identity, blob_heading]
    view_fields = [robot_type, identity, heading]
    picked_outputs = [blob, *fields, robot_status, frame_pick]

    def in_panel(event: Any) -> None:
        event.then(clear_problems, [status], [status], show_progress="hidden")

    in_panel(
        blob.input(
            on_pick,
            [shown, blob, *view_fields],
            [*fields, robot_status, frame_pick],
            api_name="auto_pick",
        )
    )
    in_panel(zoom_out.select(on_tile, [shown, *view_fields], picked_outputs))
    in_panel(
        suggest_button.click(
            on_suggest,
            [shown, blob, *fields],
            [blob_heading, robot_status],
            api_name="auto_suggest",
        )
    )
    in_panel(frames_out.select(on_frame_tile, [shown, *view_fields], picked_outputs))
    in_panel(
        frame_pick.select(
            on_frame_click, [shown, blob, *view_fields], picked_outputs, api_name="auto_click"
        )
    )
    edit_inputs = [shown, blob, *fields]
    edit_outputs = [crops_out, robot_table, robot_status, shown, frame_pick]
    for button, fn, name in (
        (assign_button, changed_assignments(assign), "auto_assign"),
        (drop_button, changed_assignments(unassign), "auto_unassign"),
    ):
        in_panel(button.click(fn, edit_inputs, edit_outputs, api_name=name))
    in_panel(
        assign_all_button.click(
            on_assign_all,
            [shown, blob, blob_type, blob_identity, scope, heading],
            edit_outputs,
            api_name="auto_assign_all",
        )
    )
    saved = save_button.click(on_save, [shown, *run_inputs], [status], api_name="auto_save")
    saved.then(clear_problems, [robot_status], [robot_status], show_progress="hidden")
    hub.saved(saved)
