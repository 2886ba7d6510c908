"""From images, cold, as a user waits: `calibkit calibrate SESSION --no-cache` against what an
OpenCV user runs on the same folder, each in a new process, side by side (ratio = calibkit /
OpenCV; medians of --runs interleaved runs).

- checkerboard: findChessboardCorners + cornerSubPix + cv2.fisheye.calibrate;
- ChArUco: cv2.aruco.CharucoDetector + cv2.calibrateCamera.

Sessions: ../shared/sessions/ocam-fisheye1 and ocam-ladybug (when present), 34 checkerboard views
and a ChArUco session rendered here through calibkit's default lens. cv2.fisheye.calibrate
refuses some views of a wide fisheye (its start cannot undistort them): the OpenCV side drops
them as its user must (the view CALIB_CHECK_COND names, else the one reaching farthest from the
centre) and retries, and its wall without the refused attempts is printed too. The second pass's
share of calibkit's time is printed from its --json (second_pass.seconds).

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
        return (P.copy(), cv2.cornerSubPix(g, c, (5, 5), (-1, -1), crit).reshape(-1, 1, 2).astype(np.float64)) if ok else None
else:
    sq_x, sq_y, sq, mk, dname = int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5]), float(sys.argv[6]), sys.argv[7]
    board = cv2.aruco.CharucoBoard((sq_x, sq_y), sq, mk, cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname)))
    det = cv2.aruco.CharucoDetector(board)

    def points(g):
        cc, ci, _, _ = det.detectBoard(g)
        return board.matchImagePoints(cc, ci) if ci is not None and len(ci) >= 6 else None
obj, img, size, failed = [], [], None, 0.0
for f in sorted(glob.glob(folder + "/*")):
    g = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
    if g is None:
        continue
    size = g.shape[::-1]
    got = points(g)
    if got is not None:
        obj.append(got[0]); img.append(got[1])
if kind == "checkerboard":
    # as an OpenCV user must on a wide fisheye: CALIB_CHECK_COND names the view it refuses, which is
    # dropped; an error that names none (InitExtrinsics cannot undistort a view) drops the view whose
    # corners reach farthest from the image centre; until it goes through
    import re
    flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW | cv2.fisheye.CALIB_CHECK_COND
    import time
    while True:
        t = time.perf_counter()
        try:
            rms = cv2.fisheye.calibrate(obj, img, size, np.eye(3), np.zeros((4, 1)), flags=flags)[0]
            break
        except cv2.error as e:
            failed += time.perf_counter() - t
            if len(img) <= 3:
                raise
            m = re.search(r"input array (\d+)", str(e))
            c = np.array(size) / 2
            j = int(m.group(1)) if m else max(range(len(img)), key=lambda i: np.abs(img[i] - c).max())
            del obj[j], img[j]
else:
    rms = cv2.calibrateCamera(obj, img, size, None, None)[0]
print(len(obj), rms, failed)  # failed: the seconds of the calibrations OpenCV refused
"""


def wall(cmd, env, cwd=None, opencv=False):
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=cwd)
    dt = time.perf_counter() - t
    if r.returncode not in (0, 1) or (opencv and r.returncode):
        raise SystemExit(f"{cmd[:3]}... failed: {r.stderr.strip()[-300:]}")
    return dt, r.stdout


def compare(label, session, opencv_cmd, runs, tmp):
    """Print calibkit's and OpenCV's medians and their ratio; beside OpenCV's wall, its floor: the
    wall less the calibrations it refused (what OpenCV costs on views it takes at once)."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp / "xdg")}
    ck_env = {**env, "PYTHONPATH": str(ROOT)}
    ck, cv, floor, second = [], [], [], []
    for k in range(runs):
        out = tmp / f"{label}-{k}.json"
        dt, stdout = wall([sys.executable, "-m", "calibkit.cli", "calibrate", str(session), "--no-cache", "--json",
                           "-o", str(out)], ck_env, cwd=ROOT)
        doc = json.loads(stdout)
        ck.append(dt)
        second.append((doc.get("second_pass") or {}).get("seconds", 0.0))
        dt, cv_out = wall([sys.executable, "-c", opencv_cmd[0], *opencv_cmd[1:]], env, opencv=True)
        cv_views, cv_rms, failed = cv_out.split()
        cv.append(dt)
        floor.append(dt - float(failed))
    a, b, f = statistics.median(ck), statistics.median(cv), statistics.median(floor)
    print(f"{label}\n  calibkit {a:6.2f} s [{min(ck):.2f}-{max(ck):.2f}] (second pass {statistics.median(second):5.2f} s; "
          f"{doc['images_used']} of {doc['images_total']} views, RMS {doc['rms_px']:.3f} px)\n"
          f"  OpenCV   {b:6.2f} s [{min(cv):.2f}-{max(cv):.2f}] ({cv_views} views, RMS {float(cv_rms):.3f} px); "
          f"without the calibrations it refused {f:5.2f} s\n"
          f"  ratio calibkit / OpenCV {a / b:5.2f}; to OpenCV without its refusals {a / f:5.2f}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"from images, cold, new processes; medians of {a.runs} interleaved runs; load {os.getloadavg()[0]:.1f}")
        for name, cols, rows in (("ocam-fisheye1", 8, 6), ("ocam-ladybug", 8, 5)):
            s = SHARED / name
            if s.is_dir():
                compare(f"checkerboard: {name} ({len(list((s / 'images').iterdir()))} images)", s,
                        [OPENCV, "checkerboard", str(s / "images"), str(cols), str(rows)], a.runs, tmp)
        from calibkit.boards import make_board
        from calibkit.synth import render_session
        s = render_session(tmp / "checker34", views=34, seed=5, progress=False)
        compare("checkerboard: rendered 9x6 (34 images)", s,
                [OPENCV, "checkerboard", str(s / "images"), "9", "6"], a.runs, tmp)
        board = make_board("charuco", (7, 5), 0.05, 0.037, "4x4_50")
        s = render_session(tmp / "charuco", board=board, views=5, seed=2, progress=False)
        compare("ChArUco: rendered 7x5 (5)", s,
                [OPENCV, "charuco", str(s / "images"), "7", "5", "0.05", "0.037", "DICT_4X4_50"], a.runs, tmp)


if __name__ == "__main__":
    main()
