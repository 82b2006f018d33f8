"""Floor calibration: the floor homography fitted from marked points, with the marks' parsing,
the reprojection report, the check grid and the recipe's camera block as YAML.

One code path for ``robcompose calibrate`` (typed ``U,V=X,Y`` pairs), the workbench's
Calibrate camera view (clicked marks) and a recipe's ``camera.points``
(:func:`robcompose.compose.camera.camera_homography`).

Frames: a mark is an image point ``(u, v)`` in pixels, pixel-corner frame of CONVENTIONS.md,
of the background as stored, and its floor point ``(X, Y)`` in centimetres in the floor
frame the user marked. The fitted ``H`` (3x3) maps floor cm -> image px.

Errors are :class:`CalibrationError` subclasses carrying the marks at fault (0-based indices
in ``marks``), so every front end words them without parsing messages. Their one-line text
names one mark as ``point #k`` (k from 1) and the set as ``points``; the collinear message
keeps the 0-based indices of a recipe's ``points`` list, as it always read.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import yaml
from numpy.typing import NDArray

from robcompose.errors import InputError
from robcompose.geometry import homography_points

Matrix = NDArray[np.float64]

MIN_MARKS = 4
"""Marks a floor homography needs (eight unknowns, two equations per mark)."""

FIELDS = ("u (px)", "v (px)", "X (cm)", "Y (cm)")
"""A mark's four values, as errors name them: image px, then floor cm."""


class CalibrationError(InputError):
    """Marks that give no floor homography, or a mark that cannot be read.

    ``marks``: 0-based indices of the marks at fault in the order given (empty when the set
    as a whole is at fault). ``where`` is ``point #k`` (k = index + 1) for one mark,
    ``points`` for the set; front ends re-word it with their own names for marks.
    """

    def __init__(self, message: str, *, marks: Sequence[int] = (), where: str | None = None):
        super().__init__(message, where=where)
        self.marks = tuple(marks)


class MarkValueError(CalibrationError):
    """One value of one mark is unusable: ``field`` (one of :data:`FIELDS`), or the mark as a
    whole when None."""

    def __init__(self, message: str, *, mark: int | None, field: str | None = None):
        where = None if mark is None else f"point #{mark + 1}"
        if where is not None and field is not None:
            where += f" {field}"
        super().__init__(message, marks=() if mark is None else (mark,), where=where)
        self.field = field


class FloorNotGiven(CalibrationError):
    """A mark without its floor position (clicked, its X and Y not typed yet)."""

    def __init__(self, mark: int):
        super().__init__("type its floor X and Y (cm)", marks=(mark,), where=f"point #{mark + 1}")


class TooFewMarks(CalibrationError):
    """Fewer than :data:`MIN_MARKS` marks (``count`` given)."""

    def __init__(self, count: int):
        super().__init__(f"need at least {MIN_MARKS} point pairs, got {count}", where="points")
        self.count = count


class CollinearMarks(CalibrationError):
    """Three marks on one line, on the floor or in the image (``side``)."""

    def __init__(self, side: Literal["floor", "image"], marks: tuple[int, int, int]):
        ids = ", ".join(str(i) for i in marks)
        super().__init__(f"{side} points {ids} are collinear", marks=marks, where="points")
        self.side = side


@dataclass(frozen=True)
class Mark:
    """One marked point: image pixel ``(u, v)`` (pixel-corner frame, float) and its floor
    position ``(x_cm, y_cm)``, None until known."""

    u: float
    v: float
    x_cm: float | None = None
    y_cm: float | None = None


