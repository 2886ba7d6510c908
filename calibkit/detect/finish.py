"""Finishing a detected board grid in one image: sub-pixel refinement, the per-corner checks and
the canonical order (`finish_corners`), for whichever detector found the grid (`corners`, the
partial lattices of `partial`, the rectified views of `rectified`).

Corners are float64 (N, 2) px (x = column, y = row, 0-based, integer = pixel centre) in a
board-grid order of `rows` rows of `cols`.
"""

import numpy as np

from ..boards import Board
from .grid import mark_off_grid
from .order import canonical_permutation
from .refine import (MAX_MOVE_FRACTION, MAX_SADDLE_OFFSET_PX, SADDLE_BELOW_PX, local_square_px, refine_corners,
                     saddle_points, Smoothed)

# A view keeps its board when at least this fraction of the corners pass the
# per-corner checks (and the rest become NaN, unobserved): half a grid still
# spans two dimensions of the board, which a pose and the lens need.
MIN_GOOD_FRACTION = 0.5
# A refined corner nearer than this fraction of its local square to a grid
# neighbour has converged onto the neighbour's feature.
MIN_NEIGHBOUR_FRACTION = 0.5


def corner_checks(gray: np.ndarray, start: np.ndarray, refined: np.ndarray, board: Board, smooth=None) -> dict:
    """{input index: reason} of refined corners that fail a per-corner check.

    A corner fails when the refinement found no corner (NaN: no saddle in a small
    square, `refine.saddle_points`), when it moved it more than MAX_MOVE_FRACTION x its
    local square (measured on `start`; it landed on another feature), when it left
    the image, when it ended nearer than MIN_NEIGHBOUR_FRACTION x its square to
    a grid neighbour (two corners on one feature), when it lies more than
    MAX_GRID_FRACTION x its square off its neighbours' local grid (`grid_residuals`),
    or when the image has no saddle point within MAX_SADDLE_OFFSET_PX of it (it slid
    along an edge: no X-junction there).
    """
    h, w = gray.shape[:2]
    size = local_square_px(start, board)
    moved = np.linalg.norm(refined - start, axis=1)
    bad = {}
    for k in np.flatnonzero(~np.isfinite(refined).all(axis=1)):
        bad[int(k)] = (f"square {size[k]:.1f} px: no saddle point found (squares below "
                       f"{SADDLE_BELOW_PX:g} px are located by a saddle-point fit)")
    for k in np.flatnonzero(moved > MAX_MOVE_FRACTION * size):
        bad[int(k)] = (f"refinement moved it {moved[k]:.1f} px in a {size[k]:.1f} px square "
                       f"(limit {MAX_MOVE_FRACTION} x)")
    g = refined.reshape(board.rows, board.cols, 2)
    near = np.full((board.rows, board.cols), np.inf)
    dr = np.linalg.norm(np.diff(g, axis=0), axis=-1)
    dc = np.linalg.norm(np.diff(g, axis=1), axis=-1)
    near[:-1] = np.fmin(near[:-1], dr)
    near[1:] = np.fmin(near[1:], dr)
    near[:, :-1] = np.fmin(near[:, :-1], dc)
    near[:, 1:] = np.fmin(near[:, 1:], dc)
    for k in np.flatnonzero(near.ravel() < MIN_NEIGHBOUR_FRACTION * size):
        bad.setdefault(int(k), f"refined onto a neighbour's feature ({near.ravel()[k]:.1f} px from it "
                               f"in a {size[k]:.1f} px square)")
    mark_off_grid(refined, board, size, bad)
    live = np.flatnonzero(np.isfinite(refined).all(axis=1))
    off = np.linalg.norm(saddle_points(gray, refined[live], smooth) - refined[live], axis=1)
    for k, d in zip(live[~(off <= MAX_SADDLE_OFFSET_PX)], off[~(off <= MAX_SADDLE_OFFSET_PX)]):
        bad.setdefault(int(k), "no X-junction where it was refined (slid along an edge): "
                       + (f"the nearest saddle point is {d:.1f} px away" if np.isfinite(d) else "no saddle point near it")
                       + f" (limit {MAX_SADDLE_OFFSET_PX} px)")
    out = ~((refined[:, 0] >= 0) & (refined[:, 0] <= w - 1) & (refined[:, 1] >= 0) & (refined[:, 1] <= h - 1))
    for k in np.flatnonzero(out):
        bad.setdefault(int(k), "refined outside the image")
    return bad


def finish_corners(gray: np.ndarray, raw, board: Board):
    """Refine, check and order raw detector corners (any board-grid order).

    Returns (corners | None, note, dropped): corners (N, 2) px in canonical order
    with the corners failing `corner_checks` NaN; dropped lists them
    ({"corner": canonical index, "reason"}, ...) by index. None (with the reason
    as note) when fewer than MIN_GOOD_FRACTION of the corners pass.
    """
    start = np.asarray(raw, np.float64).reshape(-1, 2)
    smooth = Smoothed(gray)  # the saddle fits' image, once for the refinement and the checks
    refined, _ = refine_corners(gray, start, board, smooth)
    bad = corner_checks(gray, start, refined, board, smooth)
    good = board.n_corners - len(bad)
    if good < MIN_GOOD_FRACTION * board.n_corners:
        k = next(iter(sorted(bad)))
        return None, (f"only {good} of {board.n_corners} corners passed the per-corner checks "
                      f"(need {MIN_GOOD_FRACTION:.0%}); e.g. {bad[k]}"), ()
    # order on the full grid (the dropped corners at their detector positions), then drop them
    filled = refined.copy()
    idx = np.fromiter(bad, int, len(bad))
    filled[idx] = start[idx]
    perm, note = canonical_permutation(gray, filled, board)
    corners = refined[perm]
    inv = np.argsort(perm)
    dropped = tuple({"corner": int(inv[j]), "reason": bad[j]} for j in sorted(bad, key=lambda j: inv[j]))
    corners[[d["corner"] for d in dropped]] = np.nan
    if dropped:
        note = "; ".join(filter(None, [note, f"{len(dropped)} corner(s) dropped"]))
    return corners, note, dropped
