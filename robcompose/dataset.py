"""The dataset on disk, as ``robcompose generate`` writes it: its layout (manifest, images,
annotations), :class:`DatasetInfo`, and reading / writing ``manifest.json``.

Every part that reads or writes a dataset (pipeline, exporters, ``robcompose export``,
training, evaluation, the workbench) takes paths and the manifest from here::

    DATASET/
      manifest.json                        MANIFEST_FORMAT, dataset_info, counts, plans, recipe
      images/<split>/<file_name>           the frames (file_name is the bare ``<id>.<ext>``)
      annotations/instances_<split>.json   COCO, one file per split
"""

from __future__ import annotations

import errno
import json
import os
import shutil
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from robcompose.errors import InputError

MANIFEST_NAME = "manifest.json"
"""The dataset manifest at the dataset root."""
MANIFEST_FORMAT = "robcompose-dataset/1"
"""Value of ``manifest["format"]``: marks a folder as a robcompose dataset."""
ANNOTATIONS_DIR = "annotations"
IMAGES_DIR = "images"


@dataclass(frozen=True)
class DatasetInfo:
    """What every exporter needs to know about the whole dataset before the first sample.

    ``categories`` are robot type names; their COCO / TFRecord / label-map ids are their
    position + 1 (YOLO class ids: position). ``identities`` lists each type's identities in
    a fixed order (stage-2 identity index = position). ``splits`` in recipe order. ``seed``
    is the recipe seed: an exporter that draws (stage-2 jitter) uses
    ``rng.image_rng(seed, sample.index, Stream.EXPORT)``. Stored in ``manifest.json`` under
    ``"dataset_info"`` (:meth:`to_json`), so ``robcompose export`` can rebuild it.
    """

    categories: tuple[str, ...]
    identities: Mapping[str, tuple[str, ...]]
    splits: tuple[str, ...]
    image_width: int
    image_height: int
    seed: int
    image_format: str = "jpg"

    def category_id(self, robot_type: str) -> int:
        """1-based category id of a robot type (COCO, TFRecord, label map)."""
        return self.categories.index(robot_type) + 1

    def to_json(self) -> dict[str, Any]:
        return {
            "categories": list(self.categories),
            "identities": {k: list(v) for k, v in sorted(self.identities.items())},
            "splits": list(self.splits),
            "image_width": self.image_width,
            "image_height": self.image_height,
            "seed": self.seed,
            "image_format": self.image_format,
        }

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DatasetInfo:
        return cls(
            categories=tuple(data["categories"]),
            identities={k: tuple(v) for k, v in data["identities"].items()},
            splits=tuple(data["splits"]),
            image_width=int(data["image_width"]),
            image_height=int(data["image_height"]),
            seed=int(data["seed"]),
            image_format=str(data.get("image_format", "jpg")),
        )


def annotation_file(dataset_root: str | Path, split: str) -> Path:
    """``DATASET/annotations/instances_<split>.json``."""
    return Path(dataset_root) / ANNOTATIONS_DIR / f"instances_{split}.json"


def split_images_dir(dataset_root: str | Path, split: str) -> Path:
    """``DATASET/images/<split>``: the image root of ``annotations/instances_<split>.json``,
    so the two are a standard COCO pair (as COCO 2017's ``train2017/``)."""
    return Path(dataset_root) / IMAGES_DIR / split


def image_path(dataset_root: str | Path, split: str, file_name: str) -> Path:
    """Where the frame of a split's COCO image record lies: ``file_name`` is the bare name
    (``000007.jpg``) in ``DATASET/images/<split>/``."""
    return split_images_dir(dataset_root, split) / file_name


