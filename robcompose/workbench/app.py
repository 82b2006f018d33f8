"""The workbench: one ``gr.Blocks`` with a frames panel and six views, served on loopback.

``build_app(project)`` makes the Blocks; ``launch(project, host, port)`` serves it with the
safety settings (no share link, files only from the project folder, an upload size limit).
Gradio is imported here, so import this module only where gradio is installed.
"""

from __future__ import annotations

import os

from robcompose.workbench.project import Project

# Next/previous crop in the Align view with the keyboard ("]"/"[" or PageDown/PageUp), except
# while typing in a field. Gradio buttons are reached by their elem_id.
KEYBOARD_JS = """
<script>
document.addEventListener("keydown", (event) => {
  const t = event.target;
  if (t && (t.tagName === "INPUT" || t.tagName === "TEXTAREA" || t.isContentEditable)) return;
  const ids = {"]": "align-next", "PageDown": "align-next",
               "[": "align-prev", "PageUp": "align-prev"};
  const id = ids[event.key];
  if (!id) return;
  const button = document.getElementById(id);
  if (button && button.offsetParent !== null) { event.preventDefault(); button.click(); }
});
</script>
"""

# Frame and crop galleries (elem_classes "wb-tiles"): the block label sits over the first
# row and each caption over its tile's bottom; room is made for both so every picture and
# crop shows whole.
CSS = """
.wb-status {font-family: monospace;}
.wb-tiles .grid-wrap {padding-top: 2.4rem;}
.wb-tiles .thumbnail-item > img {box-sizing: border-box; padding: 2px 2px 1.9rem 2px;}
"""


def build_app(project: Project):  # type: ignore[no-untyped-def]  # gr.Blocks, gradio untyped
    """The workbench Blocks for ``project`` (nothing is launched)."""
    import gradio as gr

    from robcompose.workbench.views import (
        align,
        auto_crop,
        calibrate,
        frames,
        library,
        manual_mask,
        recipe,
        report,
    )
    from robcompose.workbench.views.common import LibraryHub

    hub = LibraryHub()
    with gr.Blocks(title="robcompose workbench", analytics_enabled=False) as demo:
        gr.Markdown(f"# robcompose workbench\nProject folder: `{project.root}`")
        frame_panel = frames.build(project)
        with gr.Tabs():
            with gr.Tab("Auto crop", id="auto"):
                auto_crop.build(project, frame_panel, hub)
            with gr.Tab("Manual mask", id="manual"):
                manual_mask.build(project, frame_panel, hub)
            with gr.Tab("Library", id="library") as library_tab:
                library_refresh = library.build(project, frame_panel, hub)
            with gr.Tab("Align headings", id="align") as align_tab:
                align_refresh = align.build(project, demo, hub)
            with gr.Tab("Recipe and preview", id="recipe"):
                recipe.build(project, demo)
            with gr.Tab("Calibrate camera", id="calibrate"):
                calibrate.build(project, frame_panel, demo)
            with gr.Tab("Report", id="report"):
                report.build(project, demo)
        # A tab shows the library as it is on disk when opened (the CLI may have changed it)
        # and after every save in any view.
        library_tab.select(*library_refresh)
        align_tab.select(*align_refresh)
        demo.load(*library_refresh)
        hub.wire()
        frame_panel.wire(demo)
    return demo


def prepare_environment(project: Project) -> None:
    """Point gradio's temporary folder into the project and switch off its telemetry and
    huggingface_hub's (a lab tool on the loopback interface sends nothing out).

    Must run before gradio is first imported: gradio reads these variables at import time.
    """
    os.environ["GRADIO_TEMP_DIR"] = str(project.cache)
    os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
    os.environ["HF_HUB_DISABLE_TELEMETRY"] = "1"


def launch(project: Project, *, host: str = "127.0.0.1", port: int | None = None) -> None:
    """Serve the workbench until interrupted (blocks)."""
    prepare_environment(project)
    demo = build_app(project)
    demo.queue(default_concurrency_limit=1)
    demo.launch(
        server_name=host,
        server_port=port,
        share=False,
        inbrowser=False,
        allowed_paths=[str(project.root)],
        max_file_size=project.max_upload_bytes,
        show_error=True,
        ssr_mode=False,
        head=KEYBOARD_JS,
        css=CSS,
        footer_links=[],
    )
