"""Sharded, resumable generation: a run killed (SIGKILL) at several points and resumed
ends with every file byte-identical to an uninterrupted run; ``--resume`` refuses another
recipe, seed or version; a full disk or a read-only folder gives one clear line and leaves
a partial run that ``--resume`` completes."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from composekit import base_recipe, write_recipe

from robcompose.cli import main
from robcompose.export.tfrecord import parse_example
from robcompose.pipeline import generate, partial_dir
from robcompose.recipe import load_recipe
from robcompose.shards import RUN_RECORD, sample_from_json

COUNT = 10
SHARD = 3  # shards [0, 3), [3, 6), [6, 9), [9, 10): a short last one


def hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def recipe_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("resume")
    data = base_recipe(tmp, count=COUNT, exports=["coco", "tfrecord", "yolo", "stage2"])
    data["export_options"] = {"tfrecord": {"images_per_shard": 4}}
    return write_recipe(tmp, data)


@pytest.fixture(scope="module")
def clean(recipe_path: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """The uninterrupted run (default shard size: the file hashes must not depend on it)."""
    out = tmp_path_factory.mktemp("clean") / "ds"
    generate(load_recipe(recipe_path), out, workers=1, progress=False)
    return hashes(out)


# The killed run: robcompose generate in a subprocess whose hook SIGKILLs the process at the
# n-th call of a chosen function (inside writing a shard, right after a shard became
# visible, inside the assembly, after the final rename).
DRIVER = textwrap.dedent(
    """
    import os, signal, sys
    import robcompose.pipeline as pipeline
    import robcompose.shards as shards
    import robcompose.export.coco as coco
    from robcompose.cli import main

    where, n = sys.argv[1], int(sys.argv[2])
    calls = [0]

    def killer(fn):
        def wrapped(*args, **kwargs):
            calls[0] += 1
            if where.startswith("after_") and calls[0] == n:
                fn(*args, **kwargs)
                os.kill(os.getpid(), signal.SIGKILL)
            if calls[0] == n:
                os.kill(os.getpid(), signal.SIGKILL)
            return fn(*args, **kwargs)
        return wrapped

    if where == "encode":
        shards.encode_image = killer(shards.encode_image)
    elif where == "after_shard_rename":
        pipeline.os.replace = killer(pipeline.os.replace)
    elif where == "assembly":
        coco.COCOExporter.add = killer(coco.COCOExporter.add)
    elif where == "after_final_rename":
        pipeline.Path.rename = killer(pipeline.Path.rename)
    sys.exit(main(sys.argv[3:]))
    """
)


def _argv(recipe_path: Path, out: Path, *extra: str) -> list[str]:
    return [
        "generate", str(recipe_path), "--out", str(out), "--workers", "1",
        "--shard-size", str(SHARD), "--no-progress", *extra,
    ]  # fmt: skip


def _killed_run(recipe_path: Path, out: Path, where: str, n: int) -> None:
    proc = subprocess.run(
        [sys.executable, "-c", DRIVER, where, str(n), *_argv(recipe_path, out)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr


@pytest.mark.parametrize(
    ("where", "n"),
    [
        ("encode", 1),  # the first image: nothing complete
        ("encode", 5),  # inside shard 1: shard 0 complete, shard 1's temporary folder left
        ("after_shard_rename", 3),  # three shards just complete (run.json's rename is call 1)
        ("assembly", 4),  # all shards complete, the exporters half-way
        ("after_final_rename", 1),  # the dataset in place, the partial folder not yet removed
    ],
)
def test_killed_then_resumed_equals_clean_run(
    recipe_path: Path, clean: dict[str, str], tmp_path: Path, where: str, n: int
) -> None:
    out = tmp_path / "ds"
    _killed_run(recipe_path, out, where, n)
    partial = partial_dir(out)
    assert (partial / RUN_RECORD).is_file()
    if where != "after_final_rename":
        assert not out.exists()  # a killed run never looks like a dataset
    assert main(_argv(recipe_path, out, "--resume")) == 0
    assert hashes(out) == clean
    assert not partial.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_resume_runs_only_missing_shards(recipe_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    _killed_run(recipe_path, out, "encode", 8)  # image 7: shards 0 and 1 complete
    parts = sorted(p.name for p in (partial_dir(out) / "parts").iterdir())
    assert parts[:2] == ["000000", "000001"]
    assert all(".tmp-" in p for p in parts[2:])
    result = generate(
        load_recipe(recipe_path), out, workers=1, progress=False, resume=True, shard_size=99
    )
    assert result.shards_run == 2  # shards 2 and 3; the recorded shard size wins
    assert result.counts.images == COUNT


def test_sigkill_of_a_multi_process_run_from_outside(recipe_path: Path, tmp_path: Path) -> None:
    """A real kill of the whole process group (parent and its 2 workers) mid-run: 120
    one-image shards, killed once two are complete, so the kill lands inside the rendering
    on any machine."""
    n = 120
    clean_out = tmp_path / "clean"
    generate(load_recipe(recipe_path), clean_out, count=n, workers=1, progress=False)
    out = tmp_path / "ds"
    argv = [*_argv(recipe_path, out), "--count", str(n)]
    argv[argv.index("--workers") + 1] = "2"
    argv[argv.index("--shard-size") + 1] = "1"
    code = "import sys; from robcompose.cli import main; sys.exit(main(sys.argv[1:]))"
    proc = subprocess.Popen([sys.executable, "-c", code, *argv], start_new_session=True)
    parts = partial_dir(out) / "parts"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if parts.is_dir() and len([p for p in parts.iterdir() if ".tmp" not in p.name]) >= 2:
            break
        time.sleep(0.002)
    if proc.poll() is not None:
        pytest.fail("the run finished before it could be killed")
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    time.sleep(0.2)
    assert not out.exists()
    done = [p for p in parts.iterdir() if ".tmp" not in p.name]
    assert 2 <= len(done) < n
    assert main([*_argv(recipe_path, out, "--resume"), "--count", str(n)]) == 0
    assert hashes(out) == hashes(clean_out)


# ---- refusals ---------------------------------------------------------------------------------


def test_a_project_moved_as_a_whole_resumes(tmp_path: Path) -> None:
    """Recipe (relative paths), inputs, output and its partial run moved together to another
    folder: --resume continues there and ends equal to a clean run made there; the recorded
    absolute paths no longer match, the paths relative to the output do."""
    first = tmp_path / "first"
    first.mkdir()
    data = base_recipe(first, count=COUNT, exports=["coco", "yolo"])
    _killed_run(write_recipe(first, data), first / "ds", "encode", 5)
    moved = tmp_path / "moved"
    first.rename(moved)
    recipe = moved / "recipe.yaml"
    assert main(_argv(recipe, moved / "ds", "--resume")) == 0
    assert not partial_dir(moved / "ds").exists()
    assert main(_argv(recipe, moved / "clean")) == 0
    assert hashes(moved / "ds") == hashes(moved / "clean")
    # Inputs moved away from an output that stayed: neither record matches, refused.
    _killed_run(recipe, moved / "again", "encode", 5)
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    for name in ("recipe.yaml", "lib", "bg_black", "bg_noise"):
        (moved / name).rename(inputs / name)
    assert main(_argv(inputs / "recipe.yaml", moved / "again", "--resume")) == 1


@pytest.fixture
def interrupted(recipe_path: Path, tmp_path: Path) -> Path:
    out = tmp_path / "ds"
    _killed_run(recipe_path, out, "encode", 5)
    return out


def _one_line_error(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: "), err
    assert err.count("\n") == 1, err
    return err


def test_resume_refuses_another_seed(
    recipe_path: Path, interrupted: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = hashes(partial_dir(interrupted))
    assert main([*_argv(recipe_path, interrupted, "--resume"), "--seed", "9"]) == 1
    err = _one_line_error(capsys)
    assert "seed differs" in err
    assert RUN_RECORD in err
    assert hashes(partial_dir(interrupted)) == before


def test_resume_refuses_another_recipe(
    recipe_path: Path, interrupted: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data: dict[str, Any] = json.loads(json.dumps(load_recipe(recipe_path).model_dump()))
    data["jpeg_quality"] = 80
    other = write_recipe(tmp_path, data, "other.yaml")
    assert main(_argv(other, interrupted, "--resume")) == 1
    err = _one_line_error(capsys)
    assert "recipe differs" in err
    assert "jpeg_quality" in err


def test_resume_refuses_another_version(
    recipe_path: Path, interrupted: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    record = partial_dir(interrupted) / RUN_RECORD
    data = json.loads(record.read_text())
    data["robcompose_version"] = "0.0.1"
    record.write_text(json.dumps(data))
    assert main(_argv(recipe_path, interrupted, "--resume")) == 1
    assert "robcompose version differs" in _one_line_error(capsys)


def test_fresh_run_refuses_an_interrupted_one(
    recipe_path: Path, interrupted: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_argv(recipe_path, interrupted)) == 1
    assert "--resume" in _one_line_error(capsys)
    assert main(_argv(recipe_path, interrupted, "--overwrite")) == 0
    assert not partial_dir(interrupted).exists()


def test_resume_without_a_partial_run(
    recipe_path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_argv(recipe_path, tmp_path / "ds", "--resume")) == 1
    assert "no interrupted run" in _one_line_error(capsys)
    assert list(tmp_path.iterdir()) == []


# ---- disk full and read-only ------------------------------------------------------------------


def test_disk_full_while_writing_a_shard_then_resume(
    recipe_path: Path,
    clean: dict[str, str],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """ENOSPC injected at the 5th frame written (the real one: test below, needs root)."""
    real = Path.write_bytes
    calls = [0]

    def full(self: Path, data: bytes) -> int:
        calls[0] += 1
        if calls[0] >= 5:
            raise OSError(errno.ENOSPC, "No space left on device", str(self))
        return real(self, data)

    out = tmp_path / "ds"
    monkeypatch.setattr(Path, "write_bytes", full)
    assert main(_argv(recipe_path, out)) == 1
    err = _one_line_error(capsys)
    assert "No space left on device" in err
    assert "--resume" in err
    assert ".tmp-" in err
    monkeypatch.undo()
    assert not out.exists()
    assert [p.name for p in (partial_dir(out) / "parts").iterdir()] == ["000000"]
    assert main(_argv(recipe_path, out, "--resume")) == 0
    assert hashes(out) == clean


def _mount_tmpfs(where: Path, size: str) -> None:
    where.mkdir()
    proc = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
        capture_output=True,
    )
    if proc.returncode != 0:
        pytest.skip("cannot mount a small tmpfs here (needs root)")


@pytest.fixture
def small_disk(tmp_path: Path) -> Any:
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    mount = tmp_path / "disk"
    _mount_tmpfs(mount, "200k")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_real_disk_full_then_resume(
    recipe_path: Path, clean: dict[str, str], small_disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A 200 KiB tmpfs fills while the frames are written; grown to 64 MiB, --resume ends
    with the clean run's bytes."""
    out = small_disk / "ds"
    assert main(_argv(recipe_path, out)) == 1
    err = _one_line_error(capsys)
    assert "No space left on device" in err
    assert (partial_dir(out) / RUN_RECORD).is_file()
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    assert main(_argv(recipe_path, out, "--resume")) == 0
    assert hashes(out) == clean


