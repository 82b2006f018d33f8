"""The exporter interface every dataset writer implements.

The pipeline writes each frame to ``DATASET/images/<split>/<name>`` itself, then hands the
exporters one :class:`~robcompose.records.Sample` at a time, in image order, from a single
process. Exporters are context managers: ``__exit__`` without an exception finalises their
files; with an exception they leave only what the pipeline's temporary folder discards.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, ClassVar

from robcompose.records import Sample


@dataclass(frozen=True)
class DatasetInfo:
    """What every exporter needs to know about the whole dataset before the first sample.

    ``categories`` are robot type names; their COCO / TFRecord / label-map ids are their
    position + 1 (YOLO class ids: position). ``identities`` lists each type's identities in
    a fixed order (stage-2 identity index = position). ``splits`` in recipe order.
    """

    categories: tuple[str, ...]
    identities: Mapping[str, tuple[str, ...]]
    splits: tuple[str, ...]
    image_width: int
    image_height: int
    options: Mapping[str, Any] = field(default_factory=dict)

    def category_id(self, robot_type: str) -> int:
        """1-based category id of a robot type (COCO, TFRecord, label map)."""
        return self.categories.index(robot_type) + 1


class Exporter(ABC):
    """One export format, writing into ``DATASET/<folder>/``."""

    name: ClassVar[str]
    """Registry name, as in the recipe's ``exports:`` list."""
    folder: ClassVar[str]
    """Folder under the dataset root (``annotations`` for COCO)."""

    def __init__(self, dataset_root: Path, info: DatasetInfo) -> None:
        self.dataset_root = dataset_root
        self.info = info
        self.out_dir = dataset_root / self.folder

    def image_path(self, sample: Sample) -> Path:
        """Where the sample's encoded frame lies."""
        return self.dataset_root / "images" / sample.file_name

    @abstractmethod
    def add(self, sample: Sample) -> None:
        """Record one sample (its frame is already on disk at :meth:`image_path`)."""

    @abstractmethod
    def close(self) -> None:
        """Finalise every file of this export."""

    def __enter__(self) -> Exporter:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
