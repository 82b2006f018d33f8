"""Bad inputs, generated in code: each :class:`Case` builds its files under a temporary
folder and names the command line that must refuse them (or, for awkward but valid inputs,
accept them).

A refused case must exit 1 with exactly one line ``error: ...`` that contains ``where``
(the file or recipe field to fix), print no traceback, and leave every file under ``tmp``
as it was (nothing half-written, nothing existing changed).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from composekit import arrow_crop, base_recipe, make_library, write_recipe

from robcompose.images import write_image


@dataclass(frozen=True)
class Case:
    """``argv`` for ``robcompose.cli.main``; ``where`` must appear in the one-line error."""

    argv: list[str]
    where: str


Builder = Callable[[Path], Case]
CASES: dict[str, Builder] = {}


def case(name: str) -> Callable[[Builder], Builder]:
    def register(fn: Builder) -> Builder:
        CASES[name] = fn
        return fn

    return register


# ---- file makers ----------------------------------------------------------------------------


def png_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", image)
    assert ok
    return buf.tobytes()


def jpeg_bytes(image: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert ok
    return buf.tobytes()


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def huge_png_header(width: int, height: int) -> bytes:
    """A PNG that declares ``width`` x ``height`` grey pixels (header, a tiny IDAT, IEND):
    a decoder would have to allocate the full frame before finding the data short."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(b"\x00" * 64))
        + _png_chunk(b"IEND", b"")
    )


def _exif_tiff(orientation: int) -> bytes:
    """A little-endian TIFF block with one IFD entry: Orientation (0x0112) = ``orientation``."""
    tiff = b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 1)
    return tiff + struct.pack("<HHIHH", 0x0112, 3, 1, orientation, 0) + struct.pack("<I", 0)


def exif_rotated_jpeg(image: np.ndarray, orientation: int) -> bytes:
    """JPEG of ``image`` (stored pixels) with an EXIF APP1 segment whose Orientation tag
    (0x0112) is ``orientation`` (6: display rotated 90 degrees clockwise)."""
    plain = jpeg_bytes(image)
    payload = b"Exif\x00\x00" + _exif_tiff(orientation)
    app1 = b"\xff\xe1" + struct.pack(">H", len(payload) + 2) + payload
    return plain[:2] + app1 + plain[2:]


def noise(w: int, h: int, seed: int, channels: int = 3) -> np.ndarray:
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    shape = (h, w) if channels == 1 else (h, w, channels)
    return rng.integers(0, 256, shape, dtype=np.uint8)


# ---- generate: backgrounds --------------------------------------------------------------------


def _generate(tmp: Path, data: dict[str, Any], out: str = "out/ds") -> list[str]:
    path = write_recipe(tmp, data)
    (tmp / "out").mkdir(exist_ok=True)
    return ["generate", str(path), "--out", str(tmp / out), "--workers", "1", "--no-progress"]


def _one_background(tmp: Path, name: str, data: bytes, **overrides: Any) -> list[str]:
    folder = tmp / "bg_bad"
    folder.mkdir()
    (folder / name).write_bytes(data)
    recipe = base_recipe(tmp, count=4, backgrounds=[{"name": "bad", "path": "bg_bad"}])
    recipe.update(overrides)
    return _generate(tmp, recipe)


