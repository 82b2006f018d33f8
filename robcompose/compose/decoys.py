"""Decoy objects: COCO instances cut out by their masks into RGBA images, cached on disk.

:func:`open_decoys` reads a COCO instances JSON with pycocotools (polygons, uncompressed
and compressed RLE; crowd regions skipped), keeps the instances that pass the recipe's size,
fill and category filters, and cuts each one from its image into a straight-alpha BGRA PNG
tight around its mask (``alpha = 255`` on the mask, 0 elsewhere). The cut set is cached in
``<cache>/decoys/<key>/`` (key: a hash of the JSON's bytes, the image folder and the
filters), built in a temporary folder and renamed into place, so a second run, or every
worker process, only reads the PNGs it uses.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.compose.functional import premultiply
from robcompose.errors import InputError, RecipeError
from robcompose.images import Image, read_image, write_image
from robcompose.realism import DecoySpec

CACHE_VERSION = 1
DECOY_CATEGORY = "decoy"
"""Category of labelled decoys (``decoys.label``); its identities are COCO category names."""
DECOY_ALPHA_THRESHOLD = 127
"""A pasted decoy covers a pixel where its warped alpha is above this (0..255)."""


@dataclass(frozen=True)
class DecoyRecord:
    """One cached decoy: its id (``<image id>-<annotation id>``), COCO category name, size."""

    id: str
    category: str
    width: int
    height: int


def cut_instance(image: Image, mask: np.ndarray) -> Image | None:
    """Straight BGRA ``(h, w, 4)`` uint8 of ``image`` (BGR) cut tight around ``mask`` (bool,
    image-sized); alpha 255 on the mask, colour zeroed off it. None for an empty mask."""
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return None
    y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
    part = mask[y0:y1, x0:x1]
    out = np.zeros((y1 - y0, x1 - x0, 4), np.uint8)
    out[..., :3] = image[y0:y1, x0:x1] * part[..., None]
    out[..., 3] = part * np.uint8(255)
    return out


def _cache_key(spec: DecoySpec, data: bytes) -> str:
    h = hashlib.sha256()
    h.update(data)
    filters = {
        "v": CACHE_VERSION,
        "images": str(Path(spec.images).resolve()),
        "min_area_px": spec.min_area_px,
        "min_fill": spec.min_fill,
        "skip_cut": spec.skip_cut,
        "categories": spec.categories,
        "exclude": sorted(spec.exclude_categories),
    }
    h.update(json.dumps(filters, sort_keys=True).encode())
    return h.hexdigest()[:20]


def _cache_root() -> Path:
    from robcompose.demo import cache_root

    return cache_root() / "decoys"


def _build(spec: DecoySpec, data: bytes, out: Path, *, where: str) -> None:
    """Cut every kept instance into ``out`` (``<id>.png`` + ``index.json``)."""
    from pycocotools import mask as mask_utils

    try:
        coco = json.loads(data)
        images = {int(im["id"]): im for im in coco["images"]}
        cats = {int(c["id"]): str(c["name"]) for c in coco["categories"]}
        anns = list(coco["annotations"])
    except (ValueError, KeyError, TypeError) as exc:
        raise RecipeError(
            f"not a COCO instances file ({type(exc).__name__}: {exc})",
            where=f"{where}.annotations",
        ) from None
    known = set(cats.values())
    for key, names in (
        ("categories", spec.categories or []),
        ("exclude_categories", spec.exclude_categories),
    ):
        for j, name in enumerate(names):
            if name not in known:
                raise RecipeError(
                    f"no COCO category {name!r} in {spec.annotations}", where=f"{where}.{key}.{j}"
                )
    allow = set(spec.categories) if spec.categories is not None else known
    allow -= set(spec.exclude_categories)
    by_image: dict[int, list[dict[str, Any]]] = {}
    for ann in sorted(anns, key=lambda a: int(a["id"])):
        if ann.get("iscrowd", 0) or cats.get(int(ann["category_id"])) not in allow:
            continue
        by_image.setdefault(int(ann["image_id"]), []).append(ann)
    records = []
    for image_id in sorted(by_image):
        info = images.get(image_id)
        if info is None:
            raise RecipeError(
                f"annotation refers to image id {image_id}, not in images",
                where=f"{where}.annotations",
            )
        h, w = int(info["height"]), int(info["width"])
        picture: Image | None = None
        for ann in by_image[image_id]:
            seg = ann["segmentation"]
            if isinstance(seg, list):
                rle = mask_utils.merge(mask_utils.frPyObjects(seg, h, w))
            elif isinstance(seg, dict) and isinstance(seg.get("counts"), list):
                rle = mask_utils.frPyObjects(seg, h, w)
            else:
                rle = seg
            mask = mask_utils.decode(rle).astype(bool)
            area = int(mask.sum())
            if area < spec.min_area_px:
                continue
            ys, xs = np.nonzero(mask)
            box_area = (ys.max() - ys.min() + 1) * (xs.max() - xs.min() + 1)
            if area < spec.min_fill * box_area:
                continue
            if spec.skip_cut and (
                ys.min() == 0 or xs.min() == 0 or ys.max() == h - 1 or xs.max() == w - 1
            ):
                continue
            if picture is None:
                picture = read_image(Path(spec.images) / str(info["file_name"]))
                if picture.shape[:2] != (h, w):
                    raise InputError(
                        f"image is {picture.shape[1]}x{picture.shape[0]}, annotations say {w}x{h}",
                        where=Path(spec.images) / str(info["file_name"]),
                    )
            cut = cut_instance(picture, mask)
            if cut is None:
                continue
            rec = DecoyRecord(
                f"{image_id}-{int(ann['id'])}",
                cats[int(ann["category_id"])],
                cut.shape[1],
                cut.shape[0],
            )
            write_image(out / f"{rec.id}.png", cut)
            records.append(rec)
    if not records:
        raise RecipeError("no instance passes the decoy filters", where=where)
    index = [[r.id, r.category, r.width, r.height] for r in records]
    (out / "index.json").write_text(json.dumps(index, separators=(",", ":")))


class DecoySet:
    """The cached decoys of one recipe: records in a fixed order, pixels loaded on use and
    kept premultiplied (BGRA uint8)."""

    def __init__(self, folder: Path, records: tuple[DecoyRecord, ...]) -> None:
        self.folder = folder
        self.records = records
        self._category = {r.id: r.category for r in records}
        self._pixels: dict[str, Image] = {}

    def __len__(self) -> int:
        return len(self.records)

    def category(self, decoy_id: str) -> str:
        return self._category[decoy_id]

    def categories(self) -> tuple[str, ...]:
        """The COCO category names of the decoys, sorted."""
        return tuple(sorted(set(self._category.values())))

    def premultiplied(self, decoy_id: str) -> Image:
        got = self._pixels.get(decoy_id)
        if got is None:
            got = premultiply(read_image(self.folder / f"{decoy_id}.png", mode="unchanged"))
            self._pixels[decoy_id] = got
        return got


def open_decoys(spec: DecoySpec, *, where: str = "decoys") -> DecoySet:
    """The spec's decoys, cut and cached on first use. RecipeError/InputError name the
    field or file at fault."""
    path = Path(spec.annotations)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise RecipeError(
            f"cannot read COCO annotations {path}: {exc.strerror}", where=f"{where}.annotations"
        ) from None
    folder = _cache_root() / _cache_key(spec, data)
    if not (folder / "index.json").is_file():
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".build-", dir=folder.parent))
        try:
            _build(spec, data, tmp, where=where)
            with contextlib.suppress(FileExistsError, OSError):
                # Another process may have finished the same cache first: keep theirs.
                os.rename(tmp, folder)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    index = json.loads((folder / "index.json").read_text())
    records = tuple(DecoyRecord(str(i), str(c), int(w), int(h)) for i, c, w, h in index)
    return DecoySet(folder, records)
