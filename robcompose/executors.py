"""Executors: what runs the shards of a run (:class:`robcompose.shards.ShardWriter`), and
what a run cost (:class:`RunStats`, :class:`RunMeter`).

- ``local``: worker processes on this machine, each a direct child of this process that it
  waits for before the run returns (so their CPU time is in ``RUSAGE_CHILDREN``). Where
  forking is safe (see :func:`fork_is_safe`: Linux, no thread besides the main one and
  tqdm's monitor) the workers are **forked** from a parent that has opened the assets and
  decoded the crops and backgrounds every worker needs (:meth:`Assets.preload`): they start
  in milliseconds and share those pixels copy-on-write. Elsewhere they are **spawned**
  (a fresh interpreter each, which opens the assets itself: about a CPU-second of
  start-up per worker). OpenCV runs single-threaded in the workers either way:
  parallelism comes from the processes.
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
import pickle
import resource
import shutil
import signal
import sys
import tempfile
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection, wait
from pathlib import Path
from typing import Any, ClassVar

from robcompose.compose.assets import BackgroundFiles, CacheStats, list_recipe_backgrounds
from robcompose.errors import OptionalDependencyError, OutputError, RecipeError, RobcomposeError
from robcompose.recipe import Recipe
from robcompose.shards import ShardSpec, ShardWriter


@dataclass
class WorkerReport:
    """What one worker did, sent back when it stops: its background cache's counts, the
    CPU seconds of its process (used where its CPU is not in ``RUSAGE_CHILDREN``) and how
    many of them went to starting (up to its writer being ready)."""

    cache: CacheStats
    cpu_s: float
    startup_cpu_s: float


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


class Executor(ABC):
    """Runs shards; yields each finished shard's image count (any order). After a run,
    :attr:`cache` holds its workers' background-cache counts, :attr:`remote_cpu_s` the CPU
    seconds of workers that are not this process's children (Ray actors), and
    :attr:`start_method` how the workers were started, :attr:`startup_cpu_s` the CPU
    seconds spent before the first shard (workers' start and the parent's preload)."""

    name: ClassVar[str]

    def __init__(self) -> None:
        self.cache = CacheStats()
        self.remote_cpu_s = 0.0
        self.startup_cpu_s = 0.0
        self.start_method = "none"
        self.workers_started = 0

    @abstractmethod
    def run(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], workers: int
    ) -> Iterator[int]: ...


# ---- run statistics -------------------------------------------------------------------------


@dataclass(frozen=True)
class RunStats:
    """What a ``generate`` call cost: ``images`` rendered, wall seconds, CPU seconds of the
    whole process tree (this process, its waited-for workers, Ray actors as they report),
    the workers and how they started, the CPU seconds all of them spent starting, and the
    background cache over all workers."""

    images: int
    wall_s: float
    cpu_s: float
    workers: int
    start_method: str
    startup_cpu_s: float = 0.0
    cache: CacheStats = field(default_factory=CacheStats)

    @property
    def images_per_s(self) -> float:
        return self.images / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def cpu_s_per_image(self) -> float:
        return self.cpu_s / self.images if self.images else 0.0

    def summary(self) -> str:
        """One line: throughput, CPU per image, workers, background cache."""
        if not self.images:
            return f"nothing rendered (all shards were done), {self.wall_s:.1f} s"
        line = (
            f"{self.images} images in {self.wall_s:.1f} s: {self.images_per_s:.1f} images/s,"
            f" {self.cpu_s_per_image:.4f} CPU-s per image"
            f" ({self.workers} worker{'s' if self.workers != 1 else ''}, {self.start_method},"
            f" {self.startup_cpu_s:.2f} CPU-s of start-up)"
        )
        rate = self.cache.hit_rate
        if rate is not None:
            line += (
                f"; background cache {rate:.0%} hits of {self.cache.hits + self.cache.misses},"
                f" {self.cache.peak_bytes / 2**20:.0f} MiB peak per worker"
            )
        return line


class RunMeter:
    """Wall and CPU time of a run from its start: this process's CPU (every thread) plus
    its children's (``RUSAGE_CHILDREN``: counted once they were waited for, which every
    executor does before its run ends) plus what remote workers report."""

    def __init__(self) -> None:
        self.wall0 = time.perf_counter()
        self.cpu0 = self._tree_cpu()

    @staticmethod
    def _tree_cpu() -> float:
        kids = resource.getrusage(resource.RUSAGE_CHILDREN)
        return _own_cpu_s() + kids.ru_utime + kids.ru_stime

    def stop(self, executor: Executor, images: int, workers: int) -> RunStats:
        return RunStats(
            images=images,
            wall_s=time.perf_counter() - self.wall0,
            cpu_s=self._tree_cpu() - self.cpu0 + executor.remote_cpu_s,
            workers=executor.workers_started if executor.workers_started else workers,
            start_method=executor.start_method,
            startup_cpu_s=executor.startup_cpu_s,
            cache=executor.cache,
        )


# ---- local processes ------------------------------------------------------------------------


def fork_is_safe() -> bool:
    """Whether workers may be forked from this process: on Linux (macOS frameworks are not
    fork-safe, Windows has no fork) and with no thread running besides the main one and
    tqdm's monitor (which only ever holds tqdm's own lock, never used in a worker). A
    forked child has only the forking thread; a lock another thread held at the fork
    would stay locked in the child forever. OpenCV's idle thread pool is safe: the
    parent sets ``cv2.setNumThreads(1)`` before forking, so no worker enters the pool."""
    if not sys.platform.startswith("linux"):
        return False
    for thread in threading.enumerate():
        if thread is threading.main_thread():
            continue
        if type(thread).__name__ == "TMonitor" and type(thread).__module__.startswith("tqdm"):
            continue
        return False
    return True


def _serve(make_writer: Callable[[], ShardWriter], conn: Connection) -> None:
    """A worker's loop: receive a shard, render it, answer ``("done", images)``; on
    ``None`` answer ``("report", WorkerReport)`` and stop; on an error answer
    ``("error", exc)`` and stop."""
    # Ctrl-C reaches the whole process group: the parent stops the workers itself.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        writer = make_writer()
        ready = _own_cpu_s()  # a forked child's count starts at the fork, a spawned one's at exec
        while (shard := conn.recv()) is not None:
            conn.send(("done", writer.run(shard)))
        cache = writer.compositor.assets.cache_stats
        conn.send(("report", WorkerReport(cache, _own_cpu_s(), ready)))
    except Exception as exc:
        conn.send(("error", _sendable(exc)))
    finally:
        conn.close()


def _sendable(exc: Exception) -> Exception:
    """The exception itself when it pickles (RobcomposeError subclasses do), else a
    RuntimeError with its text."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:
        return RuntimeError(f"{type(exc).__name__}: {exc}")
    return exc


