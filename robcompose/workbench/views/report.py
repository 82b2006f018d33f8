"""Report: ``robcompose report`` of the project's crop library or one of its datasets.

The report is written to ``reports/<library|dataset name>/`` of the project (replaced on
every build: it is derived, never the user's data) by :func:`robcompose.report.write_report`,
the function behind the command; the view shows its warnings, its main table and its
figures, and names the ``index.html`` to open for the whole page.
"""

from __future__ import annotations

from typing import Any

import gradio as gr

from robcompose.errors import InputError
from robcompose.report import write_report
from robcompose.workbench.project import Project
from robcompose.workbench.views.common import need, reports

LIBRARY = "library"


def targets(project: Project) -> list[str]:
    """What can be reported: ``library`` and ``datasets/<name>`` per generated dataset."""
    out = [LIBRARY]
    if project.datasets.is_dir():
        out += [
            f"datasets/{d.name}"
            for d in sorted(project.datasets.iterdir())
            if (d / "manifest.json").is_file()
        ]
    return out


def table_rows(numbers: dict[str, Any]) -> list[list[Any]]:
    """The report's main table: per type and identity (and, for a dataset, split and
    background source) the count, its share and the recipe's target share (percent)."""

    def pct(v: float | None) -> str:
        return "" if v is None else f"{100 * v:.1f} %"

    if numbers["kind"] == "library":
        return [
            [
                f"identity {k}",
                v["crops"],
                ", ".join(f"{t} x{n}" for t, n in v["tags"].items()),
                f"{v['size_px']['median']} px",
                f"{v['heading_sectors_covered']}/{v['heading_sectors']} heading sectors",
            ]
            for k, v in numbers["identities"].items()
        ]
    rows = []
    for section, what in (
        ("splits", "images"),
        ("backgrounds", "images"),
        ("types", "instances"),
        ("identities", "instances"),
    ):
        for k, v in numbers[section].items():
            rows.append([f"{section[:-1]} {k}", v[what], pct(v["share"]), pct(v["target"]), what])
    return rows


def build_report(project: Project, target: str) -> tuple[str, str, list[list[Any]], list[Any]]:
    """Write the report of ``target`` (one of :func:`targets`); returns a status line,
    the warnings as Markdown, the table rows and the gallery items (path, caption)."""
    target = need(target, "report of")
    if target not in targets(project):
        raise InputError(
            f"no such library or dataset in the project: {target!r}", where="report of"
        )
    src = project.library_dir if target == LIBRARY else project.root / target
    out = project.root / "reports" / target.replace("datasets/", "dataset-")
    numbers = write_report(src, out, overwrite=True)
    warnings = numbers["warnings"]
    md = "\n".join(f"- {w}" for w in warnings) if warnings else "No warnings."
    what = (
        f"{numbers['counts']['images']} images, {numbers['counts']['instances']} robots"
        if numbers["kind"] == "dataset"
        else f"{numbers['crops']} crops"
    )
    status = (
        f"Report of `{target}` ({what}, {len(warnings)} warning(s)): "
        f"open `{project.relative(out / 'index.html')}` for the whole page."
    )
    gallery = [
        (str(out / rel), rel.split("/")[-1].removesuffix(".png")) for rel in numbers["figures"]
    ]
    return status, md, table_rows(numbers), gallery


def build(project: Project, demo: gr.Blocks) -> None:
    choices = targets(project)
    with gr.Row():
        which = gr.Dropdown(
            choices, value=LIBRARY, label="Report of", allow_custom_value=True, elem_id="report-of"
        )
        button = gr.Button("Build report", variant="primary", elem_id="report-build")
    status = gr.Markdown(elem_classes=["wb-status"], elem_id="report-status")
    warnings = gr.Markdown(elem_id="report-warnings")
    table = gr.Dataframe(
        headers=["what", "count", "share / tags", "target / size", "of / headings"],
        value=[],
        label="Counts (share of the total; the recipe's target share)",
        interactive=False,
        elem_id="report-table",
    )
    gallery = gr.Gallery(label="Figures", columns=3, height="auto", elem_id="report-figures")

    @reports(project.root, 4, status=0)
    def on_build(
        t: str,
        progress: gr.Progress = gr.Progress(track_tqdm=True),  # noqa: B008
    ) -> tuple[str, str, list[list[Any]], list[Any]]:
        return build_report(project, t)

    demo.load(lambda: gr.update(choices=targets(project)), None, [which])
    button.click(on_build, [which], [status, warnings, table, gallery], api_name="report_build")
