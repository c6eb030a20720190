"""Bounds on what a request can make the server allocate.

- Frame size: the width and height of an image are read from its header (PNG, JPEG, BMP,
  TIFF) and those of a video from what OpenCV reports, before any frame is decoded, so a
  decompression bomb (a small file that decodes to gigabytes) is refused up front.
- Hough accumulator: params whose accumulator for the frame size would exceed
  ``detector.hough.MAX_ACCUMULATOR_CELLS`` are refused with the fields to change.
"""

from __future__ import annotations

import contextlib
import mmap
import struct
from pathlib import Path

import cv2

from cabletrack.app.sources import (IMAGE_SUFFIXES, FrameSource, PolarSonarSource, SourceError, SourceSpec,
                                    open_source)
from cabletrack.detector import DetectorParams
from cabletrack.detector.detect import accumulator_cells
from cabletrack.detector.hough import MAX_ACCUMULATOR_CELLS

Buffer = bytes | bytearray | memoryview | mmap.mmap  # what the header readers index and unpack

MAGIC = {b"\x89PNG\r\n\x1a\n": "PNG", b"\xff\xd8\xff": "JPEG", b"BM": "BMP",
         b"II*\x00": "TIFF", b"MM\x00*": "TIFF"}
#: Frame shape (rows, cols) the params are checked against before any frame has been seen:
#: 1080p, the largest a vehicle camera is expected to deliver.
FALLBACK_FRAME_SHAPE = (1080, 1920)
# JPEG start-of-frame markers (they hold the size); C4, C8 and CC are other segments.
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# JPEG markers without a length: TEM, RST0-7 and SOI.
_JPEG_STANDALONE = frozenset({0x01, *range(0xD0, 0xD9)})


class FrameTooLarge(ValueError):
    """A frame has more pixels than the configured limit; the message gives both."""


def image_kind(data: Buffer) -> str | None:
    """``"PNG"``, ``"JPEG"``, ``"BMP"`` or ``"TIFF"`` from the magic number, else None."""
    head = bytes(data[:8])
    return next((name for magic, name in MAGIC.items() if head.startswith(magic)), None)


def image_size(data: Buffer) -> tuple[int, int] | None:
    """``(width, height)`` px from the header of a PNG, JPEG, BMP or TIFF, without decoding.

    Parameters
    ----------
    data : bytes-like
        The file, or a prefix of it (bytes, memoryview or mmap).

    Returns
    -------
    tuple of int or None
        None when the data is none of these formats or its header is cut short or damaged.
    """
    try:
        return {"PNG": _png_size, "JPEG": _jpeg_size, "BMP": _bmp_size,
                "TIFF": _tiff_size}[image_kind(data)](data)
    except (KeyError, IndexError, struct.error):  # not an image, or a field beyond the end of the data
        return None


def _png_size(data: Buffer) -> tuple[int, int] | None:
    if bytes(data[12:16]) != b"IHDR":  # the first chunk must be IHDR
        return None
    return struct.unpack_from(">II", data, 16)


def _jpeg_size(data: Buffer) -> tuple[int, int] | None:
    offset = 2  # after SOI
    while True:
        if data[offset] != 0xFF:
            return None
        marker = data[offset + 1]
        if marker == 0xFF:  # fill byte before a marker
            offset += 1
        elif marker in _JPEG_STANDALONE:
            offset += 2
        elif marker in _JPEG_SOF:
            height, width = struct.unpack_from(">HH", data, offset + 5)
            return width, height
        elif marker in (0xD9, 0xDA):  # end of image or start of scan before any frame header
            return None
        else:
            (length,) = struct.unpack_from(">H", data, offset + 2)
            if length < 2:
                return None
            offset += 2 + length


def _bmp_size(data: Buffer) -> tuple[int, int] | None:
    (header_bytes,) = struct.unpack_from("<I", data, 14)
    if header_bytes == 12:  # OS/2 BITMAPCOREHEADER: 16-bit unsigned sizes
        return struct.unpack_from("<HH", data, 18)
    width, height = struct.unpack_from("<ii", data, 18)
    return abs(width), abs(height)  # a negative height is a top-down bitmap


