"""Library: browse the project's crops, filter them, select several, delete (a tombstone),
restore, retag, mark reviewed, undo; and see which frames of a set are already cut.

Every change goes through the library's edit log (:mod:`robcompose.crops.edits`): nothing
is removed from disk, and **Undo last change** reverts the newest step whichever view made
it. The gallery shows each crop aligned (front to the right) with its heading arrow; a click
on a tile selects or unselects it (a blue frame), as does the list of selected crops below.
"""

from __future__ import annotations

from typing import Any

import gradio as gr

from robcompose.crops import parse_tags
from robcompose.errors import InputError
from robcompose.workbench.display import crop_tile, to_rgb
from robcompose.workbench.library_tools import ALL, CropFilter, filter_choices, frames_cut
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import LibraryHub, reports, split_tags
from robcompose.workbench.views.frames import FramesPanel

MAX_SHOWN = 200  # tiles per page: a larger library is narrowed with the filters
SELECTED_BGR = (255, 120, 0)


def shown_records(project: Project, values: tuple[Any, ...]) -> list[Any]:
    t, i, g, m, r, d = values
    return CropFilter(t or ALL, i or ALL, g or ALL, m or ALL, r or ALL, bool(d)).select(
        project.library()
    )


def gallery(
    project: Project, values: tuple[Any, ...], selected: list[str] | None
) -> tuple[list[tuple[Any, str]], Any, str]:
    """The gallery items, the selection list's update and a count line for the filters
    ``values`` (type, identity, tag, method, reviewed, deleted) and the ``selected`` ids."""
    library = project.library()
    records = shown_records(project, values)[:MAX_SHOWN]
    ids = [r.id for r in records]
    keep = [s for s in (selected or []) if s in ids]
    marked = library.reviewed_ids()
    items = []
    for record in records:
        tile = crop_tile(
            library.load_rgba(record), 0.0, border_bgr=SELECTED_BGR if record.id in keep else None
        )
        items.append((to_rgb(tile), f"{record.id}{' ✓' if record.id in marked else ''}"))
    total = len(shown_records(project, values))
    what = "deleted crops" if values[5] else "crops"
    count = f"{total} {what} match" + (f" (first {MAX_SHOWN} shown)" if total > MAX_SHOWN else "")
    return items, gr.update(choices=ids, value=keep), count + f"; {len(keep)} selected."


def need_selection(selected: list[str] | None) -> list[str]:
    if not selected:
        raise InputError("select crops first (click their tiles)", where="selection")
    return list(selected)


