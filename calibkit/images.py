"""calibkit's one image decoder: file bytes to pixels, or one clear reason.

One policy for every reader (calibrate, detect, frames, undistort, laser, ceiling, slam): the
pixels are the sensor's grid as stored, EXIF orientation ignored (a calibration is of the
sensor's pixels; a phone JPEG rotated for display would swap x and y), and a truncated JPEG
is refused rather than decoded half grey. :func:`decode_gray` gives the detector's (H, W)
uint8 grayscale; :func:`read_image` the commands' image, any depth and channels, always
what OpenCV's ``imdecode(..., IMREAD_UNCHANGED)`` gives (BGR or BGRA channel order). An 8-bit RGB or RGBA PNG, the common case of the batch commands, is decoded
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


_GRAY = cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION  # IMREAD_UNCHANGED ignores it too


def cv2_error_text(e) -> str:
    """One line from a cv2.error: its failed condition, function and code."""
    err, func, code = getattr(e, "err", ""), getattr(e, "func", ""), getattr(e, "code", None)
    if not err:
        return str(e).strip().replace("\n", " ")
    return f"{err}" + (f" in {func}" if func else "") + ("" if code is None else f" (code {code})")


def _jpeg_truncated(data: bytes) -> bool:
    """True when a JPEG has no end-of-image marker after its last scan. Entropy-coded data
    cannot contain FFD9/FFDA, so an EOI after the last SOS means the main image is complete
    (trailing vendor data is allowed); some OpenCV builds decode a truncated JPEG into a
    half-grey image instead of failing."""
    sos = data.rfind(b"\xff\xda")
    return sos < 0 or data.find(b"\xff\xd9", sos) < 0


def _refused(data: bytes) -> str:
    """Why file bytes are no image before any decoding ('' when they may be)."""
    if not data:
        return "empty file"
    if data[:2] == b"\xff\xd8" and _jpeg_truncated(data):
        return "truncated JPEG (no end-of-image marker)"
    return ""


def decode_image(data: bytes, gray: bool = False):
    """(pixels, '') from file bytes, or (None, reason). gray: (H, W) uint8 for the detector;
    else the file's depth and channels (IMREAD_UNCHANGED; an 8-bit RGB(A) PNG by imagecodecs)."""
    why = _refused(data)
    if why:
        return None, why
    buf = np.frombuffer(data, np.uint8)
    image = _decode_png_rgb8(buf) if not gray and png_rgb8(buf) else None
    if image is None:
        try:
            image = cv2.imdecode(buf, _GRAY if gray else cv2.IMREAD_UNCHANGED)
        except cv2.error as e:
            return None, f"cannot decode: {cv2_error_text(e)}"
    if image is None or image.size == 0:
        return None, "not a decodable image (corrupt or unsupported format)"
    return image, ""


def decode_gray(data: bytes):
    """(H, W) uint8 grayscale from file bytes, or (None, reason): decode_image for the detector."""
    return decode_image(data, gray=True)


def as_gray_u8(image) -> np.ndarray:
    """(H, W) uint8 from a grayscale or BGR(A) array of any numeric dtype."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def read_image(path) -> np.ndarray:
    """The image at `path` as decode_image gives it, or CalibkitError."""
    path = Path(path)
    image, why = decode_image(read_user_bytes(path, "image", MAX_IMAGE_BYTES))
    if image is None:
        raise CalibkitError(f"{path}: not an image OpenCV can read ({why})")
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
