"""The compositor's inputs, opened once per process: crop library, background lists and the
decoded-pixel caches (crops premultiplied; backgrounds decoded at output size, in an LRU
within a byte budget)."""

from __future__ import annotations

import math
import os
from array import array
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from itertools import accumulate
from pathlib import Path
from typing import TYPE_CHECKING, overload

import cv2
import numpy as np

from robcompose.compose.blend import CropColour, crop_colour
from robcompose.compose.functional import premultiply, resize_cover, window
from robcompose.crops.library import CropLibrary, load_library
from robcompose.errors import InputError
from robcompose.images import (
    IMAGE_SUFFIXES,
    Image,
    check_pixel_limit,
    is_truncated,
    read_header,
    read_image,
)
from robcompose.recipe import BUILTIN_PREFIX, Recipe
from robcompose.records import CropRecord

if TYPE_CHECKING:
    from robcompose.compose.decoys import DecoySet

DEFAULT_MASK_THRESHOLD = 0.5
"""Alpha (0..1) above which a crop pixel belongs to the robot when its record has none."""
BACKGROUND_CACHE_BYTES = 256 * 2**20
"""Per-process budget of decoded backgrounds kept for reuse (the recipe's
``background_cache_mb`` default)."""


def resolve_asset(value: str) -> Path:
    """A recipe path: ``builtin:demo/...`` -> the demo cache (rendered on first use)."""
    if value.startswith(BUILTIN_PREFIX):
        from robcompose.demo import builtin_path

        return builtin_path(value[len(BUILTIN_PREFIX) :])
    return Path(value)


def open_recipe_library(recipe: Recipe) -> CropLibrary:
    return load_library(resolve_asset(recipe.library))


class BackgroundFiles(Sequence[Path]):
    """The image files of one background source, sorted by name, stored compactly: the
    names' UTF-8 bytes in one buffer plus their offsets (about name length + 8 bytes per
    file, not a ``Path`` object of several hundred bytes each), so a source of a million
    files costs tens of MB per worker. ``files[i]`` is a ``Path``."""

    def __init__(self, folder: Path, names: Sequence[str]) -> None:
        self.folder = folder
        encoded = [n.encode("utf-8") for n in names]
        self._blob = b"".join(encoded)
        self._ends = array("q", accumulate(len(e) for e in encoded))

    def __len__(self) -> int:
        return len(self._ends)

    def name(self, i: int) -> str:
        start = self._ends[i - 1] if i > 0 else 0
        return self._blob[start : self._ends[i]].decode("utf-8")

    @overload
    def __getitem__(self, i: int) -> Path: ...
    @overload
    def __getitem__(self, i: slice) -> list[Path]: ...
    def __getitem__(self, i: int | slice) -> Path | list[Path]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        return self.folder / self.name(i)

    def index_of(self, name: str) -> int | None:
        """Position of the file called ``name`` (binary search), None if absent."""
        lo, hi = 0, len(self)
        while lo < hi:
            mid = (lo + hi) // 2
            if self.name(mid) < name:
                lo = mid + 1
            else:
                hi = mid
        return lo if lo < len(self) and self.name(lo) == name else None


def list_backgrounds(path: str, *, check: bool = False) -> BackgroundFiles:
    """Image files of a background source (a folder, non-recursive, sorted by name; or one
    file), listed with ``os.scandir`` (no per-file ``stat``). With ``check``, each file's
    header and end marker are verified (cheap, no full decode), so a broken file fails
    before any work starts. Raises InputError naming it."""
    p = resolve_asset(path)
    if p.is_file():
        files = BackgroundFiles(p.parent, [p.name])
    elif p.is_dir():
        try:
            with os.scandir(p) as entries:
                names = sorted(
                    e.name
                    for e in entries
                    if os.path.splitext(e.name)[1].lower() in IMAGE_SUFFIXES
                    and not e.name.startswith(".")
                    and e.is_file()
                )
        except OSError as exc:
            raise InputError(f"cannot list background folder: {exc.strerror}", where=p) from exc
        if not names:
            raise InputError("background folder holds no image files", where=p)
        files = BackgroundFiles(p, names)
        del names
    else:
        raise InputError("background folder or file not found", where=p)
    if check:
        for f in files:
            probe_image_size(f)
    return files


def list_recipe_backgrounds(recipe: Recipe) -> dict[str, BackgroundFiles]:
    """Every background source of ``recipe``: name -> its files."""
    return {b.name: list_backgrounds(b.path) for b in recipe.backgrounds}


