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
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.crops.params import (
    ADAPT_FRACTION,
    ADAPT_MIN_FRAMES,
    DEFAULT_MIN_AREA_PX,
    AutoCropParams,
    IntBox,
)
from robcompose.errors import InputError
from robcompose.geometry import mask_to_box
from robcompose.images import Image

F32 = NDArray[np.float32]
Status = Literal[
    "ok", "no_robot", "several_blobs", "wrong_count", "at_border", "moved", "unlabelled"
]

# Rounding to 8 bits alone leaves 1/sqrt(12) DN of noise: the smallest sigma that is real.
_QUANTISATION_SIGMA = 1.0 / math.sqrt(12.0)
# Side of the square over which per-pixel noise variances are pooled (few frames per pixel
# give a noisy variance; noise varies slowly across the image).
_NOISE_POOL_PX = 15
# Width of the coarse image used to find regions of interest.
_COARSE_WIDTH = 400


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


# Reference brightness (DN) from which a pixel's ratio frame / background is a good gain
# measurement; darker floors use a least-squares ratio of sums instead.
_GAIN_MIN_DN = 12.0


def robust_gain(
    frame: NDArray[np.floating], reference: NDArray[np.floating], valid: NDArray[np.bool_] | None
) -> F32:
    """Per-channel gain ``(C,)`` of ``frame`` against ``reference`` (both ``(H, W, C)`` or
    ``(H, W)`` float, the same size): exposure flicker, auto-gain and white-balance drift.

    On a regular subsample (about 40 000 pixels, only ``valid`` ones when given): the median
    ratio over the pixels of at least ``_GAIN_MIN_DN``; on a darker floor (fewer than 5 %
    such pixels) the least-squares gain ``sum(f r) / sum(r r)`` over the pixels whose change
    lies in the middle 90 % (robots, LEDs and shadows are the tails). Robust while robots
    cover less than half the frame; never 0 on a black floor (a gain that cannot be measured
    is 1).
    """
    step = max(1, int(math.sqrt(frame.shape[0] * frame.shape[1] / 40000)))
    channels = 1 if frame.ndim == 2 else frame.shape[2]
    f = frame[::step, ::step].reshape(-1, channels).astype(np.float64)
    r = reference[::step, ::step].reshape(-1, channels).astype(np.float64)
    if valid is not None:
        keep = valid[::step, ::step].reshape(-1)
        f, r = f[keep], r[keep]
    gains = np.ones(channels, np.float32)
    for c in range(channels):
        fc, rc = f[:, c], r[:, c]
        if fc.size == 0:
            continue
        bright = rc >= _GAIN_MIN_DN
        if bright.sum() >= max(200, 0.05 * rc.size):
            gains[c] = float(np.median(fc[bright] / rc[bright]))
            continue
        d = fc - rc
        lo, hi = np.quantile(d, [0.05, 0.95])
        mid = (d >= lo) & (d <= hi)
        denominator = float((rc[mid] * rc[mid]).sum())
        if denominator > 1.0 * mid.sum():  # a mean reference level of at least 1 DN
            gains[c] = float((fc[mid] * rc[mid]).sum() / denominator)
    return np.clip(gains, 0.1, 10.0).astype(np.float32)


def _gain(frame: F32, mean: F32) -> F32:
    """Per-channel gain ``(3,)`` of ``frame`` against the background (:func:`robust_gain`)."""
    return robust_gain(frame, mean, None)


# The 25th percentile of a chi-square variable with 3 degrees of freedom, divided by 3: what
# the per-channel mean squared residual of an unchanged pixel reaches one time in four.
_CHI2_3_Q25_PER_DOF = 1.2125 / 3.0


def _noise_scale(
    frame: NDArray[np.floating],
    level: _Level,
    gain: F32,
    valid: NDArray[np.bool_] | None,
) -> float:
    """How much noisier ``frame`` is than the model expects (>= 1): from the 25th percentile
    of ``|F - g B|^2 / (3 sigma^2)`` over a subsample of pixels (robots and shadows, the
    changed pixels, sit in the upper tail while they cover less than 3/4 of the frame)."""
    step = max(1, int(math.sqrt(frame.shape[0] * frame.shape[1] / 40000)))
    f = frame[::step, ::step].astype(np.float32)
    b = level.mean[::step, ::step] * gain
    s2 = np.square(level.sigma[::step, ::step])
    r2 = np.square(f - b).mean(axis=2) / np.maximum(s2, 1e-6)
    if valid is not None:
        r2 = r2[valid[::step, ::step]]
    if r2.size == 0:
        return 1.0
    return max(1.0, math.sqrt(float(np.quantile(r2, 0.25)) / _CHI2_3_Q25_PER_DOF))


