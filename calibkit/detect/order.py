"""The one canonical board order of detected corners: orientation, then the colour of the
first square, then position.

Corner k of the canonical order sits at board position (k % cols, k // cols); the first
square (corners 0, 1, cols, cols + 1) is dark where the board's colours can say so.
"""

import cv2
import numpy as np

from ..boards import Board
from ..images import as_gray_u8

# Colour test: dark and light squares must differ by this many grey levels.
MIN_CONTRAST = 8.0


def grid_orientation(corners, board: Board) -> float:
    """Signed area (px^2) enclosed by the grid's boundary, walked in board order.

    Positive (x right, y down) when board x turns into board y clockwise on
    screen, i.e. the board's z axis (x cross y) points away from the camera.
    The whole boundary, not two vectors at the centre, so that fisheye
    bending cannot flip the sign.
    """
    g = np.asarray(corners, np.float64).reshape(board.rows, board.cols, 2)
    ring = np.concatenate([g[0, :-1], g[:-1, -1], g[-1, :0:-1], g[:0:-1, 0]])
    x, y = ring[:, 0], ring[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def bilinear(img: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """(M,) img (H, W) interpolated bilinearly at pts (M, 2) px (x, y), clipped to the image."""
    h, w = img.shape
    x = np.clip(pts[:, 0], 0, w - 1.001)
    y = np.clip(pts[:, 1], 0, h - 1.001)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    fx, fy = x - x0, y - y0
    return ((1 - fy) * ((1 - fx) * img[y0, x0] + fx * img[y0, x0 + 1])
            + fy * ((1 - fx) * img[y0 + 1, x0] + fx * img[y0 + 1, x0 + 1]))


def _square_contrast(gray: np.ndarray, corners: np.ndarray, board: Board) -> float:
    """Median grey of odd squares minus even squares of the given grid, levels.

    Squares are those between inner corners, indexed (col, row) by their
    top-left corner; even = (col + row) even, which includes the first
    square. Positive: the first square is dark. A square with a NaN corner is skipped.
    """
    g = corners.reshape(board.rows, board.cols, 2)
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    r, c = np.indices(centres.shape[:2])
    known = np.isfinite(centres).all(axis=-1)
    pts = centres[known]
    # the blur over the centres' box only (a 1032x778 image's whole blur was 4 ms, a sixth of ordering
    # it), with the 2 px the 3 x 3 box and the bilinear read beyond a centre: the same blurred values, since
    # a box of 9 grey levels sums exactly in float32 wherever its rows start
    h, w = gray.shape[:2]
    if len(pts):
        x0, y0 = (max(0, int(np.floor(v)) - 2) for v in np.clip(pts.min(axis=0), 0, (w - 1, h - 1)))
        x1, y1 = (min(n, int(np.floor(v)) + 4) for v, n in zip(np.clip(pts.max(axis=0), 0, (w - 1, h - 1)), (w, h)))
        gray, pts = gray[y0:y1, x0:x1], pts - (x0, y0)
    smooth = cv2.blur(gray.astype(np.float32), (3, 3))
    grey = bilinear(smooth, pts)
    odd = (r + c)[known] % 2 == 1
    if not odd.any() or odd.all():
        return 0.0
    return float(np.median(grey[odd]) - np.median(grey[~odd]))


def canonical_order(gray, corners, board: Board) -> tuple[np.ndarray, str]:
    """Reorder detected corners to the one canonical board order: `corners[perm]` of
    `canonical_permutation` -> (corners (N, 2) float64 px, note)."""
    perm, note = canonical_permutation(gray, corners, board)
    return np.asarray(corners, np.float64).reshape(-1, 2)[perm], note


def canonical_permutation(gray, corners, board: Board) -> tuple[np.ndarray, str]:
    """The permutation that puts detected corners in the one canonical board order.

    OpenCV returns `rows` rows of `cols` corners starting at any board corner.
    1. Mirror fix: if `grid_orientation` < 0 (board z towards the camera),
       reverse each row.
    2. Of the remaining proper turns (0/180 degrees; also 90/270 when
       cols == rows), keep those whose first square (corners 0, 1, cols,
       cols+1) is dark. The colour is judged over all squares (median of the
       first square's parity class vs the other), not from one sample. When
       the turns cannot differ in colour (cols + rows even: `Board.symmetric`)
       or the contrast is below MIN_CONTRAST grey levels:
    3. pick the turn whose corner 0 has the smallest x + y (then y), i.e.
       the start nearest the image's top-left.

    Parameters
    ----------
    gray : (H, W) image the corners were found in.
    corners : (N, 2) px in any board-grid order.

    Returns
    -------
    perm : (N,) int: canonical corner k is input corner perm[k].
    note : "" when unchanged, else e.g. "reordered: mirrored; turned 180
        (first square dark)".
    """
    gray = as_gray_u8(gray)
    c = np.asarray(corners, np.float64).reshape(-1, 2)
    idx = np.arange(board.n_corners).reshape(board.rows, board.cols)
    mirrored = grid_orientation(c, board) < 0
    if mirrored:
        idx = idx[:, ::-1]
    turns = (0, 1, 2, 3) if board.cols == board.rows else (0, 2)
    cands = {k: np.rot90(idx, k) for k in turns}

    # Contrast is measured once on the detector's grid; a candidate's first
    # square is dark iff its parity there matches the dark class.
    contrast = _square_contrast(gray, c, board)
    parity = {}
    for k, ix in cands.items():
        first = np.array([divmod(int(v), board.cols) for v in (ix[0, 0], ix[0, 1], ix[1, 0], ix[1, 1])])
        parity[k] = int(first[:, 0].min() + first[:, 1].min()) % 2
    why = "first square dark"
    if len(set(parity.values())) > 1:
        if abs(contrast) >= MIN_CONTRAST:
            dark = 0 if contrast > 0 else 1
            cands = {k: ix for k, ix in cands.items() if parity[k] == dark}
        else:
            why = f"colour contrast {abs(contrast):.1f} too low: corner 0 nearest top-left"
    else:
        why = "symmetric board: corner 0 nearest top-left"
    if len(cands) > 1:
        key = lambda k: (round(c[cands[k][0, 0]].sum(), 6), round(c[cands[k][0, 0]][1], 6))
        k = min(cands, key=key)
    else:
        (k,) = cands
    perm = cands[k].ravel()
    parts = (["mirrored"] if mirrored else []) + ([f"turned {90 * k} ({why})"] if k else [])
    note = "reordered: " + "; ".join(parts) if parts else ""
    if why.startswith("colour") and not k:
        note = "; ".join(filter(None, [note, why]))
    return perm, note
