"""Dataset writers, one module per format, in one explicit registry (:data:`EXPORTERS`)."""

from __future__ import annotations

from robcompose.errors import RecipeError
from robcompose.export.base import Exporter
from robcompose.export.coco import COCOExporter
from robcompose.export.stage2 import Stage2Exporter
from robcompose.export.tfrecord import TFRecordExporter
from robcompose.export.yolo import YOLOExporter, YOLOOBBExporter

EXPORTERS: dict[str, type[Exporter]] = {
    COCOExporter.name: COCOExporter,
    TFRecordExporter.name: TFRecordExporter,
    Stage2Exporter.name: Stage2Exporter,
    YOLOExporter.name: YOLOExporter,
    YOLOOBBExporter.name: YOLOOBBExporter,
}
"""Format name -> exporter class. Filled explicitly below, never by import side effects."""


def get_exporter(name: str, *, where: str = "exports") -> type[Exporter]:
    """The exporter class for ``name``; unknown names list the valid ones."""
    try:
        return EXPORTERS[name]
    except KeyError:
        valid = ", ".join(sorted(EXPORTERS))
        raise RecipeError(f"unknown export format {name!r} (valid: {valid})", where=where) from None


__all__ = ["EXPORTERS", "Exporter", "get_exporter"]
