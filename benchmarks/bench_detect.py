"""Detection figures: how many boards calibkit keeps, and how accurate their corners are.

1. The real sessions in ../shared/sessions (skipped when absent): images used by
   the calibration of each, the RMS over all corners (rms_all_px) and over the
   inliers (rms_px), the corners used and the corners dropped by the per-corner
   checks, and for comparison how many images OpenCV's bare classic detector finds.
2. Rendered sessions with known truth (calibkit.synth.render_session through the
   190-degree default lens): images used and the RMS of the used corners against
   the true corners, px. --save FILE keeps each render's per-corner truth errors;
   --against FILE (saved by another version) adds the RMS and worst error over the
   corners both versions used (common_rms/common_max, this version; the other's in brackets).

The calibration is calibkit.calibration.session.calibrate, whatever version is
on the path: run this script with PYTHONPATH pointing at another checkout to get
that checkout's figures (the checkout on PYTHONPATH wins over this one).
Run: PYTHONPATH=. .venv/bin/python benchmarks/bench_detect.py [--no-real] [--no-render]
"""

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT))  # after PYTHONPATH, so another checkout can be measured
SESSIONS = ROOT.parent / "shared" / "sessions"
REAL = ("ocam-fisheye1", "ocam-miniomni", "ocam-ladybug", "ocam-vmrimage")
# rendered: (seed, views); the default 190-degree lens puts many boards near the rim
RENDERS = ((3, 15), (7, 15), (11, 15))  # 11: not used to tune the small-square rule


def classic_count(session) -> int:
    """Images where OpenCV's bare classic detector finds the full board."""
    import cv2
    from calibkit.detect import CLASSIC_FLAGS
    n = 0
    for p in session.images:
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        ok, _ = cv2.findChessboardCorners(gray, session.board.pattern_size, flags=CLASSIC_FLAGS)
        n += bool(ok)
    return n


def dropped_corners(cal) -> int:
    """Corners the detection dropped in the used views (0 where the version has no per-corner drop)."""
    return int(sum(r.get("dropped", 0) for r in getattr(cal, "detections", {}).values()))


def methods(cal) -> str:
    det = getattr(cal, "detections", {})
    counts = {}
    for name in cal.images:
        m = det.get(name, {}).get("method", "?")
        counts[m] = counts.get(m, 0) + 1
    return ",".join(f"{k}:{v}" for k, v in sorted(counts.items()))


def real_sessions():
    import calibkit
    from calibkit.session_folder import read_session
    from calibkit.calibration.session import calibrate
    print(f"calibkit from {Path(calibkit.__file__).parent}")
    print(f"{'session':15s} {'used':>7s} {'classic':>7s} {'rms_all':>8s} {'rms':>7s} {'corners':>8s} "
          f"{'dropped':>8s}  methods")
    for name in REAL:
        path = SESSIONS / name
        if not path.is_dir():
            print(f"{name:15s} skipped: {path} not found")
            continue
        s = read_session(path)
        cal = calibrate(path, use_cache=False)
        st = cal.stats()
        print(f"{name:15s} {len(cal.images):3d}/{len(s.images):<3d} {classic_count(s):7d} {st['rms_all_px']:8.3f} "
              f"{st['rms_px']:7.3f} {st['corners_used']:8d} {dropped_corners(cal):8d}  {methods(cal)}")


def renders(save=None, against=None):
    from calibkit.calibration.session import calibrate
    from calibkit.synth import render_session
    print(f"{'render':15s} {'used':>7s} {'truth_rms':>9s} {'truth_max':>9s} {'corners':>8s} {'inl_rms':>8s} "
          f"{'inl_max':>8s}  methods   (truth_*: all used corners; inl_*: the calibration's inliers)")
    other = json.loads(Path(against).read_text()) if against else {}
    saved = {}
    for seed, views in RENDERS:
        with tempfile.TemporaryDirectory() as tmp:
            out = render_session(Path(tmp) / "s", views=views, seed=seed, progress=False)
            truth = {v["image"]: np.array(v["corners_px"]) for v in json.loads((out / "truth.json").read_text())["views"]}
            cal = calibrate(out, use_cache=False)
            err = np.stack([np.linalg.norm(cal.observed[i] - truth[n], axis=1) for i, n in enumerate(cal.images)])
            saved[str(seed)] = {n: [None if not np.isfinite(e) else float(e) for e in err[i]]
                                for i, n in enumerate(cal.images)}
            common = ""
            if str(seed) in other:
                mine, theirs = [], []
                for i, n in enumerate(cal.images):
                    o = np.array([np.nan if e is None else e for e in other[str(seed)].get(n, [None] * err.shape[1])])
                    both = np.isfinite(err[i]) & np.isfinite(o)
                    mine.append(err[i][both]), theirs.append(o[both])
                mine, theirs = np.concatenate(mine), np.concatenate(theirs)
                rms = lambda e: np.sqrt(np.mean(e ** 2))
                common = (f"  common {mine.size}: rms {rms(mine):.4f} [{rms(theirs):.4f}] "
                          f"max {mine.max():.4f} [{theirs.max():.4f}]")
            inl = err[cal.inlier]
            err = err[np.isfinite(err)]
            print(f"seed {seed:<10d} {len(cal.images):3d}/{views:<3d} {np.sqrt(np.mean(err ** 2)):9.4f} "
                  f"{err.max():9.4f} {err.size:8d} {np.sqrt(np.mean(inl ** 2)):8.4f} {inl.max():8.4f}  {methods(cal)}{common}")
    if save:
        Path(save).write_text(json.dumps(saved) + "\n")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--save", metavar="FILE", help="write the renders' per-corner truth errors (JSON)")
    ap.add_argument("--against", metavar="FILE", help="errors saved by another version: compare the common corners")
    a = ap.parse_args()
    if not a.no_real:
        real_sessions()
    if not a.no_render:
        renders(a.save, a.against)


if __name__ == "__main__":
    main()
