"""The height from the dot: triangulation of the dot's ray against the laser's beam, and
the height's 1-sigma uncertainty.

The camera is taken as level (the ceiling is the plane z = H of the camera frame,
parallel to the camera's xy plane) and the height is measured from the camera centre.
The dot is where the beam meets the ceiling, o + t d with o_z + t d_z = H. The height
is the triangulation of the dot's ray against the beam line: the point of the beam
whose direction from the camera is closest in angle to the ray (the ray projected
into the plane of the camera centre and the beam, intersected with the beam there;
see :func:`triangulate`), H = o_z + t d_z. For a laser parallel to the axis at
baseline b this is H = b / tan(theta), theta the ray's angle from the axis.

Uncertainty (sigma_m, 1 sigma, :func:`height_sigma`): the centre's pixel sigma
(calibkit.laser.centre) pushed through the exact Jacobian of the triangulated
height with respect to the pixel (:func:`height_gradient`, forward mode in numpy: the laser
and ceiling commands never load jax); the model's parameter standard deviations
(``model.stdev``; None: no model term, said in the result) as a DIAGONAL covariance
over the optimised intrinsics (a0, a2..aN, cx, cy, c, e; d moves with e as
calibkit's gauge ties them, calibkit.lens.gauge), which ignores the correlations
between parameters (a model file stores no covariance); and the rig's calibrated
direction uncertainty (tilt_sigma_deg, side_tilt_sigma_deg). sigma_H ~ (H^2 / b)
sigma_theta: at 2.7 m and b = 0.22 m, 1 mrad is 3.3 cm, and on the 170-degree
640x480 lens (272 px/rad) one pixel is 12 cm: the sub-pixel centroid matters.
"""

import math
import numpy as np

from ..lens import field, gauge, layout, ocam_np
from .rig import LaserRig


