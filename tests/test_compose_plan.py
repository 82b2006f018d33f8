"""Plans: exact balancing schedules, per-image determinism, the placement rule."""

from __future__ import annotations

from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from composekit import base_recipe, make_library, recipe_from
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pycocotools import mask as mask_utils

from robcompose.compose.assets import Assets
from robcompose.compose.plan import ImagePlan
from robcompose.compose.planner import Planner
from robcompose.compose.render import render
from robcompose.compose.schedules import Schedule, cycle_pick
from robcompose.geometry import rotated_bounds
from robcompose.records import Instance


@pytest.mark.parametrize("weights", [[1, 1, 1], [0.9, 0.1], [3, 1, 2, 0.5], [1]])
def test_schedule_exact_at_every_block_end(weights: list[float]) -> None:
    s = Schedule(weights, seed=3, name="t")
    shares = np.array(weights) / sum(weights)
    counts = np.zeros(len(weights))
    for j in range(1000):
        k = s.item(j)
        assert s.rank(j) == counts[k]
        counts[k] += 1
        if (j + 1) % s.block == 0:
            assert np.abs(counts - shares * (j + 1)).max() < 1.0
    assert np.abs(counts - shares * 1000).max() <= s.block / 2


def test_schedule_depends_on_seed_and_name_only() -> None:
    a = [Schedule([1, 2], 7, "x").item(j) for j in range(200)]
    late = Schedule([1, 2], 7, "x")
    assert late.item(150) == a[150]  # no need to ask for 0..149 first
    assert a == [late.item(j) for j in range(200)]
    assert a != [Schedule([1, 2], 8, "x").item(j) for j in range(200)]
    assert a != [Schedule([1, 2], 7, "y").item(j) for j in range(200)]


def test_cycle_pick_uses_every_item_each_round() -> None:
    picks = [cycle_pick(1, "files", r, 5) for r in range(20)]
    for start in range(0, 20, 5):
        assert sorted(picks[start : start + 5]) == [0, 1, 2, 3, 4]


@pytest.fixture(scope="module")
def balance_assets(tmp_path_factory: pytest.TempPathFactory) -> Assets:
    tmp = tmp_path_factory.mktemp("balance")
    make_library(tmp / "lib", {"arrow": {"a": 3, "b": 1}, "disc": {"x": 1, "y": 2, "z": 1}})
    data = base_recipe(
        tmp,
        image_size=[400, 300],
        backgrounds=[
            {"name": "black", "path": "bg_black", "weight": 2},
            {"name": "noise", "path": "bg_noise", "weight": 1},
        ],
        robots_per_image=[1, 4],
        robot_types={
            "arrow": {"size_px": [20, 30], "weight": 1},
            "disc": {"size_px": [10, 14], "weight": 2},
        },
        splits={"train": 0.7, "val": 0.2, "test": 0.1},
    )
    return Assets(recipe_from(tmp, data))


def test_balance_over_2000_images(balance_assets: Assets) -> None:
    planner = Planner(balance_assets)
    plans = [planner.plan(i) for i in range(2000)]
    assert sum(p.dropped for p in plans) == 0
    n_images = len(plans)
    robots = [r for p in plans for r in p.robots]
    n = len(robots)
    tol = 3  # "within a few instances of its share"

    def check(counter: Counter[str], shares: dict[str, float], total: int) -> None:
        for key, share in shares.items():
            assert abs(counter[key] - share * total) <= tol, (key, counter[key], share * total)

    check(Counter(p.split for p in plans), {"train": 0.7, "val": 0.2, "test": 0.1}, n_images)
    check(Counter(p.background_source for p in plans), {"black": 2 / 3, "noise": 1 / 3}, n_images)
    check(
        Counter(str(len(p.robots)) for p in plans), {str(k): 0.25 for k in (1, 2, 3, 4)}, n_images
    )
    types = Counter(r.robot_type for r in robots)
    check(types, {"arrow": 1 / 3, "disc": 2 / 3}, n)
    idents = Counter(f"{r.robot_type}/{r.identity}" for r in robots)
    check(idents, {"arrow/a": 0.5, "arrow/b": 0.5}, types["arrow"])
    check(idents, {"disc/x": 1 / 3, "disc/y": 1 / 3, "disc/z": 1 / 3}, types["disc"])
    # Within identity a, its three crops (two tag groups: bright x2, dim x1) share by group.
    lib = balance_assets.library
    groups = Counter(lib.get(r.crop_id).tags["light"] for r in robots if r.identity == "a")
    check(groups, {"bright": 0.5, "dim": 0.5}, idents["arrow/a"])
    # Background files of a source are used equally often.
    files = Counter(p.background_file for p in plans if p.background_source == "noise")
    assert max(files.values()) - min(files.values()) <= 1


