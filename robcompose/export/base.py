"""The exporter interface every dataset writer implements.

The pipeline writes each frame to ``DATASET/images/<split>/<name>`` itself, then hands the
exporters one :class:`~robcompose.records.Sample` at a time, in image order, from a single
process. Exporters are context managers: ``__exit__`` without an exception finalises their
files; with an exception they leave only what the pipeline's temporary folder discards.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from types import TracebackType
from typing import ClassVar

from pydantic import BaseModel, ConfigDict

from robcompose.dataset import DatasetInfo, image_path
from robcompose.records import Sample


class NoOptions(BaseModel):
    """Options model of an exporter that takes none (unknown keys are errors)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Exporter(ABC):
    """One export format, writing into ``DATASET/<folder>/``."""

    name: ClassVar[str]
    """Registry name, as in the recipe's ``exports:`` list."""
    folder: ClassVar[str]
    """Folder under the dataset root (``annotations`` for COCO)."""
    Options: ClassVar[type[BaseModel]] = NoOptions
    """Pydantic model (``extra="forbid"``) of the recipe's ``export_options.<name>``."""

    def __init__(
        self, dataset_root: Path, info: DatasetInfo, options: BaseModel | None = None
    ) -> None:
        self.dataset_root = dataset_root
        self.info = info
        self.options = options if options is not None else self.Options()
        self.out_dir = dataset_root / self.folder
        self._last_index = -1

    def image_path(self, sample: Sample) -> Path:
        """Where the sample's encoded frame lies."""
        return image_path(self.dataset_root, sample.split, sample.file_name)

    @abstractmethod
    def add(self, sample: Sample) -> None:
        """Record one sample (its frame is already on disk at :meth:`image_path`)."""

    @abstractmethod
    def close(self) -> None:
        """Finalise every file of this export."""

    def shard_part(self, sample: Sample) -> bytes | None:
        """This export's bytes for one sample, computed where its frame was rendered (a
        generate worker, on a shard's own folder as ``dataset_root``), or None when the
        export has no per-sample part. Must depend on the sample, its frame file, ``info``
        and the options only; the parent then hands the bytes to :meth:`add_part`. It may
        also write files under :attr:`out_dir` (the shard's ``<folder>/``): the assembly
        hard-links every such file to the same path in the dataset."""
        return None

    def add_part(self, sample: Sample, part: bytes) -> None:
        """Record one sample from its :meth:`shard_part` (same result as :meth:`add`)."""
        raise NotImplementedError(f"{self.name} has no per-sample parts")

    def _accept_in_order(self, sample: Sample) -> None:
        """Parent-side checks of one sample handed to :meth:`add` / :meth:`add_part`:
        indices strictly increasing (records and ids follow image order) and a split of the
        dataset's."""
        if sample.index <= self._last_index:
            raise ValueError(
                f"samples must arrive in increasing index order, got {sample.index} "
                f"after {self._last_index}"
            )
        self._last_index = sample.index
        if sample.split not in self.info.splits:
            raise ValueError(f"sample split {sample.split!r} is not one of {self.info.splits}")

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
