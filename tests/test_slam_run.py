"""SLAM over a rendered image sequence (calibkit.slam.run) and the end-to-end demo."""

import json

import numpy as np
import pytest

from calibkit.cli import main
from calibkit.lens.files import load_model
from calibkit.slam.run import room_from_map, run_sequence, to_doc
from calibkit.slam.sequence import read_sequence
from calibkit.synth.sequence import render_sequence

CHI2_2DOF_999 = 13.82  # a landmark's squared Mahalanobis error beyond this: 1 in 1000


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    return render_sequence(tmp_path_factory.mktemp("slam") / "seq", seed=3, progress=False)


@pytest.fixture(scope="module")
def ekf_run(seq_dir):
    seq = read_sequence(seq_dir)
    return seq, run_sequence(seq, load_model(seq_dir / "model.json"), filter="ekf", progress=False)


def test_room_from_map_is_order_free():
    xy = np.array([[4.0, 10.0], [0.0, 0.0], [0.0, 10.0], [4.0, 0.0]])
    assert room_from_map(xy) == pytest.approx({"width_m": 4.0, "length_m": 10.0})
    assert room_from_map(xy[:3]) is None


@pytest.mark.slow
def test_sequence_slam_with_the_true_lens(ekf_run):
    seq, run = ekf_run
    truth = json.loads((seq.path / "truth.json").read_text())
    under = [p["step"] for p in truth["photos"] if p["under_table"]]
    assert len(under) == 1
    # the under-the-table photo is rejected by the laser's height gate, every other one used
    st = {p["step"]: p["status"] for p in run["photos"]}
    assert st[under[0]] == "rejected"
    assert all(s in ("ok", "prior") for k, s in st.items() if k != under[0])
    # the map holds the 4 true corners, each within its own covariance (99.9 %)
    C = np.asarray(truth["ceiling_corners_world_m"], float)[:, :2]
    lm = run["landmarks"]
    assert len(lm["ids"]) == 4 and not run["tentative"]
    for xy, cov in zip(lm["xy"], lm["cov"]):
        e = C[np.argmin(np.linalg.norm(C - xy, axis=1))] - xy
        assert e @ np.linalg.solve(cov, e) < CHI2_2DOF_999
    er = run["errors"]
    # far better than dead reckoning, and the filter's pose covariance believable (ANEES of
    # one run over 151 correlated steps: within a factor ~3 of 3 dof, not orders off)
    assert er["position_rmse_m"] < 0.5 * er["odometry_position_rmse_m"]
    assert 0.3 < er["anees"] < 10
    r = er["room"]
    assert abs(r["width_error_m"]) < 0.01 and abs(r["length_error_m"]) < 0.01  # corner sigmas are ~3 mm


@pytest.mark.slow
def test_sequence_doc_is_json_and_cli(seq_dir, ekf_run, tmp_path, capsys):
    seq, run = ekf_run
    doc = to_doc(run, seq, seq_dir / "model.json")
    json.dumps(doc)
    assert len(doc["trajectory"]) == seq.n_steps + 1 and len(doc["map"]) == 4
    assert [p["step"] for p in doc["photos_rejected"]] == [p["step"] for p in run["photos"] if p["status"] == "rejected"]
    rc = main(["slam", "run", str(seq_dir), "--filter", "ukf", "--json", "--report", str(tmp_path / "rep")])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["filter"] == "ukf" and len(out["map"]) == 4
    assert out["errors"]["position_rmse_m"] < 0.5 * out["errors"]["odometry_position_rmse_m"]
    assert (tmp_path / "rep" / "index.html").stat().st_size > 1000 and (tmp_path / "rep" / "trajectory.png").exists()


def _without_seconds(doc):
    if isinstance(doc, dict):
        return {k: _without_seconds(v) for k, v in doc.items() if k not in ("seconds", "photo_seconds")}
    if isinstance(doc, list):
        return [_without_seconds(v) for v in doc]
    return doc


