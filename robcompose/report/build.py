"""``write_report``: scan a dataset or a crop library, draw its figures and write
``index.html`` + ``report.json`` + ``figures/*.png`` into a fresh folder.

The folder is built beside its target (``.<name>.partial-report``) and renamed into place
when complete, so a failed report leaves nothing; an existing folder is replaced only with
``overwrite`` and only when it is a report (holds ``report.json``), never a user's data.
"""

from __future__ import annotations

import json
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.crops.library import CropLibrary
from robcompose.dataset import annotation_file, image_path
from robcompose.errors import InputError, OutputError
from robcompose.report import figures, html, real, sheets
from robcompose.report.dataset import DatasetScan, is_dataset, scan_dataset
from robcompose.report.library import LibraryScan, is_library, scan_library
from robcompose.report.stream import iter_array, open_json

REPORT_JSON = "report.json"
FIGURES = "figures"


def detect(path: Path) -> str:
    """``"dataset"`` (a folder with manifest.json) or ``"library"`` (with index.jsonl)."""
    if not path.exists():
        raise InputError("not found", where=path)
    if is_dataset(path):
        return "dataset"
    if is_library(path):
        return "library"
    raise InputError(
        "neither a robcompose dataset (manifest.json) nor a crop library (index.jsonl)",
        where=path,
    )


