"""The records shared by the stages check their invariants when they are made."""

from __future__ import annotations

import pytest

from robcompose.records import Prediction


def test_prediction_score_and_json() -> None:
    found = Prediction((10.0, 20.0, 30.0, 15.0), "sphero", 0.8)
    assert found.score == 0.8
    assert found.to_json() == {
        "bbox": [10.0, 20.0, 30.0, 15.0],
        "type": "sphero",
        "type_score": 0.8,
        "identity": None,
        "identity_score": None,
        "heading_deg": None,
        "heading_score": None,
        "score": 0.8,
    }
    read = Prediction((10.0, 20.0, 30.0, 15.0), "sphero", 0.8, "red", 0.5, 359.5, 0.9)
    assert read.score == pytest.approx(0.4)
    assert read.to_json()["heading_deg"] == 359.5


@pytest.mark.parametrize(
    ("kwargs", "what"),
    [
        ({"bbox": (0.0, 0.0, -1.0, 2.0)}, "bbox"),
        ({"type_score": 1.5}, "type_score"),
        ({"identity": "red", "identity_score": -0.1}, "identity_score"),
        ({"heading_deg": 360.0}, "heading_deg"),
        ({"identity": "red"}, "identity"),
    ],
)
def test_prediction_refuses_impossible_values(kwargs: dict[str, object], what: str) -> None:
    base: dict[str, object] = {"bbox": (0.0, 0.0, 4.0, 4.0), "robot_type": "t", "type_score": 0.5}
    with pytest.raises(ValueError, match=what):
        Prediction(**{**base, **kwargs})
