"""Reprojection residuals of the board corners and their analytic Jacobian, in numpy.

The unknowns are those of the refinement (calibration.refine), one flat vector::

    x = [a0, a2..aN, cx, cy, c, e | rvec_1, tvec_1, ... rvec_V, tvec_V | warp_x, warp_y]

with the gauge d = e (calibkit.lens.gauge). A corner's camera-frame point is
p = R(rvec) P_w + t, P_w the board point bowed by the warp (mrcal's model,
:func:`warped_board`); its pixel is the exact world2cam of lens.ocam: the
off-axis angle theta = atan2(|p_xy|, p_z), the root rho of theta(rho) = theta
(lens.ocam_np.exact_rho, then one Newton step, as ocam.world2cam takes), the
sensor point s = rho p_xy / |p_xy| and q = A s + (cx, cy), A = [[1, e], [e, c]].

The Jacobian is exact: d rho comes from the implicit function theorem at the root,
d rho = (d theta - (d theta / d a) da) / (d theta / d rho). It is block-sparse
(a view's corners depend on the intrinsics, the warp and that view's 6 pose
numbers) and is returned as those blocks, which the LM's normal equations use
directly (calibration.refine); :func:`dense_jacobian` assembles the matrix. tests/test_residuals.py checks it against
jax.jacfwd of the jax reference (tests/refine_jax.py).
"""

import numpy as np

from ..lens import layout, ocam_np
from ..lens.gauge import full_params
from ..lens.layout import n_intrinsics

N_WARP = 2


def unpack(x, order, n_views):
    """x -> intrinsics (N + 4,), poses (V, 6) = (rvec, tvec), warp (2,)."""
    ni = n_intrinsics(order)
    return x[:ni], x[ni:ni + 6 * n_views].reshape(n_views, 6), x[ni + 6 * n_views:]


def pack(xi, rvecs, tvecs, warp):
    """The inverse of :func:`unpack`: (N + 4,), (V, 3), (V, 3), (2,) -> x."""
    return np.concatenate([xi, np.column_stack([rvecs, tvecs]).ravel(), warp])


def warp_basis(P, extent):
    """(N, 2) d z / d warp of each board point: (1 - xn^2, 1 - yn^2), xn and yn
    running -1..1 across the corner grid; P (N, 3) metres, extent (2,) metres."""
    xn = 2.0 * P[:, 0] / extent[0] - 1.0
    yn = 2.0 * P[:, 1] / extent[1] - 1.0
    return np.column_stack([1.0 - xn * xn, 1.0 - yn * yn])


def warped_board(P, warp, extent):
    """(N, 3) board points bowed out of their plane by warp (2,), metres."""
    out = np.array(P, dtype=np.float64)
    out[:, 2] = warp_basis(P, extent) @ np.asarray(warp, np.float64)
    return out


def view_basis(P, extent, bow, n_views):
    """(V, N, 2) d z / d warp per view: `warp_basis`, its x (y) term kept only in the views
    whose corners' board column (row) numbers are known, bow (V, 2) 1 / 0; bow None: every
    view's. A partial checkerboard view whose place on the board is unknown would bend its
    corners by a bow that belongs to other board coordinates (`detect.partial`)."""
    B = warp_basis(P, extent)
    if bow is None:
        return np.broadcast_to(B, (n_views,) + B.shape)
    return B[None] * np.asarray(bow, np.float64)[:, None, :]


def camera_points(poses, warp, P, extent, bow=None):
    """The board corners in each view's camera frame, p (V, N, 3) = R(rvec) P_w + t, with the
    pieces the Jacobian reuses: B (N, 2) or (V, N, 2) d z / d warp (`view_basis`), R (V, 3, 3)
    and dR (V, 3, 3, 3) (`rodrigues`). poses (V, 6) = (rvec, tvec); warp (2,); bow as `project`."""
    if bow is None or np.all(bow):
        B = warp_basis(P, extent)
        Pw = warped_board(P, warp, extent)
    else:
        B = view_basis(P, extent, bow, len(poses))  # (V, N, 2)
        Pw = np.broadcast_to(np.asarray(P, np.float64), B.shape[:2] + (3,)).copy()
        Pw[..., 2] = B @ np.asarray(warp, np.float64)
    R, dR = rodrigues(poses[:, :3])
    p = Pw @ np.swapaxes(R, 1, 2) + poses[:, None, 3:]  # (V, N, 3): R Pw + t (matmul: einsum is 30x slower here)
    return p, B, R, dR


