"""The camera block text shared by ``robcompose calibrate`` and the workbench's Calibrate view."""

from __future__ import annotations

import numpy as np
import yaml

from robcompose.compose.calibration import camera_block_yaml, reprojection_summary
from robcompose.recipe import parse_recipe


def test_camera_block_reads_back_as_floats_and_validates() -> None:
    # Perspective terms like 1e-05 print without a decimal point, which PyYAML would read
    # as a string; the block must give numbers.
    h = np.array([[2.0, 0.3, 20.0], [0.1, 1.6, 15.0], [1e-05, -3e-20, 1.0]])
    text = camera_block_yaml(h, 250.5)
    camera = yaml.safe_load(text)["camera"]
    got = camera["homography"]
    assert all(isinstance(v, int | float) for row in got for v in row)
    assert np.allclose(np.asarray(got, np.float64), h, rtol=1e-9, atol=0)
    assert camera["height_cm"] == 250.5
    # Written by yaml.safe_dump, so no comment beside the key: the units on the line above.
    assert text.splitlines()[0].endswith("homography: floor cm -> image px")
    assert text.splitlines()[1] == "camera:"
    assert len(text.splitlines()) == 7  # one line per homography row
    recipe = {
        "library": "lib",
        "backgrounds": [{"name": "lab", "path": "bg", "camera": camera}],
        "robot_types": {"sphero": {"size_px": [20, 24]}},
    }
    assert parse_recipe(recipe).backgrounds[0].camera is not None
    assert "height_cm" not in camera_block_yaml(h, None)


def test_reprojection_summary_is_one_line() -> None:
    line = reprojection_summary([0.25, 1.5, 0.0])
    assert line == "reprojection error, px: max 1.500, per point: 0.250, 1.500, 0.000"
