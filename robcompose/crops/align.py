"""Alignment of crops to heading 0, heading suggestions and heading tracking.

Every crop in the library is stored *aligned*: rotated by ``-heading`` about its centre so the
robot's front points along +x. Rotation resamples premultiplied colour (colour x alpha) with
bilinear interpolation and divides by the interpolated alpha afterwards, so transparent
pixels (stored as colour 0) never bleed a dark fringe into the edge. Cardinal headings
(multiples of 90 degrees) rotate losslessly by transposition.

Crops are BGRA ``uint8`` ``(H, W, 4)``; angles in degrees, counter-clockwise on screen (the
convention of :mod:`robcompose.geometry`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.crops.library import CropLibrary
from robcompose.errors import InputError
from robcompose.geometry import (
    mask_to_box,
    normalize_heading,
    rotated_bounds,
    rotation_matrix,
    to_opencv_affine,
    vector_to_heading,
)
from robcompose.images import Image
from robcompose.records import CropRecord

F32 = NDArray[np.float32]


def rotate_bgra(bgra: Image, rotation_deg: float, *, cut: bool = True) -> Image:
    """Rotate a BGRA crop by ``rotation_deg`` counter-clockwise on screen about its centre.

    The canvas grows to the rotated bounds (plus one pixel for the soft edge); with ``cut``
    the result is re-cut to the tight box of its nonzero alpha. Colour is zero where alpha is.
    """
    _check_bgra(bgra)
    r = float(normalize_heading(rotation_deg))
    quarter = r / 90.0
    if abs(quarter - round(quarter)) < 1e-9:
        out = np.ascontiguousarray(np.rot90(bgra, k=round(quarter) % 4))
    else:
        h, w = bgra.shape[:2]
        bw, bh = rotated_bounds(w, h, r)
        ow, oh = math.ceil(bw) + 2, math.ceil(bh) + 2
        m = rotation_matrix((w / 2.0, h / 2.0), r)
        m[:, 2] += (ow / 2.0 - w / 2.0, oh / 2.0 - h / 2.0)
        out = _warp_premultiplied(bgra, to_opencv_affine(m), (ow, oh))
    return cut_to_alpha(out) if cut else out


def _warp_premultiplied(
    bgra: Image, cv_matrix: NDArray[np.float64], size: tuple[int, int]
) -> Image:
    """``cv2.warpAffine`` of premultiplied colour; ``cv_matrix`` in OpenCV's pixel frame."""
    warped = cv2.warpAffine(
        _premultiplied(bgra),
        cv_matrix,
        size,
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=(0.0, 0.0, 0.0, 0.0),
    )
    a = warped[..., 3]
    a8 = np.clip(np.round(a), 0, 255).astype(np.uint8)
    colour = warped[..., :3] / np.maximum(a / 255.0, 1e-6)[..., None]
    bgr = np.clip(np.round(colour), 0, 255).astype(np.uint8)
    bgr[a8 == 0] = 0
    return np.dstack([bgr, a8])


def _premultiplied(bgra: Image) -> F32:
    """Float ``(H, W, 4)``: colour times alpha fraction, and alpha (0..255)."""
    alpha = bgra[..., 3:4].astype(np.float32)
    return np.concatenate([bgra[..., :3].astype(np.float32) * (alpha / 255.0), alpha], axis=2)


def _alpha_centroid(alpha: NDArray[np.floating]) -> tuple[float, float]:
    """Alpha-weighted centroid ``(x, y)`` in the pixel-corner frame (pixel centres at +0.5)."""
    total = float(alpha.sum())
    if total <= 0:
        raise InputError("crop has no opaque pixels", where="crop")
    ys, xs = np.mgrid[0 : alpha.shape[0], 0 : alpha.shape[1]] + 0.5
    return float((alpha * xs).sum() / total), float((alpha * ys).sum() / total)


def cut_to_alpha(bgra: Image) -> Image:
    """Cut a BGRA image to the tight box of its nonzero alpha (unchanged if all zero)."""
    box = mask_to_box(bgra[..., 3] > 0)
    if box is None:
        return bgra
    x, y, w, h = (int(v) for v in box)
    return np.ascontiguousarray(bgra[y : y + h, x : x + w])


def align_crop(rgba: Image, heading_deg: float) -> Image:
    """The aligned crop (front along +x) of a robot crop whose robot has ``heading_deg``:
    rotated by ``-heading_deg``, premultiplied, edge trimmed, re-cut to its tight box."""
    return _robot_edge(rotate_bgra(rgba, -float(heading_deg), cut=False))


