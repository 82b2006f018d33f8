"""COCO detection export (always written) and the reader of a robcompose dataset.

Writes ``DATASET/annotations/instances_<split>.json``, one file per split of
:attr:`DatasetInfo.splits` (empty splits give a valid file with no images):

- ``images``: ``id`` = image index + 1 (unique over all splits), ``file_name`` the bare
  frame name (``000007.jpg``) in ``DATASET/images/<split>/``, so the annotation file and
  that folder are a standard COCO pair (as COCO 2017's ``train2017/``), ``width``,
  ``height``, plus ``background_source`` and ``background_file``.
- ``categories``: ``id`` = position of the robot type in :attr:`DatasetInfo.categories` + 1,
  ``name`` = robot type, ``supercategory`` = ``"robot"``.
- ``annotations``: ``id`` in image order (1-based, unique over all splits), ``bbox``
  ``[x, y, w, h]`` tight around the visible pixels, ``area`` = visible mask pixels,
  ``iscrowd`` 0, ``segmentation`` = the visible mask as compressed RLE (``counts`` a str),
  ``attributes`` = ``{identity, heading_deg, visible_fraction}``, and two robcompose keys:
  ``amodal_bbox`` (the whole pasted crop, clipped to the frame) and ``crop_id``.

Files are streamed: annotations and images go to temporary JSON-lines files while samples
arrive, and are assembled in :meth:`COCOExporter.close`, so memory stays flat in the image
count. Keys are sorted and nothing depends on the clock, so equal input gives equal bytes.
A sample's records (RLE included) are built by :meth:`COCOExporter.shard_part`, in the
generate workers; the parent only numbers the annotations and appends the lines.

:func:`read_dataset` reads such a dataset back (``manifest.json`` + these files) as
:class:`~robcompose.records.Sample` objects, for ``robcompose export`` and the app.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import IO, Any

from robcompose import __version__
from robcompose.dataset import (
    ANNOTATIONS_DIR,
    DatasetInfo,
    annotation_file,
    load_json_object,
    read_dataset_info,
    write_array_lines,
)
from robcompose.errors import InputError
from robcompose.export.base import Exporter
from robcompose.records import Instance, Sample

_ID_PLACEHOLDER = -1
_ID_SLOT = f'"id": {_ID_PLACEHOLDER}, '
"""Where an annotation line built in a worker gets its id (see COCOExporter.shard_part)."""


def _dumps(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, ensure_ascii=False)


def _box(box: tuple[float, float, float, float]) -> list[float]:
    return [float(v) for v in box]


class COCOExporter(Exporter):
    """COCO detection JSON per split, with RLE masks and robcompose attributes."""

    name = "coco"
    folder = ANNOTATIONS_DIR

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._images: dict[str, IO[str]] = {}
        self._annotations: dict[str, IO[str]] = {}
        self._next_annotation_id = 1

    def _part(self, split: str, kind: str) -> Path:
        return self.out_dir / f".instances_{split}.{kind}.jsonl.part"

    def _open(self, split: str) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self._images[split] = self._part(split, "images").open("w", encoding="utf-8")
        self._annotations[split] = self._part(split, "annotations").open("w", encoding="utf-8")

    def add(self, sample: Sample, part: bytes | None = None) -> None:
        """Append the sample's records: ``part`` when a worker built them
        (:meth:`shard_part`), else built here."""
        # Ids are assigned in image order; out-of-order input would break determinism.
        self._accept_in_order(sample)
        if part is None:
            part = self.shard_part(sample)
        if sample.split not in self._images:
            self._open(sample.split)
        # split("\n"), not splitlines(): ensure_ascii=False leaves U+2028 and friends raw.
        image, *annotations = part.decode("utf-8").removesuffix("\n").split("\n")
        self._images[sample.split].write(image + "\n")
        out = self._annotations[sample.split]
        for line in annotations:
            head, _, tail = line.partition(_ID_SLOT)
            out.write(f'{head}"id": {self._next_annotation_id}, {tail}\n')
            self._next_annotation_id += 1

    def add_part(self, sample: Sample, part: bytes) -> None:
        self.add(sample, part)

    def shard_part(self, sample: Sample) -> bytes:
        """The sample's image record and its annotation records, one JSON line each.

        An annotation id counts the annotations of every earlier image, which a worker
        does not know: each annotation line holds :data:`_ID_SLOT` where ``"id": N`` goes
        (sorted keys put ``id`` after ``crop_id``; a JSON string cannot contain the slot,
        its quotes would be escaped), and :meth:`add_part` writes the number in.
        """
        image_id = sample.index + 1
        image = {
            "id": image_id,
            "file_name": sample.file_name,
            "width": sample.width,
            "height": sample.height,
            "background_source": sample.background_source,
            "background_file": sample.background_file,
        }
        lines = [_dumps(image)]
        for inst in sample.instances:
            ann = {
                "id": _ID_PLACEHOLDER,
                "image_id": image_id,
                "category_id": self.info.category_id(inst.robot_type),
                "bbox": _box(inst.bbox),
                "area": int(inst.area),
                "iscrowd": 0,
                "segmentation": {
                    "size": [int(v) for v in inst.segmentation["size"]],
                    "counts": _counts_str(inst.segmentation["counts"]),
                },
                "attributes": {
                    "identity": inst.identity,
                    "heading_deg": float(inst.heading_deg),
                    "visible_fraction": float(inst.visible_fraction),
                },
                "amodal_bbox": _box(inst.amodal_bbox),
                "crop_id": inst.crop_id,
            }
            _realism_attributes(ann["attributes"], inst)  # type: ignore[arg-type]
            line = _dumps(ann)
            if line.count(_ID_SLOT) != 1:  # cannot happen with sorted keys; never guess
                raise ValueError(f"annotation record without one id slot: {line[:80]}")
            lines.append(line)
        return ("\n".join(lines) + "\n").encode("utf-8")

    def close(self) -> None:
        for split in self.info.splits:
            if split not in self._images:
                self._open(split)
            self._images[split].close()
            self._annotations[split].close()
            self._assemble(split)
        self._images.clear()
        self._annotations.clear()

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if exc_type is not None:
            # Aborted run: close the parts; the pipeline discards its temporary folder.
            for f in (*self._images.values(), *self._annotations.values()):
                f.close()
            return
        super().__exit__(exc_type, exc, tb)

    def _assemble(self, split: str) -> None:
        """Write the final JSON from the parts: keys sorted, one record per line."""
        categories = [
            {"id": i + 1, "name": name, "supercategory": "robot"}
            for i, name in enumerate(self.info.categories)
        ]
        info = {
            "description": f"robcompose synthetic dataset, split {split}",
            "version": __version__,
        }
        target = annotation_file(self.dataset_root, split)
        tmp = target.with_name(target.name + ".tmp")
        with tmp.open("w", encoding="utf-8") as f:
            f.write('{"annotations": [')
            _copy_lines(self._part(split, "annotations"), f)
            f.write('], "categories": ' + _dumps(categories) + ', "images": [')
            _copy_lines(self._part(split, "images"), f)
            f.write('], "info": ' + _dumps(info) + ', "licenses": []}\n')
        tmp.replace(target)
        self._part(split, "images").unlink()
        self._part(split, "annotations").unlink()


def _copy_lines(part: Path, out: IO[str]) -> None:
    """Copy a JSON-lines part file into a JSON array body, one record a line."""
    with part.open("r", encoding="utf-8") as f:
        if write_array_lines(out, f):
            out.write("\n")


def _counts_str(counts: str | bytes | Any) -> str:
    if isinstance(counts, bytes):
        return counts.decode("ascii")
    if isinstance(counts, str):
        return counts
    raise ValueError("segmentation counts must be compressed RLE (str or bytes)")


# --------------------------------------------------------------------------------------------
# Reading a dataset back
# --------------------------------------------------------------------------------------------


class SplitSamples:
    """The samples of one split in image order; iterable more than once, parsed lazily."""

    def __init__(self, path: Path, split: str, info: DatasetInfo) -> None:
        self.path = path
        self.split = split
        self.info = info

    def __iter__(self) -> Iterator[Sample]:
        data = load_json_object(self.path)
        try:
            categories = {int(c["id"]): str(c["name"]) for c in data["categories"]}
            by_image: dict[int, list[dict[str, Any]]] = {}
            for ann in data["annotations"]:
                by_image.setdefault(int(ann["image_id"]), []).append(ann)
            images = sorted(data["images"], key=lambda im: int(im["id"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"not a COCO detection file: {exc!r}", where=self.path) from exc
        for image in images:
            anns = sorted(by_image.get(int(image["id"]), []), key=lambda a: int(a["id"]))
            try:
                yield sample_from_coco(image, anns, categories, self.split)
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"bad COCO record of image id {image.get('id')}: {exc!r}", where=self.path
                ) from exc

    def __len__(self) -> int:
        return len(load_json_object(self.path).get("images", []))


def _realism_attributes(attrs: dict[str, Any], inst: Instance) -> None:
    """Add the realism attributes an instance has (none without those options)."""
    if inst.truncated is not None:
        attrs["truncated"] = bool(inst.truncated)
    if inst.floor_position_cm is not None:
        attrs["floor_position_cm"] = [float(v) for v in inst.floor_position_cm]
    if inst.floor_heading_deg is not None:
        attrs["floor_heading_deg"] = float(inst.floor_heading_deg)


def sample_from_coco(
    image: Mapping[str, Any],
    anns: list[dict[str, Any]],
    categories: Mapping[int, str],
    split: str,
) -> Sample:
    """One COCO image record and its annotation records (in id order) as a :class:`Sample`;
    ``categories`` maps category id -> robot type. Raises ``KeyError``/``ValueError`` on
    records that lack robcompose's fields."""
    instances = []
    for ann in anns:
        attrs = ann["attributes"]
        seg = ann["segmentation"]
        instances.append(
            Instance(
                robot_type=categories[int(ann["category_id"])],
                identity=str(attrs["identity"]),
                heading_deg=float(attrs["heading_deg"]),
                bbox=tuple(float(v) for v in ann["bbox"]),  # type: ignore[arg-type]
                amodal_bbox=tuple(  # type: ignore[arg-type]
                    float(v) for v in ann.get("amodal_bbox", ann["bbox"])
                ),
                area=int(ann["area"]),
                segmentation={"size": [int(v) for v in seg["size"]], "counts": seg["counts"]},
                visible_fraction=float(attrs["visible_fraction"]),
                crop_id=str(ann.get("crop_id", "")),
                truncated=None if "truncated" not in attrs else bool(attrs["truncated"]),
                floor_position_cm=(
                    None
                    if "floor_position_cm" not in attrs
                    else tuple(float(v) for v in attrs["floor_position_cm"])  # type: ignore[arg-type]
                ),
                floor_heading_deg=(
                    None if "floor_heading_deg" not in attrs else float(attrs["floor_heading_deg"])
                ),
            )
        )
    file_name = str(image["file_name"])
    if "/" in file_name or "\\" in file_name:
        raise ValueError(
            f"file_name {file_name!r} is not a bare file name (frames lie in images/{split}/; "
            "a dataset of an earlier robcompose: generate it again)"
        )
    return Sample(
        index=int(image["id"]) - 1,
        split=split,
        file_name=file_name,
        width=int(image["width"]),
        height=int(image["height"]),
        background_source=str(image.get("background_source", "")),
        background_file=str(image.get("background_file", "")),
        instances=tuple(instances),
    )


def read_dataset(root: str | Path) -> tuple[DatasetInfo, dict[str, SplitSamples]]:
    """Read a dataset written by ``robcompose generate``.

    Returns its :class:`DatasetInfo` (from ``manifest.json``) and, per split in recipe
    order, the split's samples in image order (re-iterable, parsed from
    ``annotations/instances_<split>.json`` when iterated). Raises :class:`InputError` naming
    the folder or file when ``root`` is not a robcompose dataset or a file is missing/bad.
    """
    path = Path(root)
    info = read_dataset_info(path)
    splits = {}
    for split in info.splits:
        file = annotation_file(path, split)
        if not file.is_file():
            raise InputError("annotation file of the dataset is missing", where=file)
        splits[split] = SplitSamples(file, split, info)
    return info, splits


def iter_samples(root: str | Path) -> Iterator[Sample]:
    """Every sample of the dataset in image order (splits interleaved by index), as the
    pipeline fed them to the exporters. Holds one split's annotation file per split open."""
    _, splits = read_dataset(root)
    yield from heapq.merge(*splits.values(), key=lambda s: s.index)
