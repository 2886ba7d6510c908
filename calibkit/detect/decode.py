"""Image files to grayscale uint8 arrays for the detector, with a reason when they cannot be.

Images are (H, W) uint8; a truncated JPEG is refused rather than decoded half grey.
"""

import cv2
import numpy as np

_IMREAD = cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION


def cv2_error_text(e) -> str:
    """One line from a cv2.error: its failed condition, function and code."""
    err, func, code = getattr(e, "err", ""), getattr(e, "func", ""), getattr(e, "code", None)
    if not err:
        return str(e).strip().replace("\n", " ")
    return f"{err}" + (f" in {func}" if func else "") + ("" if code is None else f" (code {code})")


def _jpeg_truncated(data: bytes) -> bool:
    """True when a JPEG has no end-of-image marker after its last scan.

    Entropy-coded data cannot contain FFD9/FFDA, so an EOI after the last SOS
    means the main image is complete (trailing vendor data is allowed).
    Some OpenCV builds decode a truncated JPEG into a half-grey image instead
    of failing.
    """
    sos = data.rfind(b"\xff\xda")
    return sos < 0 or data.find(b"\xff\xd9", sos) < 0


def _decode(data: bytes):
    """Grayscale uint8 image from file bytes, or (None, reason)."""
    if not data:
        return None, "empty file"
    if data[:2] == b"\xff\xd8" and _jpeg_truncated(data):
        return None, "truncated JPEG (no end-of-image marker)"
    try:
        gray = cv2.imdecode(np.frombuffer(data, np.uint8), _IMREAD)
    except cv2.error as e:
        return None, f"cannot decode: {cv2_error_text(e)}"
    if gray is None or gray.size == 0:
        return None, "not a decodable image (corrupt or unsupported format)"
    return gray, ""


def _as_gray_u8(image) -> np.ndarray:
    """(H, W) uint8 from a grayscale or BGR(A) array of any numeric dtype."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img.astype(np.float64), None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img