@case("background_truncated_png")
def _(tmp: Path) -> Case:
    data = png_bytes(noise(200, 150, 1))
    return Case(_one_background(tmp, "cut.png", data[: len(data) // 2]), "bg_bad/cut.png")


@case("background_truncated_jpeg")
def _(tmp: Path) -> Case:
    data = jpeg_bytes(noise(200, 150, 2))
    return Case(_one_background(tmp, "cut.jpg", data[: len(data) // 2]), "bg_bad/cut.jpg")


@case("background_zero_bytes")
def _(tmp: Path) -> Case:
    return Case(_one_background(tmp, "empty.png", b""), "bg_bad/empty.png")


@case("background_with_alpha")
def _(tmp: Path) -> Case:
    # A transparent background has no defined colour under its clear pixels.
    rgba = noise(200, 150, 3, channels=4)
    return Case(_one_background(tmp, "rgba.png", png_bytes(rgba)), "bg_bad/rgba.png")


@case("background_huge")
def _(tmp: Path) -> Case:
    return Case(_one_background(tmp, "huge.png", huge_png_header(60000, 50000)), "bg_bad/huge.png")


@case("background_not_an_image")
def _(tmp: Path) -> Case:
    return Case(_one_background(tmp, "text.jpg", b"hello, not a JPEG\n" * 10), "bg_bad/text.jpg")


# ---- generate: the crop library -------------------------------------------------------------


@case("library_empty")
def _(tmp: Path) -> Case:
    (tmp / "lib").mkdir()
    (tmp / "lib" / "index.jsonl").write_text("")
    return Case(_generate(tmp, base_recipe(tmp, count=2)), "library")


@case("library_index_references_missing_file")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    victim = sorted((tmp / "lib" / "crops").glob("disc_*.png"))[0]
    victim.unlink()
    # One image: refused before any work, whether or not that image would draw the crop.
    return Case(_generate(tmp, base_recipe(tmp, count=1)), f"{victim.name}: crop")


@case("library_duplicate_crop_ids")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    index = tmp / "lib" / "index.jsonl"
    lines = index.read_text().splitlines()
    index.write_text("\n".join([*lines, lines[0]]) + "\n")
    return Case(_generate(tmp, base_recipe(tmp, count=2)), "index.jsonl")


@case("library_crop_without_alpha")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    victim = sorted((tmp / "lib" / "crops").glob("arrow_*.png"))[0]
    victim.write_bytes(png_bytes(arrow_crop()[..., :3]))
    return Case(_generate(tmp, base_recipe(tmp, count=1)), f"{victim.name}: crop is not an RGBA")


@case("library_bad_index_line")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    index = tmp / "lib" / "index.jsonl"
    index.write_text(index.read_text() + '{"id": "x", "width": -3}\n')
    return Case(_generate(tmp, base_recipe(tmp, count=2)), "index.jsonl:")


# ---- generate: recipe fields ----------------------------------------------------------------


def _field_case(tmp: Path, where: str, **overrides: Any) -> Case:
    return Case(_generate(tmp, base_recipe(tmp, **{"count": 2, **overrides})), where)


@case("recipe_unknown_key")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "colour_jitter", colour_jitter=0.3)


@case("recipe_unknown_nested_key")
def _(tmp: Path) -> Case:
    types = {"arrow": {"size_px": [40, 60], "sizes": 3}, "disc": {"size_px": [14, 20]}}
    return _field_case(tmp, "robot_types.arrow.sizes", robot_types=types)


@case("recipe_wrong_type")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "count", count="many")


@case("recipe_wrong_type_list")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "image_size", image_size="1600x1200")


@case("recipe_nan_size")
def _(tmp: Path) -> Case:
    types = {"arrow": {"size_px": [math.nan, 60]}, "disc": {"size_px": [14, 20]}}
    return _field_case(tmp, "robot_types.arrow.size_px", robot_types=types)


@case("recipe_nan_fraction")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "max_occlusion", max_occlusion=math.nan)


@case("recipe_inf_weight")
def _(tmp: Path) -> Case:
    backgrounds = [{"name": "black", "path": "bg_black", "weight": math.inf}]
    return _field_case(tmp, "backgrounds.0.weight", backgrounds=backgrounds)


@case("recipe_negative_count")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "count", count=-5)


@case("recipe_negative_size")
def _(tmp: Path) -> Case:
    types = {"arrow": {"size_px": [-3, 60]}, "disc": {"size_px": [14, 20]}}
    return _field_case(tmp, "robot_types.arrow.size_px", robot_types=types)


@case("recipe_inverted_range")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "robots_per_image", robots_per_image=[4, 1])


@case("recipe_inverted_size_range")
def _(tmp: Path) -> Case:
    types = {"arrow": {"size_px": [60, 40]}, "disc": {"size_px": [14, 20]}}
    return _field_case(tmp, "robot_types.arrow.size_px", robot_types=types)


@case("recipe_size_larger_than_frame")
def _(tmp: Path) -> Case:
    types = {"arrow": {"size_px": [40, 500]}, "disc": {"size_px": [14, 20]}}
    return _field_case(tmp, "robot_types.arrow.size_px", robot_types=types)


@case("recipe_more_robots_than_fit")
def _(tmp: Path) -> Case:
    # 60 arrows of at least 60 px (a 60 x 20 px crop, 720 mask pixels each, at least half
    # of it visible) need more pixels than the 160 x 120 frame has.
    types = {"arrow": {"size_px": [60, 80]}}
    return _field_case(tmp, "robots_per_image", robot_types=types, robots_per_image=[60, 60])


