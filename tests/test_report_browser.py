"""robcompose report pages in a real browser: Debian's chromium driven by pip's playwright.

Writes the report of a demo dataset (with a --real comparison against blurred copies of its
frames, so the page shows flags) and of the demo crop library, opens each index.html from
disk (file://, nothing served, network off), and checks: no console error, no page error,
no failed request, and every image loaded (naturalWidth > 0), one per figure of
report.json. With ``ROBCOMPOSE_DOCS_SCREENSHOTS=1`` the full-page screenshots also go to
docs/img/ (what docs/report.md shows):

    ROBCOMPOSE_DOCS_SCREENSHOTS=1 .venv/bin/python -m pytest -q tests/test_report_browser.py

Skips when chromium or playwright are absent (never ``playwright install``: the browser comes
from ``apt-get install chromium``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import cv2
import pytest

pytest.importorskip("matplotlib")
sync_api = pytest.importorskip("playwright.sync_api")

from robcompose.crops.library import CropLibrary  # noqa: E402
from robcompose.dataset import image_path  # noqa: E402
from robcompose.demo import builtin_path  # noqa: E402
from robcompose.pipeline import generate  # noqa: E402
from robcompose.recipe import load_recipe  # noqa: E402
from robcompose.report import write_report  # noqa: E402

CHROMIUM = Path("/usr/bin/chromium")
ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
REPO = Path(__file__).resolve().parents[1]
DOCS_IMG = REPO / "docs" / "img"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin"),
]


def _open(report: Path, shot: Path, sections: dict[str, int]) -> dict[str, Any]:
    """Open ``report/index.html`` in chromium; what it logged and how its images loaded."""
    seen: dict[str, Any] = {"console": [], "page": [], "failed": []}
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS, headless=True)
        try:
            context = browser.new_context(viewport={"width": 1200, "height": 900})
            # Offline: any request that leaves the folder fails (and is recorded).
            context.route(
                "**/*",
                lambda route: (
                    route.continue_() if route.request.url.startswith("file://") else route.abort()
                ),
            )
            page = context.new_page()
            page.on(
                "console", lambda m: seen["console"].append(m.text) if m.type == "error" else None
            )
            page.on("pageerror", lambda e: seen["page"].append(str(e)))
            page.on("requestfailed", lambda r: seen["failed"].append(r.url))
            page.goto((report / "index.html").as_uri())
            page.wait_for_load_state("load")
            seen["images"] = page.evaluate(
                "Array.from(document.images).map(i => [i.getAttribute('src'), i.complete,"
                " i.naturalWidth])"
            )
            page.screenshot(path=str(shot), full_page=True)
            seen["sections"] = {}
            for name, index in sections.items():
                path = shot.with_name(f"{shot.stem}_{name}.png")
                page.locator("section").nth(index).screenshot(path=str(path))
                seen["sections"][name] = path
        finally:
            browser.close()
    return seen


def _check(report: Path, shot: Path, sections: dict[str, int]) -> None:
    """Open and check the page; in docs mode copy the named sections' screenshots (by
    section position) to docs/img/<shot stem>_<name>.png at 60 %."""
    seen = _open(report, shot, sections)
    assert seen["console"] == []
    assert seen["page"] == []
    assert seen["failed"] == []
    numbers = json.loads((report / "report.json").read_text())
    assert sorted(src for src, _, _ in seen["images"]) == numbers["figures"]
    for src, complete, width in seen["images"]:
        assert complete, src
        assert width > 0, src
    if os.environ.get("ROBCOMPOSE_DOCS_SCREENSHOTS") == "1":
        DOCS_IMG.mkdir(parents=True, exist_ok=True)
        for path in seen["sections"].values():
            image = cv2.imread(str(path))
            # Docs show sections at 60 % to keep the PNGs small.
            small = cv2.resize(image, None, fx=0.6, fy=0.6, interpolation=cv2.INTER_AREA)
            cv2.imwrite(str(DOCS_IMG / path.name), small, [cv2.IMWRITE_PNG_COMPRESSION, 9])


def test_dataset_report_in_chromium(tmp_path: Path) -> None:
    recipe = load_recipe(REPO / "recipes" / "demo.yaml")
    generate(recipe, tmp_path / "ds", count=24, workers=1, progress=False)
    # "Camera" frames: the train frames blurred, their boxes 1.6 times as large.
    coco = json.loads((tmp_path / "ds" / "annotations" / "instances_train.json").read_text())
    camera = tmp_path / "camera"
    camera.mkdir()
    for im in coco["images"]:
        frame = cv2.imread(str(image_path(tmp_path / "ds", "train", im["file_name"])))
        im["file_name"] = Path(im["file_name"]).name
        cv2.imwrite(str(camera / im["file_name"]), cv2.GaussianBlur(frame, (0, 0), 2.0))
    for ann in coco["annotations"]:
        ann["bbox"] = [*ann["bbox"][:2], ann["bbox"][2] * 1.6, ann["bbox"][3] * 1.6]
    (camera / "camera.json").write_text(json.dumps(coco))
    numbers = write_report(tmp_path / "ds", tmp_path / "rep", real_path=camera / "camera.json")
    assert any("wrong scale" in f for f in numbers["real"]["flags"])
    # Sections: 0 summary, 1 balance, 2 headings, 3 boxes, 4 dropped, 5 sheet, 6 real.
    _check(
        tmp_path / "rep",
        tmp_path / "report_dataset.png",
        {"summary": 0, "balance": 1, "headings": 2, "sheet": 5, "real": 6},
    )


def test_library_report_in_chromium(tmp_path: Path) -> None:
    lib = tmp_path / "lib"
    shutil.copytree(builtin_path("demo/crops"), lib)
    # A hole in the coverage for the page to show: youbot/Y loses its dim-light crops.
    library = CropLibrary.open(lib)
    library.remove([r.id for r in library.select("youbot", "Y") if r.tags.get("light") == "dim"])
    numbers = write_report(lib, tmp_path / "rep")
    assert numbers["warnings"] == [
        "missing tag: youbot/Y has no crop with light=dim; youbot/K has some",
        "crop counts: youbot/K has 2 crops, youbot/Y only 1 (2.0x)",
    ]
    # Sections: 0 warnings, 1 crops, 2 headings, 3 sizes, 4 sheet.
    _check(tmp_path / "rep", tmp_path / "report_library.png", {"crops": 1, "sheet": 4})
