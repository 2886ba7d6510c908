"""Synthetic corner observations without images: exact projections of posed
board corners plus Gaussian noise of a known level."""

import numpy as np

from ..boards import Board, board_points
from ..poses import matrix_of
from .session import random_poses


def noisy_corners(model, board: Board, n_views, noise_px, seed):
    """(V, N, 2) px corners with N(0, noise_px^2) per coordinate, and the poses
    [(rvec, tvec)] (T_cam_board) they were projected from; seeded."""
    rng = np.random.default_rng(seed)
    poses = random_poses(model, board, n_views, rng)
    P = board_points(board)
    q = np.stack([model.world2cam(P @ matrix_of(r).T + t, exact=True) for r, t in poses])
    return q + rng.normal(0.0, noise_px, q.shape), poses
