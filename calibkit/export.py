"""Exports of a calibkit model to other libraries' files, each with its fit error stated.

``calibkit export MODEL --to calibkit|ocamcalib|mrcal|opencv-fisheye -o FILE``

- ``calibkit``: the versioned JSON (exact).
- ``ocamcalib``: OCamCalib's ``calib_results.txt``; the direct polynomial is exact, the
  stated error is that of the inverse polynomial (``invpol``) OCamCalib's world2cam uses.
- ``mrcal``: a ``.cameramodel`` with the better of a splined-stereographic and an
  ``LENSMODEL_OPENCV8`` fit of calibkit's projection, over the model's valid field of view.
- ``opencv-fisheye``: a ``cv2.FileStorage`` YAML (K 3x3, D 4x1, image size) of a
  Kannala-Brandt fit over the largest field of view it represents to the tolerance.

The **region** of an export is every pixel inside the image whose ray is at most
``fov_deg / 2`` off the optical axis (the model's valid region when ``fov_deg`` is the
model's field of view). The **fit error** is the Euclidean distance, px, between the
target's projection of calibkit's ray through a pixel and that pixel, measured on a
dense grid (a third of the fit grid's step, offset from it) plus the region's boundary,
using the target library's own code on the numbers exactly as written to the file.
An export whose worst error over its region exceeds the tolerance (0.1 px) is refused:
CalibkitError says the achieved error and the largest region that would pass, and
nothing is written. Targets do not rotate the camera frame: OCam's affine d, e (a
stretch that is not along the image axes) stays in the error of models that cannot
represent it (OpenCV's and mrcal's OPENCV8 K have no such term).
"""

import io
import json
import math
import re
import time
from dataclasses import asdict, dataclass

import numpy as np

from . import atomic
from .errors import CalibkitError

TOL_PX = 0.1
TARGETS = ("calibkit", "ocamcalib", "mrcal", "opencv-fisheye")
SPLINED = "LENSMODEL_SPLINED_STEREOGRAPHIC"
DEFAULT_CANDIDATES = ("LENSMODEL_OPENCV8", SPLINED)
KB_LENSMODEL = "KANNALA_BRANDT4"
# cv2.fisheye.projectPoints normalises by z: a ray at or past 90 deg lands mirrored
# on the wrong side of the centre, so Kannala-Brandt in OpenCV stops short of 90 deg.
KB_THETA_CAP = math.radians(89.5)
# mrcal's OPENCVn models are pinhole plus distortion of (x/z, y/z): hopeless near 90 deg.
PINHOLE_THETA_CAP = math.radians(85.0)
MIN_FOV_DEG = 10.0           # an opencv-fisheye export that holds over less is refused
SEARCH_RESOLUTION_DEG = 0.25  # of the full field of view, when a region limit is searched
SEARCH_GUARD = 0.98           # a searched region's measured max stays below 98 % of the tolerance
SPLINE_NX_START, SPLINE_NX_MAX = 24, 80


@dataclass
class ExportFit:
    """What an export achieved: the target's fit to calibkit's projection over its region."""
    target: str        # "calibkit" | "ocamcalib" | "mrcal" | "opencv-fisheye"
    lensmodel: str     # e.g. "LENSMODEL_SPLINED_STEREOGRAPHIC_order=3_Nx=..." or "KANNALA_BRANDT4"
    fov_deg: float     # full field of view of the region (theta <= fov/2, inside the image)
    rms_px: float
    max_px: float
    ok: bool           # max_px <= tol_px
    note: str
    tol_px: float = TOL_PX
    samples: int = 0   # pixels the error was measured on
    holds_fov_deg: float | None = None  # when not ok: the largest region found to pass (None: none)

    def to_dict(self) -> dict:
        return asdict(self)

    def summary(self) -> str:
        return (f"{self.target}: {self.lensmodel} over {self.fov_deg:.1f} deg (theta <= "
                f"{self.fov_deg / 2:.2f} deg, inside the image): fit error rms {self.rms_px:.4f} px,"
                f" max {self.max_px:.4f} px ({'within' if self.ok else 'beyond'} {self.tol_px:g} px)")


# ---- sampling calibkit's projection ---------------------------------------------------

