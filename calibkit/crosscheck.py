"""Independent models fitted to the very corners calibkit used, and compared
with calibkit's OCam model in projection space.

Peers (each a :class:`PeerFit`), all on ``cal.observed`` over ``cal.images``:

- ``opencv-fisheye``: ``cv2.fisheye.calibrate`` (Kannala-Brandt, k1..k4, skew fixed),
  seeded with calibkit's a0 and centre. Corners THETA_LIMIT_DEG or more off-axis (by
  calibkit's model) are withheld first: OpenCV's KB divides by z and cannot represent
  a ray at 90 deg or beyond. Views OpenCV then refuses (``CALIB_CHECK_COND`` names
  them; ``InitExtrinsics`` / ``ComputeJacobians`` asserts do not, and are traced) are
  dropped automatically, each reported with its reason.
- ``opencv-omnidir``: ``cv2.omnidir.calibrate`` (Mei: xi, k1 k2 p1 p2, skew fixed),
  where it converges; the views its initialisation refuses are reported as dropped.
- ``mrcal-opencv8``: mrcal's ``LENSMODEL_OPENCV8`` (:func:`fit_mrcal`), seeded from
  calibkit's result (fx = fy = a0, centre, a radial rational fitted linearly to
  calibkit's rays, calibkit's poses), so it is the same run to run (mrcal's own random
  seed lands in a different minimum for some seeds: RMS 1.5 px instead of 0.37 on
  ocam-fisheye1). Corners THETA_LIMIT_DEG or more off-axis are withheld (a pinhole model).
- ``mrcal-splined``: ``LENSMODEL_SPLINED_STEREOGRAPHIC`` (order 3; knots and field of
  view from the lens, :func:`splined_lensmodel`), seeded from the simpler fit (its
  poses and board warp; a core and spline fitted linearly to its projection), core
  then locked as mrcal's tool does.

OpenCV cannot estimate a bowed board; by default it is given the board bowed as
calibkit estimated it (``board_warp="calibkit"``; mrcal estimates the same bow
independently). On a flat board its lens absorbs the bow: on ocam-fisheye1 a
0.2 mm bow moves the projection by ~0.45 px, more than the models differ.

Every figure is comparable with calibkit's: RMS of the per-corner *Euclidean*
error, px, over the fit's inliers (``rms_px``) and over every corner it was given,
its outliers included (``rms_all_px``). mrcal's own ``rms_reproj_error__pixels`` is
per coordinate (smaller by sqrt 2) and is never reported.

Projection difference (:func:`projection_diff`, "A vs B"), as mrcal-show-projection-diff
does: a grid of pixels q is unprojected by A; the rotation R (p_B = R p_A) minimising
sum |B(R A^-1(q)) - q|^2 over the well-covered grid pixels (:func:`covered_region`) is
fitted by least squares; the map is |B(R A^-1(q)) - q| over the whole grid, NaN where
either model cannot unproject or project. In :func:`run_crosscheck` A is calibkit's
model: its rays, projected by the peer.

Verdict threshold (:func:`default_threshold`): max(0.2 px, sigma_px), sigma_px being
calibkit's per-coordinate corner noise. Two models closer than one corner's noise
cannot be told apart by these corners; below 0.2 px a difference matters for few uses.
"agrees" = within the threshold over >= 90% of the covered region, "mostly agrees"
>= 50%, else "disagrees".
"""

import contextlib
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .boards import Board, board_points

PEERS = ("opencv-fisheye", "opencv-omnidir", "mrcal-opencv8", "mrcal-splined")
THETA_LIMIT_DEG = 88.0      # corners this far off-axis (or more) are withheld from KB and OPENCV8
MIN_VIEW_FRACTION = 0.5     # a view left with fewer of its corners than this is dropped
MIN_PEER_VIEWS = 3
THRESHOLD_FLOOR_PX = 0.2
ROUNDTRIP_TOL_PX = 0.01     # an unprojection that does not project back this well is NaN
GRID = (40, 30)
SEED_RMS_RATIO = 1.5        # mrcal-splined seeds from mrcal-opencv8 unless its RMS is worse than this x calibkit's


# ---- results --------------------------------------------------------------------------

@dataclass
class PeerFit:
    """One independent model fitted to calibkit's corners. Errors are Euclidean, px."""

    name: str
    lensmodel: str
    ok: bool
    reason: str = ""
    rms_px: float = float("nan")
    median_px: float = float("nan")
    max_px: float = float("nan")
    rms_all_px: float = float("nan")
    outliers: int = 0
    images_used: list = field(default_factory=list)
    images_dropped: list = field(default_factory=list)
    seconds: float = 0.0
    project: Callable | None = field(default=None, repr=False)
    unproject: Callable | None = field(default=None, repr=False)
    params: dict = field(default_factory=dict)
    # not JSON: what a later fit may seed from (poses, mrcal's optimization inputs, errors)
    internals: dict = field(default_factory=dict, repr=False)


@dataclass
class ProjectionDiff:
    name: str
    grid_x: np.ndarray
    grid_y: np.ndarray
    diff_px: np.ndarray
    covered: np.ndarray
    rotation_rad: np.ndarray
    threshold_px: float
    agree_fraction: float
    median_px: float
    p95_px: float
    verdict: str


# ---- small helpers --------------------------------------------------------------------

@contextlib.contextmanager
def _quiet_stderr():
    """Silence C-level chatter on fd 2 (mrcal's 'Threw out some outliers'); CALIBKIT_DEBUG keeps it."""
    if os.environ.get("CALIBKIT_DEBUG"):
        yield
        return
    try:
        sys.stderr.flush()
        fd = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(fd, 2)
        os.close(fd)


def _err_stats(err, inlier):
    """rms/median/max over inliers and rms over every finite error, px."""
    fin = np.isfinite(err)
    e = err[fin & inlier]
    a = err[fin]
    if e.size == 0:
        return dict(rms_px=float("nan"), median_px=float("nan"), max_px=float("nan"), rms_all_px=float("nan"))
    return dict(rms_px=float(np.sqrt(np.mean(e * e))), median_px=float(np.median(e)), max_px=float(e.max()),
                rms_all_px=float(np.sqrt(np.mean(a * a))))


def _cv_error_text(e) -> str:
    """One line from a cv2.error: 'Function: message' (OpenCV 5 puts messages on '>' lines)."""
    lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
    head = lines[0] if lines else str(e)
    detail = [ln.lstrip(">").strip() for ln in lines[1:] if ln.lstrip().startswith(">")]
    m = re.search(r"error: \((-?\d+):[^)]*\)\s*(.*?)\s*(?:in function '([^']*)')?\s*$", head)
    if not m:
        return re.sub(r"\s+", " ", head).strip()[:200]
    code, msg, func = m.group(1), m.group(2).strip(), m.group(3) or ""
    if not msg and detail:
        msg = re.sub(r"\s*\(expected:.*$|,\s*where\s*$", "", detail[0]).strip()
    if code == "-215":
        msg = f"assertion {msg} failed"
    names = re.findall(r"(\w+)\s*\(", func)
    fname = names[-1] if names else func
    text = f"{fname}: {msg}" if fname else msg
    return re.sub(r"\s+", " ", text).strip()[:200]


def _error_kind(text):
    return re.sub(r"\d+", "#", text)


