"""Tiny datasets in robcompose's on-disk layouts, drawn in code for the training tests.

Stage 2: square crops of a disc whose colour is the identity (``red`` / ``blue``) with a white
arrow head along the heading. Stage 1: small frames with robots of two types (``disc``: a
filled circle; ``block``: a filled square) whose visible boxes are measured from the mask.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from robcompose.dataset import MANIFEST_FORMAT
from robcompose.geometry import heading_to_bin, heading_to_vector, mask_to_box

IDENTITY_COLOURS = {"red": (40, 40, 220), "blue": (220, 60, 40)}  # BGR


def draw_robot(size: int, identity: str, heading_deg: float, radius: float) -> np.ndarray:
    """BGR ``(size, size, 3)`` crop: coloured disc + white triangle pointing along heading."""
    img = np.full((size, size, 3), 90, np.uint8)
    c = np.array([size / 2.0, size / 2.0])
    cv2.circle(img, (int(c[0]), int(c[1])), int(radius), IDENTITY_COLOURS[identity], -1)
    d = heading_to_vector(heading_deg)
    n = np.array([-d[1], d[0]])
    tip = c + d * radius * 0.95
    base = c - d * radius * 0.1
    tri = np.stack([tip, base + n * radius * 0.45, base - n * radius * 0.45])
    cv2.fillPoly(img, [np.round(tri - 0.5).astype(np.int32)], (255, 255, 255))
    return img


def write_manifest(
    root: Path, *, info: dict[str, Any] | None = None, stage2: dict[str, Any] | None = None
) -> None:
    """Create or update ``root/manifest.json`` as ``robcompose generate`` lays it out:
    ``format``, ``dataset_info`` and the recipe's ``export_options.stage2`` (what the
    training adapters read)."""
    path = root / "manifest.json"
    manifest: dict[str, Any] = json.loads(path.read_text()) if path.is_file() else {}
    manifest["format"] = MANIFEST_FORMAT
    recipe = manifest.setdefault("recipe", {"exports": ["coco"], "export_options": {}})
    if info is not None:
        manifest["dataset_info"] = info
    manifest.setdefault(
        "dataset_info",
        {
            "categories": [],
            "identities": {},
            "splits": [],
            "image_width": 0,
            "image_height": 0,
            "seed": 0,
        },
    )
    if stage2 is not None:
        if "stage2" not in recipe["exports"]:
            recipe["exports"].append("stage2")
        recipe["export_options"]["stage2"] = stage2
    path.write_text(json.dumps(manifest, sort_keys=True))


def make_stage2(
    root: Path,
    *,
    robot_type: str = "sphero",
    counts: dict[str, int] | None = None,
    size: int = 64,
    seed: int = 0,
) -> Path:
    """``root/stage2/<type>/{classes.json, <split>/index.jsonl, <split>/images/*.png}`` and
    the manifest's ``export_options.stage2.size`` (the crops fill their square, no padding)."""
    counts = counts or {"train": 64, "val": 32}
    root.mkdir(parents=True, exist_ok=True)
    write_manifest(root, stage2={"size": size})
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    identities = list(IDENTITY_COLOURS)
    folder = root / "stage2" / robot_type
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "classes.json").write_text(json.dumps(identities))
    for split, n in counts.items():
        (folder / split / "images").mkdir(parents=True, exist_ok=True)
        lines = []
        for i in range(n):
            identity_index = i % len(identities)
            heading = float(rng.uniform(0, 360))
            radius = float(rng.uniform(0.3, 0.42) * size)
            img = draw_robot(size, identities[identity_index], heading, radius)
            file = f"images/{split}_{i:04d}.png"
            cv2.imwrite(str(folder / split / file), img)
            lines.append(
                json.dumps(
                    {
                        "file": file,
                        "identity": identities[identity_index],
                        "identity_index": identity_index,
                        "heading_deg": heading,
                        "heading_bin": int(heading_to_bin(heading)),
                        "image_id": i,
                        "annotation_id": i,
                        "box_xywh": [0, 0, size, size],
                    },
                    sort_keys=True,
                )
            )
        (folder / split / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


def make_coco(
    root: Path,
    *,
    counts: dict[str, int] | None = None,
    width: int = 160,
    height: int = 120,
    seed: int = 0,
) -> Path:
    """``root/manifest.json``, ``root/images/<split>/*.png``, ``root/annotations/*.json``."""
    counts = counts or {"train": 8, "val": 4}
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(1,)))
    categories = ["disc", "block"]
    identities = {"disc": ["red", "blue"], "block": ["red", "blue"]}
    image_id = ann_id = 0
    for split, n in counts.items():
        (root / "images" / split).mkdir(parents=True, exist_ok=True)
        images: list[dict[str, Any]] = []
        anns: list[dict[str, Any]] = []
        for _ in range(n):
            image_id += 1
            frame = np.full((height, width, 3), 70, np.uint8)
            placed: list[tuple[float, float, float]] = []
            for _k in range(int(rng.integers(1, 4))):
                r = float(rng.uniform(9, 14))
                for _try in range(50):
                    cx, cy = rng.uniform(r + 1, width - r - 1), rng.uniform(r + 1, height - r - 1)
                    if all((cx - x) ** 2 + (cy - y) ** 2 > (r + q + 3) ** 2 for x, y, q in placed):
                        break
                else:
                    continue
                placed.append((cx, cy, r))
                cat = int(rng.integers(0, 2))
                ident = identities[categories[cat]][int(rng.integers(0, 2))]
                heading = float(rng.uniform(0, 360))
                mask = np.zeros((height, width), np.uint8)
                if cat == 0:
                    cv2.circle(mask, (int(cx), int(cy)), int(r), 1, -1)
                else:
                    cv2.rectangle(
                        mask, (int(cx - r), int(cy - r)), (int(cx + r), int(cy + r)), 1, -1
                    )
                frame[mask > 0] = IDENTITY_COLOURS[ident]
                tip = np.array([cx, cy]) + heading_to_vector(heading) * r * 0.8
                cv2.line(frame, (int(cx), int(cy)), (int(tip[0]), int(tip[1])), (255, 255, 255), 2)
                box = mask_to_box(mask)
                assert box is not None
                ann_id += 1
                anns.append(
                    {
                        "id": ann_id,
                        "image_id": image_id,
                        "category_id": cat + 1,
                        "bbox": list(box),
                        "area": int(mask.sum()),
                        "iscrowd": 0,
                        "attributes": {
                            "identity": ident,
                            "heading_deg": heading,
                            "visible_fraction": 1.0,
                        },
                    }
                )
            name = f"{image_id:06d}.png"
            cv2.imwrite(str(root / "images" / split / name), frame)
            images.append({"id": image_id, "file_name": name, "width": width, "height": height})
        (root / "annotations").mkdir(parents=True, exist_ok=True)
        coco = {
            "images": images,
            "annotations": anns,
            "categories": [{"id": i + 1, "name": n} for i, n in enumerate(categories)],
        }
        (root / "annotations" / f"instances_{split}.json").write_text(json.dumps(coco))
    info = {
        "categories": categories,
        "identities": identities,
        "splits": list(counts),
        "image_width": width,
        "image_height": height,
        "seed": seed,
        "image_format": "png",
    }
    write_manifest(root, info=info)
    return root