def test_plan_of_image_alone_equals_plan_in_sequence(balance_assets: Assets) -> None:
    seq = Planner(balance_assets)
    in_order = [seq.plan(i) for i in range(40)]
    assert Planner(balance_assets).plan(37) == in_order[37]
    assert ImagePlan.from_json(in_order[7].to_json()) == in_order[7]
    other = Planner(Assets(balance_assets.recipe.model_copy(update={"seed": 99})))
    assert [other.plan(i) for i in range(10)] != in_order[:10]


def test_rotation_and_sizes_within_recipe(balance_assets: Assets) -> None:
    planner = Planner(balance_assets)
    lib = balance_assets.library
    for i in range(200):
        for r in planner.plan(i).robots:
            rec = lib.get(r.crop_id)
            lo, hi = balance_assets.recipe.robot_types[r.robot_type].size_px
            assert lo - 1e-9 <= r.scale * max(rec.width, rec.height) <= hi + 1e-9
            assert 0.0 <= r.rotation_deg < 360.0


def test_placement_rule_holds_in_rendered_labels(tmp_path: Path) -> None:
    """Crowded frames: every label respects min_visible_fraction and, without truncation,
    lies whole inside the frame; robots that found no place are counted as dropped."""
    data = base_recipe(
        tmp_path,
        image_size=[120, 90],
        robots_per_image=[4, 4],
        robot_types={"arrow": {"size_px": [50, 60]}, "disc": {"size_px": [30, 40]}},
        max_occlusion=0.25,
        min_visible_fraction=0.7,
        placement_attempts=20,
    )
    assets = Assets(recipe_from(tmp_path, data))
    planner = Planner(assets)
    dropped = 0
    seen = 0
    for i in range(30):
        plan = planner.plan(i)
        dropped += plan.dropped
        _, sample = render(plan, assets)
        assert len(sample.instances) == len(plan.robots)
        for inst in sample.instances:
            seen += 1
            assert inst.visible_fraction >= 0.7
            assert inst.amodal_bbox[0] >= 0
            assert inst.amodal_bbox[0] + inst.amodal_bbox[2] <= 120
    assert dropped > 0  # the frame is too crowded for four: some were left out
    assert seen > 30


def _mask(inst: Instance) -> np.ndarray:
    return mask_utils.decode(inst.segmentation).astype(bool)


def test_max_occlusion_holds_in_rendered_pixels(tmp_path: Path) -> None:
    """max_occlusion measured on the frames: each robot rendered alone gives its whole
    mask; in the full frame no more than max_occlusion of those pixels are hidden (robots
    above it), and some robots really are partly hidden. min_visible_fraction is set below
    1 - max_occlusion so that max_occlusion is the rule that binds."""
    data = base_recipe(
        tmp_path,
        image_size=[120, 90],
        robots_per_image=[4, 4],
        robot_types={"arrow": {"size_px": [45, 55]}, "disc": {"size_px": [30, 40]}},
        max_occlusion=0.2,
        min_visible_fraction=0.3,
        placement_attempts=30,
    )
    assets = Assets(recipe_from(tmp_path, data))
    planner = Planner(assets)
    hidden_fractions = []
    for i in range(25):
        plan = planner.plan(i)
        _, sample = render(plan, assets)
        for robot, inst in zip(plan.robots, sample.instances, strict=True):
            _, alone = render(replace(plan, robots=(robot,), decoys=()), assets)
            whole = _mask(alone.instances[0])
            visible = _mask(inst)
            assert not (visible & ~whole).any()
            hidden_fractions.append(1.0 - visible.sum() / whole.sum())
    assert max(hidden_fractions) <= 0.2 + 1e-9
    assert sum(f > 0.02 for f in hidden_fractions) >= 5  # occlusion does happen


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(seed=st.integers(0, 2**32 - 1), index=st.integers(0, 500))
def test_plans_without_truncation_stay_inside(
    balance_assets: Assets, seed: int, index: int
) -> None:
    assets = Assets(balance_assets.recipe.model_copy(update={"seed": seed}))
    plan = Planner(assets).plan(index)
    width, height = assets.recipe.image_size
    _, sample = render(plan, assets)
    for robot in plan.robots:
        rec = assets.library.get(robot.crop_id)
        bw, bh = rotated_bounds(rec.width, rec.height, robot.rotation_deg, robot.scale)
        assert bw / 2 - 1e-9 <= robot.center_x <= width - bw / 2 + 1e-9
        assert bh / 2 - 1e-9 <= robot.center_y <= height - bh / 2 + 1e-9
    for inst in sample.instances:
        assert inst.visible_fraction >= assets.recipe.min_visible_fraction
        assert inst.amodal_bbox[0] >= 0
        assert inst.amodal_bbox[1] >= 0
        assert inst.amodal_bbox[0] + inst.amodal_bbox[2] <= width
        assert inst.amodal_bbox[1] + inst.amodal_bbox[3] <= height
