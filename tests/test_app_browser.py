"""The workbench in a real browser: Debian's chromium driven by pip's playwright.

Opens the served app, uploads frames, paints a brush stroke on the mask canvas, applies it,
aligns a heading by clicking the crop and with the keyboard, and screenshots every view into
the test's temp folder. With ``ROBCOMPOSE_DOCS_SCREENSHOTS=1`` the screenshots also go to
docs/img/ (what docs/workbench.md shows):

    ROBCOMPOSE_DOCS_SCREENSHOTS=1 .venv/bin/python -m pytest -q tests/test_app_browser.py

Skips when chromium, playwright or gradio are absent (never ``playwright install``: the
browser comes from ``apt-get install chromium``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

pytest.importorskip("gradio")
sync_api = pytest.importorskip("playwright.sync_api")

from app_harness import (  # noqa: E402
    MULTI_ROBOTS,
    multi_labels_match,
    multi_recording,
    recording,
    scene,
    served_app,
)
from calib_board import H_TRUE, draw_board, map_h  # noqa: E402
from scenes import RobotSpec, Scene  # noqa: E402

from robcompose.crops.library import CropLibrary  # noqa: E402
from robcompose.geometry import heading_difference  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
DOCS_IMG = Path(__file__).resolve().parents[1] / "docs" / "img"
TIMEOUT_MS = 60_000

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin"),
]


@pytest.fixture
def page(tmp_path: Path) -> Iterator[Any]:
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 900})
            page.set_default_timeout(TIMEOUT_MS)
            yield page
        finally:
            browser.close()


def _shot(page: Any, tmp_path: Path, name: str) -> Path:
    path = tmp_path / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    if os.environ.get("ROBCOMPOSE_DOCS_SCREENSHOTS") == "1":
        DOCS_IMG.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, DOCS_IMG / path.name)
    return path


def _wait_text(page: Any, selector: str, text: str) -> str:
    """Wait until the element shows ``text``; fail with any error toast's text."""
    page.wait_for_function(
        "([sel, text]) => (document.querySelector(sel)?.innerText || '').includes(text)"
        " || document.querySelector('.toast-body') !== null",
        arg=[selector, text],
    )
    toast = page.locator(".toast-body")
    if toast.count():
        raise AssertionError(f"error toast: {toast.first.inner_text()}")
    return str(page.locator(selector).inner_text())


def _upload(page: Any, set_name: str, files: list[Path]) -> None:
    page.locator("#frames-set-name textarea, #frames-set-name input").first.fill(set_name)
    page.locator("#frames-files input[type=file]").set_input_files([str(f) for f in files])
    # The upload finishes when the file list shows the last file's name.
    page.locator("#frames-files").get_by_text(files[-1].stem, exact=True).first.wait_for()
    page.locator("#frames-add").click()
    _wait_text(page, "#frames-status", f"Added {len(files)} frames to {set_name}")


def _pick(page: Any, dropdown_id: str, option: str) -> None:
    page.locator(f"#{dropdown_id} input").click()
    page.locator(f"#{dropdown_id}").get_by_role("option", name=option, exact=True).click()


def _fill(page: Any, elem_id: str, value: str) -> None:
    page.locator(f"#{elem_id} textarea, #{elem_id} input").first.fill(value)


def test_workbench_in_a_browser(page: Any, tmp_path: Path) -> None:
    frames = recording(tmp_path / "recording")
    project = tmp_path / "project"
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "empty", frames["empty"])
        _upload(page, "moving", frames["moving"])
        _upload(page, "still", frames["still"])
        for name in ("empty", "moving", "still"):
            assert len(list((project / "uploads" / name).glob("*.png"))) == len(frames[name])

        # Auto crop: segment the moving sequence; statuses appear per frame.
        _pick(page, "auto-background", "empty")
        _pick(page, "auto-frames", "moving")
        _fill(page, "auto-type", "sphero")
        _fill(page, "auto-identity", "red")
        page.locator("#auto-run").click()
        _wait_text(page, "#auto-status", "2 of 4 frames ok")
        assert "several blobs" in page.locator("#auto-table").inner_text()
        _shot(page, tmp_path, "workbench-auto-crop")

        # Manual mask: the painter (tests/test_app_browser.py::test_paint_* covers zoom,
        # lasso and GrabCut); here one stroke over the still robot, apply, save.
        page.get_by_role("tab", name="Manual mask").click()
        _load_painter(page, "still")
        _stroke(page, [(72.0, 60.0), (88.0, 60.0), (80.0, 52.0), (80.0, 68.0)])
        _fill(page, "manual-type", "sphero")
        _fill(page, "manual-identity", "blue")
        _fill(page, "manual-heading", "120")
        page.locator("#manual-apply").click()
        _wait_text(page, "#manual-status", "1 of 3 frames flagged")
        mask = cv2.imread(str(project / "masks" / "still" / "manual_mask.png"), 0) > 0
        assert mask.shape == (120, 160)
        ys, xs = np.nonzero(mask)
        # The strokes crossed the robot's middle (the robot is a 25 px disc at (80, 60)).
        assert mask.sum() > 100
        assert abs(xs.mean() + 0.5 - 80) < 3
        assert abs(ys.mean() + 0.5 - 60) < 3
        page.locator("#manual-save").click()
        _wait_text(page, "#manual-status", "Saved 2 crops")
        library = CropLibrary.open(project / "library")
        ids = [r.id for r in library.select("sphero", "blue")]
        assert len(ids) == 2

        # Align: reload the library, click above the crop's centre (heading 90), keyboard
        # next/previous, save.
        page.get_by_role("tab", name="Align headings").click()
        page.locator("#align-reload").click()
        _wait_text(page, "#align-info", ids[0])
        image = page.locator("#align-image img").first
        image.wait_for()
        page.wait_for_function(
            "document.querySelector('#align-image img')?.complete"
            " && document.querySelector('#align-image img').naturalWidth > 0"
        )
        image.scroll_into_view_if_needed()
        ibox = image.bounding_box()
        # Straight up from the centre: heading 90. The picture is shown at its natural size
        # (object-fit: scale-down), centred in the element's box.
        shown = page.evaluate(
            "() => { const i = document.querySelector('#align-image img');"
            " return Math.min(i.naturalHeight, i.clientHeight, i.naturalWidth, i.clientWidth); }"
        )
        image.click(position={"x": ibox["width"] / 2, "y": ibox["height"] / 2 - 0.3 * shown})
        page.wait_for_function(
            "Number(document.querySelector('#align-heading input[type=number]').value) > 45"
        )
        value = float(page.locator("#align-heading input[type=number]").input_value())
        assert heading_difference(value % 360, 90.0) < 8.0
        _shot(page, tmp_path, "workbench-align")
        page.locator("#align-save").click()
        _wait_text(page, "#align-status", f"Saved {ids[0]}")
        after = CropLibrary.open(project / "library").get(ids[0])
        assert heading_difference(after.source_heading_deg, (120.0 + value) % 360) < 1e-6
        page.locator("body").click(position={"x": 5, "y": 5})  # focus off any field
        page.keyboard.press("]")
        _wait_text(page, "#align-info", ids[1])
        page.keyboard.press("[")
        _wait_text(page, "#align-info", ids[0])

        # Recipe and preview: save the template (it uses this project), preview a sheet.
        page.get_by_role("tab", name="Recipe and preview").click()
        page.locator("#recipe-template").click()
        page.locator("#recipe-yaml").get_by_text("sphero").first.wait_for()
        page.locator("#recipe-save").click()
        status = _wait_text(page, "#recipe-status", "saved")
        assert "valid" in status, page.locator("#recipe-errors").inner_text()
        page.locator("#recipe-preview").click()
        _wait_text(page, "#recipe-status", "Preview of the editor's recipe written")
        assert (project / "previews" / "recipe.png").is_file()
        page.locator("#recipe-sheet img").first.wait_for()
        _shot(page, tmp_path, "workbench-recipe")
        page.locator("#recipe-generate").click()
        _wait_text(page, "#recipe-status", "Dataset of 20 images written")
        assert (project / "datasets" / "recipe" / "annotations" / "instances_train.json").is_file()
    assert (tmp_path / "workbench-align.png").stat().st_size > 10_000


