"""The crop commands end to end: library appends, --replace, masks, video input, CSV
headings, and every bad input of the issue (exit 1, one line naming it, library unchanged)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scenes import RobotSpec, Scene, marker_heading

from robcompose.cli import main
from robcompose.crops import load_library

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` with its bytes (empty when absent)."""
    if not folder.exists():
        return {}
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """bg_0..2.png (empty scene), f_0..3.png (a still medium robot at heading 40), and
    t_0..3.png (a robot turning: headings 10, 60, 125, 200)."""
    root = tmp_path_factory.mktemp("recording")
    scene = Scene(size=(400, 300), seed=8)
    rng = np.random.default_rng(0)
    for i, image in enumerate(scene.empty(3, rng)):
        cv2.imwrite(str(root / f"bg_{i}.png"), image)
    for i in range(4):
        frame = scene.render([RobotSpec("medium", 40.0, (200.0, 150.0))], rng)
        cv2.imwrite(str(root / f"f_{i}.png"), frame.image)
    for i, h in enumerate((10.0, 60.0, 125.0, 200.0)):
        frame = scene.render([RobotSpec("large", h, (200.0 + 2 * i, 150.0))], rng)
        cv2.imwrite(str(root / f"t_{i}.png"), frame.image)
    mask = scene.render([RobotSpec("medium", 40.0, (200.0, 150.0))], rng).silhouette
    cv2.imwrite(str(root / "mask.png"), mask.astype(np.uint8) * 255)
    return root


def auto_args(rec: Path, lib: Path, *extra: str, frames: str = "f") -> list[str]:
    return [
        "crop", "auto",
        "--background", *[str(rec / f"bg_{i}.png") for i in range(3)],
        "--frames", *[str(rec / f"{frames}_{i}.png") for i in range(4)],
        "--type", "copter", "--identity", "A", "--out", str(lib), *extra,
    ]  # fmt: skip


def test_auto_appends_and_replace_overwrites(recording: Path, tmp_path: Path, capsys) -> None:
    lib = tmp_path / "lib"
    masks = tmp_path / "masks"
    args = auto_args(recording, lib, "--heading", "40", "--tag", "lighting=lamp")
    assert main([*args, "--save-masks", str(masks)]) == 0
    out = capsys.readouterr().out
    assert "added 4 crops" in out
    # The smallest robot follows the robot the frames show, and the run says so.
    assert "smallest robot" in out
    assert "4 sampled frames show" in out
    first = snapshot(lib / "crops")
    assert sorted(p.name for p in masks.iterdir()) == [f"f_{i}.png" for i in range(4)]
    saved = cv2.imread(str(masks / "f_0.png"), cv2.IMREAD_UNCHANGED)
    assert saved.shape == (300, 400)
    assert set(np.unique(saved)) == {0, 255}

    records = load_library(lib).records
    assert len(records) == 4
    rec = records[0]
    assert (rec.robot_type, rec.identity, rec.method) == ("copter", "A", "auto")
    assert rec.source_frame == str(recording / "f_0.png")
    assert rec.source_heading_deg == 40.0
    assert rec.tags == {"lighting": "lamp"}
    assert rec.mask_threshold == 0.5
    # The source box is the box of the saved mask's pixels (soft edge included).
    ys, xs = np.nonzero(saved)
    x, y, w, h = rec.source_box
    assert x <= xs.min()
    assert xs.max() < x + w
    assert y <= ys.min()
    assert ys.max() < y + h
    assert w - np.ptp(xs) <= 3
    assert h - np.ptp(ys) <= 3

    # A second run adds; the first crops are untouched.
    assert main(args) == 0
    assert "already had 4 crops" in capsys.readouterr().err
    assert len(load_library(lib)) == 8
    after = snapshot(lib / "crops")
    assert all(after[name] == data for name, data in first.items())
    # --replace overwrites the crops of these frames instead.
    assert main([*args, "--replace"]) == 0
    assert len(load_library(lib)) == 4

    assert main(["crop", "list", str(lib)]) == 0
    listing = capsys.readouterr().out
    assert "4 crops" in listing
    assert "lighting=lamp" in listing


def test_align_command(recording: Path, tmp_path: Path, capsys) -> None:
    lib = tmp_path / "lib"
    # Recorded with a heading that is 30 degrees off.
    assert main(auto_args(recording, lib, "--heading", "10")) == 0
    crop_id = load_library(lib).records[0].id
    assert main(["crop", "align", str(lib), "--crop", crop_id, "--heading", "40"]) == 0
    library = load_library(lib)
    fixed = library.get(crop_id)
    assert fixed.source_heading_deg == 40.0
    d = marker_heading(library.load_rgba(fixed), "medium")
    assert min(d, 360 - d) < 1.5
    assert main(["crop", "align", str(lib), "--crop", "nope", "--heading", "1"]) == 1
    assert "nope" in capsys.readouterr().err


