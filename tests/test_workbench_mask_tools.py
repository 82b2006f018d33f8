"""The Manual mask painter's kernels: GrabCut from a rough stroke or a box against the exact
silhouettes of code-generated robots (tests/scenes.py), the painter's PNG wire format and the
first zoom window. No gradio needed."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scenes import RobotSpec, Scene

from robcompose.errors import InputError
from robcompose.workbench.mask_tools import (
    fill_holes,
    focus_box,
    grabcut_refine,
    iou,
    mask_from_data_url,
    mask_to_data_url,
    without_cast_shadow,
)


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


@pytest.fixture(scope="module")
def shots() -> dict[str, object]:
    scene = Scene(size=(480, 360), seed=3)
    rng = np.random.default_rng(np.random.SeedSequence(11))
    return {
        kind: scene.render([RobotSpec(kind, 30.0, (240.0, 180.0))], rng)
        for kind in ("small", "medium", "large")
    }


# Thresholds: each is the measured IoU (rough -> refined, printed by -s) less a margin.
# The medium copter's X frame casts its shadow next to dark rotors: GrabCut keeps part of
# the shadow from a fat stroke (documented in docs/workbench.md), hence its lower bar.
CASES = [
    ("small", "fat", 0.9),
    ("small", "thin", 0.9),
    ("small", "line", 0.9),
    ("small", "box", 0.9),
    ("medium", "fat", 0.75),
    ("medium", "over", 0.75),
    ("medium", "thin", 0.93),
    ("medium", "line", 0.93),
    ("medium", "box", 0.75),
    ("large", "fat", 0.88),
    ("large", "thin", 0.95),
    ("large", "line", 0.95),
    ("large", "box", 0.88),
]


def _rough(truth: np.ndarray, how: str) -> tuple[np.ndarray | None, list[float] | None]:
    """What a user gives GrabCut for ``truth``'s robot: a stroke ``how`` or a box."""
    r = max(2, round(0.12 * np.sqrt(truth.sum())))
    rough, box = None, None
    if how == "fat":  # a quick stroke past the rim: a floor ring (the IoU 0.68 case)
        rough = cv2.dilate(truth.astype(np.uint8), _disc(r)).astype(bool)
    elif how == "over":  # a disc 1.8 times the robot's size: mostly floor
        ys, xs = np.nonzero(truth)
        yy, xx = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]] + 0.5
        reach = 0.9 * max(np.ptp(xs), np.ptp(ys))
        rough = (xx - xs.mean()) ** 2 + (yy - ys.mean()) ** 2 <= reach**2
    elif how == "line":  # one brush stroke across the middle, a third of the robot wide
        ys, xs = np.nonzero(truth)
        yy, xx = np.mgrid[0 : truth.shape[0], 0 : truth.shape[1]] + 0.5
        span = max(np.ptp(xs), np.ptp(ys))
        rough = (np.abs(yy - ys.mean()) <= 0.16 * span) & (np.abs(xx - xs.mean()) <= 0.33 * span)
    elif how == "thin":  # a stroke well inside the outline
        rough = cv2.erode(truth.astype(np.uint8), _disc(r)).astype(bool)
    else:
        ys, xs = np.nonzero(truth)
        box = [
            float(v)
            for v in (xs.min() - r, ys.min() - r, np.ptp(xs) + 1 + 2 * r, np.ptp(ys) + 1 + 2 * r)
        ]
    return rough, box


@pytest.mark.parametrize(("kind", "how", "least"), CASES)
def test_grabcut_snaps_a_rough_mask_or_box_to_the_silhouette(
    shots: dict[str, object], kind: str, how: str, least: float
) -> None:
    shot = shots[kind]
    truth = shot.silhouette  # type: ignore[attr-defined]
    rough, box = _rough(truth, how)
    before = 0.0 if rough is None else iou(rough, truth)
    out = grabcut_refine(shot.image, rough, box)  # type: ignore[attr-defined]
    after = iou(out, truth)
    print(f"[grabcut] {kind} {how}: IoU {before:.3f} -> {after:.3f}")
    assert after >= least
    assert after > before