@pytest.mark.slow
def test_photo_workers_do_not_change_the_run(seq_dir, ekf_run):
    """The photo passes on one worker, on threads and on forked processes (a new process,
    where jax has not started) give the same run: the filter sees the same measurements in
    the same order. One worker in this process gives it to the bit; threads and another
    process (the command line's one BLAS thread: another rounding) to tests/agree.py's
    derived tolerance, with every status, count and association equal."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from .agree import assert_agree
    seq, run = ekf_run
    model = load_model(seq_dir / "model.json")
    want = _without_seconds(json.loads(json.dumps(to_doc(run, seq, seq_dir / "model.json"))))
    one = run_sequence(seq, model, filter="ekf", progress=False, workers=1)
    assert _without_seconds(json.loads(json.dumps(to_doc(one, seq, seq_dir / "model.json")))) == want
    threads = run_sequence(seq, model, filter="ekf", progress=False, workers=2, pool="thread")
    assert_agree(_without_seconds(json.loads(json.dumps(to_doc(threads, seq, seq_dir / "model.json")))), want)
    code = ("import sys\nfrom calibkit.cli import main\nfrom calibkit.pool import fork_safe\n"
            "assert fork_safe()\n"
            f"sys.exit(main(['slam', 'run', {str(seq_dir)!r}, '--json', '--workers', '2', '--pool', 'process']))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600,
                       env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])})
    assert r.returncode == 0, r.stderr[-2000:]
    assert_agree(_without_seconds(json.loads(r.stdout)), want)


def test_slam_run_bad_input(tmp_path, capsys):
    assert main(["slam", "run", str(tmp_path / "nope"), "--model", "x.json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("calibkit: error:") and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_slam_run_with_a_measured_height(seq_dir, ekf_run, capsys):
    """`slam run --height H [--sigma-height S]`: the height measured once is every photo's
    prior (the run does not need a dot); the map is as good as with the laser's; bad values
    are one line and exit 2."""
    seq, run = ekf_run
    H = run["height_prior"][0]
    rc = main(["slam", "run", str(seq_dir), "--json", "--height", f"{H:.3f}", "--sigma-height", "0.01",
               "--workers", "1"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["ceiling_height_m"] == pytest.approx(round(H, 3)) and out["ceiling_height_sigma_m"] == 0.01
    assert len(out["map"]) == 4
    assert out["errors"]["position_rmse_m"] < 0.5 * out["errors"]["odometry_position_rmse_m"]
    for bad in (("--height", "-1"), ("--height", "nan"), ("--height", "2.6", "--sigma-height", "0")):
        assert main(["slam", "run", str(seq_dir), *bad]) == 2
        err = capsys.readouterr().err
        assert err.startswith("calibkit: error:") and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_demo_end_to_end(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    s = json.loads((out / "demo.json").read_text())
    assert (out / "index.html").exists() and (out / "calibration" / "index.html").exists()
    c = s["calibration"]
    # a 16-view rendered session: the calibrated lens within a fraction of a pixel of the truth
    assert c["images_used"] == 16 and c["vs_truth_rms_px"] < 0.3
    # at 3 m, 0.1 px of lens error is ~1 cm on a corner: the map and path stay at the cm level
    for f in ("ekf", "ukf"):
        er = s["slam"][f]
        assert er["position_rmse_m"] < 0.05 and er["heading_rmse_deg"] < 2.0
        assert abs(er["room"]["width_error_m"]) < 0.05 and abs(er["room"]["length_error_m"]) < 0.05
    assert len(s["stages"]["photos_rejected"]) == 1



def test_demo_refuses_a_foreign_folder(tmp_path, capsys):
    (tmp_path / "mine.txt").write_text("keep me")
    assert main(["demo", "--out", str(tmp_path)]) == 2
    assert (tmp_path / "mine.txt").read_text() == "keep me"
    assert "calibkit: error:" in capsys.readouterr().err


# ---- the ceiling's height when the first photo is not of this ceiling ---------------------

def _first_photo_replaced(seq_dir, out, room):
    """A copy of the sequence whose first photo (step 0) is rendered in another room (a
    calibkit.synth.scene.Room) from the same camera pose, with the laser."""
    import shutil

    import cv2
    from calibkit.synth.room import CameraPose, Laser, render_room
    shutil.copytree(seq_dir, out)
    truth = json.loads((seq_dir / "truth.json").read_text())
    rec = truth["photos"][0]
    assert rec["step"] == 0 and not rec["under_table"]
    img, t = render_room(load_model(seq_dir / "model.json"), room, CameraPose.from_dict(rec["camera"]),
                         laser=Laser(baseline_m=0.22), rng=np.random.default_rng(11))
    assert cv2.imwrite(str(out / rec["image"]), img)
    return out, t["laser"]["hit"]


def _table_over_first_photo(truth):
    """The sequence's room with a second table over photo 0 (camera and laser under it)."""
    from calibkit.synth.room import Room
    from calibkit.synth.sequence import _table_boxes
    room = Room.from_dict(truth["room"])
    cam = truth["photos"][0]["camera"]
    x, y, yaw = cam["x_m"], cam["y_m"], cam["yaw_rad"]
    top, legs = _table_boxes(x + 0.11 * np.cos(yaw), y + 0.11 * np.sin(yaw))
    return Room(room.width_m, room.length_m, room.height_m, room.lamps, room.frames, room.windows,
                (*room.furniture, top, *legs), room.ceiling_bgr, room.wall_bgr, room.floor_bgr)


