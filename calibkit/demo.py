"""The end-to-end demo (`calibkit demo [--out reports/demo]`): from nothing but calibkit.

1. render a checkerboard session through a ground-truth lens (the 170-degree upward
   fisheye, 640x480, calibkit.lens.presets.upward_fisheye_model);
2. calibrate it, cross-check it (OpenCV's and mrcal's models on the same corners) and
   write the calibration report (out/calibration/);
3. render a ceiling sequence through the same TRUE lens (the 2017 thesis's circle in its
   4 x 10 m room, a table on the path: calibkit.synth.sequence);
4. run laser + ceiling + SLAM over it with the CALIBRATED model (calibkit.slam.run);
5. write out/index.html: each stage's result against the truth.

Everything under out/ is built in a temporary sibling folder and renamed into place at
the end; a folder that holds something other than a previous demo is refused unless
overwrite. Progress: tqdm bars on stderr and one line per stage to the log callback.
"""

import json
import time
from pathlib import Path

import numpy as np

from . import atomic
from .errors import CalibkitError

DEMO_MARK = "demo.json"
VIEWS = 16


def _lens_error_px(model, truth):
    """RMS and worst (px) of the calibrated model's projection of the true rays of a
    40 x 30 pixel grid (where both are defined), and the centre's offset (px)."""
    w, h = truth.image_size
    X, Y = np.meshgrid(np.linspace(0, w - 1, 40), np.linspace(0, h - 1, 30))
    q = np.column_stack([X.ravel(), Y.ravel()])
    v = truth.cam2world(q)
    ok = np.all(np.isfinite(v), axis=1)
    e = np.linalg.norm(model.world2cam(v[ok], exact=True) - q[ok], axis=1)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))), float(e.max()), [float(v) for v in model.center - truth.center]


def run_demo(out_dir, *, seed=0, overwrite=False, log=None) -> dict:
    """Run every stage into out_dir; returns the summary (also out/demo.json).
    log : called with one line per stage (None: silent)."""
    from .boards import Board
    from .calibration.session import calibrate
    from .crosscheck import run_crosscheck
    from .lens.files import save_model
    from .lens.presets import upward_fisheye_model
    from .report import write_report
    from .slam.run import run_sequence, to_doc, write_run_report
    from .slam.sequence import read_sequence
    from .synth.sequence import render_sequence
    from .synth.session import render_session
    _say = log or (lambda msg: None)
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise CalibkitError(f"{out}: exists and is not a folder")
    ours = (out / DEMO_MARK).exists()
    t_all = time.perf_counter()
    truth = upward_fisheye_model()
    board = Board(9, 6, 0.04)
    times = {}
    with atomic.building_dir(out, overwrite=overwrite or ours) as d:
        t = time.perf_counter()
        _say(f"1/5 rendering a {VIEWS}-view calibration session through the true lens "
             f"({truth.fov_deg:.0f} deg, {truth.image_size[0]}x{truth.image_size[1]})")
        session = render_session(d / "session", truth, board=board, views=VIEWS, seed=seed)
        times["render_session_s"] = time.perf_counter() - t

        t = time.perf_counter()
        _say("2/5 calibrating, cross-checking, writing the calibration report")
        cal = calibrate(session, progress=True)
        model_path = save_model(cal.model, d / "model.json")
        times["calibrate_s"] = time.perf_counter() - t
        t = time.perf_counter()
        cc = run_crosscheck(cal, board, progress=True)
        times["crosscheck_s"] = time.perf_counter() - t
        write_report(d / "calibration", cal=cal, board=board, crosscheck=cc, command="calibkit demo",
                     title="Demo calibration (rendered session, known lens)")
        rms, worst, dc = _lens_error_px(cal.model, truth)
        st = cal.stats()
        calib = {"rms_px": st["rms_px"], "images_used": len(cal.images), "images_total": VIEWS,
                 "vs_truth_rms_px": rms, "vs_truth_worst_px": worst, "centre_offset_px": dc,
                 "crosscheck": [{"name": f.name, "ok": bool(f.ok), "rms_px": getattr(f, "rms_px", None)}
                                for f in cc["fits"]],
                 "diffs": [{"name": x.name, "median_px": getattr(x, "median_px", None)} for x in cc["diffs"]]}

        t = time.perf_counter()
        _say("3/5 rendering the ceiling sequence through the true lens (the 2017 thesis's circle, a table on the path)")
        seq_dir = render_sequence(d / "sequence", truth, seed=seed)
        times["render_sequence_s"] = time.perf_counter() - t

        t = time.perf_counter()
        _say("4/5 laser + ceiling + SLAM with the calibrated model")
        seq = read_sequence(seq_dir)
        runs, docs = {}, {}
        for f in ("ekf", "ukf"):
            runs[f] = run_sequence(seq, cal.model, filter=f, progress=True)
            docs[f] = to_doc(runs[f], seq, model_path)
            write_run_report(d / f"slam-{f}", runs[f], seq, docs[f], title=f"Demo SLAM ({f.upper()}, calibrated model)")
        times["slam_s"] = time.perf_counter() - t
        stages = _stage_truth(runs["ekf"], seq)

        _say("5/5 the summary page")
        summary = {"format": "calibkit-demo", "seed": seed, "true_lens": truth.lensmodel,
                   "calibration": calib, "stages": stages,
                   "slam": {f: docs[f].get("errors") for f in docs}, "seconds": times}
        summary["seconds"]["total_s"] = time.perf_counter() - t_all
        atomic.write_json(d / DEMO_MARK, summary)
        atomic.write_text(d / "index.html", _page(summary, docs))
    return summary