def test_tracking_and_csv_headings(recording: Path, tmp_path: Path) -> None:
    truth = [10.0, 60.0, 125.0, 200.0]
    lib = tmp_path / "tracked"
    assert main(auto_args(recording, lib, "--heading", "10", "--track", frames="t")) == 0
    for rec, h in zip(load_library(lib).records, truth, strict=True):
        assert min(abs(rec.source_heading_deg - h), 360 - abs(rec.source_heading_deg - h)) < 1.0
    csv = tmp_path / "headings.csv"
    csv.write_text("frame,heading_deg\nt_0.png,10\nt_1,60\n2,125\nt_3.png,-160\n")
    lib2 = tmp_path / "csv"
    assert main(auto_args(recording, lib2, "--headings", str(csv), frames="t")) == 0
    library = load_library(lib2)
    assert [r.source_heading_deg for r in library.records] == truth
    for rec in library.records:
        d = marker_heading(library.load_rgba(rec), "large")
        assert min(d, 360 - d) < 1.0


@pytest.mark.parametrize(
    ("rows", "where", "message"),
    [
        ("t_0.png,1\nt_1.png,2\n", ":", "no heading for frame(s) t_2.png"),
        ("t_0.png,1\nt_9.png,2\n", ":3", "no frame named 't_9.png'"),
        ("t_0.png,1\nt_0,2\n", ":3", "a second heading"),
        ("t_0.png,1,3\n", ":2", "expected 2 columns"),
    ],
)
def test_headings_csv_errors_name_the_line(
    tmp_path: Path, rows: str, where: str, message: str
) -> None:
    from robcompose.crops import read_headings_csv
    from robcompose.errors import InputError

    csv = tmp_path / "h.csv"
    csv.write_text("frame,heading_deg\n" + rows)
    with pytest.raises(InputError) as exc:
        read_headings_csv(csv, ["t_0.png", "t_1.png", "t_2.png"])
    assert str(exc.value).startswith(f"{csv}{where}")
    assert message in str(exc.value)


def test_manual_command(recording: Path, tmp_path: Path) -> None:
    lib = tmp_path / "lib"
    args = ["crop", "manual", "--mask", str(recording / "mask.png"),
            "--frames", *[str(recording / f"f_{i}.png") for i in range(4)],
            "--type", "copter", "--identity", "A", "--heading", "40",
            "--out", str(lib)]  # fmt: skip
    assert main(args) == 0
    records = load_library(lib).records
    assert [r.method for r in records] == ["manual"] * 4


def test_video_input(recording: Path, tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (400, 300))
    for i in range(4):
        writer.write(cv2.imread(str(recording / f"f_{i}.png")))
    writer.release()
    lib, masks = tmp_path / "lib", tmp_path / "masks"
    args = ["crop", "auto", "--background", *[str(recording / f"bg_{i}.png") for i in range(3)],
            "--frames", str(video), "--type", "copter", "--identity", "A", "--heading", "40",
            "--out", str(lib), "--save-masks", str(masks)]  # fmt: skip
    assert main(args) == 0
    assert sorted(p.name for p in masks.iterdir()) == [f"clip_{i:06d}.png" for i in range(4)]
    records = load_library(lib).records
    # MJPG adds compression noise the background never had; most frames still crop.
    assert len(records) >= 3
    assert records[0].source_frame == f"{video}#000000"
    # --every 2: frames 0 and 2, named by their index in the video.
    sparse = tmp_path / "sparse"
    assert main([*args[:-1], str(sparse), "--every", "2"]) == 0
    assert sorted(p.name for p in sparse.iterdir()) == ["clip_000000.png", "clip_000002.png"]
    assert np.array_equal(
        cv2.imread(str(sparse / "clip_000002.png")), cv2.imread(str(masks / "clip_000002.png"))
    )


def test_masks_never_overwrite_the_frames(recording: Path, tmp_path: Path, capsys) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for i in range(4):
        (frames / f"f_{i}.png").write_bytes((recording / f"f_{i}.png").read_bytes())
    before = snapshot(frames)
    args = auto_args(recording, tmp_path / "lib", "--heading", "40", "--save-masks", str(frames))
    at = args.index("--frames") + 1
    args[at : at + 4] = [str(frames / f"f_{i}.png") for i in range(4)]
    assert main(args) == 1
    assert "overwrite its own frame" in capsys.readouterr().err
    assert snapshot(frames) == before
    assert not (tmp_path / "lib").exists()