@case("recipe_splits_do_not_sum_to_one")
def _(tmp: Path) -> Case:
    return _field_case(tmp, "splits", splits={"train": 0.5, "val": 0.2})


@case("recipe_not_a_mapping")
def _(tmp: Path) -> Case:
    path = tmp / "recipe.yaml"
    path.write_text("- just\n- a list\n")
    return Case(["generate", str(path), "--out", str(tmp / "out" / "ds")], "recipe.yaml")


@case("recipe_bad_yaml")
def _(tmp: Path) -> Case:
    path = tmp / "recipe.yaml"
    path.write_text("seed: [1, 2\ncount: 3\n")
    return Case(["generate", str(path), "--out", str(tmp / "out" / "ds")], "recipe.yaml")


# ---- generate: the output folder ------------------------------------------------------------


@case("dataset_folder_exists")
def _(tmp: Path) -> Case:
    existing = tmp / "out" / "ds"
    existing.mkdir(parents=True)
    (existing / "notes.txt").write_text("my own file\n")
    return Case(_generate(tmp, base_recipe(tmp, count=2)), "out/ds")


@case("dataset_path_is_a_file")
def _(tmp: Path) -> Case:
    (tmp / "out").mkdir()
    (tmp / "out" / "ds").write_text("a file\n")
    return Case(_generate(tmp, base_recipe(tmp, count=2)), "out/ds")


# ---- crop manual / auto ---------------------------------------------------------------------


def _frame_pixels(size: tuple[int, int] = (160, 120)) -> np.ndarray:
    """A still frame (BGR): a grey floor with a bright square 'robot'."""
    frame = np.full((size[1], size[0], 3), 90, np.uint8)
    cv2.rectangle(frame, (60, 40), (99, 69), (20, 200, 240), -1)
    return frame


def _frames(tmp: Path, n: int = 2, size: tuple[int, int] = (160, 120)) -> list[Path]:
    """``n`` copies of :func:`_frame_pixels` as PNG files; an existing library."""
    make_library(tmp / "lib")
    paths = []
    for i in range(n):
        path = tmp / f"frame_{i}.png"
        write_image(path, _frame_pixels(size))
        paths.append(path)
    return paths


def _manual(tmp: Path, mask: np.ndarray, frames: list[Path] | None = None) -> list[str]:
    frames = frames if frames is not None else _frames(tmp)
    write_image(tmp / "mask.png", mask)
    return [
        "crop", "manual", "--mask", str(tmp / "mask.png"), "--frames", *map(str, frames),
        "--type", "arrow", "--identity", "a", "--heading", "0", "--out", str(tmp / "lib"),
    ]  # fmt: skip


def _square_mask(w: int = 160, h: int = 120) -> np.ndarray:
    mask = np.zeros((h, w), np.uint8)
    mask[40:70, 60:100] = 255
    return mask


@case("mask_wrong_size")
def _(tmp: Path) -> Case:
    return Case(_manual(tmp, _square_mask(120, 90)), "mask.png")


@case("mask_empty")
def _(tmp: Path) -> Case:
    return Case(_manual(tmp, np.zeros((120, 160), np.uint8)), "mask.png")


@case("mask_all_white")
def _(tmp: Path) -> Case:
    return Case(_manual(tmp, np.full((120, 160), 255, np.uint8)), "mask.png")


