"""What a generated dataset holds, read in one streaming pass over its files.

:func:`scan_dataset` reads ``manifest.json`` (seed, version, recipe, and each image's plan
for the robots it dropped) and every ``annotations/instances_<split>.json`` with
:mod:`robcompose.report.stream`, so memory does not grow with the image count (only with
the number of types, identities and background files). It returns a
:class:`DatasetScan`: the counts beside the recipe's target shares, fixed-bin histograms per
robot type (heading, visible box size, aspect, visible fraction) and per identity (heading),
robots per image, dropped placements, and the few images the contact sheet shows.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from robcompose.dataset import MANIFEST_FORMAT, MANIFEST_NAME, DatasetInfo, annotation_file
from robcompose.errors import InputError
from robcompose.export.coco import sample_from_coco
from robcompose.records import Sample
from robcompose.report.hist import Histogram
from robcompose.report.stream import iter_array, iter_records, open_json, read_value

HEADING_BINS = 36
"""Heading histogram bins of the report (10 degrees each, bin k = [10k, 10k + 10))."""
SHEET_IMAGES = 12
"""Images on the dataset's contact sheet, evenly spaced over the image indices."""
UNIFORM_P = 1e-3
"""Chi-square p-value below which an identity's headings are reported as not uniform."""


@dataclass
class TypeStats:
    """Per robot type: distributions of its labelled instances.

    ``heading`` degrees [0, 360); ``box_size`` the visible box's longest side, px;
    ``aspect`` log2(w / h) of the visible box; ``visible`` the visible fraction."""

    max_side: int
    heading: Histogram = field(init=False)
    box_size: Histogram = field(init=False)
    aspect: Histogram = field(init=False)
    visible: Histogram = field(init=False)

    def __post_init__(self) -> None:
        self.heading = Histogram(0.0, 360.0, HEADING_BINS)
        self.box_size = Histogram(0.0, float(self.max_side + 1), self.max_side + 1)
        self.aspect = Histogram(-3.0, 3.0, 60)
        self.visible = Histogram(0.0, 1.0, 50)


class _SplitRuns:
    """Annotations per image of one split: runs of equal ``image_id`` as they pass, kept
    as two int arrays (16 bytes per image with robots, not a dict entry per image).
    robcompose writes annotations in image order, so each image is one run; a file in
    another order (re-saved by another tool) still counts right, its runs are summed."""

    def __init__(self) -> None:
        self.ids: array[int] = array("q")
        self.lengths: array[int] = array("q")

    def add(self, image_id: int) -> None:
        if self.ids and self.ids[-1] == image_id:
            self.lengths[-1] += 1
        else:
            self.ids.append(image_id)
            self.lengths.append(1)

    def per_image(self, images: int) -> Counter[int]:
        """Robots-per-image counts of a split of ``images`` images."""
        ids = np.frombuffer(self.ids, np.int64) if self.ids else np.zeros(0, np.int64)
        lengths = np.frombuffer(self.lengths, np.int64) if self.ids else np.zeros(0, np.int64)
        if ids.size and np.any(np.diff(ids) <= 0):
            uniq, inverse = np.unique(ids, return_inverse=True)
            summed = np.zeros(uniq.size, np.int64)
            np.add.at(summed, inverse, lengths)
            lengths = summed
        out = Counter(int(v) for v in lengths)
        if images - int(lengths.size) > 0:
            out[0] += images - int(lengths.size)
        return out


