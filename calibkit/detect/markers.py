"""Corners of marker boards (ChArUco, AprilGrid) in one image: every identified corner
counts, from partial boards too.

1. OpenCV's ArucoDetector (cv2.aruco, the board's dictionary: DICT_5X5_100 ...,
   DICT_APRILTAG_36h11) finds and decodes the markers, on the image and two variants of it
   that open the necks between an AprilGrid's tags and gap squares (`VARIANTS`); ids the
   board does not hold are ignored.
2. Each marker's four corners, whose board positions are known, give a homography
   board -> image; a board corner next to a found marker is *identified* and predicted
   through it (the mean over its markers: a ChArUco corner touches up to two, an
   AprilGrid corner belongs to one tag). The homography's Jacobian there gives the local
   scale (px per metre, its smaller singular value: foreshortening shrinks one way).
3. Sub-pixel refinement per corner (cornerSubPix) with a window from the *clear* radius
   around the corner, the board distance to the nearest feature that is not the corner's
   own saddle (`clear_radius_m`): a window reaching into a marker's bits would be pulled
   by their edges.
4. Per-corner checks as for checkerboards (`corners.corner_checks`), adapted to missing
   neighbours: its clear radius is below MIN_CLEAR_PX, it moved more than MAX_MOVE_FRACTION
   of the corner spacing, its window is not inside the image,
   landed on a neighbour, lies off its known neighbours' local grid, or its markers
   disagree on where it is. A failing corner is NaN with its reason.
5. The view counts when at least MIN_CORNERS corners pass and they span two dimensions
   of the board (`spans_two_dimensions`).

Corners are (N, 2) float64 px (x = column, y = row, 0-based, integer = pixel centre) in
board order (boards.board_points), NaN for corners not identified or dropped.
"""

import hashlib
import threading
from functools import lru_cache

import cv2
import numpy as np

from ..boards import Board, board_points, grid_coordinates
from ..images import as_gray_u8
from ..targets import charuco_markers, cv_dictionary
from .grid import mark_off_grid
from .refine import SUBPIX_CRITERIA

# Bump whenever a change can alter any detected marker-board corner (the corner cache of
# marker boards is keyed by it; checkerboards keep corners.DETECTOR_VERSION).
MARKER_DETECTOR_VERSION = "markers-1"

# A view needs this many corners ...
MIN_CORNERS = 12
# ... whose board positions spread at least this many squares (RMS about their mean)
# across the board's thinnest direction: two full rows of a ChArUco board spread 0.5.
MIN_SPREAD_SQUARES = 0.5
# cornerSubPix half-windows (`refine_marker_corners`), px: WINDOW_FRACTION x the clear radius,
# after (ChArUco) a pull pass of PULL_FRACTION x the square. Measured on rendered views of the
# 190-degree lens (10x7 squares of 40 mm, markers 30 mm; AprilGrid 6x4 tags of 45 mm, 0.3),
# RMS against truth: squares of 40-50 px 0.043-0.048 px at 1.0 (0.056-0.060 at 0.7, 0.21 at
# 1.3: the window reaches the markers' bits); ChArUco squares of 12-17 px 0.40-0.52 px
# without the pull pass, 0.09-0.40 with it at 0.35 (0.25: 0.25-0.79, 0.45: 0.09-0.45).
WINDOW_FRACTION = 1.0
PULL_FRACTION = 0.35
MIN_HALF_WINDOW = 2
MAX_HALF_WINDOW = 12
# A corner that moved further than MAX_MOVE_FRACTION of the board's smallest corner spacing
# (ChArUco: the square; AprilGrid: the gap) went to another corner. Not of the clear radius:
# a marker's homography predicts small squares' corners 1-3 px off (rendered 12-17 px
# squares), more than their clear radius (1.3-2.5 px), and the pull pass brings them in.
MIN_NEIGHBOUR_FRACTION = 0.5  # of the nearest grid spacing, px
MAX_MOVE_FRACTION = 0.5
# A corner whose clear radius is below this (px) is dropped: its window cannot stay clear of
# the markers (rendered 190-degree views, squares below 12 px, clear radius ~1.3 px: RMS
# 0.80 px ChArUco, 0.94 px AprilGrid against 0.22-0.34 px for 12-20 px squares and 0.05 px
# above 30 px).
MIN_CLEAR_PX = 1.5
MAX_DISAGREE_FRACTION = 0.5  # two markers' predictions of one corner, of the smallest spacing