def _roundtrip_checked(unproject, project, tol_px=ROUNDTRIP_TOL_PX):
    """Wrap unproject so that rays that do not project back onto their pixel are NaN."""
    def f(px):
        q = np.asarray(px, dtype=np.float64).reshape(-1, 2)
        v = np.asarray(unproject(q), dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(v), axis=1)
        if ok.any():
            back = np.full_like(q, np.nan)
            back[ok] = np.asarray(project(v[ok])).reshape(-1, 2)
            ok &= np.all(np.isfinite(back), axis=1) & (np.linalg.norm(back - q, axis=1) <= tol_px)
        v[~ok] = np.nan
        return v
    return f


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _safe_call(fn, x, out_dim):
    """fn on the finite rows of x; NaN rows elsewhere (and wherever fn returns non-finite)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.full((x.shape[0], out_dim), np.nan)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.any():
        y = np.asarray(fn(x[ok]), dtype=np.float64).reshape(-1, out_dim)
        out[ok] = y
    out[~np.all(np.isfinite(out), axis=1)] = np.nan
    return out


def ocam_callables(model, exact=False):
    """(project, unproject) of a calibkit CameraModel, NaN outside its valid region.

    Calls are padded to a power of two so that jax compiles a handful of shapes."""
    def pad(a, fill):
        n = a.shape[0]
        m = max(64, 1 << max(n - 1, 0).bit_length())
        out = np.tile(np.asarray(fill, dtype=np.float64), (m, 1))
        out[:n] = a
        return out, n

    def project(p):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        pp, n = pad(p, [0.0, 0.0, 1.0])
        return np.asarray(model.world2cam(pp, exact=exact))[:n]

    def unproject(q):
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        qq, n = pad(q, model.center)
        return np.asarray(model.cam2world(qq))[:n]

    return project, unproject


# ---- the corners calibkit used ------------------------------------------------------

def _views(cal):
    """(V, N, 2) corners calibkit used (all observed, its outliers included), names, rays (V, N, 3)."""
    q = np.asarray(cal.observed, dtype=np.float64)
    rays = cal.model.cam2world(q.reshape(-1, 2)).reshape(q.shape[:2] + (3,))
    return q, list(cal.images), rays


# ---- OpenCV fisheye (Kannala-Brandt) ------------------------------------------------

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
    off-axis and wherever theta_d(theta) stops increasing."""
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
            out[ok] = _unit(np.column_stack([u, np.ones(len(u))]))
        return out

    return project, _roundtrip_checked(unproject, project)


def _cv_obj_img(P, q, masks):
    obj = [np.ascontiguousarray(P[m].reshape(-1, 1, 3)) for m in masks]
    img = [np.ascontiguousarray(qv[m].reshape(-1, 1, 2)) for qv, m in zip(q, masks)]
    return obj, img


def _opencv_board(cal, board, board_warp):
    """Board points for OpenCV, which cannot estimate a board's bow: flat, or bowed as
    calibkit estimated it (mrcal's warp model, which mrcal's own fits estimate independently)."""
    P = board_points(board).astype(np.float64)
    if board_warp == "calibkit" and cal.warp_m is not None:
        from .calibration.refine import warped_board
        from ._jax import jnp
        extent = np.array([(board.cols - 1) * board.square_m, (board.rows - 1) * board.square_m])
        P = np.asarray(warped_board(jnp.asarray(P), jnp.asarray(cal.warp_m), jnp.asarray(extent)))
        return P, [float(v) for v in cal.warp_m]
    if board_warp not in (None, "flat", "calibkit"):
        raise ValueError(f"board_warp {board_warp!r}: 'calibkit' or 'flat'")
    return P, None


def fit_opencv_fisheye(cal, board: Board, theta_limit_deg=THETA_LIMIT_DEG, board_warp="calibkit",
                       max_attempts=60) -> PeerFit:
    """cv2.fisheye.calibrate on calibkit's corners, dropping what OpenCV cannot take.

    Before the fit, corners whose ray (by calibkit's model) is theta_limit_deg or more
    off-axis are withheld (KB as OpenCV implements it divides by z: it cannot represent
    theta >= 90 deg, and its initialisation fails just short of it), and a view left with
    under half its corners is dropped. Then, while cv2.fisheye.calibrate raises:
    a CALIB_CHECK_COND error names the view, which is dropped; an error that names none
    (InitExtrinsics cannot undistort a view, ComputeJacobians' condition assert) is
    traced by removing views, most off-axis first, until the fit goes through, then
    putting back each one whose return does not bring the error back. Every dropped
    view is reported with its reason. Seeded with calibkit's a0 and centre; skew fixed.
    board_warp : "calibkit" gives OpenCV the board bowed as calibkit estimated it (OpenCV
    cannot estimate the bow, and a 0.2 mm bow moves the lens model by ~0.4 px); "flat".
    """
    import cv2
    t0 = time.perf_counter()
    name, lensmodel = "opencv-fisheye", "KANNALA_BRANDT4"
    q, names, rays = _views(cal)
    P, warp = _opencv_board(cal, board, board_warp)
    size = tuple(int(v) for v in cal.model.image_size)
    theta = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
    observed = np.isfinite(q[..., 0])
    usable = observed & np.isfinite(theta) & (theta < theta_limit_deg)
    dropped, views = [], []
    withheld = 0
    for i in range(len(names)):
        n_obs, n_ok = int(observed[i].sum()), int(usable[i].sum())
        if n_ok < max(MIN_VIEW_FRACTION * n_obs, 4):
            dropped.append({"image": names[i], "reason": f"{n_obs - n_ok} of its {n_obs} corners are "
                            f">= {theta_limit_deg:g} deg off-axis, where OpenCV's KB cannot project"})
        else:
            views.append(i)
            withheld += n_obs - n_ok
    a0 = float(cal.model.params[0])
    c = cal.model.center
    K0 = np.array([[a0, 0.0, c[0]], [0.0, a0, c[1]], [0.0, 0.0, 1.0]])
    flags = (cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_CHECK_COND | cv2.fisheye.CALIB_FIX_SKEW
             | cv2.fisheye.CALIB_USE_INTRINSIC_GUESS)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)
    max_theta = {i: float(np.max(theta[i][usable[i]])) for i in views}
    attempts = 0

    class GaveUp(Exception):
        pass

    def attempt(vs):
        """(result, None) or (None, error text)."""
        nonlocal attempts
        if attempts >= max_attempts:
            raise GaveUp
        attempts += 1
        obj, img = _cv_obj_img(P, q[vs], usable[vs])
        try:
            return cv2.fisheye.calibrate(obj, img, size, K0.copy(), np.zeros((4, 1)), flags=flags,
                                         criteria=crit), None
        except cv2.error as e:
            return None, _cv_error_text(e)

    def fail(reason):
        return PeerFit(name, lensmodel, False, reason, images_used=[names[i] for i in views],
                       images_dropped=dropped, seconds=time.perf_counter() - t0)

    try:
        result = None
        while result is None:
            if len(views) < MIN_PEER_VIEWS:
                return fail(f"fewer than {MIN_PEER_VIEWS} views left that OpenCV's fisheye calibration accepts")
            result, text = attempt(views)
            if result is not None:
                break
            m = re.search(r"input array (\d+)", text)
            if m and int(m.group(1)) < len(views):
                j = int(m.group(1))
                dropped.append({"image": names[views[j]], "reason": "OpenCV CALIB_CHECK_COND: ill-conditioned "
                                "pose Jacobian for this view"})
                del views[j]
                continue
            # unnamed: remove views, most off-axis first, until this kind of error is gone ...
            kind = _error_kind(text)
            rest, removed = list(views), []
            clear = False
            for j in sorted(views, key=lambda i: -max_theta[i]):
                if len(rest) <= MIN_PEER_VIEWS:
                    break
                rest.remove(j)
                removed.append(j)
                res, t2 = attempt(rest)
                if res is not None or _error_kind(t2) != kind:
                    clear = True
                    break
            if not clear:
                return fail(f"cv2.fisheye.calibrate fails ({text}) whichever views are removed")
            # ... then put back each one whose return keeps it away
            culprits = [removed[-1]]
            for j in removed[:-1]:
                res, t2 = attempt(rest + [j])
                if res is not None or _error_kind(t2) != kind:
                    rest.append(j)
                else:
                    culprits.append(j)
            for j in culprits:
                dropped.append({"image": names[j], "reason": f"OpenCV {text}"})
            views = [i for i in views if i not in culprits]
    except GaveUp:
        return fail(f"gave up after {attempts} attempts of cv2.fisheye.calibrate")
    rms_cv, K, D, rvecs, tvecs = result
    seconds = time.perf_counter() - t0
    err = np.full(q.shape[:2], np.nan)
    for k, i in enumerate(views):
        pred, _ = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), rvecs[k], tvecs[k], K, D)
        err[i] = np.linalg.norm(pred.reshape(-1, 2) - q[i], axis=1)
    used = np.zeros(q.shape[:2], bool)
    used[views] = usable[views]
    st = _err_stats(np.where(used, err, np.nan), used)
    project, unproject = kb_callables(K, D)
    notes = []
    if warp is not None:
        notes.append("board bow from calibkit")
    if withheld:
        notes.append(f"{withheld} corner(s) >= {theta_limit_deg:g} deg off-axis withheld")
    return PeerFit(name, lensmodel, True, "; ".join(notes), outliers=0, images_used=[names[i] for i in views],
                   images_dropped=dropped, seconds=seconds, project=project, unproject=unproject,
                   params={"K": K.tolist(), "D": np.ravel(D).tolist(), "opencv_rms": float(rms_cv),
                           "theta_max_deg": math.degrees(_kb_theta_max(D)), "board_warp_m": warp,
                           "corners_withheld": int(withheld), "attempts": attempts},
                   internals={"views": views, "rvecs": [np.ravel(r) for r in rvecs],
                              "tvecs": [np.ravel(t) for t in tvecs], "errors": err, "used": used}, **st)


