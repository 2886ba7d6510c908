"""Reading an image file for the commands: any depth and channels, or one clear error.

The result is always what OpenCV's ``imdecode(..., IMREAD_UNCHANGED)`` gives (BGR or BGRA
channel order). An 8-bit RGB or RGBA PNG, the common case of the batch commands, is decoded
by imagecodecs' libpng build instead, a third faster than OpenCV's (1280x720 rooms: 11.6
against 17.2 ms, ``benchmarks/bench_cli.py --consumers``), and put in OpenCV's channel
order; every other file, and any PNG whose header asks for more than that (a transparent
colour, a palette, another depth), goes to OpenCV.
"""

import struct
from pathlib import Path

import cv2
import numpy as np

from .atomic import MAX_IMAGE_BYTES, read_user_bytes
from .errors import CalibkitError
from .lens.model import image_size_problem

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_TO_OPENCV = {3: cv2.COLOR_RGB2BGR, 4: cv2.COLOR_RGBA2BGRA}


def read_image(path) -> np.ndarray:
    """The image at `path` as OpenCV decodes it (IMREAD_UNCHANGED), or CalibkitError."""
    path = Path(path)
    data = np.frombuffer(read_user_bytes(path, "image", MAX_IMAGE_BYTES), dtype=np.uint8)
    image = _decode_png_rgb8(data) if png_rgb8(data) else None
    if image is None:
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise CalibkitError(f"{path}: not an image OpenCV can read")
    why = image_size_problem((image.shape[1], image.shape[0]))
    if why:
        raise CalibkitError(f"{path}: a {image.shape[1]}x{image.shape[0]} image: {why}")
    return image


def png_rgb8(data) -> bool:
    """True when the bytes are a PNG of 8-bit RGB or RGBA without a tRNS chunk (the chunks
    before the first IDAT are read: tRNS would make OpenCV add an alpha channel)."""
    b = memoryview(data).cast("B")
    if len(b) < 33 or bytes(b[:8]) != PNG_SIGNATURE or bytes(b[12:16]) != b"IHDR":
        return False
    if b[24] != 8 or b[25] not in (2, 6):  # bit depth, colour type (2 RGB, 6 RGBA)
        return False
    at = 8
    while at + 8 <= len(b):
        n, kind = struct.unpack(">I4s", b[at:at + 8])
        if kind == b"IDAT":
            return True
        if kind == b"tRNS":
            return False
        at += 12 + n
    return False


def _decode_png_rgb8(data):
    """The 8-bit RGB(A) PNG's pixels in OpenCV's channel order, or None when imagecodecs
    cannot decode it (OpenCV then tries, and reports the error)."""
    import imagecodecs
    try:
        rgb = imagecodecs.png_decode(data)
    except Exception:  # a damaged file: OpenCV's decoder gives the one error message
        return None
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] not in _TO_OPENCV:
        return None
    return cv2.cvtColor(rgb, _TO_OPENCV[rgb.shape[2]])