@dataclass
class DatasetScan:
    """Everything the dataset report shows, as numbers (see :meth:`to_json`)."""

    root: Path
    manifest: dict[str, Any]
    info: DatasetInfo
    images: Counter[str] = field(default_factory=Counter)
    instances: Counter[str] = field(default_factory=Counter)
    types: Counter[str] = field(default_factory=Counter)
    identities: Counter[str] = field(default_factory=Counter)
    backgrounds: Counter[str] = field(default_factory=Counter)
    background_files: Counter[tuple[str, str]] = field(default_factory=Counter)
    robots_per_image: Counter[int] = field(default_factory=Counter)
    per_type: dict[str, TypeStats] = field(default_factory=dict)
    identity_heading: dict[str, Histogram] = field(default_factory=dict)
    dropped_per_image: Counter[int] = field(default_factory=Counter)
    dropped_by_requested: dict[int, list[int]] = field(default_factory=dict)
    dropped_by_split: Counter[str] = field(default_factory=Counter)
    sheet: list[Sample] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    # -- derived ---------------------------------------------------------------------------

    @property
    def recipe(self) -> dict[str, Any]:
        recipe = self.manifest.get("recipe")
        return recipe if isinstance(recipe, dict) else {}

    def targets(self) -> dict[str, dict[str, float]]:
        """The recipe's target shares: ``splits`` (of images), ``backgrounds`` (of images),
        ``types`` and ``identities`` (of instances, identities equal within their type),
        ``robots_per_image`` (of images, uniform over the inclusive range)."""
        r = self.recipe
        out: dict[str, dict[str, float]] = {}
        out["splits"] = {str(k): float(v) for k, v in dict(r.get("splits", {})).items()}
        sources = [b for b in r.get("backgrounds", []) if isinstance(b, dict)]
        total = sum(float(b.get("weight", 1.0)) for b in sources) or 1.0
        out["backgrounds"] = {str(b["name"]): float(b.get("weight", 1.0)) / total for b in sources}
        types = {k: v for k, v in dict(r.get("robot_types", {})).items() if isinstance(v, dict)}
        total = sum(float(v.get("weight", 1.0)) for v in types.values()) or 1.0
        out["types"] = {k: float(v.get("weight", 1.0)) / total for k, v in types.items()}
        out["identities"] = {}
        for t, share in out["types"].items():
            ids = self.info.identities.get(t, ())
            for ident in ids:
                out["identities"][f"{t}/{ident}"] = share / len(ids)
        lo, hi = (int(v) for v in r.get("robots_per_image", (0, -1)))
        out["robots_per_image"] = {str(k): 1.0 / (hi - lo + 1) for k in range(lo, hi + 1)}
        return out

    def heading_uniformity(self) -> dict[str, dict[str, float | int | bool | None]]:
        """Per ``type/identity``: instances, mean resultant length of the headings (0 for
        a uniform spread, 1 when all point one way; from the 10-degree bins) and the
        chi-square p-value of the bins against a uniform spread."""
        # scipy.special, not scipy.stats: the latter takes seconds to import.
        from scipy.special import chdtrc

        out: dict[str, dict[str, float | int | bool | None]] = {}
        centres = np.deg2rad(np.arange(HEADING_BINS) * 360.0 / HEADING_BINS + 5.0)
        for key, hist in sorted(self.identity_heading.items()):
            counts = hist.counts.astype(np.float64)
            n = int(counts.sum())
            if n == 0:
                continue
            length = math.hypot(
                float((counts * np.cos(centres)).sum()), float((counts * np.sin(centres)).sum())
            )
            p = None
            if n >= 5 * HEADING_BINS:  # the chi-square approximation wants >= 5 per bin
                expected = n / HEADING_BINS
                stat = float(((counts - expected) ** 2 / expected).sum())
                p = float(chdtrc(HEADING_BINS - 1, stat))
            out[key] = {
                "instances": n,
                "resultant_length": round(length / n, 4),
                "chi2_p": None if p is None else float(f"{p:.3g}"),
                "uniform": None if p is None else p >= UNIFORM_P,
            }
        return out

    def to_json(self) -> dict[str, Any]:
        """The report's numbers (``report.json``): counts with shares and target shares."""
        targets = self.targets()
        n_images = sum(self.images.values())
        n_inst = sum(self.instances.values())

        def table(
            counts: Mapping[str, int], total: int, target: Mapping[str, float], what: str
        ) -> dict[str, dict[str, Any]]:
            keys = sorted(set(counts) | set(target))
            return {
                k: {
                    what: int(counts.get(k, 0)),
                    "share": round(counts.get(k, 0) / total, 6) if total else None,
                    "target": None if k not in target else round(target[k], 6),
                }
                for k in keys
            }

        splits = table(self.images, n_images, targets["splits"], "images")
        for k, row in splits.items():
            row["instances"] = int(self.instances.get(k, 0))
        files: dict[str, dict[str, Any]] = {}
        per_source = Counter[str]()
        for (src, _), n in self.background_files.items():
            per_source[src] += n
        used = Counter(src for src, _ in self.background_files)
        for (src, name), n in sorted(self.background_files.items()):
            files[f"{src}/{name}"] = {
                "images": n,
                "share_in_source": round(n / per_source[src], 6),
                "target_in_source": round(1.0 / used[src], 6),
            }
        robots = table(
            {str(k): v for k, v in self.robots_per_image.items()},
            n_images,
            targets["robots_per_image"],
            "images",
        )
        r = self.recipe
        dropped = sum(k * v for k, v in self.dropped_per_image.items())
        return {
            "kind": "dataset",
            "dataset": str(self.root),
            "manifest": {
                "format": self.manifest.get("format"),
                "robcompose_version": self.manifest.get("robcompose_version"),
                "seed": self.manifest.get("seed"),
                "recipe": r,
            },
            "counts": {"images": n_images, "instances": n_inst, "dropped_robots": dropped},
            "splits": splits,
            "types": table(self.types, n_inst, targets["types"], "instances"),
            "identities": table(self.identities, n_inst, targets["identities"], "instances"),
            "backgrounds": table(self.backgrounds, n_images, targets["backgrounds"], "images"),
            "background_files": files,
            "robots_per_image": dict(sorted(robots.items(), key=lambda kv: int(kv[0]))),
            "dropped": {
                "robots": dropped,
                "images_with_drops": sum(v for k, v in self.dropped_per_image.items() if k),
                "per_image": {str(k): v for k, v in sorted(self.dropped_per_image.items())},
                "by_split": dict(sorted(self.dropped_by_split.items())),
                "by_requested": {
                    str(k): {"images": v[0], "requested": k * v[0], "dropped": v[1]}
                    for k, v in sorted(self.dropped_by_requested.items())
                },
                "why": DROP_REASON,
                "limits": {
                    k: r.get(k)
                    for k in (
                        "max_occlusion",
                        "min_visible_fraction",
                        "allow_truncation",
                        "placement_attempts",
                    )
                },
            },
            "per_type": {
                t: {
                    "heading_deg": s.heading.to_json(),
                    "box_size_px": s.box_size.to_json(),
                    "aspect_log2": s.aspect.to_json(),
                    "visible_fraction": s.visible.to_json(),
                }
                for t, s in sorted(self.per_type.items())
            },
            "heading_uniformity": self.heading_uniformity(),
            "warnings": list(self.warnings),
        }


