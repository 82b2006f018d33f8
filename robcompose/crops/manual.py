"""``crop manual``: one hand-painted mask applied to every frame of a still sequence.

The mask is a PNG the size of the frames: nonzero pixels are robot, or, for an RGBA PNG, its
alpha channel. Because one mask serves all frames, each frame is checked against the first for
movement: in a band around the mask's edge (``band_px`` inside and outside) the share of
pixels whose grey level changed by more than ``noise_k`` noise sigmas must stay below
``moved_fraction``; otherwise the frame is skipped with status ``moved``. Only the edge band
is checked, so LEDs changing their identification pattern inside the robot are fine. The noise
sigma and the exposure gain are measured per frame on the pixels away from the mask.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.crops.background import FrameSegmentation
from robcompose.crops.run import CropRun, FrameResult, as_frames, cropped_result
from robcompose.crops.sequence import Frame, check_heading
from robcompose.errors import InputError
from robcompose.geometry import mask_to_box
from robcompose.images import Image, read_image

# MAD of a Gaussian is 0.6745 sigma.
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class ManualCropParams:
    """Movement check of ``crop manual``: ``noise_k`` noise sigmas make a pixel changed;
    more than ``moved_fraction`` changed pixels in the ``band_px`` band around the mask's
    edge mean the robot moved."""

    noise_k: float = 4.0
    band_px: int = 3
    moved_fraction: float = 0.05

    def __post_init__(self) -> None:
        if not self.noise_k > 0:
            raise ValueError(f"noise_k must be > 0, got {self.noise_k}")
        if self.band_px < 1:
            raise ValueError(f"band_px must be >= 1, got {self.band_px}")
        if not 0.0 < self.moved_fraction < 1.0:
            raise ValueError(f"moved_fraction must be in (0, 1), got {self.moved_fraction}")


def load_mask(path: str | Path) -> NDArray[np.bool_]:
    """Read a robot mask PNG: ``(H, W)`` bool, True = robot. An RGBA file uses its alpha,
    a colour or grey file its nonzero pixels. Empty and all-robot masks are errors."""
    p = Path(path)
    image = read_image(p, mode="unchanged")
    if image.ndim == 3 and image.shape[2] == 4:
        mask = image[..., 3] > 0
    elif image.ndim == 3:
        mask = np.asarray(image.any(axis=2), dtype=bool)
    else:
        mask = np.asarray(image > 0, dtype=bool)
    return check_mask(mask, where=p)


def check_mask(mask: NDArray[np.bool_], *, where: str | Path = "mask") -> NDArray[np.bool_]:
    """Reject masks that cannot be a robot: no pixel set, or every pixel set."""
    if not mask.any():
        raise InputError("mask is empty: paint the robot with nonzero pixels", where=where)
    if mask.all():
        raise InputError("mask covers the whole image: paint only the robot", where=where)
    return mask


def _grey(image: Image) -> NDArray[np.float32]:
    return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)


def manual_crop(
    mask: NDArray[np.bool_] | str | Path,
    frames: Iterable[Frame] | Sequence[str | Path],
    *,
    robot_type: str,
    identity: str,
    heading_deg: float,
    params: ManualCropParams | None = None,
    tags: Mapping[str, str] | None = None,
    mask_name: str = "mask",
) -> CropRun:
    """Apply ``mask`` (``(H, W)`` bool, or a mask PNG path, the frames' size) to every frame
    of a still sequence (``frames``: :class:`Frame` objects or image / video paths).

    The first frame is the reference of the movement check. A frame of another size raises
    :class:`InputError` naming the frame. Crops are aligned with ``heading_deg``.
    """
    p = params or ManualCropParams()
    if isinstance(mask, (str, Path)):
        mask_name = str(mask)
        mask = load_mask(mask)
    check_mask(mask, where=mask_name)
    heading = check_heading(heading_deg)
    h, w = mask.shape
    box = mask_to_box(mask)
    assert box is not None  # check_mask guarantees a pixel
    bx, by, bw, bh = (int(v) for v in box)
    m8 = mask.astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * p.band_px + 1, 2 * p.band_px + 1))
    band = (cv2.dilate(m8, k) > 0) & ~(cv2.erode(m8, k) > 0)
    away = ~(cv2.dilate(m8, k, iterations=3) > 0)
    if away.sum() < 100:  # too little floor to measure noise: use the whole frame
        away = ~band
    alpha = mask[by : by + bh, bx : bx + bw].astype(np.float32)

    reference: NDArray[np.float32] | None = None
    results: list[FrameResult] = []
    for frame in as_frames(frames):
        if frame.image.shape[:2] != (h, w):
            raise InputError(
                f"frame is {frame.image.shape[1]}x{frame.image.shape[0]}, the mask "
                f"{mask_name} is {w}x{h}",
                where=frame.source,
            )
        grey = _grey(frame.image)
        if reference is None:
            reference = grey
        moved = _moved_fraction(grey, reference, band, away, p.noise_k)
        if moved > p.moved_fraction:
            seg = FrameSegmentation(
                "moved",
                f"{moved:.0%} of the mask's edge changed since the first frame "
                f"(limit {p.moved_fraction:.0%}): the robot moved",
                (h, w),
                (bx, by, bw, bh),
                alpha,
            )
            results.append(FrameResult(frame.name, frame.source, seg))
            continue
        colour = frame.image[by : by + bh, bx : bx + bw].astype(np.float32)
        seg = FrameSegmentation("ok", "mask applied", (h, w), (bx, by, bw, bh), alpha, colour)
        result = cropped_result(
            frame,
            seg,
            heading,
            robot_type=robot_type,
            identity=identity,
            method="manual",
            tags=tags or {},
        )
        results.append(result)
    return CropRun("manual", robot_type, identity, tuple(results))


def _moved_fraction(
    grey: NDArray[np.float32],
    reference: NDArray[np.float32],
    band: NDArray[np.bool_],
    away: NDArray[np.bool_],
    k: float,
) -> float:
    """Share of ``band`` pixels that changed by more than ``k`` noise sigmas, after removing
    the exposure gain; gain and noise are measured on the ``away`` pixels."""
    ref_away = reference[away]
    gain = float(np.median(grey[away] / np.maximum(ref_away, 1.0)))
    diff = grey / max(gain, 1e-6) - reference
    d_away = diff[away]
    # Difference of two noisy frames: robust spread, at least the 8-bit rounding of both.
    sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(d_away - np.median(d_away)))), 0.41)
    return float(np.mean(np.abs(diff[band]) > k * sigma))
