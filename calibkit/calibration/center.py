"""Distortion-centre search: the centre that makes Scaramuzza's linear
initialisation fit best (OCamCalib's findcenter idea), by a coarse grid and then
a pattern search, both on the RMS ray-angle error of the linear fit, each step's
candidate centres evaluated at once (linear.linear_init_batch). (A Nelder-Mead search,
sequential evaluations, took twice the time for the same centre: tests/nelder_mead.py is
that reference.)"""

import numpy as np

from .linear import linear_init_batch, ray_error_views


# a view whose RMS angle exceeds this many times the median view's is left out of the
# centre's cost: one wrong detection (corners on the wrong board points) misses by a
# radian where good views miss by milliradians (900x the median in
# tests/test_calibration.py) and would decide the centre alone; the refinement's outlier
# gate then rejects it. Clean views stay below 13x (measured on the real sessions, 2.9x
# at most, the bundled rendered one, 12.5x, and noisy synthetic ones, 4.6x)
VIEW_TRIM = 30.0


def _costs(P, q, centers, order):
    """RMS ray-angle errors (K,) of the linear fits at centres (K, 2) over the views
    within VIEW_TRIM of the median view, inf where no fit looks forward, and those fits
    (poly (K, order), R (K, V, 3, 3), tvecs (K, V, 3))."""
    poly, R, tvecs, ok = linear_init_batch(P, q, centers, order)
    sq, n = ray_error_views(P, q, centers, poly, R, tvecs)
    keep = ~_gross(sq, n)
    cost = np.sqrt(np.sum(np.where(keep, sq, 0.0), axis=-1) / np.sum(np.where(keep, n, 0), axis=-1))
    return np.where(ok & np.isfinite(cost), cost, np.inf), (poly, R, tvecs)


def _gross(sq, n):
    """(..., V) True where a view's mean square angle (sq / n) exceeds VIEW_TRIM^2 times the median view's."""
    ms = sq / np.maximum(n, 1)
    return ms > VIEW_TRIM ** 2 * np.median(ms, axis=-1, keepdims=True)


def gross_views(P, q, center, solution):
    """(V,) True for the views the centre's cost left out (VIEW_TRIM): views whose linear
    fit at ``center`` (find_center's solution: poly, R, tvecs) misses by far more than
    the others', a wrong detection rather than noise."""
    poly, R, tvecs = solution
    sq, n = ray_error_views(P, q, np.asarray(center, np.float64)[None], np.asarray(poly)[None], np.asarray(R)[None],
                            np.asarray(tvecs)[None])
    return _gross(sq, n)[0]


# the 4 neighbours of a centre at +-1 along x and along y
_STENCIL = np.array([(1, 0), (-1, 0), (0, 1), (0, -1)], dtype=np.float64)


def start_grid(image_size, span=0.2, grid=5) -> np.ndarray:
    """(grid * grid, 2) candidate centres, px: a grid over +-span of the image size about its middle."""
    w, h = image_size
    c0 = np.array([(w - 1) / 2, (h - 1) / 2])
    half = span * np.array([w, h])
    gx, gy = np.meshgrid(np.linspace(c0[0] - half[0], c0[0] + half[0], grid),
                         np.linspace(c0[1] - half[1], c0[1] + half[1], grid), indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


def find_center(P, q, image_size, order, span=0.2, grid=5, xatol=0.5, max_evals=200):
    """Best centre (cx, cy), px, with its linear solution (poly (order,), R (V, 3, 3),
    tvecs (V, 3)) and cost (rad); None when no centre gives a forward-looking fit.

    Searches +-span of the image size around the image centre: a fisheye's centre
    lies near the middle, and the refinement moves it the last pixels. A grid x grid
    of centres first; then a pattern search from the best: its 4 neighbours at +-step
    along x and y, moving to the best of them, halving the step when none is better, until the step
    is at most xatol px. The cost is rough (a view's mirror candidate may switch with
    the centre), so the search samples instead of modelling it; each stencil is one
    vectorised evaluation (linear.linear_init_batch). Views that fit grossly worse than
    the others are left out of the cost (VIEW_TRIM). On the real sessions it lands
    within 0.5 px of the Nelder-Mead search it replaces, in half the time.
    """
    centers = start_grid(image_size, span, grid)
    cost, sols = _costs(P, q, centers, order)
    i = int(np.argmin(cost))
    if not np.isfinite(cost[i]):
        return None
    best = (cost[i], centers[i], tuple(a[i] for a in sols))
    step = span * np.asarray(image_size, float) / (grid - 1)  # half the grid's spacing: the best cell's edge
    evals = centers.shape[0]
    while np.max(step) > xatol and evals < max_evals:
        stencil = best[1] + _STENCIL * step
        f, sols = _costs(P, q, stencil, order)
        evals += len(stencil)
        k = int(np.argmin(f))
        if f[k] < best[0]:
            best = (f[k], stencil[k], tuple(a[k] for a in sols))
        else:
            step = step / 2
    cost, x, sol = best
    return x, sol, cost
