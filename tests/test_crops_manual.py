"""crop manual: one mask for a still sequence, movement check, mask files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scenes import RobotSpec, Scene, marker_heading

from robcompose.crops import frames_from_images, load_mask, manual_crop
from robcompose.errors import InputError


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(size=(320, 240), seed=5)


def test_mask_is_applied_to_every_still_frame(scene: Scene) -> None:
    rng = np.random.default_rng(1)
    robot = RobotSpec("medium", 75.0, (160.0, 120.0))
    frames = [scene.render([robot], rng) for _ in range(4)]
    mask = frames[0].silhouette
    run = manual_crop(
        mask,
        frames_from_images([f.image for f in frames]),
        robot_type="copter",
        identity="B",
        heading_deg=75.0,
        tags={"floor": "beige"},
    )
    assert [r.status for r in run.results] == ["ok"] * 4
    for result, frame in zip(run.results, frames, strict=True):
        assert np.array_equal(result.mask, mask)
        crop = result.crop
        assert crop is not None
        assert crop.method == "manual"
        assert crop.tags == {"floor": "beige"}
        ys, xs = np.nonzero(mask)
        assert crop.source_box == (xs.min(), ys.min(), np.ptp(xs) + 1, np.ptp(ys) + 1)
        # Aligned: the front rotors' marker lies along +x, measured from the pixels.
        d = marker_heading(crop.rgba, "medium")
        assert min(d, 360.0 - d) < 1.0
        # Before alignment the crop is the frame's pixels under the mask.
        window = np.s_[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
        unaligned = result.segmentation.crop_bgra()
        assert unaligned is not None
        assert np.array_equal(unaligned[..., :3][mask[window]], frame.image[window][mask[window]])


def test_moved_robot_is_skipped_but_leds_may_change(scene: Scene) -> None:
    rng = np.random.default_rng(2)
    still = RobotSpec("large", 10.0, (160.0, 120.0))
    first = scene.render([still], rng)
    again = scene.render([still], rng)
    led = again.image.copy()
    cv2.circle(led, (150, 120), 8, (255, 0, 255), -1)  # a pattern change inside the robot
    shifted = scene.render([RobotSpec("large", 10.0, (163.0, 121.0))], rng)
    turned = scene.render([RobotSpec("large", 13.0, (160.0, 120.0))], rng)
    images = [first.image, again.image, led, shifted.image, turned.image]
    run = manual_crop(
        first.silhouette,
        frames_from_images(images),
        robot_type="youbot",
        identity="A",
        heading_deg=10.0,
    )
    assert [r.status for r in run.results] == ["ok", "ok", "ok", "moved", "moved"]
    assert "moved" in run.results[3].message
    assert run.summary()["skipped"] == {"moved": 2}


def test_mask_files(tmp_path: Path) -> None:
    grey = np.zeros((20, 30), np.uint8)
    grey[5:10, 8:20] = 7
    cv2.imwrite(str(tmp_path / "grey.png"), grey)
    assert load_mask(tmp_path / "grey.png").sum() == 60
    rgba = np.zeros((20, 30, 4), np.uint8)
    rgba[..., :3] = 255  # colour everywhere, robot only where alpha is set
    rgba[2:4, 2:5, 3] = 255
    cv2.imwrite(str(tmp_path / "rgba.png"), rgba)
    assert load_mask(tmp_path / "rgba.png").sum() == 6
    cv2.imwrite(str(tmp_path / "empty.png"), np.zeros((20, 30), np.uint8))
    with pytest.raises(InputError, match="empty") as exc:
        load_mask(tmp_path / "empty.png")
    assert exc.value.where == str(tmp_path / "empty.png")
    cv2.imwrite(str(tmp_path / "white.png"), np.full((20, 30, 3), 255, np.uint8))
    with pytest.raises(InputError, match="whole image"):
        load_mask(tmp_path / "white.png")


def test_mask_of_another_size_names_the_frame(scene: Scene) -> None:
    mask = np.zeros((10, 10), bool)
    mask[2:5, 2:5] = True
    frames = frames_from_images([np.zeros((240, 320, 3), np.uint8)], ["f.png"])
    with pytest.raises(InputError, match="10x10") as exc:
        manual_crop(mask, frames, robot_type="t", identity="i", heading_deg=0.0)
    assert exc.value.where == "f.png"


def test_several_masks_in_one_label_image(scene: Scene, tmp_path: Path) -> None:
    from robcompose.crops import load_label_masks

    rng = np.random.default_rng(3)
    robots = [RobotSpec("medium", 30.0, (90.0, 120.0)), RobotSpec("small", 250.0, (250.0, 90.0))]
    frames = [scene.render(robots, rng) for _ in range(3)]
    labels = np.zeros((240, 320), np.uint8)
    labels[frames[0].silhouettes[0]] = 3
    labels[frames[0].silhouettes[1]] = 7
    cv2.imwrite(str(tmp_path / "labels.png"), labels)
    masks = load_label_masks(tmp_path / "labels.png")
    assert [m.sum() for m in masks] == [s.sum() for s in frames[0].silhouettes]
    run = manual_crop(
        masks,
        frames_from_images([f.image for f in frames]),
        robot_type="mixed",
        identity=["copter", "sphero"],
        heading_deg=[30.0, 250.0],
    )
    assert run.summary() == {"frames": 3, "crops": 6, "skipped": {}}
    for r in run.results:
        assert r.crop is not None
        kind = "medium" if r.robot == 0 else "small"
        assert r.crop.identity == ("copter" if r.robot == 0 else "sphero")
        d = marker_heading(r.crop.rgba, kind)
        assert min(d, 360.0 - d) < (1.0 if kind == "medium" else 4.0)
    # An anti-aliased mask is no label image.
    soft = cv2.GaussianBlur((labels > 0).astype(np.uint8) * 255, (5, 5), 1.5)
    cv2.imwrite(str(tmp_path / "soft.png"), soft)
    with pytest.raises(InputError, match="not a label image"):
        load_label_masks(tmp_path / "soft.png")


def test_still_robot_on_a_dark_floor_is_not_moved() -> None:
    """Exposure drift on a near-black floor: the gain is measured (not 0), so a still robot
    stays still in every frame."""
    from scenes import make_dark_floor

    dark = Scene(size=(320, 240), seed=2, noise_sigma=1.0, shadow_factor=1.0)
    dark.floor = make_dark_floor(dark.size, np.random.default_rng(2))
    rng = np.random.default_rng(4)
    robot = RobotSpec("led", 40.0, (160.0, 120.0))
    frames = [dark.render([robot], rng, gain=g) for g in (1.0, 0.8, 0.7, 1.15, 0.9)]
    mask = cv2.dilate(frames[0].silhouette.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    run = manual_crop(
        mask,
        frames_from_images([f.image for f in frames]),
        robot_type="sphero",
        identity="red",
        heading_deg=40.0,
    )
    assert [r.status for r in run.results] == ["ok"] * 5, [r.message for r in run.results]
