"""Projection uncertainty: the parameter covariance of a calibration pushed
through world2cam, as mrcal's projection_uncertainty does for its models.

It measures how far the fitted model may be from the best model of its family
because of the corners' noise (sampling error), for rays fixed in the camera
frame. It does NOT measure model error, nor errors shared by all corners.
"""

import numpy as np

from .._jax import jax, jnp
from ..lens import gauge, ocam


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