def _padded(fn, x, dim_out):
    """fn on x padded to a power-of-two length, so jax compiles a few shapes, not one per call."""
    n = len(x)
    size = max(1024, 1 << max(0, (n - 1)).bit_length())
    pad = np.zeros((size, x.shape[1]))
    pad[:n] = x
    if x.shape[1] == 3:
        pad[n:, 2] = 1.0
    out, ok = fn(pad)
    return np.array(out)[:n].reshape(n, dim_out), np.array(ok)[:n]


def _rays(model, q):
    return _padded(lambda a: model.cam2world(a, with_mask=True), np.asarray(q, float).reshape(-1, 2), 3)


def _pixels(model, v):
    return _padded(lambda a: model.world2cam(a, exact=True, with_mask=True), np.asarray(v, float).reshape(-1, 3), 2)


def _theta(v):
    return np.arctan2(np.linalg.norm(v[:, :2], axis=1), v[:, 2])


def _in_image(model, q):
    w, h = model.image_size
    with np.errstate(invalid="ignore"):
        return (np.isfinite(q).all(axis=1) & (q[:, 0] >= -0.5) & (q[:, 0] <= w - 0.5)
                & (q[:, 1] >= -0.5) & (q[:, 1] <= h - 0.5))


class _Region:
    """Pixels of a model's valid region with their rays and off-axis angles, at a fit
    density and at a denser, offset evaluation density; subsets by a theta limit."""

    def __init__(self, model, fit_cells=128, eval_factor=3.0):
        self.model = model
        w, h = model.image_size
        self.step = max(w, h) / fit_cells
        self.fit = self._grid(self.step, 0.0)
        self.eval = self._grid(self.step / eval_factor, 0.37 * self.step / eval_factor)
        self.theta_max = float(min(model.theta_max, max(self.fit[2].max(), self.eval[2].max())))

    def _grid(self, step, offset):
        w, h = self.model.image_size
        xs = np.unique(np.concatenate([[-0.5], np.arange(-0.5 + offset, w - 0.5, step), [w - 0.5]]))
        ys = np.unique(np.concatenate([[-0.5], np.arange(-0.5 + offset, h - 0.5, step), [h - 0.5]]))
        q = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        q = np.concatenate([q, self.model.center[None]])  # the centre itself
        v, ok = _rays(self.model, q)
        q, v = q[ok], v[ok]
        return q, v, _theta(v)

    def cone(self, theta_lim, n=720):
        """Directions exactly theta_lim off axis that land inside the image, and their pixels."""
        if theta_lim >= self.model.theta_max:
            return np.zeros((0, 2)), np.zeros((0, 3))
        az = np.linspace(0, 2 * np.pi, n, endpoint=False)
        v = np.stack([np.sin(theta_lim) * np.cos(az), np.sin(theta_lim) * np.sin(az),
                      np.full(n, np.cos(theta_lim))], 1)
        q, ok = _pixels(self.model, v)
        keep = ok & _in_image(self.model, q)
        return q[keep], v[keep]

    def samples(self, theta_lim, which="fit"):
        q, v, th = self.fit if which == "fit" else self.eval
        sel = th <= theta_lim
        qc, vc = self.cone(theta_lim, 360 if which == "fit" else 1440)
        return np.concatenate([q[sel], qc]), np.concatenate([v[sel], vc])

    def limit_for(self, fov_deg):
        """theta limit (rad) of a requested full field of view; the whole region for None."""
        if fov_deg is None:
            return self.theta_max
        lim = math.radians(float(fov_deg)) / 2
        if not (0 < lim <= self.theta_max * (1 + 1e-9)):
            raise CalibkitError(f"requested field of view {fov_deg:g} deg is outside (0, {2 * math.degrees(self.theta_max):.2f}]"
                                " deg, the model's field of view inside the image")
        return min(lim, self.theta_max)


def _errors(q_target, q_ref):
    e = np.linalg.norm(np.asarray(q_target, float) - q_ref, axis=1)
    return np.where(np.isfinite(e), e, np.inf)


def _stats(e):
    return float(np.sqrt(np.mean(np.square(e)))) if e.size else 0.0, float(e.max()) if e.size else 0.0


