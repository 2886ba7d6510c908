"""Scaramuzza's linear initialisation of the OCam model for a given distortion centre.

Davide Scaramuzza, A. Martinelli, R. Siegwart, "A Toolbox for Easily Calibrating
Omnidirectional Cameras", IROS 2006, section IV. The affine stretch is taken as
identity here; the refinement frees it. Vectorised over views, since the centre
search calls it a hundred times.

Inputs throughout: board points P (N, 3) with z = 0 (metres) and pixels q
(V, N, 2) with NaN rows for corners not observed.
"""

import numpy as np


def _centred(q, center):
    """u, v (V, N) relative to the centre, 0 where unobserved, and the mask (V, N)."""
    ok = np.isfinite(q[..., 0])
    d = np.where(ok[..., None], q - center, 0.0)
    return d[..., 0], d[..., 1], ok


def _extrinsics_up_to_t3(u, v, ok, X, Y):
    """r1, r2 (V, 2, 3) and t1, t2 (V, 2) for the two mirror candidates per view.

    From v (r1 . p + t1) = u (r2 . p + t2) by SVD, then r31, r32 from the columns'
    orthogonality and equal length; scaled so |r1| = 1, signed so that the
    board is in front (lambda > 0 in lambda (u, v) = (r1 . p + t1, r2 . p + t2)).
    """
    M = np.stack([v * X, v * Y, -u * X, -u * Y, v, -u], axis=-1) * ok[..., None]
    H = np.linalg.svd(M)[2][:, -1]  # (V, 6)
    r11, r12, r21, r22, t1, t2 = H.T
    A = (r12**2 + r22**2) - (r11**2 + r21**2)
    B = -(r11 * r12 + r21 * r22)
    r31 = np.sqrt(0.5 * (A + np.sqrt(A * A + 4 * B * B)))
    tiny = r31 < 1e-7 * np.sqrt(r11**2 + r21**2)
    r32 = np.where(tiny, np.sqrt(np.maximum(-A, 0.0)), B / np.where(tiny, 1.0, r31))
    r31 = np.where(tiny, 0.0, r31)
    sgn = np.array([1.0, -1.0])[None, :]  # the two mirror solutions
    r1 = np.stack([np.broadcast_to(r11[:, None], (len(H), 2)), np.broadcast_to(r21[:, None], (len(H), 2)),
                   r31[:, None] * sgn], axis=-1)
    r2 = np.stack([np.broadcast_to(r12[:, None], (len(H), 2)), np.broadcast_to(r22[:, None], (len(H), 2)),
                   r32[:, None] * sgn], axis=-1)
    k = 1.0 / np.linalg.norm(r1, axis=-1)  # (V, 2)
    r1, r2 = r1 * k[..., None], r2 * k[..., None]
    t1, t2 = t1[:, None] * k, t2[:, None] * k
    proj_u = r1[..., 0, None] * X + r2[..., 0, None] * Y + t1[..., None]  # (V, 2, N)
    proj_v = r1[..., 1, None] * X + r2[..., 1, None] * Y + t2[..., None]
    s = np.sign(np.sum((u[:, None] * proj_u + v[:, None] * proj_v) * ok[:, None], axis=-1))
    return r1 * s[..., None], r2 * s[..., None], t1 * s, t2 * s


def _poly_system(u, v, ok, X, Y, r1, r2, t1, t2, order):
    """Per view the rows of g(rho) (r_i . p + t_i) - w t3 = w (r3 . p), w in (u, v):
    design (..., 2N, order) for (a0, a2..aN), t3 column (..., 2N), rhs (..., 2N)."""
    rho = np.hypot(u, v)
    powers = np.stack([np.ones_like(rho)] + [rho**k for k in range(2, order + 1)], axis=-1)
    C = r1[..., 0, None] * X + r2[..., 0, None] * Y + t1[..., None]
    A = r1[..., 1, None] * X + r2[..., 1, None] * Y + t2[..., None]
    D = r1[..., 2, None] * X + r2[..., 2, None] * Y
    m = ok.astype(float)
    design = np.concatenate([powers * (C * m)[..., None], powers * (A * m)[..., None]], axis=-2)
    t3col = -np.concatenate([u * m, v * m], axis=-1)
    rhs = np.concatenate([u * D * m, v * D * m], axis=-1)
    return design, t3col, rhs


