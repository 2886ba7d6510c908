"""Calibration from a video: frames read every --every, blurred boards rejected, repeated poses
dropped, the chosen frames calibrated; against a rendered video whose truth is known."""

import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit.boards import Board
from calibkit.errors import CalibkitError
from calibkit.frames import edge_measures, edge_width_px, frames_session, parse_every, select_frames
from calibkit.lens.presets import upward_fisheye_model

ROOT = Path(__file__).resolve().parents[1]
BOARD = Board(9, 6, 0.04)


def cli(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "calibkit.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


def one_line_error(r, *words):
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("calibkit: error:")]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """8 s at 6 fps through the 170-degree upward lens, a third of the frames smeared over 12 px."""
    from calibkit.synth.video import render_video, truth_paths
    out = tmp_path_factory.mktemp("video") / "wave.mp4"
    render_video(out, upward_fisheye_model(), board=BOARD, seconds=8.0, fps=6.0, keyframes=8, seed=3,
                 blur_fraction=0.33, blur_px=12.0, progress=False)
    return out, json.loads(truth_paths(out)[0].read_text())


@pytest.fixture(scope="module")
def chosen(video, tmp_path_factory):
    out = tmp_path_factory.mktemp("frames") / "wave.frames"
    folder, decisions = frames_session(video[0], BOARD, out, every=parse_every("1f"), progress=False)
    return folder, decisions


def test_parse_every():
    assert parse_every("0.25s").value == 0.25 and parse_every("0.25").unit == "s"
    assert parse_every("250ms").value == pytest.approx(0.25)
    assert (parse_every("5f").value, parse_every("5f").unit) == (5, "f")
    for bad in ("abc", "0s", "1.5f", "0f", "-1s", ""):
        with pytest.raises(CalibkitError, match="--every"):
            parse_every(bad)