def _largest_passing(fit_at, lo, hi, tol, resolution=math.radians(SEARCH_RESOLUTION_DEG / 2)):
    """Largest theta limit in [lo, hi] whose fit passes (max <= tol, less a guard band for
    what lies between the samples), by bisection; (limit, fit there), or (None, None) when
    even lo fails. fit_at(lim) -> (fit, result)."""
    tol = tol * SEARCH_GUARD
    top = fit_at(hi)
    if top[0].max_px <= tol:
        return hi, top
    bottom = fit_at(lo)
    if bottom[0].max_px > tol:
        return None, None
    good = (lo, bottom)
    while hi - lo > resolution:
        mid = 0.5 * (lo + hi)
        r = fit_at(mid)
        if r[0].max_px <= tol:
            lo, good = mid, (mid, r)
        else:
            hi = mid
    return good


def _holds_to(theta, err, tol):
    """Largest theta such that every sample at or inside it has error <= tol (0 if none)."""
    order = np.argsort(theta)
    run = np.maximum.accumulate(err[order])
    n = int(np.searchsorted(run, tol, side="right"))
    return 0.0 if n == 0 else float(theta[order][n - 1])


def _rad2fov(theta):
    return 2 * math.degrees(theta)


# ---- mrcal -----------------------------------------------------------------------------

def _stereographic_u(v):
    """mrcal's normalised stereographic coordinates of unit rays: 2 tan(theta/2) * azimuth."""
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    return 2 * v[:, :2] / (1 + v[:, 2:3])


def _bspline3(t):
    """Uniform cubic B-spline weights (N, 4) at fractional positions t (N,)."""
    t2, t3 = t * t, t * t * t
    return np.stack([(1 - t) ** 3, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], 1) / 6


def _spline_design(u, kx, ky, nx, ny):
    """Sparse (2N, 2 nx ny) map from knot values to (u + du) of mrcal's order-3 splined model:
    intrinsics[4 + 2 (iy nx + ix) + xy]; a point uses the 4x4 knots around its cell, the cell
    clamped to the domain as mrcal clamps (verified against mrcal.project by the evaluation)."""
    import scipy.sparse as sps
    h = kx[1] - kx[0]
    ix = np.clip(np.floor((u[:, 0] - kx[0]) / h).astype(int), 1, nx - 3)
    iy = np.clip(np.floor((u[:, 1] - ky[0]) / h).astype(int), 1, ny - 3)
    bx = _bspline3((u[:, 0] - kx[ix]) / h)
    by = _bspline3((u[:, 1] - ky[iy]) / h)
    n = len(u)
    w = (by[:, :, None] * bx[:, None, :]).reshape(n, 16)
    knot = ((iy[:, None, None] - 1 + np.arange(4)[None, :, None]) * nx
            + (ix[:, None, None] - 1 + np.arange(4)[None, None, :])).reshape(n, 16)
    rows = np.concatenate([np.repeat(2 * np.arange(n), 16), np.repeat(2 * np.arange(n) + 1, 16)])
    cols = np.concatenate([(2 * knot).ravel(), (2 * knot + 1).ravel()])
    return sps.csr_matrix((np.concatenate([w.ravel(), w.ravel()]), (rows, cols)), shape=(2 * n, 2 * nx * ny))


def _second_differences(nx, ny):
    import scipy.sparse as sps
    k = np.arange(2 * nx * ny).reshape(ny, nx, 2)
    blocks = []
    for a, b, c in ((k[:, :-2], k[:, 1:-1], k[:, 2:]), (k[:-2], k[1:-1], k[2:])):
        m = a.size
        blocks.append(sps.csr_matrix((np.tile([1.0, -2.0, 1.0], m),
                                      (np.repeat(np.arange(m), 3), np.stack([a.ravel(), b.ravel(), c.ravel()], 1).ravel())),
                                     shape=(m, 2 * nx * ny)))
    return sps.vstack(blocks)


def _parse_splined(lensmodel):
    m = re.fullmatch(r"LENSMODEL_SPLINED_STEREOGRAPHIC_order=(\d+)_Nx=(\d+)_Ny=(\d+)_fov_x_deg=(\d+)", lensmodel)
    if not m:
        return None
    order, nx, ny, fov = (int(g) for g in m.groups())
    if order != 3 or nx < 4 or ny < 4 or not 0 < fov < 360:  # mrcal aborts the process below 4 knots
        raise CalibkitError(f"{lensmodel}: calibkit fits order=3 splined models with Nx, Ny >= 4 and 0 < fov_x_deg < 360")
    return nx, ny, fov


