"""The room from its walls: a joint right-angled fit, the corners with covariances, the
room's size and the camera's place in it.

A joint fit of the chosen walls with right angles (yaw plus one offset per wall: the
room's rectangle has 5 dof), robust (Huber), in pixels, each wall weighted by its own
residual level; a wall the right-angled room fits much worse than a circle of its own
is dropped. Corners are the neighbouring walls' intersections at z = H. A corner
outside the image, or without edge support near it (hidden by furniture), is flagged
``extrapolated``.

Everything is fitted at unit height and scaled by H at the end, so the height's error
moves every position by the same factor. Covariances: EDGE_CORRELATION (J^T W J)^-1
(the residuals' level per wall, inflated because Canny's smoothing correlates
neighbouring edge points), plus a systematic shift of each wall's edge
(SYSTEMATIC_FLOOR_PX, or SYSTEMATIC_FRACTION of its residual level) pushed through the
fit, plus the lens centre's sigma when the model has one (model.stdev: a tilt of the
optical axis, which for a calibrated lens is the largest term), plus the height's
sigma (positions scale with H: sigma_xy = |xy| / H * sigma_H). On rendered rooms with
the true lens the errors are well inside them (benchmarks/bench_ceiling.py: error /
sigma RMS ~0.3, worst ~2). They do NOT include the lens polynomial's uncertainty, a
tilted camera (the ceiling is taken as perpendicular to the optical axis), or a room
that is not a box.

Fit parameters x = (phi, s_k for the walls k present): phi the angle (rad) of wall 0's
outward normal from camera x towards camera y, s_k its distance over the height.
Corners in the camera frame, metres (z = H).
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ..errorstats import robust_sigma
from ..lens import gauge, layout
from .greatcircle import circle_residuals_px
from .walls import wrap_angle

CORNER_SUPPORT_PX = 12.0   # a corner is observed when both edges have points this close
EDGE_CORRELATION = 3.0     # variance inflation for correlated edge points (see the docstring)
SYSTEMATIC_FLOOR_PX = 0.03  # per-wall systematic edge shift, px, at least ...
SYSTEMATIC_FRACTION = 0.5   # ... or this fraction of the wall's residual level
MAX_SIGMA_M = 0.25         # corners less certain than this (horizontal RMS) are not reported


@dataclass(frozen=True)
class Corner:
    """A ceiling corner. pixel: (x, y) exact projection of xyz_m (None outside the image);
    xyz_m: camera frame, metres (z = the height); extrapolated: not observed in the image
    (outside it, or no edge support near it); sigma_m: RMS horizontal error,
    sqrt(cov_xx + cov_yy); cov_m2: (3, 3) covariance of xyz_m; walls: the two wall indices
    (into CeilingResult.lines) that meet here."""
    pixel: tuple | None
    xyz_m: tuple
    extrapolated: bool
    sigma_m: float
    cov_m2: tuple
    walls: tuple

    def to_dict(self):
        return {"pixel": None if self.pixel is None else [float(v) for v in self.pixel],
                "xyz_m": [float(v) for v in self.xyz_m], "extrapolated": bool(self.extrapolated),
                "sigma_m": float(self.sigma_m), "cov_m2": [[float(v) for v in row] for row in self.cov_m2],
                "walls": list(self.walls)}


@dataclass(frozen=True)
class Line:
    """A ceiling-wall edge (a wall) or a rejected candidate. normal: the great circle's unit
    normal in the camera frame (n . ray = 0, n_z < 0: the ceiling is on the side n . ray < 0);
    direction_rad: angle of the wall's outward normal a in the camera's x-y plane (from camera
    x towards camera y); distance_m: the wall's horizontal distance from the camera centre
    (s * H), sigma_distance_m; inliers: edge points on it; rms_px: their RMS distance;
    arc_deg: the span of its support along the circle; wall: True for a wall of the result;
    reason: why a candidate is not a wall ('' for walls)."""
    normal: tuple
    direction_rad: float
    distance_m: float
    sigma_distance_m: float
    inliers: int
    rms_px: float
    arc_deg: float
    wall: bool
    reason: str = ""

    def to_dict(self):
        sd = float(self.sigma_distance_m)
        return {"normal": [float(v) for v in self.normal], "direction_rad": float(self.direction_rad),
                "direction_deg": math.degrees(self.direction_rad), "distance_m": float(self.distance_m),
                "sigma_distance_m": sd if math.isfinite(sd) else None, "inliers": int(self.inliers),
                "rms_px": float(self.rms_px), "arc_deg": float(self.arc_deg), "wall": bool(self.wall),
                "reason": self.reason}


def wall_normal(phi, k, s):
    """The great circle's unit normal (3,) of wall k at distance s on the grid at angle phi."""
    ang = phi + k * math.pi / 2
    return np.array([math.cos(ang), math.sin(ang), -s]) / math.sqrt(1.0 + s * s)