class _ForkedWriter:
    """The parent's prepared writer, handed to forked children in memory (not pickled)."""

    def __init__(self, writer: ShardWriter) -> None:
        self.writer = writer

    def __call__(self) -> ShardWriter:
        return self.writer


@dataclass(frozen=True)
class _SpawnedWriter:
    """What a spawned worker needs to open its own writer (pickled to it once)."""

    recipe: Recipe
    partial: Path
    backgrounds: dict[str, BackgroundFiles]

    def __call__(self) -> ShardWriter:
        import cv2

        # Only here: a forked worker inherits the parent's setting (and must not touch
        # the parent's OpenCV thread pool, which it does not have).
        cv2.setNumThreads(1)
        return ShardWriter(self.recipe, self.partial, backgrounds=self.backgrounds)


class LocalExecutor(Executor):
    name = "local"

    def __init__(self, start_method: str | None = None) -> None:
        """``start_method``: ``fork`` or ``spawn`` to force one (tests, benchmarks); by
        default fork where :func:`fork_is_safe`, else spawn."""
        super().__init__()
        self.force = start_method

    def run(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], workers: int
    ) -> Iterator[int]:
        if not shards:
            return
        if workers <= 1 or len(shards) == 1:
            import cv2

            self.start_method, self.workers_started = "in-process", 1
            threads = cv2.getNumThreads()
            cv2.setNumThreads(1)  # as in the workers: ROI-sized calls gain nothing from threads
            try:
                cpu0 = _own_cpu_s()
                writer = ShardWriter(recipe, partial)
                self.startup_cpu_s = _own_cpu_s() - cpu0
                for shard in shards:
                    yield writer.run(shard)
                self.cache.merge(writer.compositor.assets.cache_stats)
            finally:
                cv2.setNumThreads(threads)
            return
        yield from self._run_workers(recipe, partial, shards, min(workers, len(shards)))

    def _run_workers(
        self, recipe: Recipe, partial: Path, shards: Sequence[ShardSpec], n: int
    ) -> Iterator[int]:
        import cv2

        method = self.force or ("fork" if fork_is_safe() else "spawn")
        self.start_method, self.workers_started = method, n
        # Listed once here (a large folder is not listed n times).
        lists = list_recipe_backgrounds(recipe)
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)  # before any OpenCV call of the preload: no pool in the children
        make: Callable[[], ShardWriter]
        if method == "fork":
            cpu0 = _own_cpu_s()
            writer = ShardWriter(recipe, partial, backgrounds=lists)
            writer.compositor.assets.preload(sum(s.stop - s.start for s in shards))
            self.startup_cpu_s = _own_cpu_s() - cpu0
            make = _ForkedWriter(writer)
        else:
            make = _SpawnedWriter(recipe, partial, lists)
        ctx: Any = multiprocessing.get_context(method)
        # Spawning starts multiprocessing's resource tracker, a process that would outlive
        # the run: when this run starts it, it stops and waits for it at the end (a private
        # API, guarded; CPython's own tests stop it the same way).
        from multiprocessing import resource_tracker

        tracker: Any = getattr(resource_tracker, "_resource_tracker", None)
        own_tracker = method == "spawn" and getattr(tracker, "_fd", 0) is None
        procs: list[Any] = []
        conns: list[Connection] = []
        todo = iter(shards)
        busy: set[int] = set()
        try:
            for _ in range(n):
                here, there = ctx.Pipe()
                proc = ctx.Process(target=_serve, args=(make, there), daemon=True)
                proc.start()
                there.close()
                procs.append(proc)
                conns.append(here)
            if method == "fork":
                del make, writer  # the parent's copy is not needed any more
            for k, conn in enumerate(conns):
                busy.add(k)
                conn.send(next(todo, None))
            while busy:
                ready = wait([conns[k] for k in busy] + [procs[k].sentinel for k in busy])
                for k in sorted(busy):
                    conn = conns[k]
                    if conn not in ready and procs[k].sentinel not in ready:
                        continue
                    try:
                        if not conn.poll():
                            raise EOFError
                        kind, value = conn.recv()
                    except EOFError:  # it exited without a word: killed (OOM, a signal)
                        procs[k].join()
                        raise OutputError(
                            f"worker process {procs[k].pid} died (exit code "
                            f"{procs[k].exitcode}); run again with --resume",
                            where=partial,
                        ) from None
                    if kind == "error":
                        raise value
                    if kind == "report":
                        self.cache.merge(value.cache)
                        self.startup_cpu_s += value.startup_cpu_s
                        busy.discard(k)
                        continue
                    conn.send(next(todo, None))
                    yield int(value)
        finally:
            for proc in procs:
                if proc.is_alive() and proc.exitcode is None and busy:
                    proc.terminate()  # stopping early (an error, an interrupt)
            for proc in procs:
                proc.join()  # every worker waited for: its CPU is in RUSAGE_CHILDREN
                proc.close()
            for conn in conns:
                conn.close()
            if own_tracker and hasattr(tracker, "_stop"):
                tracker._stop()
            cv2.setNumThreads(threads)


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
        # CPU counted from the process start: a Ray worker process is dedicated to its actor
        # (started for it or prestarted for this job), so its boot is this run's start-up.
        self.ready = _own_cpu_s()

    def run(self, shard: ShardSpec) -> int:
        return self.writer.run(shard)

    def close(self) -> WorkerReport:
        shutil.rmtree(self.folder, ignore_errors=True)
        cache = self.writer.compositor.assets.cache_stats
        return WorkerReport(cache, _own_cpu_s(), self.ready)


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise OptionalDependencyError("ray", "ray", "--executor ray") from exc
    return ray


class RayExecutor(Executor):
    name = "ray"

    def __init__(self, address: str | None = None) -> None:
        super().__init__()
        self.start_method = "ray"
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
            # "local": a new instance even where `ray start` left a cluster record or
            # RAY_ADDRESS is set (None would connect there, or fail on num_cpus).
            ray.init(address=self.address or "local", **kwargs)
        try:
            # Shipped once: every actor gets the same object-store copies.
            recipe_ref = ray.put(recipe)
            bundle_ref = ray.put(library_bundle(recipe))
            lists_ref = ray.put(list_recipe_backgrounds(recipe))
            actor_cls = ray.remote(num_cpus=1)(RayShardWorker)
            n = min(workers, len(shards))
            self.workers_started = n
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
                for report in ray.get([a.close.remote() for a in actors]):
                    self.cache.merge(report.cache)
                    self.remote_cpu_s += report.cpu_s
                    self.startup_cpu_s += report.startup_cpu_s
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
        raise RecipeError("a Ray address needs the ray executor", where="ray_address")
    return LocalExecutor()
