"""``robcompose export``: every registered writer read back (the round-trip table), equal
bytes to the in-pipeline writers, and the bad inputs (unknown format, not a dataset,
existing folder, bad options)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest
from export_helpers import STANDARD_FRAMES, Built, build_dataset, run_exporters
from pycocotools.coco import COCO
from test_export_stage2 import check_stage2_export
from test_export_tfrecord import check_example, examples_by_id
from test_export_yolo import check_yolo_export, check_yolo_obb_export

from robcompose.cli import main
from robcompose.dataset import annotation_file
from robcompose.errors import RecipeError
from robcompose.export import EXPORTERS
from robcompose.export.existing import export_dataset
from robcompose.records import Sample


def check_coco_export(built: Built, folder: Path) -> None:
    """pycocotools loads every split; boxes, areas, identities and headings are the samples'."""
    for split in built.info.splits:
        coco = COCO(str(folder / f"instances_{split}.json"))
        samples = [s for s in built.samples if s.split == split]
        assert sorted(coco.getImgIds()) == [s.index + 1 for s in samples]
        for sample in samples:
            anns = sorted(coco.imgToAnns[sample.index + 1], key=lambda a: a["id"])
            assert [a["bbox"] for a in anns] == [list(i.bbox) for i in sample.instances]
            assert [a["area"] for a in anns] == [i.area for i in sample.instances]
            for ann, inst in zip(anns, sample.instances, strict=True):
                assert ann["attributes"]["identity"] == inst.identity
                assert ann["attributes"]["heading_deg"] == inst.heading_deg


def check_tfrecord_export(built: Built, folder: Path) -> None:
    assert (folder / "label_map.pbtxt").is_file()
    assert (folder / "pipeline.config").is_file()
    for split in built.info.splits:
        coco = COCO(str(annotation_file(built.root, split)))
        examples = examples_by_id(folder, split)
        assert sorted(examples) == sorted(coco.getImgIds())
        for image_id, ex in examples.items():
            check_example(built, coco, split, image_id, ex)


def check_stage2(built: Built, folder: Path) -> None:
    assert check_stage2_export(built, folder) > 0


ROUND_TRIPS: dict[str, Callable[[Built, Path], None]] = {
    "coco": check_coco_export,
    "tfrecord": check_tfrecord_export,
    "stage2": check_stage2,
    "yolo": check_yolo_export,
    "yolo_obb": check_yolo_obb_export,
}
"""Registered format -> the reader that checks its export against the dataset."""


def test_every_registered_writer_has_a_round_trip() -> None:
    assert set(ROUND_TRIPS) == set(EXPORTERS)


@pytest.fixture
def built(tmp_path: Path) -> Built:
    return build_dataset(tmp_path / "ds", STANDARD_FRAMES)


def run(*args: str | Path) -> int:
    return main([str(a) for a in args])


@pytest.mark.parametrize("name", sorted(EXPORTERS))
def test_cli_export_round_trip(built: Built, name: str) -> None:
    folder = built.root / EXPORTERS[name].folder
    args = ["export", built.root, "--format", name]
    assert run(*args, *(["--overwrite"] if folder.exists() else [])) == 0
    ROUND_TRIPS[name](built, folder)
    assert not list(built.root.glob(".export-*"))  # the temporary folder is gone


