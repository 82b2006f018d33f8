"""Demo assets rendered in code, so ``recipes/demo.yaml`` runs on a fresh install.

Recipe paths ``builtin:demo/crops``, ``builtin:demo/lab-floor`` and
``builtin:demo/photos`` resolve to a cache folder (``$ROBCOMPOSE_CACHE``, else
``$XDG_CACHE_HOME/robcompose``, else ``~/.cache/robcompose``) that is filled on first use:

- ``crops/``: a crop library of three robot types with visibly asymmetric, front-marked
  drawings (so headings are learnable): ``sphero`` (a ball with a coloured LED at its
  front, identities ``red``/``green``/``blue``), ``copter`` (an X frame with a red nose,
  identities by arm colour ``A``/``B``), ``youbot`` (a platform with a letter and a front
  bar, identities ``K``/``Y``). Two crops per identity (``light: bright`` and ``dim``).
- ``lab-floor/``: scikit-image's CC0 textures grass, gravel and brick.
- ``photos/``: scikit-image's public-domain photos coffee, chelsea, astronaut and rocket.

Drawing is deterministic (no randomness), and the folder is built in a temporary sibling
and renamed into place, so concurrent first uses never see half a library.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from robcompose.crops.library import CropLibrary, NewCrop
from robcompose.errors import RecipeError
from robcompose.images import Image, write_image

DEMO_VERSION = "1"
DEMO_PARTS = ("crops", "lab-floor", "photos")
_SS = 4  # supersampling factor: shapes are drawn 4x larger and area-downscaled (smooth alpha)


def cache_root() -> Path:
    env = os.environ.get("ROBCOMPOSE_CACHE")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "robcompose"


def demo_root() -> Path:
    """The demo assets folder, rendered on first call."""
    root = cache_root() / f"demo-v{DEMO_VERSION}"
    if not (root / ".complete").is_file():
        build_demo_assets(root)
    return root


def builtin_path(name: str) -> Path:
    """``demo/crops`` -> the cached folder (rendering the demo on first use)."""
    parts = name.split("/", 1)
    if len(parts) != 2 or parts[0] != "demo" or parts[1] not in DEMO_PARTS:
        valid = ", ".join(f"builtin:demo/{p}" for p in DEMO_PARTS)
        raise RecipeError(f"unknown builtin asset 'builtin:{name}' (valid: {valid})")
    return demo_root() / parts[1]


# --------------------------------------------------------------------------------------------
# Drawing
# --------------------------------------------------------------------------------------------


def _canvas(w: int, h: int) -> Image:
    return np.zeros((h * _SS, w * _SS, 4), np.uint8)


def _finish(big: Image) -> Image:
    h, w = big.shape[0] // _SS, big.shape[1] // _SS
    small = np.asarray(cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA), np.uint8)
    # Colour of fully transparent pixels is irrelevant; keep it zero for clean PNGs.
    small[small[..., 3] == 0] = 0
    return small


def _pt(x: float, y: float) -> tuple[int, int]:
    return round(x * _SS), round(y * _SS)


def _shade(bgr: tuple[int, int, int], light: float) -> tuple[int, int, int, int]:
    b, g, r = (min(255, round(c * light)) for c in bgr)
    return (b, g, r, 255)


def draw_sphero(led_bgr: tuple[int, int, int], light: float) -> Image:
    """A 120 px ball, shell white-grey, with a coloured LED and a dark tail mark."""
    size = 120
    img = _canvas(size, size)
    c = size / 2
    cv2.circle(img, _pt(c, c), round(58 * _SS), _shade((225, 225, 225), light), -1, cv2.LINE_AA)
    cv2.circle(img, _pt(c, c), round(40 * _SS), _shade((200, 200, 210), light), 4 * _SS)
    cv2.circle(img, _pt(c + 36, c), round(13 * _SS), _shade(led_bgr, light), -1, cv2.LINE_AA)
    cv2.rectangle(img, _pt(8, c - 5), _pt(24, c + 5), _shade((60, 60, 60), light), -1)
    return _finish(img)


def draw_copter(arm_bgr: tuple[int, int, int], light: float) -> Image:
    """A 180x160 px quadcopter: X frame, four rotors, a red nose at the front (+x)."""
    w, h = 180, 160
    img = _canvas(w, h)
    cx, cy = 86, h / 2
    body = _shade((50, 50, 50), light)
    for dx, dy in ((-1, -1), (-1, 1), (1, -1), (1, 1)):
        end = (cx + dx * 52, cy + dy * 52)
        cv2.line(img, _pt(cx, cy), _pt(*end), _shade(arm_bgr, light), 9 * _SS, cv2.LINE_AA)
        cv2.circle(img, _pt(*end), round(24 * _SS), _shade((120, 120, 120), light), 3 * _SS)
        cv2.circle(img, _pt(*end), round(6 * _SS), body, -1, cv2.LINE_AA)
    cv2.rectangle(img, _pt(cx - 22, cy - 16), _pt(cx + 22, cy + 16), body, -1)
    nose = np.array([_pt(cx + 22, cy - 14), _pt(cx + 90, cy), _pt(cx + 22, cy + 14)])
    cv2.fillConvexPoly(img, nose, _shade((40, 40, 230), light), cv2.LINE_AA)
    return _finish(img)


def draw_youbot(letter: str, light: float) -> Image:
    """A 200x130 px platform with four wheels, a letter and a yellow front bar."""
    w, h = 200, 130
    img = _canvas(w, h)
    wheel = _shade((30, 30, 30), light)
    for x in (22, 150):
        for y in (4, h - 28):
            cv2.rectangle(img, _pt(x, y), _pt(x + 30, y + 24), wheel, -1)
    cv2.rectangle(img, _pt(6, 20), _pt(w - 6, h - 20), _shade((40, 140, 240), light), -1)
    cv2.rectangle(img, _pt(w - 24, 24), _pt(w - 8, h - 24), _shade((0, 220, 255), light), -1)
    cv2.putText(
        img,
        letter,
        _pt(62, h / 2 + 22),
        cv2.FONT_HERSHEY_SIMPLEX,
        2.0 * _SS,
        _shade((255, 255, 255), light),
        5 * _SS,
        cv2.LINE_AA,
    )
    return _finish(img)


_ROBOTS: dict[str, dict[str, Callable[[float], Image]]] = {
    "sphero": {
        "red": lambda s: draw_sphero((40, 40, 230), s),
        "green": lambda s: draw_sphero((60, 200, 40), s),
        "blue": lambda s: draw_sphero((230, 120, 30), s),
    },
    "copter": {
        "A": lambda s: draw_copter((30, 150, 250), s),
        "B": lambda s: draw_copter((200, 80, 180), s),
    },
    "youbot": {
        "K": lambda s: draw_youbot("K", s),
        "Y": lambda s: draw_youbot("Y", s),
    },
}
_LIGHTS = {"bright": 1.0, "dim": 0.7}


def _skimage_bgr(name: str) -> Image:
    from skimage import data

    image = np.asarray(getattr(data, name)())
    if image.ndim == 2:
        return np.asarray(cv2.cvtColor(image.astype(np.uint8), cv2.COLOR_GRAY2BGR), np.uint8)
    return np.asarray(cv2.cvtColor(image[..., :3].astype(np.uint8), cv2.COLOR_RGB2BGR), np.uint8)


def build_demo_assets(root: Path) -> None:
    """Render the demo library and backgrounds into ``root`` (atomically)."""
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        library = CropLibrary.open(tmp / "crops", create=True)
        crops = []
        for robot_type, identities in _ROBOTS.items():
            for identity, draw in identities.items():
                for light_name, light in _LIGHTS.items():
                    rgba = draw(light)
                    h, w = rgba.shape[:2]
                    crops.append(
                        NewCrop(
                            rgba=rgba,
                            robot_type=robot_type,
                            identity=identity,
                            method="manual",
                            source_frame=f"builtin:demo/{robot_type}-{identity}-{light_name}",
                            source_box=(0.0, 0.0, float(w), float(h)),
                            source_heading_deg=0.0,
                            tags={"light": light_name},
                        )
                    )
        library.add(crops)
        for name in ("grass", "gravel", "brick"):
            write_image(tmp / "lab-floor" / f"{name}.png", _skimage_bgr(name))
        for name in ("coffee", "chelsea", "astronaut", "rocket"):
            write_image(tmp / "photos" / f"{name}.jpg", _skimage_bgr(name), jpeg_quality=92)
        (tmp / ".complete").write_text(f"robcompose demo assets v{DEMO_VERSION}\n")
        try:
            tmp.rename(root)
        except OSError:
            if not (root / ".complete").is_file():  # not a concurrent builder's finished copy
                shutil.rmtree(root, ignore_errors=True)
                tmp.rename(root)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
