"""The crop library's edit log: tombstones hide crops from every reader (``crop list``, the
compositor) and are undoable; retags and re-alignments are one undo step each, restored to
the exact bytes; reviewed marks; the same robot of the same frame is recognised."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from composekit import base_recipe, make_library, recipe_from

from robcompose.cli import main
from robcompose.crops import realign_crop
from robcompose.crops.library import load_library
from robcompose.errors import LibraryError
from robcompose.pipeline import generate


def test_delete_is_a_tombstone_that_undo_lifts(tmp_path: Path) -> None:
    root = make_library(tmp_path / "lib")
    index_before = (root / "index.jsonl").read_bytes()
    lib = load_library(root)
    ids = [r.id for r in lib.select("arrow", "b")]
    assert len(ids) == 2
    assert lib.delete(ids) == 2
    assert (root / "index.jsonl").read_bytes() == index_before  # the records stay
    assert all((root / "crops" / f"{i}.png").is_file() for i in ids)  # and the PNGs

    again = load_library(root)  # a fresh reader sees the tombstones
    assert len(again) == 5
    assert again.select("arrow", "b") == ()
    assert [r.id for r in again.deleted_records()] == ids
    with pytest.raises(LibraryError, match="is deleted"):
        again.get(ids[0])
    assert again.summary()["identities"] == {"arrow/a": 2, "disc/x": 1, "disc/y": 1, "disc/z": 1}

    assert again.undo() == "delete of 2 crops"
    assert [r.id for r in load_library(root).select("arrow", "b")] == ids
    lines = [json.loads(t) for t in (root / "edits.jsonl").read_text().splitlines()]
    assert [line["op"] for line in lines] == ["delete", "undo"]


def test_crop_list_skips_tombstoned_crops(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    root = make_library(tmp_path / "lib")
    lib = load_library(root)
    lib.delete([r.id for r in lib.select("disc")])
    assert main(["crop", "list", str(root)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0].startswith("4 crops in")
    assert "disc" not in out


def test_compositor_skips_tombstoned_crops(tmp_path: Path) -> None:
    data = base_recipe(tmp_path, count=8, robot_types={"arrow": {"size_px": [40, 60]}})
    lib = load_library(tmp_path / "lib")
    deleted = {r.id for r in lib.select("arrow", "b")}
    lib.delete(deleted)
    lib.delete([r.id for r in lib.select("disc")])
    generate(recipe_from(tmp_path, data), tmp_path / "out", progress=False)
    used = set()
    for split in ("train", "val"):
        coco = json.loads(
            (tmp_path / "out" / "annotations" / f"instances_{split}.json").read_text()
        )
        used |= {a["crop_id"] for a in coco["annotations"]}
    assert used  # robots were pasted ...
    assert used <= {r.id for r in load_library(tmp_path / "lib").select("arrow", "a")}
    assert not used & deleted  # ... none of them a deleted crop


def test_retag_and_realign_undo_restore_the_exact_bytes(tmp_path: Path) -> None:
    root = make_library(tmp_path / "lib")
    lib = load_library(root)
    a0, a1 = (r.id for r in lib.select("arrow", "a"))
    png_before = (root / "crops" / f"{a0}.png").read_bytes()
    index_before = (root / "index.jsonl").read_bytes()

    lib.retag([a0, a1], add={"floor": "grey"}, remove=["light"])
    assert all(dict(r.tags) == {"floor": "grey"} for r in load_library(root).select("arrow", "a"))
    with lib.change_group("align"):  # two re-alignments, one undo step
        realign_crop(lib, a0, 30.0)
        realign_crop(lib, a1, 30.0)
    changed = load_library(root)
    assert changed.get(a0).source_heading_deg == pytest.approx(30.0)
    assert (root / "crops" / f"{a0}.png").read_bytes() != png_before
    # The re-aligned crop is really turned: blue tail -> red head now points at -30 deg.
    rgba = changed.load_rgba(a0).astype(int)
    solid = rgba[..., 3] > 128
    red = solid & (rgba[..., 2] > 200) & (rgba[..., 0] < 80)
    blue = solid & (rgba[..., 0] > 200) & (rgba[..., 2] < 80)
    (ry, rx), (by, bx) = (np.argwhere(m).mean(axis=0) for m in (red, blue))
    assert abs(np.degrees(np.arctan2(-(ry - by), rx - bx)) - -30.0) < 3.0

    reopened = load_library(root)
    assert reopened.undo_description() == "align of 2 crops"
    assert reopened.undo() == "align of 2 crops"
    assert (root / "crops" / f"{a0}.png").read_bytes() == png_before
    assert load_library(root).get(a0).source_heading_deg == 0.0
    assert load_library(root).undo() == "retag of 2 crops"
    assert (root / "index.jsonl").read_bytes() == index_before
    assert load_library(root).undo() is None


def test_reviewed_marks_and_their_undo(tmp_path: Path) -> None:
    root = make_library(tmp_path / "lib")
    lib = load_library(root)
    ids = [r.id for r in lib.select("disc")]
    lib.mark_reviewed(ids)
    lib.mark_reviewed(ids[:1], reviewed=False)
    assert load_library(root).reviewed_ids() == set(ids[1:])
    load_library(root).undo()
    assert load_library(root).reviewed_ids() == set(ids)


def test_same_robot_of_the_same_frame(tmp_path: Path) -> None:
    make_library(tmp_path / "lib", {"arrow": {"a": 1}})
    lib = load_library(tmp_path / "lib")
    (record,) = lib.records
    frame, box = record.source_frame, record.source_box
    assert lib.same_robot(frame, box) == record
    assert lib.same_robot(frame, (box[0] + 2, box[1] + 1, box[2], box[3])) == record
    assert lib.same_robot(frame, (box[0] + box[2], box[1], box[2], box[3])) is None  # beside
    assert lib.same_robot("other.png", box) is None
    lib.delete([record.id])
    assert load_library(tmp_path / "lib").same_robot(frame, box) is None


def test_bad_edit_log_names_the_line(tmp_path: Path) -> None:
    root = make_library(tmp_path / "lib")
    (root / "edits.jsonl").write_text('{"seq": 0, "op": "delete", "ids": []}\n{"seq": 5}\n')
    with pytest.raises(LibraryError, match=r"edits\.jsonl:2"):
        len(load_library(root))


def test_one_step_realigns_and_marks_reviewed_and_is_undone_whole(tmp_path: Path) -> None:
    root = make_library(tmp_path / "lib")
    lib = load_library(root)
    ids = [r.id for r in lib.select("arrow")]
    with lib.change_group("align"):
        for i in ids:
            realign_crop(lib, i, 90.0)
        lib.mark_reviewed(ids)
    assert load_library(root).reviewed_ids() == set(ids)
    assert load_library(root).undo() == "reviewed mark on 4 crops and align of 4 crops"
    after = load_library(root)
    assert after.reviewed_ids() == set()
    assert all(after.get(i).source_heading_deg == 0.0 for i in ids)
