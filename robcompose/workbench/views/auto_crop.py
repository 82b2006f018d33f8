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
user picks a number (the dropdown or a click on the close-up), sets its type, identity and
heading (defaults: the view's type and identity, the heading suggested by registration
against the library's aligned crops of the type, else the view's heading) and presses
Assign. Save then writes the assigned robots only (:class:`Assignment`).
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
    size (px; None or 0: unknown) as :class:`AutoCropParams` (invalid: InputError)."""
    size = None if size_px is None or float(size_px) == 0 else float(size_px)
    if size is not None and not size >= 3:
        raise InputError(f"must be at least 3 px (or empty), got {size:g}", where="robot size")
    try:
        return AutoCropParams(
            noise_k=float(noise_k),
            morph_radius_px=int(morph_radius_px),
            shadow_min_ratio=float(shadow_min_ratio),
            shadow_max_chroma=float(shadow_max_chroma),
            min_area_px=int(min_area_px),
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


def _label(image: Image, text: str, box: tuple[int, int, int, int], scale: float) -> None:
    """Draw ``text`` (yellow on a black outline) just above ``box`` of ``image``, in place,
    kept inside the image."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(1, round(2 * scale))
    (tw, th), base = cv2.getTextSize(text, font, scale, thick)
    x, y, _, h = box
    tx = int(min(max(0, x), image.shape[1] - tw))
    ty = int(y - 3 if y - 3 - th >= 0 else min(image.shape[0] - base, y + h + th + 3))
    cv2.putText(image, text, (tx, ty), font, scale, (0, 0, 0), thick + 2, cv2.LINE_AA)
    cv2.putText(image, text, (tx, ty), font, scale, (0, 255, 255), thick, cv2.LINE_AA)


