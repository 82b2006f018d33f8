"""The workbench's Calibrate camera view through gradio_client, against ``robcompose app``.

The backgrounds are code-drawn: a 10 cm checkerboard on the floor, warped into the image by a
known tilted homography ``H_TRUE`` (floor cm -> image px, pixel-corner frame). Clicks are
sent as the browser sends them (the select event with gradio's ``index``); the fitted
homography is compared with ``H_TRUE`` (never with the code's own formulas), the saved file
is loaded into a recipe and validated with its assets.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

pytest.importorskip("gradio")
gradio_client = pytest.importorskip("gradio_client")

from app_harness import served_app  # noqa: E402
from calib_board import (  # noqa: E402
    CORNERS_CM,
    CORNERS_PX,
    H_TRUE,
    draw_board,
    grid_cm,
    map_h,
)

from robcompose.crops.library import CropLibrary, NewCrop  # noqa: E402
from robcompose.recipe import load_recipe  # noqa: E402

Client = gradio_client.Client
handle_file = gradio_client.handle_file

HEADERS = ["#", "u (px)", "v (px)", "X (cm)", "Y (cm)"]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Path, Path]]:
    base = tmp_path_factory.mktemp("calib")
    board = base / "lab_floor.png"
    cv2.imwrite(str(board), draw_board((400, 300), H_TRUE))
    project = base / "project"
    with served_app(project) as url:
        client = Client(url, verbose=False, download_files=str(base / "downloads"))
        yield client, project, board


def _table(rows: list[list[Any]]) -> dict[str, Any]:
    return {"headers": HEADERS, "data": rows, "metadata": None}


def _rows(table: Any) -> list[list[Any]]:
    return [list(r) for r in (table["data"] if isinstance(table, dict) else table)]


def _image(value: Any) -> np.ndarray:
    return cv2.imread(str(value["path"] if isinstance(value, dict) else value))


def _select(client: Any, api_name: str, index: list[int], *inputs: Any) -> Any:
    """A select event (a click on a picture) with the ``event_data`` the browser sends:
    ``index`` in the sent picture's pixels. Sent as ``gradio.load`` forwards it."""
    fn_index = next(i for i, e in client.endpoints.items() if e.api_name == api_name)
    call = client.endpoints[fn_index].make_end_to_end_fn(client.new_helper(fn_index))
    return call(*inputs, event_data={"index": index, "value": None})


def _click(client: Any, set_name: str, frame: str, rows: list[list[Any]], x: int, y: int) -> Any:
    """A click on the background picture at sent pixel ``(x, y)``."""
    return _select(client, "/calibrate_click", [x, y], set_name, frame, _table(rows))


def _fit(client: Any, set_name: str, frame: str, rows: list[list[Any]], height: Any = None) -> Any:
    """Fit with a 10 cm grid step: ``(report line, check picture, camera block YAML)``."""
    out = client.predict(set_name, frame, _table(rows), height, 10.0, api_name="/calibrate_fit")
    return out[:3]


def _problem(line: str) -> str:
    """The text of a status line's error (it starts with the view's problem marker)."""
    assert line.startswith("**Problem:** "), line
    assert ".cache" not in line, line  # never an internal upload path
    return line.removeprefix("**Problem:** ")


def _mark_centre(shown: np.ndarray, x: float, y: float, r: int) -> tuple[float, float]:
    """Centroid (pixel-corner frame) of the yellow mark pixels within ``r`` of ``(x, y)``."""
    c, k = int(np.floor(x)), int(np.floor(y))
    window = shown[k - r : k + r + 1, c - r : c + r + 1].astype(int)
    yellow = (window[..., 2] > 200) & (window[..., 1] > 180) & (window[..., 0] < 90)
    ys, xs = np.nonzero(yellow)
    return float(xs.mean() + 0.5 + c - r), float(ys.mean() + 0.5 + k - r)


