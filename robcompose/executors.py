"""Executors: what runs the shards of a run (:class:`robcompose.shards.ShardWriter`).

- ``local``: worker processes on this machine (``forkserver``: forking a parent whose
  OpenCV thread pool is running can deadlock the children), each opening the recipe's
  assets once.
- ``ray``: one Ray actor per worker on a Ray cluster (a local instance by default, or the
  cluster at ``address``). The recipe, the crop library's files and the background file
  lists (listed once by the driver) travel once through Ray's object store, so workers need
  not see the library's folder nor list large background folders. Background images are
  read from the recipe's paths and the shards written to the output path, so both must be on
  storage every node mounts at the same path (NFS, a parallel file system). Needs the extra:
  ``pip install 'robcompose[ray]'``.

Both give byte-identical datasets: a shard's bytes depend on the recipe and its indices only.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import tempfile
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

from robcompose.compose.assets import BackgroundFiles, list_recipe_backgrounds
from robcompose.errors import OptionalDependencyError, RecipeError, RobcomposeError
from robcompose.recipe import Recipe
from robcompose.shards import ShardSpec, ShardWriter


class Executor(ABC):
    """Runs shards; yields each finished shard's image count (any order)."""

    name: ClassVar[str]

    @abstractmethod
    def run(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], workers: int
    ) -> Iterator[int]: ...


# ---- local processes ------------------------------------------------------------------------

_WRITER: ShardWriter | Exception | None = None  # per worker process, set by _init_worker


def _init_worker(recipe: Recipe, partial: Path, backgrounds: dict[str, BackgroundFiles]) -> None:
    global _WRITER
    import cv2

    cv2.setNumThreads(1)  # parallelism comes from the processes
    try:
        _WRITER = ShardWriter(recipe, partial, backgrounds=backgrounds)
    except Exception as exc:
        # A Pool restarts workers whose initializer raises, forever: keep the error and
        # raise it from the first task instead, so the parent reports it.
        _WRITER = exc


def _work(shard: ShardSpec) -> int:
    if isinstance(_WRITER, Exception):
        raise _WRITER
    if _WRITER is None:
        raise RuntimeError("worker process not initialised")
    return _WRITER.run(shard)


class LocalExecutor(Executor):
    name = "local"

    def run(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], workers: int
    ) -> Iterator[int]:
        if not shards:
            return
        if workers <= 1 or len(shards) == 1:
            writer = ShardWriter(recipe, partial)
            for shard in shards:
                yield writer.run(shard)
            return
        ctx = multiprocessing.get_context("forkserver" if os.name == "posix" else "spawn")
        n = min(workers, len(shards))
        # Listed once here, pickled once per worker (a large folder is not listed n times).
        lists = list_recipe_backgrounds(recipe)
        args = (recipe, partial, lists)
        with ctx.Pool(n, initializer=_init_worker, initargs=args) as pool:
            yield from pool.imap_unordered(_work, shards)


# ---- Ray ------------------------------------------------------------------------------------


def library_bundle(recipe: Recipe) -> dict[str, bytes]:
    """The crop library's files (index and crop PNGs) by path relative to its folder."""
    from robcompose.compose.assets import open_recipe_library

    library = open_recipe_library(recipe)
    from robcompose.crops.library import INDEX_NAME

    files = {INDEX_NAME: (library.root / INDEX_NAME).read_bytes()}
    for record in library.records:
        files[record.file] = library.path_of(record).read_bytes()
    return files


class RayShardWorker:
    """A Ray actor's state: the library unpacked into a local temporary folder once, then a
    :class:`ShardWriter` over the recipe pointing at it."""

    def __init__(
        self,
        recipe: Recipe,
        bundle: dict[str, bytes],
        backgrounds: dict[str, BackgroundFiles],
        partial: str,
    ) -> None:
        import cv2

        cv2.setNumThreads(1)
        self.folder = Path(tempfile.mkdtemp(prefix="robcompose-library-"))
        for rel, data in bundle.items():
            target = self.folder / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        local = recipe.model_copy(update={"library": str(self.folder)})
        self.writer = ShardWriter(local, Path(partial), backgrounds=backgrounds)

    def run(self, shard: ShardSpec) -> int:
        return self.writer.run(shard)

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise OptionalDependencyError("ray", "ray", "--executor ray") from exc
    return ray


class RayExecutor(Executor):
    name = "ray"

    def __init__(self, address: str | None = None) -> None:
        self.address = address
        self.ray = _import_ray()

    def run(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], workers: int
    ) -> Iterator[int]:
        if not shards:
            return
        ray = self.ray
        started = not ray.is_initialized()
        if started:
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False}
            if self.address is None:
                # A local instance for this run only: its workers' CPUs, loopback only.
                kwargs["num_cpus"] = workers
                kwargs["_node_ip_address"] = "127.0.0.1"
            ray.init(address=self.address, **kwargs)
        try:
            # Shipped once: every actor gets the same object-store copies.
            recipe_ref = ray.put(recipe)
            bundle_ref = ray.put(library_bundle(recipe))
            lists_ref = ray.put(list_recipe_backgrounds(recipe))
            actor_cls = ray.remote(num_cpus=1)(RayShardWorker)
            n = min(workers, len(shards))
            actors = [
                actor_cls.remote(recipe_ref, bundle_ref, lists_ref, str(partial)) for _ in range(n)
            ]
            pool = ray.util.ActorPool(actors)
            try:
                for done in pool.map_unordered(lambda a, s: a.run.remote(s), list(shards)):
                    yield int(done)
            except ray.exceptions.RayTaskError as exc:
                cause = getattr(exc, "cause", None)
                if isinstance(cause, RobcomposeError):
                    raise cause from None
                raise
            finally:
                ray.get([a.close.remote() for a in actors])
                for a in actors:
                    ray.kill(a)
        finally:
            if started:
                ray.shutdown()


EXECUTORS: dict[str, type[Executor]] = {"local": LocalExecutor, "ray": RayExecutor}


def get_executor(name: str, *, address: str | None = None) -> Executor:
    """The executor named ``name``; ``address`` (a Ray cluster) only for ``ray``."""
    if name not in EXECUTORS:
        raise RecipeError(
            f"unknown executor {name!r} (valid: {', '.join(EXECUTORS)})", where="executor"
        )
    if name == "ray":
        return RayExecutor(address)
    if address is not None:
        raise RecipeError("a Ray address needs --executor ray", where="--ray-address")
    return LocalExecutor()
