"""Cross-check benchmark on ../shared/sessions/ocam-fisheye1: OpenCV's fisheye (KB) and
omnidir (Mei) and mrcal's OPENCV8 and splined models fitted to the very corners calibkit
used, each beside calibkit's own calibration.

Prints the table (RMS of the per-corner Euclidean error over each fit's inliers and over
all its corners, median, worst, outliers, images, time, and the ratio of each fit's time
to calibkit's calibrate time, warm), the projection-difference verdicts, the OpenCV fits
on a flat board (what OpenCV gives when nobody tells it the board is bowed), and the
cross-validation of random halves for a few seeds (repeatability).

Run: .venv/bin/python benchmarks/bench_crosscheck.py
"""

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SESSION = ROOT.parent / "shared" / "sessions" / "ocam-fisheye1"


def best_of(f, n=3):
    best, out = float("inf"), None
    for _ in range(n):
        t = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t)
    return best, out


def main():
    if not SESSION.is_dir():
        print(f"{SESSION} not found: this benchmark needs ../shared/sessions beside the checkout")
        return 1
    import calibkit
    from calibkit import crosscheck as xc
    from calibkit.commands.crosscheck import print_crosscheck
    board = calibkit.read_session(SESSION).board
    t = time.perf_counter()
    calibkit.calibrate(SESSION)  # detection (or its cache) and jax's compiled programs
    cold = time.perf_counter() - t
    t = time.perf_counter()
    cal = calibkit.calibrate(SESSION)
    warm = time.perf_counter() - t
    print(f"calibkit calibrate (cached corners): cold {cold:.2f} s, warm {warm:.2f} s "
          f"(solve {cal.seconds:.2f} s); ratios below are against the warm calibrate")
    res = xc.run_crosscheck(cal, board)
    # time each fit on its own, best of 3 (the splined fit is timed with its seed given)
    seed = next(f for f in res["fits"] if f.name == "mrcal-opencv8")
    timers = {"opencv-fisheye": lambda: xc.fit_opencv_fisheye(cal, board),
              "opencv-omnidir": lambda: xc.fit_opencv_omnidir(cal, board),
              "mrcal-opencv8": lambda: xc.fit_mrcal_opencv8(cal, board),
              "mrcal-splined": lambda: xc.fit_mrcal_splined(cal, board, seed_fit=seed)}
    for f in res["fits"]:
        f.seconds, _ = best_of(timers[f.name])
    res["calibkit"]["seconds"] = warm
    print()
    print_crosscheck(res)
    sp = next(f for f in res["fits"] if f.name == "mrcal-splined")
    print(f"  mrcal-splined configuration: {sp.lensmodel}")
    pc, uc = xc.ocam_callables(cal.model)
    covered = res["diffs"][0].covered
    t_diff, _ = best_of(lambda: [xc.projection_diff(f"calibkit-ocam4 vs {f.name}", pc, uc, f.project, f.unproject,
                                                    cal.model.image_size, covered) for f in res["fits"]], 1)
    print(f"  the four projection differences take {t_diff:.2f} s (40 x 30 grid, rotation fit)")

    print("\nOpenCV on a flat board (the bow calibkit and mrcal estimate left out):")
    for fit in (xc.fit_opencv_fisheye(cal, board, board_warp="flat"),
                xc.fit_opencv_omnidir(cal, board, board_warp="flat")):
        d = xc.projection_diff(f"calibkit-ocam4 vs {fit.name}", pc, uc, fit.project, fit.unproject,
                               cal.model.image_size, covered, threshold_px=res["threshold_px"])
        print(f"  {fit.name:15s} RMS {fit.rms_px:.3f} px, median {fit.median_px:.3f}, worst {fit.max_px:.3f};"
              f" {d.verdict}")

    print("\ncross-validation: two random halves of the session, each calibrated by calibkit, differenced")
    meds = []
    for s in range(4):
        cv = xc.cross_validate(SESSION, seed=s)
        d = cv["diff"]
        meds.append(d.median_px)
        print(f"  seed {s}: {len(cv['a']['images_used'])} + {len(cv['b']['images_used'])} images, RMS "
              f"{cv['a']['rms_px']:.3f} / {cv['b']['rms_px']:.3f} px; {d.verdict}")
    print(f"  median difference over the seeds: {np.median(meds):.3f} px (range {min(meds):.3f}-{max(meds):.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
