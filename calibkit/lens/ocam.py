"""Scaramuzza's omnidirectional (OCam) lens model as pure jax functions.

A model is a name, ``ocamN`` (N = polynomial order, 2..6), plus a flat vector
``params`` laid out as lens.layout says (and only lens.layout indexes it)::

    a0, a2, ..., aN, cx, cy, c, d, e

In calibkit's frame (x right, y down, z forward) a sensor point s = (x', y')
at radius rho = |s| sees the ray (x', y', g(rho)) with
g(rho) = a0 + a2 rho^2 + ... + aN rho^N, a0 > 0 (OCamCalib stores -g: its z
points backward). The pixel is q = A s + (cx, cy) with A = [[1, e], [d, c]]:
c, d, e keep OCamCalib's values, whose matrix [[c, d], [e, 1]] acts on
(row, column).

theta, the angle of a ray from the optical axis, is atan2(rho, g(rho)); it
passes 90 degrees where g changes sign, so fields of view beyond 180 degrees work.
Every function is vectorised over N points, jit-able and differentiable in
params and points: these are what the calibration differentiates. A CameraModel
projects with their numpy twins (calibkit.lens.ocam_np, which also holds the
Chebyshev fast path), so applying a model never loads jax.
"""

from .._jax import jax, jnp

from . import layout


def _horner(coef, x):
    acc = jnp.zeros_like(x) + coef[-1]
    for c in coef[-2::-1]:
        acc = acc * x + c
    return acc


def g_of_rho(params, order, rho):
    """g(rho), the ray's z for a sensor radius rho (px); (N,) -> (N,)."""
    return _horner(layout.poly_coefficients(params, order, jnp), rho)


def theta_of_rho(params, order, rho):
    """Angle from the optical axis, radians, of the ray at sensor radius rho (px)."""
    return jnp.arctan2(rho, g_of_rho(params, order, rho))


def _affine(params, order):
    c, d, e = layout.cde(params, order)
    return jnp.array([[1.0, e], [d, c]]), layout.centre(params, order)


def _no_field(params, order):
    """The jax functions are the OCam model's alone: a sensor field's params (lens.field) are refused,
    not silently ignored (shapes are static, so this holds under jit)."""
    if params.shape[-1] != layout.n_params(order):
        raise ValueError(f"lens.ocam projects ocam{order} without a sensor field ({layout.n_params(order)} params), "
                         f"got {params.shape[-1]}: use lens.ocam_np")


def pixel_to_sensor(params, order, q):
    """(N, 2) pixels -> (N, 2) sensor points (x', y'): A^-1 (q - centre)."""
    A, ctr = _affine(params, order)
    return jnp.linalg.solve(A, (q - ctr).T).T


def sensor_to_pixel(params, order, s):
    A, ctr = _affine(params, order)
    return s @ A.T + ctr


def cam2world(params, order, q, rho_max=jnp.inf):
    """Unproject pixels to unit rays.

    q : (N, 2) pixels. Returns rays (N, 3) in the camera frame and valid (N,),
    False (ray NaN) where the pixel lies beyond ``rho_max``, the sensor radius
    up to which the model is valid (monotonic, inside the image).
    """
    _no_field(params, order)
    s = pixel_to_sensor(params, order, q)
    rho = jnp.linalg.norm(s, axis=-1)
    v = jnp.concatenate([s, g_of_rho(params, order, rho)[:, None]], axis=-1)
    v = v / jnp.linalg.norm(v, axis=-1, keepdims=True)
    valid = rho <= rho_max * (1 + 1e-12)  # the image corner itself, despite rounding
    return jnp.where(valid[:, None], v, jnp.nan), valid


def _angles(p):
    """Off-axis angle theta and the unit azimuth (N, 2) of points (N, 3)."""
    norm = jnp.linalg.norm(p[:, :2], axis=-1)
    theta = jnp.arctan2(norm, p[:, 2])
    safe = jnp.where(norm > 0, norm, 1.0)
    azimuth = jnp.where((norm > 0)[:, None], p[:, :2] / safe[:, None], 0.0)
    return theta, azimuth, norm


def _solve_rho(params, order, theta, rho_max, iters_bisect=34, iters_newton=3):
    """rho in [0, rho_max] with theta_of_rho(rho) = theta, by bisection then Newton.

    Bisection is the guarantee (theta_of_rho is increasing on [0, rho_max] for a
    valid model); Newton polishes the 2^-34 bracket to machine precision.
    """
    f = lambda r: theta_of_rho(params, order, r) - theta  # noqa: E731
    lo = jnp.zeros_like(theta)
    hi = jnp.zeros_like(theta) + rho_max

    def bisect(_, lohi):
        lo, hi = lohi
        mid = 0.5 * (lo + hi)
        up = f(mid) < 0
        return jnp.where(up, mid, lo), jnp.where(up, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iters_bisect, bisect, (lo, hi))
    r = 0.5 * (lo + hi)
    dfdr = jax.grad(lambda r: jnp.sum(theta_of_rho(params, order, r)))
    for _ in range(iters_newton):
        r = jnp.clip(r - f(r) / dfdr(r), lo, hi)
    return r


def _newton_step(params, order, theta, r0):
    """One Newton step from a converged root: exact value, and through it the
    implicit-function derivative d rho / d (params, theta)."""
    f = theta_of_rho(params, order, r0) - theta
    dfdr = jax.grad(lambda r: jnp.sum(theta_of_rho(params, order, r)))(r0)
    return r0 - f / dfdr


def world2cam(params, order, p, rho_max, theta_max):
    """Project points to pixels by exact root finding (the reference path).

    p : (N, 3) points in the camera frame (any units). Returns q (N, 2) and valid
    (N,): False, q NaN, for a point beyond the field of view (theta > theta_max,
    which may exceed pi/2) or at the origin.
    """
    _no_field(params, order)
    theta, az, _ = _angles(p)
    sg = jax.lax.stop_gradient
    r0 = _solve_rho(sg(params), order, sg(theta), rho_max)
    rho = _newton_step(params, order, theta, r0)
    q = sensor_to_pixel(params, order, az * rho[:, None])
    valid = (theta <= theta_max * (1 + 1e-12)) & (jnp.linalg.norm(p, axis=-1) > 0)
    return jnp.where(valid[:, None], q, jnp.nan), valid
