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
2. its projection uncertainty is at most threshold_px (1 px by default; that it projects
   inside the image is the masks' test, lens.trusted.trusted_pixels). The uncertainty is the Euclidean 1-sigma, px, of world2cam under
   cov_intrinsics after the small rotation of the camera frame that best aligns the model
   over the corners (rotation_compensated_sigma): a rotation that the poses estimated with
   the model absorb, as mrcal's projection_uncertainty removes it; the report's map
   (calibration.uncertainty) keeps the rays fixed and is 1.5-2.5x larger;

and it belongs to the run of such directions, outward from the smallest trusted theta,
that holds at three azimuths of the sector (its two edges and its middle);

3. its sector's model error, measured by the residuals, is at most threshold_px: the
   systematic part of the inlier residuals there (calibration.modelerror: what neighbouring
   corners share). The uncertainty above is sampling error only and stays small where the
   model is wrong among the corners themselves (a decentred catadioptric camera the
   radially symmetric model cannot follow); there the residuals show it, and a sector whose
   corners the model misses by more than the stated accuracy is not trusted, and when the
   whole fit's systematic residual exceeds it, no direction is.

This is mrcal's valid-intrinsics idea (mrcal-calibrate-cameras: projection uncertainty
below a threshold, with observations in the region) in angles rather than image bins, so
that the region's figures are off-axis angles. The uncertainty is sampling error only: the
coverage rule is what stops the region where the polynomial is extrapolated, where a lens
the polynomial does not follow goes wrong with no sign in the uncertainty
(benchmarks/trusted_fov.py measures both).

