"""Regenerate the before/after preview sheets of docs/realism.md into docs/img/.

Each sheet shows the same plans rendered without (left) and with (right) one realism
option, on the built-in demo assets (and the real COCO decoys of ../shared/realdata when
present). The right-hand tiles draw the labels (box, heading arrow): they are the same as on
the left, whatever the option does to the pixels. Run:

    .venv/bin/python docs/realism_sheets.py
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robcompose.compose.assets import Assets
from robcompose.compose.calibration import draw_floor_grid
from robcompose.compose.camera import apply_homography
from robcompose.compose.plan import ImagePlan
from robcompose.compose.planner import Planner
from robcompose.compose.render import render
from robcompose.demo import demo_root
from robcompose.images import Image, write_image
from robcompose.preview import draw_annotations
from robcompose.recipe import parse_recipe

OUT = Path(__file__).resolve().parent / "img"
COCO = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "coco2017-ccby"
W, H = 320, 240
ROWS = (0,)


def _recipe(**options: Any) -> dict[str, Any]:
    root = demo_root()
    return {
        "seed": 3,
        "image_size": [W, H],
        "library": str(root / "crops"),
        "backgrounds": [{"name": "lab", "path": str(root / "lab-floor")}],
        "robots_per_image": [2, 3],
        "robot_types": {
            "sphero": {"size_px": [40, 50]},
            "copter": {"size_px": [60, 80]},
            "youbot": {"size_px": [70, 90]},
        },
        **options,
    }


def _plain(plan: ImagePlan) -> ImagePlan:
    """The same plan without any realism option."""
    robots = tuple(replace(r, effects=None) for r in plan.robots)
    return replace(plan, robots=robots, decoys=(), shadow=None)


def _sheet(
    name: str,
    options: dict[str, Any],
    overlay: Any = None,
    *,
    replan: bool = False,
    rows: tuple[int, ...] = ROWS,
    plain_options: dict[str, Any] | None = None,
) -> Path:
    """Sheet ``name``: plans with ``options``, left without them (the same plan without its
    realism parts, or with ``replan`` the plan of the recipe without the options, or with
    ``plain_options`` instead)."""
    recipe = parse_recipe(_recipe(**options))
    assets = Assets(recipe)
    planner = Planner(assets)
    replan = replan or plain_options is not None
    plain_recipe = _recipe(**(plain_options or {}))
    plain_assets = Assets(parse_recipe(plain_recipe)) if replan else assets
    plain_planner = Planner(plain_assets) if replan else planner
    categories = tuple(recipe.robot_types)
    lines = []
    for i in rows:
        plan = planner.plan(i)
        plain = plain_planner.plan(i) if replan else _plain(plan)
        before, _ = render(plain, plain_assets)
        after, sample = render(plan, assets)
        right = draw_annotations(after, sample, categories)
        if overlay is not None:
            right = overlay(right, plan, assets)
        gap = np.full((H, 4, 3), 255, np.uint8)
        lines.append(np.hstack([before, gap, right]))
    sheet = np.vstack([np.vstack([r, np.full((4, r.shape[1], 3), 255, np.uint8)]) for r in lines])
    path = OUT / f"realism_{name}.png"
    write_image(path, sheet[:-4])
    return path


def _mask_outline(frame: Image, plan: ImagePlan, assets: Assets) -> Image:
    out = frame.copy()
    region = np.zeros((H, W), np.uint8)
    region[H // 2 :, :] = 255  # the floor mask of the recipe below: the lower half
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, (0, 255, 255), 1)
    return out


CAMERA_H = np.array([[2.2, 0.4, 30.0], [0.0, 2.4, 10.0], [0.0, 0.003, 1.0]])
"""A tilted view of a 120 x 120 cm floor (floor cm -> frame px): nearer (larger) at the top."""
FLOOR_CORNERS = [(0.0, 0.0), (120.0, 0.0), (120.0, 120.0), (0.0, 120.0)]


def _grid(frame: Image, plan: ImagePlan, assets: Assets) -> Image:
    return draw_floor_grid(frame, CAMERA_H, FLOOR_CORNERS, [], 20.0)


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    mask = OUT.parent / "_floor_mask.png"
    region = np.zeros((H, W), np.uint8)
    region[H // 2 :, :] = 255
    write_image(mask, region)
    camera_points = [[list(apply_homography(CAMERA_H, x, y)), [x, y]] for x, y in FLOOR_CORNERS]
    sheets: dict[str, tuple[dict[str, Any], Any]] = {
        "feather": ({"blending": {"modes": {"feather": 1}, "feather_px": [2, 3]}}, None),
        "poisson": ({"blending": {"modes": {"poisson": 1}}}, None),
        "motion": ({"blending": {"modes": {"motion": 1}, "motion_px": [8, 14]}}, None),
        "sharpness": ({"blending": {"match_sharpness": True}}, None),
        "colour": ({"blending": {"colour_match": [0.5, 0.8]}}, None),
        "jitter": (
            {"blending": {"jitter": {"brightness": 0.15, "contrast": 0.3, "saturation": 0.5}}},
            None,
        ),
        "shadows": ({"shadows": {"offset": [0.12, 0.18], "strength": [0.5, 0.6]}}, None),
    }
    for name, (options, overlay) in sheets.items():
        print(_sheet(name, options, overlay))
    truncation = {"allow_truncation": True, "max_truncated_fraction": 0.4}
    # Show the first image with a robot cut by the border.
    trunc_planner = Planner(Assets(parse_recipe(_recipe(**truncation))))
    first = next(
        i
        for i in range(200)
        if any(
            inst.truncated
            for inst in render(trunc_planner.plan(i), trunc_planner.assets)[1].instances
        )
    )
    print(_sheet("truncation", truncation, replan=True, rows=(first,)))
    floor_bg = {"name": "lab", "path": str(demo_root() / "lab-floor"), "floor_mask": str(mask)}
    print(_sheet("floor_mask", {"backgrounds": [floor_bg]}, _mask_outline, replan=True))
    # The camera's points are in the source images' pixels: use frame-sized copies of the
    # floors, so that the grid drawn in frame pixels is the camera's.
    framed = OUT.parent / "_framed"
    framed.mkdir(exist_ok=True)
    for f in sorted((demo_root() / "lab-floor").iterdir()):
        image = cv2.imread(str(f))
        if image is not None:
            write_image(framed / f"{f.stem}.png", np.asarray(cv2.resize(image, (W, H)), np.uint8))
    camera_bg = {
        "name": "lab",
        "path": str(framed),
        "camera": {"points": camera_points, "height_cm": 250.0, "nadir_px": [W / 2, H / 2]},
    }
    physical = {
        "sphero": {"size_px": [40, 50], "physical": {"size_cm": [16, 18], "height_cm": 8}},
        "copter": {"size_px": [60, 80], "physical": {"size_cm": [30, 34], "altitude_cm": [20, 90]}},
        "youbot": {"size_px": [70, 90], "physical": {"size_cm": [38, 40], "height_cm": 30}},
    }
    print(
        _sheet("camera", {"backgrounds": [camera_bg], "robot_types": physical}, _grid, replan=True)
    )
    if COCO.is_dir():
        decoys = {
            "annotations": str(COCO / "instances_subset.json"),
            "images": str(COCO),
            "per_image": [3, 4],
            "size_px": [40, 90],
        }
        print(_sheet("decoys", {"decoys": decoys}))
        # Left: decoys pasted plainly under the same robots, effects and light; right: blended.
        looks = {
            "blending": {"modes": {"feather": 1}, "colour_match": [0.5, 0.7]},
            "shadows": {"offset": [0.12, 0.18], "strength": [0.5, 0.6]},
        }
        blended = {**looks, "decoys": {**decoys, "blend": True}}
        print(_sheet("decoys_blend", blended, plain_options={**looks, "decoys": decoys}))
    mask.unlink()
    for f in framed.iterdir():
        f.unlink()
    framed.rmdir()


if __name__ == "__main__":
    cv2.setNumThreads(1)
    main()
