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
calibkit used until the problem moved to numpy (tests/refine_jax.py keeps it, as the reference the tests compare with):
the same iterates, so the same solutions, without jax's tracing and compiling; it stops
sooner once the iterates only trade rounding (RTOL).
"""

import numpy as np

from .residuals import N_WARP, join, pack, project, residuals, split, unpack, warped_board  # noqa: F401 (the API)

XTOL = 1e-10
GTOL = 1e-9
DAMPING = 1e-6       # initial mu, relative to the largest diagonal entry of J^T J
FACTOR_MAX = 2.0 ** 32
# stop when the Gauss-Newton model predicts less than this fraction of the loss still to
# gain (the Newton decrement): with m residuals of noise sigma, loss ~ m sigma^2 / 2, the
# parameters are then within sqrt(RTOL m) standard deviations of the minimum in the
# worst direction (4e-6 for 1440 residuals), while the iterations jaxopt's criteria
# would still take only trade rounding noise (rejected steps at the loss's last digits)
RTOL = 1e-14


def _prepare(q, weights):
    """Unobserved corners (NaN) get weight 0 and a finite placeholder."""
    qz = np.where(np.isfinite(q), q, 0.0)
    return qz, np.sqrt(np.where(np.isfinite(q[..., 0]), weights, 0.0))


class Normal:
    """The normal equations J^T J, J^T r of the refinement in their block form: the
    global unknowns (intrinsics and warp, G = N + 6) couple with everything, each
    view's pose (6) with itself only. U (G, G), W (V, G, 6), Vb (V, 6, 6), gg (G,),
    gp (V, 6). Every product is a small one: one (V N 2, 100) J^T J would be one
    BLAS call that OpenBLAS spreads over threads, many times slower on a busy machine."""

    def __init__(self, r, Jg, Jp):
        V, K, G = Jg.shape
        flat = Jg.reshape(V * K, G)
        rv = r.reshape(V, K)
        self.U, self.gg = flat.T @ flat, flat.T @ r
        self.W = np.swapaxes(Jg, 1, 2) @ Jp
        self.Vb = np.swapaxes(Jp, 1, 2) @ Jp
        self.gp = np.einsum("vki,vk->vi", Jp, rv)

    def max_diagonal(self):
        return max(float(np.max(np.diag(self.U))), float(np.max(np.diagonal(self.Vb, axis1=1, axis2=2))))

    def decrement(self):
        """g^T (J^T J)^-1 g / 2: the loss the Gauss-Newton step would still remove (a
        damping of 1e-12 of the diagonal keeps fixed unknowns' zero columns solvable)."""
        vg, vp = self.solve(1e-12 * self.max_diagonal())
        return 0.5 * float(vg @ self.gg + np.sum(vp * self.gp))

    def grad_inf(self):
        return max(float(np.max(np.abs(self.gg))), float(np.max(np.abs(self.gp))))

    def solve(self, mu):
        """(g (G,), p (V, 6)) solving (J^T J + mu I) v = J^T r, the poses eliminated
        by their Schur complement (exact, as bundle adjusters do)."""
        Vi = np.linalg.inv(self.Vb + mu * np.eye(6))
        WVi = self.W @ Vi  # (V, G, 6)
        S = self.U + mu * np.eye(len(self.gg)) - np.einsum("vij,vkj->ik", WVi, self.W)
        rhs = self.gg - np.einsum("vij,vj->i", WVi, self.gp)
        dg = np.linalg.solve(S, rhs)  # (N + 6) square: LU, no thread pool
        dp = np.einsum("vij,vj->vi", Vi, self.gp - np.einsum("vji,j->vi", self.W, dg))
        return dg, dp


def levenberg_marquardt(fun, z0, maxiter, normal=Normal):
    """Minimise |r(z)|^2 / 2 from z0 = (g (G,), p (V, 6)); fun(g, p) -> (r (m,), Jg, Jp)
    as residuals.residuals gives them, fun(g, p, False) -> r. Returns ((g, p), iterations).
    normal : the normal equations' class (Normal, or one whose products suit a larger G).

    Madsen-Nielsen damping (mu scaled by max(1/3, 1 - (2 rho - 1)^3) on a good
    step, by a doubling factor on a bad one); stops when |J^T r|_inf <= GTOL or
    |step| <= XTOL (|z| - XTOL), as jaxopt's "madsen-nielsen" criterion, or, before
    that, when the Newton decrement g^T (J^T J)^-1 g / 2 falls below RTOL times the loss.
    """
    g, p = (np.array(a, np.float64) for a in z0)
    r, *J = fun(g, p)
    ne = normal(r, *J)
    mu, nu = DAMPING * ne.max_diagonal(), 2.0
    loss = 0.5 * float(r @ r)
    dec = ne.decrement()  # changes only with ne: once per accepted step
    it = 0
    while it < maxiter and dec > RTOL * loss:
        vg, vp = ne.solve(mu)
        dg, dp = -vg, -vp
        r_new = fun(g + dg, p + dp, False)
        loss_new = 0.5 * float(r_new @ r_new)
        pred = float(dg @ (mu * dg - ne.gg) + np.sum(dp * (mu * dp - ne.gp)))
        gain = (loss - loss_new) / (0.5 * pred)
        if gain > 0.0:
            g, p = g + dg, p + dp
            r, *J = fun(g, p)
            ne, loss = normal(r, *J), 0.5 * float(r @ r)
            dec = ne.decrement()
            mu *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
            nu = 2.0
        else:
            mu, nu = min(mu * nu, FACTOR_MAX), min(2.0 * nu, FACTOR_MAX)
        it += 1
        step = np.sqrt(dg @ dg + np.sum(dp * dp))
        if ne.grad_inf() <= GTOL or step <= XTOL * (np.sqrt(g @ g + np.sum(p * p)) - XTOL):
            break
    return (g, p), it


def solve(x0, P, q, weights, order, free, extent, rho_bracket, maxiter=100, bow=None):
    """LM from x0 over the unknowns where free (bool, like x0) is set; returns (x, iterations).

    P (N, 3) board points, m; q (V, N, 2) px, NaN = unobserved; weights (V, N);
    bow (V, 2) or None: the warp terms that bend each view (residuals.view_basis).
    Columns are scaled to unit norm at x0 so that the damping (mu I) acts evenly
    on coefficients whose sizes differ by 1e12 (a0 vs a4); fixed unknowns get a
    zero scale.
    """
    V = q.shape[0]
    qz, sqrt_w = _prepare(q, weights)
    x0 = np.asarray(x0, np.float64)
    args = (P, qz, sqrt_w, order, V, extent, rho_bracket)
    r0, blocks0 = residuals(x0, *args, jacobian="lazy", bow=bow)
    Jg, Jp = blocks0()
    col = np.sqrt(join(np.sum(Jg * Jg, axis=(0, 1)), np.sum(Jp * Jp, axis=1), order))
    D = np.where(free & (col > 0), 1.0 / np.where(col > 0, col, 1.0), 0.0)
    Dg, Dp = split(D, order, V)
    # the last point evaluated: an accepted trial point's Jacobian reuses its residuals'
    # work, and the LM's start (z = 0: x = x0 exactly) the column scaling's
    last = {"x": x0, "r": r0, "blocks": blocks0}

    def fun(zg, zp, jacobian=True):
        x = x0 + D * join(zg, zp, order)
        if np.array_equal(last["x"], x):
            r, blocks = last["r"], last["blocks"]
        else:
            r, blocks = residuals(x, *args, jacobian="lazy", bow=bow)
            last.update(x=x, r=r, blocks=blocks)
        if not jacobian:
            return r
        Jg, Jp = blocks()
        return r, Jg * Dg, Jp * Dp[:, None, :]

    (zg, zp), it = levenberg_marquardt(fun, split(np.zeros_like(x0), order, V), maxiter)
    return x0 + D * join(zg, zp, order), it


def covariance(x, P, q, weights, order, free, extent, rho_bracket, bow=None):
    """Covariance (n_free, n_free) of the free unknowns, sigma^2 (J^T W J)^-1 at the
    solution, with sigma^2 the observed residual variance per coordinate, and sigma^2
    (bow as for `solve`).

    It measures the sampling error of the parameters under the model; it says
    nothing about model error.
    """
    V = q.shape[0]
    qz, sqrt_w = _prepare(q, weights)
    r, Jg, Jp = residuals(np.asarray(x, np.float64), P, qz, sqrt_w, order, V, extent, rho_bracket, jacobian=True,
                          bow=bow)
    Fg, Fp = split(np.asarray(free, float), order, V)
    m = int(np.count_nonzero(sqrt_w)) * 2
    sigma2 = float(r @ r) / max(m - int(np.count_nonzero(free)), 1)
    col = np.sqrt(join(np.sum(Jg * Jg, axis=(0, 1)) * Fg, np.sum(Jp * Jp, axis=1) * Fp, order))
    col[col == 0] = 1.0
    Cg, Cp = split(col, order, V)
    ne = Normal(r, Jg * (Fg / Cg), Jp * (Fp / Cp)[:, None, :])
    # the inverse of the block matrix [[U, W], [W^T, blockdiag(Vb)]] through the Schur complement
    Vi = np.linalg.pinv(ne.Vb)
    T = Vi @ np.swapaxes(ne.W, 1, 2)  # (V, 6, G)
    Sp = np.linalg.pinv(ne.U - np.einsum("vij,vjk->ik", ne.W, T))
    gi, pi = split(np.arange(col.size), order, V)  # positions in x of the global unknowns and the poses
    pi = pi.ravel()
    cov = np.zeros((col.size, col.size))
    cov[np.ix_(gi, gi)] = Sp
    cross = -np.einsum("gh,vih->gvi", Sp, T).reshape(len(gi), 6 * V)
    cov[np.ix_(gi, pi)], cov[np.ix_(pi, gi)] = cross, cross.T
    pp = np.einsum("vig,gh,wjh->viwj", T, Sp, T)
    pp[np.arange(V), :, np.arange(V), :] += Vi
    cov[np.ix_(pi, pi)] = pp.reshape(6 * V, 6 * V)
    cov = cov / np.outer(col, col) * sigma2
    return cov[np.ix_(free, free)], sigma2
