"""Checkerboards seen only in part (cut by the image edge, or beyond the lens's view): the
corners that are seen.

OpenCV's sector-based detector with CALIB_CB_LARGER (`cv2.findChessboardCornersSBWithMeta`),
asked for a MIN_LATTICE pattern, returns the whole lattice of corners it can follow, of any
size from that up, trimmed to the image and to squares of their colours; its corners are
refined and checked as a whole board's are (`finish.finish_corners` on the lattice's own grid),
then also dropped where the refinement window reached past the image's edge or no square of
checked colour vouches for them, and put in board order.

What a lattice does not say is where on the board it lies: the corners of a plain
checkerboard all look alike. Its place is one of the `placements` (a quarter turn k and an
offset in whole squares) that fit it inside the board and give its squares their printed
colours (the board's first square is dark, so the colours fix the offset's parity, col + row
mod 2, where the image's contrast tells dark from light). The corners are stored at the first
placement. For the calibration the choice does not matter to the lens or the pose: two
placements differ by a whole-square shift and quarter turns in the board's plane, which the
board pose absorbs. The board's bow does depend on it (its two terms are functions of the
board column and row, `calibration.residuals.warp_basis`): `bow_known` says which term all
placements agree on, and the calibration bends a partial view only by those
(`calibration.residuals.view_basis`); the bow is estimated from the whole views. A partial
view joins the calibration only once its corners fit one board pose under the first model,
made from the whole views (`calibration.session.check_partial`), which then narrows its places
by the board edges its image shows (`edge_evidence` through that pose, `rectified.resolve_place`):
where one place is left, its corners carry their true board numbers and it bends with the bow.

Lattice coordinates (a, b): column a, row b of the lattice's own grid (corner a + b * cols').
"""

import cv2
import numpy as np

from ..boards import Board

# Asked of the sector detector: with CALIB_CB_LARGER it returns every corner it can follow
# beyond this. 4 x 3 inner corners: 12 corners over two dimensions of the board, the least
# a marker-board view counts with (markers.MIN_CORNERS, markers.spans_two_dimensions, also
# required of the lattice's corners once checked), and the smallest grid in which every
# corner has at least 3 grid neighbours and the middle row's at least 5 (the local-grid
# check, grid.grid_residuals, needs 5).
MIN_LATTICE = (4, 3)
# Without CALIB_CB_ACCURACY (an upsampled search): the corners are refined in the image
# afterwards (refine.refine_corners), and on the rendered cut 190-degree views (15 views,
# seed 0) it is 3x faster and finds 13 lattices against 12; 0.1-0.2 s on a 1032x778 image
# with or without a board (the whole-board sector detector, with ACCURACY: 0.7-0.8 s).
PARTIAL_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_LARGER
# Each square of a lattice must sit at least this fraction of the two colours' contrast from
# their middle, on its own colour's side (`lattice_colour`): a square's centre is about 1/2 away
# (its colour's median); a cell that spans two rows (a lattice row slipped at a foreshortened
# edge of the board) has its centre on a corner or an edge, mid grey.
MIN_SQUARE_TOWARD = 0.25


def lattice_board(size, board: Board) -> Board:
    """The Board of a cols' x rows' lattice of `board`'s squares (its grid and square only)."""
    return Board(int(size[0]), int(size[1]), board.square_m)


def _turned(k, size):
    """(cols, rows) of a cols' x rows' lattice turned by k quarter turns."""
    return tuple(size) if k % 2 == 0 else (size[1], size[0])


def board_xy(placement, size, a, b):
    """Board (column, row) of lattice coordinates (a, b) (integer arrays, any value: beyond the
    lattice too) under placement (k, ox, oy): the lattice turned by k quarter turns ((a, b) ->
    (a, b), (rows'-1-b, a), (cols'-1-a, rows'-1-b), (b, cols'-1-a): proper turns, as the
    canonical order fixes the board's side), then shifted by (ox, oy) squares."""
    k, ox, oy = (int(v) for v in placement)
    c, r = (int(v) for v in size)
    x, y = [(a, b), (r - 1 - b, a), (c - 1 - a, r - 1 - b), (b, c - 1 - a)][k % 4]
    return x + ox, y + oy


def lattice_ab(placement, size, x, y):
    """The inverse of `board_xy`: lattice coordinates (a, b) of board (column, row) (x, y)."""
    k, ox, oy = (int(v) for v in placement)
    c, r = (int(v) for v in size)
    x, y = x - ox, y - oy
    return [(x, y), (y, r - 1 - x), (c - 1 - x, r - 1 - y), (c - 1 - y, x)][k % 4]


