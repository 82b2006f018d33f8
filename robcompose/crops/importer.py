"""``crop import``: crops made elsewhere -> library crops (method ``imported``).

Three sources, each read completely (and checked) before anything is written:

- a folder of **RGBA PNG cut-outs** (any tool's export): the alpha is kept exactly as it is,
  soft edges included; colour is set to 0 where alpha is 0 (the library's convention);
- a folder of **image + mask pairs**: ``NAME.png|jpg`` with ``NAME_mask.png`` beside it (or
  ``masks/NAME.png``); the mask's grey level is the alpha (0/1 masks count as 0/255);
- a **COCO instances file** with masks (polygons or RLE: what CVAT, labelme->COCO and Label
  Studio export); the category name is the type, ``attributes`` may give ``identity`` and
  ``heading_deg`` (CVAT's per-shape attributes).

Type, identity and heading come from a CSV (``file,type,identity,heading_deg``; ``file`` is
the cut-out or image file name, or a COCO annotation id), else the COCO attributes, else the
command's options. The heading is the robot's heading in the imported picture (degrees,
counter-clockwise on screen): crops are stored aligned by a rotation of ``-heading`` without
any edge trimming, so for multiples of 90 degrees the stored alpha equals the source's.
Every record keeps its provenance (``format``, ``file``, ``row`` / ``annotation_id``).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.crops.align import rotate_bgra
from robcompose.crops.library import NewCrop
from robcompose.crops.run import MASK_THRESHOLD
from robcompose.crops.sequence import check_heading, csv_rows
from robcompose.errors import InputError
from robcompose.geometry import mask_to_box
from robcompose.images import IMAGE_SUFFIXES, Image, read_image

IMPORT_COLUMNS = ("file", "type", "identity", "heading_deg")


@dataclass(frozen=True)
class ImportLabel:
    """What a CSV row or the options say of one imported crop (None: not said)."""

    robot_type: str | None = None
    identity: str | None = None
    heading_deg: float | None = None
    where: str = ""


def read_import_csv(path: str | Path) -> dict[str, ImportLabel]:
    """Rows of an import CSV: header ``file`` then any of ``type,identity,heading_deg`` (in
    this order); keys are the ``file`` cells. A bad row is an :class:`InputError` naming
    ``file:line``."""
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    out: dict[str, ImportLabel] = {}
    with p.open(newline="", encoding="utf-8") as handle:
        reader = csv.reader(handle)
        header = [h.strip() for h in next(reader, [])]
        rest = header[1:]
        if (
            header[:1] != ["file"]
            or not rest
            or any(c not in IMPORT_COLUMNS[1:] for c in rest)
            or rest != sorted(set(rest), key=IMPORT_COLUMNS.index)
        ):
            raise InputError(
                "the first line must be 'file' and then any of 'type,identity,heading_deg'",
                where=f"{p}:1",
            )
        for where, cells in csv_rows(reader, header, p):
            if not cells["file"]:
                raise InputError("empty file cell", where=where)
            if cells["file"] in out:
                raise InputError(f"a second row for {cells['file']!r}", where=where)
            heading = None
            if cells.get("heading_deg"):
                heading = _heading(cells["heading_deg"], where)
            out[cells["file"]] = ImportLabel(
                cells.get("type") or None, cells.get("identity") or None, heading, where
            )
    return out


def _heading(text: object, where: str) -> float:
    try:
        value = float(text)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"heading {text!r} is not a number", where=where) from None
    if not math.isfinite(value):
        raise InputError(f"heading {text!r} is not finite", where=where)
    return check_heading(value, option=where)


def _resolve(
    key_names: tuple[str, ...],
    labels: Mapping[str, ImportLabel],
    defaults: ImportLabel,
    where: str,
    extra: ImportLabel | None = None,
) -> tuple[str, str, float, str]:
    """Type, identity, heading and the CSV row of one crop: CSV row, else ``extra`` (COCO
    attributes), else the options; a missing one is an error naming ``where``."""
    row = next((labels[k] for k in key_names if k in labels), None)
    sources = [s for s in (row, extra, defaults) if s is not None]
    kind = next((s.robot_type for s in sources if s.robot_type), None)
    who = next((s.identity for s in sources if s.identity), None)
    heading = next((s.heading_deg for s in sources if s.heading_deg is not None), None)
    for value, what in ((kind, "type"), (who, "identity"), (heading, "heading_deg")):
        if value is None:
            raise InputError(
                f"no {what}: give a CSV row with it or the --{what.split('_')[0]} option",
                where=where,
            )
    assert kind is not None
    assert who is not None
    assert heading is not None
    return kind, who, heading, row.where if row is not None else ""


def _crop(
    bgr: Image,
    alpha: Image,
    *,
    kind: str,
    identity: str,
    heading: float,
    source: str,
    provenance: dict[str, str],
    tags: Mapping[str, str],
) -> NewCrop:
    """One imported crop: cut to the alpha's box, colour 0 where alpha is 0, aligned."""
    box = mask_to_box(alpha > 0)
    if box is None:
        raise InputError("alpha / mask is empty: no robot pixel", where=source)
    x, y, w, h = (int(v) for v in box)
    patch = np.dstack([bgr[y : y + h, x : x + w], alpha[y : y + h, x : x + w]]).astype(np.uint8)
    patch[patch[..., 3] == 0, :3] = 0
    aligned = rotate_bgra(np.ascontiguousarray(patch), -heading)
    return NewCrop(
        rgba=aligned,
        robot_type=kind,
        identity=identity,
        method="imported",
        source_frame=source,
        source_box=(float(x), float(y), float(w), float(h)),
        source_heading_deg=heading,
        mask_threshold=MASK_THRESHOLD,
        tags=dict(tags),
        provenance=provenance,
    )


