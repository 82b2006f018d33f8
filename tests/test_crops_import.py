"""``crop import``: RGBA cut-outs (soft alpha kept exactly), image + mask pairs, COCO files
with masks and attributes; bad rows are one-line errors and nothing is written."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils

from robcompose.cli import main
from robcompose.crops import load_library

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def snapshot(folder: Path) -> dict[str, bytes]:
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def cutout(seed: int) -> np.ndarray:
    """An RGBA cut-out with a feathered (soft, 4 px wide) edge and a transparent margin."""
    rng = np.random.default_rng(seed)
    bgra = np.zeros((50, 70, 4), np.uint8)
    bgra[..., :3] = rng.integers(0, 255, (50, 70, 3))
    yy, xx = np.mgrid[0:50, 0:70]
    r = np.hypot((xx - 35) / 28.0, (yy - 25) / 18.0)
    bgra[..., 3] = np.clip((1.1 - r) * 255 / 0.25, 0, 255).astype(np.uint8)
    return bgra


def test_rgba_cutouts_keep_their_alpha_exactly(tmp_path: Path) -> None:
    src = tmp_path / "cutouts"
    src.mkdir()
    originals = {}
    for i in range(3):
        originals[f"r{i}.png"] = cutout(i)
        cv2.imwrite(str(src / f"r{i}.png"), originals[f"r{i}.png"])
    csv = tmp_path / "labels.csv"
    csv.write_text(
        "file,type,identity,heading_deg\nr0.png,sphero,red,0\nr1,sphero,blue,90\nr2.png,youbot,A,180\n"
    )
    lib = tmp_path / "lib"
    assert main(["crop", "import", str(src), "--csv", str(csv), "--out", str(lib)]) == 0
    library = load_library(lib)
    records = {Path(r.source_frame).name: r for r in library.records}
    assert {r.method for r in records.values()} == {"imported"}
    assert (records["r1.png"].robot_type, records["r1.png"].identity) == ("sphero", "blue")
    for name, original in originals.items():
        rec = records[name]
        stored = library.load_rgba(rec)
        # Aligned by a lossless quarter turn: the alpha is the source's, rotated back.
        back = np.rot90(stored, k=round(rec.source_heading_deg / 90.0))
        ys, xs = np.nonzero(original[..., 3])
        tight = original[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
        assert np.array_equal(back[..., 3], tight[..., 3])
        opaque = tight[..., 3] > 0
        assert np.array_equal(back[..., :3][opaque], tight[..., :3][opaque])
        assert rec.provenance["format"] == "rgba"
        assert rec.provenance["file"] == str(src / name)
        assert rec.source_box == (
            float(xs.min()),
            float(ys.min()),
            float(tight.shape[1]),
            float(tight.shape[0]),
        )


def test_image_and_mask_pairs(tmp_path: Path) -> None:
    src = tmp_path / "pairs"
    src.mkdir()
    image = np.full((60, 80, 3), 120, np.uint8)
    cv2.rectangle(image, (20, 15), (59, 34), (30, 200, 220), -1)
    mask = np.zeros((60, 80), np.uint8)
    mask[15:35, 20:60] = 1  # a 0/1 mask counts as 0/255
    cv2.imwrite(str(src / "a.jpg"), image)
    cv2.imwrite(str(src / "a_mask.png"), mask)
    lib = tmp_path / "lib"
    argv = ["crop", "import", str(src), "--type", "box", "--identity", "x", "--heading", "0"]
    assert main([*argv, "--out", str(lib)]) == 0
    (rec,) = load_library(lib).records
    rgba = load_library(lib).load_rgba(rec)
    assert rgba.shape == (20, 40, 4)
    assert (rgba[..., 3] == 255).all()
    assert rec.provenance == {
        "file": str(src / "a.jpg"),
        "format": "pair",
        "mask": str(src / "a_mask.png"),
    }


def _coco(tmp_path: Path) -> Path:
    """A COCO file as CVAT exports it: two robots in one image, one as a polygon, one as RLE,
    with identity and heading attributes, and a crowd region that is not imported."""
    image = np.full((120, 160, 3), 90, np.uint8)
    cv2.rectangle(image, (10, 20), (49, 39), (0, 0, 255), -1)  # robot 1
    cv2.circle(image, (110, 70), 15, (255, 0, 0), -1)  # robot 2
    cv2.imwrite(str(tmp_path / "frame.png"), image)
    disc = np.zeros((120, 160), np.uint8)
    cv2.circle(disc, (110, 70), 15, 1, -1)
    rle = mask_utils.encode(np.asfortranarray(disc))
    rle["counts"] = rle["counts"].decode("ascii")
    data = {
        "images": [{"id": 1, "file_name": "frame.png", "width": 160, "height": 120}],
        "categories": [{"id": 1, "name": "youbot"}, {"id": 2, "name": "sphero"}],
        "annotations": [
            {"id": 7, "image_id": 1, "category_id": 1, "iscrowd": 0,
             "segmentation": [[10, 20, 50, 20, 50, 40, 10, 40]],
             "attributes": {"identity": "A", "heading_deg": 90}},
            {"id": 8, "image_id": 1, "category_id": 2, "iscrowd": 0, "segmentation": rle,
             "attributes": {"identity": "blue", "heading": "180"}},
            {"id": 9, "image_id": 1, "category_id": 2, "iscrowd": 1, "segmentation": rle},
        ],
    }  # fmt: skip
    path = tmp_path / "instances.json"
    path.write_text(json.dumps(data))
    return path


def test_coco_import_reads_masks_identity_and_heading(tmp_path: Path) -> None:
    coco = _coco(tmp_path)
    lib = tmp_path / "lib"
    assert main(["crop", "import", str(coco), "--out", str(lib)]) == 0
    library = load_library(lib)
    by_id = {r.provenance["annotation_id"]: r for r in library.records}
    assert sorted(by_id) == ["7", "8"]
    box, disc = by_id["7"], by_id["8"]
    assert (box.robot_type, box.identity, box.source_heading_deg) == ("youbot", "A", 90.0)
    assert (disc.robot_type, disc.identity, disc.source_heading_deg) == ("sphero", "blue", 180.0)
    # The polygon's corners are pixel corners: 40 x 20 px, stored turned by 90: 20 x 40.
    assert box.source_box == (10.0, 20.0, 40.0, 20.0)
    rgba = library.load_rgba(box)
    assert rgba.shape[:2] == (40, 20)
    assert (rgba[..., 2][rgba[..., 3] > 0] > 200).mean() > 0.9
    # The RLE disc keeps its pixel count exactly (a 180-degree turn is lossless).
    disc_mask = cv2.circle(np.zeros((120, 160), np.uint8), (110, 70), 15, 1, -1)
    stored = library.load_rgba(disc)[..., 3] > 0
    assert int(stored.sum()) == int(disc_mask.sum())
    assert box.provenance["format"] == "coco"


@pytest.mark.parametrize(
    ("rows", "where", "message"),
    [
        ("7,youbot,A,north\n", ":2", "heading 'north'"),
        ("99,youbot,A,0\n", ":2", "no annotation with id '99'"),
        ("7,youbot,A\n", ":2", "expected 4 columns"),
    ],
)
def test_bad_csv_rows_name_file_and_row_and_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], rows: str, where: str, message: str
) -> None:
    coco = _coco(tmp_path)
    csv = tmp_path / "bad.csv"
    csv.write_text("file,type,identity,heading_deg\n" + rows)
    lib = tmp_path / "lib"
    assert main(["crop", "import", str(coco), "--out", str(lib)]) == 0
    before = snapshot(lib)
    capsys.readouterr()
    assert main(["crop", "import", str(coco), "--csv", str(csv), "--out", str(lib)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith(f"error: {csv}{where}")
    assert message in err[0]
    assert snapshot(lib) == before


@pytest.mark.skipif(
    not (REALDATA / "coco2017-ccby" / "instances_subset.json").is_file(),
    reason="no ../shared/realdata",
)
def test_real_coco_file_imports_every_mask(tmp_path: Path) -> None:
    """The real COCO 2017 subset (polygons and RLE of 66 categories): every non-crowd
    instance whose image is there becomes one crop whose opaque pixels are its mask's."""
    root = REALDATA / "coco2017-ccby"
    from robcompose.crops import ImportLabel, import_coco

    crops = import_coco(root / "instances_subset.json", defaults=ImportLabel(None, "coco", 0.0))
    data = json.loads((root / "instances_subset.json").read_text())
    wanted = [a for a in data["annotations"] if not a.get("iscrowd")]
    assert len(crops) == len(wanted)
    for crop, ann in list(zip(crops, wanted, strict=True))[:40]:
        assert int((crop.rgba[..., 3] > 0).sum()) == pytest.approx(ann["area"], rel=0.1, abs=30)
