"""Extended Kalman filter SLAM on numpy arrays: predict, stacked update, augmentation.

State x (n,) = [x_m, y_m, heading_rad, l1x, l1y, l2x, l2y, ...] in the SLAM world frame
(motion.py), covariance P (n, n). Landmark slot s occupies x[3 + 2s : 5 + 2s]. All
Jacobians are jax autodiff (jax.jacfwd) of the models in motion.py / observe.py, jit'd
once per model (their shapes do not depend on the map size); the dense algebra on P is
numpy and only touches the columns the models read, so a step is O(n^2), not O(n^3).
"""

from functools import lru_cache

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from .._jax import jax, jnp
from ..errors import CalibkitError
from . import observe
from .motion import MODELS as MOTIONS, wrap


@lru_cache(maxsize=None)
def motion_jacobians(name):
    """jit'd (pose (3,), u (2,), ts_s, geometry) -> (pose' (3,), F = d pose'/d pose (3, 3), G = d pose'/d u (3, 2))."""
    if name not in MOTIONS:
        raise CalibkitError(f"motion model {name!r}: expected one of {', '.join(MOTIONS)}")
    f = MOTIONS[name]
    return jax.jit(lambda p, u, ts, g: (f(p, u, ts, g), jax.jacfwd(f, 0)(p, u, ts, g), jax.jacfwd(f, 1)(p, u, ts, g)))


def symmetrised(P):
    """(P + P^T) / 2: a covariance kept symmetric against round-off in the updates."""
    return 0.5 * (P + P.T)


def landmark_cols(slots):
    """State indices [0, 1, 2, 3+2s, 4+2s, ...] of the pose and landmark slots (k,)."""
    s = np.asarray(slots, int)
    return np.concatenate([np.arange(3), (3 + 2 * s[:, None] + np.arange(2)).ravel()])


def predict(x, P, u, Qu, motion, ts_s, geometry, Qx=None):
    """One motion step. u (2,) the odometry's controls, Qu (2, 2) their noise covariance,
    Qx (3, 3) optional additive pose noise. Returns new (x, P); the inputs are not modified."""
    f, F, G = (np.asarray(a) for a in motion_jacobians(motion)(jnp.asarray(x[:3]), jnp.asarray(u, float),
                                                                ts_s, geometry))
    x, P = x.copy(), P.copy()
    x[:3] = f
    P[:3, 3:] = F @ P[:3, 3:]
    P[3:, :3] = P[:3, 3:].T
    P[:3, :3] = F @ P[:3, :3] @ F.T + G @ Qu @ G.T + (0 if Qx is None else Qx)
    return x, symmetrised(P)


def observation_jacobian(x, slots, obs):
    """Predicted measurements h (k, 2) of landmark slots (k,) and the compact stacked Jacobian
    Hc (2k, 3+2k) over the columns landmark_cols(slots)."""
    slots = np.asarray(slots, int)
    k = len(slots)
    lms = x[3:].reshape(-1, 2)[slots]
    h, Hp, Hl = (np.asarray(a) for a in observe.jacobians(obs)(jnp.asarray(x[:3]), jnp.asarray(lms)))
    Hc = np.zeros((2 * k, 3 + 2 * k))
    for i in range(k):
        Hc[2 * i:2 * i + 2, :3] = Hp[i]
        Hc[2 * i:2 * i + 2, 3 + 2 * i:5 + 2 * i] = Hl[i]
    return h, Hc


def block_diag(R):
    """(k, 2, 2) -> (2k, 2k)."""
    k = len(R)
    out = np.zeros((2 * k, 2 * k))
    for i in range(k):
        out[2 * i:2 * i + 2, 2 * i:2 * i + 2] = R[i]
    return out


def kalman_update(x, P, nu, PHt, S):
    """The common Kalman step from an innovation nu (m,), the cross-covariance
    PHt = Cov(x, z) (n, m) and S (m, m). Returns (x, P, nis)."""
    try:
        c = cho_factor(S)
    except np.linalg.LinAlgError:
        raise CalibkitError("innovation covariance is not positive definite (a degenerate measurement)") from None
    Kt = cho_solve(c, PHt.T)  # K^T = S^-1 (P H^T)^T
    x = x + Kt.T @ nu
    x[2] = float(wrap(x[2]))
    P = symmetrised(P - PHt @ Kt)
    return x, P, float(nu @ cho_solve(c, nu))


def update(x, P, z, R, slots, obs):
    """Fuse k measurements at once: z (k, 2), R (k, 2, 2) of landmark slots (k,) (distinct).
    Returns (x, P, nis, dof) with nis the joint normalised innovation squared, dof = 2k."""
    slots = np.asarray(slots, int)
    if len(set(slots.tolist())) != len(slots):
        raise CalibkitError("one landmark paired with two measurements in one update")
    h, Hc = observation_jacobian(x, slots, obs)
    cols = landmark_cols(slots)
    nu = observe.residual(z, h, observe.MODELS[obs][2]).ravel()
    PHt = P[:, cols] @ Hc.T
    S = symmetrised(Hc @ PHt[cols] + block_diag(R))
    x, P, nis = kalman_update(x, P, nu, PHt, S)
    return x, P, nis, 2 * len(slots)


def augment(x, P, z, R, obs):
    """Add a landmark first measured as z (2,) with noise R (2, 2): l = g(pose, z) with the full
    cross-covariance P_ll = Gx Pxx Gx^T + Gz R Gz^T, P_l. = Gx P_x. (g the inverse observation).
    Returns (x (n+2,), P (n+2, n+2))."""
    lm, Gx, Gz = (np.asarray(a) for a in observe.inverse_jacobians(obs)(jnp.asarray(x[:3]), jnp.asarray(z, float)))
    n = len(x)
    Pl = Gx @ P[:3, :]
    Pn = np.zeros((n + 2, n + 2))
    Pn[:n, :n] = P
    Pn[n:, :n] = Pl
    Pn[:n, n:] = Pl.T
    Pn[n:, n:] = Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T
    return np.concatenate([x, lm]), symmetrised(Pn)