def clear_radius_m(board: Board) -> float:
    """Board distance (m, Chebyshev: a square window) from a corner to the nearest feature
    other than its own saddle: ChArUco, the markers in the white squares ((square - marker)
    / 2); AprilGrid, the tag's first data cell (one border cell, tag / (bits + 2)) or the
    gap square's far side, whichever is nearer."""
    if board.kind == "charuco":
        return 0.5 * (board.square_m - board.marker_m)
    cells = cv_dictionary(board).markerSize + 2
    return min(board.square_m / cells, board.spacing_ratio * board.square_m)


def min_spacing_m(board: Board) -> float:
    """The smallest distance between neighbouring corners on the board, metres."""
    return float(np.diff(grid_coordinates(board, board.cols)).min())  # the first step is the square (tag) side


@lru_cache(maxsize=16)
def marker_layout(board: Board):
    """(marker_xy {id: (4, 2) board metres, OpenCV's corner order}, adjacency (N, 2) int
    marker ids per corner, -1 where none)."""
    P = board_points(board)[:, :2]
    cols = board.cols
    markers, adj = {}, np.full((board.n_corners, 2), -1, int)
    if board.kind == "charuco":
        s, m = board.square_m, board.marker_m
        for white, a, b, px0, py0 in charuco_markers(board):
            x0, y0 = px0 - s, py0 - s  # board frame: origin at the first inner corner
            markers[white] = np.array([[x0, y0], [x0 + m, y0], [x0 + m, y0 + m], [x0, y0 + m]])
            # the square (a, b) touches inner corners (a-1..a, b-1..b)
            for j in (b - 1, b):
                for i in (a - 1, a):
                    if 0 <= i < cols and 0 <= j < board.rows:
                        k = j * cols + i
                        adj[k, 0 if adj[k, 0] < 0 else 1] = white
        return markers, adj
    tx, ty = board.tags
    for t in range(tx * ty):
        c, r = t % tx, t // tx
        ll, lr, ul, ur = ((2 * r + dr) * cols + 2 * c + dc for dr, dc in ((0, 0), (0, 1), (1, 0), (1, 1)))
        markers[t] = P[[ul, ur, lr, ll]]  # OpenCV: top-left, top-right, bottom-right, bottom-left of the tag
        adj[[ul, ur, lr, ll], 0] = t
    return markers, adj


# The images OpenCV's marker detector is run on, in order (a marker's corners come from the
# first that decodes it). An AprilGrid's tag touches its four gap squares at its corners, and
# once blurred the necks between them threshold black: the tag's outline merges with them and
# OpenCV finds no quad. Lifting the dark levels (a square root) with a higher threshold
# constant, or a 2x2 dilation, opens the necks. Measured on a rendered 6x4 AprilGrid 0.35 m
# in front of the 190-degree lens (tags 40-55 px): 9 of 24 tags decoded as it is, 22 with
# the square root at constant 15, 23 dilated; 24 with the three together.
VARIANTS = (("as is", 7), ("sqrt", 15), ("dilate2", 7))


def _variant(gray, name):
    if name == "sqrt":
        lut = np.sqrt(np.arange(256) / 255.0) * 255.0
        return lut.round().astype(np.uint8)[gray]
    if name == "dilate2":
        return cv2.dilate(gray, np.ones((2, 2), np.uint8))
    return gray


@lru_cache(maxsize=64)
def _detector(board: Board, constant: float, perimeter_px: tuple | None = None):
    params = cv2.aruco.DetectorParameters()
    # OpenCV's own sub-pixel step on the marker corners: the homographies predict from them
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.adaptiveThreshConstant = float(constant)
    if perimeter_px is not None:  # (min px, max px, the image's longer side): the rates that give them there
        lo, hi, side = perimeter_px
        params.minMarkerPerimeterRate = (lo + 0.5) / side
        params.maxMarkerPerimeterRate = (hi + 0.5) / side
    return cv2.aruco.ArucoDetector(cv_dictionary(board), params)


