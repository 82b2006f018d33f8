"""``generate()``: plan and render every image in shards, assemble the exports and manifest.

Data flow. The image indices ``0 .. count-1`` are cut into shards of consecutive indices
(``shard_size``). An executor (:mod:`robcompose.executors`: local processes or Ray tasks)
runs each shard: it opens the recipe's assets once per worker, draws and renders every
image of the shard, and writes the shard into ``parts/<k>.tmp-*/`` (its encoded frames
under ``images/<split>/`` and ``samples.jsonl``: one line per image with the labels and
the plan), which it renames to ``parts/<k>/`` when complete: a shard is either wholly
visible or absent. Each export's per-image work is done there too (``Exporter.shard_part``:
bytes in ``<export>.parts``, or files under the shard's ``<export folder>/``). When every
shard is there, the parent assembles the dataset in image order: it hard-links the shards'
files into place, feeds the samples and their parts to the exporters (COCO always, then
the recipe's ``exports``: they see exactly the samples an unsharded run gave them) and
writes the manifest, streaming, so its memory stays flat in ``count``.

Everything happens in ``.<name>.partial/`` beside the output, which holds ``run.json``
(recipe, seed, robcompose version, shard size) and is renamed into place at the end.
``resume=True`` continues an interrupted run from it: after checking ``run.json`` it runs
only the shards that are missing, then assembles again from scratch. A bad input removes
the partial folder (nothing half-written); a write failure (disk full, read-only folder)
or a kill leaves it for ``--resume``. The output is byte-identical for equal recipe and
seed whatever ``workers``, the executor, the shard size or the interruptions: image ``i``
depends on ``(seed, i)`` alone, ids follow image order, keys are sorted and nothing
records the clock.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from tqdm import tqdm

from robcompose import __version__
from robcompose.compose.compositor import Compositor
from robcompose.compose.plan import ImagePlan
from robcompose.dataset import (
    MANIFEST_NAME,
    DatasetInfo,
    annotation_file,
    is_dataset,
    link_or_copy,
    read_manifest,
    read_plan_record,
    write_manifest,
)
from robcompose.errors import OutputError, RobcomposeError
from robcompose.export import get_exporter
from robcompose.export.base import Exporter
from robcompose.images import write_bytes_atomic
from robcompose.preflight import check_recipe
from robcompose.recipe import BUILTIN_PREFIX, Recipe, map_paths
from robcompose.records import Sample
from robcompose.shards import (
    ASSEMBLY_DIR,
    DEFAULT_SHARD_SIZE,
    PARTS_DIR,
    RUN_FORMAT,
    RUN_RECORD,
    SAMPLES_NAME,
    ShardSpec,
    output_error,
    plan_shards,
    sample_from_json,
    shard_done,
)

if TYPE_CHECKING:
    from robcompose.executors import RunStats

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
    shards_run: int = 0
    """Shards rendered by this call (fewer than all after ``resume``)."""
    export_failures: dict[str, RobcomposeError] = field(default_factory=dict)
    """Extra exports left out because they failed at the end (their error); the images,
    COCO and manifest are complete: ``robcompose export DATASET --format NAME`` retries."""
    stats: RunStats | None = None
    """What this call cost (images/s, CPU-s per image, background cache)."""


def partial_dir(out_dir: Path) -> Path:
    """Where an unfinished run of ``out_dir`` lives: ``.<name>.partial`` beside it."""
    return out_dir.parent / f".{out_dir.name}.partial"


def _prepare_out(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists():
        if not out_dir.is_dir():
            raise OutputError("output exists and is not a folder", where=out_dir)
        if any(out_dir.iterdir()):
            if not overwrite:
                raise OutputError(
                    "output folder exists and is not empty (use --overwrite to replace it)",
                    where=out_dir,
                )
            if not is_dataset(out_dir):
                # --overwrite replaces a dataset, never a folder of the user's own files.
                raise OutputError(
                    "output folder is not a robcompose dataset (no manifest.json); "
                    "--overwrite only replaces datasets: choose another --out",
                    where=out_dir,
                )
    partial = partial_dir(out_dir)
    if partial.exists() and not overwrite:
        raise OutputError(
            "an interrupted run of this output exists: continue it with --resume, or start "
            "again with --overwrite",
            where=partial,
        )
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(
            f"cannot create the output's parent: {exc.strerror}", where=out_dir
        ) from exc


def recipe_record(recipe: Recipe) -> dict[str, Any]:
    """The recipe as the manifest and ``run.json`` record it: how the run is executed
    (``executor``) is not part of the dataset, so it is left out."""
    data = recipe.manifest_dump()
    data.pop("executor", None)
    return data


def _run_record(recipe: Recipe, shard_size: int, out: Path) -> dict[str, Any]:
    """What ``run.json`` records. ``recipe_from_output`` is the recipe with its paths made
    relative to the output folder ``out``: a project folder moved as a whole (inputs,
    output and its partial run) still resumes."""

    # Both sides through symlinks as the recipe's paths are (they are resolved on loading).
    real_out = os.path.realpath(out)

    def from_output(value: str) -> str:
        if value.startswith(BUILTIN_PREFIX):
            return value
        return os.path.relpath(os.path.realpath(value), real_out)

    return {
        "format": RUN_FORMAT,
        "recipe": recipe_record(recipe),
        "recipe_from_output": recipe_record(map_paths(recipe, from_output)),
        "robcompose_version": __version__,
        "seed": recipe.seed,
        "shard_size": shard_size,
    }


def _check_resume(partial: Path, expected: dict[str, Any]) -> int:
    """Compare ``run.json`` with this call's record; returns the recorded shard size."""
    path = partial / RUN_RECORD
    try:
        got = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise OutputError(f"cannot read the interrupted run's record: {exc}", where=path) from exc
    if not isinstance(got, dict) or got.get("format") != RUN_FORMAT:
        raise OutputError("not a robcompose run record", where=path)
    moved = got.get("recipe_from_output")
    for key, what in (
        ("robcompose_version", "robcompose version"),
        ("seed", "seed"),
        ("recipe", "recipe"),
    ):
        if key == "recipe" and moved is not None and moved == expected["recipe_from_output"]:
            continue  # the same inputs at the same place relative to the output
        if got.get(key) != expected[key]:
            detail = ""
            if key == "recipe" and isinstance(got.get("recipe"), dict):
                keys = sorted(
                    k
                    for k in set(got["recipe"]) | set(expected["recipe"])
                    if got["recipe"].get(k) != expected["recipe"].get(k)
                )
                detail = f" (differs in: {', '.join(keys)})"
            elif key != "recipe":
                detail = f" (run: {got.get(key)!r}, now: {expected[key]!r})"
            raise OutputError(
                f"cannot resume: the {what} differs from the interrupted run's{detail}; "
                "start again with --overwrite",
                where=path,
            )
    size = got.get("shard_size")
    if not isinstance(size, int) or size < 1:
        raise OutputError("bad shard_size in the run record", where=path)
    return size


