"""Placement context of one output frame: the floor region robots may stand on and the
camera model, both carried from the background source's pixels into the output frame by the
same cover-scale and window cut as the background itself.

Frames: output-frame pixels, pixel-corner frame (CONVENTIONS.md). A floor mask is any image
(non-zero = floor) framed like the source's images; it is resized to the covering
background (nearest) and cut with the same window. A camera's homography (floor cm ->
source px) is composed with that scale and cut (:func:`camera.window_transform`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.compose.assets import Assets, probe_image_size
from robcompose.compose.camera import Matrix, apply_homography, camera_geometry, window_transform
from robcompose.images import Image, read_image


@dataclass(frozen=True)
class FrameCamera:
    """The camera in output-frame pixels: ``h`` floor cm -> frame px, ``h_inv`` its inverse,
    ``nadir`` the frame point below the camera, ``height_cm`` the camera's height."""

    h: Matrix
    h_inv: Matrix
    nadir: tuple[float, float]
    height_cm: float


@dataclass(frozen=True)
class FrameContext:
    """``allowed``: flat indices (row-major, ``row * width + col``) of the frame pixels a
    robot's base may stand on, or None for anywhere; ``camera`` or None."""

    allowed: NDArray[np.int64] | None
    camera: FrameCamera | None


class FrameContexts:
    """Builds :class:`FrameContext` s for a recipe's sources; decoded masks are cached."""

    def __init__(self, assets: Assets) -> None:
        self.assets = assets
        self.sources = {b.name: b for b in assets.recipe.backgrounds}
        self._masks: dict[str, Image] = {}
        self._geometry: dict[tuple[str, int, int], tuple[Matrix, float, tuple[float, float]]] = {}
        self.used = any(b.floor_mask or b.camera for b in assets.recipe.backgrounds)

    def get(self, source: str, file_name: str, fx: float, fy: float) -> FrameContext | None:
        spec = self.sources[source]
        if spec.floor_mask is None and spec.camera is None:
            return None
        out_w, out_h = self.assets.recipe.image_size
        cover, _ = self.assets.background(source, file_name)
        ch, cw = cover.shape[:2]
        # The same window offsets as functional.window().
        ox, oy = round(fx * (cw - out_w)), round(fy * (ch - out_h))
        allowed = None
        if spec.floor_mask is not None:
            mask = self._masks.get(source)
            if mask is None:
                mask = read_image(spec.floor_mask, mode="gray")
                self._masks[source] = mask
            # Pixel-centre aligned (INTER_NEAREST samples off by half a source pixel).
            scaled = cv2.resize(mask, (cw, ch), interpolation=cv2.INTER_NEAREST_EXACT)
            allowed = np.flatnonzero(scaled[oy : oy + out_h, ox : ox + out_w].ravel())
        camera = None
        if spec.camera is not None:
            w0, h0 = probe_image_size(self.assets.background_path(source, file_name))
            key = (source, w0, h0)
            geometry = self._geometry.get(key)
            if geometry is None:
                i = list(self.sources).index(source)
                geometry = camera_geometry(spec.camera, (w0, h0), where=f"backgrounds.{i}.camera")
                self._geometry[key] = geometry
            h_src, height_cm, nadir_src = geometry
            a = window_transform(cw / w0, ch / h0, ox, oy)
            h_out = a @ h_src
            camera = FrameCamera(
                h_out,
                np.asarray(np.linalg.inv(h_out), np.float64),
                apply_homography(a, *nadir_src),
                height_cm,
            )
        return FrameContext(allowed, camera)


def draw_point(
    rng: np.random.Generator,
    allowed: NDArray[np.int64] | None,
    width: int,
    bounds: tuple[float, float, float, float],
) -> tuple[float, float] | None:
    """A random point: uniform in ``bounds`` ``(x_lo, x_hi, y_lo, y_hi)``, or, with an
    ``allowed`` pixel list, uniform over those pixels (then None if it falls outside
    ``bounds``, so the caller tries again)."""
    x_lo, x_hi, y_lo, y_hi = bounds
    if allowed is None:
        return float(rng.uniform(x_lo, x_hi)), float(rng.uniform(y_lo, y_hi))
    if allowed.size == 0:
        return None
    k = int(allowed[int(rng.integers(allowed.size))])
    u, v = rng.uniform(0.0, 1.0, size=2)
    x, y = k % width + float(u), k // width + float(v)
    if not (x_lo <= x <= x_hi and y_lo <= y <= y_hi):
        return None
    return x, y
