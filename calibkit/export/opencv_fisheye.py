"""OpenCV fisheye exports: a Kannala-Brandt fit of calibkit's projection, written as a
cv2.FileStorage YAML (K 3x3, D 4x1, image size, the region and its fit error).

Kannala-Brandt: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8), pixel =
(fx theta_d cos phi + cx, fy theta_d sin phi + cy), skew 0; theta radians off the optical
axis, pixels as calibkit's (0-based, integer = pixel centre), the same as OpenCV's.
"""

import math

import numpy as np

from ..errors import CalibkitError
from ..lens import layout, ocam_np
from ..lens.files import CONVENTIONS
from ..provenance import calibkit_version, now_iso
from .fit import (MIN_FOV_DEG, SEARCH_GUARD, TOL_PX, ExportFit, errors, join, largest_passing, rad2fov,
                  rms_max, source_name, trusted_statement)
from .sampling import Region, theta

KB_LENSMODEL = "KANNALA_BRANDT4"
# cv2.fisheye.projectPoints normalises by z: a ray at or past 90 deg lands mirrored
# on the wrong side of the centre, so Kannala-Brandt in OpenCV stops short of 90 deg.
KB_THETA_CAP = math.radians(89.5)


def _kb_project(p, v):
    """Kannala-Brandt of unit rays v, as cv2.fisheye.projectPoints does for z > 0 (skew 0)."""
    fx, fy, cx, cy, k1, k2, k3, k4 = p
    nxy = np.linalg.norm(v[:, :2], axis=1)
    th = np.arctan2(nxy, v[:, 2])
    t2 = th * th
    thd = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
    safe = np.where(nxy > 1e-12, nxy, 1.0)
    a = np.where(nxy > 1e-12, v[:, 0] / safe, 0.0)
    b = np.where(nxy > 1e-12, v[:, 1] / safe, 0.0)
    return np.stack([fx * thd * a + cx, fy * thd * b + cy], 1), (th, thd, a, b)


def _fit_kb(model, q, v):
    from scipy.optimize import least_squares
    th = theta(v)
    A, ctr = ocam_np.affine(model.params, model.order)
    # solve: pixel_to_sensor rounds otherwise, and the fit from that start moves K and D by 1e-10
    rho = np.linalg.norm(np.linalg.solve(A, (q - ctr).T).T, axis=1)
    # linear start: rho = f (theta + k1 theta^3 + ...) with fx = fy = f
    M = np.stack([th ** (2 * i + 1) for i in range(5)], 1)
    c = np.linalg.lstsq(M, rho, rcond=None)[0]
    f = c[0]
    aspect, _, _ = layout.cde(model.params, model.order)
    p0 = np.array([f, f * aspect, *model.center, *(c[1:] / f)])

    def fun(p):
        return (_kb_project(p, v)[0] - q).reshape(-1)

    def jac(p):
        fx, fy = p[0], p[1]
        _, (th, thd, a, b) = _kb_project(p, v)
        n = len(v)
        J = np.zeros((n, 2, 8))
        J[:, 0, 0], J[:, 1, 1] = thd * a, thd * b
        J[:, 0, 2], J[:, 1, 3] = 1.0, 1.0
        for i in range(4):
            t = th ** (2 * i + 3)
            J[:, 0, 4 + i], J[:, 1, 4 + i] = fx * t * a, fy * t * b
        return J.reshape(-1, 8)

    return least_squares(fun, p0, jac=jac, method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=200).x


def _kb_K_D(p):
    fx, fy, cx, cy = p[:4]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), np.asarray(p[4:8], float).copy()


def _cv2_project(K, D, v):
    import cv2
    q, _ = cv2.fisheye.projectPoints(np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 1, 3),
                                     np.zeros(3), np.zeros(3), K, np.asarray(D, float).reshape(4, 1))
    return q.reshape(-1, 2)


def _cv2_unproject(K, D, q):
    """Unit rays of pixels q through cv2.fisheye.undistortPoints (iterated to convergence).
    OpenCV clamps theta_d to pi/2 there: beyond the angle where the fitted theta_d reaches
    pi/2 its rays are wrong, though projectPoints still holds."""
    import cv2
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    u = cv2.fisheye.undistortPoints(np.ascontiguousarray(q, dtype=np.float64).reshape(-1, 1, 2), K,
                                    np.asarray(D, float).reshape(4, 1), criteria=crit).reshape(-1, 2)
    r = np.column_stack([u, np.ones(len(u))])
    return r / np.linalg.norm(r, axis=1, keepdims=True)


