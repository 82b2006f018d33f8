"""The report's figures: matplotlib (Agg backend, no display) drawn to PNG files.

Every function takes numbers (counts, :class:`~robcompose.report.hist.Histogram`) and a
target path and writes one PNG. Polar heading plots follow CONVENTIONS.md: 0 degrees
points right (+x), angles grow counter-clockwise as seen on screen, so the plot reads like
the image.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robcompose.errors import OptionalDependencyError
from robcompose.report.hist import Histogram

DPI = 100


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError as exc:  # pragma: no cover - the [report] extra installs it
        raise OptionalDependencyError("matplotlib", "report", "robcompose report") from exc
    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def require() -> None:
    """Raise :class:`OptionalDependencyError` (with the install hint) unless the
    ``[report]`` extra (matplotlib, ijson) is installed."""
    _plt()
    from robcompose.report.stream import require_ijson

    require_ijson()


def _save(fig: Any, path: Path, *, tight: bool = True) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    # tight_layout costs one extra draw (bbox_inches="tight" another): polar grids lay out
    # themselves with fixed margins instead.
    if tight:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI, metadata={"Software": None})
    _plt().close(fig)
    return path


def bars(
    path: Path,
    title: str,
    counts: Mapping[str, int],
    targets: Mapping[str, float] | None = None,
    *,
    ylabel: str = "share",
) -> Path:
    """Bars of each key's share of the total, with the target share as a black tick."""
    plt = _plt()
    keys = list(counts) if targets is None else sorted(set(counts) | set(targets))
    total = sum(counts.values()) or 1
    shares = [counts.get(k, 0) / total for k in keys]
    fig, ax = plt.subplots(figsize=(max(4.0, 0.55 * len(keys) + 2), 3.2))
    x = np.arange(len(keys))
    ax.bar(x, shares, color="#4c8bd6", label="in the dataset")
    if targets:
        t = [targets.get(k, math.nan) for k in keys]
        ax.scatter(x, t, marker="_", s=600, color="black", linewidths=2, label="recipe target")
        ax.legend(loc="upper right", fontsize=8)
    for xi, k in zip(x, keys, strict=True):
        ax.annotate(
            str(counts.get(k, 0)),
            (xi, 0),
            ha="center",
            va="bottom",
            fontsize=7,
            color="white",
            xytext=(0, 2),
            textcoords="offset points",
        )
    ax.set_xticks(
        x,
        keys,
        rotation=30 if len(keys) > 4 else 0,
        ha="right" if len(keys) > 4 else "center",
        fontsize=8,
    )
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    return _save(fig, path)


def polar_headings(
    path: Path, title: str, hists: Mapping[str, Histogram], *, columns: int = 4
) -> Path:
    """One polar histogram per key (bins of the histograms), 0 deg to the right, CCW."""
    plt = _plt()
    keys = list(hists)
    cols = max(1, min(columns, len(keys)))
    rows = max(1, math.ceil(len(keys) / cols))
    fig = plt.figure(figsize=(2.6 * cols, 2.7 * rows + 0.6))
    for i, key in enumerate(keys):
        h = hists[key]
        ax = fig.add_subplot(rows, cols, i + 1, projection="polar")
        ax.set_theta_zero_location("E")  # 0 deg = +x (right)
        ax.set_theta_direction(1)  # counter-clockwise on screen
        edges = np.deg2rad(h.edges)
        counts = h.counts
        ax.bar(
            edges[:-1],
            counts,
            width=np.diff(edges),
            align="edge",
            color="#e07b39",
            edgecolor="white",
            linewidth=0.3,
        )
        if h.n:
            ax.axhline(h.n / h.bins, color="black", linewidth=0.8, linestyle="--")
        ax.set_title(f"{key} (n={h.n})", fontsize=8)
        ax.tick_params(labelsize=6)
        ax.set_yticks([])  # radial ticks and four angle ticks: drawing polar grids is slow
        ax.set_xticks(np.deg2rad([0, 90, 180, 270]))
    fig.suptitle(title + " (dashed: uniform)", fontsize=10)
    top = 1.0 - 0.8 / fig.get_figheight()
    fig.subplots_adjust(left=0.04, right=0.96, bottom=0.04, top=top, wspace=0.35, hspace=0.5)
    return _save(fig, path, tight=False)


def histograms(
    path: Path,
    title: str,
    hists: Mapping[str, Histogram],
    xlabel: str,
    *,
    trim: bool = True,
) -> Path:
    """Step histograms of several keys on one axis (fractions of each key's count)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.2))
    lo, hi = math.inf, -math.inf
    for key, h in hists.items():
        if h.n == 0:
            continue
        counts, edges = h.counts, h.edges
        ax.stairs(counts / h.n, edges, label=f"{key} (n={h.n})", linewidth=1.2)
        nz = np.flatnonzero(counts)
        lo, hi = min(lo, edges[nz[0]]), max(hi, edges[nz[-1] + 1])
    if trim and math.isfinite(lo):
        pad = 0.05 * (hi - lo)
        ax.set_xlim(lo - pad, hi + pad)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("fraction")
    ax.set_title(title, fontsize=10)
    if any(h.n for h in hists.values()):
        ax.legend(fontsize=7)
    return _save(fig, path)


def distributions(
    path: Path, title: str, panels: Mapping[str, Mapping[str, Sequence[float]]], *, columns: int = 3
) -> Path:
    """One panel per key of ``panels`` (its x label), each with histograms of a few sample
    sets (e.g. composites and real frames) on shared bins, as densities."""
    plt = _plt()
    keys = list(panels)
    cols = max(1, min(columns, len(keys)))
    rows = max(1, math.ceil(len(keys) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.6 * cols, 2.7 * rows), squeeze=False)
    for ax in axes.ravel()[len(keys) :]:
        ax.set_visible(False)
    for ax, key in zip(axes.ravel(), keys, strict=False):
        series = panels[key]
        values = [np.asarray(v, np.float64) for v in series.values() if len(v)]
        if values:
            allv = np.concatenate(values)
            lo, hi = float(np.min(allv)), float(np.max(allv))
            edges = np.linspace(lo, hi if hi > lo else lo + 1.0, 31)
            for name, v in series.items():
                if len(v):
                    ax.hist(
                        v,
                        bins=edges,
                        histtype="step",
                        density=True,
                        linewidth=1.4,
                        label=f"{name} (n={len(v)})",
                    )
            ax.legend(fontsize=6)
        ax.set_xlabel(key, fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=10)
    return _save(fig, path)
