"""Checkerboard against ChArUco against AprilGrid on the 190-degree lens, boards reaching the
image edge.

One seeded set of poses (half of them cutting the board at the image edge or beyond the
lens's view, half whole) is drawn for a 9x6 checkerboard of 40 mm squares and moved onto
each target (calibkit.synth.session.pose_for_board: the same middle of the corner grid, the
same orientation, the printed side towards the camera):

- checkerboard: 9x6 inner corners, 40 mm squares (10x7 squares, 0.40 x 0.28 m);
- ChArUco: 10x7 squares of 40 mm, 30 mm 5x5_100 markers (the same corner grid);
- AprilGrid: 6x4 tags of 45 mm, spacing 0.3 (0.36 x 0.25 m), 36h11.

Each session is rendered through calibkit.synth.default_true_model() (1032x778, 190 deg
across) and calibrated by calibkit.calibrate (detection, the rectified second pass, solve).
Printed per target: views and corners used (inliers), the detected corners' error against
the truth by off-axis band, the fitted model's projection against the true model's by
off-axis band (rays fixed in the camera frame, no rotation fitted, 36 azimuths per angle),
and the projection uncertainty (calibration.uncertainty.projection_sigma, 1 sigma) at 80 deg
off-axis; the ratios are to the checkerboard.

Run: .venv/bin/python benchmarks/targets.py [--views 20] [--seed 5] [--keep DIR]
"""

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BANDS_DEG = ((0, 30), (30, 60), (60, 80), (80, 90), (90, 100), (100, 135))


def boards():
    from calibkit.boards import Board, make_board
    return {"checkerboard": Board(9, 6, 0.04),
            "charuco": make_board("charuco", (10, 7), 0.04, 0.03, "5x5_100"),
            "aprilgrid": make_board("aprilgrid", (6, 4), 0.045, spacing_ratio=0.3)}


def shared_poses(model, board, views, seed):
    """Half the views cut by the image edge, half whole, seeded; T_cam_board of `board`."""
    from calibkit.synth import random_poses
    rng = np.random.default_rng(seed)
    cut = views // 2
    return random_poses(model, board, views - cut, rng) + random_poses(model, board, cut, rng, cut=True)