def _tiff_size(data: Buffer) -> tuple[int, int] | None:
    order = "<" if bytes(data[:2]) == b"II" else ">"
    (ifd,) = struct.unpack_from(f"{order}I", data, 4)
    (n_entries,) = struct.unpack_from(f"{order}H", data, ifd)
    sizes = {}
    for k in range(n_entries):
        tag, kind = struct.unpack_from(f"{order}HH", data, ifd + 2 + 12 * k)
        if tag in (256, 257) and kind in (3, 4):  # ImageWidth, ImageLength as SHORT or LONG
            (sizes[tag],) = struct.unpack_from(f"{order}{'H' if kind == 3 else 'I'}", data, ifd + 10 + 12 * k)
    return (sizes[256], sizes[257]) if len(sizes) == 2 else None


def check_pixels(width: int, height: int, max_pixels: int, what: str) -> None:
    """Raise :class:`FrameTooLarge` when ``width`` x ``height`` exceeds ``max_pixels``.

    ``what`` names the frame in the message (e.g. "the PNG image").
    """
    if width * height > max_pixels:
        raise FrameTooLarge(f"{what} is {width}x{height} px ({width * height / 1e6:.1f} MP), over the "
                            f"{max_pixels / 1e6:.1f} MP limit (--max-image-pixels {max_pixels}): scale it "
                            "down, or start the server with a larger --max-image-pixels")


def file_frame_size(path: Path) -> tuple[int, int] | None:
    """``(width, height)`` px of an image file (from its header) or of a video's frames (as
    OpenCV reports it on opening, before a frame is decoded); None when neither tells."""
    with open(path, "rb") as file:
        try:
            # mmap: a JPEG's size may follow large metadata, and a video is not read at all here
            with mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
                if image_kind(data) is not None:
                    return image_size(data)
        except ValueError:  # an empty file cannot be mapped
            return None
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            return None
        return int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    finally:
        capture.release()


def open_bounded(spec: SourceSpec, *, max_pixels: int, **options) -> FrameSource:
    """``open_source``, but a file or folder whose frames exceed ``max_pixels`` is a
    ``SourceError`` before a frame is decoded (a polar recording's, once it is read).

    The bundled clips are not probed (they are ours, and the default source should open
    without a second look), nor are cameras and streams (a second connection would double
    the opening time; FFmpeg's own size check bounds their frames). A path that cannot be
    read is left to ``open_source``, which reports it in its own words (a vanished file is
    retried).
    """
    paths: list[Path] = []
    with contextlib.suppress(OSError):
        if spec.kind == "file":
            paths = [Path(spec.target)]
        elif spec.kind == "folder":
            paths = [p for p in Path(spec.target).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()]
    for path in paths:
        try:
            size = file_frame_size(path)
        except OSError:
            continue
        if size is not None:
            try:
                check_pixels(*size, max_pixels, str(path))
            except FrameTooLarge as exc:
                raise SourceError(str(exc)) from None
    source = open_source(spec, **options)
    if isinstance(source, PolarSonarSource):  # its frame size is known only once the file is read
        try:
            check_pixels(source.shape[1], source.shape[0], max_pixels, f"{spec.target}'s fan")
        except FrameTooLarge as exc:
            source.close()
            raise SourceError(str(exc)) from None
    return source


def accumulator_errors(params: DetectorParams, rows: int, cols: int, frame: str) -> list[tuple[str, str]]:
    """One ``(field, problem)`` per field that shrinks the accumulator, when ``params`` need more
    than ``MAX_ACCUMULATOR_CELLS`` for a ``rows`` x ``cols`` frame; else an empty list.

    ``frame`` says whose frame it is in the message (e.g. "the current source's").
    """
    cells = accumulator_cells(params, rows, cols)
    if cells <= MAX_ACCUMULATOR_CELLS:
        return []
    need = (f"angle_max_deg={params.angle_max_deg:g}, angle_step_deg={params.angle_step_deg:g} and "
            f"intercept_bin_px={params.intercept_bin_px} need a Hough accumulator of {cells:,} cells for "
            f"{frame} {cols}x{rows} px frame, over the {MAX_ACCUMULATOR_CELLS:,} allowed")
    return [("angle_step_deg", f"{need}: raise angle_step_deg"),
            ("angle_max_deg", f"{need}: lower angle_max_deg"),
            ("intercept_bin_px", f"{need}: raise intercept_bin_px"),
            ("processing_width_px", f"{need}: set a smaller processing_width_px")]
