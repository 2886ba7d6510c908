"""How sharp the board is in a frame: the width of its edges, px, measured at the corners.

An edge of contrast C blurred over L px (motion blur of length L, or a Gaussian of sigma
s: L = s sqrt(2 pi) ~ 2.5 s) has the steepest slope C / L, so C / max slope is the edge's
width in pixels whatever the lighting and the board's size. C is the sharp board's
contrast: blur lowers the contrast of squares smaller than the smear, so a video's
frames share one contrast-to-mean ratio (the mean grey level survives blur and carries
the lighting and vignetting). Motion blur widens only the
edges across the motion, so the width is measured across each of the board's two edge
directions (along the corner grid's rows and columns, from the corners themselves) and
the wider counts. It is measured on the board only: a sharp background cannot hide a
blurred board. Board-kind agnostic: it needs corners in a cols x rows grid order.
"""

import cv2
import numpy as np

from ..boards import Board

MIN_HALF_WINDOW = 3   # px: below this a window holds too few pixels to find the steepest slope
MAX_HALF_WINDOW = 15  # px: wider windows only cost time; the slope's maximum is near the corner
WINDOW_FRACTION = 0.4  # of the local corner spacing: the window stays inside the four squares


def _grid_directions(corners, board):
    """(N, 2, 2) unit vectors along the grid's rows and columns at each corner (NaN where
    no neighbour is seen), from the mean of the forward and backward differences."""
    g = corners.reshape(board.rows, board.cols, 2)
    out = []
    for axis in (1, 0):
        diff = np.diff(g, axis=axis)
        fwd = np.full_like(g, np.nan)
        bwd = np.full_like(g, np.nan)
        if axis == 1:
            fwd[:, :-1], bwd[:, 1:] = diff, diff
        else:
            fwd[:-1], bwd[1:] = diff, diff
        both = np.stack([fwd, bwd])
        seen = np.isfinite(both[..., 0])
        d = np.where(seen[..., None], both, 0.0).sum(0) / np.maximum(seen.sum(0), 1)[..., None]
        d[~seen.any(0)] = np.nan
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        out.append((d / n).reshape(-1, 2))
    return np.stack(out, axis=1)


def _spacing(corners):
    """(N,) distance to the nearest other seen corner, px (NaN for an unseen corner)."""
    from scipy.spatial import cKDTree
    ok = np.isfinite(corners[:, 0])
    out = np.full(len(corners), np.nan)
    if ok.sum() >= 2:
        d, _ = cKDTree(corners[ok]).query(corners[ok], k=2)
        out[ok] = d[:, 1]
    return out


def edge_measures(gray: np.ndarray, corners: np.ndarray, board: Board):
    """(spread, contrast) of the board in one frame, medians over its seen corners: spread =
    local mean grey level / steepest slope across the weaker edge direction (px), contrast =
    local contrast / local mean. NaN, NaN when no corner can be measured.

    gray : (H, W) uint8 or float image. corners : (N, 2) px in board order, NaN = unseen.
    Per corner: the steepest slope across each grid direction u, max |grad I . n_u| (n_u
    normal to u, Scharr gradients) in a window of WINDOW_FRACTION x its spacing to the
    nearest corner, the smaller of the two counting; the mean and the contrast (95th - 5th
    percentile) of the grey levels within one spacing, where blur keeps the mean (it
    moves light, it does not remove it) but lowers the contrast of squares smaller than
    the smear. contrast x spread is the edge width of a sharp board (`edge_width_px`)."""
    img = np.asarray(gray, np.float32)
    gx = cv2.Scharr(img, cv2.CV_32F, 1, 0) / 32.0  # Scharr's kernel weighs a unit slope 32
    gy = cv2.Scharr(img, cv2.CV_32F, 0, 1) / 32.0
    h, w = img.shape[:2]
    q = np.asarray(corners, np.float64).reshape(-1, 2)
    dirs = _grid_directions(q, board)
    spacing = _spacing(q)
    half = np.clip(np.round(WINDOW_FRACTION * spacing), MIN_HALF_WINDOW, MAX_HALF_WINDOW)
    wide = np.clip(np.round(spacing), MIN_HALF_WINDOW, 2 * MAX_HALF_WINDOW)
    spread, contrast = [], []
    for k in np.flatnonzero(np.isfinite(q[:, 0]) & np.isfinite(half)):
        x, y, r, R = int(round(q[k, 0])), int(round(q[k, 1])), int(half[k]), int(wide[k])
        if x - R < 0 or y - R < 0 or x + R >= w or y + R >= h:
            continue
        sl = (slice(y - r, y + r + 1), slice(x - r, x + r + 1))
        big = img[y - R:y + R + 1, x - R:x + R + 1]
        mean = float(np.mean(big))
        lo, hi = np.percentile(big, [5, 95])
        slopes = []
        for u in dirs[k]:
            if np.all(np.isfinite(u)):
                slopes.append(float(np.max(np.abs(gx[sl] * -u[1] + gy[sl] * u[0]))))
        if len(slopes) == 2 and min(slopes) > 0 and mean > 0:
            spread.append(mean / min(slopes))
            contrast.append((hi - lo) / mean)
    if not spread:
        return float("nan"), float("nan")
    return float(np.median(spread)), float(np.median(contrast))


def edge_width_px(gray: np.ndarray, corners: np.ndarray, board: Board, contrast=None) -> float:
    """The board's edge width in one frame, px: contrast x spread (`edge_measures`).

    contrast : the board's contrast / mean grey level when sharp, e.g. the median over a
    video's frames (frames.session does so); default this frame's own, which a smear
    longer than the squares lowers (the width then saturates near the square's size)."""
    spread, own = edge_measures(gray, corners, board)
    return float((own if contrast is None else contrast) * spread)
