"""The crop library: one folder of aligned RGBA PNG crops plus a JSON-lines index.

Layout::

    LIBRARY/
      index.jsonl            one CropRecord per line, sorted by id
      crops/<id>.png         BGRA crops, aligned (front along +x), cut to the robot's box
      ids.json               the next free number of every id stem (written once a crop is
                             removed, so a removed crop's id is never given to another crop)

The croppers only append: :meth:`CropLibrary.add` never touches an existing crop. Changing
or removing crops (``crop align``, ``--replace``) are separate, explicit calls.
"""

from __future__ import annotations

import json
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.errors import LibraryError
from robcompose.images import Image, encode_image, read_image, write_bytes_atomic
from robcompose.records import Box, CropMethod, CropRecord

INDEX_NAME = "index.jsonl"
CROPS_DIR = "crops"
IDS_NAME = "ids.json"
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
_ID = re.compile(r"(.+_)(\d+)")


@dataclass(frozen=True)
class NewCrop:
    """A crop to add: the aligned BGRA pixels and the record fields the library cannot know."""

    rgba: Image
    robot_type: str
    identity: str
    method: CropMethod
    source_frame: str
    source_box: Box
    source_heading_deg: float
    mask_threshold: float | None = None
    tags: Mapping[str, str] = field(default_factory=dict)
    provenance: Mapping[str, str] = field(default_factory=dict)