def _robot_like(
    frame: F32,
    level: _Level,
    window: tuple[slice, slice],
    gain: F32,
    params: AutoCropParams,
    noise_scale: float = 1.0,
) -> NDArray[np.bool_]:
    """The change test inside ``window`` of ``level``: True where the frame differs from the
    gain-corrected background by more than ``noise_k`` sigmas and is not a shadow."""
    mean = level.mean[window] * gain
    n2 = np.maximum((mean * mean).sum(axis=2), 1.0)
    sigma2 = np.square(level.sigma[window] * np.float32(noise_scale))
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
    """One robot of a frame (or why there is none): ``status``, a one-line ``message``, the
    robot matte.

    ``box`` is ``(x, y, w, h)`` of the patch in the frame (None when nothing was found);
    ``alpha`` the soft matte inside it, float32 in [0, 1] ``(h, w)``; ``colour`` the robot
    colour there, BGR float32 ``(h, w, 3)`` with the floor unmixed from edge pixels. For
    ``several_blobs`` / ``wrong_count`` the patch holds all blobs of robot size (for
    inspection). ``mask`` is the full-size binary mask (``alpha >= 0.5``); ``gain`` the
    per-channel (B, G, R) gain of the frame against the background; ``noise_scale`` how
    much noisier the frame was than the background model (1 = as measured).
    """

    status: Status
    message: str
    frame_shape: tuple[int, int]
    box: IntBox | None = None
    alpha: F32 | None = None
    colour: F32 | None = None
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_scale: float = 1.0

    @property
    def mask(self) -> NDArray[np.bool_]:
        """Full-size ``(H, W)`` bool mask of the frame."""
        out = np.zeros(self.frame_shape, bool)
        if self.box is not None and self.alpha is not None:
            x, y, w, h = self.box
            out[y : y + h, x : x + w] = self.alpha >= 0.5
        return out

    @property
    def centre(self) -> tuple[float, float] | None:
        """Centre ``(x, y)`` of the robot's mask (alpha-weighted, pixel-corner frame)."""
        if self.box is None or self.alpha is None or float(self.alpha.sum()) <= 0:
            return None
        ys, xs = np.mgrid[0 : self.alpha.shape[0], 0 : self.alpha.shape[1]] + 0.5
        total = float(self.alpha.sum())
        return (
            self.box[0] + float((self.alpha * xs).sum()) / total,
            self.box[1] + float((self.alpha * ys).sum()) / total,
        )

    def crop_bgra(self) -> Image | None:
        """The robot as a BGRA ``uint8`` crop of the patch (``ok`` frames), colour zero where
        transparent; None when there is no single robot."""
        if self.status != "ok" or self.alpha is None or self.colour is None:
            return None
        a8 = np.round(self.alpha * 255.0).astype(np.uint8)
        bgr = np.clip(np.round(self.colour), 0, 255).astype(np.uint8)
        bgr[a8 == 0] = 0
        return np.asarray(np.dstack([bgr, a8]), dtype=np.uint8)


@dataclass(frozen=True)
class SceneSegmentation:
    """Every robot of one frame: the frame's ``status`` (``ok`` when the robots could be
    cut; ``no_robot``, ``several_blobs``, ``wrong_count`` otherwise), a one-line ``message``
    and ``robots``, one :class:`FrameSegmentation` per robot (``ok`` or ``at_border``),
    ordered top to bottom, then left to right. ``blobs`` is the frame's failure patch (all
    blobs of robot size) when the status is not ``ok``."""

    status: Status
    message: str
    frame_shape: tuple[int, int]
    robots: tuple[FrameSegmentation, ...] = ()
    blobs: FrameSegmentation | None = None
    gain: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_scale: float = 1.0

    @property
    def mask(self) -> NDArray[np.bool_]:
        """Full-size ``(H, W)`` bool: every robot's mask (the blobs of a failed frame)."""
        out = np.zeros(self.frame_shape, bool)
        for r in self.robots:
            out |= r.mask
        if self.blobs is not None:
            out |= self.blobs.mask
        return out