DROP_REASON = (
    "A robot is dropped when none of placement_attempts random positions kept every robot"
    " of the image within max_occlusion and min_visible_fraction (and, without"
    " allow_truncation, inside the frame); the manifest records how many robots each image"
    " dropped (plans[].dropped), not which limit failed at each attempt."
)


def is_dataset(path: Path) -> bool:
    return (path / MANIFEST_NAME).is_file()


def _bytes_bar(total: int, progress: bool) -> tqdm[Any]:
    """One bar over the bytes the scan reads (the manifest once, each COCO file thrice)."""
    return tqdm(
        total=total,
        unit="B",
        unit_scale=True,
        desc="scanning",
        disable=not progress,
        leave=False,
    )


class _Reader:
    """A binary file whose reads advance a tqdm bar by the bytes read."""

    def __init__(self, path: Path, bar: tqdm[Any]) -> None:
        self._f = open_json(path)
        self._bar = bar

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self._bar.update(len(data))
        return data

    def close(self) -> None:
        self._f.close()


def _read_manifest(
    root: Path, scan_plan: Callable[[dict[str, Any]], None], bar: tqdm[Any]
) -> dict[str, Any]:
    path = root / MANIFEST_NAME
    if not root.is_dir():
        raise InputError("dataset folder not found", where=root)
    if not path.is_file():
        raise InputError(
            f"not a robcompose dataset (no {MANIFEST_NAME}; make one with robcompose generate)",
            where=root,
        )
    head: dict[str, Any] = {}
    reader = _Reader(path, bar)
    try:
        for key, value in iter_records(reader, ("plans",), where=path):  # type: ignore[arg-type]
            if key == "plans":
                if not isinstance(value, dict):
                    raise InputError("plans must hold one object per image", where=path)
                scan_plan(value)
            else:
                head[key] = value
    finally:
        reader.close()
    if head.get("format") != MANIFEST_FORMAT or "dataset_info" not in head:
        raise InputError(
            f"not a robcompose dataset manifest (format {head.get('format')!r})", where=path
        )
    return head