def _lstsq_scaled(M, b):
    """Least squares by normal equations on unit-norm columns (rho^4 and 1 differ
    by 1e11); good enough for a starting point and 10x faster than LAPACK's gelsd here."""
    s = np.linalg.norm(M, axis=0)
    s[s == 0] = 1.0
    Ms = M / s
    return np.linalg.solve(Ms.T @ Ms + 1e-12 * np.eye(M.shape[1]), Ms.T @ b) / s


def linear_init(P, q, center, order):
    """Linear OCam estimate for a fixed centre (cx, cy), px.

    Returns (poly (order,) = a0, a2..aN, R (V, 3, 3), tvecs (V, 3)) or None when
    the data admit no forward-looking solution (a0 <= 0).
    """
    X, Y = P[:, 0], P[:, 1]
    u, v, ok = _centred(q, center)
    V = q.shape[0]
    r1, r2, t1, t2 = _extrinsics_up_to_t3(u, v, ok, X, Y)
    # choose between the mirror candidates by a second-order fit of each view alone
    d2, t3c2, b2 = _poly_system(u[:, None], v[:, None], ok[:, None], X, Y, r1, r2, t1, t2, 2)
    M2 = np.concatenate([d2, np.broadcast_to(t3c2, d2.shape[:-1])[..., None]], axis=-1)  # (V, 2, 2N, 3)
    s = np.linalg.norm(M2, axis=-2, keepdims=True)
    s[s == 0] = 1.0
    Ms = M2 / s
    sol = np.linalg.solve(np.swapaxes(Ms, -1, -2) @ Ms + 1e-12 * np.eye(3),
                          (np.swapaxes(Ms, -1, -2) @ b2[..., None]))[..., 0] / s[..., 0, :]
    res = np.linalg.norm(np.einsum("vcij,vcj->vci", M2, sol) - b2, axis=-1)
    # a0 > 0 is a forward-looking lens; t3 may be negative: beyond 90 degrees a
    # fisheye sees boards behind its own centre plane
    implausible = sol[..., 0] <= 0
    pick = np.lexsort((res.T, implausible.T), axis=0)[0]  # plausible first, then smaller residual
    idx = np.arange(V)
    r1, r2, t1, t2 = r1[idx, pick], r2[idx, pick], t1[idx, pick], t2[idx, pick]
    design, t3col, rhs = _poly_system(u, v, ok, X, Y, r1, r2, t1, t2, order)
    n = design.shape[1]
    T = np.zeros((V, n, V))
    T[idx, :, idx] = t3col
    Mtx = np.concatenate([design, T], axis=-1).reshape(V * n, order + V)
    sol = _lstsq_scaled(Mtx, rhs.ravel())
    poly, t3 = sol[:order], sol[order:]
    if poly[0] <= 0:
        return None
    U, _, Vt = np.linalg.svd(np.stack([r1, r2, np.cross(r1, r2)], axis=-1))
    R = U @ Vt  # the nearest rotations; det = +1 since r3 = r1 x r2
    return poly, R, np.column_stack([t1, t2, t3])


def ray_error(P, q, center, poly, R, tvecs, order):
    """RMS angle (rad) between observed rays (identity affine) and the posed board points."""
    u, v, ok = _centred(q, center)
    rho = np.hypot(u, v)
    g = np.polynomial.polynomial.polyval(rho, np.concatenate([[poly[0], 0.0], poly[1:]]))
    ray = np.stack([u, v, g], -1)
    pc = np.einsum("vij,nj->vni", R, P) + tvecs[:, None, :]
    cosang = np.sum(ray * pc, -1) / (np.linalg.norm(ray, axis=-1) * np.linalg.norm(pc, axis=-1))
    e = np.arccos(np.clip(cosang, -1, 1))[ok]
    return float(np.sqrt(np.mean(e * e)))
