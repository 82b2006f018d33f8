"""Manual mask: paint one mask on the first frame of a still sequence, apply it to all.

The editor's background is the first frame (optionally with a saved auto mask baked in as
a magenta tint); the user paints on one layer with two fixed colours: ADD (magenta) marks
robot pixels, REMOVE (cyan) takes pixels out of the tinted auto mask. The mask is read from
the layer's alpha (painted = alpha > 0) and its colour. Apply writes the mask to
``masks/<set>/manual_mask.png`` and runs :func:`robcompose.crops.manual_crop` over the
set, flagging frames where the robot moved; Save writes the crops like ``crop manual``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gradio as gr
import numpy as np
from numpy.typing import NDArray

from robcompose.crops import (
    CropRun,
    load_mask,
    manual_crop,
    open_frames,
    parse_tags,
    save_masks,
)
from robcompose.errors import InputError
from robcompose.images import read_image, write_image
from robcompose.workbench.display import fit_width, tint_mask, to_rgb
from robcompose.workbench.library_tools import save_run
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import LibraryHub, heading_field, need, reports, split_tags
from robcompose.workbench.views.frames import FramesPanel

ADD_RGB = (255, 0, 255)
REMOVE_RGB = (0, 255, 255)
MASK_NAME = "manual_mask.png"


def first_frame(project: Project, set_name: str | None) -> Path:
    frames = project.frames(need(set_name, "sequence set"))
    if not frames:
        raise InputError("the set has no frames", where=f"sequence set {set_name!r}")
    return frames[0]


def auto_mask_of(project: Project, set_name: str, frame: Path) -> NDArray[np.bool_] | None:
    """The mask the auto view saved for ``frame`` (``masks/<set>/<frame>.png``), if any."""
    path = project.mask_dir(set_name) / f"{frame.stem}.png"
    return read_image(path, mode="gray") > 127 if path.is_file() else None


def editor_value(project: Project, set_name: str | None, use_auto: bool) -> dict[str, Any]:
    """The editor's start value: first frame as background (RGB), one empty layer."""
    frame_path = first_frame(project, set_name)
    frame = read_image(frame_path)
    if use_auto:
        mask = auto_mask_of(project, str(set_name), frame_path)
        if mask is None:
            raise InputError(
                "no auto mask saved for this frame: run and save Auto crop first",
                where=project.relative(frame_path),
            )
        frame = tint_mask(frame, mask)
    return {"background": to_rgb(frame), "layers": [], "composite": None}


def mask_from_editor(
    value: dict[str, Any] | None, shape: tuple[int, int], start: NDArray[np.bool_] | None
) -> NDArray[np.bool_]:
    """Bool ``(H, W)`` mask: ``start`` (or empty) plus ADD strokes minus REMOVE strokes.

    A layer pixel counts as painted when its alpha is above 0; its colour picks ADD or
    REMOVE by the nearer of the two (anti-aliased stroke edges blend towards transparent).
    """
    mask = np.zeros(shape, bool) if start is None else start.copy()
    layers = [] if value is None else [np.asarray(v) for v in value.get("layers") or []]
    if not layers:
        raise InputError("paint the robot on the mask layer first", where="mask canvas")
    for layer in layers:
        if layer.ndim != 3 or layer.shape[2] != 4:
            raise InputError("the mask layer has no alpha channel", where="mask canvas")
        if layer.shape[:2] != shape:
            raise InputError(
                f"the mask layer is {layer.shape[1]}x{layer.shape[0]}, the frame "
                f"{shape[1]}x{shape[0]}",
                where="mask canvas",
            )
        painted = layer[..., 3] > 0
        rgb = layer[..., :3].astype(np.int32)
        d_add = np.abs(rgb - np.array(ADD_RGB)).sum(axis=-1)
        d_remove = np.abs(rgb - np.array(REMOVE_RGB)).sum(axis=-1)
        mask |= painted & (d_add <= d_remove)
        mask &= ~(painted & (d_remove < d_add))
    return mask


def apply(
    project: Project, set_name: str | None, value: dict[str, Any] | None, use_auto: bool
) -> Path:
    """Write the painted mask to ``masks/<set>/manual_mask.png`` (0/255, frame size)."""
    frame_path = first_frame(project, set_name)
    frame = read_image(frame_path)
    start = auto_mask_of(project, str(set_name), frame_path) if use_auto else None
    mask = mask_from_editor(value, frame.shape[:2], start)
    if not mask.any():
        raise InputError("the painted mask is empty", where="mask canvas")
    out = project.mask_dir(str(set_name)) / MASK_NAME
    write_image(out, mask.astype(np.uint8) * 255)
    return out