def generate(
    recipe: Recipe,
    out_dir: str | Path,
    *,
    count: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    resume: bool = False,
    executor: str | None = None,
    ray_address: str | None = None,
    shard_size: int | None = None,
) -> GenerateResult:
    """Generate the dataset of ``recipe`` into ``out_dir`` (see module docs).

    ``count`` / ``seed`` override the recipe's; ``workers`` defaults to the CPU count;
    ``executor`` (``local`` or ``ray``; default the recipe's ``executor``) runs the shards,
    on the Ray cluster at ``ray_address`` (default: a local Ray instance). ``resume``
    continues the interrupted run of ``out_dir``. Raises RobcomposeError subclasses for bad
    input (nothing is left at ``out_dir`` then) and OutputError when writing fails (the
    partial run is kept for ``resume``).
    """
    from robcompose.executors import RunMeter, get_executor

    meter = RunMeter()
    updates: dict[str, Any] = {}
    if count is not None:
        updates["count"] = count
    if seed is not None:
        updates["seed"] = seed
    recipe = recipe.model_copy(update=updates)
    n = recipe.count
    if n < 1:
        raise OutputError("count must be at least 1", where="count")
    if recipe.seed < 0:
        raise OutputError("seed must be >= 0", where="seed")
    if shard_size is not None and shard_size < 1:
        raise OutputError("must be at least 1", where="shard_size")
    run_executor = get_executor(
        executor if executor is not None else recipe.executor,
        address=ray_address,
    )
    check_recipe(recipe)
    out = Path(out_dir).absolute()
    partial = partial_dir(out)
    n_workers = max(1, workers if workers is not None else (os.cpu_count() or 1))
    if resume:
        if not (partial / RUN_RECORD).is_file():
            raise OutputError(
                "no interrupted run of this output to resume (run without --resume)",
                where=partial,
            )
        size = _check_resume(partial, _run_record(recipe, 1, out))
        if out.exists() and (out / MANIFEST_NAME).is_file():
            # Killed after the finished dataset was renamed into place: only tidy up.
            shutil.rmtree(partial, ignore_errors=True)
            return _result(out, recipe, 0)
    else:
        _prepare_out(out, overwrite)
        if overwrite:
            shutil.rmtree(partial, ignore_errors=True)
        size = shard_size or max(1, min(DEFAULT_SHARD_SIZE, math.ceil(n / (4 * n_workers))))
        try:
            (partial / PARTS_DIR).mkdir(parents=True)
            write_bytes_atomic(
                partial / RUN_RECORD,
                (
                    json.dumps(_run_record(recipe, size, out), sort_keys=True, indent=1) + "\n"
                ).encode(),
            )
        except OSError as exc:
            shutil.rmtree(partial, ignore_errors=True)
            raise output_error(exc, partial) from exc

    shards = plan_shards(n, size)
    try:
        _remove_stale_parts(partial)
        todo = [s for s in shards if not shard_done(partial, s)]
        with tqdm(total=n, unit="img", desc="generate", disable=not progress, leave=False) as bar:
            bar.update(n - sum(s.stop - s.start for s in todo))
            for done in run_executor.run(recipe, partial, todo, n_workers):
                bar.update(done)
        counts, failures = _assemble(recipe, partial, shards, out, overwrite)
    except OutputError:
        raise  # the partial run stays for --resume
    except OSError as exc:
        raise output_error(exc, partial) from exc
    except RobcomposeError:
        shutil.rmtree(partial, ignore_errors=True)  # bad input: nothing half-written
        raise
    shutil.rmtree(partial, ignore_errors=True)
    files = tuple(annotation_file(out, s) for s in recipe.splits)
    stats = meter.stop(run_executor, sum(s.stop - s.start for s in todo), n_workers)
    return GenerateResult(
        out, counts, files, shards_run=len(todo), export_failures=failures, stats=stats
    )