@dataclass(frozen=True)
class Fit:
    """A fitted floor homography ``h`` (3x3, floor cm -> image px) over ``marks`` (each with
    its floor position) and each mark's reprojection error in image px."""

    h: Matrix
    marks: tuple[Mark, ...]
    errors: tuple[float, ...]

    @property
    def image_px(self) -> list[tuple[float, float]]:
        return [(m.u, m.v) for m in self.marks]

    @property
    def floor_cm(self) -> list[tuple[float, float]]:
        return [(float(m.x_cm or 0.0), float(m.y_cm or 0.0)) for m in self.marks]

    @property
    def floor_span_cm(self) -> float:
        """The longer side of the marks' floor bounding box, cm."""
        xs, ys = zip(*self.floor_cm, strict=True)
        return max(max(xs) - min(xs), max(ys) - min(ys))


# -- fitting ------------------------------------------------------------------------------------


def _apply(h: Matrix, point: tuple[float, float]) -> tuple[float, float]:
    """One floor point through ``h`` to image px."""
    u, v = homography_points(h, point)
    return float(u), float(v)


def homography_from_points(
    image_px: Sequence[tuple[float, float]], floor_cm: Sequence[tuple[float, float]]
) -> Matrix:
    """3x3 floor cm -> image px from >= 4 point pairs (least squares for more than four).
    Raises :class:`TooFewMarks`, :class:`CollinearMarks` (three collinear or repeated) or
    :class:`CalibrationError` (no invertible homography)."""
    src = np.asarray(floor_cm, np.float64).reshape(-1, 2)
    dst = np.asarray(image_px, np.float64).reshape(-1, 2)
    if len(src) < MIN_MARKS or len(src) != len(dst):
        raise TooFewMarks(len(src))
    sides: tuple[tuple[NDArray[np.float64], Literal["floor", "image"]], ...] = (
        (src, "floor"),
        (dst, "image"),
    )
    for pts, side in sides:
        for i in range(len(pts)):
            for j in range(i + 1, len(pts)):
                for k in range(j + 1, len(pts)):
                    a, b, c = pts[i], pts[j], pts[k]
                    cross = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
                    scale = max(np.ptp(pts[:, 0]), np.ptp(pts[:, 1]), 1e-9) ** 2
                    if abs(cross) < 1e-6 * scale:
                        raise CollinearMarks(side, (i, j, k))
    h, _ = cv2.findHomography(src, dst, 0)
    if h is None or not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-12:
        raise CalibrationError("the points give no invertible homography", where="points")
    return np.asarray(h / h[2, 2], np.float64)


def reprojection_errors(
    h: Matrix, image_px: Sequence[tuple[float, float]], floor_cm: Sequence[tuple[float, float]]
) -> list[float]:
    """Per pair, the distance in image px between the marked point and ``H(floor point)``."""
    out = []
    for (u, v), floor in zip(image_px, floor_cm, strict=True):
        pu, pv = _apply(h, floor)
        out.append(math.hypot(pu - u, pv - v))
    return out


def fit_marks(marks: Sequence[Mark]) -> Fit:
    """Fit floor cm -> image px over ``marks`` (>= :data:`MIN_MARKS`, each with its floor
    position). Raises :class:`FloorNotGiven` for the first mark without one, else as
    :func:`homography_from_points`."""
    for k, m in enumerate(marks):
        if m.x_cm is None or m.y_cm is None:
            raise FloorNotGiven(k)
    if len(marks) < MIN_MARKS:
        raise TooFewMarks(len(marks))
    image_px = [(m.u, m.v) for m in marks]
    floor_cm = [(float(m.x_cm or 0.0), float(m.y_cm or 0.0)) for m in marks]
    h = homography_from_points(image_px, floor_cm)
    return Fit(h, tuple(marks), tuple(reprojection_errors(h, image_px, floor_cm)))


# -- parsing marks ------------------------------------------------------------------------------


