"""Rigid transforms in jax, for the jax references of the tests and benchmarks (the library's
poses are numpy: calibkit.poses). A pose is (rvec (3,), tvec (3,)): p_A = R(rvec) p_B + t."""

from calibkit._jax import jnp


def rotation_matrix(rvec):
    """(3,) axis-angle -> (3, 3) rotation (Rodrigues), jax; exact and smooth at 0."""
    th2 = jnp.sum(rvec * rvec)
    small = th2 < 1e-12
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    # Taylor series near zero keeps the derivative exact there
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / th2s)
    x, y, z = rvec[0], rvec[1], rvec[2]
    K = jnp.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return jnp.eye(3) + a * K + b * (K @ K)


def transform(rvec, tvec, p):
    """(N, 3) points in B -> A (jax)."""
    return p @ rotation_matrix(rvec).T + tvec
