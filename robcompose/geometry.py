"""Heading and box maths: the conventions of CONVENTIONS.md, written once.

Every other module calls these functions; none re-derives them.

Pixel frame: origin at the top-left corner of the top-left pixel, x to the right, y down;
pixel (col c, row r) covers [c, c+1) x [r, r+1).

Heading: degrees in [0, 360); 0 = front along +x, growing counter-clockwise *as seen on the
screen* (90 = front to the top of the image). Because y points down, heading h has the pixel
direction vector (cos h, -sin h).
"""

from __future__ import annotations

from enum import Enum

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

HEADING_BINS = 360
"""Number of one-degree stage-2 heading bins; bin k holds [k - 0.5, k + 0.5) degrees."""


# --------------------------------------------------------------------------------------------
# Headings
# --------------------------------------------------------------------------------------------


def normalize_heading(heading_deg: ArrayLike) -> FloatArray | float:
    """Wrap degrees into [0, 360). Scalars in, float out; arrays in, arrays out."""
    if type(heading_deg) is float:
        # Python's float % is numpy's float64 mod (fmod, then the divisor's sign), without
        # the array round trip (a robot's label calls this once per instance).
        w = heading_deg % 360.0
        return 0.0 if w >= 360.0 else w
    wrapped = np.mod(np.asarray(heading_deg, dtype=np.float64), 360.0)
    # np.mod(-1e-17, 360) == 360.0 in floating point; fold that back to 0.
    wrapped = np.where(wrapped >= 360.0, 0.0, wrapped)
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def heading_to_vector(heading_deg: ArrayLike) -> FloatArray:
    """Unit direction vector(s) ``(dx, dy)`` in pixel coordinates, shape ``(..., 2)``."""
    rad = np.deg2rad(np.asarray(heading_deg, dtype=np.float64))
    return np.stack([np.cos(rad), -np.sin(rad)], axis=-1)


def vector_to_heading(dx: ArrayLike, dy: ArrayLike) -> FloatArray | float:
    """Heading in [0, 360) of a pixel-frame direction ``(dx, dy)`` (y down)."""
    deg = np.rad2deg(np.arctan2(-np.asarray(dy, dtype=np.float64), np.asarray(dx, np.float64)))
    return normalize_heading(deg)


def rotate_heading(heading_deg: ArrayLike, rotation_deg: ArrayLike) -> FloatArray | float:
    """Heading after rotating the image by ``rotation_deg`` counter-clockwise on screen."""
    return normalize_heading(np.asarray(heading_deg, np.float64) + np.asarray(rotation_deg))


def flip_heading_horizontal(heading_deg: ArrayLike) -> FloatArray | float:
    """Heading after a left-right mirror of the image: h -> (180 - h) mod 360."""
    return normalize_heading(180.0 - np.asarray(heading_deg, dtype=np.float64))


def flip_heading_vertical(heading_deg: ArrayLike) -> FloatArray | float:
    """Heading after a top-bottom mirror of the image: h -> (360 - h) mod 360."""
    return normalize_heading(360.0 - np.asarray(heading_deg, dtype=np.float64))


def heading_difference(a_deg: ArrayLike, b_deg: ArrayLike) -> FloatArray | float:
    """Smallest absolute angle between two headings, degrees in [0, 180]."""
    d = np.mod(np.abs(np.asarray(a_deg, np.float64) - np.asarray(b_deg, np.float64)), 360.0)
    out = np.minimum(d, 360.0 - d)
    return float(out) if out.ndim == 0 else out


def heading_to_bin(heading_deg: ArrayLike) -> NDArray[np.int64] | int:
    """Stage-2 bin index: bin k holds [k - 0.5, k + 0.5) degrees, so bin 0 is centred on 0."""
    h = np.asarray(heading_deg, dtype=np.float64)
    k = np.mod(np.floor(h + 0.5), HEADING_BINS).astype(np.int64)
    return int(k) if k.ndim == 0 else k


def circular_mean_deg(angles_deg: ArrayLike, weights: ArrayLike | None = None) -> float:
    """Weighted circular mean of headings, degrees in [0, 360)."""
    rad = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    w = np.ones_like(rad) if weights is None else np.asarray(weights, dtype=np.float64)
    s, c = float(np.sum(w * np.sin(rad))), float(np.sum(w * np.cos(rad)))
    return float(normalize_heading(np.rad2deg(np.arctan2(s, c))))


# --------------------------------------------------------------------------------------------
# Rotation of images about a point
# --------------------------------------------------------------------------------------------


