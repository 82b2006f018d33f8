"""Incremental reading of large JSON files (COCO annotation files, dataset manifests).

A 1,000,000-image dataset has a COCO file of about 1.5 GB and a manifest with a million
plans; ``json.load`` would hold all of it (several times its size as Python objects). Here
only one record is alive at a time: :func:`iter_records` walks the file with ``ijson``'s
event parser (its C backend, yajl2_c) and builds each element of the arrays asked for, and
every other top-level value whole.

Why ijson rather than reading robcompose's known layout (one record per line, see
``export/coco.py``): the report also reads COCO files written by other tools (``--real``,
or a robcompose file re-saved by CVAT or Datumaro), which have any layout. ijson is the
well-kept incremental parser for Python (regular releases, 3.6.0 in 2026, C backend,
wheels for every platform); hand-writing a tokenizer would be slower and less tested.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

from robcompose.errors import InputError, OptionalDependencyError


def require_ijson() -> Any:
    """The ijson module, or :class:`OptionalDependencyError` with the install hint."""
    try:
        import ijson
    except ImportError as exc:  # pragma: no cover - the [report] extra installs it
        raise OptionalDependencyError("ijson", "report", "robcompose report") from exc
    return ijson


def _first_line(exc: BaseException) -> str:
    """yajl's messages point at the error over three lines; the CLI prints one."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[0] if lines else type(exc).__name__


def iter_records(
    f: IO[bytes], arrays: tuple[str, ...], *, where: str | Path
) -> Iterator[tuple[str, Any]]:
    """``(key, value)`` in file order for a JSON object read from the binary file ``f``:
    one pair per *element* of the top-level arrays named in ``arrays`` (``key`` = the
    array's name), and one pair per other top-level key with its whole value.

    Numbers come as ``int`` or ``float`` (never ``Decimal``). Raises :class:`InputError`
    naming ``where`` on malformed JSON or when the top level is not an object.
    """
    ijson = require_ijson()
    builder: Any = None
    key: str | None = None
    in_array = False
    depth = 0  # nesting depth inside the current top-level value
    try:
        for prefix, event, value in ijson.parse(f, use_float=True):
            if prefix == "" and depth == 0:
                if event == "start_map":
                    continue
                if event == "end_map":
                    return
                if event == "map_key":
                    key = str(value)
                    continue
                raise InputError("expected a JSON object at the top level", where=where)
            assert key is not None  # a top-level map key always comes first
            if depth == 0:
                in_array = key in arrays and event == "start_array"
                if in_array:
                    depth = 1
                    continue
                if event in ("start_map", "start_array"):
                    builder = ijson.ObjectBuilder()
                    builder.event(event, value)
                    depth = 1
                    continue
                yield key, value  # a scalar top-level value
                continue
            if in_array and depth == 1:
                if event == "end_array":
                    depth = 0
                    in_array = False
                    continue
                if event in ("start_map", "start_array"):
                    builder = ijson.ObjectBuilder()
                    builder.event(event, value)
                    depth = 2
                    continue
                yield key, value  # a scalar array element
                continue
            builder.event(event, value)
            if event in ("start_map", "start_array"):
                depth += 1
            elif event in ("end_map", "end_array"):
                depth -= 1
                if depth == (1 if in_array else 0):
                    yield key, builder.value
                    builder = None
    except ijson.JSONError as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc
    except UnicodeDecodeError as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc
    raise InputError("truncated JSON (the top-level object never closes)", where=where)


def iter_array(f: IO[bytes], key: str, *, where: str | Path) -> Iterator[Any]:
    """The elements of the top-level array ``key`` of the JSON object read from ``f``, one
    at a time (none if the key is absent), built by ijson's C backend in one pass.

    Measured (benchmarks/report_memory.py): a pass of ``ijson.items`` costs about a fifth
    of :func:`iter_records`' Python loop over parse events, so three passes (categories,
    annotations, images) over a COCO file beat one pass of events by about two times.
    """
    ijson = require_ijson()
    try:
        yield from ijson.items(f, f"{key}.item", use_float=True)
    except ijson.JSONError as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc


def read_value(f: IO[bytes], key: str, *, where: str | Path) -> Any:
    """The value of the top-level ``key`` of the JSON object read from ``f`` (None if
    absent); reading stops as soon as it is complete."""
    ijson = require_ijson()
    try:
        return next(iter(ijson.items(f, key, use_float=True)), None)
    except ijson.JSONError as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc
    except (UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"cannot read JSON: {_first_line(exc)}", where=where) from exc


def open_json(path: Path) -> IO[bytes]:
    """``path`` opened for :func:`iter_records`; :class:`InputError` naming it if absent."""
    if not path.is_file():
        raise InputError("file not found", where=path)
    try:
        return path.open("rb")
    except OSError as exc:
        raise InputError(f"cannot open: {exc.strerror}", where=path) from exc
