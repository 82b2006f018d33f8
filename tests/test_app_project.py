"""The workbench project folder: layout, safe names, upload checks (no gradio needed)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from robcompose.errors import InputError
from robcompose.images import read_image
from robcompose.workbench.project import SUBFOLDERS, Project, clean_upload_name, safe_name


def _png(path: Path, value: int = 100, size: tuple[int, int] = (32, 24)) -> Path:
    cv2.imwrite(str(path), np.full((size[1], size[0], 3), value, np.uint8))
    return path


def test_open_creates_the_layout(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p")
    assert sorted(p.name for p in project.root.iterdir()) == sorted(SUBFOLDERS)
    assert project.root.is_absolute()
    assert len(project.library()) == 0


def test_open_refuses_a_file(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="must be a folder"):
        Project.open(tmp_path / "f")


@pytest.mark.parametrize(
    "name", ["..", "../x", "a/b", "/etc", ".hidden", "a\\b", "", "x" * 200, "a..b"]
)
def test_safe_name_rejects_traversal_and_odd_names(name: str) -> None:
    with pytest.raises(InputError, match="plain name"):
        safe_name(name)


def test_safe_name_keeps_plain_names() -> None:
    assert safe_name("sphero-red_1.v2") == "sphero-red_1.v2"


def test_upload_names_lose_their_folders() -> None:
    assert clean_upload_name("../../etc/passwd.PNG") == "passwd.png"
    assert clean_upload_name("C:\\Users\\me\\a b(1).JPG") == "a_b_1.jpg"
    assert clean_upload_name("...png") == "frame.png"


def test_resolve_stays_inside(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p")
    assert project.resolve("uploads/x.png") == project.root / "uploads" / "x.png"
    for bad in ("../outside.png", "/etc/passwd", "uploads/../../x"):
        with pytest.raises(InputError, match="outside the project"):
            project.resolve(bad)
    (project.uploads / "link").symlink_to(tmp_path)
    with pytest.raises(InputError, match="outside the project"):
        project.resolve("uploads/link/x.png")


def test_import_copies_checked_images_in_order(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p")
    a = _png(tmp_path / "f_001.png", 10)
    b = _png(tmp_path / "f_000.png", 20)
    added = project.import_frames("seq", [a, b])
    assert [p.name for p in added] == ["f_001.png", "f_000.png"]
    assert [p.name for p in project.frames("seq")] == ["f_000.png", "f_001.png"]
    assert (project.uploads / "seq" / "f_001.png").read_bytes() == a.read_bytes()
    assert project.frame_sets() == ["seq"]


def test_import_rejects_non_images_and_changes_nothing(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p")
    good = _png(tmp_path / "good.png")
    fake = tmp_path / "fake.png"
    fake.write_bytes(b"not a png at all")
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(InputError, match=r"fake\.png: cannot decode"):
        project.import_frames("seq", [good, fake])
    with pytest.raises(InputError, match=r"notes\.txt: not an image file"):
        project.import_frames("seq", [good, text])
    assert not (project.uploads / "seq").exists()


def test_import_rejects_truncated_and_oversized(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p", max_upload_bytes=2000)
    full = _png(tmp_path / "full.png", size=(64, 48))
    cut = tmp_path / "cut.png"
    cut.write_bytes(full.read_bytes()[:-20])
    with pytest.raises(InputError, match="truncated"):
        project.import_frames("seq", [cut])
    noisy = tmp_path / "noisy.png"
    cv2.imwrite(str(noisy), np.random.default_rng(0).integers(0, 255, (64, 64, 3), np.uint8))
    with pytest.raises(InputError, match="over the upload limit"):
        project.import_frames("seq", [noisy])


def test_import_never_overwrites_and_checks_the_set_name(tmp_path: Path) -> None:
    project = Project.open(tmp_path / "p")
    a = _png(tmp_path / "a.png", 1)
    project.import_frames("seq", [a])
    _png(tmp_path / "a.png", 2)
    with pytest.raises(InputError, match="already in the set"):
        project.import_frames("seq", [a])
    assert read_image(project.uploads / "seq" / "a.png")[0, 0, 0] == 1
    with pytest.raises(InputError, match="plain name"):
        project.import_frames("../escape", [a])
    assert not (tmp_path / "escape").exists()


def test_app_command_without_gradio_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.util

    from robcompose.cli import main

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "gradio" else real(name, *a)
    )
    assert main(["app", "--project", str(tmp_path / "p")]) == 1
    err = capsys.readouterr().err.strip()
    assert err == (
        "error: robcompose app: robcompose app needs the optional package 'gradio':"
        " pip install 'robcompose[app]'"
    )
    assert not (tmp_path / "p").exists()  # nothing made before the check


def test_gallery_frames_are_shrunk_only_when_wide() -> None:
    from robcompose.workbench.display import fit_width

    small = np.zeros((120, 160, 3), np.uint8)
    assert fit_width(small) is small
    wide = np.zeros((1200, 1600, 3), np.uint8)
    wide[:, 800:] = 200  # right half bright: stays the right half after shrinking
    out = fit_width(wide)
    assert out.shape == (600, 800, 3)
    assert out[:, :399].max() == 0
    assert out[:, 401:].min() == 200


def test_align_click_is_read_in_the_pixel_corner_frame(tmp_path: Path) -> None:
    """Gradio reports a click as Math.round of its position in image pixels from the image's
    edge (the pixel-corner frame): a click 20 px right of the centre of an enlarged 30 x 20
    crop is heading 0 exactly, 20 px above it 90 (no half-pixel tilt)."""
    pytest.importorskip("gradio")
    from robcompose.crops.library import NewCrop
    from robcompose.workbench.views.align import display_scale, heading_from_click

    project = Project.open(tmp_path / "p")
    rgba = np.zeros((20, 30, 4), np.uint8)
    rgba[..., 3] = 255
    crop = NewCrop(rgba, "arrow", "a", "manual", "f.png", (0.0, 0.0, 30.0, 20.0), 0.0)
    (record,) = project.library().add([crop])
    s = display_scale(30, 20)
    cx, cy = 15.0 * s, 10.0 * s
    assert heading_from_click(record.id, cx + 20, cy, project) == pytest.approx(0.0, abs=1e-9)
    assert heading_from_click(record.id, cx, cy - 20, project) == pytest.approx(90.0, abs=1e-9)
