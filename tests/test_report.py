"""robcompose report: its numbers against counts made independently from the COCO files
(pycocotools, plain json, numpy), coverage warnings of a library built in code, the
--real comparison on frames made to disagree, and the CLI's exit codes.

The HTML in a real browser is tested in tests/test_report_browser.py.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest
from composekit import arrow_crop, base_recipe, recipe_from

pytest.importorskip("matplotlib")
pytest.importorskip("ijson")

from pycocotools.coco import COCO

from robcompose.cli import main
from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.dataset import image_path
from robcompose.errors import InputError
from robcompose.pipeline import generate
from robcompose.report import coverage_warnings, scan_library, write_report
from robcompose.report.stream import iter_array, iter_records


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """40 images, crowded enough (up to 6 robots on 160x120, no occlusion allowed, few
    attempts) that some robots are dropped."""
    tmp = tmp_path_factory.mktemp("rep")
    recipe = recipe_from(
        tmp,
        base_recipe(
            tmp,
            count=40,
            robots_per_image=[1, 6],
            max_occlusion=0.0,
            placement_attempts=3,
        ),
    )
    out = tmp / "ds"
    generate(recipe, out, workers=1, progress=False)
    return out


@pytest.fixture(scope="module")
def report(dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("out") / "report"
    numbers = write_report(dataset, out)
    return out, numbers


def _cocos(dataset: Path) -> dict[str, COCO]:
    return {
        p.stem.removeprefix("instances_"): COCO(str(p))
        for p in sorted((dataset / "annotations").glob("instances_*.json"))
    }


def test_counts_match_pycocotools(dataset: Path, report: tuple[Path, dict]) -> None:
    _, n = report
    cocos = _cocos(dataset)
    assert {s: n["splits"][s]["images"] for s in cocos} == {
        s: len(c.getImgIds()) for s, c in cocos.items()
    }
    types, idents, sources, files, per_image = Counter(), Counter(), Counter(), Counter(), Counter()
    for c in cocos.values():
        names = {cat["id"]: cat["name"] for cat in c.loadCats(c.getCatIds())}
        for cid, name in names.items():
            types[name] += len(c.getAnnIds(catIds=[cid]))
        for ann in c.loadAnns(c.getAnnIds()):
            idents[f"{names[ann['category_id']]}/{ann['attributes']['identity']}"] += 1
        for img in c.loadImgs(c.getImgIds()):
            sources[img["background_source"]] += 1
            files[f"{img['background_source']}/{img['background_file']}"] += 1
            per_image[len(c.getAnnIds(imgIds=[img["id"]]))] += 1
    assert {k: v["instances"] for k, v in n["types"].items()} == dict(types)
    assert {k: v["instances"] for k, v in n["identities"].items() if v["instances"]} == dict(idents)
    assert {k: v["images"] for k, v in n["backgrounds"].items()} == dict(sources)
    assert {k: v["images"] for k, v in n["background_files"].items()} == dict(files)
    assert {int(k): v["images"] for k, v in n["robots_per_image"].items() if v["images"]} == dict(
        per_image
    )
    assert n["counts"]["instances"] == sum(types.values())
    # Shares next to the recipe's targets.
    assert n["splits"]["train"]["target"] == 0.75
    assert n["backgrounds"]["black"]["target"] == 0.5
    assert n["identities"]["disc/x"]["target"] == pytest.approx(0.5 / 3, abs=1e-6)


def test_histograms_match_numpy(dataset: Path, report: tuple[Path, dict]) -> None:
    _, n = report
    values: dict[str, dict[str, list[float]]] = {}
    for c in _cocos(dataset).values():
        names = {cat["id"]: cat["name"] for cat in c.loadCats(c.getCatIds())}
        for ann in c.loadAnns(c.getAnnIds()):
            v = values.setdefault(names[ann["category_id"]], {"h": [], "s": [], "vf": []})
            v["h"].append(ann["attributes"]["heading_deg"])
            v["s"].append(max(ann["bbox"][2], ann["bbox"][3]))
            v["vf"].append(ann["attributes"]["visible_fraction"])
    for t, v in values.items():
        block = n["per_type"][t]
        expect, _ = np.histogram(v["h"], bins=36, range=(0, 360))
        assert block["heading_deg"]["counts"] == expect.tolist()
        assert block["box_size_px"]["min"] == min(v["s"])
        assert block["box_size_px"]["max"] == max(v["s"])
        assert block["box_size_px"]["mean"] == pytest.approx(np.mean(v["s"]), abs=1e-5)
        # Quantiles at bin resolution (1 px).
        assert abs(block["box_size_px"]["p50"] - float(np.median(v["s"]))) <= 1.0
        assert block["visible_fraction"]["n"] == len(v["vf"])


def test_dropped_match_plans(dataset: Path, report: tuple[Path, dict]) -> None:
    _, n = report
    plans = json.loads((dataset / "manifest.json").read_text())["plans"]
    dropped = sum(p["dropped"] for p in plans)
    assert dropped > 0  # the fixture is crowded on purpose
    assert n["dropped"]["robots"] == dropped
    assert n["dropped"]["images_with_drops"] == sum(p["dropped"] > 0 for p in plans)
    by_req: Counter[int] = Counter()
    for p in plans:
        by_req[len(p["robots"]) + p["dropped"]] += p["dropped"]
    assert {int(k): v["dropped"] for k, v in n["dropped"]["by_requested"].items()} == dict(by_req)
    assert n["manifest"]["seed"] == 5
    assert n["manifest"]["recipe"]["placement_attempts"] == 3


def test_report_files(report: tuple[Path, dict]) -> None:
    out, n = report
    assert json.loads((out / "report.json").read_text()) == n
    page = (out / "index.html").read_text()
    for rel in n["figures"]:
        assert (out / rel).is_file()
        assert f'src="{rel}"' in page
        assert cv2.imread(str(out / rel)) is not None
    assert "figures/contact_sheet.png" in n["figures"]
    assert "http" not in page  # nothing fetched from the network


def test_stream_reads_any_layout(tmp_path: Path) -> None:
    data = {
        "z": [1, 2],
        "images": [{"id": 2, "x": [1.5, {"a": None}]}, {"id": 1}],
        "annotations": [],
        "info": {"k": "v"},
        "n": 3,
    }
    path = tmp_path / "a.json"
    path.write_text(json.dumps(data, indent=3))
    with path.open("rb") as f:
        got = list(iter_records(f, ("images", "annotations"), where=path))
    assert got == [
        ("z", [1, 2]),
        ("images", data["images"][0]),
        ("images", data["images"][1]),
        ("info", {"k": "v"}),
        ("n", 3),
    ]
    with path.open("rb") as f:
        assert list(iter_array(f, "images", where=path)) == data["images"]
    path.write_text(json.dumps(data)[:-9])
    with path.open("rb") as f, pytest.raises(InputError, match=r"a\.json"):
        list(iter_records(f, ("images",), where=path))


def _crop(lib_crops: list[NewCrop], ident: str, tags: dict[str, str], w: int = 120) -> None:
    rgba = arrow_crop(w, w // 3)
    lib_crops.append(
        NewCrop(
            rgba=rgba,
            robot_type="youbot",
            identity=ident,
            method="manual",
            source_frame=f"rec/{ident}_{len(lib_crops)}.png",
            source_box=(0.0, 0.0, float(rgba.shape[1]), float(rgba.shape[0])),
            source_heading_deg=float(30 * len(lib_crops) % 360),
            tags=tags,
        )
    )


def test_coverage_warning_missing_marker_position(tmp_path: Path) -> None:
    """youbot/B was recorded only with its marker at the front: the report says so."""
    crops: list[NewCrop] = []
    for marker in ("front", "back"):
        _crop(crops, "A", {"marker": marker, "light": "lamp"})
        _crop(crops, "C", {"marker": marker, "light": "lamp"})
    _crop(crops, "B", {"marker": "front", "light": "lamp"})
    _crop(crops, "B", {"marker": "front", "light": "lamp"})
    lib = CropLibrary.open(tmp_path / "lib", create=True)
    lib.add(crops)
    warnings = scan_library(tmp_path / "lib").to_json()["warnings"]
    assert warnings == [
        "missing tag: youbot/B has no crop with marker=back; youbot/A, youbot/C have some"
    ]
    # Complete coverage: no warning.
    lib.add(crops[:0] or [c for c in crops[:1]])  # one more A crop: still no count warning
    more: list[NewCrop] = []
    _crop(more, "B", {"marker": "back", "light": "lamp"})
    lib.add(more)
    assert scan_library(tmp_path / "lib").to_json()["warnings"] == []


def test_coverage_warning_counts_and_sizes() -> None:
    crops: list[NewCrop] = []
    for _ in range(6):
        _crop(crops, "A", {})
    _crop(crops, "B", {}, w=180)
    from robcompose.records import CropRecord

    records = [
        CropRecord(
            id=f"c{i}",
            robot_type=c.robot_type,
            identity=c.identity,
            method="manual",
            file=f"crops/c{i}.png",
            width=c.rgba.shape[1],
            height=c.rgba.shape[0],
            source_frame=c.source_frame,
            source_box=c.source_box,
            source_heading_deg=c.source_heading_deg,
            tags=c.tags,
        )
        for i, c in enumerate(crops)
    ]
    warnings = coverage_warnings(records)
    assert warnings == [
        "crop counts: youbot/A has 6 crops, youbot/B only 1 (6.0x)",
        "crop sizes: youbot/B crops are 180 px (median longest side), youbot/A 120 px (1.50x)",
    ]


def test_library_report(tmp_path: Path) -> None:
    crops: list[NewCrop] = []
    _crop(crops, "A", {"marker": "front"})
    _crop(crops, "A", {"marker": "back"})
    _crop(crops, "B", {"marker": "front"})
    CropLibrary.open(tmp_path / "lib", create=True).add(crops)
    n = write_report(tmp_path / "lib", tmp_path / "rep")
    assert n["kind"] == "library"
    assert n["crops"] == 3
    assert n["identities"]["youbot/A"]["tags"] == {"marker=back": 1, "marker=front": 1}
    assert n["identities"]["youbot/A"]["heading_sectors_covered"] == 2  # 0 and 30 deg
    assert any("youbot/B has no crop with marker=back" in w for w in n["warnings"])
    assert "figures/contact_sheet.png" in n["figures"]


def _real_coco(dataset: Path, tmp: Path, *, blur: float, box_scale: float) -> Path:
    """A 'real' COCO file of the dataset's frames (both splits): blurred by ``blur``
    (Gaussian sigma, px), boxes scaled by ``box_scale`` about their corner."""
    data = json.loads((dataset / "annotations" / "instances_train.json").read_text())
    val = json.loads((dataset / "annotations" / "instances_val.json").read_text())
    split_of = {im["file_name"]: "train" for im in data["images"]}
    split_of.update({im["file_name"]: "val" for im in val["images"]})
    data["images"] += val["images"]
    data["annotations"] += val["annotations"]
    (tmp / "real").mkdir(exist_ok=True)
    for im in data["images"]:
        frame = cv2.imread(str(image_path(dataset, split_of[im["file_name"]], im["file_name"])))
        if blur:
            frame = cv2.GaussianBlur(frame, (0, 0), blur)
        name = Path(im["file_name"]).name
        cv2.imwrite(str(tmp / "real" / name), frame)
        im["file_name"] = name
    for ann in data["annotations"]:
        x, y, w, h = ann["bbox"]
        ann["bbox"] = [x, y, w * box_scale, h * box_scale]
    path = tmp / "real" / "real.json"
    path.write_text(json.dumps(data))
    return path


def test_real_same_frames_agree(dataset: Path, tmp_path: Path) -> None:
    real = _real_coco(dataset, tmp_path, blur=0.0, box_scale=1.0)
    n = write_report(dataset, tmp_path / "rep", real_path=real)
    assert n["real"]["flags"] == []
    assert set(n["real"]["robot_size_px"]) == {"arrow", "disc"}
    for row in n["real"]["robot_size_px"].values():
        assert row["ratio"] == 1.0


def test_real_blurred_and_larger_robots_flagged(dataset: Path, tmp_path: Path) -> None:
    real = _real_coco(dataset, tmp_path, blur=2.5, box_scale=2.0)
    n = write_report(dataset, tmp_path / "rep", real_path=real)
    flags = n["real"]["flags"]
    assert any(f.startswith("frames: composites are sharper than the camera") for f in flags)
    assert any(f.startswith("robots at the wrong scale (arrow)") for f in flags)
    assert any(f.startswith("robots at the wrong scale (disc)") for f in flags)
    assert (
        n["real"]["frames"]["sharpness"]["real"]["p50"]
        < n["real"]["frames"]["sharpness"]["composites"]["p50"]
    )


def test_cli(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "r"
    assert main(["report", str(dataset), "--out", str(out), "--no-progress"]) == 0
    assert "index.html" in capsys.readouterr().out
    # An existing report is replaced only with --overwrite; a folder of other things never.
    assert main(["report", str(dataset), "--out", str(out), "--no-progress"]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert main(["report", str(dataset), "--out", str(out), "--overwrite", "--no-progress"]) == 0
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep")
    assert main(["report", str(dataset), "--out", str(other), "--overwrite", "--no-progress"]) == 1
    assert (other / "notes.txt").read_text() == "keep"
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "not a report" in err
    # Not a dataset or library; a dataset with a truncated COCO file: one line, exit 1.
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "x")]) == 1
    assert "neither a robcompose dataset" in capsys.readouterr().err
    bad = tmp_path / "bad"
    import shutil

    shutil.copytree(dataset, bad)
    f = bad / "annotations" / "instances_val.json"
    f.write_bytes(f.read_bytes()[:200])
    assert main(["report", str(bad), "--out", str(tmp_path / "y"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "instances_val.json" in err
    assert err.count("\n") == 1
    assert not (tmp_path / "y").exists()
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []
