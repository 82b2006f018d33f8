"""The bad-input corpus (tests/badinputs/): every case exits 1 with one line naming the file
or recipe field, no traceback, and leaves every file as it was. 16-bit, grey and EXIF-rotated
images are refused as setup recordings (crop frames, their empty background, workbench
uploads), where labels are read from their stored pixels; as backgrounds of generated frames
they are accepted and decoded as a viewer shows them (tested below)."""

from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from badinputs.corpus import CASES, exif_rotated_jpeg, exif_rotated_png, noise, png_bytes
from composekit import base_recipe, recipe_from

from robcompose.cli import main
from robcompose.compose.assets import decode_for_size, probe_image_size
from robcompose.images import exif_orientation, read_image
from robcompose.pipeline import generate


def snapshot(root: Path) -> dict[str, str]:
    """Every file and folder under ``root``: path -> content hash (folders: ``dir``)."""
    out = {}
    for p in sorted(root.rglob("*")):
        key = str(p.relative_to(root))
        out[key] = "dir" if p.is_dir() else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_bad_input_is_refused_cleanly(
    name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    case = CASES[name](tmp_path)
    before = snapshot(tmp_path)
    capsys.readouterr()
    code = main(case.argv)
    captured = capsys.readouterr()
    err = captured.err
    assert code == 1, (name, captured.out, err)
    assert err.startswith("error: "), err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err + captured.out
    assert case.where in err, (case.where, err)
    assert snapshot(tmp_path) == before, "files were written or changed"


def test_corpus_covers_the_issue_list() -> None:
    kinds = (
        "truncated", "zero_bytes", "with_alpha", "without_alpha", "huge", "mask_wrong_size",
        "mask_empty", "mask_all_white", "unknown_key", "wrong_type", "nan", "negative",
        "inverted", "larger_than_frame", "more_robots_than_fit", "library_empty",
        "missing_file", "duplicate_crop_ids", "folder_exists", "16bit", "grey", "exif_rotated",
    )  # fmt: skip
    for kind in kinds:
        assert any(kind in name for name in CASES), kind


# ---- accepted: awkward but valid images -------------------------------------------------------


def _gradient(w: int, h: int) -> np.ndarray:
    """BGR ``(h, w, 3)`` whose colour tells every corner apart (orientation is visible)."""
    x = np.linspace(0, 255, w)[None, :].repeat(h, 0)
    y = np.linspace(0, 255, h)[:, None].repeat(w, 1)
    return np.stack([x, y, 255 - x], axis=2).astype(np.uint8)


def test_sixteen_bit_and_grey_backgrounds_equal_their_eight_bit_colour_twins(
    tmp_path: Path,
) -> None:
    eight = noise(200, 150, 7)
    grey8 = cv2.cvtColor(eight, cv2.COLOR_BGR2GRAY)
    for folder, image in (
        ("bg_ref", eight),
        ("bg_16", eight.astype(np.uint16) * 257),
        ("bg_grey_ref", cv2.cvtColor(grey8, cv2.COLOR_GRAY2BGR)),
        ("bg_grey", grey8),
    ):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "b.png").write_bytes(png_bytes(image))
    frames = {}
    for folder in ("bg_ref", "bg_16", "bg_grey_ref", "bg_grey"):
        data = base_recipe(tmp_path, count=3, backgrounds=[{"name": "b", "path": folder}])
        out = tmp_path / f"ds_{folder}"
        generate(recipe_from(tmp_path, data), out, workers=1, progress=False)
        frames[folder] = [p.read_bytes() for p in sorted(out.glob("images/*/*.png"))]
    assert frames["bg_16"] == frames["bg_ref"]
    assert frames["bg_grey"] == frames["bg_grey_ref"]
    assert frames["bg_grey"] != frames["bg_ref"]


