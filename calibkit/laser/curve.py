"""The laser's curve: where the dot can appear on the image, and distances to it.

As the ceiling height H runs over ``heights`` (HEIGHTS_M, 0.8 .. 8 m above the camera
centre; a level camera, the ceiling the plane z = H) the dot o + t d with
o_z + t d_z = H traces a short curve on the image (for a laser parallel to the
optical axis at baseline b: the image of (b, 0, H), a segment of the line through the
distortion centre towards the laser). Only blobs within a band about that curve are
candidates (calibkit.laser.find); the band's default width includes 3 sigma of the
model's and the rig's uncertainty, turned into pixels here. Pixels (x = column,
y = row), 0-based; points in the camera frame, metres.
"""

import math

import numpy as np

from ..errors import CalibkitError
from .rig import LaserRig
from .triangulate import height_sigma

HEIGHTS_M = (0.8, 8.0)  # the search range of the ceiling height above the camera, m

_curve_cache = {}


def laser_curve(model, rig: LaserRig, heights=HEIGHTS_M, n=400):
    """The image of the dot as the ceiling height runs over heights (geometric steps):
    (H (M,), px (M, 2)), only the points that project inside the image."""
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max,
           model.theta_max, rig.origin.tobytes(), rig.direction.tobytes(), tuple(heights), n)
    if key in _curve_cache:
        return _curve_cache[key]
    lo, hi = (float(v) for v in heights)
    if not 0 < lo < hi:
        raise CalibkitError(f"heights {heights}: need 0 < low < high, m")
    H = np.geomspace(lo, hi, n)
    o, d = rig.origin, rig.direction
    if d[2] <= 1e-6:
        raise CalibkitError("the laser does not point up")
    t = (H - o[2]) / d[2]
    pts = o + t[:, None] * d
    q = model.world2cam(pts, exact=True)
    w, h = model.image_size
    ok = np.all(np.isfinite(q), axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    ok &= t > 0
    out = (H[ok], q[ok])
    if len(_curve_cache) > 16:
        _curve_cache.clear()
    _curve_cache[key] = out
    return out


def px_per_rad(model, qc):
    """The lens's local scale near the curve, px per radian (for turning angles into a band)."""
    mid = qc[len(qc) // 2]
    v = model.cam2world(np.array([mid, mid + [1.0, 0.0], mid + [0.0, 1.0]]))
    a1 = math.acos(min(1.0, float(v[0] @ v[1])))
    a2 = math.acos(min(1.0, float(v[0] @ v[2])))
    return 2.0 / max(a1 + a2, 1e-9)


def model_band_sigma(model, rig, heights):
    """The model's 1-sigma uncertainty (px) of where the dot lands, at the middle of the
    laser's curve: the model term of :func:`height_sigma` there (diagonal covariance from
    model.stdev, correlations ignored) over the height's sensitivity to the pixel, i.e.
    the along-curve part, taken as isotropic; 0 without stdev."""
    if model.stdev is None:
        return 0.0
    key = ("band", model.lensmodel, np.asarray(model.params).tobytes(), np.asarray(model.stdev).tobytes(),
           rig.origin.tobytes(), rig.direction.tobytes(), tuple(heights))
    if key not in _curve_cache:
        H = math.sqrt(heights[0] * heights[1])
        o, d = rig.origin, rig.direction
        q = model.world2cam(o + (H - o[2]) / d[2] * d, exact=True)[0]
        sig = 0.0
        if np.all(np.isfinite(q)):
            _, parts = height_sigma(model, rig, q, 0.0)
            g = float(np.hypot(*parts["dH_dpx"]))
            sig = parts["model_m"] / g if g > 0 and parts["model_m"] is not None else 0.0
        _curve_cache[key] = sig if math.isfinite(sig) else 0.0
    return _curve_cache[key]


def curve_distance(curve_px, p):
    """Distance (px) of points p (N, 2) to the polyline curve_px (M, 2) and the index
    (fractional) of the closest point along it."""
    a, b = curve_px[:-1], curve_px[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    p = np.asarray(p, float).reshape(-1, 2)
    u = np.clip(np.einsum("nmk,mk->nm", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    c = a[None] + u[..., None] * ab[None]
    dist = np.linalg.norm(p[:, None, :] - c, axis=2)
    j = np.argmin(dist, axis=1)
    return dist[np.arange(len(p)), j], j + u[np.arange(len(p)), j]
