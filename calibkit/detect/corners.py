"""Checkerboard corners in one image: OpenCV's classic detector, refined and ordered, with
the sector-based detector (findChessboardCornersSB) as the fallback, and the part of a board
it can follow (`partial`) when neither finds the whole board.

Corners are float64 (N, 2) px (x = column, y = row, 0-based, integer = pixel centre) in
board order: corner k sits at board position (k % cols, k // cols), the order of
`boards.board_points`.
"""

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..atomic import MAX_IMAGE_BYTES, read_user_bytes
from ..errors import CalibkitError
from ..boards import Board
from ..images import as_gray_u8, cv2_error_text, decode_gray
from .finish import MIN_GOOD_FRACTION, MIN_NEIGHBOUR_FRACTION, corner_checks, finish_corners  # noqa: F401
from .grid import MAX_GRID_FRACTION, grid_residuals, mark_off_grid  # noqa: F401  (public here since detect-2)

# Bump whenever a change can alter any detected corner: it invalidates caches.
# detect-2: a doubtful corner is dropped (NaN, with its reason), not its whole view.
# detect-3: corners in squares below refine.SADDLE_BELOW_PX located by a saddle-point fit.
# detect-4: a refined corner with no saddle point near it (slid along an edge) is dropped.
# detect-5: a board seen in part is kept (`partial`, detector "partial").
# detect-6: no saddle point on a patch flat to rounding (refine.SADDLE_DET_FLOOR): a corner refined
#   into a clipped highlight no longer passes the X-junction check.
DETECTOR_VERSION = "detect-6"

CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
# FILTER_QUADS also finds 15/15 real boards, ~10 % slower; it filters quads
# by squareness, a risk for rim squares of a fisheye, so it is left off.
# SB with these flags: 11/15 real boards at ~400 ms each (fallback only).


@dataclass(frozen=True)
class ImageCorners:
    image: str            # file name relative to the session's images folder
    status: str           # "found" | "not_found" | "unreadable" | "duplicate"
    corners: np.ndarray | None   # (N, 2) float64 px, board order, NaN rows dropped, or None
    image_size: tuple | None     # (width, height) or None when unreadable
    detector: str | None  # "classic" | "sb" | "partial" | "markers" | "rectified" | None: the method that found it
    reason: str = ""      # why not found/unreadable, or notes (e.g. "reordered: mirrored")
    dropped: tuple = ()   # ({"corner": k, "reason": str}, ...) corners set to NaN, board order
    # detector "partial": {"size": [cols', rows'], "placements": [[k, ox, oy], ...], "first_dark"}, the lattice
    # seen and the places on the board it can have (`partial.placements`; corners stored at the first); else None
    lattice: dict | None = None

    @property
    def n_used(self) -> int:
        return 0 if self.corners is None else int(np.isfinite(self.corners[:, 0]).sum())


def _detect_gray(gray: np.ndarray, board: Board, partial: bool = True):
    """-> (status, corners, detector, reason, dropped, lattice) for a uint8 grayscale image.

    Marker boards (ChArUco, AprilGrid): `markers.detect_marker_corners` (detector
    "markers"). Checkerboards: the classic detector first; the sector-based one when the classic finds no
    usable board or dropped corners (the result with fewer dropped corners wins,
    the classic one on a tie); with partial, when neither finds the whole board, the part of
    it the sector detector follows (`partial.detect_partial`, detector "partial", lattice its
    size and places on the board; "sb" when that part is the whole board).
    """
    if board.self_identifying:
        from .markers import detect_marker_corners
        corners, note, dropped = detect_marker_corners(gray, board)
        if corners is None:
            return "not_found", None, None, note, (), None
        return "found", corners, "markers", note, dropped, None
    size = f"{board.cols}x{board.rows}"
    notes, best = [], None
    for name, find, flags in (("classic", cv2.findChessboardCorners, CLASSIC_FLAGS),
                              ("sb", cv2.findChessboardCornersSB, SB_FLAGS)):
        try:
            ok, raw = find(gray, board.pattern_size, flags=flags)
        except cv2.error as e:
            notes.append(f"{name}: OpenCV error {cv2_error_text(e)}")
            continue
        if not ok or raw is None or len(raw) != board.n_corners:
            notes.append(f"{name}: no {size} board")
            continue
        corners, note, dropped = finish_corners(gray, raw, board)
        if corners is None:
            notes.append(f"{name}: {note}")
        elif best is None or len(dropped) < len(best[2]):
            best = (name, corners, dropped, note)
        if best is not None and not best[2]:
            break
    if best is None and partial:
        from .partial import detect_partial
        corners, note, dropped, lattice, whole = detect_partial(gray, board)
        if corners is not None:
            name = "sb" if whole else "partial"
            return "found", corners, name, "; ".join(notes + [note] if note else notes), dropped, lattice
        notes.append(note)
    if best is None:
        return "not_found", None, None, "; ".join(notes), (), None
    name, corners, dropped, note = best
    return "found", corners, name, "; ".join(notes + [note] if note else notes), dropped, None


def detect_image(path, board: Board, *, image=None, partial=True) -> ImageCorners:
    """Detect the board's inner corners in one image; never raises for bad files.

    Parameters
    ----------
    path : image file; its name becomes `ImageCorners.image`.
    board : the board to look for.
    image : optional already loaded image (grayscale or BGR); `path` is then
        not read.
    partial : when no whole checkerboard is found, keep the part of it that is seen
        (`partial.detect_partial`, detector "partial"; 0.1-0.2 s more on a 1032x778 image
        that shows no whole board).

    Returns
    -------
    ImageCorners with status "found" (corners (N, 2) px in canonical order,
    see `canonical_order`; a corner failing `corner_checks` is NaN and listed
    in `dropped` with its reason; detector "partial": a part of the board, NaN
    elsewhere, `lattice` its place), "not_found" (no board, or fewer than
    MIN_GOOD_FRACTION of its corners pass the checks) or "unreadable"
    (missing, corrupt or truncated file).
    """
    name = Path(path).name
    if image is None:
        try:
            data = read_user_bytes(path, "image", MAX_IMAGE_BYTES)
        except CalibkitError as e:
            return ImageCorners(name, "unreadable", None, None, None, f"cannot read: {e}")
        gray, why = decode_gray(data)
        if gray is None:
            return ImageCorners(name, "unreadable", None, None, None, why)
    else:
        gray = as_gray_u8(image)
    return image_corners(name, gray, board, partial)


def image_corners(name: str, gray: np.ndarray, board: Board, partial: bool = True) -> ImageCorners:
    """The board's corners in one decoded (H, W) uint8 image, reported under name (detect_image's result;
    partial as there)."""
    status, corners, detector, reason, dropped, lattice = _detect_gray(gray, board, partial)
    return ImageCorners(name, status, corners, (int(gray.shape[1]), int(gray.shape[0])), detector, reason, dropped,
                        lattice)