def _click_picture(page: Any, selector: str, point: np.ndarray) -> float:
    """Click the picture of the image component ``selector`` at ``point`` (its own sent
    pixels, corner frame): the browser shows it scaled to fit and centred in the img box.
    Returns the scale (CSS px per picture pixel)."""
    image = page.locator(f"{selector} img").first
    image.scroll_into_view_if_needed()
    width, height, natural_w, natural_h = page.evaluate(
        "(sel) => { const i = document.querySelector(sel + ' img');"
        " const r = i.getBoundingClientRect();"
        " return [r.width, r.height, i.naturalWidth, i.naturalHeight]; }",
        selector,
    )
    scale = min(width / natural_w, height / natural_h)
    x = (width - natural_w * scale) / 2 + float(point[0]) * scale
    y = (height - natural_h * scale) / 2 + float(point[1]) * scale
    image.click(position={"x": x, "y": y})
    return float(scale)


def _first_point(page: Any) -> tuple[float, float]:
    """u, v of the table's point #1, read from the table's text once it shows them."""
    row = r"Y \(cm\)\s+1\s+([0-9.]+)\s+([0-9.]+)"
    page.wait_for_function(
        "(pattern) => new RegExp(pattern).test("
        "document.querySelector('#calibrate-table').innerText)",
        arg=row,
    )
    found = re.search(row, page.locator("#calibrate-table").inner_text())
    assert found is not None
    return float(found.group(1)), float(found.group(2))