def parse_point_pair(text: str) -> Mark:
    """``"u,v=X,Y"`` (image px = floor cm) -> its mark; :class:`MarkValueError` if malformed
    (its ``where`` left to the caller, which knows the pair's number)."""
    try:
        left, right = text.split("=")
        u, v = (float(t) for t in left.split(","))
        x, y = (float(t) for t in right.split(","))
    except ValueError:
        raise MarkValueError(
            f"expected U,V=X,Y (image px = floor cm), got {text!r}", mark=None
        ) from None
    if not all(math.isfinite(t) for t in (u, v, x, y)):
        raise MarkValueError(f"point pair must be finite numbers, got {text!r}", mark=None)
    return Mark(u, v, x, y)


def _cell(value: Any, mark: int, field: str) -> float | None:
    """A typed value as a finite float; None for an empty one (None, blank text, NaN)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise MarkValueError(f"not a number: {value!r}", mark=mark, field=field) from None
    if math.isnan(number):
        return None
    if not math.isfinite(number):
        raise MarkValueError(f"must be finite, got {value!r}", mark=mark, field=field)
    return number


def parse_marks(rows: Iterable[Sequence[Any]]) -> list[Mark]:
    """Rows of typed values ``[u, v, X, Y]`` (numbers or text; missing trailing values and
    empty ones are None) as marks. Wholly empty rows are skipped but keep their number: row
    ``k`` (from 0) is ``point #k+1`` in errors. :class:`MarkValueError` names the mark and
    the field."""
    marks: list[Mark] = []
    for k, row in enumerate(rows):
        cells = [*list(row)[:4], None, None, None, None][:4]
        values = [_cell(cell, k, field) for cell, field in zip(cells, FIELDS, strict=True)]
        if all(v is None for v in values):
            continue
        u, v, x, y = values
        if u is None or v is None:
            raise MarkValueError("u and v (image px) must both be given", mark=k)
        marks.append(Mark(u, v, x, y))
    return marks


# -- reporting and drawing ----------------------------------------------------------------------


def reprojection_summary(errors: Sequence[float]) -> str:
    """One line of :func:`reprojection_errors` (image px): the max, then each point's."""
    return f"reprojection error, px: max {max(errors):.3f}, per point: " + ", ".join(
        f"{e:.3f}" for e in errors
    )


BAD_MARK_PX = 2.0
"""A mark reprojecting further than this (image px) is named in :func:`error_report`."""


def error_report(fit: Fit) -> str:
    """:func:`reprojection_summary` plus, when the worst mark is over :data:`BAD_MARK_PX`
    off, a hint naming it (a mistyped or misclicked point)."""
    line = reprojection_summary(fit.errors)
    worst = int(np.argmax(fit.errors))
    if fit.errors[worst] > BAD_MARK_PX:
        line += f"; point #{worst + 1} is {fit.errors[worst]:.1f} px off: check its u, v and X, Y"
    return line


def draw_floor_grid(
    image: NDArray[np.uint8],
    h: Matrix,
    floor_cm: Sequence[tuple[float, float]],
    image_px: Sequence[tuple[float, float]],
    step_cm: float,
) -> NDArray[np.uint8]:
    """A copy of ``image`` (BGR) with the floor grid every ``step_cm`` over the marked
    points' floor span (green) and the marked points (red rings) drawn on it."""
    out = image.copy()
    xs = [p[0] for p in floor_cm]
    ys = [p[1] for p in floor_cm]
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)

    def seg(a: tuple[float, float], b: tuple[float, float]) -> None:
        pa, pb = _apply(h, a), _apply(h, b)
        # OpenCV draws in pixel-centre coordinates: corner-frame p is p - 0.5 there.
        cv2.line(
            out,
            (round((pa[0] - 0.5) * 16), round((pa[1] - 0.5) * 16)),
            (round((pb[0] - 0.5) * 16), round((pb[1] - 0.5) * 16)),
            (0, 220, 0),
            1,
            cv2.LINE_AA,
            shift=4,
        )

    n_x = math.floor((x1 - x0) / step_cm) + 1
    n_y = math.floor((y1 - y0) / step_cm) + 1
    for i in range(n_x):
        seg((x0 + i * step_cm, y0), (x0 + i * step_cm, y1))
    for j in range(n_y):
        seg((x0, y0 + j * step_cm), (x1, y0 + j * step_cm))
    for u, v in image_px:
        centre = (round((u - 0.5) * 16), round((v - 0.5) * 16))
        cv2.circle(out, centre, 6 * 16, (0, 0, 255), 2, cv2.LINE_AA, shift=4)
    return out


