"""Property: any recipe either generates or is refused with one line naming the field (or
file) at fault, exit code 1, no traceback, and no partial folder left that would block the
next run. Hypothesis mutates one or two fields of a small valid recipe with hostile values
(wrong types, NaN and infinities, negative and empty values, unknown keys)."""

from __future__ import annotations

import contextlib
import io
import math
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest
from composekit import base_recipe, write_recipe
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from robcompose.cli import main
from robcompose.recipe import Recipe

# Cheap values only: counts and sizes stay small, so a recipe that is accepted runs quickly.
SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-3, 90),
    st.sampled_from([math.nan, math.inf, -math.inf, -0.5, 0.0, 0.3, 1.0, 1.5]),
    st.text(alphabet="ab/.-_ 1", max_size=5),
)
VALUES = st.one_of(
    SCALARS,
    st.lists(SCALARS, max_size=3),
    st.dictionaries(
        st.sampled_from(["blur", "weight", "x", "path", "size_px"]), SCALARS, max_size=2
    ),
)
# Where a value goes: top-level keys (every field of the model, realism included, and one
# unknown), and nested places users edit by hand.
TOP = [*Recipe.model_fields, "colour"]
NESTED = [
    ("robot_types", "arrow", "size_px"),
    ("robot_types", "disc"),
    ("backgrounds", 0, "weight"),
    ("backgrounds", 0, "path"),
    ("backgrounds", 1, "name"),
    ("splits", "train"),
    ("shadows", "blur"),
    ("blending", "feather_px"),
]
PLACES = st.one_of(st.sampled_from(TOP).map(lambda k: (k,)), st.sampled_from(NESTED))
ERROR_LINE = re.compile(r"^error: (?P<where>[^:]+): .+\n$")


@pytest.fixture(scope="module")
def assets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("assets")
    base_recipe(root)  # makes lib/, bg_black/, bg_noise/ once
    return root


def _set(data: dict[str, Any], place: tuple[Any, ...], value: Any) -> None:
    node: Any = data
    for key in place[:-1]:
        if isinstance(node, dict):
            node = node.setdefault(key, {})
        elif isinstance(node, list) and isinstance(key, int) and key < len(node):
            node = node[key]
        else:
            return
        if not isinstance(node, (dict, list)):
            return
    last = place[-1]
    in_list = isinstance(node, list) and isinstance(last, int) and last < len(node)
    if isinstance(node, dict) or in_list:
        node[last] = value


@settings(
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(edits=st.lists(st.tuples(PLACES, VALUES), min_size=1, max_size=2))
# Found by this test: the recipe's ``seed: null`` was reported as the flag ``--seed``.
@example(edits=[(("seed",), None)])
@example(edits=[(("shadows",), {"blur": [0.1, math.inf]})])
@example(edits=[(("count",), 0), (("splits", "train"), math.nan)])
def test_any_recipe_runs_or_names_its_field(
    assets: Path, edits: list[tuple[tuple[Any, ...], Any]]
) -> None:
    data = base_recipe(assets, count=2, image_size=[96, 72])
    data["library"] = str(assets / "lib")
    for b in data["backgrounds"]:
        b["path"] = str(assets / b["path"])
    for place, value in edits:
        _set(data, place, value)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        recipe = write_recipe(work, data)
        out = work / "ds"
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            code = main(
                ["generate", str(recipe), "--out", str(out), "--count", "2", "--workers", "1",
                 "--no-progress"]
            )  # fmt: skip
        message = err.getvalue()
        left = sorted(p.name for p in work.iterdir())
        if code == 0:
            assert (out / "manifest.json").is_file()
            assert left == ["ds", "recipe.yaml"]
            return
        assert code == 1, message
        assert "Traceback" not in message
        match = ERROR_LINE.match(message)
        assert match, message
        where = match["where"]
        # A recipe field (its first segment is a key of the recipe or one the user typed),
        # or a file the recipe names.
        first = where.split(".")[0].split("[")[0]
        typed = {str(place[0]) for place, _ in edits}
        assert first in Recipe.model_fields or first in typed or "/" in where, message
        # Nothing half-written: no dataset, no partial run that blocks the next one.
        assert left == ["recipe.yaml"], (message, left)