def _wall_point_sets(walls, ks, Pq):
    """Points per wall: its inliers inside the box's extent (not beyond a corner)."""
    sets = []
    for k in ks:
        c = walls[k]
        idx = c.idx
        ap = np.array([-c.a[1], c.a[0]])
        t = Pq[idx] @ ap
        prev, nxt = walls[(k - 1) % 4], walls[(k + 1) % 4]
        keep = np.ones(len(idx), bool)
        if prev is not None:
            keep &= t > -prev.s
        if nxt is not None:
            keep &= t < nxt.s
        sets.append(idx[keep])
    return sets


def _fit_covariance(jac, x, r, pos, scale):
    """The fit's covariance: EDGE_CORRELATION (J^T W J)^-1 of the whitened, Huber-weighted
    residuals r at x (J = jac(x), their exact Jacobian) plus each wall's systematic shift
    pushed through the fit."""
    J = jac(x)
    wgt = np.where(np.abs(r) <= 2.0, 1.0, 2.0 / np.maximum(np.abs(r), 1e-12))  # Huber weights
    JW = J * wgt[:, None]
    Ainv = np.linalg.pinv(JW.T @ J)
    cov = EDGE_CORRELATION * Ainv
    for j in range(len(scale)):
        b = np.zeros(len(r))
        b[pos[j]:pos[j + 1]] = 1.0 / scale[j]  # a 1 px shift of wall j's edge points
        gj = Ainv @ (JW.T @ b)
        cov += max(SYSTEMATIC_FLOOR_PX, SYSTEMATIC_FRACTION * scale[j]) ** 2 * np.outer(gj, gj)
    return cov


def _wall_jacobian(phi, k, s, rows):
    """d/d(phi, s) of the pixel residuals of the rows (N, 9) about wall k's great circle
    (:func:`wall_normal`, circle_residuals_px): (N, 2). The residual n . r / |(n . dr/dx,
    n . dr/dy)| does not change with n's length, so the unnormalised normal m = (cos, sin, -s)
    is differentiated: dm/dphi = (-sin, cos, 0), dm/ds = (0, 0, -1)."""
    ang = phi + k * math.pi / 2
    c, sn = math.cos(ang), math.sin(ang)
    M = np.array([[c, -sn, 0.0], [sn, c, 0.0], [-s, 0.0, -1.0]])  # columns m, dm/dphi, dm/ds
    v = rows[:, 0:3] @ M, rows[:, 3:6] @ M, rows[:, 6:9] @ M  # (n . r, n . dr/dx, n . dr/dy) and their derivatives
    den = np.maximum(np.hypot(v[1][:, 0], v[2][:, 0]), 1e-12)
    dden = (v[1][:, 0, None] * v[1][:, 1:] + v[2][:, 0, None] * v[2][:, 1:]) / den[:, None]
    return (v[0][:, 1:] * den[:, None] - v[0][:, 0, None] * dden) / (den ** 2)[:, None]


