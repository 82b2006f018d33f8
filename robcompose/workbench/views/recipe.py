"""Recipe and preview: edit a recipe's YAML, validate it per field, preview, generate.

The YAML lives in ``recipes/<name>.yaml`` of the project (written on Save, so a refresh
keeps it). Validate, Preview and Generate all use the editor's text as it is now, saved or
not; its relative paths resolve from ``recipes/`` as the saved file's would. Validation is
:func:`robcompose.recipe.parse_recipe` plus
:func:`robcompose.preflight.check_library_and_backgrounds` run per robot type and per
background, so every wrong field is listed at once, then the rest of
:func:`robcompose.preflight.check_recipe`; the
preview is the renderer behind ``robcompose preview`` and the run is
:func:`robcompose.pipeline.generate`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gradio as gr
import yaml
from pydantic import ValidationError

from robcompose.errors import RecipeError, RobcomposeError
from robcompose.images import read_image, write_bytes_atomic, write_image
from robcompose.pipeline import generate
from robcompose.preflight import check_library_and_backgrounds, check_recipe
from robcompose.preview import contact_sheet
from robcompose.recipe import Recipe, parse_recipe, resolve_paths
from robcompose.workbench.display import to_rgb
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import clean, need, reports, ui_words

# Command-line words in library messages -> the control of this view that does the same.
UI_WORDS = (
    ("use --overwrite", "tick 'Replace an existing dataset'"),
    ("with --overwrite", "with 'Replace an existing dataset' ticked"),
    ("--resume", "the command line's --resume"),
)
TEMPLATE_WIDTH = 640


def empty_sets(project: Project) -> list[str]:
    """The empty-scene sets: those named like one (``empty``, ``background``, ``bg``), else
    every set no library crop was cut from."""
    sets = project.frame_sets()
    named = [s for s in sets if re.search(r"empty|background|(^|[-_.])bg([-_.]|$)", s)]
    if named:
        return named
    used = {Path(r.source_frame).resolve().parent for r in project.library().records}
    return [s for s in sets if (project.uploads / s).resolve() not in used]


def template(project: Project) -> str:
    """A starting recipe on the project's own assets: every robot type of its library with
    the sizes its crops have (longest side, scaled like the frames to the image size), and
    every empty-scene set as a background (recipes/ sits beside library/ and uploads/)."""
    records = project.library().records
    types = sorted({r.robot_type for r in records}) or ["robot"]
    empties = empty_sets(project) or ["empty"]
    size, scale = (TEMPLATE_WIDTH, 480), 1.0
    frames = project.frames(empties[0]) if project.frame_sets() else []
    if frames:
        h, w = read_image(frames[0]).shape[:2]
        scale = min(1.0, TEMPLATE_WIDTH / w)
        size = (round(w * scale), round(h * scale))
    lines = [
        "seed: 0",
        "count: 20",
        f"image_size: [{size[0]}, {size[1]}]",
        "library: ../library",
        "backgrounds:",
        *[f"  - {{name: {s}, path: ../uploads/{s}, weight: 1}}" for s in empties],
        "robots_per_image: [1, 3]",
        "robot_types:",
    ]
    for t in types:
        sides = [max(r.width, r.height) * scale for r in records if r.robot_type == t]
        lo, hi = (int(min(sides) * 0.9), round(max(sides) * 1.1 + 0.5)) if sides else (40, 60)
        lines.append(f"  {t}: {{size_px: [{max(4, lo)}, {max(5, hi)}]}}")
    lines += ["splits: {train: 0.9, val: 0.1}", "exports: [coco]"]
    return "\n".join(lines) + "\n"


def read_text(project: Project, name: str | None) -> str:
    """The recipe's YAML, or the template for a recipe not written yet."""
    if not name:
        return template(project)
    path = project.recipe_path(name)
    return path.read_text(encoding="utf-8") if path.is_file() else template(project)


def _pydantic_rows(exc: ValidationError) -> list[list[str]]:
    """``[field, message]`` for every error of one validation (pydantic's own list)."""
    rows = []
    for err in exc.errors():
        loc, msg = ".".join(str(p) for p in err["loc"]), str(err["msg"])
        if "@" in msg and "@ " in msg:  # a cross-field check naming its own field
            start = msg.index("@")
            end = msg.index("@ ", start + 1)
            loc, msg = msg[start + 1 : end], msg[end + 2 :]
        elif err["type"] == "extra_forbidden":
            msg = "unknown key"
        elif err["type"] == "missing":
            msg = "required key is missing"
        rows.append([loc, msg.removeprefix("Value error, ")])
    return rows


def parse_text(project: Project, name: str, text: str) -> Recipe:
    """The editor's text as a recipe with paths resolved from ``recipes/`` (assets not
    checked). Raises :class:`RecipeError` naming the field (or the YAML line)."""
    where = f"recipe {name}"
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc).strip().splitlines()[0]
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        raise RecipeError(f"cannot read YAML{at}: {problem}", where=where) from exc
    return resolve_paths(parse_recipe(data, source=where), project.recipes)