def _kernel(radius: int) -> NDArray[np.uint8]:
    return np.asarray(
        cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1)), np.uint8
    )


def _regions_of_interest(
    small: F32,
    model: BackgroundModel,
    gain: F32,
    params: AutoCropParams,
    noise_scale: float,
    excluded: NDArray[np.bool_] | None,
) -> list[IntBox]:
    """Boxes (full-resolution pixels) around the changes seen on ``small``, the frame
    downscaled to the coarse level; boxes may overlap (their pixels are then tested twice)."""
    h, w = model.shape[:2]
    f = model.coarse_factor
    ch, cw = small.shape[:2]
    full_window = (slice(0, ch), slice(0, cw))
    changed = _robot_like(small, model.coarse, full_window, gain, params, noise_scale)
    if excluded is not None:
        coarse_excluded = cv2.resize(
            excluded.astype(np.uint8), (cw, ch), interpolation=cv2.INTER_AREA
        )
        changed &= np.asarray(coarse_excluded) == 0
    # A robot of min_area_px covering 3x3 coarse pixels or more survives a 2x2 opening, which
    # drops the lone noise pixels. A smaller one (an LED robot) may be one or two coarse
    # pixels: every changed coarse pixel is kept (the coarse model's noise is measured at its
    # own scale, so a robot visible at full resolution changes its coarse pixels by about as
    # many sigmas). Growing the rest by the margin joins nearby changes into one region each.
    opened = changed.astype(np.uint8)
    if params.min_area() >= (3 * f) ** 2:
        opened = np.asarray(
            cv2.morphologyEx(opened, cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)), np.uint8
        )
    margin = math.ceil((params.morph_radius_px + 4) / f) + 2  # coarse pixels
    grown = cv2.dilate(opened, np.ones((2 * margin + 1, 2 * margin + 1), np.uint8))
    _, _, stats, _ = cv2.connectedComponentsWithStats(grown, connectivity=8)
    boxes: list[IntBox] = []
    for x, y, bw, bh, _area in stats[1:].tolist():
        x0, y0 = x * f, y * f
        x1, y1 = min(w, (x + bw) * f), min(h, (y + bh) * f)
        boxes.append((x0, y0, x1 - x0, y1 - y0))
    if len(boxes) > _MAX_ROI_BOXES:  # speckle: the full-resolution test of the whole frame
        return [(0, 0, w, h)]
    return boxes


# More blobs than this in one frame is noise, not robots: the frame is reported as such.
_MAX_BLOBS = 200
# More regions of change than this on the coarse copy: test the whole frame instead.
_MAX_ROI_BOXES = 400


def segment_frame(
    model: BackgroundModel, frame: Image, params: AutoCropParams | None = None
) -> FrameSegmentation:
    """Find the one robot in ``frame`` (BGR ``uint8``, the model's size); ``params.robots``
    is taken as 1.

    Raises :class:`InputError` if the frame's size differs from the background's; every other
    outcome is a status: ``ok`` (one blob of robot size), ``no_robot``, ``several_blobs``,
    ``at_border`` (the robot touches the frame edge, so its crop would be cut).
    """
    p = replace(params or AutoCropParams(), robots=1)
    scene = segment_robots(model, frame, p)
    if scene.status == "ok":  # the one robot not cut by the edge, if any
        return next((r for r in scene.robots if r.status == "ok"), scene.robots[0])
    if scene.blobs is not None:
        return scene.blobs
    return FrameSegmentation(
        scene.status,
        scene.message,
        scene.frame_shape,
        gain=scene.gain,
        noise_scale=scene.noise_scale,
    )


@dataclass(frozen=True)
class _Changes:
    """The blobs of change of one frame, before the size filter: ``labels`` / ``clean``
    (the opened and closed change mask) cover the window at ``origin`` (x, y; frame pixels),
    ``groups`` are the label numbers of each candidate robot (LED blobs grouped by size),
    ``sizes`` their areas in pixels. ``failure`` (status, message) when the frame has no
    change or only noise; then the arrays are empty."""

    gain: F32
    scale: float
    excluded: NDArray[np.bool_] | None
    origin: tuple[int, int] = (0, 0)
    labels: NDArray[np.int32] = field(default_factory=lambda: np.zeros((0, 0), np.int32))
    clean: NDArray[np.uint8] = field(default_factory=lambda: np.zeros((0, 0), np.uint8))
    groups: list[list[int]] = field(default_factory=list)
    sizes: list[int] = field(default_factory=list)
    failure: tuple[Status, str] | None = None


