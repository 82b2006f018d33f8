"""Image file I/O with one-line errors that name the file, and atomic writes.

Arrays are ``uint8``; colour images are BGR (OpenCV order) ``(H, W, 3)``, with alpha BGRA
``(H, W, 4)``; masks ``(H, W)``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable, Iterator
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.errors import InputError, OutputError

Image = NDArray[np.uint8]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")


def read_image(path: str | Path, *, mode: str = "color") -> Image:
    """Read an image file.

    ``mode``: ``"color"`` -> BGR ``(H, W, 3)``; ``"unchanged"`` -> as stored (grey, BGR or
    BGRA); ``"gray"`` -> ``(H, W)``. Raises :class:`InputError` naming the file when it is
    missing, not a file, or cannot be decoded (truncated, corrupt, not an image).
    """
    p = Path(path)
    if not p.exists():
        raise InputError("file not found", where=p)
    if not p.is_file():
        raise InputError("not a file", where=p)
    flags = {
        "color": cv2.IMREAD_COLOR,
        "unchanged": cv2.IMREAD_UNCHANGED,
        "gray": cv2.IMREAD_GRAYSCALE,
    }[mode]
    data = np.fromfile(str(p), dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise InputError("cannot decode image (corrupt, truncated or not an image)", where=p)
    if _is_truncated(p, data):
        raise InputError("image file is truncated", where=p)
    if image.dtype == np.uint16:  # 16-bit PNG/TIFF: scale to 8 bits
        image = (image // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise InputError(f"unsupported pixel type {image.dtype}", where=p)
    return np.ascontiguousarray(image, dtype=np.uint8)


def _is_truncated(path: Path, data: NDArray[np.uint8]) -> bool:
    """OpenCV decodes truncated JPEG/PNG files with a warning only; check their end markers."""
    suffix = path.suffix.lower()
    if suffix in (".jpg", ".jpeg"):
        tail = data[-64:].tobytes()
        return b"\xff\xd9" not in tail
    if suffix == ".png":
        return b"IEND" not in data[-32:].tobytes()
    return False


def encode_image(image: Image, suffix: str, *, jpeg_quality: int = 95) -> bytes:
    """Encode to ``.png`` or ``.jpg`` bytes (deterministic for equal input)."""
    params: list[int] = []
    if suffix.lower() in (".jpg", ".jpeg"):
        params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)]
    elif suffix.lower() == ".png":
        params = [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(suffix, image, params)
    if not ok:
        raise OutputError(f"cannot encode image as {suffix}")
    return buf.tobytes()


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_image(path: str | Path, image: Image, *, jpeg_quality: int = 95) -> None:
    """Encode by the path's suffix and write atomically."""
    p = Path(path)
    write_bytes_atomic(p, encode_image(image, p.suffix, jpeg_quality=jpeg_quality))


def read_video_frames(path: str | Path) -> list[Image]:
    """Decode every frame of a video file with OpenCV, BGR ``(H, W, 3)`` each."""
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    cap = cv2.VideoCapture(str(p))
    frames: list[Image] = []
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(np.asarray(frame, dtype=np.uint8))
    finally:
        cap.release()
    if not frames:
        raise InputError("cannot decode any frame from the video", where=p)
    return frames


def count_video_frames(path: str | Path) -> int:
    """Number of frames OpenCV can read from a video (a demux pass with ``grab``, no colour
    conversion; container frame counts are often wrong). Raises :class:`InputError` when the
    file is missing or has no readable frame."""
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    cap = cv2.VideoCapture(str(p))
    count = 0
    try:
        while cap.grab():
            count += 1
    finally:
        cap.release()
    if count == 0:
        raise InputError("cannot decode any frame from the video", where=p)
    return count


def iter_video_frames(path: str | Path, indices: Iterable[int] | None = None) -> Iterator[Image]:
    """Decode a video's frames one at a time (memory stays one frame), BGR ``(H, W, 3)``.

    With ``indices`` (ascending), only those frames are decoded and yielded. Raises
    :class:`InputError` naming the file when it is missing or ends before a wanted frame.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError("file not found", where=p)
    wanted = None if indices is None else iter(indices)
    target = None if wanted is None else next(wanted, None)
    cap = cv2.VideoCapture(str(p))
    try:
        index = 0
        while wanted is None or target is not None:
            if not cap.grab():
                if index == 0:
                    raise InputError("cannot decode any frame from the video", where=p)
                if wanted is not None:
                    raise InputError(f"the video has {index} frames, not frame {target}", where=p)
                return
            if target is None or index == target:
                ok, frame = cap.retrieve()
                if not ok:
                    raise InputError(f"cannot decode frame {index}", where=p)
                yield np.asarray(frame, dtype=np.uint8)
                if wanted is not None:
                    target = next(wanted, None)
            index += 1
    finally:
        cap.release()