def draw_fit(
    image: NDArray[np.uint8],
    fit: Fit,
    step_cm: float,
    scale: tuple[float, float] = (1.0, 1.0),
) -> NDArray[np.uint8]:
    """The check picture: :func:`draw_floor_grid` of ``fit`` on ``image`` (BGR), which is the
    background resized by ``scale`` (sx, sy). Drawn through the homography composed with the
    resize (a resize maps pixel corners to corners: a diagonal scale), so the lines stay one
    pixel wide in a shrunk picture."""
    sx, sy = scale
    h = np.diag([sx, sy, 1.0]) @ fit.h
    points = [(u * sx, v * sy) for u, v in fit.image_px]
    return np.ascontiguousarray(draw_floor_grid(image, h, fit.floor_cm, points, step_cm))


# -- YAML ---------------------------------------------------------------------------------------

CAMERA_COMMENT = "# backgrounds[].camera of a recipe; homography: floor cm -> image px"


def _rounded(value: float) -> float:
    """``value`` to 10 significant digits: a readable block, far below a pixel."""
    return float(f"{value:.10g}")


def camera_block_yaml(h: Matrix, height_cm: float | None) -> str:
    """The recipe's camera block (``backgrounds[].camera``) for the floor cm -> image px
    homography ``h`` (3x3, rows to 10 significant digits) and the camera height over the
    floor (cm; omitted when None): a comment line, then ``camera:`` with ``homography`` and
    ``height_cm``, as YAML text ending in a newline. What ``robcompose calibrate`` prints and
    the workbench shows and saves."""
    camera: dict[str, Any] = {
        "homography": [[_rounded(v) for v in row] for row in np.asarray(h, np.float64).tolist()]
    }
    if height_cm is not None:
        camera["height_cm"] = _rounded(height_cm)
    # default_flow_style=None: each homography row on one line, [a, b, c].
    body = yaml.safe_dump({"camera": camera}, default_flow_style=None, sort_keys=False)
    return f"{CAMERA_COMMENT}\n{body}"


def calibration_file_text(fit: Fit, height_cm: float | None, source: str) -> str:
    """A saved calibration: comments naming the background ``source``, the
    :func:`camera_block_yaml`, then ``marked_points`` (each mark as ``[[u, v], [X, Y]]``,
    image px and floor cm as given), which :func:`read_marked_points` reads back."""
    points = [[[m.u, m.v], [m.x_cm, m.y_cm]] for m in fit.marks]
    return (
        f"# Camera calibration of {source} (robcompose workbench).\n"
        "# Put the camera block under backgrounds[].camera of a recipe whose images come from\n"
        "# this camera; marked_points ([[u, v], [X, Y]]: image px, floor cm) is for the\n"
        "# workbench's Load saved points and is not part of a recipe.\n"
        + camera_block_yaml(fit.h, height_cm)
        + yaml.safe_dump({"marked_points": points}, default_flow_style=None, sort_keys=False)
    )


def read_marked_points(path: Path, *, where: str | None = None) -> list[Mark]:
    """The ``marked_points`` of a saved calibration file; InputError naming ``where`` (the
    path if None) when it cannot be read or has none."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
        pairs = data["marked_points"]
        return [Mark(float(u), float(v), float(x), float(y)) for (u, v), (x, y) in pairs]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError, ValueError):
        raise InputError(
            "has no readable marked_points list of [[u, v], [X, Y]]", where=where or path
        ) from None
