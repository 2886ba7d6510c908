"""A decentred catadioptric camera as ground truth: corners rendered through Mei's unified model
with tangential terms and a blind centre, as OpenCV's omnidir fits its real sample (used by
tests/test_modelerror.py and tests/test_field.py)."""

import numpy as np

from calibkit.boards import Board, board_points
from calibkit.poses import matrix_of

BOARD = Board(6, 9, 0.08)   # the omnidir sample's board
SIZE = (1280, 960)
NOISE_PX = 0.2              # per coordinate; Euclidean per corner sqrt(2) x this
# Mei (unified) parameters as OpenCV's omnidir fits the real omnidir sample (fx, fy, cx, cy, xi,
# k1, k2, p1, p2); its decentring p1, p2 move corners by up to ~10 px at the ring's edge
MEI = (387.3, 389.1, 630.8, 431.4, 0.95, -0.055, 0.0118, 0.0196, -0.0034)
BLIND_DEG = 30.0            # the mirror's blind centre: no corner nearer the axis (the sample's 30 deg)


def mei_project(p, fx, fy, cx, cy, xi, k1, k2, p1, p2):
    s = p / np.linalg.norm(p, axis=-1, keepdims=True)
    x, y = s[..., 0] / (s[..., 2] + xi), s[..., 1] / (s[..., 2] + xi)
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], -1)


def views(mei, n=14, seed=3, noise_px=NOISE_PX):
    """(n, N, 2) noisy corners of boards 0.45-0.7 m away (the sample's 0.47-0.71 m), centred 60-75 deg off axis, tilted up to 40 deg
    from facing the camera, every corner outside the blind centre and inside the image."""
    rng = np.random.default_rng(seed)
    P = board_points(BOARD)
    mid = P.mean(0)
    out = []
    while len(out) < n:
        th, ph = np.radians(rng.uniform(60, 75)), rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        z = -d  # the board's normal toward the camera, then tilted
        x = np.cross([0.0, 0.0, 1.0], z)
        x /= np.linalg.norm(x)
        R0 = np.column_stack([x, np.cross(z, x), z])
        R = R0 @ matrix_of(rng.normal(0, np.radians(20), 3))
        if np.degrees(np.arccos(np.clip(-(R[:, 2] @ d), -1, 1))) > 40:
            continue
        pc = (P - mid) @ R.T + rng.uniform(0.45, 0.7) * d
        theta = np.degrees(np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2]))
        q = mei_project(pc, *mei)
        if theta.min() < BLIND_DEG or not np.all((q >= 0) & (q <= np.array(SIZE) - 1)):
            continue
        out.append(q + rng.normal(0, noise_px, q.shape))
    return np.stack(out)
