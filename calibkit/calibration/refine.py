"""Nonlinear refinement of every intrinsic and every board pose together, by
Levenberg-Marquardt on reprojection residuals with their analytic Jacobian (numpy).

Unknowns x = [a0, a2..aN, cx, cy, c, e | rvec_1, tvec_1, ... | warp_x, warp_y]
(calibration.residuals). The affine's d is tied to e (symmetric stretch,
calibkit.lens.gauge): a free d would trade one degree of freedom with a common
roll of all boards about the optical axis and make the normal equations singular.

The board may bow out of its plane as mrcal models it: z = warp_x (1 - xn^2) +
warp_y (1 - yn^2), metres, xn and yn running -1..1 across the corner grid.

Residuals are pixel differences (model - observed), (V, N, 2), scaled by
sqrt(weight) per corner: weight 0 drops a corner, IRLS weights make the loss robust.

The LM is Madsen and Nielsen's (Introduction to Optimization and Data Fitting,
algorithm 6.18) step for step as jaxopt's LevenbergMarquardt runs it, which
calibkit used until the problem moved to numpy (calibration.refine_jax keeps it):
the same iterates, so the same solutions, without jax's tracing and compiling.
"""

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from .residuals import N_WARP, pack, project, residuals, unpack, warped_board  # noqa: F401 (the API)

XTOL = 1e-10
GTOL = 1e-9
DAMPING = 1e-6       # initial mu, relative to the largest diagonal entry of J^T J
FACTOR_MAX = 2.0 ** 32


def _prepare(q, weights):
    """Unobserved corners (NaN) get weight 0 and a finite placeholder."""
    qz = np.where(np.isfinite(q), q, 0.0)
    return qz, np.sqrt(np.where(np.isfinite(q[..., 0]), weights, 0.0))


def _step(JtJ, g, mu):
    """The LM step v solving (J^T J + mu I) v = g (Cholesky; LU if not positive definite)."""
    M = JtJ + mu * np.eye(len(g))
    try:
        return cho_solve(cho_factor(M), g)
    except np.linalg.LinAlgError:
        return np.linalg.solve(M, g)


def levenberg_marquardt(fun, z0, maxiter):
    """Minimise |r(z)|^2 / 2 from z0; fun(z) -> (r (m,), J (m, n)). Returns (z, iterations).

    Madsen-Nielsen damping (mu scaled by max(1/3, 1 - (2 rho - 1)^3) on a good
    step, by a doubling factor on a bad one); stops when |J^T r|_inf <= GTOL or
    |step| <= XTOL (|z| - XTOL), as jaxopt's "madsen-nielsen" criterion.
    """
    z = np.asarray(z0, np.float64).copy()
    r, J = fun(z)
    g = J.T @ r
    JtJ = J.T @ J
    mu, nu = DAMPING * float(np.max(np.diag(JtJ))), 2.0
    loss = 0.5 * float(r @ r)
    it = 0
    while it < maxiter:
        delta = -_step(JtJ, g, mu)
        z_new = z + delta
        r_new = fun(z_new, jacobian=False)
        loss_new = 0.5 * float(r_new @ r_new)
        gain = (loss - loss_new) / (0.5 * float(delta @ (mu * delta - g)))
        if gain > 0.0:
            z = z_new
            r, J = fun(z)
            g, JtJ, loss = J.T @ r, J.T @ J, 0.5 * float(r @ r)
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
        else:
            mu, nu = min(mu * nu, FACTOR_MAX), min(2.0 * nu, FACTOR_MAX)
        it += 1
        if np.max(np.abs(g)) <= GTOL or np.linalg.norm(delta) <= XTOL * (np.linalg.norm(z) - XTOL):
            break
    return z, it


def solve(x0, P, q, weights, order, free, extent, rho_bracket, maxiter=100):
    """LM from x0 over the unknowns where free (bool, like x0) is set; returns (x, iterations).

    P (N, 3) board points, m; q (V, N, 2) px, NaN = unobserved; weights (V, N).
    Columns are scaled to unit norm at x0 so that the damping (mu I) acts evenly
    on coefficients whose sizes differ by 1e12 (a0 vs a4); fixed unknowns get a
    zero scale.
    """
    n_views = q.shape[0]
    qz, sqrt_w = _prepare(q, weights)
    x0 = np.asarray(x0, np.float64)
    args = (P, qz, sqrt_w, order, n_views, extent, rho_bracket)
    _, J = residuals(x0, *args, jacobian=True)
    col = np.linalg.norm(J, axis=0)
    D = np.where(free & (col > 0), 1.0 / np.where(col > 0, col, 1.0), 0.0)

    def fun(z, jacobian=True):
        out = residuals(x0 + D * z, *args, jacobian=jacobian)
        return (out[0], out[1] * D) if jacobian else out

    z, it = levenberg_marquardt(fun, np.zeros_like(x0), maxiter)
    return x0 + D * z, it


def covariance(x, P, q, weights, order, free, extent, rho_bracket):
    """Covariance (n_free, n_free) of the free unknowns, sigma^2 (J^T W J)^-1 at the
    solution, with sigma^2 the observed residual variance per coordinate, and sigma^2.

    It measures the sampling error of the parameters under the model; it says
    nothing about model error.
    """
    qz, sqrt_w = _prepare(q, weights)
    r, J = residuals(np.asarray(x, np.float64), P, qz, sqrt_w, order, q.shape[0], extent, rho_bracket,
                     jacobian=True)
    J = J[:, free]
    m = int(np.count_nonzero(sqrt_w)) * 2
    sigma2 = float(r @ r) / max(m - J.shape[1], 1)
    col = np.linalg.norm(J, axis=0)
    col[col == 0] = 1.0
    Js = J / col
    cov = np.linalg.pinv(Js.T @ Js) / np.outer(col, col) * sigma2
    return cov, sigma2
