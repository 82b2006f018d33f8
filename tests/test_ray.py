"""The Ray executor: a local Ray instance (2 worker CPUs, loopback only) started in the
test gives a dataset byte-identical to the local executor's. Skips without ray
(``pip install 'robcompose[ray]'``)."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from composekit import base_recipe, recipe_from, write_recipe

from robcompose.cli import main
from robcompose.pipeline import generate

ray = pytest.importorskip("ray")


def hashes(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.mark.slow
def test_cli_starts_and_stops_its_own_local_ray(tmp_path: Path) -> None:
    """Without a running Ray, ``--executor ray`` starts a local instance (2 CPUs, loopback)
    for the run and shuts it down; the dataset equals the local executor's."""
    assert not ray.is_initialized()
    path = write_recipe(tmp_path, base_recipe(tmp_path, count=5))
    for name, executor in (("local", "local"), ("ray", "ray")):
        argv = ["generate", str(path), "--out", str(tmp_path / name), "--workers", "2"]
        assert main([*argv, "--executor", executor, "--no-progress"]) == 0
    assert not ray.is_initialized()
    assert hashes(tmp_path / "ray") == hashes(tmp_path / "local")


@pytest.fixture(scope="module")
def local_ray() -> Iterator[Any]:
    ray.init(
        address="local",  # a new instance, whatever cluster `ray start` may have recorded
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        _node_ip_address="127.0.0.1",  # loopback only
    )
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_executor_equals_local(local_ray: Any, tmp_path: Path) -> None:
    data = base_recipe(tmp_path, count=9, exports=["coco", "tfrecord", "yolo"])
    recipe = recipe_from(tmp_path, data)
    generate(recipe, tmp_path / "local", workers=1, progress=False)
    result = generate(
        recipe, tmp_path / "ray", workers=2, progress=False, executor="ray", shard_size=2
    )
    assert result.shards_run == 5
    assert hashes(tmp_path / "ray") == hashes(tmp_path / "local")


@pytest.mark.slow
def test_recipe_executor_key_and_worker_errors(
    local_ray: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """``executor: ray`` in the recipe; a background that fails only when a Ray worker
    decodes it still gives one line naming the file, and nothing is left behind."""
    data = base_recipe(
        tmp_path, count=4, executor="ray", backgrounds=[{"name": "noise", "path": "bg_noise"}]
    )
    path = write_recipe(tmp_path, data)
    for bg in (tmp_path / "bg_noise").iterdir():
        raw = bytearray(bg.read_bytes())
        raw[100:-100] = bytes(len(raw) - 200)  # header and end marker intact, data zeroed
        bg.write_bytes(bytes(raw))
    out = tmp_path / "out" / "ds"
    code = main(["generate", str(path), "--out", str(out), "--workers", "2", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.count("\n") == 1, err
    assert "bg_noise/bg_" in err
    assert not (tmp_path / "out").exists() or list((tmp_path / "out").iterdir()) == []


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_running_cluster_via_ray_address(tmp_path: Path) -> None:
    """A Ray cluster started apart (``ray start --head``, as a user would), then
    ``generate --executor ray --ray-address``: the run connects (no instance started for
    it) and gives the local executor's bytes. The cluster is this test's own (its own
    port and temp folder, stopped by its process, never ``ray stop``)."""
    import os
    import signal
    import subprocess
    import sys
    import tempfile

    port = _free_port()
    temp = tempfile.mkdtemp(prefix="rc-ray-", dir="/tmp")  # short: Ray's socket paths
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    ray_bin = Path(sys.executable).with_name("ray")
    argv = [str(ray_bin), "start", "--head", "--block", f"--port={port}", "--num-cpus=2"]
    argv += ["--include-dashboard=false", "--node-ip-address=127.0.0.1", f"--temp-dir={temp}"]
    head = subprocess.Popen(
        [*argv, "--disable-usage-stats"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        start_new_session=True,  # its own process group: stopped as a whole below
    )
    try:
        assert head.stdout is not None
        for line in head.stdout:  # until the runtime is up (or the command ends)
            if "Ray runtime started" in line:
                break
        assert head.poll() is None, "ray start --head failed"
        path = write_recipe(tmp_path, base_recipe(tmp_path, count=6, exports=["coco", "yolo"]))
        cli = [sys.executable, "-m", "robcompose.cli", "generate", str(path), "--workers", "2"]
        for name, extra in (
            ("local", []),
            ("ray", ["--executor", "ray", "--ray-address", f"127.0.0.1:{port}"]),
        ):
            run = subprocess.run(
                [*cli, "--out", str(tmp_path / name), "--no-progress", *extra],
                capture_output=True,
                text=True,
                env=env,
                check=False,
            )
            assert run.returncode == 0, run.stderr
        assert "Connecting to existing Ray cluster" in run.stderr
        assert "(2 workers, ray," in run.stdout
        assert hashes(tmp_path / "ray") == hashes(tmp_path / "local")
    finally:
        os.killpg(head.pid, signal.SIGTERM)  # --block: it stops the processes it started
        try:
            head.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()