def test_calibrate_click_lands_on_the_background_pixel(page: Any, tmp_path: Path) -> None:
    """A real click on a checkerboard corner of a 2000x1500 background, which the server
    sends at 1600x1200 and the browser shows smaller still: the table gets the corner's
    pixel in the background's own resolution. Then saved points, Fit, a screenshot."""
    project = tmp_path / "project"
    big_h = np.diag([5.0, 5.0, 1.0]) @ H_TRUE  # floor cm -> px of the 2000x1500 background
    (project / "uploads" / "lab").mkdir(parents=True)
    cv2.imwrite(str(project / "uploads" / "lab" / "floor.png"), draw_board((2000, 1500), big_h))
    floor = [(0.0, 0.0), (80.0, 0.0), (80.0, 60.0), (0.0, 60.0), (40.0, 20.0)]
    pairs = [
        [[float(u), float(v)], list(f)]
        for (u, v), f in zip(map_h(big_h, np.array(floor)), floor, strict=True)
    ]
    (project / "calibration").mkdir()
    (project / "calibration" / "floor.yaml").write_text(
        yaml.safe_dump({"marked_points": pairs}, default_flow_style=None)
    )
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"<html>not an image</html>")
    with served_app(project) as url:
        page.goto(url)
        page.get_by_role("tab", name="Calibrate camera").click()
        _wait_text(page, "#calibrate-info", "2000x1500 px (sent at 80%")
        # The page load's events end by showing the picture; one still running could write
        # the background line after the upload's problem (a user does not upload that fast).
        page.wait_for_function(
            "document.querySelector('#calibrate-image img')?.complete"
            " && document.querySelector('#calibrate-image img').naturalWidth === 1600"
        )
        page.wait_for_timeout(500)
        # A rejected upload: one line under the background choice, no pop-up, no internal
        # path; the picture stays. Load saved points (the next action) clears it.
        page.locator("#calibrate-upload input[type=file]").set_input_files([str(fake)])
        line = _wait_text(page, "#calibrate-info", "cannot decode")
        assert line.startswith("Problem: fake.png: cannot decode"), line
        assert ".cache" not in line
        _no_error_badges(page)
        _timed(page, "load saved points", "#calibrate-load", "#calibrate-points", "Loaded 5")
        _wait_text(page, "#calibrate-info", "2000x1500 px")  # the description is back
        assert "Problem" not in page.locator("#calibrate-info").inner_text()
        page.locator("#calibrate-clear").click()
        _wait_text(page, "#calibrate-points", "All points removed")
        page.wait_for_function(
            "document.querySelector('#calibrate-image img')?.complete"
            " && document.querySelector('#calibrate-image img').naturalWidth === 1600"
        )
        # The inner corner at floor (30, 20) cm, in background px; the picture is sent at
        # 80 %, so it is at target * 0.8 there.
        (target,) = map_h(big_h, np.array([[30.0, 20.0]]))
        shown = _click_picture(page, "#calibrate-image", target * 0.8)
        assert shown < 0.9  # the browser really shows the picture scaled down
        u, v = _first_point(page)
        # Within one screen pixel plus gradio's rounding to a sent pixel, in background px.
        tolerance = (1.0 / shown + 0.5) / 0.8
        assert abs(u - target[0]) <= tolerance, (u, target, tolerance)
        assert abs(v - target[1]) <= tolerance, (v, target, tolerance)

        # The x10 zoom on the new point: 40 background px from (floor(u) - 20, floor(v) - 20).
        page.wait_for_function(
            "document.querySelector('#calibrate-zoom img')?.complete"
            " && document.querySelector('#calibrate-zoom img').naturalWidth === 400"
        )
        origin = np.floor([u, v]) - 20
        zoom_shown = _click_picture(page, "#calibrate-zoom", (target - origin) * 10)
        with contextlib.suppress(sync_api.TimeoutError):  # unless the point stays put
            page.wait_for_function(
                "(old) => !document.querySelector('#calibrate-table').innerText.includes(old)",
                arg=f"1\n{u:g}\n{v:g}\n",
                timeout=10_000,
            )
        u, v = _first_point(page)
        tolerance = (1.0 / zoom_shown + 0.5) / 10
        assert abs(u - target[0]) <= tolerance, (u, target, tolerance)
        assert abs(v - target[1]) <= tolerance, (v, target, tolerance)

        # Floor cm typed in the table reach the server: Fit now counts one complete point.
        for col, text in ((3, "30"), (4, "20")):
            page.locator(f'#calibrate-table [data-testid="cell-0-{col}"]').dblclick()
            page.keyboard.type(text)
            page.keyboard.press("Enter")
        page.wait_for_function(
            "/\\n30\\n20\\n/.test(document.querySelector('#calibrate-table').innerText)"
        )
        # Fit with one point: the error in Fit's status line, shown once, no pop-up.
        _timed(page, "fit with one point", "#calibrate-fit", "#calibrate-errors", "Problem")
        line = page.locator("#calibrate-errors").inner_text()
        assert line == "Problem: points: need at least 4 points, got 1: click more floor marks"
        assert page.get_by_text("need at least 4 points").count() == 1
        _no_error_badges(page)

        # The next action (Load saved points) clears it.
        page.locator("#calibrate-load").click()
        page.wait_for_function("document.querySelector('#calibrate-errors').innerText === ''")
        page.wait_for_function(
            "(pattern) => new RegExp(pattern).test("
            "document.querySelector('#calibrate-table').innerText)",
            arg=r"\s5\s+[0-9.]+\s+[0-9.]+\s+40\s+20",  # the fifth saved point, floor (40, 20)
        )
        _fill(page, "calibrate-height", "250")
        _fill(page, "calibrate-grid", "10")
        page.locator("#calibrate-fit").click()
        _wait_text(page, "#calibrate-errors", "reprojection error, px: max 0.000")
        page.locator("#calibrate-check img").first.wait_for()
        assert "height_cm: 250" in page.locator("#calibrate-yaml").inner_text()
        _shot(page, tmp_path, "workbench-calibrate")
        # A frame imported into the set on show joins the frame list (the set choice itself
        # does not change, so only the import's follow-up can refresh it).
        second = tmp_path / "second.png"
        cv2.imwrite(str(second), draw_board((400, 300), H_TRUE))
        _upload(page, "lab", [second])
        # The frame list refreshes in a follow-up event after the import's status line: an
        # open list shows the choices of the moment it opened, so reopen until it has it.
        for _ in range(20):
            page.locator("#calibrate-frame input").click()
            option = page.locator("#calibrate-frame").get_by_role("option", name="second.png")
            if option.count():
                option.click()
                break
            page.keyboard.press("Escape")
            page.wait_for_timeout(250)
        else:
            raise AssertionError("second.png never joined the calibrate frame list")
        _wait_text(page, "#calibrate-info", "400x300 px")


def _timed(page: Any, label: str, click: str, selector: str, text: str) -> float:
    """Click ``click``, wait until ``selector`` shows ``text``; print and return the time
    from the click to the result in seconds."""
    start = time.perf_counter()
    page.locator(click).click()
    _wait_text(page, selector, text)
    elapsed = time.perf_counter() - start
    print(f"[browser] {label}: {elapsed:.2f} s from click to result")
    return elapsed


def _no_error_badges(page: Any) -> None:
    """No component covered by the framework's red error status (what a raised error shows)."""
    assert page.get_by_text("Error", exact=True).count() == 0
    assert page.locator(".toast-body").count() == 0


def _tiles(page: Any, count: int) -> None:
    page.wait_for_function(
        "(n) => document.querySelectorAll('#library-gallery .thumbnail-item').length === n",
        arg=count,
    )