def _changes(model: BackgroundModel, frame: Image, p: AutoCropParams) -> _Changes:
    """The blobs of change of ``frame`` (BGR ``uint8``, the model's size): gain, noise scale,
    the coarse regions of interest, the full-resolution change test inside them, opening and
    closing, connected blobs grouped into candidate robots."""
    h, w = model.shape[:2]
    if frame.shape != model.shape:
        raise InputError(f"frame is {frame.shape[1]}x{frame.shape[0]}, the background is {w}x{h}")
    excluded = p.excluded((h, w))
    valid = None if excluded is None else ~excluded
    full_frame = frame.astype(np.float32)
    gain = robust_gain(full_frame, model.full.mean, valid)
    scale = _noise_scale(full_frame, model.full, gain, valid) if p.frame_noise else 1.0
    if p.use_roi and model.coarse_factor > 1:
        ch, cw = model.coarse.mean.shape[:2]
        small = cv2.resize(frame, (cw, ch), interpolation=cv2.INTER_AREA).astype(np.float32)
        boxes = _regions_of_interest(small, model, gain, p, scale, excluded)
    else:
        boxes = [(0, 0, w, h)]
    if not boxes:
        nothing: tuple[Status, str] = ("no_robot", "no change from the background")
        return _Changes(gain, scale, excluded, failure=nothing)

    # Work inside the union of the boxes; test only the boxes themselves.
    ux0, uy0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    ux1 = max(b[0] + b[2] for b in boxes)
    uy1 = max(b[1] + b[3] for b in boxes)
    raw = np.zeros((uy1 - uy0, ux1 - ux0), np.uint8)
    for bx, by, bw, bh in boxes:
        window = (slice(by, by + bh), slice(bx, bx + bw))
        raw[by - uy0 : by - uy0 + bh, bx - ux0 : bx - ux0 + bw] = _robot_like(
            full_frame[window], model.full, window, gain, p, scale
        )
    if excluded is not None:
        raw[excluded[uy0:uy1, ux0:ux1]] = 0
    clean = cv2.morphologyEx(raw, cv2.MORPH_OPEN, _kernel(1))
    if p.morph_radius_px > 0:
        clean = cv2.morphologyEx(clean, cv2.MORPH_CLOSE, _kernel(p.morph_radius_px))
    count, blob_labels, stats, _ = cv2.connectedComponentsWithStats(clean, connectivity=8)
    if count - 1 > _MAX_BLOBS:
        message = f"{count - 1} blobs of change: {_noise_hint(model, scale)}"
        return _Changes(gain, scale, excluded, failure=("several_blobs", message))
    areas = stats[1:, cv2.CC_STAT_AREA]
    labels: NDArray[np.int32] = np.asarray(blob_labels, np.int32)
    max_area = p.max_area((h, w))
    groups = _group_blobs(labels, np.asarray(stats), p.robot_size_px, max_area)
    groups = _merge_enclosed(groups, labels, np.asarray(clean, np.uint8))
    sizes = [int(sum(areas[i - 1] for i in g)) for g in groups]
    return _Changes(
        gain, scale, excluded, (ux0, uy0), labels, np.asarray(clean, np.uint8), groups, sizes
    )


def _noise_hint(model: BackgroundModel, scale: float) -> str:
    return (
        f"noise measured {model.noise_sigma * scale:.2f} DN looks too low for these frames; "
        "give more empty frames or raise --noise-k (e.g. 16)"
    )


def robot_area_seen(
    model: BackgroundModel, frames: Iterable[Image], params: AutoCropParams | None = None
) -> tuple[int, int] | None:
    """The area in pixels of the smallest robot ``frames`` show, and the number of frames
    that showed it: per frame, the ``params.robots``-th largest blob of change (of at least
    ``DEFAULT_MIN_AREA_PX``, LED blobs grouped by ``robot_size_px``), median over the frames
    that have that many. None when ``params.robots`` is None (any number of robots: no count
    says which blob is the smallest robot) or fewer than ``ADAPT_MIN_FRAMES`` frames do."""
    p = params or AutoCropParams()
    if p.robots is None:
        return None
    probe = replace(p, min_area_px=DEFAULT_MIN_AREA_PX, max_area_px=None)
    shape = (model.shape[0], model.shape[1])
    smallest = []
    for frame in frames:
        found = _changes(model, frame, probe)
        if found.failure is not None:
            continue
        cut = _touches_edge(found.labels, found.groups, found.origin, shape, found.excluded)
        whole = zip(found.sizes, cut, strict=True)  # a box at the rim is not a robot's size
        sizes = sorted((a for a, c in whole if not c and a >= DEFAULT_MIN_AREA_PX), reverse=True)
        if len(sizes) >= p.robots:
            smallest.append(sizes[p.robots - 1])
    if len(smallest) < ADAPT_MIN_FRAMES:
        return None
    return int(np.median(smallest)), len(smallest)


def adapted_min_area(area_px: int) -> int:
    """The smallest-robot setting for robots of ``area_px`` pixels: ``ADAPT_FRACTION`` of it
    (a robot seen at another distance, partly in shadow or split by a dark stripe still
    passes; floor speckle and flicker blobs do not), never below ``DEFAULT_MIN_AREA_PX``."""
    return max(DEFAULT_MIN_AREA_PX, round(ADAPT_FRACTION * area_px))


def segment_robots(
    model: BackgroundModel, frame: Image, params: AutoCropParams | None = None
) -> SceneSegmentation:
    """Find every robot in ``frame`` (BGR ``uint8``, the model's size).

    Blobs of change (robot pixels that are not shadow) are grouped into robots (by
    ``robot_size_px`` when given), kept if of robot size, and each is filled and matted on
    its own (the other robots' pixels are neither its floor nor its edge). The frame's
    status says whether the count fits ``params.robots``; each robot's whether it touches the
    frame edge or an excluded region. Raises :class:`InputError` if the frame's size differs
    from the background's.
    """
    p = params or AutoCropParams()
    shape = (model.shape[0], model.shape[1])
    changes = _changes(model, frame, p)
    gain, scale, excluded = changes.gain, changes.scale, changes.excluded
    gains = _as_tuple(gain)
    min_area, max_area = p.min_area(), p.max_area(shape)

    def failed(
        status: Status, message: str, blobs: FrameSegmentation | None = None
    ) -> SceneSegmentation:
        return SceneSegmentation(status, message, shape, (), blobs, gains, scale)

    if changes.failure is not None:
        return failed(*changes.failure)
    labels, clean = changes.labels, changes.clean
    groups, sizes = changes.groups, changes.sizes
    ux0, uy0 = changes.origin
    noise_hint = _noise_hint(model, scale)
    robots = [g for g, a in zip(groups, sizes, strict=True) if min_area <= a <= max_area]
    if not robots:
        if not sizes:
            return failed("no_robot", "no change from the background")
        largest = max(sizes)
        hint = (
            "a smaller robot? lower --min-area or give --size"
            if largest < min_area
            else "a larger robot or a lighting change? raise --max-area or give --size"
        )
        return failed(
            "no_robot",
            f"no blob of robot size ({min_area}..{max_area} px); largest {largest} px: {hint}",
        )
    robot_sizes = [a for a in sizes if min_area <= a <= max_area]
    listed = ", ".join(str(a) for a in robot_sizes[:8]) + (" ..." if len(robot_sizes) > 8 else "")
    # A blob cut by the frame edge or an excluded region (a cable, a box at the border that
    # the background lacks) cannot be cropped: it is reported (at_border), and the count
    # of robots a frame must hold is of the others, unless they are all cut.
    cut = _touches_edge(np.asarray(labels), robots, (ux0, uy0), shape, excluded)
    whole = sum(not c for c in cut)
    if whole < len(robots):  # shown after the sizes: "(523, 1053 px, 1 cut by the edge)"
        listed += f" px, {len(robots) - whole} cut by the edge or an excluded region"
    else:
        listed += " px"
    if p.robots is not None and p.robots not in (len(robots), whole):
        blobs_mask = np.isin(labels, [i for g in robots for i in g])
        bx, by, bw, bh = _int_box(blobs_mask)
        patch = FrameSegmentation(
            "several_blobs" if p.robots == 1 else "wrong_count",
            "",
            shape,
            (bx + ux0, by + uy0, bw, bh),
            blobs_mask[by : by + bh, bx : bx + bw].astype(np.float32),
            None,
            gains,
            scale,
        )
        if p.robots == 1:
            hint = "several robots? use --robots N or --robots auto; a distractor? --ignore/--roi"
            if len(robots) > 20:
                hint = noise_hint
            message = f"{len(robots)} blobs of robot size ({listed}): {hint}"
            return failed("several_blobs", message, replace(patch, message=message))
        message = f"{len(robots)} robots of robot size ({listed}), expected {p.robots}"
        if len(robots) > 3 * p.robots + 5:
            message += f": {noise_hint}"
        elif len(robots) > p.robots and p.robot_size_px is None:
            message += ": robots seen as a few LEDs each? give --size PX (the type's size)"
        elif len(robots) > p.robots:
            message += ": a distractor? --ignore MASK or --roi X,Y,W,H"
        else:
            message += ": robots touching each other, or smaller than --min-area?"
        return failed("wrong_count", message, replace(patch, status="wrong_count", message=message))
    every = clean > 0
    found = []
    for group in robots:
        blob = np.isin(labels, group)
        found.append(
            _matte(frame, model, blob, every & ~blob, (ux0, uy0), gain, p, scale, excluded)
        )
    found.sort(
        key=lambda r: (r.box[1] + r.box[3] / 2, r.box[0] + r.box[2] / 2) if r.box else (0, 0)
    )
    message = f"{len(found)} robot{'s' if len(found) != 1 else ''} ({listed})"
    return SceneSegmentation("ok", message, shape, tuple(found), None, gains, scale)


