"""Why the OCam model cannot fit OpenCV's omnidir sample: OpenCV's Mei (unified) model on
calibkit's corners with and without its tangential (decentring) terms p1, p2.

    PYTHONPATH=. .venv/bin/python benchmarks/omnidir_model_form.py [../shared/sessions/opencv-omnidir]

Prints the Euclidean RMS, px, of each Mei variant and calibkit's ocam4 and ocam6 with their
systematic residual (calibration.modelerror). Without p1, p2 Mei is radially symmetric about one
centre, as OCam is, and fits no better than OCam does.
"""

import sys
from pathlib import Path

import cv2
import numpy as np

from calibkit.boards import board_points

from calibkit.session_folder import read_session
from calibkit.calibration.session import calibrate

S = Path(sys.argv[1] if len(sys.argv) > 1 else Path(__file__).resolve().parents[2] / "shared/sessions/opencv-omnidir")
s = read_session(S)
P = board_points(s.board).astype(np.float64)
for order in (4, 6):
    cal = calibrate(S, order=order)
    st, me = cal.stats(), cal.model_error
    print(f"calibkit ocam{order}: RMS {st['rms_px']:.3f} px inliers, {st['rms_all_px']:.3f} all; systematic "
          f"{me['systematic_px']:.2f} px, noise {me['noise_px']:.2f} px; centre {np.round(cal.model.center, 1)}")
q = cal.observed
obs = np.isfinite(q[..., 0])
obj = [np.ascontiguousarray(P[m].reshape(-1, 1, 3)) for m in obs]
img = [np.ascontiguousarray(qv[m].reshape(-1, 1, 2)) for qv, m in zip(q, obs)]
F = cv2.omnidir
crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 300, 1e-10)
for name, flags in (("Mei, all terms", 0), ("Mei without p1 p2", F.CALIB_FIX_P1 | F.CALIB_FIX_P2),
                    ("Mei without k1 k2", F.CALIB_FIX_K1 | F.CALIB_FIX_K2)):
    _, K, xi, D, rv, tv, idx = F.calibrate(obj, img, tuple(cal.model.image_size), None, None, None,
                                           F.CALIB_FIX_SKEW | flags, crit)
    e = np.concatenate([np.linalg.norm(F.projectPoints(obj[i], rv[k], tv[k], K, float(np.ravel(xi)[0]), D)[0]
                                       .reshape(-1, 2) - img[i].reshape(-1, 2), axis=1)
                        for k, i in enumerate(np.ravel(idx))])
    print(f"{name:18s}: RMS {np.sqrt(np.mean(e ** 2)):.3f} px over {len(np.ravel(idx))} views; centre "
          f"({K[0, 2]:.1f}, {K[1, 2]:.1f}); D {np.round(np.ravel(D), 4)}")