def test_errors_library_and_bulk_align_in_a_browser(page: Any, tmp_path: Path) -> None:
    """Error then recovery (a rejected upload, Segment with no set, heading 400), Save of
    what Segment showed, duplicates refused, the Library's select + delete + undo by clicks,
    Align seeing the new crops without a reload and turning a whole sequence, then undo;
    recipe preview of the editor's unsaved text. Prints the click-to-result times."""
    frames = recording(tmp_path / "recording")
    project = tmp_path / "project"
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"<html>not an image</html>")
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()

        # A rejected upload: one line in the status, no internal path, no error badge.
        _fill(page, "frames-set-name", "bad")
        page.locator("#frames-files input[type=file]").set_input_files([str(fake)])
        page.locator("#frames-files").get_by_text("fake", exact=True).first.wait_for()
        _timed(page, "rejected upload", "#frames-add", "#frames-status", "cannot decode")
        message = page.locator("#frames-status").inner_text()
        assert "fake.png: cannot decode" in message
        assert ".cache" not in message
        _no_error_badges(page)
        _upload(page, "empty", frames["empty"])  # recovery: the next action replaces it
        assert "cannot decode" not in page.locator("#frames-status").inner_text()
        _upload(page, "moving", frames["moving"])

        # Segment with no set chosen, then a heading out of range, then the real run.
        _timed(page, "segment without sets", "#auto-run", "#auto-status", "must not be empty")
        _no_error_badges(page)
        _pick(page, "auto-background", "empty")
        _pick(page, "auto-frames", "moving")
        _fill(page, "auto-type", "sphero")
        _fill(page, "auto-identity", "red")
        _fill(page, "auto-heading", "400")
        _timed(page, "heading 400", "#auto-run", "#auto-status", "must be in [0, 360)")
        _fill(page, "auto-heading", "30")
        _timed(page, "segment", "#auto-run", "#auto-status", "2 of 4 frames ok")
        page.wait_for_function(
            "document.querySelectorAll('#auto-crops .thumbnail-item').length === 2"
        )
        _shot(page, tmp_path, "workbench-auto-crop")
        _timed(page, "save crops", "#auto-save", "#auto-status", "Saved 2 crops")
        _timed(page, "save again", "#auto-save", "#auto-status", "2 not saved again")
        ids = [r.id for r in CropLibrary.open(project / "library").records]
        assert len(ids) == 2

        # Library: the new crops are there; click a tile, delete it, undo.
        start = time.perf_counter()
        page.get_by_role("tab", name="Library").click()
        _tiles(page, 2)
        print(f"[browser] library tab shows the saved crops: {time.perf_counter() - start:.2f} s")
        start = time.perf_counter()
        page.locator("#library-gallery .thumbnail-item").first.click()
        _wait_text(page, "#library-count", "1 selected")
        print(f"[browser] select a tile: {time.perf_counter() - start:.2f} s")
        _shot(page, tmp_path, "workbench-library")
        _timed(page, "delete selected", "#library-delete", "#library-status", "Deleted 1 crops")
        _tiles(page, 1)
        assert [r.id for r in CropLibrary.open(project / "library").records] == ids[1:]
        _timed(page, "undo delete", "#library-undo", "#library-status", "Undone: delete of 1")
        _tiles(page, 2)
        assert [r.id for r in CropLibrary.open(project / "library").records] == ids

        # Align: no reload needed; turn the whole sequence by +15 degrees, then undo.
        page.get_by_role("tab", name="Align headings").click()
        # The view kept the crop it showed while ids[0] was deleted (ids[1]); pick ids[0].
        _wait_text(page, "#align-info", ids[1])
        _pick(page, "align-crop", ids[0])
        _wait_text(page, "#align-info", ids[0])
        page.locator("#align-heading").get_by_role("button").first.wait_for(state="attached")
        page.get_by_role("button", name="+15°").click()
        page.wait_for_function(
            "Number(document.querySelector('#align-heading input[type=number]').value) === 15"
        )
        page.locator("#align-scope").get_by_text("its sequence").click()
        _timed(page, "align a sequence", "#align-save", "#align-status", "1 more crops")
        library = CropLibrary.open(project / "library")
        assert [library.get(i).source_heading_deg for i in ids] == [45.0, 45.0]
        assert library.reviewed_ids() == set(ids)
        _shot(page, tmp_path, "workbench-align")
        _timed(page, "undo align", "#align-undo", "#align-status", "Undone: reviewed mark")
        library = CropLibrary.open(project / "library")
        assert [library.get(i).source_heading_deg for i in ids] == [30.0, 30.0]

        # Recipe: the template, previewed before any Save.
        page.get_by_role("tab", name="Recipe and preview").click()
        page.locator("#recipe-template").click()
        page.locator("#recipe-yaml").get_by_text("sphero").first.wait_for()
        _timed(page, "preview unsaved recipe", "#recipe-preview", "#recipe-status", "written")
        assert not list((project / "recipes").glob("*.yaml"))
        page.locator("#recipe-sheet img").first.wait_for()
        _shot(page, tmp_path, "workbench-recipe")
        _no_error_badges(page)