def _mask_for(image: Path) -> Path | None:
    for candidate in (
        image.with_name(f"{image.stem}_mask.png"),
        image.parent / "masks" / f"{image.stem}.png",
    ):
        if candidate.is_file():
            return candidate
    return None


def import_folder(
    folder: str | Path,
    *,
    labels: Mapping[str, ImportLabel] | None = None,
    defaults: ImportLabel | None = None,
    tags: Mapping[str, str] | None = None,
) -> list[NewCrop]:
    """Crops from a folder of RGBA PNG cut-outs and/or image + mask pairs (see the module
    docstring), sorted by file name. Raises :class:`InputError` naming the file or CSV row
    of the first bad one; returns the crops for :meth:`CropLibrary.add`."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError("folder not found", where=root)
    labels = labels or {}
    defaults = defaults or ImportLabel()
    files = sorted(
        p
        for p in root.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.stem.endswith("_mask")
    )
    if not files:
        raise InputError("no images to import (PNG cut-outs or image + NAME_mask.png)", where=root)
    known = {p.name for p in files} | {p.stem for p in files}
    for key, label in labels.items():
        if key not in known:
            raise InputError(f"no file {key!r} in {root}", where=label.where)
    crops = []
    for path in files:
        mask_path = _mask_for(path)
        kind, who, heading, row = _resolve((path.name, path.stem), labels, defaults, str(path))
        provenance = {"file": str(path)} | ({"row": row} if row else {})
        if mask_path is None:
            stored = read_image(path, mode="unchanged")
            if stored.ndim != 3 or stored.shape[2] != 4:
                raise InputError(
                    f"no alpha channel and no mask ({path.stem}_mask.png): not a cut-out",
                    where=path,
                )
            bgr, alpha = stored[..., :3], stored[..., 3]
            provenance["format"] = "rgba"
        else:
            bgr = read_image(path)
            mask = read_image(mask_path, mode="unchanged")
            if mask.ndim == 3:
                mask = mask[..., 3] if mask.shape[2] == 4 else mask.max(axis=2)
            if mask.shape != bgr.shape[:2]:
                raise InputError(
                    f"mask is {mask.shape[1]}x{mask.shape[0]}, the image "
                    f"{bgr.shape[1]}x{bgr.shape[0]}",
                    where=mask_path,
                )
            alpha = (mask.astype(np.uint8) * 255) if int(mask.max()) <= 1 else mask
            provenance |= {"format": "pair", "mask": str(mask_path)}
        crops.append(
            _crop(
                bgr,
                alpha,
                kind=kind,
                identity=who,
                heading=heading,
                source=str(path),
                provenance=provenance,
                tags=tags or {},
            )
        )
    return crops


def import_coco(
    annotations: str | Path,
    *,
    images: str | Path | None = None,
    labels: Mapping[str, ImportLabel] | None = None,
    defaults: ImportLabel | None = None,
    tags: Mapping[str, str] | None = None,
) -> list[NewCrop]:
    """Crops from a COCO instances file: one per non-crowd annotation with a segmentation.

    Images are found under ``images`` (default: the JSON's folder) by their ``file_name``.
    The type is the category name unless a CSV row (keyed by annotation id) or the options
    say otherwise; identity and heading come from the CSV row, the annotation's
    ``attributes`` (``identity``, ``heading_deg`` or ``heading``), or the options.
    """
    from pycocotools import mask as mask_utils

    path = Path(annotations)
    if not path.is_file():
        raise InputError("file not found", where=path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"not a JSON file: {exc}", where=path) from exc
    if not isinstance(data, dict) or not all(
        isinstance(data.get(k), list) for k in ("images", "annotations", "categories")
    ):
        raise InputError("not a COCO instances file (images, annotations, categories)", where=path)
    root = Path(images) if images is not None else path.parent
    labels = labels or {}
    defaults = defaults or ImportLabel()
    try:
        image_info = {int(i["id"]): i for i in data["images"]}
        categories = {int(c["id"]): str(c["name"]) for c in data["categories"]}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad images or categories entry: {exc}", where=path) from exc
    known = {str(a.get("id")) for a in data["annotations"] if isinstance(a, dict)}
    for key, label in labels.items():
        if key not in known:
            raise InputError(f"no annotation with id {key!r} in {path}", where=label.where)
    crops = []
    decoded: dict[int, Image] = {}
    for k, ann in enumerate(data["annotations"]):
        where = f"{path}: annotations[{k}]"
        if not isinstance(ann, dict) or "image_id" not in ann or "id" not in ann:
            raise InputError("annotation needs 'id' and 'image_id'", where=where)
        if ann.get("iscrowd") or not ann.get("segmentation"):
            continue
        info = image_info.get(int(ann["image_id"]))
        if info is None:
            raise InputError(f"image_id {ann['image_id']} is not in 'images'", where=where)
        category = categories.get(int(ann.get("category_id", -1)))
        if category is None:
            raise InputError(f"category_id {ann.get('category_id')} is unknown", where=where)
        attributes = ann.get("attributes") if isinstance(ann.get("attributes"), dict) else {}
        assert isinstance(attributes, dict)
        heading_attr = attributes.get("heading_deg", attributes.get("heading"))
        extra = ImportLabel(
            category,
            str(attributes["identity"]) if attributes.get("identity") not in (None, "") else None,
            _heading(heading_attr, where) if heading_attr not in (None, "") else None,
        )
        kind, who, heading, row = _resolve((str(ann["id"]),), labels, defaults, where, extra)
        image_path = root / str(info.get("file_name", ""))
        if int(ann["image_id"]) not in decoded:
            decoded[int(ann["image_id"])] = read_image(image_path)
        bgr = decoded[int(ann["image_id"])]
        h, w = bgr.shape[:2]
        if (int(info.get("height", h)), int(info.get("width", w))) != (h, w):
            raise InputError(
                f"the file is {w}x{h}, the COCO entry says {info.get('width')}x"
                f"{info.get('height')}",
                where=image_path,
            )
        mask = _coco_mask(mask_utils, ann["segmentation"], h, w, where)
        provenance = {"format": "coco", "file": str(path), "annotation_id": str(ann["id"])}
        crops.append(
            _crop(
                bgr,
                mask.astype(np.uint8) * 255,
                kind=kind,
                identity=who,
                heading=heading,
                source=str(image_path),
                provenance=provenance | ({"row": row} if row else {}),
                tags=tags or {},
            )
        )
    if not crops:
        raise InputError("no annotation with a mask to import", where=path)
    return crops


def _coco_mask(mask_utils: Any, segmentation: Any, h: int, w: int, where: str) -> Image:
    """``(h, w)`` uint8 0/1 mask of a COCO segmentation (polygons, RLE or uncompressed RLE)."""
    try:
        if isinstance(segmentation, list):
            rles = mask_utils.frPyObjects(segmentation, h, w)
            rle = mask_utils.merge(rles)
        elif isinstance(segmentation.get("counts"), list):
            rle = mask_utils.frPyObjects(segmentation, h, w)
        else:
            rle = dict(segmentation)
            if isinstance(rle["counts"], str):
                rle["counts"] = rle["counts"].encode("ascii")
        mask = np.asarray(mask_utils.decode(rle), dtype=np.uint8)
    except (TypeError, ValueError, KeyError, AttributeError, IndexError) as exc:
        raise InputError(f"bad segmentation: {exc}", where=where) from exc
    if mask.shape[:2] != (h, w):
        raise InputError(
            f"segmentation is {mask.shape[1]}x{mask.shape[0]}, not {w}x{h}", where=where
        )
    return mask.reshape(h, w)
