"""Unscented Kalman filter SLAM with the same state layout and calls as ekf.py.

The unscented transform runs on the MARGINAL of the components a model reads (predict:
pose and controls, 5 dims; update: pose and the observed landmarks, 3 + 2k dims); the
rest of the state gets its cross-covariance by the Gaussian linear regression on them,
Cov(rest, y) = P_rest,a P_aa^-1 Cov(a, y). For a Gaussian prior this is what the full-state
transform gives, at O(n^2) instead of O((2n+1) n^2) per step.

Sigma points: van der Merwe's scaled set with alpha = 1, beta = 2 and kappa = 3 - d
(Julier's choice: the points at +-sqrt(3) sigma match a Gaussian's fourth moment along
each axis) as long as the covariance weights stay >= 0, i.e. d <= 9 (predict and
augment, d = 5: W0_mean = -2/3, W0_cov = 4/3); for larger d the spread that keeps
W0_cov = 0 (d + lambda = d / 3). Why not the common alpha = 1e-3: it makes W0 ~ -1e6,
cancels in float and collapses the UKF into a central-difference EKF; why not kappa = 0:
+-sqrt(d) sigma overstates the spread of tan(steer) at a 15-degree steering sigma (the
innovations came out ~15 % smaller than predicted). beta = 2 is optimal for a Gaussian.

Angles: means of angle components are circular means atan2(sum W sin, sum W cos);
residuals of angle components are wrapped.

Augmentation: the unscented transform of the inverse observation over (pose, z), 5 dims,
then the same regression for the rest of the map.
"""

from functools import lru_cache

import numpy as np

from .._jax import jax, jnp
from ..errors import CalibkitError
from . import observe
from .ekf import symmetrised, block_diag, kalman_update, landmark_cols
from .motion import MODELS as MOTIONS, wrap

ALPHA, BETA = 1.0, 2.0


def kappa_for(d, beta=BETA):
    """kappa = 3 - d while W0_cov >= 0, else the kappa giving W0_cov = 0 (alpha = 1)."""
    return max(3.0 - d, -beta / (1.0 + beta) * d)


def weights(d, alpha=ALPHA, beta=BETA, kappa=None):
    """Mean and covariance weights (2d+1,) and the spread factor sqrt(d + lambda)."""
    kappa = kappa_for(d, beta) if kappa is None else kappa
    lam = alpha ** 2 * (d + kappa) - d
    wm = np.full(2 * d + 1, 0.5 / (d + lam))
    wc = wm.copy()
    wm[0] = lam / (d + lam)
    wc[0] = wm[0] + 1 - alpha ** 2 + beta
    return wm, wc, np.sqrt(d + lam)


def _unscented(fn, a, Pa, ang_out, wm, wc, gamma):
    """y = fn(a) through sigma points: returns (mean (m,), Cov(y) (m, m), Cov(a, y) (d, m))."""
    L = jnp.linalg.cholesky(Pa)
    d = a.shape[0]
    da = jnp.concatenate([jnp.zeros((1, d)), gamma * L.T, -gamma * L.T])  # sigma offsets (2d+1, d)
    ys = jax.vmap(fn)(a[None, :] + da)
    lin = jnp.sum(wm[:, None] * ys, axis=0)
    circ = jnp.arctan2(jnp.sum(wm[:, None] * jnp.sin(ys), 0), jnp.sum(wm[:, None] * jnp.cos(ys), 0))
    mean = jnp.where(ang_out, circ, lin)
    dy = ys - mean[None, :]
    dy = jnp.where(ang_out[None, :], wrap(dy), dy)
    return mean, (wc[:, None] * dy).T @ dy, (wc[:, None] * da).T @ dy


@lru_cache(maxsize=None)
def _predict_ut(name):
    """jit'd (a (5,), Pa (5, 5), ts_s, geometry): ts_s is traced, so irregular periods
    do not compile one program per period."""
    f = MOTIONS[name]
    d = 5
    wm, wc, g = weights(d)
    ang = jnp.array([False, False, True])
    return jax.jit(lambda a, Pa, ts_s, geometry: _unscented(lambda s: f(s[:3], s[3:], ts_s, geometry), a, Pa, ang,
                                                            wm, wc, g))


