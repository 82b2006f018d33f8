"""Several robots per frame on rendered scenes made the way real recordings are: one median
background image (its noise far below a live frame's), exposure drift, a static distractor at
the border, several robot kinds per frame (an X-frame with rotor discs among them), and
LED-only robots on a near-black floor. Measured against each robot's exact silhouette."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from scenes import SIZE_PX, RobotSpec, Scene, make_dark_floor

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    HeadingPlan,
    RobotLabel,
    auto_crop,
    frames_from_images,
    segment_frame,
    segment_robots,
)
from robcompose.crops.background import robust_gain

SIZE = (640, 480)


def iou(a: NDArray[np.bool_], b: NDArray[np.bool_]) -> float:
    return float((a & b).sum() / max(int((a | b).sum()), 1))


def angle_error(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def place(
    rng: np.random.Generator,
    kinds: list[str],
    keep_out: tuple[int, int, int, int] | None = None,
    size: tuple[int, int] = SIZE,
) -> list[RobotSpec]:
    """Robots of ``kinds`` at random headings and places, apart from each other (and from
    the ``keep_out`` box ``x, y, w, h``)."""
    w, h = size
    specs: list[RobotSpec] = []
    for kind in kinds:
        r = SIZE_PX[kind] / 2 * 1.15
        for _ in range(1000):
            c = (float(rng.uniform(r + 8, w - r - 8)), float(rng.uniform(r + 8, h - r - 8)))
            apart = all(
                np.hypot(c[0] - s.center_xy[0], c[1] - s.center_xy[1])
                > r + SIZE_PX[s.kind] / 2 * 1.15 + 10
                for s in specs
            )
            if keep_out is not None:
                x, y, bw, bh = keep_out
                apart &= not (
                    x - r - 10 < c[0] < x + bw + r + 10 and y - r - 10 < c[1] < y + bh + r + 10
                )
            if apart:
                specs.append(RobotSpec(kind, float(rng.uniform(0, 360)), c))
                break
        else:
            raise AssertionError("no room for the robots")
    return specs


def median_background(scene: Scene, rng: np.random.Generator, n: int = 15) -> BackgroundModel:
    """The model of ONE image: the median of ``n`` empty frames (what a user gives who
    computed a clean plate), so its own noise is about 1/3 of a live frame's."""
    plate = np.median(np.stack(scene.empty(n, rng)), axis=0).round().astype(np.uint8)
    return BackgroundModel.fit([plate])


def match(
    specs: list[RobotSpec],
    silhouettes: tuple[NDArray[np.bool_], ...],
    masks: list[NDArray[np.bool_]],
) -> tuple[dict[int, tuple[int, float]], int]:
    """Robot index -> (crop index, IoU) for crops that overlap a robot by IoU >= 0.5, and
    the number of crops that match no robot."""
    found: dict[int, tuple[int, float]] = {}
    used = set()
    for i, sil in enumerate(silhouettes):
        scores = [iou(m, sil) for m in masks]
        if scores and max(scores) >= 0.5:
            j = int(np.argmax(scores))
            found[i] = (j, scores[j])
            used.add(j)
    return found, len(masks) - len(used)


@pytest.fixture(scope="module")
def lab() -> tuple[Scene, BackgroundModel]:
    rng = np.random.default_rng(0)
    scene = Scene(size=SIZE, seed=3, noise_sigma=2.0)
    return scene, median_background(scene, rng)


def test_several_kinds_per_frame_with_drift_and_a_distractor(
    lab: tuple[Scene, BackgroundModel],
) -> None:
    scene, model = lab
    rng = np.random.default_rng(1)
    distractor = (0, 180, 26, 50)  # a box lying at the left edge in every frame, not in the plate
    ious: dict[str, list[float]] = {}
    robots = crops = 0
    for i in range(5):
        specs = place(rng, ["large", "medium", "xframe", "small", "small"], distractor)
        frame = scene.render(specs, rng, gain=0.88 + 0.02 * i)  # darker than the plate
        image = frame.image.copy()
        x, y, w, h = distractor
        image[y : y + h, x : x + w] = (60, 62, 64)
        seg = segment_robots(model, image, AutoCropParams(robots=None))
        assert seg.status == "ok", seg.message
        ok = [r.mask for r in seg.robots if r.status == "ok"]
        # The distractor is found, and refused: it touches the frame edge.
        border = [r for r in seg.robots if r.status == "at_border"]
        assert len(border) == 1
        assert border[0].box is not None
        assert border[0].box[0] == 0
        found, false = match(specs, frame.silhouettes, ok)
        assert false == 0, f"frame {i}: {false} crops without a robot"
        robots += len(specs)
        crops += len(found)
        for k, (_, score) in found.items():
            ious.setdefault(specs[k].kind, []).append(score)
    assert crops / robots >= 0.98, (crops, robots)
    for kind, values in ious.items():
        assert np.median(values) >= 0.97, (kind, values)
        assert min(values) >= 0.95, (kind, values)