@pytest.mark.slow
def test_edge_width_grows_with_motion_blur(video):
    # a sharp rendered frame smeared by a horizontal line kernel of L px: with the sharp frame's
    # contrast the measured width must follow L once L exceeds the lens blur (~2.5 px wide here)
    # and stay within the lens's own width plus L; without it (the frame's own contrast) it still grows.
    from calibkit.detect import detect_image
    _, truth = video
    cap = cv2.VideoCapture(str(video[0]))
    sharp = None
    for f in truth["frames"]:
        ok, img = cap.read()
        if f["blur_px"] == 0 and sharp is None:
            r = detect_image("x.png", BOARD, image=img)
            if r.status == "found":
                sharp, corners = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY), r.corners
    cap.release()
    assert sharp is not None
    _, contrast = edge_measures(sharp, corners, BOARD)
    w0 = edge_width_px(sharp, corners, BOARD)
    assert 1.0 < w0 < 4.0  # a 0.7 px Gaussian lens blur, supersampled: about 2.5 sigma + a pixel
    widths = []
    for L in (4, 8):
        k = np.zeros((L, L), np.float32)
        k[L // 2, :] = 1.0 / L
        smeared = cv2.filter2D(sharp, -1, k)
        w = edge_width_px(smeared, corners, BOARD, contrast=contrast)
        assert 0.8 * L < w < w0 + L, (L, w)
        widths.append(w)
    assert widths[1] > widths[0] > w0


def test_select_frames_reasons():
    q = np.stack(np.meshgrid(np.arange(9) * 20.0 + 100, np.arange(6) * 20.0 + 100), -1).reshape(-1, 2)
    frames = [{"frame": "a", "index": 0, "time_s": 0.0, "corners": q, "edge_width_px": 2.0},
              {"frame": "b", "index": 1, "time_s": 0.1, "corners": q + 1.0, "edge_width_px": 2.1},  # same pose
              {"frame": "c", "index": 2, "time_s": 0.2, "corners": q + 200.0, "edge_width_px": 2.0},
              {"frame": "d", "index": 3, "time_s": 0.3, "corners": q + 60.0, "edge_width_px": 6.0},  # smeared
              {"frame": "e", "index": 4, "time_s": 0.4, "corners": None, "no_board_reason": "not found"}]
    d = {x.frame: x for x in select_frames(frames, (640, 480))}
    assert d["a"].status == d["c"].status == "chosen"
    assert d["b"].status == "duplicate" and "a's" in d["b"].reason
    assert d["d"].status == "blurred" and "6.0 px" in d["d"].reason
    assert d["e"].status == "no_board"


@pytest.mark.slow
def test_blurred_frames_rejected_and_result_against_truth(video, chosen):
    from calibkit.calibration.session import calibrate
    from calibkit.crosscheck import covered_region
    from calibkit.report.uncertainty import uncertainty_map
    _, truth = video
    folder, decisions = chosen
    blur = {f["frame"]: f["blur_px"] for f in truth["frames"]}
    with_board = [d for d in decisions if d.status != "no_board"]
    assert sum(blur[d.frame] > 0 for d in with_board) >= 2, "the video should show some smeared boards"
    for d in with_board:
        # every smeared board is rejected as blurred, no sharp one is
        assert (d.status == "blurred") == (blur[d.frame] > 0), (d.frame, blur[d.frame], d.reason)
    picked = [d for d in decisions if d.status == "chosen"]
    assert len(picked) >= 6
    assert sorted(p.name for p in (folder / "images").iterdir()) == sorted(d.frame + ".png" for d in picked)
    doc = json.loads((folder / "frames.json").read_text())
    assert doc["counts"]["chosen"] == len(picked) and len(doc["frames"]) == len(truth["frames"])

    cal = calibrate(folder)
    tm = upward_fisheye_model()
    gx, gy, sig = uncertainty_map(cal, (32, 24))
    X, Y = np.meshgrid(gx, gy)
    px = np.column_stack([X.ravel(), Y.ravel()])
    err = np.linalg.norm(cal.model.world2cam(tm.cam2world(px), exact=True) - px, axis=1).reshape(sig.shape)
    inside = covered_region(cal, gx, gy) & np.isfinite(err)
    # where the boards were, the model projects the truth's rays within 1 px: the renderer's corners
    # carry ~0.05 px noise and the mp4v codec a bias of a few tenths (measured: worst 0.47 px over the
    # covered region for a 12 s video); 1 px is 2x that, far below the 5-20 px of a wrong model
    assert np.max(err[inside]) < 1.0, np.max(err[inside])
    assert np.linalg.norm(np.asarray(cal.model.center) - tm.center) < 1.0


@pytest.mark.slow
def test_cli_calibrate_video_and_report(video, tmp_path):
    r = cli("calibrate", video[0], "--board", "9x6", "--square", "0.04", "--every", "1f", "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert doc["frames"]["counts"]["chosen"] == doc["images_used"] + len(doc["images_rejected"])
    assert all(f["reason"] for f in doc["frames"]["frames"])
    model = json.loads((tmp_path / "wave.model.json").read_text())
    assert model["provenance"]["frames"]["every"] == "1f"
    r = cli("report", tmp_path / "wave.frames", "--out", tmp_path / "rep", "--no-crosscheck", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "rep" / "index.html").read_text()
    assert 'id="frames"' in page and 'id="capture-plan"' in page
    assert (tmp_path / "rep" / "frames.png").is_file() and (tmp_path / "rep" / "capture_plan.png").is_file()


def test_cli_video_bad_input(tmp_path):
    # the flags are checked before any frame is read: a 4-frame video stands for a real one
    video = (tmp_path / "tiny.mp4",)
    w = cv2.VideoWriter(str(video[0]), cv2.VideoWriter_fourcc(*"mp4v"), 6.0, (64, 48))
    for i in range(4):
        w.write(np.full((48, 64, 3), 60 * i, np.uint8))
    w.release()
    (tmp_path / "broken.mp4").write_text("not a video")
    one_line_error(cli("calibrate", tmp_path / "broken.mp4", "--board", "9x6", "--square", "0.04", cwd=tmp_path),
                   "cannot open")
    one_line_error(cli("calibrate", video[0], "--board", "9x6", "--square", "0.04", "--every", "soon",
                       cwd=tmp_path), "--every")
    frames = tmp_path / "rec"
    frames.mkdir()
    cv2.imwrite(str(frames / "f0.png"), np.zeros((48, 64), np.uint8))
    one_line_error(cli("calibrate", frames, "--board", "9x6", "--square", "0.04", "--every", "0.25s",
                       cwd=tmp_path), "no timestamps")
    one_line_error(cli("calibrate", video[0], "--every", "1f", cwd=tmp_path), "board")
    assert not list(tmp_path.glob("*.model.json"))


@pytest.mark.slow
def test_folder_of_frames(chosen, tmp_path):
    # a recorder's folder (image files only): every 2nd frame of the chosen ones, chosen again
    folder, _ = chosen
    src = tmp_path / "rec"
    src.mkdir()
    for p in sorted((folder / "images").iterdir()):
        (src / p.name).write_bytes(p.read_bytes())
    out, decisions = frames_session(src, BOARD, tmp_path / "rec.frames", every=parse_every("2f"), progress=False)
    n = len(list(src.iterdir()))
    assert len(decisions) == (n + 1) // 2
    assert all(d.time_s is None for d in decisions)
    assert {d.status for d in decisions} <= {"chosen", "duplicate", "not_needed"}