# ---- OpenCV omnidir (Mei) ------------------------------------------------------------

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


def mei_callables(K, xi, D):
    """(project, unproject) of an OpenCV omnidir (Mei) model. The unprojection lifts to
    the unit sphere (cv2.omnidir.undistortPoints returns perspective coordinates, which
    cannot hold rays at 90 deg or beyond); NaN where the model folds over."""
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
        xd, yd = h[:, 0], h[:, 1]
        x, y = xd.copy(), yd.copy()
        for _ in range(40):  # Newton on the 2-D distortion
            fx, fy = _mei_distort(x, y, k1, k2, p1, p2)
            eps = 1e-7
            ax, ay = _mei_distort(x + eps, y, k1, k2, p1, p2)
            bx, by = _mei_distort(x, y + eps, k1, k2, p1, p2)
            j11, j21, j12, j22 = (ax - fx) / eps, (ay - fy) / eps, (bx - fx) / eps, (by - fy) / eps
            det = j11 * j22 - j12 * j21
            rx, ry = fx - xd, fy - yd
            with np.errstate(invalid="ignore", divide="ignore"):
                x = x - (j22 * rx - j12 * ry) / det
                y = y - (-j21 * rx + j11 * ry) / det
        r2 = x * x + y * y
        disc = 1 + (1 - xi * xi) * r2
        with np.errstate(invalid="ignore"):
            lam = (xi + np.sqrt(disc)) / (1 + r2)
        v = np.column_stack([lam * x, lam * y, lam - xi])
        bad = ~(disc >= 0) | ~(np.sqrt(r2) < r_lim) | ~np.all(np.isfinite(v), axis=1)
        v[bad] = np.nan
        return _unit(v)

    return project, _roundtrip_checked(unproject, project)


def fit_opencv_omnidir(cal, board: Board, board_warp="calibkit") -> PeerFit:
    """cv2.omnidir.calibrate (Mei) on calibkit's corners: skew fixed at 0, OpenCV's own
    initialisation; the views that initialisation refuses are reported as dropped.
    ok=False with the reason when OpenCV raises or the fit diverges.
    board_warp : as for :func:`fit_opencv_fisheye`."""
    import cv2
    t0 = time.perf_counter()
    name, lensmodel = "opencv-omnidir", "MEI"
    q, names, _ = _views(cal)
    P, warp = _opencv_board(cal, board, board_warp)
    size = tuple(int(v) for v in cal.model.image_size)
    observed = np.isfinite(q[..., 0])
    views = [i for i in range(len(names)) if observed[i].sum() >= 4]
    dropped = [{"image": names[i], "reason": "fewer than 4 corners"} for i in range(len(names)) if i not in views]
    obj, img = _cv_obj_img(P, q[views], observed[views])
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 300, 1e-10)
    try:
        rms_cv, K, xi, D, rvecs, tvecs, idx = cv2.omnidir.calibrate(obj, img, size, None, None, None,
                                                                    cv2.omnidir.CALIB_FIX_SKEW, crit)
    except cv2.error as e:
        return PeerFit(name, lensmodel, False, f"cv2.omnidir.calibrate failed: {_cv_error_text(e)}",
                       images_dropped=dropped, seconds=time.perf_counter() - t0)
    seconds = time.perf_counter() - t0
    idx = [int(v) for v in np.ravel(idx)] if idx is not None else []
    used_views = [views[k] for k in idx]
    for k, i in enumerate(views):
        if k not in idx:
            dropped.append({"image": names[i], "reason": "refused by OpenCV omnidir's initialisation"})
    err = np.full(q.shape[:2], np.nan)
    for k, i in enumerate(used_views):
        pred, _ = cv2.omnidir.projectPoints(np.ascontiguousarray(P.reshape(-1, 1, 3)),
                                            np.asarray(rvecs[k], dtype=np.float64).reshape(3, 1),
                                            np.asarray(tvecs[k], dtype=np.float64).reshape(3, 1), K,
                                            float(np.ravel(xi)[0]), D)
        err[i] = np.linalg.norm(pred.reshape(-1, 2) - q[i], axis=1)
    used = np.zeros(q.shape[:2], bool)
    used[used_views] = observed[used_views]
    st = _err_stats(np.where(used, err, np.nan), used)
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


# ---- mrcal ------------------------------------------------------------------------------

def _mrcal_observations(corners, board):
    V = corners.shape[0]
    obs = np.concatenate([corners.reshape(V, board.rows, board.cols, 2),
                          np.ones((V, board.rows, board.cols, 1))], axis=-1)
    obs[~np.isfinite(obs[..., 0])] = -1.0  # mrcal: weight < 0 is an outlier
    return np.ascontiguousarray(obs)


