"""Composites against real frames of the user's camera (``robcompose report --real``).

Per frame, and per robot region where boxes are known, four image statistics:

- ``brightness``: mean luma (OpenCV BGR -> grey, 0..255);
- ``contrast``: RMS contrast, the standard deviation of luma;
- ``saturation``: mean HSV saturation (0..255), and ``colour_a`` / ``colour_b``: mean CIE
  a* and b* (OpenCV's 8-bit Lab, 128 = neutral) for the colour cast;
- ``sharpness``: variance of the Laplacian of luma (the usual focus measure; a pasted crop
  that was recorded sharper than the frame it lands in raises it).

Real frames of another size than the composites are resized to the composite size first
(so sharpness compares like with like) and that is reported. Robot size is the box's
longest side in composite pixels, compared per robot type where the real COCO file's
category names are the dataset's types (a median over several types jumps between them),
else over all robots. A statistic **disagrees** when the composites' median lies outside
the real frames' 10-90 % range; a robot size when the median ratio is outside
[1 / SCALE_RATIO, SCALE_RATIO].
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm import tqdm

from robcompose.errors import InputError
from robcompose.images import Image, read_image
from robcompose.report.stream import iter_array, open_json

STATS = ("brightness", "contrast", "saturation", "colour_a", "colour_b", "sharpness")
IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}
MAX_FRAMES = 200
"""Frames measured per side (evenly spread), which bounds the time of a report."""
SCALE_RATIO = 1.25
Box = tuple[float, float, float, float]
Labelled = tuple[str, Box]
"""A robot box ``[x, y, w, h]`` (frame px) with its category name ("" when unknown)."""


def image_stats(bgr: Image) -> dict[str, float]:
    """The statistics of :data:`STATS` of a BGR uint8 image ``(h, w, 3)``."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    hsv = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)
    lab = cv2.cvtColor(bgr, cv2.COLOR_BGR2LAB)
    lap = cv2.Laplacian(grey, cv2.CV_64F)
    return {
        "brightness": float(grey.mean()),
        "contrast": float(grey.std()),
        "saturation": float(hsv[..., 1].mean()),
        "colour_a": float(lab[..., 1].mean()),
        "colour_b": float(lab[..., 2].mean()),
        "sharpness": float(lap.var()),
    }


@dataclass
class Side:
    """Measurements of one side (composites or real): per statistic, the frame values and
    the robot-region values; robot sizes (longest box side, composite px)."""

    frames: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in STATS})
    robots: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in STATS})
    sizes: dict[str, list[float]] = field(default_factory=dict)
    n_frames: int = 0
    resized_from: set[tuple[int, int]] = field(default_factory=set)

    def measure(self, bgr: Image, boxes: Sequence[Labelled], size: tuple[int, int] | None) -> None:
        """Add one frame (BGR) and its labelled robot boxes; with
        ``size`` (w, h) the frame and boxes are first resized to it."""
        h0, w0 = bgr.shape[:2]
        sx = sy = 1.0
        if size is not None and (w0, h0) != size:
            self.resized_from.add((w0, h0))
            bgr = np.asarray(cv2.resize(bgr, size, interpolation=cv2.INTER_AREA), np.uint8)
            sx, sy = size[0] / w0, size[1] / h0
        self.n_frames += 1
        for k, v in image_stats(bgr).items():
            self.frames[k].append(v)
        H, W = bgr.shape[:2]
        for name, (x, y, w, h) in boxes:
            x0, y0 = max(0, math.floor(x * sx)), max(0, math.floor(y * sy))
            x1, y1 = min(W, math.ceil((x + w) * sx)), min(H, math.ceil((y + h) * sy))
            if x1 - x0 < 3 or y1 - y0 < 3:
                continue
            self.sizes.setdefault(name, []).append(max(w * sx, h * sy))
            for k, v in image_stats(bgr[y0:y1, x0:x1]).items():
                self.robots[k].append(v)


def _pick(n: int, k: int) -> list[int]:
    return sorted({round(v) for v in np.linspace(0, n - 1, min(n, k))}) if n else []


