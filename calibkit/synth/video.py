"""A rendered calibration video: a board waved in front of a known lens along a smooth
path, some frames smeared by motion blur, written with cv2.VideoWriter, ground truth beside.

The path runs through `session.random_poses` keyframes (every one a valid view), ordered
as a tour and interpolated: a cubic spline of the translation, scipy's RotationSpline
of the orientation. Between keyframes the board may leave the image partly: those frames
show no full board, as in a real video. A blurred frame averages BLUR_SUBFRAMES renders
over an exposure across which the board's centre moves `blur_px` px on the image (a quick
shake); the others are single renders. Frames and units as in calibkit.synth.session.
"""

import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from .. import atomic
from ..boards import Board, board_points, board_table
from ..errors import CalibkitError
from ..pool import progress as progress_bar
from ..lens.files import CONVENTIONS, model_to_dict, save_model
from .session import MARGIN_SQUARES, board_centre, random_poses, render_view

CODECS = {".mp4": "mp4v", ".avi": "MJPG"}  # what the opencv wheel writes (no H.264 encoder in it)
BLUR_SUBFRAMES = 9
VIDEO_TRUTH_FORMAT = "calibkit-synthetic-video-truth"


def truth_paths(video):
    """(truth.json, truth_model.json) beside the video: NAME.truth.json, NAME.truth_model.json."""
    v = Path(video)
    return v.with_name(v.stem + ".truth.json"), v.with_name(v.stem + ".truth_model.json")


def _tour(poses):
    """Keyframe order: nearest neighbour from the first (the most central), so the path is short."""
    t = np.array([p[1] for p in poses])
    order, left = [0], set(range(1, len(poses)))
    while left:
        j = min(left, key=lambda k: np.linalg.norm(t[k] - t[order[-1]]))
        order.append(j)
        left.discard(j)
    return [poses[k] for k in order]


def board_path(model, board, seconds, keyframes, rng):
    """pose(time_s) -> (rvec (3,), tvec (3,) m): a smooth path through `keyframes` random valid
    poses visited at equal intervals over `seconds`."""
    key = _tour(random_poses(model, board, keyframes, rng, margin_squares=MARGIN_SQUARES))
    times = np.linspace(0.0, seconds, len(key))
    rot = RotationSpline(times, Rotation.from_rotvec([k[0] for k in key]))
    pos = CubicSpline(times, np.array([k[1] for k in key]), bc_type="clamped")

    def pose(t):
        t = float(np.clip(t, 0.0, seconds))
        return rot(t).as_rotvec(), pos(t)
    return pose


def _centre_px(model, board, rvec, tvec):
    p = Rotation.from_rotvec(rvec).apply(board_centre(board)) + tvec
    return model.world2cam(p[None], exact=True)[0]


def render_video(out, model, *, board=Board(9, 6, 0.04), seconds=12.0, fps=8.0, keyframes=10, seed=0,
                 blur_fraction=0.25, blur_px=12.0, noise_sigma=2.0, lens_blur_px=0.7, progress=True):
    """Render the video to `out` (.mp4: mp4v, .avi: MJPG) and its truth beside it; returns out.

    Frame k is at time k / fps; a seeded blur_fraction of the frames is motion-blurred over
    blur_px px (image motion of the board's centre during the exposure), the others sharp.
    truth.json: the model, board, fps and per frame the time, pose T_cam_board, blur_px (0
    for a sharp frame) and corners_px (exact world2cam, NaN beyond the lens) at the frame's
    time. Written to temporary siblings and renamed into place.
    """
    out = Path(out)
    codec = CODECS.get(out.suffix.lower())
    if codec is None:
        raise CalibkitError(f"{out}: a video needs one of {', '.join(CODECS)} (the codecs OpenCV writes here)")
    if not (seconds > 0 and fps > 0):
        raise CalibkitError(f"seconds = {seconds}, fps = {fps}: both must be > 0")
    seq = np.random.SeedSequence(seed)
    path_seq, blur_seq, noise_seq = seq.spawn(3)
    pose = board_path(model, board, seconds, keyframes, np.random.default_rng(path_seq))
    n = int(round(seconds * fps))
    blurred = np.random.default_rng(blur_seq).random(n) < blur_fraction
    noise_rng = np.random.default_rng(noise_seq)
    w, h = model.image_size
    pts = board_points(board)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.partial{out.suffix}")
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*codec), float(fps), (int(w), int(h)), False)
    if not writer.isOpened():
        raise CalibkitError(f"OpenCV cannot write {out.suffix} ({codec}) videos here")
    frames = []
    try:
        for k in progress_bar(range(n), desc=f"render {out.name}", unit="frame", disable=not progress, file=sys.stderr):
            t = k / fps
            rvec, tvec = pose(t)
            blur = 0.0
            if blurred[k]:
                # exposure dt such that the centre moves blur_px: speed from a finite difference
                dt = 0.02
                a, b = (_centre_px(model, board, *pose(t + s * dt)) for s in (-0.5, 0.5))
                speed = np.linalg.norm(b - a) / dt if np.all(np.isfinite(a + b)) else 0.0
                if speed > 1e-6:
                    exposure = blur_px / speed
                    subs = [render_view(model, board, *pose(t + s * exposure), supersample=1, blur_px=lens_blur_px,
                                        noise_sigma=0.0, rng=noise_rng, margin_squares=MARGIN_SQUARES)
                            for s in np.linspace(-0.5, 0.5, BLUR_SUBFRAMES)]
                    img = np.mean(np.stack(subs).astype(np.float32), axis=0)
                    img = np.clip(np.round(img + noise_rng.normal(0, noise_sigma, img.shape)), 0, 255).astype(np.uint8)
                    blur = float(blur_px)
            if blur == 0.0:
                img = render_view(model, board, rvec, tvec, supersample=3, blur_px=lens_blur_px,
                                  noise_sigma=noise_sigma, rng=noise_rng, margin_squares=MARGIN_SQUARES)
            writer.write(img)
            q = model.world2cam(Rotation.from_rotvec(rvec).apply(pts) + tvec, exact=True)
            frames.append({"frame": f"frame_{k:06d}", "index": k, "time_s": t, "blur_px": blur,
                           "rvec": [float(v) for v in rvec], "tvec": [float(v) for v in tvec],
                           "corners_px": [[float(x), float(y)] if np.all(np.isfinite([x, y])) else None
                                          for x, y in q]})
        writer.release()
        truth, truth_model = truth_paths(out)
        doc = {"format": VIDEO_TRUTH_FORMAT, "version": 1,
               "conventions": CONVENTIONS + "; pose T_cam_board: p_cam = R(rvec) p_board + tvec (Rodrigues)",
               "model": model_to_dict(model),
               "board": board_table(board),
               "video": out.name, "codec": codec, "fps": float(fps), "seconds": float(seconds), "seed": int(seed),
               "keyframes": int(keyframes), "blur_fraction": float(blur_fraction), "blur_px": float(blur_px),
               "blur": f"mean of {BLUR_SUBFRAMES} renders over an exposure moving the board centre blur_px px",
               "noise_sigma": float(noise_sigma), "lens_blur_px": float(lens_blur_px), "frames": frames}
        atomic.write_text(truth, json.dumps(doc, indent=1) + "\n")
        save_model(model, truth_model)
        os.replace(tmp, out)
    except BaseException:
        writer.release()
        tmp.unlink(missing_ok=True)
        raise
    return out
