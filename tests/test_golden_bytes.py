"""Byte-for-byte regression of the two shipped recipes: every file ``generate`` writes for
``recipes/demo.yaml`` and ``recipes/realism.yaml`` against SHA-256 digests taken before the
structural refactors (tests/golden/recipe_bytes.json).

A change that alters output bytes on purpose (a new COCO field, a fixed bug) updates the
digests deliberately with ``python tests/test_golden_bytes.py --update`` and says so in its
commit message; a refactor must leave them as they are.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden" / "recipe_bytes.json"
RECIPES = ("demo", "realism")


def dataset_digests(root: Path) -> dict[str, str]:
    """SHA-256 of every file under ``root``, keyed by its POSIX path relative to ``root``."""
    return {
        p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _generate(name: str, out: Path) -> dict[str, str]:
    from robcompose.cli import main

    code = main(["generate", str(ROOT / "recipes" / f"{name}.yaml"), "--out", str(out),
                 "--workers", "1", "--no-progress"])  # fmt: skip
    assert code == 0
    return dataset_digests(out)


@pytest.mark.parametrize("name", RECIPES)
def test_shipped_recipe_bytes_match_golden(name: str, tmp_path: Path) -> None:
    expected = json.loads(GOLDEN.read_text())[name]
    got = _generate(name, tmp_path / name)
    assert sorted(got) == sorted(expected), "the set of written files changed"
    changed = [k for k in expected if got[k] != expected[k]]
    assert not changed, f"{len(changed)} files changed bytes, first: {changed[:5]}"


if __name__ == "__main__" and sys.argv[1:] == ["--update"]:
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        digests = {name: _generate(name, Path(tmp) / name) for name in RECIPES}
    GOLDEN.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    print(f"wrote {GOLDEN}")
