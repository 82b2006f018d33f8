"""Auto crop: background subtraction on a sequence against empty-scene frames.

Sliders recompute on release; every frame is shown with its mask tinted and its status
(ok, no robot, several blobs) and every crop that would be saved is shown aligned with its
heading arrow. Saving writes exactly the run Segment showed (kept in the page session; a
changed field asks for Segment again): its accepted crops go into the project's library,
except robots of frames already cut (:func:`robcompose.workbench.library_tools.save_run`),
and every frame's mask into ``masks/<set>/`` (:func:`robcompose.crops.save_masks`), as
``robcompose crop auto --save-masks``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gradio as gr

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    CropRun,
    HeadingPlan,
    auto_crop,
    load_backgrounds,
    open_frames,
    parse_tags,
    save_masks,
)
from robcompose.errors import InputError
from robcompose.images import read_image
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
) -> AutoCropParams:
    """The slider values as :class:`AutoCropParams` (invalid combinations: InputError)."""
    try:
        return AutoCropParams(
            noise_k=float(noise_k),
            morph_radius_px=int(morph_radius_px),
            shadow_min_ratio=float(shadow_min_ratio),
            shadow_max_chroma=float(shadow_max_chroma),
            min_area_px=int(min_area_px),
        )
    except ValueError as exc:
        raise InputError(str(exc), where="auto-crop settings") from exc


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


def gallery(project: Project, run: CropRun) -> tuple[list[tuple[Any, str]], list[list[str]]]:
    """Per frame: (the frame RGB with its mask tinted, caption) and a status-table row
    ``[frame, status, message]``."""
    items, rows = [], []
    for result in run.results:
        frame = read_image(result.source)
        status = result.status.replace("_", " ")
        items.append((to_rgb(fit_width(tint_mask(frame, result.mask))), f"{result.name}: {status}"))
        rows.append([result.name, status, result.message])
    return items, rows


# The cropper's warnings name its command-line options; the view names its own controls.
UI_WORDS = (
    ("use --track or --headings if it also turned", "tick “Robot turns” if it also turned"),
    ("--track", "“Robot turns”"),
)


def closeups(run: CropRun) -> list[tuple[Any, str]]:
    """Every frame with a blob, zoomed to its mask (three times the blobs' box, at least
    64 px; :func:`robcompose.workbench.mask_tools.focus_box`) and enlarged by a whole
    factor: a 25-px robot fills the tile, so a floor ring or a cut rotor shows."""
    items = []
    for result in run.results:
        if not result.mask.any():
            continue
        frame = read_image(result.source)
        window = focus_box(result.mask, result.mask.shape)
        big, k = closeup(frame, result.mask, window)
        status = result.status.replace("_", " ")
        items.append((to_rgb(big), f"{result.name}: {status} (x{k})"))
    return items


def save(project: Project, frame_set: str, run: CropRun) -> str:
    """Append the run's new crops to the library, write every frame's mask; a status line."""
    saved = save_run(project.library(), run)
    mask_dir = project.mask_dir(frame_set)
    save_masks(mask_dir, run)
    return (
        f"{saved.message()} to `{project.relative(project.library_dir)}`; "
        f"{len(run.results)} masks to `{project.relative(mask_dir)}`."
    )


def crops_to_save(run: CropRun) -> list[tuple[object, str]]:
    """The aligned crops the run would save, enlarged with their arrow, captioned."""
    ok = [r for r in run.results if r.crop is not None]
    tiles = crop_tiles([r.crop.rgba for r in ok if r.crop is not None])
    return [
        (to_rgb(tile), f"{r.name}: {r.heading_deg:.0f}° in frame")
        for tile, r in zip(tiles, ok, strict=True)
    ]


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
    table = gr.Dataframe(
        headers=["frame", "status", "message"],
        value=[],
        interactive=False,
        label="Per-frame status",
        elem_id="auto-table",
    )
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="auto-status")
    shown = gr.State(None)  # (the form values, the CropRun) of the last Segment

    @reports(project.root, 6, status=4)
    def on_run(b: str, f: str, t: str, i: str, h: float, g: str, k: bool, *values: float) -> Any:
        run = run_auto(project, b, f, t, i, h, g, params_from(*values), k)
        items, rows = gallery(project, run)
        summary = run.summary()
        lines = [f"{summary['crops']} of {summary['frames']} frames ok (only those are saved)."]
        text = "\n\n".join(lines + [ui_words(w, UI_WORDS) for w in run.warnings])
        key = (b, f, t, i, h, g, k, *values)
        return items, closeups(run), crops_to_save(run), rows, text, (key, run)

    @reports(project.root, 1)
    def on_save(last: Any, b: str, f: str, t: str, i: str, h: float, g: str, k: bool,
                *values: float) -> str:  # fmt: skip
        if last is None:
            raise InputError("press Segment first: Save writes what Segment showed", where="save")
        key, run = last
        if tuple(key) != (b, f, t, i, h, g, k, *values):
            raise InputError(
                "a field changed since Segment: press Segment again to see what will be saved",
                where="save",
            )
        return save(project, f, run)

    run_inputs = [background_set, frame_set, robot_type, identity, heading, tags, track, *sliders]
    run_outputs = [frames_out, zoom_out, crops_out, table, status, shown]
    run_button.click(on_run, run_inputs, run_outputs, api_name="auto_segment")
    for slider in sliders:
        slider.release(on_run, run_inputs, run_outputs)
    hub.saved(save_button.click(on_save, [shown, *run_inputs], [status], api_name="auto_save"))
