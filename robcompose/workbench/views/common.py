"""Small helpers the views share: error reporting into a view's status line, form-field
parsing and the library-changed hub that refreshes views after a save."""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import gradio as gr

from robcompose.errors import InputError, RobcomposeError

F = TypeVar("F", bound=Callable[..., Any])

PROBLEM = "**Problem:** "
# The web framework's upload folder: <anything>/.cache/<hash>/ (a folder per upload).
_CACHE_PATH = re.compile(r"(?:(?:/[^\s/`'\"]+)*/)?\.cache/(?:gradio/)?[^\s/`'\"]+/")


def clean(text: str, root: Path) -> str:
    """``text`` without internal paths: upload-folder prefixes dropped (``fake.png``, not
    ``.cache/<hash>/fake.png``) and the project folder written as relative paths."""
    text = _CACHE_PATH.sub("", text)
    return text.replace(f"{root}/", "").replace(str(root), "the project folder")


def problem(exc: RobcomposeError, root: Path) -> str:
    """The status-line text of an error: one line, no internal path."""
    return PROBLEM + clean(str(exc), root)


def reports(root: Path, outputs: int, status: int = -1) -> Callable[[F], F]:
    """Decorate a handler with ``outputs`` outputs whose ``status``-th is the view's status
    line: a :class:`RobcomposeError` becomes that line's text and every other output is left
    as it was (``gr.skip()``), so no error badge covers a control; the next action's status
    replaces it."""

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return fn(*args, **kwargs)
            except RobcomposeError as exc:
                out: list[Any] = [gr.skip()] * outputs
                out[status] = problem(exc, root)
                return out[0] if outputs == 1 else tuple(out)

        return wrapper  # type: ignore[return-value]

    return decorate


def clear_problems(*lines: str | None) -> Any:
    """Outputs for the status lines of a view that an action did not write: a line showing
    a problem is emptied (an error shows until the next action), any other is left as it
    is (``gr.skip()``). Chain it after the action: ``event.then(clear_problems, L, L)``."""
    out = ["" if (line or "").startswith(PROBLEM) else gr.skip() for line in lines]
    return out[0] if len(out) == 1 else tuple(out)


def ui_words(text: str, words: tuple[tuple[str, str], ...]) -> str:
    """``text`` (a library message) with each command-line phrase of ``words`` replaced by
    the view's own control for it: ``(("use --overwrite", "tick 'Replace ...'"), ...)``,
    longer phrases first."""
    for flag, replacement in words:
        text = text.replace(flag, replacement)
    return text


def split_tags(text: str | None) -> list[str]:
    """``"lighting=dim, floor=grey"`` -> ``["lighting=dim", "floor=grey"]``, the items
    :func:`robcompose.crops.parse_tags` (the CLI's ``--tag`` parser) checks."""
    return [part.strip() for part in (text or "").split(",") if part.strip()]


def need(value: str | None, what: str) -> str:
    """``value`` stripped, or an :class:`InputError` naming the empty field."""
    if value is None or not str(value).strip():
        raise InputError("must not be empty", where=what)
    return str(value).strip()


def heading_field(value: float | None, what: str = "heading") -> float:
    """A heading typed into a form: degrees in [0, 360), else :class:`InputError`
    (400 or -5 are refused, not wrapped: a typo should not become a label)."""
    if value is None:
        raise InputError("type the heading in degrees, 0 <= heading < 360", where=what)
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v < 360.0:
        raise InputError(f"must be in [0, 360) degrees, got {v:g}", where=what)
    return v


@dataclass
class LibraryHub:
    """Views that write the library register their save events; views that show it register
    a refresh. :meth:`wire` chains every refresh after every save (call once at the end)."""

    saves: list[Any] = field(default_factory=list)
    refreshes: list[tuple[Any, list[Any], list[Any]]] = field(default_factory=list)

    def saved(self, event: Any) -> Any:
        self.saves.append(event)
        return event

    def refresh(self, fn: Any, inputs: list[Any], outputs: list[Any]) -> None:
        self.refreshes.append((fn, inputs, outputs))

    def wire(self) -> None:
        for event in self.saves:
            for fn, inputs, outputs in self.refreshes:
                event.then(fn, inputs, outputs)