def joint_fit(walls, data, Pq, phi0):
    """Right-angled fit of the chosen walls: x = (phi, s_k for the walls present), residuals in
    pixels, each wall weighted by its own robust residual level. Returns (ks, x, cov, sigma_k,
    inlier index per wall, rms per wall). cov = the random part (EDGE_CORRELATION (J^T W J)^-1)
    plus a per-wall systematic shift of the edge (max(SYSTEMATIC_FLOOR_PX, SYSTEMATIC_FRACTION
    sigma_k) px: blur, bloom near saturated areas) pushed through the fit."""
    ks = [k for k in range(4) if walls[k] is not None]
    sets = _wall_point_sets(walls, ks, Pq)
    x0 = np.array([phi0] + [walls[k].s for k in ks])
    scale = np.ones(len(ks))
    rows = [data[st] for st in sets]  # each wall's points, gathered once for all the evaluations

    pos = np.cumsum([0] + [len(st) for st in sets])

    def resid(x):
        return np.concatenate([circle_residuals_px(wall_normal(x[0], k, x[1 + j]), rows[j]) / scale[j]
                               for j, k in enumerate(ks)])

    def jac(x):  # exact: each wall's residuals depend on phi and its own s
        J = np.zeros((int(pos[-1]), len(x)))
        for j, k in enumerate(ks):
            g = _wall_jacobian(x[0], k, x[1 + j], rows[j]) / scale[j]
            J[pos[j]:pos[j + 1], 0] = g[:, 0]
            J[pos[j]:pos[j + 1], 1 + j] = g[:, 1]
        return J

    sol = least_squares(resid, x0, jac=jac, loss="huber", f_scale=0.5)
    r = resid(sol.x)
    for j in range(len(ks)):
        rj = r[pos[j]:pos[j + 1]]
        scale[j] = max(robust_sigma(rj), 0.03) if len(rj) else 1.0
    sol = least_squares(resid, sol.x, jac=jac, loss="huber", f_scale=2.0)
    x = sol.x
    r = resid(x)
    cov = _fit_covariance(jac, x, r, pos, scale)
    rms = [float(np.sqrt(np.mean((r[pos[j]:pos[j + 1]] * scale[j]) ** 2))) if len(sets[j]) else float("nan")
           for j in range(len(ks))]
    return ks, x, cov, scale.copy(), sets, rms


def centre_covariance(model, phi, ks, x):
    """The lens centre's uncertainty (model.stdev's cx, cy) as a tilt of the optical axis,
    pushed to the fitted (phi, s_k): a centre off by dc px turns every ray by about dc / a0
    rad, and a wall at s_k moves by (1 + s_k^2) times the tilt's component along its normal.
    Zero when the model has no stdev. The polynomial's uncertainty is not included."""
    sd = gauge.centre_stdev(model.stdev, model.order)
    if sd is None:
        return np.zeros((len(x), len(x)))
    a0 = float(layout.a0(model.params))
    sig = sd / a0  # rad, about camera y and x
    J = np.zeros((len(x), 2))
    for j, k in enumerate(ks):
        ang = phi + k * math.pi / 2
        J[1 + j] = (1.0 + x[1 + j] ** 2) * np.array([math.cos(ang), math.sin(ang)])
    return J @ np.diag(sig ** 2) @ J.T


@dataclass
class RoomFit:
    """The joint fit of the walls kept: ks (their directions), x (phi, s_k), cov (x's
    covariance, the lens centre's part included), sigma_px (per wall), sets (edge point
    indices per wall), rms (px per wall)."""
    ks: list
    x: np.ndarray
    cov: np.ndarray
    sigma_px: np.ndarray
    sets: list
    rms: list

    @property
    def phi(self) -> float:
        return float(self.x[0])

    def s(self, k) -> float:
        return self.x[1 + self.ks.index(k)]

    def col(self, k) -> int:
        return 1 + self.ks.index(k)


