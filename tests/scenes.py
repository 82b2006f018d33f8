"""Code-generated ceiling-camera scenes for tests: a textured floor, three robot kinds, a cast
shadow, sensor noise and exposure flicker, with the exact silhouette of every robot.

Reusable by any test (``from scenes import Scene, RobotSpec``; pytest puts ``tests/`` on the
path). Everything is drawn from an explicit ``numpy.random.Generator``.

Frames are BGR ``uint8`` ``(H, W, 3)``; silhouettes are ``bool`` ``(H, W)``, a pixel being
robot where the robot covers at least half of it (the shadow is never part of it). Robots are
drawn in their own frame with the front along +x (heading 0), then rotated counter-clockwise
*on screen* by the heading (y points down, so heading h points along (cos h, -sin h)).

Kinds (sizes in pixels):
- ``small``: a ~25 px blue disc with a green LED at the front.
- ``medium``: a ~100 px dark X-frame with four rotors; the two front rotors are red; the hub
  has a floor-coloured disc in its middle (must not become a hole).
- ``large``: a ~200 x 120 px dark base with a yellow marker at the front and a floor-coloured
  panel in its middle (must not become a hole).
Extra kinds (not in ``KINDS``, which older tests loop over):
- ``xframe``: a ~130 px X-frame copter: thin arms, four rotor discs (front ones red) with
  deep concave notches between them that must stay floor, a hub with a floor-coloured hole.
- ``led``: a ~25 px LED-only robot for a near-black floor (:func:`make_dark_floor`): a red
  main LED, a white front LED and a saturated blue back LED, three blobs 4.5-5 px apart
  (more than a closing bridges); the body is not drawn (invisible on the dark floor).
The marker colour of each kind is ``MARKER_BGR[kind]``; its centroid lies on the robot's +x
axis, so a test can measure a heading from pixels alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

SS = 4  # supersampling factor of the robot renderer (coverage accuracy 1/16 px^2)
FLOOR_BGR = (150.0, 170.0, 188.0)
MARKER_BGR = {
    "small": (40, 235, 60),
    "medium": (30, 30, 225),
    "large": (40, 215, 235),
    "xframe": (35, 35, 230),
    "led": (245, 245, 245),
}
KINDS = ("small", "medium", "large")
EXTRA_KINDS = ("xframe", "led")
SIZE_PX = {"small": 25, "medium": 100, "large": 233, "xframe": 130, "led": 25}
"""Longest side of each kind's silhouette (px), what a user would give as the type's size."""

# A drawing primitive in the robot frame: ("circle", (cx, cy, r), bgr) or
# ("poly", [(x, y), ...], bgr). Robot frame: origin at the robot's centre, x to the front,
# y down, pixels.
Part = tuple[str, object, tuple[int, int, int]]


def robot_parts(kind: str) -> list[Part]:
    """The drawing primitives of one robot kind at heading 0, painted in order."""
    floor = tuple(int(v) for v in FLOOR_BGR)
    if kind == "small":
        return [
            ("circle", (0.0, 0.0, 12.5), (190, 70, 40)),
            ("circle", (7.0, 0.0, 3.5), MARKER_BGR["small"]),
        ]
    if kind == "medium":
        parts: list[Part] = []
        for angle in (45.0, 135.0):
            parts.append(("poly", _bar(angle, 70.0, 11.0), (40, 38, 45)))
        for angle in (45.0, -45.0, 135.0, -135.0):
            x, y = 35.0 * math.cos(math.radians(angle)), -35.0 * math.sin(math.radians(angle))
            front = abs(angle) < 90
            parts.append(("circle", (x, y, 15.0), MARKER_BGR["medium"] if front else (70, 60, 55)))
        parts.append(("circle", (0.0, 0.0, 17.0), (45, 45, 50)))
        parts.append(("circle", (0.0, 0.0, 8.0), floor))  # floor-coloured: must stay robot
        return parts
    if kind == "xframe":
        parts = []
        for angle in (45.0, 135.0):
            parts.append(("poly", _bar(angle, 48.0, 3.0), (50, 48, 52)))
        for angle in (45.0, -45.0, 135.0, -135.0):
            x, y = 45.0 * math.cos(math.radians(angle)), -45.0 * math.sin(math.radians(angle))
            front = abs(angle) < 90
            parts.append(("circle", (x, y, 19.0), MARKER_BGR["xframe"] if front else (62, 58, 56)))
        parts.append(("poly", [(-9, -9), (9, -9), (9, 9), (-9, 9)], (40, 40, 44)))
        parts.append(("circle", (0.0, 0.0, 4.0), floor))  # a hole: must stay robot
        return parts
    if kind == "led":
        return [
            ("circle", (0.0, 0.0, 3.5), (70, 60, 250)),
            ("circle", (10.5, 0.0, 2.0), MARKER_BGR["led"]),
            ("circle", (-10.5, 0.0, 2.5), (255, 90, 20)),  # saturated blue back LED
        ]
    if kind == "large":
        return [
            ("poly", [(-100, -60), (100, -60), (100, 60), (-100, 60)], (55, 75, 55)),
            ("poly", [(-40, -25), (30, -25), (30, 25), (-40, 25)], floor),  # floor-coloured
            ("poly", [(62, -20), (92, 0), (62, 20)], MARKER_BGR["large"]),
        ]
    raise ValueError(f"unknown robot kind {kind!r}; expected one of {KINDS + EXTRA_KINDS}")


def _bar(angle_deg: float, half_length: float, half_width: float) -> list[tuple[float, float]]:
    c, s = math.cos(math.radians(angle_deg)), -math.sin(math.radians(angle_deg))
    ux, uy, vx, vy = c * half_length, s * half_length, -s * half_width, c * half_width
    return [(ux + vx, uy + vy), (-ux + vx, -uy + vy), (-ux - vx, -uy - vy), (ux - vx, uy - vy)]


def _rotate(points: NDArray[np.float64], heading_deg: float) -> NDArray[np.float64]:
    """Rotate robot-frame points counter-clockwise on screen (y down) by ``heading_deg``."""
    c, s = math.cos(math.radians(heading_deg)), math.sin(math.radians(heading_deg))
    x, y = points[..., 0], points[..., 1]
    return np.stack([x * c + y * s, -x * s + y * c], axis=-1)


def render_robot(
    kind: str, heading_deg: float, center_xy: tuple[float, float], size: tuple[int, int]
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Coverage ``(H, W)`` float32 in [0, 1] and colour ``(H, W, 3)`` float32 of one robot.

    ``center_xy`` is the robot centre in pixel-corner coordinates of a ``size = (W, H)``
    frame. Parts are painted on a ``SS``-times finer grid and area-averaged.
    """
    w, h = size
    cx, cy = center_xy
    # Paint only a window around the robot (every part lies within 120 px of its centre).
    x0, y0 = max(0, int(cx) - 120), max(0, int(cy) - 120)
    x1, y1 = min(w, int(cx) + 122), min(h, int(cy) + 122)
    cov_full = np.zeros((h, w), np.float32)
    col_full = np.zeros((h, w, 3), np.float32)
    if x1 <= x0 or y1 <= y0:
        return cov_full, col_full
    ww, wh = x1 - x0, y1 - y0
    cover = np.zeros((wh * SS, ww * SS), np.float32)
    colour = np.zeros((wh * SS, ww * SS, 3), np.float32)
    lx, ly = cx - x0, cy - y0
    for shape, geom, bgr in robot_parts(kind):
        layer = np.zeros((wh * SS, ww * SS), np.uint8)
        if shape == "circle":
            x, y, r = geom  # type: ignore[misc]
            px, py = _rotate(np.array([x, y], np.float64), heading_deg)
            centre = (round((lx + px) * SS * 16 - 8), round((ly + py) * SS * 16 - 8))
            cv2.circle(layer, centre, round(r * SS * 16), 255, -1, cv2.LINE_8, shift=4)
        else:
            pts = _rotate(np.asarray(geom, np.float64), heading_deg) + np.array([lx, ly])
            ipts = np.round(pts * SS * 16 - 8).astype(np.int32)
            cv2.fillPoly(layer, [ipts], 255, cv2.LINE_8, shift=4)
        on = layer > 0
        cover[on] = 1.0
        colour[on] = bgr
    cov = cv2.resize(cover, (ww, wh), interpolation=cv2.INTER_AREA)
    premult = cv2.resize(colour * cover[..., None], (ww, wh), interpolation=cv2.INTER_AREA)
    cov_full[y0:y1, x0:x1] = cov
    col_full[y0:y1, x0:x1] = premult / np.maximum(cov, 1e-6)[..., None]
    return cov_full, col_full


