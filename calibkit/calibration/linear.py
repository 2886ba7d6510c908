"""Scaramuzza's linear initialisation of the OCam model for a given distortion centre.

Davide Scaramuzza, A. Martinelli, R. Siegwart, "A Toolbox for Easily Calibrating
Omnidirectional Cameras", IROS 2006, section IV. The affine stretch is taken as
identity here; the refinement frees it. Vectorised over views, since the centre
search calls it a hundred times.

Inputs throughout: board points P (N, 3) with z = 0 (metres) and pixels q
(V, N, 2) with NaN rows for corners not observed.
"""

import numpy as np

from ..lens import layout
from ..lens.ocam_np import horner


def _centred(q, centers):
    """u, v (K, V, N) relative to each centre (K, 2), 0 where unobserved, and the mask (V, N)."""
    ok = np.isfinite(q[..., 0])
    d = np.where(ok[..., None], q[None] - centers[:, None, None, :], 0.0)
    return d[..., 0], d[..., 1], ok


def _extrinsics_up_to_t3(u, v, ok, X, Y):
    """r1, r2 (K, V, 2, 3) and t1, t2 (K, V, 2) for the two mirror candidates per view.

    From v (r1 . p + t1) = u (r2 . p + t2) by SVD, then r31, r32 from the columns'
    orthogonality and equal length; scaled so |r1| = 1, signed so that the
    board is in front (lambda > 0 in lambda (u, v) = (r1 . p + t1, r2 . p + t2)).
    """
    M = np.stack([v * X, v * Y, -u * X, -u * Y, v, -u], axis=-1) * ok[..., None]
    # the right singular vector of the least singular value, as the eigenvector of M^T M's
    # least eigenvalue: 2.5x faster than the SVD of M, the same vector to 1e-13
    H = np.linalg.eigh(np.swapaxes(M, -1, -2) @ M)[1][..., :, 0]  # (K, V, 6)
    r11, r12, r21, r22, t1, t2 = np.moveaxis(H, -1, 0)
    A = (r12**2 + r22**2) - (r11**2 + r21**2)
    B = -(r11 * r12 + r21 * r22)
    r31 = np.sqrt(0.5 * (A + np.sqrt(A * A + 4 * B * B)))
    tiny = r31 < 1e-7 * np.sqrt(r11**2 + r21**2)
    r32 = np.where(tiny, np.sqrt(np.maximum(-A, 0.0)), B / np.where(tiny, 1.0, r31))
    r31 = np.where(tiny, 0.0, r31)
    sgn = np.array([1.0, -1.0])  # the two mirror solutions
    two = r11.shape + (2,)
    r1 = np.stack([np.broadcast_to(r11[..., None], two), np.broadcast_to(r21[..., None], two),
                   r31[..., None] * sgn], axis=-1)
    r2 = np.stack([np.broadcast_to(r12[..., None], two), np.broadcast_to(r22[..., None], two),
                   r32[..., None] * sgn], axis=-1)
    k = 1.0 / np.linalg.norm(r1, axis=-1)  # (K, V, 2)
    r1, r2 = r1 * k[..., None], r2 * k[..., None]
    t1, t2 = t1[..., None] * k, t2[..., None] * k
    proj_u = r1[..., 0, None] * X + r2[..., 0, None] * Y + t1[..., None]  # (K, V, 2, N)
    proj_v = r1[..., 1, None] * X + r2[..., 1, None] * Y + t2[..., None]
    s = np.sign(np.sum((u[..., None, :] * proj_u + v[..., None, :] * proj_v) * ok[:, None], axis=-1))
    return r1 * s[..., None], r2 * s[..., None], t1 * s, t2 * s


