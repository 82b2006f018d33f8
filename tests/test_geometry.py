"""Heading and box maths against independent derivations (pixels, trigonometry by hand)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from robcompose import geometry as g

headings = st.floats(min_value=-720, max_value=720, allow_nan=False)


def test_cardinal_directions_match_the_screen() -> None:
    # 90 points to the top of the image (y decreasing), 270 to the bottom.
    np.testing.assert_allclose(g.heading_to_vector(0), [1, 0], atol=1e-12)
    np.testing.assert_allclose(g.heading_to_vector(90), [0, -1], atol=1e-12)
    np.testing.assert_allclose(g.heading_to_vector(180), [-1, 0], atol=1e-12)
    np.testing.assert_allclose(g.heading_to_vector(270), [0, 1], atol=1e-12)
    assert g.vector_to_heading(0, -1) == pytest.approx(90)
    assert g.vector_to_heading(-1, 1) == pytest.approx(225)


@given(headings)
def test_vector_round_trip(h: float) -> None:
    v = g.heading_to_vector(h)
    assert g.heading_difference(g.vector_to_heading(v[0], v[1]), h) < 1e-9
    assert 0 <= g.normalize_heading(h) < 360


@given(st.floats(allow_nan=False, allow_infinity=False, width=64))
@example(-1e-17)
@example(-0.0)
@example(-360.0)
@example(719.9999999999999)
def test_normalize_heading_float_equals_array_path(h: float) -> None:
    """The plain-float shortcut gives the numpy path's value bit for bit (labels depend on
    it), including -0.0 and values that round up to 360."""
    via_numpy = g.normalize_heading(np.array([h]))[0]
    got = g.normalize_heading(h)
    assert type(got) is float
    assert got == via_numpy
    assert np.signbit(got) == np.signbit(via_numpy)
    assert 0 <= got < 360


@given(headings, headings, headings)
def test_rotations_compose_and_flips_are_involutions(h: float, a: float, b: float) -> None:
    assert g.heading_difference(g.rotate_heading(g.rotate_heading(h, a), b), h + a + b) < 1e-9
    assert g.heading_difference(g.flip_heading_horizontal(g.flip_heading_horizontal(h)), h) < 1e-9
    assert g.heading_difference(g.flip_heading_vertical(g.flip_heading_vertical(h)), h) < 1e-9
    # Both flips together are a rotation by 180.
    both = g.flip_heading_vertical(g.flip_heading_horizontal(h))
    assert g.heading_difference(both, h + 180) < 1e-9


@given(headings)
def test_flips_match_mirrored_vectors(h: float) -> None:
    dx, dy = g.heading_to_vector(h)
    assert g.heading_difference(g.flip_heading_horizontal(h), g.vector_to_heading(-dx, dy)) < 1e-9
    assert g.heading_difference(g.flip_heading_vertical(h), g.vector_to_heading(dx, -dy)) < 1e-9


@given(headings, headings)
def test_heading_difference_is_a_symmetric_metric_in_range(a: float, b: float) -> None:
    d = g.heading_difference(a, b)
    assert 0 <= d <= 180
    assert d == pytest.approx(g.heading_difference(b, a))


def test_heading_bins_are_centred() -> None:
    assert g.heading_to_bin(0.0) == 0
    assert g.heading_to_bin(359.6) == 0
    assert g.heading_to_bin(0.49) == 0
    assert g.heading_to_bin(0.5) == 1
    assert g.heading_to_bin(359.4) == 359
    # In [0, 360) as documented: 360 itself is not an answer (it is 0).
    mean = g.circular_mean_deg([359, 1])
    assert 0.0 <= mean < 360.0
    assert mean == pytest.approx(0, abs=1e-9)
    assert g.circular_mean_deg([350, 20]) == pytest.approx(5, abs=1e-9)


@given(st.floats(0, 360), st.floats(0.5, 2.0))
def test_rotation_matrix_moves_a_marked_spot_where_the_heading_says(r: float, s: float) -> None:
    # A bright spot 20 px to the right of the centre (heading 0), rotated with OpenCV via our
    # matrix, must land at heading r from the centre: measured from the output pixels.
    size = 161
    cx = cy = size / 2.0  # corner frame: the middle pixel's centre
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    img = np.exp(-((xx - (cx + 20)) ** 2 + (yy - cy) ** 2) / (2 * 2.0**2)).astype(np.float32)
    m = g.to_opencv_affine(g.rotation_matrix((cx, cy), r, s))
    out = cv2.warpAffine(img, m, (size, size), flags=cv2.INTER_LINEAR).astype(np.float64)
    mx, my = (out * xx).sum() / out.sum(), (out * yy).sum() / out.sum()
    assert g.heading_difference(g.vector_to_heading(mx - cx, my - cy), r) < 0.2
    assert np.hypot(mx - cx, my - cy) == pytest.approx(20 * s, abs=0.05)


def test_homography_warp_puts_a_spot_where_the_matrix_maps_it() -> None:
    # A Gaussian spot at a known corner-frame point, warped by a projective matrix with
    # OpenCV through to_opencv_homography, must land at homography_points(M, spot),
    # measured from the output pixels (a half-pixel slip would show as 0.5 px).
    size = 121
    yy, xx = np.mgrid[0:size, 0:size] + 0.5
    spot = (40.0, 70.0)
    img = np.exp(-((xx - spot[0]) ** 2 + (yy - spot[1]) ** 2) / (2 * 1.5**2)).astype(np.float32)
    m = np.array([[0.9, 0.15, 12.0], [-0.1, 1.05, 4.0], [4e-4, -6e-4, 1.0]])
    out = cv2.warpPerspective(img, g.to_opencv_homography(m), (size, size), flags=cv2.INTER_LINEAR)
    w = out.astype(np.float64)
    got = ((w * xx).sum() / w.sum(), (w * yy).sum() / w.sum())
    want = g.homography_points(m, spot)
    assert np.hypot(got[0] - want[0], got[1] - want[1]) < 0.05
    # An affine M warps exactly as warpAffine with to_opencv_affine does.
    a = np.vstack([g.rotation_matrix((60.0, 60.0), 33.0, 1.2), [0.0, 0.0, 1.0]])
    via_h = cv2.warpPerspective(img, g.to_opencv_homography(a), (size, size))
    via_a = cv2.warpAffine(img, g.to_opencv_affine(a[:2]), (size, size))
    assert np.abs(via_h - via_a).max() < 1e-4


@given(
    st.lists(st.floats(-1e4, 1e4), min_size=2, max_size=2),
    st.lists(st.floats(0, 1e4), min_size=2, max_size=2),
)
def test_box_formats_round_trip(xy: list[float], wh: list[float]) -> None:
    box = np.array(xy + wh)
    for fmt in g.BoxFormat:
        there = g.convert_boxes(box, g.BoxFormat.XYWH, fmt)
        np.testing.assert_allclose(g.convert_boxes(there, fmt, g.BoxFormat.XYWH), box, atol=1e-6)


def test_mask_to_box_covers_whole_pixels() -> None:
    mask = np.zeros((10, 12), bool)
    assert g.mask_to_box(mask) is None
    mask[2, 3] = True
    assert g.mask_to_box(mask) == (3.0, 2.0, 1.0, 1.0)
    mask[7, 9] = True
    assert g.mask_to_box(mask) == (3.0, 2.0, 7.0, 6.0)


@given(
    shape=st.tuples(st.integers(1, 40), st.integers(1, 40)),
    seed=st.integers(0, 10_000),
    density=st.floats(0.0, 0.2),
    step=st.integers(1, 3),
)
def test_mask_to_box_equals_extreme_pixels(
    shape: tuple[int, int], seed: int, density: float, step: int
) -> None:
    """The box of any mask (bool or uint8, contiguous or a strided view) spans its first
    and last nonzero column and row, measured here by np.nonzero."""
    rng = np.random.default_rng(seed)
    full = rng.random((shape[0] * step, shape[1] * step)) < density
    mask = full[::step, ::step]
    rows, cols = np.nonzero(mask)
    expected = None
    if rows.size:
        x0, x1, y0, y1 = cols.min(), cols.max(), rows.min(), rows.max()
        expected = (float(x0), float(y0), float(x1 - x0 + 1), float(y1 - y0 + 1))
    assert g.mask_to_box(mask) == expected
    assert g.mask_to_box(mask.astype(np.uint8) * 200) == expected


def test_box_iou() -> None:
    assert g.box_iou([0, 0, 10, 10], [0, 0, 10, 10]) == pytest.approx(1)
    assert g.box_iou([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)
    assert g.box_iou([0, 0, 1, 1], [5, 5, 1, 1]) == 0
