"""Where to put the board next: the projection-uncertainty map of a calibration, its
coverage, and the board placements predicted to shrink the worst uncertainty most.

The prediction is the information matrix, as a bundle adjuster would reason. A new view
with corner Jacobians A (2N, n) over the intrinsics and B (2N, 6) over its own pose adds
    dI = (A^T A - A^T B (B^T B)^-1 B^T A) / sigma^2
to the intrinsics' information I = C^-1 (C = Calibration.cov_intrinsics, sigma^2 the
calibration's residual variance per coordinate): its pose is unknown too, so only what
the view says beyond its pose (the Schur complement) informs the lens. The predicted
covariance (I + dI)^-1 is pushed through world2cam at a grid of pixels' rays held fixed,
exactly as `calibration.uncertainty.projection_sigma` does for the current one. It is
linear around the current model and leaves out the board's bow (warp), which the
current covariance has marginalised; `tests/test_capture_plan.py` measures how close it
comes to calibrating again with the view added.

Candidates are placed per image region and tilt (`candidate_poses`): the board's centre
on the ray of a grid cell's centre, at the session's distances, facing the camera or
tilted about the image's x or y axis; a candidate counts only when every corner projects
inside the image and in the lens's field of view (a detector needs the whole board).
Pixels (x = column, y = row), camera frame x right, y down, z forward; radians inside.
"""

from dataclasses import dataclass, field

import numpy as np

from ..boards import Board, board_points
from ..errors import CalibkitError
from ..frames.select import COVERAGE_GRID, cell_index  # the image cells of the coverage table, as frame selection's
from ..lens import gauge, layout
from ..lens.model import image_rho
from ..poses import matrix_of, rvec_of
from .residuals import N_WARP, pack, project

PLAN_GRID = (32, 24)           # pixels where the uncertainty is evaluated (x, y)
THETA_BAND = np.radians(10.0)  # off-axis bands of the coverage table
TILTS_DEG = (0.0, 35.0, 60.0)  # tilts about the image x and y axes, both signs
DISTANCE_FACTORS = (0.6, 1.0, 1.5)  # x the session's median board distance
EDGE_MARGIN_PX = 5.0
MIN_SQUARE_PX = 6.0


@dataclass
class Placement:
    """A suggested board pose T_cam_board and what it is predicted to do."""
    rvec: np.ndarray          # (3,) rad
    tvec: np.ndarray          # (3,) m
    centre_px: np.ndarray     # (2,) the board centre's pixel
    distance_m: float
    tilt_rad: float           # between the board's normal and the ray to its centre
    tilt_axis: str            # "x" / "y" (image axis it is turned about) or "-" when facing
    corners_px: np.ndarray    # (N, 2) where its corners would be seen
    worst_px: float           # the worst uncertainty predicted with it (and the ones before) added
    p95_px: float


@dataclass
class CapturePlan:
    grid_x: np.ndarray        # (W',) px
    grid_y: np.ndarray        # (H',) px
    sigma_px: np.ndarray      # (H', W') 1-sigma projection uncertainty now, NaN outside the lens
    worst_px: float
    worst_at_px: np.ndarray   # (2,)
    p95_px: float
    cells: np.ndarray         # (rows, cols) corners observed per image cell, -1 where the lens sees nothing
    bands: list               # per off-axis band: {from_deg, to_deg, corners, worst_px}
    tilts: np.ndarray         # (V,) rad, each observed board's tilt from its viewing ray
    next: list = field(default_factory=list)  # [Placement], greedy: each after the ones before
    candidates: int = 0       # how many placements were scored
    rotation: str = "fixed"   # the uncertainty: rays fixed, or after the corners' rotation (map_jacobian)

    def to_dict(self) -> dict:
        """JSON-ready: degrees at the edge (*_deg)."""
        return {"rotation": self.rotation, "worst_px": self.worst_px, "worst_at_px": [float(v) for v in self.worst_at_px],
                "p95_px": self.p95_px, "cells_grid": list(COVERAGE_GRID),
                "cells_covered": int((self.cells > 0).sum()), "cells_in_lens": int((self.cells >= 0).sum()),
                "cells": self.cells.tolist(), "bands": self.bands,
                "tilts_deg": {"min": float(np.degrees(np.min(self.tilts))),
                              "median": float(np.degrees(np.median(self.tilts))),
                              "max": float(np.degrees(np.max(self.tilts)))},
                "candidates": self.candidates,
                "next": [{"centre_px": [float(v) for v in p.centre_px], "distance_m": p.distance_m,
                          "tilt_deg": float(np.degrees(p.tilt_rad)), "tilt_axis": p.tilt_axis,
                          "rvec": [float(v) for v in p.rvec], "tvec": [float(v) for v in p.tvec],
                          "worst_px_after": p.worst_px, "p95_px_after": p.p95_px} for p in self.next]}