def _touches_edge(
    labels: NDArray[np.int32],
    groups: list[list[int]],
    origin: tuple[int, int],
    shape: tuple[int, int],
    excluded: NDArray[np.bool_] | None,
) -> list[bool]:
    """Whether each group's blobs (``labels`` of the window at ``origin``) come within a
    pixel of the frame edge or of an ``excluded`` pixel (its matte would be cut there)."""
    h, w = shape
    ox, oy = origin
    out = []
    for group in groups:
        blob = np.isin(labels, group)
        x, y, bw, bh = _int_box(blob)
        x0, y0, x1, y1 = x + ox, y + oy, x + ox + bw, y + oy + bh
        cut = x0 <= 1 or y0 <= 1 or x1 >= w - 1 or y1 >= h - 1
        if not cut and excluded is not None:
            window = excluded[max(0, y0 - 2) : y1 + 2, max(0, x0 - 2) : x1 + 2]
            padded = np.zeros(window.shape, np.uint8)
            py, px = y0 - max(0, y0 - 2), x0 - max(0, x0 - 2)
            padded[py : py + bh, px : px + bw] = blob[y : y + bh, x : x + bw]
            grown = cv2.dilate(padded, np.ones((5, 5), np.uint8))
            cut = bool((grown.astype(bool) & window).any())
        out.append(cut)
    return out


