"""Distortion-centre search: the centre that makes Scaramuzza's linear
initialisation fit best (OCamCalib's findcenter idea), by a coarse grid and then
Nelder-Mead, both on the RMS ray-angle error of the linear fit."""

import numpy as np

from .linear import linear_init, ray_error


def nelder_mead(f, simplex, xatol, fatol, maxiter):
    """The point (n,) of least f found by Nelder-Mead from simplex (n + 1, n).

    scipy.optimize.minimize(method="Nelder-Mead") step for step (reflection 1,
    expansion 2, contraction and shrink 1/2; stop when the simplex spans at most
    xatol in every coordinate and fatol in f, or after maxiter iterations), so the
    same centre, without importing scipy.optimize (0.3-1 s) into every calibration."""
    sim = np.array(simplex, dtype=np.float64)
    N = sim.shape[1]
    fsim = np.array([f(np.copy(x)) for x in sim], dtype=float)
    ind = np.argsort(fsim)
    sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    iterations = 1
    while iterations < maxiter:
        if np.max(np.abs(sim[1:] - sim[0])) <= xatol and np.max(np.abs(fsim[0] - fsim[1:])) <= fatol:
            break
        xbar = np.add.reduce(sim[:-1], 0) / N
        xr = 2.0 * xbar - sim[-1]
        fxr = f(np.copy(xr))
        shrink = False
        if fxr < fsim[0]:
            xe = 3.0 * xbar - 2.0 * sim[-1]
            fxe = f(np.copy(xe))
            sim[-1], fsim[-1] = (xe, fxe) if fxe < fxr else (xr, fxr)
        elif fxr < fsim[-2]:
            sim[-1], fsim[-1] = xr, fxr
        elif fxr < fsim[-1]:
            xc = 1.5 * xbar - 0.5 * sim[-1]
            fxc = f(np.copy(xc))
            if fxc <= fxr:
                sim[-1], fsim[-1] = xc, fxc
            else:
                shrink = True
        else:
            xcc = 0.5 * xbar + 0.5 * sim[-1]
            fxcc = f(np.copy(xcc))
            if fxcc < fsim[-1]:
                sim[-1], fsim[-1] = xcc, fxcc
            else:
                shrink = True
        if shrink:
            for j in range(1, N + 1):
                sim[j] = sim[0] + 0.5 * (sim[j] - sim[0])
                fsim[j] = f(np.copy(sim[j]))
        iterations += 1
        ind = np.argsort(fsim)
        sim, fsim = np.take(sim, ind, 0), np.take(fsim, ind, 0)
    return sim[0]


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
    x = nelder_mead(lambda c: _cost(P, q, c, order)[0], simplex, xatol=0.5, fatol=1e-9, maxiter=200)
    cost, sol = _cost(P, q, x, order)
    if sol is None or cost > best[0]:
        return best[1], best[2], best[0]
    return x, sol, cost
