"""SLAM on an image sequence: odometry and ceiling photos through the laser and ceiling
stages into the filter (`calibkit slam run SEQUENCE --model M`).

First pass: every photo's laser dot, and the ceiling's height from all of them
(:func:`calibkit.slam.photo.ceiling_height`: the largest consistent cluster, so an early
photo under a table or from another room does not set it). Then per step k of the
sequence (calibkit.slam.sequence: row k's photo is taken at pose k, row k's control
moves the robot to pose k + 1, over step k's own period dt_s[k]): the photo, if any,
goes through :func:`calibkit.slam.photo.measure_photo` (its laser height gated against
that estimate, then the ceiling corners in the robot frame with their covariances) and
its corners into :meth:`Slam.update`; then :meth:`Slam.predict` with the control.

Frame: the SLAM world frame is the truth's when the sequence has truth (the filter
starts at the true pose 0, anchored: P0 = 0, so the errors are those of the map and the
path, not of an arbitrary frame), else the robot's start pose (0, 0, 0). The noise is
the sequence's (``[robot]`` odometry sigmas) and the stages' (corner covariances from
the ceiling stage, which holds the laser height's sigma): nothing is tuned here.
"""

import math
import time

import numpy as np

from ..errors import CalibkitError
from ..jsonable import jsonable
from . import metrics

P0_SIGMA = (1e-4, 1e-4, 1e-5)  # the anchored start, m, m, rad (zero would make P singular)


def odometry_path(seq, pose0):
    """(N+1, 3) dead reckoning of the sequence's odometry from pose0."""
    from .motion import MODELS
    f = MODELS[seq.robot.model]
    out = [np.asarray(pose0, float)]
    for u, dt in zip(seq.controls, seq.dt_s):
        out.append(np.asarray(f(out[-1], u, float(dt), seq.robot.wheelbase_m)))
    return np.array(out)


def _polygon_sides(xy):
    """Sides of the quadrilateral through 4 points taken in angular order about their
    mean: (4,) m."""
    c = xy.mean(axis=0)
    o = np.argsort(np.arctan2(xy[:, 1] - c[1], xy[:, 0] - c[0]))
    p = xy[o]
    return np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)


def room_from_map(xy):
    """Width and length (m) of the room whose 4 corners are xy (4, 2): the means of the
    opposite sides (the shorter pair is the width); None for any other count."""
    if len(xy) != 4:
        return None
    s = _polygon_sides(np.asarray(xy, float))
    a, b = (s[0] + s[2]) / 2, (s[1] + s[3]) / 2
    return {"width_m": float(min(a, b)), "length_m": float(max(a, b))}


def _laser_state(model, rig):
    """The laser pass's set-up (calibkit.pool: made before the workers fork, which inherit
    it): the laser stage's modules."""
    from ..laser import find  # noqa: F401
    return {"model": model, "rig": rig}


def _measure_state(model, rig, prior, yaw_offset_rad, rng):
    """The measuring pass's set-up: the ceiling stage's modules and the model's per-pixel ray
    maps, and what every photo's measurement shares."""
    from ..ceiling import corners  # noqa: F401
    from ..ceiling.edges import geometry
    geometry(model)
    return {**_laser_state(model, rig), "prior": prior, "yaw": yaw_offset_rad, "rng": rng}


def _naming(path, fn, *args, **kw):
    """fn(...), a CalibkitError about the photo said with the photo's path in front."""
    try:
        return fn(*args, **kw)
    except CalibkitError as e:
        if str(path) in str(e):
            raise
        raise CalibkitError(f"{path}: {e}") from None


def _dot(st, path):
    from ..laser.find import find_dot
    from ..images import read_image
    from .photo import HEIGHTS_M
    return _naming(path, lambda: find_dot(read_image(path), st["model"], st["rig"], heights=HEIGHTS_M))


def _measure(st, item):
    from ..images import read_image
    from .photo import measure_photo
    path, dot = item
    return _naming(path, lambda: measure_photo(read_image(path), st["model"], st["rig"], st["prior"], st["yaw"],
                                               rng=st["rng"], dot=dot))


