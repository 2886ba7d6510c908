"""The jax reference of the refinement: the residuals as jax functions, their
Jacobian by jax.jacfwd, and the jaxopt Levenberg-Marquardt calibkit used before
the numpy path (calibration.residuals, calibration.refine). Calibration no longer
imports this module; tests/test_residuals.py checks the analytic Jacobian against it.

Unknowns x = [a0, a2..aN, cx, cy, c, e | rvec_1, tvec_1, ... | warp_x, warp_y].
The affine's d is tied to e (symmetric stretch, calibkit.lens.gauge): a free d
would trade one degree of freedom with a common roll of all boards about the
optical axis and make the normal equations singular.

The board may bow out of its plane as mrcal models it: z = warp_x (1 - xn^2) +
warp_y (1 - yn^2), metres, xn and yn running -1..1 across the corner grid.

Residuals are pixel differences (model - observed), (V, N, 2), scaled by
sqrt(weight) per corner: weight 0 drops a corner, IRLS weights make the loss robust.
"""

from functools import partial

import numpy as np

from calibkit._jax import jax, jnp
from calibkit.lens import ocam
from calibkit.lens.gauge import full_params
from calibkit.lens.layout import n_intrinsics
from .poses_jax import transform

N_WARP = 2


def warped_board(P, warp, extent):
    """(N, 3) board points bowed by warp (2,), metres; extent (2,) = grid size, metres."""
    xn = 2.0 * P[:, 0] / extent[0] - 1.0
    yn = 2.0 * P[:, 1] / extent[1] - 1.0
    z = warp[0] * (1.0 - xn * xn) + warp[1] * (1.0 - yn * yn)
    return P.at[:, 2].set(z)


def unpack(x, order, n_views):
    ni = n_intrinsics(order)
    return x[:ni], x[ni:ni + 6 * n_views].reshape(n_views, 6), x[ni + 6 * n_views:]


def pack(xi, rvecs, tvecs, warp):
    return np.concatenate([xi, np.column_stack([rvecs, tvecs]).ravel(), warp])


def project_views(x, P, extent, order, n_views, rho_bracket):
    """Predicted pixels (V, N, 2) of the board corners in every view."""
    xi, poses, warp = unpack(x, order, n_views)
    params = full_params(xi, order)
    Pw = warped_board(P, warp, extent)
    pc = jax.vmap(lambda pose: transform(pose[:3], pose[3:], Pw))(poses)
    q, _ = ocam.world2cam(params, order, pc.reshape(-1, 3), rho_bracket, jnp.pi)
    return q.reshape(n_views, -1, 2)


project_views_jit = jax.jit(project_views, static_argnums=(3, 4))


def residuals(x, P, q, sqrt_w, order, n_views, extent, rho_bracket):
    pred = project_views(x, P, extent, order, n_views, rho_bracket)
    return ((pred - q) * sqrt_w[..., None]).ravel()


def _scaled_residuals(z, x0, D, P, q, sqrt_w, extent, rho_bracket, order, n_views):
    return residuals(x0 + D * z, P, q, sqrt_w, order, n_views, extent, rho_bracket)


@partial(jax.jit, static_argnums=(7, 8, 9))
def _lm(x0, D, P, q, sqrt_w, extent, rho_bracket, order, n_views, maxiter):
    from jaxopt import LevenbergMarquardt
    fun = partial(_scaled_residuals, order=order, n_views=n_views)
    lm = LevenbergMarquardt(fun, maxiter=maxiter, solver="cholesky", materialize_jac=True,
                            stop_criterion="madsen-nielsen", xtol=1e-10, gtol=1e-9)
    sol = lm.run(jnp.zeros_like(x0), x0, D, P, q, sqrt_w, extent, rho_bracket)
    return x0 + D * sol.params, sol.state.iter_num


# the residuals' Jacobian by forward mode, compiled once per (order, n_views)
jacobian_jit = jax.jit(jax.jacfwd(residuals), static_argnums=(4, 5))


def _prepare(q, weights):
    """Unobserved corners (NaN) get weight 0 and a finite placeholder."""
    qz = np.where(np.isfinite(q), q, 0.0)
    return jnp.asarray(qz), jnp.asarray(np.sqrt(np.where(np.isfinite(q[..., 0]), weights, 0.0)))


def solve(x0, P, q, weights, order, free, extent, rho_bracket, maxiter=100):
    """LM from x0 over the unknowns where free (bool, like x0) is set; returns (x, iterations).

    Columns are scaled to unit norm at x0 so that jaxopt's damping (mu I) acts
    evenly on coefficients whose sizes differ by 1e12 (a0 vs a4). Fixed unknowns
    get a zero scale, so one compiled solver serves every choice of free set.
    """
    n_views = q.shape[0]
    qz, sqrt_w = _prepare(q, weights)
    x0 = jnp.asarray(x0)
    J = np.asarray(jacobian_jit(x0, jnp.asarray(P), qz, sqrt_w, order, n_views, jnp.asarray(extent), rho_bracket))
    col = np.linalg.norm(J, axis=0)
    D = np.where(free & (col > 0), 1.0 / np.where(col > 0, col, 1.0), 0.0)
    x, it = _lm(x0, jnp.asarray(D), jnp.asarray(P), qz, sqrt_w, jnp.asarray(extent), rho_bracket,
                order, n_views, maxiter)
    return np.asarray(x), int(it)


def covariance(x, P, q, weights, order, free, extent, rho_bracket):
    """Covariance (n_free, n_free) of the free unknowns, sigma^2 (J^T W J)^-1 at the
    solution, with sigma^2 the observed residual variance per coordinate, and sigma^2.

    It measures the sampling error of the parameters under the model; it says
    nothing about model error.
    """
    n_views = q.shape[0]
    qz, sqrt_w = _prepare(q, weights)
    args = (jnp.asarray(P), qz, sqrt_w, order, n_views, jnp.asarray(extent), rho_bracket)
    J = np.asarray(jacobian_jit(jnp.asarray(x), *args))[:, free]
    r = np.asarray(jax.jit(residuals, static_argnums=(4, 5))(jnp.asarray(x), *args))
    m = int(np.count_nonzero(np.asarray(sqrt_w))) * 2
    sigma2 = float(r @ r) / max(m - J.shape[1], 1)
    col = np.linalg.norm(J, axis=0)
    col[col == 0] = 1.0
    Js = J / col
    cov = np.linalg.pinv(Js.T @ Js) / np.outer(col, col) * sigma2
    return cov, sigma2
