"""``generate()``: plan and render every image in worker processes, export, write the manifest.

Data flow: worker processes each open the recipe's assets once, then for image ``i`` draw
its plan, render it, and write the encoded frame to ``images/<split>/`` themselves; they
return only the small :class:`Sample` and the plan's JSON. The parent receives them in image
order (ordered ``imap``), feeds the exporters (COCO always, then the recipe's ``exports``)
and streams the plans to a temporary file, so its memory stays flat in ``count``.

Everything is built in a temporary sibling folder of the output and renamed into place at
the end; an error leaves no partial dataset. The output is byte-identical for equal recipe
and seed whatever ``workers`` is: image ``i`` depends on ``(seed, i)`` alone, ids follow
image order, keys are sorted and nothing records the clock.
"""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import shutil
import tempfile
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from tqdm import tqdm

from robcompose import __version__
from robcompose.compose.assets import Assets
from robcompose.compose.plan import ImagePlan, Planner
from robcompose.compose.render import render
from robcompose.errors import OutputError
from robcompose.export import get_exporter
from robcompose.export.base import DatasetInfo, Exporter
from robcompose.export.coco import MANIFEST_FORMAT, MANIFEST_NAME
from robcompose.images import Image, encode_image, write_bytes_atomic
from robcompose.recipe import Recipe, check_recipe_assets
from robcompose.records import Sample


class Compositor:
    """A recipe's assets and planner, opened once: ``render(i)`` gives image ``i`` exactly as
    in a full run of the recipe (its seed and image size)."""

    def __init__(self, recipe: Recipe) -> None:
        self.recipe = recipe
        self.assets = Assets(recipe)
        self.planner = Planner(self.assets)

    def plan(self, index: int) -> ImagePlan:
        return self.planner.plan(index)

    def render(self, index: int) -> tuple[Image, Sample, ImagePlan]:
        """Frame (BGR uint8 ``(H, W, 3)``), its labels and its plan."""
        plan = self.planner.plan(index)
        frame, sample = render(plan, self.assets)
        return frame, sample, plan

    def dataset_info(self) -> DatasetInfo:
        r = self.recipe
        return DatasetInfo(
            categories=tuple(r.robot_types),
            identities=self.planner.identities_of(),
            splits=tuple(r.splits),
            image_width=r.image_size[0],
            image_height=r.image_size[1],
            seed=r.seed,
            image_format=r.image_format,
        )


def render_image(recipe: Recipe, index: int) -> tuple[Image, Sample]:
    """Image ``index`` of a run of ``recipe``, rendered alone (equal to the run's file
    before encoding)."""
    frame, sample, _ = Compositor(recipe).render(index)
    return frame, sample


# --------------------------------------------------------------------------------------------
# Workers
# --------------------------------------------------------------------------------------------


class _Worker:
    def __init__(self, recipe: Recipe, root: Path) -> None:
        self.compositor = Compositor(recipe)
        self.root = root

    def run(self, index: int) -> tuple[Sample, dict[str, Any]]:
        frame, sample, plan = self.compositor.render(index)
        r = self.compositor.recipe
        data = encode_image(frame, r.image_suffix, jpeg_quality=r.jpeg_quality)
        write_bytes_atomic(self.root / "images" / sample.file_name, data)
        return sample, plan.to_json()


_WORKER: _Worker | Exception | None = None  # per worker process, set by _init_worker


def _init_worker(recipe: Recipe, root: Path) -> None:
    global _WORKER
    import cv2

    cv2.setNumThreads(1)  # parallelism comes from the processes
    try:
        _WORKER = _Worker(recipe, root)
    except Exception as exc:
        # A Pool restarts workers whose initializer raises, forever: keep the error and
        # raise it from the first task instead, so the parent reports it.
        _WORKER = exc


def _work(index: int) -> tuple[Sample, dict[str, Any]]:
    if isinstance(_WORKER, Exception):
        raise _WORKER
    if _WORKER is None:
        raise RuntimeError("worker process not initialised")
    return _WORKER.run(index)


