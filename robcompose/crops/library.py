"""The crop library: one folder of aligned RGBA PNG crops plus a JSON-lines index.

Layout::

    LIBRARY/
      index.jsonl            one CropRecord per line, sorted by id
      crops/<id>.png         BGRA crops, aligned (front along +x), cut to the robot's box
      edits.jsonl            append-only edit log: tombstones, reviewed marks, undo
      history/<id>.<n>.png   the PNG a crop had before edit n changed it (for undo)
      ids.json               the next free number of every id stem (written once a crop is
                             removed, so a removed crop's id is never given to another crop)

The croppers only append: :meth:`CropLibrary.add` never touches an existing crop. Changing
or removing crops (``crop align``, ``--replace``) are separate, explicit calls. Deleting
from the workbench is a tombstone (:meth:`CropLibrary.delete`, :mod:`robcompose.crops.edits`):
the record and PNG stay, every reader (``records``, ``select``, ``get``) skips the crop.
"""

from __future__ import annotations

import contextlib
import json
import re
from collections import Counter
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.crops.edits import EditLog, describe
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

    _edit_log: EditLog | None = None  # read on first use (robcompose.crops.edits)
    _group: dict[str, Any] | None = None  # the open change_group's before records, backups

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
        """All records not deleted (tombstoned), sorted by id."""
        deleted = self._state()[0]
        return tuple(self._records[k] for k in sorted(self._records) if k not in deleted)

    def __len__(self) -> int:
        return len(self.records)

    def get(self, crop_id: str) -> CropRecord:
        if crop_id in self._state()[0]:
            raise LibraryError(f"crop {crop_id!r} is deleted (undo or restore it)", where=self.root)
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

    def same_robot(
        self, source_frame: str, source_box: Box, *, min_iou: float = 0.7
    ) -> CropRecord | None:
        """A live crop of the same robot: cut from the same frame file (paths compared
        resolved) with a box overlapping ``source_box`` by IoU >= ``min_iou``; else None.
        Saving it again would count that frame twice."""
        target = Path(source_frame).resolve()
        for record in self.records:
            same_frame = Path(record.source_frame).resolve() == target
            if same_frame and _box_iou(record.source_box, source_box) >= min_iou:
                return record
        return None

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
        with self.change_group("change") as group:
            if crop_id not in group["before"]:
                group["before"][crop_id] = old.to_json()
            if rgba is not None and crop_id not in group["backups"]:
                backup = self._edits().backup_name(crop_id)
                write_bytes_atomic(self.root / backup, self.path_of(old).read_bytes())
                group["backups"][crop_id] = backup
            if rgba is not None:
                data = encode_image(np.ascontiguousarray(rgba), ".png")
                write_bytes_atomic(self.path_of(new), data)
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

    # -- edits: tombstones, reviewed marks, undo (robcompose.crops.edits) -------------------

    def _edits(self) -> EditLog:
        if self._edit_log is None:
            self._edit_log = EditLog.read(self.root)
        return self._edit_log

    def _state(self) -> tuple[set[str], set[str]]:
        return self._edits().state()

    def deleted_records(self) -> tuple[CropRecord, ...]:
        """The tombstoned crops, sorted by id (their records and PNGs are kept)."""
        deleted = self._state()[0]
        return tuple(self._records[k] for k in sorted(deleted) if k in self._records)

    def reviewed_ids(self) -> set[str]:
        """Ids of live crops whose heading the user marked as checked."""
        return self._state()[1] & set(self._records)

    def _live_ids(self, crop_ids: Iterable[str]) -> list[str]:
        ids = sorted(set(crop_ids))
        for i in ids:
            self.get(i)
        return ids

    def delete(self, crop_ids: Iterable[str]) -> int:
        """Tombstone crops (undoable; nothing is removed from disk). Returns how many."""
        ids = self._live_ids(crop_ids)
        if ids:
            self._append("delete", ids=ids)
        return len(ids)

    def restore(self, crop_ids: Iterable[str]) -> int:
        """Bring tombstoned crops back. Returns how many."""
        deleted = self._state()[0]
        ids = sorted(set(crop_ids))
        for i in ids:
            if i not in deleted:
                raise LibraryError(f"crop {i!r} is not deleted", where=self.root)
        if ids:
            self._append("restore", ids=ids)
        return len(ids)

    def mark_reviewed(self, crop_ids: Iterable[str], reviewed: bool = True) -> int:
        """Set or clear the reviewed mark of crops. Returns how many."""
        ids = self._live_ids(crop_ids)
        if ids:
            self._append("review", ids=ids, reviewed=bool(reviewed))
        return len(ids)

    def retag(
        self,
        crop_ids: Iterable[str],
        add: Mapping[str, str] | None = None,
        remove: Iterable[str] = (),
    ) -> list[CropRecord]:
        """Set the tags ``add`` and drop the tag keys ``remove`` on crops (one undo step)."""
        drop = set(remove)
        out = []
        with self.change_group("retag"):
            for i in self._live_ids(crop_ids):
                tags = {k: v for k, v in self.get(i).tags.items() if k not in drop}
                out.append(self.update(i, tags={**tags, **dict(add or {})}))
        return out

    @contextlib.contextmanager
    def change_group(self, label: str) -> Iterator[dict[str, Any]]:
        """Make every edit inside one undo step (the :meth:`update` calls one log line)."""
        if self._group is not None:
            yield self._group
            return
        self._group = {
            "label": label,
            "before": {},
            "backups": {},
            "step": len(self._edits().lines),
        }
        try:
            yield self._group
        finally:
            group, self._group = self._group, None
            if group["before"]:
                self._append(
                    "update",
                    label=group["label"],
                    before=[group["before"][k] for k in sorted(group["before"])],
                    backups=dict(sorted(group["backups"].items())),
                    step=group["step"],
                )

    def _append(self, op: str, **fields: Any) -> None:
        """One edit-log line; inside :meth:`change_group` it joins the group's undo step."""
        if self._group is not None:
            fields["step"] = self._group["step"]
        self._edits().append(op, **fields)

    def undo_description(self) -> str | None:
        """What :meth:`undo` would revert (None when nothing can be undone)."""
        lines = self._edits().last_step()
        return " and ".join(describe(line) for line in lines) if lines else None

    def undo(self) -> str | None:
        """Revert the newest edit step not yet undone; returns its description (None:
        nothing to undo).

        Deletions, restores and reviewed marks revert by ``undo`` lines alone; a change
        writes the records and PNGs it replaced back.
        """
        log = self._edits()
        lines = log.last_step()
        if not lines:
            return None
        for line in reversed(lines):
            if line["op"] == "update":
                for data in line["before"]:
                    record = CropRecord.from_json(data)
                    backup = line["backups"].get(record.id)
                    if backup is not None:
                        write_bytes_atomic(self.path_of(record), (self.root / backup).read_bytes())
                    self._records[record.id] = record
                self._write_index()
        for line in reversed(lines):
            log.append("undo", edit=line["seq"])
        return " and ".join(describe(line) for line in lines)

    def _write_index(self) -> None:
        # Every record, tombstoned ones included: deletion lives in the edit log.
        lines = [
            json.dumps(self._records[k].to_json(), sort_keys=True) for k in sorted(self._records)
        ]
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


def _box_iou(a: Box, b: Box) -> float:
    """Intersection over union of two ``[x, y, w, h]`` boxes (0 when both are empty)."""
    w = max(0.0, min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0]))
    h = max(0.0, min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1]))
    union = a[2] * a[3] + b[2] * b[3] - w * h
    return w * h / union if union > 0 else 0.0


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
