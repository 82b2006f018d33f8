"""Scale figures of ``robcompose generate``, each measured in one run of this script:

1. Peak memory vs ``count``: peak RSS (max over the generating process and its workers) of
   1,000 vs 10,000 images of a small frame; flat means within 10 %.
2. Peak memory vs the number of background files: 10 vs 10,000 files in one source.
3. Parent memory and serial assembly with every export on (``--exports``: COCO, YOLO,
   YOLO OBB, TFRecord, stage 2): peak RSS of the parent, 1,000 vs 10,000 images, and the
   assembly's (one process) time per image.
4. Throughput at the paper's frame size (1600 x 1200 JPEG q90, 200 images): 1 worker vs
   ``--workers`` forked workers vs the same spawned vs ``--workers`` independent one-worker
   runs of ``1/--workers`` of the images each, started together (no executor at all: what
   that many processes get from this machine, the bound for the workers), in interleaved
   rounds (medians), as images per second (wall, start-up included) and images per
   CPU-second of the whole process tree (``RUSAGE_SELF`` + ``RUSAGE_CHILDREN`` after every
   worker was waited for; Ray actors as they report), the start-up CPU and the load
   average; with ``--ray`` also the Ray executor on a local instance it starts, with
   ``--ray-address`` on a running cluster (``ray start --head``).

Every run is a fresh subprocess (``ru_maxrss`` of itself and its waited-for children), on
the built-in demo crops and code-generated backgrounds. Run:

    .venv/bin/python benchmarks/scale.py [--small 1000] [--large 10000] [--workers 2]
        [--only 3]
    .venv/bin/python benchmarks/scale.py --only 4 [--speed-count 200] [--rounds 3]
        [--ray] [--ray-address 127.0.0.1:6379]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.demo import demo_root
from robcompose.images import write_image

CHILD = """
import json, os, resource, sys, threading, time
from robcompose.pipeline import generate
from robcompose.recipe import parse_recipe

# Local workers are children this process waits for: their peak RSS is RUSAGE_CHILDREN's
# ru_maxrss. Ray actors are not: poll VmHWM (the kernel's peak RSS) of every descendant
# (a thread, so only for Ray: a running thread makes the local executor spawn, not fork).
peaks = {}
done = threading.Event()
executor, start = sys.argv[4], sys.argv[5]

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

if executor == "ray":
    threading.Thread(target=poll, daemon=True).start()
import robcompose.executors as executors
if start == "spawn":
    executors.fork_is_safe = lambda: False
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
address = sys.argv[6] if len(sys.argv) > 6 else None
start_at = float(os.environ.get("BENCH_START_AT", "0"))
while time.time() < start_at:  # runs started together begin generating together
    time.sleep(0.005)
t0 = time.perf_counter()
cpu0 = resource.getrusage(resource.RUSAGE_SELF)
result = generate(recipe, sys.argv[2], workers=int(sys.argv[3]), executor=executor,
                  ray_address=address, progress=False)
wall = time.perf_counter() - t0
done.set()
me = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime - cpu0.ru_utime - cpu0.ru_stime + kids.ru_utime + kids.ru_stime
stats = result.stats
from pathlib import Path
size = sum(f.stat().st_size for f in Path(sys.argv[2]).rglob("*") if f.is_file())
# Ray actors are not children: their CPU is what they report (in stats.cpu_s).
print(json.dumps({"wall_s": wall, "cpu_s": cpu if executor == "local" else stats.cpu_s,
                  "stats_cpu_s": stats.cpu_s, "startup_cpu_s": stats.startup_cpu_s,
                  "start_method": stats.start_method, "cache_hit_rate": stats.cache.hit_rate,
                  "cache_peak_mb": stats.cache.peak_bytes / 2**20,
                  "rss_parent_kb": me.ru_maxrss,
                  "rss_children_kb": max([*peaks.values(), kids.ru_maxrss]),
                  "assembly_s": assembly[0], "bytes_per_image": size / recipe.count,
                  "end": time.time()}))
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


def run(
    data: dict[str, Any],
    out: Path,
    workers: int,
    executor: str,
    start: str = "auto",
    address: str | None = None,
) -> dict[str, Any]:
    """One ``generate`` in a fresh interpreter; ``start``: ``auto`` (fork where safe) or
    ``spawn`` (forced); ``address``: a running Ray cluster."""
    argv = [sys.executable, "-c", CHILD, json.dumps(data), str(out), str(workers), executor]
    argv += [start] + ([address] if address else [])
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr)
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    shutil.rmtree(out, ignore_errors=True)
    return result


