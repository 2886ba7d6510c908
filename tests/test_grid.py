"""The off-grid check's homographies (detect.grid): every corner's at once, against ground truth
and against cv2.findHomography's least squares."""

import cv2
import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.detect.grid import _homographies, grid_residuals

BOARD = Board(9, 6, 0.03)


def _projective_grid(board, seed=0):
    """(N, 2) px: the board's corners under a random, strongly projective homography (a board
    tilted ~50 degrees, squares 20-60 px)."""
    rng = np.random.default_rng(seed)
    g = np.indices((board.rows, board.cols)).reshape(2, -1).T[:, ::-1].astype(np.float64)
    H = np.array([[40.0, 5.0, 300.0], [-3.0, 35.0, 200.0], [0.02, 0.03, 1.0]])
    H[:2, :2] += rng.normal(0, 3, (2, 2))
    p = np.column_stack([g, np.ones(len(g))]) @ H.T
    return p[:, :2] / p[:, 2:]


@pytest.mark.parametrize("reach", [1, 2])
def test_an_exact_grid_has_no_residual_and_a_moved_corner_its_move(reach):
    c = _projective_grid(BOARD)
    r = grid_residuals(c, BOARD, reach)
    assert np.nanmax(r) < 1e-6  # exactly projective: only rounding
    outer = [0, BOARD.cols - 1, BOARD.n_corners - BOARD.cols, BOARD.n_corners - 1]
    assert np.isnan(r[outer]).all() == (reach == 1)  # the board's corners have 3 neighbours at reach 1
    assert np.isfinite(np.delete(r, outer)).all()
    moved = c.copy()
    moved[22] += (3.0, -4.0)  # an interior corner, 5 px off
    r = grid_residuals(moved, BOARD, reach)
    # its neighbours are exact, so their homography is the true one and puts it 5 px away
    assert r[22] == pytest.approx(5.0, abs=1e-6)


def test_too_few_neighbours_give_nan():
    c = _projective_grid(BOARD)
    c[[1, 9, 10]] = np.nan  # corner 0 keeps 0 of its 3 neighbours; corner 2 keeps 3 of 5
    r = grid_residuals(c, BOARD)
    assert np.isnan(r[[0, 1, 2, 9, 10]]).all()
    assert np.isfinite(r[20])


def _cost(H, src, dst):
    p = np.column_stack([src, np.ones(len(src))]) @ H.T
    return float(np.sum((p[:, :2] / p[:, 2:] - dst) ** 2))


def test_each_homography_is_the_least_squares_one_cv2_finds():
    """Noisy corners (0.3 px) and a few corners off by 3-8 px: for every corner's neighbourhood the
    batched fit's squared image distance is no larger than cv2.findHomography's (method 0: DLT,
    then LM on the same cost), to its last digits."""
    rng = np.random.default_rng(3)
    c = _projective_grid(BOARD, 1) + rng.normal(0, 0.3, (BOARD.n_corners, 2))
    c[[5, 30, 47]] += rng.uniform(3, 8, (3, 2))
    grid = board_points(BOARD)[:, :2] / BOARD.square_m
    rc = np.indices((BOARD.rows, BOARD.cols)).reshape(2, -1).T
    for k in range(BOARD.n_corners):
        near = np.abs(rc - rc[k]).max(axis=1) <= 1
        near[k] = False
        if near.sum() < 5:  # grid_residuals fits none there
            continue
        src, dst = grid[near], c[near]
        ours = _homographies(src[None], dst[None], np.ones((1, len(src)), bool))[0]
        theirs, _ = cv2.findHomography(src, dst, 0)
        assert _cost(ours, src, dst) <= _cost(theirs, src, dst) * (1 + 1e-6) + 1e-12, k