def test_frames_whose_masks_would_collide(recording: Path, tmp_path: Path, capsys) -> None:
    other = tmp_path / "f_0.jpg"
    cv2.imwrite(str(other), cv2.imread(str(recording / "f_0.png")))
    args = auto_args(recording, tmp_path / "lib", "--heading", "40")
    args.insert(args.index("--frames") + 1, str(other))
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "--frames" in err
    assert "collide" in err


def test_long_background_video_is_subsampled(tmp_path: Path) -> None:
    from robcompose.crops import load_backgrounds, open_frames

    video = tmp_path / "empty.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    for i in range(30):
        writer.write(np.full((48, 64, 3), 4 * i, np.uint8))  # frame i has grey level 4 i
    writer.release()
    sequence = open_frames([video])
    assert len(sequence) == 30
    frames = [f.image for f in sequence]  # streamed one frame at a time
    levels = [float(np.median(f)) for f in frames]
    assert levels == pytest.approx([4 * i for i in range(30)], abs=3)
    backgrounds = load_backgrounds([video])
    assert len(backgrounds) == 25
    picked = [next(i for i, f in enumerate(frames) if np.array_equal(f, b)) for b in backgrounds]
    assert picked[0] == 0
    assert picked[-1] == 29
    assert picked == sorted(set(picked))


