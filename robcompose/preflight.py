"""Pre-flight: every check of the files a recipe names, run before any output is written.

``generate``, ``preview`` and the workbench call :func:`check_recipe` alike, so a recipe
that previews also starts a run. The recipe models themselves (:mod:`robcompose.recipe`,
:mod:`robcompose.realism`) stay pure: they validate fields and read nothing.
"""

from __future__ import annotations

import math

import numpy as np

from robcompose.compose.assets import Assets, list_backgrounds, open_recipe_library
from robcompose.compose.camera import camera_geometry
from robcompose.compose.decoys import open_decoys
from robcompose.crops.library import INDEX_NAME
from robcompose.errors import InputError, LibraryError, RecipeError
from robcompose.images import read_header, read_image
from robcompose.recipe import Recipe


def check_recipe(recipe: Recipe) -> None:
    """All pre-run checks of ``recipe`` (paths resolved), in the order a user fixes them:
    library and backgrounds, realism assets, crop files, whether the robots can fit.
    Raises RecipeError / InputError / LibraryError naming the field or file."""
    check_library_and_backgrounds(recipe)
    check_realism_assets(recipe)
    check_crop_files(recipe)
    check_robots_fit(recipe)


def check_library_and_backgrounds(recipe: Recipe) -> None:
    """The library opens and has crops for every recipe type (and listed identity); each
    background source holds at least one readable image."""
    library = open_recipe_library(recipe)
    if len(library) == 0:
        raise RecipeError(f"crop library {library.root} has no crops", where="library")
    for type_name, spec in recipe.robot_types.items():
        crops = library.select(robot_type=type_name)
        if not crops:
            known = sorted({r.robot_type for r in library.records})
            raise RecipeError(
                f"no crops of this type in the library (it has: {', '.join(known)})",
                where=f"robot_types.{type_name}",
            )
        have = {r.identity for r in crops}
        for j, identity in enumerate(spec.identities or []):
            if identity not in have:
                raise RecipeError(
                    f"no crops of identity {identity!r} (library has: {', '.join(sorted(have))})",
                    where=f"robot_types.{type_name}.identities.{j}",
                )
    for i, source in enumerate(recipe.backgrounds):
        try:
            list_backgrounds(source.path, check=True)
        except InputError as exc:
            if exc.where is None:
                raise RecipeError(exc.message, where=f"backgrounds.{i}.path") from exc
            raise


def check_realism_assets(recipe: Recipe) -> None:
    """The files and cameras the realism options name: floor masks decode, decoy
    annotations parse (and yield decoys), homographies are invertible."""
    for i, source in enumerate(recipe.backgrounds):
        if source.floor_mask is not None:
            try:
                read_image(source.floor_mask)
            except InputError as exc:
                raise RecipeError(exc.message, where=f"backgrounds.{i}.floor_mask") from exc
        if source.camera is not None:
            camera_geometry(source.camera, (1, 1), where=f"backgrounds.{i}.camera")
    if recipe.decoys is not None:
        open_decoys(recipe.decoys, where="decoys")


def check_crop_files(recipe: Recipe) -> None:
    """Every crop the recipe may paste has its PNG, and the PNG stores alpha (its header
    only): an index line naming a missing or alpha-less file fails here, not in whichever
    image first draws that crop."""
    library = open_recipe_library(recipe)
    for type_name in recipe.robot_types:
        for record in library.select(robot_type=type_name):
            path = library.path_of(record)
            try:
                with path.open("rb") as f:
                    header = read_header(f.read(4096))
            except FileNotFoundError:
                raise LibraryError(
                    f"crop {record.id!r} of {library.root / INDEX_NAME} has no file", where=path
                ) from None
            except OSError as exc:
                raise LibraryError(f"cannot read crop: {exc.strerror}", where=path) from exc
            if header is not None and not header.alpha:
                raise LibraryError("crop is not an RGBA PNG (no alpha channel)", where=path)


def check_robots_fit(recipe: Recipe) -> None:
    """Refuse ``robots_per_image`` minimums that can never fit the frame.

    Visible pixels of different robots are disjoint, and every placed robot keeps at least
    ``v`` of its pixels visible (``min_visible_fraction``; without truncation also
    ``1 - max_occlusion``). The smallest robot has ``fill * size_min**2`` pixels, ``fill``
    the smallest mask-pixels / longest-side**2 over the type's crops. So ``min`` robots
    need at least ``min * v * that`` frame pixels (a necessary condition only)."""

    v = recipe.min_visible_fraction
    if not recipe.allow_truncation:
        v = max(v, 1.0 - recipe.max_occlusion)
    width, height = recipe.image_size
    lo = recipe.robots_per_image[0]
    # fill <= 1: when even full squares would fit, no crop needs to be read.
    if lo * v * min(t.size_px[0] for t in recipe.robot_types.values()) ** 2 <= width * height:
        return
    assets = Assets(recipe)
    smallest = math.inf
    for type_name, spec in recipe.robot_types.items():
        fill = math.inf
        for record in assets.library.select(robot_type=type_name):
            if spec.identities and record.identity not in spec.identities:
                continue
            crop = assets.crop(record.id)
            pixels = int(np.count_nonzero(crop.premultiplied[..., 3] > crop.alpha_threshold))
            fill = min(fill, pixels / max(record.width, record.height) ** 2)
        smallest = min(smallest, fill * spec.size_px[0] ** 2)
    need = lo * v * smallest
    if need > width * height:
        raise RecipeError(
            f"{recipe.robots_per_image[0]} robots per image need at least {need:.0f} visible "
            f"pixels, more than the {width}x{height} frame has (fewer robots or smaller sizes)",
            where="robots_per_image",
        )
