"""What the workbench does with the crop library beyond one crop: saving a run without
duplicates, which frames of a set are cut, and the Library view's filters.

No gradio here (the views call these), so they are tested directly.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from robcompose.crops import CropLibrary, CropRun
from robcompose.records import CropRecord
from robcompose.workbench.project import Project

ALL = "(all)"


@dataclass(frozen=True)
class Saved:
    """What :func:`save_run` did: the new records and ``(frame name, existing crop id)`` of
    every crop not saved because the library already has that robot of that frame."""

    records: list[CropRecord]
    duplicates: list[tuple[str, str]]

    def message(self) -> str:
        text = f"Saved {len(self.records)} crops"
        if self.duplicates:
            names = ", ".join(f"{frame} (as {cid})" for frame, cid in self.duplicates[:3])
            more = f" and {len(self.duplicates) - 3} more" if len(self.duplicates) > 3 else ""
            text += (
                f"; {len(self.duplicates)} not saved again, already in the library: {names}{more}"
            )
        return text


def save_run(library: CropLibrary, run: CropRun) -> Saved:
    """Append the run's crops except those whose robot the library already holds (same
    source frame, overlapping box: :meth:`CropLibrary.same_robot`), so saving twice does not
    count a frame twice."""
    new, duplicates = [], []
    for result in run.results:
        if result.crop is None:
            continue
        existing = library.same_robot(result.crop.source_frame, result.crop.source_box)
        if existing is not None:
            duplicates.append((result.name, existing.id))
        else:
            new.append(result.crop)
    return Saved(library.add(new) if new else [], duplicates)


def frames_cut(project: Project, set_name: str) -> list[list[str]]:
    """``[frame, number of live crops, their ids]`` for every frame of a set, in order."""
    by_frame: dict[Path, list[str]] = {}
    for record in project.library().records:
        by_frame.setdefault(Path(record.source_frame).resolve(), []).append(record.id)
    rows = []
    for frame in project.frames(set_name):
        ids = by_frame.get(frame.resolve(), [])
        rows.append([frame.name, str(len(ids)), ", ".join(ids)])
    return rows


@dataclass(frozen=True)
class CropFilter:
    """The Library view's filters; ``ALL`` (or empty) matches everything. ``tag`` is one
    ``key=value``; ``reviewed`` is ``ALL``, ``"reviewed"`` or ``"not reviewed"``."""

    robot_type: str = ALL
    identity: str = ALL
    tag: str = ALL
    method: str = ALL
    reviewed: str = ALL
    deleted: bool = False  # show the deleted (tombstoned) crops instead of the live ones

    def select(self, library: CropLibrary) -> list[CropRecord]:
        pool = library.deleted_records() if self.deleted else library.records
        marked = library.reviewed_ids()

        def keep(r: CropRecord) -> bool:
            return (
                _match(self.robot_type, r.robot_type)
                and _match(self.identity, r.identity)
                and _match(self.method, r.method)
                and _match(self.tag, *(f"{k}={v}" for k, v in r.tags.items()))
                and _match(self.reviewed, "reviewed" if r.id in marked else "not reviewed")
            )

        return [r for r in pool if keep(r)]


def _match(wanted: str | None, *values: str) -> bool:
    return wanted in (None, "", ALL) or wanted in values


def filter_choices(library: CropLibrary) -> dict[str, list[str]]:
    """Choices of every filter dropdown, ``ALL`` first, from live and deleted crops."""
    records: Iterable[CropRecord] = (*library.records, *library.deleted_records())
    records = list(records)
    return {
        "robot_type": [ALL, *sorted({r.robot_type for r in records})],
        "identity": [ALL, *sorted({r.identity for r in records})],
        "tag": [ALL, *sorted({f"{k}={v}" for r in records for k, v in r.tags.items()})],
        "method": [ALL, *sorted({r.method for r in records})],
        "reviewed": [ALL, "reviewed", "not reviewed"],
    }
