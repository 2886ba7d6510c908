"""Why the OCam model cannot fit OpenCV's omnidir sample, and what follows it.

1. OpenCV's Mei (unified) model on calibkit's corners with and without its tangential
   (decentring) terms p1, p2.
2. ocam4 with terms added in the sensor plane (Brown's decentring p1, p2; a thin prism; every
   monomial of degree 2..D), fitted to calibkit's inlier corners (scipy's least_squares from
   calibkit's solution, poses and bow free).
3. calibkit's sensor field (`calibrate --field NXxNY`, calibration.fieldfit) at three shapes, its
   fit time beside mrcal's splined model fitted to the same corners in the same run (ratio), and
   `calibkit calibrate --field 16x12` as a user waits for it, in a new process.

    PYTHONPATH=. .venv/bin/python benchmarks/omnidir_model_form.py [../shared/sessions/opencv-omnidir] [--field-only]

Without p1, p2 Mei is radially symmetric about one centre, as OCam is, and fits no better than
OCam does. Measured (2026-12-22, over calibkit's 946 inliers): ocam4 1.681; + p1, p2 0.325; + a
thin prism 0.332; + every monomial of degree 2..3 (14 terms) 0.337, of degree 2..5 (36 terms)
0.293 (local minima from calibkit's start: upper bounds); mrcal's splined model 0.198. With the
sensor field: 8x6 0.237 px over 964 inliers, 12x9 0.217, 16x12 0.193 over 958 (0.211 over all);
mrcal's splined model on the 16x12 fit's corners 0.184 over its inliers, 0.191 over all it was given.
"""

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from calibkit.boards import board_points
from calibkit.calibration.fieldfit import refine_with_field
from calibkit.calibration.residuals import warped_board
from calibkit.calibration.session import calibrate
from calibkit.crosscheck.mrcal_peers import fit_mrcal_splined
from calibkit.lens import layout, ocam_np
from calibkit.poses import matrix_of
from calibkit.session_folder import read_session

ARGS = [a for a in sys.argv[1:] if not a.startswith("--")]
FIELD_ONLY = "--field-only" in sys.argv
S = Path(ARGS[0] if ARGS else Path(__file__).resolve().parents[2] / "shared/sessions/opencv-omnidir")
s = read_session(S)
P = board_points(s.board).astype(np.float64)