def _results(
    recipe: Recipe, root: Path, count: int, workers: int
) -> Iterator[tuple[Sample, dict[str, Any]]]:
    if workers <= 1:
        worker = _Worker(recipe, root)
        for i in range(count):
            yield worker.run(i)
        return
    # Not "fork": forking a parent whose OpenCV thread pool is running can deadlock children.
    ctx = multiprocessing.get_context("forkserver" if os.name == "posix" else "spawn")
    chunk = max(1, min(16, count // (workers * 8)))
    with ctx.Pool(workers, initializer=_init_worker, initargs=(recipe, root)) as pool:
        yield from pool.imap(_work, range(count), chunksize=chunk)


# --------------------------------------------------------------------------------------------
# generate()
# --------------------------------------------------------------------------------------------


@dataclass
class Counts:
    """Label counts of a run (what manifest.json's ``counts`` holds)."""

    images: int = 0
    instances: int = 0
    dropped: int = 0
    splits: Counter[str] = field(default_factory=Counter)
    split_instances: Counter[str] = field(default_factory=Counter)
    types: Counter[str] = field(default_factory=Counter)
    identities: Counter[str] = field(default_factory=Counter)
    backgrounds: Counter[str] = field(default_factory=Counter)

    def add(self, sample: Sample, plan: dict[str, Any]) -> None:
        self.images += 1
        self.instances += len(sample.instances)
        self.dropped += int(plan.get("dropped", 0))
        self.splits[sample.split] += 1
        self.split_instances[sample.split] += len(sample.instances)
        self.backgrounds[sample.background_source] += 1
        for inst in sample.instances:
            self.types[inst.robot_type] += 1
            self.identities[f"{inst.robot_type}/{inst.identity}"] += 1

    def to_json(self) -> dict[str, Any]:
        return {
            "images": self.images,
            "instances": self.instances,
            "dropped_robots": self.dropped,
            "splits": {
                k: {"images": self.splits[k], "instances": self.split_instances[k]}
                for k in sorted(self.splits)
            },
            "types": dict(sorted(self.types.items())),
            "identities": dict(sorted(self.identities.items())),
            "backgrounds": dict(sorted(self.backgrounds.items())),
        }


@dataclass(frozen=True)
class GenerateResult:
    out_dir: Path
    counts: Counts
    annotation_files: tuple[Path, ...]


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise OutputError("output exists and is not a folder", where=out_dir)
        if any(out_dir.iterdir()) and not overwrite:
            raise OutputError(
                "output folder exists and is not empty (use --overwrite to replace it)",
                where=out_dir,
            )
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"cannot create the output's parent: {exc.strerror}", where=out_dir
        ) from exc


def generate(
    recipe: Recipe,
    out_dir: str | Path,
    *,
    count: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
) -> GenerateResult:
    """Generate the dataset of ``recipe`` into ``out_dir`` (see module docs).

    ``count`` / ``seed`` override the recipe's; ``workers`` defaults to the CPU count.
    Raises RobcomposeError subclasses for bad input; nothing is left at ``out_dir`` then.
    """
    updates: dict[str, Any] = {}
    if count is not None:
        updates["count"] = count
    if seed is not None:
        updates["seed"] = seed
    recipe = recipe.model_copy(update=updates)
    n = recipe.count
    if n < 1:
        raise OutputError("count must be at least 1", where="--count")
    if recipe.seed < 0:
        raise OutputError("seed must be >= 0", where="--seed")
    check_recipe_assets(recipe)
    out = Path(out_dir).absolute()
    _prepare_out(out, overwrite)
    n_workers = max(1, min(workers if workers is not None else (os.cpu_count() or 1), n))

    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        info = Compositor(recipe).dataset_info()
        counts = Counts()
        for split in recipe.splits:  # every split is listed, even one that got no image
            counts.splits[split] += 0
        plans_part = tmp / ".plans.jsonl.part"
        with contextlib.ExitStack() as stack:
            exporters: list[Exporter] = []
            for name in recipe.exports:
                cls = get_exporter(name)
                exporter = cls(tmp, info, recipe.export_options_for(name))
                exporters.append(stack.enter_context(exporter))
            plans = stack.enter_context(plans_part.open("w", encoding="utf-8"))
            bar = stack.enter_context(
                tqdm(total=n, unit="img", desc="generate", disable=not progress, leave=False)
            )
            for sample, plan in _results(recipe, tmp, n, n_workers):
                for exporter in exporters:
                    exporter.add(sample)
                plans.write(json.dumps(plan, sort_keys=True) + "\n")
                counts.add(sample, plan)
                bar.update(1)
        _write_manifest(tmp, recipe, info, counts, plans_part)
        plans_part.unlink()
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    files = tuple(out / "annotations" / f"instances_{s}.json" for s in recipe.splits)
    return GenerateResult(out, counts, files)


def _write_manifest(
    root: Path, recipe: Recipe, info: DatasetInfo, counts: Counts, plans_part: Path
) -> None:
    """manifest.json with sorted keys; ``plans`` holds one image's plan per line, streamed."""
    head: dict[str, Any] = {
        "counts": counts.to_json(),
        "dataset_info": info.to_json(),
        "format": MANIFEST_FORMAT,
    }
    tail: dict[str, Any] = {
        "recipe": recipe.model_dump(mode="json"),
        "robcompose_version": __version__,
        "seed": recipe.seed,
    }
    with (root / MANIFEST_NAME).open("w", encoding="utf-8") as f:
        f.write(json.dumps(head, sort_keys=True, indent=1)[:-2] + ',\n "plans": [')
        _copy_array(plans_part, f)
        f.write("],\n" + json.dumps(tail, sort_keys=True, indent=1)[2:])
        f.write("\n")


def _copy_array(part: Path, out: IO[str]) -> None:
    first = True
    with part.open("r", encoding="utf-8") as f:
        for line in f:
            out.write(("\n  " if first else ",\n  ") + line.rstrip("\n"))
            first = False
    out.write("\n ")


def read_plan(dataset: str | Path, index: int) -> ImagePlan:
    """The plan of image ``index`` from a dataset's manifest (to reproduce one image)."""
    from robcompose.export.coco import read_manifest

    manifest = read_manifest(dataset)
    for plan in manifest.get("plans", []):
        if int(plan["index"]) == index:
            return ImagePlan.from_json(plan)
    raise OutputError(f"no image {index} in the manifest", where=Path(dataset) / MANIFEST_NAME)
