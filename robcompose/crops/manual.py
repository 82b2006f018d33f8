"""``crop manual``: hand-painted masks applied to every frame of a still sequence.

A mask is a PNG the size of the frames: nonzero pixels are robot, or, for an RGBA PNG, its
alpha channel. Several robots of a frame: several masks, or one label image (one value per
robot, :func:`load_label_masks`); each robot is cropped and checked on its own. Because
one mask serves all frames, each frame is checked against the first for movement: in a
band around the mask's edge (``band_px`` inside and outside) the share of pixels whose grey
level changed by more than ``noise_k`` noise sigmas must stay below
``moved_fraction``; otherwise the frame is skipped with status ``moved``. Only the edge band
is checked, so LEDs changing their identification pattern inside the robot are fine. The noise
sigma and the exposure gain are measured per frame on the pixels away from the mask.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.crops.background import FrameSegmentation, robust_gain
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


def load_label_masks(path: str | Path) -> list[NDArray[np.bool_]]:
    """Read a label image: ``(H, W)`` grey PNG (or colour with three equal channels), 0 =
    floor, each other value one robot. Returns one mask per value, ascending. A value with
    fewer than 4 pixels (anti-aliased edges: not a label image) is an error."""
    p = Path(path)
    image = read_image(p, mode="unchanged")
    if image.ndim == 3:
        if image.shape[2] == 4 or not (
            np.array_equal(image[..., 0], image[..., 1])
            and np.array_equal(image[..., 1], image[..., 2])
        ):
            raise InputError("a label image must be grey: one grey value per robot", where=p)
        image = image[..., 0]
    values, counts = np.unique(image[image > 0], return_counts=True)
    if values.size == 0:
        raise InputError("label image is empty: paint each robot with its own value", where=p)
    if values.size > 255 or counts.min() < 4:
        raise InputError(
            f"label value {int(values[counts.argmin()])} has {int(counts.min())} pixels: "
            "not a label image (an anti-aliased mask? give it as --mask)",
            where=p,
        )
    masks = [check_mask(image == v, where=f"{p} (label {int(v)})") for v in values]
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for v, m in zip(values, masks, strict=True):
        # A robot's label is a solid region; the levels of an anti-aliased edge are 1 px rings.
        core = int((cv2.erode(m.astype(np.uint8), cross) > 0).sum())
        if core < 0.2 * int(m.sum()):
            raise InputError(
                f"label value {int(v)} is a thin ring, not a robot's region: not a label image "
                "(an anti-aliased mask? give it as --mask without --mask-labels)",
                where=p,
            )
    return masks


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
    mask: NDArray[np.bool_] | str | Path | Sequence[NDArray[np.bool_]],
    frames: Iterable[Frame] | Sequence[str | Path],
    *,
    robot_type: str,
    identity: str | Sequence[str],
    heading_deg: float | Sequence[float],
    params: ManualCropParams | None = None,
    tags: Mapping[str, str] | None = None,
    mask_name: str | Sequence[str] = "mask",
) -> CropRun:
    """Apply ``mask`` (``(H, W)`` bool, a mask PNG path, or a list of masks: one per robot;
    the frames' size) to every frame of a still sequence (``frames``: :class:`Frame`
    objects or image / video paths). ``identity`` and ``heading_deg`` are one for all robots
    or one per mask, in order.

    The first frame is the reference of each robot's movement check. A frame of another size
    raises :class:`InputError` naming the frame. Crops are aligned with their heading.
    """
    p = params or ManualCropParams()
    if isinstance(mask, (str, Path)):
        mask_name = str(mask)
        mask = load_mask(mask)
    masks = [mask] if isinstance(mask, np.ndarray) else list(mask)
    names = [mask_name] * len(masks) if isinstance(mask_name, str) else list(mask_name)
    if not masks:
        raise InputError("no mask given", where="mask")
    identities = _per_mask(identity, len(masks), "identity")
    headings = [check_heading(h) for h in _per_mask(heading_deg, len(masks), "heading")]
    robots = [_MaskRobot.of(m, n, p) for m, n in zip(masks, names, strict=True)]
    for a in range(len(robots)):
        for b in range(a + 1, len(robots)):
            if (robots[a].mask & robots[b].mask).any():
                raise InputError(f"overlaps the mask {robots[a].name}", where=robots[b].name)
    h, w = masks[0].shape
    for r in robots[1:]:
        if r.mask.shape != (h, w):
            raise InputError(
                f"mask is {r.mask.shape[1]}x{r.mask.shape[0]}, not {w}x{h}", where=r.name
            )

    references: list[NDArray[np.float32] | None] = [None] * len(robots)
    results: list[FrameResult] = []
    for frame in as_frames(frames):
        if frame.image.shape[:2] != (h, w):
            raise InputError(
                f"frame is {frame.image.shape[1]}x{frame.image.shape[0]}, the mask "
                f"{names[0]} is {w}x{h}",
                where=frame.source,
            )
        grey = _grey(frame.image)
        for i, robot in enumerate(robots):
            if references[i] is None:
                references[i] = grey
            reference = references[i]
            assert reference is not None
            moved = _moved_fraction(grey, reference, robot.band, robot.away, p.noise_k)
            bx, by, bw, bh = robot.box
            if moved > p.moved_fraction:
                seg = FrameSegmentation(
                    "moved",
                    f"{moved:.0%} of the mask's edge changed since the first frame "
                    f"(limit {p.moved_fraction:.0%}): the robot moved",
                    (h, w),
                    robot.box,
                    robot.alpha,
                )
                results.append(FrameResult(frame.name, frame.source, seg, robot=i))
                continue
            colour = frame.image[by : by + bh, bx : bx + bw].astype(np.float32)
            seg = FrameSegmentation("ok", "mask applied", (h, w), robot.box, robot.alpha, colour)
            result = cropped_result(
                frame,
                seg,
                headings[i],
                robot_type=robot_type,
                identity=identities[i],
                method="manual",
                tags=tags or {},
            )
            results.append(replace(result, robot=i))
    return CropRun("manual", robot_type, identities[0], tuple(results))


def _per_mask(value: object, n: int, option: str) -> list[Any]:
    """One value per mask from one value or a sequence of ``n``."""
    if isinstance(value, (str, int, float)):
        return [value] * n
    values = list(value)  # type: ignore[call-overload]
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise InputError(
            f"{len(values)} values for {n} masks: give one, or one per mask", where=option
        )
    return values


@dataclass(frozen=True)
class _MaskRobot:
    """One mask's robot: its mask, box, alpha patch, the edge band of the movement check and
    the floor pixels away from it (noise and gain)."""

    name: str
    mask: NDArray[np.bool_]
    box: tuple[int, int, int, int]
    alpha: NDArray[np.float32]
    band: NDArray[np.bool_]
    away: NDArray[np.bool_]

    @classmethod
    def of(cls, mask: NDArray[np.bool_], name: str, p: ManualCropParams) -> _MaskRobot:
        check_mask(mask, where=name)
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
        return cls(name, mask, (bx, by, bw, bh), alpha, band, away)


def _moved_fraction(
    grey: NDArray[np.float32],
    reference: NDArray[np.float32],
    band: NDArray[np.bool_],
    away: NDArray[np.bool_],
    k: float,
) -> float:
    """Share of ``band`` pixels that changed by more than ``k`` noise sigmas, after removing
    the exposure gain; gain and noise are measured on the ``away`` pixels."""
    # robust_gain: never 0 on a near-black floor (a median ratio of pixels at 0-2 DN is).
    gain = float(robust_gain(grey, reference, away)[0])
    diff = grey / gain - reference
    d_away = diff[away]
    # Difference of two noisy frames: robust spread, at least the 8-bit rounding of both.
    sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(d_away - np.median(d_away)))), 0.41)
    return float(np.mean(np.abs(diff[band]) > k * sigma))