def find_markers(gray, board: Board, frame_px=None):
    """(corners (M, 4, 2) px, ids (M,)) of the board's markers OpenCV decodes in the image,
    sorted by id: the union over VARIANTS of the image (the first variant that decodes an id
    gives its corners; two of one id in one variant, and ids outside the board, are left out:
    both would be wrong).

    frame_px : when the image is a crop of a larger one, that one's longer side (px): OpenCV's
    marker-perimeter limits are rates of the image's longer side, and a crop keeps the whole
    image's limits in pixels (the markers it decodes are those the whole image gives there).
    A whole image's markers are memoised by its pixels (FOUND_MEMO images): the rectified second
    pass starts from those the first pass decoded."""
    gray = as_gray_u8(gray)
    if frame_px is not None:
        return _find_markers(gray, board, frame_px)
    # a whole image: the second pass asks again for the markers of the images the first pass searched
    key = (board, gray.shape, hashlib.blake2b(np.ascontiguousarray(gray).data, digest_size=16).digest())
    with _FOUND_LOCK:
        got = _FOUND.get(key)
    if got is None:
        got = _find_markers(gray, board)
        with _FOUND_LOCK:  # the session's images are detected a thread each
            _FOUND[key] = got
            while len(_FOUND) > FOUND_MEMO:
                _FOUND.pop(next(iter(_FOUND)))
    px, ids = got
    return px.copy(), ids.copy()


# whole images' markers kept (find_markers), the latest first-pass session's images and more
FOUND_MEMO = 256
_FOUND = {}
_FOUND_LOCK = threading.Lock()


def _find_markers(gray, board: Board, frame_px=None):
    """`find_markers` on a uint8 image, not memoised."""
    markers, _ = marker_layout(board)
    side = max(gray.shape[:2])
    limits = None
    if frame_px is not None and int(frame_px) != side:
        p = cv2.aruco.DetectorParameters()  # OpenCV: int(rate x the longer side), px
        limits = (int(p.minMarkerPerimeterRate * int(frame_px)), int(p.maxMarkerPerimeterRate * int(frame_px)), side)
    found = {}
    for name, constant in VARIANTS:
        if len(found) == len(markers):  # every marker decoded: the other variants can add none
            break
        corners, ids, _ = _detector(board, constant, limits).detectMarkers(_variant(gray, name))
        if ids is None or len(ids) == 0:
            continue
        ids = ids.ravel().astype(int)
        c = np.asarray(corners, np.float64).reshape(-1, 4, 2)
        uniq, count = np.unique(ids, return_counts=True)
        for i, ci in zip(ids, c):
            if i in markers and count[uniq == i][0] == 1 and int(i) not in found:
                found[int(i)] = ci
    keys = sorted(found)
    return np.array([found[k] for k in keys]).reshape(-1, 4, 2), np.array(keys, int)


def predict_corners(board: Board, marker_px, ids):
    """Board corners predicted from the found markers.

    A corner is identified when a found marker touches it, and predicted by that marker's
    homography (from its four corners; the mean over the corner's markers). Homographies
    fitted over more markers predict worse on a fisheye (measured: 1.8 px median error
    against 0.3 px on 40 px squares of the 190-degree lens): the lens bends the board
    within a square or two.

    Returns (start (N, 2) px, NaN where no marker is next to the corner; scale (N,) px per
    metre, the smaller singular value of the homography's Jacobian there; spread (N,) px,
    how far the corner's markers' predictions lie apart, 0 with one marker).
    """
    markers, adj = marker_layout(board)
    P = board_points(board)[:, :2]
    n = board.n_corners
    sums, ssum, cnt = np.zeros((n, 2)), np.zeros(n), np.zeros(n)
    preds = [[] for _ in range(n)]
    for mid, q in zip(ids, marker_px):
        H = cv2.getPerspectiveTransform(markers[int(mid)].astype(np.float32), np.asarray(q, np.float32))
        ks = np.flatnonzero((adj == mid).any(axis=1))
        X = np.column_stack([P[ks], np.ones(len(ks))]) @ H.T
        p = X[:, :2] / X[:, 2:3]
        for k, pk, w in zip(ks, p, X[:, 2]):
            J = (H[:2, :2] - np.outer(pk, H[2, :2])) / w  # d(image)/d(board) at the corner
            sums[k] += pk
            ssum[k] += np.linalg.svd(J, compute_uv=False)[-1]
            cnt[k] += 1
            preds[k].append(pk)
    with np.errstate(invalid="ignore", divide="ignore"):
        start = np.where(cnt[:, None] > 0, sums / cnt[:, None], np.nan)
        scale = np.where(cnt > 0, ssum / cnt, np.nan)
    spread = np.array([np.ptp(np.asarray(p), axis=0).max() if len(p) > 1 else 0.0 for p in preds])
    return start, scale, spread