def _another_room(truth, height_m):
    from calibkit.synth.sequence import thesis_room
    r = truth["room"]
    return thesis_room(r["width_m"], r["length_m"], height_m)


def _check_first_photo_overturned(seq_dir, ekf_run, out, room, expect):
    seq0, normal = ekf_run
    folder, hit = _first_photo_replaced(seq_dir, out, room)
    seq = read_sequence(folder)
    run = run_sequence(seq, load_model(folder / "model.json"), filter="ekf", progress=False)
    table_step = next(p["step"] for p in json.loads((seq_dir / "truth.json").read_text())["photos"] if p["under_table"])
    rejected = {p["step"]: p["reason"] for p in run["photos"] if p["status"] == "rejected"}
    # the first photo and the sequence's own table photo are rejected, every other one used
    assert set(rejected) == {0, table_step}
    assert expect.format(hit["height_above_camera_m"]) in rejected[0], rejected[0]
    assert all(p["status"] == "ok" for p in run["photos"] if p["step"] not in rejected)
    assert abs(run["height_prior"][0] - 3.0) < 0.01
    assert len(run["landmarks"]["ids"]) == 4
    er, er0 = run["errors"], normal["errors"]
    # one good photo fewer than the normal run: the path within 1 cm of its RMSE
    assert er["position_rmse_m"] < er0["position_rmse_m"] + 0.01, (er["position_rmse_m"], er0["position_rmse_m"])
    return run


@pytest.mark.slow
def test_a_first_photo_under_a_table_does_not_set_the_ceiling(seq_dir, ekf_run, tmp_path):
    truth = json.loads((seq_dir / "truth.json").read_text())
    _check_first_photo_overturned(seq_dir, ekf_run, tmp_path / "s", _table_over_first_photo(truth),
                                  "the beam hit something below the ceiling: {:.2f} m vs 3.00 m")


@pytest.mark.slow
def test_a_first_photo_from_another_room_does_not_set_the_ceiling(seq_dir, ekf_run, tmp_path):
    truth = json.loads((seq_dir / "truth.json").read_text())
    room = _another_room(truth, truth["room"]["height_m"] + 0.5)  # its ceiling 3.5 m above the camera
    _check_first_photo_overturned(seq_dir, ekf_run, tmp_path / "s", room,
                                  "the beam met a surface above the ceiling (another room, an opening?): "
                                  "{:.2f} m vs 3.00 m")