def _stage_truth(run, seq):
    """Per photo: the laser's height and the corners against the truth records."""
    from .slam.photo import yaw_matrix
    tj = json.loads((seq.path / "truth.json").read_text())
    recs = {r.get("step", i): r for i, r in enumerate(tj.get("photos", []))}
    heights, corner_err = [], []
    for p in run["photos"]:
        r = recs.get(p["step"])
        if r is None:
            continue
        H = r.get("ceiling_height_m")
        if p["laser_height_m"] is not None and H is not None and not r.get("under_table"):
            heights.append(p["laser_height_m"] - H)
        if p["corners"] and r.get("corners"):
            T = np.array([c["xyz_m"] for c in r["corners"]], float)[:, :2]
            T = T @ yaw_matrix(seq.camera.yaw_offset_rad).T  # camera to robot frame, as calibkit.slam.photo does
            for c in p["corners"]:
                corner_err.append(float(np.min(np.linalg.norm(T - np.array(c["xy_m"]), axis=1))))
    h = np.array(heights)
    ce = np.array(corner_err)
    return {"laser_height_error_cm": {"n": len(h), "mean": float(100 * h.mean()) if len(h) else None,
                                      "worst": float(100 * np.abs(h).max()) if len(h) else None},
            "corner_error_cm": {"n": len(ce), "mean": float(100 * ce.mean()) if len(ce) else None,
                                "worst": float(100 * ce.max()) if len(ce) else None},
            "photos_rejected": [{"step": p["step"], "reason": p["reason"]} for p in run["photos"]
                                if p["status"] in ("rejected", "no_height")]}


def _page(s, docs):
    from .htmlpage import CSS, escape as _e, img as _img, num as _num, table as _table
    c, st = s["calibration"], s["stages"]
    rows = [["calibration", f"RMS {_num(c['rms_px'])} px on {c['images_used']}/{c['images_total']} views",
             f"calibrated vs true lens: RMS {_num(c['vs_truth_rms_px'])} px, worst {_num(c['vs_truth_worst_px'])} px; "
             f"centre off by ({_num(c['centre_offset_px'][0])}, {_num(c['centre_offset_px'][1])}) px"],
            ["cross-check", ", ".join(f"{f['name']} {'RMS ' + _num(f['rms_px']) + ' px' if f['ok'] else 'failed'}"
                                      for f in c["crosscheck"]),
             ", ".join(f"{x['name']}: median {_num(x['median_px'])} px" for x in c["diffs"])],
            ["laser height", f"{st['laser_height_error_cm']['n']} photos",
             f"error mean {_num(st['laser_height_error_cm']['mean'], '+.2f')} cm, worst "
             f"{_num(st['laser_height_error_cm']['worst'], '.2f')} cm"],
            ["ceiling corners", f"{st['corner_error_cm']['n']} corners",
             f"error mean {_num(st['corner_error_cm']['mean'], '.2f')} cm, worst "
             f"{_num(st['corner_error_cm']['worst'], '.2f')} cm"],
            ["photos rejected", str(len(st["photos_rejected"])),
             "; ".join(f"step {p['step']}: {p['reason']}" for p in st["photos_rejected"]) or "none"]]
    for f, er in s["slam"].items():
        if not er:
            continue
        room = er.get("room")
        rows.append([f"SLAM {f.upper()}", f"position RMSE {_num(100 * er['position_rmse_m'], '.1f')} cm, heading RMSE "
                     f"{_num(er['heading_rmse_deg'], '.2f')} deg (odometry alone "
                     f"{_num(100 * er['odometry_position_rmse_m'], '.1f')} cm)",
                     (f"room {_num(room['width_m'])} x {_num(room['length_m'])} m vs true "
                      f"{_num(room['true_width_m'])} x {_num(room['true_length_m'])} m "
                      f"(error {_num(100 * room['width_error_m'], '+.1f')} / {_num(100 * room['length_error_m'], '+.1f')} cm)"
                      if room else "room: fewer than 4 landmarks in the map")
                     + f"; ANEES {_num(er['anees'], '.2f')}"])
    t = s["seconds"]
    return "\n".join([
        f"<!doctype html><html><head><meta charset='utf-8'><title>calibkit demo</title><style>{CSS}</style></head><body>",
        "<h1>calibkit, end to end</h1>",
        f"<p class='meta'>A lens known exactly ({_e(s['true_lens'])}, 170 deg, 640x480) renders a calibration "
        f"session and a ceiling sequence; the sequence is processed with the model CALIBRATED from the session. "
        f"Seed {s['seed']}; {_num(t['total_s'], '.0f')} s in all.</p>",
        "<nav><a href='calibration/index.html'>calibration report</a><a href='slam-ekf/index.html'>SLAM (EKF)</a>"
        "<a href='slam-ukf/index.html'>SLAM (UKF)</a><a href='demo.json'>demo.json</a></nav>",
        "<h2>Each stage against the truth</h2>",
        _table(["stage", "result", "against the truth"], rows),
        "<h2>SLAM (EKF) with the calibrated model</h2>", _img("slam-ekf/trajectory.png", "trajectory"),
        _img("slam-ekf/errors.png", "errors"),
        "<h2>Time</h2>", _table(["stage", "s"], [[k, _num(v, ".1f")] for k, v in t.items()], num_cols=(1,)),
        "</body></html>"])
