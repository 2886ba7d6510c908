"""The OpenCV omnidir peer: Mei's unified model (xi, k1 k2 p1 p2, skew fixed) by
``cv2.omnidir.calibrate`` on calibkit's corners, and its (project, unproject) pair.

The unprojection lifts to the unit sphere (cv2.omnidir.undistortPoints returns
perspective coordinates, which cannot hold rays at 90 deg or beyond); the pair
gives NaN where the model folds over.
"""

import time

import numpy as np

from ..boards import Board
from .peer import (MIN_PEER_VIEWS, PeerFit, corners_used, cv_error_text, opencv_board, opencv_obj_img, peer_stats,
                   roundtrip_checked, unit)

NEWTON_STEPS = 40


def _mei_distort(x, y, k1, k2, p1, p2):
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    return (x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
            y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)


def _radial_limit(k1, k2, r_hi=50.0):
    """Largest r up to which r (1 + k1 r^2 + k2 r^4) increases (inf if everywhere up to r_hi)."""
    r = np.linspace(0.0, r_hi, 200001)
    d = 1 + 3 * k1 * r * r + 5 * k2 * r ** 4
    bad = np.nonzero(d <= 0)[0]
    return float(r[bad[0] - 1]) if bad.size else float("inf")


def _undistort(xd, yd, k1, k2, p1, p2):
    """Newton on the 2-D distortion (finite-difference Jacobian): (x, y) with distort(x, y) = (xd, yd)."""
    x, y = xd.copy(), yd.copy()
    eps = 1e-7
    for _ in range(NEWTON_STEPS):
        fx, fy = _mei_distort(x, y, k1, k2, p1, p2)
        ax, ay = _mei_distort(x + eps, y, k1, k2, p1, p2)
        bx, by = _mei_distort(x, y + eps, k1, k2, p1, p2)
        j11, j21, j12, j22 = (ax - fx) / eps, (ay - fy) / eps, (bx - fx) / eps, (by - fy) / eps
        det = j11 * j22 - j12 * j21
        rx, ry = fx - xd, fy - yd
        with np.errstate(invalid="ignore", divide="ignore"):
            x = x - (j22 * rx - j12 * ry) / det
            y = y - (-j21 * rx + j11 * ry) / det
    return x, y


def mei_callables(K, xi, D):
    """(project, unproject) of an OpenCV omnidir (Mei) model (K 3x3, xi, D = k1 k2 p1 p2):
    NaN behind the sphere's horizon (cos theta <= -min(xi, 1/xi)) and where the radial
    distortion stops increasing. Unprojection by Newton, checked by projecting back."""
    import cv2
    K = np.asarray(K, dtype=np.float64)
    xi = float(np.ravel(xi)[0])
    D = np.asarray(D, dtype=np.float64).reshape(1, 4)
    k1, k2, p1, p2 = D.ravel()
    r_lim = _radial_limit(k1, k2)
    cos_lim = -min(xi, 1.0 / xi) if xi > 0 else 0.0
    z3 = np.zeros((3, 1))
    Kinv = np.linalg.inv(K)

    def project(p):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full((p.shape[0], 2), np.nan)
        n = np.linalg.norm(p, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            s = p / n[:, None]
            m = s[:, :2] / (s[:, 2:] + xi)
        ok = np.all(np.isfinite(p), axis=1) & (n > 0) & (s[:, 2] > cos_lim + 1e-9)
        ok &= np.linalg.norm(np.where(np.isfinite(m), m, np.inf), axis=1) < r_lim
        if ok.any():
            q, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(p[ok].reshape(-1, 1, 3)), z3, z3, K, xi, D)
            out[ok] = q.reshape(-1, 2)
        return out

    def unproject(q):
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        h = np.column_stack([q, np.ones(len(q))]) @ Kinv.T
        x, y = _undistort(h[:, 0], h[:, 1], k1, k2, p1, p2)
        r2 = x * x + y * y
        disc = 1 + (1 - xi * xi) * r2
        with np.errstate(invalid="ignore"):
            lam = (xi + np.sqrt(disc)) / (1 + r2)
        v = np.column_stack([lam * x, lam * y, lam - xi])
        bad = ~(disc >= 0) | ~(np.sqrt(r2) < r_lim) | ~np.all(np.isfinite(v), axis=1)
        v[bad] = np.nan
        return unit(v)

    return project, roundtrip_checked(unproject, project)


