"""What the browser shows: colour-order changes, mask tints and heading arrows.

Display only; no label is computed here. robcompose arrays are BGR/BGRA ``uint8``; the
web components take and return RGB/RGBA, so conversion happens at this edge only.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.geometry import heading_to_vector
from robcompose.images import Image

TINT_BGR = (255, 0, 255)  # magenta: rare on lab floors and robots
ARROW_BGR = (0, 200, 255)


def to_rgb(image: Image) -> Image:
    """BGR ``(H, W, 3)`` or BGRA ``(H, W, 4)`` -> RGB / RGBA (same shape)."""
    code = cv2.COLOR_BGRA2RGBA if image.shape[-1] == 4 else cv2.COLOR_BGR2RGB
    return np.ascontiguousarray(cv2.cvtColor(image, code))


def from_rgb(image: NDArray[np.uint8]) -> Image:
    """RGB / RGBA / grey from the browser -> BGR ``(H, W, 3)`` (alpha dropped)."""
    array = np.asarray(image, dtype=np.uint8)
    if array.ndim == 2:
        return np.ascontiguousarray(cv2.cvtColor(array, cv2.COLOR_GRAY2BGR))
    if array.shape[2] == 4:
        return np.ascontiguousarray(cv2.cvtColor(array, cv2.COLOR_RGBA2BGR))
    return np.ascontiguousarray(cv2.cvtColor(array, cv2.COLOR_RGB2BGR))


def tint_mask(frame: Image, mask: NDArray[np.bool_], strength: float = 0.45) -> Image:
    """``frame`` (BGR) with the ``mask`` pixels (bool ``(H, W)``) tinted magenta and the
    mask's outline drawn, so thin misses at the border stay visible."""
    out = frame.astype(np.float32)
    tint = np.array(TINT_BGR, np.float32)
    out[mask] = (1.0 - strength) * out[mask] + strength * tint
    result = np.clip(out + 0.5, 0, 255).astype(np.uint8)
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(result, contours, -1, TINT_BGR, 1)
    return result


def crop_with_arrow(rgba: Image, heading_deg: float, scale: int = 4) -> Image:
    """The BGRA crop on a grey checkerboard, enlarged ``scale`` times (nearest), with an
    arrow from its centre along ``heading_deg`` (CONVENTIONS.md: CCW on screen, 0 = +x).

    Returns BGR ``(scale*H, scale*W, 3)``; a click at pixel ``(u, v)`` of it is crop pixel
    ``(u / scale, v / scale)`` in the crop's pixel-corner frame.
    """
    h, w = rgba.shape[:2]
    big = cv2.resize(rgba, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    yy, xx = np.mgrid[0 : h * scale, 0 : w * scale]
    board = np.where(((yy // 8 + xx // 8) % 2)[..., None] == 0, 200, 150).astype(np.float32)
    alpha = big[..., 3:4].astype(np.float32) / 255.0
    out = (alpha * big[..., :3] + (1.0 - alpha) * board + 0.5).astype(np.uint8)
    cx, cy = w * scale / 2.0, h * scale / 2.0
    dx, dy = heading_to_vector(heading_deg)
    length = 0.45 * min(w, h) * scale + 6
    tip = (round(cx + dx * length), round(cy + dy * length))
    cv2.arrowedLine(out, (round(cx), round(cy)), tip, ARROW_BGR, 2, cv2.LINE_AA, tipLength=0.25)
    return np.ascontiguousarray(out)


def fit_width(image: Image, max_width: int = 800) -> Image:
    """``image`` shrunk (area interpolation) to at most ``max_width`` pixels wide, for the
    per-frame galleries: full 1600x1200 PNGs per frame would make long sequences slow."""
    h, w = image.shape[:2]
    if w <= max_width:
        return image
    size = (max_width, max(1, round(h * max_width / w)))
    return np.ascontiguousarray(cv2.resize(image, size, interpolation=cv2.INTER_AREA))


def crop_tile(
    rgba: Image,
    heading_deg: float = 0.0,
    size: int = 112,
    border_bgr: tuple[int, int, int] | None = None,
) -> Image:
    """A ``size`` x ``size`` BGR tile of one crop for galleries: :func:`crop_with_arrow`
    enlarged by a whole factor (or shrunk, area interpolation, if larger than the tile),
    centred on grey; a 4-px ``border_bgr`` frame marks a selected crop."""
    h, w = rgba.shape[:2]
    scale = max(1, (size - 8) // max(h, w, 1))
    shown = crop_with_arrow(rgba, heading_deg, scale)
    sh, sw = shown.shape[:2]
    if max(sh, sw) > size - 8:
        f = (size - 8) / max(sh, sw)
        size_wh = (max(1, round(sw * f)), max(1, round(sh * f)))
        shown = np.asarray(cv2.resize(shown, size_wh, interpolation=cv2.INTER_AREA), np.uint8)
        sh, sw = shown.shape[:2]
    tile = np.full((size, size, 3), 235, np.uint8)
    y, x = (size - sh) // 2, (size - sw) // 2
    tile[y : y + sh, x : x + sw] = shown
    if border_bgr is not None:
        cv2.rectangle(tile, (1, 1), (size - 2, size - 2), border_bgr, 4)
    return tile


def crop_tiles(crops: list[Image], size: int = 112) -> list[Image]:
    """:func:`crop_tile` of every aligned crop (heading 0: the arrow points right)."""
    return [crop_tile(c, 0.0, size) for c in crops]


def closeup(
    frame: Image, mask: NDArray[np.bool_], window: list[int], size: int = 240
) -> tuple[Image, int]:
    """The ``window`` ``[x, y, w, h]`` px of ``frame`` (BGR) with ``mask`` tinted, enlarged
    by the largest whole factor (nearest: every frame pixel a square) that keeps the longer
    side within ``size`` px (at least 1). Returns the BGR close-up and the factor."""
    x, y, w, h = window
    part = tint_mask(frame[y : y + h, x : x + w], mask[y : y + h, x : x + w])
    k = max(1, size // max(w, h, 1))
    big = cv2.resize(part, (w * k, h * k), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(big), k
