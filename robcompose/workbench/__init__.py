"""The robcompose workbench: a Gradio app over the public crop and compose API.

Start it with ``robcompose app --project DIR``. Everything it makes is stored in the project
folder (:mod:`robcompose.workbench.project`), so a page refresh or a restart loses nothing.
"""
