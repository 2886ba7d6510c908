"""Does following `calibkit capture-plan`'s advice shrink the worst projection uncertainty
faster than adding random views?

Set-up: the truth is calibkit.lens.presets.upward_fisheye_model() (an exact ocam4,
170 degrees across the 640x480 diagonal), the board 9x6 inner corners of 40 mm. Each repeat
(seed s) starts from START views (synth.noisy_corners: the truth's exact corners of
random_poses + N(0, NOISE_PX^2) per coordinate) and calibrates them (solve, warp=False).
Then STEPS views are added one at a time, the calibration solved again after each, by
three policies, each from the same start:

* advice: capture_plan(cal, board, n_next=1).next[0]'s pose (what the command prints);
* random: a random valid pose as synth.session draws them (centre anywhere in the image,
  distance 0.2-1.0 m log-uniform, tilt up to 50 degrees, any roll; whole board visible);
* random candidate: a random one of the very placements the advice scored (the same
  distances and tilts, chosen without the information matrix).

The new view's corners are the truth's (+ noise), not the plan's prediction. After each
step: the worst 1-sigma projection uncertainty over a 32x24 grid of pixels inside the lens
(calibration.plan.worst_sigma: the re-solved calibration's own covariance) and the worst
actual error against the truth over the same pixels (the truth's ray projected by the
estimate, minus the pixel; board poses pin the camera frame, so no rotation is fitted).
Printed: the mean over repeats per step, and the ratio advice / random.

    .venv/bin/python benchmarks/coverage_advice.py [--repeats 6] [--steps 8]

Measured (`--repeats 10 --steps 10`, 253 s on 2 busy cores; the same figures as the first,
jax, version of the plan), mean worst 1-sigma, px:

    views  advice  random  random-cand  advice/random
        4   4.952   4.952        4.952   1.00
        5   2.989   4.376        4.506   0.68
        6   1.963   3.958        4.143   0.50
        8   1.238   3.058        3.185   0.40
       10   0.939   2.574        2.719   0.36
       14   0.632   2.135        2.192   0.30

The advice's worst is below random's in 10/10 repeats after 10 added views; the worst
actual error against the truth follows (14 views: 0.75 px advice, 2.37 random, 2.15
random candidate). Random reaches the advice's 6-view worst (1.96 px) only after more
than 14 views.

With `--rotation compensated` (the advice minimising, and the table showing, the
uncertainty after the rotation the corners fix; 245 s): advice/random 0.64 at 5 views,
0.46 at 6, 0.32 at 10, 0.26 at 14 (0.474 against 1.857 px); 10/10 repeats below random.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibkit.boards import Board, board_points  # noqa: E402
from calibkit.calibration.pipeline import solve  # noqa: E402
from calibkit.calibration.plan import PLAN_GRID, capture_plan, candidate_poses, view_information, worst_sigma  # noqa: E402
from calibkit.lens.presets import upward_fisheye_model  # noqa: E402
from calibkit.poses import matrix_of  # noqa: E402
from calibkit.synth.corners import noisy_corners  # noqa: E402
from calibkit.synth.session import _candidate_poses, _pose_ok  # noqa: E402

BOARD = Board(9, 6, 0.04)
NOISE_PX = 0.3
START = 4


def corners_of(truth, pose, rng):
    """(N, 2) the truth's corners of pose (rvec, tvec) + noise; NaN outside the image."""
    P = board_points(BOARD)
    q = truth.world2cam(P @ matrix_of(pose[0]).T + pose[1], exact=True) + rng.normal(0, NOISE_PX, (len(P), 2))
    w, h = truth.image_size
    out = (q[:, 0] < 0) | (q[:, 0] > w - 1) | (q[:, 1] < 0) | (q[:, 1] > h - 1)
    q[out] = np.nan
    return q


def random_pose(truth, rng):
    while True:
        R, t, _, _ = _candidate_poses(truth, BOARD, 64, rng, (0.2, 1.0), 50.0)
        ok = np.flatnonzero(_pose_ok(truth, BOARD, R, t, 1.0, 8.0, 8.0))
        if ok.size:
            from scipy.spatial.transform import Rotation
            return Rotation.from_matrix(R[ok[0]]).as_rotvec(), t[ok[0]]


