"""Small helpers the views share: error translation and argument parsing of form fields."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

import gradio as gr

from robcompose.errors import InputError, RobcomposeError

F = TypeVar("F", bound=Callable[..., Any])


def user_errors(fn: F) -> F:
    """Show a :class:`RobcomposeError` as a one-line ``gr.Error`` toast (no traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except RobcomposeError as exc:
            raise gr.Error(str(exc), print_exception=False) from exc

    return wrapper  # type: ignore[return-value]


def split_tags(text: str | None) -> list[str]:
    """``"lighting=dim, floor=grey"`` -> ``["lighting=dim", "floor=grey"]``, the items
    :func:`robcompose.crops.parse_tags` (the CLI's ``--tag`` parser) checks."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


def need(value: str | None, what: str) -> str:
    """``value`` stripped, or an :class:`InputError` naming the empty field."""
    if value is None or not str(value).strip():
        raise InputError("must not be empty", where=what)
    return str(value).strip()
