"""Sub-pixel refinement of detected corners with a cornerSubPix window sized per corner.

Corners are (N, 2) float64 px (x = column, y = row, 0-based, integer = pixel centre) in a
board-grid order of `rows` rows of `cols`; square sizes are px.
"""

import cv2
import numpy as np

from ..boards import Board
from .decode import _as_gray_u8

# cornerSubPix half-window (OpenCV's winSize; window = 2 w + 1 px) per corner:
# w = WINDOW_FRACTION * local square size, clamped. Measured on rendered
# fisheye boards: the error is flat from ~5 px up to ~0.5 x the square and
# explodes past ~0.6 x (the window reaches the far edges of the squares).
# Pass 1 may use a wide window to pull in detector corners that are off by
# up to ~30 % of a big blurred square (8.6 px on the real session); pass 2
# caps the window because curved (fisheye) and defocused edges bias wide ones.
WINDOW_FRACTION = 0.45
MIN_HALF_WINDOW = 5    # below this, blur and bleeding squares beat the window
PASS_MAX_HALF_WINDOW = (40, 12)
MAX_MOVE_FRACTION = 0.5  # a corner that moves further landed on another feature
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)


def _cell_sizes(corners: np.ndarray, board: Board) -> np.ndarray:
    """(rows-1, cols-1) smaller altitude of each grid cell, px.

    The altitude (distance between opposite sides), not the side length:
    foreshortened squares are parallelograms whose width is well below
    their sides.
    """
    g = corners.reshape(board.rows, board.cols, 2)
    p00, p10, p01, p11 = g[:-1, :-1], g[:-1, 1:], g[1:, :-1], g[1:, 1:]
    d1, d2 = p11 - p00, p01 - p10
    area = 0.5 * np.abs(d1[..., 0] * d2[..., 1] - d1[..., 1] * d2[..., 0])
    length = lambda v: np.linalg.norm(v, axis=-1)
    across_rows = area / (0.5 * (length(p10 - p00) + length(p11 - p01)))
    across_cols = area / (0.5 * (length(p01 - p00) + length(p11 - p10)))
    return np.minimum(across_rows, across_cols)


def _pad_cells(cells: np.ndarray, axis: int) -> np.ndarray:
    """Add the outer squares beyond the inner-corner grid along `axis`.

    Their size is unseen: extrapolate the shrink from the last two cells
    (perspective makes the outer square smaller), never growing.
    """
    c = np.moveaxis(cells, axis, 0)
    edge = lambda a, b: a * np.clip(a / b, 0.5, 1.0)
    lo = edge(c[0], c[1] if len(c) > 1 else c[0])
    hi = edge(c[-1], c[-2] if len(c) > 1 else c[-1])
    return np.moveaxis(np.concatenate([lo[None], c, hi[None]]), 0, axis)


def local_square_px(corners, board: Board) -> np.ndarray:
    """(N,) local square size at each corner, px.

    The smallest altitude of the 4 squares around the corner, the outer
    squares of the board extrapolated (see `_pad_cells`).
    """
    corners = np.asarray(corners, np.float64).reshape(-1, 2)
    p = _pad_cells(_pad_cells(_cell_sizes(corners, board), 0), 1)
    m = np.minimum(np.minimum(p[:-1, :-1], p[:-1, 1:]), np.minimum(p[1:, :-1], p[1:, 1:]))
    return m.ravel()


def _subpix(gray: np.ndarray, corners: np.ndarray, half: np.ndarray) -> np.ndarray:
    """cornerSubPix with a per-corner half-window; one call per window size."""
    out = corners.copy()
    for w in np.unique(half):
        sel = half == w
        pts = np.ascontiguousarray(corners[sel], np.float32).reshape(-1, 1, 2)
        out[sel] = cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), _SUBPIX_CRITERIA).reshape(-1, 2)
    return out


def refine_corners(gray, corners, board: Board) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel corners with a window sized per corner from its local square.

    Two cornerSubPix passes; half-window = WINDOW_FRACTION x `local_square_px`
    clamped to [MIN_HALF_WINDOW, PASS_MAX_HALF_WINDOW[pass]], sizes recomputed
    from the corners of the previous pass.

    Parameters
    ----------
    gray : (H, W) uint8 image.
    corners : (N, 2) px, board-grid order (any of its start corners).
    board : the board; only its grid shape is used.

    Returns
    -------
    refined : (N, 2) float64 px.
    moved_px : (N,) distance each corner moved, px. This function does not
        judge it; `detect_image` rejects moves beyond MAX_MOVE_FRACTION x the
        local square.
    """
    gray = _as_gray_u8(gray)
    start = np.asarray(corners, np.float64).reshape(-1, 2)
    out = start
    for cap in PASS_MAX_HALF_WINDOW:
        size = local_square_px(out, board)
        half = np.clip(np.round(WINDOW_FRACTION * size), MIN_HALF_WINDOW, cap).astype(int)
        out = _subpix(gray, out, half)
    return out, np.linalg.norm(out - start, axis=1)