def information(cov):
    """The information matrix C^-1 of a covariance (n, n), inverted in its correlation
    form (the intrinsics' scales differ by 1e12: a0 against a4)."""
    C = np.asarray(cov, float)
    d = np.sqrt(np.diag(C))
    if not np.all(np.isfinite(d)) or np.any(d <= 0):
        raise CalibkitError("the calibration's covariance is not positive: no uncertainty to plan with")
    return np.linalg.pinv(C / np.outer(d, d)) / np.outer(d, d)


ROTATIONS = ("fixed", "compensated")


def map_jacobian(model, grid=PLAN_GRID, covered_rays=None):
    """(grid_x (W',), grid_y (H',), ok (H' W',) bool, J (K, 2, n)): d world2cam / d intrinsics
    at the rays of the grid's pixels inside the lens (K = ok.sum()); numpy,
    calibration.uncertainty.projection_jacobians.

    covered_rays None: rays held fixed in the camera frame (the report's map). Else (M, 3) the
    corners' rays: J less the part a small rotation of the camera frame, fitted over them,
    absorbs (uncertainty.compensated_jacobian, as the trusted region's
    rotation_compensated_sigma), the uncertainty a pose estimated with the model sees."""
    from .uncertainty import compensated_jacobian, cell_centre_grid, projection_jacobians
    gx, gy = cell_centre_grid(model.image_size, grid)
    X, Y = np.meshgrid(gx, gy)
    rays = model.cam2world(np.column_stack([X.ravel(), Y.ravel()]))
    ok = np.all(np.isfinite(rays), axis=1)
    if covered_rays is None:
        J, _ = projection_jacobians(model, rays[ok])
    else:
        J = compensated_jacobian(model, rays[ok], covered_rays)
    return gx, gy, ok, J


def _covered(cal, rotation):
    """The rays of the corners a rotation is fitted over (M, 3), or None for rays held fixed."""
    if rotation not in ROTATIONS:
        raise CalibkitError(f"rotation {rotation!r}: one of {', '.join(ROTATIONS)}")
    if rotation == "fixed":
        return None
    v = cal.model.cam2world(cal.observed[cal.inlier])
    return v[np.all(np.isfinite(v), axis=1)]


def sigma_of(J, C):
    """(..., K) sqrt(trace(J C J^T)) for J (K, 2, n) and C (..., n, n)."""
    JC = np.einsum("kin,...nm->...kim", J, C)
    return np.sqrt(np.maximum(np.einsum("...kim,kim->...k", JC, J), 0.0))


def view_information(model, board: Board, rvecs, tvecs, sigma_px):
    """(dI (K, n, n), corners (K, N, 2) px, ok (K,) bool) for K board poses T_cam_board
    (rvecs, tvecs (K, 3)): what each view would add to the intrinsics' information
    (module docstring); ok where every corner lands inside the image and the lens."""
    order = model.order
    rv, tv = np.atleast_2d(rvecs), np.atleast_2d(tvecs)
    K = len(rv)
    P = board_points(board)
    extent = np.array([P[:, 0].max(), P[:, 1].max()])
    x = pack(gauge.reduced_params(model.params, order), rv, tv, np.zeros(N_WARP))
    bracket = 1.05 * image_rho(model.params, order, model.image_size)
    with np.errstate(invalid="ignore", divide="ignore"):
        q, (Jg, Jp) = project(x, P, extent, order, K, bracket, jacobian=True)
        w, h = model.image_size
        m = EDGE_MARGIN_PX
        inside = ((q[..., 0] >= m) & (q[..., 0] <= w - 1 - m) & (q[..., 1] >= m) & (q[..., 1] <= h - 1 - m))
        # beyond the lens's monotonic region world2cam's root is not a pixel the lens sees
        rho = np.linalg.norm(q - np.asarray(model.center), axis=-1)
        ok = np.all(inside & np.isfinite(q).all(-1) & (rho < model.rho_max), axis=1)
        R = np.stack([matrix_of(r) for r in rv])
        ok &= np.einsum("ki,ki->k", R[:, :, 2], tv) > 0  # the printed side faces the camera
        g = q.reshape(K, board.rows, board.cols, 2)
        side = np.minimum(np.linalg.norm(np.diff(g, axis=1), axis=-1).min(axis=(1, 2)),
                          np.linalg.norm(np.diff(g, axis=2), axis=-1).min(axis=(1, 2)))
        ok &= side >= MIN_SQUARE_PX
    ni = layout.n_intrinsics(order)
    A = Jg[..., :ni].reshape(K, -1, ni)
    B = Jp.reshape(K, -1, 6)
    A, B = np.nan_to_num(A), np.nan_to_num(B)
    AtA, AtB, BtB = (np.swapaxes(A, 1, 2) @ A, np.swapaxes(A, 1, 2) @ B, np.swapaxes(B, 1, 2) @ B)
    dI = (AtA - AtB @ np.linalg.pinv(BtB) @ np.swapaxes(AtB, 1, 2)) / sigma_px ** 2
    return dI, q, ok