def validate(project: Project, name: str, text: str) -> tuple[Recipe | None, list[list[str]]]:
    """The recipe and every error of the editor's text: all field errors of the schema, or
    (when the schema is met) the asset check of each robot type and each background."""
    try:
        recipe = parse_text(project, name, text)
    except RobcomposeError as exc:
        cause = exc.__cause__
        if isinstance(cause, ValidationError):
            return None, _pydantic_rows(cause)
        return None, [[exc.where or "", clean(exc.message, project.root)]]
    rows: list[list[str]] = []
    # One check per robot type (no backgrounds) and per background (no types): each stops
    # at its own first error, so together they name every wrong type and background.
    pieces: list[tuple[Recipe, str | None]] = [
        (recipe.model_copy(update={"robot_types": {t: spec}, "backgrounds": []}), None)
        for t, spec in recipe.robot_types.items()
    ]
    pieces += [
        (recipe.model_copy(update={"robot_types": {}, "backgrounds": [bg]}), f"{i}")
        for i, bg in enumerate(recipe.backgrounds)
    ]
    for piece, bg_index in pieces:
        try:
            check_library_and_backgrounds(piece)
        except RobcomposeError as exc:
            where, message = clean(exc.where or "", project.root), exc.message
            if bg_index is not None:  # name the field; a file goes into the message
                if where.startswith("backgrounds.0"):
                    where = where.replace("backgrounds.0", f"backgrounds.{bg_index}", 1)
                else:
                    where, message = f"backgrounds.{bg_index}.path", f"{where}: {message}"
            row = [where, clean(message, project.root)]
            if row not in rows:
                rows.append(row)
    if not rows:  # the rest of the pre-flight (realism assets, crop files, robots fit)
        try:
            check_recipe(recipe)
        except RobcomposeError as exc:
            rows.append([clean(exc.where or "", project.root), clean(exc.message, project.root)])
    return (None if rows else recipe), rows


def checked(project: Project, name: str, text: str) -> Recipe:
    """The valid recipe of the editor's text, else a RecipeError listing how many errors."""
    recipe, rows = validate(project, name, text)
    if recipe is None:
        first = f"{rows[0][0]}: {rows[0][1]}" if rows[0][0] else rows[0][1]
        more = f" (and {len(rows) - 1} more in the table)" if len(rows) > 1 else ""
        raise RecipeError(f"the recipe has errors: {first}{more}", where="editor")
    return recipe


def save_and_validate(project: Project, name: str, text: str) -> tuple[str, list[list[str]]]:
    """Write ``recipes/<name>.yaml`` (atomically), then validate it with its assets.

    Returns a status line and the error rows (empty when valid). The file is written even
    when invalid: it is the user's draft.
    """
    path = project.recipe_path(need(name, "recipe name"))
    write_bytes_atomic(path, text.encode("utf-8"))
    recipe, rows = validate(project, name, text)
    if recipe is None:
        n = len(rows)
        return f"`{project.relative(path)}` saved; it has {n} error{'s' * (n != 1)}:", rows
    return (
        f"`{project.relative(path)}` saved and valid: {recipe.count} images of "
        f"{recipe.image_size[0]}x{recipe.image_size[1]}, types {', '.join(recipe.robot_types)}.",
        [],
    )


def preview(project: Project, name: str, text: str, count: int) -> tuple[Path, Any]:
    """Render the contact sheet of ``count`` composites of the editor's recipe to
    ``previews/<name>.png``."""
    recipe = checked(project, need(name, "recipe name"), text)
    sheet = contact_sheet(recipe, int(count), columns=min(int(count), 4), tile_width=320)
    out = project.previews / f"{project.recipe_path(name).stem}.png"
    write_image(out, sheet)
    return out, to_rgb(read_image(out))


def run_generate(project: Project, name: str, text: str, overwrite: bool) -> str:
    """Generate the editor's recipe's dataset into ``datasets/<name>/``; a status line.

    ``generate`` reports progress through tqdm, which the web page's progress bar follows.
    """
    recipe = checked(project, need(name, "recipe name"), text)
    out = project.datasets / project.recipe_path(name).stem
    try:
        result = generate(recipe, out, overwrite=overwrite, progress=True)
    except RobcomposeError as exc:
        raise type(exc)(ui_words(exc.message, UI_WORDS), where=exc.where) from None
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
        validate_button = gr.Button("Validate", elem_id="recipe-validate")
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

    @reports(project.root, 3, status=0)
    def on_save(n: str, text: str) -> tuple[str, list[list[str]], Any]:
        message, rows = save_and_validate(project, n, text)
        return message, rows, gr.update(choices=project.recipe_names(), value=n)

    @reports(project.root, 2, status=0)
    def on_validate(n: str, text: str) -> tuple[str, list[list[str]]]:
        recipe, rows = validate(project, need(n, "recipe name"), text)
        if recipe is None:
            return f"The editor's recipe has {len(rows)} error(s) (not saved):", rows
        return f"The editor's recipe is valid ({recipe.count} images; not saved).", []

    @reports(project.root, 3, status=0)
    def on_preview(n: str, text: str, k: int) -> tuple[str, Any, list[list[str]]]:
        recipe, rows = validate(project, need(n, "recipe name"), text)
        if recipe is None:
            return f"Cannot preview: the recipe has {len(rows)} error(s):", gr.skip(), rows
        out, image = preview(project, n, text, k)
        return f"Preview of the editor's recipe written to `{project.relative(out)}`.", image, []

    @reports(project.root, 1)
    def on_generate(
        n: str,
        text: str,
        overwrite: bool,
        progress: gr.Progress = gr.Progress(track_tqdm=True),  # noqa: B008
    ) -> str:
        return run_generate(project, n, text, overwrite)

    def on_load(n: str) -> tuple[Any, str]:
        names = project.recipe_names()
        return gr.update(choices=names), read_text(project, n)

    demo.load(on_load, [name], [name, editor])
    name.change(lambda n: read_text(project, n), [name], [editor])
    template_button.click(lambda: template(project), None, [editor])
    save_button.click(on_save, [name, editor], [status, errors, name], api_name="recipe_save")
    validate_button.click(on_validate, [name, editor], [status, errors], api_name="recipe_validate")
    preview_button.click(
        on_preview, [name, editor, count], [status, sheet, errors], api_name="recipe_preview"
    )
    generate_button.click(
        on_generate, [name, editor, overwrite], [status], api_name="recipe_generate"
    )
