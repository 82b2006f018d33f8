"""Applications built on robcompose's public API (not imported by the package itself)."""