def _near(mask: np.ndarray, u: float, v: float, r: int = 1) -> bool:
    """Any ``mask`` pixel within ``r`` pixels of the pixel holding corner-frame ``(u, v)``."""
    c, k = int(np.floor(u)), int(np.floor(v))
    return bool(mask[k - r : k + r + 1, c - r : c + r + 1].any())


def _homography(block: str) -> np.ndarray:
    return np.asarray(yaml.safe_load(block)["camera"]["homography"], np.float64)


def test_test_board_corners_are_where_h_true_puts_them(tmp_path: Path) -> None:
    """The drawn image itself: OpenCV's corner finder sees the inner corners at H_TRUE."""
    image = cv2.cvtColor(draw_board((400, 300), H_TRUE), cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCornersSB(image, (7, 5), flags=cv2.CALIB_CB_ACCURACY)
    assert found
    inner = np.array([(x, y) for y in range(10, 60, 10) for x in range(10, 80, 10)], float)
    truth = map_h(H_TRUE, inner)
    got = corners.reshape(-1, 2) + 0.5  # OpenCV's pixel-centre frame -> pixel corners
    # The finder's order may start at either end of the board.
    d = min(np.abs(got - truth).max(), np.abs(got[::-1] - truth).max())
    assert d < 0.3


def test_clicks_fit_the_true_homography_and_save_a_recipe_camera(
    served: tuple[Any, Path, Path],
) -> None:
    client, project, board = served
    client.predict(handle_file(board), api_name="/calibrate_upload")
    assert (project / "uploads" / "calibration" / "lab_floor.png").read_bytes() == (
        board.read_bytes()
    )
    picture, _, info = client.predict(
        "calibration", "lab_floor.png", _table([]), None, api_name="/calibrate_show"
    )
    assert "400x300 px" in info
    assert np.array_equal(_image(picture), cv2.imread(str(board)))  # no marks yet, full size

    rows: list[list[Any]] = []
    for x, y in CORNERS_PX:
        rows, picture, _, _, line, *_ = _click(
            client, "calibration", "lab_floor.png", rows, int(x), int(y)
        )
        rows = _rows(rows)
        assert line.startswith(f"Point #{len(rows)} at"), line
    assert [r[0] for r in rows] == [1, 2, 3, 4]
    assert [(r[1], r[2]) for r in rows] == CORNERS_PX  # a 400x300 picture is sent as is
    # The marks are drawn where clicked: the cross and ring around each point (the number
    # sits further out, up and right) are centred on it.
    shown = _image(picture)
    for x, y in CORNERS_PX:
        cx, cy = _mark_centre(shown, x, y, 5)
        assert abs(cx - x) < 0.5
        assert abs(cy - y) < 0.5

    # An error is one line in the Fit status line (no pop-up); the Fit after it replaces it.
    report, check, block = _fit(client, "calibration", "lab_floor.png", rows)
    assert _problem(report).startswith("point #1: type its floor X and Y")
    for row, (x_cm, y_cm) in zip(rows, CORNERS_CM, strict=True):
        row[3], row[4] = x_cm, y_cm
    report, check, block = _fit(client, "calibration", "lab_floor.png", rows, 250.0)
    h = _homography(block)
    assert yaml.safe_load(block)["camera"]["height_cm"] == 250
    grid = grid_cm()
    assert np.abs(map_h(h, grid) - map_h(H_TRUE, grid)).max() < 0.5
    assert report.startswith("reprojection error, px: max 0.000")
    # The check image's green grid runs along the board's true lines.
    green = _image(check)
    line = green[..., 1].astype(int) - green[..., 2].astype(int) > 60
    along = map_h(H_TRUE, np.array([[40.0, y] for y in np.linspace(5.0, 55.0, 11)]))
    assert all(_near(line, u, v) for u, v in along)
    assert not _near(line, *map_h(H_TRUE, np.array([[45.0, 35.0]]))[0])  # a square's middle

    status, saved_block, _ = client.predict(
        "calibration", "lab_floor.png", _table(rows), 250.0, False, api_name="/calibrate_save"
    )
    assert saved_block == block
    saved = project / "calibration" / "lab_floor.yaml"
    assert "Saved `calibration/lab_floor.yaml`" in status
    text = saved.read_text()
    assert block in text  # the file holds the block shown in the view
    again, *_ = client.predict(
        "calibration", "lab_floor.png", _table(rows), 250.0, False, api_name="/calibrate_save"
    )
    assert "unchanged" in again

    # The saved camera block makes a recipe that validates with its assets.
    CropLibrary.open(project / "library", create=True).add(
        [
            NewCrop(
                rgba=np.full((12, 20, 4), 255, np.uint8),
                robot_type="sphero",
                identity="red",
                method="manual",
                source_frame="synthetic.png",
                source_box=(0, 0, 20, 12),
                source_heading_deg=0.0,
            )
        ]
    )
    camera = yaml.safe_load(text)["camera"]
    recipe = {
        "seed": 0,
        "count": 2,
        "image_size": [400, 300],
        "library": "../library",
        "backgrounds": [{"name": "lab", "path": "../uploads/calibration", "camera": camera}],
        "robot_types": {"sphero": {"size_px": [20, 24], "physical": {"size_cm": [7, 8]}}},
        "exports": ["coco"],
    }
    path = project / "recipes" / "calibrated.yaml"
    path.write_text(yaml.safe_dump(recipe))
    loaded = load_recipe(path)
    assert loaded.backgrounds[0].camera is not None
    assert np.allclose(np.asarray(loaded.backgrounds[0].camera.homography), h)

    # Load saved points restores the table.
    restored, *_ = client.predict("calibration", "lab_floor.png", api_name="/calibrate_load")
    assert _rows(restored) == rows

    # A different calibration is not written over the saved one without "overwrite".
    moved = [list(r) for r in rows]
    moved[0][1] += 1.0
    refused, *_ = client.predict(
        "calibration", "lab_floor.png", _table(moved), 250.0, False, api_name="/calibrate_save"
    )
    assert _problem(refused).startswith("calibration/lab_floor.yaml: exists with another")
    assert saved.read_text() == text
    client.predict(
        "calibration", "lab_floor.png", _table(moved), 250.0, True, api_name="/calibrate_save"
    )
    assert saved.read_text() != text


def test_zoom_clicks_and_typed_values_reach_sub_pixel(served: tuple[Any, Path, Path]) -> None:
    """Clicks on the picture land on whole pixels; a click on the x10 zoom moves the point to
    a tenth of a pixel, typed u, v are taken as given; six points fit by least squares."""
    client, project, board = served
    client.predict(handle_file(board), api_name="/calibrate_upload")  # the same file: reused
    assert [p.name for p in (project / "uploads" / "calibration").iterdir()] == ["lab_floor.png"]
    floor = np.array(
        [(10.0, 10.0), (70.0, 10.0), (70.0, 50.0), (10.0, 50.0), (40.0, 20.0), (30.0, 45.0)]
    )
    truth = map_h(H_TRUE, floor)
    rows: list[list[Any]] = []
    for u, v in truth:
        rows, _, zoom, focus, *_ = _click(
            client, "calibration", "lab_floor.png", rows, round(u), round(v)
        )
        rows = _rows(rows)
        assert focus == len(rows)  # the zoom follows the newest point
    for row, (u, v), (x_cm, y_cm) in zip(rows, truth, floor, strict=True):
        assert abs(row[1] - u) <= 0.5
        assert abs(row[2] - v) <= 0.5
        row[3], row[4] = x_cm, y_cm

    # The zoom on point #6: 40x40 background pixels around its pixel, each a 10x10 block.
    background = cv2.imread(str(board))
    picture = _image(zoom)
    assert picture.shape == (400, 400, 3)
    x0, y0 = int(np.floor(rows[5][1])) - 20, int(np.floor(rows[5][2])) - 20
    for i, j in ((0, 0), (3, 35), (37, 2), (39, 39)):  # blocks away from the drawn cross
        assert (
            picture[10 * j : 10 * j + 10, 10 * i : 10 * i + 10] == background[y0 + j, x0 + i]
        ).all()

    # Points #1-#3 refined by a click on their zoom at the true corner (to a zoom pixel).
    for k in (1, 2, 3):
        zoomed, _ = client.predict(
            "calibration", "lab_floor.png", _table(rows), k, api_name="/calibrate_zoom"
        )
        assert _image(zoomed).shape == (400, 400, 3)
        x0, y0 = int(np.floor(rows[k - 1][1])) - 20, int(np.floor(rows[k - 1][2])) - 20
        u, v = truth[k - 1]
        index = [round((u - x0) * 10), round((v - y0) * 10)]
        rows, _, _, focus, *_ = _select(
            client, "/calibrate_zoom_click", index, "calibration", "lab_floor.png", _table(rows), k
        )
        rows = _rows(rows)
        assert focus == k
        assert abs(rows[k - 1][1] - u) <= 0.05
        assert abs(rows[k - 1][2] - v) <= 0.05
    # Points #4-#6 typed exactly.
    for row, (u, v) in list(zip(rows, truth, strict=True))[3:]:
        row[1], row[2] = float(u), float(v)
    picture, *_ = client.predict(
        "calibration", "lab_floor.png", _table(rows), None, api_name="/calibrate_edit"
    )
    for u, v in truth[3:]:  # the marks follow the typed values
        cx, cy = _mark_centre(_image(picture), u, v, 5)
        assert abs(cx - u) < 0.5
        assert abs(cy - v) < 0.5
    report, _, block = _fit(client, "calibration", "lab_floor.png", rows)
    assert float(report.split("max ")[1].split(",")[0]) < 0.1
    grid = grid_cm()
    assert np.abs(map_h(_homography(block), grid) - map_h(H_TRUE, grid)).max() < 0.1
    assert "height_cm" not in block  # no height typed: the block has none (saving needs it)
    refused, *_ = client.predict(
        "calibration", "lab_floor.png", _table(rows), None, False, api_name="/calibrate_save"
    )
    assert _problem(refused).startswith("camera height (cm): is required")
    undone, *_ = client.predict(
        "calibration", "lab_floor.png", _table(rows), 6, api_name="/calibrate_undo"
    )
    assert np.allclose(np.array(_rows(undone), float), np.array(rows[:-1], float), atol=5e-4)
    cleared, *_ = client.predict("calibration", "lab_floor.png", api_name="/calibrate_clear")
    assert _rows(cleared) == []


def test_scaled_picture_maps_clicks_to_the_backgrounds_pixels(
    served: tuple[Any, Path, Path],
) -> None:
    """A 2000x1500 background is sent at 1600x1200: a click's index scales by 1.25."""
    client, project, _ = served
    big_h = np.diag([5.0, 5.0, 1.0]) @ H_TRUE
    folder = project / "uploads" / "big"
    folder.mkdir(parents=True)
    cv2.imwrite(str(folder / "wide.png"), draw_board((2000, 1500), big_h))
    picture, _, info = client.predict(
        "big", "wide.png", _table([]), None, api_name="/calibrate_show"
    )
    assert _image(picture).shape == (1200, 1600, 3)
    assert "2000x1500 px (sent at 80%" in info
    rows, picture, *_ = _click(client, "big", "wide.png", [], 800, 333)
    assert _rows(rows) == [[1, 1000.0, 416.25, None, None]]
    cx, cy = _mark_centre(_image(picture), 800.0, 333.0, 12)
    assert abs(cx - 800.0) < 0.5
    assert abs(cy - 333.0) < 0.5


def test_too_few_and_collinear_points_are_one_line_errors(
    served: tuple[Any, Path, Path],
) -> None:
    client, _, board = served
    client.predict(handle_file(board), api_name="/calibrate_upload")
    three = [[1, 62.0, 48.0, 0.0, 0.0], [2, 338.0, 35.0, 80.0, 0.0], [3, 371.0, 262.0, 80, 60]]
    report = _fit(client, "calibration", "lab_floor.png", three)[0]
    assert _problem(report) == "points: need at least 4 points, got 3: click more floor marks"
    collinear = [*three[:2], [3, 200.0, 41.5, 40.0, 0.0], [4, 30.0, 247.0, 0.0, 60.0]]
    report = _fit(client, "calibration", "lab_floor.png", collinear)[0]
    assert _problem(report) == (
        "points: floor points #1, #2, #3 lie on one line: mark points spread over the floor"
    )
    bad = [*three, [4, 30.0, "abc", 0.0, 60.0]]
    report = _fit(client, "calibration", "lab_floor.png", bad)[0]
    assert _problem(report) == "point #4 v (px): not a number: 'abc'"
    # The same bad cell typed in the table: the points line says it.
    line = client.predict(
        "calibration", "lab_floor.png", _table(bad), None, api_name="/calibrate_edit"
    )[2]
    assert _problem(line) == "point #4 v (px): not a number: 'abc'"


def test_bad_upload_and_missing_background_are_one_line_errors(
    served: tuple[Any, Path, Path], tmp_path: Path
) -> None:
    client, project, _ = served
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"<html>not an image</html>")
    *_, box, info = client.predict(handle_file(fake), api_name="/calibrate_upload")
    # The file as the user named it, no upload path; the refused file leaves the box.
    assert _problem(info).startswith("fake.png: cannot decode")
    assert box is None
    assert not (project / "uploads" / "calibration" / "fake.png").exists()
    info = client.predict("calibration", "gone.png", _table([]), None, api_name="/calibrate_show")[
        2
    ]
    assert _problem(info) == "background calibration/gone.png: no such frame in the set"
    info = client.predict("x/..", "a.png", _table([]), None, api_name="/calibrate_show")[2]
    assert _problem(info).startswith("background set 'x/..': must be a plain name")
    # No saved points for this background: the points line says so; a click replaces it.
    (project / "uploads" / "uncalibrated").mkdir(parents=True)
    cv2.imwrite(str(project / "uploads" / "uncalibrated" / "b.png"), draw_board((400, 300), H_TRUE))
    line = client.predict("uncalibrated", "b.png", api_name="/calibrate_load")[4]
    assert _problem(line) == "calibration/b.yaml: no saved calibration for this background"
    line = _click(client, "uncalibrated", "b.png", [], 62, 48)[4]
    assert line == "Point #1 at (62.0, 48.0) px: type its floor X, Y (cm) in the table."


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
ARENA = REALDATA / "overhead-kilobots" / "utils_images_test.png"