def _splined_config(u, nx):
    """fov_x_deg and Ny for nx knots across, so that every sample u lies inside the spline's domain."""
    umx, umy = np.abs(u).max(axis=0) * 1.02 + 1e-9
    fov = math.ceil(math.degrees(4 * math.atan(umx / 2)))
    if fov >= 360:
        raise CalibkitError("the field of view is too wide for mrcal's splined stereographic model")
    spacing = 2 * (2 * math.tan(math.radians(fov) / 4)) / (nx - 3)
    ny = max(4, 3 + math.ceil(2 * umy / spacing))
    return f"{SPLINED}_order=3_Nx={nx}_Ny={ny}_fov_x_deg={fov}"


def _fit_splined_once(model, q, v, lensmodel):
    """Knots of a splined model by linear least squares (the core fixed at the OCam centre
    and a0, as mrcal-convert-lensmodel fixes it: the spline makes the core redundant), with a
    weak second-difference smoothness that only decides knots no sample constrains."""
    import mrcal
    import scipy.sparse as sps
    import scipy.sparse.linalg as spl
    nx, ny, _ = _parse_splined(lensmodel)
    kx, ky = (np.asarray(k) for k in mrcal.knots_for_splined_models(lensmodel))
    o = model.order
    core = np.array([model.params[0], model.params[0], model.params[o], model.params[o + 1]])
    u = _stereographic_u(v)
    B = _spline_design(u, kx, ky, nx, ny)
    # (q - c) / f - u = du  at each sample, in u units (one row per pixel coordinate)
    r = ((q - core[2:]) / core[:2] - u).reshape(-1)
    BtB = (B.T @ B).tocsc()
    scale = float(BtB.diagonal().mean())
    D = _second_differences(nx, ny)
    A = BtB + 1e-6 * scale * (D.T @ D) + 1e-10 * scale * sps.identity(BtB.shape[0], format="csc")
    knots = spl.spsolve(A.tocsc(), B.T @ r)
    return np.concatenate([core, knots])


def _fit_core_model(model, q, v, lensmodel):
    """Nonlinear least squares of an mrcal model with a core (OPENCVn, ...) on mrcal.project,
    its exact gradients as the Jacobian."""
    import mrcal
    from scipy.optimize import least_squares
    o = model.order
    n = mrcal.lensmodel_num_params(lensmodel)
    x0 = np.concatenate([[model.params[0], model.params[0], model.params[o], model.params[o + 1]], np.zeros(n - 4)])
    v = np.ascontiguousarray(v)

    def fun(x):
        return (mrcal.project(v, lensmodel, x) - q).reshape(-1)

    def jac(x):
        return mrcal.project(v, lensmodel, x, get_gradients=True)[2].reshape(-1, n)

    sol = least_squares(fun, x0, jac=jac, method="lm", xtol=1e-14, ftol=1e-14, gtol=1e-14, max_nfev=400)
    return sol.x


def _mrcal_text(lensmodel, intrinsics, model, note, region=None):
    import mrcal
    cm = mrcal.cameramodel(intrinsics=(lensmodel, np.asarray(intrinsics, float)),
                           imagersize=np.array(model.image_size, dtype=np.int32),
                           valid_intrinsics_region=region)
    f = io.StringIO()
    cm.write(f, note=note)
    return f.getvalue()


def _read_mrcal_text(text):
    import mrcal
    return mrcal.cameramodel(io.StringIO(text))


def _evaluate_mrcal(region, lensmodel, intrinsics, theta_lim):
    """Error of an mrcal model with the intrinsics exactly as mrcal writes them (10 digits)."""
    import mrcal
    cm = _read_mrcal_text(_mrcal_text(lensmodel, intrinsics, region.model, None))
    lm, x = cm.intrinsics()
    q, v = region.samples(theta_lim, "eval")
    e = _errors(mrcal.project(np.ascontiguousarray(v), lm, x), q)
    return e, q, v, x


