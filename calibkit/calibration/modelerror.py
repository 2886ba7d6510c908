"""How much of a calibration's residual is model error, measured from the residuals alone.

A corner detector's error is independent from corner to corner; the error of a model that
cannot follow the lens is smooth across the image, so neighbouring corners of a board share
it. For a pair of neighbouring corners (along a row or a column of the board, both inliers)
with residuals r_a and r_b (model - observed, px):

    E|r_a - r_b|^2 / 2 = noise^2             (the shared, smooth part cancels)
    E|r|^2             = noise^2 + systematic^2

so the residual's RMS splits into a ``noise`` part and a ``systematic`` part (model error, or
anything else neighbours share: a board's unmodelled shape, a detector's bias that varies
slowly). The split needs no assumed noise level. Projected on the direction from the
distortion centre, the systematic part splits further into ``radial`` and ``tangential``
(reported only: a decentred lens's residual after the fit is both, as the poses and the
centre absorb part of it; whether a higher order removes it is measured by fitting one,
calibration.session).

It is an estimate with the fit's own bias: a fitted model absorbs part of any error (the
residuals have m - p degrees of freedom), so a small systematic figure (below a noise level's
sampling scatter) means "not measurable", not zero. It says nothing about errors every
corner shares the same way in every view (a wrong square size), which no residual shows.
"""

import math

import numpy as np

from ..lens import ocam_np, trusted

# sectors with fewer neighbour pairs than this get no estimate of their own: the split's
# relative sampling error is about 1 / sqrt(pairs) per component, 25 % at 16 pairs
MIN_PAIRS = 16


def _pairs(cols, n):
    """Index pairs (a, b) of neighbouring corners of a board of n corners, cols per row."""
    k = np.arange(n)
    row, col = k[(k % cols) < cols - 1], k[k + cols < n]
    return np.concatenate([row, col]), np.concatenate([row + 1, col + cols])


def _split(ra, rb, ua):
    """The split of pairs' residuals ra, rb (M, 2) px, ua (M, 2) unit radial directions."""
    d = ra - rb
    tot = 0.5 * (np.sum(ra * ra, -1) + np.sum(rb * rb, -1))
    noise2 = float(np.mean(np.sum(d * d, -1)) / 2)
    total2 = float(np.mean(tot))
    ta = np.stack([-ua[:, 1], ua[:, 0]], -1)
    parts = {}
    for name, u in (("radial", ua), ("tangential", ta)):
        t2 = float(np.mean(0.5 * (np.sum(ra * u, -1) ** 2 + np.sum(rb * u, -1) ** 2)))
        parts[name] = math.sqrt(max(t2 - float(np.mean(np.sum(d * u, -1) ** 2)) / 2, 0.0))
    return {"rms_px": math.sqrt(total2), "noise_px": math.sqrt(noise2),
            "systematic_px": math.sqrt(max(total2 - noise2, 0.0)), "radial_px": parts["radial"],
            "tangential_px": parts["tangential"], "pairs": int(len(d))}


def _pair_data(model, observed, predicted, inlier, cols):
    """Residuals of both corners of every inlier neighbour pair, (M, 2) each, the unit
    direction from the centre at the first corner (M, 2), and its ray's azimuth (M,) rad."""
    V, N, _ = observed.shape
    a, b = _pairs(cols, N)
    res = predicted - observed
    ok = inlier[:, a] & inlier[:, b]
    ra, rb, qa = res[:, a][ok], res[:, b][ok], observed[:, a][ok]
    rel = qa - model.center
    ua = rel / np.maximum(np.linalg.norm(rel, axis=-1, keepdims=True), 1e-12)
    v, _ = ocam_np.cam2world(model.params, model.order, qa, model.rho_max)
    phi = trusted.ray_angles(v)[1]
    return ra, rb, ua, phi


def residual_split(model, observed, predicted, inlier, cols):
    """The split (module doc) over every inlier neighbour pair: dict with rms_px (over the
    paired corners), noise_px, systematic_px, radial_px, tangential_px (the systematic
    part's components), pairs; None without a pair. observed, predicted (V, N, 2) px,
    inlier (V, N), cols the board's inner corners per row."""
    observed, predicted = np.asarray(observed, np.float64), np.asarray(predicted, np.float64)
    inlier = np.asarray(inlier, bool) & np.isfinite(observed[..., 0])
    ra, rb, ua, _ = _pair_data(model, observed, predicted, inlier, cols)
    return _split(ra, rb, ua) if len(ra) else None


def systematic_per_sector(model, observed, predicted, inlier, cols, n_sectors):
    """(n_sectors,) systematic_px of the pairs whose first corner's ray lies in each azimuth
    sector (lens.trusted's sectors); a sector with fewer than MIN_PAIRS pairs takes the
    estimate of the pairs of it and its two neighbours, NaN if those are still too few."""
    observed, predicted = np.asarray(observed, np.float64), np.asarray(predicted, np.float64)
    inlier = np.asarray(inlier, bool) & np.isfinite(observed[..., 0])
    ra, rb, ua, phi = _pair_data(model, observed, predicted, inlier, cols)
    out = np.full(n_sectors, np.nan)
    if not len(ra):
        return out
    k = trusted.sector_of(phi, n_sectors)
    for s in range(n_sectors):
        for near in ([s], [s - 1, s, s + 1]):
            m = np.isin(k, np.mod(near, n_sectors))
            if m.sum() >= MIN_PAIRS:
                out[s] = _split(ra[m], rb[m], ua[m])["systematic_px"]
                break
    return out
