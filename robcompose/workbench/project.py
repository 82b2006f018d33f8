"""The workbench's project folder: everything the app makes lives on disk, nothing in memory.

Layout::

    PROJECT/
      uploads/<set>/<frame>.png   uploaded or copied frames, one folder per set
                                  (an empty-scene set, one set per recorded sequence)
      masks/<set>/<frame>.png     binary masks the croppers wrote (full frame size, 0/255)
      library/                    the crop library (robcompose.crops.library layout)
      recipes/<name>.yaml         recipes edited in the app
      previews/<name>.png         contact sheets rendered from recipes
      datasets/<name>/            datasets generated from recipes
      .cache/                     the web framework's temporary files (served, disposable)

Every name that comes from the browser passes :func:`safe_name`, and every path the app
serves or reads passes :meth:`Project.resolve`, so nothing outside the folder is reachable.
"""

from __future__ import annotations

import re
import shutil
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from robcompose.crops.library import CropLibrary
from robcompose.errors import InputError, RobcomposeError
from robcompose.images import IMAGE_SUFFIXES, read_image

SUBFOLDERS = ("uploads", "masks", "library", "recipes", "previews", "datasets", ".cache")
DEFAULT_MAX_UPLOAD_BYTES = 50 * 1024 * 1024
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")


def safe_name(name: str, *, what: str = "name") -> str:
    """Return ``name`` if it is one plain file or folder name, else raise :class:`InputError`.

    Allowed: letters, digits, ``.``, ``_``, ``-``; starting with a letter or digit; at most
    128 characters. So no separators, no ``..``, no hidden or absolute names.
    """
    if not _NAME.match(name) or ".." in name:
        raise InputError(
            "must be a plain name of letters, digits, '.', '_' or '-' (no folders, no '..')",
            where=f"{what} {name!r}",
        )
    return name


def clean_upload_name(filename: str) -> str:
    """The browser's file name reduced to a safe basename (``a b(1).PNG`` -> ``a_b_1_.png``).

    Only the last path component is kept, so a name such as ``../../x.png`` can at worst
    become ``x.png`` inside the target set; the suffix is lower-cased.
    """
    base = Path(filename.replace("\\", "/")).name
    stem, suffix = Path(base).stem, Path(base).suffix.lower()
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", stem).strip("._-") or "frame"
    return safe_name(f"{stem[:100]}{suffix}", what="upload")


@dataclass(frozen=True)
class Project:
    """A workbench project folder (created on first use). ``root`` is absolute."""

    root: Path
    max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES

    @classmethod
    def open(cls, root: str | Path, *, max_upload_bytes: int = DEFAULT_MAX_UPLOAD_BYTES) -> Project:
        """Open or create the project at ``root``; its sub-folders are created."""
        path = Path(root).expanduser().resolve()
        if path.exists() and not path.is_dir():
            raise InputError("project must be a folder", where=path)
        for sub in SUBFOLDERS:
            (path / sub).mkdir(parents=True, exist_ok=True)
        return cls(path, max_upload_bytes)

    # -- folders ---------------------------------------------------------------------------

    @property
    def uploads(self) -> Path:
        return self.root / "uploads"

    @property
    def masks(self) -> Path:
        return self.root / "masks"

    @property
    def library_dir(self) -> Path:
        return self.root / "library"

    @property
    def recipes(self) -> Path:
        return self.root / "recipes"

    @property
    def previews(self) -> Path:
        return self.root / "previews"

    @property
    def datasets(self) -> Path:
        return self.root / "datasets"

    @property
    def cache(self) -> Path:
        return self.root / ".cache"

    def library(self) -> CropLibrary:
        """The project's crop library, re-read from disk (other tools may have changed it)."""
        return CropLibrary.open(self.library_dir, create=True)

    def resolve(self, relative: str | Path) -> Path:
        """``root / relative`` if that stays inside the project, else :class:`InputError`."""
        target = (self.root / relative).resolve()
        if not target.is_relative_to(self.root):
            raise InputError("path is outside the project folder", where=str(relative))
        return target

    # -- frame sets ------------------------------------------------------------------------

    def frame_sets(self) -> list[str]:
        """Names of the sets under ``uploads/`` that hold at least one image, sorted."""
        return sorted(p.name for p in self.uploads.iterdir() if p.is_dir() and self.frames(p.name))

    def frames(self, set_name: str) -> list[Path]:
        """The image files of one set, sorted by name (the sequence order)."""
        folder = self.uploads / safe_name(set_name, what="frame set")
        if not folder.is_dir():
            return []
        return sorted(
            p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES
        )

    def import_frames(self, set_name: str, files: Iterable[str | Path]) -> list[Path]:
        """Copy uploaded files into ``uploads/<set_name>/`` after checking each one.

        Each file must be under the size limit and decode as an image (checked with
        :func:`robcompose.images.read_image`, which also catches truncated files). All files
        are checked before any is copied, so a bad one leaves the set unchanged. Existing
        frames are never overwritten: a clashing name raises :class:`InputError`.
        """
        folder = self.uploads / safe_name(set_name, what="frame set")
        sources = [Path(f) for f in files]
        if not sources:
            raise InputError("no files given", where=f"frame set {set_name!r}")
        names: list[str] = []
        for src in sources:
            name = clean_upload_name(src.name)
            if Path(name).suffix not in IMAGE_SUFFIXES:
                raise InputError(
                    f"not an image file (expected one of {', '.join(IMAGE_SUFFIXES)})",
                    where=src.name,
                )
            size = src.stat().st_size if src.is_file() else -1
            if size > self.max_upload_bytes:
                raise InputError(
                    f"file is {size} bytes, over the upload limit of {self.max_upload_bytes}",
                    where=src.name,
                )
            try:
                read_image(src, opaque=True, recording=True)
            except RobcomposeError as exc:  # name the file as the user knows it, not its
                raise InputError(exc.message, where=src.name) from None  # upload-folder path
            if name in names or (folder / name).exists():
                raise InputError("a frame of this name is already in the set", where=name)
            names.append(name)
        folder.mkdir(parents=True, exist_ok=True)
        targets = []
        for src, name in zip(sources, names, strict=True):
            target = folder / name
            shutil.copyfile(src, target)
            targets.append(target)
        return targets

    # -- recipes and previews --------------------------------------------------------------

    def recipe_names(self) -> list[str]:
        """Stems of ``recipes/*.yaml``, sorted."""
        return sorted(p.stem for p in self.recipes.glob("*.yaml") if p.is_file())

    def recipe_path(self, name: str) -> Path:
        return self.recipes / f"{safe_name(name, what='recipe')}.yaml"

    def mask_dir(self, set_name: str) -> Path:
        return self.masks / safe_name(set_name, what="frame set")

    def relative(self, path: Path) -> str:
        """``path`` relative to the project root, with '/' separators (for records, UI)."""
        return path.resolve().relative_to(self.root).as_posix()
