"""The trusted region of a calibration (lens.trusted): the directions where the model is
supported by the corners it was fitted to.

In each azimuth sector (lens.trusted's phi sectors) a direction is trusted when

1. it is within the corners' coverage: its off-axis angle theta is at most the largest
   theta of an inlier corner in that sector plus a margin, and at least the smallest
   theta of any inlier corner minus the margin (a catadioptric lens's blind centre;
   when that lower limit is within one margin of the axis the axis is covered: it is
   surrounded by corners). The margin is the data's own scale: half the median angle
   between neighbouring corners of the board, over every view (a direction within it is
   nearer the outermost observed corner than an unobserved next row of corners would be).
2. its projection uncertainty (calibration.uncertainty's quantity: the Euclidean 1-sigma,
   px, of world2cam of the ray fixed in the camera frame under cov_intrinsics) is below
   threshold_px, and it projects inside the image;

and it belongs to the run of such directions, outward from the smallest trusted theta,
that holds at three azimuths of the sector (its two edges and its middle).

This is mrcal's valid-intrinsics idea (mrcal-calibrate-cameras: projection uncertainty
below a threshold, with observations in the region) in angles rather than image bins, so
that the region's figures are off-axis angles. The uncertainty here includes the part a
common rotation of the camera frame would absorb (benchmarks/uncertainty_mc.py: 1.5-2.5x
larger than after that rotation), so it errs on the safe side.

It runs in numpy (the analytic Jacobian of calibration.residuals): a calibration does not
import jax.
"""

import math

import numpy as np

from ..lens import trusted
from ..lens.gauge import n_intrinsics
from . import residuals

DEFAULT_THRESHOLD_PX = 1.0
DEFAULT_SECTORS = 36
THETA_STEP = math.radians(0.25)  # the walk outward along a sector; well below any margin


def projection_sigma(model, cov_intrinsics, rays):
    """(N,) 1-sigma Euclidean pixel uncertainty sqrt(trace(J C J^T)) of the exact world2cam
    of rays (N, 3) (camera frame, fixed), J its derivative in the intrinsics (a0, a2..aN, cx,
    cy, c, e; d = e): calibration.uncertainty.projection_sigma in numpy, without jax."""
    from ..lens import derived
    order = model.order
    ni = n_intrinsics(order)
    v = np.asarray(rays, np.float64)
    n = np.hypot(v[:, 0], v[:, 1])
    theta = np.arctan2(n, v[:, 2])
    az = np.where((n > 0)[:, None], v[:, :2] / np.where(n > 0, n, 1.0)[:, None], 0.0)
    # the same root and partials as the refinement's Jacobian (calibration.residuals)
    rho, _, drho_da = residuals._rho_and_partials(model.params, order, theta, model.rho_max)
    A, _ = derived.affine(model.params, order)
    s = az * rho[:, None]
    J = np.zeros((len(v), 2, ni))
    J[:, :, :order] = (az @ A.T)[:, :, None] * drho_da[:, None, :]
    J[:, 0, order] = 1.0          # cx
    J[:, 1, order + 1] = 1.0      # cy
    J[:, 1, order + 2] = s[:, 1]  # c
    J[:, 0, order + 3] = s[:, 1]  # e (qx = sx + e sy)
    J[:, 1, order + 3] = s[:, 0]  # d = e (qy = d sx + c sy)
    C = np.einsum("nij,jk,nlk->nil", J, np.asarray(cov_intrinsics, np.float64), J)
    return np.sqrt(np.maximum(np.trace(C, axis1=1, axis2=2), 0.0))


def corner_spacing(model, observed, inlier, cols):
    """Median angle, rad, between the rays of neighbouring inlier corners (along rows and
    columns of a board of `cols` inner corners per row) over every view: observed (V, N, 2) px."""
    V, N, _ = observed.shape
    q = np.where(inlier[..., None], observed, np.nan).reshape(-1, 2)
    from ..lens import derived
    v = derived.cam2world(model.params, model.order, np.nan_to_num(q, nan=0.0), model.rho_max)[0]
    v[~np.isfinite(q).all(axis=1)] = np.nan
    v = v.reshape(V, N, 3)
    k = np.arange(N)
    pairs = [(k[(k % cols) < cols - 1], 1), (k[k + cols < N], cols)]
    angles = []
    for a, step in pairs:
        dot = np.sum(v[:, a] * v[:, a + step], axis=-1)
        angles.append(np.arccos(np.clip(dot[np.isfinite(dot)], -1.0, 1.0)))
    angles = np.concatenate(angles)
    return float(np.median(angles)) if angles.size else 0.0


