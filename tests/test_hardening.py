"""Issue 17's findings, each as a test that failed before its fix: ``--overwrite`` never
deletes a folder that is not a dataset, an export failing at the end keeps the rendered run
(and ``robcompose export --options`` retries it), a failed export swap keeps the old export,
and OS errors on user paths are one line."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from composekit import base_recipe, write_recipe

from robcompose.cli import main
from robcompose.dataset import annotation_file, read_manifest


def _cli(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def test_overwrite_refuses_a_folder_that_is_not_a_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = write_recipe(tmp_path, base_recipe(tmp_path, count=4))
    out = tmp_path / "thesis"
    out.mkdir()
    (out / "thesis.tex").write_text("\\documentclass{article}")
    code, err = _cli(capsys, "generate", recipe, "--out", out, "--overwrite", "--no-progress")
    assert code == 1
    assert err.count("\n") == 1
    assert "not a robcompose dataset" in err
    assert str(out) in err
    assert (out / "thesis.tex").read_text() == "\\documentclass{article}"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_overwrite_still_replaces_a_dataset(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = write_recipe(tmp_path, base_recipe(tmp_path, count=4))
    out = tmp_path / "ds"
    assert _cli(capsys, "generate", recipe, "--out", out, "--no-progress")[0] == 0
    first = read_manifest(out)["counts"]
    code, _ = _cli(
        capsys, "generate", recipe, "--out", out, "--overwrite", "--count", "6", "--no-progress"
    )
    assert code == 0
    assert read_manifest(out)["counts"]["images"] == 6 != first["images"]


def test_stage2_quota_failure_keeps_the_run_and_export_retries(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    impossible = {"stage2": {"size": 24, "crops_per_identity": {"train": 10_000}}}
    recipe = write_recipe(
        tmp_path,
        base_recipe(tmp_path, count=8, exports=["coco", "stage2"], export_options=impossible),
    )
    out = tmp_path / "ds"
    code, err = _cli(capsys, "generate", recipe, "--out", out, "--no-progress")
    assert code == 1
    assert err.count("\n") == 1
    assert "export_options.stage2" in err
    assert "robcompose export" in err
    # The rendered run is all there, only the failed export is left out.
    assert len(list((out / "images").rglob("*.png"))) == 8
    assert json.loads(annotation_file(out, "train").read_text())["images"]
    assert not (out / "stage2").exists()
    assert not list(tmp_path.glob(".*partial"))
    # Retry with corrected options from a file (the fixed recipe, or a bare mapping).
    fixed = tmp_path / "fixed.yaml"
    fixed.write_text("stage2: {size: 24}\n")  # no quota: every visible instance
    code, err = _cli(capsys, "export", out, "--format", "stage2", "--options", fixed)
    assert code == 0, err
    assert (out / "stage2").is_dir()
    assert list((out / "stage2").glob("*/train/index.jsonl"))


def test_export_options_file_errors_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = write_recipe(tmp_path, base_recipe(tmp_path, count=4))
    out = tmp_path / "ds"
    assert _cli(capsys, "generate", recipe, "--out", out, "--no-progress")[0] == 0
    bad = tmp_path / "bad.yaml"
    bad.write_text("- a list\n")
    code, err = _cli(capsys, "export", out, "--format", "yolo", "--options", bad)
    assert code == 1
    assert err.count("\n") == 1
    assert str(bad) in err
    code, err = _cli(capsys, "export", out, "--format", "yolo", "--options", tmp_path / "no.yaml")
    assert code == 1
    assert err.count("\n") == 1
    assert "not found" in err
    assert not (out / "yolo").exists()


def test_failed_swap_keeps_the_old_export(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    recipe = write_recipe(tmp_path, base_recipe(tmp_path, count=4, exports=["coco", "yolo"]))
    out = tmp_path / "ds"
    assert _cli(capsys, "generate", recipe, "--out", out, "--no-progress")[0] == 0
    before = sorted(str(p.relative_to(out)) for p in (out / "yolo").rglob("*"))
    real_rename = Path.rename

    def rename(self: Path, target: str | Path) -> Path:
        if Path(target) == out / "yolo" and self.name == "yolo":
            raise OSError(28, "No space left on device")
        return real_rename(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    code, err = _cli(capsys, "export", out, "--format", "yolo", "--overwrite")
    assert code == 1
    assert err.count("\n") == 1
    assert sorted(str(p.relative_to(out)) for p in (out / "yolo").rglob("*")) == before


def test_os_errors_on_user_paths_are_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    recipe = write_recipe(tmp_path, base_recipe(tmp_path, count=2))
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    code, err = _cli(capsys, "preview", recipe, "--count", "1", "--out", afile / "sheet.png")
    assert code == 1
    assert err.count("\n") == 1
    assert err.startswith("error: ")
    assert "afile" in err
    assert "Traceback" not in err
