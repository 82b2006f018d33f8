"""The camera model of perspective-aware placement: a floor homography plus the camera
height. Pure numpy; no randomness.

Frames: image points are pixels in the pixel-corner frame of CONVENTIONS.md (of the
background source, or of the output frame after :func:`window_transform`); floor points are
centimetres ``(X, Y)`` in the floor frame the user marked. ``H`` maps floor -> image
(homogeneous, 3x3). A point at height ``z`` cm over floor point ``F`` lies on the camera ray
that meets the floor at ``F' = foot + (F - foot) * k``, ``foot`` the floor point below the
camera and ``k = height_cm / (height_cm - z)`` (similar triangles along the vertical), so it
appears at ``H(F')``, and a small object there ``k`` times larger than ``H``'s local scale at
``F'``: exact for any pinhole camera, tilted or not, given the nadir.

A robot's crop is its top, a plane at height ``z``: it is pasted through that plane's
homography (:func:`top_plane_warp`), foreshortened as the camera sees it. Its floor heading is
the direction of its front on the floor: the image heading vector (CONVENTIONS.md) at the
crop's centre mapped back by the Jacobian of ``H^-1`` there (the top plane's directions are
the floor's), as degrees from floor +X towards floor +Y, in [0, 360).

Fitting ``H`` to marked points is :mod:`robcompose.compose.calibration`'s.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.compose.calibration import CalibrationError, homography_from_points
from robcompose.errors import RecipeError
from robcompose.geometry import (
    heading_to_vector,
    homography_jacobian,
    homography_points,
    normalize_heading,
)
from robcompose.realism import CameraSpec

Matrix = NDArray[np.float64]


def camera_homography(spec: CameraSpec, *, where: str) -> Matrix:
    """The spec's floor -> image homography; RecipeError naming ``where`` if unusable."""
    if spec.points is not None:
        try:
            return homography_from_points([p[0] for p in spec.points], [p[1] for p in spec.points])
        except CalibrationError as exc:
            raise RecipeError(exc.message, where=f"{where}.points") from None
    assert spec.homography is not None  # the model checks one of them is given
    h = np.asarray(spec.homography, np.float64)
    if not np.all(np.isfinite(h)) or abs(np.linalg.det(h)) < 1e-12:
        raise RecipeError("homography is not invertible", where=f"{where}.homography")
    return h


def posed_camera(
    k: Matrix, rvec: Sequence[float], tvec_cm: Sequence[float]
) -> tuple[Matrix, float, tuple[float, float]]:
    """From intrinsics ``k`` (3x3) and the floor's pose (``x_cam = R X_floor + t``, floor
    points ``(X, Y, 0)`` cm): ``(H floor cm -> image px, camera height cm, nadir px)``.
    ``H = K [r1 r2 t]``; the camera centre is ``C = -R^T t`` and its nadir ``H(C_x, C_y)``.
    Raises ValueError for a camera on the floor plane."""
    r, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    t = np.asarray(tvec_cm, np.float64).reshape(3)
    h = k @ np.column_stack([r[:, 0], r[:, 1], t])
    centre = -r.T @ t
    if abs(centre[2]) < 1e-9 or abs(np.linalg.det(h)) < 1e-12:
        raise ValueError("the camera lies on the floor plane")
    h = h / h[2, 2]
    return h, float(abs(centre[2])), apply_homography(h, float(centre[0]), float(centre[1]))


def camera_geometry(
    spec: CameraSpec, image_size: tuple[int, int], *, where: str
) -> tuple[Matrix, float, tuple[float, float]]:
    """``(H floor cm -> source px, camera height cm, nadir px)`` of a camera spec over source
    images of ``image_size`` (w, h; the default nadir is their centre). RecipeError naming
    ``where`` if unusable."""
    if spec.intrinsics is not None and spec.floor_pose is not None:
        i = spec.intrinsics
        k = np.array([[i.fx, 0.0, i.cx], [0.0, i.fy, i.cy], [0.0, 0.0, 1.0]])
        try:
            return posed_camera(k, spec.floor_pose.rvec, spec.floor_pose.tvec_cm)
        except ValueError as exc:
            raise RecipeError(str(exc), where=f"{where}.floor_pose") from None
    h = camera_homography(spec, where=where)
    assert spec.height_cm is not None  # the model requires it without a pose
    nadir = spec.nadir_px or (image_size[0] / 2.0, image_size[1] / 2.0)
    return h, spec.height_cm, (float(nadir[0]), float(nadir[1]))


def apply_homography(h: Matrix, x: float, y: float) -> tuple[float, float]:
    """One point ``(x, y)`` through ``h`` (see :func:`robcompose.geometry.homography_points`)."""
    u, v = homography_points(h, (x, y))
    return float(u), float(v)


def window_transform(sx: float, sy: float, ox: float, oy: float) -> Matrix:
    """Source image px -> output frame px for a background scaled by ``(sx, sy)`` then cut
    at offset ``(ox, oy)`` (corner frame: a resize maps corners to corners)."""
    return np.array([[sx, 0.0, -ox], [0.0, sy, -oy], [0.0, 0.0, 1.0]])


