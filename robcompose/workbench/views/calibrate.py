"""Calibrate camera: click floor marks on a background, type their floor centimetres, fit the
floor homography and save the recipe's camera block.

Everything but the widgets is :mod:`robcompose.compose.calibration`'s, the code path of
``robcompose calibrate``: the marks and their parsing, ``fit_marks`` (floor cm -> image px),
the error report, the check grid and the YAML of the camera block and the saved file.

State: the marked points live in the page's table only (one browser session; a page refresh
empties it). **Save to project** writes ``PROJECT/calibration/<background stem>.yaml``: the
camera block plus ``marked_points`` (the pairs), which **Load saved points** reads back.

Clicks: the picture is sent at the background's own resolution, or shrunk to at most
:data:`DISPLAY_MAX_PX` on its longer side; the browser may show it smaller still. Gradio's
``SelectData.index`` is the click position in the *sent* picture's pixels, rounded to the
nearest integer (its frontend undoes the browser's scaling), so ``index * (image size / sent
size)`` is the click in the background's pixels, pixel-corner frame (CONVENTIONS.md), as a
float: within half a sent pixel plus the click's own error (about one screen pixel). For
sub-pixel placement the zoom shows :data:`ZOOM_WINDOW_PX` background pixels around one point
enlarged :data:`ZOOM` times (nearest); a click there moves the point to ``origin + index /
ZOOM``, i.e. to a tenth of a background pixel. ``u, v`` can also be typed in the table.

Errors: one line in the status line beside the control (background, points, Fit, Save;
:func:`robcompose.workbench.views.common.reports`), never a pop-up; the next action anywhere
in the view clears it (:func:`robcompose.workbench.views.common.clear_problems`).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path
from typing import Any

import cv2
import gradio as gr
import numpy as np

from robcompose.compose.calibration import (
    FIELDS,
    MIN_MARKS,
    CollinearMarks,
    Fit,
    FloorNotGiven,
    Mark,
    TooFewMarks,
    calibration_file_text,
    camera_block_yaml,
    draw_fit,
    error_report,
    fit_marks,
    parse_marks,
    read_marked_points,
)
from robcompose.errors import InputError, RobcomposeError
from robcompose.images import Image, encode_image, read_image, write_bytes_atomic
from robcompose.workbench.display import to_rgb
from robcompose.workbench.project import Project, clean_upload_name, safe_name
from robcompose.workbench.views.common import PROBLEM, clear_problems, need, problem, reports
from robcompose.workbench.views.frames import FramesPanel

CALIBRATION_DIR = "calibration"  # PROJECT/calibration/<background stem>.yaml
QUEUE = "calibrate"
"""The view's events share one queue and run one at a time in the order they came: a table
edit still on its way must not overwrite the Fit that followed it (the lines they share)."""
UPLOAD_SET = "calibration"  # uploads/calibration/: backgrounds uploaded in this view
DISPLAY_MAX_PX = 1600  # longer side of the picture sent to the browser
HEADERS = ["#", *FIELDS]
MAX_GRID_LINES = 400  # per direction: a finer grid is unreadable and slow to draw
MARK_BGR = (0, 230, 255)  # yellow, outlined in black: visible on light and dark floors
ZOOM = 10  # the zoom picture's enlargement: clicks there land on 1/10 px steps
ZOOM_WINDOW_PX = 40  # background pixels across the zoom picture (400 px sent)
LOSSLESS_MAX_PX = 640 * 480  # pictures up to this many pixels go to the browser as PNG

USAGE = """\
**Use it in a recipe:** the saved file's `camera:` block goes under the background source whose
images come from this camera (the homography is in the background's own pixels):

```yaml
backgrounds:
  - name: lab
    path: ../uploads/empty
    camera:
      homography: [[...], [...], [...]]   # floor cm -> image px
      height_cm: 250
```

Robot types with `physical: {size_cm: [min, max]}` are then sized by their floor position
(docs/realism.md). The same block comes from `robcompose calibrate --point U,V=X,Y ...`.
"""


# -- the background and its calibration file ---------------------------------------------------


def background_path(project: Project, set_name: str | None, frame: str | None) -> Path:
    """The frame ``frame`` of the project's set ``set_name`` (InputError if not there)."""
    name = need(frame, "background frame")
    folder = safe_name(need(set_name, "background set"), what="background set")
    paths = {p.name: p for p in project.frames(folder)}
    if name not in paths:
        raise InputError("no such frame in the set", where=f"background {set_name}/{name}")
    return paths[name]


def calibration_path(project: Project, background: Path) -> Path:
    """``PROJECT/calibration/<background stem>.yaml``."""
    stem = safe_name(background.stem, what="background")
    return project.resolve(Path(CALIBRATION_DIR) / f"{stem}.yaml")


def import_background(project: Project, upload: str | None) -> str:
    """Copy an uploaded image into ``uploads/calibration/`` (the frames panel's checks);
    the same file uploaded again is reused. Returns the frame's name in that set."""
    if not upload:
        raise InputError("no file given", where="background upload")
    source = Path(upload)
    name = clean_upload_name(source.name)
    existing = project.uploads / UPLOAD_SET / name
    if existing.is_file() and existing.read_bytes() == source.read_bytes():
        return name
    (target,) = project.import_frames(UPLOAD_SET, [source])
    return target.name


# -- the table of marks ---------------------------------------------------------------------


def table_marks(rows: Any) -> list[Mark]:
    """The table's rows ``[#, u, v, X, Y]`` as marks (:func:`parse_marks`; the ``#`` column
    is ignored, it is renumbered)."""
    if rows is None:
        return []
    if isinstance(rows, dict):  # the client's {"headers": ..., "data": ...} form
        rows = rows.get("data") or []
    return parse_marks(list(row)[1:5] for row in rows)


def table_rows(marks: list[Mark]) -> list[list[Any]]:
    """Marks -> table rows ``[#, u, v, X, Y]`` (u, v to 1/1000 px; empty floor cells None)."""
    return [[k, round(m.u, 3), round(m.v, 3), m.x_cm, m.y_cm] for k, m in enumerate(marks, 1)]


# -- showing the background and mapping clicks ------------------------------------------------


def shown_size(width: int, height: int) -> tuple[int, int]:
    """Size ``(w, h)`` of the picture sent to the browser for a ``width`` x ``height`` image."""
    scale = min(1.0, DISPLAY_MAX_PX / max(width, height, 1))
    return max(1, round(width * scale)), max(1, round(height * scale))


def click_to_image(
    index: tuple[float, float], image_wh: tuple[int, int], shown_wh: tuple[int, int]
) -> tuple[float, float]:
    """Gradio's ``SelectData.index`` on the sent picture (its pixels, the click rounded to
    the nearest integer) -> background pixel ``(u, v)``, pixel-corner frame, float. A resize
    maps corners to corners, so each axis scales by image size / sent size."""
    return (
        float(index[0]) * image_wh[0] / shown_wh[0],
        float(index[1]) * image_wh[1] / shown_wh[1],
    )


def draw_marks(shown: Image, marks: list[Mark], image_wh: tuple[int, int]) -> Image:
    """A copy of ``shown`` (BGR, the sent picture) with each mark as a numbered cross and ring.

    The cross's centre is the mark's exact position (sub-pixel, OpenCV's ``shift``), drawn
    big enough to stay visible when the browser shows the picture smaller.
    """
    out = shown.copy()
    sx, sy = shown.shape[1] / image_wh[0], shown.shape[0] / image_wh[1]
    size = max(6, round(max(out.shape[:2]) / 70))
    thick = max(1, size // 6)
    font = 0.35 * thick + 0.2

    def fixed(x: float, y: float) -> tuple[int, int]:
        return round(x * 16), round(y * 16)  # 4 fractional bits

    for k, m in enumerate(marks, start=1):
        # Pixel-corner frame -> OpenCV's pixel-centre frame: minus half a pixel.
        x, y = m.u * sx - 0.5, m.v * sy - 0.5
        text_at = (round(x + size), round(y - size))
        for colour, width in (((0, 0, 0), thick + 2), (MARK_BGR, thick)):
            cv2.line(out, fixed(x - size, y), fixed(x + size, y), colour, width, cv2.LINE_AA, 4)
            cv2.line(out, fixed(x, y - size), fixed(x, y + size), colour, width, cv2.LINE_AA, 4)
            cv2.circle(out, fixed(x, y), size * 16 // 2, colour, width, cv2.LINE_AA, 4)
            cv2.putText(
                out, str(k), text_at, cv2.FONT_HERSHEY_SIMPLEX, font, colour, width, cv2.LINE_AA
            )
    return out


def picture_file(project: Project, picture: Image) -> str:
    """``picture`` (BGR) encoded into ``PROJECT/.cache/calibrate/`` for the browser; its path.

    Up to :data:`LOSSLESS_MAX_PX` pixels as PNG, larger as JPEG (quality 92): the web
    framework's own PNG encoding of a 1600x1200 frame takes about a second per click
    (benchmarks/calibrate_view.py). The picture is only for aiming; no label is read from it.
    """
    suffix = ".png" if picture.shape[0] * picture.shape[1] <= LOSSLESS_MAX_PX else ".jpg"
    data = encode_image(picture, suffix, jpeg_quality=92)
    path = project.cache / "calibrate" / f"{hashlib.sha256(data).hexdigest()[:24]}{suffix}"
    if not path.is_file():
        write_bytes_atomic(path, data)
    return str(path)


def render_picture(
    project: Project, set_name: str | None, frame: str | None, rows: Any
) -> Image | None:
    """The background shrunk for the browser with the table's marks drawn (BGR); None
    without a background."""
    if not set_name or not frame:
        return None
    image = read_image(background_path(project, set_name, frame))
    image_wh = (image.shape[1], image.shape[0])
    shown = cv2.resize(image, shown_size(*image_wh), interpolation=cv2.INTER_AREA)
    return draw_marks(np.asarray(shown, np.uint8), table_marks(rows), image_wh)


def render(project: Project, set_name: str | None, frame: str | None, rows: Any) -> str | None:
    """:func:`render_picture` as a file for the picture component; None without one."""
    picture = render_picture(project, set_name, frame, rows)
    return None if picture is None else picture_file(project, picture)


def add_click(
    project: Project, set_name: str | None, frame: str | None, rows: Any, index: Any
) -> list[Mark]:
    """The table's marks plus one at the click ``index`` (gradio's, on the sent picture)."""
    if index is None or len(index) != 2:
        raise InputError("click inside the picture", where="background")
    image = read_image(background_path(project, set_name, frame))
    image_wh = (image.shape[1], image.shape[0])
    u, v = click_to_image((float(index[0]), float(index[1])), image_wh, shown_size(*image_wh))
    return [*table_marks(rows), Mark(u, v)]


def zoom_origin(mark: Mark) -> tuple[int, int]:
    """Background pixel ``(x0, y0)`` at the zoom picture's top-left corner: the
    :data:`ZOOM_WINDOW_PX` window centred on the mark's pixel (whole pixels, so each
    background pixel is one ``ZOOM`` x ``ZOOM`` block)."""
    return math.floor(mark.u) - ZOOM_WINDOW_PX // 2, math.floor(mark.v) - ZOOM_WINDOW_PX // 2


def zoom_picture(image: Image, mark: Mark) -> Image:
    """BGR ``(ZOOM * W, ZOOM * W, 3)``, ``W`` = :data:`ZOOM_WINDOW_PX`: the background around
    ``mark`` enlarged ``ZOOM`` times (nearest, so pixel edges stay visible; outside the image
    dark grey), with a cross whose arms stop short of the exact point, so the mark under it
    stays visible."""
    x0, y0 = zoom_origin(mark)
    n = ZOOM_WINDOW_PX
    window = np.full((n, n, 3), 40, np.uint8)
    h, w = image.shape[:2]
    xa, ya, xb, yb = max(x0, 0), max(y0, 0), min(x0 + n, w), min(y0 + n, h)
    if xa < xb and ya < yb:
        window[ya - y0 : yb - y0, xa - x0 : xb - x0] = image[ya:yb, xa:xb]
    out = np.ascontiguousarray(np.repeat(np.repeat(window, ZOOM, axis=0), ZOOM, axis=1))
    # The mark in zoom pixels, OpenCV's pixel-centre frame, 4 fractional bits.
    x, y = (mark.u - x0) * ZOOM - 0.5, (mark.v - y0) * ZOOM - 0.5
    gap, arm = ZOOM, 4 * ZOOM
    for colour, width in (((0, 0, 0), 3), (MARK_BGR, 1)):
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            a = (round((x + dx * gap) * 16), round((y + dy * gap) * 16))
            b = (round((x + dx * arm) * 16), round((y + dy * arm) * 16))
            cv2.line(out, a, b, colour, width, cv2.LINE_AA, 4)
    return out


def zoom_view(
    project: Project, set_name: str | None, frame: str | None, rows: Any, k: float | None
) -> Any:
    """The zoom picture (RGB) on point ``#k`` of the table; None without one."""
    marks = table_marks(rows)
    if not set_name or not frame or k is None or not 1 <= int(k) <= len(marks):
        return None
    image = read_image(background_path(project, set_name, frame))
    return to_rgb(zoom_picture(image, marks[int(k) - 1]))


def move_by_zoom(
    project: Project, set_name: str | None, frame: str | None, rows: Any, k: Any, index: Any
) -> list[Mark]:
    """The marks with point ``#k`` moved to a click ``index`` on its zoom picture (gradio's,
    rounded to a zoom pixel): background ``origin + index / ZOOM``, so 1/ZOOM px steps."""
    marks = table_marks(rows)
    if k is None or not 1 <= int(k) <= len(marks):
        raise InputError(f"no point #{k} in the table", where="zoom")
    if index is None or len(index) != 2:
        raise InputError("click inside the zoom picture", where="zoom")
    background_path(project, set_name, frame)  # the background must still be there
    i = int(k) - 1
    x0, y0 = zoom_origin(marks[i])
    u, v = x0 + float(index[0]) / ZOOM, y0 + float(index[1]) / ZOOM
    return [*marks[:i], Mark(u, v, marks[i].x_cm, marks[i].y_cm), *marks[i + 1 :]]


# -- fitting and saving ------------------------------------------------------------------------


def fit_table(marks: list[Mark]) -> Fit:
    """:func:`fit_marks` over the table's marks, its errors worded for this view (the
    table's point numbers, what to click or type)."""
    try:
        return fit_marks(marks)
    except FloorNotGiven as exc:
        raise InputError("type its floor X and Y (cm) in the table", where=exc.where) from None
    except TooFewMarks as exc:
        raise InputError(
            f"need at least {MIN_MARKS} points, got {exc.count}: click more floor marks",
            where="points",
        ) from None
    except CollinearMarks as exc:
        numbers = ", ".join(f"#{i + 1}" for i in exc.marks)
        raise InputError(
            f"{exc.side} points {numbers} lie on one line: mark points spread over the floor",
            where="points",
        ) from None


def check_height(height_cm: float | None) -> float | None:
    """The camera height field: None when not given (empty, or 0: what the browser sends
    for an empty number field), else a positive number of cm."""
    if height_cm is None or height_cm == 0:
        return None
    value = float(height_cm)
    if not (math.isfinite(value) and value > 0):
        raise InputError(f"must be > 0, got {height_cm}", where="camera height (cm)")
    return value


def check_image(image: Image, fit: Fit, grid_cm: float | None) -> Image:
    """The check picture (:func:`draw_fit`) on the background (BGR) shrunk like the clicked
    picture, its grid step checked."""
    step = float(grid_cm) if grid_cm is not None else float("nan")
    if not (math.isfinite(step) and step > 0):
        raise InputError(f"must be > 0, got {grid_cm}", where="grid step (cm)")
    span = fit.floor_span_cm
    if span / step + 1 > MAX_GRID_LINES:
        raise InputError(
            f"gives over {MAX_GRID_LINES} lines over the points' {span:g} cm; choose a larger step",
            where="grid step (cm)",
        )
    size = shown_size(image.shape[1], image.shape[0])
    shown = np.asarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA), np.uint8)
    scale = (size[0] / image.shape[1], size[1] / image.shape[0])
    return draw_fit(shown, fit, step, scale)


def save_calibration(
    project: Project,
    set_name: str | None,
    frame: str | None,
    rows: Any,
    height_cm: float | None,
    overwrite: bool,
) -> str:
    """Fit the table's marks and write ``calibration/<stem>.yaml`` atomically; a different
    existing file is replaced only with ``overwrite``. Returns a status line."""
    background = background_path(project, set_name, frame)
    height = check_height(height_cm)
    if height is None:
        raise InputError(
            "is required in a recipe's camera block (backgrounds[].camera.height_cm)",
            where="camera height (cm)",
        )
    fit = fit_table(table_marks(rows))
    text = calibration_file_text(fit, height, str(project.relative(background)))
    data = text.encode("utf-8")
    path = calibration_path(project, background)
    shown = project.relative(path) if path.exists() else f"{CALIBRATION_DIR}/{path.name}"
    if path.is_file() and path.read_bytes() == data:
        return f"`{shown}` already holds this calibration (unchanged)."
    if path.exists() and not overwrite:
        raise InputError(
            "exists with another calibration; tick 'Overwrite' to replace it", where=shown
        )
    write_bytes_atomic(path, data)
    return f"Saved `{shown}` ({len(fit.marks)} points, max error {max(fit.errors):.3f} px)."


def load_marks(project: Project, set_name: str | None, frame: str | None) -> list[Mark]:
    """The ``marked_points`` of the background's saved calibration file."""
    background = background_path(project, set_name, frame)
    path = calibration_path(project, background)
    where = f"{CALIBRATION_DIR}/{path.name}"
    if not path.is_file():
        raise InputError("no saved calibration for this background", where=where)
    return read_marked_points(path, where=where)


def describe(project: Project, set_name: str | None, frame: str | None) -> str:
    """A status line for the chosen background: its size and any saved calibration."""
    if not set_name or not frame:
        return "Choose a background: a frame of a project set, or upload one."
    background = background_path(project, set_name, frame)
    image = read_image(background)
    w, h = image.shape[1], image.shape[0]
    sw, _ = shown_size(w, h)
    line = f"`{project.relative(background)}`: {w}x{h} px"
    line += "" if sw == w else f" (sent at {sw / w:.0%}; clicks are mapped back to {w}x{h})"
    path = calibration_path(project, background)
    if path.is_file():
        line += f"; saved calibration `{project.relative(path)}` (Load saved points to edit it)"
    return line + "."


# -- the view ------------------------------------------------------------------------------


def build(project: Project, frame_panel: FramesPanel, demo: gr.Blocks) -> None:
    sets = project.frame_sets()
    first_set = sets[0] if sets else None
    frames = [p.name for p in project.frames(first_set)] if first_set else []
    first_frame = frames[0] if frames else None
    gr.Markdown(
        "Click floor marks (tape crosses, tile corners) on a background of the camera, refine"
        " each in the zoom, type their floor positions in cm in the table, **Fit**, check the"
        " grid, **Save to project**. The points stay in this page until saved."
    )
    with gr.Row():
        set_choice = frame_panel.register(
            gr.Dropdown(
                sets,
                value=first_set,
                label="Background set",
                allow_custom_value=True,
                elem_id="calibrate-set",
            )
        )
        frame_choice = gr.Dropdown(
            frames,
            value=first_frame,
            label="Background frame",
            allow_custom_value=True,
            elem_id="calibrate-frame",
        )
        upload = gr.File(
            label=f"...or upload a background (added to set `{UPLOAD_SET}`)",
            file_count="single",
            file_types=["image"],
            type="filepath",
            elem_id="calibrate-upload",
        )
    info = gr.Markdown(elem_classes=["wb-status"], elem_id="calibrate-info")
    with gr.Row():
        with gr.Column(scale=3):
            image = gr.Image(
                label="Click a floor mark to add a point",
                type="numpy",
                format="png",
                interactive=False,
                height=600,
                elem_id="calibrate-image",
            )
        with gr.Column(scale=2):
            table = gr.Dataframe(
                headers=HEADERS,
                value=[],
                datatype=["number"] * 5,
                type="array",
                column_count=5,
                static_columns=[0],
                interactive=True,
                label="Points: image px (u, v; editable) and floor cm (X, Y; type them)",
                elem_id="calibrate-table",
            )
            with gr.Row():
                undo = gr.Button("Remove last", size="sm", elem_id="calibrate-undo")
                clear = gr.Button("Clear", size="sm", elem_id="calibrate-clear")
                load = gr.Button("Load saved points", size="sm", elem_id="calibrate-load")
            points_line = gr.Markdown(elem_classes=["wb-status"], elem_id="calibrate-points")
            focus = gr.Number(
                None,
                precision=0,
                label="Zoom on point # (the newest by default)",
                elem_id="calibrate-focus",
            )
            zoom = gr.Image(
                label=f"Zoom x{ZOOM}: click the exact spot to move the point there",
                type="numpy",
                format="png",
                interactive=False,
                height=320,
                elem_id="calibrate-zoom",
            )
    with gr.Row():
        with gr.Column(scale=3):
            check = gr.Image(
                label="Check: the fitted floor grid (green) and the points (red)",
                type="numpy",
                format="png",
                interactive=False,
                height=600,
                elem_id="calibrate-check",
            )
        with gr.Column(scale=2):
            with gr.Row():
                height = gr.Number(
                    None,
                    label="Camera height over the floor (cm; needed to save)",
                    elem_id="calibrate-height",
                )
                grid = gr.Number(50.0, label="Grid step (cm)", elem_id="calibrate-grid")
            fit_button = gr.Button("Fit", variant="primary", elem_id="calibrate-fit")
            report = gr.Markdown(elem_classes=["wb-status"], elem_id="calibrate-errors")
            block = gr.Code(
                "", language="yaml", label="Camera block (recipe)", elem_id="calibrate-yaml"
            )
            overwrite = gr.Checkbox(
                False,
                label="Overwrite a different saved calibration",
                elem_id="calibrate-overwrite",
            )
            save_button = gr.Button("Save to project", elem_id="calibrate-save")
            status = gr.Markdown(elem_classes=["wb-status"], elem_id="calibrate-status")
            gr.Markdown(USAGE)

    def shown(
        set_name: str | None, frame: str | None, marks: list[Mark], k: int | None
    ) -> tuple[list[list[Any]], Any, Any, int | None]:
        """(table, picture, zoom, zoomed point #) after the marks changed."""
        rows = table_rows(marks)
        k = k if k is not None and 1 <= k <= len(marks) else (len(marks) or None)
        return (
            rows,
            render(project, set_name, frame, rows),
            zoom_view(project, set_name, frame, rows, k),
            k,
        )

    # Errors go to the status line beside the control that caused them (``reports``), no
    # pop-up. A change of the points makes the Fit and Save lines stale: they are cleared;
    # Fit and Save clear the points line (and Fit the Save line) the same way.
    root = project.root

    @reports(root, 2, status=1)
    def on_set(set_name: str | None, frame: str | None) -> tuple[Any, str]:
        names = [p.name for p in project.frames(set_name)] if set_name else []
        value = frame if frame in names else next(iter(names), None)
        return gr.update(choices=names, value=value), describe(project, set_name, value)

    @reports(root, 3, status=2)
    def on_frame(
        set_name: str | None, frame: str | None, rows: Any, k: float | None
    ) -> tuple[Any, Any, str]:
        return (
            render(project, set_name, frame, rows),
            zoom_view(project, set_name, frame, rows, k),
            describe(project, set_name, frame),
        )

    def on_upload(upload: str | None) -> tuple[Any, ...]:
        try:
            name = import_background(project, upload)
        except RobcomposeError as exc:
            # Nothing was copied; the refused file leaves the box (a new drop is a new try).
            skip = [gr.skip()] * (len(panel_dropdowns) + 2)
            return (*skip, None, problem(exc, root))
        choices = project.frame_sets()
        others = [gr.update(choices=choices) for _ in panel_dropdowns]
        frames = [p.name for p in project.frames(UPLOAD_SET)]
        return (
            *others,
            gr.update(choices=choices, value=UPLOAD_SET),
            gr.update(choices=frames, value=name),
            None,
            f"Added `{name}` to set `{UPLOAD_SET}`.",
        )

    def points_changed(
        set_name: str | None, frame: str | None, marks: list[Mark], k: int | None, line: str
    ) -> tuple[Any, ...]:
        """(table, picture, zoom, zoomed point #, points line, Fit line, Save line)."""
        return (*shown(set_name, frame, marks, k), line, "", "")

    def where_point(marks: list[Mark], k: int) -> str:
        m = marks[k - 1]
        return f"Point #{k} at ({m.u:.1f}, {m.v:.1f}) px"

    @reports(root, 7, status=4)
    def on_click(
        set_name: str | None, frame: str | None, rows: Any, evt: gr.SelectData
    ) -> tuple[Any, ...]:
        marks = add_click(project, set_name, frame, rows, evt.index)
        line = f"{where_point(marks, len(marks))}: type its floor X, Y (cm) in the table."
        return points_changed(set_name, frame, marks, len(marks), line)

    @reports(root, 7, status=4)
    def on_zoom_click(
        set_name: str | None, frame: str | None, rows: Any, k: float | None, evt: gr.SelectData
    ) -> tuple[Any, ...]:
        marks = move_by_zoom(project, set_name, frame, rows, k, evt.index)
        line = f"{where_point(marks, int(k or 0))} (moved in the zoom)."
        return points_changed(set_name, frame, marks, int(k) if k is not None else None, line)

    @reports(root, 2, status=1)
    def on_focus(set_name: str | None, frame: str | None, rows: Any, k: float | None) -> Any:
        return zoom_view(project, set_name, frame, rows, k), ""

    @reports(root, 5, status=2)
    def on_edit(
        set_name: str | None, frame: str | None, rows: Any, k: float | None
    ) -> tuple[Any, ...]:
        # The table is not sent back: rewriting it would disturb the cell being typed in.
        picture = render(project, set_name, frame, rows)
        return picture, zoom_view(project, set_name, frame, rows, k), "", "", ""

    @reports(root, 7, status=4)
    def on_undo(
        set_name: str | None, frame: str | None, rows: Any, k: float | None
    ) -> tuple[Any, ...]:
        marks = table_marks(rows)
        line = f"Removed point #{len(marks)}." if marks else "No point to remove."
        focus_k = int(k) if k is not None else None
        return points_changed(set_name, frame, marks[:-1], focus_k, line)

    @reports(root, 7, status=4)
    def on_clear(set_name: str | None, frame: str | None) -> tuple[Any, ...]:
        return points_changed(set_name, frame, [], None, "All points removed.")

    @reports(root, 7, status=4)
    def on_load(set_name: str | None, frame: str | None) -> tuple[Any, ...]:
        marks = load_marks(project, set_name, frame)
        line = f"Loaded {len(marks)} saved points."
        return points_changed(set_name, frame, marks, None, line)

    @reports(root, 5, status=0)
    def on_fit(
        set_name: str | None,
        frame: str | None,
        rows: Any,
        height_cm: float | None,
        grid_cm: float | None,
    ) -> tuple[Any, ...]:
        background = read_image(background_path(project, set_name, frame))
        fit = fit_table(table_marks(rows))
        drawn = check_image(background, fit, grid_cm)
        block = camera_block_yaml(fit.h, check_height(height_cm))
        return error_report(fit), picture_file(project, drawn), block, "", ""

    @reports(root, 3, status=0)
    def on_save(
        set_name: str | None,
        frame: str | None,
        rows: Any,
        height_cm: float | None,
        overwrite: bool,
    ) -> tuple[str, str, str]:
        message = save_calibration(project, set_name, frame, rows, height_cm, overwrite)
        fit = fit_table(table_marks(rows))
        return message, camera_block_yaml(fit.h, check_height(height_cm)), ""

    # The dropdowns registered before this view (the other views' set choices) follow an
    # upload, as they follow the frames panel's imports.
    panel_dropdowns = [d for d in frame_panel.dropdowns if d is not set_choice]
    where = [set_choice, frame_choice]
    marks_out = [table, image, zoom, focus]
    lines = [points_line, report, status]

    @reports(root, 1)
    def restore_info(set_name: str | None, frame: str | None, line: str | None) -> Any:
        """The background line back to its description if it shows a problem."""
        if not (line or "").startswith(PROBLEM):
            return gr.skip()
        return describe(project, set_name, frame)

    def wire(
        listener: Any, fn: Any, inputs: list[Any], outputs: list[Any], api_name: str | None
    ) -> None:
        """``listener(fn, inputs, outputs)`` in the view's queue (:data:`QUEUE`); after it,
        a problem shown in a status line it did not write is cleared (the background line
        shows its description again)."""
        event = listener(fn, inputs, outputs, api_name=api_name, concurrency_id=QUEUE)

        def wrote(line: Any) -> bool:
            return any(line is o for o in outputs)

        others = [line for line in lines if not wrote(line)]
        if others:
            event.then(clear_problems, others, others, show_progress="hidden")
        if not wrote(info):
            event.then(restore_info, [*where, info], [info], show_progress="hidden")

    wire(set_choice.change, on_set, where, [frame_choice, info], None)
    frame_panel.after_import(on_set, where, [frame_choice, info])  # the set may gain frames
    # The folder may have changed since the page was built: refresh the frame list and
    # the picture on every page load (the set choices follow the frames panel's refresh).
    demo.load(on_set, where, [frame_choice, info]).then(
        on_frame, [*where, table, focus], [image, zoom, info]
    )
    shown_at = [*where, table, focus]
    wire(frame_choice.change, on_frame, shown_at, [image, zoom, info], "calibrate_show")
    uploaded = [*panel_dropdowns, set_choice, frame_choice, upload, info]
    wire(upload.upload, on_upload, [upload], uploaded, "calibrate_upload")
    wire(image.select, on_click, [*where, table], [*marks_out, *lines], "calibrate_click")
    wire(zoom.select, on_zoom_click, shown_at, [*marks_out, *lines], "calibrate_zoom_click")
    wire(focus.input, on_focus, shown_at, [zoom, points_line], "calibrate_zoom")
    wire(table.input, on_edit, shown_at, [image, zoom, *lines], "calibrate_edit")
    wire(undo.click, on_undo, shown_at, [*marks_out, *lines], "calibrate_undo")
    wire(clear.click, on_clear, where, [*marks_out, *lines], "calibrate_clear")
    wire(load.click, on_load, where, [*marks_out, *lines], "calibrate_load")
    fitted = [report, check, block, points_line, status]
    wire(fit_button.click, on_fit, [*where, table, height, grid], fitted, "calibrate_fit")
    saved = [status, block, points_line]
    wire(save_button.click, on_save, [*where, table, height, overwrite], saved, "calibrate_save")
