"""Rendering: an :class:`ImagePlan` -> BGR frame + :class:`Sample`, pure and deterministic.

Labels come from what was pasted, pixel for pixel: each robot's mask is its warped alpha
above the crop's mask threshold; its *visible* mask is that minus the masks of robots
pasted after it, inside the frame. ``bbox`` is tight around the visible mask, ``area`` its
pixel count, ``segmentation`` its RLE, ``visible_fraction`` = visible pixels / all pixels of
the pasted robot (including any cut off by the frame), ``amodal_bbox`` the box of the whole
pasted robot clipped to the frame, ``heading_deg`` = rotation mod 360 (crops are aligned,
front along +x). A robot with no visible pixel left gets no label.
"""

from __future__ import annotations

from robcompose.compose.assets import Assets
from robcompose.compose.functional import (
    BoolMask,
    composite_premultiplied,
    inside_frame,
    overlap,
    roi_mask_to_rle,
    warp_to_roi,
)
from robcompose.compose.plan import ImagePlan
from robcompose.geometry import mask_to_box, normalize_heading
from robcompose.images import Image
from robcompose.records import Instance, Sample


def image_file_name(split: str, index: int, suffix: str) -> str:
    """Frame path relative to ``DATASET/images/``: ``train/000007.jpg``."""
    return f"{split}/{index:06d}{suffix}"


def render(plan: ImagePlan, assets: Assets) -> tuple[Image, Sample]:
    """Composite ``plan``'s robots onto its background; the frame is BGR ``(H, W, 3)``."""
    recipe = assets.recipe
    width, height = recipe.image_size
    frame = assets.background_frame(
        plan.background_source, plan.background_file, plan.window_x, plan.window_y
    )
    pasted: list[tuple[int, int, BoolMask]] = []
    for robot in plan.robots:
        crop = assets.crop(robot.crop_id)
        x0, y0, local = warp_to_roi(
            crop.premultiplied, robot.scale, robot.rotation_deg, (robot.center_x, robot.center_y)
        )
        composite_premultiplied(frame, x0, y0, local)
        pasted.append((x0, y0, local[..., 3] > crop.alpha_threshold))

    instances = []
    for k, (robot, (x0, y0, mask)) in enumerate(zip(plan.robots, pasted, strict=True)):
        total = int(mask.sum())
        whole = inside_frame(x0, y0, mask, width, height)
        visible = whole.copy()
        for later in pasted[k + 1 :]:
            ov = overlap((x0, y0, visible), later)
            if ov is not None:
                mine, theirs = ov
                visible[mine] &= ~later[2][theirs]
        area = int(visible.sum())
        box = mask_to_box(visible)
        amodal = mask_to_box(whole)
        if area == 0 or box is None or amodal is None or total == 0:
            continue
        instances.append(
            Instance(
                robot_type=robot.robot_type,
                identity=robot.identity,
                heading_deg=float(normalize_heading(robot.rotation_deg)),
                bbox=(box[0] + x0, box[1] + y0, box[2], box[3]),
                amodal_bbox=(amodal[0] + x0, amodal[1] + y0, amodal[2], amodal[3]),
                area=area,
                segmentation=roi_mask_to_rle(x0, y0, visible, width, height),
                visible_fraction=min(1.0, area / total),
                crop_id=robot.crop_id,
            )
        )
    sample = Sample(
        index=plan.index,
        split=plan.split,
        file_name=image_file_name(plan.split, plan.index, recipe.image_suffix),
        width=width,
        height=height,
        background_source=plan.background_source,
        background_file=plan.background_file,
        instances=tuple(instances),
    )
    return frame, sample
