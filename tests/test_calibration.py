"""robcompose.compose.calibration: the fit from marks, the marks' parsing and its errors, the
check grid and the saved file, without the workbench.

The floor is the code-drawn checkerboard of ``calib_board`` (known tilted homography
``H_TRUE``); the marks are its corners as OpenCV's corner finder measures them in the drawn
image, not as the code under test would compute them.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from calib_board import H_TRUE, SQUARE_CM, draw_board, grid_cm, map_h

from robcompose.compose.calibration import (
    CalibrationError,
    CollinearMarks,
    FloorNotGiven,
    Mark,
    MarkValueError,
    TooFewMarks,
    calibration_file_text,
    draw_fit,
    error_report,
    fit_marks,
    parse_marks,
    parse_point_pair,
    read_marked_points,
)
from robcompose.compose.camera import camera_homography
from robcompose.errors import InputError, RecipeError
from robcompose.realism import CameraSpec

INNER = (7, 5)  # inner corners of the 8 x 6 board
SPREAD = [(0, 0), (6, 0), (6, 4), (0, 4), (2, 1), (4, 3)]  # (column, row) of inner corners


def _measured_marks() -> list[Mark]:
    """The board's inner corners found by OpenCV in the drawn image (pixel-corner frame),
    paired with their floor cm."""
    image = cv2.cvtColor(draw_board((400, 300), H_TRUE), cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCornersSB(image, INNER, flags=cv2.CALIB_CB_ACCURACY)
    assert found
    got = corners.reshape(-1, 2) + 0.5  # OpenCV's pixel-centre frame -> pixel corners
    floor = [
        (SQUARE_CM * (i + 1), SQUARE_CM * (j + 1)) for j in range(INNER[1]) for i in range(INNER[0])
    ]
    if np.abs(got - map_h(H_TRUE, np.array(floor))).max() > 2.0:
        got = got[::-1]  # the finder's order may start at the other end of the board
    marks = [Mark(float(u), float(v), x, y) for (u, v), (x, y) in zip(got, floor, strict=True)]
    # Six spread over the board, no three on one line (the fit refuses any such three).
    return [marks[j * INNER[0] + i] for i, j in SPREAD]


def test_fit_from_measured_corners_recovers_the_drawn_homography() -> None:
    marks = _measured_marks()
    fit = fit_marks(marks)
    grid = grid_cm()  # every board corner, the outer ones never marked
    assert np.abs(map_h(fit.h, grid) - map_h(H_TRUE, grid)).max() < 0.3
    assert len(fit.errors) == len(marks)
    assert max(fit.errors) < 0.3  # the finder's own sub-pixel error
    assert error_report(fit).startswith("reprojection error, px: max 0.")
    assert "off: check" not in error_report(fit)


def test_a_mistyped_mark_is_named_in_the_report() -> None:
    marks = _measured_marks()
    marks[4] = Mark(marks[4].u, marks[4].v, (marks[4].x_cm or 0.0) + 5.0, marks[4].y_cm)
    report = error_report(fit_marks(marks))
    assert "; point #5 is " in report
    assert report.endswith("px off: check its u, v and X, Y")


def test_bad_marks_raise_errors_naming_the_mark() -> None:
    rows: list[list[object]] = [
        [62.0, 48.0, 0.0, 0.0],
        [None, None, None, None],  # an empty row keeps its number
        [338.0, "abc", 80.0, 0.0],
    ]
    with pytest.raises(MarkValueError) as err:
        parse_marks(rows)
    assert str(err.value) == "point #3 v (px): not a number: 'abc'"
    assert (err.value.marks, err.value.field) == ((2,), "v (px)")
    with pytest.raises(MarkValueError) as err:
        parse_marks([[1.0, 2.0], ["", " ", 3.0, 4.0]])
    assert str(err.value) == "point #2: u and v (image px) must both be given"
    assert err.value.marks == (1,)
    with pytest.raises(MarkValueError, match=r"point #1 X \(cm\): must be finite"):
        parse_marks([[1.0, 2.0, float("inf"), 0.0]])
    # Empty (None, blank, NaN) cells read as not given; numbers as text are numbers.
    assert parse_marks([["1.5", 2, float("nan"), ""]]) == [Mark(1.5, 2.0, None, None)]

    four = [Mark(62.0, 48.0, 0.0, 0.0), Mark(338.0, 35.0, 80.0, 0.0)]
    four += [Mark(371.0, 262.0), Mark(30.0, 247.0, 0.0, 60.0)]
    with pytest.raises(FloorNotGiven) as floor_err:
        fit_marks(four)
    assert (floor_err.value.marks, floor_err.value.where) == ((2,), "point #3")
    with pytest.raises(TooFewMarks) as few:
        fit_marks(four[:2])
    assert few.value.count == 2
    assert str(few.value) == "points: need at least 4 point pairs, got 2"
    # Marks #2, #3, #4 on one image line (their floor points are not): the image side.
    on_line = [Mark(0.0, 0.0, 0.0, 0.0), Mark(10.0, 10.0, 50.0, 0.0)]
    on_line += [Mark(20.0, 20.0, 50.0, 50.0), Mark(30.0, 30.0, 0.0, 50.0)]
    with pytest.raises(CollinearMarks) as line:
        fit_marks(on_line)
    assert (line.value.side, line.value.marks) == ("image", (0, 1, 2))
    assert isinstance(line.value, CalibrationError)
    assert isinstance(line.value, InputError)  # a one-line user error where not caught


def test_point_pairs_parse_and_recipe_points_keep_their_messages() -> None:
    assert parse_point_pair("1.5,2=30,-4") == Mark(1.5, 2.0, 30.0, -4.0)
    for text in ("1,2=3", "a,b=c,d", "1,2,3=4,5"):
        with pytest.raises(MarkValueError, match="expected U,V=X,Y"):
            parse_point_pair(text)
    with pytest.raises(MarkValueError, match="finite"):
        parse_point_pair("nan,1=2,3")
    collinear = [((0, 0), (0, 0)), ((1, 1), (1, 1)), ((2, 2), (2, 2)), ((0, 5), (0, 5))]
    spec = CameraSpec.model_validate({"points": collinear, "height_cm": 200})
    with pytest.raises(RecipeError) as err:
        camera_homography(spec, where="backgrounds.0.camera")
    assert str(err.value) == "backgrounds.0.camera.points: floor points 0, 1, 2 are collinear"


def test_check_grid_lines_lie_on_the_board_lines() -> None:
    """On a blank picture, every green pixel lies within 1.5 px of a true board line
    (through H_TRUE), and each board line is drawn; the same on a picture shrunk by 1/2."""
    fit = fit_marks(_measured_marks())
    for s in (1.0, 0.5):
        size = (round(400 * s), round(300 * s))
        blank = np.zeros((size[1], size[0], 3), np.uint8)
        drawn = draw_fit(blank, fit, SQUARE_CM, (s, s))
        green = (drawn[..., 1] > 60) & (drawn[..., 2] < drawn[..., 1])
        ys, xs = np.nonzero(green)
        pixels = np.c_[xs + 0.5, ys + 0.5]
        # Dense samples along every true board line (10 to 70 cm: the marks' span).
        t = np.linspace(10.0, 70.0, 241)
        lines = [np.c_[np.full_like(t, x), np.linspace(10.0, 50.0, 241)] for x in range(10, 80, 10)]
        lines += [np.c_[t, np.full_like(t, y)] for y in range(10, 60, 10)]
        truth = np.concatenate([map_h(H_TRUE, line) for line in lines]) * s
        dist = np.sqrt(((pixels[:, None, :] - truth[None, :, :]) ** 2).sum(-1))
        red = drawn[..., 2] > 60  # the rings at the marks, drawn over the grid
        assert np.quantile(dist.min(axis=1)[~red[ys, xs]], 0.99) < 1.5  # on the true lines
        assert np.quantile(dist.min(axis=0), 0.9) < 1.0  # and along all of them
        # A square's middle is not on a line.
        cx, cy = map_h(H_TRUE, np.array([[45.0, 35.0]]))[0] * s
        assert not green[int(cy) - 1 : int(cy) + 2, int(cx) - 1 : int(cx) + 2].any()


def test_saved_file_round_trips_and_holds_a_recipe_camera(tmp_path: Path) -> None:
    marks = _measured_marks()
    fit = fit_marks(marks)
    text = calibration_file_text(fit, 250.0, "uploads/calibration/lab.png")
    assert text.startswith("# Camera calibration of uploads/calibration/lab.png")
    path = tmp_path / "lab.yaml"
    path.write_text(text)
    assert read_marked_points(path) == marks  # exactly, not rounded
    camera = yaml.safe_load(text)["camera"]
    assert camera["height_cm"] == 250.0
    assert np.allclose(np.asarray(camera["homography"]), fit.h, rtol=1e-9, atol=1e-12)
    spec = CameraSpec.model_validate(camera)
    assert np.allclose(camera_homography(spec, where="c"), fit.h, rtol=1e-9, atol=1e-12)
    path.write_text("camera: {}\n")
    with pytest.raises(InputError) as err:
        read_marked_points(path, where="calibration/lab.yaml")
    assert str(err.value).startswith("calibration/lab.yaml: has no readable marked_points")