def _kb_fit_at(region, theta_lim, tol):
    q, v = region.samples(theta_lim, "fit")
    p = _fit_kb(region.model, q, v)
    K, D = _kb_K_D(p)
    K, D = _yaml_roundtrip(K, D)  # the numbers as the file holds them
    qe, ve = region.samples(theta_lim, "eval")
    # both directions with OpenCV's own functions: projectPoints of the rays, and the rays
    # undistortPoints gives for the pixels, projected by calibkit's exact model
    e = errors(_cv2_project(K, D, ve), qe)
    back = region.model.world2cam(_cv2_unproject(K, D, qe), exact=True)
    e_inv = np.where(np.isfinite(back).all(axis=1), errors(back, qe), np.inf)
    e = np.maximum(e, e_inv)
    rms, mx = rms_max(e)
    # theta_d(theta) must increase over the region, or cv2.fisheye.undistortPoints cannot invert it
    t = np.linspace(0, theta_lim, 2001)
    t2 = t * t
    monotone = bool(np.all(np.diff(t * (1 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3]))))) > 0))
    if not monotone:
        mx = float("inf")
    fit = ExportFit("opencv-fisheye", KB_LENSMODEL, rad2fov(theta_lim), rms, mx, mx <= tol,
                    "" if monotone else "theta_d(theta) not increasing", tol, e.size)
    return fit, (K, D)


