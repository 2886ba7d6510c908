"""The contract every peer lens model's (project, unproject) pair meets, as the OCam
models' in test_lens.py: round trips at several depths, NaN (never a plausible pixel
or ray) outside the model's valid region, and agreement with the library that defines
the model (cv2.fisheye, cv2.omnidir, mrcal) on the same parameters.

Hand-chosen parameters, no calibration. Tolerances:
- OpenCV's models: the projection is OpenCV's own call, so it agrees to float64
  rounding (1e-9 px is ~1e4 x above it at these pixel magnitudes); the unprojections
  are Newton iterations run to convergence (KB: cv2.fisheye.undistortPoints to 1e-14;
  Mei: our Newton, 40 steps), floored by float64: 1e-9 px.
- mrcal's: mrcal.unproject is a numerical solve that stops at ~1e-8 px: 1e-6 px.
"""

import numpy as np
import pytest

from calibkit.crosscheck import kb_callables, mei_callables, mrcal_callables

DEPTHS = (0.05, 1.0, 40.0)  # projection must not depend on the distance along the ray

KB_K = np.array([[300.0, 0.0, 320.5], [0.0, 302.0, 240.25], [0.0, 0.0, 1.0]])
KB_D = np.array([0.05, -0.01, 0.002, -0.0003])  # theta_d increases up to 90 deg
MEI_K = np.array([[250.0, 0.0, 320.0], [0.0, 251.0, 240.0], [0.0, 0.0, 1.0]])
MEI_XI = 1.2                                     # xi > 1: sees up to acos(-1/xi) = 146.4 deg off-axis
MEI_D = np.array([-0.05, 0.01, 1e-4, -2e-4])     # k1 k2 p1 p2; r (1 + k1 r^2 + k2 r^4) increases everywhere
OPENCV8 = np.array([300.0, 301.0, 320.3, 240.7, -0.1, 0.01, 1e-4, -2e-4, 0.001, 0.2, 0.02, 0.0005])
SPLINED = "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=8_Ny=6_fov_x_deg=150"


def rays(theta_max_deg, n=9, theta_min_deg=0.0):
    """Unit rays on 12 azimuths from theta_min to theta_max off-axis, deg."""
    th = np.radians(np.linspace(theta_min_deg, theta_max_deg, n))
    az = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    T, A = np.meshgrid(th, az)
    return np.stack([np.sin(T) * np.cos(A), np.sin(T) * np.sin(A), np.cos(T)], -1).reshape(-1, 3)


def splined_intrinsics():
    import mrcal
    n = mrcal.lensmodel_num_params(SPLINED)
    intr = np.zeros(n)
    intr[:4] = [200.0, 201.0, 320.2, 240.6]
    intr[4:] = 0.02 * np.sin(0.7 * np.arange(n - 4))  # a smooth, deterministic departure from stereographic
    return intr


def assert_round_trip(project, unproject, v, tol_px):
    q = project(v)
    assert np.isfinite(q).all()
    back = unproject(q)
    assert np.isfinite(back).all() and np.allclose(np.linalg.norm(back, axis=1), 1.0)
    for depth in DEPTHS:
        assert np.max(np.linalg.norm(project(back * depth) - q, axis=1)) < tol_px
    return q, back


def assert_flagged(values):
    assert np.isnan(values).all(), values  # every coordinate NaN: never a plausible number


# ---- OpenCV fisheye (Kannala-Brandt) -------------------------------------------------------

def test_kb_round_trip_and_agrees_with_opencv():
    import cv2
    p, u = kb_callables(KB_K, KB_D)
    v = rays(80)
    q, back = assert_round_trip(p, u, v, 1e-9)
    ref, _ = cv2.fisheye.projectPoints(v.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), KB_K, KB_D.reshape(4, 1))
    assert np.max(np.abs(q - ref.reshape(-1, 2))) < 1e-9
    assert np.max(np.linalg.norm(back - v, axis=1)) < 1e-9  # the ray itself, not just one that projects there


def test_kb_flags_what_it_cannot_represent():
    p, u = kb_callables(KB_K, KB_D)
    # at and beyond 90 deg: KB divides by z
    assert_flagged(p(rays(180, 5, theta_min_deg=90)))
    # OpenCV's undistortPoints clamps theta_d to pi/2: past it (~85 deg here) the ray it
    # returns is wrong, and the round-trip check makes it NaN
    q = p(rays(89.5, 3, theta_min_deg=87))
    assert np.isfinite(q).all()
    assert_flagged(u(q))
    assert_flagged(p(np.array([[np.nan, 0.0, 1.0]])))
    assert_flagged(u(np.array([[np.nan, 100.0], [5000.0, 240.0]])))
    # a lens whose theta_d(theta) folds at 60.4 deg (1 - 0.9 theta^2 = 0): no ray beyond the fold
    pf, uf = kb_callables(KB_K, [-0.3, 0.0, 0.0, 0.0])
    assert np.isfinite(pf(rays(58))).all()
    assert_flagged(pf(rays(80, 3, theta_min_deg=63)))
    assert_round_trip(pf, uf, rays(58), 1e-9)