@pytest.mark.parametrize(("kind", "how", "_"), CASES)
def test_cast_shadow_is_left_out_of_grabcuts_mask(
    shots: dict[str, object], kind: str, how: str, _: float
) -> None:
    # The scene's cast shadow (60 % of the light, a little bluer, offset 7, 5 px) is known
    # pixel by pixel: what GrabCut kept of it is left out, the robot stays.
    shot = shots[kind]
    truth, shadow = shot.silhouette, shot.shadow  # type: ignore[attr-defined]
    out = grabcut_refine(shot.image, *_rough(truth, how))  # type: ignore[attr-defined]
    cleaned, left_out = without_cast_shadow(shot.image, out)  # type: ignore[attr-defined]
    print(
        f"[shadow] {kind} {how}: IoU {iou(out, truth):.3f} -> {iou(cleaned, truth):.3f}, "
        f"shadow px {int((out & shadow).sum())} -> {int((cleaned & shadow).sum())}"
    )
    assert left_out == int((out & ~cleaned).sum())
    assert (cleaned & shadow).sum() <= 0.02 * shadow.sum()
    assert iou(cleaned, truth) >= max(0.95, iou(out, truth) - 0.005)
    assert (cleaned & ~out).sum() == 0  # only ever takes pixels away


def test_without_cast_shadow_refuses_an_empty_mask(shots: dict[str, object]) -> None:
    image = shots["small"].image  # type: ignore[attr-defined]
    with pytest.raises(InputError, match="empty"):
        without_cast_shadow(image, np.zeros(image.shape[:2], bool))


def test_grabcut_keeps_the_floor_coloured_panel_inside_the_robot(
    shots: dict[str, object],
) -> None:
    shot = shots["large"]
    truth = shot.silhouette  # type: ignore[attr-defined]
    rough = cv2.erode(truth.astype(np.uint8), _disc(8)).astype(bool)
    out = grabcut_refine(shot.image, rough)  # type: ignore[attr-defined]
    # The panel at the robot's middle is floor-coloured: no hole there.
    assert out[180, 230]
    assert out[180, 240]
    assert np.array_equal(out, fill_holes(out))


def test_grabcut_refuses_nothing_and_a_whole_frame_box(shots: dict[str, object]) -> None:
    image = shots["small"].image  # type: ignore[attr-defined]
    with pytest.raises(InputError, match="paint over the robot or draw a box"):
        grabcut_refine(image)
    with pytest.raises(InputError, match="painted mask is empty"):
        grabcut_refine(image, np.zeros(image.shape[:2], bool))
    with pytest.raises(InputError, match="leave some floor"):
        grabcut_refine(image, None, [0, 0, image.shape[1], image.shape[0]])
    with pytest.raises(InputError, match="the mask is 10x10"):
        grabcut_refine(image, np.ones((10, 10), bool))


def test_mask_data_url_round_trip_and_size_check() -> None:
    rng = np.random.default_rng(0)
    mask = rng.random((37, 53)) > 0.5
    assert np.array_equal(mask_from_data_url(mask_to_data_url(mask), (37, 53)), mask)
    with pytest.raises(InputError, match="the painted mask is 53x37, the frame 50x40"):
        mask_from_data_url(mask_to_data_url(mask), (40, 50))
    with pytest.raises(InputError, match="paint the robot first"):
        mask_from_data_url("", (37, 53))
    with pytest.raises(InputError, match="could not be read"):
        mask_from_data_url("data:image/png;base64,AAAA", (37, 53))


def test_focus_box_is_three_times_the_mask_and_inside_the_frame() -> None:
    mask = np.zeros((120, 160), bool)
    mask[45:75, 65:95] = True  # 30 x 30 px centred on (80, 60)
    assert focus_box(mask, (120, 160)) == [35, 15, 90, 90]
    dot = np.zeros((120, 160), bool)
    dot[59:61, 79:81] = True  # 2 px: at least 64 px shown
    assert focus_box(dot, (120, 160)) == [48, 28, 64, 64]
    corner = np.zeros((120, 160), bool)
    corner[0:30, 140:160] = True  # 3 x 30 = 90 px, pushed inside the frame
    x, y, w, h = focus_box(corner, (120, 160))
    assert (w, h) == (90, 90)
    assert x + w <= 160
    assert y >= 0
    assert focus_box(None, (120, 160)) == [0, 0, 160, 120]