def _yaml_roundtrip(K, D):
    import cv2
    fs = cv2.FileStorage("k.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.write("K", K)
    fs.write("D", D.reshape(4, 1))
    text = fs.releaseAndGetString()
    fs = cv2.FileStorage(text, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    K2, D2 = fs.getNode("K").mat(), fs.getNode("D").mat().reshape(4)
    fs.release()
    return K2, D2


def fit_opencv_fisheye(model, fov_deg=None, tol_px=TOL_PX, region=None):
    """Kannala-Brandt (OpenCV fisheye: theta_d = theta (1 + k1 theta^2 + ... + k4 theta^8),
    pixel = (fx theta_d cos phi + cx, fy theta_d sin phi + cy), skew 0) fitted by least squares
    to calibkit's projection over theta <= fov/2 inside the image.

    fov_deg None: the largest such region (up to 179 deg: OpenCV's fisheye model divides by
    z) where the worst error stays <= tol_px, found by bisection; else the requested region.
    The OCam affine's c is fx != fy; its d, e (a stretch not along the image axes) cannot be
    represented and stay in the error. The error is measured both ways with OpenCV's own
    functions on K, D exactly as the YAML holds them: cv2.fisheye.projectPoints of calibkit's
    rays, and the rays cv2.fisheye.undistortPoints gives for calibkit's pixels (which OpenCV
    clamps at theta_d = pi/2); per sample the larger. Returns (K (3, 3), D (4,), ExportFit); when nothing
    passes, the fit over the requested (or smallest searched) region, ok False.
    """
    region = region or Region(model)
    cap = min(region.theta_max, KB_THETA_CAP)
    cache = {}

    def fit_at(lim):
        if lim not in cache:
            cache[lim] = _kb_fit_at(region, lim, tol_px)
        return cache[lim]

    if fov_deg is not None:
        lim = region.limit_for(fov_deg)
        if lim > KB_THETA_CAP:
            raise CalibkitError(f"OpenCV's fisheye model cannot reach {fov_deg:g} deg: cv2.fisheye projects rays "
                                f"at or beyond 90 deg off axis mirrored (at most {rad2fov(KB_THETA_CAP):.0f} deg)")
        fit, (K, D) = fit_at(lim)
        if not fit.ok:
            best, r = largest_passing(fit_at, math.radians(MIN_FOV_DEG / 2), lim, tol_px)
            fit.holds_fov_deg = None if best is None else rad2fov(best)
            fit.note = join(fit.note, f"holds to {tol_px:g} px up to {rad2fov(best):.1f} deg" if best
                             else f"no region of {MIN_FOV_DEG:g} deg or more holds to {tol_px:g} px")
        return K, D, fit
    best, r = largest_passing(fit_at, math.radians(MIN_FOV_DEG / 2), cap, tol_px)
    if best is None:
        fit, (K, D) = fit_at(math.radians(MIN_FOV_DEG / 2))
        fit.note = join(fit.note, f"no region of {MIN_FOV_DEG:g} deg or more holds to {tol_px:g} px")
        return K, D, fit
    fit, (K, D) = r
    limits = []
    if best >= cap - 1e-12:
        limits.append("the model's field of view inside the image" if cap < KB_THETA_CAP
                      else f"OpenCV's fisheye limit ({rad2fov(KB_THETA_CAP):.0f} deg: it divides by z)")
    else:
        wider = [f for lim, (f, _) in cache.items() if lim > best]
        nxt = min(wider, key=lambda f: f.fov_deg) if wider else None
        limits.append(f"the largest region within {tol_px:g} px less a {100 * (1 - SEARCH_GUARD):.0f} % guard band" +
                      (f" (at {nxt.fov_deg:.2f} deg the max is {nxt.max_px:.4f} px)" if nxt else ""))
    _, d, e = layout.cde(model.params, model.order)
    aff = f"; OCam's d={d:.3g}, e={e:.3g} are not representable by K (skew 0)" if abs(d) + abs(e) > 0 else ""
    fit.note = join(fit.note, f"region limited by {limits[0]}{aff}")
    return K, D, fit


def opencv_fisheye_text(model, K, D, fit) -> str:
    import cv2
    fs = cv2.FileStorage("calibkit.yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    fs.writeComment("OpenCV fisheye (Kannala-Brandt) camera exported by calibkit: use with cv2.fisheye.* and K, D")
    fs.writeComment(f"valid for rays at most fov_deg/2 = {fit.fov_deg / 2:.3f} deg off the optical axis; "
                    f"fit error against calibkit: rms {fit.rms_px:.4f} px, max {fit.max_px:.4f} px")
    fs.write("model", KB_LENSMODEL)
    fs.write("image_width", int(model.image_size[0]))
    fs.write("image_height", int(model.image_size[1]))
    fs.write("K", np.asarray(K, float))
    fs.write("D", np.asarray(D, float).reshape(4, 1))
    fs.write("fov_deg", float(fit.fov_deg))
    fs.write("theta_max_deg", float(fit.fov_deg / 2))
    fs.write("fit_rms_px", float(fit.rms_px))
    fs.write("fit_max_px", float(fit.max_px))
    fs.write("tolerance_px", float(fit.tol_px))
    fs.write("fit_samples", int(fit.samples))
    fs.write("source_model", source_name(model))
    fs.write("source_lensmodel", model.lensmodel)
    fs.write("source_fov_deg", float(model.fov_deg))
    # the region the calibration's corners support (lens.trusted); a string "unknown" when the
    # source has none: extra nodes, which cv2.FileStorage readers of K and D never see
    fs.writeComment(trusted_statement(model) + "; trusted_fov_deg and trusted_cone_deg below are its part within "
                    "this file's region")
    t = model.trusted
    fs.write("trusted_fov_deg", "unknown" if t is None else float(min(t.fov_deg, fit.fov_deg)))
    fs.write("trusted_cone_deg", "unknown" if t is None else float(min(t.cone_deg, fit.fov_deg)))
    fs.write("calibkit_version", calibkit_version())
    fs.write("date", now_iso())
    fs.write("conventions", CONVENTIONS)
    fs.write("note", fit.note)
    return fs.releaseAndGetString()


def read_opencv_fisheye(path):
    """(K (3, 3), D (4,), image_size (w, h), meta dict) from an opencv-fisheye YAML."""
    import cv2
    from pathlib import Path
    p = Path(path)
    if not p.is_file():
        raise CalibkitError(f"{p}: no such file")
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except cv2.error:
        raise CalibkitError(f"{p}: not an OpenCV FileStorage file") from None
    try:
        if not fs.isOpened():
            raise CalibkitError(f"{p}: not an OpenCV FileStorage file")
        K, D = fs.getNode("K").mat(), fs.getNode("D").mat()
        if K is None or D is None or K.shape != (3, 3) or D.size != 4:
            raise CalibkitError(f"{p}: needs K (3x3) and D (4 values)")
        size = (int(fs.getNode("image_width").real()), int(fs.getNode("image_height").real()))
        meta = {}
        for key in fs.root().keys():
            if key in ("K", "D"):
                continue
            node = fs.getNode(key)
            meta[key] = node.string() if node.isString() else node.real() if node.isReal() else int(node.real())
        return K.astype(float), D.reshape(4).astype(float), size, meta
    finally:
        fs.release()