def test_read_only_output_folder(
    recipe_path: Path, clean: dict[str, str], small_disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Read-only before the run: nothing written. Read-only after a kill: --resume says so
    and keeps the partial run; writable again, --resume completes it."""
    subprocess.run(["mount", "-o", "remount,size=64m", str(small_disk)], check=True)
    out = small_disk / "ds"
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    assert main(_argv(recipe_path, out)) == 1
    assert "Read-only file system" in _one_line_error(capsys)
    subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True)
    assert list(small_disk.iterdir()) == []
    _killed_run(recipe_path, out, "encode", 5)
    subprocess.run(["mount", "-o", "remount,ro", str(small_disk)], check=True)
    before = hashes(partial_dir(out))
    assert main(_argv(recipe_path, out, "--resume")) == 1
    assert "Read-only file system" in _one_line_error(capsys)
    subprocess.run(["mount", "-o", "remount,rw", str(small_disk)], check=True)
    assert hashes(partial_dir(out)) == before
    assert main(_argv(recipe_path, out, "--resume")) == 0
    assert hashes(out) == clean


def test_shard_lines_round_trip_every_sample_field(recipe_path: Path, tmp_path: Path) -> None:
    """What a shard stores reads back as the samples the assembled COCO files hold, and
    its TFRecord parts are the framed examples of its images in order."""
    from robcompose.export.coco import iter_samples

    out = tmp_path / "ds"
    _killed_run(recipe_path, out, "assembly", 1)  # every shard complete, kept on disk
    lines: list[str] = []
    records: list[dict[str, Any]] = []
    for shard in sorted((partial_dir(out) / "parts").iterdir()):
        shard_lines = (shard / "samples.jsonl").read_text().splitlines()
        lines += shard_lines
        # The TFRecord examples were built in the worker, beside the frames.
        blob = (shard / "tfrecord.parts").read_bytes()
        for line in shard_lines:
            offset, length = sample_from_json(line)[2]["tfrecord"]
            records.append(parse_example(blob[offset + 12 : offset + length - 4]))
    stored = [sample_from_json(line)[0] for line in lines]
    assert [r["image/source_id"] for r in records] == [[str(i + 1).encode()] for i in range(COUNT)]
    assert main(_argv(recipe_path, out, "--resume")) == 0
    assert [s.index for s in stored] == list(range(COUNT))
    assert sum(len(s.instances) for s in stored) > COUNT
    for a, b in zip(stored, iter_samples(out), strict=True):
        assert (a.file_name, a.split, a.background_file) == (
            b.file_name,
            b.split,
            b.background_file,
        )
        for ia, ib in zip(a.instances, b.instances, strict=True):
            assert (ia.bbox, ia.heading_deg, ia.area) == (ib.bbox, ib.heading_deg, ib.area)
            assert ia.segmentation["counts"] == ib.segmentation["counts"]


# ---- executors: options that never change a byte ---------------------------------------------


def test_executor_key_and_shard_size_are_not_part_of_the_dataset(
    recipe_path: Path, clean: dict[str, str], tmp_path: Path
) -> None:
    data = yaml.safe_load(recipe_path.read_text())
    data["executor"] = "ray"
    other = write_recipe(recipe_path.parent, data, "with_executor.yaml")
    out = tmp_path / "ds"
    argv = [*_argv(other, out, "--executor", "local")]
    argv[argv.index("--shard-size") + 1] = "7"
    assert main(argv) == 0
    assert hashes(out) == clean


def test_ray_options_errors(
    recipe_path: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out = tmp_path / "ds"
    assert main([*_argv(recipe_path, out), "--ray-address", "auto"]) == 1
    assert "--ray-address" in _one_line_error(capsys)
    monkeypatch.setitem(sys.modules, "ray", None)  # as if ray were not installed
    assert main([*_argv(recipe_path, out), "--executor", "ray"]) == 1
    assert "pip install 'robcompose[ray]'" in _one_line_error(capsys)
    assert list(tmp_path.iterdir()) == []