def _omnidir_errors(P, q, views, K, xi, D, rvecs, tvecs):
    """(V, N) Euclidean reprojection error, px, of the views OpenCV used (NaN elsewhere)."""
    import cv2
    err = np.full(q.shape[:2], np.nan)
    for k, i in enumerate(views):
        pred, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(P.reshape(-1, 1, 3)),
                                            np.asarray(rvecs[k], dtype=np.float64).reshape(3, 1),
                                            np.asarray(tvecs[k], dtype=np.float64).reshape(3, 1), K,
                                            float(np.ravel(xi)[0]), D)
        err[i] = np.linalg.norm(pred.reshape(-1, 2) - q[i], axis=1)
    return err


def fit_opencv_omnidir(cal, board: Board, board_warp="calibkit") -> PeerFit:
    """cv2.omnidir.calibrate (Mei) on calibkit's corners: skew fixed at 0, OpenCV's own
    initialisation; the views that initialisation refuses are reported as dropped.
    ok=False with the reason when OpenCV raises or the fit diverges.
    board_warp : as for :func:`fit_opencv_fisheye`."""
    import cv2
    t0 = time.perf_counter()
    name, lensmodel = "opencv-omnidir", "MEI"
    q, names, _ = corners_used(cal)
    P, warp = opencv_board(cal, board, board_warp)
    size = tuple(int(v) for v in cal.model.image_size)
    observed = np.isfinite(q[..., 0])
    views = [i for i in range(len(names)) if observed[i].sum() >= 4]
    dropped = [{"image": names[i], "reason": "fewer than 4 corners"} for i in range(len(names)) if i not in views]
    obj, img = opencv_obj_img(P, q[views], observed[views])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 300, 1e-10)
    try:
        rms_cv, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, size, None, None, None,
                                                                    cv2.omnidir.CALIB_FIX_SKEW, crit)
    except cv2.error as e:
        return PeerFit(name, lensmodel, False, f"cv2.omnidir.calibrate failed: {cv_error_text(e)}",
                       images_dropped=dropped, seconds=time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    idx = [int(v) for v in np.ravel(idx)] if idx is not None else []
    used_views = [views[k] for k in idx]
    for k, i in enumerate(views):
        if k not in idx:
            dropped.append({"image": names[i], "reason": "refused by OpenCV omnidir's initialisation"})
    err = _omnidir_errors(P, q, used_views, K, xi, D, rvecs, tvecs)
    used = np.zeros(q.shape[:2], bool)
    used[used_views] = observed[used_views]
    st = peer_stats(np.where(used, err, np.nan), used)
    params = {"K": np.asarray(K).tolist(), "xi": float(np.ravel(xi)[0]), "D": np.ravel(D).tolist(),
              "opencv_rms": float(rms_cv), "board_warp_m": warp}
    diverged = max(5.0, 10.0 * cal.stats()["rms_all_px"])  # OpenCV's omnidir can end at RMS 1e56
    if len(used_views) < MIN_PEER_VIEWS or not np.isfinite(st["rms_px"]) or st["rms_px"] > diverged:
        return PeerFit(name, lensmodel, False, f"did not converge (RMS {st['rms_px']:.3g} px over "
                       f"{len(used_views)} view(s))", images_used=[names[i] for i in used_views],
                       images_dropped=dropped, seconds=seconds, params=params, **st)
    project, unproject = mei_callables(K, xi, D)
    note = "board bow from calibkit" if warp is not None else ""
    return PeerFit(name, lensmodel, True, note, outliers=0, images_used=[names[i] for i in used_views],
                   images_dropped=dropped, seconds=seconds, project=project, unproject=unproject,
                   params=params, internals={"views": used_views, "errors": err, "used": used}, **st)