def scan_dataset(root: str | Path, *, progress: bool = False) -> DatasetScan:
    """Read the dataset at ``root`` (a ``robcompose generate`` output) in one streaming pass
    per file. Raises :class:`InputError` naming the file on anything malformed."""
    root = Path(root)
    dropped_per_image: Counter[int] = Counter()
    by_requested: dict[int, list[int]] = {}
    by_split: Counter[str] = Counter()

    def scan_plan(plan: dict[str, Any]) -> None:
        try:
            dropped = int(plan.get("dropped", 0))
            requested = len(plan["robots"]) + dropped
            split = str(plan["split"])
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"bad plan of image {plan.get('index')!r}: {exc!r}", where=root / MANIFEST_NAME
            ) from exc
        dropped_per_image[dropped] += 1
        row = by_requested.setdefault(requested, [0, 0])
        row[0] += 1
        row[1] += dropped
        by_split[split] += dropped

    if not root.is_dir():
        raise InputError("dataset folder not found", where=root)
    files = [root / MANIFEST_NAME] + [
        p for p in sorted((root / "annotations").glob("instances_*.json"))
    ]
    total = sum(
        p.stat().st_size * (1 if p.name == MANIFEST_NAME else 3) for p in files if p.is_file()
    )
    with _bytes_bar(total, progress) as bar:
        return _scan(root, scan_plan, bar, dropped_per_image, by_requested, by_split)


def _scan(
    root: Path,
    scan_plan: Callable[[dict[str, Any]], None],
    bar: tqdm[Any],
    dropped_per_image: Counter[int],
    by_requested: dict[int, list[int]],
    by_split: Counter[str],
) -> DatasetScan:
    head = _read_manifest(root, scan_plan, bar)
    try:
        info = DatasetInfo.from_json(head["dataset_info"])
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad dataset_info: {exc!r}", where=root / MANIFEST_NAME) from exc
    scan = DatasetScan(root=root, manifest=head, info=info)
    scan.dropped_per_image = dropped_per_image
    scan.dropped_by_requested = by_requested
    scan.dropped_by_split = by_split
    n_total = int(dict(head.get("counts", {})).get("images", 0))
    sheet_ids = set()
    if n_total:
        k = min(SHEET_IMAGES, n_total)
        sheet_ids = {round(v) + 1 for v in np.linspace(0, n_total - 1, k)}
    sheet_anns: dict[int, list[dict[str, Any]]] = {i: [] for i in sheet_ids}
    max_side = max(info.image_width, info.image_height)
    for split in info.splits:
        _scan_split(scan, split, sheet_ids, sheet_anns, max_side, bar)
    scan.sheet.sort(key=lambda s: s.index)
    _check_against_manifest(scan, head)
    return scan