def fit_room(walls, data, Pq, phi0, model) -> RoomFit:
    """The joint fit, dropping (with its reason) a wall whose edge the right-angled room fits
    much worse than a circle of its own (bent or shifted: bloom beside a large window, a
    cabinet's edge), then refitting. walls is updated in place."""
    while True:
        ks, x, cov, sigma_px, sets, rms = joint_fit(walls, data, Pq, phi0)
        worst = max(ks, key=lambda k: rms[ks.index(k)] / max(walls[k].rms_px, 0.05))
        r_joint, r_own = rms[ks.index(worst)], walls[worst].rms_px
        if len(ks) < 2 or r_joint <= max(2.0 * r_own, r_own + 0.3):
            break
        walls[worst].reason = (f"does not fit the right-angled room ({r_joint:.2f} px RMS in the joint fit, "
                               f"{r_own:.2f} px alone)")
        walls[worst] = None
        phi0 = x[0]
    cov = cov + centre_covariance(model, x[0], ks, x)
    return RoomFit(ks, x, cov, sigma_px, sets, rms)


def line_of(c, h_m):
    """A rejected candidate as a Line (no sigma: it was not fitted as a wall)."""
    return Line(tuple(c.n), math.atan2(c.a[1], c.a[0]), c.s * h_m, float("nan"), len(c.idx), c.rms_px,
                math.degrees(np.ptp(c.psi)) if len(c.psi) else 0.0, False, c.reason)


def wall_lines(fit: RoomFit, walls, cands, h_m, sig_h):
    """The walls as Lines (first, by direction) then the other candidates: (lines, the
    line index of each wall direction)."""
    wall_line_index = {}
    lines = []
    for j, k in enumerate(fit.ks):
        c = walls[k]
        var_s = fit.cov[fit.col(k), fit.col(k)]
        sd = math.sqrt(h_m ** 2 * var_s + fit.s(k) ** 2 * sig_h ** 2)
        n = wall_normal(fit.phi, k, fit.s(k))
        wall_line_index[k] = len(lines)
        lines.append(Line(tuple(n), wrap_angle(fit.phi + k * math.pi / 2), fit.s(k) * h_m, sd, len(fit.sets[j]),
                          fit.rms[j], math.degrees(np.ptp(c.psi)), True, ""))
    for c in cands:
        if c not in walls:
            lines.append(line_of(c, h_m))
    return lines, wall_line_index


def _corner(fit: RoomFit, k, model, q, h_m, sig_h):
    """The corner of walls k and k + 1: (xyz_m (3,), cov (3, 3), sigma_m, pixel or None,
    observed)."""
    ks, phi, x, cov = fit.ks, fit.phi, fit.x, fit.cov
    k2 = (k + 1) % 4
    a1 = np.array([math.cos(phi + k * math.pi / 2), math.sin(phi + k * math.pi / 2)])
    a2 = np.array([-a1[1], a1[0]])
    s1, s2 = fit.s(k), fit.s(k2)
    Pc = s1 * a1 + s2 * a2
    # d Pc / d (phi, s1, s2)
    Jt = np.zeros((2, len(x)))
    Jt[:, 0] = s1 * a2 - s2 * a1
    Jt[:, fit.col(k)] = a1
    Jt[:, fit.col(k2)] = a2
    cxy = h_m ** 2 * Jt @ cov @ Jt.T
    pz = np.append(Pc, 1.0)
    C3 = np.zeros((3, 3))
    C3[:2, :2] = cxy
    C3 += np.outer(pz, pz) * sig_h ** 2
    xyz = h_m * pz
    sigma_m = math.sqrt(C3[0, 0] + C3[1, 1])
    px = model.world2cam(xyz[None], exact=True)[0]
    w, hh = model.image_size
    inside = bool(np.all(np.isfinite(px)) and -0.5 <= px[0] <= w - 0.5 and -0.5 <= px[1] <= hh - 0.5)
    observed = False
    if inside:
        s_k, s_k2 = fit.sets[ks.index(k)], fit.sets[ks.index(k2)]
        d1 = np.min(np.linalg.norm(q[s_k] - px, axis=1)) if len(s_k) else np.inf
        d2 = np.min(np.linalg.norm(q[s_k2] - px, axis=1)) if len(s_k2) else np.inf
        observed = max(d1, d2) <= CORNER_SUPPORT_PX
    return xyz, C3, sigma_m, (px if inside else None), observed


