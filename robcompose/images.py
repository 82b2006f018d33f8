"""Image file I/O with one-line errors that name the file, and atomic writes.

Arrays are ``uint8``; colour images are BGR (OpenCV order) ``(H, W, 3)``, with alpha BGRA
``(H, W, 4)``; masks ``(H, W)``.
"""

from __future__ import annotations

import contextlib
import functools
import os
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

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
    """What a PNG or JPEG header says: size in pixels as displayed (after the EXIF
    orientation), whether it stores alpha (PNG colour types 4 and 6, or a ``tRNS``
    transparency chunk) and whether it is grey (PNG colour types 0 and 4, one-component
    JPEG)."""

    width: int
    height: int
    alpha: bool
    grey: bool = False


def read_header(data: bytes) -> ImageHeader | None:
    """Parse the header at the start of a PNG or JPEG file (the first 64 KiB suffice);
    None for other formats or when the size is not within ``data``."""
    # Decoding applies the EXIF orientation (read_image): 5-8 turn the frame by 90 degrees.
    turned = exif_orientation(data) >= 5
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 26:
        width, height = struct.unpack(">II", data[16:24])
        colour_type = data[25]
        idat = data.find(b"IDAT")
        trns = data.find(b"tRNS", 0, idat if idat >= 0 else len(data))
        w, h = (height, width) if turned else (width, height)
        return ImageHeader(w, h, colour_type in (4, 6) or trns >= 0, colour_type in (0, 4))
    if data[:2] == b"\xff\xd8":
        size = _jpeg_size(data)
        if size is None:
            return None
        w, h, components = size
        w, h = (h, w) if turned else (w, h)
        return ImageHeader(w, h, False, components == 1)
    return None


def exif_orientation(data: bytes) -> int:
    """The EXIF Orientation (1-8; 1 = as stored) of a JPEG (APP1), PNG (``eXIf`` chunk),
    TIFF (its first IFD) or WebP (``EXIF`` chunk) from its first bytes; 1 when there is
    none or it cannot be read. OpenCV applies it when decoding in colour or grey mode."""
    if data[:2] == b"\xff\xd8":
        return jpeg_orientation(data)
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        i = 8
        while i + 8 <= len(data):
            (length,) = struct.unpack(">I", data[i : i + 4])
            kind = data[i + 4 : i + 8]
            if kind == b"eXIf":
                return _tiff_orientation(data[i + 8 : i + 8 + length])
            if kind in (b"IDAT", b"IEND"):
                break
            i += 12 + length
        return 1
    if data[:4] in (b"II*\x00", b"MM\x00*"):
        return _tiff_orientation(data)
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        i = 12
        while i + 8 <= len(data):
            kind, length = data[i : i + 4], struct.unpack("<I", data[i + 4 : i + 8])[0]
            if kind == b"EXIF":
                payload = data[i + 8 : i + 8 + length]
                return _tiff_orientation(payload.removeprefix(b"Exif\x00\x00"))
            i += 8 + length + (length & 1)
        return 1
    return 1


def jpeg_orientation(data: bytes) -> int:
    """The EXIF Orientation (1-8; 1 = as stored) of a JPEG from its first bytes; 1 when
    there is none or it cannot be read."""
    i = 2
    while i + 4 <= len(data) and data[i] == 0xFF:
        marker, length = data[i + 1], struct.unpack(">H", data[i + 2 : i + 4])[0]
        if marker == 0xE1 and data[i + 4 : i + 10] == b"Exif\x00\x00":
            return _tiff_orientation(data[i + 10 : i + 2 + length])
        if marker in (0xDA, 0xD9):  # image data starts: no EXIF before it
            break
        i += 2 + length
    return 1


def _tiff_orientation(tiff: bytes) -> int:
    order = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if order is None or len(tiff) < 8:
        return 1
    ifd = struct.unpack(order + "I", tiff[4:8])[0]
    if ifd + 2 > len(tiff):
        return 1
    (count,) = struct.unpack(order + "H", tiff[ifd : ifd + 2])
    for k in range(count):
        entry = tiff[ifd + 2 + 12 * k : ifd + 14 + 12 * k]
        if len(entry) < 12:
            break
        tag, kind = struct.unpack(order + "HH", entry[:4])
        if tag == 0x0112 and kind == 3:  # Orientation, SHORT
            value = struct.unpack(order + "H", entry[8:10])[0]
            return value if 1 <= value <= 8 else 1
    return 1


def _jpeg_size(data: bytes) -> tuple[int, int, int] | None:
    """Width, height and number of colour components from a JPEG's first SOF marker (None
    if not within ``data``)."""
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        length = struct.unpack(">H", data[i + 2 : i + 4])[0]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return w, h, data[i + 9] if i + 9 < len(data) else 3
        i += 2 + length
    return None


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
        head = data[: 1 << 16].tobytes()
        check_recording(
            p, orientation=exif_orientation(head), grey=header is not None and header.grey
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
    if _is_truncated(p, data):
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