def board_indices(placement, size, board: Board) -> np.ndarray:
    """(cols' rows',) the board corner index of each lattice corner under placement (`board_xy`)."""
    b, a = np.divmod(np.arange(int(size[0]) * int(size[1])), int(size[0]))
    x, y = board_xy(placement, size, a, b)
    return y * board.cols + x


def placements(size, board: Board, first_dark) -> list:
    """[(k, ox, oy)] every place on the board a cols' x rows' lattice can have: turned by k
    quarter turns it fits inside the board, and its first square (corners 0, 1, cols', cols'+1)
    lands on a square of its colour (the board's square (x, y) is dark when x + y is even);
    first_dark None (colour not known) admits both colours. Ordered by k, then oy, then ox."""
    out = []
    for k in range(4):
        w, h = _turned(k, size)
        if w > board.cols or h > board.rows:
            continue
        for oy in range(board.rows - h + 1):
            for ox in range(board.cols - w + 1):
                idx = board_indices((k, ox, oy), size, board)
                sq = idx[[0, 1, size[0], size[0] + 1]]
                x, y = int((sq % board.cols).min()), int((sq // board.cols).min())
                if first_dark is None or ((x + y) % 2 == 0) == bool(first_dark):
                    out.append((k, ox, oy))
    return out


def bow_known(lattice: dict | None, board: Board) -> tuple:
    """(x, y): whether every placement of the lattice gives each of its corners the same bow
    term along board x (y), i.e. the same |xn| (|yn|) of `calibration.residuals.warp_basis`
    (the board's own 180-degree turn leaves the bow unchanged). (True, True) for a whole view
    (lattice None). A lattice spanning the board's whole width (height), in the only turn
    that fits, knows its x (y) term."""
    if not lattice:
        return (True, True)
    size, places = lattice["size"], lattice["placements"]
    out = []
    for axis, n in ((0, board.cols), (1, board.rows)):
        terms = {tuple(np.abs(2 * ((board_indices(p, size, board) // (board.cols if axis else 1)) % n)
                              - (n - 1)).tolist()) for p in places}
        out.append(len(terms) == 1)
    return tuple(out)


def place(lattice_corners, size, placement, board: Board) -> np.ndarray:
    """(N, 2) board-order corners, NaN off the lattice, from (cols' rows', 2) lattice-order ones."""
    out = np.full((board.n_corners, 2), np.nan)
    out[board_indices(placement, size, board)] = np.asarray(lattice_corners, np.float64).reshape(-1, 2)
    return out


def lattice_corners(corners, lattice: dict, board: Board) -> np.ndarray:
    """The inverse of `place` at the lattice's stored (first) placement: (cols' rows', 2)."""
    idx = board_indices(lattice["placements"][0], lattice["size"], board)
    return np.asarray(corners, np.float64)[idx]


def square_colours(gray, corners, size):
    """(toward (rows'-1, cols'-1), first_dark, contrast) of a cols' x rows' lattice (corners
    (cols' rows', 2) px, NaN allowed), from the grey at each square's centre (sampled as
    `order.canonical_permutation` samples it). contrast : the two parities' median greys'
    difference, levels; first_dark : whether the first square's parity (corners 0, 1, cols',
    cols'+1) is the darker; toward : each square's grey from their middle towards its parity's
    median, in units of the contrast (about 1/2 for a square, 0 for a cell whose centre falls on
    a corner or an edge), NaN where a corner is not known."""
    from .order import bilinear
    c, r = (int(v) for v in size)
    g = np.asarray(corners, np.float64).reshape(r, c, 2)
    centres = 0.25 * (g[:-1, :-1] + g[:-1, 1:] + g[1:, :-1] + g[1:, 1:])
    known = np.isfinite(centres).all(axis=-1)
    grey = np.full(known.shape, np.nan)
    grey[known] = bilinear(cv2.blur(np.asarray(gray).astype(np.float32), (3, 3)), centres[known])
    even = np.add(*np.indices(known.shape)) % 2 == 0
    if not (known & even).any() or not (known & ~even).any():
        return np.full(known.shape, np.nan), None, 0.0
    lo, hi = np.median(grey[known & even]), np.median(grey[known & ~even])
    toward = np.where(even, 0.5 * (lo + hi) - grey, grey - 0.5 * (lo + hi)) * np.sign(hi - lo)
    toward /= max(abs(hi - lo), 1e-9)
    return toward, bool(hi > lo), float(abs(hi - lo))


def lattice_colour(gray, corners, size):
    """(first_dark, why) of a cols' x rows' lattice (`square_colours`): whether its first square
    is dark; None (and why) unless its two parities differ by at least order.MIN_CONTRAST grey
    levels and every known square is clearly of its parity's colour (MIN_SQUARE_TOWARD). A
    lattice that follows the board's diagonal (each row shifted by a square, as the sector
    detector's lattice can on a foreshortened board) is a lattice of points too, but its cells'
    centres fall on corners, all mid grey."""
    from .order import MIN_CONTRAST
    toward, dark, contrast = square_colours(gray, corners, size)
    if dark is None:
        return None, "no square of each colour is known"
    if not contrast >= MIN_CONTRAST:
        return None, (f"its squares do not alternate in colour (the two parities differ by {contrast:.1f} grey "
                      f"levels, below {MIN_CONTRAST:g}): not the board's grid")
    wrong = int(np.sum(np.isfinite(toward) & ~(toward >= MIN_SQUARE_TOWARD)))
    if wrong:
        return None, (f"{wrong} of its {int(np.isfinite(toward).sum())} squares are not clearly of their parity's "
                      "colour: not the board's grid (a row or column slipped)")
    return dark, ""


def _colour_trimmed(gray, raw):
    """A lattice (rows', cols', 2) px without the outer rows and columns whose squares are not
    clearly of their parity's colour (`square_colours`, MIN_SQUARE_TOWARD) once refined and
    checked (`refine.refine_corners`, `finish.corner_checks`; a square with a dropped corner is
    not judged): the sector detector slips a row or column where it grows the lattice into a
    foreshortened edge of the board. The outer line beside the most such squares goes first,
    until none is left or those left are all inside (then `lattice_colour` refuses the lattice)."""
    from .finish import corner_checks
    from .refine import Smoothed, refine_corners
    smooth = Smoothed(gray)
    while min(raw.shape[:2]) >= 2:
        size = (raw.shape[1], raw.shape[0])
        grid, start = Board(size[0], size[1], 1.0), raw.reshape(-1, 2)
        refined, _ = refine_corners(gray, start, grid, smooth)
        refined[list(corner_checks(gray, start, refined, grid, smooth))] = np.nan
        toward, dark, _ = square_colours(gray, refined, size)
        bad = np.isfinite(toward) & ~(toward >= MIN_SQUARE_TOWARD)
        sides = [bad[0].sum(), bad[-1].sum(), bad[:, 0].sum(), bad[:, -1].sum()]
        if dark is None or not max(sides):
            break
        raw = [raw[1:], raw[:-1], raw[:, 1:], raw[:, :-1]][int(np.argmax(sides))]
    return raw


def _verified(gray, corners, size, dropped):
    """(corners, dropped) with every corner that is a corner of no square clearly of its parity's
    colour (`square_colours`, MIN_SQUARE_TOWARD; all four corners known) set to NaN and added to
    dropped: where the per-corner checks dropped its neighbours, no square vouches for its place in
    the lattice (the sector detector's lattice can zigzag there)."""
    c, r = (int(v) for v in size)
    toward, _, _ = square_colours(gray, corners, size)
    good = np.zeros((r, c), bool)
    ok = toward >= MIN_SQUARE_TOWARD  # NaN (an unknown corner) compares False
    for di in (0, 1):
        for dj in (0, 1):
            good[di:r - 1 + di, dj:c - 1 + dj] |= ok
    corners = np.array(corners, np.float64)
    lone = np.flatnonzero(np.isfinite(corners[:, 0]) & ~good.ravel())
    corners[lone] = np.nan
    more = tuple({"corner": int(k), "reason": "a corner of no square whose colour was checked (its neighbours "
                  "dropped): its place in the lattice unverified"} for k in lone)
    return corners, tuple(sorted(tuple(dropped) + more, key=lambda d: d["corner"]))


def _window_inside(corners, size, image_size, dropped):
    """(corners, dropped) with every corner whose refinement reached past the image's edge set to
    NaN and added to dropped: cornerSubPix's window (half-width WINDOW_FRACTION x its square,
    clamped as refine.refine_corners's last pass clamps it; 12 px where the square is not known)
    or, below refine.SADDLE_BELOW_PX, the saddle fit's patch and smoothing (SADDLE_RADIUS + 3
    SADDLE_SIGMA px). A cut board's corners reach the edge; there the window sees the image's
    border and ends biased (corners 7-8 px from the edge of rendered cut views: 0.75-1.2 px off)."""
    from .refine import (MIN_HALF_WINDOW, PASS_MAX_HALF_WINDOW, SADDLE_BELOW_PX, SADDLE_RADIUS, SADDLE_SIGMA,
                         WINDOW_FRACTION, local_square_px)
    w, h = image_size
    sq = local_square_px(corners, Board(int(size[0]), int(size[1]), 1.0))
    half = np.where(np.isfinite(sq), np.clip(np.round(WINDOW_FRACTION * np.nan_to_num(sq)), MIN_HALF_WINDOW,
                                             PASS_MAX_HALF_WINDOW[-1]), PASS_MAX_HALF_WINDOW[-1])
    half = np.where(np.isfinite(sq) & (sq < SADDLE_BELOW_PX), np.ceil(SADDLE_RADIUS + 3 * SADDLE_SIGMA), half)
    c = np.array(corners, np.float64)
    room = np.min([c[:, 0], c[:, 1], w - 1 - c[:, 0], h - 1 - c[:, 1]], axis=0)
    near = np.flatnonzero(np.isfinite(c[:, 0]) & ~(room >= half + 1))
    c[near] = np.nan
    more = tuple({"corner": int(k), "reason": f"{room[k]:.1f} px from the image's edge: its refinement window "
                  f"({half[k]:.0f} px) reached past it"} for k in near)
    return c, tuple(sorted(tuple(dropped) + more, key=lambda d: d["corner"]))


def _inside(raw, image_size):
    """Trim a lattice (rows', cols', 2) px to the corners inside the image: an outer row or column
    with a corner beyond the pixel centres' range goes (the one with most such corners first),
    until none is left; the sector detector extrapolates a lattice's edge past the image's."""
    w, h = image_size
    while raw.size:
        out = ~((raw[..., 0] >= 0) & (raw[..., 0] <= w - 1) & (raw[..., 1] >= 0) & (raw[..., 1] <= h - 1))
        if not out.any():
            break
        sides = [out[0].sum(), out[-1].sum(), out[:, 0].sum(), out[:, -1].sum()]
        raw = [raw[1:], raw[:-1], raw[:, 1:], raw[:, :-1]][int(np.argmax(sides))]
    return raw


def _ends_on_every_side(gray, corners, size, first_dark) -> bool:
    """Whether the image shows the board ending one line beyond every side of the lattice
    (edge_evidence "end" on all four): then the lattice is a whole board of its own size in view,
    not a part of a larger one. The lattice's image is taken as the homography of its corners
    (board to image): one line beyond its edge the squares are sampled at their centres, half a
    square from their edges, and a side the homography does not predict that well (a strongly
    bent board) is left unjudged, so only a board whose every edge is seen is refused."""
    c, r = (int(v) for v in size)
    a, b = np.meshgrid(np.arange(c, dtype=np.float64), np.arange(r, dtype=np.float64))
    ok = np.isfinite(corners[:, 0])
    if ok.sum() < 8:
        return False
    H, _ = cv2.findHomography(np.column_stack([a.ravel(), b.ravel()])[ok], corners[ok], 0)
    if H is None:
        return False

    def project(ab):
        p = np.column_stack([ab, np.ones(len(ab))]) @ H.T
        return p[:, :2] / p[:, 2:3]
    ev = edge_evidence(gray, project, size, first_dark)
    return len(ev) == len(SIDES) and set(ev.values()) == {"end"}


def detect_partial(gray: np.ndarray, board: Board):
    """-> (corners (N, 2) | None, note, dropped, lattice | None, whole): the part of a plain
    checkerboard the sector detector follows (see the module's docstring).

    corners : board order at the first placement, NaN off the lattice and where a corner
    failed `finish.corner_checks`, `_window_inside` or `_verified`; dropped : ({"corner": board
    index, "reason"}, ...).
    lattice : {"size": [cols', rows'], "placements": [[k, ox, oy], ...], "first_dark": bool}.
    whole : the lattice is the whole board (then corners are the board's, canonical
    order, lattice None). corners None (note says why) when nothing is found, the lattice
    does not fit the board, fewer than finish.MIN_GOOD_FRACTION of its corners pass the
    checks, or those left are fewer than markers.MIN_CORNERS or lie along a line.
    """
    from .finish import MIN_GOOD_FRACTION, finish_corners
    from .markers import spans_two_dimensions
    try:
        ok, raw, meta = cv2.findChessboardCornersSBWithMeta(gray, MIN_LATTICE, PARTIAL_FLAGS)
    except cv2.error as e:
        from ..images import cv2_error_text
        return None, f"partial: OpenCV error {cv2_error_text(e)}", (), None, False
    if not ok or raw is None or meta is None or meta.size != len(raw):
        return None, f"partial: no lattice of {MIN_LATTICE[0]}x{MIN_LATTICE[1]} or more", (), None, False
    raw = _inside(raw.reshape(meta.shape[0], meta.shape[1], 2).astype(np.float64), gray.shape[::-1])
    if raw.size:
        raw = _colour_trimmed(gray, raw)
    size = (int(raw.shape[1]), int(raw.shape[0])) if raw.size else (0, 0)
    if min(size) < min(MIN_LATTICE) or max(size) < max(MIN_LATTICE):
        return None, (f"partial: a {meta.shape[1]}x{meta.shape[0]} lattice, {size[0]}x{size[1]} of it inside the image "
                      f"with squares of their colours (fewer than {MIN_LATTICE[0]}x{MIN_LATTICE[1]})"), (), None, False
    if not placements(size, board, None):
        return None, (f"partial: a {size[0]}x{size[1]} lattice does not fit the {board.cols}x{board.rows} board "
                      "(check the board size)"), (), None, False
    got, note, dropped = finish_corners(gray, raw.reshape(-1, 2), lattice_board(size, board))
    if got is None:
        return None, f"partial {size[0]}x{size[1]}: {note}", (), None, False
    dark, why = lattice_colour(gray, got, size)
    if dark is None:
        return None, f"partial {size[0]}x{size[1]}: {why}", (), None, False
    if sorted(size) == sorted(board.pattern_size):  # the whole board: as the other detectors'
        if size != board.pattern_size:  # rows of cols corners (a mirror the canonical order undoes)
            raw = raw.transpose(1, 0, 2)
        corners, note, dropped = finish_corners(gray, raw.reshape(-1, 2), board)
        if corners is None:
            return None, f"partial {size[0]}x{size[1]}: {note}", (), None, False
        corners, dropped = _window_inside(corners, board.pattern_size, gray.shape[::-1], dropped)
        corners, dropped = _verified(gray, corners, board.pattern_size, dropped)
        if not np.isfinite(corners[:, 0]).sum() >= MIN_GOOD_FRACTION * board.n_corners:
            return None, (f"partial {size[0]}x{size[1]}: fewer than {MIN_GOOD_FRACTION:.0%} of its corners on squares "
                          "of their colours"), (), None, False
        return corners, note, dropped, None, True
    got, dropped = _window_inside(got, size, gray.shape[::-1], dropped)
    got, dropped = _verified(gray, got, size, dropped)
    if _ends_on_every_side(gray, got, size, dark):
        return None, (f"partial: a whole {size[0]}x{size[1]} board is in view (its edge shows on every side), "
                      f"not a part of the {board.cols}x{board.rows} board (check the board size)"), (), None, False
    places = placements(size, board, dark)
    idx = board_indices(places[0], size, board)
    corners = place(got, size, places[0], board)
    fine, why = spans_two_dimensions(corners, board)
    if not fine:
        return None, f"partial {size[0]}x{size[1]}: {why}", (), None, False
    dropped = tuple({"corner": int(idx[d["corner"]]), "reason": d["reason"]} for d in dropped)
    lattice = {"size": list(size), "placements": [list(p) for p in places], "first_dark": dark}
    known = bow_known(lattice, board)
    where = ("its place on the board known" if all(known) else
             f"its place on the board one of {len(places)} (the bow from the whole views"
             + (", its x term from this one" if known[0] else ", its y term from this one" if known[1] else "") + ")")
    head = f"partial: {size[0]}x{size[1]} of {board.cols}x{board.rows} inner corners, {where}"
    return corners, "; ".join(filter(None, [head, note])), dropped, lattice, False


# The sides of a lattice, in its own coordinates: the line of corners just beyond it (a = -1,
# a = cols', b = -1, b = rows') and the step from a corner of its edge to that line.
SIDES = {"a-": (-1, 0), "a+": (1, 0), "b-": (0, -1), "b+": (0, 1)}


def _side_points(side, size):
    """(a, b) integer arrays of the corners one line beyond a lattice's side."""
    c, r = (int(v) for v in size)
    if side[0] == "a":
        return np.full(r, -1 if side == "a-" else c), np.arange(r)
    return np.arange(c), np.full(c, -1 if side == "b-" else r)


def edge_evidence(gray, project, size, first_dark) -> dict:
    """{side: "end" | "more"} for the sides of a lattice (`SIDES`) where the image shows whether
    the board goes on beyond it, judged one line of corners beyond the lattice's edge.

    project : lattice coordinates (M, 2) (a, b, in squares, any real value) -> (M, 2) px (the
    board pose under a model); first_dark : the lattice's first square's colour.
    At each corner of that line the four squares around it are sampled at their centres (the
    lattice's own greys, `square_colours`'s sampling): the two on the lattice's side are always
    the board's squares (the outer squares lie beyond the outer inner corners) and must be of
    their colours (MIN_SQUARE_TOWARD), which says the prediction holds there; the two beyond
    them are squares of their colours where the board goes on (an X-junction: "more"), and
    margin where the lattice's edge is the board's last inner line (one of them of the other
    colour: "end"). A side is judged when at least 2 of its corners, with their 4 squares,
    fall inside the image and every one of them that is judged agrees; else it is left out
    (the image's edge, the lens's rim, or a prediction too far off)."""
    from .order import bilinear
    c, r = (int(v) for v in size)
    smooth = cv2.blur(np.asarray(gray).astype(np.float32), (3, 3))
    h, w = smooth.shape
    sa, sb = np.meshgrid(np.arange(c - 1) + 0.5, np.arange(r - 1) + 0.5)
    own = project(np.column_stack([sa.ravel(), sb.ravel()]))
    par = (np.floor(sa) + np.floor(sb)).ravel() % 2 == 0  # the first square's parity
    okc = np.isfinite(own).all(axis=1)
    grey = bilinear(smooth, own[okc])
    dark_med = np.median(grey[(par == bool(first_dark))[okc]])
    light_med = np.median(grey[(par != bool(first_dark))[okc]])
    mid, contrast = 0.5 * (dark_med + light_med), light_med - dark_med
    if not contrast > 0:  # the dark squares not darker: the colour the lattice was given does not hold here
        return {}
    out = {}
    for side, (da, db) in SIDES.items():
        a, b = _side_points(side, size)
        votes = []
        for ai, bi in zip(a, b):
            # the 4 squares around corner (ai, bi): centres at +-0.5; "inner" the two towards the lattice
            offs = np.array([[-0.5, -0.5], [0.5, -0.5], [-0.5, 0.5], [0.5, 0.5]])
            centres = np.array([ai, bi], float) + offs
            inner = (offs @ np.array([da, db], float)) < 0
            q = project(np.vstack([[ai, bi], centres]))
            if not (np.isfinite(q).all() and (q[:, 0] >= 1).all() and (q[:, 0] <= w - 2).all()
                    and (q[:, 1] >= 1).all() and (q[:, 1] <= h - 2).all()):
                continue
            g = bilinear(smooth, q[1:])
            dark = ((np.floor(centres[:, 0]) + np.floor(centres[:, 1])) % 2 == 0) == bool(first_dark)
            toward = np.where(dark, mid - g, g - mid) / contrast
            if not (toward[inner] >= MIN_SQUARE_TOWARD).all():
                votes.append("unclear")
            elif (toward[~inner] >= MIN_SQUARE_TOWARD).all():
                votes.append("more")
            elif (toward[~inner] <= -MIN_SQUARE_TOWARD).any():
                votes.append("end")
            else:
                votes.append("unclear")
        judged = [v for v in votes if v != "unclear"]
        if len(votes) >= 2 and len(judged) >= max(2, len(votes) // 2) and len(set(judged)) == 1:
            out[side] = judged[0]
    return out


def narrowed(lattice: dict, evidence: dict, board: Board) -> list:
    """The lattice's placements that agree with edge_evidence: a side judged "end" lies on the
    board's last inner line (the next line is off the board), a side judged "more" does not."""
    size = lattice["size"]
    keep = []
    for p in lattice["placements"]:
        fine = True
        for side, e in evidence.items():
            a, b = _side_points(side, size)
            x, y = board_xy(p, size, a[:1], b[:1])
            off = not (0 <= int(x[0]) < board.cols and 0 <= int(y[0]) < board.rows)
            fine &= off == (e == "end")
        if fine:
            keep.append(list(p))
    return keep

