"""Distortion-centre search: the centre that makes Scaramuzza's linear
initialisation fit best (OCamCalib's findcenter idea), by a coarse grid and then
Nelder-Mead, both on the RMS ray-angle error of the linear fit."""

import numpy as np
from scipy.optimize import minimize

from .linear import linear_init, ray_error


def _cost(P, q, center, order):
    sol = linear_init(P, q, center, order)
    if sol is None:
        return np.inf, None
    return ray_error(P, q, center, *sol, order), sol


def find_center(P, q, image_size, order, span=0.2, grid=5):
    """Best centre (cx, cy), px, with its linear solution (poly, rvecs, tvecs) and cost (rad).

    Searches +-span of the image size around the image centre: a fisheye's centre
    lies near the middle, and the refinement moves it the last pixels.
    """
    w, h = image_size
    c0 = np.array([(w - 1) / 2, (h - 1) / 2])
    half = span * np.array([w, h])
    best = (np.inf, c0, None)
    for cx in np.linspace(c0[0] - half[0], c0[0] + half[0], grid):
        for cy in np.linspace(c0[1] - half[1], c0[1] + half[1], grid):
            cost, sol = _cost(P, q, np.array([cx, cy]), order)
            if cost < best[0]:
                best = (cost, np.array([cx, cy]), sol)
    if best[2] is None:
        return None
    step = 2 * half / (grid - 1)
    simplex = np.array([best[1], best[1] + [step[0], 0], best[1] + [0, step[1]]])
    res = minimize(lambda c: _cost(P, q, c, order)[0], best[1], method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 0.5, "fatol": 1e-9, "maxiter": 200})
    cost, sol = _cost(P, q, res.x, order)
    if sol is None or cost > best[0]:
        return best[1], best[2], best[0]
    return res.x, sol, cost
