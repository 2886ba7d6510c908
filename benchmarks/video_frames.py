"""Calibration from a rendered video with motion blur on some frames: which frames
calibkit.frames chooses, and the result against the truth, beside calibrating every
frame that shows a board (blurred ones included) and every sharp one.

Set-up: synth.video.render_video through lens.presets.upward_fisheye_model() (640x480,
170 degrees), board 9x6 x 40 mm, --seconds at --fps, a seeded quarter of the frames
smeared over 12 px (the board centre's image motion during the exposure), written as
.mp4 (mp4v) or .avi (MJPG). Frames are sampled every --every. Against the truth: on a
32x24 grid of pixels inside the region the boards cover (crosscheck.covered_region), the
truth's ray projected by the estimate minus the pixel (the board poses pin the camera
frame: no rotation fitted), median and worst; and the distortion centre's offset.

    .venv/bin/python benchmarks/video_frames.py [--seconds 12] [--fps 8] [--every 0.25s] [--suffix .mp4]

Measured (defaults, seed 1; 70 s): 48 frames sampled, 15 smeared; boards found in 6
smeared and 32 sharp; rejected as blurred 6/6 smeared, 0/32 sharp (edges 6.40-9.90 px
against 2.48-2.65 px); 30 chosen, 2 duplicates. Against the truth, median / worst px over
the covered region: chosen 0.347 / 0.461, every frame with a board (37) 0.461 / 0.633,
every sharp frame (32) 0.336 / 0.470. With --suffix .avi (MJPG): the same rejections;
chosen 0.255 / 0.331, every frame with a board 0.254 / 0.285, every sharp 0.249 / 0.290.
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibkit.boards import Board  # noqa: E402
from calibkit.calibration.session import calibrate  # noqa: E402
from calibkit.crosscheck import covered_region  # noqa: E402
from calibkit.frames import frames_session, parse_every  # noqa: E402
from calibkit.frames.session import board_toml, scan_frames  # noqa: E402
from calibkit.lens.presets import upward_fisheye_model  # noqa: E402
from calibkit.report.uncertainty import uncertainty_map  # noqa: E402
from calibkit.synth.video import render_video, truth_paths  # noqa: E402

BOARD = Board(9, 6, 0.04)


def against_truth(cal, truth):
    gx, gy, sig = uncertainty_map(cal, (32, 24))
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    err = np.linalg.norm(cal.model.world2cam(truth.cam2world(px), exact=True) - px, axis=1).reshape(sig.shape)
    m = covered_region(cal, gx, gy) & np.isfinite(err)
    return {"median": float(np.median(err[m])), "worst": float(np.max(err[m])), "sigma_worst": float(np.max(sig[m])),
            "centre": float(np.linalg.norm(np.asarray(cal.model.center) - truth.center)),
            "rms": cal.stats()["rms_px"], "views": len(cal.images)}


def session_of(recs, keep, folder):
    (folder / "images").mkdir(parents=True)
    (folder / "session.toml").write_text(board_toml(BOARD))
    for r in recs:
        if keep(r):
            (folder / "images" / f"{r['frame']}.png").write_bytes(r["png"])
    return folder


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--fps", type=float, default=8.0)
    ap.add_argument("--every", default="0.25s")
    ap.add_argument("--suffix", default=".mp4", choices=(".mp4", ".avi"))
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    truth = upward_fisheye_model()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        video = tmp / f"wave{a.suffix}"
        t0 = time.perf_counter()
        render_video(video, truth, board=BOARD, seconds=a.seconds, fps=a.fps, seed=a.seed, progress=False)
        import json
        blur = {f["frame"]: f["blur_px"] for f in json.loads(truth_paths(video)[0].read_text())["frames"]}
        t1 = time.perf_counter()
        every = parse_every(a.every)
        folder, dec = frames_session(video, BOARD, tmp / "chosen", every=every, progress=False)
        t2 = time.perf_counter()
        recs, _, _ = scan_frames(video, BOARD, every, progress=False)
        status = {d.frame: d.status for d in dec}
        n_blur = sum(blur[d.frame] > 0 for d in dec)
        found_blur = [d for d in dec if blur[d.frame] > 0 and d.status != "no_board"]
        found_sharp = [d for d in dec if blur[d.frame] == 0 and d.status != "no_board"]
        print(f"video: {a.seconds:g} s at {a.fps:g} fps ({video.suffix}), rendered in {t1 - t0:.0f} s; sampled every "
              f"{every.text()}: {len(dec)} frames, {n_blur} smeared over 12 px")
        print(f"  boards found in {len(found_blur)} smeared and {len(found_sharp)} sharp frames; rejected as blurred: "
              f"{sum(d.status == 'blurred' for d in found_blur)}/{len(found_blur)} smeared, "
              f"{sum(d.status == 'blurred' for d in found_sharp)}/{len(found_sharp)} sharp")
        print(f"  chosen {sum(s == 'chosen' for s in status.values())}, duplicate {sum(s == 'duplicate' for s in status.values())}, "
              f"not needed {sum(s == 'not_needed' for s in status.values())}; scan + choice {t2 - t1:.1f} s")
        sw = [d.edge_width_px for d in found_sharp]
        bw = [d.edge_width_px for d in found_blur]
        if sw and bw:
            print(f"  edge width: sharp {min(sw):.2f}-{max(sw):.2f} px, smeared {min(bw):.2f}-{max(bw):.2f} px")
        runs = [("chosen frames", folder),
                ("every frame with a board", session_of(recs, lambda r: r["corners"] is not None, tmp / "all")),
                ("every sharp frame", session_of(recs, lambda r: r["corners"] is not None
                                                 and status[r["frame"]] != "blurred", tmp / "sharp"))]
        print("calibrated from             views  RMS px  vs truth median px  worst px  worst 1-sigma px  centre off px  time s")
        for name, f in runs:
            t = time.perf_counter()
            cal = calibrate(f, rectified=False)
            r = against_truth(cal, truth)
            print(f"{name:26s}  {r['views']:5d}  {r['rms']:6.3f}  {r['median']:18.3f}  {r['worst']:8.3f}  "
                  f"{r['sigma_worst']:16.3f}  {r['centre']:13.3f}  {time.perf_counter() - t:6.1f}")


if __name__ == "__main__":
    main()
