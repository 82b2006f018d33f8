"""The report page: one ``index.html`` with inline CSS, no script and no network, whose
figures are PNG files beside it (``figures/*.png``, relative links), so the folder opens
offline in any browser and can be zipped or copied whole."""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from typing import Any

_CSS = """
body{font-family:system-ui,sans-serif;margin:24px;max-width:1200px;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;border-bottom:1px solid #ccc;margin-top:2em}
table{border-collapse:collapse;margin:8px 0;font-size:.9em}
td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}
th{background:#f0f0f0}td:first-child,th:first-child{text-align:left}
.warn{background:#fff3cd;border:1px solid #e0c060;padding:8px 12px;margin:8px 0}
.ok{background:#e6f4e6;border:1px solid #8c8;padding:8px 12px;margin:8px 0}
img{max-width:100%;border:1px solid #ddd;margin:4px 0}
.fig{display:inline-block;vertical-align:top;margin-right:8px;max-width:100%}
pre{background:#f6f6f6;padding:8px;overflow:auto;font-size:.8em;max-height:400px}
.off{color:#b00;font-weight:bold}
"""


def esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str], *, first: str = "") -> str:
    """An HTML table of ``rows`` (dicts) with a header of ``columns``."""
    head = "".join(f"<th>{esc(c)}</th>" for c in ([first] if first else []) + list(columns))
    body = []
    for row in rows:
        cells = "".join(f"<td>{cell(row.get(c))}</td>" for c in columns)
        lead = f"<td>{esc(row.get(first, ''))}</td>" if first else ""
        body.append(f"<tr>{lead}{cells}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return esc(f"{value:.4g}")
    if isinstance(value, (dict, list)):
        return esc(json.dumps(value, sort_keys=True))
    return esc(value)


OFF_ITEMS = 2
"""A count is marked off its target when it differs from ``total * target`` by more than
this many items and by more than :data:`OFF_SHARE` of the total (the balancing schedules
keep counts within one item of their share, so small datasets stay unmarked)."""
OFF_SHARE = 0.02


def share_table(counts: Mapping[str, Mapping[str, Any]], what: str, name: str) -> str:
    """Counts with their share and the recipe's target share, the ones off their target
    (:data:`OFF_ITEMS`, :data:`OFF_SHARE`) marked."""
    rows = []
    total = sum(int(row.get(what) or 0) for row in counts.values())
    for key, row in counts.items():
        share, target = row.get("share"), row.get("target")
        gap = None if target is None else abs(int(row.get(what) or 0) - total * target)
        off = gap is not None and gap > OFF_ITEMS and gap > OFF_SHARE * total
        rows.append(
            f"<tr><td>{esc(key)}</td><td>{cell(row.get(what))}</td>"
            f"<td{' class=off' if off else ''}>"
            f"{'' if share is None else f'{100 * share:.1f} %'}</td>"
            f"<td>{'' if target is None else f'{100 * target:.1f} %'}</td></tr>"
        )
    return (
        f"<table><tr><th>{esc(name)}</th><th>{esc(what)}</th><th>share</th>"
        f"<th>recipe target</th></tr>{''.join(rows)}</table>"
    )


def warnings_block(warnings: Sequence[str], none: str = "No warnings.") -> str:
    if not warnings:
        return f'<div class="ok">{esc(none)}</div>'
    items = "".join(f"<li>{esc(w)}</li>" for w in warnings)
    return f'<div class="warn"><b>{len(warnings)} warning(s)</b><ul>{items}</ul></div>'


def figure(rel: str, alt: str) -> str:
    return f'<div class="fig"><img src="{esc(rel)}" alt="{esc(alt)}"></div>'


def page(title: str, sections: Sequence[tuple[str, str]]) -> str:
    """The whole page: a title, a table of contents and ``(heading, html)`` sections."""
    toc = "".join(f'<li><a href="#s{i}">{esc(h)}</a></li>' for i, (h, _) in enumerate(sections))
    body = "".join(
        f'<section id="s{i}"><h2>{esc(h)}</h2>{s}</section>' for i, (h, s) in enumerate(sections)
    )
    return (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        # An empty icon: the browser asks for no favicon.ico (no failed request offline).
        '<link rel="icon" href="data:,">'
        f"<title>{esc(title)}</title><style>{_CSS}</style></head>"
        f"<body><h1>{esc(title)}</h1><ul>{toc}</ul>{body}</body></html>\n"
    )