NUMBERED_WIDTH = 640
"""Frames narrower than this (px) are shown enlarged when their robots are numbered."""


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
        frame = read_image(first.source)
        mask = np.zeros(frame.shape[:2], bool)
        for k in ks:
            mask |= run.results[k].mask
        shown = fit_width(tint_mask(frame, mask))
        mine = [k for k in ks if k in numbers]
        if multi and mine:
            # Small frames enlarged by a whole factor (nearest) so the numbers stay legible.
            up = max(1, -(-NUMBERED_WIDTH // shown.shape[1]))
            if up > 1:
                size = (shown.shape[1] * up, shown.shape[0] * up)
                shown = np.asarray(cv2.resize(shown, size, interpolation=cv2.INTER_NEAREST))
            f = shown.shape[1] / frame.shape[1]
            scale = max(0.5, shown.shape[1] / 400)  # digits ~6 % of the width: legible in a tile
            for k in mine:
                box = run.results[k].segmentation.box
                assert box is not None  # numbered robots have one
                x, y, w, h = (round(v * f) for v in box)
                _label(shown, str(numbers[k]), (x, y, w, h), scale)
            listed = ", ".join(f"#{numbers[k]}" for k in mine)
            caption = f"{name}: {len(mine)} robot{'s' if len(mine) != 1 else ''} ({listed})"
        else:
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
    ("--min-area", "“Smallest robot”"),
)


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
    fallback = r.heading_deg if r.heading_deg is not None else heading_deg
    heading = float(fallback) if fallback is not None else 0.0
    unaligned = r.segmentation.crop_bgra()
    if unaligned is None:
        return kind, who, heading, f"{where}: touches the frame edge, its crop would be cut."
    s = suggest_from_reference(project.library(), unaligned, kind, who)
    if s.heading_deg is not None:
        return (
            kind,
            who,
            round(s.heading_deg, 1),
            (
                f"{where}: heading {s.heading_deg:.1f}° suggested by registration against "
                f"{len(s.references)} aligned crops of {kind} (confidence {s.confidence:.2f}). "
                "Not saved until Assign and Save."
            ),
        )
    return (
        kind,
        who,
        heading,
        (f"{where}: the form's heading; no suggestion ({s.reason}). Not saved until Assign."),
    )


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


SLIDERS = (
    # (AutoCropParams field, label, minimum, maximum, step)
    ("noise_k", "Threshold (noise sigmas)", 1.0, 12.0, 0.5),
    ("morph_radius_px", "Morphology: closing radius (px)", 0, 10, 1),
    ("shadow_min_ratio", "Shadow: darkest brightness ratio", 0.05, 0.95, 0.05),
    ("shadow_max_chroma", "Shadow: largest chroma change", 0.0, 0.5, 0.01),
    ("min_area_px", "Smallest robot (px)", 10, 5000, 10),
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
                value=defaults.min_area() if name == "min_area_px" else getattr(defaults, name),
                step=step,
                label=label,
                elem_id=f"auto-{name.replace('_', '-')}",
            )
            for name, label, lo, hi, step in SLIDERS
        ]
    with gr.Row():
        run_button = gr.Button("Segment", elem_id="auto-run")
        save_button = gr.Button("Save accepted crops", variant="primary", elem_id="auto-save")
    frames_out = gr.Gallery(
        label="Mask (magenta) on every frame",
        format="png",
        columns=4,
        fit_columns=False,
        height=440,
        object_fit="contain",  # the frames' own aspect, nothing cut off
        elem_id="auto-gallery",
    )
    zoom_out = gr.Gallery(
        label="Close-up of each robot (magenta: its mask; x k = enlargement)",
        format="png",
        columns=6,
        fit_columns=False,  # a few close-ups stay tile-sized, not stretched to the width
        height=330,
        object_fit="contain",
        elem_id="auto-zoom",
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
    )
    with gr.Group(visible=False) as robot_panel:
        gr.Markdown(
            "**Several robots per frame:** pick a robot by its number (or click its close-up), "
            "set its type, identity and heading, press Assign. Save writes the assigned "
            "robots only."
        )
        with gr.Row():
            blob = gr.Dropdown([], value=None, label="Robot #", elem_id="auto-blob")
            blob_type = gr.Textbox(label="Its type", elem_id="auto-blob-type")
            blob_identity = gr.Textbox(label="Its identity", elem_id="auto-blob-identity")
            blob_heading = gr.Number(
                0, label="Its heading in the frame (°)", elem_id="auto-blob-heading"
            )
        with gr.Row():
            assign_button = gr.Button("Assign", variant="secondary", elem_id="auto-assign")
            drop_button = gr.Button("Do not save this robot", elem_id="auto-unassign")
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
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="auto-status")
    # (the form values, the CropRun, {robot number: Assignment}) of the last Segment
    shown = gr.State(None)

    @reports(project.root, 12, status=4)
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
                f"{n} robots in {summary['frames']} frames, numbered on the frames: pick each "
                "number, set its type, identity and heading, Assign (only assigned robots are "
                "saved)."
            ]
        else:
            lines = [f"{summary['crops']} of {summary['frames']} frames ok (only those are saved)."]
        text = "\n\n".join(lines + [ui_words(w, UI_WORDS) for w in run.warnings])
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
        )

    def current(last: Any) -> tuple[Any, CropRun, dict[int, Assignment]]:
        if last is None:
            raise InputError("press Segment first", where="robot")
        key, run, assigned = last
        return key, run, dict(assigned)

    @reports(project.root, 4, status=3)
    def on_pick(last: Any, number: int | None, t: str, i: str, h: float) -> Any:
        _, run, assigned = current(last)
        return pick(project, run, assigned, number, t, i, h)

    # Gradio passes the select event only to a parameter annotated gr.SelectData.
    @reports(project.root, 5, status=4)
    def on_tile(last: Any, t: str, i: str, h: float, evt: gr.SelectData) -> Any:
        _, run, assigned = current(last)
        index = evt.index if isinstance(evt.index, int) else evt.index[0]
        tiles = closeup_numbers(run, True)
        number = tiles[index] if 0 <= index < len(tiles) else None
        if number is None:
            raise InputError("this close-up is a frame's blobs, not a robot", where="robot")
        return (number, *pick(project, run, assigned, number, t, i, h))

    def changed_assignments(fn: Any) -> Any:
        @reports(project.root, 4, status=2)
        def handler(last: Any, number: int | None, t: str, i: str, h: float) -> Any:
            key, run, assigned = current(last)
            assigned, message = fn(run, assigned, number, t, i, h)
            return (
                crops_to_save(run, assigned, True),
                robot_rows(run, assigned),
                message,
                (key, run, assigned),
            )

        return handler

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
        blob_type, blob_identity, blob_heading, robot_table, shown,
    ]  # fmt: skip
    run_button.click(on_run, run_inputs, run_outputs, api_name="auto_segment")
    for slider in sliders:
        slider.release(on_run, run_inputs, run_outputs)
    fields = [blob_type, blob_identity, blob_heading]
    blob.input(
        on_pick, [shown, blob, robot_type, identity, heading], [*fields, status],
        api_name="auto_pick",
    )  # fmt: skip
    zoom_out.select(on_tile, [shown, robot_type, identity, heading], [blob, *fields, status])
    edit_inputs = [shown, blob, *fields]
    edit_outputs = [crops_out, robot_table, status, shown]
    assign_button.click(
        changed_assignments(assign), edit_inputs, edit_outputs, api_name="auto_assign"
    )
    drop_button.click(
        changed_assignments(unassign), edit_inputs, edit_outputs, api_name="auto_unassign"
    )
    hub.saved(save_button.click(on_save, [shown, *run_inputs], [status], api_name="auto_save"))