def real_sources(path: Path) -> list[tuple[Path, list[Labelled]]]:
    """Frames (and boxes, when ``path`` is a COCO JSON) of ``--real``: a folder of images
    (sorted by name), one image file, or a COCO JSON whose ``file_name`` entries are
    relative to the JSON's folder, its ``images/`` folder or the folder above's
    ``images/``. Up to :data:`MAX_FRAMES`, evenly spread."""
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise InputError("no image files in the --real folder", where=path)
        return [(files[i], []) for i in _pick(len(files), MAX_FRAMES)]
    if path.suffix.lower() in IMAGE_SUFFIXES:
        if not path.is_file():
            raise InputError("file not found", where=path)
        return [(path, [])]
    if path.suffix.lower() != ".json":
        raise InputError("--real takes a folder of frames, an image or a COCO .json", where=path)
    with open_json(path) as f:
        images = [im for im in iter_array(f, "images", where=path)]
    if not images:
        raise InputError("the COCO file has no images", where=path)
    try:
        chosen = {
            int(images[i]["id"]): str(images[i]["file_name"])
            for i in _pick(len(images), MAX_FRAMES)
        }
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad image record: {exc!r}", where=path) from exc
    boxes: dict[int, list[Labelled]] = {i: [] for i in chosen}
    with open_json(path) as f:
        try:
            names = {int(c["id"]): str(c["name"]) for c in iter_array(f, "categories", where=path)}
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"bad category record: {exc!r}", where=path) from exc
    with open_json(path) as f:
        for ann in iter_array(f, "annotations", where=path):
            try:
                iid = int(ann["image_id"])
                if iid in boxes and not ann.get("iscrowd", 0):
                    x, y, w, h = (float(v) for v in ann["bbox"])
                    boxes[iid].append(
                        (names.get(int(ann.get("category_id", -1)), ""), (x, y, w, h))
                    )
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(f"bad annotation record: {exc!r}", where=path) from exc
    roots = [path.parent, path.parent / "images", path.parent.parent / "images"]
    if path.stem.startswith("instances_"):
        # A COCO pair in the 2017 layout: annotations/instances_<split>.json with its frames
        # in images/<split>/ (robcompose's own datasets) or <split>/ (train2017/).
        split = path.stem[len("instances_") :]
        roots += [path.parent.parent / "images" / split, path.parent.parent / split]
    out = []
    for iid, name in chosen.items():
        found = next((r / name for r in roots if (r / name).is_file()), None)
        if found is None:
            raise InputError(
                f"image {name!r} of the COCO file not found beside it or in images/", where=path
            )
        out.append((found, boxes[iid]))
    return out


def _summary(values: Sequence[float]) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "p10": None, "p50": None, "p90": None}
    v = np.asarray(values, np.float64)
    p10, p50, p90 = (float(x) for x in np.percentile(v, [10, 50, 90]))
    return {"n": int(v.size), "p10": round(p10, 3), "p50": round(p50, 3), "p90": round(p90, 3)}


def compare(composites: Side, real: Side) -> dict[str, Any]:
    """Summaries of both sides and the disagreements, one sentence each."""
    flags: list[str] = []
    out: dict[str, Any] = {"frames": {}, "robots": {}}
    for where, c_all, r_all in (
        ("frames", composites.frames, real.frames),
        ("robots", composites.robots, real.robots),
    ):
        for k in STATS:
            c, r = _summary(c_all[k]), _summary(r_all[k])
            out[where][k] = {"composites": c, "real": r}
            if not c["n"] or not r["n"]:
                continue
            cm, lo, hi = float(c["p50"] or 0), float(r["p10"] or 0), float(r["p90"] or 0)
            if cm > hi or cm < lo:
                side = "above" if cm > hi else "below"
                what = {"sharpness": "sharper" if cm > hi else "blurrier"}.get(k)
                lead = (
                    f"{where}: composites are {what} than the camera"
                    if what
                    else f"{where}: composite {k} is {side} the real range"
                )
                flags.append(f"{lead}: median {k} {cm:.1f} vs real 10-90 % [{lo:.1f}, {hi:.1f}]")
    common = sorted(set(composites.sizes) & set(real.sizes) - {""})
    pairs = {t: (composites.sizes[t], real.sizes[t]) for t in common} or {
        "all": (all_sizes(composites), all_sizes(real))
    }
    out["robot_size_px"] = {}
    for t, (cs, rs) in pairs.items():
        c, r = _summary(cs), _summary(rs)
        row: dict[str, Any] = {"composites": c, "real": r}
        out["robot_size_px"][t] = row
        if not (c["n"] and r["n"] and r["p50"]):
            continue
        ratio = float(c["p50"]) / float(r["p50"])  # type: ignore[arg-type]
        row["ratio"] = round(ratio, 3)
        if not 1 / SCALE_RATIO <= ratio <= SCALE_RATIO:
            flags.append(
                f"robots at the wrong scale ({t}): median longest box side {c['p50']:.0f} px "
                f"in composites vs {r['p50']:.0f} px in real frames ({ratio:.2f}x)"
            )
    if real.resized_from:
        sizes = ", ".join(f"{w}x{h}" for w, h in sorted(real.resized_from))
        flags.append(f"real frames are {sizes}, not the composites' size: resized to compare")
    out["flags"] = flags
    return out


def all_sizes(side: Side) -> list[float]:
    """Every robot size of a side, whatever its type."""
    return [v for vs in side.sizes.values() for v in vs]


def measure(
    items: Sequence[tuple[Path, Sequence[Labelled]]],
    size: tuple[int, int] | None,
    desc: str,
    progress: bool,
) -> Side:
    """Measure frames (paths) with their boxes; bad files fail with the file named."""
    side = Side()
    for path, boxes in tqdm(items, desc=desc, disable=not progress, leave=False):
        side.measure(read_image(path), boxes, size)
    return side