def _result(out: Path, recipe: Recipe, shards_run: int) -> GenerateResult:

    c = read_manifest(out).get("counts", {})
    counts = Counts(
        images=int(c.get("images", 0)),
        instances=int(c.get("instances", 0)),
        dropped=int(c.get("dropped_robots", 0)),
    )
    files = tuple(annotation_file(out, s) for s in recipe.splits)
    return GenerateResult(out, counts, files, shards_run=shards_run)


def _remove_stale_parts(partial: Path) -> None:
    """Temporary shard folders of killed workers (never renamed into place)."""
    for p in (partial / PARTS_DIR).glob("*.tmp-*"):
        shutil.rmtree(p, ignore_errors=True)


def _link_shard_files(folder: Path, root: Path) -> None:
    """Hard-link every file a shard wrote for the dataset (its frames, the files exports
    made in the worker: YOLO labels and links, stage-2 crops) to the same place under
    ``root``; its ``samples.jsonl`` and ``<export>.parts`` stay behind."""
    top = os.fspath(folder)
    for dirpath, _, names in os.walk(top):
        if dirpath == top:
            continue  # the shard's own records
        # Plain strings, not Paths: pathlib's joins cost more than the links themselves.
        target = os.path.join(root, os.path.relpath(dirpath, top))
        os.makedirs(target, exist_ok=True)
        for name in sorted(names):
            link_or_copy(os.path.join(dirpath, name), os.path.join(target, name))


