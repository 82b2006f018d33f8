"""Pure kernels of the realism options: edge feathering, motion and Gaussian blur, sharpness
matching, Lab colour matching, photometric jitter, Poisson blending within a crop's ROI and
cast shadows. No randomness, no decisions: the plan says what to apply with which values.

Crops arrive as the warped ROI of :func:`robcompose.compose.functional.warp_to_roi`:
premultiplied BGRA ``(h, w, 4)`` uint8 whose top-left pixel sits at frame pixel
``(x0, y0)``. Every kernel touches that ROI (plus the shadow's own margin) only, never a
frame-sized array. None of them changes labels: the renderer takes each robot's mask from
its warped alpha *before* any of these run.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.compose.functional import clip_roi
from robcompose.geometry import heading_to_vector
from robcompose.images import Image

FloatImage = NDArray[np.float32]


def _odd(n: float) -> int:
    k = max(1, math.ceil(n))
    return k if k % 2 == 1 else k + 1


def _straight_u8(local: Image, alpha: Image | None = None) -> Image:
    """Premultiplied BGRA -> straight BGR uint8 (0 where alpha is 0); OpenCV SIMD ops.
    ``alpha``: the crop's alpha channel when already extracted."""
    if alpha is None:
        alpha = np.asarray(cv2.extractChannel(local, 3), np.uint8)
    alpha3 = cv2.cvtColor(alpha, cv2.COLOR_GRAY2BGR)
    return np.asarray(
        cv2.divide(cv2.cvtColor(local, cv2.COLOR_BGRA2BGR), alpha3, scale=255.0), np.uint8
    )


def _with_alpha(straight: Image, alpha: Image) -> Image:
    """Straight BGR uint8 + alpha ``(h, w)`` uint8 -> premultiplied BGRA uint8 (rounded)."""
    colour = cv2.multiply(straight, cv2.cvtColor(alpha, cv2.COLOR_GRAY2BGR), scale=1.0 / 255.0)
    return np.asarray(cv2.merge([colour, alpha]), np.uint8)


def split_straight(local: Image) -> tuple[Image, Image]:
    """Premultiplied BGRA -> (straight BGR, alpha), both uint8: the form colour and edge
    steps share, so a chain of them converts once each way."""
    alpha = np.asarray(cv2.extractChannel(local, 3), np.uint8)
    return _straight_u8(local, alpha), alpha


def merge_straight(straight: Image, alpha: Image) -> Image:
    """Inverse of :func:`split_straight` (premultiplied BGRA uint8, rounded)."""
    return _with_alpha(straight, alpha)


def premultiplied_colour(straight: Image, alpha: Image) -> Image:
    """Straight BGR uint8 + alpha ``(h, w)`` -> premultiplied BGR ``(h, w, 3)`` (rounded)."""
    a3 = cv2.cvtColor(alpha, cv2.COLOR_GRAY2BGR)
    return np.asarray(cv2.multiply(straight, a3, scale=1.0 / 255.0), np.uint8)


def rescale_coverage(colour: Image, alpha: Image, new_alpha: Image) -> Image:
    """Premultiplied BGR ``colour`` ``(h, w, 3)`` of coverage ``alpha`` -> the same straight
    colour at coverage ``new_alpha`` (``<= alpha``): ``colour * new_alpha / alpha``, the
    ratio in 1/255 steps (0 where ``alpha`` is 0), uint8 SIMD ops."""
    ratio = cv2.divide(new_alpha, alpha, scale=255.0)
    return np.asarray(
        cv2.multiply(colour, cv2.cvtColor(ratio, cv2.COLOR_GRAY2BGR), scale=1.0 / 255.0), np.uint8
    )


def feather(local: Image, radius_px: float) -> Image:
    """Soften the crop's edge (see :func:`feather_alpha`); colour keeps its straight value,
    so only coverage changes."""
    straight, alpha = split_straight(local)
    return merge_straight(straight, feather_alpha(alpha, radius_px))


