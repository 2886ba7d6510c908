"""The sensor-field stage: an OCam calibration refined jointly with a smooth displacement of its
pixels (lens.field), for lenses the OCam model alone cannot follow.

The unknowns are the OCam refinement's (calibration.residuals) with the field's coefficients
among the global ones::

    globals = [a0, a2..aN, cx, cy, c, e | fx (K), fy (K) | warp_x, warp_y],  poses (V, 6)

K = nx ny. A corner's pixel is q = q0 + f(q0), q0 the OCam pixel residuals.project gives; the
Jacobian is exact: d q / d (intrinsics, pose, warp) = (I + d f / d q0) d q0 / d (...), d q / d f =
the B-spline basis at q0 (lens.field.design). The OCam stage's Levenberg-Marquardt
(calibration.refine.levenberg_marquardt: the poses eliminated by their Schur complement, columns
scaled to unit norm) minimises

    sum over corners  w |q - q_observed|^2  +  RIDGE sum |coefficient|^2

The ridge's rows ride as extra views without a pose of their own. It decides only where no
corner does: a coefficient far from every corner (the blind centre of a catadioptric image, the
image's corners) goes to 0, and the field does not trade what the OCam part already holds (a
shift is also the centre, a linear field also the affine) beyond what the corners ask for. At
RIDGE = 1e-3 a 1 px coefficient costs what a 0.03 px residual does, far below any detector's noise.
The OCam part is refined with the field (holding it at the OCam stage's values, as mrcal holds a
splined model's core, measured worse: opencv-omnidir 0.208 px against 0.180 at 18x15, the
decentred render 0.315 against 0.255).

A corner whose off-axis angle lies beyond the valid region of the OCam part has no projection
(world2cam's root is held at the region's edge) and is left out of each fit; `beyond_valid` counts
them, and the calibration warns: the polynomial carries the radial profile and no field reaches
past it (a higher --order does).

Outliers: corners the OCam model could not follow are judged again by the model that can. The
fit starts from every observed corner, Huber-weighted (HUBER_ROUNDS, as the OCam stage's robust
refinement), then the OCam stage's gate (pipeline.OUTLIER_SIGMAS, OUTLIER_FLOOR_PX) is applied to
the field model's residuals and the fit repeated on the corners it keeps, until they stop changing.
"""

import math
import time
from dataclasses import replace

import numpy as np

from ..boards import board_points
from ..errors import CalibkitError
from ..errorstats import robust_sigma
from ..lens import field, gauge, layout
from ..lens.model import image_rho, make_model
from . import refine, residuals

RIDGE = 1e-3
MAX_ITERATIONS = 100    # measured: opencv-omnidir's 16x12 field converges in 5-15 per fit
HUBER_ROUNDS = 3        # as the OCam stage's robust refinement (calibration.pipeline)
MAX_GATE_ROUNDS = 4     # the gate again until the corners it keeps stop changing (measured: 1-2)


class _WideNormal(refine.Normal):
    """refine.Normal for hundreds of global unknowns: the Schur complement's sums over the views
    as matrix products (einsum's loops took 5 of 9 s on opencv-omnidir's 16x12 field)."""

    def solve(self, mu):
        Vi = np.linalg.inv(self.Vb + mu * np.eye(6))
        WVi = self.W @ Vi  # (V, G, 6)
        G = len(self.gg)
        flat_WVi = np.swapaxes(WVi, 0, 1).reshape(G, -1)  # (G, V 6)
        flat_W = np.swapaxes(self.W, 0, 1).reshape(G, -1)
        S = self.U + mu * np.eye(G) - flat_WVi @ flat_W.T
        rhs = self.gg - flat_WVi @ self.gp.ravel()
        dg = np.linalg.solve(S, rhs)
        dp = (Vi @ (self.gp - np.swapaxes(self.W, 1, 2) @ dg)[..., None])[..., 0]
        return dg, dp