def _group_blobs(
    labels: NDArray[np.int32],
    stats: NDArray[np.int32],
    size_px: float | None,
    max_area: int,
) -> list[list[int]]:
    """Labels of the blobs grouped into robots: each blob alone, or with ``size_px``, blobs
    merged greedily (closest pairs first) while the group still fits in ``1.25 size_px``
    (the largest distance between its pixels): a robot seen as a few separate LEDs.

    Hand-written: OpenCV and scikit-image have no clustering under a diameter limit, and the
    few blobs of a frame make one pass over the close pairs cheap."""
    n = stats.shape[0] - 1
    groups = [[i] for i in range(1, n + 1)]
    if size_px is None or n < 2:
        return groups
    limit = 1.25 * size_px
    # Hull points of each blob: the largest distance within a union is between hull points.
    hulls: dict[int, NDArray[np.float64]] = {}
    for i in range(1, n + 1):
        x, y, bw, bh, area = stats[i].tolist()
        if area > max_area or max(bw, bh) > limit:
            continue
        ys, xs = np.nonzero(labels[y : y + bh, x : x + bw] == i)
        pts = np.stack([xs + x, ys + y], axis=1).astype(np.float32)
        hull = cv2.convexHull(pts).reshape(-1, 2)
        hulls[i] = hull.astype(np.float64)
    # Candidate pairs (boxes closer than the limit), closest first; each merge is checked
    # against the groups as they are by then (union-find over the blobs).
    boxes = {i: stats[i, :4].astype(np.float64) for i in hulls}
    pairs = []
    keys = sorted(hulls)
    for ai, a in enumerate(keys):
        ax, ay, aw, ah = boxes[a]
        for b in keys[ai + 1 :]:
            bx, by, bw, bh = boxes[b]
            gx = max(0.0, max(ax, bx) - min(ax + aw, bx + bw))
            gy = max(0.0, max(ay, by) - min(ay + ah, by + bh))
            if math.hypot(gx, gy) <= limit:
                gap = float(np.sqrt(((hulls[a][:, None] - hulls[b][None]) ** 2).sum(axis=2).min()))
                if gap <= limit:
                    pairs.append((gap, a, b))
    root = {i: i for i in hulls}
    points = dict(hulls)

    def find(i: int) -> int:
        while root[i] != i:
            i = root[i]
        return i

    for _, a, b in sorted(pairs):
        ra, rb = find(a), find(b)
        if ra == rb:
            continue
        both = np.concatenate([points[ra], points[rb]])
        d = both[:, None, :] - both[None, :, :]
        if float(np.sqrt((d * d).sum(axis=2).max())) <= limit:
            merged = cv2.convexHull(both.astype(np.float32)).reshape(-1, 2).astype(np.float64)
            root[rb] = ra
            points[ra] = merged
            del points[rb]
    members: dict[int, list[int]] = {}
    for i in hulls:
        members.setdefault(find(i), []).append(i)
    grouped = {i for g in members.values() for i in g}
    return sorted(
        [sorted(g) for g in members.values()] + [g for g in groups if g[0] not in grouped]
    )


def _merge_enclosed(
    groups: list[list[int]], labels: NDArray[np.int32], clean: NDArray[np.uint8]
) -> list[list[int]]:
    """Groups merged when they lie inside one filled outline: a blob inside another's hole
    (the edge of a floor-coloured panel) is part of that robot, not a robot of its own."""
    if len(groups) < 2:
        return groups
    _, outline = cv2.connectedComponents(fill_holes(clean), connectivity=8)
    outline = np.asarray(outline)
    merged: dict[int, list[int]] = {}
    for group in groups:
        ys, xs = np.nonzero(labels == group[0])
        merged.setdefault(int(outline[ys[0], xs[0]]), []).extend(group)
    return sorted(sorted(g) for g in merged.values())


def _int_box(mask: NDArray[np.bool_]) -> IntBox:
    """Tight integer box of a mask known to be non-empty."""
    box = mask_to_box(mask)
    if box is None:
        raise ValueError("empty mask has no box")
    x, y, w, h = (int(v) for v in box)
    return x, y, w, h