def room_corners(fit: RoomFit, model, q, h_m, sig_h, wall_line_index):
    """The corners of neighbouring walls: ([Corner], {wall direction k: index of the corner
    of walls k and k + 1}, [why a corner was dropped])."""
    corners, dropped, corner_px = [], [], {}
    for k in fit.ks:
        k2 = (k + 1) % 4
        if k2 not in fit.ks:
            continue
        xyz, C3, sigma_m, px, observed = _corner(fit, k, model, q, h_m, sig_h)
        if sigma_m > MAX_SIGMA_M:
            dropped.append(f"the corner of walls {wall_line_index[k]} and {wall_line_index[k2]} is too uncertain "
                           f"({100 * sigma_m:.0f} cm)")
            continue
        corner_px[k] = len(corners)
        corners.append(Corner(None if px is None else tuple(px), tuple(xyz), not observed, sigma_m,
                              tuple(map(tuple, C3)), (wall_line_index[k], wall_line_index[k2])))
    return corners, corner_px, dropped


def room_size(fit: RoomFit, h_m, sig_h):
    """{width_m (the shorter side), length_m, area_m2, their sigmas, width_direction_rad}
    when all four walls are fitted, else None."""
    if len(fit.ks) != 4:
        return None
    cov, col, s_of = fit.cov, fit.col, fit.s
    dims = []
    for k in (0, 1):
        span = s_of(k) + s_of(k + 2)
        var = cov[col(k), col(k)] + cov[col(k + 2), col(k + 2)] + 2 * cov[col(k), col(k + 2)]
        dims.append((span * h_m, math.sqrt(h_m ** 2 * var + span ** 2 * sig_h ** 2), k))
    (wd, swd, kw), (ln, sln, _) = sorted(dims)
    g = np.zeros(len(fit.x))
    # area = H^2 (s0 + s2)(s1 + s3): its gradient in the fitted parameters
    sp = (s_of(0) + s_of(2), s_of(1) + s_of(3))
    for k in range(4):
        g[col(k)] = h_m ** 2 * sp[1 - k % 2]
    var_a = g @ cov @ g + (2 * wd * ln / h_m) ** 2 * sig_h ** 2
    return {"width_m": wd, "length_m": ln, "area_m2": wd * ln, "sigma_width_m": swd, "sigma_length_m": sln,
            "sigma_area_m2": math.sqrt(var_a), "width_direction_rad": wrap_angle(fit.phi + kw * math.pi / 2)}


def camera_in_room(fit: RoomFit, corners, corner_px, h_m, sig_h):
    """The camera's horizontal position and yaw in the frame of the first observed corner
    (else the first): walls k (x axis along -a_k) and k + 1. None without corners."""
    if not corners:
        return None
    pick = next((k for k in corner_px if not corners[corner_px[k]].extrapolated), next(iter(corner_px)))
    k, k2 = pick, (pick + 1) % 4
    cov = fit.cov
    yaw = wrap_angle(-(fit.phi + k * math.pi / 2 + math.pi))
    sx = math.sqrt(h_m ** 2 * cov[fit.col(k), fit.col(k)] + fit.s(k) ** 2 * sig_h ** 2)
    sy = math.sqrt(h_m ** 2 * cov[fit.col(k2), fit.col(k2)] + fit.s(k2) ** 2 * sig_h ** 2)
    return {"corner": corner_px[k], "x_m": fit.s(k) * h_m, "y_m": fit.s(k2) * h_m, "yaw_rad": yaw,
            "yaw_deg": math.degrees(yaw), "sigma_x_m": sx, "sigma_y_m": sy,
            "sigma_yaw_rad": math.sqrt(cov[0, 0])}