def rodrigues(rvecs):
    """Rotations (V, 3, 3) of rotation vectors (V, 3) and their derivatives
    (V, 3, 3, 3): [v, k] = d R / d rvec_k (the rotation vector is axis times angle, rad)."""
    import cv2
    R = np.empty((len(rvecs), 3, 3))
    dR = np.empty((len(rvecs), 3, 3, 3))
    for i, r in enumerate(np.asarray(rvecs, np.float64)):
        Ri, jac = cv2.Rodrigues(r.reshape(3, 1))
        R[i], dR[i] = Ri, jac.reshape(3, 3, 3)
    return R, dR


def _rho_and_partials(params, order, theta, rho_bracket):
    """rho (M,) of each theta (M,), with d rho / d theta (M,) and d rho / d (a0, a2..aN) (M, N)."""
    r0 = ocam_np.exact_rho(params, order, theta, rho_bracket)
    coef = layout.poly_coefficients(params, order)
    g = ocam_np.horner(coef, r0)
    dg = ocam_np.horner(np.polynomial.polynomial.polyder(coef), r0)
    den = r0 * r0 + g * g
    dth_drho = (g - r0 * dg) / den
    rho = r0 - (np.arctan2(r0, g) - theta) / dth_drho  # the Newton step ocam.world2cam ends with
    powers = np.stack([r0 ** k for k in layout.poly_exponents(order)], axis=-1)
    dth_da = (-r0 / den)[:, None] * powers  # d atan2(rho, g) / d g  times  d g / d a_k
    return rho, 1.0 / dth_drho, -dth_da / dth_drho[:, None]


def project(x, P, extent, order, n_views, rho_bracket, jacobian=False, bow=None):
    """Predicted pixels (V, N, 2) of the board corners P (N, 3) in every view, and
    with ``jacobian`` their derivative with respect to x in two blocks (_jacobian);
    jacobian="lazy" gives instead a function computing those blocks when called.

    extent : (2,) the corner grid's size, metres. rho_bracket : the sensor radius,
    px, that bounds the root of theta(rho) = theta (beyond the image's farthest corner).
    bow : (V, 2) which of the warp's two terms bend each view (`view_basis`); None: both, every view.
    """
    xi, poses, warp = unpack(np.asarray(x, np.float64), order, n_views)
    params = full_params(xi, order)
    p, B, R, dR = camera_points(poses, warp, P, extent, bow)
    pf = p.reshape(-1, 3)
    n = np.hypot(pf[:, 0], pf[:, 1])
    theta = np.arctan2(n, pf[:, 2])
    safe = np.where(n > 0, n, 1.0)
    az = np.where((n > 0)[:, None], pf[:, :2] / safe[:, None], 0.0)
    rho, drho_dth, drho_da = _rho_and_partials(params, order, theta, rho_bracket)
    A, ctr = ocam_np.affine(params, order)
    s = az * rho[:, None]
    q = (s @ A.T + ctr).reshape(n_views, -1, 2)
    if not jacobian:
        return q
    jac = lambda: _jacobian(x, order, n_views, P, B, R, dR, pf, n, az, s, rho, drho_dth, drho_da, A)  # noqa: E731
    return q, (jac if jacobian == "lazy" else jac())


def _jacobian(x, order, n_views, P, B, R, dR, pf, n, az, s, rho, drho_dth, drho_da, A):
    """The two blocks of d q / d x from the pieces :func:`project` computed (M = V N
    corners): over the global unknowns (intrinsics, then warp) (V, N, 2, N + 6) and
    over each view's own pose (rvec, tvec) (V, N, 2, 6)."""
    V, N, ni = n_views, P.shape[0], n_intrinsics(order)
    r2 = np.maximum(np.sum(pf * pf, axis=-1), 1e-300)
    dth_dp = np.column_stack([pf[:, 2] * az[:, 0], pf[:, 2] * az[:, 1], -n]) / r2[:, None]  # (M, 3)
    inv_n = 1.0 / np.where(n > 0, n, 1.0)
    daz = (np.eye(2)[None] - az[:, :, None] * az[:, None, :]) * inv_n[:, None, None]  # (M, 2, 2)
    ds_dp = az[:, :, None] * (drho_dth[:, None] * dth_dp)[:, None, :]  # (M, 2, 3)
    ds_dp[:, :, :2] += rho[:, None, None] * daz
    dq_dp = (A @ ds_dp).reshape(V, N, 2, 3)
    Jg = np.zeros((V, N, 2, ni + N_WARP))
    intrinsic_columns(Jg.reshape(V * N, 2, -1), az, s, drho_da, A, order)
    # the warp moves each board point along z: d p / d warp = R[:, :, 2] B (B per view: (V, N, 2))
    Bv = B[None] if B.ndim == 2 else B
    Jg[..., ni:] = (dq_dp @ R[:, None, :, 2, None]) * Bv[:, :, None, :]
    # each view's pose: d p / d rvec_k = (d R / d rvec_k) P_w, d p / d t = I
    Pw = pf.reshape(V, N, 3) - x[ni:ni + 6 * V].reshape(V, 6)[:, None, 3:]
    Pb = Pw @ R  # R^T Pw: back in the board frame
    # (V, N, 3, 3) [.., i, k] = sum_j dR[k, i, j] Pb[j], as one matmul over the 9 (k, i)
    dp_dr = np.swapaxes((Pb @ np.swapaxes(dR.reshape(V, 9, 3), 1, 2)).reshape(V, N, 3, 3), 2, 3)
    Jp = np.concatenate([dq_dp @ dp_dr, dq_dp], axis=-1)
    return Jg, Jp