def _mrcal_candidate(region, name, theta_lim, tol, log):
    """Fit one candidate over theta <= theta_lim: (ExportFit, (lensmodel, intrinsics)) or None
    when the candidate cannot reach the region."""
    import mrcal
    q, v = region.samples(theta_lim, "fit")
    if name.startswith(SPLINED):
        if name != SPLINED:                      # an explicit configuration
            cfgs = [name]
            _parse_splined(name)
        else:
            cfgs = None
        nx, best = SPLINE_NX_START, None
        u_fit = _stereographic_u(v)
        for _ in range(6):
            lm = cfgs[0] if cfgs else _splined_config(u_fit, nx)
            nx = _parse_splined(lm)[0]
            kx, ky = mrcal.knots_for_splined_models(lm)
            h = kx[1] - kx[0]
            # a stereographic grid too, so every knot cell holds samples however the lens compresses
            qa, va = _u_grid_samples(region, kx, ky, h / 3, theta_lim)
            x = _fit_splined_once(region.model, np.concatenate([q, qa]), np.concatenate([v, va]), lm)
            e, *_, x = _evaluate_mrcal(region, lm, x, theta_lim)
            rms, mx = _stats(e)
            log.append(f"{lm}: rms {rms:.4f} max {mx:.4f} px")
            if best is None or mx < best[1]:
                best = (lm, mx, rms, x, e.size)
            if cfgs or mx <= tol / 2 or nx >= SPLINE_NX_MAX:
                break
            # the spline's error falls about as the cube of the knot spacing (centre kink of |s|^3)
            grow = (mx / (tol / 2)) ** (1 / 3) * 1.1
            nx = int(min(SPLINE_NX_MAX, max(nx + 4, 3 + math.ceil((nx - 3) * grow))))
        lm, mx, rms, x, n = best
    else:
        meta = mrcal.lensmodel_metadata_and_config(name)
        if not meta["has_core"] or not meta["has_gradients"]:
            raise CalibkitError(f"{name}: calibkit fits mrcal models with a core and gradients (OPENCVn, splined)")
        if not meta["can_project_behind_camera"] and theta_lim > PINHOLE_THETA_CAP:
            log.append(f"{name}: cannot reach {math.degrees(theta_lim):.1f} deg off axis (pinhole-based, <= "
                       f"{math.degrees(PINHOLE_THETA_CAP):.0f} deg)")
            return None
        x = _fit_core_model(region.model, q, v, name)
        e, *_, x = _evaluate_mrcal(region, name, x, theta_lim)
        rms, mx = _stats(e)
        lm, n = name, e.size
        log.append(f"{lm}: rms {rms:.4f} max {mx:.4f} px")
    fit = ExportFit("mrcal", lm, _rad2fov(theta_lim), rms, mx, mx <= tol, "", tol, n)
    return fit, (lm, x)


def _u_grid_samples(region, kx, ky, step, theta_lim):
    import mrcal
    xs = np.arange(kx[0], kx[-1], step)
    ys = np.arange(ky[0], ky[-1], step)
    u = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    v = mrcal.unproject_stereographic(np.ascontiguousarray(u))
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    keep = _theta(v) <= theta_lim
    v = v[keep]
    q, ok = _pixels(region.model, v)
    ok &= _in_image(region.model, q)
    return q[ok], v[ok]