def test_several_robots_per_frame_in_a_browser(page: Any, tmp_path: Path) -> None:
    """Segment a frame holding three robots of two kinds (robots per frame 3), pick robot 2
    by clicking its close-up and the others from the dropdown, give each its type,
    identity and heading, Assign, Save; the library holds the three with those labels.
    Prints the click-to-result times."""
    empty, paths, rendered = multi_recording(tmp_path / "multi")
    project = tmp_path / "project"
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "empty", empty)
        _upload(page, "three", paths[:1])
        _pick(page, "auto-background", "empty")
        _pick(page, "auto-frames", "three")
        _fill(page, "auto-type", "ball")
        _fill(page, "auto-identity", "red")
        _pick(page, "auto-robots", "3")
        _timed(page, "segment 3 robots", "#auto-run", "#auto-status", "3 robots in 1 frames")
        _wait_text(page, "#auto-gallery", "3 robots (#1, #2, #3)")
        page.wait_for_function(
            "document.querySelectorAll('#auto-zoom .thumbnail-item').length === 3"
        )
        # Numbered top to bottom: #1 the red ball (y 60), #2 the quad (y 110), #3 the blue
        # ball (y 185); the library check below matches each crop to the scene by its box.
        wanted = {1: MULTI_ROBOTS[0][0], 2: MULTI_ROBOTS[0][2], 3: MULTI_ROBOTS[0][1]}
        start = time.perf_counter()
        page.locator("#auto-zoom .thumbnail-item").nth(1).click()
        _wait_text(page, "#auto-robot-status", "Robot #2 (multi_000.png, ok)")
        print(f"[browser] click a close-up to pick robot 2: {time.perf_counter() - start:.2f} s")
        assert (
            page.locator("#auto-blob-type input, #auto-blob-type textarea").first.input_value()
            == "ball"
        )
        for number in (2, 1, 3):
            if number != 2:
                start = time.perf_counter()
                _pick(page, "auto-blob", f"#{number} multi_000.png")
                _wait_text(page, "#auto-robot-status", f"Robot #{number} (multi_000.png, ok)")
                print(f"[browser] pick robot {number}: {time.perf_counter() - start:.2f} s")
            kind, who, _, heading, _ = wanted[number]
            _fill(page, "auto-blob-type", kind)
            _fill(page, "auto-blob-identity", who)
            _fill(page, "auto-blob-heading", f"{heading:g}")
            _timed(
                page, f"assign robot {number}", "#auto-assign", "#auto-robot-status",
                f"Robot #{number} (multi_000.png): {kind}/{who} at {heading:g}°",
            )  # fmt: skip
        _wait_text(page, "#auto-robot-status", "3 of 3 robots assigned")
        page.wait_for_function(
            "document.querySelectorAll('#auto-crops .thumbnail-item').length === 3"
        )
        _wait_text(page, "#auto-robot-table", "quad")
        _timed(page, "save 3 robots", "#auto-save", "#auto-status", "Saved 3 crops")
        _no_error_badges(page)
    library = CropLibrary.open(project / "library")
    got = set()
    for record in library.records:
        x, y, w, h = record.source_box
        inside = [
            robot
            for robot in MULTI_ROBOTS[0]
            if x <= robot[4][0] < x + w and y <= robot[4][1] < y + h
        ]
        assert len(inside) == 1
        kind, who, _, heading, _ = inside[0]
        assert (record.robot_type, record.identity) == (kind, who)
        assert record.source_heading_deg == pytest.approx(heading)
        got.add((kind, who))
    assert got == {("ball", "red"), ("ball", "blue"), ("quad", "A")}
    assert len(library.records) == 3
    mask = np.asarray(cv2.imread(str(project / "masks" / "three" / "multi_000.png"), 0)) > 0
    truth = rendered[0].silhouette
    assert (mask & truth).sum() / (mask | truth).sum() > 0.9


def _status_change(page: Any, before: str, start: str) -> str:
    """Wait until the Auto crop status line differs from ``before`` and starts with
    ``start``; its text."""
    page.wait_for_function(
        "([old, start]) => { const t = document.querySelector('#auto-robot-status').innerText;"
        " return t !== old && t.startsWith(start); }",
        arg=[before, start],
    )
    return _wait_text(page, "#auto-robot-status", start)


def _picture_ready(page: Any) -> None:
    page.wait_for_function(
        "() => { const i = document.querySelector('#auto-pick-frame img');"
        " return i && i.complete && i.naturalWidth > 0; }"
    )


def _click_robot(page: Any, centre: tuple[float, float], frame: str) -> int:
    """Click frame point ``centre`` (px of the 320x240 frame) on the picking picture; wait
    for the pick; print the time; return the picked robot's number."""
    _picture_ready(page)
    natural = page.evaluate("document.querySelector('#auto-pick-frame img').naturalWidth")
    before = page.locator("#auto-robot-status").inner_text()
    start = time.perf_counter()
    _click_picture(page, "#auto-pick-frame", np.asarray(centre) * natural / 320.0)
    line = _status_change(page, before, "Robot #")
    elapsed = time.perf_counter() - start
    found = re.match(r"Robot #(\d+) \(([^,]+), ok\)", line)
    assert found is not None, line
    assert found.group(2) == frame, line
    print(f"[browser] click robot #{found.group(1)} on the frame: {elapsed:.2f} s")
    _picture_ready(page)
    return int(found.group(1))


