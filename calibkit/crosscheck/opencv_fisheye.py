"""The OpenCV fisheye peer: Kannala-Brandt (k1..k4, skew fixed) by
``cv2.fisheye.calibrate`` on calibkit's corners, and its (project, unproject) pair.

KB as OpenCV implements it divides by z: it cannot represent a ray at 90 deg or
beyond, so such corners are withheld and its callables give NaN there. Views
OpenCV refuses are dropped, each reported with its reason (``images_dropped``).
"""

import math
import re
import time

import numpy as np

from ..boards import Board
from ..lens import layout
from .peer import (MIN_PEER_VIEWS, THETA_LIMIT_DEG, PeerFit, corners_used, cv_error_text, off_axis_deg, opencv_board,
                   opencv_obj_img, peer_stats, roundtrip_checked, select_views, unit)


def _kb_theta_max(D):
    """Largest theta in [0, pi/2) up to which theta_d(theta) = theta (1 + k1 t^2 + ... + k4 t^8) increases."""
    k = np.ravel(D)
    th = np.linspace(0.0, math.pi / 2, 20001)[:-1]
    t2 = th * th
    dth = 1 + 3 * k[0] * t2 + 5 * k[1] * t2 ** 2 + 7 * k[2] * t2 ** 3 + 9 * k[3] * t2 ** 4
    bad = np.nonzero(dth <= 0)[0]
    return float(th[bad[0] - 1] if bad.size else th[-1])


def kb_callables(K, D):
    """(project, unproject) of an OpenCV fisheye model (K 3x3, D 4): NaN at and beyond 90 deg
    off-axis and wherever theta_d(theta) stops increasing. Unprojection is OpenCV's iterative
    undistortPoints, checked by projecting back (peer.ROUNDTRIP_TOL_PX): NaN also where
    theta_d >= pi/2, which OpenCV clamps (it returns a wrong ray there, ~85 deg off-axis
    for a typical lens), so unproject covers less of the image than project does."""
    import cv2
    K = np.asarray(K, dtype=np.float64)
    D = np.asarray(D, dtype=np.float64).reshape(4, 1)
    th_max = _kb_theta_max(D)
    k = D.ravel()
    thd_max = th_max * (1 + k[0] * th_max ** 2 + k[1] * th_max ** 4 + k[2] * th_max ** 6 + k[3] * th_max ** 8)
    z3 = np.zeros((3, 1))

    def project(p):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full((p.shape[0], 2), np.nan)
        th = np.arctan2(np.linalg.norm(p[:, :2], axis=1), p[:, 2])
        ok = np.all(np.isfinite(p), axis=1) & (p[:, 2] > 0) & (th <= th_max)
        if ok.any():
            q, _ = cv2.fisheye.projectPoints(p[ok].reshape(-1, 1, 3), z3, z3, K, D)
            out[ok] = q.reshape(-1, 2)
        return out

    def unproject(q):
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        out = np.full((q.shape[0], 3), np.nan)
        # distorted normalised radius (skew fixed at 0): beyond thd_max no ray maps there
        xd = np.column_stack([(q[:, 0] - K[0, 2]) / K[0, 0], (q[:, 1] - K[1, 2]) / K[1, 1]])
        ok = np.all(np.isfinite(q), axis=1) & (np.linalg.norm(xd, axis=1) < thd_max)
        if ok.any():
            u = cv2.fisheye.undistortPoints(q[ok].reshape(-1, 1, 2), K, D,
                                            criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
            u = u.reshape(-1, 2)
            out[ok] = unit(np.column_stack([u, np.ones(len(u))]))
        return out

    return project, roundtrip_checked(unproject, project)


# ---- dropping the views OpenCV refuses ---------------------------------------------------

class _GaveUp(Exception):
    pass


class _Attempts:
    """cv2.fisheye.calibrate on a subset of views, counted: __call__(views) gives
    (result, None) or (None, error text); raises _GaveUp past max_attempts."""

    def __init__(self, P, q, usable, size, K0, max_attempts):
        import cv2
        self.cv2, self.P, self.q, self.usable, self.size, self.K0 = cv2, P, q, usable, size, K0
        self.max_attempts, self.count = max_attempts, 0
        self.flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_CHECK_COND
                      | cv2.fisheye.CALIB_FIX_SKEW)
        if K0 is not None:  # seeded; unseeded is OpenCV's own start, as its users run it
            self.flags |= cv2.fisheye.CALIB_USE_INTRINSIC_GUESS
        self.crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)

    def __call__(self, views):
        if self.count >= self.max_attempts:
            raise _GaveUp
        self.count += 1
        obj, img = opencv_obj_img(self.P, self.q[views], self.usable[views])
        K0 = np.eye(3) if self.K0 is None else self.K0.copy()
        try:
            return self.cv2.fisheye.calibrate(obj, img, self.size, K0, np.zeros((4, 1)),
                                              flags=self.flags, criteria=self.crit), None
        except self.cv2.error as e:
            return None, cv_error_text(e)


