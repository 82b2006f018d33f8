"""One module per workbench view; each ``build`` adds its components to the open Blocks."""