def _iter_shard_samples(
    partial: Path, shards: list[ShardSpec]
) -> Iterator[tuple[Sample, dict[str, Any], dict[str, bytes]]]:
    """Every shard's samples in image order, with their export parts' bytes."""
    for shard in shards:
        folder = partial / PARTS_DIR / shard.name
        with contextlib.ExitStack() as stack:
            f = stack.enter_context((folder / SAMPLES_NAME).open(encoding="utf-8"))
            part_files: dict[str, IO[bytes]] = {}
            for line in f:
                sample, plan, spans = sample_from_json(line)
                parts = {}
                for name, (offset, length) in spans.items():
                    if length == 0:  # the export wrote files instead (YOLO)
                        parts[name] = b""
                        continue
                    if name not in part_files:
                        part_files[name] = stack.enter_context(
                            (folder / f"{name}.parts").open("rb")
                        )
                    part_files[name].seek(offset)
                    parts[name] = part_files[name].read(length)
                yield sample, plan, parts


def _assemble(
    recipe: Recipe, partial: Path, shards: list[ShardSpec], out: Path, overwrite: bool
) -> tuple[Counts, dict[str, RobcomposeError]]:
    """Build the dataset in ``partial/dataset`` from the complete shards (image order) and
    rename it to ``out``; returns its counts and the extra exports that failed (see
    :func:`_finish_exports`). Restartable: a previous attempt's folder is discarded first."""
    root = partial / ASSEMBLY_DIR
    shutil.rmtree(root, ignore_errors=True)
    root.mkdir()
    for shard in shards:
        _link_shard_files(partial / PARTS_DIR / shard.name, root)
    info = Compositor(recipe).dataset_info()
    counts = Counts()
    for split in recipe.splits:  # every split is listed, even one that got no image
        counts.splits[split] += 0
    plans_part = root / ".plans.jsonl.part"
    exporters: list[Exporter] = []
    try:
        for name in recipe.exports:
            exporter = get_exporter(name)(root, info, recipe.export_options_for(name))
            exporters.append(exporter.__enter__())
        with plans_part.open("w", encoding="utf-8") as plans:
            for sample, plan, parts in _iter_shard_samples(partial, shards):
                for exporter in exporters:
                    part = parts.get(exporter.name)
                    if part is None:
                        exporter.add(sample)
                    else:
                        exporter.add_part(sample, part)
                plans.write(json.dumps(plan, sort_keys=True) + "\n")
                counts.add(sample, plan)
    except BaseException as exc:
        for exporter in reversed(exporters):
            exporter.__exit__(type(exc), exc, exc.__traceback__)
        raise
    failures = _finish_exports(exporters)
    _write_manifest(root, recipe, info, counts, plans_part)
    plans_part.unlink()
    if out.exists():
        if not overwrite and any(out.iterdir()):
            raise OutputError("output folder appeared while generating; not replaced", where=out)
        shutil.rmtree(out)
    root.rename(out)
    return counts, failures


def _finish_exports(exporters: list[Exporter]) -> dict[str, RobcomposeError]:
    """Finish every export (COCO first). An extra export that fails on its own settings at
    the end (a stage-2 quota the data cannot meet) is left out instead of losing the whole
    rendered run: its folder is removed, the rest of the dataset is kept, and the failure is
    returned for the user to retry with ``robcompose export``. COCO failing fails the run."""
    failures: dict[str, RobcomposeError] = {}
    for i, exporter in enumerate(exporters):
        try:
            exporter.__exit__(None, None, None)
        except RobcomposeError as exc:
            if exporter.name == "coco":
                for rest in exporters[i + 1 :]:
                    rest.__exit__(type(exc), exc, exc.__traceback__)
                raise
            failures[exporter.name] = exc
            shutil.rmtree(exporter.out_dir, ignore_errors=True)
    return failures


def _write_manifest(
    root: Path, recipe: Recipe, info: DatasetInfo, counts: Counts, plans_part: Path
) -> None:
    """manifest.json of the run; ``plans`` streamed from the assembly's plans part file."""
    with plans_part.open("r", encoding="utf-8") as lines:
        write_manifest(
            root,
            dataset_info=info,
            counts=counts.to_json(),
            recipe=recipe_record(recipe),
            seed=recipe.seed,
            version=__version__,
            plan_lines=lines,
        )


def read_plan(dataset: str | Path, index: int) -> ImagePlan:
    """The plan of image ``index`` from a dataset's manifest (to reproduce one image)."""
    return ImagePlan.from_json(read_plan_record(dataset, index))
