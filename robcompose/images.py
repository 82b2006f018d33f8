"""Image file I/O with one-line errors that name the file, and atomic writes.

Arrays are ``uint8``; colour images are BGR (OpenCV order) ``(H, W, 3)``, with alpha BGRA
``(H, W, 4)``; masks ``(H, W)``.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import struct
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from robcompose.errors import InputError, OutputError

Image = NDArray[np.uint8]


@functools.cache
def _umask() -> int:
    """The process umask, read once on first use (reading it means setting it back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v")
MAX_IMAGE_PIXELS = 200_000_000
"""Largest image (width x height) robcompose decodes: 200 megapixels, 600 MB as BGR. A
larger one is refused from its header, before any pixel buffer is allocated."""


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header says: size in pixels as displayed (after the EXIF
    orientation, which OpenCV applies when decoding in colour or grey), whether it stores
    alpha (an alpha band or a PNG ``tRNS`` transparency), whether it is grey (one band),
    its EXIF orientation (1-8, 1 = as stored) and Pillow's format name (``PNG``, ``JPEG``)."""

    width: int
    height: int
    alpha: bool
    grey: bool = False
    orientation: int = 1
    format: str = ""


_ALPHA_MODES = frozenset({"RGBA", "RGBa", "LA", "La", "PA"})
_GREY_MODES = frozenset({"1", "L", "LA", "La", "I", "I;16", "I;16B", "I;16L", "F"})
_ORIENTATION_TAG = 0x0112


def read_header(data: bytes) -> ImageHeader | None:
    """The header of the image whose file starts with ``data`` (64 KiB suffice for the
    formats OpenCV reads), parsed by Pillow without decoding a pixel; None when Pillow
    cannot identify it from these bytes. Pillow, not hand-written marker parsers: it
    reads every format's header, EXIF included, as the format's own library does."""
    from PIL import Image as PILImage
    from PIL import UnidentifiedImageError

    try:
        with warnings.catch_warnings():
            # Our own limit (check_pixel_limit) decides, not Pillow's bomb warning.
            warnings.simplefilter("ignore", PILImage.DecompressionBombWarning)
            with PILImage.open(io.BytesIO(data)) as im:
                width, height = im.size
                mode, fmt = im.mode, str(im.format or "")
                alpha = mode in _ALPHA_MODES or "transparency" in im.info
                orientation = _pil_orientation(im)
    except PILImage.DecompressionBombError:
        # Pillow refuses above twice its own limit (~358 MP), far above ours: say so.
        return ImageHeader(MAX_IMAGE_PIXELS + 1, 1, False)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError, struct.error):
        return None
    if orientation >= 5:  # 5-8 turn the frame by 90 degrees for display
        width, height = height, width
    return ImageHeader(width, height, alpha, mode in _GREY_MODES, orientation, fmt)


def _pil_orientation(im: Any) -> int:
    """EXIF Orientation of an opened (not loaded) Pillow image; 1 when absent or unreadable."""
    if im.format == "PNG" and "exif" not in im.info:
        return 1  # getexif() would decode the pixels to look for an eXIf chunk after them
    try:
        value = im.getexif().get(_ORIENTATION_TAG, 1)
    except (OSError, ValueError, SyntaxError, KeyError, TypeError, struct.error):
        return 1
    return value if isinstance(value, int) and 1 <= value <= 8 else 1


def exif_orientation(data: bytes) -> int:
    """The EXIF Orientation (1-8; 1 = as stored) of the image file starting with ``data``
    (JPEG APP1, PNG eXIf, TIFF, WebP); 1 when there is none or it cannot be read."""
    header = read_header(data)
    return 1 if header is None else header.orientation


def is_truncated(head: bytes, tail: bytes) -> bool:
    """Whether a PNG or JPEG file (told by its first bytes ``head``, whatever its name) is
    cut short: its end marker (PNG ``IEND``, JPEG EOI) is not within its last 64 bytes
    ``tail``. OpenCV decodes such files with a warning only. Other formats: False."""
    if head[:8] == b"\x89PNG\r\n\x1a\n":
        return b"IEND" not in tail[-64:]
    if head[:2] == b"\xff\xd8":
        return b"\xff\xd9" not in tail[-64:]
    return False


def check_pixel_limit(header: ImageHeader | None, where: str | Path) -> None:
    """Refuse an image above :data:`MAX_IMAGE_PIXELS` (InputError naming ``where``)."""
    if header is not None and header.width * header.height > MAX_IMAGE_PIXELS:
        raise InputError(
            f"image is {header.width}x{header.height} pixels, above the limit of "
            f"{MAX_IMAGE_PIXELS // 1_000_000} megapixels (scale it down first)",
            where=where,
        )