def _robot_edge(bgra: Image) -> Image:
    """Keep the soft edge of a robot matte to one pixel: interpolating an edge that was
    already soft leaves faint alpha (a few /255) a second pixel out; it is cleared, then
    the crop is re-cut to its tight box."""
    solid = (bgra[..., 3] >= 128).astype(np.uint8)
    near = cv2.dilate(solid, np.ones((3, 3), np.uint8)) > 0
    out = bgra.copy()
    out[~near] = 0
    return cut_to_alpha(out)


def realign_crop(library: CropLibrary, crop_id: str, heading_deg: float) -> CropRecord:
    """Correct the source heading of a library crop to ``heading_deg`` (``crop align``).

    The stored crop was rotated by ``-old``; the source crop is that rotated back by ``+old``
    and the correct aligned crop is the source rotated by ``-new``. Both are done as ONE
    relative rotation by ``old - new`` (one extra bilinear resampling, none for multiples of
    90 degrees). ``source_heading_deg`` becomes ``heading_deg``; ``source_box`` (the crop's box
    in the source frame) stays as it was; width and height follow the new PNG.
    """
    if not math.isfinite(heading_deg):
        raise InputError(f"heading must be a finite number, got {heading_deg}", where="heading")
    record = library.get(crop_id)
    new = float(normalize_heading(heading_deg))
    rotated = _robot_edge(
        rotate_bgra(library.load_rgba(record), record.source_heading_deg - new, cut=False)
    )
    return library.update(crop_id, rgba=rotated, source_heading_deg=new)


def suggest_heading(rgba: Image) -> float:
    """A guess of the robot's heading in an (unaligned) crop, degrees in [0, 360).

    The axis is the principal axis of the alpha mask (second moments). Its sign, and the whole
    direction for round robots (axis ratio below 1.15), comes from the most salient colour:
    the direction from the alpha centroid to the centroid of the 3 % most saturated-and-bright
    pixels (LEDs and markers usually sit at the front). A guess for the user to confirm: the
    principal axis may be the side-to-side axis of a wide robot.
    """
    _check_bgra(rgba)
    alpha = rgba[..., 3].astype(np.float64) / 255.0
    cx, cy = _alpha_centroid(alpha)
    total = alpha.sum()
    yy, xx = np.mgrid[0 : rgba.shape[0], 0 : rgba.shape[1]] + 0.5
    dx, dy = xx - cx, yy - cy
    cov = (
        np.array(
            [
                [(alpha * dx * dx).sum(), (alpha * dx * dy).sum()],
                [(alpha * dx * dy).sum(), (alpha * dy * dy).sum()],
            ]
        )
        / total
    )
    evals, evecs = np.linalg.eigh(cov)
    axis = evecs[:, 1]  # largest eigenvalue
    elongated = evals[1] > 1.15**2 * max(evals[0], 1e-12)

    hsv = cv2.cvtColor(np.ascontiguousarray(rgba[..., :3]), cv2.COLOR_BGR2HSV).astype(np.float64)
    salience = hsv[..., 1] * hsv[..., 2] * (alpha > 0.5)
    cutoff = np.quantile(salience[alpha > 0.5], 0.97) if (alpha > 0.5).any() else 0.0
    salient = (salience >= cutoff) & (salience > 0)
    sx = xx[salient].mean() - cx if salient.any() else 0.0
    sy = yy[salient].mean() - cy if salient.any() else 0.0
    if not elongated and (sx, sy) != (0.0, 0.0):
        return float(vector_to_heading(sx, sy))
    if axis[0] * sx + axis[1] * sy < 0:
        axis = -axis
    return float(vector_to_heading(axis[0], axis[1]))


# --------------------------------------------------------------------------------------------
# Heading tracking: rotation registration of each crop against the first
# --------------------------------------------------------------------------------------------


def _centred(
    premult: F32, centroid: tuple[float, float], rotation_deg: float, canvas: int, scale: float
) -> F32:
    """A premultiplied crop rotated by ``rotation_deg`` about its alpha ``centroid`` and
    scaled, placed with the centroid at the centre of a ``canvas`` x ``canvas`` square."""
    cx, cy = centroid
    m = rotation_matrix((cx, cy), rotation_deg, scale)
    m[:, 2] += (canvas / 2.0 - cx, canvas / 2.0 - cy)
    warped = cv2.warpAffine(premult, to_opencv_affine(m), (canvas, canvas), flags=cv2.INTER_LINEAR)
    return np.asarray(warped, dtype=np.float32)


