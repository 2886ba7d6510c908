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
(calibkit.ceiling.centre) pushed through the exact Jacobian of the triangulated
height with respect to the pixel (jax); the model's parameter standard deviations
(``model.stdev``; None: no model term, said in the result) as a DIAGONAL covariance
over the optimised intrinsics (a0, a2..aN, cx, cy, c, e; d moves with e as
calibkit's gauge ties them, calibkit.lens.gauge), which ignores the correlations
between parameters (a model file stores no covariance); and the rig's calibrated
direction uncertainty (tilt_sigma_deg, side_tilt_sigma_deg). sigma_H ~ (H^2 / b)
sigma_theta: at 2.7 m and b = 0.22 m, 1 mrad is 3.3 cm, and on the 170-degree
640x480 lens (272 px/rad) one pixel is 12 cm: the sub-pixel centroid matters.
"""

import math
from functools import lru_cache

import numpy as np

from .._jax import jax, jnp
from ..lens import gauge, ocam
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


def _height_fn(order):
    """jax: H(q (2,), xi (reduced intrinsics), base params, tilts (2,), origin, rho_max), the
    triangulated height as a differentiable function of the pixel, the optimised
    intrinsics and the rig's two tilt angles (radians)."""

    def height(q, dxi, params, ang, origin, rho_max):
        # dxi perturbs (a0, a2..aN, cx, cy, c, e); e's perturbation moves d too (calibkit's gauge d = e)
        v, _ = ocam.cam2world(params + gauge.full_params(dxi, order), order, q[None, :], rho_max)
        r = v[0]
        d = jnp.stack([jnp.tan(ang[0]), jnp.tan(ang[1]), 1.0])
        d = d / jnp.linalg.norm(d)
        n = jnp.cross(origin, d)
        n = n / jnp.linalg.norm(n)
        rp = r - (r @ n) * n  # into the plane of the camera centre and the beam (as triangulate)
        rp = rp / jnp.linalg.norm(rp)
        b = rp @ d
        ro, do = rp @ origin, d @ origin
        t = (b * ro - do) / (1.0 - b * b)
        return origin[2] + t * d[2]

    grad = jax.jit(jax.grad(height, argnums=(0, 1, 3)))
    return jax.jit(height), grad


@lru_cache(maxsize=8)
def _height_fns(order):
    return _height_fn(order)


def height_sigma(model, rig: LaserRig, px, sigma_px):
    """1-sigma height uncertainty (m) of a dot at pixel px (2,) with isotropic centroid
    uncertainty sigma_px, and its parts: {'pixel_m', 'model_m' (None when the model has
    no stdev), 'rig_m', 'dH_dpx' (m/px, (2,))}. The model term is a diagonal covariance
    over the optimised intrinsics from model.stdev: it ignores their correlations."""
    order = model.order
    _, grad = _height_fns(order)
    ang = np.radians([rig.tilt_deg, rig.side_tilt_deg])
    nred = gauge.n_intrinsics(order)
    # numpy arguments straight to the compiled gradient (no jnp.asarray round trips)
    gq, gxi, gang = (np.asarray(g) for g in grad(np.asarray(px, np.float64), np.zeros(nred), np.asarray(model.params,
                                                  np.float64), ang, np.asarray(rig.origin, np.float64), model.rho_max))
    pixel = float(np.linalg.norm(gq) * sigma_px)
    model_m = gauge.diagonal_sigma(gxi, model.stdev, order)
    rig_m = float(np.sqrt((gang[0] * math.radians(rig.tilt_sigma_deg)) ** 2
                          + (gang[1] * math.radians(rig.side_tilt_sigma_deg)) ** 2))
    total = math.sqrt(pixel ** 2 + (model_m or 0.0) ** 2 + rig_m ** 2)
    return total, {"pixel_m": pixel, "model_m": model_m, "rig_m": rig_m, "dH_dpx": [float(v) for v in gq]}
