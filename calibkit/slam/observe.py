"""Observation models of a ceilmark (a ceiling corner's floor-plane position) as pure jax
functions, their inverses, and the conversion of a robot-frame point measurement to
range-bearing.

Frames: the pose is (x_m, y_m, heading_rad) in the SLAM world frame (motion.py); a
landmark ``lm`` is its world (x, y), m. The ROBOT frame has x forward, y left (the
upward camera's x and y, calibkit.synth.room); the bearing is counter-clockwise from
robot x, rad, in [-pi, pi).
"""

from functools import lru_cache

import numpy as np

from .._jax import jax, jnp


def point(pose, lm):
    """Landmark lm (2,) world -> (2,) robot-frame (x forward, y left), m."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    dx, dy = lm[0] - pose[0], lm[1] - pose[1]
    return jnp.stack([c * dx + s * dy, -s * dx + c * dy])


def inverse_point(pose, z):
    """Robot-frame point z (2,) seen from pose (3,) -> landmark world (2,)."""
    c, s = jnp.cos(pose[2]), jnp.sin(pose[2])
    return jnp.stack([pose[0] + c * z[0] - s * z[1], pose[1] + s * z[0] + c * z[1]])


def range_bearing(pose, lm):
    """Landmark lm (2,) world -> (range_m, bearing_rad) in the robot frame."""
    p = point(pose, lm)
    return jnp.stack([jnp.hypot(p[0], p[1]), jnp.arctan2(p[1], p[0])])


def inverse_range_bearing(pose, z):
    """(range_m, bearing_rad) seen from pose (3,) -> landmark world (2,)."""
    return inverse_point(pose, jnp.stack([z[0] * jnp.cos(z[1]), z[0] * jnp.sin(z[1])]))


def _polar(xy):
    return jnp.stack([jnp.hypot(xy[0], xy[1]), jnp.arctan2(xy[1], xy[0])])


_polar_and_jac = jax.jit(lambda xy: (_polar(xy), jax.jacfwd(_polar)(xy)))


def point_to_range_bearing(xy_m, cov_m2):
    """A robot-frame point measurement (xy (2,) m, cov (2, 2) m^2) -> (z = (r_m, bearing_rad),
    R (2, 2)) by first-order propagation through the jax Jacobian of (x, y) -> (r, bearing)."""
    z, J = (np.asarray(a) for a in _polar_and_jac(jnp.asarray(xy_m, float)))
    return z, J @ np.asarray(cov_m2, float) @ J.T


# name -> (h(pose, lm), g(pose, z) = h's inverse, which components of z are angles)
MODELS = {"point": (point, inverse_point, (False, False)),
          "range_bearing": (range_bearing, inverse_range_bearing, (False, True))}


def residual(z, zhat, angles):
    """z - zhat (..., m) with the components flagged in angles (m,) wrapped to [-pi, pi) (numpy)."""
    d = np.asarray(z, float) - np.asarray(zhat, float)
    return np.where(np.asarray(angles, bool), (d + np.pi) % (2 * np.pi) - np.pi, d)


@lru_cache(maxsize=None)
def jacobians(name):
    """jit'd (pose (3,), lms (k, 2)) -> (h (k, 2), H_pose (k, 2, 3), H_lm (k, 2, 2)) for MODELS[name]."""
    h = MODELS[name][0]

    def one(pose, lm):
        return h(pose, lm), jax.jacfwd(h, argnums=0)(pose, lm), jax.jacfwd(h, argnums=1)(pose, lm)
    return jax.jit(jax.vmap(one, in_axes=(None, 0)))


@lru_cache(maxsize=None)
def inverse_jacobians(name):
    """jit'd (pose (3,), z (2,)) -> (lm (2,), G_pose (2, 3), G_z (2, 2)) for MODELS[name]'s inverse."""
    g = MODELS[name][1]
    return jax.jit(lambda pose, z: (g(pose, z), jax.jacfwd(g, argnums=0)(pose, z), jax.jacfwd(g, argnums=1)(pose, z)))