def run_manual(
    project: Project,
    set_name: str | None,
    robot_type: str,
    identity: str,
    heading_deg: float | None,
    tags: str,
) -> CropRun:
    """``crop manual`` with the applied mask over the set (nothing is written)."""
    mask_path = project.mask_dir(need(set_name, "sequence set")) / MASK_NAME
    if not mask_path.is_file():
        raise InputError("apply a painted mask first", where=project.relative(mask_path))
    return manual_crop(
        load_mask(mask_path),
        open_frames(project.frames(str(set_name))),
        robot_type=need(robot_type, "type"),
        identity=need(identity, "identity"),
        heading_deg=heading_field(heading_deg, "heading"),
        tags=parse_tags(split_tags(tags), option="tags"),
        mask_name=project.relative(mask_path),
    )


def results(run: CropRun) -> tuple[list[tuple[Any, str]], list[list[str]]]:
    """Per frame: (the frame RGB with the mask tinted, caption) and a status-table row."""
    items, rows = [], []
    for result in run.results:
        frame = read_image(result.source)
        items.append(
            (to_rgb(fit_width(tint_mask(frame, result.mask))), f"{result.name}: {result.status}")
        )
        rows.append([result.name, result.status, result.message])
    return items, rows


def save(project: Project, set_name: str, run: CropRun) -> str:
    """Append the run's new crops; masks of every frame go to ``masks/<set>/manual/``."""
    saved = save_run(project.library(), run)
    save_masks(project.mask_dir(set_name) / "manual", run)
    return f"{saved.message()} to `{project.relative(project.library_dir)}`."


def build(project: Project, panel: FramesPanel, hub: LibraryHub) -> None:
    sets = project.frame_sets()
    with gr.Row():
        frame_set = panel.register(
            gr.Dropdown(sets, label="Still sequence set", elem_id="manual-frames")
        )
        use_auto = gr.Checkbox(
            False, label="Start from the saved auto mask (tint)", elem_id="manual-use-auto"
        )
        load_button = gr.Button("Load first frame", elem_id="manual-load")
    editor = gr.ImageEditor(
        label="Paint the robot: magenta adds, cyan removes; eraser and undo in the toolbar",
        type="numpy",
        image_mode="RGBA",
        format="png",
        sources=["upload"],
        brush=gr.Brush(
            colors=["#ff00ff", "#00ffff"],
            default_color="#ff00ff",
            color_mode="fixed",
            default_size=6,
        ),
        eraser=gr.Eraser(default_size=6),
        layers=gr.LayerOptions(allow_additional_layers=False, layers=["mask"]),
        transforms=(),
        canvas_size=(320, 240),
        elem_id="manual-editor",
    )
    with gr.Row():
        robot_type = gr.Textbox(label="Type", elem_id="manual-type")
        identity = gr.Textbox(label="Identity", elem_id="manual-identity")
        heading = gr.Number(
            0, label="Heading in the frames (°, CCW, 0 = +x)", elem_id="manual-heading"
        )
        tags = gr.Textbox(label="Tags", placeholder="lighting=dim", elem_id="manual-tags")
    with gr.Row():
        apply_button = gr.Button("Apply to all frames", variant="primary", elem_id="manual-apply")
        save_button = gr.Button("Save crops", elem_id="manual-save")
    frames_out = gr.Gallery(
        label="Mask on every frame", format="png", columns=4, height=320, elem_id="manual-gallery"
    )
    table = gr.Dataframe(
        headers=["frame", "status", "message"],
        value=[],
        interactive=False,
        label="Per-frame status (moved = the robot left the mask)",
        elem_id="manual-table",
    )
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="manual-status")

    @reports(project.root, 2)
    def on_load(s: str, a: bool) -> tuple[dict[str, Any], str]:
        return editor_value(project, s, a), "Paint the robot, then Apply to all frames."

    @reports(project.root, 3)
    def on_apply(
        s: str, value: dict[str, Any], a: bool, t: str, i: str, h: float, g: str
    ) -> tuple[Any, Any, str]:
        out = apply(project, s, value, a)
        items, rows = results(run_manual(project, s, t, i, h, g))
        moved = sum(r[1] != "ok" for r in rows)
        return (
            items,
            rows,
            (f"Mask written to `{project.relative(out)}`; {moved} of {len(rows)} frames flagged."),
        )

    @reports(project.root, 1)
    def on_save(s: str, t: str, i: str, h: float, g: str) -> str:
        return save(project, s, run_manual(project, s, t, i, h, g))

    load_button.click(on_load, [frame_set, use_auto], [editor, status], api_name="manual_load")
    apply_button.click(
        on_apply,
        [frame_set, editor, use_auto, robot_type, identity, heading, tags],
        [frames_out, table, status],
        api_name="manual_apply",
    )
    hub.saved(
        save_button.click(
            on_save,
            [frame_set, robot_type, identity, heading, tags],
            [status],
            api_name="manual_save",
        )
    )
