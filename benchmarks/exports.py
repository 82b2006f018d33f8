"""Export throughput in images per CPU-second on 1600x1200 JPEG frames, next to a floor.

A dataset is generated once from the demo recipe at 1600x1200 (1-4 robots per image). Then,
in one process, each writer runs alone over every sample (read back through the COCO
reader, as ``robcompose export`` does) into a fresh folder:

- floor: decode every frame once (``read_image``), the least a writer that looks at the
  pixels must do; TFRecord and YOLO never decode, so they may beat it;
- ``tfrecord`` (read bytes, SHA-256, Example, framing), ``stage2`` (decode, 1 crop per
  instance, PNG encode), ``yolo`` (hard links + label text), ``yolo_obb`` (RLE decode per
  instance + oriented rectangle), ``coco``.

Prints images per CPU-second and each writer's ratio to the floor. Run:

    .venv/bin/python benchmarks/exports.py [--images 40]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from robcompose.dataset import image_path
from robcompose.export import EXPORTERS
from robcompose.export.coco import iter_samples, read_dataset
from robcompose.images import read_image
from robcompose.pipeline import generate
from robcompose.recipe import load_recipe

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--images", type=int, default=40)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        recipe = load_recipe(ROOT / "recipes" / "demo.yaml")
        recipe = recipe.model_copy(
            update={"image_size": (1600, 1200), "count": args.images, "exports": ["coco"]}
        )
        dataset = Path(tmp) / "ds"
        generate(recipe, dataset, workers=1, progress=False)
        info, _ = read_dataset(dataset)
        samples = list(iter_samples(dataset))
        n = len(samples)
        instances = sum(len(s.instances) for s in samples)

        t0 = time.process_time()
        for sample in samples:
            read_image(image_path(dataset, sample.split, sample.file_name))
        floor = n / (time.process_time() - t0)
        print(f"{n} images, {instances} instances, 1600x1200 JPEG")
        print(f"floor (decode each frame): {floor:8.1f} images/CPU-s")

        for name, cls in EXPORTERS.items():
            out = Path(tmp) / f"run-{name}"
            out.mkdir()
            (out / "images").symlink_to(dataset / "images")
            exporter = cls(out, info)
            t0 = time.process_time()
            with exporter:
                for sample in samples:
                    exporter.add(sample)
            rate = n / (time.process_time() - t0)
            print(f"{name:>9}: {rate:8.1f} images/CPU-s   ratio to floor {rate / floor:6.2f}")
            shutil.rmtree(out)


if __name__ == "__main__":
    main()
