"""Alignment, realignment, heading suggestion and tracking, measured from pixels (the marker
of each rendered robot kind), never from the code's own formulas."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scenes import KINDS, RobotSpec, Scene, marker_heading

from robcompose.crops import (
    BackgroundModel,
    CropLibrary,
    HeadingPlan,
    NewCrop,
    align_crop,
    auto_crop,
    frames_from_images,
    realign_crop,
    rotate_bgra,
    segment_frame,
    suggest_heading,
)

# Marker centroids of a crop are measured to within this (the small robot's LED is 7 px
# from its centre, so a 0.2 px centroid error is already 1.6 degrees).
TOLERANCE = {"small": 4.0, "medium": 1.0, "large": 1.0}


def angle_error(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene(size=(400, 300), seed=3)


@pytest.fixture(scope="module")
def model(scene: Scene) -> BackgroundModel:
    return BackgroundModel.fit(scene.empty(5, np.random.default_rng(50)))


def _crop(
    scene: Scene,
    model: BackgroundModel,
    kind: str,
    heading: float,
    centre: tuple[float, float] = (200.0, 150.0),
    seed: int = 0,
) -> np.ndarray:
    frame = scene.render([RobotSpec(kind, heading, centre)], np.random.default_rng(seed))
    crop = segment_frame(model, frame.image).crop_bgra()
    assert crop is not None
    return crop


@pytest.mark.parametrize("kind", KINDS)
def test_aligned_crops_face_plus_x(scene: Scene, model: BackgroundModel, kind: str) -> None:
    for i, heading in enumerate((0.0, 37.0, 90.0, 163.5, 251.0, 318.0)):
        crop = _crop(scene, model, kind, heading, seed=i)
        # Before alignment the marker shows the rendered heading ...
        assert angle_error(marker_heading(crop, kind), heading) < TOLERANCE[kind]
        # ... after it, heading 0.
        aligned = align_crop(crop, heading)
        assert angle_error(marker_heading(aligned, kind), 0.0) < TOLERANCE[kind], heading


def test_no_dark_fringe_and_a_one_pixel_soft_edge() -> None:
    # A uniform bright square; rotating straight (not premultiplied) alpha would mix the
    # zero colour of transparent pixels into the edge and darken it.
    bgra = np.zeros((40, 40, 4), np.uint8)
    bgra[5:35, 5:35] = (200, 220, 240, 255)
    out = rotate_bgra(bgra, 33.0)
    alpha = out[..., 3]
    soft = (alpha > 0) & (alpha < 255)
    assert soft.any()
    np.testing.assert_allclose(out[soft][:, :3], np.tile([200, 220, 240], (soft.sum(), 1)), atol=3)
    # The naive warp darkens that edge: the check above can fail.
    naive = cv2.warpAffine(bgra, cv2.getRotationMatrix2D((20, 20), 33, 1), (40, 40))
    naive_soft = (naive[..., 3] > 0) & (naive[..., 3] < 128)
    assert naive[naive_soft][:, 2].mean() < 200
    # Soft pixels touch an opaque one: the soft edge is at most about one pixel wide.
    opaque = cv2.dilate((alpha == 255).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert (soft & ~opaque).sum() <= 2
    # Transparent pixels carry no colour; the crop is cut to its tight box.
    assert not out[alpha == 0][:, :3].any()
    assert alpha[0].any()
    assert alpha[-1].any()
    assert alpha[:, 0].any()
    assert alpha[:, -1].any()


def test_auto_crop_edges_carry_robot_colour_not_floor(scene: Scene, model: BackgroundModel) -> None:
    # The large robot's rim is its dark green base (55, 75, 55); the floor is light beige.
    # Edge pixels of the aligned crop must show the base (floor unmixed), neither the floor
    # nor black.
    aligned = align_crop(_crop(scene, model, "large", 27.0), 27.0)
    alpha = aligned[..., 3]
    soft = (alpha > 0) & (alpha < 255)
    assert soft.sum() > 200
    rim = aligned[soft][:, :3].astype(float)
    distance = np.linalg.norm(rim - (55, 75, 55), axis=1)
    assert np.median(distance) < 15
    assert (distance < 40).mean() > 0.9
    # The soft edge stays one pixel wide: every soft pixel touches a mostly opaque one.
    solid = cv2.dilate((alpha >= 128).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert not (soft & ~solid).any()
    # Fully opaque pixels hold no floor either: none is floor-bright along the rim.
    opaque_edge = (alpha == 255) & (cv2.dilate(soft.astype(np.uint8), np.ones((3, 3))) > 0)
    assert (aligned[opaque_edge][:, :3].mean(axis=1) < 120).mean() > 0.95


def test_cardinal_rotations_are_lossless() -> None:
    rng = np.random.default_rng(0)
    bgra = rng.integers(0, 256, (7, 11, 4), dtype=np.uint8)
    bgra[..., 3] = 255
    assert np.array_equal(rotate_bgra(bgra, 90.0), np.rot90(bgra, 1))
    assert np.array_equal(align_crop(rotate_bgra(bgra, 270.0), 270.0), bgra)
    # Rotating a crop whose top-left pixel is marked by +90 (CCW on screen) moves that pixel
    # to the bottom-left.
    marked = np.zeros((4, 6, 4), np.uint8)
    marked[..., 3] = 255
    marked[0, 0, :3] = 255
    assert rotate_bgra(marked, 90.0)[-1, 0, 0] == 255


def test_realign_corrects_a_wrong_heading(tmp_path, scene: Scene, model: BackgroundModel) -> None:
    crop = _crop(scene, model, "large", 120.0)
    library = CropLibrary.open(tmp_path / "lib", create=True)
    (wrong,) = library.add(
        [
            NewCrop(
                align_crop(crop, 100.0), "youbot", "A", "auto", "f.png", (1.0, 2.0, 3.0, 4.0), 100.0
            )
        ]
    )
    assert angle_error(marker_heading(library.load_rgba(wrong.id), "large"), 20.0) < 1.0
    fixed = realign_crop(library, wrong.id, 120.0)
    image = library.load_rgba(fixed.id)
    assert angle_error(marker_heading(image, "large"), 0.0) < 1.0
    assert fixed.source_heading_deg == 120.0
    assert fixed.source_box == (1.0, 2.0, 3.0, 4.0)
    assert (fixed.width, fixed.height) == (image.shape[1], image.shape[0])
    # The library on disk agrees.
    assert CropLibrary.open(tmp_path / "lib").get(wrong.id) == fixed


@pytest.mark.parametrize("kind", KINDS)
def test_suggest_heading(scene: Scene, model: BackgroundModel, kind: str) -> None:
    for i, heading in enumerate((20.0, 145.0, 260.0)):
        crop = _crop(scene, model, kind, heading, seed=10 + i)
        assert angle_error(suggest_heading(crop), heading) < 10.0, (kind, heading)


@pytest.mark.parametrize("kind", KINDS)
def test_tracking_a_moving_turning_robot(scene: Scene, model: BackgroundModel, kind: str) -> None:
    rng = np.random.default_rng(4)
    headings = [30.0, 52.0, 95.5, 170.0, 301.0]
    frames = [
        scene.render([RobotSpec(kind, h, (190.0 + 6 * i, 145.0 + 3 * i))], rng)
        for i, h in enumerate(headings)
    ]
    run = auto_crop(
        model,
        frames_from_images([f.image for f in frames]),
        robot_type=kind,
        identity="x",
        headings=HeadingPlan(heading_deg=30.0, track=True),
    )
    assert [r.status for r in run.results] == ["ok"] * 5
    for result, truth in zip(run.results, headings, strict=True):
        assert result.heading_deg is not None
        assert result.crop is not None
        assert angle_error(result.heading_deg, truth) < TOLERANCE[kind]
        assert result.crop.source_heading_deg == result.heading_deg
        # The stored crop is aligned, measured from its pixels.
        assert angle_error(marker_heading(result.crop.rgba, kind), 0.0) < TOLERANCE[kind] + 1.0


def test_still_sequence_warns_when_the_robot_moved(scene: Scene, model: BackgroundModel) -> None:
    rng = np.random.default_rng(8)
    frames = [scene.render([RobotSpec("medium", 0.0, (x, 150.0))], rng).image for x in (150, 250)]
    run = auto_crop(
        model,
        frames_from_images(frames),
        robot_type="c",
        identity="a",
        headings=HeadingPlan(heading_deg=0.0),
    )
    assert len(run.warnings) == 1
    assert "frame_000001.png" in run.warnings[0]
