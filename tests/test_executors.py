"""The local executor's worker processes (forked where safe, else spawned): the same bytes
either way, every worker waited for (none left alive, its CPU in ``RUSAGE_CHILDREN`` and
in the run's stats), a dead worker reported in one line, not a hang; the background
cache's counts; the run summary line."""

from __future__ import annotations

import os
import resource
import signal
import threading
from pathlib import Path

import pytest
from composekit import base_recipe, recipe_from, write_recipe

import robcompose.shards
from robcompose.cli import main
from robcompose.compose.assets import Assets
from robcompose.errors import OutputError
from robcompose.executors import fork_is_safe
from robcompose.pipeline import generate, partial_dir
from robcompose.recipe import Recipe


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _children_cpu() -> float:
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return kids.ru_utime + kids.ru_stime


def _live_children() -> list[int]:
    """Processes whose parent is this one, from /proc (whatever started them)."""
    me = str(os.getpid())
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = f.read().rsplit(")", 1)[1].split()[1]
            except OSError:
                continue
            if ppid == me:
                out.append(int(d))
    return out


pytestmark = pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc (Linux)")


@pytest.fixture(scope="module")
def recipe(tmp_path_factory: pytest.TempPathFactory) -> Recipe:
    tmp = tmp_path_factory.mktemp("exec")
    return recipe_from(tmp, base_recipe(tmp, count=10))


@pytest.fixture(scope="module")
def one_worker(recipe: Recipe, tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    out = tmp_path_factory.mktemp("one") / "ds"
    result = generate(recipe, out, workers=1, progress=False)
    assert result.stats is not None
    assert result.stats.start_method == "in-process"
    return _tree(out)


def test_forked_workers_are_waited_for_and_counted(
    recipe: Recipe, one_worker: dict[str, bytes], tmp_path: Path
) -> None:
    assert fork_is_safe()  # only the main thread (and tqdm's monitor) here
    before = _children_cpu()
    result = generate(recipe, tmp_path / "ds", workers=2, progress=False, shard_size=2)
    after = _children_cpu()
    stats = result.stats
    assert stats is not None
    assert (stats.start_method, stats.workers, stats.images) == ("fork", 2, 10)
    assert _live_children() == []  # no worker, no forkserver left running
    assert after > before  # the workers' CPU reached RUSAGE_CHILDREN: they were waited for
    assert stats.cpu_s >= after - before
    # Two background sources of 2 and 3 files for 10 images: preloaded in the parent, so
    # every worker lookup hits.
    assert (stats.cache.hits, stats.cache.misses) == (10, 0)
    assert _tree(tmp_path / "ds") == one_worker


@pytest.mark.slow
def test_spawned_when_a_thread_runs(
    recipe: Recipe, one_worker: dict[str, bytes], tmp_path: Path
) -> None:
    """Another thread running (a lock it holds would stay locked in a forked child): the
    workers are spawned instead; same bytes, all waited for."""
    stop = threading.Event()
    thread = threading.Thread(target=stop.wait, daemon=True)
    thread.start()
    try:
        assert not fork_is_safe()
        before = _children_cpu()
        result = generate(recipe, tmp_path / "ds", workers=2, progress=False, shard_size=3)
    finally:
        stop.set()
        thread.join()
    assert result.stats is not None
    assert result.stats.start_method == "spawn"
    assert _live_children() == []
    assert _children_cpu() > before
    assert _tree(tmp_path / "ds") == one_worker


def test_a_killed_worker_is_one_error_not_a_hang(
    recipe: Recipe, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A worker killed mid-run (SIGKILL, as the OOM killer does): an OutputError naming the
    partial run, the other worker stopped, and the partial run kept for --resume."""
    real_run = robcompose.shards.ShardWriter.run

    def run(self: robcompose.shards.ShardWriter, shard: robcompose.shards.ShardSpec) -> int:
        if shard.number == 2:
            os.kill(os.getpid(), signal.SIGKILL)
        return real_run(self, shard)

    # Forked workers inherit the patched method.
    monkeypatch.setattr(robcompose.shards.ShardWriter, "run", run)
    out = tmp_path / "ds"
    with pytest.raises(OutputError, match=r"worker process \d+ died \(exit code -9\)"):
        generate(recipe, out, workers=2, progress=False, shard_size=2)
    assert _live_children() == []
    assert partial_dir(out).is_dir()
    assert not out.exists()


def test_worker_error_reaches_the_parent(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """With no background cache the parent preloads nothing: a corrupt background fails in
    a forked worker, and still gives one line naming the file, exit 1, nothing left."""
    data = base_recipe(tmp_path, count=6, backgrounds=[{"name": "noise", "path": "bg_noise"}])
    path = write_recipe(tmp_path, data)
    for bg in (tmp_path / "bg_noise").iterdir():
        raw = bytearray(bg.read_bytes())
        raw[100:-100] = bytes(len(raw) - 200)  # header and end marker intact, data zeroed
        bg.write_bytes(bytes(raw))
    out = tmp_path / "out" / "ds"
    argv = ["generate", str(path), "--out", str(out), "--workers", "2", "--no-progress"]
    assert main([*argv, "--background-cache", "0"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith("error: ")
    assert "bg_noise/bg_" in err
    assert list((tmp_path / "out").iterdir()) == []
    assert _live_children() == []


def test_background_cache_counts_and_budget(tmp_path: Path) -> None:
    """Counts from the lookups themselves: the 2 black backgrounds of 160x120 (56 KiB
    decoded each) drawn in turn over 6 images: 2 decodes then 4 hits with room for both;
    with a budget of one frame, alternate draws evict each other (no hit)."""
    data = base_recipe(tmp_path, backgrounds=[{"name": "black", "path": "bg_black"}])
    recipe = recipe_from(tmp_path, data)
    frame = 160 * 120 * 3
    for budget, hits, peak in ((2 * frame, 4, 2 * frame), (frame, 0, frame), (0, 0, 0)):
        assets = Assets(recipe, background_budget=budget)
        names = [assets.backgrounds["black"].name(i % 2) for i in range(6)]
        for name in names:
            assets.background_frame("black", name, 0.5, 0.5)
        stats = assets.cache_stats
        assert (stats.hits, stats.misses, stats.peak_bytes) == (hits, 6 - hits, peak)
    # The recipe key sets the default budget, in MiB.
    small = recipe.model_copy(update={"background_cache_mb": 0.1})
    assert Assets(small)._bg_budget == int(0.1 * 2**20)


def test_summary_line_and_cache_setting_not_recorded(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The summary reports images/s, CPU-s per image and the cache; the budget changes no
    byte of the dataset (it is not in the manifest) and a resume may change it."""
    path = write_recipe(tmp_path, base_recipe(tmp_path, count=8))  # 8 draws of 5 files
    outs = []
    for k, budget in enumerate(("0", "64")):
        out = tmp_path / f"ds{k}"
        argv = ["generate", str(path), "--out", str(out), "--workers", "1", "--no-progress"]
        assert main([*argv, "--background-cache", budget]) == 0
        outs.append(out)
    lines = capsys.readouterr().out.splitlines()
    summaries = [line for line in lines if "CPU-s per image" in line]
    assert len(summaries) == 2
    assert summaries[0].startswith("8 images in ")
    assert "images/s" in summaries[0]
    assert "background cache 0% hits of 8, 0 MiB peak" in summaries[0]
    assert "background cache 0% hits" not in summaries[1]
    assert _tree(outs[0]) == _tree(outs[1])
    assert b"background_cache" not in (outs[0] / "manifest.json").read_bytes()
