"""Error statistics: one definition of RMS, median, worst and the robust noise level.

Errors are Euclidean per-point distances (px, or any unit); non-finite entries
are points that could not be compared and count in no figure.
"""

import numpy as np

# the median absolute deviation of a standard normal, Phi^-1(3/4): scipy.stats'
# median_abs_deviation(scale="normal") divides by it (importing scipy.stats costs 0.5-4 s)
MAD_NORMAL = 0.6744897501960817


def error_stats(err, inlier=None) -> dict:
    """rms_px, mean_px, median_px, max_px and n over the finite inliers of ``err``
    (any shape); rms_all_px over every finite error, outliers included.

    NaN figures (n = 0) when there is nothing to summarise."""
    err = np.asarray(err, dtype=np.float64)
    fin = np.isfinite(err)
    a = err[fin]
    e = err[fin & (True if inlier is None else np.asarray(inlier, bool))]
    if e.size == 0:
        nan = float("nan")
        return dict(rms_px=nan, mean_px=nan, median_px=nan, max_px=nan, n=0,
                    rms_all_px=float(np.sqrt(np.mean(a * a))) if a.size else nan)
    return dict(rms_px=float(np.sqrt(np.mean(e * e))), mean_px=float(np.mean(e)),
                median_px=float(np.median(e)), max_px=float(np.max(e)), n=int(e.size),
                rms_all_px=float(np.sqrt(np.mean(a * a))))


def robust_sigma(r, center=None) -> float:
    """Gaussian-equivalent standard deviation of ``r`` from its median absolute
    deviation (as scipy.stats.median_abs_deviation(scale="normal")), about the median,
    or about ``center`` where the residuals' expectation is known (0 for reprojection residuals). NaN when empty."""
    r = np.asarray(r, dtype=np.float64).ravel()
    r = r[np.isfinite(r)]
    if r.size == 0:
        return float("nan")
    c = np.median(r) if center is None else center
    return float(np.median(np.abs(r - c)) / MAD_NORMAL)
