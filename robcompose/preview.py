"""Drawing labels on frames and contact sheets of a recipe's first images.

Public and plain, for ``robcompose preview`` and the web app: BGR uint8 arrays in and out.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from robcompose.compose.compositor import Compositor
from robcompose.geometry import heading_to_vector
from robcompose.images import Image
from robcompose.preflight import check_recipe
from robcompose.recipe import Recipe
from robcompose.records import Sample

_PALETTE = (
    (60, 220, 60),
    (40, 160, 255),
    (255, 120, 40),
    (200, 60, 220),
    (40, 230, 230),
    (230, 230, 40),
)


def draw_annotations(frame: Image, sample: Sample, categories: tuple[str, ...] = ()) -> Image:
    """A copy of ``frame`` (BGR ``(H, W, 3)``) with, per instance: its visible box, a
    ``type/identity`` label, and a heading arrow from the box centre along
    ``geometry.heading_to_vector`` (length: half the box's longer side). Colours follow the
    type's position in ``categories`` (or first appearance)."""
    out = frame.copy()
    order = list(categories)
    thick = max(1, round(min(out.shape[:2]) / 300))
    for inst in sample.instances:
        if inst.robot_type not in order:
            order.append(inst.robot_type)
        colour = _PALETTE[order.index(inst.robot_type) % len(_PALETTE)]
        x, y, w, h = inst.bbox
        p0 = (round(x), round(y))
        p1 = (round(x + w) - 1, round(y + h) - 1)
        cv2.rectangle(out, p0, p1, colour, thick, cv2.LINE_AA)
        cx, cy = x + w / 2.0, y + h / 2.0
        dx, dy = heading_to_vector(inst.heading_deg)
        length = max(w, h) / 2.0
        tip = (round(cx + dx * length), round(cy + dy * length))
        cv2.arrowedLine(
            out, (round(cx), round(cy)), tip, (0, 0, 255), thick + 1, cv2.LINE_AA, tipLength=0.3
        )
        text = f"{inst.robot_type}/{inst.identity} {inst.heading_deg:.0f}"
        scale = 0.4 * thick
        (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        ty = p0[1] - 3 if p0[1] - th - 3 >= 0 else p1[1] + th + 3
        cv2.rectangle(out, (p0[0], ty - th - 2), (p0[0] + tw + 2, ty + base - 1), (0, 0, 0), -1)
        cv2.putText(
            out, text, (p0[0] + 1, ty - 1), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA
        )
    return out


def tile(images: list[Image], *, columns: int = 4, tile_width: int = 480) -> Image:
    """Lay out BGR images in a grid, each scaled to ``tile_width`` (aspect of the first)."""
    if not images:
        raise ValueError("no images to tile")
    h0, w0 = images[0].shape[:2]
    tw, th = tile_width, max(1, round(tile_width * h0 / w0))
    cols = max(1, min(columns, len(images)))
    rows = math.ceil(len(images) / cols)
    sheet = np.full((rows * th + (rows + 1) * 4, cols * tw + (cols + 1) * 4, 3), 32, np.uint8)
    for k, image in enumerate(images):
        r, c = divmod(k, cols)
        y, x = 4 + r * (th + 4), 4 + c * (tw + 4)
        sheet[y : y + th, x : x + tw] = cv2.resize(image, (tw, th), interpolation=cv2.INTER_AREA)
    return sheet


def contact_sheet(
    recipe: Recipe, count: int = 16, *, start: int = 0, columns: int = 4, tile_width: int = 480
) -> Image:
    """Images ``start .. start+count-1`` of ``recipe`` rendered as in a run, annotated, and
    tiled into one BGR sheet. Runs the same pre-flight checks as a run first."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    check_recipe(recipe)
    compositor = Compositor(recipe)
    categories = tuple(recipe.robot_types)
    frames = []
    for i in range(start, start + count):
        frame, sample, _ = compositor.render(i)
        frames.append(draw_annotations(frame, sample, categories))
    return tile(frames, columns=columns, tile_width=tile_width)
