"""Consistency and accuracy metrics for SLAM runs (numpy).

Poses are (x_m, y_m, heading_rad) in the world frame; heading differences are wrapped.
The trajectory error is absolute and WITHOUT alignment: the start pose is known exactly
(P0 ~ 0, the world frame is defined by it), so any offset is the filter's error. None of
these measure the landmark-association or camera-model errors of a real image sequence.
"""

import numpy as np
from scipy.stats import chi2

from .motion import wrap


def pose_error(est, true):
    """est - true (..., 3) with the heading wrapped."""
    e = np.asarray(est, float) - np.asarray(true, float)
    e[..., 2] = np.asarray(wrap(e[..., 2]))
    return e


def nees(est, true, P):
    """Pose NEES (...,): e^T P^-1 e, e (..., 3) heading wrapped, P (..., 3, 3); 3 dof."""
    e = pose_error(est, true)
    return np.einsum("...i,...i->...", e, np.linalg.solve(P, e[..., None])[..., 0])


def nis(nu, S):
    """nu^T S^-1 nu for an innovation (m,) wrapped where angular, S (m, m)."""
    nu = np.asarray(nu, float)
    return float(nu @ np.linalg.solve(S, nu))


def average_bounds(runs, dof, p=0.95):
    """Two-sided p bounds of the average of `runs` independent chi-square(dof) values:
    chi2.ppf([(1-p)/2, (1+p)/2], runs*dof) / runs."""
    q = (1 - p) / 2
    return tuple(float(v) for v in chi2.ppf([q, 1 - q], runs * dof) / runs)


def anees(nees_runs):
    """Per-step Monte Carlo average over runs: (M, N) -> (N,)."""
    return np.mean(nees_runs, axis=0)


def anis(nis_list, dof_list):
    """Pooled NIS over all updates of all runs (innovations of a consistent filter are white
    in time and independent across runs, so sum(NIS) ~ chi2(sum(dof))): returns
    (mean NIS per update, (lo, hi) 95% bounds of that mean, mean dof)."""
    v, d = np.asarray(nis_list, float), np.asarray(dof_list, int)
    ok = d > 0
    v, d = v[ok], d[ok]
    if not len(v):
        return float("nan"), (float("nan"), float("nan")), 0.0
    lo, hi = chi2.ppf([0.025, 0.975], d.sum()) / len(v)
    return float(v.mean()), (float(lo), float(hi)), float(d.mean())


def position_errors(est, true):
    """Euclidean position error (...,), m."""
    e = np.asarray(est, float)[..., :2] - np.asarray(true, float)[..., :2]
    return np.hypot(e[..., 0], e[..., 1])


def position_rmse(est, true):
    """RMS over everything given of the Euclidean position error, m."""
    return float(np.sqrt(np.mean(position_errors(est, true) ** 2)))


def heading_rmse(est, true):
    """RMS heading error, rad (wrapped)."""
    return float(np.sqrt(np.mean(pose_error(est, true)[..., 2] ** 2)))


def ate(est, true):
    """Absolute trajectory error of each run (M, N, 3) -> (M,): the RMS position error along it,
    m, with no alignment (the start pose is known)."""
    return np.sqrt(np.mean(position_errors(est, true) ** 2, axis=-1))


def map_det(log):
    """det(P_map) per step from a Slam.log_arrays() dict (nan before the first landmark)."""
    return np.asarray(log["map_det"], float)
