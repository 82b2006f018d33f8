"""Compositor throughput in images per CPU-second at 1600x1200 JPEG, next to its floor.

Floor (measured in the same run): decode one 1600x1200 JPEG background + encode one
1600x1200 JPEG frame, i.e. the least any compositor reading and writing such images must do.
Compositor: plan + render (1-4 robots of 100-200 px, premultiplied ROI warps, visible
masks, RLE labels) + JPEG encode, in one process, OpenCV single-threaded, with

- ``cached``: backgrounds decoded once at output size and reused (the default LRU), and
- ``uncached``: a zero-byte background budget, so every image decodes its background.

Prints images per CPU-second for each and the ratios to the floor. Run:

    .venv/bin/python benchmarks/compose.py [--images 40] [--rounds 3]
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
    t0 = time.process_time()
    for i in range(n):
        frame = read_image(paths[i % len(paths)])
        encode_image(frame, ".jpg", jpeg_quality=QUALITY)
    return n / (time.process_time() - t0)


class _Compositor:
    """Plan + render + encode, with assets opened and crops decoded before timing."""

    def __init__(self, folder: Path, budget: int) -> None:
        recipe = parse_recipe(
            {
                "seed": 1,
                "image_size": [W, H],
                "library": str(demo_root() / "crops"),
                "backgrounds": [{"name": "bench", "path": str(folder)}],
                "robots_per_image": [1, 4],
                "robot_types": {t: {"size_px": [100, 200]} for t in ("sphero", "copter", "youbot")},
                "jpeg_quality": QUALITY,
            }
        )
        self.assets = Assets(recipe, background_budget=budget)
        self.planner = Planner(self.assets)
        for record in self.assets.library.records:
            self.assets.crop(record.id)
        self.next = 0
        self.robots = 0
        self.images = 0

    def run(self, n: int) -> float:
        t0 = time.process_time()
        for i in range(self.next, self.next + n):
            frame, sample = render(self.planner.plan(i), self.assets)
            encode_image(frame, ".jpg", jpeg_quality=QUALITY)
            self.robots += len(sample.instances)
        rate = n / (time.process_time() - t0)
        self.next += n
        self.images += n
        return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=40, help="images per round and mode")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--backgrounds", type=int, default=8)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    floors, cached, uncached = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "bg"
        paths = _backgrounds(folder, args.backgrounds)
        with_cache = _Compositor(folder, 1 << 30)
        without = _Compositor(folder, 0)
        with_cache.run(args.backgrounds)  # warm-up: fills the cache once
        without.run(2)
        # Rounds interleave the three measurements so load changes hit all of them alike.
        for _ in range(args.rounds):
            floors.append(_floor(paths, args.images))
            cached.append(with_cache.run(args.images))
            uncached.append(without.run(args.images))
    f, c, u = (float(np.median(v)) for v in (floors, cached, uncached))
    robots = with_cache.robots / with_cache.images
    print(
        f"{args.rounds} rounds x {args.images} images at {W}x{H} JPEG q{QUALITY}, "
        f"{robots:.2f} robots/image of 100-200 px; medians, images per CPU-second:"
    )
    print(f"floor (decode 1 background + encode 1 frame): {f:7.2f}")
    print(f"compose, backgrounds cached at output size:   {c:7.2f}")
    print(f"compose, background decoded every image:      {u:7.2f}")
    print(f"ratio cached / floor:   {c / f:.2f}  (target > 1)")
    print(f"ratio uncached / floor: {u / f:.2f}  (target >= 0.8)")
    ratios = ", ".join(
        f"{cu / fl:.2f}/{uu / fl:.2f}" for fl, cu, uu in zip(floors, cached, uncached, strict=True)
    )
    print(f"per round (cached/uncached vs floor): {ratios}")


if __name__ == "__main__":
    main()