def random_candidate(cal, rng):
    dist = np.median(np.linalg.norm(cal.tvecs, axis=1))
    from calibkit.calibration.plan import DISTANCE_FACTORS
    rv, tv, *_ = candidate_poses(cal.model, BOARD, dist * np.array(DISTANCE_FACTORS))
    _, _, ok = view_information(cal.model, BOARD, rv, tv, cal.sigma_px)
    i = rng.choice(np.flatnonzero(ok))
    return rv[i], tv[i]


def true_worst_error(truth, cal):
    w, h = truth.image_size
    gx = (np.arange(PLAN_GRID[0]) + 0.5) * (w / PLAN_GRID[0]) - 0.5
    gy = (np.arange(PLAN_GRID[1]) + 0.5) * (h / PLAN_GRID[1]) - 0.5
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    rays = truth.cam2world(px)
    ok = np.all(np.isfinite(rays), axis=1)
    q = cal.model.world2cam(rays[ok], exact=True)
    return float(np.nanmax(np.linalg.norm(q - px[ok], axis=1)))


def run(truth, seed, steps, policy, rotation="fixed"):
    q0, _ = noisy_corners(truth, BOARD, START, NOISE_PX, seed)
    rng = np.random.default_rng([seed, {"advice": 1, "random": 2, "random candidate": 3}[policy]])
    qs = list(q0)

    def fit():
        return solve(np.stack(qs), [f"v{i}" for i in range(len(qs))], BOARD, truth.image_size, warp=False,
                     robust=False)
    cal = fit()
    worst, err = [worst_sigma(cal, rotation=rotation)], [true_worst_error(truth, cal)]
    for _ in range(steps):
        if policy == "advice":
            p = capture_plan(cal, BOARD, n_next=1, rotation=rotation).next[0]
            pose = (p.rvec, p.tvec)
        elif policy == "random":
            pose = random_pose(truth, rng)
        else:
            pose = random_candidate(cal, rng)
        qs.append(corners_of(truth, pose, rng))
        cal = fit()
        worst.append(worst_sigma(cal, rotation=rotation))
        err.append(true_worst_error(truth, cal))
    return np.array(worst), np.array(err)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--rotation", default="fixed", choices=("fixed", "compensated"),
                    help="the uncertainty the advice minimises and the table shows: rays fixed in the camera "
                         "frame (the report's map) or after the rotation the corners fix (the trusted region's)")
    a = ap.parse_args()
    truth = upward_fisheye_model()
    policies = ("advice", "random", "random candidate")
    res = {p: [] for p in policies}
    t0 = time.perf_counter()
    for s in range(a.repeats):
        for p in policies:
            res[p].append(run(truth, s, a.steps, p, a.rotation))
        print(f"repeat {s + 1}/{a.repeats} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    mean = {p: np.mean([r[0] for r in res[p]], axis=0) for p in policies}
    errs = {p: np.mean([r[1] for r in res[p]], axis=0) for p in policies}
    print(f"truth: upward_fisheye_model() 640x480 170 deg; board {BOARD.spec()}; noise {NOISE_PX} px; "
          f"{START} start views; mean over {a.repeats} repeats (seeds 0..{a.repeats - 1})")
    print(f"worst 1-sigma projection uncertainty, px (the re-solved calibration's own covariance; rotation {a.rotation})")
    print("views  advice  random  random-cand  advice/random  advice/random-cand")
    for k in range(a.steps + 1):
        print(f"{START + k:5d}  {mean['advice'][k]:6.3f}  {mean['random'][k]:6.3f}  {mean['random candidate'][k]:11.3f}"
              f"  {mean['advice'][k] / mean['random'][k]:13.2f}  {mean['advice'][k] / mean['random candidate'][k]:18.2f}")
    print("worst actual projection error against the truth, px")
    print("views  advice  random  random-cand  advice/random  advice/random-cand")
    for k in range(a.steps + 1):
        print(f"{START + k:5d}  {errs['advice'][k]:6.3f}  {errs['random'][k]:6.3f}  {errs['random candidate'][k]:11.3f}"
              f"  {errs['advice'][k] / errs['random'][k]:13.2f}  {errs['advice'][k] / errs['random candidate'][k]:18.2f}")
    wins = sum(r_a[0][-1] < r_r[0][-1] for r_a, r_r in zip(res["advice"], res["random"]))
    print(f"after {a.steps} added views the advice's worst uncertainty is below random's in {wins}/{a.repeats} repeats; "
          f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