def run_pair(data: dict[str, Any], out: Path, k: int) -> dict[str, Any]:
    """``k`` independent one-worker ``generate`` runs of ``1/k`` of the images each, started
    together (each in its own interpreter, generating from the same instant): what ``k``
    processes on this machine get without any executor, the bound for ``k`` workers. CPU
    is the sum of all, wall from the common start to the last end."""
    half = {**data, "count": data["count"] // k}
    start_at = time.time() + 4.0  # both interpreters import and wait for this instant
    env = {**os.environ, "BENCH_START_AT": repr(start_at)}
    argv = [sys.executable, "-c", CHILD, json.dumps(half)]
    procs = [
        subprocess.Popen(
            [*argv, str(out / str(j)), "1", "local", "auto"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for j in range(k)
    ]
    rows = []
    for proc in procs:
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(stderr)
        rows.append(json.loads(stdout.strip().splitlines()[-1]))
    shutil.rmtree(out, ignore_errors=True)
    return {
        "wall_s": max(r["end"] for r in rows) - start_at,
        "cpu_s": sum(r["cpu_s"] for r in rows),
        "startup_cpu_s": sum(r["startup_cpu_s"] for r in rows),
        "start_method": f"{k} processes",
        "bytes_per_image": rows[0]["bytes_per_image"],
    }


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


def speed_recipe(count: int, bg: Path, executor: str) -> dict[str, Any]:
    """The issue's setting: 1600 x 1200 JPEG q90, 1-4 demo robots of 100-200 px."""
    return {
        "seed": 3,
        "count": count,
        "image_size": [1600, 1200],
        "library": str(demo_root() / "crops"),
        "backgrounds": [{"name": "photos", "path": str(bg)}],
        "robots_per_image": [1, 4],
        "robot_types": {t: {"size_px": [100, 200]} for t in ("sphero", "copter", "youbot")},
        "jpeg_quality": 90,
        "executor": executor,
    }


def throughput(args: argparse.Namespace, tmp: Path) -> None:
    """1 vs ``--workers`` workers (forked, and forced spawn), and Ray, interleaved rounds."""
    from compose import _backgrounds  # benchmarks/compose.py: camera-like 1600x1200 JPEGs

    bg = tmp / "bg_speed"
    _backgrounds(bg, 4)
    n, w = args.speed_count, args.workers
    configs: list[tuple[str, str, int, str, str | None]] = [
        ("local, 1 worker", "local", 1, "auto", None),
        (f"local, {w} forked", "local", w, "auto", None),
        (f"local, {w} spawned", "local", w, "spawn", None),
        (f"{w} independent 1-worker runs", "pair", w, "auto", None),
    ]
    if args.ray or args.ray_address:
        try:
            import ray  # noqa: F401
        except ImportError:
            print("   (ray not installed: pip install 'robcompose[ray]')")
        else:
            if args.ray:
                configs.append((f"ray local instance, {w}", "ray", w, "auto", None))
            if args.ray_address:
                configs.append(
                    (f"ray at {args.ray_address}, {w}", "ray", w, "auto", args.ray_address)
                )
    load0 = os.getloadavg()
    print(
        f"4. throughput, {n} images 1600x1200 JPEG q90, 1-4 robots of 100-200 px, 4 background"
        f" files; {args.rounds} interleaved rounds, medians; load average before"
        f" {load0[0]:.2f} / {load0[1]:.2f} (1 / 5 min) on {os.cpu_count()} CPUs"
    )
    rows: dict[str, list[dict[str, Any]]] = {name: [] for name, *_ in configs}
    for k in range(args.rounds):
        for name, ex, workers, start, address in configs:
            out = tmp / f"speed_{k}_{len(rows[name])}_{ex}_{workers}_{start}"
            if ex == "pair":
                rows[name].append(run_pair(speed_recipe(n, bg, "local"), out, workers))
            else:
                rows[name].append(run(speed_recipe(n, bg, ex), out, workers, ex, start, address))
    load1 = os.getloadavg()

    def med(name: str, f: Any) -> float:
        return float(np.median([f(r) for r in rows[name]]))

    for name, *_ in configs:
        r0 = rows[name][0]
        print(
            f"   {name:28s} {med(name, lambda r: n / r['wall_s']):6.1f} images/s,"
            f" {med(name, lambda r: n / r['cpu_s']):6.1f} images per CPU-s (process tree),"
            f" start-up {med(name, lambda r: r['startup_cpu_s']):5.2f} CPU-s"
            f" [{r0['start_method']}], {r0['bytes_per_image'] / 1024:.0f} KiB per image"
        )
    one = rows["local, 1 worker"]
    for name in (f"local, {w} forked", f"local, {w} spawned", f"{w} independent 1-worker runs"):
        eff = [o["cpu_s"] / r["cpu_s"] for o, r in zip(one, rows[name], strict=True)]
        wall = [o["wall_s"] / r["wall_s"] for o, r in zip(one, rows[name], strict=True)]
        print(
            f"   {name} / 1 worker: images per CPU-s {np.median(eff):.2f}"
            f" (rounds {', '.join(f'{e:.2f}' for e in eff)}; goal >= 0.9),"
            f" wall throughput {np.median(wall):.2f}x"
            f" (rounds {', '.join(f'{e:.2f}' for e in wall)}; goal >= 1.8 when idle)"
        )
    for name, ex, *_ in configs:
        if ex == "ray":
            ratio = med(name, lambda r: r["wall_s"])
            local = med(f"local, {w} forked", lambda r: r["wall_s"])
            print(f"   {name} / local forked, wall throughput: {local / ratio:.2f}")
    print(
        f"   load average after {load1[0]:.2f} / {load1[1]:.2f}: above 0 the wall ratios"
        " measure a shared machine, not the idle one the 1.8x goal is about"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", type=int, default=1000)
    parser.add_argument("--large", type=int, default=10000)
    parser.add_argument("--many-backgrounds", type=int, default=10000)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--speed-count", type=int, default=200, help="images per run (4.)")
    parser.add_argument("--rounds", type=int, default=3, help="interleaved rounds (4.)")
    parser.add_argument("--ray", action="store_true", help="4.: also Ray, a local instance per run")
    parser.add_argument("--ray-address", default=None, help="4.: also the Ray cluster there")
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
            throughput(args, tmp)


if __name__ == "__main__":
    main()