def feather_alpha(alpha: Image, radius_px: float) -> Image:
    """Alpha ``(h, w)`` uint8 eroded by ``radius_px`` then blurred with standard deviation
    ``radius_px``, never above the original (the crop does not grow)."""
    r = max(1, round(radius_px))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    eroded = np.asarray(cv2.erode(alpha, kernel), np.uint8)
    soft = tent_blur(eroded, radius_px)
    return np.asarray(cv2.min(soft, alpha), np.uint8)


def motion_kernel(length_px: float, angle_deg: float) -> FloatImage:
    """Normalised line kernel of ``length_px`` along direction ``angle_deg`` (counter-
    clockwise on screen from +x), anti-aliased, odd square size."""
    size = _odd(length_px + 2)
    big = 8
    canvas = np.zeros((size * big, size * big), np.uint8)
    c = size * big / 2.0
    ux, uy = heading_to_vector(angle_deg)
    dx, dy = float(ux) * length_px * big / 2.0, float(uy) * length_px * big / 2.0
    shift = 4  # sub-pixel line end points (cv2 fixed point)
    p0 = (round((c - dx) * 16), round((c - dy) * 16))
    p1 = (round((c + dx) * 16), round((c + dy) * 16))
    cv2.line(canvas, p0, p1, 255, thickness=big, lineType=cv2.LINE_AA, shift=shift)
    k = cv2.resize(canvas, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    return k / float(k.sum())


def _pad_for(local: Image, margin: int) -> Image:
    out = cv2.copyMakeBorder(local, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=0)
    return np.asarray(out, np.uint8)


def motion_blur(local: Image, length_px: float, angle_deg: float) -> tuple[int, Image]:
    """Motion-blur a premultiplied BGRA crop (alpha blurs with colour, as a moving object
    does). Returns ``(margin, blurred)``: the blurred ROI is ``margin`` px larger each side."""
    kernel = motion_kernel(length_px, angle_deg)
    margin = kernel.shape[0] // 2
    padded = _pad_for(local, margin)
    out = cv2.filter2D(padded, -1, kernel, borderType=cv2.BORDER_CONSTANT)
    return margin, np.asarray(out, np.uint8)


def gaussian_blur(local: Image, sigma: float) -> tuple[int, Image]:
    """Gaussian-blur a premultiplied BGRA crop; ``(margin, blurred)`` as :func:`motion_blur`."""
    margin = _odd(3 * sigma) // 2 + 1
    padded = _pad_for(local, margin)
    out = cv2.GaussianBlur(padded, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return margin, np.asarray(out, np.uint8)


def sharpness(gray: Image, mask: NDArray[np.bool_] | None = None) -> float:
    """Mean gradient magnitude (3x3 Sobel, L1 norm ``|gx| + |gy|``) of ``gray`` ``(h, w)``
    uint8, over ``mask`` (eroded by one pixel so a crop's own outline does not count) or
    over all but the border pixels."""
    if min(gray.shape) < 3:
        return 0.0
    gx = cv2.convertScaleAbs(cv2.Sobel(gray, cv2.CV_16S, 1, 0, ksize=3), alpha=0.25)
    gy = cv2.convertScaleAbs(cv2.Sobel(gray, cv2.CV_16S, 0, 1, ksize=3), alpha=0.25)
    mag = cv2.add(gx, gy)  # quarter-scale so uint8 holds it; undone below
    if mask is None:
        inner: Image = np.zeros(gray.shape, np.uint8)
        inner[1:-1, 1:-1] = 1
    else:
        inner = np.asarray(cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)), np.uint8)
    if not inner.any():
        return 0.0
    return 4.0 * float(cv2.mean(mag, mask=inner)[0])


SHARPNESS_SIGMAS = (0.5, 0.8, 1.1, 1.5, 2.0, 2.6, 3.3)
"""Candidate blur sigmas of sharpness matching, pixels (smallest that suffices wins)."""


