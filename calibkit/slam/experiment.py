"""The 2017 thesis's simulated SLAM experiment (no images), done without its hand tuning.

Geometry (the thesis's, :mod:`calibkit.slam.scenario`): a tricycle, wheelbase b = 0.4 m,
steering 15 deg, v = 0.3 m/s, Ts = 0.2093 s; 150 steps = one lap of the circle of radius
b / tan(15 deg) = 1.49 m about the centre of a 4 m x 10 m room (world frame as
calibkit.synth.room: origin at a floor corner, x along the 4 m side); a photo every 10
steps from the start (steps 0, 10, .., 140: 15 photos); the ceiling 3 m above the camera;
the room's corners as ceilmarks.

Truth and odometry: the odometry reads the commanded controls plus a reading spread
(READING_SIGMA_*); the true controls are the reading plus the odometry's error
w ~ N(0, diag(ODOMETRY_SIGMA_*^2)), independent of the reading, so the true motion is the
commanded one plus control noise (both terms) and the filter's control noise is exactly
the odometry's error: nothing is tuned. (Drawing the reading as truth + error instead
makes the error depend on the reading, and every filter then carries the bias
E[tan(a + w)] - tan(a) of the steering's curvature.)

Measurement noise is DERIVED from the measurement stages: a corner at robot-frame (x, y)
is seen at the pixel q = world2cam((x, y, H)) of the upward 170-degree lens
(calibkit.lens.presets.upward_fisheye_model, camera x = robot forward, y = robot left) with
isotropic pixel noise SIGMA_CORNER_PX, and H has the laser stage's sigma
(calibkit.laser.find.height_sigma of the dot of LaserRig(0.22) at that height). The
point p = H r_xy / r_z (r = cam2world(q)) gets cov = Jq sigma_px^2 Jq^T + JH sigma_H^2 JH^T
by the jax Jacobian, and simulated measurements are drawn from that same covariance.
What this does not model: in a real photo the height error is common to all its corners
(one laser dot per photo, a scale error of the photo), while here, as in the filter's
measurement interface, corners are independent; nor lens-model error or corner bias.

One photo (FALSE_PHOTO, the same in every run) also holds a false ceilmark FALSE_OFFSET_M
from corner 0 (the thesis's photo under a table).
"""

import math
import sys

import numpy as np

from .._jax import jax, jnp
from ..laser.rig import LaserRig
from ..laser.triangulate import height_sigma
from ..errors import CalibkitError
from ..lens import ocam
from ..lens.presets import upward_fisheye_model
from . import metrics, observe
from .filter import Slam, SlamConfig
from .motion import tricycle
from .scenario import (CEILING_ABOVE_CAMERA_M, FALSE_OFFSET_M, FALSE_PHOTO, LASER_BASELINE_M, PHOTO_EVERY,
                       ROOM_M, STEER_RAD, STEPS, THESIS_FIGURES, TS_S, V_MPS, WHEELBASE_M, false_ceilmark,
                       room_corners, start_pose)

SIGMA_CORNER_PX = 0.3  # the ceiling corners' line-fit error, px (calibkit.ceiling.corners on rendered rooms)
SIGMA_LASER_PX = 0.3   # the laser dot's centroid error, px (calibkit.laser.find, same order)
# Odometry noise, per step. White control noise on a closed 1.49 m-radius lap cannot reach the thesis's
# 4.6 m RMS (it saturates near 3 m at a 40-degree steering sigma, where tan's pole at 90 deg is 1.9 sigma
# away); the thesis's figure needs a systematic bias it does not describe. 10 deg gives ~0.55 m RMS after
# one lap (heading ~17 deg RMS). 15 deg (~1 m) was tried: the heavy tail of tan(steer + w) then produced
# heading misses of ~4 predicted sigma between photos and lost tracks in 2 of 19 runs (no Gaussian filter
# represents that tail), so 10 deg is the largest we found honest. sigma_v = 10 % of v.
ODOMETRY_SIGMA_V_MPS = 0.03
ODOMETRY_SIGMA_STEER_RAD = math.radians(10.0)
READING_SIGMA_V_MPS = 0.01   # the odometry's readings wander about the command
READING_SIGMA_STEER_RAD = math.radians(1.0)
P0_SIGMA = (1e-3, 1e-3, 1e-3)  # the start pose is known (it defines the world frame)
FORMAT = "calibkit-slam-experiment"
VERSION = 1

__all__ = ["CEILING_ABOVE_CAMERA_M", "FALSE_OFFSET_M", "FALSE_PHOTO", "LASER_BASELINE_M", "PHOTO_EVERY", "ROOM_M",
           "STEER_RAD", "STEPS", "THESIS_FIGURES", "TS_S", "V_MPS", "WHEELBASE_M", "room_corners", "start_pose",
           "MeasurementModel", "simulate_run", "run_case", "run_experiment", "experiment_doc", "false_in_map",
           "public", "format_table"]