def rotation_matrix(
    center_xy: tuple[float, float], rotation_deg: float, scale: float = 1.0
) -> FloatArray:
    """2x3 affine matrix rotating by ``rotation_deg`` counter-clockwise *on screen* about
    ``center_xy`` (pixel-corner frame) and scaling by ``scale``.

    Maps source pixel-corner coordinates to destination pixel-corner coordinates. A point at
    direction heading h from the centre ends at direction heading h + rotation_deg.
    """
    rad = np.deg2rad(rotation_deg)
    c, s = np.cos(rad) * scale, np.sin(rad) * scale
    cx, cy = center_xy
    # With y down, a counter-clockwise screen rotation is [[c, s], [-s, c]].
    return np.array([[c, s, cx - c * cx - s * cy], [-s, c, cy + s * cx - c * cy]], dtype=np.float64)


def to_opencv_affine(matrix: ArrayLike) -> FloatArray:
    """Convert a pixel-corner-frame affine (2x3) to OpenCV's pixel-centre convention.

    OpenCV's ``warpAffine`` treats pixel (c, r) as the point (c, r); in our frame it is the
    point (c + 0.5, r + 0.5). Conjugating by that half-pixel shift keeps sub-pixel geometry
    exact instead of off by half a pixel.
    """
    m = np.asarray(matrix, dtype=np.float64).reshape(2, 3)
    out = m.copy()
    out[:, 2] = m[:, 2] + m[:, :2] @ np.array([0.5, 0.5]) - 0.5
    return out


