"""The tests' reference for calibration.uncertainty.projection_sigma: the same
propagation with jax's forward-mode Jacobian of the exact world2cam (lens.ocam)."""

import numpy as np

from calibkit._jax import jax, jnp
from calibkit.lens import gauge, ocam


def projection_sigma(model, cov_intrinsics, rays):
    """(N,) 1-sigma Euclidean pixel uncertainty, sqrt(trace(J C J^T)), of world2cam(rays).

    cov_intrinsics : (n, n) over the optimised intrinsics (a0, a2..aN, cx, cy, c, e).
    rays : (N, 3) directions in the camera frame. NaN where a ray is outside the FOV.
    """
    order = model.order
    xi = jnp.asarray(gauge.reduced_params(model.params, order))
    v = jnp.asarray(rays)

    def project(xi):
        q, _ = ocam.world2cam(gauge.full_params(xi, order), order, v, model.rho_max, model.theta_max)
        return q

    J = np.asarray(jax.jacfwd(project)(xi))  # (N, 2, n)
    C = np.einsum("nij,jk,nlk->nil", J, cov_intrinsics, J)
    return np.sqrt(np.trace(C, axis1=1, axis2=2))
