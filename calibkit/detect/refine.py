"""Sub-pixel refinement of detected corners with a cornerSubPix window sized per corner.

Corners are (N, 2) float64 px (x = column, y = row, 0-based, integer = pixel centre) in a
board-grid order of `rows` rows of `cols`; square sizes are px.
"""

import cv2
import numpy as np

from ..boards import Board
from ..images import as_gray_u8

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
# Small squares: below SADDLE_BELOW_PX the adaptive window is clamped at MIN_HALF_WINDOW
# (0.45 x 11.1 px = 5) and so reaches past the square; cornerSubPix then ends 0.5-4.7 px off
# on rendered 190-degree boards (seeds 3, 7, 11: RMS 0.07 px for 9-10 px squares, 0.10 at
# 8-9, 0.12 at 7.5-8, > 0.6 below 7.5). There the corner is the saddle point of a quadratic
# surface fitted to a SADDLE_SIGMA-smoothed (2 SADDLE_RADIUS + 1)^2 patch (as in ROCHADE /
# OCamCalib): RMS 0.05-0.08 px from 6 to 14 px squares on the same renders (sigma 1-2.5 and
# radius 2-4 measured; sigma 2, radius 2 best). A corner whose patch is no saddle (an edge,
# a bad detector corner) or whose fit does not converge is NaN: `corner_checks` drops it.
SADDLE_BELOW_PX = 11.0
SADDLE_SIGMA = 2.0
SADDLE_RADIUS = 2
SADDLE_ITERATIONS = 5
# A patch flat to rounding (a clipped highlight, a uniform margin) fits coefficients of 1e-13 grey
# levels, whose Hessian's determinant has either sign: a saddle needs -det above this floor
# (levels^2 / px^4). A real one's is above 1e-3 even at 1 grey level of contrast across the patch.
SADDLE_DET_FLOOR = 1e-12
# A cornerSubPix window that reaches a straight edge (the board's border, a cut square, a dark
# margin) can pull a corner along that edge by up to half a square, where the move and grid
# checks still pass it. A corner is an X-junction: the saddle point of the smoothed image
# (`saddle_points`) lies within this of every refined corner on the real sessions (p99 0.14-0.7
# px, worst 1.9 px over 4300 corners of ocam-* and opencv-omnidir); a point on an edge has no
# saddle, or one farther away.
MAX_SADDLE_OFFSET_PX = 2.5
# cornerSubPix's stop: 100 iterations or a step below 1e-3 px (far below the corners' 0.05-0.3 px noise);
# marker corners use it too
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-3)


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
        out[sel] = cv2.cornerSubPix(gray, pts, (int(w), int(w)), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)
    return out


# The Gaussian's kernel side, px: OpenCV's own choice for a float64 image (2 round(4 sigma) + 1), given
# explicitly so that a tile of `Smoothed` knows the margin its values need.
SADDLE_KSIZE = 2 * int(round(4 * SADDLE_SIGMA)) + 1


