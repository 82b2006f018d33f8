"""Manual mask: paint one mask on the first frame of a still sequence, apply it to all.

The painter (``static/painter.js`` in a ``gr.HTML``) shows the frame at native resolution on
a plain canvas: wheel zoom around the cursor, pan (right or middle drag, or the Pan tool),
brush and eraser, lasso fill and lasso remove, a box, undo/redo. Strokes are drawn into a
mask held in the page and shown at once; the server sees the mask only on Apply or Refine
(a PNG data URL of the frame's size, :func:`robcompose.workbench.mask_tools.mask_from_data_url`).
**Refine edges** runs GrabCut (:func:`robcompose.workbench.mask_tools.grabcut_refine`) from
the rough mask, the box, or both and loads the result back for more editing; **Leave out
cast shadow** takes the shadow at the mask's edge out of it
(:func:`robcompose.workbench.mask_tools.without_cast_shadow`). Apply writes the
mask to ``masks/<set>/manual_mask.png`` and runs :func:`robcompose.crops.manual_crop` over
the set, flagging frames where the robot moved; Save writes the crops like ``crop manual``.
"""

from __future__ import annotations

import json
from importlib import resources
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
from robcompose.workbench.mask_tools import (
    focus_box,
    grabcut_refine,
    image_to_data_url,
    mask_from_data_url,
    mask_to_data_url,
    without_cast_shadow,
)
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import LibraryHub, heading_field, need, reports, split_tags
from robcompose.workbench.views.frames import FramesPanel

MASK_NAME = "manual_mask.png"

PAINTER_HTML = """
<div class="rp-root">
  <div class="rp-bar">
    <button type="button" data-tool="brush" title="paint robot pixels">Brush</button>
    <button type="button" data-tool="erase" title="take pixels out">Erase</button>
    <button type="button" data-tool="lasso" title="drag round the robot">Lasso add</button>
    <button type="button" data-tool="lasso-erase">Lasso remove</button>
    <button type="button" data-tool="box" title="a box for Refine edges">Box</button>
    <button type="button" data-tool="pan" title="or drag with the right button">Pan</button>
    <label>Brush size <input class="rp-size" type="range" min="1" max="80" value="8"></label>
    <button type="button" data-act="zoom-in">Zoom +</button>
    <button type="button" data-act="zoom-out">Zoom −</button>
    <button type="button" data-act="robot">Zoom to robot</button>
    <button type="button" data-act="fit">Whole frame</button>
    <button type="button" data-act="undo">Undo</button>
    <button type="button" data-act="redo">Redo</button>
    <button type="button" data-act="clear">Clear</button>
  </div>
  <div class="rp-stage"><canvas class="rp-canvas"></canvas></div>
  <div class="rp-info">Load a frame to paint on.</div>
</div>
"""

PAINTER_CSS = """
.rp-bar {display: flex; flex-wrap: wrap; gap: 4px; align-items: center; margin-bottom: 4px;}
.rp-bar button {padding: 2px 8px; border: 1px solid #999; border-radius: 4px; background: #f4f4f4;}
.rp-bar button.rp-on {background: #ffd6ff; border-color: #c000c0; font-weight: bold;}
.rp-stage {width: 100%;}
.rp-canvas {display: block; touch-action: none; border: 1px solid #666;}
.rp-info {font-family: monospace; font-size: 90%;}
"""


def painter_js() -> str:
    """The painter's script (``robcompose/workbench/static/painter.js``)."""
    return (resources.files("robcompose.workbench") / "static" / "painter.js").read_text("utf-8")


def first_frame(project: Project, set_name: str | None) -> Path:
    frames = project.frames(need(set_name, "sequence set"))
    if not frames:
        raise InputError("the set has no frames", where=f"sequence set {set_name!r}")
    return frames[0]


def auto_mask_of(project: Project, set_name: str, frame: Path) -> NDArray[np.bool_] | None:
    """The mask the auto view saved for ``frame`` (``masks/<set>/<frame>.png``), if any."""
    path = project.mask_dir(set_name) / f"{frame.stem}.png"
    return read_image(path, mode="gray") > 127 if path.is_file() else None


def painter_value(project: Project, set_name: str | None, use_auto: bool) -> str:
    """What the painter loads (JSON): the first frame as a data URL at native resolution,
    the start mask (the saved auto mask with ``use_auto``, else none), the box to zoom to
    first (around the start mask, else the whole frame) and a brush diameter in frame px."""
    frame_path = first_frame(project, set_name)
    frame = read_image(frame_path)
    h, w = frame.shape[:2]
    mask = None
    if use_auto:
        mask = auto_mask_of(project, str(set_name), frame_path)
        if mask is None:
            raise InputError(
                "no auto mask saved for this frame: run and save Auto crop first",
                where=project.relative(frame_path),
            )
    focus = focus_box(mask, (h, w))
    return json.dumps(
        {
            "frame": image_to_data_url(frame),
            "mask": None if mask is None else mask_to_data_url(mask),
            "focus": focus,
            # A sixteenth of the robot's window; 8 px without a mask to size it by.
            "brush_px": 8 if mask is None else max(2, round(min(focus[2], focus[3]) / 16)),
            "token": f"{set_name}/{frame_path.name}",
        }
    )


def painted(payload: str | None, shape: tuple[int, int]) -> tuple[NDArray[np.bool_], Any]:
    """The painter's payload (JSON from ``payload()`` in painter.js) -> (mask, box or None)."""
    if not payload:
        raise InputError("load a frame and paint the robot first", where="mask canvas")
    try:
        data = json.loads(payload)
    except ValueError as exc:
        raise InputError("the painted mask could not be read", where="mask canvas") from exc
    return mask_from_data_url(data.get("mask"), shape), data.get("box")


def refine(project: Project, set_name: str | None, payload: str | None) -> tuple[str, str]:
    """GrabCut from what is painted (and the box, if drawn): the painter's mask update
    (JSON) and a status line."""
    frame = read_image(first_frame(project, set_name))
    mask, box = painted(payload, frame.shape[:2])
    out = grabcut_refine(frame, mask if mask.any() else None, box)
    source = " and ".join(
        name for name, used in (("the painted mask", mask.any()), ("the box", box)) if used
    )
    value = json.dumps({"mask": mask_to_data_url(out), "box": None})
    line = f"Refined from {source}: {int(out.sum())} px (Undo in the painter goes back)."
    _, shadow_px = without_cast_shadow(frame, out)
    if shadow_px:
        line += (
            f" {shadow_px} px at its edge look like a cast shadow: **Leave out cast shadow**"
            " removes them."
        )
    return value, line


def leave_out_shadow(
    project: Project, set_name: str | None, payload: str | None
) -> tuple[str, str]:
    """The painted mask without the cast shadow at its edge
    (:func:`~robcompose.workbench.mask_tools.without_cast_shadow`): the painter's mask update
    (JSON) and a status line."""
    frame = read_image(first_frame(project, set_name))
    mask, box = painted(payload, frame.shape[:2])
    out, left_out = without_cast_shadow(frame, mask)
    if not left_out:
        return json.dumps({"mask": mask_to_data_url(out), "box": box}), (
            "No cast shadow found at the mask's edge (darker floor of the floor's colour)."
        )
    return json.dumps({"mask": mask_to_data_url(out), "box": box}), (
        f"Left out {left_out} px of cast shadow; {int(out.sum())} px remain "
        "(Undo in the painter goes back)."
    )


def apply(project: Project, set_name: str | None, payload: str | None) -> Path:
    """Write the painted mask to ``masks/<set>/manual_mask.png`` (0/255, frame size)."""
    frame_path = first_frame(project, set_name)
    frame = read_image(frame_path)
    mask, _ = painted(payload, frame.shape[:2])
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
            False, label="Start from the saved auto mask", elem_id="manual-use-auto"
        )
        load_button = gr.Button("Load first frame", elem_id="manual-load")
    gr.Markdown(
        "Wheel: zoom at the cursor; right or middle drag (or Shift + drag): pan. "
        "**Refine edges** snaps a rough stroke, lasso or box to the robot's outline (GrabCut); "
        "**Leave out cast shadow** takes a shadow at its edge out of the mask."
    )
    gr.HTML(
        "",
        html_template=PAINTER_HTML,
        css_template=PAINTER_CSS,
        js_on_load=painter_js(),
        elem_id="manual-painter",
    )
    # Server -> painter: a JSON string handed to painter.js's load(); painter -> server: the
    # button events' js replaces this box's value with payload() before the call.
    wire = gr.Textbox(visible="hidden", elem_id="manual-wire")
    with gr.Row():
        robot_type = gr.Textbox(label="Type", elem_id="manual-type")
        identity = gr.Textbox(label="Identity", elem_id="manual-identity")
        heading = gr.Number(
            0, label="Heading in the frames (°, CCW, 0 = +x)", elem_id="manual-heading"
        )
        tags = gr.Textbox(label="Tags", placeholder="lighting=dim", elem_id="manual-tags")
    with gr.Row():
        refine_button = gr.Button("Refine edges (GrabCut)", elem_id="manual-refine")
        shadow_button = gr.Button("Leave out cast shadow", elem_id="manual-shadow")
        apply_button = gr.Button("Apply to all frames", variant="primary", elem_id="manual-apply")
        save_button = gr.Button("Save crops", elem_id="manual-save")
    frames_out = gr.Gallery(
        label="Mask on every frame",
        format="png",
        columns=4,
        fit_columns=False,
        height=320,
        object_fit="contain",
        elem_id="manual-gallery",
    )
    table = gr.Dataframe(
        headers=["frame", "status", "message"],
        value=[],
        interactive=False,
        label="Per-frame status (moved = the robot left the mask)",
        elem_id="manual-table",
    )
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="manual-status")
    to_painter = "(text) => { window.robcomposePainter?.load(text); }"
    # The payload replaces the wire's value (2nd input) just before the call.
    from_painter = (
        "(...args) => { args[1] = window.robcomposePainter?.payload() ?? ''; return args; }"
    )

    @reports(project.root, 2)
    def on_load(s: str, a: bool) -> tuple[str, str]:
        return painter_value(project, s, a), "Paint the robot, then Apply to all frames."

    @reports(project.root, 2)
    def on_refine(s: str, payload: str) -> tuple[str, str]:
        return refine(project, s, payload)

    @reports(project.root, 2)
    def on_shadow(s: str, payload: str) -> tuple[str, str]:
        return leave_out_shadow(project, s, payload)

    @reports(project.root, 3)
    def on_apply(s: str, payload: str, t: str, i: str, h: float, g: str) -> tuple[Any, Any, str]:
        out = apply(project, s, payload)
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

    load_button.click(on_load, [frame_set, use_auto], [wire, status], api_name="manual_load").then(
        None, [wire], None, js=to_painter
    )
    refine_button.click(
        on_refine, [frame_set, wire], [wire, status], js=from_painter, api_name="manual_refine"
    ).then(None, [wire], None, js=to_painter)
    shadow_button.click(
        on_shadow, [frame_set, wire], [wire, status], js=from_painter, api_name="manual_shadow"
    ).then(None, [wire], None, js=to_painter)
    apply_button.click(
        on_apply,
        [frame_set, wire, robot_type, identity, heading, tags],
        [frames_out, table, status],
        js=from_painter,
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