def _truncate(src: Path, dst: Path) -> Path:
    data = src.read_bytes()
    dst.write_bytes(data[: len(data) // 2])
    return dst


BAD_INPUTS = [
    "truncated_frame", "corrupt_background", "frame_size", "missing_frame", "heading_text",
    "empty_mask", "white_mask", "bad_csv", "bad_tag",
]  # fmt: skip


@pytest.mark.parametrize("case", BAD_INPUTS)
def test_bad_input_exits_1_with_one_line_and_leaves_the_library(
    case: str, recording: Path, tmp_path: Path, capsys
) -> None:
    lib, masks = tmp_path / "lib", tmp_path / "masks"
    assert main(auto_args(recording, lib, "--heading", "40")) == 0
    before = snapshot(lib)
    capsys.readouterr()

    args = auto_args(recording, lib, "--heading", "40", "--save-masks", str(masks))
    frames_at = args.index("--frames") + 1
    if case == "truncated_frame":  # the LAST frame: earlier ones were already processed
        bad = _truncate(recording / "f_3.png", tmp_path / "f_3.png")
        args[frames_at + 3] = str(bad)
    elif case == "corrupt_background":
        bad = tmp_path / "bg.png"
        bad.write_bytes(b"\x89PNG\r\n\x1a\n not really a png")
        args[args.index("--background") + 1] = str(bad)
    elif case == "frame_size":
        bad = tmp_path / "small.png"
        cv2.imwrite(str(bad), np.zeros((100, 120, 3), np.uint8))
        args[frames_at + 2] = str(bad)
    elif case == "missing_frame":
        bad = tmp_path / "nowhere.png"
        args[frames_at] = str(bad)
    elif case == "heading_text":
        args[args.index("--heading") + 1] = "north"
        bad = Path("--heading")
    elif case in ("empty_mask", "white_mask"):
        bad = tmp_path / f"{case}.png"
        value = 0 if case == "empty_mask" else 255
        cv2.imwrite(str(bad), np.full((300, 400), value, np.uint8))
        args = ["crop", "manual", "--mask", str(bad), "--frames", str(recording / "f_0.png"),
                "--type", "copter", "--identity", "A", "--heading", "40", "--out", str(lib),
                "--save-masks", str(masks)]  # fmt: skip
    elif case == "bad_csv":
        bad = tmp_path / "h.csv"
        bad.write_text("frame,heading_deg\nf_0.png,10\nf_1.png,east\n")
        i = args.index("--heading")
        args[i : i + 2] = ["--headings", str(bad)]
    else:
        args += ["--tag", "lighting"]
        bad = Path("--tag")

    assert main(args) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("error: ")
    assert str(bad) in err[0]
    assert "Traceback" not in err[0]
    assert snapshot(lib) == before
    assert not masks.exists()


def test_library_index_is_json_lines(recording: Path, tmp_path: Path) -> None:
    lib = tmp_path / "lib"
    assert main(auto_args(recording, lib, "--heading", "40")) == 0
    lines = (lib / "index.jsonl").read_text().splitlines()
    assert len(lines) == 4
    record = json.loads(lines[0])
    for key in ("id", "robot_type", "identity", "method", "source_frame", "source_box",
                "source_heading_deg", "tags", "mask_threshold"):  # fmt: skip
        assert key in record


@pytest.mark.skipif(not (REALDATA / "overhead-kilobots").is_dir(), reason="no ../shared/realdata")
def test_real_floor_smoke() -> None:
    """Rendered robots on a real overhead photo of a Kilobot arena (cables, paper, robots,
    JPEG-like texture) used as the floor: the crops still match the silhouettes."""
    from robcompose.crops import BackgroundModel, segment_frame

    photo = cv2.imread(str(REALDATA / "overhead-kilobots" / "utils_images_test.png"))
    floor = cv2.resize(photo, (960, 540), interpolation=cv2.INTER_AREA).astype(np.float32)
    scene = Scene(size=(960, 540), seed=0)
    scene.floor = floor
    rng = np.random.default_rng(1)
    model = BackgroundModel.fit(scene.empty(4, rng))
    ious = []
    # Spots on bare arena floor (a dark robot over a dark Kilobot is invisible to anyone).
    for kind, heading, centre in (
        ("large", 200.0, (560.0, 150.0)),
        ("medium", 20.0, (250.0, 330.0)),
        ("small", 300.0, (300.0, 470.0)),
    ):
        frame = scene.render([RobotSpec(kind, heading, centre)], rng)
        seg = segment_frame(model, frame.image)
        assert seg.status == "ok", seg.message
        ious.append((seg.mask & frame.silhouette).sum() / (seg.mask | frame.silhouette).sum())
    assert min(ious) > 0.97, ious


def test_manual_per_robot_runs_replace_only_their_own_crops(
    recording: Path, tmp_path: Path, capsys
) -> None:
    """Two robots of one frame cropped by two manual runs: the second run neither calls the
    first robot's crops 'already cropped' nor deletes them with --replace; ids of replaced
    crops are never given again."""
    frame = cv2.imread(str(recording / "f_0.png"))
    scene_mask = cv2.imread(str(recording / "mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    other = np.zeros_like(scene_mask)
    other[20:50, 20:60] = True  # a second 'robot' (a painted box) in the corner
    frame[other] = (30, 200, 240)
    two = tmp_path / "two.png"
    cv2.imwrite(str(two), frame)
    for name, m in (("m1.png", scene_mask), ("m2.png", other)):
        cv2.imwrite(str(tmp_path / name), m.astype(np.uint8) * 255)
    lib = tmp_path / "lib"

    def manual(mask: str, identity: str, *extra: str) -> int:
        return main(["crop", "manual", "--mask", str(tmp_path / mask), "--frames", str(two),
                     "--type", "copter", "--identity", identity, "--heading", "40",
                     "--out", str(lib), *extra])  # fmt: skip

    assert manual("m1.png", "A") == 0
    capsys.readouterr()
    assert manual("m2.png", "B") == 0
    assert "already had" not in capsys.readouterr().err
    first_ids = sorted(r.id for r in load_library(lib).records)
    assert len(first_ids) == 2
    assert manual("m2.png", "B", "--replace") == 0
    records = load_library(lib).records
    assert len(records) == 2
    assert {r.identity for r in records} == {"A", "B"}
    new_b = next(r.id for r in records if r.identity == "B")
    assert new_b not in first_ids  # the replaced crop's id is not reused
    # Both masks in one run.
    lib2 = tmp_path / "lib2"
    m1, m2 = str(tmp_path / "m1.png"), str(tmp_path / "m2.png")
    argv = ["crop", "manual", "--mask", m1, "--mask", m2, "--frames", str(two),
            "--type", "copter", "--identity", "A", "--identity", "B",
            "--heading", "40", "--heading", "0", "--out", str(lib2)]  # fmt: skip
    assert main(argv) == 0
    assert sorted((r.identity, r.source_heading_deg) for r in load_library(lib2).records) == [
        ("A", 40.0),
        ("B", 0.0),
    ]


def test_ids_are_never_reused_after_removal(tmp_path: Path) -> None:
    from robcompose.crops import CropLibrary, NewCrop

    library = CropLibrary.open(tmp_path / "lib", create=True)
    pixels = np.full((4, 4, 4), 255, np.uint8)

    def crop() -> NewCrop:
        return NewCrop(pixels, "t", "i", "manual", "f.png", (0.0, 0.0, 4.0, 4.0), 0.0)

    a, b = library.add([crop(), crop()])
    library.remove([b.id])
    (c,) = CropLibrary.open(tmp_path / "lib").add([crop()])
    assert c.id not in (a.id, b.id)
    assert c.id == "t_i_00002"


def test_auto_several_robots_with_labels_csv(recording: Path, tmp_path: Path) -> None:
    """--robots auto with a labels CSV: the still copter is labelled by a click near it."""
    labels = tmp_path / "labels.csv"
    rows = "".join(f"f_{i}.png,205,148,copter,Z,40\n" for i in range(4))
    labels.write_text("frame,x,y,type,identity,heading_deg\n" + rows)
    lib = tmp_path / "lib"
    args = auto_args(recording, lib, "--labels", str(labels), "--robots", "auto")
    assert main(args) == 0
    records = load_library(lib).records
    assert [(r.identity, r.source_heading_deg) for r in records] == [("Z", 40.0)] * 4


def test_corrupt_png_prints_no_native_message(tmp_path: Path, capfd) -> None:
    from robcompose.errors import InputError
    from robcompose.images import read_image

    good = cv2.imencode(".png", np.random.default_rng(0).integers(0, 255, (40, 40, 3), np.uint8))[1]
    data = bytearray(good.tobytes())
    data[60:70] = b"\x00" * 10  # inside IDAT: a CRC error for libpng
    bad = tmp_path / "bad.png"
    bad.write_bytes(bytes(data))
    with pytest.raises(InputError):
        read_image(bad)
    captured = capfd.readouterr()
    assert "libpng" not in captured.err
    assert captured.err == ""


def test_auto_led_robots_with_size_and_ignore(tmp_path: Path, capsys) -> None:
    """The issue's ceiling camera: near-black floor, LED-only robots, one median plate, a
    cable (not in the plate) under --ignore."""
    from scenes import make_dark_floor

    scene = Scene(size=(320, 240), seed=6, noise_sigma=1.2, shadow_factor=1.0)
    scene.floor = make_dark_floor(scene.size, np.random.default_rng(6))
    rng = np.random.default_rng(7)
    plate = np.median(np.stack(scene.empty(9, rng)), axis=0).round().astype(np.uint8)
    cv2.imwrite(str(tmp_path / "plate.png"), plate)
    robots = [RobotSpec("led", 30.0 * k, (60.0 + 90 * k, 80.0 + 40 * k)) for k in range(3)]
    frames = []
    for i in range(3):
        image = scene.render(robots, rng, gain=0.85 + 0.05 * i).image
        cv2.line(image, (250, 20), (300, 30), (90, 90, 90), 3)  # a cable
        frames.append(tmp_path / f"f{i}.png")
        cv2.imwrite(str(frames[-1]), image)
    ignore = np.zeros((240, 320), np.uint8)
    ignore[10:40, 240:310] = 255
    cv2.imwrite(str(tmp_path / "ignore.png"), ignore)
    lib = tmp_path / "lib"
    base = ["crop", "auto", "--background", str(tmp_path / "plate.png"),
            "--frames", *map(str, frames), "--type", "sphero", "--identity", "red",
            "--heading", "0", "--robots", "3", "--out", str(lib)]  # fmt: skip
    assert main(base) == 0  # without --size or --ignore: reported, nothing cut
    out = capsys.readouterr().out
    assert "added 0 crops" in out
    assert "wrong_count" in out
    assert main([*base, "--size", "25", "--ignore", str(tmp_path / "ignore.png")]) == 0
    assert "added 9 crops" in capsys.readouterr().out
    assert len(load_library(lib)) == 9


def test_crop_auto_options_are_the_library_settings() -> None:
    """Each tunable option of ``crop auto`` is built from robcompose.crops.params: its help
    shows the library's default, and a value just outside the library's range is refused
    by both the option and AutoCropParams (they cannot drift apart)."""
    import click

    from robcompose.cli import cli
    from robcompose.crops.params import TUNABLE, AutoCropParams, default_of

    group = cli.commands["crop"]
    assert isinstance(group, click.Group)
    command = group.commands["auto"]
    options = {p.name: p for p in command.params if isinstance(p, click.Option)}
    for t in TUNABLE:
        option = options[t.name]
        assert f"[default {t.default_text or default_of(t.name)}]" in (option.help or "")
        edge = t.bound.lo if t.bound.lo is not None else t.bound.hi
        assert edge is not None
        outside = edge if t.bound.lo_open else edge - 1
        with pytest.raises(click.BadParameter):
            option.type.convert(outside, option, None)
        with pytest.raises(ValueError, match=t.name):
            AutoCropParams(**{t.name: t.kind(outside)})
        inside = edge + 0.5 if t.kind is float else int(edge) + 1
        assert option.type.convert(inside, option, None) == inside