def fit_mrcal(corners, board, image_size, lensmodel="LENSMODEL_OPENCV8", focal_px=None, seed=0,
              warp=True, intrinsics0=None, rt_ref_frame0=None, calobject_warp0=None, optimize_core=True,
              use=None):
    """Fit an mrcal model to corners (V, N, 2) px of `board`, as mrcal-calibrate-cameras does:
    stereographic seed, geometry, then core, then the full model with outlier rejection.

    focal_px : the seed's focal length; calibkit passes its own a0 so the seed, and
    with it the result, is stable run to run. seed : the random start of the
    distortion terms (mrcal's tool draws them unseeded).
    intrinsics0, rt_ref_frame0 (V, 6) : a complete seed of `lensmodel`'s intrinsics
    and the board poses (T_cam_board); given, the stereographic stage is skipped.
    calobject_warp0 : the warp to start the warp stage from. optimize_core : False
    locks fx, fy, cx, cy (as mrcal's tool does for splined models). use : (V, N) bool,
    the corners given to mrcal (default: every observed one); the others are neither
    fitted nor counted.
    Returns dict(lensmodel, intrinsics, rms_px, rms_all_px (over the corners used, mrcal's
    outliers included), median_px, max_px, outliers, seconds, optimization_inputs,
    errors (V, N), inlier (V, N)).
    """
    import mrcal
    t0 = time.perf_counter()
    corners = np.asarray(corners, dtype=np.float64)
    V = corners.shape[0]
    observed = np.isfinite(corners[..., 0])
    if use is not None:
        observed = observed & np.asarray(use, bool).reshape(observed.shape)
    obs = _mrcal_observations(np.where(observed[..., None], corners, np.nan), board)
    ifc = np.column_stack([np.arange(V), np.zeros(V)]).astype(np.int32)
    ifcc = np.column_stack([ifc, ifc[:, 1] - 1]).astype(np.int32)
    sizes = np.array([image_size], dtype=np.int32)
    common = dict(observations_board=obs, indices_frame_camintrinsics_camextrinsics=ifcc, imagersizes=sizes,
                  calibration_object_spacing=board.square_m, verbose=False)
    with _quiet_stderr():
        if intrinsics0 is None:
            focal = focal_px if focal_px is not None else 0.3 * image_size[0]
            intr, rt_cam_ref, rt_ref_frame = mrcal.seed_stereographic(
                imagersizes=sizes, focal_estimate=focal, indices_frame_camera=ifc, observations=obs,
                object_spacing=board.square_m)
            for core in (False, True):
                mrcal.optimize(intrinsics=intr, rt_cam_ref=rt_cam_ref[:0], rt_ref_frame=rt_ref_frame,
                               lensmodel="LENSMODEL_STEREOGRAPHIC", do_optimize_intrinsics_core=core,
                               do_optimize_intrinsics_distortions=False, do_optimize_calobject_warp=False,
                               do_apply_outlier_rejection=False, do_apply_regularization=False, **common)
            n_new = mrcal.lensmodel_num_params(lensmodel) - intr.shape[-1]
            rng = np.random.default_rng(seed)
            extra = (rng.random((1, n_new)) - 0.5) * 2e-6
            if "OPENCV" in lensmodel and n_new >= 8:
                extra[..., 5:8] *= 1e-3  # keep the rational terms near 0, as mrcal's tool does
            intrinsics = np.concatenate([intr, extra], axis=-1)
        else:
            intrinsics = np.asarray(intrinsics0, dtype=np.float64).reshape(1, -1).copy()
            rt_ref_frame = np.ascontiguousarray(np.asarray(rt_ref_frame0, dtype=np.float64).reshape(V, 6)).copy()
        inputs = dict(intrinsics=np.ascontiguousarray(intrinsics), rt_cam_ref=np.zeros((0, 6)),
                      rt_ref_frame=rt_ref_frame, lensmodel=lensmodel, do_optimize_intrinsics_core=optimize_core,
                      do_optimize_intrinsics_distortions=True, do_optimize_extrinsics=False,
                      do_optimize_frames=True, do_optimize_calobject_warp=False,
                      do_apply_outlier_rejection=True, do_apply_regularization=True, **common)
        mrcal.optimize(**inputs)
        if warp:
            w0 = np.zeros(2) if calobject_warp0 is None else np.asarray(calobject_warp0, dtype=np.float64).copy()
            inputs.update(calobject_warp=w0, do_optimize_calobject_warp=True)
            mrcal.optimize(**inputs)
    seconds = time.perf_counter() - t0
    pts = mrcal.ref_calibration_object(board.cols, board.rows, board.square_m,
                                       calobject_warp=inputs.get("calobject_warp"))
    pred = mrcal.project(mrcal.transform_point_rt(inputs["rt_ref_frame"][:, None, None, :], pts),
                         lensmodel, inputs["intrinsics"][0])
    err = np.linalg.norm(pred - obs[..., :2], axis=-1)
    inl = obs[..., 2] > 0
    observed = observed.reshape(inl.shape)
    e = err[inl]
    a = err[observed]
    return {"lensmodel": lensmodel, "intrinsics": inputs["intrinsics"][0], "rms_px": float(np.sqrt(np.mean(e * e))),
            "rms_all_px": float(np.sqrt(np.mean(a * a))),
            "median_px": float(np.median(e)), "max_px": float(e.max()), "outliers": int((~inl & observed).sum()),
            "seconds": seconds, "optimization_inputs": inputs,
            "errors": np.where(observed, err, np.nan).reshape(V, -1), "inlier": inl.reshape(V, -1)}


def _opencv8_seed(cal):
    """OPENCV8 intrinsics that mimic calibkit's model over its observed corners: fx = fy = a0,
    calibkit's centre, no tangential terms, and the radial rational
    (1 + k0 r^2 + k1 r^4 + k4 r^6) / (1 + k5 r^2 + k6 r^4 + k7 r^6) fitted linearly
    to the distorted/undistorted radius ratio. Deterministic."""
    m = cal.model
    q = cal.observed[cal.inlier]
    v = m.cam2world(q)
    f = float(m.params[0])
    c = m.center
    ok = np.all(np.isfinite(v), axis=1) & (v[:, 2] > 0.05)
    q, v = q[ok], v[ok]
    r = np.linalg.norm(v[:, :2], axis=1) / v[:, 2]
    rd = np.linalg.norm(q - c, axis=1) / f
    keep = r > 1e-3
    r, rd = r[keep], rd[keep]
    s = rd / r
    r2 = r * r
    A = np.column_stack([r2, r2 ** 2, r2 ** 3, -s * r2, -s * r2 ** 2, -s * r2 ** 3])
    b = s - 1.0
    col = np.linalg.norm(A, axis=0)
    col[col == 0] = 1.0
    k = np.linalg.lstsq(A / col, b, rcond=None)[0] / col
    k0, k1, k4, k5, k6, k7 = k
    return np.array([f, f, c[0], c[1], k0, k1, 0.0, 0.0, k4, k5, k6, k7])


def _opencv8_radial_limit(intr, r_hi=100.0):
    """Pinhole radius up to which OPENCV8's radial map r -> r N(r^2)/D(r^2) increases with D > 0."""
    k = intr[4:]
    r = np.linspace(0.0, r_hi, 400001)
    r2 = r * r
    N = 1 + k[0] * r2 + k[1] * r2 ** 2 + k[4] * r2 ** 3
    Dn = 1 + k[5] * r2 + k[6] * r2 ** 2 + k[7] * r2 ** 3
    rd = r * N / Dn
    bad = np.nonzero((Dn <= 0) | (np.diff(rd, append=np.inf) <= 0))[0]
    return float(r[bad[0] - 1]) if bad.size and bad[0] > 0 else (0.0 if bad.size else r_hi)


def mrcal_callables(lensmodel, intrinsics):
    """(project, unproject) of an mrcal model: NaN where it cannot project (behind a pinhole-based
    model, where OPENCV8's radial map folds, outside a splined model's knots)."""
    import mrcal
    intr = np.asarray(intrinsics, dtype=np.float64)
    meta = mrcal.lensmodel_metadata_and_config(lensmodel)
    splined = lensmodel.startswith("LENSMODEL_SPLINED_STEREOGRAPHIC")
    r_lim = _opencv8_radial_limit(intr) if lensmodel.startswith("LENSMODEL_OPENCV") and len(intr) >= 12 else None
    if splined:
        ux, uy = mrcal.knots_for_splined_models(lensmodel)
        lo = 1 if meta["order"] == 3 else 0
        ubox = (ux[lo], ux[-1 - lo], uy[lo], uy[-1 - lo])

    def project(p):
        p = np.asarray(p, dtype=np.float64).reshape(-1, 3)
        out = np.full((p.shape[0], 2), np.nan)
        n = np.linalg.norm(p, axis=1)
        ok = np.all(np.isfinite(p), axis=1) & (n > 0)
        if not meta["can_project_behind_camera"]:
            ok &= p[:, 2] > 1e-9 * np.maximum(n, 1e-300)
        if r_lim is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                ok &= np.linalg.norm(p[:, :2], axis=1) / p[:, 2] < r_lim
        if splined:
            with np.errstate(invalid="ignore", divide="ignore"):
                u = 2.0 * p[:, :2] / (n + p[:, 2])[:, None]
            ok &= (u[:, 0] >= ubox[0]) & (u[:, 0] <= ubox[1]) & (u[:, 1] >= ubox[2]) & (u[:, 1] <= ubox[3])
        if ok.any():
            out[ok] = mrcal.project(np.ascontiguousarray(p[ok]), lensmodel, intr)
        return out

    def unproject(q):
        q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
        out = np.full((q.shape[0], 3), np.nan)
        ok = np.all(np.isfinite(q), axis=1)
        if ok.any():
            out[ok] = mrcal.unproject(np.ascontiguousarray(q[ok]), lensmodel, intr, normalize=True)
        return out

    return project, _roundtrip_checked(unproject, project)


