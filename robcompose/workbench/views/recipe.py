"""Recipe and preview: edit a recipe's YAML, validate it per field, preview, generate.

The YAML lives in ``recipes/<name>.yaml`` of the project (written on every save, so a
refresh keeps it); validation is :func:`robcompose.recipe.load_recipe`, the preview is the
renderer behind ``robcompose preview`` and the run is :func:`robcompose.pipeline.generate`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gradio as gr
from pydantic import ValidationError

from robcompose.errors import RobcomposeError
from robcompose.images import read_image, write_bytes_atomic, write_image
from robcompose.pipeline import generate
from robcompose.preview import contact_sheet
from robcompose.recipe import load_recipe
from robcompose.workbench.display import to_rgb
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import need, user_errors


def template(project: Project) -> str:
    """A starting recipe on the project's own assets: every robot type of its library, its
    empty-scene set as backgrounds (recipes/ sits beside library/ and uploads/)."""
    types = sorted({r.robot_type for r in project.library().records}) or ["robot"]
    sets = project.frame_sets()
    empty = next((s for s in sets if "empty" in s), sets[0] if sets else "empty")
    lines = [
        "seed: 0",
        "count: 20",
        "image_size: [640, 480]",
        "library: ../library",
        "backgrounds:",
        f"  - {{name: project, path: ../uploads/{empty}, weight: 1}}",
        "robots_per_image: [1, 3]",
        "robot_types:",
        *[f"  {t}: {{size_px: [40, 60]}}" for t in types],
        "splits: {train: 0.9, val: 0.1}",
        "exports: [coco]",
    ]
    return "\n".join(lines) + "\n"


def read_text(project: Project, name: str | None) -> str:
    """The recipe's YAML, or the template for a recipe not written yet."""
    if not name:
        return template(project)
    path = project.recipe_path(name)
    return path.read_text(encoding="utf-8") if path.is_file() else template(project)


def field_errors(exc: RobcomposeError) -> list[list[str]]:
    """``[[field, message], ...]``: the error robcompose reports first, then pydantic's
    other errors of the same validation (so several wrong fields show at once)."""
    rows = [[exc.where or "", exc.message]]
    cause = exc.__cause__
    if isinstance(cause, ValidationError):
        for err in cause.errors()[1:]:
            loc = ".".join(str(p) for p in err["loc"])
            rows.append([loc, str(err["msg"]).removeprefix("Value error, ")])
    return rows


def save_and_validate(project: Project, name: str, text: str) -> tuple[str, list[list[str]]]:
    """Write ``recipes/<name>.yaml`` (atomically), then validate it with its assets.

    Returns a status line and the error rows (empty when valid). The file is written even
    when invalid: it is the user's draft.
    """
    path = project.recipe_path(need(name, "recipe name"))
    write_bytes_atomic(path, text.encode("utf-8"))
    try:
        recipe = load_recipe(path)
    except RobcomposeError as exc:
        return f"`{project.relative(path)}` saved; it has errors:", field_errors(exc)
    return (
        f"`{project.relative(path)}` saved and valid: {recipe.count} images of "
        f"{recipe.image_size[0]}x{recipe.image_size[1]}, types {', '.join(recipe.robot_types)}.",
        [],
    )


def preview(project: Project, name: str, count: int) -> tuple[Path, Any]:
    """Render the contact sheet of ``count`` composites to ``previews/<name>.png``."""
    recipe = load_recipe(project.recipe_path(need(name, "recipe name")))
    sheet = contact_sheet(recipe, int(count), columns=min(int(count), 4), tile_width=320)
    out = project.previews / f"{name}.png"
    write_image(out, sheet)
    return out, to_rgb(read_image(out))


def run_generate(project: Project, name: str, overwrite: bool) -> str:
    """Generate the recipe's dataset into ``datasets/<name>/``; a status line.

    ``generate`` reports progress through tqdm, which the web page's progress bar follows.
    """
    recipe = load_recipe(project.recipe_path(need(name, "recipe name")))
    result = generate(recipe, project.datasets / name, overwrite=overwrite, progress=True)
    return f"Dataset of {recipe.count} images written to `{project.relative(result.out_dir)}`."


def build(project: Project, demo: gr.Blocks) -> None:
    names = project.recipe_names()
    with gr.Row():
        name = gr.Dropdown(
            names,
            value=names[0] if names else "recipe",
            label="Recipe (recipes/<name>.yaml)",
            allow_custom_value=True,
            elem_id="recipe-name",
        )
    editor = gr.Code(
        read_text(project, names[0] if names else None),
        language="yaml",
        label="Recipe YAML",
        lines=18,
        elem_id="recipe-yaml",
    )
    with gr.Row():
        template_button = gr.Button("Template from project", elem_id="recipe-template")
        save_button = gr.Button("Save and validate", variant="primary", elem_id="recipe-save")
        count = gr.Slider(1, 16, value=4, step=1, label="Preview images", elem_id="recipe-count")
        preview_button = gr.Button("Preview", elem_id="recipe-preview")
        overwrite = gr.Checkbox(
            False, label="Replace an existing dataset", elem_id="recipe-overwrite"
        )
        generate_button = gr.Button("Generate dataset", elem_id="recipe-generate")
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="recipe-status")
    errors = gr.Dataframe(
        headers=["field", "message"],
        value=[],
        label="Validation errors",
        interactive=False,
        elem_id="recipe-errors",
    )
    sheet = gr.Image(
        label="Preview (boxes, type, identity, heading arrows)",
        type="numpy",
        format="png",
        interactive=False,
        elem_id="recipe-sheet",
    )

    @user_errors
    def on_save(n: str, text: str) -> tuple[str, list[list[str]], Any]:
        message, rows = save_and_validate(project, n, text)
        return message, rows, gr.update(choices=project.recipe_names(), value=n)

    @user_errors
    def on_preview(n: str, k: int) -> tuple[str, Any]:
        out, image = preview(project, n, k)
        return f"Preview written to `{project.relative(out)}`.", image

    @user_errors
    def on_generate(
        n: str,
        overwrite: bool,
        progress: gr.Progress = gr.Progress(track_tqdm=True),  # noqa: B008
    ) -> str:
        return run_generate(project, n, overwrite)

    def on_load(n: str) -> tuple[Any, str]:
        names = project.recipe_names()
        return gr.update(choices=names), read_text(project, n)

    demo.load(on_load, [name], [name, editor])
    name.change(lambda n: read_text(project, n), [name], [editor])
    template_button.click(lambda: template(project), None, [editor])
    save_button.click(on_save, [name, editor], [status, errors, name], api_name="recipe_save")
    preview_button.click(on_preview, [name, count], [status, sheet], api_name="recipe_preview")
    generate_button.click(on_generate, [name, overwrite], [status], api_name="recipe_generate")