@case("frame_truncated")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    data = frames[1].read_bytes()
    frames[1].write_bytes(data[: len(data) // 2])
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frame_zero_bytes")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    frames[1].write_bytes(b"")
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frame_huge")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    frames[1].write_bytes(huge_png_header(60000, 50000))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frames_of_different_sizes")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    write_image(frames[1], np.full((90, 120, 3), 90, np.uint8))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("crop_auto_frame_with_alpha")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    background = np.full((120, 160, 3), 90, np.uint8)
    write_image(tmp / "empty_floor.png", background)
    rgba = cv2.cvtColor(cv2.imread(str(frames[1])), cv2.COLOR_BGR2BGRA)
    rgba[:, :80, 3] = 0  # half of the 'frame' is transparent: no camera gives that
    write_image(frames[1], rgba)
    argv = [
        "crop", "auto", "--background", str(tmp / "empty_floor.png"),
        "--frames", *map(str, frames), "--type", "arrow", "--identity", "a",
        "--heading", "0", "--out", str(tmp / "lib"),
    ]  # fmt: skip
    return Case(argv, "frame_1.png")


# ---- crop recordings: what a colour camera does not store --------------------------------------
# (Backgrounds of generated frames accept all three: tests/test_badinputs.py "accepted".)


def _replace_frame(tmp: Path, data: bytes, suffix: str = ".png") -> list[Path]:
    frames = _frames(tmp)
    frames[1].unlink()
    frames[1] = frames[1].with_suffix(suffix)
    frames[1].write_bytes(data)
    return frames


@case("frame_16bit_png")
def _(tmp: Path) -> Case:
    frames = _replace_frame(tmp, png_bytes(_frame_pixels().astype(np.uint16) * 257))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frame_grey_png")
def _(tmp: Path) -> Case:
    grey = cv2.cvtColor(_frame_pixels(), cv2.COLOR_BGR2GRAY)
    frames = _replace_frame(tmp, png_bytes(grey))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frame_exif_rotated_jpeg")
def _(tmp: Path) -> Case:
    stored = cv2.rotate(_frame_pixels(), cv2.ROTATE_90_COUNTERCLOCKWISE)
    frames = _replace_frame(tmp, exif_rotated_jpeg(stored, 6), ".jpg")
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.jpg")


@case("crop_auto_background_grey")
def _(tmp: Path) -> Case:
    frames = _frames(tmp)
    (tmp / "empty_floor.png").write_bytes(png_bytes(np.full((120, 160), 90, np.uint8)))
    argv = [
        "crop", "auto", "--background", str(tmp / "empty_floor.png"),
        "--frames", *map(str, frames), "--type", "arrow", "--identity", "a",
        "--heading", "0", "--out", str(tmp / "lib"),
    ]  # fmt: skip
    return Case(argv, "empty_floor.png")


def exif_rotated_png(image: np.ndarray, orientation: int) -> bytes:
    """PNG of ``image`` (stored pixels) with an ``eXIf`` chunk (PNG 1.5) before its data."""
    plain = png_bytes(image)
    idat = plain.index(b"IDAT") - 4
    return plain[:idat] + _png_chunk(b"eXIf", _exif_tiff(orientation)) + plain[idat:]


def grey_alpha_png(grey: np.ndarray) -> bytes:
    """An 8-bit grey + alpha PNG (colour type 4, fully opaque), written by hand: OpenCV
    writes no two-channel PNG (and decodes this one to four channels)."""
    h, w = grey.shape
    pairs = np.stack([grey, np.full_like(grey, 255)], axis=2).reshape(h, 2 * w)
    raw = b"".join(b"\x00" + row.tobytes() for row in pairs)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 4, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _png_chunk(b"IHDR", ihdr)
        + _png_chunk(b"IDAT", zlib.compress(raw))
        + _png_chunk(b"IEND", b"")
    )


@case("frame_exif_rotated_png")
def _(tmp: Path) -> Case:
    stored = cv2.rotate(_frame_pixels(), cv2.ROTATE_90_COUNTERCLOCKWISE)
    frames = _replace_frame(tmp, exif_rotated_png(stored, 6))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


@case("frame_grey_alpha_png")
def _(tmp: Path) -> Case:
    grey = cv2.cvtColor(_frame_pixels(), cv2.COLOR_BGR2GRAY)
    frames = _replace_frame(tmp, grey_alpha_png(grey))
    return Case(_manual(tmp, _square_mask(), frames), "frame_1.png")


# ---- crop: the options for several robots, regions, labels, import, registration ---------------


def _auto(tmp: Path, *extra: str) -> list[str]:
    frames = _frames(tmp)
    write_image(tmp / "empty_floor.png", np.full((120, 160, 3), 90, np.uint8))
    return [
        "crop", "auto", "--background", str(tmp / "empty_floor.png"),
        "--frames", *map(str, frames), "--type", "arrow", "--identity", "a",
        "--heading", "0", "--out", str(tmp / "lib"), *extra,
    ]  # fmt: skip


@case("crop_auto_robots_not_a_number")
def _(tmp: Path) -> Case:
    return Case(_auto(tmp, "--robots", "many"), "--robots")


@case("crop_auto_robots_zero")
def _(tmp: Path) -> Case:
    return Case(_auto(tmp, "--robots", "0"), "--robots")


@case("crop_auto_roi_malformed")
def _(tmp: Path) -> Case:
    return Case(_auto(tmp, "--roi", "10,10,50"), "--roi")


