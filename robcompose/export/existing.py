"""Run exporters on a dataset that already exists (``robcompose export DATASET --format X``).

The samples come back through the COCO reader (:func:`robcompose.export.coco.iter_samples`),
in image order, exactly as the pipeline fed them to the exporters, and each exporter's
options come from the recipe stored in ``manifest.json`` (``export_options.<name>``), so a
later export equals one written by ``robcompose generate``. Output is built in a temporary
folder inside the dataset and renamed into place only when every exporter has finished: a
failure leaves the dataset as it was.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from robcompose.errors import OutputError, RecipeError
from robcompose.export import get_exporter
from robcompose.export.base import Exporter
from robcompose.export.coco import MANIFEST_NAME, iter_samples, read_dataset, read_manifest


def _options(exporter: type[Exporter], manifest: dict[str, Any], where: Path) -> BaseModel:
    recipe = manifest.get("recipe")
    raw: Any = {}
    if isinstance(recipe, dict) and isinstance(recipe.get("export_options"), dict):
        raw = recipe["export_options"].get(exporter.name) or {}
    try:
        return exporter.Options.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in ("export_options", exporter.name, *err["loc"]))
        raise RecipeError(f"{field}: {err['msg']}", where=where) from exc


def export_dataset(
    root: str | Path, formats: Sequence[str], *, overwrite: bool = False
) -> list[Path]:
    """Write the export folders of ``formats`` into the dataset at ``root``.

    Returns the written folders. Raises :class:`RecipeError` for an unknown format (listing
    the valid ones), :class:`InputError` when ``root`` is not a robcompose dataset, and
    :class:`OutputError` when an export folder exists and ``overwrite`` is false.
    """
    dataset = Path(root)
    info, _ = read_dataset(dataset)  # says so when the folder is not a robcompose dataset
    manifest = read_manifest(dataset)
    classes: list[type[Exporter]] = []
    for name in dict.fromkeys(formats):  # once each, in the order given
        classes.append(get_exporter(name, where="formats"))
    if not classes:
        raise RecipeError("name at least one export format", where="formats")
    options = [_options(cls, manifest, dataset / MANIFEST_NAME) for cls in classes]
    targets = [dataset / cls.folder for cls in classes]
    for target in targets:
        if target.exists() and not overwrite:
            raise OutputError("export folder exists (pass --overwrite to replace it)", where=target)

    try:
        tmp = Path(tempfile.mkdtemp(prefix=".export-", dir=dataset))
    except OSError as exc:
        msg = f"cannot write into the dataset: {exc.strerror or exc}"
        raise OutputError(msg, where=dataset) from exc
    try:
        # Exporters read frames from <their root>/images: point that at the real frames.
        os.symlink((dataset / "images").resolve(), tmp / "images", target_is_directory=True)
        exporters = [cls(tmp, info, opts) for cls, opts in zip(classes, options, strict=True)]
        with ExitStack() as stack:
            for exporter in exporters:
                stack.enter_context(exporter)
            for sample in iter_samples(dataset):
                for exporter in exporters:
                    exporter.add(sample)
        # All finished: swap each folder into place (an old one is removed only now).
        for cls, target in zip(classes, targets, strict=True):
            if target.exists():
                target.rename(tmp / f".old-{cls.folder}")
            (tmp / cls.folder).rename(target)
    except OSError as exc:  # disk full, permissions: one line naming the place
        where = exc.filename or dataset
        raise OutputError(f"cannot write the export: {exc.strerror or exc}", where=where) from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return targets