def test_default_one_robot_beside_a_static_distractor_at_the_edge(
    lab: tuple[Scene, BackgroundModel],
) -> None:
    """Default options (one robot per frame): a box at the border that the plate lacks is
    reported as cut by the edge and does not count, so the robot of every frame is cropped;
    two whole robots are still ``several_blobs``."""
    scene, model = lab
    rng = np.random.default_rng(11)
    distractor = (0, 180, 26, 50)
    x, y, w, h = distractor
    for i, kind in enumerate(["small", "xframe", "large"]):
        specs = place(rng, [kind], distractor)
        frame = scene.render(specs, rng, gain=0.88 + 0.04 * i)
        image = frame.image.copy()
        image[y : y + h, x : x + w] = (60, 62, 64)
        seg = segment_robots(model, image)
        assert seg.status == "ok", seg.message
        assert "1 cut by the edge" in seg.message
        assert [r.status for r in seg.robots].count("at_border") == 1
        one = segment_frame(model, image)
        assert one.status == "ok", one.message
        assert iou(one.mask, frame.silhouette) >= 0.97
        run = auto_crop(
            model,
            frames_from_images([image], [f"f{i}.png"]),
            robot_type=kind,
            identity="a",
            headings=HeadingPlan(heading_deg=specs[0].heading_deg),
        )
        assert sorted(r.status for r in run.results) == ["at_border", "ok"]
        assert run.summary()["crops"] == 1
    two = place(rng, ["small", "medium"], distractor)
    frame = scene.render(two, rng)
    image = frame.image.copy()
    image[y : y + h, x : x + w] = (60, 62, 64)
    seg = segment_robots(model, image)
    assert seg.status == "several_blobs", seg.message
    assert seg.message.startswith("3 blobs of robot size (")
    assert "1 cut by the edge" in seg.message


def test_one_median_background_measures_the_noise_on_the_frames(
    lab: tuple[Scene, BackgroundModel],
) -> None:
    dark = Scene(size=SIZE, seed=4, noise_sigma=1.2, shadow_factor=1.0)
    dark.floor = make_dark_floor(SIZE, np.random.default_rng(4))
    rng = np.random.default_rng(2)
    model = median_background(dark, rng)
    # The plate's own noise: the median of 15 frames has about 0.3 of a frame's noise.
    assert model.noise_sigma < 0.6
    specs = place(rng, ["led"] * 5)
    frame = dark.render(specs, rng, gain=0.85)
    honest = segment_robots(model, frame.image, AutoCropParams(robots=5, robot_size_px=25))
    assert honest.status == "ok", honest.message
    # The frame is measured noisier than the plate (1.2 DN against 0.4-0.5)...
    assert 2.0 < honest.noise_scale < 4.0
    # ...and with the plate's noise alone the threshold sits at ~2 DN: speckle, refused.
    naive = segment_robots(
        model, frame.image, AutoCropParams(robots=5, robot_size_px=25, frame_noise=False)
    )
    assert naive.status == "wrong_count"


def test_led_only_robots_on_a_near_black_floor(lab: tuple[Scene, BackgroundModel]) -> None:
    dark = Scene(size=SIZE, seed=4, noise_sigma=1.2, shadow_factor=1.0)
    dark.floor = make_dark_floor(SIZE, np.random.default_rng(4))
    rng = np.random.default_rng(3)
    model = median_background(dark, rng)
    params = AutoCropParams(robots=5, robot_size_px=SIZE_PX["led"])
    assert params.min_area() < 60  # three LEDs of ~75 px in all: the old 150 px refused them
    ious: list[float] = []
    for i in range(6):
        specs = place(rng, ["led"] * 5)
        frame = dark.render(specs, rng, gain=0.8 + 0.03 * i)
        seg = segment_robots(model, frame.image, params)
        assert seg.status == "ok", seg.message
        # Each robot is three separate LED blobs; grouped by the type's size, one crop each.
        found, false = match(specs, frame.silhouettes, [r.mask for r in seg.robots])
        assert false == 0
        assert len(found) == 5
        ious += [score for _, score in found.values()]
        if i == 0:  # without the size the LEDs are 15 blobs: reported, nothing cut
            alone = segment_robots(model, frame.image, AutoCropParams(robots=5))
            assert alone.status == "wrong_count"
            assert "expected 5" in alone.message
            assert "give --size PX" in alone.message
    assert np.median(ious) >= 0.97, ious