def _photo_map(fn, items, setup, setup_args, desc, progress, workers, pool):
    from ..pool import imap, progress as bar
    return list(bar(imap(fn, items, setup, setup_args, workers, pool), total=len(items), desc=desc,
                    unit="photo", disable=not progress, leave=False))


def laser_pass(seq, model, rig, progress=False, workers=2, pool="auto"):
    """Every photo's laser dot ({step: DotResult}) and the ceiling's height from the dots
    found (a calibkit.slam.photo.HeightEstimate, or the reason (str) there is none). The
    photos go through calibkit.pool's workers, as the batch commands' images do; then
    what they say together settles ambiguous photos (calibkit.laser.find.agreement: a
    level ceiling keeps the dot at one pixel, glints move with the robot). A lone dot is
    kept as measured: the height gate judges it (a table top is rejected, not ignored)."""
    from ..images import read_image
    from ..laser.find import find_dot, settle
    from .photo import HEIGHTS_M, ceiling_height
    steps = [int(k) for k in seq.photo_steps]
    found = _photo_map(_dot, [seq.images[k] for k in steps], _laser_state, (model, rig), "laser", progress,
                       workers, pool)
    found = settle(found, lambda k, near: find_dot(read_image(seq.images[steps[k]]), model, rig, heights=HEIGHTS_M,
                                                    near_px=near), confirm=False)
    dots = dict(zip(steps, found))
    ok = [d for d in dots.values() if d.ok]
    est = ceiling_height([d.height_m for d in ok], [d.sigma_m for d in ok])
    return dots, est


def run_sequence(seq, model, *, filter="ekf", observation="range_bearing", progress=True, rng=0, workers=2,
                 pool="auto", height=None):
    """Run the SLAM over a read sequence (calibkit.slam.sequence.Sequence) with a camera
    model. Returns a dict (JSON-ready apart from numpy arrays, see :func:`to_doc`):
    poses (N+1, 3), pose_cov (N+1, 3, 3), odometry (N+1, 3), landmarks, photos (per photo:
    step, status, reason, height, corners, associations), height_prior (the ceiling's
    height, mean_m and sigma_m, from :func:`laser_pass`), warnings (the sequence's),
    truth errors when known; seconds (the whole run) and photo_seconds (the two photo passes).

    The photos are measured first, on calibkit.pool's workers (workers, pool): each photo's
    measurement depends on the photo and the height prior only, never on the filter's state;
    the filter then takes them in step order. height : (mean_m, sigma_m) of the ceiling's
    height measured once (a tape, the laser): the prior of every photo instead of the
    photos' laser heights (each photo's laser height is still gated against it)."""

    from ..pool import progress as progress_bar
    from .filter import Slam, SlamConfig
    r = seq.robot
    ts = r.ts_s if r.ts_s is not None else float(np.median(seq.dt_s))
    cfg = SlamConfig(filter=filter, motion=r.model, ts_s=ts, wheelbase_m=r.wheelbase_m,
                     sigma_v_mps=max(r.sigma_v_mps, 1e-6), sigma_steer_rad=max(r.sigma_steer_rad, 1e-6),
                     observation=observation)
    pose0 = seq.truth_poses[0] if seq.truth_poses is not None else np.zeros(3)
    rig = seq.camera.rig()
    t0 = time.perf_counter()
    # both photo passes before the filter: its jax runtime, once started, would stop the workers forking
    dots, est = laser_pass(seq, model, rig, progress, workers, pool)
    warnings = list(seq.warnings)
    if height is not None:
        prior = (float(height[0]), float(height[1]))
    elif isinstance(est, str):
        prior = None
        warnings.append(f"no ceiling height: {est}; give it with --height H [--sigma-height S]")
    else:
        prior = est.prior
    steps = [k for k in range(seq.n_steps) if seq.images[k] is not None]
    measured = _photo_map(_measure, [(seq.images[k], dots[k]) for k in steps], _measure_state,
                          (model, rig, prior, seq.camera.yaw_offset_rad, rng), "ceiling", progress, workers, pool)
    measured = dict(zip(steps, measured))
    photo_seconds = time.perf_counter() - t0
    slam = Slam(cfg, pose0, np.diag(np.square(P0_SIGMA)))
    photos = []
    it = range(seq.n_steps)
    bar = progress_bar(it, desc="slam", unit="step", disable=not progress, leave=False)
    for k in bar:
        path = seq.images[k]
        if path is not None:
            m = measured[k]
            rec = {"step": k, "image": str(path.name), "status": m.status, "reason": m.reason,
                   "height_m": m.height_m, "sigma_height_m": m.sigma_height_m,
                   "laser_height_m": m.laser_height_m, "corners": [], "associations": [], "new_tentative": [],
                   "seconds": m.seconds}
            if m.status in ("ok", "prior") and m.corners:
                obs = [(c.xy_m, c.cov_m2) for c in m.corners]
                rep = slam.update(obs)
                rec["corners"] = [{"xy_m": [float(v) for v in c.xy_m], "sigma_m": float(c.sigma_m),
                                   "extrapolated": bool(c.extrapolated)} for c in m.corners]
                rec.update(associations=rep.associations, supported=rep.supported, new_tentative=rep.new_tentative,
                           confirmed=rep.confirmed, dropped=rep.rejected, nis=rep.nis, dof=rep.dof)
            photos.append(rec)
        slam.predict(seq.controls[k], seq.dt_s[k])
    bar.close()
    L = slam.log_arrays()
    out = {"config": cfg, "poses": L["pose"], "pose_cov": L["pose_cov"], "map_det": L["map_det"],
           "nis": L["nis"], "dof": L["dof"], "odometry": odometry_path(seq, pose0), "photos": photos,
           "landmarks": slam.landmarks, "tentative": slam.tentative, "height_prior": prior,
           "warnings": warnings,
           "seconds": time.perf_counter() - t0, "photo_seconds": photo_seconds}
    if seq.truth_poses is not None:
        out["errors"] = errors(out, seq)
    return out