def all_bytes(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def test_cli_equals_the_writers_fed_by_the_pipeline(built: Built, tmp_path: Path) -> None:
    names = ["tfrecord", "stage2", "yolo", "yolo_obb"]
    assert run("export", built.root, *[a for n in names for a in ("--format", n)]) == 0
    direct = build_dataset(tmp_path / "direct", STANDARD_FRAMES)
    run_exporters(
        direct.root,
        direct.info,
        direct.samples,
        [EXPORTERS[n](direct.root, direct.info) for n in names],
    )
    for name in names:
        assert all_bytes(built.root / name) == all_bytes(direct.root / name), name
    # COCO re-exported from its own files gives the same bytes: the reader is lossless.
    before = all_bytes(built.root / "annotations")
    assert run("export", built.root, "--format", "coco", "--overwrite") == 0
    assert all_bytes(built.root / "annotations") == before


def test_options_come_from_the_manifest_recipe(tmp_path: Path) -> None:
    built = build_dataset(tmp_path / "o", STANDARD_FRAMES, export_options={"stage2": {"size": 32}})
    assert run("export", built.root, "--format", "stage2") == 0
    check_stage2_export(built, built.root / "stage2", size=32)


def test_unknown_format_lists_the_valid_ones(
    built: Built, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run("export", built.root, "--format", "voc") == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "--format: unknown export format 'voc'" in err
    for name in EXPORTERS:
        assert name in err
    assert not (built.root / "voc").exists()
    # The library names its parameter; only the CLI knows the flag.
    with pytest.raises(RecipeError) as info:
        export_dataset(built.root, ["voc"])
    assert info.value.where == "formats"


def test_not_a_dataset_says_so(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "plain").mkdir()
    assert run("export", tmp_path / "plain", "--format", "yolo") == 1
    err = capsys.readouterr().err
    assert "not a robcompose dataset" in err
    assert str(tmp_path / "plain") in err
    assert err.count("\n") == 1
    assert run("export", tmp_path / "missing", "--format", "yolo") == 1
    assert "dataset folder not found" in capsys.readouterr().err


def test_existing_export_needs_overwrite(built: Built, capsys: pytest.CaptureFixture[str]) -> None:
    assert run("export", built.root, "--format", "yolo") == 0
    marker = built.root / "yolo" / "marker.txt"
    marker.write_text("keep")
    assert run("export", built.root, "--format", "yolo") == 1
    assert "pass --overwrite" in capsys.readouterr().err
    assert marker.read_text() == "keep"
    assert run("export", built.root, "--format", "yolo", "--overwrite") == 0
    assert not marker.exists()


def test_bad_manifest_options_name_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    built = build_dataset(tmp_path / "b", STANDARD_FRAMES, export_options={"stage2": {"size": -3}})
    assert run("export", built.root, "--format", "stage2") == 1
    err = capsys.readouterr().err
    assert "export_options.stage2.size" in err
    assert "manifest.json" in err
    assert not (built.root / "stage2").exists()


def test_failure_leaves_the_dataset_untouched(
    built: Built, capsys: pytest.CaptureFixture[str]
) -> None:
    sample: Sample = built.samples[1]
    (built.root / "images" / sample.split / sample.file_name).unlink()  # a frame went missing
    assert run("export", built.root, "--format", "yolo", "--format", "tfrecord") == 1
    assert sample.file_name in capsys.readouterr().err
    assert not (built.root / "yolo").exists()
    assert not (built.root / "tfrecord").exists()
    assert not list(built.root.glob(".export-*"))


def test_missing_format_option_is_one_line(
    built: Built, capsys: pytest.CaptureFixture[str]
) -> None:
    assert run("export", built.root) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ")
    assert "--format" in err
    assert json.loads((built.root / "manifest.json").read_text())["format"]


@pytest.mark.slow
def test_generate_with_every_export_then_export_again(tmp_path: Path) -> None:
    """The demo recipe through the real pipeline with every format: each reads back against
    the COCO files, and ``robcompose export`` on the dataset later gives the same bytes."""
    from robcompose.export.coco import iter_samples, read_dataset
    from robcompose.pipeline import generate
    from robcompose.recipe import load_recipe

    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    names = ["tfrecord", "stage2", "yolo", "yolo_obb"]
    recipe = recipe.model_copy(
        update={
            "count": 8,
            "exports": ["coco", *names],
            "export_options": {"stage2": {"crops_per_instance": 2}, "tfrecord": {"num_shards": 2}},
        }
    )
    out = tmp_path / "gen"
    generate(recipe, out, workers=1, progress=False)
    info, _ = read_dataset(out)
    built = Built(out, info, list(iter_samples(out)), [], [])
    assert sum(len(s.instances) for s in built.samples) > 0
    for name in names:
        ROUND_TRIPS[name](built, out / name)
    again = tmp_path / "again"
    again.mkdir()
    for item in ("manifest.json", "images", "annotations"):
        (again / item).symlink_to(out / item)
    assert run("export", again, *[a for n in names for a in ("--format", n)]) == 0
    for name in names:
        assert all_bytes(again / name) == all_bytes(out / name), name


def test_unwritable_dataset_is_one_line(
    built: Built, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # Tests run as root (CI too), where chmod cannot make a folder unwritable: fail the OS call.
    def refuse(*args: object, **kwargs: object) -> str:
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr("robcompose.export.existing.tempfile.mkdtemp", refuse)
    assert run("export", built.root, "--format", "yolo") == 1
    err = capsys.readouterr().err
    assert f"error: {built.root}: cannot write into the dataset: Permission denied" in err
    assert err.count("\n") == 1
