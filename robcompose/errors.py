"""The error hierarchy. Every error a user can cause is a :class:`RobcomposeError`.

The CLI prints ``str(error)`` as one line and exits 1; ``--debug`` re-raises with the cause
chain. The message always names what to fix: a recipe field path, a file, or an option.
"""

from __future__ import annotations

from pathlib import Path


class RobcomposeError(Exception):
    """Root of robcompose's errors, with the thing to fix as context.

    ``where`` is a recipe field path (``robot_types.sphero.size_px``), a file path or an
    option name (``--heading``); the one-line message reads ``where: message``.
    """

    def __init__(self, message: str, *, where: str | Path | None = None) -> None:
        self.message = message
        self.where = None if where is None else str(where)
        super().__init__(self.__str__())

    def __str__(self) -> str:
        return f"{self.where}: {self.message}" if self.where else self.message


class RecipeError(RobcomposeError):
    """The recipe is invalid: ``where`` is the field path. ``in_recipe`` marks an error of
    the recipe file's own fields (set by :func:`robcompose.recipe.parse_recipe`): its
    ``where`` is a key of the YAML even where a command has a flag of the same name
    (``seed``, ``count``), so the CLI never renames it to the flag."""

    in_recipe = False


class InputError(RobcomposeError):
    """An input file or option is missing, unreadable or inconsistent."""


class LibraryError(RobcomposeError):
    """The crop library is missing, inconsistent, or cannot give what was asked."""


class OutputError(RobcomposeError):
    """The output location cannot be written as asked (exists, read-only, full)."""


class OptionalDependencyError(RobcomposeError):
    """A feature needs an optional extra that is not installed."""

    def __init__(self, package: str, extra: str, feature: str) -> None:
        super().__init__(
            f"{feature} needs the optional package '{package}': pip install 'robcompose[{extra}]'",
            where=feature,
        )
