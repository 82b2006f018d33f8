"""generate(): determinism (workers, image alone, seeds), COCO validity, manifest, output
folder handling, the golden tiny recipe, the demo recipe and the preview command."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from composekit import base_recipe, recipe_from, write_recipe
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from robcompose import __version__
from robcompose.cli import main
from robcompose.compose.compositor import Compositor, render_image
from robcompose.compose.plan import ImagePlan
from robcompose.dataset import image_path
from robcompose.errors import OutputError
from robcompose.export.coco import read_dataset
from robcompose.images import encode_image
from robcompose.pipeline import generate, read_plan
from robcompose.recipe import Recipe

GOLDEN = Path(__file__).parent / "golden" / "compose_tiny_plans.json"


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def recipe(tmp_path_factory: pytest.TempPathFactory) -> Recipe:
    tmp = tmp_path_factory.mktemp("pipe")
    return recipe_from(tmp, base_recipe(tmp, count=12))


@pytest.fixture(scope="module")
def run_1(recipe: Recipe, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run1") / "ds"
    generate(recipe, out, workers=1, progress=False)
    return out


def test_one_vs_two_workers_byte_identical(recipe: Recipe, run_1: Path, tmp_path: Path) -> None:
    generate(recipe, tmp_path / "ds2", workers=2, progress=False)
    a, b = _tree(run_1), _tree(tmp_path / "ds2")
    assert sorted(a) == sorted(b)
    assert len([k for k in a if k.startswith("images/")]) == 12
    for key in a:
        assert a[key] == b[key], key
    # Only the dataset itself is left in the parent folder.
    assert [p.name for p in tmp_path.iterdir()] == ["ds2"]


def test_other_seed_differs(recipe: Recipe, run_1: Path, tmp_path: Path) -> None:
    generate(recipe, tmp_path / "ds", workers=1, seed=6, progress=False)
    a, b = _tree(run_1), _tree(tmp_path / "ds")
    assert a["manifest.json"] != b["manifest.json"]
    images = [k for k in a if k.startswith("images/") and k in b]
    assert sum(a[k] != b[k] for k in images) >= len(images) // 2


def test_image_7_alone_equals_image_7_of_run(recipe: Recipe, run_1: Path) -> None:
    frame, sample = render_image(recipe, 7)
    on_disk = image_path(run_1, sample.split, sample.file_name)
    assert encode_image(frame, ".png") == on_disk.read_bytes()
    _, splits = read_dataset(run_1)
    from_coco = next(s for s in splits[sample.split] if s.index == 7)
    assert from_coco == sample
    # And from its one manifest line.
    plan = read_plan(run_1, 7)
    assert plan == Compositor(recipe).plan(7)


def test_manifest(recipe: Recipe, run_1: Path) -> None:
    text = (run_1 / "manifest.json").read_text()
    manifest = json.loads(text)
    assert manifest["robcompose_version"] == __version__
    assert manifest["seed"] == recipe.seed
    assert manifest["recipe"]["count"] == 12
    assert manifest["recipe"]["library"] == recipe.library
    assert len(manifest["plans"]) == 12
    assert [p["index"] for p in manifest["plans"]] == list(range(12))
    counts = manifest["counts"]
    assert counts["images"] == 12
    assert sum(v["images"] for v in counts["splits"].values()) == 12
    assert sum(counts["types"].values()) == counts["instances"]
    assert sum(counts["identities"].values()) == counts["instances"]
    assert sum(counts["backgrounds"].values()) == 12
    assert manifest["dataset_info"]["categories"] == ["arrow", "disc"]
    # One plan per line, so a bad image is reproduced from one line.
    plan_lines = [line for line in text.splitlines() if line.lstrip().startswith('{"background"')]
    assert len(plan_lines) == 12
    assert ImagePlan.from_json(json.loads(plan_lines[3].rstrip(","))).index == 3


def test_coco_loads_and_gt_vs_gt_is_perfect(run_1: Path) -> None:
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(run_1 / "annotations" / "instances_train.json"))
        anns = gt.dataset["annotations"]
        assert anns
        dets = [{**a, "score": 1.0} for a in anns]
        for a in anns:
            image = gt.imgs[a["image_id"]]
            assert (run_1 / "images" / "train" / image["file_name"]).is_file()
        for iou_type in ("bbox", "segm"):
            ev = COCOeval(
                gt, gt.loadRes([{k: v for k, v in d.items() if k != "id"} for d in dets]), iou_type
            )
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
            assert ev.stats[0] == pytest.approx(1.0)


def test_labels_match_written_pixels(run_1: Path) -> None:
    """On the black background the visible masks of the PNG frames can be checked directly."""
    _, splits = read_dataset(run_1)
    checked = 0
    for split in splits.values():
        for sample in split:
            if sample.background_source != "black":
                continue
            frame = cv2.imread(str(image_path(run_1, sample.split, sample.file_name)))
            lit = frame.max(axis=2) > 127
            from pycocotools import mask as mask_utils

            union = np.zeros_like(lit)
            for inst in sample.instances:
                union |= mask_utils.decode(inst.segmentation).astype(bool)
            # Labelled pixels and bright pixels agree except along anti-aliased edges.
            assert (union ^ lit).sum() <= 0.15 * max(1, lit.sum())
            checked += 1
    assert checked > 0


def test_refuses_non_empty_output_and_overwrites(recipe: Recipe, tmp_path: Path) -> None:
    out = tmp_path / "ds"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(OutputError, match="--overwrite"):
        generate(recipe, out, workers=1, count=2, progress=False)
    assert (out / "keep.txt").read_text() == "mine"
    # overwrite replaces only a robcompose dataset, never a folder of the user's own files.
    with pytest.raises(OutputError, match="not a robcompose dataset"):
        generate(recipe, out, workers=1, count=2, overwrite=True, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    (out / "keep.txt").unlink()
    generate(recipe, out, workers=1, count=2, progress=False)
    first = (out / "manifest.json").read_bytes()
    generate(recipe, out, workers=1, count=3, overwrite=True, progress=False)
    assert (out / "manifest.json").read_bytes() != first
    assert len(json.loads((out / "manifest.json").read_text())["plans"]) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]


def test_cli_generate_refuses_then_overwrites(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = write_recipe(tmp_path, base_recipe(tmp_path, count=3))
    out = tmp_path / "ds"
    args = ["generate", str(path), "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(args) == 0
    first = capsys.readouterr().out
    assert f"dataset: {out}" in first
    assert main(args) == 1
    assert "use --overwrite" in capsys.readouterr().err
    assert main([*args, "--overwrite", "--count", "4"]) == 0
    assert len(json.loads((out / "manifest.json").read_text())["plans"]) == 4


def test_golden_tiny_recipe(recipe: Recipe) -> None:
    """The plans of a tiny recipe from code-generated assets, frozen. A change here changes
    every dataset made with an old seed: update the golden file only on purpose."""
    compositor = Compositor(recipe)
    got = [compositor.plan(i).to_json() for i in range(6)]
    expected = json.loads(GOLDEN.read_text())
    assert json.loads(json.dumps(got)) == expected


@pytest.mark.slow
def test_demo_recipe_and_preview(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROBCOMPOSE_CACHE", str(tmp_path / "cache"))
    demo = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
    out = tmp_path / "demo"
    code = main(["generate", str(demo), "--out", str(out), "--count", "8", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    assert f"dataset: {out}" in capsys.readouterr().out
    info, splits = read_dataset(out)
    assert info.categories == ("sphero", "copter", "youbot")
    assert sum(len(s) for s in splits.values()) == 8
    sheet = tmp_path / "sheet.png"
    assert main(["preview", str(demo), "--count", "4", "--columns", "2", "--out", str(sheet)]) == 0
    image = cv2.imread(str(sheet))
    assert image is not None
    assert image.shape[1] == 2 * 480 + 3 * 4


def test_background_failing_in_a_worker(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A background whose header and end marker are fine but whose data is corrupt fails only
    when a worker decodes it: still one line naming the file, exit 1, nothing left behind."""
    data = base_recipe(tmp_path, count=6, backgrounds=[{"name": "noise", "path": "bg_noise"}])
    path = write_recipe(tmp_path, data)
    for bg in (tmp_path / "bg_noise").iterdir():
        raw = bytearray(bg.read_bytes())
        raw[100:-100] = bytes(len(raw) - 200)  # zero the compressed pixel data
        bg.write_bytes(bytes(raw))
    out = tmp_path / "out" / "ds"
    code = main(["generate", str(path), "--out", str(out), "--workers", "2", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1
    assert err.count("\n") == 1
    assert "bg_noise/bg_" in err
    assert err.startswith("error: ")
    assert not out.exists()
    assert list((tmp_path / "out").iterdir()) == []


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


@pytest.mark.skipif(not (REALDATA / "coco2017-ccby").is_dir(), reason="no ../shared/realdata")
def test_real_photo_backgrounds(tmp_path: Path) -> None:
    """Real COCO photos (JPEG, EXIF, varied sizes, DCT-reduced decode at 320x240) and a real
    overhead arena photo (PNG file as a source) as backgrounds."""
    data = base_recipe(
        tmp_path,
        count=8,
        image_size=[320, 240],
        image_format="jpg",
        backgrounds=[
            {"name": "coco_train", "path": str(REALDATA / "coco2017-ccby" / "train2017")},
            {"name": "coco_val", "path": str(REALDATA / "coco2017-ccby" / "val2017")},
            {
                "name": "arena",
                "path": str(REALDATA / "overhead-kilobots" / "utils_images_test.png"),
            },
        ],
    )
    recipe = recipe_from(tmp_path, data)
    result = generate(recipe, tmp_path / "ds", workers=2, progress=False)
    assert result.counts.images == 8
    assert set(result.counts.backgrounds) == {"coco_train", "coco_val", "arena"}
    frame, sample = render_image(recipe, 3)
    _, splits = read_dataset(tmp_path / "ds")
    assert next(s for s in splits[sample.split] if s.index == 3) == sample
    on_disk = cv2.imread(str(image_path(tmp_path / "ds", sample.split, sample.file_name)))
    assert on_disk.shape == (240, 320, 3)
    assert np.abs(on_disk.astype(int) - frame.astype(int)).mean() < 4  # JPEG only
