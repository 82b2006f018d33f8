"""Align headings: browse the library, mark where each stored crop's front really points.

Library crops are stored aligned (front along +x). The slider holds the direction the
robot's front has *in the stored crop as shown* (degrees, CCW on screen, -180..180; 0 means
the crop is already right). Saving corrects the crop's source heading to
``source_heading_deg + slider`` with :func:`robcompose.crops.realign_crop`, the function
behind ``robcompose crop align``, which re-rotates the crop so the front is along +x.
"""

from __future__ import annotations

from typing import Any

import gradio as gr

from robcompose.crops import realign_crop, suggest_from_reference
from robcompose.errors import InputError
from robcompose.geometry import normalize_heading, vector_to_heading
from robcompose.workbench.display import crop_with_arrow, to_rgb
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import user_errors

DISPLAY_PX = 240  # crops are small (tens of pixels): show them enlarged to about this size


def display_scale(width: int, height: int) -> int:
    """Integer nearest-neighbour enlargement of a ``width`` x ``height`` crop for display."""
    return max(1, min(16, DISPLAY_PX // max(width, height, 1)))


ALL = "(all)"


def signed(heading_deg: float) -> float:
    """[0, 360) -> (-180, 180] for the slider."""
    h = float(normalize_heading(heading_deg))
    return h - 360.0 if h > 180.0 else h


def crop_ids(project: Project, robot_type: str | None, identity: str | None) -> list[str]:
    library = project.library()
    t = None if robot_type in (None, "", ALL) else robot_type
    i = None if identity in (None, "", ALL) else identity
    return [r.id for r in library.select(t, i)]


def filters(project: Project) -> tuple[list[str], list[str]]:
    """Choices of the type and identity filters."""
    records = project.library().records
    return (
        [ALL, *sorted({r.robot_type for r in records})],
        [ALL, *sorted({r.identity for r in records})],
    )


def render(project: Project, crop_id: str | None, heading_deg: float) -> Any:
    """The crop ``crop_id`` enlarged with the heading arrow, RGB; None without a crop."""
    if not crop_id:
        return None
    rgba = project.library().load_rgba(crop_id)
    scale = display_scale(rgba.shape[1], rgba.shape[0])
    return to_rgb(crop_with_arrow(rgba, heading_deg, scale))


def describe(project: Project, crop_id: str | None) -> str:
    if not crop_id:
        return "No crop selected (the library is empty or the filter matches none)."
    r = project.library().get(crop_id)
    tags = ", ".join(f"{k}={v}" for k, v in r.tags.items()) or "none"
    return (
        f"`{r.id}`: {r.robot_type}/{r.identity}, {r.width}x{r.height} px, {r.method}, "
        f"source heading {r.source_heading_deg:.1f}°, tags {tags}"
    )


def heading_from_click(crop_id: str | None, x: float, y: float, project: Project) -> float:
    """Heading (slider value) of the direction from the crop centre to a click at displayed
    pixel ``(x, y)`` (pixel-corner frame of the enlarged image, y down)."""
    if not crop_id:
        raise InputError("select a crop first", where="crop")
    record = project.library().get(crop_id)
    scale = display_scale(record.width, record.height)
    cx, cy = record.width * scale / 2.0, record.height * scale / 2.0
    # Gradio reports Math.round of the click's position in image pixels measured from the
    # image's left/top edge: that is already the pixel-corner frame (no half-pixel shift).
    dx, dy = x - cx, y - cy
    if dx == 0 and dy == 0:
        raise InputError("click away from the centre, on the robot's front", where="crop")
    return signed(float(vector_to_heading(dx, dy)))


def save(project: Project, crop_id: str | None, offset_deg: float) -> str:
    """Re-align ``crop_id`` whose front points along ``offset_deg`` in the stored crop."""
    if not crop_id:
        raise InputError("select a crop first", where="crop")
    library = project.library()
    old = library.get(crop_id).source_heading_deg
    new = float(normalize_heading(old + float(offset_deg)))
    record = realign_crop(library, crop_id, new)
    return (
        f"Saved `{record.id}`: source heading {old:.1f}° -> {record.source_heading_deg:.1f}°;"
        " the crop is re-rotated so its front is along +x."
    )


def suggest(project: Project, crop_id: str | None) -> tuple[float, str]:
    """The slider value and a line for the status: the front's direction in the stored crop
    by registration against the type's other aligned crops (``crop align
    --from-reference``); when refused, or for a type with no other crop yet, the first of
    the candidates (``flip 180°`` gives the other), never presented as the answer."""
    if not crop_id:
        raise InputError("select a crop first", where="crop")
    library = project.library()
    record = library.get(crop_id)
    s = suggest_from_reference(
        library, library.load_rgba(record), record.robot_type, record.identity, exclude=(crop_id,)
    )
    if s.heading_deg is not None:
        value = signed(s.heading_deg)
        return value, (
            f"Suggested {value:.1f}° by registration against {len(s.references)} aligned "
            f"crops (confidence {s.confidence:.2f}). Check the arrow, then save."
        )
    choices = " or ".join(f"{signed(c):.1f}°" for c in s.candidates)
    return signed(s.candidates[0]), f"No heading chosen: {s.reason}. Candidates {choices}."


def build(project: Project, demo: gr.Blocks) -> None:
    types, identities = filters(project)
    ids = crop_ids(project, None, None)
    with gr.Row():
        type_filter = gr.Dropdown(types, value=ALL, label="Robot type", elem_id="align-type")
        identity_filter = gr.Dropdown(
            identities, value=ALL, label="Identity", elem_id="align-identity"
        )
        refresh = gr.Button("Reload library", elem_id="align-reload", size="sm")
    with gr.Row():
        prev_button = gr.Button("◀ Previous  [", elem_id="align-prev", size="sm")
        # Custom values: the library may change under the page (CLI, other views); the
        # handlers check the id against the library on disk.
        crop = gr.Dropdown(
            ids,
            value=ids[0] if ids else None,
            label="Crop",
            allow_custom_value=True,
            elem_id="align-crop",
            scale=3,
        )
        next_button = gr.Button("Next  ] ▶", elem_id="align-next", size="sm")
    with gr.Row():
        with gr.Column(scale=1):
            image = gr.Image(
                value=render(project, ids[0], 0.0) if ids else None,
                label="Click the robot's front",
                type="numpy",
                format="png",
                interactive=False,
                elem_id="align-image",
                height=260,
            )
        with gr.Column(scale=1):
            info = gr.Markdown(describe(project, ids[0] if ids else None), elem_id="align-info")
            heading = gr.Slider(
                -180,
                180,
                value=0,
                step=0.5,
                label="Front direction in the stored crop (°, CCW; 0 = aligned)",
                elem_id="align-heading",
            )
            with gr.Row():
                steps = [
                    gr.Button(label, size="sm", min_width=40)
                    for label in ("−15°", "−1°", "+1°", "+15°")
                ]
                flip = gr.Button("flip 180°", size="sm", elem_id="align-flip")
            with gr.Row():
                suggest_button = gr.Button("Suggest", elem_id="align-suggest")
                save_button = gr.Button("Save alignment", variant="primary", elem_id="align-save")
            status = gr.Markdown(elem_classes=["wb-status"], elem_id="align-status")

    def on_filter(t: str, i: str) -> tuple[Any, Any, Any, Any]:
        choices = crop_ids(project, t, i)
        first = choices[0] if choices else None
        return (
            gr.update(choices=choices, value=first),
            render(project, first, 0.0),
            0.0,
            describe(project, first),
        )

    def on_reload(t: str, i: str) -> tuple[Any, ...]:
        types, identities = filters(project)
        t = t if t in types else ALL
        i = i if i in identities else ALL
        return (
            gr.update(choices=types, value=t),
            gr.update(choices=identities, value=i),
            *on_filter(t, i),
        )

    def on_pick(crop_id: str | None) -> tuple[Any, float, str]:
        return render(project, crop_id, 0.0), 0.0, describe(project, crop_id)

    def step(offset: int):  # type: ignore[no-untyped-def]
        def move(t: str, i: str, crop_id: str | None) -> Any:
            choices = crop_ids(project, t, i)
            if not choices:
                return gr.update(choices=[], value=None)
            k = choices.index(crop_id) if crop_id in choices else -offset
            return gr.update(choices=choices, value=choices[(k + offset) % len(choices)])

        return move

    def nudge(delta: float):  # type: ignore[no-untyped-def]
        def apply(h: float) -> float:
            return signed(h + delta)

        return apply

    @user_errors
    def on_click(crop_id: str | None, evt: gr.SelectData) -> float:
        x, y = evt.index
        return heading_from_click(crop_id, float(x), float(y), project)

    @user_errors
    def on_suggest(crop_id: str | None) -> tuple[float, str]:
        return suggest(project, crop_id)

    @user_errors
    def on_save(crop_id: str | None, h: float) -> tuple[str, Any, float]:
        message = save(project, crop_id, h)
        return message, render(project, crop_id, 0.0), 0.0

    type_filter.change(on_filter, [type_filter, identity_filter], [crop, image, heading, info])
    identity_filter.change(on_filter, [type_filter, identity_filter], [crop, image, heading, info])
    refresh.click(
        on_reload,
        [type_filter, identity_filter],
        [type_filter, identity_filter, crop, image, heading, info],
        api_name="align_reload",
    )
    demo.load(
        on_reload,
        [type_filter, identity_filter],
        [type_filter, identity_filter, crop, image, heading, info],
    )
    crop.change(on_pick, [crop], [image, heading, info])
    prev_button.click(step(-1), [type_filter, identity_filter, crop], [crop])
    next_button.click(step(+1), [type_filter, identity_filter, crop], [crop])
    for button, delta in zip(steps, (-15.0, -1.0, 1.0, 15.0), strict=True):
        button.click(nudge(delta), [heading], [heading])
    flip.click(nudge(180.0), [heading], [heading])
    heading.change(
        lambda c, h: render(project, c, h), [crop, heading], [image], api_name="align_preview"
    )
    image.select(on_click, [crop], [heading])
    suggest_button.click(on_suggest, [crop], [heading, status], api_name="align_suggest")
    save_button.click(on_save, [crop, heading], [status, image, heading], api_name="align_save")