@lru_cache(maxsize=None)
def _update_ut(obs, k):
    h, _, angles = observe.MODELS[obs]
    wm, wc, g = weights(3 + 2 * k)
    ang = jnp.array(list(angles) * k)

    def fn(s):
        return jax.vmap(h, in_axes=(None, 0))(s[:3], s[3:].reshape(k, 2)).ravel()
    return jax.jit(lambda a, Pa: _unscented(fn, a, Pa, ang, wm, wc, g))


@lru_cache(maxsize=None)
def _augment_ut(obs):
    g_inv = observe.MODELS[obs][1]
    wm, wc, g = weights(5)
    return jax.jit(lambda a, Pa: _unscented(lambda s: g_inv(s[:3], s[3:]), a, Pa, jnp.array([False, False]),
                                            wm, wc, g))


def _regress(P, cols, Pa, Cay):
    """Cov(x, y) (n, m) for all of x from Cov(a, y) (d, m) of its components `cols`."""
    return P[:, cols] @ np.linalg.solve(Pa, Cay)


def predict(x, P, u, Qu, motion, ts_s, geometry, Qx=None):
    """As ekf.predict, by the unscented transform over (pose, u)."""
    if motion not in MOTIONS:
        raise CalibkitError(f"motion model {motion!r}: expected one of {', '.join(MOTIONS)}")
    a = np.concatenate([x[:3], np.asarray(u, float)])
    Pa = np.zeros((5, 5))
    Pa[:3, :3] = P[:3, :3]
    Pa[3:, 3:] = Qu
    mean, Pyy, Cay = (np.asarray(v) for v in _predict_ut(motion)(jnp.asarray(a), jnp.asarray(Pa),
                                                                                 float(ts_s), float(geometry)))
    C = _regress(P, np.arange(3), P[:3, :3], Cay[:3])  # Cov(x_old, pose_new) (n, 3)
    x, P = x.copy(), P.copy()
    x[:3] = mean
    P[3:, :3] = C[3:]
    P[:3, 3:] = C[3:].T
    P[:3, :3] = Pyy + (0 if Qx is None else Qx)
    return x, symmetrised(P)


def update(x, P, z, R, slots, obs):
    """As ekf.update, by the unscented transform over (pose, observed landmarks)."""
    slots = np.asarray(slots, int)
    if len(set(slots.tolist())) != len(slots):
        raise CalibkitError("one landmark paired with two measurements in one update")
    cols = landmark_cols(slots)
    Pa = P[np.ix_(cols, cols)]
    zhat, Pzz, Caz = (np.asarray(v) for v in _update_ut(obs, len(slots))(jnp.asarray(x[cols]), jnp.asarray(Pa)))
    nu = observe.residual(np.asarray(z, float).ravel(), zhat, observe.MODELS[obs][2] * len(slots))
    PHt = _regress(P, cols, Pa, Caz)
    x, P, nis = kalman_update(x, P, nu, PHt, symmetrised(Pzz + block_diag(R)))
    return x, P, nis, 2 * len(slots)


def augment(x, P, z, R, obs):
    """As ekf.augment, by the unscented transform of the inverse observation over (pose, z)."""
    a = np.concatenate([x[:3], np.asarray(z, float)])
    Pa = np.zeros((5, 5))
    Pa[:3, :3] = P[:3, :3]
    Pa[3:, 3:] = R
    lm, Pll, Cal = (np.asarray(v) for v in _augment_ut(obs)(jnp.asarray(a), jnp.asarray(Pa)))
    Pl = _regress(P, np.arange(3), P[:3, :3], Cal[:3]).T  # (2, n)
    n = len(x)
    Pn = np.zeros((n + 2, n + 2))
    Pn[:n, :n] = P
    Pn[n:, :n] = Pl
    Pn[:n, n:] = Pl.T
    Pn[n:, n:] = Pll
    return np.concatenate([x, lm]), symmetrised(Pn)