def test_click_on_the_frame_and_assign_all_in_a_browser(page: Any, tmp_path: Path) -> None:
    """Two frames of three robots (robots per frame 3). Frame 0: each robot picked by a
    click on it in the frame picture, labelled, Assign; Save. Frame 1 (picked by its
    tile): the quad by a click, Suggest for its type, Assign; then Assign all gives both
    balls ball/red with headings by registration, and the blue one is corrected; Save.
    The library's labels are checked against the rendered scene. Prints the times."""
    empty, paths, rendered = multi_recording(tmp_path / "multi")
    project = tmp_path / "project"
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "empty", empty)
        _upload(page, "two", paths)
        _pick(page, "auto-background", "empty")
        _pick(page, "auto-frames", "two")
        _fill(page, "auto-type", "ball")
        _fill(page, "auto-identity", "red")
        _pick(page, "auto-robots", "3")
        _timed(page, "segment 2 frames", "#auto-run", "#auto-status", "6 robots in 2 frames")
        # Two frames: too few to take the smallest robot from them (3 needed), the default.
        status = page.locator("#auto-status").inner_text()
        assert "Smallest robot 20 px (automatic: the default)" in status

        # Frame 0: click each robot on the frame picture, give it its labels, Assign.
        for kind, who, _, heading, centre in MULTI_ROBOTS[0]:
            number = _click_robot(page, centre, "multi_000.png")
            _fill(page, "auto-blob-type", kind)
            _fill(page, "auto-blob-identity", who)
            _fill(page, "auto-blob-heading", f"{heading:g}")
            _timed(
                page, f"assign robot {number}", "#auto-assign", "#auto-robot-status",
                f"Robot #{number} (multi_000.png): {kind}/{who} at {heading:g}°",
            )  # fmt: skip
        _timed(page, "save frame 0", "#auto-save", "#auto-status", "Saved 3 crops")

        # Frame 1: its tile in the frames gallery shows it for picking.
        before = page.locator("#auto-robot-status").inner_text()
        start = time.perf_counter()
        page.locator("#auto-gallery .thumbnail-item").nth(1).click()
        _status_change(page, before, "Robot #")
        print(f"[browser] click frame 1's tile: {time.perf_counter() - start:.2f} s")
        kind, who, _, heading, centre = MULTI_ROBOTS[1][2]
        number = _click_robot(page, centre, "multi_001.png")
        _fill(page, "auto-blob-type", kind)
        _fill(page, "auto-blob-identity", who)
        _timed(
            page, "suggest for the quad", "#auto-suggest", "#auto-robot-status",
            f"Robot #{number} as quad/A: heading",
        )  # fmt: skip
        _timed(page, "assign the quad", "#auto-assign", "#auto-robot-status", "quad/A at")
        # Assign all with no identity: one line in the panel, no pop-up; the next replaces it.
        _fill(page, "auto-blob-type", "ball")
        _fill(page, "auto-blob-identity", "")
        _timed(
            page, "assign all refused", "#auto-assign-all", "#auto-robot-status",
            "Problem: robot identity: must not be empty",
        )  # fmt: skip
        _no_error_badges(page)
        _fill(page, "auto-blob-identity", "red")
        page.locator("#auto-assign-scope").get_by_text("the picked robot's frame").click()
        _timed(
            page, "assign all", "#auto-assign-all", "#auto-robot-status",
            "Assigned 2 robots of multi_001.png as ball/red",
        )  # fmt: skip
        assert "(headings by registration)" in page.locator("#auto-robot-status").inner_text()
        page.wait_for_function(
            "document.querySelectorAll('#auto-crops .thumbnail-item').length === 6"
        )
        _picture_ready(page)
        # The tile click opened the frames gallery's large preview: close it for the shot.
        page.locator("#auto-gallery button[aria-label='Close']").first.click()
        page.locator("#auto-gallery .grid-wrap").wait_for()
        _shot(page, tmp_path, "workbench-auto-crop-multi")
        # The blue ball got ball/red: pick it by a click, correct its identity, Assign.
        number = _click_robot(page, MULTI_ROBOTS[1][1][4], "multi_001.png")
        assert "assigned" in page.locator("#auto-robot-status").inner_text()
        _fill(page, "auto-blob-identity", "blue")
        _timed(page, "re-assign as blue", "#auto-assign", "#auto-robot-status", "ball/blue at")
        _timed(page, "save frame 1", "#auto-save", "#auto-status", "3 not saved again")
        _no_error_badges(page)
    library = CropLibrary.open(project / "library")
    assert len(library.records) == 6
    found = multi_labels_match(library, rendered, exact={0})
    assert found == {(f, j) for f in range(2) for j in range(3)}


# -- the Manual mask painter -----------------------------------------------------------------


def _view(page: Any) -> dict[str, float]:
    return dict(page.evaluate("window.robcomposePainter.view()"))


def _screen(page: Any, fx: float, fy: float) -> tuple[float, float]:
    """Page coordinates of frame point (fx, fy) (pixel-corner frame) in the painter now."""
    v = _view(page)
    box = page.locator("#manual-painter canvas").bounding_box()
    return box["x"] + (fx - v["ox"]) * v["s"], box["y"] + (fy - v["oy"]) * v["s"]


def _shown_rgb(page: Any, fx: float, fy: float) -> tuple[int, int, int]:
    """The colour the canvas shows at frame point (fx, fy) (read from the canvas itself)."""
    v = _view(page)
    rgb = page.evaluate(
        "([u, v]) => { const c = document.querySelector('#manual-painter canvas');"
        " const k = c.width / c.clientWidth;"
        " return Array.from(c.getContext('2d').getImageData(Math.floor(u * k),"
        " Math.floor(v * k), 1, 1).data.slice(0, 3)); }",
        [(fx - v["ox"]) * v["s"], (fy - v["oy"]) * v["s"]],
    )
    return int(rgb[0]), int(rgb[1]), int(rgb[2])


def _load_painter(page: Any, set_name: str) -> float:
    _pick(page, "manual-frames", set_name)
    page.evaluate(
        "() => { const r = document.querySelector('#manual-painter .rp-root');"
        " if (r) delete r.dataset.token; }"
    )
    start = time.perf_counter()
    page.locator("#manual-load").click()
    page.wait_for_function(
        "(t) => (document.querySelector('#manual-painter .rp-root')?.dataset.token || '')"
        ".startsWith(t)",
        arg=f"{set_name}/",
    )
    elapsed = time.perf_counter() - start
    print(f"[browser] load the frame into the painter: {elapsed:.2f} s")
    page.locator("#manual-painter canvas").scroll_into_view_if_needed()
    return elapsed


def _strokes(page: Any) -> int:
    return int(_view(page)["strokes"])


def _stroke(page: Any, points: list[tuple[float, float]]) -> tuple[float, float]:
    """Drag through frame points ``points``. Returns the seconds from the press, and from
    the release, to the canvas showing the finished stroke (the drag itself is as slow as
    the test driver sends pointer moves: about 4 per segment)."""
    before = _strokes(page)
    screen = [_screen(page, x, y) for x, y in points]
    start = time.perf_counter()
    page.mouse.move(*screen[0])
    page.mouse.down()
    for u, v in screen[1:]:
        page.mouse.move(u, v, steps=4)
    released = time.perf_counter()
    page.mouse.up()
    page.wait_for_function("(n) => window.robcomposePainter.view().strokes > n", arg=before)
    end = time.perf_counter()
    return end - start, end - released


