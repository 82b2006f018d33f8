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
from collections.abc import Mapping, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from robcompose.dataset import IMAGES_DIR, MANIFEST_NAME, read_manifest
from robcompose.errors import InputError, OutputError, RecipeError
from robcompose.export import get_exporter
from robcompose.export.base import Exporter
from robcompose.export.coco import iter_samples, read_dataset


def _options(
    exporter: type[Exporter],
    manifest: dict[str, Any],
    where: Path,
    override: Mapping[str, Any] | None = None,
    override_where: str | Path | None = None,
) -> BaseModel:
    """The exporter's options: ``override[name]`` when given, else the manifest recipe's."""
    recipe = manifest.get("recipe")
    raw: Any = {}
    if override is not None and exporter.name in override:
        raw, where = override[exporter.name] or {}, Path(str(override_where))
    elif isinstance(recipe, dict) and isinstance(recipe.get("export_options"), dict):
        raw = recipe["export_options"].get(exporter.name) or {}
    try:
        return exporter.Options.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        field = ".".join(str(p) for p in ("export_options", exporter.name, *err["loc"]))
        raise RecipeError(f"{field}: {err['msg']}", where=where) from exc


def read_export_options(path: str | Path) -> dict[str, Any]:
    """Export options from a YAML file: a recipe (its ``export_options``) or a mapping of
    export name -> options. InputError naming the file when it is neither."""
    import yaml

    source = Path(path)
    try:
        data = yaml.safe_load(source.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError("options file not found", where=source) from None
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise InputError(f"cannot read YAML: {str(exc).splitlines()[0]}", where=source) from exc
    if isinstance(data, dict) and "export_options" in data:
        data = data["export_options"]
    if not isinstance(data, dict) or not all(isinstance(v, dict | None) for v in data.values()):
        raise InputError("expected a recipe or a mapping of export name -> options", where=source)
    return {str(k): v or {} for k, v in data.items()}


def export_dataset(
    root: str | Path,
    formats: Sequence[str],
    *,
    overwrite: bool = False,
    options: Mapping[str, Any] | None = None,
    options_source: str | Path | None = None,
) -> list[Path]:
    """Write the export folders of ``formats`` into the dataset at ``root``.

    ``options`` (export name -> options mapping, read from ``options_source``) replaces the
    manifest recipe's ``export_options`` for the formats it names: the way to retry an
    export whose settings failed at the end of ``generate``.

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
    if options is not None:
        for name in options:
            get_exporter(str(name), where=str(options_source))
    opts = [
        _options(cls, manifest, dataset / MANIFEST_NAME, options, options_source) for cls in classes
    ]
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
        os.symlink((dataset / IMAGES_DIR).resolve(), tmp / IMAGES_DIR, target_is_directory=True)
        exporters = [cls(tmp, info, opts) for cls, opts in zip(classes, opts, strict=True)]
        with ExitStack() as stack:
            for exporter in exporters:
                stack.enter_context(exporter)
            for sample in iter_samples(dataset):
                for exporter in exporters:
                    exporter.add(sample)
        # All finished: swap each folder into place (an old one is removed only now).
        for cls, target in zip(classes, targets, strict=True):
            old = tmp / f".old-{cls.folder}"
            if target.exists():
                target.rename(old)
            try:
                (tmp / cls.folder).rename(target)
            except OSError:
                if old.exists():
                    old.rename(target)  # the old export stays where it was
                raise
    except OSError as exc:  # disk full, permissions: one line naming the place
        where = exc.filename or dataset
        raise OutputError(f"cannot write the export: {exc.strerror or exc}", where=where) from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return targets
