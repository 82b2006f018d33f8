"""Inference time per frame of each stage on CPU at the paper's settings.

Stage 1: SSD + MobileNetV2 (alpha 1.0) on one 400x300 frame (the full-resolution frame's
resize included). Stage 2: MobileNetV2 (alpha 0.5) on the 128x128 crops of 10 robots
(cutting them from a 1600x1200 frame included), 360-bin heading decoding included.
Random weights: speed does not depend on them. The paper reports 76 ms for stage 1 on CPU
and 20 ms for both stages on a GPU.

    .venv/bin/python benchmarks/train_inference.py [--threads N] [--repeats N] [--device cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np
import torch

from robcompose.train.datasets import to_tensor
from robcompose.train.engine import detect, predict_stage2
from robcompose.train.localize import crop_window, square_crop
from robcompose.train.models import Stage1Config, Stage2Config, build_stage1, build_stage2

PAPER_STAGE1_CPU_MS = 76.0
PAPER_TOTAL_GPU_MS = 20.0


def _median_ms(fn: Callable[[], None], repeats: int, device: str) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        if device.startswith("cuda"):
            torch.cuda.synchronize()  # kernels run asynchronously; time their completion
        times.append(1000 * (time.perf_counter() - t))
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--robots", type=int, default=10)
    parser.add_argument("--device", default="cpu", help="cpu (default) or cuda")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    frame = np.random.default_rng(0).integers(0, 255, (1200, 1600, 3), dtype=np.uint8)
    cfg1 = Stage1Config(categories=("copter", "sphero", "youbot"), alpha=1.0)
    cfg2 = Stage2Config("sphero", tuple(f"id{i}" for i in range(4)), alpha=0.5)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        stage1 = build_stage1(cfg1).eval().to(args.device)
        stage2 = build_stage2(cfg2).eval().to(args.device)
    boxes = [(100.0 + 140 * i, 300.0 + 50 * (i % 3), 60.0, 45.0) for i in range(args.robots)]

    def run_stage1() -> None:
        small = np.asarray(cv2.resize(frame, cfg1.input_size, interpolation=cv2.INTER_AREA))
        sx, sy = cfg1.input_size[0] / 1600, cfg1.input_size[1] / 1200
        detect(stage1, cfg1, [to_tensor(small).to(args.device)], [(sx, sy)])

    def run_stage2() -> None:
        crops = [to_tensor(square_crop(frame, crop_window(b, 0.025), 128)) for b in boxes]
        predict_stage2(stage2, cfg2, torch.stack(crops).to(args.device))

    with torch.no_grad():
        for fn in (run_stage1, run_stage2):  # warm-up
            fn()
        ms1 = _median_ms(run_stage1, args.repeats, args.device)
        ms2 = _median_ms(run_stage2, args.repeats, args.device)
    print(f"{args.device}, {args.threads} CPU thread(s), median of {args.repeats} runs")
    print(
        f"stage 1  SSD-MobileNetV2 a=1.0 400x300:       {ms1:7.1f} ms/frame "
        f"({ms1 / PAPER_STAGE1_CPU_MS:.2f} x the paper's 76 ms CPU)"
    )
    print(
        f"stage 2  MobileNetV2 a=0.5 128x128, {args.robots} robots: {ms2:7.1f} ms/frame "
        f"({ms2 / args.robots:.1f} ms/robot)"
    )
    print(
        f"total                                        {ms1 + ms2:7.1f} ms/frame "
        f"({(ms1 + ms2) / PAPER_TOTAL_GPU_MS:.2f} x the paper's 20 ms for both stages on GPU)"
    )


if __name__ == "__main__":
    main()
