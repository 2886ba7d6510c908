"""Projection uncertainty: the parameter covariance of a calibration pushed
through world2cam, as mrcal's projection_uncertainty does for its models.

It measures how far the fitted model may be from the best model of its family
because of the corners' noise (sampling error), for rays fixed in the camera
frame. It does NOT measure model error, nor errors shared by all corners.

numpy, with the refinement's analytic partials (calibration.residuals): nothing here
imports jax. tests/uncertainty_jax.py is the jax reference it is tested against.
"""

import numpy as np

from ..lens import field, layout
from ..lens.layout import n_intrinsics
from . import residuals


def projection_jacobians(model, rays):
    """(J (N, 2, n), K (N, 2, 3)) of the exact world2cam at rays (N, 3) (camera frame): J the
    derivative of the pixel in the intrinsics (a0, a2..aN, cx, cy, c, e; d = e, then a sensor
    field's fx, fy coefficients: calibration.fieldfit's order), K in a small
    rotation w of the ray (v -> v + w x v), px per rad. The same root and partials as the
    refinement's Jacobian (calibration.residuals), in numpy."""
    from ..lens import ocam_np
    order = model.order
    ni = n_intrinsics(order)
    v = np.asarray(rays, np.float64)
    n = np.hypot(v[:, 0], v[:, 1])
    theta = np.arctan2(n, v[:, 2])
    safe = np.where(n > 0, n, 1.0)
    az = np.where((n > 0)[:, None], v[:, :2] / safe[:, None], 0.0)
    rho, drho_dth, drho_da = residuals._rho_and_partials(model.params, order, theta, model.rho_max)
    A, _ = ocam_np.affine(model.params, order)
    s = az * rho[:, None]
    J = residuals.intrinsic_columns(np.zeros((len(v), 2, ni)), az, s, drho_da, A, order)
    r2 = np.maximum(np.sum(v * v, axis=1), 1e-300)
    dth_dp = np.column_stack([v[:, 2] * az[:, 0], v[:, 2] * az[:, 1], -n]) / r2[:, None]
    daz = (np.eye(2)[None] - az[:, :, None] * az[:, None, :]) / safe[:, None, None]
    ds_dp = az[:, :, None] * (drho_dth[:, None] * dth_dp)[:, None, :]
    ds_dp[:, :, :2] += rho[:, None, None] * daz
    dq_dp = np.einsum("ij,mjk->mik", A, ds_dp)
    cross = np.zeros((len(v), 3, 3))  # d (w x v) / d w = -[v]x
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = v[:, 2], -v[:, 1], v[:, 0]
    cross[:, 1, 0], cross[:, 2, 0], cross[:, 2, 1] = -v[:, 2], v[:, 1], -v[:, 0]
    fb = layout.field_block(model.params, order)
    if len(fb):  # q = q0 + f(q0): the OCam partials through I + df/dq0, then the field's own columns
        q0 = s @ A.T + layout.centre(model.params, order)
        G = field.gradient(fb, q0) + np.eye(2)
        D = field.design(fb, q0).toarray()
        Jf = np.zeros((len(v), 2, 2 * D.shape[1]))
        Jf[:, 0, :D.shape[1]], Jf[:, 1, D.shape[1]:] = D, D
        J, dq_dp = np.concatenate([G @ J, Jf], axis=-1), G @ dq_dp
    return J, np.einsum("mij,mjk->mik", dq_dp, cross)


def compensated_jacobian(model, rays, covered_rays):
    """J (N, 2, n) of world2cam at rays (N, 3) less the part a small rotation of the camera
    frame, fitted over covered_rays (M, 3), absorbs: J - K (Kc^T Kc)^-1 Kc^T Jc (K, Kc the
    rays' rotation partials, projection_jacobians), what a pose estimated with the model sees."""
    J, K = projection_jacobians(model, rays)
    Jc, Kc = projection_jacobians(model, covered_rays)
    Jc, Kc = Jc.reshape(-1, Jc.shape[-1]), Kc.reshape(-1, 3)
    M = np.linalg.solve(Kc.T @ Kc, Kc.T @ Jc)  # (3, n): the rotation each intrinsic change brings
    return J - K @ M


def cell_centre_grid(image_size, grid=(64, 48)):
    """The centres of a W' x H' grid of equal cells over the image: grid_x (W',), grid_y (H',), px
    (crosscheck.diff.corner_to_corner_grid spans the first to the last pixel centre instead)."""
    w, h = image_size
    nw, nh = int(grid[0]), int(grid[1])
    return (np.arange(nw) + 0.5) * (w / nw) - 0.5, (np.arange(nh) + 0.5) * (h / nh) - 0.5


def projection_sigma(model, cov_intrinsics, rays):
    """(N,) 1-sigma Euclidean pixel uncertainty, sqrt(trace(J C J^T)), of the exact world2cam
    of rays (N, 3) held fixed in the camera frame (NaN where a ray is outside the FOV).

    cov_intrinsics : (n, n) over the optimised intrinsics (a0, a2..aN, cx, cy, c, e)."""
    J, _ = projection_jacobians(model, rays)
    v = np.asarray(rays, np.float64)
    outside = np.arctan2(np.hypot(v[:, 0], v[:, 1]), v[:, 2]) > model.theta_max  # flagged, not extrapolated
    return np.where(outside, np.nan, projected_sigma(J, cov_intrinsics))


def projected_sigma(J, cov):
    """(N,) sqrt(trace(J C J^T)) of J (N, 2, n): the squared norm of J L, C = L L^T. L comes
    from the eigen-decomposition of the correlation matrix (C scaled by its standard
    deviations: the parameters' scales span 1e-11..1e2, which C's own would lose)."""
    C = np.asarray(cov, np.float64)
    d = np.sqrt(np.maximum(np.diag(C), 0.0))
    ds = np.where(d > 0, d, 1.0)
    w, U = np.linalg.eigh(C / ds[:, None] / ds[None, :])
    L = (d[:, None] * U) * np.sqrt(np.maximum(w, 0.0))
    # one matrix product over every row: a field model's n (hundreds) made the per-ray products 2.4 s
    JL = (np.reshape(J, (-1, J.shape[-1])) @ L).reshape(J.shape[0], -1)
    return np.sqrt(np.sum(JL * JL, axis=1))