def test_exif_rotated_png_background_is_decoded_upright(tmp_path: Path) -> None:
    """A PNG's eXIf orientation is applied like a JPEG's: decoded upright, and the header
    probe gives the displayed size (what floor masks and cameras are framed in)."""
    upright = _gradient(200, 150)
    path = tmp_path / "rotated.png"
    path.write_bytes(exif_rotated_png(cv2.rotate(upright, cv2.ROTATE_90_COUNTERCLOCKWISE), 6))
    assert exif_orientation(path.read_bytes()) == 6
    assert probe_image_size(path) == (200, 150)
    image = read_image(path)
    assert image.shape == (150, 200, 3)
    assert np.abs(image.astype(float) - upright).mean() < 2.0


@pytest.mark.parametrize("target", [(200, 150), (50, 36)])  # full and DCT-reduced decode
@pytest.mark.parametrize(
    ("orientation", "turn"),
    [(6, cv2.ROTATE_90_COUNTERCLOCKWISE), (8, cv2.ROTATE_90_CLOCKWISE), (3, cv2.ROTATE_180)],
)
def test_exif_rotated_jpeg_is_decoded_upright(
    tmp_path: Path, target: tuple[int, int], orientation: int, turn: int
) -> None:
    """Stored turned (6: portrait, to be rotated 90 degrees clockwise for display; 8: the
    other way; 3: upside down): decoded 200 x 150 with the content of the upright image, and
    the header probe gives the displayed size (what the DCT reduction and floor maps use)."""
    upright = _gradient(200, 150)
    stored = cv2.rotate(upright, turn)
    path = tmp_path / "rotated.jpg"
    path.write_bytes(exif_rotated_jpeg(stored, orientation))
    assert exif_orientation(path.read_bytes()) == orientation
    assert probe_image_size(path) == (200, 150)
    for image in (read_image(path), decode_for_size(path, *target)):
        small = cv2.resize(image, (40, 30), interpolation=cv2.INTER_AREA).astype(float)
        ref = cv2.resize(upright, (40, 30), interpolation=cv2.INTER_AREA).astype(float)
        assert image.shape[1] > image.shape[0]
        assert np.abs(small - ref).mean() < 6.0


def test_image_kind_is_told_by_content_not_name(tmp_path: Path) -> None:
    """A whole PNG saved as ``photo.jpg`` is a good background (pre-flight and generate
    agree); the same PNG cut short is refused before anything is written, whatever its name."""
    png = png_bytes(_gradient(320, 240))
    (tmp_path / "bg").mkdir()
    (tmp_path / "bg" / "photo.jpg").write_bytes(png)
    assert read_image(tmp_path / "bg" / "photo.jpg").shape == (240, 320, 3)
    data = base_recipe(tmp_path, count=2, backgrounds=[{"name": "b", "path": "bg"}])
    out = tmp_path / "ds"
    generate(recipe_from(tmp_path, data), out, workers=1, progress=False)
    assert len(list(out.glob("images/*/*"))) == 2
    (tmp_path / "cut").mkdir()
    (tmp_path / "cut" / "photo.jpg").write_bytes(png[: len(png) - 40])
    data = base_recipe(tmp_path, count=2, backgrounds=[{"name": "b", "path": "cut"}])
    with pytest.raises(Exception, match="truncated") as info:
        generate(recipe_from(tmp_path, data), tmp_path / "ds2", workers=1, progress=False)
    assert "photo.jpg" in str(info.value)
    assert not (tmp_path / "ds2").exists()
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []


def test_jpeg_fill_bytes_before_exif(tmp_path: Path) -> None:
    """JPEG markers may be preceded by 0xFF fill bytes (ITU T.81 B.1.1.2): the header probe
    still finds the EXIF orientation, so the probed size is the size decoding gives."""
    upright = _gradient(200, 150)
    data = exif_rotated_jpeg(cv2.rotate(upright, cv2.ROTATE_90_COUNTERCLOCKWISE), 6)
    path = tmp_path / "filled.jpg"
    path.write_bytes(data[:2] + b"\xff\xff\xff" + data[2:])
    assert exif_orientation(path.read_bytes()) == 6
    image = read_image(path)
    assert image.shape == (150, 200, 3)
    assert probe_image_size(path) == (200, 150)
