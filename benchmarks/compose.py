"""Compositor throughput in images per CPU-second at 1600x1200 JPEG, next to its floor.

Floor (measured in the same run): decode one 1600x1200 JPEG background + encode one
1600x1200 JPEG frame, i.e. the least any compositor reading and writing such images must do.
Compositor: plan + render (1-4 robots of 100-200 px, premultiplied ROI warps, visible
masks, RLE labels) + JPEG encode, in one process, OpenCV single-threaded, with

- ``cached``: backgrounds decoded once at output size and reused (the default LRU), and
- ``uncached``: a zero-byte background budget, so every image decodes its background.

Prints images per CPU-second for each and the ratios to the floor. Run:

    .venv/bin/python benchmarks/compose.py [--images 60]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from robcompose.compose.assets import Assets
from robcompose.compose.plan import Planner
from robcompose.compose.render import render
from robcompose.demo import demo_root
from robcompose.images import encode_image, read_image, write_image
from robcompose.recipe import parse_recipe

W, H = 1600, 1200
QUALITY = 90


def _backgrounds(folder: Path, n: int) -> list[Path]:
    """``n`` 1600x1200 JPEG backgrounds: demo photos scaled up plus seeded texture, so they
    compress like camera frames (not flat colour)."""
    folder.mkdir(parents=True, exist_ok=True)
    photos = sorted((demo_root() / "photos").glob("*.jpg"))
    out = []
    for i in range(n):
        base = cv2.resize(
            read_image(photos[i % len(photos)]), (W, H), interpolation=cv2.INTER_CUBIC
        )
        rng = np.random.default_rng(np.random.SeedSequence(42, spawn_key=(i,)))
        noise = rng.normal(0.0, 6.0, base.shape)
        image = np.clip(base.astype(np.float64) + noise, 0, 255).astype(np.uint8)
        path = folder / f"bg_{i:02d}.jpg"
        write_image(path, image, jpeg_quality=QUALITY)
        out.append(path)
    return out


def _floor(paths: list[Path], n: int) -> float:
    frame = read_image(paths[0])
    t0 = time.process_time()
    for i in range(n):
        frame = read_image(paths[i % len(paths)])
        encode_image(frame, ".jpg", jpeg_quality=QUALITY)
    return n / (time.process_time() - t0)


def _compose(folder: Path, n: int, budget: int) -> tuple[float, float]:
    recipe = parse_recipe(
        {
            "seed": 1,
            "count": n,
            "image_size": [W, H],
            "library": str(demo_root() / "crops"),
            "backgrounds": [{"name": "bench", "path": str(folder)}],
            "robots_per_image": [1, 4],
            "robot_types": {t: {"size_px": [100, 200]} for t in ("sphero", "copter", "youbot")},
            "jpeg_quality": QUALITY,
        }
    )
    assets = Assets(recipe, background_budget=budget)
    planner = Planner(assets)
    robots = 0
    t0 = time.process_time()
    for i in range(n):
        frame, sample = render(planner.plan(i), assets)
        encode_image(frame, ".jpg", jpeg_quality=QUALITY)
        robots += len(sample.instances)
    return n / (time.process_time() - t0), robots / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=60)
    parser.add_argument("--backgrounds", type=int, default=8)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "bg"
        paths = _backgrounds(folder, args.backgrounds)
        _compose(folder, 4, 1 << 30)  # warm-up: imports, crop decoding
        floor = _floor(paths, args.images)
        cached, per_image = _compose(folder, args.images, 1 << 30)
        uncached, _ = _compose(folder, args.images, 0)
    print(f"images: {args.images} at {W}x{H} JPEG q{QUALITY}, {per_image:.2f} robots/image")
    print(f"floor (decode 1 background + encode 1 frame): {floor:7.2f} images/CPU-s")
    print(f"compose, backgrounds cached at output size:   {cached:7.2f} images/CPU-s")
    print(f"compose, background decoded every image:      {uncached:7.2f} images/CPU-s")
    print(f"ratio cached / floor:   {cached / floor:.2f}  (target > 1)")
    print(f"ratio uncached / floor: {uncached / floor:.2f}  (target >= 0.8)")


if __name__ == "__main__":
    main()
