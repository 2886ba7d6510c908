"""What every peer fit shares: the :class:`PeerFit` result, the corners calibkit
used, NaN-safe calls of a model's (project, unproject) pair, and OpenCV's inputs.

A model as callables: ``project(p)`` maps (N, 3) camera-frame points (x right,
y down, z forward; any depth) to (N, 2) pixels (x = column, y = row, 0-based),
``unproject(q)`` maps (N, 2) pixels to (N, 3) unit rays; both give NaN rows
where the model cannot (never a plausible number).
"""

import contextlib
import os
import re
import sys
from dataclasses import dataclass, field, fields
from typing import Callable

import numpy as np

from ..boards import board_points
from ..errorstats import error_stats
from ..jsonable import jsonable

THETA_LIMIT_DEG = 88.0      # corners this far off-axis (or more) are withheld from KB and OPENCV8
MIN_VIEW_FRACTION = 0.5     # a view left with fewer of its corners than this is dropped
MIN_PEER_VIEWS = 3
ROUNDTRIP_TOL_PX = 0.01     # an unprojection that does not project back this well is NaN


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

    def to_json(self) -> dict:
        """Plain JSON of the figures and parameters: no callables, no internals, NaN -> None."""
        return jsonable({f.name: getattr(self, f.name) for f in fields(self)
                         if f.name not in ("project", "unproject", "internals")})


def peer_stats(err, inlier) -> dict:
    """PeerFit's error figures (rms_px, median_px, max_px, rms_all_px) of err (V, N) px."""
    st = error_stats(err, inlier)
    return {k: st[k] for k in ("rms_px", "median_px", "max_px", "rms_all_px")}


# ---- calls ------------------------------------------------------------------------------

@contextlib.contextmanager
def quiet_stderr():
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


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def safe_call(fn, x, out_dim):
    """fn on the finite rows of x; NaN rows elsewhere (and wherever fn returns non-finite)."""
    x = np.asarray(x, dtype=np.float64)
    out = np.full((x.shape[0], out_dim), np.nan)
    ok = np.all(np.isfinite(x), axis=1)
    if ok.any():
        out[ok] = np.asarray(fn(x[ok]), dtype=np.float64).reshape(-1, out_dim)
    out[~np.all(np.isfinite(out), axis=1)] = np.nan
    return out


def roundtrip_checked(unproject, project, tol_px=ROUNDTRIP_TOL_PX):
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


def ocam_callables(model, exact=False):
    """(project, unproject) of a calibkit CameraModel, NaN outside its valid region.
    exact : world2cam's exact root instead of its fast inverse polynomial."""
    def project(p):
        return np.asarray(model.world2cam(np.asarray(p, dtype=np.float64).reshape(-1, 3), exact=exact))

    def unproject(q):
        return np.asarray(model.cam2world(np.asarray(q, dtype=np.float64).reshape(-1, 2)))

    return project, unproject


# ---- the corners calibkit used ----------------------------------------------------------

def corners_used(cal):
    """(V, N, 2) corners calibkit used (all observed, its outliers included), names, rays (V, N, 3)."""
    q = np.asarray(cal.observed, dtype=np.float64)
    rays = cal.model.cam2world(q.reshape(-1, 2)).reshape(q.shape[:2] + (3,))
    return q, list(cal.images), rays


def off_axis_deg(rays):
    """Angle between each ray (..., 3) and the optical axis, deg."""
    return np.degrees(np.arccos(np.clip(rays[..., 2], -1, 1)))


def select_views(cal, use, why):
    """Views keeping at least half their observed corners (and 4) under `use` (V, N):
    (views, dropped [{"image", "reason"}], corners withheld from the views kept)."""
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


# ---- OpenCV's inputs and errors ---------------------------------------------------------

def opencv_obj_img(P, q, masks):
    """OpenCV's per-view object points (M, 1, 3) and image points (M, 1, 2) under masks (V, N)."""
    obj = [np.ascontiguousarray(P[m].reshape(-1, 1, 3)) for m in masks]
    img = [np.ascontiguousarray(qv[m].reshape(-1, 1, 2)) for qv, m in zip(q, masks)]
    return obj, img


def opencv_board(cal, board, board_warp):
    """(N, 3) board points for OpenCV, which cannot estimate a board's bow, and the bow used:
    flat (None), or bowed as calibkit estimated it (mrcal's warp model, which mrcal's own
    fits estimate independently)."""
    P = board_points(board).astype(np.float64)
    if board_warp == "calibkit" and cal.warp_m is not None:
        from ..calibration.residuals import warped_board
        extent = np.array([(board.cols - 1) * board.square_m, (board.rows - 1) * board.square_m])
        P = warped_board(P, cal.warp_m, extent)
        return P, [float(v) for v in cal.warp_m]
    if board_warp not in (None, "flat", "calibkit"):
        raise ValueError(f"board_warp {board_warp!r}: 'calibkit' or 'flat'")
    return P, None


def cv_error_text(e) -> str:
    """One line from a cv2.error: 'function: message' from its attributes (e.func's last
    name; the first line of e.err, which OpenCV 5's checks start with '>'; e.code -215 is
    a failed assertion)."""
    lines = [ln.lstrip(">").strip() for ln in str(getattr(e, "err", "") or "").splitlines()]
    msg = next((ln for ln in lines if ln), "")
    msg = re.sub(r"\s*\(expected:.*$|,\s*where\s*$", "", msg).strip()
    if getattr(e, "code", None) == -215:  # cv2.Error.StsAssert
        msg = f"assertion {msg} failed"
    func = str(getattr(e, "func", "") or "")
    names = re.findall(r"(\w+)\s*\(", func)
    fname = names[-1] if names else func
    text = f"{fname}: {msg}" if fname else msg
    return re.sub(r"\s+", " ", text).strip()[:200]