# ---- OpenCV omnidir (Mei) ------------------------------------------------------------------

def test_mei_round_trip_and_agrees_with_opencv():
    import cv2
    p, u = mei_callables(MEI_K, MEI_XI, MEI_D)
    v = rays(140)  # beyond 90 deg: the unit-sphere lift holds rays behind the lens plane
    q, back = assert_round_trip(p, u, v, 1e-9)
    ref, _ = cv2.omnidir.projectPoints(v.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), MEI_K, MEI_XI,
                                       MEI_D.reshape(1, 4))
    assert np.max(np.abs(q - ref.reshape(-1, 2))) < 1e-9
    assert np.max(np.linalg.norm(back - v, axis=1)) < 1e-9
    # our Newton against OpenCV's own undistortion (perspective coordinates: z > 0 only)
    front = v[:, 2] > 0.2
    und = cv2.omnidir.undistortPoints(q[front].reshape(-1, 1, 2), MEI_K, MEI_D.reshape(1, 4),
                                      np.array([[MEI_XI]]), np.eye(3)).reshape(-1, 2)
    persp = back[front, :2] / back[front, 2:]
    assert np.max(np.abs(und - persp) * MEI_K[0, 0]) < 1e-9  # normalised units x f: px


def test_mei_flags_what_it_cannot_represent():
    p, u = mei_callables(MEI_K, MEI_XI, MEI_D)
    assert_flagged(p(rays(180, 3, theta_min_deg=150)))  # beyond the horizon, cos theta <= -1/xi
    assert_flagged(p(np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 1.0]])))
    # a pixel whose lift has no solution: 1 + (1 - xi^2) r^2 < 0 for r > 1.51 (normalised)
    assert_flagged(u(np.array([[320.0 + 250.0 * 2.0, 240.0], [np.nan, 240.0]])))
    # r (1 - 0.3 r^2) folds at r = 1.054: no projection of a ray beyond it
    pf, _ = mei_callables(MEI_K, MEI_XI, [-0.3, 0.0, 0.0, 0.0])
    far = rays(140, 3, theta_min_deg=120)  # m = sin / (cos + xi) > 1.6 there
    assert_flagged(pf(far))


# ---- mrcal ---------------------------------------------------------------------------------

def test_opencv8_round_trip_and_agrees_with_mrcal():
    import mrcal
    p, u = mrcal_callables("LENSMODEL_OPENCV8", OPENCV8)
    v = rays(50)
    q, back = assert_round_trip(p, u, v, 1e-6)
    assert np.max(np.abs(q - mrcal.project(v, "LENSMODEL_OPENCV8", OPENCV8))) < 1e-9
    assert np.max(np.abs(back - mrcal.unproject(q, "LENSMODEL_OPENCV8", OPENCV8, normalize=True))) < 1e-12


def test_opencv8_flags_what_it_cannot_represent():
    from calibkit.crosscheck.mrcal_peers import _opencv8_radial_limit
    p, u = mrcal_callables("LENSMODEL_OPENCV8", OPENCV8)
    fold_deg = np.degrees(np.arctan(_opencv8_radial_limit(OPENCV8)))
    assert 50 < fold_deg < 60  # these parameters fold at 54.8 deg off-axis
    assert_flagged(p(rays(89, 3, theta_min_deg=fold_deg + 1)))  # mrcal would give folded-back pixels
    assert_flagged(p(rays(180, 3, theta_min_deg=90)))           # a pinhole model: z > 0 only
    assert_flagged(u(np.array([[320.3 + 2000.0, 240.7], [np.nan, 0.0]])))  # beyond the fold's image


def test_splined_round_trip_and_agrees_with_mrcal():
    import mrcal
    intr = splined_intrinsics()
    p, u = mrcal_callables(SPLINED, intr)
    v = rays(45)  # inside the knots (75 deg horizontally, 49 vertically)
    q, back = assert_round_trip(p, u, v, 1e-6)
    assert np.max(np.abs(q - mrcal.project(v, SPLINED, intr))) < 1e-9
    assert np.max(np.abs(back - mrcal.unproject(q, SPLINED, intr, normalize=True))) < 1e-12


@pytest.mark.parametrize("ray", [[np.sin(np.radians(80)), 0.0, np.cos(np.radians(80))],   # past the x knots
                                 [0.0, np.sin(np.radians(60)), np.cos(np.radians(60))],   # past the y knots
                                 [0.0, 0.0, -1.0]])
def test_splined_flags_rays_outside_its_knots(ray):
    p, _ = mrcal_callables(SPLINED, splined_intrinsics())
    assert_flagged(p(np.array([ray])))
