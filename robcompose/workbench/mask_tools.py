"""Mask kernels behind the Manual mask painter: GrabCut refinement of a rough mask or box,
the painter's wire format (PNG data URLs) and the view window around a robot.

Pure numpy/OpenCV, no gradio, so they are tested directly. Masks are bool ``(H, W)`` in the
frame's pixels; boxes are ``[x, y, w, h]`` in pixels (pixel-corner frame, CONVENTIONS.md).
"""

from __future__ import annotations

import base64
import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.crops.params import default_of
from robcompose.errors import InputError
from robcompose.images import Image

Mask = NDArray[np.bool_]
DATA_URL_PNG = "data:image/png;base64,"


def fill_holes(mask: Mask) -> Mask:
    """``mask`` with every hole filled: the library's crops are cut to the robot's outer
    contour, and a floor-coloured panel on a robot must not become a hole."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros(mask.shape, np.uint8)
    cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    return out.astype(bool)


def _keep_touching(mask: Mask, seed: Mask) -> Mask:
    """The connected components (8-neighbour) of ``mask`` that share a pixel with ``seed``."""
    count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    keep = np.unique(labels[seed & mask])
    keep = keep[keep > 0]
    return np.isin(labels, keep) if count > 1 else mask


def _disc(radius: int) -> NDArray[np.uint8]:
    r = max(1, int(radius))
    return np.asarray(
        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)), np.uint8
    )


def grabcut_refine(
    frame: Image,
    rough: Mask | None = None,
    box: Sequence[float] | None = None,
    *,
    band_px: int | None = None,
    iterations: int = 5,
) -> Mask:
    """Snap a rough mask or a box to the robot's edges with OpenCV's GrabCut.

    ``frame``: BGR ``uint8`` ``(H, W, 3)``. ``rough``: bool ``(H, W)``, a quick brush stroke
    or lasso over the robot that may miss its rim or include a floor ring. ``box``:
    ``[x, y, w, h]`` px around the robot. At least one is needed.

    - With ``rough``: pixels farther than ``band_px`` from it are sure floor, the rough
      pixels probable robot, the band around them probable floor. Nothing is marked sure
      robot: a stroke well past the rim would make floor sure robot (measured: a copter
      over-painted to 1.8 times its size gave IoU 0.19 with an eroded core as sure robot,
      0.80 without). ``band_px`` defaults to half the longer side of the rough mask's
      (or box's) bounding box, at least 3 px: a stroke along the middle of a robot reaches
      its rim (a quarter gave IoU 0.09 on a 25-px robot from a bar across it, half 0.97;
      three quarters let the floor in: 0.69 from a floor ring).
    - With ``box`` only: GrabCut's rectangle mode (outside the box is sure floor).
    - With both: outside the box is sure floor too.

    GrabCut runs on a window around the region (margin ``2 * band_px``), so a 25-px robot in
    a 1600x1200 frame costs milliseconds. The result keeps the components touching the
    rough mask (or the box) and fills holes. Returns bool ``(H, W)``; an empty result raises
    :class:`InputError` (nothing to save).
    """
    h, w = frame.shape[:2]
    if rough is None and box is None:
        raise InputError("paint over the robot or draw a box around it first", where="mask canvas")
    if rough is not None and rough.shape != (h, w):
        raise InputError(
            f"the mask is {rough.shape[1]}x{rough.shape[0]}, the frame {w}x{h}",
            where="mask canvas",
        )
    if rough is not None and not rough.any():
        rough = None if box is not None else rough
        if rough is not None:
            raise InputError("the painted mask is empty", where="mask canvas")
    region = np.zeros((h, w), bool)
    if box is not None:
        bx, by, bw, bh = (float(v) for v in box)
        x0, y0 = max(0, math.floor(bx)), max(0, math.floor(by))
        x1, y1 = min(w, math.ceil(bx + bw)), min(h, math.ceil(by + bh))
        if x1 - x0 < 2 or y1 - y0 < 2:
            raise InputError(f"the box {list(box)} holds no pixels of the frame", where="box")
        region[y0:y1, x0:x1] = True
    if band_px is None:
        ys, xs = np.nonzero(rough if rough is not None else region)
        side = max(np.ptp(xs), np.ptp(ys)) + 1
        band_px = max(3, round(0.5 * side))
    band = int(band_px)

    gc = np.full((h, w), cv2.GC_BGD, np.uint8)
    if rough is not None:
        near = cv2.dilate(rough.astype(np.uint8), _disc(band)).astype(bool)
        if box is not None:
            near &= region
        gc[near] = cv2.GC_PR_BGD
        gc[rough & near] = cv2.GC_PR_FGD
        seed = rough
    else:
        gc[region] = cv2.GC_PR_FGD
        seed = region
    support = gc != cv2.GC_BGD
    ys, xs = np.nonzero(support)
    margin = 2 * band + 2
    y0, y1 = max(0, ys.min() - margin), min(h, ys.max() + 1 + margin)
    x0, x1 = max(0, xs.min() - margin), min(w, xs.max() + 1 + margin)
    window = np.ascontiguousarray(frame[y0:y1, x0:x1, :3])
    gc_window = np.ascontiguousarray(gc[y0:y1, x0:x1])
    if not (gc_window == cv2.GC_BGD).any() or not (gc_window != cv2.GC_BGD).any():
        # GrabCut needs floor samples: a box as large as the frame has none.
        raise InputError(
            "leave some floor around the robot: the region covers the frame",
            where="box" if rough is None else "mask canvas",
        )
    bgd = np.zeros((1, 65), np.float64)
    fgd = np.zeros((1, 65), np.float64)
    # The rect is ignored in mask mode.
    cv2.grabCut(window, gc_window, (0, 0, 0, 0), bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    out = np.zeros((h, w), bool)
    out[y0:y1, x0:x1] = (gc_window == cv2.GC_FGD) | (gc_window == cv2.GC_PR_FGD)
    out = fill_holes(_keep_touching(out, seed))
    if not out.any():
        raise InputError("GrabCut found no robot here: paint more of it", where="mask canvas")
    return out


SHADOW_MAX_RATIO = 0.92
"""Brightest brightness ratio (pixel / floor) still taken as cast shadow: a shadow must take
away at least 8 % of the light."""


def without_cast_shadow(
    frame: Image,
    mask: Mask,
    *,
    min_ratio: float = float(default_of("shadow_min_ratio")),  # type: ignore[arg-type]
    max_chroma: float = float(default_of("shadow_max_chroma")),  # type: ignore[arg-type]
) -> tuple[Mask, int]:
    """``mask`` without the cast shadow at its edge, and the number of pixels left out.

    ``frame``: BGR ``uint8`` ``(H, W, 3)``; ``mask``: bool ``(H, W)``, e.g. GrabCut's result,
    which keeps a shadow that touches dark robot parts. There is no empty frame here, so the
    floor under the mask is estimated by inpainting it from the floor around it (OpenCV's
    Telea inpainting over the mask grown by 2 px). A pixel is shadow, as in ``crop auto``'s
    test against a background, when it is that floor darkened (brightness ratio
    ``min_ratio`` .. ``SHADOW_MAX_RATIO``) with little chroma change (below
    ``max_chroma`` of its brightness, or 6 DN). Only shadow regions at least 3 px thick that
    reach the mask's edge are left out (a shadow lies beside the robot; a robot part of the
    floor's hue inside it stays); the rest keeps its largest part, holes filled.

    Hand-written because OpenCV's and scikit-image's shadow detectors model a video's
    background, and here there is one frame.
    """
    if mask.shape != frame.shape[:2]:
        raise InputError("the mask and the frame differ in size", where="mask canvas")
    if not mask.any():
        raise InputError("the painted mask is empty", where="mask canvas")
    h, w = mask.shape
    ys, xs = np.nonzero(mask)
    margin = 12  # px of floor around the mask to inpaint from
    y0, y1 = max(0, ys.min() - margin), min(h, ys.max() + 1 + margin)
    x0, x1 = max(0, xs.min() - margin), min(w, xs.max() + 1 + margin)
    window = np.ascontiguousarray(frame[y0:y1, x0:x1, :3])
    inside = mask[y0:y1, x0:x1]
    hole = cv2.dilate(inside.astype(np.uint8), _disc(2))
    floor = cv2.inpaint(window, hole, 5, cv2.INPAINT_TELEA).astype(np.float32)
    colour = window.astype(np.float32)
    power = (floor * floor).sum(axis=-1) + 1e-6
    ratio = (colour * floor).sum(axis=-1) / power
    chroma = np.linalg.norm(colour - ratio[..., None] * floor, axis=-1)
    shadow = (
        inside
        & (ratio >= min_ratio)
        & (ratio <= SHADOW_MAX_RATIO)
        & (chroma <= np.maximum(6.0, max_chroma * ratio * np.sqrt(power)))
    )
    shadow = cv2.morphologyEx(shadow.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    edge = inside & ~cv2.erode(inside.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    _, labels = cv2.connectedComponents(shadow, connectivity=8)
    reaching = np.unique(labels[edge & (shadow > 0)])
    left_out = np.isin(labels, reaching[reaching > 0])
    rest = inside & ~left_out
    if not rest.any():
        return mask.copy(), 0  # all of it looks like shadow: nothing to tell apart
    count, parts, stats, _ = cv2.connectedComponentsWithStats(rest.astype(np.uint8), connectivity=8)
    if count > 2:
        rest = parts == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = rest
    out = fill_holes(out)
    return out, int(mask.sum() - (mask & out).sum())


def mask_from_data_url(data_url: str | None, shape: tuple[int, int]) -> Mask:
    """The painter's mask: a PNG data URL of the frame's size whose red channel is 255 on
    robot pixels. Returns bool ``shape``; wrong size or undecodable data: InputError."""
    if not data_url or not data_url.startswith(DATA_URL_PNG):
        raise InputError("paint the robot first", where="mask canvas")
    try:
        raw = base64.b64decode(data_url[len(DATA_URL_PNG) :], validate=True)
    except ValueError as exc:
        raise InputError("the painted mask could not be read", where="mask canvas") from exc
    decoded = cv2.imdecode(np.frombuffer(raw, np.uint8), cv2.IMREAD_UNCHANGED)
    if decoded is None:
        raise InputError("the painted mask could not be read", where="mask canvas")
    plane = decoded if decoded.ndim == 2 else decoded[..., 2]  # BGR(A): red is index 2
    if plane.shape != shape:
        raise InputError(
            f"the painted mask is {plane.shape[1]}x{plane.shape[0]}, the frame "
            f"{shape[1]}x{shape[0]}: load the frame again",
            where="mask canvas",
        )
    return np.asarray(plane > 127)


def mask_to_data_url(mask: Mask) -> str:
    """Bool ``(H, W)`` -> a grey PNG data URL (255 = robot), what the painter loads."""
    ok, png = cv2.imencode(".png", mask.astype(np.uint8) * 255)
    if not ok:  # pragma: no cover - OpenCV encodes any uint8 plane
        raise RuntimeError("PNG encoding failed")
    return DATA_URL_PNG + base64.b64encode(png.tobytes()).decode("ascii")


def image_to_data_url(frame: Image) -> str:
    """BGR frame -> data URL the browser draws at native resolution: PNG up to 640x480 px,
    JPEG quality 92 above (a 1600x1200 PNG is several MB; the painter only shows it)."""
    h, w = frame.shape[:2]
    if w * h <= 640 * 480:
        ok, data = cv2.imencode(".png", frame)
        prefix = DATA_URL_PNG
    else:
        ok, data = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, 92])
        prefix = "data:image/jpeg;base64,"
    if not ok:  # pragma: no cover
        raise RuntimeError("image encoding failed")
    return prefix + base64.b64encode(data.tobytes()).decode("ascii")


def focus_box(mask: Mask | None, shape: tuple[int, int], min_side: int = 64) -> list[int]:
    """``[x, y, w, h]`` px the painter zooms to first: the mask's box grown to three times
    its size (at least ``min_side`` px), or the whole frame without a mask."""
    h, w = shape
    if mask is None or not mask.any():
        return [0, 0, w, h]
    ys, xs = np.nonzero(mask)
    cx, cy = (xs.min() + xs.max() + 1) / 2.0, (ys.min() + ys.max() + 1) / 2.0
    side = max(min_side, 3 * max(xs.max() + 1 - xs.min(), ys.max() + 1 - ys.min()))
    x0 = int(max(0, min(w - side, round(cx - side / 2))))
    y0 = int(max(0, min(h - side, round(cy - side / 2))))
    return [x0, y0, int(min(side, w)), int(min(side, h))]


def iou(a: Mask, b: Mask) -> float:
    """Intersection over union of two bool masks (1.0 for two empty masks)."""
    union = int((a | b).sum())
    return 1.0 if union == 0 else float((a & b).sum()) / union