def coverage_limits(model, observed, inlier, margin, n_sectors):
    """(theta_lo (n,), theta_hi (n,)) rad: the corners' coverage per azimuth sector widened
    by margin (rad), clipped to [0, model.theta_max]; NaN for a sector with no corner."""
    from ..lens import derived
    q = observed[inlier]
    v, ok = derived.cam2world(model.params, model.order, q, model.rho_max)
    theta, phi = trusted.ray_angles(v[ok])
    k = trusted.sector_of(phi, n_sectors)
    hi = np.full(n_sectors, np.nan)
    np.fmax.at(hi, k, theta)
    lo_all = float(theta.min()) - margin if theta.size else 0.0
    lo_all = 0.0 if lo_all <= margin else lo_all  # the axis is surrounded by corners
    hi = np.minimum(hi + margin, model.theta_max)
    lo = np.where(np.isfinite(hi), min(lo_all, model.theta_max), np.nan)
    return lo, np.where(lo <= hi, hi, np.nan)


def uncertainty_limits(model, cov_intrinsics, lo, hi, threshold_px, step=THETA_STEP):
    """(theta_lo, theta_hi) (n,) rad: within each sector's [lo, hi], the run of angles,
    from the first whose rays (at the sector's edges and middle) project inside the image
    with uncertainty <= threshold_px, outward while they do. NaN where none does."""
    n = len(hi)
    out_lo, out_hi = np.full(n, np.nan), np.full(n, np.nan)
    grids, rays, owner = [], [], []
    for k in np.nonzero(np.isfinite(hi))[0]:
        t = np.append(np.arange(lo[k], hi[k], step), hi[k])
        phi = (k + np.array([1e-6, 0.5, 1 - 1e-6])) * (2 * np.pi / n)
        T, P = np.meshgrid(t, phi, indexing="ij")  # (len(t), 3)
        rays.append(np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3))
        grids.append(t)
        owner.append(k)
    if not rays:
        return out_lo, out_hi
    v = np.concatenate(rays)
    from ..lens import derived
    q, valid = derived.world2cam(model.params, model.order, v, model.rho_max, model.theta_max)
    good = valid & trusted.in_image(q, model.image_size)
    sigma = np.full(len(v), np.inf)
    if good.any():
        sigma[good] = projection_sigma(model, cov_intrinsics, v[good])
    good &= sigma <= threshold_px
    at = 0
    for k, t in zip(owner, grids):
        g = good[at:at + 3 * len(t)].reshape(len(t), 3).all(axis=1)
        at += 3 * len(t)
        if not g.any():
            continue
        i0 = int(np.argmax(g))
        bad = np.nonzero(~g[i0:])[0]
        i1 = i0 + (int(bad[0]) - 1 if bad.size else len(t) - 1 - i0)
        out_lo[k], out_hi[k] = t[i0], t[i1]
    return out_lo, out_hi


def trusted_region(model, cov_intrinsics, observed, inlier, cols, threshold_px=DEFAULT_THRESHOLD_PX,
                   n_sectors=DEFAULT_SECTORS):
    """The lens.trusted.TrustedRegion of a calibration: model (CameraModel), cov_intrinsics
    (n, n) or None, observed (V, N, 2) px and inlier (V, N) its corners, cols the board's inner
    corners per row. Without a covariance only the coverage limits it (the method says so)."""
    observed = np.asarray(observed, np.float64)
    inlier = np.asarray(inlier, bool) & np.isfinite(observed[..., 0])
    margin = 0.5 * corner_spacing(model, observed, inlier, cols)
    lo, hi = coverage_limits(model, observed, inlier, margin, n_sectors)
    coverage = (f"within the inlier corners' off-axis angles per {360 / n_sectors:g} deg azimuth sector "
                f"+- {math.degrees(margin):.2f} deg (half the median angle between neighbouring corners)")
    if cov_intrinsics is None:
        method = coverage + "; no covariance: projection uncertainty not tested"
        hi = np.where(np.isfinite(hi), hi, np.nan)
    else:
        lo, hi = uncertainty_limits(model, cov_intrinsics, lo, hi, threshold_px)
        method = (f"projection uncertainty (Euclidean 1 sigma, rays fixed in the camera frame) <= {threshold_px:g} px, "
                  f"inside the image, and {coverage}")
    return trusted.make_region(model, lo, hi, threshold_px, margin, method)


def calibration_region(cal, cols, threshold_px=DEFAULT_THRESHOLD_PX, n_sectors=DEFAULT_SECTORS):
    """trusted_region of a calibration.pipeline.Calibration."""
    return trusted_region(cal.model, cal.cov_intrinsics, cal.observed, cal.inlier, cols, threshold_px, n_sectors)
