"""The mrcal peers on calibkit's corners, each seeded from calibkit's result so that
it is the same run to run:

- ``mrcal-opencv8`` (:func:`fit_mrcal_opencv8`): LENSMODEL_OPENCV8, a pinhole model
  with a rational radial distortion; fx = fy = a0, calibkit's centre, a radial
  rational fitted linearly to calibkit's rays, calibkit's poses. Corners
  THETA_LIMIT_DEG or more off-axis are withheld.
- ``mrcal-splined`` (:func:`fit_mrcal_splined`): LENSMODEL_SPLINED_STEREOGRAPHIC
  (order 3; knots and field of view from the lens, :func:`splined_lensmodel`),
  seeded from the simpler fit; core then locked, as mrcal's tool does.

:func:`mrcal_callables` gives any mrcal model's (project, unproject) pair.
"""

import math
import time

import numpy as np

from ..boards import Board
from ..lens import layout
from .mrcal_fit import fit_mrcal
from .peer import (MIN_PEER_VIEWS, THETA_LIMIT_DEG, PeerFit, corners_used, ocam_callables, off_axis_deg, roundtrip_checked,
                   select_views, unit)


def _opencv8_seed(cal):
    """OPENCV8 intrinsics that mimic calibkit's model over its observed corners: fx = fy = a0,
    calibkit's centre, no tangential terms, and the radial rational
    (1 + k0 r^2 + k1 r^4 + k4 r^6) / (1 + k5 r^2 + k6 r^4 + k7 r^6) fitted linearly
    to the distorted/undistorted radius ratio. Deterministic."""
    m = cal.model
    q = cal.observed[cal.inlier]
    v = m.cam2world(q)
    f = float(layout.a0(m.params))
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

    return project, roundtrip_checked(unproject, project)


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


def fit_mrcal_opencv8(cal, board: Board, theta_limit_deg=THETA_LIMIT_DEG) -> PeerFit:
    """mrcal LENSMODEL_OPENCV8 on calibkit's corners (its outliers included: mrcal rejects
    its own), seeded from calibkit: intrinsics by :func:`_opencv8_seed`, calibkit's poses.
    OPENCV8 is a pinhole model (it divides by z): corners theta_limit_deg or more off-axis
    (by calibkit's model) are withheld, and a view left with under half its corners dropped."""
    t0 = time.perf_counter()
    name, lensmodel = "mrcal-opencv8", "LENSMODEL_OPENCV8"
    _, _, rays = corners_used(cal)
    theta = off_axis_deg(rays)
    use = np.isfinite(theta) & (theta < theta_limit_deg)
    views, dropped, withheld = select_views(cal, use, f">= {theta_limit_deg:g} deg off-axis, where a pinhole "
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
    5 deg and capped at 340; Nx = lens.field.knots_across(inlier corners), sqrt(n / 3) in
    8..24; Ny = enough knots, same spacing, to reach the top and bottom image edges.
    Returns the lensmodel string.
    """
    th = _horizontal_theta(cal)
    fov_x = min(340.0, 5.0 * math.ceil(math.degrees(2 * max(th[0], th[1])) / 5.0))
    u_max = 2 * math.tan(math.radians(fov_x) / 4)
    uy_need = 2 * math.tan(min(max(th[2], th[3]), math.radians(170)) / 2)
    if nx is None:
        from ..lens.field import knots_across
        nx = knots_across(int(np.count_nonzero(cal.inlier)))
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
    q, v = q[ok], unit(v[ok])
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


def calibkit_seed(cal):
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
        seed_fit = calibkit_seed(cal)
    try:
        si = seed_fit.internals["optimization_inputs"]
        rt = np.column_stack([cal.rvecs, cal.tvecs])
        for k, i in enumerate(seed_fit.internals.get("views") or range(len(cal.images))):
            rt[i] = si["rt_ref_frame"][k]
        _, _, rays = corners_used(cal)
        ux, uy = mrcal.knots_for_splined_models(lensmodel)
        with np.errstate(invalid="ignore", divide="ignore"):
            u = 2.0 * rays[..., :2] / (1.0 + rays[..., 2:])
        use = (np.isfinite(u[..., 0]) & (u[..., 0] >= ux[1]) & (u[..., 0] <= ux[-2])
               & (u[..., 1] >= uy[1]) & (u[..., 1] <= uy[-2]))
        views, dropped, withheld = select_views(cal, use, "outside the spline's knots")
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

