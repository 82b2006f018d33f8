"""Scale figures of ``robcompose generate``, each measured in one run of this script:

1. Peak memory vs ``count``: peak RSS (max over the generating process and its workers) of
   1,000 vs 10,000 images of a small frame; flat means within 10 %.
2. Peak memory vs the number of background files: 10 vs 10,000 files in one source.
3. Parent memory and serial assembly with every export on (``--exports``: COCO, YOLO,
   YOLO OBB, TFRecord, stage 2): peak RSS of the parent, 1,000 vs 10,000 images, and the
   assembly's (one process) time per image.
4. Throughput: images per second of the local executor with 1 worker (and its images per
   CPU-second) and with ``--workers``, and of the Ray executor (when ray is importable)
   with ``--workers``, on the same recipe; wall time includes start-up (Ray's: seconds).

Every run is a fresh subprocess (``ru_maxrss`` of itself and its waited-for children), on
the built-in demo crops and code-generated backgrounds. Run:

    .venv/bin/python benchmarks/scale.py [--small 1000] [--large 10000] [--workers 2]
        [--only 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.demo import demo_root
from robcompose.images import write_image

CHILD = """
import json, os, resource, sys, threading, time
from robcompose.pipeline import generate
from robcompose.recipe import parse_recipe

# Peak RSS of the workers: forkserver / Ray workers are not children this process waits
# for, so poll VmHWM (the kernel's peak RSS) of every descendant until the end.
peaks = {}
done = threading.Event()

