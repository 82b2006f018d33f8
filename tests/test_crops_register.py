"""Headings by registration against aligned crops of the same type: the error measured
against the rendered truth, symmetric robots refused, the principal axis offered as two
candidates only, and ``crop align --from-reference`` end to end."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scenes import RobotSpec, Scene, make_dark_floor, marker_heading
from test_crops_multi import place

from robcompose.cli import main
from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    CropLibrary,
    ExtraReference,
    NewCrop,
    align_crop,
    heading_by_registration,
    load_library,
    segment_frame,
    segment_robots,
    suggest_from_reference,
)


def angle_error(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def _scene(kind: str) -> tuple[Scene, BackgroundModel]:
    if kind == "led":
        scene = Scene(size=(240, 200), seed=9, noise_sigma=1.2, shadow_factor=1.0)
        scene.floor = make_dark_floor(scene.size, np.random.default_rng(9))
    else:
        scene = Scene(size=(400, 300), seed=9)
    return scene, BackgroundModel.fit(scene.empty(4, np.random.default_rng(90)))


def _crop(scene: Scene, model: BackgroundModel, kind: str, heading: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w, h = scene.size
    centre = (w / 2 + rng.uniform(-15, 15), h / 2 + rng.uniform(-10, 10))
    frame = scene.render([RobotSpec(kind, heading, centre)], rng)
    params = AutoCropParams(robot_size_px=25.0) if kind == "led" else AutoCropParams()
    crop = segment_frame(model, frame.image, params).crop_bgra()
    assert crop is not None
    return crop


@pytest.mark.parametrize("kind", ["small", "medium", "large", "xframe", "led"])
def test_heading_from_registration_is_within_2_degrees(kind: str) -> None:
    scene, model = _scene(kind)
    # Two crops of known heading, aligned: the references.
    references = [
        align_crop(_crop(scene, model, kind, h, seed=s), h) for h, s in ((20.0, 1), (200.0, 2))
    ]
    errors = []
    rng = np.random.default_rng(4)
    for k in range(5):
        truth = float(rng.uniform(0, 360))
        suggestion = heading_by_registration(
            _crop(scene, model, kind, truth, seed=10 + k), references
        )
        assert suggestion.heading_deg is not None, suggestion.reason
        assert suggestion.confidence > 0
        errors.append(angle_error(suggestion.heading_deg, truth))
    assert np.median(errors) <= 2.0, errors
    assert max(errors) <= 6.0, errors


def test_led_robots_from_one_median_plate_are_registered_not_refused() -> None:
    """LED robots cut against one median plate (frame-measured noise): turned by 180
    degrees only the middle LED overlaps, so the markings' colour score cannot tell the two
    peaks apart; the whole picture can. Every crop gets a heading within 1 degree."""
    scene = Scene(size=(640, 480), seed=4, noise_sigma=1.2, shadow_factor=1.0)
    scene.floor = make_dark_floor(scene.size, np.random.default_rng(4))
    rng = np.random.default_rng(0)
    plate = np.median(np.stack(scene.empty(15, rng)), axis=0).round().astype(np.uint8)
    model = BackgroundModel.fit([plate])
    params = AutoCropParams(robots=5, robot_size_px=25.0)
    crops: list[tuple[np.ndarray, float]] = []
    for _ in range(4):
        specs = place(rng, ["led"] * 5)
        seg = segment_robots(model, scene.render(specs, rng, gain=0.9).image, params)
        assert seg.status == "ok", seg.message
        for robot in seg.robots:  # each robot's truth: the nearest rendered centre
            bgra, c = robot.crop_bgra(), robot.centre
            assert bgra is not None
            assert c is not None
            spec = min(specs, key=lambda s: np.hypot(s.center_xy[0] - c[0], s.center_xy[1] - c[1]))
            crops.append((bgra, spec.heading_deg))
    references = [align_crop(c, h) for c, h in crops[:2]]
    for crop, truth in crops[2:]:
        suggestion = heading_by_registration(crop, references)
        assert suggestion.heading_deg is not None, suggestion.reason
        assert angle_error(suggestion.heading_deg, truth) < 1.0


def _disc(radius: int, marker: bool) -> np.ndarray:
    """A plain disc crop (rotationally symmetric), with an off-centre marker if asked."""
    size = 2 * radius + 2
    bgra = np.zeros((size, size, 4), np.uint8)
    cv2.circle(bgra, (radius + 1, radius + 1), radius, (150, 60, 40, 255), -1)
    if marker:
        cv2.circle(
            bgra, (radius + 1 + radius // 2, radius + 1), radius // 4, (40, 230, 60, 255), -1
        )
    return bgra


def test_symmetric_robots_are_refused_not_guessed() -> None:
    refs = [_disc(30, marker=False)]
    suggestion = heading_by_registration(_disc(30, marker=False), refs)
    assert suggestion.heading_deg is None
    assert len(suggestion.candidates) == 2
    assert "symmetric" in suggestion.reason
    # A box seen from above matches itself turned by 180 degrees as well.
    box = np.zeros((40, 80, 4), np.uint8)
    box[...] = (60, 90, 60, 255)
    turned = cv2.rotate(box, cv2.ROTATE_180)
    assert heading_by_registration(turned, [box]).heading_deg is None
    # The same disc with a marker has one answer.
    marked = heading_by_registration(
        cv2.rotate(_disc(30, marker=True), cv2.ROTATE_90_COUNTERCLOCKWISE), [_disc(30, True)]
    )
    assert marked.heading_deg is not None
    assert angle_error(marked.heading_deg, 90.0) < 1.0


def test_without_aligned_crops_the_axis_gives_two_candidates(tmp_path: Path) -> None:
    library = CropLibrary.open(tmp_path / "lib", create=True)
    scene, model = _scene("large")
    crop = _crop(scene, model, "large", 30.0, seed=1)
    suggestion = suggest_from_reference(library, crop, "youbot")
    assert suggestion.heading_deg is None
    a, b = suggestion.candidates
    assert angle_error(a + 180.0, b) < 1e-6
    # The principal axis of the 200 x 120 base: one of the two is the truth.
    assert min(angle_error(a, 30.0), angle_error(b, 30.0)) < 3.0


def test_extra_references_not_in_the_library_are_registered_against(tmp_path: Path) -> None:
    # The workbench's robots assigned in a run: aligned crops not saved yet. The library
    # holds only another identity's crop (a wrong heading on purpose): the identity's own
    # extra crop is used, and alone.
    library = CropLibrary.open(tmp_path / "lib", create=True)
    scene, model = _scene("medium")
    wrong = align_crop(_crop(scene, model, "medium", 100.0, seed=3), 10.0)  # 90 deg off
    library.add(
        [
            NewCrop(
                rgba=wrong,
                robot_type="copter",
                identity="B",
                method="auto",
                source_frame="f.png",
                source_box=(0.0, 0.0, 10.0, 10.0),
                source_heading_deg=10.0,
            )
        ]
    )
    mine = ExtraReference("#1", "A", _crop(scene, model, "medium", 40.0, seed=1), 40.0)
    crop = _crop(scene, model, "medium", 250.0, seed=2)
    s = suggest_from_reference(library, crop, "copter", "A", extra=[mine])
    assert s.references == ("#1",)
    assert s.heading_deg is not None
    assert angle_error(s.heading_deg, 250.0) < 2.0
    # Without an extra crop of its identity, the library's type crop is all there is.
    other = ExtraReference("#2", "C", mine.crop, mine.heading_deg)
    assert set(suggest_from_reference(library, crop, "copter", "A", extra=[other]).references) == {
        library.records[0].id,
        "#2",
    }


def test_align_from_reference_command(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scene, model = _scene("medium")
    lib = tmp_path / "lib"
    library = CropLibrary.open(lib, create=True)

    def new(heading_recorded: float, truth: float, seed: int) -> NewCrop:
        crop = _crop(scene, model, "medium", truth, seed)
        return NewCrop(
            align_crop(crop, heading_recorded), "copter", "A", "auto", f"f{seed}.png",
            (0.0, 0.0, 1.0, 1.0), heading_recorded,
        )  # fmt: skip

    good = library.add([new(h, h, s) for h, s in ((10.0, 1), (100.0, 2), (220.0, 3))])
    (wrong,) = library.add([new(70.0, 105.0, 4)])  # recorded 35 degrees off
    assert main(["crop", "align", str(lib), "--from-reference", "--crop", wrong.id]) == 0
    out = capsys.readouterr().out
    assert "aligned 1 of 1" in out
    fixed = load_library(lib).get(wrong.id)
    assert angle_error(fixed.source_heading_deg, 105.0) < 2.0
    d = marker_heading(load_library(lib).load_rgba(fixed), "medium")
    assert min(d, 360 - d) < 2.0
    # The references are untouched.
    for rec in good:
        assert load_library(lib).get(rec.id) == rec