def _score(ref: F32, moving: F32) -> float:
    """Normalised cross-correlation of two premultiplied BGRA canvases (1 = identical)."""
    a, b = ref.ravel() - ref.mean(), moving.ravel() - moving.mean()
    return float(a @ b / max(math.sqrt(float(a @ a) * float(b @ b)), 1e-9))


def rotation_between(reference: Image, moving: Image) -> float:
    """How far the robot in ``moving`` is turned from the one in ``reference`` (both BGRA
    crops cut from frames of the same camera), degrees counter-clockwise on screen in [0, 360).

    Brute-force search: ``moving`` is rotated back by each candidate angle about its alpha
    centroid and compared with ``reference`` by normalised cross-correlation of premultiplied
    colour and alpha; 3-degree steps on copies downscaled to ~48 px, then 0.5-degree steps at
    up to 160 px around the best, refined by a parabola through the best three.
    """
    _check_bgra(reference)
    _check_bgra(moving)
    size = max(*reference.shape[:2], *moving.shape[:2])
    diag = math.hypot(size, size)

    ref_pm, mov_pm = _premultiplied(reference), _premultiplied(moving)
    ref_c, mov_c = _alpha_centroid(ref_pm[..., 3]), _alpha_centroid(mov_pm[..., 3])

    def search(angles: NDArray[np.float64], scale: float) -> NDArray[np.float64]:
        canvas = math.ceil(diag * scale) + 4
        ref = _centred(ref_pm, ref_c, 0.0, canvas, scale)
        return np.array([_score(ref, _centred(mov_pm, mov_c, -a, canvas, scale)) for a in angles])

    coarse = np.arange(0.0, 360.0, 3.0)
    best = float(coarse[int(np.argmax(search(coarse, min(1.0, 48.0 / size))))])
    fine = best + np.arange(-3.0, 3.01, 0.5)
    scores = search(fine, min(1.0, 160.0 / size))
    i = int(np.argmax(scores))
    angle = float(fine[i])
    if 0 < i < len(fine) - 1:
        s0, s1, s2 = scores[i - 1], scores[i], scores[i + 1]
        denom = s0 - 2 * s1 + s2
        if denom < 0:
            angle += 0.5 * 0.5 * (s0 - s2) / denom
    return float(normalize_heading(angle))


def track_headings(crops: Sequence[Image], first_heading_deg: float) -> list[float]:
    """Headings of a moving robot: ``crops[0]`` has ``first_heading_deg``; every later crop's
    heading is the first plus its :func:`rotation_between` the first crop (registration
    against the first crop, so errors do not accumulate along the sequence)."""
    if not crops:
        return []
    first = float(normalize_heading(first_heading_deg))
    return [first] + [
        float(normalize_heading(first + rotation_between(crops[0], c))) for c in crops[1:]
    ]


def _check_bgra(bgra: Image) -> None:
    if bgra.ndim != 3 or bgra.shape[2] != 4 or bgra.dtype != np.uint8:
        raise ValueError(f"expected a BGRA uint8 crop (H, W, 4), got {bgra.dtype} {bgra.shape}")


# --------------------------------------------------------------------------------------------
# Headings by registration against crops whose heading is known
# --------------------------------------------------------------------------------------------

# Two angles closer than this are one peak of the rotation score, not two candidates.
_PEAK_SEPARATION_DEG = 30.0
# Refuse when another peak explains the markings (colour NCC) within this of the best...
MIN_PEAK_MARGIN = 0.15
# ...unless the whole picture (colour and alpha NCC) matches the best angle by this much
# more: robots seen as a few LEDs share too few opaque pixels turned for a colour score.
MIN_SHAPE_MARGIN = 0.25
# At most this many reference crops are compared (the first ones by id, evenly spread).
MAX_REFERENCES = 6


@dataclass(frozen=True)
class HeadingSuggestion:
    """A heading for an (unaligned) crop: ``heading_deg`` (None when refused), its
    ``confidence`` in [0, 1] (the margin of the best rotation score over the second-best
    peak, relative to what is left to 1), the ``candidates`` offered to the user, what it
    was registered against (``references``, crop ids) and ``reason`` in words."""

    heading_deg: float | None
    confidence: float
    candidates: tuple[float, ...]
    references: tuple[str, ...]
    reason: str