def test_gain_of_a_dark_frame_is_measured_not_zero() -> None:
    rng = np.random.default_rng(5)
    floor = make_dark_floor((200, 150), rng)
    for gain in (0.6, 0.85, 1.2):
        frame = np.clip(np.round(floor * gain + rng.normal(0, 1.0, floor.shape)), 0, 255)
        measured = robust_gain(frame.astype(np.float32), floor, None)
        assert measured == pytest.approx([gain] * 3, rel=0.05)


def test_labels_give_each_robot_its_identity_and_tracks_follow_them(
    lab: tuple[Scene, BackgroundModel],
) -> None:
    scene, model = lab
    rng = np.random.default_rng(6)
    start = place(rng, ["medium", "medium", "small"], size=(560, 400))
    names = ["A", "B", "C"]
    images, truth = [], []
    for t in range(4):  # each robot drives 6 px and turns 25 degrees per frame
        specs = [
            RobotSpec(
                s.kind,
                (s.heading_deg + 25.0 * t * (1 if k != 1 else -1)) % 360.0,
                (s.center_xy[0] + 6.0 * t, s.center_xy[1] - 3.0 * t),
            )
            for k, s in enumerate(start)
        ]
        images.append(scene.render(specs, rng).image)
        truth.append(specs)
    frames = frames_from_images(images)
    first = frames.names[0]
    # Only the first frame is labelled; a click near each robot is enough.
    labels = {
        first: [
            RobotLabel(s.center_xy[0] + 5, s.center_xy[1] - 4, None, names[k], s.heading_deg)
            for k, s in enumerate(start)
        ]
    }
    run = auto_crop(
        model,
        frames,
        robot_type="copter",
        identity="unknown",
        headings=HeadingPlan(track=True, from_labels=True),
        params=AutoCropParams(robots=3),
        labels=labels,
    )
    assert run.summary() == {"frames": 4, "crops": 12, "skipped": {}}, [
        (r.name, r.status, r.message) for r in run.skipped()
    ]
    for r in run.results:
        t = frames.names.index(r.name)
        assert r.crop is not None
        centre = r.segmentation.centre
        assert centre is not None
        k = int(
            np.argmin(
                [np.hypot(centre[0] - s.center_xy[0], centre[1] - s.center_xy[1]) for s in truth[t]]
            )
        )
        assert r.crop.identity == names[k]
        assert angle_error(r.crop.source_heading_deg, truth[t][k].heading_deg) < 2.0


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


@pytest.mark.skipif(
    not (REALDATA / "overhead-kilobots" / "utils_images_test.png").is_file(),
    reason="no ../shared/realdata",
)
def test_several_robots_on_a_real_overhead_floor() -> None:
    """A real overhead photo of a Kilobot arena (cables, paper, the Kilobots themselves) as
    the floor, one median plate as the background, three rendered robots per frame: each is
    its own crop, nothing else is."""
    photo = cv2.imread(str(REALDATA / "overhead-kilobots" / "utils_images_test.png"))
    floor = cv2.resize(photo, (960, 540), interpolation=cv2.INTER_AREA).astype(np.float32)
    scene = Scene(size=(960, 540), seed=0)
    scene.floor = floor
    rng = np.random.default_rng(1)
    model = median_background(scene, rng, n=9)
    # Spots on bare arena floor (a dark robot over a dark Kilobot is invisible to anyone).
    specs = [
        RobotSpec("large", 200.0, (560.0, 150.0)),
        RobotSpec("xframe", 20.0, (250.0, 330.0)),
        RobotSpec("small", 300.0, (300.0, 470.0)),
    ]
    frame = scene.render(specs, rng, gain=0.93)
    seg = segment_robots(model, frame.image, AutoCropParams(robots=3))
    assert seg.status == "ok", seg.message
    found, false = match(specs, frame.silhouettes, [r.mask for r in seg.robots])
    assert false == 0
    assert len(found) == 3
    assert min(score for _, score in found.values()) > 0.96, found