def errors(run, seq):
    """The run against the sequence's truth: position and heading RMSE, ATE, NEES, the
    odometry's RMSE, and the map (each landmark's nearest true corner; room size)."""
    T = np.asarray(seq.truth_poses, float)
    P = np.asarray(run["poses"], float)
    pe = metrics.position_errors(P, T)
    nees = metrics.nees(P, T, np.asarray(run["pose_cov"]))
    d = {"position_rmse_m": metrics.position_rmse(P, T), "position_max_m": float(pe.max()),
         "heading_rmse_deg": math.degrees(metrics.heading_rmse(P, T)), "final_position_error_m": float(pe[-1]),
         "odometry_position_rmse_m": metrics.position_rmse(run["odometry"], T),
         "anees": float(np.mean(nees[1:]))}
    room = seq.truth_room
    lm = run["landmarks"]
    if room is not None and "ceiling_corners_world_m" in room:
        C = np.asarray(room["ceiling_corners_world_m"], float)[:, :2]
        errs = [float(np.min(np.linalg.norm(C - xy, axis=1))) for xy in lm["xy"]]
        d["landmark_errors_m"] = errs
        d["landmark_error_mean_m"] = float(np.mean(errs)) if errs else None
        got = room_from_map(lm["xy"])
        r = room.get("room", room)
        if got is not None and "width_m" in r:
            tw, tl = sorted([r["width_m"], r["length_m"]])
            d["room"] = {**got, "true_width_m": tw, "true_length_m": tl,
                         "width_error_m": got["width_m"] - tw, "length_error_m": got["length_m"] - tl}
    return d


# ---- output: the JSON document, the figures and the page ---------------------------------