def descendants():
    parent_of = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent_of[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except OSError:
                pass
    me, out = os.getpid(), []
    for pid in parent_of:
        p = pid
        while p in parent_of and p != me and p > 1:
            p = parent_of[p]
        if p == me and pid != me:
            out.append(pid)
    return out

def poll():
    while not done.is_set():
        for pid in descendants():
            try:
                with open(f"/proc/{pid}/status") as f:
                    for line in f:
                        if line.startswith("VmHWM:"):
                            peaks[pid] = max(peaks.get(pid, 0), int(line.split()[1]))
            except OSError:
                pass
        done.wait(0.05)

threading.Thread(target=poll, daemon=True).start()
import robcompose.pipeline as pipeline
assembly = [0.0]
_assemble = pipeline._assemble

def timed_assemble(*args, **kwargs):
    t = time.perf_counter()
    try:
        return _assemble(*args, **kwargs)
    finally:
        assembly[0] = time.perf_counter() - t

pipeline._assemble = timed_assemble
recipe = parse_recipe(json.loads(sys.argv[1]))
t0 = time.perf_counter()
cpu0 = resource.getrusage(resource.RUSAGE_SELF)
generate(recipe, sys.argv[2], workers=int(sys.argv[3]), executor=sys.argv[4], progress=False)
wall = time.perf_counter() - t0
done.set()
me = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime - cpu0.ru_utime - cpu0.ru_stime + kids.ru_utime + kids.ru_stime
from pathlib import Path
size = sum(f.stat().st_size for f in Path(sys.argv[2]).rglob("*") if f.is_file())
print(json.dumps({"wall_s": wall, "cpu_s": cpu, "rss_parent_kb": me.ru_maxrss,
                  "rss_children_kb": max(peaks.values(), default=0), "assembly_s": assembly[0],
                  "bytes_per_image": size / recipe.count}))
"""


def backgrounds(folder: Path, n: int, size: tuple[int, int] = (80, 60)) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(i,)))
        image = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        write_image(folder / f"bg_{i:06d}.png", image)
    return folder


ALL_EXPORTS = ["coco", "yolo", "yolo_obb", "tfrecord", "stage2"]


def recipe(
    count: int,
    bg: Path,
    executor: str = "local",
    size: int = 64,
    exports: list[str] | None = None,
) -> dict[str, Any]:
    return {
        "seed": 3,
        "count": count,
        "image_size": [size, size * 3 // 4],
        "library": str(demo_root() / "crops"),
        "backgrounds": [{"name": "noise", "path": str(bg)}],
        "robots_per_image": [1, 2],
        "robot_types": {t: {"size_px": [12, 16]} for t in ("sphero", "copter", "youbot")},
        "image_format": "jpg",
        "executor": executor,
        "exports": exports or ["coco"],
        # Small stage-2 crops: the benchmark measures the pipeline, not PNG encoding.
        "export_options": {"stage2": {"size": 32}} if exports and "stage2" in exports else {},
    }


def run(data: dict[str, Any], out: Path, workers: int, executor: str) -> dict[str, float]:
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, json.dumps(data), str(out), str(workers), executor],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    result: dict[str, float] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def peak_mb(r: dict[str, float]) -> float:
    return max(r["rss_parent_kb"], r["rss_children_kb"]) / 1024


def memory_vs_count(args: argparse.Namespace, tmp: Path, few: Path) -> None:
    print(f"1. peak RSS vs count ({args.workers} workers, 64x48 JPEG frames)")
    rows = {}
    for n in (args.small, args.large):
        rows[n] = run(recipe(n, few), tmp / f"count_{n}", args.workers, "local")
        r = rows[n]
        print(
            f"   count {n:>7}: parent {r['rss_parent_kb'] / 1024:6.1f} MB, largest worker "
            f"{r['rss_children_kb'] / 1024:6.1f} MB, {n / r['wall_s']:7.1f} images/s"
        )
    ratio = peak_mb(rows[args.large]) / peak_mb(rows[args.small])
    print(f"   peak ratio {args.large} / {args.small} images: {ratio:.3f}")


def memory_vs_backgrounds(args: argparse.Namespace, tmp: Path, few: Path, many: Path) -> None:
    print(f"2. peak RSS vs background files ({args.small} images)")
    rows_bg = {}
    for name, folder, k in (("few", few, 10), ("many", many, args.many_backgrounds)):
        rows_bg[name] = run(
            recipe(args.small, folder), tmp / f"ds_bg_{name}", args.workers, "local"
        )
        r = rows_bg[name]
        print(
            f"   {k:>7} files: parent {r['rss_parent_kb'] / 1024:6.1f} MB, largest worker "
            f"{r['rss_children_kb'] / 1024:6.1f} MB"
        )
    ratio = peak_mb(rows_bg["many"]) / peak_mb(rows_bg["few"])
    print(f"   peak ratio {args.many_backgrounds} / 10 files: {ratio:.3f}")


def assembly(args: argparse.Namespace, tmp: Path, few: Path) -> None:
    print(f"3. every export ({', '.join(ALL_EXPORTS)}), {args.workers} workers, 64x48 JPEG frames")
    rows = {}
    for n in (args.small, args.large):
        rows[n] = run(recipe(n, few, exports=ALL_EXPORTS), tmp / f"all_{n}", args.workers, "local")
        r = rows[n]
        print(
            f"   count {n:>7}: parent {r['rss_parent_kb'] / 1024:6.1f} MB, largest worker "
            f"{r['rss_children_kb'] / 1024:6.1f} MB, assembly {r['assembly_s']:6.2f} s = "
            f"{1000 * r['assembly_s'] / n:.3f} ms per image, {n / r['wall_s']:6.1f} images/s"
        )
    ratio = rows[args.large]["rss_parent_kb"] / rows[args.small]["rss_parent_kb"]
    print(f"   parent peak ratio {args.large} / {args.small} images: {ratio:.3f}")


def throughput(args: argparse.Namespace, tmp: Path, few: Path) -> None:
    w = args.speed_size
    print(f"4. throughput, {args.speed_count} images {w}x{w * 3 // 4} JPEG, {args.workers} workers")
    executors = ["local"]
    try:
        import ray  # noqa: F401

        executors.append("ray")
    except ImportError:
        print("   (ray not installed: pip install 'robcompose[ray]')")
    speed = {}
    for ex, workers in [("local", 1)] + [(ex, args.workers) for ex in executors]:
        data = recipe(args.speed_count, few, ex, size=w)
        r = run(data, tmp / f"speed_{ex}_{workers}", workers, ex)
        speed[ex, workers] = args.speed_count / r["wall_s"]
        line = f"   {ex:>5}, {workers} worker(s): {speed[ex, workers]:6.1f} images/s"
        if workers == 1:  # in-process: the CPU time is all this process's
            line += f" ({args.speed_count / r['cpu_s']:.1f} images per CPU-second)"
        print(
            line + f", {r['wall_s']:.1f} s wall incl. start-up, "
            f"{r['bytes_per_image'] / 1024:.0f} KiB per image on disk"
        )
    local = speed["local", args.workers]
    print(f"   local {args.workers} / 1 worker(s): {local / speed['local', 1]:.2f}")
    if ("ray", args.workers) in speed:
        ratio = speed["ray", args.workers] / local
        print(f"   ray / local at {args.workers} workers: {ratio:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=1000)
    parser.add_argument("--large", type=int, default=10000)
    parser.add_argument("--many-backgrounds", type=int, default=10000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--speed-count", type=int, default=600)
    parser.add_argument("--speed-size", type=int, default=320, help="frame width, pixels")
    parser.add_argument(
        "--only", type=int, action="append", choices=[1, 2, 3, 4], help="sections to run"
    )
    args = parser.parse_args()
    only = set(args.only or [1, 2, 3, 4])
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        few = backgrounds(tmp / "bg_few", 10)
        many = backgrounds(tmp / "bg_many", args.many_backgrounds if 2 in only else 1)

        if 1 in only:
            memory_vs_count(args, tmp, few)
        if 2 in only:
            memory_vs_backgrounds(args, tmp, few, many)
        if 3 in only:
            assembly(args, tmp, few)
        if 4 in only:
            throughput(args, tmp, few)


if __name__ == "__main__":
    main()
