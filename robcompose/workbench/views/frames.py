"""The frames panel: upload images into a named set of the project folder, list the sets.

Every view that picks frames registers its dropdowns here, so an import refreshes them all.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gradio as gr

from robcompose.errors import RobcomposeError
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import need, problem, reports


@dataclass
class FramesPanel:
    """The upload components and the set dropdowns of all views (which register here)."""

    project: Project
    set_name: gr.Textbox
    files: gr.File
    button: gr.Button
    status: gr.Markdown
    listing: gr.Markdown
    dropdowns: list[gr.Dropdown] = field(default_factory=list)
    followers: list[tuple[Any, list[Any], list[Any]]] = field(default_factory=list)

    def register(self, dropdown: gr.Dropdown) -> gr.Dropdown:
        self.dropdowns.append(dropdown)
        return dropdown

    def after_import(self, fn: Any, inputs: list[Any], outputs: list[Any]) -> None:
        """Run ``fn(inputs) -> outputs`` after every import (e.g. a view's frame list of
        the set it shows, which gains frames without its set choice changing)."""
        self.followers.append((fn, inputs, outputs))

    def wire(self, demo: gr.Blocks) -> None:
        """Connect the import button and the page-load refresh (the folder may have changed
        since the page was built); call once every view has registered its dropdowns."""
        project = self.project

        def on_load() -> tuple[Any, ...]:
            choices = project.frame_sets()
            return (summary(project), *[gr.update(choices=choices) for _ in self.dropdowns])

        demo.load(on_load, None, [self.listing, *self.dropdowns])

        @reports(project.root, 3 + len(self.dropdowns), status=0)
        def on_import(name: str, paths: list[str] | None) -> tuple[Any, ...]:
            try:
                message = import_frames(project, name, paths)
            except RobcomposeError as exc:
                # Nothing was copied. The refused file leaves the list (a new drop would be
                # added to it, refused again); the others stay for the next Add.
                kept = [p for p in paths or [] if Path(p).name != exc.where]
                if len(kept) == len(paths or []):
                    raise
                skip = [gr.skip()] * (1 + len(self.dropdowns))
                note = " Nothing imported; the file left the list: press Add again for the others."
                return (problem(exc, project.root) + note, skip[0], kept or None, *skip[1:])
            choices = project.frame_sets()
            updates = [gr.update(choices=choices) for _ in self.dropdowns]
            return (message, summary(project), None, *updates)

        event = self.button.click(
            on_import,
            inputs=[self.set_name, self.files],
            outputs=[self.status, self.listing, self.files, *self.dropdowns],
            api_name="import_frames",
        )
        for fn, inputs, outputs in self.followers:
            event.then(fn, inputs, outputs)


def summary(project: Project) -> str:
    """Markdown list of the frame sets and their frame counts."""
    sets = project.frame_sets()
    if not sets:
        return "No frames yet: upload the empty-scene frames and each sequence as a set."
    return "\n".join(f"- `{s}`: {len(project.frames(s))} frames" for s in sets)


def import_frames(project: Project, set_name: str, files: list[str] | None) -> str:
    """Copy the uploaded ``files`` into ``uploads/<set_name>/``; returns a status line."""
    name = need(set_name, "set name")
    added = project.import_frames(name, files or [])
    return f"Added {len(added)} frames to `{name}`."


def build(project: Project) -> FramesPanel:
    with gr.Accordion("Frames: upload into the project folder", open=True):
        with gr.Row():
            set_name = gr.Textbox(
                label="Set name",
                placeholder="e.g. empty-lab or sphero-red-1",
                elem_id="frames-set-name",
                scale=1,
            )
            files = gr.File(
                label="Images (PNG, JPEG, ...)",
                file_count="multiple",
                file_types=["image"],
                type="filepath",
                elem_id="frames-files",
                scale=2,
            )
        button = gr.Button("Add to project", variant="primary", elem_id="frames-add")
        status = gr.Markdown(elem_classes=["wb-status"], elem_id="frames-status")
        listing = gr.Markdown(summary(project), elem_id="frames-list")
    return FramesPanel(project, set_name, files, button, status, listing)