def _mrcal_peer(name, res, names, dropped, t0, extra_params=None, reason=""):
    proj, unproj = mrcal_callables(res["lensmodel"], res["intrinsics"])
    inputs = res["optimization_inputs"]
    params = {"intrinsics": np.asarray(res["intrinsics"]).tolist(),
              "calobject_warp_m": None if inputs.get("calobject_warp") is None
              else np.asarray(inputs["calobject_warp"]).tolist(), **(extra_params or {})}
    return PeerFit(name, res["lensmodel"], True, reason, rms_px=res["rms_px"], median_px=res["median_px"],
                   max_px=res["max_px"], rms_all_px=res["rms_all_px"], outliers=res["outliers"],
                   images_used=list(names), images_dropped=list(dropped), seconds=time.perf_counter() - t0,
                   project=proj, unproject=unproj, params=params,
                   internals={"optimization_inputs": inputs, "errors": res["errors"], "inlier": res["inlier"],
                              "views": res.get("views")})


def _select_views(cal, use, why):
    """Views keeping at least half their observed corners (and 4) under `use` (V, N)."""
    observed = np.isfinite(cal.observed[..., 0])
    views, dropped = [], []
    for i, name in enumerate(cal.images):
        n_obs, n_ok = int(observed[i].sum()), int((use[i] & observed[i]).sum())
        if n_ok < max(MIN_VIEW_FRACTION * n_obs, 4):
            dropped.append({"image": name, "reason": f"{n_obs - n_ok} of its {n_obs} corners are {why}"})
        else:
            views.append(i)
    withheld = int(sum(((~use[i]) & observed[i]).sum() for i in views))
    return views, dropped, withheld


def fit_mrcal_opencv8(cal, board: Board, theta_limit_deg=THETA_LIMIT_DEG) -> PeerFit:
    """mrcal LENSMODEL_OPENCV8 on calibkit's corners (its outliers included: mrcal rejects
    its own), seeded from calibkit: intrinsics by :func:`_opencv8_seed`, calibkit's poses.
    OPENCV8 is a pinhole model (it divides by z): corners theta_limit_deg or more off-axis
    (by calibkit's model) are withheld, and a view left with under half its corners dropped."""
    t0 = time.perf_counter()
    name, lensmodel = "mrcal-opencv8", "LENSMODEL_OPENCV8"
    _, _, rays = _views(cal)
    theta = np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))
    use = np.isfinite(theta) & (theta < theta_limit_deg)
    views, dropped, withheld = _select_views(cal, use, f">= {theta_limit_deg:g} deg off-axis, where a pinhole "
                                             "model cannot project")
    if len(views) < MIN_PEER_VIEWS:
        return PeerFit(name, lensmodel, False, f"fewer than {MIN_PEER_VIEWS} views inside its field of view",
                       images_dropped=dropped, seconds=time.perf_counter() - t0)
    try:
        seed = _opencv8_seed(cal)
        rt = np.column_stack([cal.rvecs, cal.tvecs])[views]
        res = fit_mrcal(cal.observed[views], board, cal.model.image_size, lensmodel,
                        intrinsics0=seed, rt_ref_frame0=rt, use=use[views])
    except Exception as e:  # mrcal raises plain exceptions on numerical trouble
        return PeerFit(name, lensmodel, False, f"mrcal failed: {e.__class__.__name__}: {e}",
                       images_dropped=dropped, seconds=time.perf_counter() - t0)
    res["views"] = views
    reason = f"{withheld} corner(s) >= {theta_limit_deg:g} deg off-axis withheld" if withheld else ""
    return _mrcal_peer(name, res, [cal.images[i] for i in views], dropped, t0,
                       {"seed": "calibkit (a0, centre, radial fit, poses)", "corners_withheld": withheld}, reason)


def _horizontal_theta(cal):
    """Off-axis angles (rad) of the image's left and right edge at the centre row, and of the
    top and bottom edge at the centre column, by calibkit's model."""
    m = cal.model
    w, h = m.image_size
    cx, cy = m.center
    q = np.array([[-0.5, cy], [w - 0.5, cy], [cx, -0.5], [cx, h - 0.5]])
    v = m.cam2world(q)
    th = np.arccos(np.clip(v[:, 2], -1, 1))
    # beyond the valid radius: fall back to the field of view
    return np.where(np.isfinite(th), th, m.theta_max)


def splined_lensmodel(cal, nx=None):
    """LENSMODEL_SPLINED_STEREOGRAPHIC configuration for this lens and these corners.

    order 3 (cubic, as mrcal recommends); fov_x_deg = twice the larger off-axis angle of
    the left/right image edge (mrcal's knots are symmetric about the core), rounded up to
    5 deg and capped at 340; Nx = sqrt(inlier corners / 3), clipped to 8..24 (15 for the
    ~720 corners of a 15-view 8x6 session: denser knots lower the RMS further but the
    spline then follows the noise and its projection wanders between the corners);
    Ny = enough knots, same spacing, to reach the top and bottom image edges.
    Returns the lensmodel string.
    """
    th = _horizontal_theta(cal)
    fov_x = min(340.0, 5.0 * math.ceil(math.degrees(2 * max(th[0], th[1])) / 5.0))
    u_max = 2 * math.tan(math.radians(fov_x) / 4)
    uy_need = 2 * math.tan(min(max(th[2], th[3]), math.radians(170)) / 2)
    if nx is None:
        n_corners = int(np.count_nonzero(cal.inlier))
        nx = int(np.clip(round(math.sqrt(n_corners / 3.0)), 8, 24))
    nx = max(int(nx), 4)
    spacing = 2 * u_max / (nx - 3)
    ny = max(4, int(math.ceil(2 * uy_need / spacing)) + 3)
    return f"LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx={nx}_Ny={ny}_fov_x_deg={fov_x:g}"


def _splined_seed(lensmodel, project_seed, unproject_seed, q):
    """Splined intrinsics that mimic the seed model at pixels q: the stereographic core by
    linear least squares, then the spline (linear in its control points) by ridge-regularised
    least squares. Deterministic."""
    import mrcal
    v = unproject_seed(q)
    ok = np.all(np.isfinite(v), axis=1)
    q, v = q[ok], _unit(v[ok])
    u = 2.0 * v[:, :2] / (1.0 + v[:, 2])[:, None]
    core = []
    for k in range(2):
        A = np.column_stack([u[:, k], np.ones(len(u))])
        core.append(np.linalg.lstsq(A, q[:, k], rcond=None)[0])
    fx, cx = core[0]
    fy, cy = core[1]
    n = mrcal.lensmodel_num_params(lensmodel)
    intr = np.zeros(n)
    intr[:4] = [fx, fy, cx, cy]
    q0, _, dq = mrcal.project(np.ascontiguousarray(v), lensmodel, intr, get_gradients=True)
    J = dq[..., 4:].reshape(-1, n - 4)
    b = (q - q0).ravel()
    JtJ = J.T @ J
    lam = 1e-6 * np.trace(JtJ) / JtJ.shape[0] + 1e-12
    intr[4:] = np.linalg.solve(JtJ + lam * np.eye(n - 4), J.T @ b)
    return intr


