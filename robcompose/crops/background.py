"""Background subtraction for ``crop auto``: empty-scene frames -> robust per-pixel model ->
one robot mask per frame, shadows rejected, holes filled, edges matted to sub-pixel accuracy.

The change test works in the brightness/chromaticity decomposition of Horprasert et al.
(ICCV'99 FRAME-RATE workshop): a frame colour ``F`` (BGR, DN) is compared with the background
colour ``B`` of its pixel as ``F = a * B + D`` with ``a = F.B / B.B`` the *brightness ratio*
and ``D`` (orthogonal to ``B``) the *chroma distortion*. Under sensor noise of ``sigma`` DN per
channel, ``((a - 1) |B|)^2 + |D|^2`` is ``sigma^2`` times a chi-square variable with 3 degrees
of freedom, so the threshold is ``noise_k`` *measured* sigmas, per pixel. A cast shadow is
darker floor of the same chromaticity: ``shadow_min_ratio <= a < 1`` with ``|D|`` within noise
or below ``shadow_max_chroma * a |B|``; it is not robot.

Pipeline per frame (:func:`segment_frame`): exposure and white-balance gain (per-channel
median ratio to the background) -> coarse
change test on a downscaled copy to find regions of interest -> full-resolution change test
inside them -> opening (3x3, isolated pixels) and closing (``morph_radius_px``) -> connected
blobs of robot size (``min_area_px`` .. ``max_area_px``) -> status ``ok`` / ``no_robot`` /
``several_blobs`` / ``at_border`` -> the blob's outer contour *filled* -> edge matting (the
coverage of each edge pixel from the local robot colour) -> soft alpha, unmixed colour.

Arrays: frames BGR ``uint8`` ``(H, W, 3)``; masks ``bool`` ``(H, W)``; boxes ``(x, y, w, h)``
in pixels of the frame (pixel-corner frame of :mod:`robcompose.geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.errors import InputError
from robcompose.geometry import mask_to_box
from robcompose.images import Image

F32 = NDArray[np.float32]
Status = Literal["ok", "no_robot", "several_blobs", "at_border", "moved"]
IntBox = tuple[int, int, int, int]

# Rounding to 8 bits alone leaves 1/sqrt(12) DN of noise: the smallest sigma that is real.
_QUANTISATION_SIGMA = 1.0 / math.sqrt(12.0)
# Side of the square over which per-pixel noise variances are pooled (few frames per pixel
# give a noisy variance; noise varies slowly across the image).
_NOISE_POOL_PX = 15
# Width of the coarse image used to find regions of interest.
_COARSE_WIDTH = 400


@dataclass(frozen=True)
class AutoCropParams:
    """Settings of ``crop auto``; the defaults suit a 1600x1200 ceiling camera.

    - ``noise_k``: a pixel changed if its colour moved more than ``noise_k`` measured noise
      sigmas from the background (chi-square, 3 dof: 4 -> about 1 false pixel in 900).
    - ``shadow_min_ratio``: darkest brightness ratio (frame / background) still taken as a
      shadow; darker pixels are robot whatever their colour (indoor shadows under several
      lamps keep more than half the light; a dark robot of the floor's hue does not).
    - ``shadow_max_chroma``: largest chroma change of a shadow relative to its brightness
      (radians, roughly): shadows on a real floor turn slightly bluer.
    - ``morph_radius_px``: closing radius that bridges gaps in the mask (pixels).
    - ``min_area_px`` / ``max_area_px``: a blob of robot size has this many pixels;
      ``max_area_px=None`` means a quarter of the frame.
    - ``use_roi``: find regions of change on a downscaled copy first (much faster; off
      means every pixel is tested at full resolution).
    """

    noise_k: float = 4.0
    shadow_min_ratio: float = 0.5
    shadow_max_chroma: float = 0.1
    morph_radius_px: int = 2
    min_area_px: int = 150
    max_area_px: int | None = None
    use_roi: bool = True

    def __post_init__(self) -> None:
        if not self.noise_k > 0:
            raise ValueError(f"noise_k must be > 0, got {self.noise_k}")
        if not 0.0 < self.shadow_min_ratio < 1.0:
            raise ValueError(f"shadow_min_ratio must be in (0, 1), got {self.shadow_min_ratio}")
        if self.shadow_max_chroma < 0:
            raise ValueError(f"shadow_max_chroma must be >= 0, got {self.shadow_max_chroma}")
        if self.morph_radius_px < 0:
            raise ValueError(f"morph_radius_px must be >= 0, got {self.morph_radius_px}")
        if self.min_area_px < 1:
            raise ValueError(f"min_area_px must be >= 1, got {self.min_area_px}")
        if self.max_area_px is not None and self.max_area_px < self.min_area_px:
            raise ValueError(
                f"max_area_px ({self.max_area_px}) must be >= min_area_px ({self.min_area_px})"
            )


@dataclass(frozen=True)
class _Level:
    """The model at one resolution: median colour ``mean`` ``(H, W, 3)`` and ``sigma``
    ``(H, W)``, the spread (DN per channel) of ``frame - model`` for an empty
    frame: sensor noise plus the model's own uncertainty, all float32."""

    mean: F32
    sigma: F32


class BackgroundModel:
    """Robust model of the empty scene: per-pixel median colour and measured noise.

    Build with :meth:`fit`. ``shape`` is the frames' ``(H, W, 3)``; ``noise_sigma`` the
    median measured sensor noise (DN) for reports; ``coarse_factor`` the downscale of the
    ROI pass.
    """

    def __init__(
        self, full: _Level, coarse: _Level, coarse_factor: int, noise_sigma: float
    ) -> None:
        self.full = full
        self.coarse = coarse
        self.coarse_factor = coarse_factor
        self.shape: tuple[int, int, int] = full.mean.shape
        self.noise_sigma = noise_sigma

    @classmethod
    def fit(cls, frames: Sequence[Image]) -> BackgroundModel:
        """Fit to empty-scene frames, BGR ``uint8`` ``(H, W, 3)``, all the same size.

        Exposure flicker is removed first (each frame divided by its per-channel median ratio
        to the median frame). The sensor noise is the per-pixel variance across frames pooled
        over 15x15 pixels; a single frame gets one global estimate (Immerkaer's).
        """
        if not frames:
            raise InputError("no background frames given", where="backgrounds")
        shape = frames[0].shape
        for i, f in enumerate(frames):
            if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
                raise InputError(
                    f"background frame {i} is not a BGR uint8 image", where="backgrounds"
                )
            if f.shape != shape:
                raise InputError(
                    f"background frame {i} is {f.shape[1]}x{f.shape[0]}, "
                    f"frame 0 is {shape[1]}x{shape[0]}",
                    where="backgrounds",
                )
        h, w = shape[:2]
        factor = max(1, w // _COARSE_WIDTH)
        gains = _relative_gains(frames)
        full, noise = _level(*_statistics(frames, gains), len(frames), rounding_var=0.0)
        coarse_size = (max(1, w // factor), max(1, h // factor))
        small = [
            cv2.resize(f.astype(np.float32) / g, coarse_size, interpolation=cv2.INTER_AREA)
            for f, g in zip(frames, gains, strict=True)
        ]
        # Frames are downscaled as uint8 at run time: their rounding adds 1/12 DN^2 there.
        ones = np.ones_like(gains)
        coarse, _ = _level(
            *_statistics(small, ones), len(frames), rounding_var=1.0 / 12.0 if factor > 1 else 0.0
        )
        return cls(full, coarse, factor, noise)


def _relative_gains(frames: Sequence[NDArray[np.generic]]) -> F32:
    """Per-channel gain ``(n, 3)`` of each frame against their median (on a subsample)."""
    if len(frames) == 1:
        return np.ones((1, 3), np.float32)
    h, w = frames[0].shape[:2]
    step = max(1, int(math.sqrt(h * w / 40000)))
    sub = np.stack([f[::step, ::step] for f in frames]).astype(np.float32)
    reference = np.median(sub, axis=0)
    return np.stack([_gain(s, reference) for s in sub])


def _statistics(frames: Sequence[NDArray[np.generic]], gains: F32) -> tuple[F32, F32 | None]:
    """Per-pixel median ``(H, W, 3)`` of the gain-corrected frames and their variance
    across frames ``(H, W)`` (mean over channels; None for one frame), computed in strips of
    rows so memory stays a few strips of the stack, not the whole stack in float."""
    n = len(frames)
    h, w = frames[0].shape[:2]
    mean = np.empty((h, w, 3), np.float32)
    var = np.empty((h, w), np.float32) if n > 1 else None
    rows = max(1, 2**22 // (n * w * 3))  # about 16 MB of float32 per strip
    for y in range(0, h, rows):
        block = np.stack([f[y : y + rows] for f in frames]).astype(np.float32)
        block /= gains[:, None, None, :]
        mean[y : y + rows] = np.median(block, axis=0)
        if var is not None:
            var[y : y + rows] = block.var(axis=0, ddof=1).mean(axis=2)
    return mean, var


def _level(mean: F32, var: F32 | None, n: int, *, rounding_var: float) -> tuple[_Level, float]:
    """The model at one resolution from its statistics, and its median sensor noise (DN)."""
    if var is not None:
        pooled = cv2.blur(var, (_NOISE_POOL_PX, _NOISE_POOL_PX), borderType=cv2.BORDER_REFLECT)
        sensor = np.sqrt(pooled).astype(np.float32)
    else:  # one frame: it is its own model
        sensor = np.full(mean.shape[:2], _single_frame_noise(mean), np.float32)
    np.maximum(sensor, _QUANTISATION_SIGMA, out=sensor)
    # frame - model also carries the model's error: the median of n samples has variance
    # pi / (2 n) sigma^2 (the mean's 1 / n for n <= 2; a single frame is its own model).
    model_var = 1.0 / n if n <= 2 else math.pi / (2.0 * n)
    sigma = np.sqrt(np.square(sensor) * (1.0 + model_var) + rounding_var).astype(np.float32)
    return _Level(mean, sigma), float(np.median(sensor))


def _single_frame_noise(frame: F32) -> float:
    """Noise sigma (DN) of one frame, Immerkaer's estimator (CVIU 1996): the mean absolute
    response to a mask that cancels planar and linear image structure, per channel.
    Texture adds to it, so with one frame the threshold errs on the safe (high) side."""
    kernel = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = np.abs(cv2.filter2D(frame, -1, kernel, borderType=cv2.BORDER_REPLICATE))
    return float(math.sqrt(math.pi / 2.0) / 6.0 * response[1:-1, 1:-1].mean())


def _gain(frame: F32, mean: F32) -> F32:
    """Per-channel gain ``(3,)`` of ``frame`` against the background (exposure flicker and
    white-balance drift): the median ratio of each channel over a regular subsample (robust
    while robots and shadows cover less than half the frame)."""
    step = max(1, int(math.sqrt(frame.shape[0] * frame.shape[1] / 40000)))
    f, m = frame[::step, ::step].reshape(-1, 3), mean[::step, ::step].reshape(-1, 3)
    return np.median(f / np.maximum(m, 1.0), axis=0).astype(np.float32)


def _robot_like(
    frame: F32, level: _Level, window: tuple[slice, slice], gain: F32, params: AutoCropParams
) -> NDArray[np.bool_]:
    """The change test inside ``window`` of ``level``: True where the frame differs from the
    gain-corrected background by more than ``noise_k`` sigmas and is not a shadow."""
    mean = level.mean[window] * gain
    n2 = np.maximum((mean * mean).sum(axis=2), 1.0)
    sigma2 = np.square(level.sigma[window])
    dot = (frame * mean).sum(axis=2)
    a = dot / n2
    chroma2 = np.maximum((frame * frame).sum(axis=2) - dot * a, 0.0)
    bright2 = np.square(a - 1.0) * n2
    k2 = np.float32(params.noise_k**2)
    changed = (chroma2 + bright2) > k2 * sigma2
    shadow_chroma2 = np.maximum(k2 * sigma2, np.float32(params.shadow_max_chroma**2) * a * a * n2)
    shadow = (a >= params.shadow_min_ratio) & (a < 1.0) & (chroma2 <= shadow_chroma2)
    return changed & ~shadow


@dataclass(frozen=True)
class FrameSegmentation:
    """Result of one frame: ``status``, a one-line ``message``, and the robot matte.

    ``box`` is ``(x, y, w, h)`` of the patch in the frame (None when nothing was found);
    ``alpha`` the soft matte inside it, float32 in [0, 1] ``(h, w)``; ``colour`` the robot
    colour there, BGR float32 ``(h, w, 3)`` with the floor unmixed from edge pixels. For
    ``several_blobs`` the patch holds all blobs of robot size (for inspection).
    ``mask`` is the full-size binary mask (``alpha >= 0.5``); ``gain`` the per-channel (B, G,
    R) gain of the frame against the background.
    """

    status: Status
    message: str
    frame_shape: tuple[int, int]
    box: IntBox | None = None
    alpha: F32 | None = None
    colour: F32 | None = None
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def mask(self) -> NDArray[np.bool_]:
        """Full-size ``(H, W)`` bool mask of the frame."""
        out = np.zeros(self.frame_shape, bool)
        if self.box is not None and self.alpha is not None:
            x, y, w, h = self.box
            out[y : y + h, x : x + w] = self.alpha >= 0.5
        return out

    def crop_bgra(self) -> Image | None:
        """The robot as a BGRA ``uint8`` crop of the patch (``ok`` frames), colour zero where
        transparent; None when there is no single robot."""
        if self.status != "ok" or self.alpha is None or self.colour is None:
            return None
        a8 = np.round(self.alpha * 255.0).astype(np.uint8)
        bgr = np.clip(np.round(self.colour), 0, 255).astype(np.uint8)
        bgr[a8 == 0] = 0
        return np.asarray(np.dstack([bgr, a8]), dtype=np.uint8)


def _kernel(radius: int) -> NDArray[np.uint8]:
    return np.asarray(
        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)), np.uint8
    )


def _regions_of_interest(
    small: F32, model: BackgroundModel, gain: F32, params: AutoCropParams
) -> list[IntBox]:
    """Boxes (full-resolution pixels) around the changes seen on ``small``, the frame
    downscaled to the coarse level; boxes may overlap (their pixels are then tested twice)."""
    h, w = model.shape[:2]
    f = model.coarse_factor
    ch, cw = small.shape[:2]
    full_window = (slice(0, ch), slice(0, cw))
    changed = _robot_like(small, model.coarse, full_window, gain, params).astype(np.uint8)
    # A robot of min_area_px covers 3x3 coarse pixels or more: a 2x2 opening keeps it and
    # drops the lone noise pixels. Growing the rest by the margin joins nearby changes into
    # one region each.
    opened = cv2.morphologyEx(changed, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8))
    margin = math.ceil((params.morph_radius_px + 4) / f) + 2  # coarse pixels
    grown = cv2.dilate(opened, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8))
    _, _, stats, _ = cv2.connectedComponentsWithStats(grown, connectivity=8)
    boxes: list[IntBox] = []
    for x, y, bw, bh, _area in stats[1:].tolist():
        x0, y0 = x * f, y * f
        x1, y1 = min(w, (x + bw) * f), min(h, (y + bh) * f)
        boxes.append((x0, y0, x1 - x0, y1 - y0))
    return boxes


def segment_frame(
    model: BackgroundModel, frame: Image, params: AutoCropParams | None = None
) -> FrameSegmentation:
    """Find the one robot in ``frame`` (BGR ``uint8``, the model's size).

    Raises :class:`InputError` if the frame's size differs from the background's; every other
    outcome is a status: ``ok`` (one blob of robot size), ``no_robot``, ``several_blobs``,
    ``at_border`` (the robot touches the frame edge, so its crop would be cut).
    """
    p = params or AutoCropParams()
    h, w = model.shape[:2]
    if frame.shape != model.shape:
        raise InputError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the background is {w}x{h}")
    shape = (h, w)
    coarse_ok = p.use_roi and model.coarse_factor > 1
    # A robot must span a few coarse pixels to be seen by the ROI pass.
    coarse_ok = coarse_ok and p.min_area_px >= (3 * model.coarse_factor) ** 2
    if coarse_ok:
        ch, cw = model.coarse.mean.shape[:2]
        small = cv2.resize(frame, (cw, ch), interpolation=cv2.INTER_AREA).astype(np.float32)
        gain = _gain(small, model.coarse.mean)
        boxes = _regions_of_interest(small, model, gain, p)
    else:
        gain = _gain(frame.astype(np.float32), model.full.mean)
        boxes = [(0, 0, w, h)]
    gains = _as_tuple(gain)
    if not boxes:
        return FrameSegmentation("no_robot", "no change from the background", shape, gain=gains)

    # Work inside the union of the boxes; test only the boxes themselves.
    ux0, uy0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    ux1 = max(b[0] + b[2] for b in boxes)
    uy1 = max(b[1] + b[3] for b in boxes)
    raw = np.zeros((uy1 - uy0, ux1 - ux0), np.uint8)
    for bx, by, bw, bh in boxes:
        window = (slice(by, by + bh), slice(bx, bx + bw))
        part = frame[window].astype(np.float32)
        raw[by - uy0 : by - uy0 + bh, bx - ux0 : bx - ux0 + bw] = _robot_like(
            part, model.full, window, gain, p
        )
    clean = cv2.morphologyEx(raw, cv2.MORPH_OPEN, _kernel(1))
    if p.morph_radius_px > 0:
        clean = cv2.morphologyEx(clean, cv2.MORPH_CLOSE, _kernel(p.morph_radius_px))
    _, labels, stats, _ = cv2.connectedComponentsWithStats(clean, connectivity=8)
    max_area = p.max_area_px if p.max_area_px is not None else (h * w) // 4
    areas = stats[1:, cv2.CC_STAT_AREA]
    robots = [i + 1 for i, a in enumerate(areas) if p.min_area_px <= a <= max_area]
    if not robots:
        message = "no change from the background"
        if areas.size:
            message = (
                f"no blob of robot size ({p.min_area_px}..{max_area} px); "
                f"largest {int(areas.max())} px"
            )
        return FrameSegmentation("no_robot", message, shape, gain=gains)
    if len(robots) > 1:
        blobs = np.isin(labels, robots)
        bx, by, bw, bh = _int_box(blobs)
        alpha = blobs[by : by + bh, bx : bx + bw].astype(np.float32)
        sizes = ", ".join(str(int(areas[i - 1])) for i in robots)
        return FrameSegmentation(
            "several_blobs",
            f"{len(robots)} blobs of robot size ({sizes} px)",
            shape,
            (bx + ux0, by + uy0, bw, bh),
            alpha,
            None,
            gains,
        )
    return _matte(frame, model, labels == robots[0], (ux0, uy0), gain, p)


def _int_box(mask: NDArray[np.bool_]) -> IntBox:
    """Tight integer box of a mask known to be non-empty."""
    box = mask_to_box(mask)
    if box is None:
        raise ValueError("empty mask has no box")
    x, y, w, h = (int(v) for v in box)
    return x, y, w, h


def _fill_largest(mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The largest outer contour of ``mask``, filled (holes of floor colour become robot)."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros_like(mask)
    if contours:
        biggest = max(contours, key=cv2.contourArea)
        cv2.drawContours(out, [biggest], -1, 1, thickness=cv2.FILLED)
    return out


def _matte(
    frame: Image,
    model: BackgroundModel,
    blob: NDArray[np.bool_],
    offset: tuple[int, int],
    gain: F32,
    p: AutoCropParams,
) -> FrameSegmentation:
    """Fill the blob's outer contour and matte its edge: each edge pixel's coverage ``c`` is
    the projection of its change ``F - B`` on the local robot-minus-floor colour ``R - B``
    (``R`` averaged over pixels at least 2 px inside); the mask is ``c >= 0.5``."""
    h, w = model.shape[:2]
    bx, by, bw, bh = _int_box(blob)
    m = 8  # margin: the matted edge reaches 2 px beyond the blob, the floor ring 3..8 px
    x0, y0 = max(0, bx + offset[0] - m), max(0, by + offset[1] - m)
    x1, y1 = min(w, bx + offset[0] + bw + m), min(h, by + offset[1] + bh + m)
    window = (slice(y0, y1), slice(x0, x1))
    # The blob (in the coordinates of ``offset``) copied into the window.
    local = np.zeros((y1 - y0, x1 - x0), np.uint8)
    ox, oy = offset
    sx0, sy0 = max(x0, ox), max(y0, oy)
    sx1, sy1 = min(x1, ox + blob.shape[1]), min(y1, oy + blob.shape[0])
    local[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = blob[sy0 - oy : sy1 - oy, sx0 - ox : sx1 - ox]
    filled = _fill_largest(local)

    F = frame[window].astype(np.float32)
    B = model.full.mean[window] * gain
    sigma = model.full.sigma[window]
    k3 = _kernel(1)
    # The floor beside the robot may lie in its shadow: scale the background by the
    # brightness ratio measured on the floor ring 3+ px outside the blob.
    outer = (cv2.dilate(filled, k3, iterations=3) == 0).astype(np.float32)
    ratio = (F * B).sum(axis=2) / np.maximum((B * B).sum(axis=2), 1.0)
    ring = cv2.blur(outer, (9, 9))
    local_ratio = np.where(
        ring > 0.02, cv2.blur(ratio * outer, (9, 9)) / np.maximum(ring, 1e-6), 1.0
    ).astype(np.float32)
    B = B * local_ratio[..., None]
    inner = cv2.erode(filled, k3, iterations=2).astype(np.float32)
    band = (cv2.dilate(filled, k3, iterations=2) > 0) & (inner == 0)
    weight = cv2.blur(inner, (7, 7))
    robot_colour = cv2.blur(F * inner[..., None], (7, 7)) / np.maximum(weight, 1e-6)[..., None]
    contrast = robot_colour - B
    contrast2 = (contrast * contrast).sum(axis=2)
    change = F - B
    coverage = (change * contrast).sum(axis=2) / np.maximum(contrast2, 1e-6)
    k2 = np.float32(p.noise_k**2)
    significant = (change * change).sum(axis=2) > k2 * np.square(sigma)
    usable = band & (weight > 0.02) & (contrast2 > k2 * np.square(sigma))
    alpha = filled.astype(np.float32)
    alpha[usable] = np.clip(coverage[usable], 0.0, 1.0)
    alpha[band & ~significant] = 0.0  # no measurable change: floor
    # Re-fill: the matte only moves the edge; floor-coloured insides stay robot.
    solid = _fill_largest((alpha >= 0.5).astype(np.uint8)).astype(bool)
    alpha[solid & (alpha < 0.5)] = 1.0
    near = cv2.dilate(solid.astype(np.uint8), k3) > 0
    alpha[~near] = 0.0  # soft edge: at most one pixel outside the mask
    # Unmix the floor from edge pixels: F = c R + (1 - c) B  =>  R = B + (F - B) / c; below
    # c = 1/2 that would amplify noise more than twofold, so the local robot colour is used.
    colour = F.copy()
    soft = (alpha > 0) & (alpha < 1) & usable
    c = alpha[soft][:, None]
    unmixed = np.clip(B[soft] + change[soft] / np.maximum(c, 0.5), 0.0, 255.0)
    colour[soft] = np.where(c >= 0.5, unmixed, robot_colour[soft])

    tight = mask_to_box(alpha > 0)
    if tight is None:
        gains = _as_tuple(gain)
        return FrameSegmentation("no_robot", "the blob vanished at matting", (h, w), gain=gains)
    tx, ty, tw, th = (int(v) for v in tight)
    box = (x0 + tx, y0 + ty, tw, th)
    alpha = alpha[ty : ty + th, tx : tx + tw]
    colour = colour[ty : ty + th, tx : tx + tw]
    status: Status = "ok"
    message = f"robot of {int(solid.sum())} px at box {list(box)}"
    if box[0] == 0 or box[1] == 0 or box[0] + box[2] == w or box[1] + box[3] == h:
        status, message = "at_border", f"robot touches the frame edge (box {list(box)})"
    return FrameSegmentation(status, message, (h, w), box, alpha, colour, _as_tuple(gain))


def _as_tuple(gain: F32) -> tuple[float, float, float]:
    return float(gain[0]), float(gain[1]), float(gain[2])