def to_doc(run, seq, model_path=None) -> dict:
    """The run as a JSON-ready dict (``calibkit slam run --json``; NaN as None)."""
    lm = run["landmarks"]
    prior = run["height_prior"]
    d = {"sequence": str(seq.path), "model": None if model_path is None else str(model_path),
         "filter": run["config"].filter, "observation": run["config"].observation,
         "steps": int(seq.n_steps), "photos_total": len(run["photos"]),
         "photos_used": sum(p["status"] in ("ok", "prior") and bool(p["corners"]) for p in run["photos"]),
         "photos_rejected": [{"step": p["step"], "image": p["image"], "reason": p["reason"]}
                             for p in run["photos"] if p["status"] in ("rejected", "no_height")],
         "ceiling_height_m": None if prior is None else float(prior[0]),
         "ceiling_height_sigma_m": None if prior is None else float(prior[1]),
         "warnings": list(run.get("warnings", [])),
         "trajectory": [{"step": k, "x_m": float(p[0]), "y_m": float(p[1]), "heading_rad": float(p[2]),
                         "sigma_xy_m": float(math.sqrt(max(c[0, 0] + c[1, 1], 0.0)))}
                        for k, (p, c) in enumerate(zip(run["poses"], run["pose_cov"]))],
         "map": [{"id": int(i), "xy_m": [float(v) for v in xy], "cov_m2": [[float(v) for v in r] for r in cov]}
                 for i, xy, cov in zip(lm["ids"], lm["xy"], lm["cov"])],
         "room_from_map": room_from_map(lm["xy"]),
         "tentative_left": len(run["tentative"]),
         "photos": [{k: v for k, v in p.items() if k != "nis" or p.get("dof")} for p in run["photos"]],
         "seconds": float(run["seconds"]), "photo_seconds": float(run["photo_seconds"])}
    if "errors" in run:
        d["errors"] = run["errors"]
    return jsonable(d)


def trajectory_figure(run, seq) -> bytes:
    """Plan view: true, estimated and dead-reckoned paths, the map's landmarks with 95 %
    ellipses (x10), the true corners and room, the photos (rejected ones marked)."""
    from .figures import pyplot, png_bytes, draw_map
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(5.2, 8))
    room = seq.truth_room
    if room is not None and "ceiling_corners_world_m" in room:
        C = np.asarray(room["ceiling_corners_world_m"], float)
        ax.plot(*np.vstack([C, C[:1]])[:, :2].T, color="0.6", lw=1, label="true room")
    if seq.truth_poses is not None:
        ax.plot(seq.truth_poses[:, 0], seq.truth_poses[:, 1], "k-", lw=1.6, label="true")
    P = np.asarray(run["poses"])
    ax.plot(*run["odometry"][:, :2].T, "C7--", lw=1, label="odometry only")
    ax.plot(P[:, 0], P[:, 1], "C0-", lw=1.1, label=f"SLAM ({run['config'].filter.upper()})")
    for p in run["photos"]:
        bad = p["status"] in ("rejected", "no_height")
        ax.plot(*P[p["step"], :2], "rx" if bad else "C0.", ms=7 if bad else 4)
    draw_map(ax, run["landmarks"])
    ax.legend(fontsize=7, loc="center")
    return png_bytes(fig)


def error_figure(run, seq) -> bytes:
    """Position and heading error per step with the filter's own 2-sigma."""
    from .figures import pyplot, png_bytes
    plt = pyplot()
    C = np.asarray(run["pose_cov"])
    e = metrics.pose_error(run["poses"], seq.truth_poses)
    k = np.arange(len(e))
    fig, axs = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    for ax, j, name, s in ((axs[0], 0, "x error, cm", 100), (axs[1], 1, "y error, cm", 100),
                           (axs[2], 2, "heading error, deg", math.degrees(1))):
        sd = np.sqrt(np.maximum(C[:, j, j], 0)) * s
        ax.fill_between(k, -2 * sd, 2 * sd, color="C0", alpha=0.2, lw=0, label="2 sigma")
        ax.plot(k, e[:, j] * s, "C0-", lw=1)
        ax.axhline(0, color="0.5", lw=0.5)
        ax.set_ylabel(name)
    for p in run["photos"]:
        for ax in axs:
            ax.axvline(p["step"], color="r" if p["status"] in ("rejected", "no_height") else "0.85", lw=0.6, zorder=0)
    axs[0].legend(fontsize=7)
    axs[2].set_xlabel("step")
    return png_bytes(fig)


def check_run_report_target(out_dir):
    """out_dir as a Path if a run report may be written there: absent, empty, or holding a
    previous run report (replaced whole); CalibkitError for anything else."""
    from pathlib import Path
    from .. import atomic
    out = Path(out_dir)
    atomic.check_dir_target(out, overwrite=(out / "slam-run.json").exists())
    return out