def band_rays(model, lo_deg, hi_deg, n_theta=4, n_az=36):
    """(K, 3) unit rays at off-axis angles spread over [lo, hi) deg and n_az azimuths, inside
    the image (the true model projects them onto it)."""
    th = np.radians(np.linspace(lo_deg, hi_deg, n_theta, endpoint=False) + (hi_deg - lo_deg) / (2 * n_theta))
    az = np.linspace(0, 2 * np.pi, n_az, endpoint=False)
    T, A = np.meshgrid(th, az)
    v = np.stack([np.sin(T) * np.cos(A), np.sin(T) * np.sin(A), np.cos(T)], -1).reshape(-1, 3)
    q = model.world2cam(v, exact=True)
    w, h = model.image_size
    ok = np.isfinite(q).all(1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    return v[ok]


def evaluate(name, session, truth_model, cal, seconds, n_whole):
    from calibkit.calibration.uncertainty import projection_sigma
    from calibkit.lens.ocam_np import theta_of_pixels
    doc = json.loads((session / "truth.json").read_text())
    truth = {v["image"]: np.array([[np.nan, np.nan] if c is None else c for c in v["corners_px"]])
             for v in doc["views"]}  # null: outside the image
    q_true = np.stack([truth[i] for i in cal.images])
    det_err = np.linalg.norm(cal.observed - q_true, axis=-1)[cal.inlier]
    m = truth_model
    th_det = np.degrees(theta_of_pixels(m.params, m.order, q_true[cal.inlier], m.rho_max))
    row = {"target": name, "views": len(cal.images), "corners": int(cal.inlier.sum()),
           "outliers": len(cal.outliers), "rms_px": cal.stats()["rms_px"], "seconds": seconds,
           "observed_fov_deg": float(2 * np.nanmax(th_det)), "det": {}, "model": {},
           "cut_views": sum(int(i.split("_")[1].split(".")[0]) >= n_whole for i in cal.images)}
    for lo, hi in BANDS_DEG:
        sel = (th_det >= lo) & (th_det < hi)
        row["det"][(lo, hi)] = (int(sel.sum()), float(np.sqrt(np.mean(det_err[sel] ** 2))) if sel.any() else np.nan)
        v = band_rays(m, lo, hi)
        e = np.linalg.norm(cal.model.world2cam(v, exact=True) - m.world2cam(v, exact=True), axis=1)
        row["model"][(lo, hi)] = (float(np.sqrt(np.nanmean(e ** 2))), float(np.nanmax(e)))
    v80 = band_rays(m, 80, 80.001, n_theta=1)
    sig = projection_sigma(cal.model, cal.cov_intrinsics, v80)
    row["sigma80"] = (float(np.sqrt(np.mean(sig ** 2))), float(np.max(sig)))
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--views", type=int, default=20)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--keep", help="render the sessions into DIR and keep them (default: a temporary folder)")
    a = ap.parse_args()
    from calibkit.calibration.session import calibrate
    from calibkit.synth import default_true_model, render_session
    from calibkit.synth.session import pose_for_board
    model = default_true_model()
    bs = boards()
    poses = shared_poses(model, bs["checkerboard"], a.views, a.seed)
    base = Path(a.keep) if a.keep else Path(tempfile.mkdtemp(prefix="calibkit-targets-"))
    rows = []
    try:
        for name, b in bs.items():
            p = [pose_for_board(r, t, bs["checkerboard"], b) for r, t in poses]
            out = base / name
            if not (out / "truth.json").exists():
                t0 = time.perf_counter()
                render_session(out, model, board=b, views=a.views, seed=a.seed, poses=p, progress=True,
                               overwrite=True)
                print(f"{name}: rendered {a.views} views in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
            t0 = time.perf_counter()
            cal = calibrate(out, progress=True, use_cache=False)
            rows.append(evaluate(name, out, model, cal, time.perf_counter() - t0, a.views - a.views // 2))
    finally:
        if not a.keep:
            shutil.rmtree(base, ignore_errors=True)

    ref = rows[0]
    print(f"\n190-degree lens (calibkit.synth.default_true_model), {a.views} views (seed {a.seed}): "
          f"{a.views - a.views // 2} whole, {a.views // 2} cut by the image edge; same poses for every target\n")
    print(f"{'target':13s} {'views':>5s} {'cut':>4s} {'corners':>7s} {'ratio':>6s} {'outl.':>5s} {'fit RMS':>8s} "
          f"{'obs. FOV':>8s} {'sigma@80deg':>12s} {'ratio':>6s} {'calib s':>7s}")
    for r in rows:
        print(f"{r['target']:13s} {r['views']:5d} {r['cut_views']:4d} {r['corners']:7d} {r['corners'] / ref['corners']:6.2f} "
              f"{r['outliers']:5d} {r['rms_px']:8.3f} {r['observed_fov_deg']:8.1f} {r['sigma80'][0]:12.3f} "
              f"{r['sigma80'][0] / ref['sigma80'][0]:6.2f} {r['seconds']:7.1f}")
    print("\nfitted model vs true model, px (RMS / max over rays at 36 azimuths), by off-axis band:")
    print(f"{'target':13s} " + " ".join(f"{f'{lo}-{hi} deg':>15s}" for lo, hi in BANDS_DEG))
    for r in rows:
        print(f"{r['target']:13s} " + " ".join(f"{r['model'][b][0]:7.3f}/{r['model'][b][1]:7.3f}" for b in BANDS_DEG))
    print("\ndetected corners (inliers) vs truth, px RMS (count), by the true corner's off-axis band:")
    print(f"{'target':13s} " + " ".join(f"{f'{lo}-{hi} deg':>15s}" for lo, hi in BANDS_DEG))
    for r in rows:
        print(f"{r['target']:13s} " + " ".join(f"{r['det'][b][1]:7.3f} ({r['det'][b][0]:4d})" for b in BANDS_DEG))
    print("\nviews: used of the session's (cut: of those cut by the image edge); corners: inliers; obs. FOV: "
          "twice the largest off-axis angle of a used corner, deg; calib s: calibkit.calibrate, detection and the "
          "rectified second pass included")
    print("sigma@80deg: the calibration's 1-sigma projection uncertainty (RMS over azimuths) 80 deg off-axis;"
          " it measures sampling error, not model error (the model rows do).")


if __name__ == "__main__":
    main()