def triangulate(rays, origin, direction):
    """The point of the beam line origin + t direction that camera rays (N, 3) (from the
    camera centre) see best: the ray is projected into the plane through the camera
    centre and the beam, and intersected with the beam there. That point is the one whose
    direction from the camera is closest in angle to the ray (the maximum-likelihood
    point for an isotropic angular error); where the ray meets the beam it is the
    intersection, and for a beam parallel to the axis at baseline b it gives
    H = b / tan(theta) whatever the ray's error across the plane (the 3D closest point
    of the two lines, at these near-parallel angles, would move about 1 cm in height
    per cm of miss). Returns (height_m (N,) = z of that point, miss_m (N,) = its distance
    from the ray, t (N,) along the beam, s (N,) its range along the ray). NaN where the
    ray is parallel to the beam or NaN."""
    r = np.asarray(rays, float).reshape(-1, 3)
    o = np.asarray(origin, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    n = np.cross(o, d)
    n = n / np.linalg.norm(n)  # the plane's normal (the rig keeps the beam off the camera centre)
    with np.errstate(invalid="ignore", divide="ignore"):
        rn = r / np.linalg.norm(r, axis=1, keepdims=True)
        rp = rn - (rn @ n)[:, None] * n
        rp = rp / np.linalg.norm(rp, axis=1, keepdims=True)
        b = rp @ d
        den = 1.0 - b * b
        ro, do = rp @ o, float(d @ o)
        s = (ro - b * do) / den
        t = (b * ro - do) / den
        P = o + t[:, None] * d
        miss = np.linalg.norm(P - np.einsum("ij,ij->i", P, rn)[:, None] * rn, axis=1)
        h = o[2] + t * d[2]
    bad = ~(den > 1e-12)
    h[bad] = miss[bad] = t[bad] = s[bad] = np.nan
    return h, miss, t, s


def _unit(x, X):
    """x / |x| and its tangent: X (3, P) the tangent of x (3,)."""
    nx = np.linalg.norm(x)
    u = x / nx
    return u, (X - np.outer(u, u @ X)) / nx


def _ray_tangent(params, order, q):
    """The unnormalised ray u = (sx, sy, g(rho)) of pixel q (2,) (lens.ocam.cam2world before its
    normalisation, s = A^-1 (q0 - centre), q0 the pixel without the sensor field) and its tangent
    U (3, 2 + N + 4) in the pixel and the optimised intrinsics (a0, a2..aN, cx, cy, c, e; d moves
    with e, calibkit's gauge; a sensor field's coefficients are held fixed)."""
    ix = layout.intrinsics_index(order)
    Ainv = ocam_np.affine_inverse(params, order)
    q0 = np.asarray(q, float)
    dq0 = np.eye(2)
    fb = layout.field_block(params, order)
    if len(fb):  # a sensor field (lens.field): q = q0 + f(q0), so d q0 / d q = (I + df/dq0)^-1
        q0 = field.inverse(fb, q0[None])[0]
        dq0 = np.linalg.inv(np.eye(2) + field.gradient(fb, q0[None])[0])
    s = Ainv @ (q0 - layout.centre(params, order))
    S = np.zeros((2, 2 + ix.size))  # ds / d(q, xi)
    S[:, 0:2] = Ainv @ dq0
    Sxi = S[:, 2:]
    Sxi[:, ix.centre] = -Ainv
    Sxi[:, ix.c] = -Ainv @ [0.0, s[1]]   # dA / dc = [[0, 0], [0, 1]]
    Sxi[:, ix.e] = -Ainv @ [s[1], s[0]]  # dA / de = [[0, 1], [1, 0]] (d = e)
    rho = math.hypot(s[0], s[1])
    coef = layout.poly_coefficients(params, order)
    g, dg = ocam_np.horner(coef, rho), ocam_np.horner(np.polynomial.polynomial.polyder(coef), rho)
    G = dg * (s @ S) / rho if rho > 0 else np.zeros(S.shape[1])
    G[2:][ix.poly] += rho ** np.array(layout.poly_exponents(order))  # d g / d (a0, a2..aN)
    return np.append(s, g), np.vstack([S, G])


def height_gradient(params, order, q, ang, origin):
    """The triangulated height (m) of pixel q (2,) and its exact gradient, in numpy:
    (H, dH/dq (2,) m/px, dH/dxi (N + 4,) over the optimised intrinsics, dH/dang (2,) m/rad
    over the rig's tilt and side tilt, ang (2,) rad), the beam from origin (3,) along
    (tan ang0, tan ang1, 1). H is :func:`triangulate`'s, differentiated in forward mode:
    every quantity carries its tangent (3, P) or (P,) over P = (q, xi, ang)."""
    u, U = _ray_tangent(np.asarray(params, float), order, q)
    P = U.shape[1] + 2
    U = np.hstack([U, np.zeros((3, 2))])
    o = np.asarray(origin, float)
    dr = np.array([math.tan(ang[0]), math.tan(ang[1]), 1.0])
    D = np.zeros((3, P))
    D[0, -2], D[1, -1] = 1.0 + dr[0] ** 2, 1.0 + dr[1] ** 2
    d, D = _unit(dr, D)
    ox = np.array([[0.0, -o[2], o[1]], [o[2], 0.0, -o[0]], [-o[1], o[0], 0.0]])
    n, N = _unit(np.cross(o, d), ox @ D)
    un = u @ n
    rp, Rp = _unit(u - un * n, U - np.outer(n, n @ U + u @ N) - un * N)  # into the camera-beam plane
    b, B = rp @ d, d @ Rp + rp @ D
    ro, RO = rp @ o, o @ Rp
    do, DO = d @ o, o @ D
    den = 1.0 - b * b
    t = (b * ro - do) / den
    T = ((B * ro + b * RO - DO) * den + (b * ro - do) * 2.0 * b * B) / den ** 2
    dH = T * d[2] + t * D[2]
    return o[2] + t * d[2], dH[:2], dH[2:-2], dH[-2:]


def height_sigma(model, rig: LaserRig, px, sigma_px):
    """1-sigma height uncertainty (m) of a dot at pixel px (2,) with isotropic centroid
    uncertainty sigma_px, and its parts: {'pixel_m', 'model_m' (None when the model has
    no stdev), 'rig_m', 'dH_dpx' (m/px, (2,))}. The model term is a diagonal covariance
    over the optimised intrinsics from model.stdev: it ignores their correlations."""
    order = model.order
    ang = np.radians([rig.tilt_deg, rig.side_tilt_deg])
    _, gq, gxi, gang = height_gradient(model.params, order, px, ang, rig.origin)
    pixel = float(np.linalg.norm(gq) * sigma_px)
    model_m = gauge.diagonal_sigma(gxi, model.stdev, order)
    rig_m = float(np.sqrt((gang[0] * math.radians(rig.tilt_sigma_deg)) ** 2
                          + (gang[1] * math.radians(rig.side_tilt_sigma_deg)) ** 2))
    total = math.sqrt(pixel ** 2 + (model_m or 0.0) ** 2 + rig_m ** 2)
    return total, {"pixel_m": pixel, "model_m": model_m, "rig_m": rig_m, "dH_dpx": [float(v) for v in gq]}