def _calibkit_seed(cal):
    """calibkit's own result in the shape of a seed fit (project, unproject, poses, warp)."""
    p, u = ocam_callables(cal.model)
    rt = np.column_stack([cal.rvecs, cal.tvecs])
    return PeerFit(f"calibkit-{cal.model.lensmodel}", cal.model.lensmodel, True, project=p, unproject=u,
                   rms_px=cal.stats()["rms_px"],
                   internals={"optimization_inputs": {"rt_ref_frame": rt, "calobject_warp": cal.warp_m},
                              "views": list(range(len(cal.images)))})


def fit_mrcal_splined(cal, board: Board, seed_fit: PeerFit | None = None, lensmodel=None) -> PeerFit:
    """mrcal LENSMODEL_SPLINED_STEREOGRAPHIC (:func:`splined_lensmodel`) on calibkit's corners,
    seeded from the simpler fit `seed_fit` (mrcal-opencv8 by default, fitted here if not
    given): a core and spline fitted linearly to its projection at the observed corners,
    its poses and board warp. Views the seed did not use take calibkit's poses; if the
    seed failed, calibkit's model seeds. The core is then locked, as mrcal's tool does.
    Corners outside the spline's knots (by calibkit's rays) are withheld."""
    import mrcal
    t0 = time.perf_counter()
    name = "mrcal-splined"
    lensmodel = lensmodel or splined_lensmodel(cal)
    if seed_fit is None:
        seed_fit = fit_mrcal_opencv8(cal, board)
    if not seed_fit.ok or "optimization_inputs" not in seed_fit.internals:
        seed_fit = _calibkit_seed(cal)
    try:
        si = seed_fit.internals["optimization_inputs"]
        rt = np.column_stack([cal.rvecs, cal.tvecs])
        for k, i in enumerate(seed_fit.internals.get("views") or range(len(cal.images))):
            rt[i] = si["rt_ref_frame"][k]
        _, _, rays = _views(cal)
        ux, uy = mrcal.knots_for_splined_models(lensmodel)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = 2.0 * rays[..., :2] / (1.0 + rays[..., 2:])
        use = (np.isfinite(u[..., 0]) & (u[..., 0] >= ux[1]) & (u[..., 0] <= ux[-2])
               & (u[..., 1] >= uy[1]) & (u[..., 1] <= uy[-2]))
        views, dropped, withheld = _select_views(cal, use, "outside the spline's knots")
        if len(views) < MIN_PEER_VIEWS:
            return PeerFit(name, lensmodel, False, f"fewer than {MIN_PEER_VIEWS} views inside the spline's knots",
                           images_dropped=dropped, seconds=time.perf_counter() - t0)
        obs = cal.observed[views]
        q = obs[use[views] & np.isfinite(obs[..., 0])]
        intr0 = _splined_seed(lensmodel, seed_fit.project, seed_fit.unproject, q)
        res = fit_mrcal(obs, board, cal.model.image_size, lensmodel, intrinsics0=intr0,
                        rt_ref_frame0=rt[views], calobject_warp0=si.get("calobject_warp"),
                        optimize_core=False, use=use[views])
    except Exception as e:
        return PeerFit(name, lensmodel, False, f"mrcal failed: {e.__class__.__name__}: {e}",
                       seconds=time.perf_counter() - t0)
    res["views"] = views
    reason = f"{withheld} corner(s) outside the spline's knots withheld" if withheld else ""
    return _mrcal_peer(name, res, [cal.images[i] for i in views], dropped, t0,
                       {"seed": seed_fit.name, "corners_withheld": withheld}, reason)


# ---- projection difference ---------------------------------------------------------------

def covered_region(cal, grid_x, grid_y) -> np.ndarray:
    """(H', W') bool: grid pixels inside the convex hull of at least one view's inlier corners.

    The hull of a view's corners is the image of the board's corner grid (its outer
    half square excluded); the union over views is the region the corners constrain.
    Beyond it every model is extrapolated.
    """
    import cv2
    w, h = cal.model.image_size
    mask = np.zeros((h, w), np.uint8)
    for qv, inl in zip(cal.observed, cal.inlier):
        pts = qv[inl & np.isfinite(qv[:, 0])]
        if len(pts) >= 3:
            hull = cv2.convexHull(np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2))
            cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    gx = np.clip(np.round(np.asarray(grid_x)).astype(int), 0, w - 1)
    gy = np.clip(np.round(np.asarray(grid_y)).astype(int), 0, h - 1)
    return mask[np.ix_(gy, gx)].astype(bool)


def grid_pixels(image_size, grid=GRID):
    """(grid_x (W',), grid_y (H',)): a regular grid from the first to the last pixel centre."""
    w, h = image_size
    return np.linspace(0.0, w - 1.0, int(grid[0])), np.linspace(0.0, h - 1.0, int(grid[1]))


def _kabsch(a, b):
    """Rotation R minimising sum |R a - b|^2, (N, 3) unit vectors."""
    H = a.T @ b
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    return Vt.T @ np.diag([1.0, 1.0, d]) @ U.T


def projection_diff(name, project_a, unproject_a, project_b, unproject_b, image_size, covered,
                    grid=GRID, threshold_px=None) -> ProjectionDiff:
    """The pixel difference between models A and B over a grid, after the best rotation.

    Grid pixels q are unprojected by A to rays v; the rotation R (p_B = R p_A, axis-angle)
    minimising sum |project_b(R v) - q|^2 over the covered grid pixels is fitted by
    scipy's least squares (started from the rotation that best aligns A's rays with B's
    rays through the same pixels); diff_px = |project_b(R v) - q|, NaN where either model
    cannot unproject or project. covered : (H', W') bool, or a callable(grid_x, grid_y).
    threshold_px : the verdict's tolerance (default THRESHOLD_FLOOR_PX). Covered pixels
    where either model gives NaN count as not agreeing.
    """
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation
    gx, gy = grid_pixels(image_size, grid)
    cov = covered(gx, gy) if callable(covered) else np.asarray(covered, bool)
    if cov.shape != (len(gy), len(gx)):
        raise ValueError(f"covered mask has shape {cov.shape}, grid is {(len(gy), len(gx))}")
    X, Y = np.meshgrid(gx, gy)
    q = np.column_stack([X.ravel(), Y.ravel()])
    va = _safe_call(unproject_a, q, 3)
    fa = np.all(np.isfinite(va), axis=1)
    va_f = np.where(fa[:, None], va, [0.0, 0.0, 1.0])
    sel = cov.ravel() & fa
    thr = float(THRESHOLD_FLOOR_PX if threshold_px is None else threshold_px)

    def project_all(rvec):
        R = Rotation.from_rotvec(rvec).as_matrix()
        out = _safe_call(project_b, va_f @ R.T, 2)
        out[~fa] = np.nan
        return out

    rvec = np.zeros(3)
    if sel.sum() >= 3:
        vb = _safe_call(unproject_b, q[sel], 3)
        both = np.all(np.isfinite(vb), axis=1)
        if both.sum() >= 3:
            rvec = Rotation.from_matrix(_kabsch(_unit(va[sel][both]), _unit(vb[both]))).as_rotvec()

        def resid(r):
            d = project_all(r)[sel] - q[sel]
            return np.where(np.isfinite(d), d, 10.0).ravel()  # a ray that leaves B's field costs 10 px

        sol = least_squares(resid, rvec, method="lm", x_scale=1e-3, xtol=1e-12, ftol=1e-12)
        rvec = sol.x
    proj = project_all(rvec)
    diff = np.linalg.norm(proj - q, axis=1).reshape(cov.shape)
    d_cov = diff[cov]
    fin = d_cov[np.isfinite(d_cov)]
    frac = float(np.mean(np.isfinite(d_cov) & (d_cov <= thr))) if d_cov.size else float("nan")
    med = float(np.median(fin)) if fin.size else float("nan")
    p95 = float(np.percentile(fin, 95)) if fin.size else float("nan")
    a, _, b = name.partition(" vs ")
    verdict = _verdict(a or name, b or "?", frac, thr, med, p95, np.linalg.norm(rvec), d_cov.size)
    return ProjectionDiff(name, gx, gy, diff, cov, np.asarray(rvec, dtype=np.float64), thr, frac, med, p95, verdict)


