"""crop auto against rendered scenes: mask IoU vs the exact silhouette, shadows, holes,
failure statuses, flicker and the ROI pass."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from scenes import KINDS, RobotSpec, Scene, SceneFrame, make_dark_floor

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    CropRun,
    HeadingPlan,
    auto_crop,
    frames_from_images,
    segment_frame,
    segment_robots,
)
from robcompose.errors import InputError


def iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    return float((a & b).sum() / (a | b).sum())


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(size=(400, 300), seed=11)


@pytest.fixture(scope="module")
def model(scene: Scene) -> BackgroundModel:
    return BackgroundModel.fit(scene.empty(6, np.random.default_rng(100)))


def test_noise_is_measured_not_assumed(scene: Scene, model: BackgroundModel) -> None:
    # The renderer adds 2.5 DN of Gaussian noise per channel (plus flicker between frames).
    assert model.noise_sigma == pytest.approx(scene.noise_sigma, rel=0.15)
    noisier = Scene(size=(400, 300), seed=11, noise_sigma=6.0)
    m2 = BackgroundModel.fit(noisier.empty(6, np.random.default_rng(1)))
    assert m2.noise_sigma == pytest.approx(6.0, rel=0.15)


def test_one_background_frame_is_enough(scene: Scene) -> None:
    rng = np.random.default_rng(12)
    single = BackgroundModel.fit(scene.empty(1, rng))
    # One frame cannot separate noise from texture: the estimate errs on the high side.
    assert scene.noise_sigma <= single.noise_sigma < 3 * scene.noise_sigma
    for kind in KINDS:
        frame = scene.render([RobotSpec(kind, 20.0, (200.0, 150.0))], rng)
        seg = segment_frame(single, frame.image)
        assert seg.status == "ok", (kind, seg.message)
        assert iou(seg.mask, frame.silhouette) > 0.95


def _random_frames(scene: Scene, kind: str, n: int, seed: int) -> list[tuple[SceneFrame, float]]:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        heading = float(rng.uniform(0, 360))
        centre = (float(rng.uniform(140, 260)), float(rng.uniform(135, 165)))
        out.append((scene.render([RobotSpec(kind, heading, centre)], rng), heading))
    return out


def test_mask_iou_against_rendered_silhouette(scene: Scene, model: BackgroundModel) -> None:
    ious: dict[str, list[float]] = {}
    for k, kind in enumerate(KINDS):
        for frame, _ in _random_frames(scene, kind, 5, seed=20 + k):
            seg = segment_frame(model, frame.image)
            assert seg.status == "ok", seg.message
            ious.setdefault(kind, []).append(iou(seg.mask, frame.silhouette))
            # The cast shadow (outside the robot) stays out of the mask.
            assert (seg.mask & frame.shadow).sum() <= 0.02 * frame.shadow.sum()
    everything = [v for vs in ious.values() for v in vs]
    assert np.median(everything) >= 0.97, ious
    for kind, values in ious.items():
        assert min(values) >= 0.93, (kind, values)


def test_floor_coloured_parts_are_not_holes(scene: Scene, model: BackgroundModel) -> None:
    # Medium hub and large panel are painted in the floor's colour: robot, not holes.
    for kind, radius in (("medium", 6), ("large", 20)):
        frame = scene.render([RobotSpec(kind, 0.0, (200.0, 150.0))], np.random.default_rng(5))
        mask = segment_frame(model, frame.image).mask
        core = mask[150 - radius : 150 + radius, 195 - radius : 195 + radius]
        assert core.all(), kind


def test_no_robot_and_several_blobs_are_reported(scene: Scene, model: BackgroundModel) -> None:
    rng = np.random.default_rng(7)
    empty = scene.render([], rng)
    two = scene.render([RobotSpec("small", 0, (80, 80)), RobotSpec("small", 90, (300, 220))], rng)
    one = scene.render([RobotSpec("medium", 30, (200, 150))], rng)
    frames = frames_from_images([empty.image, two.image, one.image], ["e.png", "t.png", "o.png"])
    run = auto_crop(
        model, frames, robot_type="copter", identity="A", headings=HeadingPlan(heading_deg=30.0)
    )
    assert [r.status for r in run.results] == ["no_robot", "several_blobs", "ok"]
    assert run.summary() == {
        "frames": 3,
        "crops": 1,
        "skipped": {"no_robot": 1, "several_blobs": 1},
    }
    assert run.results[0].crop is None
    assert run.results[1].crop is None
    # The several-blobs mask shows both robots, for the user to inspect.
    assert iou(run.results[1].mask, two.silhouette) > 0.9


def test_robot_cut_by_the_frame_edge_is_skipped(scene: Scene, model: BackgroundModel) -> None:
    frame = scene.render([RobotSpec("large", 0.0, (60.0, 150.0))], np.random.default_rng(3))
    assert segment_frame(model, frame.image).status == "at_border"


def test_flicker_does_not_fool_the_threshold(model: BackgroundModel) -> None:
    strong = Scene(size=(400, 300), seed=11, flicker=0.12)
    rng = np.random.default_rng(9)
    for _ in range(3):
        frame = strong.render([RobotSpec("medium", 10, (200, 150))], rng)
        seg = segment_frame(model, frame.image)
        assert seg.status == "ok"
        assert iou(seg.mask, frame.silhouette) > 0.96


def test_white_balance_drift_is_a_gain_not_a_robot(scene: Scene, model: BackgroundModel) -> None:
    # Auto white balance moved the channels apart (B up 6 %, R down 5 %) since the empty
    # frames were taken: a chroma change over the whole frame, not a robot.
    frame = scene.render([RobotSpec("large", 70.0, (200.0, 150.0))], np.random.default_rng(4))
    drifted = np.clip(frame.image * np.array([1.06, 1.0, 0.95]), 0, 255).astype(np.uint8)
    seg = segment_frame(model, drifted)
    assert seg.status == "ok", seg.message
    assert iou(seg.mask, frame.silhouette) > 0.97
    assert seg.gain[0] / seg.gain[2] == pytest.approx(1.06 / 0.95, rel=0.01)


def test_roi_pass_gives_the_full_resolution_answer() -> None:
    big = Scene(size=(1200, 900), seed=4)
    model = BackgroundModel.fit(big.empty(3, np.random.default_rng(0)))
    assert model.coarse_factor == 3
    rng = np.random.default_rng(2)
    for kind, heading in (("small", 50.0), ("large", 33.0)):
        frame = big.render([RobotSpec(kind, heading, (600.0, 450.0))], rng)
        # --min-area 150 (robots of 3x3 coarse pixels: opened coarse mask) and the default
        # of 20 px (every changed coarse pixel kept).
        for min_area in (150, None):
            with_roi = segment_frame(model, frame.image, AutoCropParams(min_area_px=min_area))
            without = segment_frame(
                model, frame.image, AutoCropParams(min_area_px=min_area, use_roi=False)
            )
            assert with_roi.status == without.status == "ok"
            assert np.array_equal(with_roi.mask, without.mask)
            assert iou(with_roi.mask, frame.silhouette) > 0.97


def test_roi_pass_finds_led_robots_on_a_dark_floor_with_one_plate() -> None:
    """Robots seen as 4-5 px LEDs (one or two coarse pixels each), one median plate: the
    ROI pass gives the full-resolution answer."""
    dark = Scene(size=(1600, 1200), seed=4, noise_sigma=1.2, shadow_factor=1.0)
    dark.floor = make_dark_floor(dark.size, np.random.default_rng(4))
    rng = np.random.default_rng(3)
    plate = np.median(np.stack(dark.empty(9, rng)), axis=0).round().astype(np.uint8)
    model = BackgroundModel.fit([plate])
    assert model.coarse_factor == 4
    params = AutoCropParams(robots=4, robot_size_px=25)
    specs = [
        RobotSpec("led", h, c)
        for h, c in ((10.0, (200.0, 150.0)), (100.0, (900.0, 200.0)), (200.0, (400.0, 700.0)))
    ] + [RobotSpec("led", 300.0, (1400.0, 1000.0))]
    frame = dark.render(specs, rng, gain=0.9)
    with_roi = segment_robots(model, frame.image, params)
    without = segment_robots(model, frame.image, replace(params, use_roi=False))
    assert with_roi.status == without.status == "ok"
    assert len(with_roi.robots) == 4
    assert np.array_equal(with_roi.mask, without.mask)


def test_frame_of_another_size_is_an_error(model: BackgroundModel) -> None:
    with pytest.raises(InputError, match="400x300"):
        segment_frame(model, np.zeros((100, 100, 3), np.uint8))


def _with_speckle(image: NDArray[np.uint8], rng: np.random.Generator) -> NDArray[np.uint8]:
    """Three bright specks of about 50 px each (dust, glints) in the frame's top band, away
    from the robot: what a real recording shows besides the robot."""
    out = image.copy()
    for _ in range(3):
        centre = (int(rng.uniform(20, 380)), int(rng.uniform(12, 40)))
        cv2.circle(out, centre, 4, (235, 235, 235), -1)
    return out


def test_min_area_follows_the_robot_the_frames_show(scene: Scene, model: BackgroundModel) -> None:
    rng = np.random.default_rng(31)
    frames, truth = [], []
    for i in range(6):
        frame = scene.render([RobotSpec("medium", 40.0 * i, (200.0, 170.0))], rng)
        frames.append(_with_speckle(frame.image, rng))
        truth.append(frame.silhouette)
    names = [f"s{i}.png" for i in range(6)]

    def run(params: AutoCropParams) -> CropRun:
        return auto_crop(
            model,
            frames_from_images(frames, names),
            robot_type="copter",
            identity="A",
            headings=HeadingPlan(heading_deg=0.0),
            params=params,
        )

    fixed = run(AutoCropParams(min_area_px=20))  # the old fixed default: specks are robots
    assert [r.status for r in fixed.results] == ["several_blobs"] * 6
    adapted = run(AutoCropParams())
    assert [r.status for r in adapted.results] == ["ok"] * 6
    for result, silhouette in zip(adapted.results, truth, strict=True):
        assert iou(result.mask, silhouette) > 0.95
    (note,) = adapted.notes
    area = int(np.median([s.sum() for s in truth]))
    least = int(note.split()[2])  # "smallest robot N px: ..."
    assert 0.2 * area <= least <= 0.3 * area, (note, area)


def test_min_area_is_not_taken_from_a_box_at_the_rim(scene: Scene, model: BackgroundModel) -> None:
    # A box lying at the arena's edge (cut by the frame, so never a crop) is larger than the
    # 25-px robot: the robot's area, not the box's, sets the smallest robot.
    rng = np.random.default_rng(32)
    frames, truth = [], []
    for i in range(5):
        frame = scene.render([RobotSpec("small", 50.0 * i, (150.0 + 20 * i, 160.0))], rng)
        image = _with_speckle(frame.image, rng)
        image[100:200, 0:40] = (60, 62, 64)  # 4000 px, against the robot's ~490
        frames.append(image)
        truth.append(frame.silhouette)
    run = auto_crop(
        model,
        frames_from_images(frames, [f"b{i}.png" for i in range(5)]),
        robot_type="sphero",
        identity="A",
        headings=HeadingPlan(heading_deg=0.0),
    )
    assert [r.status for r in run.results if r.status != "at_border"] == ["ok"] * 5
    crops = [r for r in run.results if r.status == "ok"]
    for result, silhouette in zip(crops, truth, strict=True):
        assert iou(result.mask, silhouette) > 0.9
    least = int(run.notes[0].split()[2])
    assert least <= 0.3 * int(np.median([s.sum() for s in truth])), run.notes
