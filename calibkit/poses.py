"""Rigid transforms. A pose is (rvec (3,), tvec (3,)): p_A = R(rvec) p_B + t maps
B coordinates to A (T_AB, as mrcal writes it); rvec is axis * angle, radians."""

import numpy as np


def rvec_of(R) -> np.ndarray:
    """(3, 3) rotation (numpy) -> axis-angle (3,), via the nearest rotation matrix."""
    import cv2
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return cv2.Rodrigues(R)[0].ravel()


def matrix_of(rvec) -> np.ndarray:
    import cv2
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]