def _painted(page: Any) -> np.ndarray:
    """The painter's mask as the server gets it (payload(): an RGBA PNG data URL)."""
    payload = json.loads(page.evaluate("window.robcomposePainter.payload()"))
    raw = base64.b64decode(payload["mask"].split(",", 1)[1])
    return cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)[..., 2] > 127


def _capsule(shape: tuple[int, int], a: tuple[float, float], b: tuple[float, float], r: float):
    """Pixels whose centre lies within ``r`` of the segment a-b (what a brush drag paints)."""
    yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]] + 0.5
    p = np.stack([xx, yy], -1)
    d = np.subtract(b, a)
    t = np.clip(((p - a) @ d) / float(d @ d), 0.0, 1.0)
    return np.linalg.norm(p - (np.asarray(a) + t[..., None] * d), axis=-1) <= r


def test_paint_with_zoom_lasso_and_grabcut_in_a_browser(page: Any, tmp_path: Path) -> None:
    """The painter on a 160x120 frame whose robot is a 25 px disc at (80, 60): wheel zoom
    about the cursor, pan past the frame's edge, a brush stroke shown within a second and
    landing on the frame pixels under the pointer, a lasso fill, undo, GrabCut from the
    rough strokes, apply and save. Prints the click-to-result times."""
    frames = recording(tmp_path / "recording")
    project = tmp_path / "project"
    truth = (
        scene()
        .render([RobotSpec("small", 120.0, (80.0, 60.0))], np.random.default_rng(0))
        .silhouette
    )
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "still", frames["still"])
        page.get_by_role("tab", name="Manual mask").click()
        _load_painter(page, "still")
        v0 = _view(page)
        assert (v0["W"], v0["H"]) == (160, 120)
        # The canvas shows the frame itself: the robot's blue at its centre, floor beside it.
        r, g, b = _shown_rgb(page, 80.5, 60.5)
        assert b > r + 60, (r, g, b)

        # Wheel zoom at the robot: the frame point under the cursor stays under it.
        u, v = _screen(page, 80.0, 60.0)
        page.mouse.move(u, v)
        start = time.perf_counter()
        page.mouse.wheel(0, -400)
        page.wait_for_function("(s) => window.robcomposePainter.view().s > s * 1.5", arg=v0["s"])
        print(f"[browser] wheel zoom: {time.perf_counter() - start:.2f} s")
        v1 = _view(page)
        box = page.locator("#manual-painter canvas").bounding_box()
        assert abs(v1["ox"] + (u - box["x"]) / v1["s"] - 80.0) < 0.05
        assert abs(v1["oy"] + (v - box["y"]) / v1["s"] - 60.0) < 0.05
        assert _shown_rgb(page, 80.5, 60.5) == (r, g, b)  # the same pixel, now larger
        print(f"[browser] zoom {v0['s'] * 100:.0f} % -> {v1['s'] * 100:.0f} %")

        # A brush stroke across the robot: shown within a second, on the pixels aimed at.
        floor_rgb = _shown_rgb(page, 80.5, 60.5)
        elapsed, after_release = _stroke(page, [(74.0, 60.0), (86.0, 60.0)])
        print(
            f"[browser] brush stroke shown: {elapsed:.2f} s from press to result,"
            f" {after_release:.2f} s from release"
        )
        assert elapsed < 1.0
        tinted = _shown_rgb(page, 80.5, 60.5)
        assert tinted[0] > floor_rgb[0] + 40, (floor_rgb, tinted)  # magenta over blue
        radius = float(page.locator("#manual-painter .rp-size").input_value()) / 2
        expected = _capsule((120, 160), (74.0, 60.0), (86.0, 60.0), radius)
        stroke = _painted(page)
        overlap = (stroke & expected).sum() / (stroke | expected).sum()
        assert overlap > 0.85, overlap
        _shot(page, tmp_path, "workbench-manual-mask")

        # Pan with the right button, past the frame's left edge (not clamped).
        before = _view(page)
        u, v = _screen(page, 80.0, 60.0)
        page.mouse.move(u, v)
        page.mouse.down(button="right")
        page.mouse.move(u + 450, v, steps=5)
        page.mouse.up(button="right")
        after = _view(page)
        assert abs((before["ox"] - after["ox"]) * after["s"] - 450) < 1.0
        assert after["ox"] < 0  # the frame's left edge is now inside the canvas
        page.locator("#manual-painter [data-act=robot]").click()

        # Lasso round the robot (a 16 px circle): everything inside is added.
        page.locator("#manual-painter [data-tool=lasso]").click()
        ring = [(80 + 16 * np.cos(t), 60 + 16 * np.sin(t)) for t in np.linspace(0, 2 * np.pi, 25)]
        elapsed, after_release = _stroke(page, ring)
        print(
            f"[browser] lasso fill shown: {after_release:.2f} s from release to result"
            f" (the 24-segment drag: {elapsed:.2f} s from press)"
        )
        assert after_release < 1.0
        lasso = _painted(page)
        assert lasso[truth].all()
        assert abs(lasso.sum() - np.pi * 16**2) < 0.08 * np.pi * 16**2
        page.locator("#manual-painter [data-act=undo]").click()
        assert np.array_equal(_painted(page), stroke)
        page.locator("#manual-painter [data-act=redo]").click()
        assert np.array_equal(_painted(page), lasso)

        # GrabCut from the rough lasso (a floor ring around the robot).
        rough_iou = (lasso & truth).sum() / (lasso | truth).sum()
        strokes = _strokes(page)
        _timed(page, "refine edges (GrabCut)", "#manual-refine", "#manual-status", "Refined")
        page.wait_for_function("(n) => window.robcomposePainter.view().strokes > n", arg=strokes)
        refined = _painted(page)
        refined_iou = (refined & truth).sum() / (refined | truth).sum()
        print(f"[browser] GrabCut IoU with the truth {rough_iou:.3f} -> {refined_iou:.3f}")
        assert rough_iou < 0.7
        assert refined_iou > 0.9
        _shot(page, tmp_path, "workbench-manual-refined")

        _fill(page, "manual-type", "sphero")
        _fill(page, "manual-identity", "blue")
        _fill(page, "manual-heading", "120")
        _timed(page, "apply to all frames", "#manual-apply", "#manual-status", "1 of 3 frames")
        written = cv2.imread(str(project / "masks" / "still" / "manual_mask.png"), 0) > 0
        assert np.array_equal(written, refined)
        _timed(page, "save crops", "#manual-save", "#manual-status", "Saved 2 crops")
        _no_error_badges(page)