@case("crop_auto_roi_larger_than_frame")
def _(tmp: Path) -> Case:
    return Case(_auto(tmp, "--roi", "100,50,200,200"), "--roi")


@case("crop_auto_ignore_mask_wrong_size")
def _(tmp: Path) -> Case:
    write_image(tmp / "ignore.png", _square_mask(120, 90))
    return Case(_auto(tmp, "--ignore", str(tmp / "ignore.png")), "--ignore")


@case("crop_auto_ignore_mask_empty")
def _(tmp: Path) -> Case:
    write_image(tmp / "ignore.png", np.zeros((120, 160), np.uint8))
    return Case(_auto(tmp, "--ignore", str(tmp / "ignore.png")), "ignore.png")


@case("crop_auto_size_negative")
def _(tmp: Path) -> Case:
    return Case(_auto(tmp, "--size", "-4"), "--size")


@case("crop_auto_labels_bad_row")
def _(tmp: Path) -> Case:
    (tmp / "labels.csv").write_text(
        "frame,x,y,identity\nframe_0.png,10,20,a\nframe_1.png,ten,20,b\n"
    )
    return Case(_auto(tmp, "--labels", str(tmp / "labels.csv")), "labels.csv:3")


@case("crop_auto_labels_wrong_header")
def _(tmp: Path) -> Case:
    (tmp / "labels.csv").write_text("frame,x,y,colour\nframe_0.png,10,20,red\n")
    return Case(_auto(tmp, "--labels", str(tmp / "labels.csv")), "labels.csv:1")


@case("crop_auto_labels_unknown_frame")
def _(tmp: Path) -> Case:
    (tmp / "labels.csv").write_text("frame,x,y,identity\nframe_9.png,10,20,a\n")
    return Case(_auto(tmp, "--labels", str(tmp / "labels.csv")), "labels.csv:2")


@case("crop_manual_heading_count_mismatch")
def _(tmp: Path) -> Case:
    argv = _manual(tmp, _square_mask())
    write_image(tmp / "mask2.png", np.pad(np.full((10, 10), 255, np.uint8), ((100, 10), (140, 10))))
    i = argv.index("--heading")
    argv[i : i + 2] = ["--heading", "0", "--heading", "90", "--heading", "180"]
    return Case([*argv, "--mask", str(tmp / "mask2.png")], "--heading")


@case("crop_manual_masks_overlap")
def _(tmp: Path) -> Case:
    argv = _manual(tmp, _square_mask())
    write_image(tmp / "mask2.png", _square_mask())
    return Case([*argv, "--mask", str(tmp / "mask2.png")], "mask2.png")


@case("crop_manual_label_image_anti_aliased")
def _(tmp: Path) -> Case:
    soft = cv2.GaussianBlur(_square_mask(), (7, 7), 2.0)
    return Case([*_manual(tmp, soft), "--mask-labels"], "mask.png")


def _import(tmp: Path, source: Path, *extra: str) -> list[str]:
    make_library(tmp / "lib")
    return ["crop", "import", str(source), "--out", str(tmp / "lib"), *extra]


def _cutouts(tmp: Path) -> Path:
    folder = tmp / "cutouts"
    folder.mkdir()
    for i in range(2):
        write_image(folder / f"c{i}.png", arrow_crop())
    return folder


@case("crop_import_csv_bad_heading")
def _(tmp: Path) -> Case:
    folder = _cutouts(tmp)
    (tmp / "labels.csv").write_text(
        "file,type,identity,heading_deg\nc0.png,arrow,a,0\nc1.png,arrow,a,up\n"
    )
    return Case(_import(tmp, folder, "--csv", str(tmp / "labels.csv")), "labels.csv:3")


@case("crop_import_csv_unknown_file")
def _(tmp: Path) -> Case:
    folder = _cutouts(tmp)
    (tmp / "labels.csv").write_text("file,type,identity,heading_deg\nc7.png,arrow,a,0\n")
    return Case(_import(tmp, folder, "--csv", str(tmp / "labels.csv")), "labels.csv:2")


@case("crop_import_no_heading")
def _(tmp: Path) -> Case:
    folder = _cutouts(tmp)
    return Case(_import(tmp, folder, "--type", "arrow", "--identity", "a"), "c0.png")