def _colour_score(ref: F32, moving: F32) -> float:
    """NCC of the colour of two premultiplied canvases over the pixels opaque in both: the
    robot's markings alone, without its outline (0 when either is uniform there)."""
    both = (ref[..., 3] > 0.9 * 255.0) & (moving[..., 3] > 0.9 * 255.0)
    if both.sum() < 9:
        return 0.0
    a, b = ref[..., :3][both].ravel(), moving[..., :3][both].ravel()
    a, b = a - a.mean(), b - b.mean()
    norm = math.sqrt(float(a @ a) * float(b @ b))
    return float(a @ b / norm) if norm > 1e-3 * a.size else 0.0


def _rotation_curves(
    reference: Image, moving: Image, angles: NDArray[np.float64]
) -> tuple[F32, F32]:
    """Per angle: NCC of ``moving`` rotated back by it against ``reference`` (premultiplied
    BGRA, centred on alpha centroids, on ~48 px copies: the coarse pass of
    :func:`rotation_between`), and the colour-only NCC over their common opaque pixels."""
    size = max(*reference.shape[:2], *moving.shape[:2])
    scale = min(1.0, 48.0 / size)
    canvas = math.ceil(math.hypot(size, size) * scale) + 4
    ref_pm, mov_pm = _premultiplied(reference), _premultiplied(moving)
    ref_c, mov_c = _alpha_centroid(ref_pm[..., 3]), _alpha_centroid(mov_pm[..., 3])
    ref = _centred(ref_pm, ref_c, 0.0, canvas, scale)
    full, colour = [], []
    for a in angles:
        turned = _centred(mov_pm, mov_c, -a, canvas, scale)
        full.append(_score(ref, turned))
        colour.append(_colour_score(ref, turned))
    return np.array(full, np.float32), np.array(colour, np.float32)


def heading_by_registration(
    crop: Image, references: Sequence[Image], reference_ids: Sequence[str] = ()
) -> HeadingSuggestion:
    """The heading of the robot in ``crop`` (BGRA, unaligned, the same camera) from aligned
    crops of the same type (heading 0 each): brute-force rotation NCC against every
    reference, the score curves averaged; the best angle refined against the best-matching
    reference (:func:`rotation_between`).

    Refused (``heading_deg`` None, the two best peaks offered as candidates) when another
    peak of the curve, at least 30 degrees away, explains the robot almost as well: the
    colour-only NCC over the common opaque pixels (the markings) differs by less than
    ``MIN_PEAK_MARGIN`` between the two, and the whole NCC (colour and alpha) by less than
    ``MIN_SHAPE_MARGIN`` (a disc or a box of one colour, a robot with rotational symmetry).
    ``confidence`` is the larger margin (capped at 1)."""
    _check_bgra(crop)
    if not references:
        raise ValueError("no reference crops")
    angles = np.arange(0.0, 360.0, 3.0)
    pairs = [_rotation_curves(r, crop, angles) for r in references]
    curves = np.stack([c for c, _ in pairs])
    mean = curves.mean(axis=0)
    colour = np.stack([c for _, c in pairs]).mean(axis=0)
    best_i = int(np.argmax(mean))
    peaks = (mean >= np.roll(mean, 1)) & (mean >= np.roll(mean, -1))
    far = np.abs(((angles - angles[best_i]) + 180.0) % 360.0 - 180.0) >= _PEAK_SEPARATION_DEG
    others = np.flatnonzero(peaks & far)
    ids = tuple(reference_ids)
    margin = float(colour[best_i])
    shape_margin = float(mean[best_i])
    second_i = best_i
    if others.size:
        second_i = int(others[np.argmax(mean[others])])
        margin = float(colour[best_i] - colour[second_i])
        shape_margin = float(mean[best_i] - mean[second_i])
    confidence = max(0.0, min(1.0, max(margin, shape_margin)))
    if margin < MIN_PEAK_MARGIN and shape_margin < MIN_SHAPE_MARGIN:
        return HeadingSuggestion(
            None,
            confidence,
            (float(angles[best_i]), float(angles[second_i])),
            ids,
            f"two rotations match almost equally ({angles[best_i]:g} and {angles[second_i]:g} "
            f"deg; markings score {colour[best_i]:.2f} and {colour[second_i]:.2f}): a "
            "symmetric robot; set it by hand",
        )
    nearest = int(np.argmax(curves[:, best_i]))
    refined = rotation_between(references[nearest], crop)
    # The refinement searches around its own coarse best; keep it only if it agrees.
    d = abs((refined - angles[best_i] + 180.0) % 360.0 - 180.0)
    heading = refined if d <= 6.0 else float(angles[best_i])
    second = f"next peak at {angles[second_i]:g} deg" if others.size else "no other peak"
    return HeadingSuggestion(
        float(normalize_heading(heading)),
        confidence,
        (float(normalize_heading(heading)),),
        ids,
        f"registered against {len(references)} aligned crop(s): score {mean[best_i]:.3f}, "
        f"markings {colour[best_i]:.2f}; {second}"
        + (f" (score {mean[second_i]:.3f})" if others.size else ""),
    )


