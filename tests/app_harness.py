"""Helpers of the workbench tests: serve ``robcompose app`` on loopback, make small frames.

The app runs as its own process (``python -m robcompose.cli app``) exactly as a user starts
it; tests talk to it with ``gradio_client`` or a real browser and then check the files it
wrote into the project folder.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
from scenes import RobotSpec, Scene, SceneFrame

from robcompose.crops.library import CropLibrary
from robcompose.geometry import heading_difference, mask_to_box

SIZE = (160, 120)  # frame width, height: small, so the app and the browser stay quick


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def served_app(project: Path, *, timeout_s: float = 90.0) -> Iterator[str]:
    """Start ``robcompose app --project PROJECT`` on a free loopback port; yield its URL.

    The server's output goes to ``PROJECT.log`` (shown in the failure message when it does
    not come up). The process is terminated on exit.
    """
    port = free_port()
    log_path = project.parent / f"{project.name}.log"
    env = {**os.environ, "GRADIO_ANALYTICS_ENABLED": "False", "NO_PROXY": "127.0.0.1,localhost"}
    with open(log_path, "wb") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "robcompose.cli",
                "app",
                "--project",
                str(project),
                "--port",
                str(port),
                "--max-upload-mb",
                "2",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
    url = f"http://127.0.0.1:{port}/"
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"app exited {proc.returncode}:\n{log_path.read_text()}")
            try:
                with urllib.request.urlopen(url + "config", timeout=2) as response:
                    if response.status == 200:
                        break
            except OSError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"app not up after {timeout_s} s:\n{log_path.read_text()}")
            time.sleep(0.3)
        yield url
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def scene() -> Scene:
    return Scene(size=SIZE, seed=3, noise_sigma=1.5, flicker=0.02)


def write_frames(folder: Path, images: list[np.ndarray], stem: str) -> list[Path]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, image in enumerate(images):
        path = folder / f"{stem}_{k:03d}.png"
        cv2.imwrite(str(path), image)
        paths.append(path)
    return paths


def recording(folder: Path) -> dict[str, list[Path]]:
    """Empty-scene frames, a moving sequence (ok, ok, no robot, two robots) and a still
    sequence (the robot in one place, then moved), as PNG files under ``folder``."""
    s = scene()
    rng = np.random.default_rng(np.random.SeedSequence(7))
    empty = s.empty(4, rng)
    moving = [
        s.render([RobotSpec("small", 30.0, (60.0, 50.0))], rng).image,
        s.render([RobotSpec("small", 30.0, (100.0, 70.0))], rng).image,
        s.render([], rng).image,
        s.render(
            [RobotSpec("small", 30.0, (40.0, 40.0)), RobotSpec("small", 200.0, (115.0, 80.0))], rng
        ).image,
    ]
    still = [
        s.render([RobotSpec("small", 120.0, (80.0, 60.0))], rng).image,
        s.render([RobotSpec("small", 120.0, (80.0, 60.0))], rng).image,
        s.render([RobotSpec("small", 120.0, (120.0, 40.0))], rng).image,
    ]
    return {
        "empty": write_frames(folder / "empty", empty, "empty"),
        "moving": write_frames(folder / "moving", moving, "frame"),
        "still": write_frames(folder / "still", still, "still"),
    }


# Three robots of two kinds in each of two 320x240 frames: (type, identity, scene kind,
# heading, centre) per robot, per frame.
MULTI_ROBOTS = (
    (
        ("ball", "red", "small", 30.0, (60.0, 60.0)),
        ("ball", "blue", "small", 200.0, (70.0, 185.0)),
        ("quad", "A", "medium", 60.0, (215.0, 110.0)),
    ),
    (
        ("ball", "red", "small", 100.0, (125.0, 45.0)),
        ("ball", "blue", "small", 300.0, (55.0, 170.0)),
        ("quad", "A", "medium", 330.0, (235.0, 160.0)),
    ),
)


def multi_recording(folder: Path) -> tuple[list[Path], list[Path], list[SceneFrame]]:
    """Four empty 320x240 frames and the two frames of ``MULTI_ROBOTS`` (PNG files under
    ``folder``), with the rendered frames (their truth)."""
    s = Scene(size=(320, 240), seed=5, noise_sigma=1.5, flicker=0.02)
    rng = np.random.default_rng(np.random.SeedSequence(21))
    empty = s.empty(4, rng)
    rendered = [
        s.render([RobotSpec(kind, h, c) for _, _, kind, h, c in robots], rng)
        for robots in MULTI_ROBOTS
    ]
    return (
        write_frames(folder / "empty", empty, "mempty"),
        write_frames(folder / "frames", [r.image for r in rendered], "multi"),
        rendered,
    )


def which_multi_robot(box: list[int], frame: int) -> int:
    """Index in ``MULTI_ROBOTS[frame]`` of the robot whose true centre lies in ``box``
    (``x, y, w, h`` px)."""
    x, y, w, h = box
    inside = [
        j
        for j, (*_, (cx, cy)) in enumerate(MULTI_ROBOTS[frame])
        if x <= cx < x + w and y <= cy < y + h
    ]
    assert len(inside) == 1, (box, frame)
    return inside[0]


def multi_labels_match(
    library: CropLibrary, rendered: list[SceneFrame], exact: set[int]
) -> set[tuple[int, int]]:
    """Every library crop of the ``MULTI_ROBOTS`` frames matched to its scene robot by its
    box: type and identity, heading (exactly for the frames in ``exact``, typed; else within
    3 deg), the box within 2 px of the rendered silhouette's. Returns the (frame, robot)
    pairs found."""
    found = set()
    for record in [*library.select("ball"), *library.select("quad")]:
        f = int(Path(record.source_frame).stem[-1])
        x, y, w, h = record.source_box
        j = which_multi_robot([int(x), int(y), int(w), int(h)], f)
        kind, who, _, heading, _ = MULTI_ROBOTS[f][j]
        assert (record.robot_type, record.identity) == (kind, who), (f, j)
        tolerance = 1e-6 if f in exact else 3.0
        error = heading_difference(record.source_heading_deg, heading)
        assert error < tolerance, (f, j, record.source_heading_deg, heading)
        box = mask_to_box(rendered[f].silhouettes[j])
        assert box is not None
        tx, ty, tw, th = box
        assert max(abs(x - tx), abs(y - ty), abs(x + w - tx - tw), abs(y + h - ty - th)) <= 2
        found.add((f, j))
    return found
