"""Auto-crop speed and quality at 1600x1200 on one core, measured in one run.

Prints frames per second of the whole auto crop of one frame (segmentation with ROI,
matting, crop, alignment) next to the floor of decoding the same frames from PNG, as a ratio,
and the same without the ROI pass; then the mask IoU against the rendered silhouettes, the
heading error of the aligned crops (measured from each robot's marker pixels) and of heading
tracking, per kind.

    .venv/bin/python benchmarks/crop_auto.py [--frames 30]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from scenes import KINDS, RobotSpec, Scene, marker_heading

from robcompose.crops import (
    AutoCropParams,
    BackgroundModel,
    align_crop,
    segment_frame,
    track_headings,
)


def auto_crop_one(
    model: BackgroundModel, image: np.ndarray, heading: float, params: AutoCropParams
) -> tuple[np.ndarray, np.ndarray | None]:
    seg = segment_frame(model, image, params)
    crop = seg.crop_bgra()
    return seg.mask, None if crop is None else align_crop(crop, heading)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=30)
    args = parser.parse_args()
    cv2.setNumThreads(1)

    scene = Scene(size=(1600, 1200), seed=1)
    rng = np.random.default_rng(2)
    model = BackgroundModel.fit(scene.empty(5, rng))
    frames, truth = [], []
    for i in range(args.frames):
        kind = KINDS[i % 3]
        heading = float(rng.uniform(0, 360))
        centre = (float(rng.uniform(300, 1300)), float(rng.uniform(300, 900)))
        frames.append(scene.render([RobotSpec(kind, heading, centre)], rng))
        truth.append((kind, heading))
    encoded = [cv2.imencode(".png", f.image)[1] for f in frames]

    def timed(fn) -> float:  # type: ignore[no-untyped-def]
        start = time.perf_counter()
        for i in range(len(frames)):
            fn(i)
        return len(frames) / (time.perf_counter() - start)

    # --min-area 150: robots of 3x3 coarse pixels or more, whose coarse mask is opened; the
    # default (20 px, LED-sized robots) keeps every changed coarse pixel.
    roi = AutoCropParams(min_area_px=150)
    full = AutoCropParams(min_area_px=150, use_roi=False)
    default = AutoCropParams()
    decode_fps = timed(lambda i: cv2.imdecode(encoded[i], cv2.IMREAD_COLOR))
    roi_fps = timed(lambda i: auto_crop_one(model, frames[i].image, truth[i][1], roi))
    full_fps = timed(lambda i: auto_crop_one(model, frames[i].image, truth[i][1], full))
    default_fps = timed(lambda i: auto_crop_one(model, frames[i].image, truth[i][1], default))

    print(f"1600x1200, {len(frames)} frames, 1 OpenCV thread, noise {model.noise_sigma:.2f} DN")
    print(f"  PNG decode (floor)      {decode_fps:7.1f} frames/s")
    for label, fps in (
        ("auto crop, ROI pass  ", roi_fps),
        ("auto crop, full frame", full_fps),
        ("auto crop, defaults  ", default_fps),
    ):
        print(f"  {label}   {fps:7.1f} frames/s   ratio to decode {fps / decode_fps:.2f}")
    print(f"  ROI speed-up            {roi_fps / full_fps:7.2f}x")

    ious: dict[str, list[float]] = {k: [] for k in KINDS}
    errors: dict[str, list[float]] = {k: [] for k in KINDS}
    unaligned: dict[str, list[np.ndarray]] = {k: [] for k in KINDS}
    headings: dict[str, list[float]] = {k: [] for k in KINDS}
    for frame, (kind, heading) in zip(frames, truth, strict=True):
        mask, aligned = auto_crop_one(model, frame.image, heading, roi)
        sil = frame.silhouette
        ious[kind].append(float((mask & sil).sum() / (mask | sil).sum()))
        if aligned is not None:
            d = marker_heading(aligned, kind)
            errors[kind].append(min(d, 360.0 - d))
        unaligned[kind].append(segment_frame(model, frame.image, roi).crop_bgra())
        headings[kind].append(heading)
    every = [v for vs in ious.values() for v in vs]
    print(f"mask IoU vs rendered silhouette: median {np.median(every):.4f}, min {min(every):.4f}")
    for kind in KINDS:
        print(
            f"  {kind:<7} IoU median {np.median(ious[kind]):.4f} min {min(ious[kind]):.4f}   "
            f"aligned heading error (marker) mean {np.mean(errors[kind]):.2f} "
            f"max {max(errors[kind]):.2f} deg"
        )
    print("tracking (each kind's frames as one moving robot, first heading given):")
    for kind in KINDS:
        tracked = track_headings(unaligned[kind], headings[kind][0])
        err = [min(abs(a - b) % 360, 360 - abs(a - b) % 360)
               for a, b in zip(tracked[1:], headings[kind][1:], strict=True)]  # fmt: skip
        print(f"  {kind:<7} heading error mean {np.mean(err):.2f} max {max(err):.2f} deg")


if __name__ == "__main__":
    main()
