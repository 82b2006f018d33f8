"""Several robots per frame, defaults on real-video-like input, and headings by registration,
measured on rendered scenes in one run (the figures of docs/crops.md).

Scenes: one median plate as the background (its noise ~1/3 of a live frame's), exposure drift
(frames 0.86-1.0 of the plate), a static box at the left edge that the plate lacks:
(0) one robot per frame, every option at its default (frames cut out of N);
(a) five robots of four kinds per frame on a textured floor (640x480), ``--robots auto``;
(b) on a near-black floor: one small robot per frame at the defaults, then five LED-only
robots (three LED blobs each, the back one saturated blue); (d) three robots per frame on a
REAL overhead photo of a Kilobot arena used as the floor (../shared/realdata, skipped when
absent); (e) one robot per frame with three bright specks of about 50 px (dust, glints), at
a fixed smallest robot of 20 px and at the defaults, which set it from the frames as
``crop auto`` does. Prints recall, crops without a robot and mask IoU
per kind, with the frame-measured noise on and off; then (c) the heading error of registration
against two aligned crops per kind next to the principal-axis guess it replaces.

    .venv/bin/python benchmarks/crop_multi.py [--frames 10]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenes import SIZE_PX, RobotSpec, Scene, make_dark_floor
from test_crops_multi import match, median_background, place

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    adapt_min_area,
    align_crop,
    frames_from_images,
    heading_by_registration,
    segment_frame,
    segment_robots,
    suggest_heading,
)

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def run_scene(
    scene: Scene,
    model: BackgroundModel,
    kinds: list[str],
    params: AutoCropParams,
    frames: int,
    seed: int,
    distractor: tuple[int, int, int, int] | None,
    size: tuple[int, int] = (640, 480),
    *,
    adapt: bool = False,
    speckle: int = 0,
) -> tuple[int, int, int, dict[str, list[float]], int, str]:
    """(robots, found, crops without a robot, IoU per kind, frames refused, the first
    refused frame's message). ``adapt``: the smallest robot set from the frames as
    ``crop auto`` sets it (``adapt_min_area``); ``speckle``: that many bright specks of
    about 50 px (dust, glints) painted per frame away from the robots."""
    rng = np.random.default_rng(seed)
    robots = found = false = refused = 0
    why = ""
    ious: dict[str, list[float]] = {}
    rendered = []
    for i in range(frames):
        specs = place(rng, kinds, distractor, size)
        frame = scene.render(specs, rng, gain=0.86 + 0.14 * i / max(frames - 1, 1))
        image = frame.image.copy()
        if distractor is not None:
            x, y, w, h = distractor
            image[y : y + h, x : x + w] = (60, 62, 64)
        for _ in range(speckle):
            free = ~cv2.dilate(frame.silhouette.astype(np.uint8), np.ones((15, 15))).astype(bool)
            ys, xs = np.nonzero(free[10:-10, 10:-10])
            k = int(rng.integers(len(xs)))
            cv2.circle(image, (int(xs[k]) + 10, int(ys[k]) + 10), 4, (235, 235, 235), -1)
        rendered.append((specs, frame, image))
    if adapt:
        sequence = frames_from_images([image for _, _, image in rendered])
        params, notes = adapt_min_area(model, sequence, params)
        why = notes[0] if notes else "(not adapted)"
        print(f"    {why}")
        why = ""
    for specs, frame, image in rendered:
        seg = segment_robots(model, image, params)
        robots += len(specs)
        if seg.status != "ok":
            refused += 1
            why = why or f"{seg.status}: {seg.message}"
            continue
        hits, extra = match(
            specs, frame.silhouettes, [r.mask for r in seg.robots if r.status == "ok"]
        )
        found += len(hits)
        false += extra
        for k, (_, score) in hits.items():
            ious.setdefault(specs[k].kind, []).append(score)
    return robots, found, false, ious, refused, why


def report(title: str, result: tuple[int, int, int, dict[str, list[float]], int, str]) -> None:
    robots, found, false, ious, refused, why = result
    print(
        f"  {title}: recall {found}/{robots} = {found / robots:.3f}, crops without a robot "
        f"{false}, frames refused {refused}"
    )
    if why:
        print(f"    first refusal: {why}")
    for kind, values in sorted(ious.items()):
        print(
            f"    {kind:<7} mask IoU median {np.median(values):.4f}  min {min(values):.4f}"
            f"  ({len(values)} robots)"
        )


def headings(kind: str, scene: Scene, model: BackgroundModel, frames: int) -> None:
    """Heading error (deg) of registration against two aligned crops (headings 20 and 200)
    and of the principal-axis guess, on ``frames`` crops at random headings."""
    params = AutoCropParams(robot_size_px=25) if kind == "led" else AutoCropParams()
    rng = np.random.default_rng(5)
    w, h = scene.size

    def crop(heading: float) -> np.ndarray:
        c = (w / 2 + rng.uniform(-15, 15), h / 2 + rng.uniform(-10, 10))
        out = segment_frame(model, scene.render([RobotSpec(kind, heading, c)], rng).image, params)
        bgra = out.crop_bgra()
        assert bgra is not None, out.message
        return bgra

    refs = [align_crop(crop(h), h) for h in (20.0, 200.0)]
    errors, axis, refused = [], [], 0
    for _ in range(frames):
        truth = float(rng.uniform(0, 360))
        unaligned = crop(truth)
        axis.append(angle_error(suggest_heading(unaligned), truth))
        s = heading_by_registration(unaligned, refs)
        if s.heading_deg is None:
            refused += 1
            continue
        errors.append(angle_error(s.heading_deg, truth))
    reg = f"median {np.median(errors):5.2f} max {max(errors):5.2f}" if errors else "-"
    print(
        f"  {kind:<7} ({SIZE_PX[kind]:>3} px) registration {reg} refused {refused}/{frames}"
        f" | principal axis median {np.median(axis):6.1f} max {max(axis):6.1f}, "
        f"{sum(a > 90 for a in axis)}/{frames} > 90"
    )


def angle_error(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=10)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    lab = Scene(size=(640, 480), seed=3, noise_sigma=2.0)
    lab_model = median_background(lab, np.random.default_rng(0))
    box = (0, 180, 26, 50)
    print(
        f"(0) one robot per frame, median plate (noise {lab_model.noise_sigma:.2f} DN as "
        "measured on the plate, 2.0 in the frames), drift, a box at the edge; defaults"
    )
    for kind in ("small", "medium", "large", "xframe"):
        report(
            f"{kind:<7} defaults",
            run_scene(lab, lab_model, [kind], AutoCropParams(), args.frames, 11, box, adapt=True),
        )
        report(
            f"{kind:<7} plate noise only",
            run_scene(
                lab, lab_model, [kind], AutoCropParams(frame_noise=False), args.frames, 11, box
            ),
        )

    print(
        f"(a) 5 robots of 4 kinds per frame, median plate (noise {lab_model.noise_sigma:.2f} DN "
        "as measured on the plate), drift, a box at the edge"
    )
    kinds = ["large", "medium", "xframe", "small", "small"]
    report(
        "--robots auto",
        run_scene(lab, lab_model, kinds, AutoCropParams(robots=None), args.frames, 1, box),
    )
    report(
        "--robots 5",
        run_scene(lab, lab_model, kinds, AutoCropParams(robots=5), args.frames, 1, box, adapt=True),
    )

    dark = Scene(size=(640, 480), seed=4, noise_sigma=1.2, shadow_factor=1.0)
    dark.floor = make_dark_floor(dark.size, np.random.default_rng(4))
    dark_model = median_background(dark, np.random.default_rng(2))
    print(
        f"(b) 5 LED-only robots per frame, near-black floor, median plate (noise "
        f"{dark_model.noise_sigma:.2f} DN on the plate; the frames have 1.2)"
    )
    for title, params in (
        ("1 small robot per frame, defaults", AutoCropParams()),
        ("1 small robot per frame, plate noise only", AutoCropParams(frame_noise=False)),
    ):
        report(
            title,
            run_scene(dark, dark_model, ["small"], params, args.frames, 13, None, adapt=True),
        )
    led = ["led"] * 5
    for title, params in (
        ("--robots 5 --size 25", AutoCropParams(robots=5, robot_size_px=25)),
        ("--robots auto --size 25", AutoCropParams(robots=None, robot_size_px=25)),
        ("--robots 5 (no size)", AutoCropParams(robots=5)),
        (
            "--robots 5 --size 25, plate noise only",
            AutoCropParams(robots=5, robot_size_px=25, frame_noise=False),
        ),
    ):
        report(title, run_scene(dark, dark_model, led, params, args.frames, 3, None, adapt=True))

    photo_path = REALDATA / "overhead-kilobots" / "utils_images_test.png"
    if photo_path.is_file():
        photo = cv2.imread(str(photo_path))
        assert photo is not None
        real = Scene(size=(960, 540), seed=0)
        real.floor = cv2.resize(photo, real.size, interpolation=cv2.INTER_AREA).astype(np.float32)
        real_model = median_background(real, np.random.default_rng(1), n=9)
        print(
            f"(d) 3 robots per frame on a real Kilobot-arena photo (960x540: cables, paper, "
            f"Kilobots), median plate (noise {real_model.noise_sigma:.2f} DN on the plate)"
        )
        for title, adapt in (("--robots 3, min area 20", False), ("--robots 3", True)):
            report(
                title,
                run_scene(
                    real,
                    real_model,
                    ["large", "xframe", "small"],
                    AutoCropParams(robots=3),
                    args.frames,
                    7,
                    None,
                    real.size,
                    adapt=adapt,
                ),
            )
    else:
        print(f"(d) skipped: no {photo_path}")

    print(
        "(e) one robot per frame and 3 bright specks of about 50 px (dust, glints), median "
        "plate, drift, a box at the edge"
    )
    for kind in ("small", "medium", "large", "xframe"):
        for title, adapt in (("min area 20", False), ("defaults", True)):
            report(
                f"{kind:<7} {title}",
                run_scene(
                    lab,
                    lab_model,
                    [kind],
                    AutoCropParams(),
                    args.frames,
                    17,
                    box,
                    adapt=adapt,
                    speckle=3,
                ),
            )

    print(
        "(c) heading error (deg): registration against 2 aligned crops (headings 20, 200) "
        "vs the principal-axis guess"
    )
    for kind in ("small", "medium", "large", "xframe", "led"):
        scene = dark if kind == "led" else Scene(size=(400, 300), seed=9)
        model = BackgroundModel.fit(scene.empty(4, np.random.default_rng(90)))
        headings(kind, scene, model, args.frames)


if __name__ == "__main__":
    main()