def intrinsic_columns(J, az, s, drho_da, A, order):
    """Fill J (M, 2, >= N + 4)'s columns of the intrinsics (layout.intrinsics_index) with d q / d xi
    of M projections: the polynomial through rho, then the centre and the affine (d = e).
    az (M, 2) unit azimuths, s (M, 2) sensor points, drho_da (M, N), A (2, 2) the affine."""
    ix = layout.intrinsics_index(order)
    J[:, :, ix.poly] = (az @ A.T)[:, :, None] * drho_da[:, None, :]
    J[:, 0, ix.cx] = 1.0
    J[:, 1, ix.cy] = 1.0
    J[:, 1, ix.c] = s[:, 1]  # qy = d sx + c sy
    J[:, 0, ix.e] = s[:, 1]  # qx = sx + e sy
    J[:, 1, ix.e] = s[:, 0]  # and qy's d, which is e
    return J


def split(x, order, n_views):
    """x -> the global unknowns (intrinsics, then warp) (N + 6,) and the poses (V, 6)."""
    ni = n_intrinsics(order)
    return np.concatenate([x[:ni], x[ni + 6 * n_views:]]), x[ni:ni + 6 * n_views].reshape(n_views, 6)


def join(g, poses, order):
    """The inverse of :func:`split`."""
    ni = n_intrinsics(order)
    return np.concatenate([g[:ni], np.ravel(poses), g[ni:]])


def dense_jacobian(Jg, Jp, order):
    """The blocks (V, K, N + 6), (V, K, 6) as one dense (V K, len(x)) matrix in x's layout."""
    V, K, G = Jg.shape
    ni = n_intrinsics(order)
    J = np.zeros((V, K, G + 6 * V))
    J[..., :ni] = Jg[..., :ni]
    J[..., ni + 6 * V:] = Jg[..., ni:]
    for v in range(V):
        J[v, :, ni + 6 * v:ni + 6 * v + 6] = Jp[v]
    return J.reshape(V * K, -1)


def residuals(x, P, q, sqrt_w, order, n_views, extent, rho_bracket, jacobian=False, bow=None):
    """(V N 2,) (model - observed) * sqrt_w, px, for q (V, N, 2) finite (placeholders
    where sqrt_w = 0); with ``jacobian`` also the Jacobian's blocks, rows per view:
    global (V, 2 N, N + 6) (intrinsics, then warp) and pose (V, 2 N, 6). With
    jacobian="lazy", (r, f): f() gives those blocks from what r's evaluation computed
    (an LM evaluates each trial point's residuals, and the Jacobian only where it moves).
    bow : as for `project`."""
    out = project(x, P, extent, order, n_views, rho_bracket, jacobian, bow)
    pred, J = out if jacobian else (out, None)
    r = ((pred - q) * sqrt_w[..., None]).ravel()
    if not jacobian:
        return r

    done = []

    def blocks():  # computed once, on the first call
        if not done:
            w = np.repeat(sqrt_w, 2, axis=1)[..., None]  # (V, 2 N, 1)
            done.append(tuple(b.reshape(n_views, -1, b.shape[-1]) * w for b in (J() if jacobian == "lazy" else J)))
        return done[0]
    return (r, blocks) if jacobian == "lazy" else (r, *blocks())