def read_image(
    path: str | Path, *, mode: str = "color", opaque: bool = False, recording: bool = False
) -> Image:
    """Read an image file (EXIF orientation applied in ``color``/``gray`` mode, 16-bit
    scaled to 8).

    ``mode``: ``"color"`` -> BGR ``(H, W, 3)``; ``"unchanged"`` -> as stored (grey, BGR or
    BGRA); ``"gray"`` -> ``(H, W)``. With ``opaque`` an image whose alpha channel makes any
    pixel transparent is refused (a camera frame or background has no such pixels). With
    ``recording`` (a setup recording's frame, read in ``color`` mode) the file must be what
    a colour camera stores, see :func:`check_recording`. Raises :class:`InputError` naming
    the file when it is missing, not a file, larger than :data:`MAX_IMAGE_PIXELS`, or cannot
    be decoded (truncated, corrupt, not an image).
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
    if recording:  # decode as stored, to see depth and channels (same decoding cost)
        flags = cv2.IMREAD_UNCHANGED
    data = np.fromfile(str(p), dtype=np.uint8)
    header = read_header(data[: 1 << 16].tobytes())
    check_pixel_limit(header, p)
    if recording:
        check_recording(
            p,
            orientation=1 if header is None else header.orientation,
            grey=header is not None and header.grey,
        )
    if opaque and header is not None and header.alpha:
        _check_opaque(p, data)
    try:
        with quiet_native_stderr():
            image = cv2.imdecode(data, flags) if data.size else None
    except cv2.error as exc:  # OpenCV's own size limits and decoder failures
        raise InputError(f"cannot decode image: {exc.err or exc}", where=p) from exc
    if image is None:
        raise InputError("cannot decode image (corrupt, truncated or not an image)", where=p)
    if is_truncated(data[:8].tobytes(), data[-64:].tobytes()):
        raise InputError("image file is truncated", where=p)
    if recording:
        check_recording(p, stored=image)
        if image.shape[2] == 4:  # opaque BGRA (checked above): the colour is the frame
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    if image.dtype == np.uint16:  # 16-bit PNG/TIFF: scale to 8 bits
        image = (image // 257).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise InputError(f"unsupported pixel type {image.dtype}", where=p)
    return np.ascontiguousarray(image, dtype=np.uint8)


@contextlib.contextmanager
def quiet_native_stderr() -> Iterator[None]:
    """Silence file descriptor 2 while native decoders run: libpng and libjpeg print their
    own messages (``libpng error: IDAT: CRC error``) straight to it, bypassing Python and
    OpenCV's log level; robcompose reports the failure itself, as one line naming the file.
    Hand-written because neither OpenCV nor Python offers a switch for a C library's stderr.
    Output other threads write to fd 2 in that instant is lost too (decodes take
    milliseconds)."""
    try:
        saved = os.dup(2)
    except OSError:  # no fd 2 (a daemon without stderr): nothing to silence
        yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            try:
                yield
            finally:
                os.dup2(saved, 2)
    finally:
        os.close(saved)


def check_recording(
    path: Path,
    *,
    stored: NDArray[np.generic] | None = None,
    orientation: int = 1,
    grey: bool = False,
) -> None:
    """Refuse a setup-recording frame that is not what a colour camera stores: 16-bit
    (robcompose cannot know how the camera scaled 10-, 12- or 16-bit values), grey (the
    stage-2 network reads identities from LED colours), or EXIF-rotated (headings and masks
    refer to the pixels as stored, which viewers show turned). ``stored``: the image decoded
    as stored; ``orientation``: its EXIF Orientation; ``grey``: its header says grey (also
    grey with alpha, which decodes to four channels). Backgrounds of generated frames
    are not recordings: they accept all three (decoded as a viewer shows them)."""
    if orientation != 1:
        raise InputError(
            f"EXIF orientation {orientation} (viewers show the image turned): a recording's "
            "masks and headings refer to its stored pixels; rotate the pixels and drop the "
            "tag first (e.g. mogrify -auto-orient FILE, or exiftran -ai FILE for a JPEG)",
            where=path,
        )
    if grey or (stored is not None and (stored.ndim == 2 or stored.shape[2] == 1)):
        raise InputError(
            "grey (single-channel) image: setup recordings must be colour frames (identities "
            "are read from the robots' colours); record in colour",
            where=path,
        )
    if stored is not None and stored.dtype != np.uint8:
        raise InputError(
            f"{stored.dtype.itemsize * 8}-bit image: setup recordings must be 8-bit colour "
            "frames (convert it to 8 bits with your camera's own scaling first)",
            where=path,
        )


def _check_opaque(path: Path, data: NDArray[np.uint8]) -> None:
    with quiet_native_stderr():
        stored = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if stored is not None and stored.ndim == 3 and stored.shape[2] == 4:
        top = 65535 if stored.dtype == np.uint16 else 255
        if int(stored[..., 3].min()) < top:
            raise InputError(
                "image has transparent pixels (alpha channel) where an opaque image is "
                "expected: save it without alpha",
                where=path,
            )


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
        # mkstemp creates 0600 files; give the final file the usual umask-derived mode.
        os.chmod(tmp, 0o666 & ~_umask())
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