def make_floor(size: tuple[int, int], rng: np.random.Generator) -> NDArray[np.float32]:
    """A textured beige floor ``(H, W, 3)`` float32: blotches at two scales, fine grain and
    darker tile joints every 90 px."""
    w, h = size
    tex = np.zeros((h, w), np.float32)
    for scale, amp in ((60, 0.08), (12, 0.05)):
        small = rng.normal(0.0, 1.0, (h // scale + 2, w // scale + 2)).astype(np.float32)
        tex += amp * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]
    tex += rng.normal(0.0, 0.02, (h, w)).astype(np.float32)
    yy, xx = np.mgrid[0:h, 0:w]
    tex -= 0.12 * (((xx % 90) < 2) | ((yy % 90) < 2))
    tint = np.array(FLOOR_BGR, np.float32)
    return tint * (1.0 + tex[..., None])


def make_dark_floor(size: tuple[int, int], rng: np.random.Generator) -> NDArray[np.float32]:
    """A near-black arena floor ``(H, W, 3)`` float32 (about 9 DN, faint texture): on it only
    a robot's LEDs are visible."""
    w, h = size
    small = rng.normal(0.0, 1.0, (h // 40 + 2, w // 40 + 2)).astype(np.float32)
    tex = 1.5 * cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)[:h, :w]
    return np.array([9.0, 9.5, 10.0], np.float32) + tex[..., None]


@dataclass(frozen=True)
class RobotSpec:
    """One robot in a frame: kind, heading (degrees), centre (pixel-corner coordinates)."""

    kind: str
    heading_deg: float
    center_xy: tuple[float, float]


@dataclass(frozen=True)
class SceneFrame:
    """A rendered frame and its truth: ``silhouette`` is the union of robots (coverage >= 1/2,
    no shadow); ``shadow`` the cast shadow away from any robot pixel; ``gain`` the exposure."""

    image: NDArray[np.uint8]
    silhouette: NDArray[np.bool_]
    shadow: NDArray[np.bool_]
    gain: float
    silhouettes: tuple[NDArray[np.bool_], ...] = ()
    """One silhouette per robot, in the order given (the part no later robot covers)."""


@dataclass
class Scene:
    """A fixed camera over one floor; renders empty frames and frames with robots.

    ``noise_sigma`` is the sensor noise (DN, per channel), ``flicker`` the half-range of the
    per-frame exposure gain (0.04 -> gain in [0.96, 1.04]); ``shadow_offset`` the cast shadow's
    displacement (pixels) and ``shadow_factor`` how much light it leaves (0.6 = 60 %).
    """

    size: tuple[int, int] = (400, 300)
    seed: int = 0
    noise_sigma: float = 2.5
    flicker: float = 0.04
    shadow_offset: tuple[float, float] = (7.0, 5.0)
    shadow_factor: float = 0.6

    def __post_init__(self) -> None:
        self.floor = make_floor(self.size, np.random.default_rng(self.seed))

    def render(
        self, robots: list[RobotSpec], rng: np.random.Generator, gain: float | None = None
    ) -> SceneFrame:
        """One noisy, flickering frame with ``robots`` (possibly none) and their shadows;
        ``gain`` fixes the exposure (drift) instead of drawing it from the flicker range."""
        w, h = self.size
        image = self.floor.copy()
        silhouette = np.zeros((h, w), bool)
        shadow = np.zeros((h, w), np.float32)
        layers = []
        for robot in robots:
            cov, col = render_robot(robot.kind, robot.heading_deg, robot.center_xy, self.size)
            dx, dy = self.shadow_offset
            shifted = cv2.warpAffine(cov, np.float32([[1, 0, dx], [0, 1, dy]]), (w, h))
            shadow = np.maximum(shadow, cv2.GaussianBlur(shifted, (0, 0), 1.5))
            layers.append((cov, col))
        # Shadow: less light, a little bluer (sky fill), same texture underneath.
        light = 1.0 - (1.0 - self.shadow_factor) * shadow[..., None]
        image = image * light * np.array([1.0, 0.985, 0.97], np.float32) ** shadow[..., None]
        touched = np.zeros((h, w), np.uint8)
        for cov, col in layers:
            image = col * cov[..., None] + image * (1.0 - cov[..., None])
            silhouette |= cov >= 0.5
            touched |= cov > 0
        drawn = float(rng.uniform(1.0 - self.flicker, 1.0 + self.flicker))
        gain = drawn if gain is None else gain
        image = image * gain + rng.normal(0.0, self.noise_sigma, image.shape)
        out = np.clip(np.round(image), 0, 255).astype(np.uint8)
        # Shadow truth: shadowed pixels that no robot covers at all, nor its neighbour.
        near_robot = cv2.dilate(touched, np.ones((3, 3), np.uint8)) > 0
        each = [cov >= 0.5 for cov, _ in layers]
        for i in range(len(each)):  # a later robot covers an earlier one
            for later in each[i + 1 :]:
                each[i] = each[i] & ~later
        return SceneFrame(out, silhouette, (shadow > 0.2) & ~near_robot, gain, tuple(each))

    def empty(self, count: int, rng: np.random.Generator) -> list[NDArray[np.uint8]]:
        """``count`` frames of the empty scene (noise and flicker differ per frame)."""
        return [self.render([], rng).image for _ in range(count)]


def marker_heading(bgra: NDArray[np.uint8], kind: str, tolerance: float = 40.0) -> float:
    """Heading (degrees, screen CCW) of a robot crop measured from pixels alone: the direction
    from the alpha-weighted centroid to the centroid of the marker-coloured opaque pixels."""
    alpha = bgra[..., 3].astype(np.float64) / 255.0
    yy, xx = np.mgrid[0 : bgra.shape[0], 0 : bgra.shape[1]] + 0.5
    cx, cy = (alpha * xx).sum() / alpha.sum(), (alpha * yy).sum() / alpha.sum()
    dist = np.linalg.norm(bgra[..., :3].astype(np.float64) - MARKER_BGR[kind], axis=-1)
    marker = (dist < tolerance) & (alpha > 0.5)
    if marker.sum() < 3:
        raise AssertionError(f"marker of {kind} not found in crop")
    mx, my = xx[marker].mean(), yy[marker].mean()
    return math.degrees(math.atan2(-(my - cy), mx - cx)) % 360.0