def build(
    project: Project, panel: FramesPanel, hub: LibraryHub
) -> tuple[Any, list[Any], list[Any]]:
    """The view; returns its refresh ``(fn, inputs, outputs)`` for the tab's select event."""
    choices = filter_choices(project.library())
    with gr.Row():
        filters = [
            # Custom values: the library changes under the page; handlers read it anew.
            gr.Dropdown(
                choices[key],
                value=ALL,
                label=label,
                allow_custom_value=True,
                elem_id=f"library-{key}",
            )
            for key, label in (
                ("robot_type", "Type"),
                ("identity", "Identity"),
                ("tag", "Tag"),
                ("method", "Method"),
                ("reviewed", "Reviewed"),
            )
        ]
        deleted = gr.Checkbox(False, label="Show deleted crops", elem_id="library-deleted")
    count = gr.Markdown(elem_id="library-count")
    tiles = gr.Gallery(
        label="Crops (aligned: front to the right; ✓ reviewed). Click to select.",
        format="png",
        columns=8,
        fit_columns=False,
        height=430,
        object_fit="contain",
        allow_preview=False,
        elem_id="library-gallery",
        elem_classes=["wb-tiles"],
    )
    selected = gr.Dropdown(
        [],
        value=[],
        multiselect=True,
        allow_custom_value=True,
        label="Selected crops (click tiles, or pick here)",
        elem_id="library-selected",
    )
    with gr.Row():
        all_button = gr.Button("Select all shown", size="sm", elem_id="library-all")
        none_button = gr.Button("Select none", size="sm", elem_id="library-none")
        delete_button = gr.Button("Delete selected", variant="stop", elem_id="library-delete")
        restore_button = gr.Button("Restore selected", elem_id="library-restore")
        reviewed_button = gr.Button("Mark reviewed", elem_id="library-reviewed")
        unreviewed_button = gr.Button("Mark not reviewed", elem_id="library-unreviewed")
        undo_button = gr.Button("Undo last change", elem_id="library-undo")
    with gr.Row():
        add_tags = gr.Textbox(
            label="Tags to set", placeholder="lighting=dim, floor=grey", elem_id="library-add"
        )
        drop_tags = gr.Textbox(
            label="Tag keys to remove", placeholder="lighting", elem_id="library-drop"
        )
        retag_button = gr.Button("Retag selected", elem_id="library-retag")
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="library-status")
    with gr.Accordion("Which frames of a set are cut", open=False):
        cut_set = panel.register(
            gr.Dropdown(project.frame_sets(), label="Frame set", elem_id="library-set")
        )
        cut_table = gr.Dataframe(
            headers=["frame", "crops", "crop ids"],
            value=[],
            interactive=False,
            elem_id="library-cut",
        )

    view: list[Any] = [*filters, deleted]
    shown = [tiles, selected, count]

    def on_filter(*args: Any) -> tuple[Any, ...]:
        *values, sel = args
        return (*gallery(project, tuple(values), sel), "")

    def on_refresh(*args: Any) -> tuple[Any, ...]:
        *values, sel, set_name = args
        fresh = filter_choices(project.library())
        updates = [
            gr.update(choices=fresh[k], value=v if v in fresh[k] else ALL)
            for k, v in zip(fresh, values[:5], strict=True)
        ]
        kept = [v if v in fresh[k] else ALL for k, v in zip(fresh, values[:5], strict=True)]
        rows = frames_cut(project, set_name) if set_name else []
        return (*updates, *gallery(project, (*kept, values[5]), sel), rows)

    # Gradio passes the select event only to a named parameter annotated gr.SelectData
    # (not a keyword-only one after *args): the six view values are spelled out.
    def on_tile(
        t: str, i: str, g: str, m: str, r: str, d: bool, sel: list[str], evt: gr.SelectData
    ) -> tuple[Any, ...]:
        values = [t, i, g, m, r, d]
        ids = [r.id for r in shown_records(project, tuple(values))[:MAX_SHOWN]]
        index = evt.index if isinstance(evt.index, int) else evt.index[0]
        sel = list(sel or [])
        if 0 <= index < len(ids):
            crop_id = ids[index]
            sel = [s for s in sel if s != crop_id] if crop_id in sel else [*sel, crop_id]
        return (*gallery(project, tuple(values), sel), "")

    def act(fn: Any) -> Any:
        @reports(project.root, 4, status=3)
        def run(*args: Any) -> tuple[Any, ...]:
            *values, sel, extra_add, extra_drop = args
            message, keep = fn(sel, extra_add, extra_drop)
            return (*gallery(project, tuple(values), keep), message)

        return run

    def delete(sel: Any, *_: Any) -> tuple[str, list[str]]:
        n = project.library().delete(need_selection(sel))
        return f"Deleted {n} crops (kept on disk as a tombstone; Undo brings them back).", []

    def restore(sel: Any, *_: Any) -> tuple[str, list[str]]:
        n = project.library().restore(need_selection(sel))
        return f"Restored {n} crops.", []

    def review(flag: bool) -> Any:
        def mark(sel: Any, *_: Any) -> tuple[str, list[str]]:
            n = project.library().mark_reviewed(need_selection(sel), flag)
            return f"Marked {n} crops {'reviewed' if flag else 'not reviewed'}.", list(sel)

        return mark

    def retag(sel: Any, add: str, drop: str) -> tuple[str, list[str]]:
        ids = need_selection(sel)
        tags = parse_tags(split_tags(add), option="tags to set")
        keys = [k.strip() for k in (drop or "").split(",") if k.strip()]
        if not tags and not keys:
            raise InputError("type tags to set or tag keys to remove", where="retag")
        project.library().retag(ids, add=tags, remove=keys)
        return f"Retagged {len(ids)} crops.", ids

    def undo(sel: Any, *_: Any) -> tuple[str, list[str]]:
        undone = project.library().undo()
        return (f"Undone: {undone}." if undone else "Nothing to undo."), list(sel or [])

    for control in view:
        control.change(on_filter, [*view, selected], [*shown, status])
    tiles.select(on_tile, [*view, selected], [*shown, status])
    selected.input(on_filter, [*view, selected], [*shown, status])
    all_button.click(
        lambda *v: on_filter(*v[:-1], [r.id for r in shown_records(project, v[:-1])][:MAX_SHOWN]),
        [*view, selected],
        [*shown, status],
    )
    none_button.click(lambda *v: on_filter(*v[:-1], []), [*view, selected], [*shown, status])
    action_inputs = [*view, selected, add_tags, drop_tags]
    for button, fn, name in (
        (delete_button, delete, "library_delete"),
        (restore_button, restore, "library_restore"),
        (reviewed_button, review(True), "library_reviewed"),
        (unreviewed_button, review(False), "library_unreviewed"),
        (retag_button, retag, "library_retag"),
        (undo_button, undo, "library_undo"),
    ):
        hub.saved(button.click(act(fn), action_inputs, [*shown, status], api_name=name))
    cut_set.change(lambda s: frames_cut(project, s) if s else [], [cut_set], [cut_table])
    refresh_inputs = [*view, selected, cut_set]
    refresh_outputs = [*filters, *shown, cut_table]
    hub.refresh(on_refresh, refresh_inputs, refresh_outputs)
    return on_refresh, refresh_inputs, refresh_outputs