def _region_contour(model, theta_lim, n=120):
    """Closed polygon (pixels) of the region: the image rectangle cut by the theta_lim ellipse
    (rho = rho(theta_lim) through the affine), star-shaped about the centre."""
    from .lens.model import _exact_rho
    w, h = model.image_size
    c = model.center
    o = model.order
    A = np.array([[1.0, model.params[o + 4]], [model.params[o + 3], model.params[o + 2]]])
    rho = float(_exact_rho(model.params, o, np.array([min(theta_lim, model.theta_max)]), model.rho_max)[0])
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    ang = np.sort(np.concatenate([np.linspace(-np.pi, np.pi, n, endpoint=False),
                                  np.arctan2(corners[:, 1] - c[1], corners[:, 0] - c[0])]))
    d = np.stack([np.cos(ang), np.sin(ang)], 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        tx = np.where(d[:, 0] > 0, (w - 0.5 - c[0]) / d[:, 0], np.where(d[:, 0] < 0, (-0.5 - c[0]) / d[:, 0], np.inf))
        ty = np.where(d[:, 1] > 0, (h - 0.5 - c[1]) / d[:, 1], np.where(d[:, 1] < 0, (-0.5 - c[1]) / d[:, 1], np.inf))
    s = np.linalg.solve(A, d.T).T                     # sensor direction of each pixel direction
    te = rho / np.linalg.norm(s, axis=1)
    t = np.minimum(np.minimum(tx, ty), te)
    pts = c + d * t[:, None]
    return np.concatenate([pts, pts[:1]])


def fit_mrcal_model(model, candidates=DEFAULT_CANDIDATES, fov_deg=None, tol_px=TOL_PX, region=None):
    """Fit mrcal models to calibkit's projection over theta <= fov/2 inside the image (the
    model's whole valid region by default) and pick the better (smaller worst error).

    candidates : mrcal lens model names; "LENSMODEL_SPLINED_STEREOGRAPHIC" alone chooses
    fov_x_deg from the region (every sample inside the spline's domain) and grows Nx until
    the worst error is below tol/2 (Nx <= 80); a full splined name is used as given.
    Pinhole-based models (OPENCVn) are not tried beyond 85 deg off axis.
    Returns (mrcal.cameramodel, ExportFit); the cameramodel is what export_model writes,
    its note (the file's comment) and valid_intrinsics_region state the region and the error.
    """
    region = region or _Region(model)
    theta_lim = region.limit_for(fov_deg)
    log, fits = [], []
    for name in candidates:
        r = _mrcal_candidate(region, name, theta_lim, tol_px, log)
        if r is not None:
            fits.append(r)
    if not fits:
        raise CalibkitError(f"no mrcal candidate among {', '.join(candidates)} can represent "
                            f"{_rad2fov(theta_lim):.1f} deg")
    fit, (lm, x) = min(fits, key=lambda f: f[0].max_px)
    fit.note = "; ".join(log)
    if not fit.ok:
        e, q, v, _ = _evaluate_mrcal(region, lm, x, theta_lim)
        holds = _rad2fov(_holds_to(_theta(v), e, tol_px))
        fit.holds_fov_deg = holds if holds >= MIN_FOV_DEG else None
        fit.note += f"; this fit already holds to {tol_px:g} px over {holds:.1f} deg"
    cm = _read_mrcal_text(_mrcal_text(lm, x, model, _mrcal_note(model, fit),
                                      _region_contour(model, theta_lim)))
    return cm, fit


def _source_name(model):
    p = model.provenance or {}
    return str(p.get("model_path") or p.get("source") or p.get("session") or "calibkit model")


def _mrcal_note(model, fit):
    from .lens.files import calibkit_version, now_iso
    return (f"exported by calibkit {calibkit_version()} on {now_iso()} from {_source_name(model)} "
            f"({model.lensmodel}, {model.fov_deg:.2f} deg field of view)\n"
            f"fit of calibkit's projection over theta <= {fit.fov_deg / 2:.3f} deg inside the image "
            f"(field of view {fit.fov_deg:.2f} deg; valid_intrinsics_region is that region):\n"
            f"  rms {fit.rms_px:.4f} px, max {fit.max_px:.4f} px over {fit.samples} pixels"
            f" (tolerance {fit.tol_px:g} px)\n"
            "conventions: pixels 0-based, integer = pixel centre; camera x right, y down, z forward")


# ---- OpenCV fisheye (Kannala-Brandt) -----------------------------------------------------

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
    o = model.order
    th = _theta(v)
    rho = np.linalg.norm(np.linalg.solve(np.array([[1.0, model.params[o + 4]], [model.params[o + 3], model.params[o + 2]]]),
                                         (q - model.center).T).T, axis=1)
    # linear start: rho = f (theta + k1 theta^3 + ...) with fx = fy = f
    M = np.stack([th ** (2 * i + 1) for i in range(5)], 1)
    c = np.linalg.lstsq(M, rho, rcond=None)[0]
    f = c[0]
    p0 = np.array([f, f * model.params[o + 2], model.params[o], model.params[o + 1], *(c[1:] / f)])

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


def _kb_fit_at(region, theta_lim, tol):
    q, v = region.samples(theta_lim, "fit")
    p = _fit_kb(region.model, q, v)
    K, D = _kb_K_D(p)
    K, D = _yaml_roundtrip(K, D)  # the numbers as the file holds them
    qe, ve = region.samples(theta_lim, "eval")
    e = _errors(_cv2_project(K, D, ve), qe)
    rms, mx = _stats(e)
    # theta_d(theta) must increase over the region, or cv2.fisheye.undistortPoints cannot invert it
    t = np.linspace(0, theta_lim, 2001)
    t2 = t * t
    monotone = bool(np.all(np.diff(t * (1 + t2 * (D[0] + t2 * (D[1] + t2 * (D[2] + t2 * D[3]))))) > 0))
    if not monotone:
        mx = float("inf")
    fit = ExportFit("opencv-fisheye", KB_LENSMODEL, _rad2fov(theta_lim), rms, mx, mx <= tol,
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
    represented and stay in the error. The error is measured with cv2.fisheye.projectPoints on
    K, D exactly as the YAML holds them. Returns (K (3, 3), D (4,), ExportFit); when nothing
    passes, the fit over the requested (or smallest searched) region, ok False.
    """
    region = region or _Region(model)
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
                                f"at or beyond 90 deg off axis mirrored (at most {_rad2fov(KB_THETA_CAP):.0f} deg)")
        fit, (K, D) = fit_at(lim)
        if not fit.ok:
            best, r = _largest_passing(fit_at, math.radians(MIN_FOV_DEG / 2), lim, tol_px)
            fit.holds_fov_deg = None if best is None else _rad2fov(best)
            fit.note = _join(fit.note, f"holds to {tol_px:g} px up to {_rad2fov(best):.1f} deg" if best
                             else f"no region of {MIN_FOV_DEG:g} deg or more holds to {tol_px:g} px")
        return K, D, fit
    best, r = _largest_passing(fit_at, math.radians(MIN_FOV_DEG / 2), cap, tol_px)
    if best is None:
        fit, (K, D) = fit_at(math.radians(MIN_FOV_DEG / 2))
        fit.note = _join(fit.note, f"no region of {MIN_FOV_DEG:g} deg or more holds to {tol_px:g} px")
        return K, D, fit
    fit, (K, D) = r
    limits = []
    if best >= cap - 1e-12:
        limits.append("the model's field of view inside the image" if cap < KB_THETA_CAP
                      else f"OpenCV's fisheye limit ({_rad2fov(KB_THETA_CAP):.0f} deg: it divides by z)")
    else:
        wider = [f for lim, (f, _) in cache.items() if lim > best]
        nxt = min(wider, key=lambda f: f.fov_deg) if wider else None
        limits.append(f"the largest region within {tol_px:g} px less a {100 * (1 - SEARCH_GUARD):.0f} % guard band" +
                      (f" (at {nxt.fov_deg:.2f} deg the max is {nxt.max_px:.4f} px)" if nxt else ""))
    o = model.order
    d, e = model.params[o + 3], model.params[o + 4]
    aff = f"; OCam's d={d:.3g}, e={e:.3g} are not representable by K (skew 0)" if abs(d) + abs(e) > 0 else ""
    fit.note = _join(fit.note, f"region limited by {limits[0]}{aff}")
    return K, D, fit


def _join(a, b):
    return f"{a}; {b}" if a else b


def opencv_fisheye_text(model, K, D, fit) -> str:
    import cv2
    from .lens.files import CONVENTIONS, calibkit_version, now_iso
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
    fs.write("source_model", _source_name(model))
    fs.write("source_lensmodel", model.lensmodel)
    fs.write("source_fov_deg", float(model.fov_deg))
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


# ---- OCamCalib, calibkit ----------------------------------------------------------------

def _ocamcalib_fit(model, text, region, tol):
    """The error of OCamCalib's world2cam with the invpol exactly as written in `text`."""
    rows = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    inv = np.array([float(t) for t in rows[1].split()[1:]])
    q, v = region.samples(region.theta_max, "eval")
    o = model.order
    A = np.array([[1.0, model.params[o + 4]], [model.params[o + 3], model.params[o + 2]]])
    nxy = np.linalg.norm(v[:, :2], axis=1)
    th = np.arctan2(nxy, v[:, 2])
    rho = np.polynomial.polynomial.polyval(th - np.pi / 2, inv)   # OCamCalib: theta' = atan(z_ocam / |xy|)
    s = rho[:, None] * np.where(nxy[:, None] > 0, v[:, :2] / np.maximum(nxy, 1e-300)[:, None], 0.0)
    e = _errors(s @ A.T + model.center, q)
    rms, mx = _stats(e)
    return ExportFit("ocamcalib", model.lensmodel, _rad2fov(region.theta_max), rms, mx, mx <= tol,
                     f"direct polynomial exact (15 digits); error is OCamCalib's world2cam with invpol "
                     f"of degree {len(inv) - 1}", tol, e.size)


def _calibkit_fit(model, text, region, tol):
    from .lens.files import model_from_dict
    back = model_from_dict(json.loads(text), "export")
    q, v = region.samples(region.theta_max, "eval")
    e = _errors(back.world2cam(v), model.world2cam(v))
    rms, mx = _stats(e)
    return ExportFit("calibkit", model.lensmodel, _rad2fov(region.theta_max), rms, mx, mx <= tol,
                     f"exact copy (reloaded projection identical); its fast inverse is within "
                     f"{model.fast_error_px:.2g} px of the exact one", tol, e.size)


# ---- export -----------------------------------------------------------------------------

def _refuse(target, fit):
    largest = None if fit.holds_fov_deg is None else math.floor(fit.holds_fov_deg * 10) / 10
    where = (f"it holds to {fit.tol_px:g} px over {largest:.1f} deg (export that region: --fov {largest:g})" if largest
             else f"no region of {MIN_FOV_DEG:g} deg or more holds to {fit.tol_px:g} px")
    return CalibkitError(f"{target} export refused, nothing written: {fit.lensmodel} over {fit.fov_deg:.1f} deg "
                         f"has a worst error of {fit.max_px:.3g} px (rms {fit.rms_px:.3g}) > {fit.tol_px:g} px; {where}")


def export_model(model, target, path, fov_deg=None, tol_px=TOL_PX, candidates=DEFAULT_CANDIDATES,
                 source=None) -> ExportFit:
    """Write `model` as `target` to `path` atomically and return what the file achieves.

    fov_deg : the region (full field of view, theta <= fov/2 inside the image) the export must
    hold over; None: the model's whole field of view (mrcal, calibkit, ocamcalib) or the largest
    region Kannala-Brandt holds over (opencv-fisheye). Refuses with CalibkitError, writing
    nothing, when the worst fit error over the region exceeds tol_px. source : how the files
    name the model they came from (default: from its provenance).
    """
    if target not in TARGETS:
        raise CalibkitError(f"unknown export target {target!r} (known: {', '.join(TARGETS)})")
    if target in ("calibkit", "ocamcalib") and fov_deg is not None:
        raise CalibkitError(f"{target} files hold the whole model: no field of view to choose")
    if source is not None and target not in ("calibkit", "ocamcalib"):
        model = model.with_provenance(model_path=str(source))  # named in the file's comments only
    region = _Region(model)
    if target == "calibkit":
        from .lens.files import model_to_dict
        text = json.dumps(model_to_dict(model), indent=2) + "\n"
        fit = _calibkit_fit(model, text, region, tol_px)
    elif target == "ocamcalib":
        from .lens.files import to_ocamcalib_text
        text = to_ocamcalib_text(model)
        fit = _ocamcalib_fit(model, text, region, tol_px)
        if not fit.ok:
            raise CalibkitError(f"ocamcalib export refused, nothing written: OCamCalib's inverse polynomial has a worst "
                                f"error of {fit.max_px:.3g} px over {fit.fov_deg:.1f} deg > {tol_px:g} px "
                                "(the file has no field-of-view limit to state)")
    elif target == "mrcal":
        cm, fit = fit_mrcal_model(model, candidates=candidates, fov_deg=fov_deg, tol_px=tol_px, region=region)
        if not fit.ok:
            raise _refuse("mrcal", fit)
        f = io.StringIO()
        cm.write(f, note=_mrcal_note(model, fit))
        text = f.getvalue()
    else:
        K, D, fit = fit_opencv_fisheye(model, fov_deg=fov_deg, tol_px=tol_px, region=region)
        if not fit.ok:
            raise _refuse("opencv-fisheye", fit)
        text = opencv_fisheye_text(model, K, D, fit)
    atomic.write_text(path, text)
    return fit


def cmd_export(model_path, target, out_path, as_json=False, fov_deg=None, tol_px=TOL_PX) -> int:
    """`calibkit export MODEL --to TARGET -o FILE [--fov DEG] [--json]`: one line (or one JSON
    object) with the target, its lens model, the region and the fit error. CalibkitError
    (bad model file, refused export) propagates for the CLI to print."""
    from .lens.files import load_model
    t0 = time.perf_counter()
    model = load_model(model_path)
    fit = export_model(model, target, out_path, fov_deg=fov_deg, tol_px=tol_px, source=model_path)
    seconds = time.perf_counter() - t0
    if as_json:
        print(json.dumps({**fit.to_dict(), "path": str(out_path), "source": str(model_path),
                          "source_fov_deg": model.fov_deg, "seconds": seconds}))
    else:
        print(f"{fit.summary()} -> {out_path}  ({seconds:.1f} s)")
    return 0
