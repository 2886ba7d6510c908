"""Checkerboard corners in one image: OpenCV's classic detector, refined and ordered, with
the sector-based detector (findChessboardCornersSB) as the fallback.

Corners are float64 (N, 2) px (x = column, y = row, 0-based, integer = pixel centre) in
board order: corner k sits at board position (k % cols, k // cols), the order of
`boards.board_points`.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..boards import Board
from .decode import _as_gray_u8, _decode, cv2_error_text
from .order import canonical_order
from .refine import MAX_MOVE_FRACTION, local_square_px, refine_corners

# Bump whenever a change can alter any detected corner: it invalidates caches.
DETECTOR_VERSION = "detect-1"

CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# FILTER_QUADS also finds 15/15 real boards, ~10 % slower; it filters quads
# by squareness, a risk for rim squares of a fisheye, so it is left off.
# SB with these flags: 11/15 real boards at ~400 ms each (fallback only).


@dataclass(frozen=True)
class ImageCorners:
    image: str            # file name relative to the session's images folder
    status: str           # "found" | "not_found" | "unreadable"
    corners: np.ndarray | None   # (N, 2) float64 px, board order, or None
    image_size: tuple | None     # (width, height) or None when unreadable
    detector: str | None  # "classic" | "sb" | None
    reason: str = ""      # why not found/unreadable, or notes (e.g. "reordered: mirrored")



def _finish(gray: np.ndarray, raw, board: Board):
    """Refine, check, order raw detector corners -> (corners | None, note)."""
    start = np.asarray(raw, np.float64).reshape(-1, 2)
    refined, moved = refine_corners(gray, start, board)
    size = local_square_px(start, board)
    bad = np.flatnonzero(moved > MAX_MOVE_FRACTION * size)
    if bad.size:
        k = int(bad[np.argmax(moved[bad] / size[bad])])
        return None, (f"refinement moved {bad.size} corner(s) implausibly far, e.g. one by "
                      f"{moved[k]:.1f} px in a {size[k]:.1f} px square")
    return canonical_order(gray, refined, board)


def _detect_gray(gray: np.ndarray, board: Board):
    """-> (status, corners, detector, reason) for a uint8 grayscale image."""
    size = f"{board.cols}x{board.rows}"
    notes = []
    for name, find, flags in (("classic", cv2.findChessboardCorners, CLASSIC_FLAGS),
                              ("sb", cv2.findChessboardCornersSB, SB_FLAGS)):
        try:
            ok, raw = find(gray, board.pattern_size, flags=flags)
        except cv2.error as e:
            ok, raw = False, None
            notes.append(f"{name}: OpenCV error {cv2_error_text(e)}")
            continue
        if not ok or raw is None or len(raw) != board.n_corners:
            notes.append(f"{name}: no {size} board")
            continue
        corners, note = _finish(gray, raw, board)
        if corners is not None:
            return "found", corners, name, "; ".join(notes + [note] if note else notes)
        notes.append(f"{name}: {note}")
    return "not_found", None, None, "; ".join(notes)


def detect_image(path, board: Board, *, image=None) -> ImageCorners:
    """Detect the board's inner corners in one image; never raises for bad files.

    Parameters
    ----------
    path : image file; its name becomes `ImageCorners.image`.
    board : the board to look for.
    image : optional already loaded image (grayscale or BGR); `path` is then
        not read.

    Returns
    -------
    ImageCorners with status "found" (corners (N, 2) px in canonical order,
    see `canonical_order`), "not_found" (no board, or refinement moved a
    corner more than MAX_MOVE_FRACTION x its local square, which makes the
    whole image not_found rather than trusting a flagged grid) or
    "unreadable" (missing, corrupt or truncated file).
    """
    name = Path(path).name
    if image is None:
        try:
            data = Path(path).read_bytes()
        except OSError as e:
            return ImageCorners(name, "unreadable", None, None, None, f"cannot read: {e.strerror or e}")
        gray, why = _decode(data)
        if gray is None:
            return ImageCorners(name, "unreadable", None, None, None, why)
    else:
        gray = _as_gray_u8(image)
    return _result(name, gray, board)


def _result(name: str, gray: np.ndarray, board: Board) -> ImageCorners:
    status, corners, detector, reason = _detect_gray(gray, board)
    return ImageCorners(name, status, corners, (int(gray.shape[1]), int(gray.shape[0])), detector, reason)