def probe_image_size(path: Path) -> tuple[int, int]:
    """``(width, height)`` of a background image from its header (Pillow), checking a
    JPEG/PNG is complete (by content, whatever its name), within
    :data:`~robcompose.images.MAX_IMAGE_PIXELS` and opaque (a PNG with alpha is decoded to
    check it has no transparent pixel). Other formats are decoded in full. Raises
    InputError naming the file."""
    try:
        with path.open("rb") as f:
            head = f.read(1 << 16)
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 64))
            tail = f.read()
    except OSError as exc:
        raise InputError(f"cannot read image: {exc.strerror}", where=path) from exc
    header = read_header(head)
    check_pixel_limit(header, path)
    if is_truncated(head, tail):
        raise InputError("image file is truncated", where=path)
    if header is not None and header.alpha:
        read_image(path, opaque=True)  # only transparent pixels are refused: decode to see
    if (
        header is None
        or header.format not in ("PNG", "JPEG")
        or min(header.width, header.height) <= 0
    ):
        # No end marker to check (BMP, TIFF, WebP) or no header: decode to know it is whole.
        image = read_image(path, opaque=True)
        return image.shape[1], image.shape[0]
    return header.width, header.height


@dataclass
class CacheStats:
    """What a background cache did: lookups that found the decoded background (``hits``)
    or decoded it (``misses``), and the most bytes it held at once (``peak_bytes``)."""

    hits: int = 0
    misses: int = 0
    peak_bytes: int = 0

    def merge(self, other: CacheStats) -> None:
        """Add another worker's counts; the peak is the largest worker's (each worker has
        its own cache)."""
        self.hits += other.hits
        self.misses += other.misses
        self.peak_bytes = max(self.peak_bytes, other.peak_bytes)

    @property
    def hit_rate(self) -> float | None:
        lookups = self.hits + self.misses
        return self.hits / lookups if lookups else None


@dataclass(frozen=True)
class PreparedCrop:
    """A library crop ready to paste: premultiplied BGRA and its boolean-mask threshold."""

    record: CropRecord
    premultiplied: Image
    alpha_threshold: int  # mask = alpha > alpha_threshold (0..255)

    @cached_property
    def colour(self) -> CropColour | None:
        """Colour statistics of its opaque pixels (colour matching and jitter), once."""
        return crop_colour(self.premultiplied)