def fill_holes(mask: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """``mask`` with every hole filled: each outer contour drawn filled, so enclosed parts of
    the floor's colour become robot while concavities of the outline (the notches of an
    X-frame) stay open."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    out = np.zeros_like(mask)
    if contours:
        cv2.drawContours(out, contours, -1, 1, thickness=cv2.FILLED)
    return out


def _matte(
    frame: Image,
    model: BackgroundModel,
    blob: NDArray[np.bool_],
    others: NDArray[np.bool_],
    offset: tuple[int, int],
    gain: F32,
    p: AutoCropParams,
    noise_scale: float,
    excluded: NDArray[np.bool_] | None,
) -> FrameSegmentation:
    """Fill the blob's holes and matte its edge: each edge pixel's coverage ``c`` is the
    projection of its change ``F - B`` on the local robot-minus-floor colour ``R - B``
    (``R`` averaged over pixels at least 2 px inside); the mask is ``c >= 0.5``. ``others``
    (the other robots' pixels, in ``blob``'s coordinates) are neither floor nor edge."""
    h, w = model.shape[:2]
    bx, by, bw, bh = _int_box(blob)
    m = 8  # margin: the matted edge reaches 2 px beyond the blob, the floor ring 3..8 px
    x0, y0 = max(0, bx + offset[0] - m), max(0, by + offset[1] - m)
    x1, y1 = min(w, bx + offset[0] + bw + m), min(h, by + offset[1] + bh + m)
    window = (slice(y0, y1), slice(x0, x1))

    def local_copy(part: NDArray[np.bool_]) -> NDArray[np.uint8]:
        """``part`` (in the coordinates of ``offset``) copied into the window."""
        out = np.zeros((y1 - y0, x1 - x0), np.uint8)
        ox, oy = offset
        sx0, sy0 = max(x0, ox), max(y0, oy)
        sx1, sy1 = min(x1, ox + part.shape[1]), min(y1, oy + part.shape[0])
        out[sy0 - y0 : sy1 - y0, sx0 - x0 : sx1 - x0] = part[
            sy0 - oy : sy1 - oy, sx0 - ox : sx1 - ox
        ]
        return out

    filled = fill_holes(local_copy(blob))
    k3 = _kernel(1)
    other = (cv2.dilate(local_copy(others), k3, iterations=2) > 0) & (filled == 0)

    F = frame[window].astype(np.float32)
    B = model.full.mean[window] * gain
    sigma = model.full.sigma[window] * np.float32(noise_scale)
    # The floor beside the robot may lie in its shadow: scale the background by the
    # brightness ratio measured on the floor ring 3+ px outside the blob.
    outer = ((cv2.dilate(filled, k3, iterations=3) == 0) & ~other).astype(np.float32)
    ratio = (F * B).sum(axis=2) / np.maximum((B * B).sum(axis=2), 1.0)
    ring = cv2.blur(outer, (9, 9))
    local_ratio = np.where(
        ring > 0.02, cv2.blur(ratio * outer, (9, 9)) / np.maximum(ring, 1e-6), 1.0
    ).astype(np.float32)
    B = B * local_ratio[..., None]
    inner = cv2.erode(filled, k3, iterations=2).astype(np.float32)
    band = (cv2.dilate(filled, k3, iterations=2) > 0) & (inner == 0) & ~other
    weight = cv2.blur(inner, (7, 7))
    robot_colour = cv2.blur(F * inner[..., None], (7, 7)) / np.maximum(weight, 1e-6)[..., None]
    # Parts too thin for a 2 px erosion (an LED of 4 px, a thin arm): 1 px inside.
    inner1 = cv2.erode(filled, k3, iterations=1).astype(np.float32)
    weight1 = cv2.blur(inner1, (5, 5))
    thin = (weight <= 0.02) & (weight1 > 0.02)
    robot_colour[thin] = cv2.blur(F * inner1[..., None], (5, 5))[thin] / weight1[thin][..., None]
    weight = np.where(thin, weight1, weight)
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
    alpha[other] = 0.0
    # Re-fill: the matte only moves the edge; floor-coloured insides stay robot.
    solid = fill_holes((alpha >= 0.5).astype(np.uint8)).astype(bool) & ~other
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

    gains = _as_tuple(gain)
    tight = mask_to_box(alpha > 0)
    if tight is None:
        return FrameSegmentation(
            "no_robot", "the blob vanished at matting", (h, w), gain=gains, noise_scale=noise_scale
        )
    tx, ty, tw, th = (int(v) for v in tight)
    box = (x0 + tx, y0 + ty, tw, th)
    alpha = alpha[ty : ty + th, tx : tx + tw]
    colour = colour[ty : ty + th, tx : tx + tw]
    status: Status = "ok"
    message = f"robot of {int(solid.sum())} px at box {list(box)}"
    if box[0] == 0 or box[1] == 0 or box[0] + box[2] == w or box[1] + box[3] == h:
        status = "at_border"
        message = f"robot touches the frame edge (box {list(box)}): its crop would be cut"
    elif excluded is not None:
        bx0, by0 = max(0, box[0] - 1), max(0, box[1] - 1)
        gx1, gy1 = min(w, box[0] + tw + 1), min(h, box[1] + th + 1)
        padded = np.zeros((gy1 - by0, gx1 - bx0), np.uint8)
        padded[box[1] - by0 : box[1] - by0 + th, box[0] - bx0 : box[0] - bx0 + tw] = alpha > 0
        padded = np.asarray(cv2.dilate(padded, k3), np.uint8)
        if (padded.astype(bool) & excluded[by0:gy1, bx0:gx1]).any():
            status = "at_border"
            message = (
                f"robot touches the --roi/--ignore region (box {list(box)}): its crop would be cut"
            )
    return FrameSegmentation(status, message, (h, w), box, alpha, colour, gains, noise_scale)


def _as_tuple(gain: F32) -> tuple[float, float, float]:
    return float(gain[0]), float(gain[1]), float(gain[2])
