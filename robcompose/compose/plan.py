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

import math
from array import array
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robcompose.compose.assets import Assets, PreparedCrop
from robcompose.compose.camera import apply_homography, height_factor, top_plane_warp
from robcompose.compose.decoys import DECOY_ALPHA_THRESHOLD, DECOY_CATEGORY
from robcompose.compose.functional import (
    BoolMask,
    inside_frame,
    overlap,
    roi_of,
    warp_to_roi,
)
from robcompose.compose.placement import FrameContext, FrameContexts, draw_point
from robcompose.errors import RecipeError
from robcompose.geometry import homography_jacobian, homography_points, rotated_bounds
from robcompose.realism import BlendSpec, PhysicalSize, ShadowSpec
from robcompose.records import CropRecord
from robcompose.rng import Stream, image_rng, schedule_rng

SCHEDULE_BLOCK = 32
"""Positions per shuffled schedule block (at least 2 per item)."""


class Schedule:
    """An exactly balanced, block-shuffled sequence of item indices ``0..len(weights)-1``.

    ``item(j)`` is the item at position ``j``; ``rank(j)`` how often that item occurs before
    ``j``. Grown lazily block by block and cached; depends on ``(seed, name)`` only.

    Memory stays small in ``j`` (a worker rendering image 990,000 grows every schedule that
    far): items are kept as one byte (or four) each, and ranks are not stored but counted
    from a per-block snapshot of the item counts.
    """

    def __init__(self, weights: Sequence[float], seed: int, name: str) -> None:
        w = np.asarray(weights, dtype=np.float64)
        if w.ndim != 1 or w.size == 0 or (w <= 0).any():
            raise ValueError(f"schedule weights must be positive, got {list(weights)}")
        self.shares = w / w.sum()
        self.seed = seed
        self.key = name
        self.block = max(SCHEDULE_BLOCK, 2 * w.size)
        self._items = array("B" if w.size <= 256 else "i")
        self._block_seen = array("q")  # item counts before each block, block after block
        # Python floats: the same IEEE operations as numpy's, faster for a few items.
        self._shares = [float(v) for v in self.shares]
        self._dealt = [0] * w.size  # counts dealt so far
        self._seen = [0] * w.size  # counts in _items so far

    def _grow(self, upto: int) -> None:
        shares, dealt = self._shares, self._dealt
        while len(self._items) <= upto:
            start = len(self._items)
            block: list[int] = []
            for t in range(start + 1, start + self.block + 1):
                # Deal to the item furthest below its share at position t (ties: lowest).
                k, best = 0, shares[0] * t - dealt[0]
                for m in range(1, len(shares)):
                    gap = shares[m] * t - dealt[m]
                    if gap > best:
                        k, best = m, gap
                dealt[k] += 1
                block.append(k)
            order = schedule_rng(self.seed, self.key, start // self.block).permutation(len(block))
            self._block_seen.extend(self._seen)
            for o in order:
                k = block[o]
                self._items.append(k)
                self._seen[k] += 1

    def item(self, j: int) -> int:
        self._grow(j)
        return self._items[j]

    def rank(self, j: int) -> int:
        self._grow(j)
        k = self._items[j]
        b = j // self.block
        start = b * self.block
        return self._block_seen[b * len(self._seen) + k] + self._items[start:j].count(k)


class CountSchedule:
    """Balanced integers in ``[lo, hi]`` per image, with their running sum (slot offsets)."""

    def __init__(self, lo: int, hi: int, seed: int, name: str) -> None:
        self.lo = lo
        self.schedule = Schedule([1.0] * (hi - lo + 1), seed, name)
        self._offsets = array("q", [0])  # 8 bytes per image, not a Python int each

    def value(self, i: int) -> int:
        return self.lo + self.schedule.item(i)

    def offset(self, i: int) -> int:
        """Sum of the values of images ``0..i-1``."""
        while len(self._offsets) <= i:
            j = len(self._offsets) - 1
            self._offsets.append(self._offsets[-1] + self.value(j))
        return self._offsets[i]


@lru_cache(maxsize=4096)
def _permutation(seed: int, key: str, epoch: int, n: int) -> NDArray[np.int64]:
    # An array, not a tuple of ints: a million-file background source costs 8 MB, not 36.
    return schedule_rng(seed, key, epoch).permutation(n)


def cycle_pick(seed: int, name: str, rank: int, n: int) -> int:
    """The ``rank``-th pick from ``n`` equal items: each run of ``n`` picks is a fresh
    permutation, so every item is used equally often (within one)."""
    return int(_permutation(seed, name, rank // n, n)[rank % n])


# --------------------------------------------------------------------------------------------
# The plan records
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RobotEffects:
    """Blending and photometric choices for one pasted robot (see docs/realism.md):
    ``mode`` alpha/feather/poisson/motion with its values (pixels, degrees counter-clockwise
    on screen), ``match_sharpness``, Lab ``colour`` strength, jitter ``brightness`` offset
    (fraction of 255), ``contrast`` and ``saturation`` gains."""

    mode: str = "alpha"
    feather_px: float = 0.0
    motion_px: float = 0.0
    motion_deg: float = 0.0
    match_sharpness: bool = False
    colour: float = 0.0
    brightness: float = 0.0
    contrast: float = 1.0
    saturation: float = 1.0

    def to_json(self) -> list[Any]:
        return [
            self.mode,
            self.feather_px,
            self.motion_px,
            self.motion_deg,
            self.match_sharpness,
            self.colour,
            self.brightness,
            self.contrast,
            self.saturation,
        ]

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> RobotEffects:
        m, f, mp, md, ms, c, b, ct, sat = data
        return cls(
            str(m),
            float(f),
            float(mp),
            float(md),
            bool(ms),
            float(c),
            float(b),
            float(ct),
            float(sat),
        )


@dataclass(frozen=True)
class RobotPlacement:
    """One robot to paste: crop, scale (crop px -> frame px), rotation counter-clockwise on
    screen in degrees (= its heading, crops being aligned), centre in frame pixels
    (pixel-corner frame). With realism options: its blending ``effects``, and ``floor`` =
    ``(X_cm, Y_cm, altitude_cm, floor_heading_deg)`` where the source has a camera, with
    ``warp`` the camera's view of the crop (3x3 crop px -> frame px, row-major, pixel-corner
    frames; :func:`robcompose.compose.camera.top_plane_warp`): the pasted crop is then
    foreshortened, ``scale`` and ``rotation_deg`` being its local scale and image heading at
    its centre."""

    crop_id: str
    robot_type: str
    identity: str
    scale: float
    rotation_deg: float
    center_x: float
    center_y: float
    effects: RobotEffects | None = None
    floor: tuple[float, float, float, float] | None = None
    warp: tuple[float, ...] | None = None

    @property
    def homography(self) -> NDArray[np.float64] | None:
        """``warp`` as a 3x3 array, or None for a plain similarity placement."""
        return None if self.warp is None else np.asarray(self.warp, np.float64).reshape(3, 3)

    def to_json(self) -> list[Any]:
        out: list[Any] = [
            self.crop_id,
            self.robot_type,
            self.identity,
            self.scale,
            self.rotation_deg,
            self.center_x,
            self.center_y,
        ]
        extra: dict[str, Any] = {}
        if self.effects is not None:
            extra["fx"] = self.effects.to_json()
        if self.floor is not None:
            extra["floor"] = list(self.floor)
        if self.warp is not None:
            extra["warp"] = list(self.warp)
        if extra:  # plans without realism options keep their old 7-item form
            out.append(extra)
        return out

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> RobotPlacement:
        c, t, ident, s, r, x, y = data[:7]
        extra: Mapping[str, Any] = data[7] if len(data) > 7 else {}
        fx = extra.get("fx")
        floor = extra.get("floor")
        warp = extra.get("warp")
        return cls(
            str(c),
            str(t),
            str(ident),
            float(s),
            float(r),
            float(x),
            float(y),
            effects=None if fx is None else RobotEffects.from_json(fx),
            floor=None if floor is None else tuple(float(v) for v in floor),  # type: ignore[arg-type]
            warp=None if warp is None else tuple(float(v) for v in warp),
        )


@dataclass(frozen=True)
class DecoyPlacement:
    """One decoy to paste (as a robot: scale, rotation, centre in frame px), ``above`` the
    robots or beneath them."""

    decoy_id: str
    scale: float
    rotation_deg: float
    center_x: float
    center_y: float
    above: bool
    effects: RobotEffects | None = None

    def to_json(self) -> list[Any]:
        out: list[Any] = [
            self.decoy_id,
            self.scale,
            self.rotation_deg,
            self.center_x,
            self.center_y,
            self.above,
        ]
        if self.effects is not None:  # decoys.blend: an optional 7th item, as for robots
            out.append({"fx": self.effects.to_json()})
        return out

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> DecoyPlacement:
        d, s, r, x, y, a = data[:6]
        fx = data[6].get("fx") if len(data) > 6 else None
        effects = None if fx is None else RobotEffects.from_json(fx)
        return cls(str(d), float(s), float(r), float(x), float(y), bool(a), effects)


@dataclass(frozen=True)
class ShadowPlan:
    """The image's one light: shadows fall along ``direction_deg`` (counter-clockwise on
    screen from +x), ``offset`` and ``blur`` (sigma) as fractions of each robot's pasted
    size, ``strength`` the darkening under a full shadow."""

    direction_deg: float
    offset: float
    blur: float
    strength: float

    def to_json(self) -> list[float]:
        return [self.direction_deg, self.offset, self.blur, self.strength]

    @classmethod
    def from_json(cls, data: Sequence[Any]) -> ShadowPlan:
        d, o, b, s = data
        return cls(float(d), float(o), float(b), float(s))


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
    decoys: tuple[DecoyPlacement, ...] = ()
    shadow: ShadowPlan | None = None

    def to_json(self) -> dict[str, Any]:
        """Compact JSON form (one line of the manifest)."""
        out: dict[str, Any] = {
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
        # Realism keys only when used: plans without them keep their old bytes.
        if self.decoys:
            out["decoys"] = [d.to_json() for d in self.decoys]
        if self.shadow is not None:
            out["shadow"] = self.shadow.to_json()
        return out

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
            decoys=tuple(DecoyPlacement.from_json(d) for d in data.get("decoys", ())),
            shadow=None if data.get("shadow") is None else ShadowPlan.from_json(data["shadow"]),
        )


# --------------------------------------------------------------------------------------------
# The planner
# --------------------------------------------------------------------------------------------


class _Placed:
    """A robot placed while planning. Its mask (warped alpha above threshold, ROI-local) is
    warped only when needed: a robot whose ROI is inside the frame and meets no other ROI
    is accepted from rectangles alone."""

    def __init__(
        self,
        crop: PreparedCrop,
        scale: float,
        rotation: float,
        center: tuple[float, float],
        homography: NDArray[np.float64] | None = None,
    ) -> None:
        self.crop, self.scale, self.rotation, self.center = crop, scale, rotation, center
        self.homography = homography
        rec = crop.record
        self.x0, self.y0, self.w, self.h = roi_of(
            rec.width, rec.height, scale, rotation, center, homography
        )
        self._mask: BoolMask | None = None
        self._covered: BoolMask | None = None  # covered by robots pasted later

    @property
    def mask(self) -> BoolMask:
        if self._mask is None:
            alpha = self.crop.premultiplied[..., 3]
            x0, y0, local = warp_to_roi(
                alpha, self.scale, self.rotation, self.center, self.homography
            )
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

        self.contexts = FrameContexts(assets)

    def identities_of(self) -> dict[str, tuple[str, ...]]:
        out = {t: tuple(v) for t, v in self.identities.items()}
        decoys = self.assets.decoys
        if self.recipe.decoys is not None and self.recipe.decoys.label and decoys is not None:
            out[DECOY_CATEGORY] = decoys.categories()
        return out

    def categories(self) -> tuple[str, ...]:
        """Label categories: the robot types, then ``decoy`` when decoys are labelled."""
        return tuple(self.identities_of())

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
        ctx = self.contexts.get(source, bg_file, wx, wy) if self.contexts.used else None
        first_slot = self.counts.offset(index)
        placed: list[_Placed] = []
        robots: list[RobotPlacement] = []
        dropped = 0
        for slot in range(first_slot, first_slot + self.counts.value(index)):
            record = self._crop_for_slot(slot)
            crop = self.assets.crop(record.id)
            spec = r.robot_types[record.robot_type]
            pose: _Physical | None = None
            if ctx is not None and ctx.camera is not None and spec.physical is not None:
                pose = self._physical(rng, record.robot_type, spec.physical, ctx)
                scale = 1.0  # set per position by the camera
            else:
                lo, hi = spec.size_px
                scale = float(rng.uniform(lo, hi)) / max(record.width, record.height)
            rotation = float(rng.uniform(0.0, 360.0))
            found = self._place(rng, crop, scale, rotation, placed, ctx, pose)
            if found is None:
                dropped += 1
                continue
            cx, cy, new, floor = found
            placed.append(new)
            warp = None if new.homography is None else tuple(new.homography.ravel().tolist())
            robots.append(
                RobotPlacement(
                    record.id,
                    record.robot_type,
                    record.identity,
                    new.scale,
                    rotation,
                    cx,
                    cy,
                    floor=floor,
                    warp=warp,
                )
            )
        decoys: tuple[DecoyPlacement, ...] = ()
        if r.decoys is not None:
            decoys = self._plan_decoys(index, placed)
        shadow = None
        if r.blending is not None or r.shadows is not None:
            photo = image_rng(seed, index, Stream.PHOTOMETRIC)
            if r.shadows is not None:
                shadow = draw_shadow(photo, r.shadows)
            if r.blending is not None:
                robots = [replace(rb, effects=draw_effects(photo, r.blending)) for rb in robots]
                if r.decoys is not None and r.decoys.blend:
                    # Drawn after every robot's: the robots' values do not move.
                    decoys = tuple(
                        replace(d, effects=draw_effects(photo, r.blending)) for d in decoys
                    )
        return ImagePlan(
            index, split, source, bg_file, wx, wy, tuple(robots), dropped, decoys, shadow
        )

    def _physical(
        self, rng: np.random.Generator, type_name: str, spec: PhysicalSize, ctx: FrameContext
    ) -> _Physical:
        size_cm = float(rng.uniform(*spec.size_cm))
        altitude = 0.0 if spec.altitude_cm is None else float(rng.uniform(*spec.altitude_cm))
        assert ctx.camera is not None
        try:
            factor = height_factor(ctx.camera.height_cm, altitude + spec.height_cm)
        except ValueError as exc:
            raise RecipeError(str(exc), where=f"robot_types.{type_name}.physical") from None
        return _Physical(size_cm, altitude, factor)

    def _place(
        self,
        rng: np.random.Generator,
        crop: PreparedCrop,
        scale: float,
        rotation: float,
        placed: list[_Placed],
        ctx: FrameContext | None = None,
        pose: _Physical | None = None,
    ) -> tuple[float, float, _Placed, tuple[float, float, float, float] | None] | None:
        r = self.recipe
        width, height = r.image_size
        w, h = crop.record.width, crop.record.height
        bw, bh = rotated_bounds(w, h, rotation, scale)
        allowed = None if ctx is None else ctx.allowed
        for _ in range(r.placement_attempts):
            floor: tuple[float, float, float, float] | None = None
            homography: NDArray[np.float64] | None = None
            if pose is not None and ctx is not None and ctx.camera is not None:
                # The base point stands on the floor (mask); the crop shows the robot's top,
                # seen larger and further from the nadir by the height factor, and
                # foreshortened by the camera (the top plane's homography).
                base = draw_point(rng, allowed, width, (0.0, width, 0.0, height))
                if base is None:
                    continue
                cam = ctx.camera
                fx, fy = apply_homography(cam.h_inv, *base)
                seen = top_plane_warp(
                    cam.h,
                    (fx, fy),
                    apply_homography(cam.h_inv, *cam.nadir),
                    pose.factor,
                    pose.size_cm / max(w, h),
                    rotation,
                    (w, h),
                )
                if seen is None:  # part of its top behind the camera: redraw
                    continue
                homography, heading_floor = seen
                # Its centre and local scale (crop px -> frame px) follow from the warp.
                cx, cy = apply_homography(homography, w / 2.0, h / 2.0)
                jac = homography_jacobian(homography, w / 2.0, h / 2.0)
                scale = math.sqrt(abs(float(np.linalg.det(jac))))
                corners = homography_points(homography, [(0.0, 0.0), (w, 0.0), (w, h), (0.0, h)])
                lo, hi = corners.min(axis=0), corners.max(axis=0)
                if r.allow_truncation:
                    # Near the horizon a crop grows without bound: keep it meeting the frame
                    # and no larger than the frame.
                    if hi[0] <= 0 or hi[1] <= 0 or lo[0] >= width or lo[1] >= height:
                        continue
                    if (hi[0] - lo[0]) * (hi[1] - lo[1]) > width * height:
                        continue
                elif lo[0] < 0 or lo[1] < 0 or hi[0] > width or hi[1] > height:
                    continue
                floor = (fx, fy, pose.altitude_cm, heading_floor)
            else:
                if r.allow_truncation:
                    bounds = (0.0, float(width), 0.0, float(height))
                else:
                    bounds = (
                        bw / 2.0,
                        max(bw / 2.0, width - bw / 2.0),
                        bh / 2.0,
                        max(bh / 2.0, height - bh / 2.0),
                    )
                point = draw_point(rng, allowed, width, bounds)
                if point is None:
                    continue
                cx, cy = point
            new = _Placed(crop, scale, rotation, (cx, cy), homography)
            met = [p for p in placed if p.meets(new)]
            if not new.inside(width, height):
                total = new.total
                if total == 0:
                    continue
                in_frame = int(inside_frame(new.x0, new.y0, new.mask, width, height).sum())
                if in_frame < r.min_visible_fraction * total:
                    continue
                if total - in_frame > r.max_truncated_fraction * total:
                    continue
            if met and not self._occlusion_ok(new, met):
                continue
            for p in met:
                ov = overlap((p.x0, p.y0, p.covered), (new.x0, new.y0, new.mask))
                if ov is not None:
                    pa, pb = ov
                    p.covered[pa] |= new.mask[pb]
            return cx, cy, new, floor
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

    def _plan_decoys(self, index: int, placed: list[_Placed]) -> tuple[DecoyPlacement, ...]:
        """Decoys from the image's DECOY stream. One above the robots is kept only if,
        with the decoys above before it, no robot has more than ``max_robot_cover`` of its
        pixels covered by decoys or falls below ``min_visible_fraction`` visible; after
        ``placement_attempts`` failures it is pasted beneath the robots instead."""
        r = self.recipe
        spec = r.decoys
        decoys = self.assets.decoys
        assert spec is not None
        assert decoys is not None
        width, height = r.image_size
        rng = image_rng(r.seed, index, Stream.DECOY)
        n = int(rng.integers(spec.per_image[0], spec.per_image[1] + 1))
        cover = [np.zeros_like(p.mask) for p in placed]  # robot pixels under decoys
        out = []
        for _ in range(n):
            record = decoys.records[int(rng.integers(len(decoys)))]
            scale = float(rng.uniform(*spec.size_px)) / max(record.width, record.height)
            rotation = float(rng.uniform(0.0, 360.0))
            above = bool(rng.random() < spec.above_probability)
            cx, cy = float(rng.uniform(0.0, width)), float(rng.uniform(0.0, height))
            if above and placed:
                alpha = decoys.premultiplied(record.id)[..., 3]
                above = False
                for attempt in range(spec.placement_attempts):
                    if attempt:
                        cx, cy = float(rng.uniform(0.0, width)), float(rng.uniform(0.0, height))
                    x0, y0, local = warp_to_roi(alpha, scale, rotation, (cx, cy))
                    mask = local > DECOY_ALPHA_THRESHOLD
                    trial = [c.copy() for c in cover]
                    ok = True
                    for p, c in zip(placed, trial, strict=True):
                        ov = overlap((p.x0, p.y0, c), (x0, y0, mask))
                        if ov is None:
                            continue
                        pa, pb = ov
                        c[pa] |= mask[pb] & p.mask[pa]
                        total = p.total
                        if int(c.sum()) > spec.max_robot_cover * total:
                            ok = False
                            break
                        seen = p.mask & ~p.covered & ~c
                        visible = int(inside_frame(p.x0, p.y0, seen, width, height).sum())
                        if visible < r.min_visible_fraction * total:
                            ok = False
                            break
                    if ok:
                        cover, above = trial, True
                        break
            out.append(DecoyPlacement(record.id, scale, rotation, cx, cy, above))
        return tuple(out)


@dataclass(frozen=True)
class _Physical:
    """A robot's physical draw on a camera source: size, altitude, height factor."""

    size_cm: float
    altitude_cm: float
    factor: float


def _weighted(rng: np.random.Generator, weights: Mapping[Any, float]) -> str:
    names = list(weights)
    w = np.asarray([weights[n] for n in names], np.float64)
    return names[int(np.searchsorted(np.cumsum(w / w.sum()), rng.random(), side="right"))]


def draw_effects(rng: np.random.Generator, spec: BlendSpec) -> RobotEffects:
    """One robot's blending choices; always the same number of draws, whatever the mode, so
    one option's values do not shift another's."""
    mode = _weighted(rng, spec.modes)
    feather_px = float(rng.uniform(*spec.feather_px))
    motion_px = float(rng.uniform(*spec.motion_px))
    motion_deg = float(rng.uniform(0.0, 180.0))  # a line kernel is symmetric
    colour = float(rng.uniform(*spec.colour_match))
    j = spec.jitter
    b, c, s = (float(v) for v in rng.uniform(-1.0, 1.0, size=3))
    return RobotEffects(
        mode=mode,
        feather_px=feather_px if mode == "feather" else 0.0,
        motion_px=motion_px if mode == "motion" else 0.0,
        motion_deg=motion_deg if mode == "motion" else 0.0,
        match_sharpness=spec.match_sharpness,
        colour=colour,
        brightness=b * j.brightness,
        contrast=1.0 + c * j.contrast,
        saturation=1.0 + s * j.saturation,
    )


def draw_shadow(rng: np.random.Generator, spec: ShadowSpec) -> ShadowPlan | None:
    """The image's light, or None for an image without shadows (by ``probability``)."""
    on = rng.random() < spec.probability
    d = float(rng.uniform(*spec.direction_deg))
    o, b, s = (float(rng.uniform(*v)) for v in (spec.offset, spec.blur, spec.strength))
    return ShadowPlan(d % 360.0, o, b, s) if on else None
