"""Every augmentation used for training, checked against pixels and CONVENTIONS.md formulas."""

from __future__ import annotations

import numpy as np
import pytest

import robcompose.train  # noqa: F401  (sets NO_ALBUMENTATIONS_UPDATE before albumentations)

pytest.importorskip("torch")
A = pytest.importorskip("albumentations")

from robcompose.geometry import (  # noqa: E402
    flip_heading_horizontal,
    flip_heading_vertical,
    heading_difference,
    heading_to_vector,
    mask_to_box,
    rotate_heading,
    vector_to_heading,
)
from robcompose.train.augment import (  # noqa: E402
    SSDRandomCrop,
    apply_stage2,
    stage1_transform,
    stage2_transform,
)

SIZE = 96


def _arrow_image(heading_deg: float) -> np.ndarray:
    """Blue disc at the centre, red disc 30 px ahead along the heading (BGR-free: R, G, B)."""
    img = np.zeros((SIZE, SIZE, 3), np.uint8)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] + 0.5
    c = np.array([SIZE / 2, SIZE / 2])
    n = c + heading_to_vector(heading_deg) * 30
    img[(xx - c[0]) ** 2 + (yy - c[1]) ** 2 <= 16] = (0, 0, 255)
    img[(xx - n[0]) ** 2 + (yy - n[1]) ** 2 <= 16] = (255, 0, 0)
    return img


def _measured_heading(img: np.ndarray) -> float:
    """Heading read from the pixels: centroid of red minus centroid of blue."""
    yy, xx = np.mgrid[0 : img.shape[0], 0 : img.shape[1]] + 0.5
    red = (img[..., 0] > 128) & (img[..., 2] < 128)
    blue = (img[..., 2] > 128) & (img[..., 0] < 128)
    d = np.array([xx[red].mean() - xx[blue].mean(), yy[red].mean() - yy[blue].mean()])
    return float(vector_to_heading(d[0], d[1]))


def _single(t: object) -> A.Compose:
    return A.Compose(
        [t], keypoint_params=A.KeypointParams(format="xy", remove_invisible=False), seed=3
    )


@pytest.mark.parametrize("heading", [0.0, 30.0, 90.0, 137.0, 200.0, 271.0, 333.0])
def test_flips_match_formulas_and_pixels(heading: float) -> None:
    for t, formula in [
        (A.HorizontalFlip(p=1.0), flip_heading_horizontal),
        (A.VerticalFlip(p=1.0), flip_heading_vertical),
    ]:
        img, out = apply_stage2(_single(t), _arrow_image(heading), heading)
        assert heading_difference(out, formula(heading)) < 1e-4
        assert heading_difference(out, _measured_heading(img)) < 1.0


@pytest.mark.parametrize("angle", [-10.0, -3.5, 7.0, 10.0])
def test_rotate_is_counter_clockwise_on_screen(angle: float) -> None:
    heading = 40.0
    t = A.Rotate(limit=(angle, angle), border_mode=0, p=1.0)
    img, out = apply_stage2(_single(t), _arrow_image(heading), heading)
    assert heading_difference(out, rotate_heading(heading, angle)) < 1e-4
    assert heading_difference(out, _measured_heading(img)) < 1.0


def test_rotate90_heading_follows_the_pixels() -> None:
    heading = 20.0
    t = _single(A.RandomRotate90(p=1.0))
    seen = set()
    for _ in range(12):
        img, out = apply_stage2(t, _arrow_image(heading), heading)
        turn = (out - heading) % 360.0
        assert min(abs(turn - k) for k in (0, 90, 180, 270, 360)) < 1e-4
        assert heading_difference(out, _measured_heading(img)) < 1.0
        seen.add(round(turn) % 360)
    assert len(seen) > 1


def test_stage2_pipeline_keeps_heading_and_flips_are_opt_in() -> None:
    for flips, photometric in [(False, False), (True, False), (False, True)]:
        t = stage2_transform(seed=1, flips=flips, photometric=photometric)
        assert any(isinstance(x, A.HorizontalFlip) for x in t.transforms) == flips
        for h in np.linspace(0, 350, 8):
            img, out = apply_stage2(t, _arrow_image(float(h)), float(h))
            assert heading_difference(out, _measured_heading(img)) < 1.5


def test_small_rotation_fills_corners_with_the_export_pad_colour() -> None:
    """The corners a rotation uncovers look like the export's padding (its ``pad_color``),
    not black, so training crops stay like the crops inference cuts."""
    pad = (255, 0, 255)
    image = np.full((SIZE, SIZE, 3), (10, 200, 30), np.uint8)
    corners = [(0, 0), (0, SIZE - 1), (SIZE - 1, 0), (SIZE - 1, SIZE - 1)]
    turned = 0
    for seed in range(8):
        t = stage2_transform(seed, rotate90=False, photometric=False, fill=pad)
        img, out = apply_stage2(t, image, 0.0)
        angle = heading_difference(out, 0.0)
        if angle < 5.0:  # a near-zero turn uncovers less than a corner pixel
            continue
        turned += 1
        for r, c in corners:
            assert tuple(img[r, c]) == pad
        # Inside, only the crop's colour, the pad colour and their blends on the edges.
        colours = {tuple(v) for v in img.reshape(-1, 3)}
        assert (10, 200, 30) in colours
        assert all(v[0] >= 10 and v[2] >= 30 and v[1] <= 200 for v in colours)
    assert turned >= 2


def _boxes_image() -> tuple[np.ndarray, np.ndarray]:
    img = np.zeros((120, 160, 3), np.uint8)
    boxes = np.array(
        [[10, 10, 40, 30], [60, 50, 100, 110], [120, 5, 155, 45], [0, 90, 30, 120]], np.float64
    )
    for i, (x0, y0, x1, y1) in enumerate(boxes.astype(int)):
        img[y0:y1, x0:x1] = (40 * (i + 1), 255 - 40 * i, 30)
    return img, boxes


def test_stage1_boxes_match_pixels_after_crop_and_flips() -> None:
    img, boxes = _boxes_image()
    t = stage1_transform(seed=5)
    cropped_any = False
    for _ in range(30):
        out = t(image=img, bboxes=boxes, labels=[1, 2, 1, 2], indices=[0, 1, 2, 3])
        cropped_any |= out["image"].shape != img.shape
        for box, i in zip(out["bboxes"], out["indices"], strict=True):
            colour = np.array((40 * (i + 1), 255 - 40 * i, 30))
            measured = mask_to_box(np.all(out["image"] == colour, axis=-1))
            assert measured is not None
            x, y, w, h = measured
            np.testing.assert_allclose(box, [x, y, x + w, y + h], atol=1e-3)
        # A box whose colour is still visible in large part was not dropped silently.
        for i in set(range(4)) - set(out["indices"]):
            colour = np.array((40 * (i + 1), 255 - 40 * i, 30))
            area = (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
            assert np.all(out["image"] == colour, axis=-1).sum() < area
    assert cropped_any


def test_ssd_crop_window_covers_a_box_by_the_threshold() -> None:
    img, boxes = _boxes_image()
    crop = SSDRandomCrop(keep_original=0.0)
    t = A.Compose(
        [crop],
        bbox_params=A.BboxParams(format="pascal_voc", label_fields=["indices"]),
        seed=0,
        save_applied_params=True,
    )
    for _ in range(20):
        out = t(image=img, bboxes=boxes, indices=[0, 1, 2, 3])
        assert out["image"].shape[0] * out["image"].shape[1] >= 0.1 * 120 * 160 - 200
