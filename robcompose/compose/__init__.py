"""Stage 2 of the pipeline: per-image plans drawn from (seed, index), rendered purely."""
