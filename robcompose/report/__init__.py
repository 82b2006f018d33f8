"""``robcompose report``: what a dataset or crop library holds, at a glance.

One module per concern: :mod:`.stream` (incremental JSON), :mod:`.hist` (bounded
histograms), :mod:`.dataset` and :mod:`.library` (the numbers), :mod:`.real` (composites
against real frames), :mod:`.figures` and :mod:`.sheets` (PNGs), :mod:`.html` (the page)
and :mod:`.build` (:func:`write_report`, which puts them together). Needs the ``[report]``
extra (matplotlib, ijson).
"""

from robcompose.report.build import detect, write_report
from robcompose.report.dataset import DatasetScan, scan_dataset
from robcompose.report.library import LibraryScan, coverage_warnings, scan_library

__all__ = [
    "DatasetScan",
    "LibraryScan",
    "coverage_warnings",
    "detect",
    "scan_dataset",
    "scan_library",
    "write_report",
]
