"""Scaramuzza's linear initialisation of the OCam model for a given distortion centre.

Davide Scaramuzza, A. Martinelli, R. Siegwart, "A Toolbox for Easily Calibrating
Omnidirectional Cameras", IROS 2006, section IV. The affine stretch is taken as
identity here; the refinement frees it.

Inputs throughout: board points P (N, 3) with z = 0 (metres) and pixels q
(V, N, 2) with NaN rows for corners not observed.
"""

import numpy as np


def _extrinsics_up_to_t3(u, v, X, Y):
    """Per view: r11, r12, r21, r22, t1, t2 from v (r1 . p + t1) = u (r2 . p + t2),
    then r31, r32 from orthonormality. Returns candidates [(r1 (3,), r2 (3,), t1, t2)],
    scaled so |r1| = 1, with the sign that puts the board in front (lambda > 0)."""
    M = np.stack([v * X, v * Y, -u * X, -u * Y, v, -u], axis=1)
    H = np.linalg.svd(M)[2][-1]
    r11, r12, r21, r22, t1, t2 = H
    # r31^2 - r32^2 = A and r31 r32 = B make the columns orthogonal and of equal length
    A = (r12**2 + r22**2) - (r11**2 + r21**2)
    B = -(r11 * r12 + r21 * r22)
    r31sq = 0.5 * (A + np.sqrt(A * A + 4 * B * B))
    cands = []
    if r31sq > 1e-14 * (r11**2 + r21**2 + 1e-300):
        r31 = np.sqrt(r31sq)
        pairs = [(r31, B / r31), (-r31, -B / r31)]
    else:
        r32 = np.sqrt(max(-A, 0.0))
        pairs = [(0.0, r32), (0.0, -r32)]
    for r31, r32 in pairs:
        r1 = np.array([r11, r21, r31])
        r2 = np.array([r12, r22, r32])
        k = 1.0 / np.linalg.norm(r1)
        r1, r2, tt1, tt2 = r1 * k, r2 * k, t1 * k, t2 * k
        # lambda (u, v) = (r1 . p + t1, ...) with lambda > 0
        s = np.sign(np.sum(u * (r1[0] * X + r2[0] * Y + tt1) + v * (r1[1] * X + r2[1] * Y + tt2)))
        cands.append((r1 * s, r2 * s, tt1 * s, tt2 * s))
    return cands


def _poly_rows(u, v, rho, X, Y, r1, r2, t1, t2, order):
    """Rows of the linear system in (a0, a2..aN, t3) for one view: for each corner
    g(rho) (r_i . p + t_i) - w t3 = w (r3 . p), w in (u, v)."""
    powers = np.stack([rho**0] + [rho**k for k in range(2, order + 1)], axis=1)
    C = r1[0] * X + r2[0] * Y + t1
    A = r1[1] * X + r2[1] * Y + t2
    D = r1[2] * X + r2[2] * Y
    rows = np.concatenate([powers * C[:, None], powers * A[:, None]])
    t3col = -np.concatenate([u, v])
    rhs = np.concatenate([u * D, v * D])
    return rows, t3col, rhs


def linear_init(P, q, center, order):
    """Linear OCam estimate for a fixed centre (cx, cy), px.

    Returns (poly (order,) = a0, a2..aN, rvecs (V, 3), tvecs (V, 3)) or None when
    the data admit no forward-looking solution (a0 <= 0 or a board behind the camera).
    """
    from ..poses import rvec_of
    V = q.shape[0]
    X, Y = P[:, 0], P[:, 1]
    per_view = []
    for i in range(V):
        ok = np.isfinite(q[i, :, 0])
        u, v = q[i, ok, 0] - center[0], q[i, ok, 1] - center[1]
        rho = np.hypot(u, v)
        best = None
        for r1, r2, t1, t2 in _extrinsics_up_to_t3(u, v, X[ok], Y[ok]):
            # choose between the two mirror solutions with a low-order fit of this view alone
            rows, t3c, rhs = _poly_rows(u, v, rho, X[ok], Y[ok], r1, r2, t1, t2, 2)
            sol, *_ = np.linalg.lstsq(np.column_stack([rows, t3c]), rhs, rcond=None)
            res = np.linalg.norm(np.column_stack([rows, t3c]) @ sol - rhs)
            plausible = sol[0] > 0 and sol[-1] > 0
            key = (not plausible, res)
            if best is None or key < best[0]:
                best = (key, (r1, r2, t1, t2, ok, u, v, rho))
        per_view.append(best[1])
    n_a = order
    blocks, rhss = [], []
    for i, (r1, r2, t1, t2, ok, u, v, rho) in enumerate(per_view):
        rows, t3c, rhs = _poly_rows(u, v, rho, X[ok], Y[ok], r1, r2, t1, t2, order)
        T = np.zeros((rows.shape[0], V))
        T[:, i] = t3c
        blocks.append(np.column_stack([rows, T]))
        rhss.append(rhs)
    Mtx = np.concatenate(blocks)
    rhs = np.concatenate(rhss)
    # column scaling: rho^4 and 1 differ by 1e11
    scale = np.linalg.norm(Mtx, axis=0)
    scale[scale == 0] = 1.0
    sol = np.linalg.lstsq(Mtx / scale, rhs, rcond=None)[0] / scale
    poly, t3 = sol[:n_a], sol[n_a:]
    if poly[0] <= 0 or np.any(t3 <= 0):
        return None
    rvecs, tvecs = [], []
    for i, (r1, r2, t1, t2, *_rest) in enumerate(per_view):
        R = np.column_stack([r1, r2, np.cross(r1, r2)])
        rvecs.append(rvec_of(R))
        tvecs.append([t1, t2, t3[i]])
    return poly, np.array(rvecs), np.array(tvecs)


def ray_error(P, q, center, poly, rvecs, tvecs, order):
    """RMS angle (rad) between observed rays (identity affine) and the posed board points."""
    from ..poses import matrix_of
    g = np.concatenate([[poly[0], 0.0], poly[1:]])[::-1]
    errs = []
    for i in range(q.shape[0]):
        ok = np.isfinite(q[i, :, 0])
        s = q[i, ok] - center
        rho = np.hypot(s[:, 0], s[:, 1])
        ray = np.column_stack([s, np.polyval(g, rho)])
        pc = P[ok] @ matrix_of(rvecs[i]).T + tvecs[i]
        cosang = np.sum(ray * pc, 1) / (np.linalg.norm(ray, axis=1) * np.linalg.norm(pc, axis=1))
        errs.append(np.arccos(np.clip(cosang, -1, 1)))
    e = np.concatenate(errs)
    return float(np.sqrt(np.mean(e * e)))