It runs in numpy (the analytic Jacobian of calibration.residuals): a calibration does not
import jax.
"""

import math

import numpy as np

from ..lens import trusted
from .uncertainty import projected_sigma, compensated_jacobian, projection_sigma  # noqa: F401 (projection_sigma: API)

DEFAULT_THRESHOLD_PX = 1.0
DEFAULT_SECTORS = 36
THETA_STEP = math.radians(1.0)  # the walk outward along a sector; the crossing is interpolated


def rotation_compensated_sigma(model, cov_intrinsics, rays, covered_rays):
    """(N,) 1-sigma Euclidean pixel uncertainty of world2cam at rays (N, 3) after the small
    rotation of the camera frame that best aligns the model over covered_rays (M, 3) (the
    calibration's corners): the part of the sampling error a pose estimated with this model
    (the boards' in the fit, a user's extrinsics) absorbs is removed, as in mrcal's
    projection_uncertainty. J_res = J - K (Kc^T Kc)^-1 Kc^T Jc (benchmarks/uncertainty_mc.py:
    it predicts the rotation-aligned error of a known lens, observed/predicted 0.88-1.01)."""
    return projected_sigma(compensated_jacobian(model, rays, covered_rays), cov_intrinsics)


def corner_spacing(model, observed, inlier, cols):
    """Median angle, rad, between the rays of neighbouring inlier corners (along rows and
    columns of a board of `cols` inner corners per row) over every view: observed (V, N, 2) px."""
    V, N, _ = observed.shape
    q = np.where(inlier[..., None], observed, np.nan).reshape(-1, 2)
    from ..lens import ocam_np
    v = ocam_np.cam2world(model.params, model.order, np.nan_to_num(q, nan=0.0), model.rho_max)[0]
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
    from ..lens import ocam_np
    q = observed[inlier]
    v, ok = ocam_np.cam2world(model.params, model.order, q, model.rho_max)
    theta, phi = trusted.ray_angles(v[ok])
    k = trusted.sector_of(phi, n_sectors)
    hi = np.full(n_sectors, np.nan)
    np.fmax.at(hi, k, theta)
    lo_all = float(theta.min()) - margin if theta.size else 0.0
    lo_all = 0.0 if lo_all <= margin else lo_all  # the axis is surrounded by corners
    hi = np.minimum(hi + margin, model.theta_max)
    lo = np.where(np.isfinite(hi), min(lo_all, model.theta_max), np.nan)
    return lo, np.where(lo <= hi, hi, np.nan)


def uncertainty_limits(model, cov_intrinsics, lo, hi, threshold_px, covered_rays=None, step=THETA_STEP):
    """(theta_lo, theta_hi) (n,) rad: within each sector's [lo, hi], the run of angles,
    from the first whose rays (at the sector's edges and middle) have an uncertainty <=
    threshold_px, outward while they do; its ends are where the uncertainty, interpolated
    linearly between the steps, crosses the threshold. NaN where no angle passes.
    covered_rays (M, 3): the uncertainty is rotation_compensated_sigma over them; None:
    projection_sigma (rays fixed in the camera frame). The image bound is the masks'."""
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
    sigma = (projection_sigma(model, cov_intrinsics, v) if covered_rays is None else
             rotation_compensated_sigma(model, cov_intrinsics, v, covered_rays))
    sigma = np.where(np.isfinite(sigma), sigma, np.inf)
    at = 0
    for k, t in zip(owner, grids):
        sk = sigma[at:at + 3 * len(t)].reshape(len(t), 3).max(axis=1)
        at += 3 * len(t)
        g = sk <= threshold_px
        if not g.any():
            continue
        i0 = int(np.argmax(g))
        bad = np.nonzero(~g[i0:])[0]
        i1 = i0 + int(bad[0]) - 1 if bad.size else len(t) - 1
        out_lo[k] = t[i0] if i0 == 0 else _crossing(t[i0], sk[i0], t[i0 - 1], sk[i0 - 1], threshold_px)
        out_hi[k] = t[i1] if i1 == len(t) - 1 else _crossing(t[i1], sk[i1], t[i1 + 1], sk[i1 + 1], threshold_px)
    return out_lo, out_hi


def _crossing(t_in, s_in, t_out, s_out, threshold):
    """The angle between t_in (uncertainty s_in <= threshold) and t_out (s_out > threshold)
    where the uncertainty, linear between them, meets the threshold."""
    if not np.isfinite(s_out):
        return float(t_in)
    return float(t_in + (threshold - s_in) / (s_out - s_in) * (t_out - t_in))


def trusted_region(model, cov_intrinsics, observed, inlier, cols, threshold_px=DEFAULT_THRESHOLD_PX,
                   n_sectors=DEFAULT_SECTORS, compensate_rotation=True, predicted=None):
    """The lens.trusted.TrustedRegion of a calibration: model (CameraModel), cov_intrinsics
    (n, n) or None, observed (V, N, 2) px and inlier (V, N) its corners, cols the board's inner
    corners per row. Without a covariance only the coverage limits it (the method says so).
    compensate_rotation : the uncertainty after the camera rotation the corners fix
    (rotation_compensated_sigma; default) or with rays fixed in the camera frame.
    predicted : (V, N, 2) px the model's pixels of the corners; given, a sector whose systematic
    residual (modelerror.systematic_per_sector) exceeds threshold_px is left out."""
    observed = np.asarray(observed, np.float64)
    inlier = np.asarray(inlier, bool) & np.isfinite(observed[..., 0])
    margin = 0.5 * corner_spacing(model, observed, inlier, cols)
    lo, hi = coverage_limits(model, observed, inlier, margin, n_sectors)
    coverage = (f"within the inlier corners' off-axis angles per {360 / n_sectors:g} deg azimuth sector "
                f"+- {math.degrees(margin):.2f} deg (half the median angle between neighbouring corners)")
    if cov_intrinsics is not None and not np.all(np.isfinite(cov_intrinsics)):
        cov_intrinsics = None  # a singular fit: no uncertainty to test, and none is invented
    if cov_intrinsics is None:
        method = coverage + "; no covariance: projection uncertainty not tested"
    else:
        covered = None
        if compensate_rotation:
            from ..lens import ocam_np
            covered, ok = ocam_np.cam2world(model.params, model.order, observed[inlier], model.rho_max)
            covered = covered[ok]
        lo, hi = uncertainty_limits(model, cov_intrinsics, lo, hi, threshold_px, covered)
        kind = ("after the camera rotation the corners fix" if compensate_rotation
                else "rays fixed in the camera frame")
        method = (f"projection uncertainty (Euclidean 1 sigma, {kind}) <= {threshold_px:g} px, "
                  f"inside the image, and {coverage}")
    if predicted is not None:
        from .modelerror import residual_split, systematic_per_sector
        model_err = systematic_per_sector(model, observed, predicted, inlier, cols, n_sectors)
        wrong = model_err > threshold_px  # NaN (too few corners to tell) is not evidence either way
        whole = residual_split(model, observed, predicted, inlier, cols)
        if whole is not None and whole["systematic_px"] > threshold_px:
            # the model misses the lens as a whole: the poses and intrinsics are fitted to every
            # corner, so its error bends the fit everywhere, and a sector measured just below the
            # threshold (a per-sector estimate scatters by about 1 / sqrt(its pairs), 15 % at 40)
            # is the same error's variation, not a region where the model holds
            wrong[:] = True
        lo, hi = np.where(wrong, np.nan, lo), np.where(wrong, np.nan, hi)
        method += (f"; the sector's model error (the systematic part of its residuals) <= {threshold_px:g} px"
                   + (f": {int(wrong.sum())} of {n_sectors} sectors exceed it" if wrong.any() else ""))
    return trusted.make_region(model, lo, hi, threshold_px, margin, method)


def calibration_region(cal, cols, threshold_px=DEFAULT_THRESHOLD_PX, n_sectors=DEFAULT_SECTORS,
                       compensate_rotation=True):
    """trusted_region of a calibration.pipeline.Calibration."""
    return trusted_region(cal.model, cal.cov_intrinsics, cal.observed, cal.inlier, cols, threshold_px, n_sectors,
                          compensate_rotation, predicted=cal.predicted)
