"""The base pydantic model and value types that every recipe model (recipe, realism) shares.

One home for them so the rules cannot drift apart: unknown keys are errors, models are
frozen, and NaN or infinity is never accepted as a size, weight, fraction or range bound.
"""

from __future__ import annotations

from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field


class RecipeModel(BaseModel):
    """Base of every recipe model: ``extra="forbid"``, frozen, finite floats only."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


def check_range(value: tuple[float, float]) -> tuple[float, float]:
    """An inclusive ``[min, max]`` pair with ``min <= max`` (else ValueError)."""
    if value[0] > value[1]:
        raise ValueError(f"range [min, max] needs min <= max, got [{value[0]}, {value[1]}]")
    return value


Fraction = Annotated[float, Field(ge=0.0, le=1.0)]
"""A float in ``[0, 1]``."""
Name = Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9._-]+$")]
"""A type, identity, split, source or export name: letters, digits, ``. _ -``."""
PositiveRange = Annotated[
    tuple[Annotated[float, Field(gt=0)], Annotated[float, Field(gt=0)]],
    AfterValidator(check_range),
]
"""Inclusive ``[min, max]`` of positive floats (sampled uniformly)."""
NonNegRange = Annotated[
    tuple[Annotated[float, Field(ge=0)], Annotated[float, Field(ge=0)]],
    AfterValidator(check_range),
]
"""Inclusive ``[min, max]`` of floats >= 0 (sampled uniformly)."""
FractionRange = Annotated[tuple[Fraction, Fraction], AfterValidator(check_range)]
"""Inclusive ``[min, max]`` of fractions."""
AngleRange = Annotated[
    tuple[Annotated[float, Field(ge=-360, le=720)], Annotated[float, Field(ge=-360, le=720)]],
    AfterValidator(check_range),
]
"""Inclusive ``[min, max]`` of angles in degrees."""
CountRange = Annotated[
    tuple[Annotated[int, Field(ge=1)], Annotated[int, Field(ge=1)]],
    AfterValidator(check_range),
]
"""Inclusive ``[min, max]`` of positive integers (balanced over its values)."""
CountRange0 = Annotated[
    tuple[Annotated[int, Field(ge=0)], Annotated[int, Field(ge=0)]],
    AfterValidator(check_range),
]
"""Inclusive ``[min, max]`` of integers >= 0."""