def refine_marker_corners(gray, start, scale, board: Board) -> np.ndarray:
    """(N, 2) px: cornerSubPix from `start`. ChArUco: first with a half-window of
    PULL_FRACTION x the local square in px (scale x square_m), which converges from a
    prediction a pixel or two off but feels the markers; then, for both kinds, with
    WINDOW_FRACTION x the clear radius (scale x clear_radius_m), inside the saddle's own
    zone. Clamped to [MIN_HALF_WINDOW, MAX_HALF_WINDOW]; NaN rows, and corners outside the
    image, stay as they are (`marker_corner_checks` drops the latter). (An AprilGrid
    has no pull pass: a tag corner's neighbour is only a gap away.)"""
    gray = as_gray_u8(gray)
    h, w = gray.shape
    out = np.array(start, np.float64)
    sizes = [WINDOW_FRACTION * scale * clear_radius_m(board)]
    if board.kind == "charuco":
        sizes.insert(0, PULL_FRACTION * scale * board.square_m)
    for size in sizes:
        with np.errstate(invalid="ignore"):  # a corner predicted outside the image stays there: checked later
            ok = (out[:, 0] >= 0) & (out[:, 0] <= w - 1) & (out[:, 1] >= 0) & (out[:, 1] <= h - 1)
        half = _half_window(size)
        for w_ in np.unique(half[ok]):
            sel = ok & (half == w_)
            pts = np.ascontiguousarray(out[sel], np.float32).reshape(-1, 1, 2)
            out[sel] = cv2.cornerSubPix(gray, pts, (int(w_), int(w_)), (-1, -1), SUBPIX_CRITERIA).reshape(-1, 2)
    return out


def _half_window(size) -> np.ndarray:
    """cornerSubPix's half-window (px) for a wanted size (N,) px: rounded and clamped."""
    with np.errstate(invalid="ignore"):
        return np.clip(np.round(size), MIN_HALF_WINDOW, MAX_HALF_WINDOW)


def marker_corner_checks(gray, start, refined, scale, spread, board: Board) -> dict:
    """{corner: reason} of identified corners that fail a check (module docstring, step 4)."""
    h, w = gray.shape[:2]
    gap = scale * min_spacing_m(board)
    square = scale * board.square_m
    ok = np.isfinite(start[:, 0])
    bad = {}
    clear = scale * clear_radius_m(board)
    for k in np.flatnonzero(ok & ~(clear >= MIN_CLEAR_PX)):
        bad[int(k)] = (f"clear radius {clear[k]:.1f} px around it (below {MIN_CLEAR_PX:g} px the window "
                       f"reaches the markers)")
    for k in np.flatnonzero(ok & (spread > MAX_DISAGREE_FRACTION * gap)):
        bad.setdefault(int(k), f"its markers put it {spread[k]:.1f} px apart (corner spacing {gap[k]:.1f} px)")
    moved = np.linalg.norm(refined - start, axis=1)
    for k in np.flatnonzero(ok & ~(moved <= MAX_MOVE_FRACTION * gap)):
        bad.setdefault(int(k), f"refinement moved it {moved[k]:.1f} px, corner spacing {gap[k]:.1f} px "
                               f"(limit {MAX_MOVE_FRACTION} x)")
    g = refined.reshape(board.rows, board.cols, 2)
    gx, gy = np.diff(grid_coordinates(board, board.cols)), np.diff(grid_coordinates(board, board.rows))
    near = np.full((board.rows, board.cols), np.inf)
    # distance to each grid neighbour, as a fraction of that neighbour's board spacing in px
    dr = np.linalg.norm(np.diff(g, axis=0), axis=-1) / gy[:, None]
    dc = np.linalg.norm(np.diff(g, axis=1), axis=-1) / gx[None, :]
    for arr, sl_a, sl_b in ((dr, np.s_[:-1], np.s_[1:]), (dc, np.s_[:, :-1], np.s_[:, 1:])):
        near[sl_a] = np.fmin(near[sl_a], arr)
        near[sl_b] = np.fmin(near[sl_b], arr)
    near = near.ravel()
    for k in np.flatnonzero(ok & (near < MIN_NEIGHBOUR_FRACTION * scale)):
        bad.setdefault(int(k), f"refined onto a neighbour's feature ({near[k] / scale[k]:.0%} of the "
                               f"board spacing from it)")
    mark_off_grid(refined, board, square, bad)
    # the window must lie inside the image: one cut by the edge sees half a saddle (a corner
    # 0.1 px outside a rendered image was refined 1.6 px inside it)
    m = _half_window(WINDOW_FRACTION * scale * clear_radius_m(board)) + 1  # the final pass's window
    with np.errstate(invalid="ignore"):
        out = ok & ~((refined[:, 0] >= m) & (refined[:, 0] <= w - 1 - m) & (refined[:, 1] >= m)
                     & (refined[:, 1] <= h - 1 - m))
    for k in np.flatnonzero(out):
        bad.setdefault(int(k), f"its {2 * m[k] - 1:.0f} px window is not inside the image")
    return bad


