"""Test-session settings that must hold before any test module imports gradio or
huggingface_hub: no telemetry threads (the workbench switches them off too,
``robcompose.workbench.app.prepare_environment``). A telemetry thread left running would
make ``executors.fork_is_safe()`` false for every later test in the same process."""

from __future__ import annotations

import os

os.environ["GRADIO_ANALYTICS_ENABLED"] = "False"
os.environ["HF_HUB_DISABLE_TELEMETRY"] = "1"