def _scan_split(
    scan: DatasetScan,
    split: str,
    sheet_ids: set[int],
    sheet_anns: dict[int, list[dict[str, Any]]],
    max_side: int,
    bar: tqdm[Any],
) -> None:
    path = annotation_file(scan.root, split)
    if not path.is_file():
        raise InputError("annotation file of the dataset is missing", where=path)
    by_cat: dict[int, TypeStats] = {}
    by_cat_count: Counter[int] = Counter()
    by_ident: Counter[tuple[int, str]] = Counter()
    ident_heading: dict[tuple[int, str], Histogram] = {}
    runs = _SplitRuns()
    images = 0
    sheet_images: list[dict[str, Any]] = []

    def opened(what: str) -> _Reader:
        bar.set_postfix_str(f"{path.name} {what}", refresh=False)
        return _Reader(path, bar)

    # Three passes of ijson's C parser (stream.iter_array): categories, annotations, images.
    reader = opened("categories")
    try:
        cats = read_value(reader, "categories", where=path)  # type: ignore[arg-type]
    finally:
        reader.close()
    try:
        categories = {int(c["id"]): str(c["name"]) for c in cats or []}
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"bad categories: {exc!r}", where=path) from exc
    reader = opened("annotations")
    try:
        for rec in iter_array(reader, "annotations", where=path):  # type: ignore[arg-type]
            try:
                cat = int(rec["category_id"])
                image_id = int(rec["image_id"])
                attrs = rec["attributes"]
                ident = str(attrs["identity"])
                heading = float(attrs["heading_deg"])
                visible = float(attrs["visible_fraction"])
                _, _, w, h = (float(v) for v in rec["bbox"])
            except (KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"bad annotation record (id {_id_of(rec)}): {exc!r}", where=path
                ) from exc
            stats = by_cat.get(cat)
            if stats is None:
                if cat not in categories:
                    raise InputError(
                        f"annotation {_id_of(rec)} has category id {cat}, not in categories",
                        where=path,
                    )
                stats = by_cat[cat] = TypeStats(max_side)
            by_cat_count[cat] += 1
            by_ident[(cat, ident)] += 1
            hh = ident_heading.get((cat, ident))
            if hh is None:
                hh = ident_heading[(cat, ident)] = Histogram(0.0, 360.0, HEADING_BINS)
            hh.add(heading)
            stats.heading.add(heading)
            stats.box_size.add(max(w, h))
            if w > 0 and h > 0:
                stats.aspect.add(math.log2(w / h))
            stats.visible.add(visible)
            runs.add(image_id)
            if image_id in sheet_anns:
                sheet_anns[image_id].append(rec)
    finally:
        reader.close()
    reader = opened("images")
    try:
        for rec in iter_array(reader, "images", where=path):  # type: ignore[arg-type]
            try:
                images += 1
                src = str(rec.get("background_source", ""))
                scan.backgrounds[src] += 1
                scan.background_files[(src, str(rec.get("background_file", "")))] += 1
                if int(rec["id"]) in sheet_ids:
                    sheet_images.append(rec)
            except (AttributeError, KeyError, TypeError, ValueError) as exc:
                raise InputError(
                    f"bad image record (id {_id_of(rec)}): {exc!r}", where=path
                ) from exc
    finally:
        reader.close()
    scan.images[split] += images
    scan.instances[split] += sum(by_cat_count.values())
    for cat, stats in by_cat.items():
        name = categories[cat]
        scan.types[name] += by_cat_count[cat]
        _merge_type(scan, name, stats)
    for (cat, ident), n in by_ident.items():
        key = f"{categories[cat]}/{ident}"
        scan.identities[key] += n
        if key in scan.identity_heading:
            scan.identity_heading[key].merge(ident_heading[(cat, ident)])
        else:
            scan.identity_heading[key] = ident_heading[(cat, ident)]
    scan.robots_per_image.update(runs.per_image(images))
    for image in sheet_images:
        anns = sorted(sheet_anns.get(int(image["id"]), []), key=lambda a: int(a["id"]))
        try:
            scan.sheet.append(sample_from_coco(image, anns, categories, split))
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(
                f"bad record of image id {image.get('id')}: {exc!r}", where=path
            ) from exc


def _id_of(rec: Any) -> Any:
    return rec.get("id") if isinstance(rec, dict) else None


def _merge_type(scan: DatasetScan, name: str, stats: TypeStats) -> None:
    have = scan.per_type.get(name)
    if have is None:
        scan.per_type[name] = stats
        return
    for attr in ("heading", "box_size", "aspect", "visible"):
        getattr(have, attr).merge(getattr(stats, attr))


def _check_against_manifest(scan: DatasetScan, head: dict[str, Any]) -> None:
    """Warn where the COCO files disagree with the counts the manifest recorded (a dataset
    edited after it was generated)."""
    counts = head.get("counts")
    if not isinstance(counts, dict):
        return
    checks = [
        ("images", counts.get("images"), sum(scan.images.values())),
        ("instances", counts.get("instances"), sum(scan.instances.values())),
    ]
    for what, recorded, found in checks:
        if recorded is not None and int(recorded) != found:
            scan.warnings.append(
                f"the COCO files hold {found} {what}, the manifest recorded {recorded}"
            )
    dropped = sum(k * v for k, v in scan.dropped_per_image.items())
    if counts.get("dropped_robots") is not None and int(counts["dropped_robots"]) != dropped:
        scan.warnings.append(
            f"the plans drop {dropped} robots, the manifest's counts say {counts['dropped_robots']}"
        )
