"""Peak memory of the dataset report's streaming scan, against loading the COCO file whole.

Writes synthetic robcompose datasets (manifest.json with one plan per image and
annotations/instances_<split>.json in the layout ``robcompose generate`` writes, 2.5 robots
per image with RLE strings of a realistic length; no image files) of 10,000 and 100,000
images, then runs in fresh processes, one at a time:

- ``import``: the imports alone (the floor every run pays),
- ``scan``: ``robcompose.report.dataset.scan_dataset`` (what ``robcompose report`` reads),
- ``json.load``: ``json.load`` of the training split's COCO file alone,

and prints each one's peak resident memory (VmHWM on Linux, else ru_maxrss) and time, and the
ratios measured in this run. Run with::

    nice -n 10 .venv/bin/python benchmarks/report_memory.py [--images 10000 100000]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TYPES = {"sphero": ["red", "green", "blue"], "copter": ["A", "B"], "youbot": ["K", "Y"]}


def write_dataset(root: Path, n: int, seed: int = 0) -> None:
    """A synthetic dataset of ``n`` images (train 90 %, val 10 %) in robcompose's layout."""
    rng = np.random.default_rng(seed)
    (root / "annotations").mkdir(parents=True)
    cats = list(TYPES)
    splits = ["train", "val"]
    files = {
        s: (root / "annotations" / f".{s}.ann", root / "annotations" / f".{s}.img") for s in splits
    }
    handles = {s: (a.open("w"), i.open("w")) for s, (a, i) in files.items()}
    first = {s: [True, True] for s in splits}
    ann_id = 1
    plans = (root / ".plans").open("w")
    for index in range(n):
        split = "train" if index % 10 else "val"
        k = int(rng.integers(1, 5))
        ann_f, img_f = handles[split]
        robots = []
        for _ in range(k):
            t = int(rng.integers(0, 3))
            ident = TYPES[cats[t]][int(rng.integers(0, len(TYPES[cats[t]])))]
            w, h = (float(v) for v in rng.integers(20, 120, size=2))
            x, y = float(rng.integers(0, 1500)), float(rng.integers(0, 1100))
            heading = float(rng.uniform(0, 360))
            counts = "".join(
                chr(48 + int(c)) for c in rng.integers(0, 60, size=int(rng.integers(80, 300)))
            )
            ann = {
                "amodal_bbox": [x, y, w, h],
                "area": int(w * h * 0.7),
                "attributes": {
                    "heading_deg": heading,
                    "identity": ident,
                    "visible_fraction": float(rng.uniform(0.6, 1.0)),
                },
                "bbox": [x, y, w, h],
                "category_id": t + 1,
                "crop_id": f"{cats[t]}_{ident}_00000",
                "id": ann_id,
                "image_id": index + 1,
                "iscrowd": 0,
                "segmentation": {"counts": counts, "size": [1200, 1600]},
            }
            ann_id += 1
            ann_f.write(("" if first[split][0] else ",\n") + json.dumps(ann, sort_keys=True))
            first[split][0] = False
            robots.append([f"{cats[t]}_{ident}_00000", cats[t], ident, 0.5, heading, x, y])
        image = {
            "background_file": f"bg_{index % 50:03d}.jpg",
            "background_source": "lab",
            "file_name": f"{index:06d}.jpg",
            "height": 1200,
            "id": index + 1,
            "width": 1600,
        }
        img_f.write(("" if first[split][1] else ",\n") + json.dumps(image, sort_keys=True))
        first[split][1] = False
        plan = {
            "background": ["lab", image["background_file"], 0.5, 0.5],
            "dropped": 0,
            "index": index,
            "robots": robots,
            "split": split,
        }
        plans.write(("" if index == 0 else ",\n") + json.dumps(plan, sort_keys=True))
    plans.close()
    categories = [{"id": i + 1, "name": c, "supercategory": "robot"} for i, c in enumerate(cats)]
    for s, (a, i) in handles.items():
        a.close()
        i.close()
        ann_part, img_part = files[s]
        # Streamed, so this parent stays small (its peak would not matter on Linux, where
        # the children read VmHWM, but it keeps the benchmark light).
        with (root / "annotations" / f"instances_{s}.json").open("w") as f:
            f.write('{"annotations": [\n')
            with ann_part.open() as part:
                shutil.copyfileobj(part, f)
            f.write('\n], "categories": ' + json.dumps(categories) + ', "images": [\n')
            with img_part.open() as part:
                shutil.copyfileobj(part, f)
            f.write('\n], "info": {}, "licenses": []}\n')
        ann_part.unlink()
        img_part.unlink()
    head = {
        "counts": {"images": n},
        "dataset_info": {
            "categories": cats,
            "identities": TYPES,
            "splits": splits,
            "image_width": 1600,
            "image_height": 1200,
            "seed": seed,
            "image_format": "jpg",
        },
        "format": "robcompose-dataset/1",
    }
    tail = {
        "recipe": {
            "seed": seed,
            "splits": {"train": 0.9, "val": 0.1},
            "robots_per_image": [1, 4],
            "robot_types": {c: {"weight": 1.0} for c in cats},
            "backgrounds": [{"name": "lab", "weight": 1.0}],
        },
        "robcompose_version": "bench",
        "seed": seed,
    }
    with (root / "manifest.json").open("w") as f:
        f.write(json.dumps(head, sort_keys=True)[:-1] + ', "plans": [\n')
        f.write((root / ".plans").read_text())
        f.write("\n], " + json.dumps(tail, sort_keys=True)[1:] + "\n")
    (root / ".plans").unlink()


CODE = {
    "import": "import robcompose.report.dataset",
    "scan": "import robcompose.report.dataset as d; d.scan_dataset(sys.argv[1])",
    "json.load": (
        "import json, robcompose.report.dataset;"
        " json.load(open(sys.argv[1] + '/annotations/instances_train.json'))"
    ),
}


def peak(what: str, root: Path) -> tuple[float, float]:
    """(peak RSS MiB, seconds) of ``CODE[what]`` in a fresh process."""
    # VmHWM (Linux): the peak of this process's own memory. ru_maxrss would do elsewhere,
    # but on Linux it keeps the high-water mark of the forking parent across exec.
    script = (
        "import resource, sys; sys.path.insert(0, sys.argv[2]); " + CODE[what] + "\ntry:\n"
        " kib = next(int(l.split()[1]) for l in open('/proc/self/status')"
        " if l.startswith('VmHWM:'))\n"
        "except OSError:\n"
        " kib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss\n"
        "print(kib)"
    )
    t0 = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-c", script, str(root), str(ROOT)],
        check=True,
        capture_output=True,
        text=True,
    )
    return int(out.stdout.split()[-1]) / 1024.0, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--images", type=int, nargs="+", default=[10_000, 100_000])
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for n in args.images:
            root = Path(tmp) / f"ds{n}"
            write_dataset(root, n)
            size = sum(p.stat().st_size for p in root.rglob("*.json")) / 2**20
            rows = {w: peak(w, root) for w in CODE}
            base = rows["import"][0]
            print(f"{n} images, {size:.0f} MiB of JSON (manifest + COCO):")
            for w, (mib, sec) in rows.items():
                print(
                    f"  {w:10s} peak RSS {mib:7.1f} MiB  "
                    f"({mib - base:6.1f} above imports)  {sec:5.1f} s"
                )
            scan, load = rows["scan"][0] - base, rows["json.load"][0] - base
            print(f"  scan / json.load (above imports): {scan / load:.3f}")


if __name__ == "__main__":
    main()
