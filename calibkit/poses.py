"""Rigid transforms. A pose is (rvec (3,), tvec (3,)): p_A = R(rvec) p_B + t maps
B coordinates to A (T_AB, as mrcal writes it); rvec is axis * angle, radians."""

import numpy as np


def rotation_matrix(rvec):
    """(3,) axis-angle -> (3, 3) rotation (Rodrigues), jax; exact and smooth at 0."""
    from ._jax import jnp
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


def rvec_of(R) -> np.ndarray:
    """(3, 3) rotation (numpy) -> axis-angle (3,), via the nearest rotation matrix."""
    import cv2
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return cv2.Rodrigues(R)[0].ravel()


def matrix_of(rvec) -> np.ndarray:
    import cv2
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