def _poly_system(u, v, ok, X, Y, r1, r2, t1, t2, order):
    """Per view the rows of g(rho) (r_i . p + t_i) - w t3 = w (r3 . p), w in (u, v):
    design (..., 2N, order) for (a0, a2..aN), t3 column (..., 2N), rhs (..., 2N)."""
    rho = np.hypot(u, v)
    powers = np.stack([rho ** k for k in layout.poly_exponents(order)], axis=-1)
    C = r1[..., 0, None] * X + r2[..., 0, None] * Y + t1[..., None]
    A = r1[..., 1, None] * X + r2[..., 1, None] * Y + t2[..., None]
    D = r1[..., 2, None] * X + r2[..., 2, None] * Y
    m = ok.astype(float)
    design = np.concatenate([powers * (C * m)[..., None], powers * (A * m)[..., None]], axis=-2)
    t3col = -np.concatenate([u * m, v * m], axis=-1)
    rhs = np.concatenate([u * D * m, v * D * m], axis=-1)
    return design, t3col, rhs


def _lstsq_scaled(M, b):
    """Least squares min |M x - b| (M (..., m, n), b (..., m)) by normal equations on
    unit-norm columns (rho^4 and 1 differ by 1e11); good enough for a starting point
    and 10x faster than LAPACK's gelsd here."""
    s = np.linalg.norm(M, axis=-2, keepdims=True)
    s[s == 0] = 1.0
    Ms = M / s
    Mt = np.swapaxes(Ms, -1, -2)
    return np.linalg.solve(Mt @ Ms + 1e-12 * np.eye(M.shape[-1]), (Mt @ b[..., None]))[..., 0] / s[..., 0, :]


def _lstsq_views(design, t3col, rhs):
    """:func:`_lstsq_scaled` of the stacked system [design_v | t3col_v on view v's own
    column] x = rhs_v over every view v, from its blocks: (K, V, m, n), (K, V, m),
    (K, V, m) -> (K, n + V) = (a0, a2..aN, t3_1..t3_V). The same normal equations,
    without the (V m, n + V) matrix that is mostly zeros."""
    K, V, m, n = design.shape
    flat = design.reshape(K, V * m, n)
    dt = np.swapaxes(design, -1, -2)
    tt = np.sum(t3col * t3col, axis=-1)  # (K, V)
    sp, st = np.sqrt(np.sum(flat * flat, axis=1)), np.sqrt(tt)  # column norms
    sp[sp == 0], st[st == 0] = 1.0, 1.0
    N = np.zeros((K, n + V, n + V))
    N[:, :n, :n] = (np.swapaxes(flat, 1, 2) @ flat) / (sp[:, :, None] * sp[:, None, :])
    cross = np.swapaxes((dt @ t3col[..., None])[..., 0], 1, 2) / (sp[:, :, None] * st[:, None, :])  # (K, n, V)
    N[:, :n, n:], N[:, n:, :n] = cross, np.swapaxes(cross, 1, 2)
    idx = np.arange(n, n + V)
    N[:, idx, idx] = tt / (st * st)
    N += 1e-12 * np.eye(n + V)
    b = np.concatenate([(np.swapaxes(flat, 1, 2) @ rhs.reshape(K, V * m, 1))[..., 0] / sp,
                        np.sum(t3col * rhs, axis=-1) / st], axis=1)
    return np.linalg.solve(N, b[..., None])[..., 0] / np.concatenate([sp, st], axis=1)