def _point_fn(order):
    def p(q, H, params, rho_max):
        r = ocam.cam2world(params, order, q[None, :], rho_max)[0][0]
        return H * r[:2] / r[2]

    def cov(q, H, params, rho_max, spx, sH):
        Jq = jax.jacfwd(p, 0)(q, H, params, rho_max)
        JH = jax.jacfwd(p, 1)(q, H, params, rho_max)
        return spx ** 2 * Jq @ Jq.T + sH ** 2 * jnp.outer(JH, JH)
    return jax.jit(jax.vmap(cov, in_axes=(0, None, None, None, None, None)))


class MeasurementModel:
    """Covariance of a ceilmark's robot-frame xy from the lens, the pixel sigma and the height sigma."""

    def __init__(self, model=None, height_m=CEILING_ABOVE_CAMERA_M, sigma_px=SIGMA_CORNER_PX,
                 sigma_laser_px=SIGMA_LASER_PX):
        self.model = model or upward_fisheye_model()
        self.H = float(height_m)
        self.sigma_px = float(sigma_px)
        dot = self.model.world2cam(np.array([[LASER_BASELINE_M, 0.0, self.H]]))[0]
        self.sigma_H, _ = height_sigma(self.model, LaserRig(LASER_BASELINE_M), dot, sigma_laser_px)
        self._cov = _point_fn(self.model.order)

    def __call__(self, xy):
        """xy (N, 2) robot frame, m -> (cov (N, 2, 2) m^2, visible (N,) inside the 170-degree field of view)."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        q = np.array(self.model.world2cam(np.column_stack([xy, np.full(len(xy), self.H)])))
        vis = np.all(np.isfinite(q), axis=1)
        # rho's derivative is undefined at the distortion centre itself: step 1e-6 px off it
        q[np.linalg.norm(q - self.model.center, axis=1) < 1e-6] += [1e-6, 0.0]
        cov = np.full((len(xy), 2, 2), np.nan)
        if vis.any():
            cov[vis] = np.asarray(self._cov(jnp.asarray(q[vis]), self.H, jnp.asarray(self.model.params),
                                            self.model.rho_max, self.sigma_px, self.sigma_H))
        return cov, vis


def simulate_run(rng, meas: MeasurementModel):
    """One run's truth and sensor data: {'true' (STEPS+1, 3), 'u_odo' (STEPS, 2), 'photos': [{'step',
    'xy' (5, 2) measured (corners 0..3, then the false one or NaN), 'cov' (5, 2, 2), 'visible' (5,)}]}."""
    u_cmd = np.array([V_MPS, STEER_RAD])
    u_odo = u_cmd + rng.standard_normal((STEPS, 2)) * [READING_SIGMA_V_MPS, READING_SIGMA_STEER_RAD]
    u_true = u_odo + rng.standard_normal((STEPS, 2)) * [ODOMETRY_SIGMA_V_MPS, ODOMETRY_SIGMA_STEER_RAD]
    noise = rng.standard_normal((STEPS // PHOTO_EVERY, 5, 2))
    true = np.empty((STEPS + 1, 3))
    true[0] = start_pose()
    f = jax.jit(lambda p, u: tricycle(p, u, TS_S, WHEELBASE_M))
    for k in range(STEPS):
        true[k + 1] = np.asarray(f(true[k], u_true[k]))
    false_world = false_ceilmark()
    photos = []
    for j, k in enumerate(range(0, STEPS, PHOTO_EVERY)):
        pts = np.vstack([room_corners(), false_world])
        xy = np.array([np.asarray(observe.point(jnp.asarray(true[k]), jnp.asarray(p))) for p in pts])
        cov, vis = meas(xy)
        if j != FALSE_PHOTO:
            vis[4] = False
        L = np.linalg.cholesky(np.where(vis[:, None, None], cov, np.eye(2)))
        photos.append({"step": k, "xy": xy + np.einsum("nij,nj->ni", L, noise[j]), "cov": cov, "visible": vis})
    return {"true": true, "u_odo": u_odo, "photos": photos}


def run_case(data, filter_name, n_landmarks, slam=True):
    """One filter over one run. n_landmarks: how many corners exist (0 with slam=False: odometry only)."""
    cfg = SlamConfig(filter=filter_name, ts_s=TS_S, wheelbase_m=WHEELBASE_M, sigma_v_mps=ODOMETRY_SIGMA_V_MPS,
                     sigma_steer_rad=ODOMETRY_SIGMA_STEER_RAD)
    s = Slam(cfg, data["true"][0], np.diag(np.square(P0_SIGMA)))
    photos = {p["step"]: p for p in data["photos"]}
    false_tent, false_paired, false_dropped = None, False, False
    corner_of = {}  # landmark id -> the true point (index into corners) it started from
    for k in range(STEPS + 1):
        if k:
            s.predict(data["u_odo"][k - 1])
        p = photos.get(k)
        if slam and p is not None:
            idx = [i for i in range(4) if i < n_landmarks and p["visible"][i]] + ([4] if p["visible"][4] else [])
            rep = s.update([(p["xy"][i], p["cov"][i]) for i in idx])
            for mi, tid in rep.new_tentative:
                corner_of[tid] = idx[mi]
                if idx[mi] == 4:
                    false_tent = tid
            false_paired |= any(idx[mi] == 4 for mi, _ in rep.associations + rep.supported)
            false_dropped |= false_tent in rep.rejected
    log = s.log_arrays()
    lm = s.landmarks
    corners = np.vstack([room_corners(), false_ceilmark()])
    map_err = [float(np.hypot(*(xy - corners[corner_of[i]]))) for xy, i in zip(lm["xy"], lm["ids"])]
    wrong = sum(corner_of[i] == 4 for i in lm["ids"])
    return {"est": log["pose"], "cov": log["pose_cov"], "nis": log["nis"], "dof": log["dof"],
            "map_det": log["map_det"], "n_landmarks": log["n_landmarks"], "landmarks": lm,
            "false_rejected": bool(slam and false_dropped and not false_paired and not wrong),
            "map_errors": map_err}


def _summary(name, filt, n_lm, results, truths):
    est = np.array([r["est"] for r in results])
    cov = np.array([r["cov"] for r in results])
    true = np.array(truths)
    M = len(results)
    pe = metrics.position_errors(est[:, 1:], true[:, 1:])
    ne = metrics.nees(est[:, 1:], true[:, 1:], cov[:, 1:])
    an = metrics.anees(ne)
    lo, hi = metrics.average_bounds(M, 3)
    nis = np.concatenate([r["nis"] for r in results])
    dof = np.concatenate([r["dof"] for r in results])
    anis, (nlo, nhi), mdof = metrics.anis(nis, dof)
    map_err = [e for r in results for e in r["map_errors"]]
    slam = filt is not None
    return {
        "case": name, "filter": filt, "landmarks": n_lm, "runs": M,
        "position_mean_m": float(pe.mean()), "position_std_m": float(pe.std()),
        "position_rmse_m": metrics.position_rmse(est[:, 1:], true[:, 1:]),
        "heading_rmse_deg": math.degrees(metrics.heading_rmse(est[:, 1:], true[:, 1:])),
        "ate_m": float(np.mean(metrics.ate(est[:, 1:], true[:, 1:]))),
        "anees": float(an.mean()), "anees_bounds": [lo, hi], "anees_inside": bool(lo <= an.mean() <= hi),
        "anees_steps_inside": float(np.mean((an >= lo) & (an <= hi))),
        "anis": anis if slam else None, "anis_bounds": [nlo, nhi] if slam else None,
        "anis_mean_dof": mdof if slam else None,
        "anis_inside": bool(nlo <= anis <= nhi) if slam else None,
        "false_rejected": int(sum(r["false_rejected"] for r in results)) if slam else None,
        "map_rmse_m": float(np.sqrt(np.mean(np.square(map_err)))) if map_err else None,
        "landmarks_confirmed_mean": float(np.mean([len(r["landmarks"]["ids"]) for r in results])) if slam else None,
        "_anees_steps": an, "_nees_bounds": (lo, hi),
        "_nis_steps": np.array([r["nis"] for r in results]), "_dof_steps": np.array([r["dof"] for r in results]),
        "_run0": results[0], "_true0": true[0],
        "_map_det": np.array([r["map_det"] for r in results]),
    }


def run_experiment(runs=15, filters=("ekf", "ukf"), landmarks=(1, 3, 4), seed=0, progress=True):
    """All cases over `runs` seeded runs (the same runs for every case). Returns (cases [dict], settings dict)."""
    from ..pool import progress as progress_bar
    runs = int(runs)
    if runs < 1:
        raise CalibkitError(f"runs = {runs}: need at least 1 Monte Carlo run")
    for f in filters:
        if f not in ("ekf", "ukf"):
            raise CalibkitError(f"filter {f!r}: expected ekf or ukf")
    for n in landmarks:
        if int(n) not in (1, 2, 3, 4):
            raise CalibkitError(f"landmarks = {n}: the room has 4 corners (1..4)")
    meas = MeasurementModel()
    seeds = np.random.SeedSequence(seed).spawn(runs)
    data = [simulate_run(np.random.default_rng(s), meas) for s in seeds]
    cases = [("odometry only", "ekf", 0, False)] + [(f"{f.upper()} SLAM, {n} landmark{'s' * (n > 1)}", f, int(n), True)
                                                     for f in filters for n in landmarks]
    out = []
    bar = progress_bar(total=len(cases) * runs, desc="slam experiment", unit="run", file=sys.stderr, disable=not progress)
    for name, f, n, slam in cases:
        res = []
        for d in data:
            res.append(run_case(d, f, n, slam))
            bar.update(1)
        out.append(_summary(name, f if slam else None, n, res, [d["true"] for d in data]))
    bar.close()
    settings = {"runs": runs, "seed": seed, "filters": list(filters), "landmarks": [int(n) for n in landmarks],
                "steps": STEPS, "photo_every": PHOTO_EVERY, "ts_s": TS_S, "wheelbase_m": WHEELBASE_M,
                "v_mps": V_MPS, "steer_deg": math.degrees(STEER_RAD), "room_m": list(ROOM_M),
                "ceiling_above_camera_m": CEILING_ABOVE_CAMERA_M,
                "odometry_sigma_v_mps": ODOMETRY_SIGMA_V_MPS,
                "odometry_sigma_steer_deg": math.degrees(ODOMETRY_SIGMA_STEER_RAD),
                "reading_sigma_v_mps": READING_SIGMA_V_MPS,
                "reading_sigma_steer_deg": math.degrees(READING_SIGMA_STEER_RAD),
                "sigma_corner_px": SIGMA_CORNER_PX, "sigma_laser_px": SIGMA_LASER_PX,
                "sigma_height_m": meas.sigma_H, "false_photo_step": FALSE_PHOTO * PHOTO_EVERY,
                "false_offset_m": list(FALSE_OFFSET_M), "gate": SlamConfig().gate, "association": "jcbb",
                "frames": "world: origin at a floor corner, x along the 4 m side, y along the 10 m side; "
                          "robot: x forward, y left; heading counter-clockwise from world x"}
    return out, settings


def public(case):
    """A case's JSON entry (the private per-step arrays left out)."""
    return {k: v for k, v in case.items() if not k.startswith("_")}


