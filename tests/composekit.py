"""Code-generated assets for the compositor tests: an asymmetric arrow crop library, flat and
textured backgrounds, and tiny recipes (``from composekit import ...``).

The arrow crop (front along +x, heading 0) has a blue tail block and a red head triangle,
both symmetric about the crop's horizontal centre line, so the heading of a pasted arrow can
be measured from pixels alone: from the blue centroid to the red centroid. Every opaque
pixel has one channel at 255, so ``max channel > 127`` on a black background is exactly the
"alpha above one half" mask, measurable without the compositor.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.images import write_image
from robcompose.recipe import Recipe, parse_recipe

ARROW_W, ARROW_H = 120, 40
RED = (0, 0, 255)
BLUE = (255, 0, 0)


def arrow_crop(w: int = ARROW_W, h: int = ARROW_H) -> np.ndarray:
    """BGRA ``(h, w, 4)``: blue tail block (left), white shaft, red head triangle (right),
    anti-aliased edges by 4x supersampling."""
    ss = 4
    big = np.zeros((h * ss, w * ss, 4), np.uint8)
    cy = h * ss / 2
    # Tail block: x in [0, 0.3w), full height.
    cv2.rectangle(big, (0, 0), (int(0.3 * w * ss) - 1, h * ss - 1), (*BLUE, 255), -1)
    # Shaft: x in [0.3w, 0.6w), middle third of the height.
    cv2.rectangle(
        big,
        (int(0.3 * w * ss), int(h * ss / 3)),
        (int(0.6 * w * ss) - 1, int(2 * h * ss / 3) - 1),
        (255, 255, 255, 255),
        -1,
    )
    head = np.array(
        [[int(0.6 * w * ss), 0], [w * ss - 1, int(cy)], [int(0.6 * w * ss), h * ss - 1]]
    )
    cv2.fillConvexPoly(big, head, (*RED, 255), cv2.LINE_AA)
    small = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(small)


def disc_crop(d: int, colour: tuple[int, int, int]) -> np.ndarray:
    out = np.zeros((d, d, 4), np.uint8)
    cv2.circle(out, (d // 2, d // 2), d // 2 - 1, (*colour, 255), -1)
    return out


def make_library(root: Path, spec: dict[str, dict[str, int]] | None = None) -> Path:
    """A crop library at ``root``: by default type ``arrow`` with identities ``a``/``b``
    (two crops each, tags light=bright/dim) and type ``disc`` with identities ``x``/``y``/
    ``z`` (one crop each). ``spec``: type -> identity -> number of crops (arrows)."""
    lib = CropLibrary.open(root, create=True)
    crops = []
    plan = {"arrow": {"a": 2, "b": 2}, "disc": {"x": 1, "y": 1, "z": 1}} if spec is None else spec
    colours = [(0, 200, 0), (0, 200, 200), (200, 0, 200)]
    for t, idents in plan.items():
        for k, (ident, n) in enumerate(idents.items()):
            for j in range(n):
                rgba = disc_crop(30, colours[k % 3]) if t == "disc" else arrow_crop()
                crops.append(
                    NewCrop(
                        rgba=rgba,
                        robot_type=t,
                        identity=ident,
                        method="manual",
                        source_frame=f"test/{t}_{ident}_{j}.png",
                        source_box=(0.0, 0.0, float(rgba.shape[1]), float(rgba.shape[0])),
                        source_heading_deg=0.0,
                        tags={"light": "bright" if j % 2 == 0 else "dim"},
                    )
                )
    lib.add(crops)
    return root


def make_backgrounds(
    root: Path, kind: str = "black", n: int = 2, size: tuple[int, int] = (200, 150)
) -> Path:
    """``n`` backgrounds of ``size`` (w, h): ``black`` or ``noise`` (seeded texture)."""
    root.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        if kind == "black":
            image = np.zeros((size[1], size[0], 3), np.uint8)
        else:
            rng = np.random.default_rng(np.random.SeedSequence(1234, spawn_key=(i,)))
            image = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        write_image(root / f"bg_{i}.png", image)
    return root


def base_recipe(tmp: Path, **overrides: Any) -> dict[str, Any]:
    """A tiny recipe dict over assets made under ``tmp`` (created when missing)."""
    if not (tmp / "lib").exists():
        make_library(tmp / "lib")
    if not (tmp / "bg_black").exists():
        make_backgrounds(tmp / "bg_black", "black", 2)
        make_backgrounds(tmp / "bg_noise", "noise", 3, (260, 190))
    data: dict[str, Any] = {
        "seed": 5,
        "count": 12,
        "image_size": [160, 120],
        "library": "lib",
        "backgrounds": [
            {"name": "black", "path": "bg_black", "weight": 1},
            {"name": "noise", "path": "bg_noise", "weight": 1},
        ],
        "robots_per_image": [1, 3],
        "robot_types": {"arrow": {"size_px": [40, 60]}, "disc": {"size_px": [14, 20]}},
        "splits": {"train": 0.75, "val": 0.25},
        "image_format": "png",
    }
    data.update(overrides)
    return data


def write_recipe(tmp: Path, data: dict[str, Any], name: str = "recipe.yaml") -> Path:
    path = tmp / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def recipe_from(tmp: Path, data: dict[str, Any]) -> Recipe:
    from robcompose.recipe import resolve_paths

    return resolve_paths(parse_recipe(data), tmp)
