"""Server time of one click in the workbench's Calibrate camera view, next to its floor.

Per click the view re-reads the background, shrinks it for the browser, draws the marks and
encodes the picture. Measured in one run, interleaved rounds:

- ``floor``: decoding the background alone (the least a click that redraws must do);
- ``view``: what the view does (``render``: PNG up to 640x480, else JPEG quality 92 by
  OpenCV, written into the project's cache);
- ``gradio png``: the same picture handed to ``gr.Image(format="png")`` as an array, i.e.
  gradio's own PNG encoding (what the view did first).

The background is the real 1920x1080 overhead photo of ../shared/realdata/overhead-kilobots
when present (sent at 1600x900), else a synthetic 1600x1200 noise texture. Run:

    .venv/bin/python benchmarks/calibrate_view.py [--rounds 5]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from robcompose.images import read_image
from robcompose.workbench.display import to_rgb
from robcompose.workbench.project import Project
from robcompose.workbench.views.calibrate import HEADERS, render, render_picture

REAL = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "realdata"
    / "overhead-kilobots"
    / "utils_images_test.png"
)


def _background(folder: Path) -> Path:
    folder.mkdir(parents=True)
    target = folder / "floor.png"
    if REAL.is_file():
        shutil.copyfile(REAL, target)
    else:
        rng = np.random.default_rng(np.random.SeedSequence(0))
        noise = rng.normal(128.0, 25.0, (1200, 1600, 3)).clip(0, 255).astype(np.uint8)
        cv2.imwrite(str(target), cv2.GaussianBlur(noise, (0, 0), 1.2))
    return target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    import gradio.processing_utils as gpu

    with tempfile.TemporaryDirectory() as tmp:
        project = Project.open(Path(tmp) / "project")
        path = _background(project.uploads / "bench")
        rows = [[k + 1, 100.0 + 150 * k, 80.0 + 90 * k, None, None] for k in range(6)]
        table = {"headers": HEADERS, "data": rows}
        cache = str(project.cache / "gradio")

        def gradio_png() -> None:
            picture = render_picture(project, "bench", path.name, table)
            assert picture is not None
            gpu.save_img_array_to_cache(to_rgb(picture), cache, format="png")

        cases: dict[str, Callable[[], object]] = {
            "floor": lambda: read_image(path),
            "view": lambda: render(project, "bench", path.name, table),
            "gradio png": gradio_png,
        }
        times: dict[str, list[float]] = {name: [] for name in cases}
        for _ in range(args.rounds):
            for name, fn in cases.items():
                start = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - start)
        image = read_image(path)
        print(f"background {image.shape[1]}x{image.shape[0]} ({path.name}), {args.rounds} rounds")
        best = {name: min(t) for name, t in times.items()}
        for name, t in best.items():
            print(f"{name:>11}: {1000 * t:7.1f} ms per click   {t / best['floor']:5.1f} x floor")
        print(f"gradio png / view: {best['gradio png'] / best['view']:.1f}")


if __name__ == "__main__":
    main()