@pytest.mark.skipif(not ARENA.is_file(), reason="needs ../shared/realdata (overhead-kilobots)")
def test_real_overhead_photo_clicks_and_zoom(served: tuple[Any, Path, Path]) -> None:
    """The real 1920x1080 arena photo: sent at 1600x900 (x 5/6), a click's index maps back by
    1.2 on both axes, and the zoom shows the photo's own pixels around the point."""
    client, project, _ = served
    # Over the test server's 2 MiB upload limit: placed in the project folder directly.
    (project / "uploads" / "arena").mkdir(parents=True)
    shutil.copyfile(ARENA, project / "uploads" / "arena" / ARENA.name)
    picture, zoom, info = client.predict(
        "arena", ARENA.name, _table([]), None, api_name="/calibrate_show"
    )
    assert "1920x1080 px (sent at 83%" in info
    assert _image(picture).shape == (900, 1600, 3)
    assert zoom is None  # no point yet
    rows, _, zoom, focus, *_ = _click(client, "arena", ARENA.name, [], 1001, 457)
    assert _rows(rows) == [[1, 1201.2, 548.4, None, None]]
    assert focus == 1
    photo = cv2.imread(str(ARENA))
    x0, y0 = 1201 - 20, 548 - 20
    shown = _image(zoom)
    for i, j in ((0, 0), (5, 33), (39, 1)):
        block = shown[10 * j : 10 * j + 10, 10 * i : 10 * i + 10]
        assert (block == photo[y0 + j, x0 + i]).all()
