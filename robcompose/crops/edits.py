"""The library's edit log: tombstones (deletions), reviewed marks and undoable record changes.

``LIBRARY/edits.jsonl`` holds one JSON object per line and is only ever appended to, so the
library stays append-only in spirit: a deleted crop keeps its record in ``index.jsonl`` and
its PNG; a tombstone line hides it. Every line has a ``seq`` (0, 1, ...) and an ``op``:

- ``delete`` / ``restore`` with ``ids``: hide / show crops again;
- ``review`` with ``ids`` and ``reviewed`` (bool): the user checked the crops' heading;
- ``update`` with ``before`` (the records as they were, JSON) and ``backups`` (crop id ->
  a copy of its old PNG under ``history/``): a retag or re-alignment, undone by writing
  those records and PNGs back;
- ``undo`` with ``edit`` (the ``seq`` it reverts).

Lines written together (a re-alignment that also marks the crops reviewed) carry the same
``step`` (the ``seq`` of the step's first line); Undo reverts a whole step.

The state (which crops are deleted, which reviewed) is the replay of the not-undone lines in
order. This module only reads and writes the log; :class:`robcompose.crops.CropLibrary`
applies it.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robcompose.errors import LibraryError

EDITS_NAME = "edits.jsonl"
HISTORY_DIR = "history"
OPS = ("delete", "restore", "review", "update", "undo")


@dataclass
class EditLog:
    """The parsed log of one library: its lines in order and the state they give."""

    path: Path
    lines: list[dict[str, Any]] = field(default_factory=list)

    @classmethod
    def read(cls, library_root: Path) -> EditLog:
        """The log of the library at ``library_root`` (empty when there is none)."""
        path = library_root / EDITS_NAME
        log = cls(path)
        if not path.exists():
            return log
        for lineno, text in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
                if line["op"] not in OPS or int(line["seq"]) != len(log.lines):
                    raise ValueError(f"op {line['op']!r} seq {line['seq']!r}")
            except (ValueError, KeyError, TypeError) as exc:
                raise LibraryError(f"bad edit line: {exc}", where=f"{path}:{lineno}") from exc
            log.lines.append(line)
        return log

    # -- state -----------------------------------------------------------------------------

    def undone(self) -> set[int]:
        return {int(line["edit"]) for line in self.lines if line["op"] == "undo"}

    def state(self) -> tuple[set[str], set[str]]:
        """``(deleted ids, reviewed ids)`` from replaying the lines not undone."""
        undone = self.undone()
        deleted: set[str] = set()
        reviewed: set[str] = set()
        for line in self.lines:
            if line["seq"] in undone or line["op"] in ("undo", "update"):
                continue
            ids = set(line["ids"])
            if line["op"] == "delete":
                deleted |= ids
            elif line["op"] == "restore":
                deleted -= ids
            elif line["reviewed"]:
                reviewed |= ids
            else:
                reviewed -= ids
        return deleted, reviewed

    def last_step(self) -> list[dict[str, Any]]:
        """The lines of the newest step with lines neither undos nor undone (what Undo
        reverts), oldest first; empty when nothing can be undone."""
        undone = self.undone()
        live = [ln for ln in self.lines if ln["op"] != "undo" and ln["seq"] not in undone]
        if not live:
            return []
        step = live[-1].get("step", live[-1]["seq"])
        return [ln for ln in live if ln.get("step", ln["seq"]) == step]

    # -- writing ---------------------------------------------------------------------------

    def append(self, op: str, **fields: Any) -> dict[str, Any]:
        """Append one line (flushed and fsynced before returning); returns it."""
        if op not in OPS:
            raise ValueError(f"unknown edit op {op!r}")
        line = {"seq": len(self.lines), "op": op, **fields}
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(line, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.lines.append(line)
        return line

    def backup_name(self, crop_id: str) -> str:
        """Library-relative path of the PNG copy the next ``update`` line keeps of a crop."""
        return f"{HISTORY_DIR}/{crop_id}.{len(self.lines)}.png"


def describe(line: Mapping[str, Any]) -> str:
    """A short human line for an edit (what Undo will revert)."""
    op = line["op"]
    if op == "update":
        n = len(line["before"])
        return f"{line.get('label', 'change')} of {n} crop{'s' * (n != 1)}"
    ids: Iterable[str] = line.get("ids", [])
    n = len(list(ids))
    noun = f"{n} crop{'s' * (n != 1)}"
    if op == "review":
        return f"{'reviewed' if line['reviewed'] else 'not reviewed'} mark on {noun}"
    return f"{op} of {noun}"
