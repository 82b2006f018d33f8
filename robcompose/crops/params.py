"""The settings of ``crop auto`` (:class:`AutoCropParams`) and, written once, the range,
default and help of each tunable one (:data:`TUNABLE`), from which the CLI builds its
options and the checks of the settings are made, so help, ranges and checks cannot drift.

Light on purpose (numpy, no OpenCV): the CLI imports it when it starts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

from robcompose.errors import InputError

IntBox = tuple[int, int, int, int]

DEFAULT_MIN_AREA_PX = 20
"""Smallest blob (px) without a robot size: with the noise measured on the frames, an empty
frame gives no blob this large after the 3x3 opening (``benchmarks/crop_auto.py``)."""

ADAPT_FRACTION = 0.25
"""Without ``--min-area`` and ``--size``, a run's smallest robot is this fraction of the
robot area its frames show (:func:`robcompose.crops.background.robot_area_seen`)."""

ADAPT_SAMPLE_FRAMES = 12
"""Frames (evenly spaced over the run) looked at for the robot area."""

ADAPT_MIN_FRAMES = 3
"""Fewest sampled frames that must show the robots for the area to be taken from them."""


@dataclass(frozen=True)
class Bound:
    """Allowed values of a setting: ``lo`` .. ``hi`` (None: unbounded), ``open`` ends
    excluded."""

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False

    def holds(self, value: float) -> bool:
        if not math.isfinite(value):
            return False
        if self.lo is not None and (value <= self.lo if self.lo_open else value < self.lo):
            return False
        return not (self.hi is not None and (value >= self.hi if self.hi_open else value > self.hi))

    def text(self) -> str:
        """``> 0``, ``>= 1``, ``in (0, 1)``."""
        if self.lo is not None and self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"in {left}{self.lo:g}, {self.hi:g}{right}"
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {self.lo:g}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {self.hi:g}"
        return "finite"


@dataclass(frozen=True)
class Tunable:
    """One tunable setting: the :class:`AutoCropParams` field, its kind, its range and
    what it does (the CLI option's help; the default is added from the field)."""

    name: str
    kind: type
    bound: Bound
    help: str
    default_text: str | None = None
    """For a field whose default is None (computed): how the default is found."""


TUNABLE: tuple[Tunable, ...] = (
    Tunable("noise_k", float, Bound(0, lo_open=True), "Threshold in measured noise sigmas."),
    Tunable(
        "shadow_min_ratio",
        float,
        Bound(0, 1, lo_open=True, hi_open=True),
        "Darkest brightness ratio still taken as shadow.",
    ),
    Tunable("shadow_max_chroma", float, Bound(0), "Largest chroma change of a shadow, relative."),
    Tunable("morph_radius_px", int, Bound(0), "Closing radius bridging gaps in the mask, px."),
    Tunable(
        "min_area_px",
        int,
        Bound(1),
        "Smallest robot, px.",
        f"0.02 x size^2 with --size, else {ADAPT_FRACTION:g} x the robot area the frames "
        f"show (at least {DEFAULT_MIN_AREA_PX})",
    ),
    Tunable(
        "max_area_px",
        int,
        Bound(1),
        "Largest robot, px.",
        "2 x size^2 with --size, else a quarter of the frame",
    ),
)
"""The numeric settings a user tunes, in the order the CLI lists them."""


def default_of(name: str) -> object:
    """The :class:`AutoCropParams` default of field ``name``."""
    return next(f.default for f in fields(AutoCropParams) if f.name == name)


@dataclass(frozen=True)
class AutoCropParams:
    """Settings of ``crop auto``; the defaults work from what the frames show.

    - ``noise_k``: a pixel changed if its colour moved more than ``noise_k`` measured noise
      sigmas from the background (chi-square, 3 dof: 4 -> about 1 false pixel in 900).
    - ``shadow_min_ratio``: darkest brightness ratio (frame / background) still taken as a
      shadow; darker pixels are robot whatever their colour (indoor shadows under several
      lamps keep more than half the light; a dark robot of the floor's hue does not).
    - ``shadow_max_chroma``: largest chroma change of a shadow relative to its brightness
      (radians, roughly): shadows on a real floor turn slightly bluer.
    - ``morph_radius_px``: closing radius that bridges gaps in the mask (pixels).
    - ``robots``: robots per frame: 1 (a frame with more is ``several_blobs``), N (exactly
      N; another count is ``wrong_count``) or None (any number, "auto").
    - ``robot_size_px``: the type's expected size, longest side in pixels (None: unknown).
      With it, blobs that fit together within 1.25 sizes are one robot (a robot seen as a
      few LEDs), and the area limits default to 0.02 .. 2 sizes squared.
    - ``min_area_px`` / ``max_area_px``: a robot has this many pixels; None: from
      ``robot_size_px``, else ``DEFAULT_MIN_AREA_PX`` .. a quarter of the frame.
    - ``roi``: ``(x, y, w, h)`` region of the frame searched (None: the whole frame);
      ``ignore``: ``(H, W)`` bool mask of pixels never searched (cloth, cables). A robot that
      touches either's edge is ``at_border`` like one cut by the frame edge.
    - ``frame_noise``: also measure the noise on each frame (robustly, on the pixels that did
      not change) and use it where it exceeds the background's: one median background has
      much less noise than a live frame.
    - ``use_roi``: find regions of change on a downscaled copy first (much faster; off
      means every pixel is tested at full resolution).

    Invalid settings raise ``ValueError`` naming the field.
    """

    noise_k: float = 4.0
    shadow_min_ratio: float = 0.5
    shadow_max_chroma: float = 0.1
    morph_radius_px: int = 2
    min_area_px: int | None = None
    max_area_px: int | None = None
    robots: int | None = 1
    robot_size_px: float | None = None
    roi: IntBox | None = None
    ignore: NDArray[np.bool_] | None = field(default=None, compare=False, repr=False)
    frame_noise: bool = True
    use_roi: bool = True

    def __post_init__(self) -> None:
        for t in TUNABLE:
            value = getattr(self, t.name)
            if value is not None and not t.bound.holds(float(value)):
                raise ValueError(f"{t.name} must be {t.bound.text()}, got {value}")
        if self.robots is not None and self.robots < 1:
            raise ValueError(f"robots must be >= 1 or None (any number), got {self.robots}")
        if self.robot_size_px is not None and not (
            math.isfinite(self.robot_size_px) and self.robot_size_px >= 3
        ):
            raise ValueError(f"robot_size_px must be >= 3 px, got {self.robot_size_px}")
        if self.roi is not None and (len(self.roi) != 4 or self.roi[2] < 1 or self.roi[3] < 1):
            raise ValueError(f"roi must be x, y, w, h with w, h >= 1, got {self.roi}")
        if self.max_area_px is not None and self.max_area_px < self.min_area():
            raise ValueError(
                f"max_area_px ({self.max_area_px}) must be >= min_area_px ({self.min_area()})"
            )

    def min_area(self) -> int:
        """The smallest robot in pixels (given, from ``robot_size_px``, or the default)."""
        if self.min_area_px is not None:
            return self.min_area_px
        if self.robot_size_px is not None:
            return max(4, round(0.02 * self.robot_size_px**2))
        return DEFAULT_MIN_AREA_PX

    def max_area(self, frame_shape: tuple[int, int]) -> int:
        """The largest robot in pixels for frames of ``(H, W)``."""
        if self.max_area_px is not None:
            return self.max_area_px
        if self.robot_size_px is not None:
            return max(self.min_area(), round(2.0 * self.robot_size_px**2))
        return max(self.min_area(), frame_shape[0] * frame_shape[1] // 4)

    def excluded(self, frame_shape: tuple[int, int]) -> NDArray[np.bool_] | None:
        """``(H, W)`` bool: pixels outside ``roi`` or inside ``ignore`` (None: none)."""
        if self.roi is None and self.ignore is None:
            return None
        h, w = frame_shape
        out = np.zeros((h, w), bool)
        if self.roi is not None:
            x, y, rw, rh = self.roi
            if x < 0 or y < 0 or x + rw > w or y + rh > h:
                raise InputError(
                    f"region {x},{y},{rw},{rh} is not inside the {w}x{h} frame", where="roi"
                )
            out[:] = True
            out[y : y + rh, x : x + rw] = False
        if self.ignore is not None:
            if self.ignore.shape != (h, w):
                raise InputError(
                    f"mask is {self.ignore.shape[1]}x{self.ignore.shape[0]}, the frames {w}x{h}",
                    where="ignore",
                )
            out |= self.ignore
        if out.all():
            raise InputError(
                "the region and the ignore mask leave no pixel to search", where="ignore"
            )
        return out