def linear_init_batch(P, q, centers, order):
    """:func:`linear_init` for K centres (K, 2), px, at once (the centre search's candidates).

    Returns poly (K, order), R (K, V, 3, 3), tvecs (K, V, 3) and ok (K,): False where
    the data admit no forward-looking solution for that centre (a0 <= 0)."""
    X, Y = P[:, 0], P[:, 1]
    centers = np.asarray(centers, np.float64).reshape(-1, 2)
    u, v, ok = _centred(q, centers)
    K, V = centers.shape[0], q.shape[0]
    r1, r2, t1, t2 = _extrinsics_up_to_t3(u, v, ok, X, Y)
    # choose between the mirror candidates by a second-order fit of each view alone
    d2, t3c2, b2 = _poly_system(u[..., None, :], v[..., None, :], ok[:, None], X, Y, r1, r2, t1, t2, 2)
    M2 = np.concatenate([d2, np.broadcast_to(t3c2, d2.shape[:-1])[..., None]], axis=-1)  # (K, V, 2, 2N, 3)
    sol = _lstsq_scaled(M2, b2)
    res = np.linalg.norm(np.einsum("...ij,...j->...i", M2, sol) - b2, axis=-1)  # (K, V, 2)
    # a0 > 0 is a forward-looking lens; t3 may be negative: beyond 90 degrees a
    # fisheye sees boards behind its own centre plane
    implausible = sol[..., 0] <= 0
    # plausible first, then the smaller residual; the first candidate on a tie
    pick = np.where(implausible[..., 0] != implausible[..., 1], implausible[..., 0],
                    res[..., 1] < res[..., 0]).astype(int)[..., None, None]  # (K, V, 1, 1)
    r1, r2 = (np.take_along_axis(a, pick, axis=-2)[..., 0, :] for a in (r1, r2))
    t1, t2 = (np.take_along_axis(a, pick[..., 0], axis=-1)[..., 0] for a in (t1, t2))
    design, t3col, rhs = _poly_system(u, v, ok, X, Y, r1, r2, t1, t2, order)  # (K, V, 2N, order) ...
    sol = _lstsq_views(design, t3col, rhs)
    n = layout.n_poly(order)  # the polynomial's unknowns come first, then each view's t3
    poly, t3 = sol[:, :n], sol[:, n:]
    U, _, Vt = np.linalg.svd(np.stack([r1, r2, np.cross(r1, r2)], axis=-1))
    R = U @ Vt  # the nearest rotations; det = +1 since r3 = r1 x r2
    return poly, R, np.stack([t1, t2, t3], axis=-1), poly[:, 0] > 0


def linear_init(P, q, center, order):
    """Linear OCam estimate for a fixed centre (cx, cy), px.

    Returns (poly (order,) = a0, a2..aN, R (V, 3, 3), tvecs (V, 3)) or None when
    the data admit no forward-looking solution (a0 <= 0).
    """
    poly, R, tvecs, ok = linear_init_batch(P, q, np.asarray(center, np.float64)[None], order)
    return (poly[0], R[0], tvecs[0]) if ok[0] else None


def ray_error_views(P, q, centers, poly, R, tvecs):
    """Per view the sum of squared angles (K, V), rad^2, between observed rays (identity
    affine) and the posed board points of K linear solutions (linear_init_batch's poly,
    R, tvecs), and the number of observed corners per view (V,)."""
    u, v, ok = _centred(q, np.asarray(centers, np.float64).reshape(-1, 2))
    rho = np.hypot(u, v)
    coef = layout.coefficients(poly)
    g = horner(coef.T[:, :, None, None], rho)  # (K, V, N)
    ray = np.stack([u, v, g], -1)
    pc = np.einsum("kvij,nj->kvni", R, P) + tvecs[:, :, None, :]
    cosang = np.sum(ray * pc, -1) / (np.linalg.norm(ray, axis=-1) * np.linalg.norm(pc, axis=-1))
    e = np.where(ok, np.arccos(np.clip(cosang, -1, 1)), 0.0)
    return np.sum(e * e, axis=-1), np.count_nonzero(ok, axis=-1)


def ray_error_batch(P, q, centers, poly, R, tvecs):
    """(K,) :func:`ray_error` of K linear solutions (linear_init_batch's poly, R, tvecs), rad."""
    sq, n = ray_error_views(P, q, centers, poly, R, tvecs)
    return np.sqrt(np.sum(sq, axis=-1) / np.sum(n))


def ray_error(P, q, center, poly, R, tvecs):
    """RMS angle (rad) between observed rays (identity affine) and the posed board points."""
    return float(ray_error_batch(P, q, np.asarray(center, np.float64)[None], np.asarray(poly)[None],
                                 np.asarray(R)[None], np.asarray(tvecs)[None])[0])
