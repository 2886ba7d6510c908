"""From images, cold, as a user waits: `calibkit calibrate SESSION --no-cache` against what an
OpenCV user runs on the same folder, each in a new process, side by side (ratio = calibkit /
OpenCV; medians of --runs interleaved runs).

- checkerboard: findChessboardCorners + cornerSubPix + cv2.fisheye.calibrate;
- ChArUco: cv2.aruco.CharucoDetector + cv2.calibrateCamera.

Sessions: ../shared/sessions/ocam-fisheye1 (when present) and a ChArUco session rendered here
through calibkit's default lens. The second pass's share of calibkit's time is printed from
its --json (second_pass.seconds).

calibkit runs as `python -m calibkit.cli` from this tree (PYTHONPATH = the tree), so a worktree without its own
.venv measures its own code.

usage: .venv/bin/python benchmarks/bench_from_images.py [--runs 3]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "sessions"

# What an OpenCV user runs, in a new process: argv = kind folder ...; every image decoded once.
OPENCV = r"""
import sys, glob, cv2, numpy as np
kind, folder = sys.argv[1], sys.argv[2]
if kind == "checkerboard":
    cols, rows = int(sys.argv[3]), int(sys.argv[4])
    P = np.zeros((cols * rows, 1, 3)); P[:, 0, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 1e-3)

    def points(g):
        ok, c = cv2.findChessboardCorners(g, (cols, rows), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        return (P.copy(), cv2.cornerSubPix(g, c, (5, 5), (-1, -1), crit).astype(np.float64)) if ok else None
else:
    sq_x, sq_y, sq, mk, dname = int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6]), sys.argv[7]
    board = cv2.aruco.CharucoBoard((sq_x, sq_y), sq, mk, cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname)))
    det = cv2.aruco.CharucoDetector(board)

    def points(g):
        cc, ci, _, _ = det.detectBoard(g)
        return board.matchImagePoints(cc, ci) if ci is not None and len(ci) >= 6 else None
obj, img, size = [], [], None
for f in sorted(glob.glob(folder + "/*")):
    g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
    if g is None:
        continue
    size = g.shape[::-1]
    got = points(g)
    if got is not None:
        obj.append(got[0]); img.append(got[1])
if kind == "checkerboard":
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
    rms = cv2.fisheye.calibrate(obj, img, size, np.eye(3), np.zeros((4, 1)), flags=flags)[0]
else:
    rms = cv2.calibrateCamera(obj, img, size, None, None)[0]
print(len(obj), rms)
"""


def wall(cmd, env, cwd=None):
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    dt = time.perf_counter() - t
    if r.returncode not in (0, 1):
        raise SystemExit(f"{cmd[:3]}... failed: {r.stderr.strip()[-300:]}")
    return dt, r.stdout


def compare(label, session, opencv_cmd, runs, tmp):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp / "xdg")}
    ck_env = {**env, "PYTHONPATH": str(ROOT)}
    ck, cv, second = [], [], []
    for k in range(runs):
        out = tmp / f"{label}-{k}.json"
        dt, stdout = wall([sys.executable, "-m", "calibkit.cli", "calibrate", str(session), "--no-cache", "--json",
                           "-o", str(out)], ck_env, cwd=ROOT)
        doc = json.loads(stdout)
        ck.append(dt)
        second.append((doc.get("second_pass") or {}).get("seconds", 0.0))
        dt, _ = wall([sys.executable, "-c", opencv_cmd[0], *opencv_cmd[1:]], env)
        cv.append(dt)
    a, b = statistics.median(ck), statistics.median(cv)
    print(f"{label:34s} calibkit {a:6.2f} s [{min(ck):.2f}-{max(ck):.2f}] (second pass {statistics.median(second):5.2f} s, "
          f"{doc['images_used']} views, RMS {doc['rms_px']:.3f} px)   OpenCV {b:6.2f} s [{min(cv):.2f}-{max(cv):.2f}]   "
          f"ratio {a / b:5.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"from images, cold, new processes; medians of {a.runs} interleaved runs; load {os.getloadavg()[0]:.1f}")
        if (SHARED / "ocam-fisheye1").is_dir():
            s = SHARED / "ocam-fisheye1"
            compare("checkerboard: ocam-fisheye1 (15)", s,
                    [OPENCV, "checkerboard", str(s / "images"), "8", "6"], a.runs, tmp)
        from calibkit.boards import make_board
        from calibkit.synth import render_session
        board = make_board("charuco", (7, 5), 0.05, 0.037, "4x4_50")
        s = render_session(tmp / "charuco", board=board, views=5, seed=2, progress=False)
        compare("ChArUco: rendered 7x5 (5)", s,
                [OPENCV, "charuco", str(s / "images"), "7", "5", "0.05", "0.037", "DICT_4X4_50"], a.runs, tmp)


if __name__ == "__main__":
    main()