@case("crop_import_image_without_alpha_or_mask")
def _(tmp: Path) -> Case:
    folder = _cutouts(tmp)
    write_image(folder / "c1.png", arrow_crop()[..., :3])
    return Case(
        _import(tmp, folder, "--type", "arrow", "--identity", "a", "--heading", "0"), "c1.png"
    )


@case("crop_import_mask_wrong_size")
def _(tmp: Path) -> Case:
    folder = tmp / "pairs"
    folder.mkdir()
    write_image(folder / "p.png", _frame_pixels())
    write_image(folder / "p_mask.png", _square_mask(120, 90))
    return Case(
        _import(tmp, folder, "--type", "arrow", "--identity", "a", "--heading", "0"), "p_mask.png"
    )


def _coco_file(tmp: Path, segmentation: Any, file_name: str = "frame.png") -> Path:
    write_image(tmp / "frame.png", _frame_pixels())
    data = {
        "images": [{"id": 1, "file_name": file_name, "width": 160, "height": 120}],
        "categories": [{"id": 1, "name": "arrow"}],
        "annotations": [{"id": 5, "image_id": 1, "category_id": 1, "segmentation": segmentation}],
    }
    (tmp / "coco.json").write_text(json.dumps(data))
    return tmp / "coco.json"


@case("crop_import_coco_bad_segmentation")
def _(tmp: Path) -> Case:
    coco = _coco_file(tmp, {"counts": "not-an-rle", "size": [120, 160]})
    return Case(_import(tmp, coco, "--identity", "a", "--heading", "0"), "annotations[0]")


@case("crop_import_coco_missing_image")
def _(tmp: Path) -> Case:
    coco = _coco_file(tmp, [[60, 40, 100, 40, 100, 70, 60, 70]], file_name="gone.png")
    return Case(_import(tmp, coco, "--identity", "a", "--heading", "0"), "gone.png")


@case("crop_import_coco_not_json")
def _(tmp: Path) -> Case:
    (tmp / "coco.json").write_text("{ not json")
    return Case(_import(tmp, tmp / "coco.json", "--identity", "a", "--heading", "0"), "coco.json")


@case("crop_align_from_reference_without_crop")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    return Case(["crop", "align", str(tmp / "lib"), "--from-reference"], "--crop")


@case("crop_align_from_reference_unknown_type")
def _(tmp: Path) -> Case:
    make_library(tmp / "lib")
    argv = ["crop", "align", str(tmp / "lib"), "--from-reference", "--type", "tank"]
    return Case(argv, "--type")


# ---- the hardening review's cases (issue 17) -------------------------------------------------


@case("recipe_realism_inf_shadow_blur")
def _(tmp: Path) -> Case:
    # inf got past the realism models once and died in the planner with an OverflowError.
    return _field_case(tmp, "shadows.blur.1", shadows={"blur": [0.1, math.inf]})


@case("recipe_seed_null_is_the_field_not_the_flag")
def _(tmp: Path) -> Case:
    # The recipe's own seed: named as the recipe field, not as the --seed flag.
    return _field_case(tmp, "error: seed: ", seed=None)


@case("background_png_named_jpg_truncated")
def _(tmp: Path) -> Case:
    # Told by content: a PNG saved as .jpg and cut short is a truncated image.
    data = png_bytes(noise(200, 150, 4))
    return Case(_one_background(tmp, "photo.jpg", data[: len(data) - 40]), "bg_bad/photo.jpg")


@case("dataset_overwrite_of_a_folder_that_is_no_dataset")
def _(tmp: Path) -> Case:
    # --overwrite replaces a robcompose dataset only, never a folder of the user's files.
    existing = tmp / "out" / "ds"
    existing.mkdir(parents=True)
    (existing / "thesis.tex").write_text("\\documentclass{article}\n")
    return Case([*_generate(tmp, base_recipe(tmp, count=2)), "--overwrite"], "out/ds")


@case("preview_out_inside_a_file")
def _(tmp: Path) -> Case:
    (tmp / "afile").write_text("a file, not a folder\n")
    recipe = write_recipe(tmp, base_recipe(tmp, count=2))
    return Case(["preview", str(recipe), "--out", str(tmp / "afile" / "sheet.png")], "afile")


@case("crop_manual_save_masks_inside_a_file")
def _(tmp: Path) -> Case:
    argv = _manual(tmp, _square_mask())
    (tmp / "afile").write_text("a file, not a folder\n")
    return Case([*argv, "--save-masks", str(tmp / "afile" / "masks")], "afile")
