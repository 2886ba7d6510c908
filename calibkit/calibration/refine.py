"""Nonlinear refinement of every intrinsic and every board pose together, by
Levenberg-Marquardt (jaxopt) on reprojection residuals with jax's exact Jacobians.

Unknowns x = [a0, a2..aN, cx, cy, c, e | rvec_1, tvec_1, ... | warp_x, warp_y].
The affine's d is tied to e (symmetric stretch): a free d would trade one
degree of freedom with a common roll of all boards about the optical axis and
make the normal equations singular.

The board may bow out of its plane as mrcal models it: z = warp_x (1 - xn^2) +
warp_y (1 - yn^2), metres, xn and yn running -1..1 across the corner grid.

Residuals are pixel differences (model - observed), (V, N, 2), scaled by
sqrt(weight) per corner: weight 0 drops a corner, IRLS weights make the loss robust.
"""

from functools import partial

import numpy as np

from .._jax import jax, jnp
from ..lens import ocam
from ..poses import transform

N_WARP = 2


def n_intrinsics(order):
    return order + 4  # a0, a2..aN, cx, cy, c, e


def full_params(xi, order):
    """Optimised intrinsics -> the model's params (d = e)."""
    return jnp.concatenate([xi[:order + 3], xi[order + 3:order + 4], xi[order + 3:order + 4]])


def reduced_params(params, order):
    """Model params -> optimised intrinsics; d is dropped (tied to e)."""
    params = np.asarray(params)
    return np.concatenate([params[:order + 3], params[order + 4:order + 5]])


def warped_board(P, warp, extent):
    """(N, 3) board points bowed by warp (2,), metres; extent (2,) = grid size, metres."""
    xn = 2.0 * P[:, 0] / extent[0] - 1.0
    yn = 2.0 * P[:, 1] / extent[1] - 1.0
    z = warp[0] * (1.0 - xn * xn) + warp[1] * (1.0 - yn * yn)
    return P.at[:, 2].set(z)


def unpack(x, order, n_views, use_warp):
    ni = n_intrinsics(order)
    xi = x[:ni]
    poses = x[ni:ni + 6 * n_views].reshape(n_views, 6)
    warp = x[ni + 6 * n_views:] if use_warp else jnp.zeros(N_WARP)
    return xi, poses, warp


def project_views(x, P, extent, order, n_views, use_warp, rho_bracket):
    """Predicted pixels (V, N, 2) of the board corners in every view."""
    xi, poses, warp = unpack(x, order, n_views, use_warp)
    params = full_params(xi, order)
    Pw = warped_board(P, warp, extent)
    pc = jax.vmap(lambda pose: transform(pose[:3], pose[3:], Pw))(poses)
    q, _ = ocam.world2cam(params, order, pc.reshape(-1, 3), rho_bracket, jnp.pi)
    return q.reshape(n_views, -1, 2)


@partial(jax.jit, static_argnums=(4, 5, 6))
def residuals(x, P, q, sqrt_w, order, n_views, use_warp, extent, rho_bracket):
    pred = project_views(x, P, extent, order, n_views, use_warp, rho_bracket)
    return ((pred - q) * sqrt_w[..., None]).ravel()


def _scaled_residuals(z, x0, D, P, q, sqrt_w, extent, rho_bracket, order, n_views, use_warp):
    return residuals(x0 + D * z, P, q, sqrt_w, order, n_views, use_warp, extent, rho_bracket)


@partial(jax.jit, static_argnums=(7, 8, 9, 10))
def _lm(x0, D, P, q, sqrt_w, extent, rho_bracket, order, n_views, use_warp, maxiter):
    from jaxopt import LevenbergMarquardt
    fun = partial(_scaled_residuals, order=order, n_views=n_views, use_warp=use_warp)
    lm = LevenbergMarquardt(fun, maxiter=maxiter, solver="cholesky", materialize_jac=True,
                            stop_criterion="madsen-nielsen", xtol=1e-10, gtol=1e-9)
    sol = lm.run(jnp.zeros_like(x0), x0, D, P, q, sqrt_w, extent, rho_bracket)
    return x0 + D * sol.params, sol.state.iter_num


def jacobian(x, P, q, sqrt_w, order, n_views, use_warp, extent, rho_bracket):
    return jax.jacfwd(residuals)(x, P, q, sqrt_w, order, n_views, use_warp, extent, rho_bracket)


_jacobian_jit = jax.jit(jacobian, static_argnums=(4, 5, 6))


def solve(x0, P, q, weights, order, use_warp, extent, rho_bracket, maxiter=100):
    """LM from x0; returns (x, iterations).

    Columns are scaled to unit norm at x0 so that jaxopt's damping (mu I) acts
    evenly on coefficients whose sizes differ by 1e12 (a0 vs a4).
    """
    n_views = q.shape[0]
    qz = np.where(np.isfinite(q), q, 0.0)
    sqrt_w = np.sqrt(np.where(np.isfinite(q[..., 0]), weights, 0.0))
    args = (jnp.asarray(P), jnp.asarray(qz), jnp.asarray(sqrt_w), order, n_views, use_warp,
            jnp.asarray(extent), rho_bracket)
    J = np.asarray(_jacobian_jit(jnp.asarray(x0), *args))
    col = np.linalg.norm(J, axis=0)
    D = np.where(col > 0, 1.0 / np.where(col > 0, col, 1.0), 1.0)
    x, it = _lm(jnp.asarray(x0), jnp.asarray(D), jnp.asarray(P), jnp.asarray(qz), jnp.asarray(sqrt_w),
                jnp.asarray(extent), rho_bracket, order, n_views, use_warp, maxiter)
    return np.asarray(x), int(it)


def covariance(x, P, q, weights, order, use_warp, extent, rho_bracket):
    """Parameter covariance sigma^2 (J^T W J)^-1 at the solution, with sigma^2 the
    observed residual variance per coordinate. Measures the sampling error of the
    parameters under the model; it says nothing about model error."""
    n_views = q.shape[0]
    qz = np.where(np.isfinite(q), q, 0.0)
    sqrt_w = np.sqrt(np.where(np.isfinite(q[..., 0]), weights, 0.0))
    args = (jnp.asarray(P), jnp.asarray(qz), jnp.asarray(sqrt_w), order, n_views, use_warp,
            jnp.asarray(extent), rho_bracket)
    J = np.asarray(_jacobian_jit(jnp.asarray(x), *args))
    r = np.asarray(residuals(jnp.asarray(x), *args))
    m = int(np.count_nonzero(sqrt_w)) * 2
    dof = max(m - x.size, 1)
    sigma2 = float(r @ r) / dof
    col = np.linalg.norm(J, axis=0)
    col[col == 0] = 1.0
    Js = J / col
    cov = np.linalg.pinv(Js.T @ Js) / np.outer(col, col) * sigma2
    return cov, sigma2