def load_json_object(path: Path) -> dict[str, Any]:
    """A JSON file holding one object; InputError naming the file otherwise."""
    if not path.is_file():
        raise InputError("file not found", where=path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read JSON: {exc}", where=path) from exc
    if not isinstance(data, dict):
        raise InputError("expected a JSON object", where=path)
    return data


def is_dataset(root: str | Path) -> bool:
    """Whether ``root`` holds a robcompose manifest (without parsing it)."""
    return (Path(root) / MANIFEST_NAME).is_file()


def read_manifest(root: str | Path) -> dict[str, Any]:
    """The parsed ``manifest.json`` of a robcompose dataset; :class:`InputError` if ``root``
    is not one (no folder, no manifest, or a manifest of another kind)."""
    path = Path(root)
    if not path.is_dir():
        raise InputError("dataset folder not found", where=path)
    manifest_path = path / MANIFEST_NAME
    if not manifest_path.is_file():
        raise InputError(
            f"not a robcompose dataset (no {MANIFEST_NAME}; make one with robcompose generate)",
            where=path,
        )
    manifest = load_json_object(manifest_path)
    if manifest.get("format") != MANIFEST_FORMAT or "dataset_info" not in manifest:
        raise InputError(
            f"not a robcompose dataset manifest (format {manifest.get('format')!r})",
            where=manifest_path,
        )
    return manifest


def read_dataset_info(root: str | Path) -> DatasetInfo:
    """The :class:`DatasetInfo` of a dataset's manifest; InputError naming the manifest."""
    manifest = read_manifest(root)
    try:
        return DatasetInfo.from_json(manifest["dataset_info"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad dataset_info: {exc!r}", where=Path(root) / MANIFEST_NAME) from exc


def read_plan_record(root: str | Path, index: int) -> dict[str, Any]:
    """The stored plan (JSON) of image ``index`` from a dataset's manifest."""
    for plan in read_manifest(root).get("plans", []):
        if int(plan["index"]) == index:
            return dict(plan)
    raise InputError(f"no image {index} in the manifest", where=Path(root) / MANIFEST_NAME)


def write_manifest(
    root: Path,
    *,
    dataset_info: DatasetInfo,
    counts: Mapping[str, Any],
    recipe: Mapping[str, Any],
    seed: int,
    version: str,
    plan_lines: Iterable[str],
) -> None:
    """Write ``root/manifest.json`` with sorted keys; ``plans`` is written from
    ``plan_lines`` (one image's plan JSON per line, in image order) as they come, so the
    manifest of a million images never sits in memory."""
    head: dict[str, Any] = {
        "counts": dict(counts),
        "dataset_info": dataset_info.to_json(),
        "format": MANIFEST_FORMAT,
    }
    tail: dict[str, Any] = {"recipe": dict(recipe), "robcompose_version": version, "seed": seed}
    with (root / MANIFEST_NAME).open("w", encoding="utf-8") as f:
        f.write(json.dumps(head, sort_keys=True, indent=1)[:-2] + ',\n "plans": [')
        write_array_lines(f, plan_lines, indent="  ")
        f.write("\n ")
        f.write("],\n" + json.dumps(tail, sort_keys=True, indent=1)[2:])
        f.write("\n")


def write_array_lines(out: IO[str], lines: Iterable[str], *, indent: str = "") -> bool:
    """Write JSON values given one per line (JSON-lines, as shards and parts hold them) as
    the body of a JSON array, one value a line after ``indent``, comma-separated, streaming
    (a million records never sit in memory). Returns whether any line was written."""
    first = True
    for line in lines:
        out.write(("\n" if first else ",\n") + indent + line.rstrip("\n"))
        first = False
    return not first


def split_roles(splits: Sequence[str]) -> dict[str, str]:
    """Which split a trainer trains and validates on: ``train`` is the split named
    ``train`` (else the first), ``val`` the split named ``val`` (else the next split, else
    the train split), ``test`` the split named ``test`` when there is one. One rule for
    YOLO's data.yaml and the TF OD API's pipeline.config."""
    train = "train" if "train" in splits else splits[0]
    others = [s for s in splits if s != train]
    roles = {"train": train, "val": "val" if "val" in others else (others[0] if others else train)}
    if "test" in splits:
        roles["test"] = "test"
    return roles


def link_or_copy(src: str | Path, dst: str | Path) -> None:
    """Hard-link ``src`` to ``dst`` (a frame is never re-encoded or duplicated on disk);
    copy the bytes where the file system cannot link (another device, no hard links,
    too many links). Other errors (no space, a missing source) are raised."""
    try:
        os.link(src, dst)
    except OSError as exc:
        if exc.errno not in (errno.EXDEV, errno.EPERM, errno.EMLINK, errno.ENOTSUP):
            raise
        shutil.copyfile(src, dst)
