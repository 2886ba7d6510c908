"""mrcal .cameramodel exports: the better of a splined-stereographic and an OPENCV8 fit
of calibkit's projection over a region.

Fits take samples from `sampling.Region` (pixels q (N, 2), rays v (N, 3)) and are
measured with mrcal.project on the intrinsics exactly as mrcal writes them (10 digits).
The splined model's knots are solved linearly (scipy.sparse), the cored models by
Levenberg-Marquardt on mrcal's own gradients.
"""

import io
import math
import re

import numpy as np

from ..errors import CalibkitError
from ..provenance import calibkit_version, now_iso
from ..lens import layout, ocam_np
from .fit import MIN_FOV_DEG, TOL_PX, ExportFit, errors, holds_to, rad2fov, rms_max, source_name, trusted_statement
from .sampling import Region, in_image, pixels, theta

SPLINED = "LENSMODEL_SPLINED_STEREOGRAPHIC"
DEFAULT_CANDIDATES = ("LENSMODEL_OPENCV8", SPLINED)
# mrcal's OPENCVn models are pinhole plus distortion of (x/z, y/z): hopeless near 90 deg.
PINHOLE_THETA_CAP = math.radians(85.0)
SPLINE_NX_START, SPLINE_NX_MAX = 24, 80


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


def _core(model):
    """mrcal's core (fx, fy, cx, cy) closest to the OCam model at its centre: f = a0."""
    a0 = layout.a0(model.params)
    return np.array([a0, a0, *model.center])


def _fit_splined_once(model, q, v, lensmodel):
    """Knots of a splined model by linear least squares (the core fixed at the OCam centre
    and a0, as mrcal-convert-lensmodel fixes it: the spline makes the core redundant), with a
    weak second-difference smoothness that only decides knots no sample constrains."""
    import mrcal
    import scipy.sparse as sps
    import scipy.sparse.linalg as spl
    nx, ny, _ = _parse_splined(lensmodel)
    kx, ky = (np.asarray(k) for k in mrcal.knots_for_splined_models(lensmodel))
    core = _core(model)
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
    n = mrcal.lensmodel_num_params(lensmodel)
    x0 = np.concatenate([_core(model), np.zeros(n - 4)])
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
    e = errors(mrcal.project(np.ascontiguousarray(v), lm, x), q)
    return e, q, v, x


def _mrcal_candidate(region, name, theta_lim, tol, log):
    """Fit one candidate over theta <= theta_lim: (ExportFit, (lensmodel, intrinsics)) or None
    when the candidate cannot reach the region. `log` collects one line per fit tried."""
    q, v = region.samples(theta_lim, "fit")
    fitter = _splined_candidate if name.startswith(SPLINED) else _cored_candidate
    r = fitter(region, name, q, v, theta_lim, tol, log)
    if r is None:
        return None
    lm, rms, mx, x, n = r
    fit = ExportFit("mrcal", lm, rad2fov(theta_lim), rms, mx, mx <= tol, "", tol, n)
    return fit, (lm, x)


def _splined_candidate(region, name, q, v, theta_lim, tol, log):
    """A splined model: `name` as given when it is a full configuration, else Nx grown from
    SPLINE_NX_START until the worst error is below tol / 2 (or Nx reaches SPLINE_NX_MAX);
    the best tried, (lensmodel, rms, max, intrinsics, samples)."""
    import mrcal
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
        rms, mx = rms_max(e)
        log.append(f"{lm}: rms {rms:.4f} max {mx:.4f} px")
        if best is None or mx < best[2]:
            best = (lm, rms, mx, x, e.size)
        if cfgs or mx <= tol / 2 or nx >= SPLINE_NX_MAX:
            break
        # the spline's error falls about as the cube of the knot spacing (centre kink of |s|^3)
        grow = (mx / (tol / 2)) ** (1 / 3) * 1.1
        nx = int(min(SPLINE_NX_MAX, max(nx + 4, 3 + math.ceil((nx - 3) * grow))))
    return best