def readable(text):
    """An OpenCV error behind a dropped view, in a user's words (OpenCV's own text after it)."""
    if "InitExtrinsics" in text:
        why = "OpenCV's initial pose needs this view's corners undistorted, and its start cannot undistort enough of them"
    else:
        why = "OpenCV's fisheye calibration fails with this view included"
    return f"{why} (OpenCV: {text})"


def _error_kind(text):
    return re.sub(r"\d+", "#", text)


def _trace_unnamed(attempt, views, max_theta, text):
    """The views behind an error that names none (InitExtrinsics cannot undistort a view,
    ComputeJacobians' condition assert): remove views, most off-axis first, until this
    kind of error is gone, then put back each one whose return keeps it away.
    Returns the culprits, or None when removing views does not clear it."""
    kind = _error_kind(text)
    rest, removed = list(views), []
    for j in sorted(views, key=lambda i: -max_theta[i]):
        if len(rest) <= MIN_PEER_VIEWS:
            return None
        rest.remove(j)
        removed.append(j)
        res, t2 = attempt(rest)
        if res is not None or _error_kind(t2) != kind:
            break
    else:
        return None
    culprits = [removed[-1]]
    for j in removed[:-1]:
        res, t2 = attempt(rest + [j])
        if res is not None or _error_kind(t2) != kind:
            rest.append(j)
        else:
            culprits.append(j)
    return culprits


def _calibrate_dropping(attempt, views, names, max_theta, dropped):
    """cv2.fisheye.calibrate until it goes through, dropping the views it refuses.

    views (list, updated in place) and dropped (list of {"image", "reason"}, appended to).
    A CALIB_CHECK_COND error names its view, which is dropped; an error that names none is
    traced (:func:`_trace_unnamed`). Returns (result, None) or (None, why it failed)."""
    while True:
        if len(views) < MIN_PEER_VIEWS:
            return None, f"fewer than {MIN_PEER_VIEWS} views left that OpenCV's fisheye calibration accepts"
        result, text = attempt(views)
        if result is not None:
            return result, None
        m = re.search(r"input array (\d+)", text)
        if m and int(m.group(1)) < len(views):
            j = int(m.group(1))
            dropped.append({"image": names[views[j]], "reason": "OpenCV CALIB_CHECK_COND: ill-conditioned "
                            "pose Jacobian for this view"})
            del views[j]
            continue
        culprits = _trace_unnamed(attempt, views, max_theta, text)
        if culprits is None:
            return None, f"cv2.fisheye.calibrate fails ({text}) whichever views are removed"
        for j in culprits:
            dropped.append({"image": names[j], "reason": readable(text)})
        views[:] = [i for i in views if i not in culprits]


def fit_opencv_fisheye_as_run(cal, board: Board) -> PeerFit:
    """cv2.fisheye.calibrate as its own users run it: a flat board, OpenCV's own start (no
    seed from calibkit), every corner calibkit was given (its outliers too)."""
    return fit_opencv_fisheye(cal, board, board_warp="flat", seeded=False, name="opencv-fisheye-as-run")