def matched_sigma(local: Image, background: Image, threshold: int) -> float:
    """The smallest candidate Gaussian sigma that brings the crop's inner sharpness down to
    the background's (``background``: the frame ROI under the crop, BGR); 0 if the crop is
    not sharper. Pure: the same pixels give the same sigma."""
    mask = local[..., 3] > threshold
    gray = np.asarray(cv2.cvtColor(_straight_u8(local), cv2.COLOR_BGR2GRAY), np.uint8)
    target = sharpness(np.asarray(cv2.cvtColor(background, cv2.COLOR_BGR2GRAY), np.uint8))
    if sharpness(gray, mask) <= target:
        return 0.0
    for sigma in SHARPNESS_SIGMAS:
        if sharpness(np.asarray(cv2.GaussianBlur(gray, (0, 0), sigma), np.uint8), mask) <= target:
            return sigma
    return SHARPNESS_SIGMAS[-1]


COLOUR_GAIN_LIMITS = (0.5, 2.0)
"""Clamp of the brightness-contrast gain of colour matching (flat crops or floors have a
near-zero std; their ratio means nothing)."""
_GREY = np.array([0.114, 0.587, 0.299])  # BGR luma weights


COLOUR_SAMPLES = 1024
"""Grid points colour statistics are measured on, per crop ROI (at least every pixel)."""
MIN_RING_SAMPLES = 32
"""Fewer uncovered grid points than this: the background's statistics use the whole ROI."""


def sample_step(h: int, w: int) -> int:
    """Grid step of colour statistics for an ``(h, w)`` ROI: about COLOUR_SAMPLES points."""
    return max(1, round(math.sqrt(h * w / COLOUR_SAMPLES)))


_LAB8_SCALE = np.array([100.0 / 255.0, 1.0, 1.0])
_LAB8_OFFSET = np.array([0.0, -128.0, -128.0])


