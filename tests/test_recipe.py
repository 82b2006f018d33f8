"""Recipe validation: field paths in one-line errors, asset checks before any work, the
schema command; bad input through the CLI exits 1 and writes nothing."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from composekit import base_recipe, make_library, write_recipe

from robcompose.cli import main
from robcompose.errors import RecipeError
from robcompose.recipe import Recipe, load_recipe, parse_recipe


def _cli(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_valid_recipe_resolves_paths(tmp_path: Path) -> None:
    path = write_recipe(tmp_path, base_recipe(tmp_path))
    recipe = load_recipe(path)
    assert Path(recipe.library) == (tmp_path / "lib").resolve()
    assert Path(recipe.backgrounds[1].path) == (tmp_path / "bg_noise").resolve()
    assert recipe.exports == ["coco"]
    assert recipe.robots_per_image == (1, 3)


@pytest.mark.parametrize(
    ("change", "where", "text"),
    [
        ({"colour": "red"}, "colour", "unknown key"),
        ({"robot_types": {"arrow": {"size_px": [-5, 10]}}}, "robot_types.arrow.size_px.0", ""),
        ({"robot_types": {"arrow": {"size_px": [30, 10]}}}, "robot_types.arrow.size_px", "min"),
        ({"robot_types": {"arrow": {"size_px": [30, 200]}}}, "robot_types.arrow.size_px", "frame"),
        (
            {"robot_types": {"arrow": {"size_px": [30, 40], "speed": 2}}},
            "robot_types.arrow.speed",
            "unknown",
        ),
        ({"splits": {"train": 0.5, "val": 0.2}}, "splits", "sum to 1"),
        ({"robots_per_image": [0, 2]}, "robots_per_image.0", ""),
        ({"image_size": [160]}, "image_size.1", ""),
        ({"exports": ["coco", "nope"]}, "exports.1", "unknown export format"),
        ({"exports": ["nope"]}, "exports.0", "valid: coco"),
        ({"export_options": {"coco": {"x": 1}}}, "export_options.coco.x", "unknown key"),
        (
            {"exports": ["stage2"], "export_options": {"stage2": {"size": -3}}},
            "export_options.stage2.size",
            "greater than 0",
        ),
        ({"export_options": {"stage2": {}}}, "export_options.stage2", "not in exports"),
        ({"jpeg_quality": 101}, "jpeg_quality", ""),
        ({"max_occlusion": 1.5}, "max_occlusion", ""),
    ],
)
def test_field_errors_name_their_path(
    tmp_path: Path, change: dict[str, Any], where: str, text: str
) -> None:
    data = base_recipe(tmp_path)
    data.update(change)
    with pytest.raises(RecipeError) as info:
        parse_recipe(data)
    assert info.value.where == where
    assert text in info.value.message
    assert "\n" not in str(info.value)


def test_missing_required_key(tmp_path: Path) -> None:
    data = base_recipe(tmp_path)
    del data["library"]
    with pytest.raises(RecipeError, match="library: required key is missing"):
        parse_recipe(data)


def _bad_assets(tmp: Path, case: str) -> tuple[dict[str, Any], str]:
    """A recipe with one bad asset and the text its error must contain."""
    data = base_recipe(tmp)
    if case == "empty-library":
        make_library(tmp / "empty", {})
        data["library"] = "empty"
        return data, "library: crop library"
    if case == "missing-library":
        data["library"] = "nowhere"
        return data, "nowhere"
    if case == "type-without-crops":
        data["robot_types"]["wheel"] = {"size_px": [10, 20]}
        return data, "robot_types.wheel: no crops of this type"
    if case == "unknown-identity":
        data["robot_types"]["arrow"]["identities"] = ["a", "q"]
        return data, "robot_types.arrow.identities.1"
    if case == "unreadable-background":
        good = (tmp / "bg_noise" / "bg_1.png").read_bytes()
        (tmp / "bg_noise" / "bg_1.png").write_bytes(good[: len(good) // 2])
        return data, "bg_1.png: image file is truncated"
    if case == "empty-background-folder":
        (tmp / "bg_empty").mkdir()
        data["backgrounds"][0]["path"] = "bg_empty"
        return data, "bg_empty: background folder holds no image files"
    if case == "missing-background":
        data["backgrounds"][1]["path"] = "bg_gone"
        return data, "bg_gone: background folder or file not found"
    if case == "not-yaml":
        return data, "cannot read YAML"
    raise AssertionError(case)


BAD_ASSETS = [
    "empty-library",
    "missing-library",
    "type-without-crops",
    "unknown-identity",
    "unreadable-background",
    "empty-background-folder",
    "missing-background",
    "not-yaml",
]


@pytest.mark.parametrize("case", BAD_ASSETS)
def test_bad_assets_through_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], case: str
) -> None:
    data, text = _bad_assets(tmp_path, case)
    path = write_recipe(tmp_path, data)
    if case == "not-yaml":
        path.write_text("seed: [1,\n  count: ]: :")
    out = tmp_path / "out" / "ds"
    code, _, stderr = _cli(capsys, "generate", str(path), "--out", str(out), "--workers", "1")
    assert code == 1
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    assert text in lines[0]
    assert "Traceback" not in stderr
    # Nothing written: no dataset, no temporary sibling.
    assert not out.exists()
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.parametrize(
    ("change", "text"),
    [
        ({"colour": "red"}, "error: colour: unknown key"),
        ({"robot_types": {"arrow": {"size_px": [-5, 10]}}}, "error: robot_types.arrow.size_px.0: "),
        ({"robot_types": {"arrow": {"size_px": [30, 500]}}}, "error: robot_types.arrow.size_px: "),
    ],
)
def test_bad_fields_through_cli(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], change: dict[str, Any], text: str
) -> None:
    data = base_recipe(tmp_path)
    data.update(change)
    path = write_recipe(tmp_path, data)
    out = tmp_path / "ds"
    code, _, stderr = _cli(capsys, "generate", str(path), "--out", str(out))
    assert code == 1
    assert stderr.count("\n") == 1
    assert stderr.startswith(text)
    assert not out.exists()


def test_missing_recipe_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, stderr = _cli(capsys, "generate", str(tmp_path / "none.yaml"))
    assert code == 1
    assert "none.yaml: recipe file not found" in stderr


def test_schema_command(capsys: pytest.CaptureFixture[str]) -> None:
    code, stdout, _ = _cli(capsys, "recipe", "schema")
    assert code == 0
    schema = json.loads(stdout)
    assert schema["additionalProperties"] is False
    for key in ("seed", "count", "image_size", "library", "backgrounds", "robot_types", "splits"):
        assert key in schema["properties"]
    assert schema == Recipe.model_json_schema()


def test_demo_recipe_validates() -> None:
    recipe = load_recipe(Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml")
    assert recipe.library == "builtin:demo/crops"
    assert recipe.count == 100


@pytest.mark.parametrize(
    ("change", "where"),
    [
        ({"shadows": {"blur": [0.1, float("inf")]}}, "shadows.blur.1"),
        ({"blending": {"feather_px": [1.0, float("nan")]}}, "blending.feather_px.1"),
        (
            {"robot_types": {"arrow": {"size_px": [10, float("inf")]}}},
            "robot_types.arrow.size_px.1",
        ),
    ],
)
def test_infinity_and_nan_are_refused_in_every_recipe_model(
    tmp_path: Path, change: dict[str, Any], where: str
) -> None:
    """Realism models share the recipe's base model: ``.inf`` in a range is a field error
    (before the shared base, ``shadows.blur: [0.1, .inf]`` passed and generate crashed)."""
    data = base_recipe(tmp_path)
    data.update(change)
    with pytest.raises(RecipeError) as info:
        parse_recipe(data)
    assert info.value.where == where
