"""scipy's Nelder-Mead without scipy.optimize: the reference the centre's pattern search
(calibkit.calibration.center) is compared with (tests/test_center.py, benchmarks/bench_core.py)."""

import numpy as np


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
