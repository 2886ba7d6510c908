"""How far each corner lies from the local grid of its neighbours (any board kind, missing
corners allowed). Pixels (x = column, y = row), 0-based; corners (N, 2) in board order."""

import numpy as np

from ..boards import Board, board_points

# A corner further than this fraction of its square from where its 3 x 3 neighbours'
# homography puts it (`grid_residuals`, reach 1) is off the grid. Rendered fisheye
# boards (190-degree lens, squares of 6-80 px): the true corners reach 0.17 (the
# lens's curvature); a 5 x 5 reach would flag correct corners of big, bent boards.
MAX_GRID_FRACTION = 0.35
# Gauss-Newton steps after the DLT (`_homographies`): cv2.findHomography's LM runs up to 10
REFINE_ITERATIONS = 10


def grid_residuals(corners: np.ndarray, board: Board, reach: int = 1) -> np.ndarray:
    """(N,) distance (px) of each corner from where its grid neighbours put it.

    For each corner, a homography from board to image is fitted (least squares) to the
    corners within `reach` grid steps of it (itself excluded, NaN neighbours skipped)
    and the corner compared with its prediction: locally a checkerboard's image is
    projective, so a corner off its neighbours' grid sits on the wrong feature. NaN
    where fewer than 5 neighbours are known (4 would fit any point exactly).

    Every corner's homography at once (`_homographies`: the least-squares one, as
    cv2.findHomography fits it): the loop over corners through cv2.findHomography cost 22 ms
    a 54-corner board, a third of the detection's time.
    """
    c = np.asarray(corners, np.float64).reshape(-1, 2)
    rc = np.indices((board.rows, board.cols)).reshape(2, -1).T  # (N, 2) row, col
    grid = rc[:, ::-1].astype(np.float64)  # board (x, y) in squares
    if board.kind == "aprilgrid":  # tags and gaps alternate: the grid in board metres, per tag side
        grid = board_points(board)[:, :2] / board.square_m
    known = np.isfinite(c[:, 0])
    steps = np.array([(dr, dc) for dr in range(-reach, reach + 1) for dc in range(-reach, reach + 1) if dr or dc])
    r, k = rc[:, None, :] + steps[None], np.arange(len(c))
    inside = (r[..., 0] >= 0) & (r[..., 0] < board.rows) & (r[..., 1] >= 0) & (r[..., 1] < board.cols)
    near = np.where(inside, r[..., 0] * board.cols + r[..., 1], 0)  # (N, M) neighbour indices
    use = inside & known[near]
    out = np.full(len(c), np.nan)
    fit = known & (use.sum(axis=1) >= 5)
    if not fit.any():
        return out
    k, near, use = k[fit], near[fit], use[fit]
    H = _homographies(grid[near], np.where(use[..., None], c[near], 0.0), use)
    p = np.einsum("nij,nj->ni", H, np.column_stack([grid[k], np.ones(len(k))]))
    with np.errstate(invalid="ignore", divide="ignore"):
        out[k] = np.linalg.norm(p[:, :2] / p[:, 2:] - c[k], axis=1)
    return out


def _homographies(src, dst, use):
    """(K, 3, 3) homographies taking src (K, M, 2) to dst (K, M, 2) over the points where use
    (K, M), each the least-squares one in the image (the sum of squared distances in dst), as
    cv2.findHomography's method 0 fits it: the DLT on Hartley-normalised points (centroid at 0,
    mean distance sqrt 2; the singular vector of the stacked system's smallest singular value),
    then up to REFINE_ITERATIONS Gauss-Newton steps on the distances (normalising both point
    sets scales every distance alike, so the minimum is the same). NaN where degenerate."""
    w = use.astype(np.float64)
    n = w.sum(axis=1)

    def normaliser(x):
        mu = (x * w[..., None]).sum(axis=1) / n[:, None]
        d = (np.linalg.norm(x - mu[:, None], axis=-1) * w).sum(axis=1) / n
        s = np.sqrt(2) / np.where(d > 0, d, np.nan)
        T = np.zeros((len(x), 3, 3))
        T[:, 0, 0] = T[:, 1, 1] = s
        T[:, :2, 2] = -s[:, None] * mu
        T[:, 2, 2] = 1.0
        return T, (x - mu[:, None]) * s[:, None, None]

    Ts, a = normaliser(src)
    Td, b = normaliser(dst)
    one, zero = np.ones_like(a[..., 0]), np.zeros_like(a[..., 0])
    x, y, u, v = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    rows = np.concatenate([np.stack([x, y, one, zero, zero, zero, -u * x, -u * y, -u], -1),
                           np.stack([zero, zero, zero, x, y, one, -v * x, -v * y, -v], -1)], axis=1)
    rows *= np.concatenate([w, w], axis=1)[..., None]
    rows = np.nan_to_num(rows)  # a degenerate set (NaN scale) gives a NaN homography below
    h = np.linalg.eigh(rows.transpose(0, 2, 1) @ rows)[1][..., 0]  # the smallest singular value's vector
    with np.errstate(invalid="ignore", divide="ignore"):
        h = h[:, :8] / h[:, 8:]
        for _ in range(REFINE_ITERATIONS):  # Gauss-Newton on the image distances, as findHomography's LM refines
            den = h[:, None, 6] * x + h[:, None, 7] * y + 1.0
            pu = (h[:, None, 0] * x + h[:, None, 1] * y + h[:, None, 2]) / den
            pv = (h[:, None, 3] * x + h[:, None, 4] * y + h[:, None, 5]) / den
            xd, yd, od, zd = x / den, y / den, one / den, zero
            Ju = np.stack([xd, yd, od, zd, zd, zd, -pu * xd, -pu * yd], -1) * w[..., None]
            Jv = np.stack([zd, zd, zd, xd, yd, od, -pv * xd, -pv * yd], -1) * w[..., None]
            J = np.nan_to_num(np.concatenate([Ju, Jv], axis=1))
            res = np.nan_to_num(np.concatenate([(pu - u) * w, (pv - v) * w], axis=1))
            Jt = J.transpose(0, 2, 1)
            JtJ = Jt @ J
            JtJ += 1e-12 * np.trace(JtJ, axis1=1, axis2=2)[:, None, None] * np.eye(8)  # a degenerate set stays solvable
            step = np.linalg.solve(JtJ, Jt @ res[..., None])[..., 0]
            h = h - step
            if not np.nanmax(np.abs(step), initial=0.0) > 1e-9:  # converged: normalised units, ~1e-8 px
                break
    H = np.linalg.solve(Td, np.concatenate([h, np.ones((len(h), 1))], axis=1).reshape(-1, 3, 3)) @ Ts
    return H / H[:, 2:, 2:]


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
