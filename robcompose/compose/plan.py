"""Planning: every random choice of one image, as a small serialisable :class:`ImagePlan`.

Two kinds of randomness, both derived from the recipe seed alone:

- **Exact balancing schedules** (:class:`Schedule`) decide the categorical choices: split,
  background source (by weight) and file, robots per image, robot type per robot slot (by
  weight), identity within its type, tag group within the identity, crop within the group.
  A schedule deals items in blocks: the counts in the first ``n`` positions stay within one
  of ``n * share`` at every block end, and each block's order is shuffled with
  ``rng.schedule_rng(seed, name, block)``. So the choice for image ``i`` depends on
  ``(seed, i)`` alone, and 2,000 images hold each identity within a few instances of its
  share (the paper balances background types, robot types and identities).
- **Per-image generators** (``rng.image_rng(seed, i, Stream.PLAN / BACKGROUND)``) draw the
  continuous values: size in ``size_px``, rotation uniform in [0, 360), position, and the
  background window.

Placement rule (documented in docs/dataset.md): a robot's position is resampled (up to
``placement_attempts`` times) until no robot, the new one or one below it, has more than
``max_occlusion`` of its pixels covered by robots above it or less than
``min_visible_fraction`` visible (occlusion and frame cut together). A robot that finds no
such position is left out of the image and counted in the plan's ``dropped``. Without
``allow_truncation`` positions keep the crop's whole rotated rectangle inside the frame.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from robcompose.compose.assets import Assets, PreparedCrop
from robcompose.compose.functional import (
    BoolMask,
    inside_frame,
    overlap,
    placement_roi,
    warp_to_roi,
)
from robcompose.geometry import rotated_bounds
from robcompose.records import CropRecord
from robcompose.rng import Stream, image_rng, schedule_rng

SCHEDULE_BLOCK = 32
"""Positions per shuffled schedule block (at least 2 per item)."""


class Schedule:
    """An exactly balanced, block-shuffled sequence of item indices ``0..len(weights)-1``.

    ``item(j)`` is the item at position ``j``; ``rank(j)`` how often that item occurs before
    ``j``. Grown lazily block by block and cached; depends on ``(seed, name)`` only.
    """

    def __init__(self, weights: Sequence[float], seed: int, name: str) -> None:
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.size == 0 or (w <= 0).any():
            raise ValueError(f"schedule weights must be positive, got {list(weights)}")
        self.shares = w / w.sum()
        self.seed = seed
        self.key = name
        self.block = max(SCHEDULE_BLOCK, 2 * w.size)
        self._items: list[int] = []
        self._ranks: list[int] = []
        self._dealt = np.zeros(w.size, dtype=np.int64)  # counts dealt so far
        self._seen = np.zeros(w.size, dtype=np.int64)  # counts in _items so far

    def _grow(self, upto: int) -> None:
        while len(self._items) <= upto:
            start = len(self._items)
            block: list[int] = []
            for t in range(start + 1, start + self.block + 1):
                # Deal to the item furthest below its share at position t (ties: lowest).
                k = int(np.argmax(self.shares * t - self._dealt))
                self._dealt[k] += 1
                block.append(k)
            order = schedule_rng(self.seed, self.key, start // self.block).permutation(len(block))
            for k in (block[o] for o in order):
                self._items.append(k)
                self._ranks.append(int(self._seen[k]))
                self._seen[k] += 1

    def item(self, j: int) -> int:
        self._grow(j)
        return self._items[j]

    def rank(self, j: int) -> int:
        self._grow(j)
        return self._ranks[j]


class CountSchedule:
    """Balanced integers in ``[lo, hi]`` per image, with their running sum (slot offsets)."""

    def __init__(self, lo: int, hi: int, seed: int, name: str) -> None:
        self.lo = lo
        self.schedule = Schedule([1.0] * (hi - lo + 1), seed, name)
        self._offsets = [0]

    def value(self, i: int) -> int:
        return self.lo + self.schedule.item(i)

    def offset(self, i: int) -> int:
        """Sum of the values of images ``0..i-1``."""
        while len(self._offsets) <= i:
            j = len(self._offsets) - 1
            self._offsets.append(self._offsets[-1] + self.value(j))
        return self._offsets[i]


@lru_cache(maxsize=4096)
def _permutation(seed: int, key: str, epoch: int, n: int) -> tuple[int, ...]:
    return tuple(int(v) for v in schedule_rng(seed, key, epoch).permutation(n))


def cycle_pick(seed: int, name: str, rank: int, n: int) -> int:
    """The ``rank``-th pick from ``n`` equal items: each run of ``n`` picks is a fresh
    permutation, so every item is used equally often (within one)."""
    return _permutation(seed, name, rank // n, n)[rank % n]


# --------------------------------------------------------------------------------------------
# The plan records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotPlacement:
    """One robot to paste: crop, scale (crop px -> frame px), rotation counter-clockwise on
    screen in degrees (= its heading, crops being aligned), centre in frame pixels
    (pixel-corner frame)."""

    crop_id: str
    robot_type: str
    identity: str
    scale: float
    rotation_deg: float
    center_x: float
    center_y: float

    def to_json(self) -> list[Any]:
        return [
            self.crop_id,
            self.robot_type,
            self.identity,
            self.scale,
            self.rotation_deg,
            self.center_x,
            self.center_y,
        ]

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> RobotPlacement:
        c, t, ident, s, r, x, y = data
        return cls(str(c), str(t), str(ident), float(s), float(r), float(x), float(y))


@dataclass(frozen=True)
class ImagePlan:
    """Every decision for image ``index``; rendering it is pure. ``window_x``/``window_y`` in
    [0, 1] place the output window within the covering background. Robots paste in order
    (later ones on top)."""

    index: int
    split: str
    background_source: str
    background_file: str
    window_x: float
    window_y: float
    robots: tuple[RobotPlacement, ...]
    dropped: int = 0

    def to_json(self) -> dict[str, Any]:
        """Compact JSON form (one line of the manifest)."""
        return {
            "index": self.index,
            "split": self.split,
            "background": [
                self.background_source,
                self.background_file,
                self.window_x,
                self.window_y,
            ],
            "robots": [r.to_json() for r in self.robots],
            "dropped": self.dropped,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> ImagePlan:
        src, file, wx, wy = data["background"]
        return cls(
            index=int(data["index"]),
            split=str(data["split"]),
            background_source=str(src),
            background_file=str(file),
            window_x=float(wx),
            window_y=float(wy),
            robots=tuple(RobotPlacement.from_json(r) for r in data["robots"]),
            dropped=int(data.get("dropped", 0)),
        )


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------


class _Placed:
    """A robot placed while planning. Its mask (warped alpha above threshold, ROI-local) is
    warped only when needed: a robot whose ROI is inside the frame and meets no other ROI
    is accepted from rectangles alone."""

    def __init__(
        self, crop: PreparedCrop, scale: float, rotation: float, center: tuple[float, float]
    ) -> None:
        self.crop, self.scale, self.rotation, self.center = crop, scale, rotation, center
        rec = crop.record
        self.x0, self.y0, self.w, self.h = placement_roi(
            rec.width, rec.height, scale, rotation, center
        )
        self._mask: BoolMask | None = None
        self._covered: BoolMask | None = None  # covered by robots pasted later

    @property
    def mask(self) -> BoolMask:
        if self._mask is None:
            alpha = self.crop.premultiplied[..., 3]
            x0, y0, local = warp_to_roi(alpha, self.scale, self.rotation, self.center)
            assert (x0, y0) == (self.x0, self.y0)
            self._mask = local > self.crop.alpha_threshold
        return self._mask

    @property
    def covered(self) -> BoolMask:
        if self._covered is None:
            self._covered = np.zeros((self.h, self.w), dtype=bool)
        return self._covered

    @property
    def total(self) -> int:
        return int(self.mask.sum())

    def inside(self, width: int, height: int) -> bool:
        """Whether the whole ROI lies inside the frame (no pixel can be cut off)."""
        return (
            self.x0 >= 0
            and self.y0 >= 0
            and self.x0 + self.w <= width
            and (self.y0 + self.h <= height)
        )

    def meets(self, other: _Placed) -> bool:
        return not (
            self.x0 >= other.x0 + other.w
            or other.x0 >= self.x0 + self.w
            or self.y0 >= other.y0 + other.h
            or other.y0 >= self.y0 + self.h
        )


class Planner:
    """Draws :class:`ImagePlan` s for a recipe; one per process, schedules cached."""

    def __init__(self, assets: Assets) -> None:
        self.assets = assets
        r = assets.recipe
        self.recipe = r
        seed = r.seed
        self.split_names = list(r.splits)
        self.splits = Schedule(list(r.splits.values()), seed, "split")
        self.sources = [b.name for b in r.backgrounds]
        self.source_schedule = Schedule([b.weight for b in r.backgrounds], seed, "background")
        self.counts = CountSchedule(*r.robots_per_image, seed, "robots-per-image")
        self.type_names = list(r.robot_types)
        self.types = Schedule([t.weight for t in r.robot_types.values()], seed, "robot-type")
        lib = assets.library
        self.identities: dict[str, list[str]] = {}
        self.identity_schedules: dict[str, Schedule] = {}
        self.groups: dict[tuple[str, str], list[list[CropRecord]]] = {}
        self.group_schedules: dict[tuple[str, str], Schedule] = {}
        for t, spec in r.robot_types.items():
            have = sorted({c.identity for c in lib.select(robot_type=t)})
            idents = list(spec.identities) if spec.identities else have
            self.identities[t] = idents
            self.identity_schedules[t] = Schedule([1.0] * len(idents), seed, f"identity:{t}")
            for ident in idents:
                by_tags: dict[str, list[CropRecord]] = {}
                for c in lib.select(robot_type=t, identity=ident):
                    by_tags.setdefault(repr(sorted(c.tags.items())), []).append(c)
                groups = [by_tags[k] for k in sorted(by_tags)]
                self.groups[(t, ident)] = groups
                self.group_schedules[(t, ident)] = Schedule(
                    [1.0] * len(groups), seed, f"tags:{t}/{ident}"
                )

    def identities_of(self) -> dict[str, tuple[str, ...]]:
        return {t: tuple(v) for t, v in self.identities.items()}

    def _crop_for_slot(self, slot: int) -> CropRecord:
        seed = self.recipe.seed
        t = self.type_names[self.types.item(slot)]
        t_rank = self.types.rank(slot)
        ids = self.identity_schedules[t]
        ident = self.identities[t][ids.item(t_rank)]
        i_rank = ids.rank(t_rank)
        gs = self.group_schedules[(t, ident)]
        group = self.groups[(t, ident)][gs.item(i_rank)]
        g_rank = gs.rank(i_rank)
        pick = cycle_pick(seed, f"crop:{t}/{ident}/{gs.item(i_rank)}", g_rank, len(group))
        return group[pick]

    def plan(self, index: int) -> ImagePlan:
        r = self.recipe
        seed = r.seed
        split = self.split_names[self.splits.item(index)]
        s_idx = self.source_schedule.item(index)
        source = self.sources[s_idx]
        files = self.assets.backgrounds[source]
        bg_file = files[
            cycle_pick(seed, f"bgfile:{source}", self.source_schedule.rank(index), len(files))
        ].name
        bg_rng = image_rng(seed, index, Stream.BACKGROUND)
        wx, wy = (float(v) for v in bg_rng.uniform(0.0, 1.0, size=2))

        rng = image_rng(seed, index, Stream.PLAN)
        first_slot = self.counts.offset(index)
        placed: list[_Placed] = []
        robots: list[RobotPlacement] = []
        dropped = 0
        for slot in range(first_slot, first_slot + self.counts.value(index)):
            record = self._crop_for_slot(slot)
            crop = self.assets.crop(record.id)
            lo, hi = r.robot_types[record.robot_type].size_px
            scale = float(rng.uniform(lo, hi)) / max(record.width, record.height)
            rotation = float(rng.uniform(0.0, 360.0))
            found = self._place(rng, crop, scale, rotation, placed)
            if found is None:
                dropped += 1
                continue
            cx, cy, new = found
            placed.append(new)
            robots.append(
                RobotPlacement(
                    record.id, record.robot_type, record.identity, scale, rotation, cx, cy
                )
            )
        return ImagePlan(index, split, source, bg_file, wx, wy, tuple(robots), dropped)

    def _place(
        self,
        rng: np.random.Generator,
        crop: PreparedCrop,
        scale: float,
        rotation: float,
        placed: list[_Placed],
    ) -> tuple[float, float, _Placed] | None:
        r = self.recipe
        width, height = r.image_size
        w, h = crop.record.width, crop.record.height
        bw, bh = rotated_bounds(w, h, rotation, scale)
        for _ in range(r.placement_attempts):
            if r.allow_truncation:
                cx, cy = float(rng.uniform(0.0, width)), float(rng.uniform(0.0, height))
            else:
                cx = float(rng.uniform(bw / 2.0, max(bw / 2.0, width - bw / 2.0)))
                cy = float(rng.uniform(bh / 2.0, max(bh / 2.0, height - bh / 2.0)))
            new = _Placed(crop, scale, rotation, (cx, cy))
            met = [p for p in placed if p.meets(new)]
            if not new.inside(width, height):
                total = new.total
                if total == 0:
                    continue
                in_frame = int(inside_frame(new.x0, new.y0, new.mask, width, height).sum())
                if in_frame < r.min_visible_fraction * total:
                    continue
            if met and not self._occlusion_ok(new, met):
                continue
            for p in met:
                ov = overlap((p.x0, p.y0, p.covered), (new.x0, new.y0, new.mask))
                if ov is not None:
                    pa, pb = ov
                    p.covered[pa] |= new.mask[pb]
            return cx, cy, new
        return None

    def _occlusion_ok(self, new: _Placed, met: list[_Placed]) -> bool:
        r = self.recipe
        width, height = r.image_size
        for p in met:
            ov = overlap((p.x0, p.y0, p.mask), (new.x0, new.y0, new.mask))
            if ov is None:
                continue
            pa, pb = ov
            covered = p.covered.copy()
            covered[pa] |= new.mask[pb]
            total = p.total
            hidden = int((p.mask & covered).sum())
            if hidden > r.max_occlusion * total:
                return False
            visible = int(inside_frame(p.x0, p.y0, p.mask & ~covered, width, height).sum())
            if visible < r.min_visible_fraction * total:
                return False
        return True