def _lab_moments(
    lab8: Image, mask: Image | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Lab mean and std (L in 0..100, a and b about 0) of OpenCV 8-bit Lab ``(h, w, 3)``
    (over ``mask`` ``(h, w)`` uint8 when given)."""
    mean, std = cv2.meanStdDev(lab8, mask=mask)
    return mean.ravel() * _LAB8_SCALE + _LAB8_OFFSET, std.ravel() * _LAB8_SCALE


class CropColour(NamedTuple):
    """Colour statistics of a crop's opaque pixels (alpha >= 250, where straight colour
    equals premultiplied): Lab mean and std (L in 0..100, a and b about 0) and the mean grey
    (mean of B, G, R in 0..255)."""

    lab_mean: NDArray[np.float64]
    lab_std: NDArray[np.float64]
    mean_grey: float


def _grid(local: Image) -> tuple[int, Image]:
    """``(step, grid)``: every ``step``-th pixel of a BGRA crop ``(h, w, 4)`` both ways, about
    :data:`COLOUR_SAMPLES` of them, as a contiguous ``(hs, ws, 4)`` uint8 array."""
    step = sample_step(local.shape[0], local.shape[1])
    # A 4-byte pixel is one uint32: the strided gather copies words, not single bytes.
    words = np.ascontiguousarray(np.ascontiguousarray(local).view(np.uint32)[::step, ::step])
    return step, words.view(np.uint8).reshape(words.shape[0], words.shape[1], 4)


def crop_colour(local: Image) -> CropColour | None:
    """:class:`CropColour` of a premultiplied BGRA crop, measured on a grid of about
    :data:`COLOUR_SAMPLES` points; None when it has no opaque pixel there. A warp moves and
    resamples the crop but keeps these statistics (up to resampling), so the renderer
    measures them once per library crop."""
    _, grid4 = _grid(local)
    opaque = (grid4[..., 3] >= 250).astype(np.uint8)
    if not opaque.any():
        return None
    grid = np.asarray(cv2.cvtColor(grid4, cv2.COLOR_BGRA2BGR), np.uint8)
    lab = np.asarray(cv2.cvtColor(grid, cv2.COLOR_BGR2Lab), np.uint8)
    mean, std = _lab_moments(lab, opaque)
    grey = float(np.mean(cv2.mean(grid, mask=opaque)[:3]))
    return CropColour(mean, std, grey)


def colour_map(
    local: Image,
    background: Image | None,
    threshold: int,
    strength: float,
    brightness: float = 0.0,
    contrast: float = 1.0,
    saturation: float = 1.0,
    crop: CropColour | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The crop's colour change as one affine map of straight BGR, ``x' = A x + b``.

    Colour matching (``strength`` in [0, 1], against ``background``, the frame ROI under the
    crop, aligned with ``local``): the Lab mean and std of the crop's opaque pixels
    (:func:`crop_colour`; ``crop`` when the caller has them, else measured on ``local``) and
    of the background, on a grid of about :data:`COLOUR_SAMPLES` points (the grid points the
    crop leaves uncovered, its ring, when there are enough); the crop's mean moves to
    ``m_c + strength * (m_b - m_c)`` in Lab and its contrast is scaled by
    ``(std_b / std_c) ** strength`` of L (clamped to :data:`COLOUR_GAIN_LIMITS`), applied
    about its mean colour. Then the jitter: ``contrast`` gain about the mean grey,
    ``saturation`` gain about each pixel's grey, ``brightness`` offset (fraction of 255)."""
    a = np.eye(3)
    b = np.zeros(3)
    matching = strength > 0 and background is not None and background.size > 0
    if crop is None and (matching or contrast != 1.0 or brightness != 0.0):
        crop = crop_colour(local)
    if matching and crop is not None and background is not None:
        step = sample_step(local.shape[0], local.shape[1])
        bg = np.ascontiguousarray(background[::step, ::step])
        # The ring: grid points the crop leaves uncovered (the floor around the paste site);
        # the whole ROI when the crop covers nearly all of it.
        grid_alpha = local[::step, ::step, 3]
        hh, ww = min(bg.shape[0], grid_alpha.shape[0]), min(bg.shape[1], grid_alpha.shape[1])
        ring = np.zeros(bg.shape[:2], np.uint8)
        ring[:hh, :ww] = grid_alpha[:hh, :ww] == 0
        use_ring = cv2.countNonZero(ring) >= MIN_RING_SAMPLES
        lab = np.asarray(cv2.cvtColor(bg, cv2.COLOR_BGR2Lab), np.uint8)
        mb, sb = _lab_moments(lab, ring if use_ring else None)
        mc, sc = crop.lab_mean, crop.lab_std
        target = mc + strength * (mb - mc)
        ratio = (float(sb[0]) / max(float(sc[0]), 1e-3)) ** strength
        gain = min(max(ratio, COLOUR_GAIN_LIMITS[0]), COLOUR_GAIN_LIMITS[1])
        px = np.asarray([mc, target], np.float32).reshape(1, 2, 3)
        m_bgr, t_bgr = cv2.cvtColor(px, cv2.COLOR_Lab2BGR).reshape(2, 3).astype(np.float64) * 255.0
        a = a * gain
        b = t_bgr - gain * m_bgr
    if contrast != 1.0 or brightness != 0.0:
        mean_grey = 127.5 if crop is None else crop.mean_grey
        a = a * contrast
        b = b * contrast + mean_grey * (1.0 - contrast) + brightness * 255.0
    if saturation != 1.0:
        sat = saturation * np.eye(3) + (1.0 - saturation) * np.outer(np.ones(3), _GREY)
        a, b = sat @ a, sat @ b
    return a, b


def apply_colour_map(local: Image, a: NDArray[np.float64], b: NDArray[np.float64]) -> Image:
    """Apply ``x' = A x + b`` (straight BGR) to a premultiplied BGRA crop: premultiplied it
    reads ``c' = A c + b * alpha / 255``, one ``cv2.transform``; colour clipped to alpha."""
    if is_identity(a, b):
        return local
    straight, alpha = split_straight(local)
    return merge_straight(map_straight(straight, a, b), alpha)


def is_identity(a: NDArray[np.float64], b: NDArray[np.float64]) -> bool:
    return bool(np.array_equal(a, np.eye(3)) and not b.any())