def spans_two_dimensions(corners, board: Board) -> tuple[bool, str]:
    """(True, "") when enough corners are known (MIN_CORNERS) spread over two dimensions of
    the board (MIN_SPREAD_SQUARES), else (False, why)."""
    ok = np.isfinite(np.asarray(corners)[:, 0])
    n = int(ok.sum())
    if n < MIN_CORNERS:
        return False, f"{n} corners identified (a view needs {MIN_CORNERS})"
    P = board_points(board)[ok, :2]
    thin = np.linalg.svd(P - P.mean(axis=0), compute_uv=False)[-1] / np.sqrt(n)
    if thin < MIN_SPREAD_SQUARES * board.square_m - 1e-9:
        return False, (f"its {n} corners lie along a line of the board (spread {thin / board.square_m:.2f} "
                       f"squares across it, a view needs {MIN_SPREAD_SQUARES})")
    return True, ""


def detect_marker_corners(gray, board: Board, marker_px=None, ids=None):
    """-> (corners (N, 2) px | None, note, dropped) for a marker board in one image.

    marker_px, ids : markers found elsewhere (e.g. in rectified views, mapped back to this
    image); by default `find_markers` on the image. corners None (the reason in note) when
    the view does not count (`spans_two_dimensions`). dropped: ({"corner", "reason"}, ...)
    of identified corners that failed a check, NaN in corners.
    """
    return refined_marker_corners(gray, board, marker_px, ids)[:3]


def refined_marker_corners(gray, board: Board, marker_px=None, ids=None):
    """detect_marker_corners' (corners, note, dropped) and the corners' local board spacing
    (N,) px (`predict_corners`' scale; None when no marker was found)."""
    gray = as_gray_u8(gray)
    if marker_px is None:
        marker_px, ids = find_markers(gray, board)
    if len(ids) == 0:
        return None, f"no {board.kind} markers ({board.dictionary}) found", (), None
    start, scale, spread = predict_corners(board, marker_px, ids)
    refined = refine_marker_corners(gray, start, scale, board)
    bad = marker_corner_checks(gray, start, refined, scale, spread, board)
    corners = refined.copy()
    corners[list(bad)] = np.nan
    good, why = spans_two_dimensions(corners, board)
    n_id = int(np.isfinite(start[:, 0]).sum())
    if not good:
        return None, f"{len(ids)} markers, {n_id} corners identified, {len(bad)} dropped: {why}", (), scale
    dropped = tuple({"corner": k, "reason": bad[k]} for k in sorted(bad))
    note = f"{len(ids)} markers, {n_id} of {board.n_corners} corners identified" + (
        f"; {len(dropped)} corner(s) dropped" if dropped else "")
    return corners, note, dropped, scale