def _verdict(a, b, frac, thr, med, p95, angle, n_cov):
    if n_cov == 0:
        return f"{a} vs {b}: no covered region to compare over"
    if not np.isfinite(frac):
        return f"{a} vs {b}: cannot be compared"
    word = "agrees" if frac >= 0.9 else ("mostly agrees" if frac >= 0.5 else "disagrees")
    return (f"{a} {word} with {b} within {thr:.2f} px over {100 * frac:.0f}% of the observed region "
            f"(median {med:.3f} px, 95% {p95:.3f} px, rotation {math.degrees(angle):.3f} deg)")


def default_threshold(cal) -> float:
    """max(THRESHOLD_FLOOR_PX, sigma_px): see the module docstring."""
    s = float(cal.sigma_px)
    return max(THRESHOLD_FLOOR_PX, s) if np.isfinite(s) else THRESHOLD_FLOOR_PX


# ---- the whole cross-check ----------------------------------------------------------------

def _calibkit_entry(cal, name=None):
    st = cal.stats()
    return {"name": name or f"calibkit-{cal.model.lensmodel}", "lensmodel": cal.model.lensmodel, "ok": True,
            **st, "images_used": list(cal.images), "images_dropped": list(cal.rejected),
            "seconds": float(cal.seconds), "sigma_px": float(cal.sigma_px),
            "params": {"params": np.asarray(cal.model.params).tolist(),
                       "params_info": list(cal.model.params_info)}}


_FITTERS = {"opencv-fisheye": fit_opencv_fisheye, "opencv-omnidir": fit_opencv_omnidir,
            "mrcal-opencv8": fit_mrcal_opencv8}


def run_crosscheck(cal, board: Board, *, peers=PEERS, log=None, progress=False, reference=None,
                   grid=GRID, threshold_px=None) -> dict:
    """Fit every peer to `cal`'s corners and difference each against calibkit's model
    ("calibkit-ocamN vs <peer>": calibkit's rays through a grid of pixels, projected by the
    peer after the best rotation).

    reference : an optional CameraModel (e.g. an existing model file) to difference the peers
    against instead of cal.model; then one more diff, the reference vs cal.model, is added.
    Returns {"calibkit": stats, "fits": [PeerFit], "diffs": [ProjectionDiff], "threshold_px",
    "reference"}; a peer that fails is listed with ok=False and its reason, never raised.
    """
    say = log or (lambda s: None)
    unknown = [p for p in peers if p not in PEERS]
    if unknown:
        from .errors import CalibkitError
        raise CalibkitError(f"unknown peer(s) {', '.join(unknown)}; known: {', '.join(PEERS)}")
    thr = default_threshold(cal) if threshold_px is None else float(threshold_px)
    ck_name = f"calibkit-{cal.model.lensmodel}"
    fits = []
    it = peers
    if progress:
        from tqdm import tqdm
        it = tqdm(peers, desc="cross-check", unit="model", file=sys.stderr)
    for p in it:
        say(f"fitting {p}")
        if p == "mrcal-splined":
            # the simpler fit seeds, unless it fits clearly worse than calibkit (then calibkit does)
            seed = next((f for f in fits if f.name == "mrcal-opencv8"), None)
            if seed is None:
                seed = fit_mrcal_opencv8(cal, board)
            if not seed.ok or not seed.rms_px <= SEED_RMS_RATIO * cal.stats()["rms_px"]:
                seed = _calibkit_seed(cal)
            fit = fit_mrcal_splined(cal, board, seed_fit=seed)
        else:
            fit = _FITTERS[p](cal, board)
        fits.append(fit)
    ref_model = reference if reference is not None else cal.model
    ref_name = "model-file" if reference is not None else ck_name
    rp, ru = ocam_callables(ref_model)
    covered = covered_region(cal, *grid_pixels(cal.model.image_size, grid))
    diffs = []
    if reference is not None:
        cp, cu = ocam_callables(cal.model)
        diffs.append(projection_diff(f"{ref_name} vs {ck_name}", rp, ru, cp, cu, cal.model.image_size, covered,
                                     grid, thr))
    for f in fits:
        if not f.ok:
            continue
        say(f"projection difference {ref_name} vs {f.name}")
        diffs.append(projection_diff(f"{ref_name} vs {f.name}", rp, ru, f.project, f.unproject,
                                     cal.model.image_size, covered, grid, thr))
    return {"calibkit": _calibkit_entry(cal, ck_name), "fits": fits, "diffs": diffs, "threshold_px": thr,
            "reference": ref_name}


def _split_halves(n, seed):
    rng = np.random.default_rng(seed)
    perm = rng.permutation(n)
    a, b = np.sort(perm[: n // 2]), np.sort(perm[n // 2:])
    return a, b


def cross_validate(session_a, session_b=None, *, seed=0, order=4, log=None, grid=GRID, threshold_px=None) -> dict:
    """Calibrate twice on independent data and difference the two models.

    Two sessions of the same camera, or (session_b None) two seeded random halves of
    session_a's usable views. Both are calibrated by calibkit (ocam`order`); the diff
    is fitted and summarised over the region covered by BOTH (the intersection of the
    two covered regions): where both calibrations are supported by data. This is the
    honest repeatability of the calibration: its sampling error plus anything that
    changes between the two sets of photos.
    Returns {"mode", "a": stats, "b": stats, "diff": ProjectionDiff, "threshold_px"}.
    """
    from .boards import read_session
    from .calibration.pipeline import solve
    from .calibration.session import calibrate, usable_views
    from .detect import detect_session
    from .errors import CalibkitError
    say = log or (lambda s: None)
    if session_b is not None:
        say(f"calibrating {session_a}")
        cal_a = calibrate(session_a, order=order)
        say(f"calibrating {session_b}")
        cal_b = calibrate(session_b, order=order)
        mode = "sessions"
        la, lb = str(session_a), str(session_b)
        if tuple(cal_a.model.image_size) != tuple(cal_b.model.image_size):
            raise CalibkitError(f"the two sessions' image sizes differ ({cal_a.model.image_size} vs "
                                f"{cal_b.model.image_size}): not the same camera")
    else:
        s = read_session(session_a)
        q, names, _, size = usable_views(detect_session(s, progress=False), s.board)
        if q is None or len(names) < 6:
            raise CalibkitError(f"{s.path}: {0 if q is None else len(names)} usable view(s); halves need at least 6")
        ia, ib = _split_halves(len(names), seed)
        say(f"calibrating half A ({len(ia)} views) and half B ({len(ib)} views), seed {seed}")
        cal_a = solve(q[ia], [names[i] for i in ia], s.board, size, order=order)
        cal_b = solve(q[ib], [names[i] for i in ib], s.board, size, order=order)
        mode = "halves"
        la, lb = "half A", "half B"
    gx, gy = grid_pixels(cal_a.model.image_size, grid)
    cov = covered_region(cal_a, gx, gy) & covered_region(cal_b, gx, gy)
    thr = max(default_threshold(cal_a), default_threshold(cal_b)) if threshold_px is None else float(threshold_px)
    pa, ua = ocam_callables(cal_a.model)
    pb, ub = ocam_callables(cal_b.model)
    diff = projection_diff(f"{la} vs {lb}", pa, ua, pb, ub, cal_a.model.image_size, cov, grid, thr)
    return {"mode": mode, "seed": seed if session_b is None else None,
            "a": _calibkit_entry(cal_a, la), "b": _calibkit_entry(cal_b, lb), "diff": diff, "threshold_px": thr}


# ---- output ----------------------------------------------------------------------------------

def _jsonable(x):
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (np.floating,)):
        return _jsonable(float(x))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items() if not callable(v)}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (PeerFit, ProjectionDiff)):
        d = {k: getattr(x, k) for k in x.__dataclass_fields__ if k not in ("project", "unproject", "internals")}
        return _jsonable(d)
    if callable(x):
        return None
    return x


