"""Inference crops equal the export's crops: the stage-2 export settings that define a crop
(size, pad colour, centred window) travel from the dataset's manifest into the checkpoint and
from there into the localizer, through the same commands a user runs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import robcompose.train  # noqa: F401  (sets NO_ALBUMENTATIONS_UPDATE before albumentations)
from robcompose.cli import main

torch = pytest.importorskip("torch")
pytest.importorskip("torchvision")
pytest.importorskip("albumentations")

from _train_fixtures import make_stage2  # noqa: E402

from robcompose.errors import InputError  # noqa: E402
from robcompose.train.datasets import Stage2Crops, read_rgb  # noqa: E402
from robcompose.train.engine import TrainOptions, train_stage2  # noqa: E402
from robcompose.train.localize import Localizer, stage2_input  # noqa: E402
from robcompose.train.models import (  # noqa: E402
    Stage1Config,
    Stage2Config,
    build_stage1,
    build_stage2,
    load_checkpoint,
    save_checkpoint,
)

torch.set_num_threads(1)

MAGENTA = (255, 0, 255)  # RGB


def _run(capsys: pytest.CaptureFixture[str], *args: Any) -> None:
    code = main([str(a) for a in args])
    err = capsys.readouterr().err
    assert code == 0, err


def _generate(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    """A dataset from the real pipeline whose stage-2 crops are padded magenta, 40 px, and
    cut without randomness (jitter [0.05, 0.05]: every side 5 % out), so the export's crop
    of a box is the one inference must reproduce."""
    from composekit import base_recipe, write_recipe

    stage2 = {"size": 40, "pad_color": list(MAGENTA), "jitter_range": [0.05, 0.05]}
    recipe = write_recipe(
        tmp_path,
        base_recipe(
            tmp_path, count=8, exports=["coco", "stage2"], export_options={"stage2": stage2}
        ),
    )
    ds = tmp_path / "ds"
    _run(capsys, "generate", recipe, "--out", ds, "--no-progress")
    return ds


class _GroundTruthDetector(torch.nn.Module):
    """Stands in for stage 1: returns the given boxes (XYXY, detector input pixels)."""

    def __init__(self, boxes: list[list[float]], label: int) -> None:
        super().__init__()
        self.boxes, self.label = boxes, label

    def forward(self, images: list[torch.Tensor]) -> list[dict[str, torch.Tensor]]:
        n = len(self.boxes)
        return [
            {
                "boxes": torch.tensor(self.boxes, dtype=torch.float32).reshape(n, 4),
                "labels": torch.full((n,), self.label, dtype=torch.int64),
                "scores": torch.ones(n),
            }
        ]


class _Recording(torch.nn.Module):
    """Wraps a stage-2 network and keeps every batch it is given."""

    def __init__(self, net: torch.nn.Module) -> None:
        super().__init__()
        self.net, self.inputs = net, []  # type: ignore[var-annotated]

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        self.inputs.append(x)
        return self.net(x)  # type: ignore[no-any-return]


def test_localizer_cuts_the_crops_of_the_export_its_network_was_trained_on(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ds = _generate(tmp_path, capsys)
    common = ["--epochs", "1", "--max-steps", "1", "--no-progress", "--device", "cpu"]
    _run(
        capsys,
        "train",
        "stage2",
        ds,
        "--type",
        "arrow",
        "--alpha",
        "0.25",
        "--batch",
        "2",
        *common,
        "--out",
        tmp_path / "s2",
    )
    _run(
        capsys,
        "train",
        "stage1",
        ds,
        "--alpha",
        "0.25",
        "--batch",
        "2",
        "--input-size",
        "160x120",
        *common,
        "--out",
        tmp_path / "s1",
    )
    _, cfg = load_checkpoint(tmp_path / "s2")
    assert isinstance(cfg, Stage2Config)
    assert (cfg.pad_rgb, cfg.input_size, cfg.crop_margin) == (MAGENTA, 40, 0.05)
    saved = json.loads((tmp_path / "s2" / "config.json").read_text())["model"]
    assert (saved["pad_rgb"], saved["jitter_range"]) == (list(MAGENTA), [0.05, 0.05])

    # What both `robcompose localize` and `evaluate --two-stage` build.
    localizer = Localizer.from_runs(tmp_path / "s1", {"arrow": tmp_path / "s2"})
    net, cfg = localizer.stage2["arrow"]
    compared = padded = 0
    for split in ("train", "val"):
        coco = json.loads((ds / "annotations" / f"instances_{split}.json").read_text())
        anns = {a["id"]: a for a in coco["annotations"]}
        files = {im["id"]: im["file_name"] for im in coco["images"]}
        folder = ds / "stage2" / "arrow" / split
        for row in map(json.loads, (folder / "index.jsonl").read_text().splitlines()):
            frame = read_rgb(ds / "images" / split / files[row["image_id"]])
            exported = read_rgb(folder / row["file"])
            crop = stage2_input(frame, tuple(anns[row["annotation_id"]]["bbox"]), cfg)
            np.testing.assert_array_equal(crop, exported)
            compared += 1
            padded += bool(np.all(exported == MAGENTA, axis=-1).any())
    assert compared >= 4
    assert padded >= compared // 2  # the arrows are long: most squares have magenta bands

    # The whole call: stage-1 boxes (here the ground truth of one frame) to network input.
    coco = json.loads((ds / "annotations" / "instances_val.json").read_text())
    image = coco["images"][0]
    arrows = [
        a for a in coco["annotations"] if a["image_id"] == image["id"] and a["category_id"] == 1
    ]
    assert arrows, "the first val frame has an arrow"
    frame_bgr = read_rgb(ds / "images" / "val" / image["file_name"])[..., ::-1]
    boxes = [[x, y, x + w, y + h] for x, y, w, h in (a["bbox"] for a in arrows)]
    localizer.stage1 = _GroundTruthDetector(boxes, label=1)  # 160x120 frame = input: scale 1
    recording = _Recording(net)
    localizer.stage2["arrow"] = (recording, cfg)
    records, _ = localizer(np.ascontiguousarray(frame_bgr))
    assert [list(r.bbox) for r in records] == [a["bbox"] for a in arrows]
    seen = (recording.inputs[0].numpy().transpose(0, 2, 3, 1) * 255).round().astype(np.uint8)
    stage2_rows = [
        json.loads(line)
        for line in (ds / "stage2" / "arrow" / "val" / "index.jsonl").read_text().splitlines()
    ]
    by_ann = {r["annotation_id"]: r for r in stage2_rows}
    for crop, a in zip(seen, arrows, strict=True):
        exported = read_rgb(ds / "stage2" / "arrow" / "val" / by_ann[a["id"]]["file"])
        np.testing.assert_array_equal(crop, exported)


def test_checkpoints_without_export_settings_load_with_black_padding(tmp_path: Path) -> None:
    config = Stage2Config("t", ("a", "b"), alpha=0.25, input_size=32)
    save_checkpoint(tmp_path / "old.pt", build_stage2(config), config)
    data = torch.load(tmp_path / "old.pt", weights_only=True)
    for key in ("pad_rgb", "jitter_range"):  # as written before these fields existed
        del data["config"][key]
    torch.save(data, tmp_path / "old.pt")
    _, loaded = load_checkpoint(tmp_path / "old.pt")
    assert isinstance(loaded, Stage2Config)
    assert loaded.pad_rgb == (0, 0, 0)
    assert loaded.crop_margin == pytest.approx(0.025)


def test_training_reads_the_export_settings_and_checks_the_crops(tmp_path: Path) -> None:
    root = make_stage2(tmp_path / "ds", counts={"train": 4}, size=32)
    opts = TrainOptions(epochs=1, batch_size=2, max_steps=1, progress=False, val_split=None)
    manifest_path = root / "manifest.json"
    manifest = json.loads(manifest_path.read_text())

    # Crops of another size than the manifest's export_options.stage2.size.
    manifest["recipe"]["export_options"]["stage2"] = {"size": 48}
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(InputError, match=r"_0000.png: crop is 32x32, expected 48x48"):
        train_stage2(root, "sphero", tmp_path / "r1", alpha=0.25, options=opts)
    assert not (tmp_path / "r1").exists()

    # Stored options the export itself would reject.
    manifest["recipe"]["export_options"]["stage2"] = {"size": 32, "pad_color": [0, 0]}
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(InputError, match=r"manifest.json: export_options.stage2.pad_color"):
        train_stage2(root, "sphero", tmp_path / "r2", alpha=0.25, options=opts)

    # Not a robcompose dataset: no manifest to say how the crops were cut.
    manifest_path.unlink()
    with pytest.raises(InputError, match="not a robcompose dataset"):
        train_stage2(root, "sphero", tmp_path / "r3", alpha=0.25, options=opts)


def test_an_index_whose_identity_disagrees_with_classes_json_is_an_error(tmp_path: Path) -> None:
    root = make_stage2(tmp_path, counts={"train": 2}, size=32)
    index = root / "stage2" / "sphero" / "train" / "index.jsonl"
    rows = [json.loads(line) for line in index.read_text().splitlines()]
    rows[1]["identity"] = "red"  # identity_index 1 is "blue" in classes.json
    index.write_text("".join(json.dumps(r) + "\n" for r in rows))
    with pytest.raises(InputError, match=r"line 2: identity 'red' but identity_index 1 is 'blue'"):
        Stage2Crops(root, "sphero", "train")


def test_evaluating_a_network_on_crops_of_another_size_is_an_error(tmp_path: Path) -> None:
    from robcompose.train.evaluate import evaluate_model

    root = make_stage2(tmp_path / "ds", counts={"train": 2, "val": 2}, size=32)
    config = Stage2Config("sphero", ("red", "blue"), alpha=0.25, input_size=48)
    save_checkpoint(tmp_path / "m.pt", build_stage2(config), config)
    with pytest.raises(InputError, match="crop is 32x32, expected 48x48"):
        evaluate_model(tmp_path / "m.pt", root, "val", tmp_path / "e")


def test_a_stage2_network_of_another_type_is_refused(tmp_path: Path) -> None:
    s1 = Stage1Config(categories=("sphero", "copter"), alpha=0.25, input_size=(160, 120))
    save_checkpoint(tmp_path / "s1.pt", build_stage1(s1), s1)
    s2 = Stage2Config("copter", ("a", "b"), alpha=0.25, input_size=32)
    save_checkpoint(tmp_path / "s2.pt", build_stage2(s2), s2)
    with pytest.raises(InputError, match=r"stage2_runs: .*s2.pt is the stage-2 network of type "):
        Localizer.from_runs(tmp_path / "s1.pt", {"sphero": tmp_path / "s2.pt"})
    localizer = Localizer.from_runs(tmp_path / "s1.pt", {"copter": tmp_path / "s2.pt"})
    assert list(localizer.stage2) == ["copter"]
