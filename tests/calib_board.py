"""A code-drawn floor for the calibration tests: a 10 cm checkerboard seen by a tilted camera.

``H_TRUE`` maps floor cm -> image px (pixel-corner frame, CONVENTIONS.md) of a 400x300 image;
the board's outer corners land on whole pixels (``CORNERS_PX``), its inner corners between.
"""

from __future__ import annotations

import cv2
import numpy as np

BOARD_CM = (80.0, 60.0)  # the checkerboard's floor extent, 10 cm squares
SQUARE_CM = 10.0
# The board's outer corners land on whole pixels of a 400x300 image: a tilted view.
CORNERS_CM = [(0.0, 0.0), (80.0, 0.0), (80.0, 60.0), (0.0, 60.0)]
CORNERS_PX = [(62.0, 48.0), (338.0, 35.0), (371.0, 262.0), (30.0, 247.0)]
H_TRUE = cv2.getPerspectiveTransform(np.float32(CORNERS_CM), np.float32(CORNERS_PX)).astype(
    np.float64
)


def map_h(h: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``(N, 2)`` floor cm -> ``(N, 2)`` image px through ``h``."""
    p = np.c_[points, np.ones(len(points))] @ h.T
    return p[:, :2] / p[:, 2:]


def grid_cm() -> np.ndarray:
    """Every checkerboard corner, floor cm, ``(63, 2)``."""
    xs = np.arange(0.0, BOARD_CM[0] + 1e-9, SQUARE_CM)
    ys = np.arange(0.0, BOARD_CM[1] + 1e-9, SQUARE_CM)
    return np.array([(x, y) for y in ys for x in xs])


def draw_board(size: tuple[int, int], h: np.ndarray, px_per_cm: int = 8) -> np.ndarray:
    """BGR ``(H, W, 3)``: a grey floor with the checkerboard seen through ``h``.

    The board is drawn at ``px_per_cm`` in its own image, whose pixel-corner point ``b`` is
    floor ``b / px_per_cm`` cm; OpenCV's warp works on pixel centres, so the warp matrix is
    ``C H S^-1 C^-1`` with ``S`` the cm -> board-corner scale and ``C`` the half-pixel shift.
    """
    w_b, h_b = int(BOARD_CM[0] * px_per_cm), int(BOARD_CM[1] * px_per_cm)
    yy, xx = np.mgrid[0:h_b, 0:w_b]
    square = int(SQUARE_CM * px_per_cm)
    board = np.where((yy // square + xx // square) % 2 == 0, 235, 25).astype(np.uint8)
    board = cv2.cvtColor(board, cv2.COLOR_GRAY2BGR)
    shift = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    scale = np.diag([float(px_per_cm), float(px_per_cm), 1.0])
    m = shift @ h @ np.linalg.inv(scale) @ np.linalg.inv(shift)
    out = np.full((size[1], size[0], 3), 128, np.uint8)
    return cv2.warpPerspective(
        board, m, size, dst=out, flags=cv2.INTER_AREA, borderMode=cv2.BORDER_TRANSPARENT
    )