def crosscheck_to_json(result) -> dict:
    """A run_crosscheck or cross_validate result as plain JSON: NaN -> None, callables dropped."""
    return _jsonable(result)


def _short_lensmodel(lm):
    lm = lm.replace("LENSMODEL_", "")
    m = re.match(r"SPLINED_STEREOGRAPHIC_order=(\d+)_Nx=(\d+)_Ny=(\d+)_fov_x_deg=([\d.]+)", lm)
    return f"SPLINED_STEREOGRAPHIC o{m.group(1)} {m.group(2)}x{m.group(3)} {m.group(4)}deg" if m else lm


def _row(name, lensmodel, ok, rms, rms_all, med, mx, outl, n_img, secs, ratio, w=24):
    f = (lambda v: f"{v:7.3f}" if v is not None and np.isfinite(v) else "      -")
    lm = _short_lensmodel(lensmodel)
    if not ok:
        return f"{name:16s} {lm:{w}s}  failed"
    return (f"{name:16s} {lm:{w}s} {f(rms)} {f(rms_all)} {f(med)} {f(mx)} {outl:8d} {n_img:6d} "
            f"{secs:7.2f} {ratio:6.2f}")


def print_crosscheck(result, file=sys.stdout):
    """The human table and one verdict line per pair (or the cross-validation summary)."""
    p = (lambda *a: print(*a, file=file))
    if "diff" in result and "a" in result:
        a, b, d = result["a"], result["b"], result["diff"]
        p(f"cross-validation ({result['mode']}"
          + (f", seed {result['seed']}" if result.get("seed") is not None else "") + ")")
        for e in (a, b):
            p(f"  {e['name']}: {len(e['images_used'])} images, RMS {e['rms_px']:.3f} px, "
              f"{e['outliers']} outliers, sigma {e['sigma_px']:.3f} px")
        p(f"  {d.verdict}")
        if result["mode"] == "halves":
            p("  (one seeded random split of the views; other seeds give other splits and other figures)")
        return
    ck = result["calibkit"]
    w = max([len(_short_lensmodel(ck["lensmodel"]))] + [len(_short_lensmodel(f.lensmodel)) for f in result["fits"]])
    hdr = (f"{'model':16s} {'lens model':{w}s} {'RMS':>7s} {'RMS all':>7s} {'median':>7s} {'worst':>7s} "
           f"{'outliers':>8s} {'images':>6s} {'time s':>7s} {'ratio':>6s}")
    p("reprojection error on the same corners (Euclidean per corner, px; RMS over the fit's inliers, "
      "RMS all over every corner it was given; ratio = time / calibkit's)")
    p(hdr)
    base = ck["seconds"] or float("nan")
    p(_row(ck["name"], ck["lensmodel"], True, ck["rms_px"], ck["rms_all_px"], ck["median_px"], ck["max_px"],
           ck["outliers"], len(ck["images_used"]), ck["seconds"], 1.0, w))
    for f in result["fits"]:
        p(_row(f.name, f.lensmodel, f.ok, f.rms_px, f.rms_all_px, f.median_px, f.max_px, f.outliers,
               len(f.images_used), f.seconds, f.seconds / base, w))
    for f in result["fits"]:
        notes = [f.reason] if f.reason else []
        for d in f.images_dropped:
            notes.append(f"dropped {d['image']}: {d['reason']}")
        for n in notes:
            p(f"  {f.name}: {n}")
    p(f"projection difference after the best rotation, over the observed region "
      f"(threshold {result['threshold_px']:.2f} px):")
    for d in result["diffs"]:
        p(f"  {d.verdict}")


def cmd_crosscheck(session, model=None, report_dir=None, as_json=False, order=4, cross_validate_with=None,
                   seed=0, peers=PEERS) -> int:
    """`calibkit crosscheck SESSION [--model M] [--report DIR] [--json] [--order N]
    [--cross-validate halves|SESSION_B] [--seed S]`.

    The session is always calibrated (the peers are fitted to calibkit's corners and
    seeded from its result). model : an existing calibkit JSON / OCamCalib model file;
    given, the peers are differenced against IT (and one more line compares it with
    this calibration), which checks a model made elsewhere against independent fits on
    these corners. cross_validate_with : "halves" (two seeded random halves of SESSION)
    or a second session of the same camera: runs :func:`cross_validate` instead.
    Raises CalibkitError on bad input (the CLI prints it); returns 0.
    """
    import json
    import shlex
    from .boards import read_session
    from .calibration.session import calibrate
    from .errors import CalibkitError
    log = (lambda s: None) if as_json else (lambda s: print(f"calibkit: {s}", file=sys.stderr))
    if cross_validate_with is not None:
        other = None if str(cross_validate_with) == "halves" else cross_validate_with
        res = cross_validate(session, other, seed=seed, order=order, log=log)
        if as_json:
            print(json.dumps(crosscheck_to_json(res)))
        else:
            print_crosscheck(res)
        return 0
    s = read_session(session)
    ref = None
    if model is not None:
        from .lens.files import load_model
        ref = load_model(model)
    log(f"calibrating {s.path}")
    cal = calibrate(session, order=order, progress=not as_json, log=None)
    if ref is not None and tuple(ref.image_size) != tuple(cal.model.image_size):
        raise CalibkitError(f"{model}: image size {tuple(ref.image_size)} differs from the session's "
                            f"{tuple(cal.model.image_size)}")
    res = run_crosscheck(cal, s.board, peers=peers, log=log, reference=ref)
    if report_dir is not None:
        try:
            from .report import write_report
        except ImportError:
            print("calibkit: no report written: calibkit.report is not available in this build", file=sys.stderr)
        else:
            extra = {"model": ref} if ref is not None else {}
            path = write_report(report_dir, cal=cal, board=s.board, crosscheck=res,
                                command=shlex.join(["calibkit", "crosscheck", *sys.argv[2:]])
                                if len(sys.argv) > 1 and sys.argv[1] == "crosscheck" else None, **extra)
            log(f"report written to {path or report_dir}")
    if as_json:
        print(json.dumps(crosscheck_to_json(res)))
    else:
        print_crosscheck(res)
    return 0


def projection_difference(model, reference, q):
    """(N,) px between two models at pixels q (N, 2): the reference's rays through q,
    projected by `model` (exact path). No rotation between the two is fitted:
    this is the difference a user of either model in the same camera frame sees."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    return np.linalg.norm(model.world2cam(reference.cam2world(q), exact=True) - q, axis=1)
