"""Contact sheets of the report: dataset frames with their labels drawn, and a library's
aligned crops with heading arrows. BGR uint8 images, written as PNG."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from robcompose.crops.library import CropLibrary
from robcompose.dataset import image_path
from robcompose.errors import RobcomposeError
from robcompose.geometry import heading_to_vector
from robcompose.images import Image, read_image, write_image
from robcompose.preview import draw_annotations, tile
from robcompose.records import CropRecord, Sample

CROPS_PER_IDENTITY = 6
CELL = 112
"""Side of one crop cell of the library sheet, px."""


def dataset_sheet(
    root: Path, samples: Sequence[Sample], categories: tuple[str, ...], out: Path
) -> tuple[Path | None, list[str]]:
    """Frames of ``samples`` (``root/images/<split>/<file_name>``) with boxes, labels and
    heading arrows drawn (:func:`robcompose.preview.draw_annotations`), tiled 4 wide. Returns the
    PNG (None when no frame could be read) and one warning per unreadable frame."""
    frames, warnings = [], []
    for s in samples:
        path = image_path(root, s.split, s.file_name)
        try:
            frame = read_image(path)
        except RobcomposeError as exc:
            warnings.append(f"contact sheet: {exc}")
            continue
        frames.append(draw_annotations(frame, s, categories))
    if not frames:
        return None, warnings
    write_image(out, tile(frames, columns=4, tile_width=400))
    return out, warnings


def _checker(h: int, w: int) -> Image:
    yy, xx = np.mgrid[0:h, 0:w]
    grey = np.where(((yy // 8) + (xx // 8)) % 2 == 0, 200, 160).astype(np.uint8)
    return np.repeat(grey[..., None], 3, axis=2)


def crop_cell(rgba: Image, label: str) -> Image:
    """One aligned BGRA crop scaled into a ``CELL`` square over a checkerboard (so
    transparency shows), with its heading arrow (front along +x, heading 0:
    ``geometry.heading_to_vector(0)``) from its centre, and ``label`` under it."""
    h, w = rgba.shape[:2]
    scale = (CELL - 24) / max(h, w)
    nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
    small = cv2.resize(
        rgba, (nw, nh), interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR
    )
    cell = _checker(CELL, CELL)
    x0, y0 = (CELL - nw) // 2, (CELL - 16 - nh) // 2 + 2
    a = small[..., 3:4].astype(np.float32) / 255.0
    region = cell[y0 : y0 + nh, x0 : x0 + nw].astype(np.float32)
    cell[y0 : y0 + nh, x0 : x0 + nw] = (
        (small[..., :3] * a + region * (1 - a)).round().astype(np.uint8)
    )
    cx, cy = x0 + nw / 2.0, y0 + nh / 2.0
    dx, dy = heading_to_vector(0.0)
    length = max(nw, nh) / 2.0 + 6
    cv2.arrowedLine(
        cell,
        (round(cx), round(cy)),
        (round(cx + dx * length), round(cy + dy * length)),
        (0, 0, 255),
        2,
        cv2.LINE_AA,
        tipLength=0.25,
    )
    cv2.rectangle(cell, (0, CELL - 16), (CELL - 1, CELL - 1), (0, 0, 0), -1)
    cv2.putText(
        cell,
        label[:18],
        (3, CELL - 4),
        cv2.FONT_HERSHEY_SIMPLEX,
        0.36,
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return cell


def library_sheet(
    library: CropLibrary, records: Sequence[CropRecord], out: Path
) -> tuple[Path | None, list[str]]:
    """Up to :data:`CROPS_PER_IDENTITY` crops per identity (evenly spread over its ids),
    one row per identity. Returns the PNG and one warning per unreadable crop."""
    by_ident: dict[str, list[CropRecord]] = {}
    for r in records:
        by_ident.setdefault(f"{r.robot_type}/{r.identity}", []).append(r)
    rows: list[list[Image]] = []
    warnings = []
    for key in sorted(by_ident):
        recs = by_ident[key]
        pick = sorted(
            {round(v) for v in np.linspace(0, len(recs) - 1, min(CROPS_PER_IDENTITY, len(recs)))}
        )
        cells = []
        for i in pick:
            try:
                rgba = library.load_rgba(recs[i])
            except RobcomposeError as exc:
                warnings.append(f"contact sheet: {exc}")
                continue
            cells.append(crop_cell(rgba, recs[i].id))
        if not cells:
            continue
        head = np.full((CELL, 150, 3), 40, np.uint8)
        cv2.putText(
            head,
            key[:20],
            (6, CELL // 2),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        rows.append([head, *cells])
    if not rows:
        return None, warnings
    width = max(len(r) for r in rows)
    blank = np.full((CELL, CELL, 3), 40, np.uint8)
    write_image(out, np.vstack([np.hstack(r + [blank] * (width - len(r))) for r in rows]))
    return out, warnings