def reference_crops(
    library: CropLibrary,
    robot_type: str,
    identity: str | None = None,
    *,
    exclude: Sequence[str] = (),
) -> list[CropRecord]:
    """Aligned crops to register against: the type's crops of ``identity`` when it has any,
    else all of the type's, without ``exclude``; at most ``MAX_REFERENCES``, spread evenly
    over the ids."""
    same = [r for r in library.select(robot_type, identity) if r.id not in exclude]
    if not same:
        same = [r for r in library.select(robot_type) if r.id not in exclude]
    if len(same) > MAX_REFERENCES:
        step = (len(same) - 1) / (MAX_REFERENCES - 1)
        same = [same[round(i * step)] for i in range(MAX_REFERENCES)]
    return same


class ExtraReference(NamedTuple):
    """A crop that is not in the library yet, e.g. a robot the workbench user has just given
    a heading: ``name`` (shown as its reference id), ``identity``, the unaligned BGRA
    ``crop`` and its ``heading_deg`` in the frame. Aligned (:meth:`aligned`) only when it is
    registered against, so a caller may offer many."""

    name: str
    identity: str
    crop: Image
    heading_deg: float

    def aligned(self) -> Image:
        """The crop aligned to heading 0 (:func:`align_crop`)."""
        return align_crop(self.crop, self.heading_deg)


def suggest_from_reference(
    library: CropLibrary,
    crop: Image,
    robot_type: str,
    identity: str | None = None,
    *,
    exclude: Sequence[str] = (),
    extra: Sequence[ExtraReference] = (),
) -> HeadingSuggestion:
    """The heading suggestion the workbench's Suggest and ``crop align --from-reference``
    give for an unaligned ``crop``: by registration against the library's aligned crops of
    the type (and identity) plus ``extra`` ones of the type, the identity's alone when
    either has any; or, for a type with none yet, the principal-axis guess as two
    candidates ``h`` and ``h + 180`` (no heading chosen: the axis has no sign)."""
    refs = reference_crops(library, robot_type, identity, exclude=exclude)
    in_library = identity is not None and any(r.identity == identity for r in refs)
    more = [e for e in extra if identity is not None and e.identity == identity]
    if more and not in_library:
        refs = []  # the identity's own crops are only among the extra ones
    elif not more and not in_library:
        more = list(extra)
    # The extra ones first (the camera and light of now), at most MAX_REFERENCES in all.
    more = more[:MAX_REFERENCES]
    refs = refs[: MAX_REFERENCES - len(more)]
    if not refs and not more:
        h = suggest_heading(crop)
        return HeadingSuggestion(
            None,
            0.0,
            (h, float(normalize_heading(h + 180.0))),
            (),
            f"no aligned crop of type {robot_type!r} yet: the principal axis gives two "
            "candidates; pick the front",
        )
    images = [library.load_rgba(r) for r in refs] + [e.aligned() for e in more]
    return heading_by_registration(crop, images, [r.id for r in refs] + [e.name for e in more])


def align_from_reference(
    library: CropLibrary, crop_id: str, *, exclude: Sequence[str] = ()
) -> tuple[HeadingSuggestion, CropRecord | None]:
    """Correct a library crop's heading by registration (``crop align --from-reference``):
    the stored crop (aligned with its recorded heading) is registered against the other
    aligned crops of its type; the residual turn found is added to its source heading and
    the crop re-aligned (:func:`realign_crop`). Returns the suggestion and the new record
    (None, and the crop untouched, when refused)."""
    record = library.get(crop_id)
    suggestion = suggest_from_reference(
        library,
        library.load_rgba(record),
        record.robot_type,
        record.identity,
        exclude=(crop_id, *exclude),
    )
    if suggestion.heading_deg is None:
        return suggestion, None
    new = float(normalize_heading(record.source_heading_deg + suggestion.heading_deg))
    return suggestion, realign_crop(library, crop_id, new)