class CropLibrary:
    """A crop library folder. Construct with :meth:`open` or :func:`load_library`."""

    def __init__(
        self, root: Path, records: Sequence[CropRecord], next_ids: Mapping[str, int] | None = None
    ) -> None:
        self.root = root
        self._records = {r.id: r for r in records}
        # Next free number per id stem, at least one past every id ever given (ids.json).
        self._next: dict[str, int] = dict(next_ids or {})

    # -- opening ---------------------------------------------------------------------------

    @classmethod
    def open(cls, root: str | Path, *, create: bool = False) -> CropLibrary:
        """Open the library at ``root``; with ``create`` an absent folder becomes empty."""
        path = Path(root)
        if not path.exists():
            if not create:
                raise LibraryError("crop library folder not found", where=path)
            return cls(path, [])
        if not path.is_dir():
            raise LibraryError("crop library must be a folder", where=path)
        index = path / INDEX_NAME
        if not index.exists():
            if create and not any(path.iterdir()):
                return cls(path, [])
            if create:
                raise LibraryError(
                    f"folder exists but is not a crop library (no {INDEX_NAME})", where=path
                )
            raise LibraryError(f"not a crop library (no {INDEX_NAME})", where=path)
        return cls(path, list(_read_index(index)), _read_ids(path / IDS_NAME))

    # -- reading ---------------------------------------------------------------------------

    @property
    def records(self) -> tuple[CropRecord, ...]:
        """All records, sorted by id."""
        return tuple(self._records[k] for k in sorted(self._records))

    def __len__(self) -> int:
        return len(self._records)

    def get(self, crop_id: str) -> CropRecord:
        try:
            return self._records[crop_id]
        except KeyError:
            raise LibraryError(f"no crop with id {crop_id!r}", where=self.root) from None

    def path_of(self, record: CropRecord) -> Path:
        return self.root / record.file

    def load_rgba(self, record: CropRecord | str) -> Image:
        """The crop's BGRA pixels, ``(height, width, 4)`` uint8."""
        rec = self.get(record) if isinstance(record, str) else record
        image = read_image(self.path_of(rec), mode="unchanged")
        if image.ndim != 3 or image.shape[2] != 4:
            raise LibraryError("crop is not an RGBA PNG", where=self.path_of(rec))
        return image

    def select(
        self, robot_type: str | None = None, identity: str | None = None
    ) -> tuple[CropRecord, ...]:
        """Records of one type and/or identity, sorted by id."""
        return tuple(
            r
            for r in self.records
            if (robot_type is None or r.robot_type == robot_type)
            and (identity is None or r.identity == identity)
        )

    def summary(self) -> dict[str, Any]:
        """Counts per type, per (type, identity), per tag ``key=value`` and per method."""
        recs = self.records
        return {
            "crops": len(recs),
            "types": dict(sorted(Counter(r.robot_type for r in recs).items())),
            "identities": dict(
                sorted(Counter(f"{r.robot_type}/{r.identity}" for r in recs).items())
            ),
            "methods": dict(sorted(Counter(r.method for r in recs).items())),
            "tags": dict(
                sorted(Counter(f"{k}={v}" for r in recs for k, v in r.tags.items()).items())
            ),
        }

    # -- writing ---------------------------------------------------------------------------

    def add(self, crops: Iterable[NewCrop]) -> list[CropRecord]:
        """Append crops under new ids; existing crops are never touched.

        PNGs are written first, the index last (atomically), so an interrupted call leaves
        at worst unreferenced PNGs, never an index entry without its file.
        """
        new_records: list[CropRecord] = []
        taken = set(self._records)
        encoded: list[tuple[CropRecord, bytes]] = []
        for crop in crops:
            rgba = np.ascontiguousarray(crop.rgba)
            if rgba.ndim != 3 or rgba.shape[2] != 4 or rgba.dtype != np.uint8:
                raise ValueError(f"crop pixels must be (H, W, 4) uint8, got {rgba.shape}")
            crop_id = self._next_id(crop.robot_type, crop.identity, taken)
            taken.add(crop_id)
            record = CropRecord(
                id=crop_id,
                robot_type=crop.robot_type,
                identity=crop.identity,
                method=crop.method,
                file=f"{CROPS_DIR}/{crop_id}.png",
                width=int(rgba.shape[1]),
                height=int(rgba.shape[0]),
                source_frame=crop.source_frame,
                source_box=crop.source_box,
                source_heading_deg=crop.source_heading_deg,
                mask_threshold=crop.mask_threshold,
                tags=crop.tags,
                provenance=crop.provenance,
            )
            encoded.append((record, encode_image(rgba, ".png")))
        for record, data in encoded:
            target = self.path_of(record)
            if target.exists():
                raise LibraryError("refusing to overwrite an existing crop file", where=target)
            write_bytes_atomic(target, data)
            new_records.append(record)
        self._records.update({r.id: r for r in new_records})
        self._remember_ids(r.id for r in new_records)
        if (self.root / IDS_NAME).exists():
            self._write_ids()
        self._write_index()
        return new_records

    def update(self, crop_id: str, rgba: Image | None = None, **changes: Any) -> CropRecord:
        """Replace one crop's pixels and/or record fields (an explicit user correction)."""
        old = self.get(crop_id)
        if rgba is not None:
            changes.setdefault("width", int(rgba.shape[1]))
            changes.setdefault("height", int(rgba.shape[0]))
        new = replace(old, **changes)
        if rgba is not None:
            write_bytes_atomic(self.path_of(new), encode_image(np.ascontiguousarray(rgba), ".png"))
        self._records[crop_id] = new
        self._write_index()
        return new

    def remove(self, crop_ids: Iterable[str]) -> None:
        """Delete crops and their records (only on an explicit user request)."""
        ids = list(crop_ids)
        records = [self.get(i) for i in ids]
        # The ids stay taken: the next-number file is written before any record goes.
        self._remember_ids(self._records)
        self._write_ids()
        for i in ids:
            del self._records[i]
        self._write_index()
        for rec in records:
            self.path_of(rec).unlink(missing_ok=True)

    def _next_id(self, robot_type: str, identity: str, taken: set[str]) -> str:
        stem = f"{_SAFE.sub('-', robot_type)}_{_SAFE.sub('-', identity)}_"
        n = 1 + max(
            (int(t[len(stem) :]) for t in taken if t.startswith(stem) and t[len(stem) :].isdigit()),
            default=-1,
        )
        return f"{stem}{max(n, self._next.get(stem, 0)):05d}"

    def _remember_ids(self, ids: Iterable[str]) -> None:
        """Raise the next free number of each id's stem past that id."""
        for crop_id in ids:
            match = _ID.fullmatch(crop_id)
            if match:
                stem, number = match.group(1), int(match.group(2))
                self._next[stem] = max(self._next.get(stem, 0), number + 1)

    def _write_ids(self) -> None:
        data = json.dumps({"next": dict(sorted(self._next.items()))}, indent=1, sort_keys=True)
        write_bytes_atomic(self.root / IDS_NAME, (data + "\n").encode("utf-8"))

    def _write_index(self) -> None:
        lines = [json.dumps(r.to_json(), sort_keys=True) for r in self.records]
        write_bytes_atomic(self.root / INDEX_NAME, ("\n".join(lines) + "\n").encode("utf-8"))


def _read_index(index: Path) -> Iterable[CropRecord]:
    seen: set[str] = set()
    for lineno, line in enumerate(index.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            record = CropRecord.from_json(json.loads(line))
        except (ValueError, KeyError, TypeError) as exc:
            raise LibraryError(f"bad crop record: {exc}", where=f"{index}:{lineno}") from exc
        if record.id in seen:
            raise LibraryError(f"duplicate crop id {record.id!r}", where=f"{index}:{lineno}")
        seen.add(record.id)
        yield record


def _read_ids(path: Path) -> dict[str, int]:
    """The next free number per id stem from ``ids.json`` (empty when absent)."""
    if not path.exists():
        return {}
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return {str(k): int(v) for k, v in dict(data["next"]).items()}
    except (ValueError, KeyError, TypeError) as exc:
        raise LibraryError(f"bad id counters: {exc}", where=path) from exc


def load_library(path: str | Path) -> CropLibrary:
    """Open an existing crop library (the compositor's and the app's entry point)."""
    return CropLibrary.open(path)