def write_run_report(out_dir, run, seq, doc, title="SLAM on an image sequence"):
    """out_dir/index.html with the figures and tables of one run, slam-run.json beside it;
    built beside the target and renamed (replaces a previous run report only)."""
    from .. import atomic
    from ..htmlpage import CSS, escape as _e, img as _img, num as _num, table as _table
    from pathlib import Path
    out = check_run_report_target(out_dir)
    with atomic.building_dir(out, overwrite=(out / "slam-run.json").exists()) as d:
        atomic.write_json(d / "slam-run.json", doc)
        atomic.write_bytes(d / "trajectory.png", trajectory_figure(run, seq))
        parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{_e(title)}</title>"
                 f"<style>{CSS}</style></head><body><h1>{_e(title)}</h1>",
                 f"<p class='meta'>{_e(doc['sequence'])}; model {_e(doc['model'])}; {doc['filter'].upper()}, "
                 f"{doc['steps']} steps, {doc['photos_used']} of {doc['photos_total']} photos used; "
                 f"{_num(doc['seconds'], '.1f')} s.</p>"]
        er = doc.get("errors")
        if er:
            atomic.write_bytes(d / "errors.png", error_figure(run, seq))
            rows = [["position RMSE", _num(100 * er["position_rmse_m"], ".1f") + " cm"],
                    ["position worst", _num(100 * er["position_max_m"], ".1f") + " cm"],
                    ["heading RMSE", _num(er["heading_rmse_deg"], ".2f") + " deg"],
                    ["odometry alone, position RMSE", _num(100 * er["odometry_position_rmse_m"], ".1f") + " cm"],
                    ["ANEES (3 dof; one run)", _num(er["anees"], ".2f")]]
            if er.get("landmark_error_mean_m") is not None:
                rows.append(["landmarks, mean error", _num(100 * er["landmark_error_mean_m"], ".1f") + " cm"])
            if er.get("room"):
                r = er["room"]
                rows.append(["room width / length from the map",
                             f"{_num(r['width_m'])} / {_num(r['length_m'])} m (true {_num(r['true_width_m'])} / "
                             f"{_num(r['true_length_m'])}; error {_num(100 * r['width_error_m'], '+.1f')} / "
                             f"{_num(100 * r['length_error_m'], '+.1f')} cm)"])
            parts += ["<h2>Against the truth</h2>", _table(["", ""], rows)]
        parts += ["<h2>Trajectory and map</h2>", _img("trajectory.png", "trajectory")]
        if er:
            parts.append(_img("errors.png", "errors per step"))
        rows = [[p["step"], p["image"], p["status"], _num(p["height_m"]), len(p["corners"]),
                 ", ".join(f"{i}->{j}" for i, j in p["associations"]) or "—",
                 ", ".join(f"{i}->new {j}" for i, j in p["new_tentative"]) or "—", p["reason"]] for p in run["photos"]]
        parts += ["<h2>Photos</h2>", _table(["step", "image", "status", "height m", "corners", "matched",
                                              "new tentative", "reason"], rows, num_cols=(0, 3, 4))]
        if doc["map"]:
            parts += ["<h2>Map</h2>", _table(["id", "x m", "y m", "sigma cm"],
                                             [[m["id"], _num(m["xy_m"][0]), _num(m["xy_m"][1]),
                                               _num(100 * math.sqrt(m["cov_m2"][0][0] + m["cov_m2"][1][1]), ".2f")]
                                              for m in doc["map"]], num_cols=(1, 2, 3))]
        parts.append("</body></html>")
        atomic.write_text(d / "index.html", "\n".join(parts))
    return out / "index.html"


def model_path_for(seq, model_path=None):
    """The lens model file to use: model_path, else the one sequence.toml names (CalibkitError if none)."""
    if model_path is not None:
        return model_path
    if seq.camera.model_path is None:
        raise CalibkitError(f"{seq.path}: no --model given and sequence.toml names none ([camera] model)")
    return seq.camera.model_path