class Smoothed:
    """The image `saddle_points` fits: float64, smoothed with a Gaussian of SADDLE_SIGMA px, made in
    TILE x TILE tiles as patches are asked for (``smooth[y0:y1, x0:x1]``, ``smooth.shape``). A board
    covers a part of its image, and the whole image's blur cost 16 ms a 1032x778 image, a fifth of
    finishing its corners. A tile is blurred from the image with a margin of the kernel's radius, so
    its values are the whole image's bit for bit (OpenCV's border rule applies at the image's own
    edges only)."""

    TILE = 32

    def __init__(self, gray):
        self.image = as_gray_u8(gray)
        self.shape = self.image.shape
        self._made = set()  # the tiles (ty, tx) blurred so far
        # the tiles are written here as they are made; untouched pages are never allocated by the
        # system, so its size costs nothing
        self._dense = np.empty(self.shape)

    def _make(self, ty, tx):
        if (ty, tx) in self._made:
            return
        h, w = self.shape
        m, T = SADDLE_KSIZE // 2, self.TILE
        y0, x0 = max(0, ty * T - m), max(0, tx * T - m)
        y1, x1 = min(h, (ty + 1) * T + m), min(w, (tx + 1) * T + m)
        b = cv2.GaussianBlur(self.image[y0:y1, x0:x1].astype(np.float64), (SADDLE_KSIZE, SADDLE_KSIZE), SADDLE_SIGMA)
        self._dense[ty * T:min(h, (ty + 1) * T), tx * T:min(w, (tx + 1) * T)] = \
            b[ty * T - y0:min(h, (ty + 1) * T) - y0, tx * T - x0:min(w, (tx + 1) * T) - x0]
        self._made.add((ty, tx))

    def __getitem__(self, index):
        """The smoothed values of rows ys, columns xs: two slices with steps of 1 inside the image."""
        ys, xs = index
        T = self.TILE
        for ty in range(ys.start // T, (ys.stop - 1) // T + 1):
            for tx in range(xs.start // T, (xs.stop - 1) // T + 1):
                self._make(ty, tx)
        return self._dense[ys, xs].copy()

    def at(self, ys, xs):
        """The smoothed values at integer pixels (ys, xs) (arrays of one shape, inside the image):
        the tiles that hold them made first, then one gather."""
        T = self.TILE
        for ty, tx in set(zip((ys // T).ravel().tolist(), (xs // T).ravel().tolist())):
            self._make(ty, tx)
        return self._dense[ys, xs]


def saddle_points(gray, corners, smooth=None) -> np.ndarray:
    """(N, 2) saddle point of the smoothed image near each corner, px; NaN where none.

    The image is smoothed with a Gaussian of SADDLE_SIGMA px; around the pixel
    nearest the corner, f = a x^2 + b xy + c y^2 + d x + e y + g is fitted (least
    squares) to the (2 SADDLE_RADIUS + 1)^2 patch and the corner moved to the
    stationary point of f, up to SADDLE_ITERATIONS times until it stays in the
    same pixel. NaN when f has no saddle (b^2 - 4 a c at most SADDLE_DET_FLOOR), the
    point leaves the patch or the image, or it does not settle.

    Every corner's step at once: a loop over corners cost 22 ms a 48-corner board (a third
    of finishing it) in Python overhead alone.
    """
    g = Smoothed(gray) if smooth is None else smooth  # smooth: `Smoothed(gray)`, made once by a caller that fits twice
    r = SADDLE_RADIUS
    yy, xx = (a.ravel() for a in np.mgrid[-r:r + 1, -r:r + 1].astype(np.float64))
    fit = np.linalg.pinv(np.stack([xx * xx, xx * yy, yy * yy, xx, yy, np.ones_like(xx)], 1))
    h, w = g.shape
    pts = np.asarray(corners, np.float64).reshape(-1, 2)
    out = np.full_like(pts, np.nan)
    live = np.flatnonzero(np.isfinite(pts).all(axis=1))
    cx, cy = np.rint(pts[live, 0]).astype(int), np.rint(pts[live, 1]).astype(int)
    for _ in range(SADDLE_ITERATIONS):
        inside = (cx - r >= 0) & (cy - r >= 0) & (cx + r < w) & (cy + r < h)
        live, cx, cy = live[inside], cx[inside], cy[inside]
        if not len(live):
            break
        a, b, c, d, e, _g = fit @ _patches(g, cx, cy, r).T
        det = 4 * a * c - b * b  # of the Hessian [[2a, b], [b, 2c]]
        with np.errstate(invalid="ignore", divide="ignore"):
            ox, oy = (b * e - 2 * c * d) / det, (b * d - 2 * a * e) / det  # the stationary point
        ok = (det < -SADDLE_DET_FLOOR) & (np.maximum(np.abs(ox), np.abs(oy)) <= r)  # a saddle, inside the patch
        sx, sy = np.rint(np.where(ok, ox, 0)).astype(int), np.rint(np.where(ok, oy, 0)).astype(int)
        done = ok & (sx == 0) & (sy == 0)
        out[live[done]] = np.column_stack([cx[done] + ox[done], cy[done] + oy[done]])
        go = ok & ~done
        live, cx, cy = live[go], cx[go] + sx[go], cy[go] + sy[go]
    return out


def _patches(g, cx, cy, r) -> np.ndarray:
    """(K, (2 r + 1)^2) values of g (a `Smoothed` or an array) around the pixels (cx, cy), each
    patch row by row, as g[cy - r:cy + r + 1, cx - r:cx + r + 1].ravel() reads it."""
    dy, dx = (a.ravel() for a in np.mgrid[-r:r + 1, -r:r + 1])
    ys, xs = cy[:, None] + dy, cx[:, None] + dx
    if isinstance(g, Smoothed):
        return g.at(ys, xs)
    return np.asarray(g, np.float64)[ys, xs]


def refine_corners(gray, corners, board: Board, smooth=None) -> tuple[np.ndarray, np.ndarray]:
    """Sub-pixel corners with a window sized per corner from its local square.

    Two cornerSubPix passes; half-window = WINDOW_FRACTION x `local_square_px`
    clamped to [MIN_HALF_WINDOW, PASS_MAX_HALF_WINDOW[pass]], sizes recomputed
    from the corners of the previous pass. Corners whose local square (on the
    input corners) is below SADDLE_BELOW_PX are instead located by `saddle_points`
    from the input corners, NaN where it finds no saddle.

    Parameters
    ----------
    gray : (H, W) uint8 image.
    corners : (N, 2) px, board-grid order (any of its start corners).
    board : the board; only its grid shape is used.

    Returns
    -------
    refined : (N, 2) float64 px; NaN for a small-square corner without a saddle.
    moved_px : (N,) distance each corner moved, px (NaN with it). This function does not
        judge it; `detect_image` rejects moves beyond MAX_MOVE_FRACTION x the
        local square.
    """
    gray = as_gray_u8(gray)
    start = np.asarray(corners, np.float64).reshape(-1, 2)
    out = start
    for cap in PASS_MAX_HALF_WINDOW:
        size = local_square_px(out, board)
        half = np.clip(np.round(WINDOW_FRACTION * size), MIN_HALF_WINDOW, cap).astype(int)
        out = _subpix(gray, out, half)
    small = local_square_px(start, board) < SADDLE_BELOW_PX
    if small.any():
        out = out.copy()
        out[small] = saddle_points(gray, start[small], smooth)
    return out, np.linalg.norm(out - start, axis=1)
