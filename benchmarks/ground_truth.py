"""Ground-truth figures: how close calibkit's calibration comes to a known lens.

1. Corners projected through calibkit.synth.default_true_model() (an exact ocam4
   190-degree fisheye) with N(0, 0.1^2) px noise per coordinate, 14 views of a
   9x6 board, fitted at orders 3, 4, 5;
2. the bundled rendered session sessions/synth-fisheye (pixels through detection)
   against its truth.json.

Prints the fit RMS, the error of the recovered projection against the true one
over the observed corners (px), the uncertainty the calibration predicts for it,
and the centre error. Run: .venv/bin/python benchmarks/ground_truth.py
"""

import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def report(name, cal, truth, q):
    from calibkit.calibration.uncertainty import projection_sigma
    from calibkit.crosscheck import projection_diff_px
    err = projection_diff_px(cal.model, truth, q)
    sig = projection_sigma(cal.model, cal.cov_intrinsics, truth.cam2world(q.reshape(-1, 2)))
    dc = cal.model.center - truth.center
    sd = dict(zip(cal.model.params_info, cal.model.stdev))
    st = cal.stats()
    print(f"{name:34s} fit RMS {st['rms_px']:.3f} px | vs truth RMS {np.sqrt(np.mean(err ** 2)):.3f}"
          f" max {err.max():.3f} px | predicted 1-sigma RMS {np.sqrt(np.mean(sig ** 2)):.3f} px"
          f" | centre off ({dc[0]:+.3f}, {dc[1]:+.3f}) px, sd ({sd['cx']:.3f}, {sd['cy']:.3f})")


def main():
    from calibkit.boards import Board
    from calibkit.calibration import solve
    from calibkit.calibration.session import calibrate
    from calibkit.synth import default_true_model, noisy_corners
    truth = default_true_model()
    board = Board(9, 6, 0.04)
    q, _ = noisy_corners(truth, board, 14, 0.1, seed=11)
    names = [f"v{i}" for i in range(len(q))]
    for order in (3, 4, 5):
        cal = solve(q, names, board, truth.image_size, order=order, warp=False, robust=False)
        report(f"noise 0.1 px, order {order}", cal, truth, q)
    session = ROOT / "sessions" / "synth-fisheye"
    cal = calibrate(session)
    doc = json.loads((session / "truth.json").read_text())
    q_true = np.array([v["corners_px"] for v in doc["views"]])
    corner_err = np.linalg.norm(cal.observed - q_true, axis=-1)
    print(f"bundled session: detected corners vs truth RMS {np.sqrt(np.mean(corner_err ** 2)):.3f} px,"
          f" max {corner_err.max():.3f} px")
    report("bundled session (render+detect)", cal, truth, q_true)


if __name__ == "__main__":
    main()