def fit_opencv_fisheye(cal, board: Board, theta_limit_deg=THETA_LIMIT_DEG, board_warp="calibkit",
                       max_attempts=60, seeded=True, name="opencv-fisheye") -> PeerFit:
    """cv2.fisheye.calibrate on calibkit's corners, dropping what OpenCV cannot take.

    Before the fit, corners whose ray (by calibkit's model) is theta_limit_deg or more
    off-axis are withheld (KB as OpenCV implements it divides by z: it cannot represent
    theta >= 90 deg, and its initialisation fails just short of it), and a view left with
    under half its corners is dropped. Then, while cv2.fisheye.calibrate raises, the view
    behind the error is found and dropped (:func:`_calibrate_dropping`). Every dropped
    view is reported with its reason. Seeded with calibkit's a0 and centre; skew fixed.
    board_warp : "calibkit" gives OpenCV the board bowed as calibkit estimated it (OpenCV
    cannot estimate the bow, and a 0.2 mm bow moves the lens model by ~0.4 px); "flat".
    seeded : False leaves the start to OpenCV (no CALIB_USE_INTRINSIC_GUESS).
    """
    import cv2
    t0 = time.perf_counter()
    lensmodel = "KANNALA_BRANDT4"
    q, names, rays = corners_used(cal)
    P, warp = opencv_board(cal, board, board_warp)
    theta = off_axis_deg(rays)
    usable = np.isfinite(q[..., 0]) & np.isfinite(theta) & (theta < theta_limit_deg)
    views, dropped, withheld = select_views(
        cal, usable, f">= {theta_limit_deg:g} deg off-axis, where OpenCV's KB cannot project")
    a0, c = float(layout.a0(cal.model.params)), cal.model.center
    K0 = np.array([[a0, 0.0, c[0]], [0.0, a0, c[1]], [0.0, 0.0, 1.0]]) if seeded else None
    attempt = _Attempts(P, q, usable, tuple(int(v) for v in cal.model.image_size), K0, max_attempts)
    max_theta = {i: float(np.max(theta[i][usable[i]])) for i in views}
    try:
        result, why = _calibrate_dropping(attempt, views, names, max_theta, dropped)
    except _GaveUp:
        result, why = None, f"gave up after {attempt.count} attempts of cv2.fisheye.calibrate"
    if result is None:
        return PeerFit(name, lensmodel, False, why, images_used=[names[i] for i in views],
                       images_dropped=dropped, seconds=time.perf_counter() - t0)
    rms_cv, K, D, rvecs, tvecs = result
    seconds = time.perf_counter() - t0
    err = np.full(q.shape[:2], np.nan)
    for k, i in enumerate(views):
        pred, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), rvecs[k], tvecs[k], K, D)
        err[i] = np.linalg.norm(pred.reshape(-1, 2) - q[i], axis=1)
    used = np.zeros(q.shape[:2], bool)
    used[views] = usable[views]
    project, unproject = kb_callables(K, D)
    notes = (["board bow from calibkit"] if warp is not None else []) + ([] if seeded else ["a flat board and OpenCV's own start, as its users run it"]) + (
        [f"{withheld} corner(s) >= {theta_limit_deg:g} deg off-axis withheld"] if withheld else [])
    return PeerFit(name, lensmodel, True, "; ".join(notes), outliers=0, images_used=[names[i] for i in views],
                   images_dropped=dropped, seconds=seconds, project=project, unproject=unproject,
                   params={"K": K.tolist(), "D": np.ravel(D).tolist(), "opencv_rms": float(rms_cv),
                           "theta_max_deg": math.degrees(_kb_theta_max(D)), "board_warp_m": warp,
                           "corners_withheld": int(withheld), "attempts": attempt.count},
                   internals={"views": views, "rvecs": [np.ravel(r) for r in rvecs],
                              "tvecs": [np.ravel(t) for t in tvecs], "errors": err, "used": used},
                   **peer_stats(np.where(used, err, np.nan), used))