def map_straight(straight: Image, a: NDArray[np.float64], b: NDArray[np.float64]) -> Image:
    """``x' = A x + b`` on straight BGR uint8 (saturating); 3-channel ``cv2.transform`` has
    OpenCV's SIMD path, a 4-channel one does not."""
    return np.asarray(cv2.transform(straight, np.hstack([a, b[:, None]])), np.uint8)


def colour_match(local: Image, background: Image, threshold: int, strength: float) -> Image:
    """Colour matching alone (see :func:`colour_map`)."""
    if strength <= 0:
        return local
    return apply_colour_map(local, *colour_map(local, background, threshold, strength))


def jitter(local: Image, brightness: float, contrast: float, saturation: float) -> Image:
    """Photometric jitter alone (see :func:`colour_map`)."""
    return apply_colour_map(
        local, *colour_map(local, None, 0, 0.0, brightness, contrast, saturation)
    )


def poisson_paste(frame: Image, x0: int, y0: int, local: Image, threshold: int) -> None:
    """Poisson-blend a premultiplied BGRA crop into ``frame`` (BGR, in place) with OpenCV's
    ``seamlessClone`` (normal clone), computed on the crop's ROI alone (plus two pixels), then
    composited with the crop's own alpha so soft edges stay soft."""
    h, w = local.shape[:2]
    pad = 2
    sl = clip_roi(x0 - pad, y0 - pad, w + 2 * pad, h + 2 * pad, frame.shape[1], frame.shape[0])
    if sl is None:
        return
    fr, fc, lr, lc = sl
    big = _pad_for(local, pad)[lr, lc]
    dst = frame[fr, fc]
    src = _straight_u8(big)
    mask = (big[..., 3] > threshold).astype(np.uint8) * 255
    # seamlessClone needs the mask off the image border (its Laplacian needs neighbours).
    mask[:1, :] = mask[-1:, :] = 0
    mask[:, :1] = mask[:, -1:] = 0
    ys, xs = np.nonzero(mask)
    if ys.size == 0 or dst.shape[0] < 3 or dst.shape[1] < 3:
        return
    bx, by = int(xs.min()), int(ys.min())
    bw, bh = int(xs.max()) - bx + 1, int(ys.max()) - by + 1
    # OpenCV puts the mask's bounding box at (p.x - bw // 2, p.y - bh // 2): choose p so
    # the box lands where it already is (no shift).
    centre = (bx + bw // 2, by + bh // 2)
    cloned = cv2.seamlessClone(src, np.ascontiguousarray(dst), mask, centre, cv2.NORMAL_CLONE)
    # out = cloned * a + dst * (1 - a), in uint8 SIMD arithmetic.
    a3 = cv2.cvtColor(np.ascontiguousarray(big[..., 3]), cv2.COLOR_GRAY2BGR)
    frame[fr, fc] = cv2.add(
        cv2.multiply(cloned, a3, scale=1.0 / 255.0),
        cv2.multiply(dst, cv2.bitwise_not(a3), scale=1.0 / 255.0),
    )


def tent_width(sigma: float) -> int:
    """Odd box width whose two passes (a tent) have standard deviation ``sigma``: a box of
    width w has variance (w^2 - 1) / 12."""
    w = max(1, round(math.sqrt(6.0 * sigma * sigma + 1.0)))
    return w + 1 - w % 2


def tent_blur(image: Image, sigma: float) -> Image:
    """Blur with two passes of an odd box filter, a tent whose standard deviation is
    ``sigma``: a Gaussian look-alike at O(1) cost per pixel. (Not ``cv2.stackBlur``: its
    result depends on OpenCV's thread count, which would make datasets depend on the number
    of workers.)"""
    w = tent_width(sigma)
    if w == 1:
        return image
    once = cv2.blur(image, (w, w))
    return np.asarray(cv2.blur(once, (w, w)), np.uint8)


SHADOW_SIGMA_PER_LEVEL = 1.0
"""Shadows are blurred at 1/k resolution, k = floor(sigma / this) rounded down to odd (at
most :data:`SHADOW_MAX_REDUCTION`): one alpha sample per k x k block, a tent of std >= 0.9
low-res pixels and the bilinear enlargement give a smooth layer with no visible steps
(tested against a full-resolution Gaussian from sigma 2 to 16 px), at about 1/k^2 of the
full-resolution blur's cost."""
SHADOW_MAX_REDUCTION = 7


def shadow_keep(
    alpha: Image, dx: float, dy: float, sigma: float, strength: float
) -> tuple[int, int, Image]:
    """What a crop's cast shadow leaves of the light: ``255 * (1 - strength * shadow)``,
    uint8, where ``shadow`` is its alpha ``(h, w)`` uint8 (any strides, e.g. a BGRA crop's
    ``[..., 3]`` view) moved by ``(dx, dy)`` pixels (rounded to whole pixels) and blurred to
    standard deviation ``sigma`` pixels.

    Returns ``(ox, oy, keep)`` with ``keep``'s top-left pixel at ``(ox, oy)`` relative to
    ``alpha``'s, just large enough for the blur's support (255 beyond it). Wide blurs run at
    1/k resolution (see :data:`SHADOW_SIGMA_PER_LEVEL`): the centre sample of every k x k
    block, tent blur, bilinear enlargement by k; the enlargement's variance ``k^2 / 6`` and
    the tent's add up to ``sigma ** 2``."""
    # A whole-pixel shift: the blur that follows hides the half pixel, at no warp's cost.
    ix, iy = round(dx), round(dy)
    k = int(min(SHADOW_MAX_REDUCTION, max(1, sigma // SHADOW_SIGMA_PER_LEVEL)))
    k -= 1 - k % 2  # odd: a block's centre sample sits on a pixel, so the layer does not shift
    if k == 1:
        margin = tent_width(sigma) - 1  # two boxes of width w spread w - 1 pixels
        dense = np.ascontiguousarray(alpha)
        m = margin
        moved = cv2.copyMakeBorder(dense, m, m, m, m, cv2.BORDER_CONSTANT, value=0)
        layer = tent_blur(np.asarray(moved, np.uint8), sigma)
        keep = cv2.convertScaleAbs(layer, alpha=-strength, beta=255.0)
        return ix - margin, iy - margin, np.asarray(keep, np.uint8)
    sigma_low = math.sqrt(max(sigma * sigma / (k * k) - 1.0 / 6.0, 0.25))
    # Block centres, read straight from the strided view: 1/k^2 of the pixels.
    small = np.ascontiguousarray(alpha[k // 2 :: k, k // 2 :: k])
    sh, sw = small.shape
    margin = tent_width(sigma_low)  # the tent's spread (w - 1) plus one for the bilinear
    padded = cv2.copyMakeBorder(small, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=0)
    soft = tent_blur(np.asarray(padded, np.uint8), sigma_low)
    # 255 - strength * x is affine: applied before the (linear) enlargement, on 1/k^2 pixels.
    keep_small = cv2.convertScaleAbs(soft, alpha=-strength, beta=255.0)
    out_w, out_h = (sw + 2 * margin) * k, (sh + 2 * margin) * k
    keep = cv2.resize(keep_small, (out_w, out_h), interpolation=cv2.INTER_LINEAR)
    return ix - margin * k, iy - margin * k, np.asarray(keep, np.uint8)


def _intersect(
    outer: tuple[int, int, int, int], x0: int, y0: int, w: int, h: int
) -> tuple[tuple[slice, slice], tuple[slice, slice]] | None:
    """Slices ``(into outer, into the rect)`` of where rect ``(x0, y0, w, h)`` meets
    ``outer`` ``(ox, oy, ow, oh)``, or None."""
    ox, oy, ow, oh = outer
    ax0, ay0 = max(x0, ox), max(y0, oy)
    ax1, ay1 = min(x0 + w, ox + ow), min(y0 + h, oy + oh)
    if ax0 >= ax1 or ay0 >= ay1:
        return None
    return (
        (slice(ay0 - oy, ay1 - oy), slice(ax0 - ox, ax1 - ox)),
        (slice(ay0 - y0, ay1 - y0), slice(ax0 - x0, ax1 - x0)),
    )


def composite_shadowed(
    frame: Image,
    x0: int,
    y0: int,
    colour: Image,
    alpha: Image,
    keep: tuple[int, int, Image] | None = None,
) -> None:
    """Paste a crop and its cast shadow in one pass, in place on ``frame`` (BGR).

    ``colour`` ``(h, w, 3)`` is the crop's premultiplied colour and ``alpha`` ``(h, w)`` its
    coverage (uint8), top-left at frame pixel ``(x0, y0)``; ``keep`` is ``(sx0, sy0, keep)``
    of :func:`shadow_keep` in frame pixels. Per pixel
    ``out = frame * keep / 255 * (1 - alpha / 255) + colour``: the shadow's darkening and the
    crop's ``1 - alpha`` are multiplied on one channel first, so the frame gets one 3-channel
    multiply over the union of both regions (uint8 SIMD arithmetic, written in place)."""
    h, w = alpha.shape
    fh, fw = frame.shape[:2]
    ux0, uy0, ux1, uy1 = x0, y0, x0 + w, y0 + h
    if keep is not None:
        sx0, sy0, layer = keep
        ux0, uy0 = min(ux0, sx0), min(uy0, sy0)
        ux1, uy1 = max(ux1, sx0 + layer.shape[1]), max(uy1, sy0 + layer.shape[0])
    ux0, uy0, ux1, uy1 = max(ux0, 0), max(uy0, 0), min(ux1, fw), min(uy1, fh)
    if ux0 >= ux1 or uy0 >= uy1:
        return
    uw, uh = ux1 - ux0, uy1 - uy0
    union = (ux0, uy0, uw, uh)
    part = None if keep is None else _intersect(union, keep[0], keep[1], *keep[2].shape[::-1])
    if keep is not None and part is not None:
        (ur, uc), (lr, lc) = part
        factor = np.asarray(
            cv2.copyMakeBorder(
                keep[2][lr, lc],
                ur.start,
                uh - ur.stop,
                uc.start,
                uw - uc.stop,
                cv2.BORDER_CONSTANT,
                value=255,
            ),
            np.uint8,
        )
    else:
        factor = np.full((uh, uw), 255, np.uint8)
    crop_part = _intersect(union, x0, y0, w, h)
    if crop_part is not None:
        inv = cv2.bitwise_not(alpha[crop_part[1]])
        sub = factor[crop_part[0]]
        if part is None:
            sub[...] = inv
        else:
            _into(sub, cv2.multiply(sub, inv, dst=sub, scale=1.0 / 255.0))
    dst = frame[uy0:uy1, ux0:ux1]
    _into(dst, cv2.multiply(dst, cv2.cvtColor(factor, cv2.COLOR_GRAY2BGR), dst=dst, scale=1 / 255))
    if crop_part is not None:
        (ur, uc), (lr, lc) = crop_part
        under = dst[ur, uc]
        _into(under, cv2.add(under, colour[lr, lc], dst=under))


def _into(view: Image, result: NDArray[Any]) -> None:
    """Make sure an OpenCV result meant for ``dst=view`` is in ``view``: a view with
    whole-row strides is written in place (no copy); anything else is copied in."""
    if result is not view:
        view[...] = result


def darken(frame: Image, x0: int, y0: int, keep: Image) -> None:
    """``frame *= keep / 255`` on ``keep``'s ROI at frame pixel ``(x0, y0)``, in place (uint8
    SIMD arithmetic); ``keep`` from :func:`shadow_keep`."""
    h, w = keep.shape
    sl = clip_roi(x0, y0, w, h, frame.shape[1], frame.shape[0])
    if sl is None:
        return
    fr, fc, lr, lc = sl
    dst = frame[fr, fc]
    keep3 = cv2.cvtColor(keep[lr, lc], cv2.COLOR_GRAY2BGR)
    _into(dst, cv2.multiply(dst, keep3, dst=dst, scale=1.0 / 255.0))