def _fmt_bounds(v, b, inside):
    if v is None:
        return "—"
    return f"{v:6.2f} [{b[0]:.2f}, {b[1]:.2f}]{'' if inside else ' !'}"


def format_table(cases, settings) -> str:
    """The cases as a text table beside the 2017 thesis's figures."""
    M = settings["runs"]
    head = (f"{'case':<26} {'mean m':>7} {'std m':>7} {'RMSE m':>7} {'head deg':>8} {'ATE m':>7}  "
            f"{'ANEES [95%]':<22} {'ANIS [95%]':<22} {'false rej.':>10}  thesis")
    lines = [head, "-" * len(head)]
    for c in cases:
        if c["filter"] is None:
            thesis = f"odometry {THESIS_FIGURES['odometry']['position_rmse_m']:.1f} m RMS"
        elif c["landmarks"] == 4:
            s = THESIS_FIGURES["slam"]
            thesis = f"{s['position_rmse_m']:.2f} m RMS, {s['position_std_m']:.2f} std, {s['heading_rmse_deg']:.1f} deg"
        else:
            thesis = ""
        fr = "—" if c["false_rejected"] is None else f"{c['false_rejected']}/{M}"
        lines.append(f"{c['case']:<26} {c['position_mean_m']:7.3f} {c['position_std_m']:7.3f} "
                     f"{c['position_rmse_m']:7.3f} {c['heading_rmse_deg']:8.2f} {c['ate_m']:7.3f}  "
                     f"{_fmt_bounds(c['anees'], c['anees_bounds'], c['anees_inside']):<22} "
                     f"{_fmt_bounds(c['anis'], c['anis_bounds'], c['anis_inside']):<22} {fr:>10}  {thesis}")
    lines.append(f"{M} runs; ANEES: pose, 3 dof, time-mean of the per-step average over runs, bounds for an "
                 f"average of {M}; ANIS: NIS per update pooled over all updates and runs (bounds from their "
                 f"total dof); '!' = outside. "
                 f"Odometry sigma {settings['odometry_sigma_v_mps']} m/s, {settings['odometry_sigma_steer_deg']:.0f} deg; "
                 f"height sigma {settings['sigma_height_m'] * 100:.1f} cm; the 2017 thesis's figures hand-tuned.")
    return "\n".join(lines)


def experiment_doc(cases, settings) -> dict:
    """The experiment's JSON document (``calibkit slam experiment --json``, slam-experiment.json).
    The thesis's figures stay under the key ``seed_figures`` (the document's format, version 1)."""
    return {"format": FORMAT, "version": VERSION, "settings": settings, "seed_figures": THESIS_FIGURES,
            "cases": [public(c) for c in cases]}


def false_in_map(cases, runs) -> list:
    """The names of the SLAM cases in which the false ceilmark entered the map in some run."""
    return [c["case"] for c in cases if c["false_rejected"] is not None and c["false_rejected"] < runs]