def mei_and_sensor_terms():
    """Parts 1 and 2 (module docstring)."""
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


    # ---- ocam4 + terms in the sensor plane, on calibkit's inliers --------------------------------


    cal = calibrate(S, order=4)
    m, order, V = cal.model, 4, len(cal.observed)
    use = np.isfinite(cal.observed[..., 0]) & cal.inlier
    idx = layout.params_index(order)
    extent = np.ptp(P[:, :2], axis=0)


    def terms(u, form):
        """[(N, 2)] the sensor-plane fields of a form, u = s / a0 (N, 2) the normalised sensor point."""
        x, y = u[:, 0], u[:, 1]
        r2 = x * x + y * y
        if isinstance(form, int):  # every monomial of degree 2..form, in each component
            mono = [x ** i * y ** (d - i) for d in range(2, form + 1) for i in range(d + 1)]
            return [np.stack(c, 1) for t in mono for c in ((t, 0 * t), (0 * t, t))]
        out = [np.stack([2 * x * y, r2 + 2 * y * y], 1), np.stack([r2 + 2 * x * x, 2 * x * y], 1)]  # p1, p2
        return out + ([np.stack([r2, 0 * r2], 1), np.stack([0 * r2, r2], 1)] if form == "prism" else [])


    def project(x, form, nt):
        params = layout.pack(x[:4], x[4:6], (x[6], x[7], x[7]))  # the gauge: d = e
        A = np.array([[1.0, x[7]], [x[7], x[6]]])
        coef, poses, bow = x[8:8 + nt], x[8 + nt:-2].reshape(V, 6), x[-2:]
        Pw, out = warped_board(P, bow, extent), []
        for v in range(V):
            X = Pw[use[v]] @ matrix_of(poses[v, :3]).T + poses[v, 3:]
            qv, _ = ocam_np.world2cam(params, order, X, m.rho_max, m.theta_max, None)
            sv = np.linalg.solve(A, (qv - params[idx.centre]).T).T
            sv = sv + params[0] * sum(c * t for c, t in zip(coef, terms(sv / params[0], form)))
            out.append(sv @ A.T + params[idx.centre])
        return np.concatenate(out)


    def fit(form):
        nt = len(terms(np.zeros((1, 2)), form))
        p0 = m.params
        x0 = np.concatenate([p0[idx.poly], p0[idx.centre], [p0[idx.c], p0[idx.e]], np.zeros(nt),
                             np.column_stack([cal.rvecs, cal.tvecs]).ravel(),
                             np.zeros(2) if cal.warp_m is None else cal.warp_m])
        J = lil_matrix((2 * int(use.sum()), len(x0)), dtype=int)  # a view's residuals see the intrinsics, terms, bow and its pose
        r0 = 0
        for v in range(V):
            k = 2 * int(use[v].sum())
            J[r0:r0 + k, :8 + nt] = J[r0:r0 + k, -2:] = 1
            J[r0:r0 + k, 8 + nt + 6 * v:14 + nt + 6 * v] = 1
            r0 += k
        obs = cal.observed[use]
        r = least_squares(lambda x: (project(x, form, nt) - obs).ravel(), x0, jac_sparsity=J, x_scale="jac", max_nfev=200)
        e = np.linalg.norm(r.fun.reshape(-1, 2), axis=1)
        return np.sqrt(np.mean(e ** 2)), nt, r.x[4:6]


    print(f"over calibkit's {int(use.sum())} inlier corners, poses and bow free:")
    for label, form in (("ocam4 + p1 p2", "decentring"), ("ocam4 + p1 p2 + prism", "prism"),
                        ("ocam4 + degree 2..3", 3), ("ocam4 + degree 2..5", 5)):
        rms, nt, ctr = fit(form)
        print(f"{label:22s}: RMS {rms:.3f} px ({nt} terms); centre ({ctr[0]:.1f}, {ctr[1]:.1f})")
    peer = fit_mrcal_splined(cal, s.board)
    print(f"mrcal {peer.lensmodel}: RMS {peer.rms_px:.3f} px over its inliers, {peer.rms_all_px:.3f} over all")


def sensor_field():
    """Part 3 (module docstring)."""
    base = calibrate(S, order=4)
    print(f"calibkit ocam4: RMS {base.stats()['rms_px']:.3f} px over {base.stats()['corners_used']} inliers")
    for shape in ((8, 6), (12, 9), (16, 12), (18, 15)):
        t = time.perf_counter()
        f = refine_with_field(base, s.board, shape)
        dt = time.perf_counter() - t
        st, me = f.stats(), f.model_error
        print(f"calibkit ocam4-field{shape[0]}x{shape[1]}: RMS {st['rms_px']:.3f} px over {st['corners_used']} inliers, "
              f"{st['rms_all_px']:.3f} over all {st['corners_used'] + st['outliers']}; systematic "
              f"{me['systematic_px']:.2f} px, noise {me['noise_px']:.2f}; the field's fit {dt:.1f} s")
    t = time.perf_counter()
    peer = fit_mrcal_splined(f, s.board)
    dp = time.perf_counter() - t
    print(f"mrcal {peer.lensmodel} on the 18x15 fit's corners: RMS {peer.rms_px:.3f} px over its inliers, "
          f"{peer.rms_all_px:.3f} over all it was given; its fit {dp:.1f} s (the field's / mrcal's: {dt / dp:.2f})")
    with tempfile.TemporaryDirectory() as d:
        env = {**os.environ, "XDG_CACHE_HOME": d, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
        for args in ([], ["--field", "18x15"]):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-m", "calibkit.cli", "calibrate", str(S), "-o", f"{d}/m.json", "--json",
                            *args], check=True, capture_output=True, cwd=d, env=env)
            print(f"calibkit calibrate {' '.join(args) or '(OCam alone)'}: {time.perf_counter() - t:.1f} s wall, "
                  "new process, cold corner cache")


if __name__ == "__main__":
    if not FIELD_ONLY:
        mei_and_sensor_terms()
    sensor_field()