class _Problem:
    """The field model's residuals and Jacobian blocks over fixed data: globals g (G,) and
    poses p (V, 6) as the module docstring orders them."""

    def __init__(self, cal, board, shape):
        m = cal.model
        self.order, self.size, self.shape = m.order, m.image_size, tuple(int(v) for v in shape)
        self.K = self.shape[0] * self.shape[1]
        self.ni = layout.n_intrinsics(self.order)
        self.P = board_points(board)
        self.extent = np.ptp(self.P[:, :2], axis=0)
        self.q = cal.observed
        self.V, self.N = self.q.shape[:2]
        self.bow = cal.bow
        ocam = layout.ocam_part(m.params, self.order)
        self.rho_bracket = 1.05 * image_rho(ocam, self.order, self.size)
        warp = np.zeros(residuals.N_WARP) if cal.warp_m is None else np.asarray(cal.warp_m, np.float64)
        self.g0 = np.concatenate([gauge.reduced_params(ocam, self.order), np.zeros(2 * self.K), warp])
        self.p0 = np.column_stack([cal.rvecs, cal.tvecs])
        # the ridge's 2K rows as extra views of 2N rows each, padded with zero rows
        self.n_ridge_views = -(-2 * self.K // (2 * self.N))
        self.ridge_cols = self.ni + np.arange(2 * self.K)

    def coefficients(self, g):
        return g[self.ni:self.ni + 2 * self.K]

    def block(self, g):
        """The params tail of the field in g."""
        return field.block(self.shape, self.size, self.coefficients(g).reshape(2, *self.shape))

    def params(self, g):
        xi = g[:self.ni]
        return np.concatenate([np.asarray(gauge.full_params(xi, self.order)), self.block(g)])

    def predict(self, g, p, jacobian=False):
        """Pixels (V, N, 2); with jacobian also d q / d globals (V, N, 2, G) and / d pose (V, N, 2, 6)."""
        x = residuals.pack(g[:self.ni], p[:, :3], p[:, 3:], g[self.ni + 2 * self.K:])
        out = residuals.project(x, self.P, self.extent, self.order, self.V, self.rho_bracket, jacobian, self.bow)
        q0, (Jg0, Jp0) = out if jacobian else (out, (None, None))
        fb = self.block(g)
        flat = q0.reshape(-1, 2)
        q = field.forward(fb, flat).reshape(q0.shape)
        if not jacobian:
            return q
        M = flat.shape[0]
        Gm = field.gradient(fb, flat) + np.eye(2)  # (M, 2, 2)
        Jg = np.zeros((M, 2, self.ni + 2 * self.K + residuals.N_WARP))
        Jg0 = Jg0.reshape(M, 2, -1)
        Jg[..., :self.ni] = Gm @ Jg0[..., :self.ni]
        Jg[..., self.ni + 2 * self.K:] = Gm @ Jg0[..., self.ni:]
        D = field.design(fb, flat).toarray()
        Jg[:, 0, self.ni:self.ni + self.K] = D
        Jg[:, 1, self.ni + self.K:self.ni + 2 * self.K] = D
        Jp = Gm @ Jp0.reshape(M, 2, 6)
        return q, Jg.reshape(self.V, self.N, 2, -1), Jp.reshape(self.V, self.N, 2, 6)

    def inside(self, g, p):
        """(V, N) bool: the corners whose off-axis angle lies inside the valid region of the OCam
        part of g (lens.ocam_np.valid_region). Beyond it world2cam's root is held at the region's
        edge: such a corner has no projection to fit, and its Jacobian would be the clamp's."""
        from ..lens import ocam_np
        try:
            _, theta_max = ocam_np.valid_region(layout.ocam_part(self.params(g), self.order), self.order, self.size)
        except ValueError:
            return np.zeros(self.q.shape[:2], bool)
        X = residuals.camera_points(p, g[self.ni + 2 * self.K:], self.P, self.extent, self.bow)[0]
        return np.arctan2(np.hypot(X[..., 0], X[..., 1]), X[..., 2]) <= theta_max

    def residuals(self, g, p, sqrt_w, jacobian=True):
        """r (V + R, 2N) flattened: weighted pixel residuals, then the ridge rows (R extra views),
        with the Jacobian blocks (V + R, 2N, G), (V + R, 2N, 6) when asked."""
        qz = np.where(np.isfinite(self.q), self.q, 0.0)
        R, rows = self.n_ridge_views, 2 * self.N
        ridge = np.zeros(R * rows)
        ridge[:2 * self.K] = math.sqrt(RIDGE) * self.coefficients(g)
        out = self.predict(g, p, jacobian)
        pred = out[0] if jacobian else out
        r = np.concatenate([((pred - qz) * sqrt_w[..., None]).ravel(), ridge])
        if not jacobian:
            return r
        w = np.repeat(sqrt_w, 2, axis=1)[..., None]  # (V, 2N, 1)
        Jg = np.zeros((self.V + R, rows, out[1].shape[-1]))
        Jg[:self.V] = out[1].reshape(self.V, rows, -1) * w
        Jr = Jg[self.V:].reshape(R * rows, -1)
        Jr[np.arange(2 * self.K), self.ridge_cols] = math.sqrt(RIDGE)
        Jp = np.zeros((self.V + R, rows, 6))
        Jp[:self.V] = out[2].reshape(self.V, rows, 6) * w
        return r, Jg, Jp

    def fit(self, g, p, weights, fixed_warp):
        """LM from (g, p) with per-corner weights (V, N); returns (g, p, iterations)."""
        sqrt_w = np.sqrt(np.where(np.isfinite(self.q[..., 0]), weights, 0.0))
        R = self.n_ridge_views
        _, Jg, Jp = self.residuals(g, p, sqrt_w)
        cg = np.sqrt(np.sum(Jg * Jg, axis=(0, 1)))
        cp = np.sqrt(np.sum(Jp * Jp, axis=1))  # (V + R, 6): the ridge views' are 0, they never move
        Dg = np.where(cg > 0, 1.0 / np.where(cg > 0, cg, 1.0), 0.0)
        if fixed_warp:  # --no-warp: the bow stays at 0
            Dg[-residuals.N_WARP:] = 0.0
        Dp = np.where(cp > 0, 1.0 / np.where(cp > 0, cp, 1.0), 0.0)
        p_all = np.concatenate([p, np.zeros((R, 6))])

        def fun(zg, zp, jacobian=True):
            gg, pp = g + Dg * zg, (p_all + Dp * zp)[:self.V]
            if not jacobian:
                return self.residuals(gg, pp, sqrt_w, False)
            r, Jg, Jp = self.residuals(gg, pp, sqrt_w)
            return r, Jg * Dg, Jp * Dp[:, None, :]

        (zg, zp), it = refine.levenberg_marquardt(fun, (np.zeros_like(g), np.zeros_like(p_all)), MAX_ITERATIONS,
                                                  normal=_WideNormal)
        return g + Dg * zg, (p_all + Dp * zp)[:self.V], it

    def covariance(self, g, p, inlier, fixed_warp):
        """(cov (G', G') over the intrinsics and the field's coefficients, sigma^2 per coordinate):
        sigma^2 (J^T J)^-1 of every free unknown, the ridge included as the prior it is."""
        sqrt_w = inlier.astype(float)
        r, Jg, Jp = self.residuals(g, p, sqrt_w)
        G = Jg.shape[-1] - (residuals.N_WARP if fixed_warp else 0)
        J = np.zeros((Jg.shape[0] * Jg.shape[1], G + 6 * self.V))
        J[:, :G] = Jg.reshape(-1, Jg.shape[-1])[:, :G]
        for v in range(self.V):
            J[v * Jg.shape[1]:(v + 1) * Jg.shape[1], G + 6 * v:G + 6 * v + 6] = Jp[v]
        dof = max(2 * int(inlier.sum()) - J.shape[1], 1)
        sigma2 = float(r @ r) / dof
        try:
            cov = sigma2 * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            cov = np.full((J.shape[1],) * 2, np.nan)
        k = self.ni + 2 * self.K
        return cov[:k, :k], np.sqrt(np.maximum(np.diag(cov)[:k], 0.0)), sigma2


def refine_with_field(cal, board, shape, log=None):
    """The Calibration `cal` (an OCam one, from pipeline.solve) refitted as an ocamN-fieldNXxNY
    model: intrinsics, field, poses and bow jointly; the outlier gate applied again (module
    docstring). Returns a new Calibration; its cov_intrinsics covers the intrinsics and the field's
    coefficients (in the globals' order; calibration.uncertainty projects it), its stdev every
    parameter (a field header's 0)."""
    from .modelerror import residual_split
    from .pipeline import HUBER_SIGMAS, OUTLIER_FLOOR_PX, OUTLIER_SIGMAS, outlier_list
    t0 = time.perf_counter()
    say = log or (lambda s: None)
    pb = _Problem(cal, board, shape)
    nx, ny = pb.shape
    fixed_warp = cal.warp_m is None
    q = cal.observed
    observed = np.isfinite(q[..., 0])
    g, p, iters = pb.g0, pb.p0, 0

    inside = pb.inside(g, p)  # the corners inside the valid region at (g, p): updated with each fit

    def fit(weights, label):
        nonlocal g, p, iters, inside
        weights = np.where(inside, weights, 0.0)
        say(f"sensor field {nx}x{ny}: fitting {int(np.count_nonzero(weights))} corners ({label})")
        g, p, it = pb.fit(g, p, weights, fixed_warp)
        iters += it
        inside = pb.inside(g, p)
        res = pb.predict(g, p) - q
        return res, np.linalg.norm(res, axis=-1)

    # every observed corner, Huber-weighted as the OCam stage's (pipeline.HUBER_SIGMAS), sigma from
    # the residuals of the corners in play: the field reaches corners the OCam model could not
    weights = observed.astype(float)
    for k in range(HUBER_ROUNDS):
        res, e = fit(weights, f"Huber round {k + 1}")
        sigma = robust_sigma(res[observed], center=0.0)
        weights = np.where(observed, np.minimum(1.0, HUBER_SIGMAS * sigma / np.maximum(e, 1e-12)), 0.0)
    inlier = observed
    for k in range(MAX_GATE_ROUNDS):
        sigma = robust_sigma(res[inlier], center=0.0)  # first over every corner, then over the kept ones
        gate = max(OUTLIER_SIGMAS * sigma, OUTLIER_FLOOR_PX)
        new = observed & inside & (e <= gate)
        if k > 0 and np.array_equal(new, inlier):
            break
        inlier = new
        res, e = fit(inlier.astype(float), "inliers")
    beyond = int(np.count_nonzero(observed & ~inside))
    cov, sd, sigma2 = pb.covariance(g, p, inlier, fixed_warp)
    params = pb.params(g)
    stdev = np.concatenate([np.asarray(gauge.full_params(sd[:pb.ni], pb.order)), np.zeros(field.HEADER),
                            sd[pb.ni:]])
    try:
        model = make_model(layout.lensmodel_name(pb.order, pb.shape), params, pb.size, stdev=stdev,
                           provenance=cal.model.provenance)
    except ValueError as err:
        raise CalibkitError(f"the sensor-field refinement ended on an invalid lens ({err}); try a coarser "
                            "--field") from None
    say(f"sensor field {nx}x{ny}: RMS {np.sqrt(np.mean(e[inlier] ** 2)):.3f} px over {int(inlier.sum())} corners, "
        f"largest coefficient {field.largest(layout.field_block(params, pb.order)):.2f} px, {iters} LM iterations")
    warp = g[pb.ni + 2 * pb.K:]
    return replace(cal, model=model, rvecs=p[:, :3], tvecs=p[:, 3:], warp_m=None if fixed_warp else warp,
                   predicted=res + q, inlier=inlier, outliers=outlier_list(e, observed & ~inlier, cal.images),
                   sigma_px=math.sqrt(sigma2), iterations=cal.iterations + iters, cov_intrinsics=cov,
                   seconds=cal.seconds + time.perf_counter() - t0, beyond_valid=beyond,
                   model_error=residual_split(model, q, res + q, inlier, board.cols))