def candidate_poses(model, board: Board, distances_m):
    """(rvecs (K, 3), tvecs (K, 3), centre_px (K, 2), distance (K,), tilt (K,) rad, axis (K,) str):
    the board's centre on the ray of each COVERAGE_GRID cell's centre (rows and columns of the
    board along the image's x and y there), at each distance, facing the camera or tilted by
    TILTS_DEG about the image's x or y axis, both ways."""
    w, h = model.image_size
    cx = (np.arange(COVERAGE_GRID[0]) + 0.5) * w / COVERAGE_GRID[0] - 0.5
    cy = (np.arange(COVERAGE_GRID[1]) + 0.5) * h / COVERAGE_GRID[1] - 0.5
    X, Y = np.meshgrid(cx, cy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    rays = model.cam2world(px)
    centre_b = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    tilts = [(0.0, "-")] + [(s * np.radians(t), a) for t in TILTS_DEG if t > 0 for a in "xy" for s in (1, -1)]
    out = ([], [], [], [], [], [])
    for p, ray in zip(px, rays):
        if not np.all(np.isfinite(ray)):
            continue
        # a frame with z along the ray and x as near the image's x as the ray allows
        ez = ray / np.linalg.norm(ray)
        ex = np.array([1.0, 0.0, 0.0]) - ez[0] * ez
        if np.linalg.norm(ex) < 1e-6:
            ex = np.array([0.0, 1.0, 0.0]) - ez[1] * ez
        ex /= np.linalg.norm(ex)
        ey = np.cross(ez, ex)
        Rv = np.column_stack([ex, ey, ez])
        for ang, axis in tilts:
            u = {"-": ex, "x": ex, "y": ey}[axis]
            Rt = matrix_of(u * ang) @ Rv
            for d in distances_m:
                t = d * ez - Rt @ centre_b
                for lst, v in zip(out, (rvec_of(Rt), t, p, d, abs(ang), axis)):
                    lst.append(v)
    if not out[0]:
        raise CalibkitError("no image cell's centre is inside the lens's field of view")
    return tuple(np.array(v) for v in out)


def _coverage(cal, model, gx, gy, ok, sigma):
    """Corners per COVERAGE_GRID cell (-1 where no grid pixel is in the lens), the off-axis bands."""
    from ..lens.ocam_np import theta_of_pixels
    q = cal.observed[cal.inlier]
    cells = np.zeros((COVERAGE_GRID[1], COVERAGE_GRID[0]), int)
    np.add.at(cells, cell_index(q[:, 0], q[:, 1], model.image_size, COVERAGE_GRID), 1)
    X, Y = np.meshgrid(gx, gy)
    lens = ok.reshape(X.shape)
    gcy, gcx = cell_index(X, Y, model.image_size, COVERAGE_GRID)
    seen = np.zeros_like(cells, bool)
    seen[gcy[lens], gcx[lens]] = True
    cells[~seen] = -1
    th_q = theta_of_pixels(model.params, model.order, q, model.rho_max)
    th_g = theta_of_pixels(model.params, model.order, np.column_stack([X.ravel(), Y.ravel()]), model.rho_max)
    bands = []
    top = float(np.nanmax(th_g)) if np.isfinite(th_g).any() else float(model.theta_max)
    for lo in np.arange(0.0, top, THETA_BAND):
        hi = lo + THETA_BAND
        inb = (th_g >= lo) & (th_g < hi) & np.isfinite(sigma.ravel())
        bands.append({"from_deg": round(float(np.degrees(lo)), 6), "to_deg": round(float(np.degrees(hi)), 6),
                      "corners": int(np.sum((th_q >= lo) & (th_q < hi))),
                      "worst_px": float(np.max(sigma.ravel()[inb])) if inb.any() else None})
    return cells, bands


def _tilts(cal, board):
    """(V,) rad: each observed board's normal against the ray to its centre."""
    centre_b = np.array([(board.cols - 1) / 2, (board.rows - 1) / 2, 0.0]) * board.square_m
    out = []
    for r, t in zip(cal.rvecs, cal.tvecs):
        R = matrix_of(r)
        c = R @ centre_b + t
        out.append(np.arccos(np.clip(abs(R[:, 2] @ c) / np.linalg.norm(c), 0, 1)))
    return np.array(out)


def _score(sig):
    """(worst, 95th percentile) over the last axis."""
    return np.max(sig, axis=-1), np.percentile(sig, 95, axis=-1)


def capture_plan(cal, board: Board, *, n_next=3, grid=PLAN_GRID, rotation="fixed") -> CapturePlan:
    """The plan for a Calibration (with cov_intrinsics) of `board`: the uncertainty map and its
    worst pixel, the coverage (cells, off-axis bands, tilts) and n_next placements chosen
    greedily, each the candidate whose view minimises the predicted worst uncertainty
    (95th percentile breaking ties) given the ones chosen before it. rotation: "fixed" (rays
    fixed in the camera frame, the report's map) or "compensated" (after the small rotation
    the current corners fix, map_jacobian; the new views' corners do not enter that fit)."""
    if cal.cov_intrinsics is None:
        raise CalibkitError("the calibration has no covariance: nothing to plan with")
    if cal.model.field_shape is not None:  # a new view's information is the OCam refinement's (residuals)
        raise CalibkitError(f"a {cal.model.lensmodel} model is not planned: the plan predicts what a view adds to "
                            "the OCam parameters; plan with the calibration without --field")
    model = cal.model
    gx, gy, ok, J = map_jacobian(model, grid, _covered(cal, rotation))
    C = np.asarray(cal.cov_intrinsics, float)
    now = sigma_of(J, C)
    sigma = np.full(ok.size, np.nan)
    sigma[ok] = now
    sigma = sigma.reshape(len(gy), len(gx))
    k = int(np.argmax(now))
    X, Y = np.meshgrid(gx, gy)
    at = np.array([X.ravel()[ok][k], Y.ravel()[ok][k]])
    cells, bands = _coverage(cal, model, gx, gy, ok, sigma)
    dist = np.linalg.norm(np.asarray(cal.tvecs), axis=1)
    rv, tv, cpx, dd, tilt, axis = candidate_poses(model, board, np.median(dist) * np.array(DISTANCE_FACTORS))
    dI, corners, good = view_information(model, board, rv, tv, cal.sigma_px)
    idx = np.flatnonzero(good)
    plan = CapturePlan(gx, gy, sigma, float(now.max()), at, float(np.percentile(now, 95)), cells, bands,
                       _tilts(cal, board), candidates=int(idx.size), rotation=rotation)
    info = information(C)
    for _ in range(n_next if idx.size else 0):
        Cs = np.linalg.inv(info[None] + dI[idx])
        worst, p95 = _score(sigma_of(J, Cs))
        b = int(np.lexsort((p95, worst))[0])
        i = idx[b]
        plan.next.append(Placement(rv[i], tv[i], cpx[i], float(dd[i]), float(tilt[i]), str(axis[i]), corners[i],
                                   float(worst[b]), float(p95[b])))
        info = info + dI[i]
        idx = np.delete(idx, b)
        if not idx.size:
            break
    return plan


def predicted_sigma(cal, board: Board, rvecs, tvecs, grid=PLAN_GRID, rotation="fixed"):
    """(H', W') the uncertainty map predicted with the views at (rvecs, tvecs) (K, 3) added
    to the calibration (NaN outside the lens); the views are added whether or not they fit."""
    model = cal.model
    gx, gy, ok, J = map_jacobian(model, grid, _covered(cal, rotation))
    dI, _, _ = view_information(model, board, rvecs, tvecs, cal.sigma_px)
    C = np.linalg.inv(information(cal.cov_intrinsics) + dI.sum(0))
    out = np.full(ok.size, np.nan)
    out[ok] = sigma_of(J, C)
    return out.reshape(len(gy), len(gx))


def worst_sigma(cal, grid=PLAN_GRID, rotation="fixed") -> float:
    """The worst 1-sigma projection uncertainty, px, over the grid's pixels inside the lens."""
    _, _, _, J = map_jacobian(cal.model, grid, _covered(cal, rotation))
    return float(np.max(sigma_of(J, np.asarray(cal.cov_intrinsics, float))))