def write_report(
    path: str | Path,
    out: str | Path,
    *,
    real_path: str | Path | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> dict[str, Any]:
    """Write the report of the dataset or library at ``path`` into the folder ``out``;
    returns the numbers written to ``report.json``. ``real_path`` (datasets only) adds the
    comparison with real frames (:mod:`robcompose.report.real`)."""
    src, target = Path(path), Path(out)
    figures.require()  # the [report] extra, before anything is read or written
    kind = detect(src)
    if real_path is not None and kind != "dataset":
        raise InputError(
            "--real compares a dataset's composites; this is a crop library", where="--real"
        )
    _check_out(target, overwrite)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(
        tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial-report", dir=target.parent)
    )
    try:
        (tmp / FIGURES).mkdir()
        if kind == "dataset":
            numbers, page = _dataset_report(src, tmp, real_path, progress)
        else:
            numbers, page = _library_report(src, tmp)
        (tmp / REPORT_JSON).write_text(
            json.dumps(numbers, sort_keys=True, indent=1) + "\n", encoding="utf-8"
        )
        (tmp / "index.html").write_text(page, encoding="utf-8")
        if target.exists():
            shutil.rmtree(target)
        tmp.rename(target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return numbers


def _check_out(target: Path, overwrite: bool) -> None:
    if not target.exists():
        return
    if not target.is_dir():
        raise OutputError("exists and is not a folder", where=target)
    if not any(target.iterdir()):
        return
    if not (target / REPORT_JSON).is_file():
        raise OutputError(
            "folder exists, is not empty and is not a report; not replaced", where=target
        )
    if not overwrite:
        raise OutputError("a report exists here (use --overwrite to replace it)", where=target)


def _fig(tmp: Path, name: str) -> Path:
    return tmp / FIGURES / f"{name}.png"


def _rel(p: Path | None) -> str:
    return "" if p is None else f"{FIGURES}/{p.name}"


# -- dataset ----------------------------------------------------------------------------------


class _Figures:
    """The figures a page shows, in the order added: :meth:`add` gives a figure's HTML
    (empty for a figure that was not drawn), :meth:`listed` the sorted relative paths for
    ``report.json``."""

    def __init__(self) -> None:
        self.paths: list[Path] = []

    def add(self, p: Path | None) -> str:
        if p is None:
            return ""
        self.paths.append(p)
        return html.figure(_rel(p), p.stem)

    def listed(self, *extra: Path | None) -> list[str]:
        return sorted(_rel(p) for p in [*self.paths, *(e for e in extra if e is not None)])


def _dataset_report(
    root: Path, tmp: Path, real_path: str | Path | None, progress: bool
) -> tuple[dict[str, Any], str]:
    scan = scan_dataset(root, progress=progress)
    numbers = scan.to_json()
    targets = scan.targets()
    figs = _Figures()
    add = figs.add

    balance = "".join(
        [
            add(
                figures.bars(
                    _fig(tmp, "splits"), "images per split", scan.images, targets["splits"]
                )
            ),
            add(
                figures.bars(_fig(tmp, "types"), "instances per type", scan.types, targets["types"])
            ),
            add(
                figures.bars(
                    _fig(tmp, "identities"),
                    "instances per identity",
                    scan.identities,
                    targets["identities"],
                )
            ),
            add(
                figures.bars(
                    _fig(tmp, "backgrounds"),
                    "images per background source",
                    scan.backgrounds,
                    targets["backgrounds"],
                )
            ),
            add(
                figures.bars(
                    _fig(tmp, "robots_per_image"),
                    "images by robots per image",
                    {str(k): v for k, v in sorted(scan.robots_per_image.items())},
                    targets["robots_per_image"],
                )
            ),
        ]
    )
    per_type = scan.per_type
    heading = add(
        figures.polar_headings(
            _fig(tmp, "heading_types"),
            "heading per type",
            {t: s.heading for t, s in sorted(per_type.items())},
        )
    )
    heading += add(
        figures.polar_headings(
            _fig(tmp, "heading_identities"),
            "heading per identity",
            dict(sorted(scan.identity_heading.items())),
        )
    )
    shapes = "".join(
        [
            add(
                figures.histograms(
                    _fig(tmp, "box_size"),
                    "visible box size per type",
                    {t: s.box_size for t, s in sorted(per_type.items())},
                    "longest side of the visible box, px",
                )
            ),
            add(
                figures.histograms(
                    _fig(tmp, "aspect"),
                    "visible box aspect per type",
                    {t: s.aspect for t, s in sorted(per_type.items())},
                    "log2(width / height)",
                )
            ),
            add(
                figures.histograms(
                    _fig(tmp, "visible_fraction"),
                    "visible fraction per type",
                    {t: s.visible for t, s in sorted(per_type.items())},
                    "visible pixels / pasted pixels",
                    trim=False,
                )
            ),
        ]
    )
    sheet, sheet_warn = sheets.dataset_sheet(
        root, scan.sheet, scan.info.categories, _fig(tmp, "contact_sheet")
    )
    numbers["warnings"] += sheet_warn
    real_html = ""
    if real_path is not None:
        comparison, real_html = _real_section(scan, Path(real_path), tmp, progress, add)
        numbers["real"] = comparison
        numbers["warnings"] += comparison["flags"]
    numbers["figures"] = figs.listed(sheet)
    d = numbers["dropped"]
    uniform = numbers["heading_uniformity"]
    uni_rows = [{"identity": k, **v} for k, v in uniform.items()]
    stat_rows = []
    for t, block in numbers["per_type"].items():
        for what, label in (
            ("box_size_px", "box size px"),
            ("aspect_log2", "aspect log2"),
            ("visible_fraction", "visible fraction"),
        ):
            stat_rows.append(
                {
                    "type": t,
                    "what": label,
                    **{k: block[what][k] for k in ("n", "mean", "min", "p05", "p50", "p95", "max")},
                }
            )
    man = numbers["manifest"]
    sections = [
        (
            "Summary",
            html.table(
                [
                    {"what": "images", "value": numbers["counts"]["images"]},
                    {"what": "instances", "value": numbers["counts"]["instances"]},
                    {"what": "dropped robots", "value": d["robots"]},
                    {"what": "seed", "value": man["seed"]},
                    {"what": "robcompose version", "value": man["robcompose_version"]},
                ],
                ["value"],
                first="what",
            )
            + html.warnings_block(numbers["warnings"]),
        ),
        (
            "Balance against the recipe",
            "".join(
                [
                    html.share_table(numbers["splits"], "images", "split"),
                    html.share_table(numbers["types"], "instances", "type"),
                    html.share_table(numbers["identities"], "instances", "identity"),
                    html.share_table(numbers["backgrounds"], "images", "background source"),
                    html.table(
                        [{"file": k, **v} for k, v in numbers["background_files"].items()],
                        ["images", "share_in_source", "target_in_source"],
                        first="file",
                    ),
                    html.share_table(numbers["robots_per_image"], "images", "robots per image"),
                    balance,
                ]
            ),
        ),
        (
            "Headings",
            heading
            + html.table(
                uni_rows, ["instances", "resultant_length", "chi2_p", "uniform"], first="identity"
            ),
        ),
        (
            "Boxes and visibility",
            html.table(
                stat_rows, ["what", "n", "mean", "min", "p05", "p50", "p95", "max"], first="type"
            )
            + shapes,
        ),
        (
            "Dropped placements",
            f"<p>{html.esc(d['why'])}</p>"
            + html.table(
                [{"requested robots": k, **v} for k, v in d["by_requested"].items()],
                ["images", "requested", "dropped"],
                first="requested robots",
            )
            + html.table(
                [{"split": k, "dropped": v} for k, v in d["by_split"].items()],
                ["dropped"],
                first="split",
            )
            + html.table(
                [{"limit": k, "value": v} for k, v in d["limits"].items()], ["value"], first="limit"
            ),
        ),
        (
            "Contact sheet",
            html.figure(_rel(sheet), "contact sheet")
            if sheet
            else "<p>No frame could be read.</p>",
        ),
    ]
    if real_html:
        sections.append(("Composites against real frames", real_html))
    sections.append(
        (
            "Manifest: seed, version, recipe",
            f"<pre>{html.esc(json.dumps(man, sort_keys=True, indent=1))}</pre>",
        )
    )
    return numbers, html.page(f"robcompose report: {root.name}", sections)


def _composite_items(scan: DatasetScan, k: int) -> list[tuple[Path, list[real.Labelled]]]:
    """Up to ``k`` composites (evenly spread image ids) with their visible boxes."""
    n = sum(scan.images.values())
    ids = {round(v) + 1 for v in np.linspace(0, n - 1, min(n, k))} if n else set()
    files: dict[int, tuple[str, str]] = {}
    boxes: dict[int, list[real.Labelled]] = {i: [] for i in ids}
    for split in scan.info.splits:
        path = annotation_file(scan.root, split)
        with open_json(path) as f:
            for im in iter_array(f, "images", where=path):
                if int(im["id"]) in ids:
                    files[int(im["id"])] = (split, str(im["file_name"]))
        with open_json(path) as f:
            names = {int(c["id"]): str(c["name"]) for c in iter_array(f, "categories", where=path)}
        with open_json(path) as f:
            for ann in iter_array(f, "annotations", where=path):
                if int(ann["image_id"]) in boxes:
                    x, y, w, h = (float(v) for v in ann["bbox"])
                    name = names.get(int(ann["category_id"]), "")
                    boxes[int(ann["image_id"])].append((name, (x, y, w, h)))
    return [(image_path(scan.root, *files[i]), boxes[i]) for i in sorted(files)]


def _real_section(
    scan: DatasetScan, real_path: Path, tmp: Path, progress: bool, add: Callable[[Path | None], str]
) -> tuple[dict[str, Any], str]:
    size = (scan.info.image_width, scan.info.image_height)
    real_items = real.real_sources(real_path)
    comp = real.measure(_composite_items(scan, real.MAX_FRAMES), size, "composites", progress)
    camera = real.measure(real_items, size, "real frames", progress)
    result = real.compare(comp, camera)
    result["real"] = str(real_path)
    parts = []
    boxed = any(camera.robots[stat] for stat in real.STATS)  # real boxes were given
    for where, side_c, side_r in (
        ("frames", comp.frames, camera.frames),
        ("robots", comp.robots, camera.robots),
    ):
        if where == "robots" and not boxed:
            continue
        panels = {
            stat: {"composites": side_c[stat], "real": side_r[stat]}
            for stat in real.STATS
            if side_c[stat] or side_r[stat]
        }
        if panels:
            parts.append(
                add(
                    figures.distributions(
                        _fig(tmp, f"real_{where}"), f"{where}: composites and real", panels
                    )
                )
            )
    sizes = {}
    for t in result["robot_size_px"] if boxed else ():
        cs = real.all_sizes(comp) if t == "all" else comp.sizes[t]
        rs = real.all_sizes(camera) if t == "all" else camera.sizes[t]
        sizes[f"{t}: longest box side, px"] = {"composites": cs, "real": rs}
    if sizes:
        parts.append(add(figures.distributions(_fig(tmp, "real_robot_size"), "robot size", sizes)))
    size_rows = [
        {
            "type": t,
            "composites p50": v["composites"]["p50"],
            "real p50": v["real"]["p50"],
            "ratio": v.get("ratio"),
            "n composites": v["composites"]["n"],
            "n real": v["real"]["n"],
        }
        for t, v in result["robot_size_px"].items()
        if boxed
    ]
    rows = []
    for where in ("frames", "robots") if boxed else ("frames",):
        for stat, v in result[where].items():
            rows.append(
                {
                    "where": where,
                    "statistic": stat,
                    "composites p50": v["composites"]["p50"],
                    "real p10": v["real"]["p10"],
                    "real p50": v["real"]["p50"],
                    "real p90": v["real"]["p90"],
                    "n composites": v["composites"]["n"],
                    "n real": v["real"]["n"],
                }
            )
    note = (
        ""
        if boxed
        else "<p>The real frames came without boxes: robot regions and sizes are not compared"
        " (give a COCO file to compare them).</p>"
    )
    body = note + (
        html.warnings_block(result["flags"], "Composites and real frames agree on every statistic.")
        + html.table(
            rows,
            [
                "statistic",
                "composites p50",
                "real p10",
                "real p50",
                "real p90",
                "n composites",
                "n real",
            ],
            first="where",
        )
        + html.table(
            size_rows,
            ["composites p50", "real p50", "ratio", "n composites", "n real"],
            first="type",
        )
        + "".join(parts)
    )
    return result, body


# -- library ----------------------------------------------------------------------------------


def _library_report(root: Path, tmp: Path) -> tuple[dict[str, Any], str]:
    scan: LibraryScan = scan_library(root)
    numbers = scan.to_json()
    figs = _Figures()
    add = figs.add

    recs = scan.records
    from collections import Counter

    counts = "".join(
        [
            add(
                figures.bars(
                    _fig(tmp, "types"),
                    "crops per type",
                    Counter(r.robot_type for r in recs),
                    ylabel="share of crops",
                )
            ),
            add(
                figures.bars(
                    _fig(tmp, "identities"),
                    "crops per identity",
                    Counter(f"{r.robot_type}/{r.identity}" for r in recs),
                    ylabel="share of crops",
                )
            ),
            add(
                figures.bars(
                    _fig(tmp, "tags"),
                    "crops per tag",
                    Counter(f"{k}={v}" for r in recs for k, v in r.tags.items()),
                    ylabel="share of crops",
                )
            )
            if any(r.tags for r in recs)
            else "",
            add(
                figures.bars(
                    _fig(tmp, "methods"),
                    "crops per method",
                    Counter(r.method for r in recs),
                    ylabel="share of crops",
                )
            ),
        ]
    )
    heading = add(
        figures.polar_headings(
            _fig(tmp, "source_headings"), "source headings per identity", scan.headings()
        )
    )
    size = add(
        figures.histograms(
            _fig(tmp, "crop_size"),
            "crop size per type",
            scan.sizes(),
            "longest side of the aligned crop, px",
        )
    )
    sheet, warn = sheets.library_sheet(CropLibrary.open(root), recs, _fig(tmp, "contact_sheet"))
    numbers["warnings"] += warn
    numbers["figures"] = figs.listed(sheet)
    ident_rows = [
        {
            "identity": k,
            **{c: v[c] for c in ("crops", "methods", "tags", "size_px", "heading_sectors_covered")},
        }
        for k, v in numbers["identities"].items()
    ]
    sections = [
        (
            "Coverage warnings",
            html.warnings_block(
                numbers["warnings"],
                "No coverage warnings: every identity has every tag value of its type, and "
                "crop counts and sizes are even.",
            ),
        ),
        (
            "Crops",
            html.table(
                ident_rows,
                ["crops", "methods", "tags", "size_px", "heading_sectors_covered"],
                first="identity",
            )
            + counts,
        ),
        (
            "Headings covered",
            "<p>Source headings the crops were recorded at (polar: 0 = +x, counter-clockwise "
            "on screen; a sector counts as covered with one crop in its 30 degrees).</p>" + heading,
        ),
        ("Crop sizes", size),
        (
            "Contact sheet (aligned: front along +x, arrow = heading 0)",
            html.figure(_rel(sheet), "contact sheet") if sheet else "<p>No crop could be read.</p>",
        ),
    ]
    return numbers, html.page(f"robcompose report: crop library {root.name}", sections)