class Assets:
    """Everything rendering reads, opened once per process from a recipe."""

    def __init__(
        self,
        recipe: Recipe,
        *,
        background_budget: int | None = None,
        backgrounds: Mapping[str, BackgroundFiles] | None = None,
    ):
        """``background_budget``: bytes of decoded backgrounds kept (default the recipe's
        ``background_cache_mb``). ``backgrounds``: the sources' file lists when already
        listed (an executor lists them once and ships them to its workers); else each
        source is listed here."""
        self.recipe = recipe
        self.library = open_recipe_library(recipe)
        self.backgrounds = (
            dict(backgrounds) if backgrounds is not None else list_recipe_backgrounds(recipe)
        )
        self._crops: dict[str, PreparedCrop] = {}
        self._bg_cache: OrderedDict[tuple[str, str], Image] = OrderedDict()
        self._bg_bytes = 0
        self._bg_budget = (
            int(recipe.background_cache_mb * 2**20)
            if background_budget is None
            else background_budget
        )
        self.cache_stats = CacheStats()
        self.decoys: DecoySet | None = None
        if recipe.decoys is not None:
            from robcompose.compose.decoys import open_decoys

            self.decoys = open_decoys(recipe.decoys)

    def crop(self, crop_id: str) -> PreparedCrop:
        got = self._crops.get(crop_id)
        if got is None:
            record = self.library.get(crop_id)
            bgra = self.library.load_rgba(record)
            threshold = (
                DEFAULT_MASK_THRESHOLD if record.mask_threshold is None else record.mask_threshold
            )
            # Visible means alpha / 255 > threshold, i.e. alpha > floor(255 * threshold) in
            # uint8 (round() would take 0.5 -> 128 and drop pixels of alpha 128/255 > 0.5).
            got = PreparedCrop(record, premultiply(bgra), math.floor(threshold * 255))
            self._crops[crop_id] = got
        return got

    def background_path(self, source: str, file_name: str) -> Path:
        files = self.backgrounds.get(source)
        at = None if files is None else files.index_of(file_name)
        if files is None or at is None:
            raise InputError(f"no background {file_name!r} in source {source!r}")
        return files[at]

    def background(self, source: str, file_name: str) -> tuple[Image, bool]:
        """The background scaled to cover the output size (BGR uint8), and whether it is
        shared (kept in the LRU cache, so read-only) or the caller's own. Backgrounds are
        decoded once and kept while they fit the byte budget."""
        key = (source, file_name)
        hit = self._bg_cache.get(key)
        if hit is not None:
            self._bg_cache.move_to_end(key)
            self.cache_stats.hits += 1
            return hit, True
        self.cache_stats.misses += 1
        out_w, out_h = self.recipe.image_size
        image = resize_cover(
            decode_for_size(self.background_path(source, file_name), out_w, out_h), out_w, out_h
        )
        if image.nbytes > self._bg_budget:
            return image, False
        self._bg_cache[key] = image
        self._bg_bytes += image.nbytes
        while self._bg_bytes > self._bg_budget:
            _, old = self._bg_cache.popitem(last=False)
            self._bg_bytes -= old.nbytes
        self.cache_stats.peak_bytes = max(self.cache_stats.peak_bytes, self._bg_bytes)
        return image, True

    def preload(self, count: int) -> None:
        """Decode ahead what every worker of a ``count``-image run would decode for itself:
        each crop the recipe's types may draw, when there are no more of them than robots
        in the run, and every background file, when the sources hold no more files than
        ``count`` and their frames fit the cache budget. A parent calls it before forking
        its workers, which then share these pixels copy-on-write (the lookups made here
        are not counted in :attr:`cache_stats`)."""
        r = self.recipe
        records = [
            rec
            for t, spec in r.robot_types.items()
            for rec in self.library.select(robot_type=t)
            if not spec.identities or rec.identity in spec.identities
        ]
        if len(records) <= count * max(1, r.robots_per_image[0]):
            for rec in records:
                self.crop(rec.id)
        out_w, out_h = r.image_size
        files = [(s, f) for s, fs in self.backgrounds.items() for f in range(len(fs))]
        if not files or len(files) > count or len(files) * out_w * out_h * 3 > self._bg_budget:
            return
        for source, i in files:
            self.background(source, self.backgrounds[source].name(i))
        self.cache_stats = CacheStats(peak_bytes=self._bg_bytes)

    def background_frame(self, source: str, file_name: str, fx: float, fy: float) -> Image:
        """A fresh ``image_size`` frame (BGR uint8) cut from the background at window
        position ``fx``, ``fy`` in [0, 1]; safe to draw on."""
        return self.frame_for(source, file_name, fx, fy)[0]

    def frame_for(
        self, source: str, file_name: str, fx: float, fy: float, *, borrow: bool = False
    ) -> tuple[Image, bool]:
        """As :meth:`background_frame`; with ``borrow``, a cached background of exactly the
        output size is returned itself, not copied. Returns ``(frame, borrowed)``: when
        ``borrowed`` the frame is the cache's own array, which the caller must give back
        unchanged (see :class:`robcompose.compose.render.InPlace`)."""
        out_w, out_h = self.recipe.image_size
        image, shared = self.background(source, file_name)
        if image.shape[:2] == (out_h, out_w) and (borrow or not shared):
            return image, shared  # the cache's own (borrowed), or decoded for this frame alone
        return window(image, fx, fy, out_w, out_h), False


_REDUCED = ((8, cv2.IMREAD_REDUCED_COLOR_8), (4, cv2.IMREAD_REDUCED_COLOR_4))
_REDUCED_2 = ((2, cv2.IMREAD_REDUCED_COLOR_2),)


def decode_for_size(path: Path, out_w: int, out_h: int) -> Image:
    """Decode an image as BGR, using JPEG DCT-domain downscaling (1/2, 1/4, 1/8) when the
    source is at least that much larger than needed to cover ``out_w`` x ``out_h``."""
    if path.suffix.lower() in (".jpg", ".jpeg"):
        w, h = probe_image_size(path)
        need = max(out_w / w, out_h / h)  # cover scale from the full-size source
        for factor, flag in (*_REDUCED, *_REDUCED_2):
            if need * factor <= 1.0:
                data = np.fromfile(str(path), dtype=np.uint8)
                image = cv2.imdecode(data, flag)
                if image is None:
                    raise InputError("cannot decode image", where=path)
                return np.ascontiguousarray(image)
    return read_image(path, opaque=True)