def test_refine_then_leave_out_the_cast_shadow_in_a_browser(page: Any, tmp_path: Path) -> None:
    """A 100-px X-frame whose cast shadow touches its dark rotors (480x360): a box around
    robot and shadow, Refine (GrabCut keeps the shadow; the status line says so), then Leave
    out cast shadow. The painted mask is checked against the rendered silhouette; prints
    the click-to-result times."""
    shot = Scene(size=(480, 360), seed=3).render(
        [RobotSpec("medium", 30.0, (240.0, 180.0))], np.random.default_rng(4)
    )
    folder = tmp_path / "frames"
    folder.mkdir()
    paths = []
    for k in range(2):
        paths.append(folder / f"shadow_{k:03d}.png")
        cv2.imwrite(str(paths[-1]), shot.image)
    truth, shadow = shot.silhouette, shot.shadow
    ys, xs = np.nonzero(truth | shadow)
    with served_app(tmp_path / "project") as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "shadowed", paths)
        page.get_by_role("tab", name="Manual mask").click()
        _load_painter(page, "shadowed")
        page.locator("#manual-painter [data-tool=box]").click()
        corners = [(xs.min() - 8.0, ys.min() - 8.0), (xs.max() + 9.0, ys.max() + 9.0)]
        screen = [_screen(page, x, y) for x, y in corners]
        page.mouse.move(*screen[0])
        page.mouse.down()
        page.mouse.move(*screen[1], steps=6)
        page.mouse.up()
        _timed(page, "refine edges from a box", "#manual-refine", "#manual-status", "Refined")
        assert "look like a cast shadow" in page.locator("#manual-status").inner_text()
        page.wait_for_function("() => window.robcomposePainter.view().painted > 0")
        refined = _painted(page)
        assert (refined & shadow).sum() > 0.3 * shadow.sum()  # GrabCut kept the shadow
        strokes = _strokes(page)
        _timed(page, "leave out cast shadow", "#manual-shadow", "#manual-status", "Left out")
        page.wait_for_function("(n) => window.robcomposePainter.view().strokes > n", arg=strokes)
        cleaned = _painted(page)
        before = (refined & truth).sum() / (refined | truth).sum()
        after = (cleaned & truth).sum() / (cleaned | truth).sum()
        print(f"[browser] IoU with the truth: GrabCut {before:.3f}, shadow left out {after:.3f}")
        assert after > 0.95
        assert (cleaned & shadow).sum() <= 0.02 * shadow.sum()
        _shot(page, tmp_path, "workbench-manual-shadow")
        page.locator("#manual-painter [data-act=undo]").click()
        assert np.array_equal(_painted(page), refined)  # Undo brings the shadow back
        _no_error_badges(page)


def test_paint_on_a_full_size_frame_in_a_browser(page: Any, tmp_path: Path) -> None:
    """A 1600x1200 frame with a 25 px robot at (800, 600): wheel-zoom onto it, one brush
    stroke shown within a second, Refine and Apply at full size. Prints the times."""
    big = Scene(size=(1600, 1200), seed=5, noise_sigma=1.5)
    shot = big.render([RobotSpec("small", 0.0, (800.0, 600.0))], np.random.default_rng(1))
    folder = tmp_path / "frames"
    folder.mkdir()
    paths = []
    for k in range(2):
        path = folder / f"big_{k:03d}.jpg"
        cv2.imwrite(str(path), shot.image, [cv2.IMWRITE_JPEG_QUALITY, 90])
        paths.append(path)
    project = tmp_path / "project"
    with served_app(project) as url:
        page.goto(url)
        page.locator("#frames-add").wait_for()
        _upload(page, "big", paths)
        page.get_by_role("tab", name="Manual mask").click()
        _load_painter(page, "big")
        assert (_view(page)["W"], _view(page)["H"]) == (1600, 1200)
        start = time.perf_counter()
        steps = 0
        while _view(page)["s"] < 6 and steps < 12:  # the robot is 15 screen px: wheel in
            page.mouse.move(*_screen(page, 800.0, 600.0))
            page.mouse.wheel(0, -300)
            page.wait_for_timeout(50)
            steps += 1
        print(f"[browser] {steps} wheel steps onto the robot: {time.perf_counter() - start:.2f} s")
        v = _view(page)
        print(f"[browser] full-size frame shown at {v['s'] * 100:.0f} %")
        assert v["s"] >= 6
        elapsed, after_release = _stroke(page, [(792.0, 600.0), (808.0, 600.0)])
        print(
            f"[browser] brush stroke on a 1600x1200 frame shown: {elapsed:.2f} s from press,"
            f" {after_release:.2f} s from release"
        )
        assert elapsed < 1.0
        _shot(page, tmp_path, "workbench-manual-full-size")
        _timed(page, "refine edges, 1600x1200", "#manual-refine", "#manual-status", "Refined")
        refined = _painted(page)
        truth = shot.silhouette
        overlap = (refined & truth).sum() / (refined | truth).sum()
        print(f"[browser] GrabCut IoU at full size: {overlap:.3f}")
        assert overlap > 0.85
        _fill(page, "manual-type", "sphero")
        _fill(page, "manual-identity", "red")
        _timed(page, "apply, 1600x1200", "#manual-apply", "#manual-status", "0 of 2 frames")
        written = cv2.imread(str(project / "masks" / "big" / "manual_mask.png"), 0) > 0
        assert np.array_equal(written, refined)
