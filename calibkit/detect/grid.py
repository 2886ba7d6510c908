"""How far each corner lies from the local grid of its neighbours (any board kind, missing
corners allowed). Pixels (x = column, y = row), 0-based; corners (N, 2) in board order."""

import cv2
import numpy as np

from ..boards import Board, board_points

# A corner further than this fraction of its square from where its 3 x 3 neighbours'
# homography puts it (`grid_residuals`, reach 1) is off the grid. Rendered fisheye
# boards (190-degree lens, squares of 6-80 px): the true corners reach 0.17 (the
# lens's curvature); a 5 x 5 reach would flag correct corners of big, bent boards.
MAX_GRID_FRACTION = 0.35


def grid_residuals(corners: np.ndarray, board: Board, reach: int = 1) -> np.ndarray:
    """(N,) distance (px) of each corner from where its grid neighbours put it.

    For each corner, a homography from board to image is fitted (least squares) to the
    corners within `reach` grid steps of it (itself excluded, NaN neighbours skipped)
    and the corner compared with its prediction: locally a checkerboard's image is
    projective, so a corner off its neighbours' grid sits on the wrong feature. NaN
    where fewer than 5 neighbours are known (4 would fit any point exactly).
    """
    c = np.asarray(corners, np.float64).reshape(-1, 2)
    rc = np.indices((board.rows, board.cols)).reshape(2, -1).T  # (N, 2) row, col
    grid = rc[:, ::-1].astype(np.float64)  # board (x, y) in squares
    if board.kind == "aprilgrid":  # tags and gaps alternate: the grid in board metres, per tag side
        grid = board_points(board)[:, :2] / board.square_m
    out = np.full(len(c), np.nan)
    known = np.isfinite(c[:, 0])
    for k in range(len(c)):
        near = known & (np.abs(rc - rc[k]).max(axis=1) <= reach)
        near[k] = False
        if near.sum() < 5 or not known[k]:
            continue
        H, _ = cv2.findHomography(grid[near], c[near], 0)
        if H is None:
            continue
        p = H @ np.array([grid[k, 0], grid[k, 1], 1.0])
        out[k] = float(np.linalg.norm(p[:2] / p[2] - c[k]))
    return out


def mark_off_grid(refined: np.ndarray, board: Board, square: np.ndarray, bad: dict) -> None:
    """Add to bad ({corner index: reason}) the corners of refined (N, 2) more than
    MAX_GRID_FRACTION x their local square (N,) px off their neighbours' grid, the worst
    first and the grid fitted again without it: a wrong corner also pulls its neighbours'
    predictions. Corners already in bad take no part."""
    off = np.array(refined, np.float64)
    off[list(bad)] = np.nan
    while True:
        r = grid_residuals(off, board) / square
        if not np.nanmax(r, initial=0.0) > MAX_GRID_FRACTION:
            return
        k = int(np.nanargmax(r))
        bad[k] = f"{r[k] * square[k]:.1f} px off the grid of its neighbours in a {square[k]:.1f} px square"
        off[k] = np.nan