def _cored_candidate(region, name, q, v, theta_lim, tol, log):
    """A model with a core (OPENCVn, ...): (lensmodel, rms, max, intrinsics, samples), or None
    when it is pinhole-based and the region reaches past PINHOLE_THETA_CAP."""
    import mrcal
    meta = mrcal.lensmodel_metadata_and_config(name)
    if not meta["has_core"] or not meta["has_gradients"]:
        raise CalibkitError(f"{name}: calibkit fits mrcal models with a core and gradients (OPENCVn, splined)")
    if not meta["can_project_behind_camera"] and theta_lim > PINHOLE_THETA_CAP:
        log.append(f"{name}: cannot reach {math.degrees(theta_lim):.1f} deg off axis (pinhole-based, <= "
                   f"{math.degrees(PINHOLE_THETA_CAP):.0f} deg)")
        return None
    x = _fit_core_model(region.model, q, v, name)
    e, *_, x = _evaluate_mrcal(region, name, x, theta_lim)
    rms, mx = rms_max(e)
    log.append(f"{name}: rms {rms:.4f} max {mx:.4f} px")
    return name, rms, mx, x, e.size


def _u_grid_samples(region, kx, ky, step, theta_lim):
    import mrcal
    xs = np.arange(kx[0], kx[-1], step)
    ys = np.arange(ky[0], ky[-1], step)
    u = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    v = mrcal.unproject_stereographic(np.ascontiguousarray(u))
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    keep = theta(v) <= theta_lim
    v = v[keep]
    q, ok = pixels(region.model, v)
    ok = ok & in_image(region.model, q)
    return q[ok], v[ok]


def _trusted_contour(model, theta_lim):
    """Closed polygon (pixels) of the model's trusted region (lens.trusted) cut to theta <=
    theta_lim, for mrcal's valid_intrinsics_region; None when the model has none. A blind
    centre becomes a keyhole: the outer edge, a cut to the inner edge, the inner edge the other
    way round and back (one contour, as mrcal stores; even-odd tests see the hole)."""
    if model.trusted is None:
        return None
    from ..lens.trusted import clipped
    r = clipped(model.trusted, model, theta_lim)
    if r.polygon is None or len(r.polygon) < 4:  # no direction trusted: mrcal's empty region (N == 0) says so
        return np.zeros((0, 2))
    if r.inner_polygon is None:
        return r.polygon
    return np.concatenate([r.polygon, r.inner_polygon[::-1], r.polygon[:1]])


def _region_contour(model, theta_lim, n=120):
    """Closed polygon (pixels) of the region: the image rectangle cut by the theta_lim ellipse
    (rho = rho(theta_lim) through the affine), star-shaped about the centre."""
    w, h = model.image_size
    c = model.center
    A, _ = ocam_np.affine(model.params, model.order)
    rho = float(ocam_np.exact_rho(np.asarray(model.params, np.float64), model.order,
                                  np.array([min(theta_lim, model.theta_max)]), model.rho_max)[0])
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
    region = region or Region(model)
    theta_lim = region.limit_for(fov_deg)
    log, fits = [], []
    for name in candidates:
        r = _mrcal_candidate(region, name, theta_lim, tol_px, log)
        if r is not None:
            fits.append(r)
    if not fits:
        raise CalibkitError(f"no mrcal candidate among {', '.join(candidates)} can represent "
                            f"{rad2fov(theta_lim):.1f} deg")
    fit, (lm, x) = min(fits, key=lambda f: f[0].max_px)
    fit.note = "; ".join(log)
    if not fit.ok:
        e, q, v, _ = _evaluate_mrcal(region, lm, x, theta_lim)
        holds = rad2fov(holds_to(theta(v), e, tol_px))
        fit.holds_fov_deg = holds if holds >= MIN_FOV_DEG else None
        fit.note += f"; this fit already holds to {tol_px:g} px over {holds:.1f} deg"
    contour = _trusted_contour(model, theta_lim)
    cm = _read_mrcal_text(_mrcal_text(lm, x, model, mrcal_note(model, fit),
                                      _region_contour(model, theta_lim) if contour is None else contour))
    return cm, fit


def mrcal_note(model, fit) -> str:
    """The .cameramodel's comment: source, region, fit error, conventions."""
    return (f"exported by calibkit {calibkit_version()} on {now_iso()} from {source_name(model)} "
            f"({model.lensmodel}, {model.fov_deg:.2f} deg field of view)\n"
            f"fit of calibkit's projection over theta <= {fit.fov_deg / 2:.3f} deg inside the image "
            f"(field of view {fit.fov_deg:.2f} deg):\n"
            f"  rms {fit.rms_px:.4f} px, max {fit.max_px:.4f} px over {fit.samples} pixels"
            f" (tolerance {fit.tol_px:g} px)\n"
            + ("valid_intrinsics_region: the fit region; " if model.trusted is None else
               "valid_intrinsics_region: the part of the fit region in ") + trusted_statement(model) + "\n"
            "conventions: pixels 0-based, integer = pixel centre; camera x right, y down, z forward")

