"""The compositor's kernels against plain reference computations."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from composekit import base_recipe, recipe_from
from hypothesis import example, given, settings
from hypothesis import strategies as st
from pycocotools import mask as mask_utils

from robcompose.compose.assets import Assets, decode_for_size, probe_image_size
from robcompose.compose.functional import (
    alpha_mask,
    composite_premultiplied,
    cover_size,
    premultiply,
    resize_cover,
    roi_mask_to_rle,
    warp_to_roi,
    window,
)
from robcompose.compose.planner import Planner
from robcompose.compose.render import render
from robcompose.images import read_image, write_image


@settings(max_examples=150, deadline=None)
@given(
    frame_w=st.integers(1, 30),
    frame_h=st.integers(1, 30),
    x0=st.integers(-15, 35),
    y0=st.integers(-15, 35),
    seed=st.integers(0, 10_000),
    shape=st.tuples(st.integers(1, 14), st.integers(1, 14)),
    density=st.floats(0.0, 1.0),
)
# A mask running to the frame's last pixel: its RLE has no trailing zero run.
@example(frame_w=1, frame_h=1, x0=0, y0=0, seed=0, shape=(1, 1), density=1.0)
@example(frame_w=5, frame_h=4, x0=2, y0=1, seed=0, shape=(3, 3), density=1.0)
def test_roi_rle_equals_full_mask_encode(
    frame_w: int,
    frame_h: int,
    x0: int,
    y0: int,
    seed: int,
    shape: tuple[int, int],
    density: float,
) -> None:
    rng = np.random.default_rng(seed)
    local = rng.random(shape) < density
    pad = 40  # the reference: paste into a padded canvas, then cut the frame out
    full = np.zeros((frame_h + 2 * pad + 20, frame_w + 2 * pad + 20), bool)
    full[y0 + pad : y0 + pad + shape[0], x0 + pad : x0 + pad + shape[1]] = local
    full = full[pad : pad + frame_h, pad : pad + frame_w]
    expected = mask_utils.encode(np.asfortranarray(full.astype(np.uint8)))
    got = roi_mask_to_rle(x0, y0, local, frame_w, frame_h)
    assert got["size"] == [frame_h, frame_w]
    assert got["counts"] == expected["counts"].decode("ascii")


def test_alpha_mask_is_alpha_above_threshold() -> None:
    rng = np.random.default_rng(3)
    local = rng.integers(0, 256, (23, 31, 4), dtype=np.uint8)
    local[0, :4, 3] = (0, 127, 128, 255)
    for threshold in (0, 1, 127, 128, 254, 255):
        got = alpha_mask(local, threshold)
        assert got.dtype == np.bool_
        assert np.array_equal(got, local[..., 3] > threshold)


def test_composite_only_touches_roi_and_blends() -> None:
    frame = np.full((20, 30, 3), 100, np.uint8)
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., :3] = 200
    bgra[:, :2, 3] = 255  # opaque
    bgra[:, 2:4, 3] = 128  # half
    # column 4 transparent
    before = frame.copy()
    composite_premultiplied(frame, 27, 18, premultiply(bgra))  # partly outside the frame
    assert (frame[18:, 27:29] == 200).all()
    assert (np.abs(frame[18:, 29].astype(int) - 150) <= 1).all()
    changed = np.argwhere((frame != before).any(axis=2))
    assert changed[:, 0].min() >= 18
    assert changed[:, 1].min() >= 27


def test_warp_identity_is_exact_copy() -> None:
    rng = np.random.default_rng(0)
    src = rng.integers(0, 256, (9, 13, 4), dtype=np.uint8)
    # Scale 1, rotation 0, crop centre (6.5, 4.5) on (20.5, 10.5): a pure shift by (14, 6).
    x0, y0, local = warp_to_roi(src, 1.0, 0.0, (20.5, 10.5))
    ys, xs = 6 - y0, 14 - x0
    assert np.array_equal(local[ys : ys + 9, xs : xs + 13], src)
    assert local.sum() == src.astype(np.int64).sum()


def test_warp_rotation_90_moves_front_to_top() -> None:
    src = np.zeros((11, 31, 4), np.uint8)
    src[:, -5:] = 255  # the front (+x end) is marked
    x0, y0, local = warp_to_roi(src, 1.0, 90.0, (50.0, 50.0))
    ys, xs = np.nonzero(local[..., 3] > 127)
    # Counter-clockwise on screen: the front ends above the centre (smaller y).
    assert (ys + y0 + 0.5).mean() < 50 - 10
    assert abs((xs + x0 + 0.5).mean() - 50) < 0.5


def test_cover_and_window() -> None:
    assert cover_size(400, 100, 160, 120) == (480, 120)
    image = np.arange(100 * 400 * 3, dtype=np.uint32).reshape(100, 400, 3).astype(np.uint8)
    cover = resize_cover(image, 160, 120)
    assert cover.shape == (120, 480, 3)
    left, right = window(cover, 0.0, 0.5, 160, 120), window(cover, 1.0, 0.5, 160, 120)
    assert np.array_equal(left, cover[:, :160])
    assert np.array_equal(right, cover[:, -160:])
    right[...] = 0  # a window is a copy: the cached cover stays intact
    assert cover[:, -160:].any()


def test_jpeg_backgrounds_decode_reduced_when_larger(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    image = cv2.GaussianBlur(rng.integers(0, 256, (960, 1280, 3), dtype=np.uint8), (9, 9), 3)
    path = tmp_path / "big.jpg"
    write_image(path, image, jpeg_quality=90)
    assert probe_image_size(path) == (1280, 960)
    # 320x240 output: a quarter of the source, so the DCT decode at 1/4 is enough.
    assert decode_for_size(path, 320, 240).shape == (240, 320, 3)
    assert decode_for_size(path, 640, 480).shape == (480, 640, 3)
    assert decode_for_size(path, 1000, 700).shape == (960, 1280, 3)
    full = cv2.resize(read_image(path), (320, 240), interpolation=cv2.INTER_AREA)
    reduced = decode_for_size(path, 320, 240)
    assert np.abs(full.astype(int) - reduced.astype(int)).mean() < 3.0


def test_background_cache_does_not_change_frames(tmp_path: Path) -> None:
    data = base_recipe(tmp_path, count=8)
    big = Assets(recipe_from(tmp_path, data))
    none = Assets(recipe_from(tmp_path, data), background_budget=0)
    planner = Planner(big)
    for i in range(8):
        plan = planner.plan(i)
        a, _ = render(plan, big)
        b, _ = render(plan, none)
        c, _ = render(plan, big)  # a cached background is never drawn on
        assert np.array_equal(a, b)
        assert np.array_equal(a, c)
    assert len(none._bg_cache) == 0  # a zero budget keeps nothing
