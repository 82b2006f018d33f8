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

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.compose.functional import clip_roi
from robcompose.images import Image

FloatImage = NDArray[np.float32]


def _straight(local: Image) -> tuple[FloatImage, FloatImage]:
    """Premultiplied BGRA uint8 -> (straight BGR float32 in [0, 1], alpha float32 [0, 1])."""
    alpha = local[..., 3].astype(np.float32) * (1.0 / 255.0)
    colour = local[..., :3].astype(np.float32) * (1.0 / 255.0)
    safe = np.where(alpha > 0, alpha, 1.0)[..., None]
    return np.clip(colour / safe, 0.0, 1.0), alpha


def _premultiplied(colour: FloatImage, alpha: FloatImage) -> Image:
    """Straight BGR float [0, 1] + alpha float [0, 1] -> premultiplied BGRA uint8."""
    out = np.empty((*alpha.shape, 4), np.uint8)
    out[..., :3] = np.clip(colour * alpha[..., None] * 255.0 + 0.5, 0, 255).astype(np.uint8)
    out[..., 3] = np.clip(alpha * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return out


def _odd(n: float) -> int:
    k = max(1, math.ceil(n))
    return k if k % 2 == 1 else k + 1


def feather(local: Image, radius_px: float) -> Image:
    """Soften the crop's edge: alpha eroded by ``radius_px`` then Gaussian-blurred with sigma
    ``radius_px``, never above the original alpha (the crop does not grow). Colour keeps its
    straight value, so only coverage changes."""
    alpha = local[..., 3]
    r = max(1, round(radius_px))
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    eroded = cv2.erode(alpha, kernel)
    soft = cv2.GaussianBlur(eroded, (0, 0), radius_px)
    new = np.minimum(soft, alpha)
    # Scale premultiplied colour by new / old alpha (exact where old alpha is > 0).
    ratio = np.where(alpha > 0, new.astype(np.float32) / np.maximum(alpha, 1), 0.0)
    out = np.empty_like(local)
    out[..., :3] = np.clip(local[..., :3] * ratio[..., None] + 0.5, 0, 255).astype(np.uint8)
    out[..., 3] = new
    return out


def motion_kernel(length_px: float, angle_deg: float) -> FloatImage:
    """Normalised line kernel of ``length_px`` along direction ``angle_deg`` (counter-
    clockwise on screen from +x), anti-aliased, odd square size."""
    size = _odd(length_px + 2)
    big = 8
    canvas = np.zeros((size * big, size * big), np.uint8)
    c = size * big / 2.0
    dx = math.cos(math.radians(angle_deg)) * length_px * big / 2.0
    dy = -math.sin(math.radians(angle_deg)) * length_px * big / 2.0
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
    """Mean gradient magnitude (Sobel, grey levels per pixel) of ``gray`` ``(h, w)`` uint8,
    over ``mask`` (eroded by one pixel so a crop's own outline does not count) or all."""
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    mag = cv2.magnitude(gx, gy)
    if mask is not None:
        inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        if not inner.any():
            return 0.0
        return float(mag[inner].mean())
    return float(mag[1:-1, 1:-1].mean()) if min(g.shape) > 2 else 0.0


SHARPNESS_SIGMAS = (0.5, 0.8, 1.1, 1.5, 2.0, 2.6, 3.3)
"""Candidate blur sigmas of sharpness matching, pixels (smallest that suffices wins)."""


def matched_sigma(local: Image, background: Image, threshold: int) -> float:
    """The smallest candidate Gaussian sigma that brings the crop's inner sharpness down to
    the background's (``background``: the frame ROI under the crop, BGR); 0 if the crop is
    not sharper. Pure: the same pixels give the same sigma."""
    mask = local[..., 3] > threshold
    colour, _ = _straight(local)
    gray = np.asarray(cv2.cvtColor((colour * 255).astype(np.uint8), cv2.COLOR_BGR2GRAY), np.uint8)
    target = sharpness(np.asarray(cv2.cvtColor(background, cv2.COLOR_BGR2GRAY), np.uint8))
    if sharpness(gray, mask) <= target:
        return 0.0
    for sigma in SHARPNESS_SIGMAS:
        if sharpness(np.asarray(cv2.GaussianBlur(gray, (0, 0), sigma), np.uint8), mask) <= target:
            return sigma
    return SHARPNESS_SIGMAS[-1]


def colour_match(local: Image, background: Image, threshold: int, strength: float) -> Image:
    """Move the crop's Lab mean and std (over its mask) towards the background's (the frame
    ROI under the crop, BGR ``(h, w, 3)``) by ``strength`` in [0, 1]: ``x' = (x - m_c) *
    (s_b / s_c) ** strength + m_c + strength * (m_b - m_c)`` per channel."""
    mask = local[..., 3] > threshold
    if strength <= 0 or not mask.any():
        return local
    colour, alpha = _straight(local)
    lab = cv2.cvtColor(colour, cv2.COLOR_BGR2Lab)
    bg = cv2.cvtColor(background.astype(np.float32) * (1.0 / 255.0), cv2.COLOR_BGR2Lab)
    pix = lab[mask]
    mc, sc = pix.mean(axis=0), pix.std(axis=0) + 1e-3
    mb, sb = bg.reshape(-1, 3).mean(axis=0), bg.reshape(-1, 3).std(axis=0) + 1e-3
    gain = (sb / sc) ** strength
    out = (lab - mc) * gain + mc + strength * (mb - mc)
    bgr = cv2.cvtColor(out.astype(np.float32), cv2.COLOR_Lab2BGR)
    return _premultiplied(np.clip(bgr, 0.0, 1.0), alpha)


def jitter(local: Image, brightness: float, contrast: float, saturation: float) -> Image:
    """Photometric jitter of a crop's own colour: ``contrast`` gain about its mean grey,
    ``brightness`` offset (fraction of full scale), ``saturation`` gain of Lab a, b."""
    if brightness == 0 and contrast == 1 and saturation == 1:
        return local
    colour, alpha = _straight(local)
    if saturation != 1:
        lab = np.asarray(cv2.cvtColor(colour, cv2.COLOR_BGR2Lab), np.float32)
        lab[..., 1:] *= np.float32(saturation)
        colour = np.asarray(cv2.cvtColor(lab, cv2.COLOR_Lab2BGR), np.float32)
    weight = alpha.sum()
    mean = float((colour.mean(axis=2) * alpha).sum() / weight) if weight > 0 else 0.5
    colour = (colour - mean) * contrast + mean + brightness
    return _premultiplied(np.clip(colour, 0.0, 1.0), alpha)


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
    colour, alpha = _straight(big)
    src = (colour * 255.0 + 0.5).astype(np.uint8)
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
    a = alpha[..., None]
    out = cloned.astype(np.float32) * a + dst.astype(np.float32) * (1.0 - a)
    frame[fr, fc] = np.clip(out + 0.5, 0, 255).astype(np.uint8)


def shadow_layer(alpha: Image, dx: float, dy: float, sigma: float) -> tuple[int, FloatImage]:
    """A crop's cast shadow: its alpha ``(h, w)`` uint8 moved by ``(dx, dy)`` pixels (sub-
    pixel, bilinear) and Gaussian-blurred with ``sigma``; float32 coverage in [0, 1] on the
    ROI grown by the returned ``margin`` on every side."""
    margin = math.ceil(max(abs(dx), abs(dy)) + 3 * sigma) + 1
    h, w = alpha.shape
    m = np.array([[1.0, 0.0, dx + margin], [0.0, 1.0, dy + margin]])
    moved = cv2.warpAffine(
        alpha.astype(np.float32) * (1.0 / 255.0),
        m,
        (w + 2 * margin, h + 2 * margin),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    if sigma > 0:
        moved = cv2.GaussianBlur(moved, (0, 0), sigma)
    return margin, np.asarray(moved, np.float32)


def darken(frame: Image, x0: int, y0: int, shadow: FloatImage, strength: float) -> None:
    """``frame *= 1 - strength * shadow`` on the shadow's ROI at ``(x0, y0)`` (in place)."""
    h, w = shadow.shape
    sl = clip_roi(x0, y0, w, h, frame.shape[1], frame.shape[0])
    if sl is None:
        return
    fr, fc, lr, lc = sl
    keep = 1.0 - strength * shadow[lr, lc]
    frame[fr, fc] = cv2.multiply(frame[fr, fc], cv2.merge([keep, keep, keep]), dtype=cv2.CV_8U)
