"""What a crop library holds, and where its coverage has holes.

:func:`scan_library` counts a library's crops per type, identity, tag and method, the
source headings each identity was recorded at and the crops' sizes, and
:func:`coverage_warnings` says where an identity lacks what its siblings have: a tag value
(lighting, floor, marker position ...) that other identities of its type were recorded
with, or a type whose identities have very different crop counts or sizes. A detector
trained on such a library learns the condition as part of the identity (an identity seen
only with its marker at the front is confused with another in every frame where it is at
the back).
"""

from __future__ import annotations

import statistics
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from robcompose.crops.library import INDEX_NAME, CropLibrary
from robcompose.records import CropRecord
from robcompose.report.hist import Histogram

COUNT_RATIO = 2.0
"""Warn when a type's largest identity has at least this many times the crops of its
smallest."""
SIZE_RATIO = 1.3
"""Warn when the median crop size (longest side, px) of a type's identities differ by at
least this factor: robots of one type are one physical size, so a camera that was closer,
or a bad mask, shows here."""
HEADING_BINS = 12
"""Source-heading sectors of 30 degrees counted as 'covered' per identity."""


def is_library(path: Path) -> bool:
    return (path / INDEX_NAME).is_file()


def longest_side(record: CropRecord) -> int:
    """A crop's size as the compositor scales it: the aligned PNG's longest side, px."""
    return max(record.width, record.height)


@dataclass(frozen=True)
class LibraryScan:
    """A library's records and the report's numbers about them."""

    root: Path
    records: tuple[CropRecord, ...]

    def by_identity(self) -> dict[str, list[CropRecord]]:
        out: dict[str, list[CropRecord]] = defaultdict(list)
        for r in self.records:
            out[f"{r.robot_type}/{r.identity}"].append(r)
        return dict(sorted(out.items()))

    def headings(self) -> dict[str, Histogram]:
        """Per ``type/identity``: the source headings (deg) its crops were recorded at."""
        out: dict[str, Histogram] = {}
        for key, recs in self.by_identity().items():
            h = out[key] = Histogram(0.0, 360.0, HEADING_BINS)
            for r in recs:
                h.add(r.source_heading_deg)
        return out

    def sizes(self) -> dict[str, Histogram]:
        """Per type: the crops' longest side, px (1-px bins)."""
        top = max((longest_side(r) for r in self.records), default=1)
        out: dict[str, Histogram] = {}
        for r in self.records:
            h = out.setdefault(r.robot_type, Histogram(0.0, float(top + 1), top + 1))
            h.add(float(longest_side(r)))
        return dict(sorted(out.items()))

    def to_json(self) -> dict[str, Any]:
        recs = self.records
        idents: dict[str, Any] = {}
        for key, rs in self.by_identity().items():
            sizes = [longest_side(r) for r in rs]
            sectors = {int(r.source_heading_deg // (360 / HEADING_BINS)) for r in rs}
            idents[key] = {
                "crops": len(rs),
                "methods": dict(sorted(Counter(r.method for r in rs).items())),
                "tags": dict(
                    sorted(Counter(f"{k}={v}" for r in rs for k, v in r.tags.items()).items())
                ),
                "size_px": {
                    "min": min(sizes),
                    "median": statistics.median(sizes),
                    "max": max(sizes),
                },
                "heading_sectors_covered": len(sectors),
                "heading_sectors": HEADING_BINS,
                "source_headings_deg": sorted({round(r.source_heading_deg, 1) for r in rs}),
            }
        return {
            "kind": "library",
            "library": str(self.root),
            "crops": len(recs),
            "types": dict(sorted(Counter(r.robot_type for r in recs).items())),
            "identities": idents,
            "methods": dict(sorted(Counter(r.method for r in recs).items())),
            "tags": dict(
                sorted(Counter(f"{k}={v}" for r in recs for k, v in r.tags.items()).items())
            ),
            "size_px": {t: h.to_json() for t, h in self.sizes().items()},
            "warnings": coverage_warnings(recs),
        }


def scan_library(path: str | Path) -> LibraryScan:
    """Open the library at ``path`` (:class:`LibraryError` if it is none) and scan it."""
    lib = CropLibrary.open(path)
    return LibraryScan(Path(path), lib.records)


def coverage_warnings(records: tuple[CropRecord, ...] | list[CropRecord]) -> list[str]:
    """Holes in the library's coverage, one sentence each, in a stable order:

    - ``missing tag``: identity I of type T has no crop with tag ``key=value`` although
      other identities of T have (a missing key counts as a missing value);
    - ``crop counts``: T's identities' crop counts differ by :data:`COUNT_RATIO` or more;
    - ``crop sizes``: T's identities' median crop sizes differ by :data:`SIZE_RATIO` or more.
    """
    by_type: dict[str, dict[str, list[CropRecord]]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        by_type[r.robot_type][r.identity].append(r)
    out: list[str] = []
    for t in sorted(by_type):
        idents = by_type[t]
        if len(idents) < 2:
            continue
        values: dict[str, dict[str, set[str]]] = {}
        for ident, rs in idents.items():
            values[ident] = defaultdict(set)
            for r in rs:
                for k, v in r.tags.items():
                    values[ident][k].add(v)
        keys = sorted({k for tv in values.values() for k in tv})
        for key in keys:
            seen = sorted({v for tv in values.values() for v in tv.get(key, set())})
            for ident in sorted(idents):
                have = values[ident].get(key, set())
                for value in seen:
                    if value in have:
                        continue
                    others = sorted(i for i in idents if value in values[i].get(key, set()))
                    out.append(
                        f"missing tag: {t}/{ident} has no crop with {key}={value}; "
                        + ", ".join(f"{t}/{o}" for o in others)
                        + (" has" if len(others) == 1 else " have")
                        + " some"
                    )
        counts = {i: len(rs) for i, rs in idents.items()}
        lo_i, hi_i = (
            min(counts, key=lambda i: (counts[i], i)),
            max(counts, key=lambda i: (counts[i], i)),
        )
        if counts[hi_i] >= COUNT_RATIO * counts[lo_i]:
            out.append(
                f"crop counts: {t}/{hi_i} has {counts[hi_i]} crops, {t}/{lo_i} only "
                f"{counts[lo_i]} ({counts[hi_i] / counts[lo_i]:.1f}x)"
            )
        med = {i: float(statistics.median(longest_side(r) for r in rs)) for i, rs in idents.items()}
        lo_i, hi_i = min(med, key=lambda i: (med[i], i)), max(med, key=lambda i: (med[i], i))
        if med[hi_i] >= SIZE_RATIO * med[lo_i]:
            out.append(
                f"crop sizes: {t}/{hi_i} crops are {med[hi_i]:.0f} px (median longest side), "
                f"{t}/{lo_i} {med[lo_i]:.0f} px ({med[hi_i] / med[lo_i]:.2f}x)"
            )
    return out
