"""Export parts built in the generate workers (``Exporter.shard_part``) give the same bytes as
the same exporters fed every sample in one process (``robcompose export`` on the finished
dataset), for COCO, YOLO, YOLO OBB and stage 2 with a per-identity quota that needs both
kinds of crop: the worker's first crops kept or dropped, and extra crops the parent cuts
for an identity short of instances."""

from __future__ import annotations

import json
from collections import Counter
from itertools import accumulate
from pathlib import Path

import numpy as np
from composekit import base_recipe, write_recipe

from robcompose.cli import main
from robcompose.dataset import image_path
from robcompose.export.coco import COCOExporter, iter_samples, read_dataset
from robcompose.export.stage2 import Stage2Options, cut_square_crop, jitter_window
from robcompose.images import read_image
from robcompose.pipeline import generate
from robcompose.recipe import load_recipe
from robcompose.rng import Stream, image_rng

NAMES = ["stage2", "yolo", "yolo_obb"]
QUOTA = {"train": 3, "val": 7}


def all_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_worker_parts_equal_one_process_export(tmp_path: Path) -> None:
    data = base_recipe(
        tmp_path,
        count=32,
        exports=["coco", *NAMES],
        export_options={"stage2": {"size": 24, "crops_per_identity": QUOTA}},
    )
    out = tmp_path / "gen"
    recipe = load_recipe(write_recipe(tmp_path, data))
    generate(recipe, out, workers=2, shard_size=3, progress=False)

    # The quota holds exactly, and this run needs both kinds of crop.
    rows = [
        (index.parent.parent.name, index.parent.name, json.loads(line))
        for index in sorted((out / "stage2").glob("*/*/index.jsonl"))
        for line in index.read_text(encoding="utf-8").splitlines()
    ]
    per_identity = Counter((t, split, r["identity"]) for t, split, r in rows)
    assert per_identity
    assert all(n == QUOTA[split] for (_, split, _), n in per_identity.items())
    assert any(r["crop_index"] > 0 for *_, r in rows), "no identity was short of instances"
    visible_train = sum(
        1 for s in iter_samples(out) if s.split == "train" for i in s.instances if i.bbox[2] > 0
    )
    assert sum(split == "train" for _, split, _ in rows) < visible_train, "the quota dropped none"
    assert not list((out / "stage2").rglob(".*")), "staging files left behind"

    # Crop j of instance a of image i is the j-th four draws of child a of the image's
    # export stream, whether the worker cut it or the parent: window and pixels.
    samples = list(iter_samples(out))
    first_id = dict(
        zip(
            [s.index for s in samples],
            accumulate([1] + [len(s.instances) for s in samples]),
            strict=False,
        )
    )
    by_index = {s.index: s for s in samples}
    lo, hi = Stage2Options().jitter_range
    for robot_type, split, row in rows:
        sample = by_index[row["image_id"] - 1]
        position = row["annotation_id"] - first_id[sample.index]
        children = image_rng(data["seed"], sample.index, Stream.EXPORT).spawn(len(sample.instances))
        draws = children[position].uniform(lo, hi, size=(16, 4))  # quotas here are <= 7
        window = jitter_window(sample.instances[position].bbox, draws[row["crop_index"]])
        assert row["box_xywh"] == [float(v) for v in window]
        frame = read_image(image_path(out, sample.split, sample.file_name))
        crop = read_image(out / "stage2" / robot_type / split / row["file"])
        assert np.array_equal(crop, cut_square_crop(frame, window, 24, (0, 0, 0)))

    again = tmp_path / "again"
    again.mkdir()
    for item in ("manifest.json", "images", "annotations"):
        (again / item).symlink_to(out / item)
    assert main(["export", str(again), *[a for n in NAMES for a in ("--format", n)]]) == 0
    for name in NAMES:
        assert all_bytes(again / name) == all_bytes(out / name), name

    # COCO: the annotation ids the parent wrote into the workers' records.
    info, _ = read_dataset(out)
    direct = tmp_path / "direct"
    with COCOExporter(direct, info) as coco:
        for sample in iter_samples(out):
            coco.add(sample)
    assert all_bytes(direct / "annotations") == all_bytes(out / "annotations")