def height_factor(camera_height_cm: float, z_cm: float) -> float:
    """How much larger (and further from the nadir) a point at height ``z`` appears than
    on the floor. Raises ValueError at or above the camera."""
    if z_cm >= camera_height_cm:
        raise ValueError(f"height {z_cm} cm is not below the camera ({camera_height_cm} cm)")
    return camera_height_cm / (camera_height_cm - z_cm)


def lift(
    base_xy: tuple[float, float], nadir_xy: tuple[float, float], factor: float
) -> tuple[float, float]:
    """``nadir + (base - nadir) * factor``: in floor cm, the floor point where the ray
    through a point ``factor`` (:func:`height_factor`) above ``base`` meets the floor
    (``nadir`` the floor point below the camera)."""
    return (
        nadir_xy[0] + (base_xy[0] - nadir_xy[0]) * factor,
        nadir_xy[1] + (base_xy[1] - nadir_xy[1]) * factor,
    )


def floor_heading(h_inv: Matrix, point_px: tuple[float, float], heading_deg: float) -> float:
    """Floor heading (degrees from floor +X towards +Y, [0, 360)) of the image direction
    with heading ``heading_deg`` at image point ``point_px``; ``h_inv`` maps image -> floor
    (the direction is mapped by its Jacobian there)."""
    dx, dy = homography_jacobian(h_inv, *point_px) @ heading_to_vector(heading_deg)
    return float(normalize_heading(math.degrees(math.atan2(dy, dx))))


def top_plane_warp(
    h: Matrix,
    floor_xy: tuple[float, float],
    foot_xy: tuple[float, float],
    factor: float,
    cm_per_crop_px: float,
    heading_deg: float,
    crop_size: tuple[int, int],
) -> tuple[Matrix, float] | None:
    """Where the camera sees a crop of a robot's top: ``(M, floor_heading_deg)``, or None
    when part of it would be behind the camera (beyond its horizon).

    The crop (``crop_size`` = (w, h) px, aligned: front along +x) is the robot's top, a flat
    plane ``factor`` (:func:`height_factor`) above the floor point ``floor_xy`` cm, at
    ``cm_per_crop_px`` cm per crop pixel, its centre over ``floor_xy``. ``M`` (3x3, crop px
    -> image px, pixel-corner frames) is that plane seen through ``h``: the floor homography
    after the scaling about ``foot_xy`` (the floor point below the camera) by ``factor``, so
    the crop is foreshortened as the camera would see it, not only moved and scaled. Its
    front points along the floor direction whose image at the crop's centre has image
    heading ``heading_deg``; that floor direction is returned as the floor heading (degrees
    from floor +X towards floor +Y, [0, 360)). Crop y maps to the floor side that keeps the
    image unmirrored (``det`` of the image Jacobian > 0)."""
    fx, fy = floor_xy
    k = factor
    scale_about_foot = np.array(
        [[k, 0.0, foot_xy[0] * (1.0 - k)], [0.0, k, foot_xy[1] * (1.0 - k)], [0.0, 0.0, 1.0]]
    )
    top = h @ scale_about_foot  # top-plane floor cm -> image px
    jac = homography_jacobian(top, fx, fy)
    dx, dy = np.linalg.solve(jac, heading_to_vector(heading_deg))
    norm = math.hypot(dx, dy)
    c, s = dx / norm, dy / norm
    side = 1.0 if np.linalg.det(jac) > 0 else -1.0
    lin = cm_per_crop_px * np.array([[c, -side * s], [s, side * c]])
    w, hh = crop_size
    centre = np.array([w / 2.0, hh / 2.0])
    crop_to_floor = np.eye(3)
    crop_to_floor[:2, :2] = lin
    crop_to_floor[:2, 2] = np.array([fx, fy]) - lin @ centre
    m = top @ crop_to_floor
    # In front of the camera: every corner's homogeneous weight has the sign of the floor
    # point below the camera (always in view; the scaling about it leaves it fixed).
    front = np.sign((h @ np.array([foot_xy[0], foot_xy[1], 1.0]))[2])
    weights = m[2] @ np.array([[0.0, w, w, 0.0], [0.0, 0.0, hh, hh], [1.0, 1.0, 1.0, 1.0]])
    if not np.all(np.sign(weights) == front):
        return None
    heading_floor = float(normalize_heading(math.degrees(math.atan2(s, c))))
    return np.asarray(m / m[2, 2], np.float64), heading_floor


def floor_position(
    h_inv: Matrix,
    image_xy: tuple[float, float],
    nadir_xy: tuple[float, float],
    camera_height_cm: float,
    z_cm: float = 0.0,
) -> tuple[float, float]:
    """The floor point ``(X, Y)`` cm below an object whose visible top (e.g. its box
    centre) is seen at ``image_xy`` and lies ``z_cm`` over the floor: map the image point to
    the floor (where its ray meets it), then undo the height factor towards the floor point
    below the camera. With ``z_cm`` this gives the paper's 3D position ``(X, Y, z)``."""
    k = height_factor(camera_height_cm, z_cm)
    ray_floor = apply_homography(h_inv, *image_xy)
    foot = apply_homography(h_inv, *nadir_xy)
    return lift(ray_floor, foot, 1.0 / k)
