"""Align headings: browse the library, mark where each stored crop's front really points.

Library crops are stored aligned (front along +x). The slider holds the direction the
robot's front has *in the stored crop as shown* (degrees, CCW on screen, -180..180; 0 means
the crop is already right). Saving corrects the crop's source heading to
``source_heading_deg + slider`` with :func:`robcompose.crops.realign_crop`, the function
behind ``robcompose crop align``, which re-rotates the crop so the front is along +x.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gradio as gr

from robcompose.crops import realign_crop, suggest_from_reference
from robcompose.errors import InputError, RobcomposeError
from robcompose.geometry import normalize_heading, vector_to_heading
from robcompose.workbench.display import crop_with_arrow, to_rgb
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import LibraryHub, problem, reports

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
    try:
        rgba = project.library().load_rgba(crop_id)
    except RobcomposeError:
        return None
    scale = display_scale(rgba.shape[1], rgba.shape[0])
    return to_rgb(crop_with_arrow(rgba, heading_deg, scale))


def describe(project: Project, crop_id: str | None) -> str:
    if not crop_id:
        return "No crop selected (the library is empty or the filter matches none)."
    library = project.library()
    try:
        r = library.get(crop_id)
    except RobcomposeError as exc:
        return problem(exc, project.root)
    tags = ", ".join(f"{k}={v}" for k, v in r.tags.items()) or "none"
    mark = "reviewed" if r.id in library.reviewed_ids() else "not reviewed"
    return (
        f"`{r.id}`: {r.robot_type}/{r.identity}, {r.width}x{r.height} px, {r.method}, "
        f"source heading {r.source_heading_deg:.1f}°, tags {tags}, **{mark}**"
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


SCOPES = ("this crop", "its sequence", "its identity")


def targets(project: Project, crop_id: str, scope: str) -> list[str]:
    """The crops an alignment applies to: the crop, every crop of the same type and
    identity cut from the same folder of frames (its sequence), or every crop of that
    type and identity."""
    library = project.library()
    record = library.get(crop_id)
    if scope == "this crop":
        return [crop_id]
    same = library.select(record.robot_type, record.identity)
    if scope == "its identity":
        return [r.id for r in same]
    folder = Path(record.source_frame).resolve().parent
    return [r.id for r in same if Path(r.source_frame).resolve().parent == folder]


def save(
    project: Project,
    crop_id: str | None,
    offset_deg: float,
    scope: str = "this crop",
    reviewed: bool = True,
) -> str:
    """Re-align ``crop_id`` (and with ``scope`` its sequence or identity), whose front
    points along ``offset_deg`` in the stored crops: each crop's source heading becomes
    ``its own + offset``. One undo step, the reviewed mark included."""
    if not crop_id:
        raise InputError("select a crop first", where="crop")
    library = project.library()
    ids = targets(project, crop_id, scope)
    old = library.get(crop_id).source_heading_deg
    with library.change_group("align"):
        if float(offset_deg) % 360.0 != 0.0:
            for i in ids:
                new = float(normalize_heading(library.get(i).source_heading_deg + offset_deg))
                realign_crop(library, i, new)
        if reviewed:
            library.mark_reviewed(ids)
    record = library.get(crop_id)
    others = f" and {len(ids) - 1} more crops of {scope}" if len(ids) > 1 else ""
    mark = "; marked reviewed" if reviewed else ""
    if float(offset_deg) % 360.0 == 0.0:
        return f"`{record.id}`{others} unchanged (already aligned){mark}."
    return (
        f"Saved `{record.id}`{others}: source heading {old:.1f}° -> "
        f"{record.source_heading_deg:.1f}° (each crop turned by {signed(offset_deg):+.1f}°)"
        f"{mark}. Undo reverts it."
    )


def suggest(project: Project, crop_id: str | None) -> tuple[float, str]:
    """The slider value and a line for the status: the front's direction in the stored crop
    by registration against the type's other aligned crops (``crop align
    --from-reference``), only the reviewed ones when the type has any (an unchecked crop may
    itself be turned); when refused, or for a type with no other crop yet, the first of the
    candidates (``flip 180°`` gives the other), never presented as the answer."""
    if not crop_id:
        raise InputError("select a crop first", where="crop")
    library = project.library()
    record = library.get(crop_id)
    reviewed = library.reviewed_ids()
    others = [r.id for r in library.select(record.robot_type) if r.id != crop_id]
    checked = bool(reviewed & set(others))
    unchecked = [i for i in others if i not in reviewed] if checked else []
    s = suggest_from_reference(
        library,
        library.load_rgba(record),
        record.robot_type,
        record.identity,
        exclude=(crop_id, *unchecked),
    )
    basis = "reviewed" if checked else "aligned"
    if s.heading_deg is not None:
        value = signed(s.heading_deg)
        return value, (
            f"Suggested {value:.1f}° by registration against {len(s.references)} {basis} "
            f"crops (confidence {s.confidence:.2f}). Not saved: check the arrow, then Save."
        )
    choices = " or ".join(f"{signed(c):.1f}°" for c in s.candidates)
    return signed(s.candidates[0]), f"No heading chosen: {s.reason}. Candidates {choices}."


def build(project: Project, demo: gr.Blocks, hub: LibraryHub) -> tuple[Any, list[Any], list[Any]]:
    """The view; returns its refresh ``(fn, inputs, outputs)`` (re-read the library, keep
    the crop shown) for the tab's select event."""
    types, identities = filters(project)
    ids = crop_ids(project, None, None)
    with gr.Row():
        type_filter = gr.Dropdown(types, value=ALL, label="Robot type", elem_id="align-type")
        identity_filter = gr.Dropdown(
            identities, value=ALL, label="Identity", elem_id="align-identity"
        )
        unreviewed = gr.Checkbox(
            False, label="Only crops not reviewed", elem_id="align-unreviewed", scale=0
        )
        refresh = gr.Button("Reload library", elem_id="align-reload", size="sm", scale=0)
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
                suggest_button = gr.Button("Suggest", size="sm", elem_id="align-suggest")
            with gr.Row():
                scope = gr.Radio(
                    list(SCOPES),
                    value=SCOPES[0],
                    label="Apply the turn to",
                    elem_id="align-scope",
                )
                mark = gr.Checkbox(True, label="Mark reviewed", elem_id="align-mark")
            with gr.Row():
                save_button = gr.Button("Save alignment", variant="primary", elem_id="align-save")
                reviewed_button = gr.Button(
                    "Mark reviewed, no change", size="sm", elem_id="align-reviewed"
                )
                undo_button = gr.Button("Undo last change", size="sm", elem_id="align-undo")
            status = gr.Markdown(elem_classes=["wb-status"], elem_id="align-status")

    def choices(t: str, i: str, u: bool) -> list[str]:
        ids = crop_ids(project, t, i)
        if u:
            marked = project.library().reviewed_ids()
            ids = [c for c in ids if c not in marked]
        return ids

    def on_filter(t: str, i: str, u: bool) -> tuple[Any, Any, Any, Any, str]:
        options = choices(t, i, u)
        first = options[0] if options else None
        return (
            gr.update(choices=options, value=first),
            render(project, first, 0.0),
            0.0,
            describe(project, first),
            "",
        )

    def on_reload(t: str, i: str, u: bool, current: str | None) -> tuple[Any, ...]:
        types, identities = filters(project)
        t = t if t in types else ALL
        i = i if i in identities else ALL
        options = choices(t, i, u)
        keep = current if current in options else (options[0] if options else None)
        return (
            gr.update(choices=types, value=t),
            gr.update(choices=identities, value=i),
            gr.update(choices=options, value=keep),
            render(project, keep, 0.0),
            0.0,
            describe(project, keep),
        )

    def on_pick(crop_id: str | None) -> tuple[Any, float, str, str]:
        return render(project, crop_id, 0.0), 0.0, describe(project, crop_id), ""

    def step(offset: int):  # type: ignore[no-untyped-def]
        def move(t: str, i: str, u: bool, crop_id: str | None) -> Any:
            options = choices(t, i, u)
            if not options:
                return gr.update(choices=[], value=None)
            k = options.index(crop_id) if crop_id in options else -offset
            return gr.update(choices=options, value=options[(k + offset) % len(options)])

        return move

    def nudge(delta: float):  # type: ignore[no-untyped-def]
        def apply(h: float) -> float:
            return signed(h + delta)

        return apply

    @reports(project.root, 2)
    def on_click(crop_id: str | None, evt: gr.SelectData) -> tuple[float, str]:
        x, y = evt.index
        h = heading_from_click(crop_id, float(x), float(y), project)
        return h, f"Front at {h:.1f}° (not saved: press Save alignment)."

    @reports(project.root, 2)
    def on_suggest(crop_id: str | None) -> tuple[float, str]:
        return suggest(project, crop_id)

    @reports(project.root, 4, status=0)
    def on_save(crop_id: str | None, h: float, sc: str, m: bool) -> tuple[str, Any, float, str]:
        message = save(project, crop_id, h, sc, m)
        return message, render(project, crop_id, 0.0), 0.0, describe(project, crop_id)

    @reports(project.root, 2, status=0)
    def on_mark(crop_id: str | None, sc: str) -> tuple[str, str]:
        if not crop_id:
            raise InputError("select a crop first", where="crop")
        n = project.library().mark_reviewed(targets(project, crop_id, sc))
        return f"Marked {n} crops reviewed ({sc}).", describe(project, crop_id)

    @reports(project.root, 4, status=0)
    def on_undo(crop_id: str | None) -> tuple[str, Any, float, str]:
        undone = project.library().undo()
        message = f"Undone: {undone}." if undone else "Nothing to undo."
        return message, render(project, crop_id, 0.0), 0.0, describe(project, crop_id)

    filter_inputs: list[Any] = [type_filter, identity_filter, unreviewed]
    for control in filter_inputs:
        control.change(on_filter, filter_inputs, [crop, image, heading, info, status])
    reload_outputs = [type_filter, identity_filter, crop, image, heading, info]
    refresh.click(on_reload, [*filter_inputs, crop], reload_outputs, api_name="align_reload")
    demo.load(on_reload, [*filter_inputs, crop], reload_outputs)
    hub.refresh(on_reload, [*filter_inputs, crop], reload_outputs)
    crop.change(on_pick, [crop], [image, heading, info, status])
    prev_button.click(step(-1), [*filter_inputs, crop], [crop])
    next_button.click(step(+1), [*filter_inputs, crop], [crop])
    for button, delta in zip(steps, (-15.0, -1.0, 1.0, 15.0), strict=True):
        button.click(nudge(delta), [heading], [heading])
    flip.click(nudge(180.0), [heading], [heading])
    heading.change(
        lambda c, h: render(project, c, h), [crop, heading], [image], api_name="align_preview"
    )
    image.select(on_click, [crop], [heading, status])
    suggest_button.click(on_suggest, [crop], [heading, status], api_name="align_suggest")
    hub.saved(
        save_button.click(
            on_save,
            [crop, heading, scope, mark],
            [status, image, heading, info],
            api_name="align_save",
        )
    )
    hub.saved(
        reviewed_button.click(on_mark, [crop, scope], [status, info], api_name="align_reviewed")
    )
    hub.saved(
        undo_button.click(on_undo, [crop], [status, image, heading, info], api_name="align_undo")
    )
    return on_reload, [*filter_inputs, crop], reload_outputs
