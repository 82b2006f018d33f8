"""``robcompose app``: start the web workbench."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from robcompose.errors import OptionalDependencyError

if TYPE_CHECKING:
    pass


@click.command("app")
@click.option(
    "--project",
    "project_dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=Path("workbench-project"),
    show_default=True,
    help="Project folder holding uploads, masks, the crop library, recipes and previews.",
)
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", type=click.IntRange(0, 65535), default=None, help="Port (default: free).")
@click.option(
    "--max-upload-mb",
    type=click.IntRange(1, 4096),
    default=50,
    show_default=True,
    help="Largest accepted upload, in MiB.",
)
def app_command(project_dir: Path, host: str, port: int | None, max_upload_mb: int) -> None:
    """Start the web workbench (cropping, heading alignment, recipe preview) on HOST:PORT."""
    import importlib.util

    if importlib.util.find_spec("gradio") is None:
        raise OptionalDependencyError("gradio", "app", "robcompose app")
    from robcompose.workbench.app import launch
    from robcompose.workbench.project import Project

    project = Project.open(project_dir, max_upload_bytes=max_upload_mb * 1024 * 1024)
    launch(project, host=host, port=port)