def to_opencv_homography(matrix: ArrayLike) -> FloatArray:
    """Convert a pixel-corner-frame homography (3x3) to OpenCV's pixel-centre convention
    (for ``warpPerspective``): the same half-pixel conjugation as :func:`to_opencv_affine`,
    ``T(-1/2) M T(+1/2)``."""
    m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    shift = np.array([[1.0, 0.0, 0.5], [0.0, 1.0, 0.5], [0.0, 0.0, 1.0]])
    back = np.array([[1.0, 0.0, -0.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])
    return np.asarray(back @ m @ shift, np.float64)


def homography_points(matrix: ArrayLike, points: ArrayLike) -> FloatArray:
    """Points ``(..., 2)`` mapped through a 3x3 homography (homogeneous divide)."""
    m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    p = np.asarray(points, dtype=np.float64)
    v = p @ m[:, :2].T + m[:, 2]
    return np.asarray(v[..., :2] / v[..., 2:3], np.float64)


def homography_jacobian(matrix: ArrayLike, x: float, y: float) -> FloatArray:
    """2x2 derivative of the map ``matrix`` (3x3 homography) at ``(x, y)``:
    ``(M[:2, :2] - u M[2, :2]) / w`` with ``(u, w)`` the mapped point and its homogeneous
    weight."""
    m = np.asarray(matrix, dtype=np.float64).reshape(3, 3)
    v = m @ np.array([x, y, 1.0])
    w = v[2]
    u = v[:2] / w
    return np.asarray((m[:2, :2] - np.outer(u, m[2, :2])) / w, np.float64)


def rotated_bounds(
    width: float, height: float, rotation_deg: float, scale: float = 1.0
) -> tuple[float, float]:
    """Width and height of the axis-aligned bounds of a ``width`` x ``height`` rectangle
    after rotating by ``rotation_deg`` and scaling by ``scale``."""
    rad = np.deg2rad(rotation_deg)
    c, s = abs(np.cos(rad)), abs(np.sin(rad))
    return (scale * (width * c + height * s), scale * (width * s + height * c))


# --------------------------------------------------------------------------------------------
# Boxes
# --------------------------------------------------------------------------------------------


class BoxFormat(str, Enum):
    """Box layouts. In memory and in COCO: ``XYWH`` in pixels. Others only at export edges."""

    XYWH = "xywh"  # [x, y, w, h], top-left corner and size, pixels
    XYXY = "xyxy"  # [x0, y0, x1, y1], pixels, x1 = x + w (exclusive pixel edge)
    CXCYWH = "cxcywh"  # [cx, cy, w, h], centre and size, pixels (YOLO before normalising)


def convert_boxes(boxes: ArrayLike, src: BoxFormat, dst: BoxFormat) -> FloatArray:
    """Convert boxes of shape ``(..., 4)`` between formats (pixels in, pixels out)."""
    b = np.asarray(boxes, dtype=np.float64)
    if b.shape[-1:] != (4,):
        raise ValueError(f"boxes must have a last dimension of 4, got shape {b.shape}")
    if src == dst:
        return b.copy()
    # Through XYXY.
    if src == BoxFormat.XYWH:
        xyxy = np.concatenate([b[..., :2], b[..., :2] + b[..., 2:]], axis=-1)
    elif src == BoxFormat.CXCYWH:
        half = b[..., 2:] / 2.0
        xyxy = np.concatenate([b[..., :2] - half, b[..., :2] + half], axis=-1)
    else:
        xyxy = b
    if dst == BoxFormat.XYXY:
        return xyxy.copy()
    size = xyxy[..., 2:] - xyxy[..., :2]
    if dst == BoxFormat.XYWH:
        return np.concatenate([xyxy[..., :2], size], axis=-1)
    return np.concatenate([xyxy[..., :2] + size / 2.0, size], axis=-1)


def normalize_boxes(boxes_xyxy: ArrayLike, width: int, height: int) -> FloatArray:
    """Divide XYXY pixel boxes by the image size and clip to [0, 1] (export edge only)."""
    b = np.asarray(boxes_xyxy, dtype=np.float64) / np.array([width, height, width, height])
    return np.clip(b, 0.0, 1.0)


def mask_as_uint8(mask: NDArray[np.generic]) -> NDArray[np.uint8]:
    """A mask (bool, or any dtype: nonzero is set) as 0/1 ``uint8`` for OpenCV: a view of a
    bool mask's bytes (no copy), else the comparison's."""
    return (mask if mask.dtype == np.bool_ else mask != 0).view(np.uint8)


def mask_to_box(mask: ArrayLike) -> tuple[float, float, float, float] | None:
    """Tight ``[x, y, w, h]`` box around the nonzero pixels of a 2-D mask, or None if empty.

    With pixel (c, r) covering [c, c+1) x [r, r+1), a mask whose pixels span columns c0..c1
    has x = c0 and w = c1 - c0 + 1.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    if m.size == 0:
        return None
    ones = mask_as_uint8(m)
    # OpenCV's bounding rectangle of the nonzero pixels of a one-channel 8-bit image: one
    # pass, ten times faster than two numpy reductions (it is the same box: first and
    # last nonzero column and row).
    x, y, w, h = cv2.boundingRect(np.ascontiguousarray(ones))
    if w == 0 or h == 0:
        return None
    return (float(x), float(y), float(w), float(h))


def box_iou(a_xywh: ArrayLike, b_xywh: ArrayLike) -> float:
    """Intersection over union of two ``[x, y, w, h]`` boxes."""
    a = convert_boxes(a_xywh, BoxFormat.XYWH, BoxFormat.XYXY)
    b = convert_boxes(b_xywh, BoxFormat.XYWH, BoxFormat.XYXY)
    iw = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    ih = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = iw * ih
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def mask_to_oriented_box(mask: ArrayLike, heading_deg: float) -> FloatArray | None:
    """Tightest rectangle around the nonzero pixels of a 2-D mask whose sides are parallel
    and perpendicular to ``heading_deg``, as 4 corners ``(4, 2)`` (x, y) in the pixel-corner
    frame, or None if the mask is empty.

    Each pixel counts as its whole unit square, so heading 0 gives exactly the corners of
    :func:`mask_to_box`. Corner order (DOTA's, clockwise on screen, first edge = the front):
    front-left, front-right, back-right, back-left, where "left" is the robot's left when it
    looks along its heading as seen from the camera (heading 0: left = top of the image).
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"mask must be 2-D, got shape {m.shape}")
    rows, cols = np.nonzero(m)
    if rows.size == 0:
        return None
    front = heading_to_vector(heading_deg)
    left = np.array([front[1], -front[0]])  # front rotated 90 degrees CCW on screen
    centres = np.stack([cols + 0.5, rows + 0.5], axis=-1).astype(np.float64)
    along, across = centres @ front, centres @ left
    # A unit square's projection on a unit axis (a, b) spans |a| + |b|: half each side.
    half_along = 0.5 * (abs(front[0]) + abs(front[1]))
    half_across = 0.5 * (abs(left[0]) + abs(left[1]))
    a0, a1 = along.min() - half_along, along.max() + half_along
    b0, b1 = across.min() - half_across, across.max() + half_across
    return np.array(
        [
            a1 * front + b1 * left,  # front-left
            a1 * front + b0 * left,  # front-right
            a0 * front + b0 * left,  # back-right
            a0 * front + b1 * left,  # back-left
        ],
        dtype=np.float64,
    )
