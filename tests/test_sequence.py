"""SLAM image sequences: calibkit.synth.sequence (the renderer), calibkit.slam.sequence
(the folder format and its reader), calibkit.slam.photo (one photo's measurements)."""

import json
import math

import cv2
import numpy as np
import pytest

from calibkit.cli import main
from calibkit.errors import CalibkitError
from calibkit.slam import photo as P
from calibkit.slam.photo import fuse_height, height_gate, measure_photo
from calibkit.slam.sequence import CameraConfig, RobotConfig, read_sequence, sequence_files
from calibkit.synth.room import CameraPose, Laser, Room, render_room
from calibkit.synth.sequence import render_sequence

YAW_OFFSET = 0.3  # rad: the camera turned from the robot's forward, so the frame change is tested
STEPS, EVERY = 50, 10  # 5 photos: steps 0, 10, 20, 30, 40


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("seq") / "lap"
    return render_sequence(out, seed=3, steps=STEPS, photo_every=EVERY, yaw_offset_rad=YAW_OFFSET, progress=False)


@pytest.fixture(scope="module")
def seq(seq_dir):
    return read_sequence(seq_dir)


@pytest.fixture(scope="module")
def model(seq):
    return seq.camera.load_model()


def _tricycle_np(p, u, ts, b):
    x, y, h = p
    v, a = u
    return np.array([x + ts * v * math.cos(h), y + ts * v * math.sin(h),
                     (h + ts * v * math.tan(a) / b + math.pi) % (2 * math.pi) - math.pi])


# ---- the rendered sequence read back ------------------------------------------------------

def test_rendered_sequence_reads_back(seq, seq_dir):
    assert seq.n_steps == STEPS and list(seq.step) == list(range(STEPS))
    assert list(seq.photo_steps) == list(range(0, STEPS, EVERY))
    assert all(p.is_file() and p.parent == seq_dir / "images" for p in seq.images if p is not None)
    np.testing.assert_allclose(seq.t_s, np.arange(STEPS) * 0.2093)
    assert seq.robot == RobotConfig("tricycle", 0.4, 0.2093, 0.01, math.radians(1.5))
    assert seq.camera.baseline_m == 0.22 and seq.camera.yaw_offset_rad == YAW_OFFSET
    assert seq.camera.model_path == seq_dir / "model.json"
    assert seq.truth_poses.shape == (STEPS + 1, 3)
    # the 2017 thesis's lap: from (W/2 + r, L/2) heading +y, r = b / tan 15 deg
    r = 0.4 / math.tan(math.radians(15))
    np.testing.assert_allclose(seq.truth_poses[0], [2.0 + r, 5.0, math.pi / 2], atol=1e-12)
    room = seq.truth_room
    assert room["room"]["width_m"] == 4.0 and room["room"]["length_m"] == 10.0
    assert abs(room["room"]["height_m"] - 3.3) < 1e-12
    np.testing.assert_allclose(room["ceiling_corners_world_m"], [[0, 0, 3.3], [4, 0, 3.3], [4, 10, 3.3], [0, 10, 3.3]])


def test_truth_poses_are_the_tricycle_of_the_true_controls(seq):
    u_true = np.array(seq.truth_room["controls"]["true"])
    p = seq.truth_poses[0]
    for k in range(STEPS):
        p = _tricycle_np(p, u_true[k], seq.robot.ts_s, seq.robot.wheelbase_m)
        np.testing.assert_allclose(p, seq.truth_poses[k + 1], atol=1e-9)
    # about one lap per 150 steps: 50 steps turn the heading by ~1/3 of a turn
    turned = (seq.truth_poses[-1, 2] - seq.truth_poses[0, 2]) % (2 * math.pi)
    assert abs(turned - 50 * 0.2093 * 0.3 * math.tan(math.radians(15)) / 0.4) < 0.1


def test_odometry_error_has_the_stated_sigmas(seq):
    err = seq.controls - np.array(seq.truth_room["controls"]["true"])
    sig = np.array([seq.robot.sigma_v_mps, seq.robot.sigma_steer_rad])
    z = err / sig
    # 50 draws per channel: the sample std is within 1 +- 0.3 (3 sigma: 1/sqrt(2*50) = 0.1),
    # the mean within 3/sqrt(50) = 0.42 sigma
    assert np.all(np.abs(z.std(axis=0) - 1.0) < 0.3), z.std(axis=0)
    assert np.all(np.abs(z.mean(axis=0)) < 0.42)
    # and the odometry alone drifts from the truth (it is not the truth relabelled)
    p = seq.truth_poses[0]
    for k in range(STEPS):
        p = _tricycle_np(p, seq.controls[k], seq.robot.ts_s, seq.robot.wheelbase_m)
    assert np.linalg.norm(p[:2] - seq.truth_poses[-1, :2]) > 1e-3


def test_exactly_one_photo_is_under_the_table(seq):
    t = seq.truth_room
    under = [r for r in t["photos"] if r["under_table"]]
    assert len(under) == 1 and under[0]["photo"] == t["table"]["photo"]
    top = t["table"]["top"]
    assert 0.72 <= top["z1_m"] <= 0.76 and abs(top["x1_m"] - top["x0_m"] - 0.85) < 1e-9
    for r in t["photos"]:
        hit = r["laser_hit"]
        if r["under_table"]:  # the laser dot is on the table's underside, 0.41 m above the camera
            assert hit["surface"] == "furniture" and hit["visible"]
            assert abs(hit["height_above_camera_m"] - 0.41) < 1e-9
        else:
            assert hit["surface"] == "ceiling" and abs(hit["height_above_camera_m"] - 3.0) < 1e-9


def test_render_refuses_a_non_empty_folder(seq_dir):
    with pytest.raises(CalibkitError, match="not empty"):
        render_sequence(seq_dir, steps=5, photo_every=5, table=False, progress=False)


def test_synth_sequence_command(tmp_path, capsys):
    assert main(["synth", "sequence", str(tmp_path / "s"), "--steps", "6", "--photo-every", "5", "--no-table"]) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path / 's'}" in out and "6 steps, 2 photos" in out
    s = read_sequence(tmp_path / "s")
    assert list(s.photo_steps) == [0, 5] and s.truth_room["table"] is None


# ---- read_sequence on broken folders ------------------------------------------------------

def _write_seq(folder, n=4, photos=(0, 2)):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "images").mkdir(exist_ok=True)
    images = [None] * n
    for k in photos:
        images[k] = f"images/{k:04d}.png"
        cv2.imwrite(str(folder / images[k]), np.zeros((4, 4, 3), np.uint8))
    u = np.tile([0.3, 0.26], (n, 1))
    poses = np.zeros((n + 1, 3))
    files = sequence_files(u, np.arange(n) * 0.2, images, RobotConfig("tricycle", 0.4, 0.2, 0.01, 0.02),
                           CameraConfig(0.22, 0.1), poses)
    for name, text in files.items():
        (folder / name).write_text(text)
    return folder


def _edit(path, old, new):
    text = path.read_text()
    assert old in text, (old, text)
    path.write_text(text.replace(old, new, 1))


def test_read_sequence_minimal_folder(tmp_path):
    s = read_sequence(_write_seq(tmp_path / "ok"))
    assert s.n_steps == 4 and list(s.photo_steps) == [0, 2] and s.images[1] is None
    assert s.camera.yaw_offset_rad == 0.1 and s.camera.model_path is None and s.truth_room is None
    np.testing.assert_array_equal(s.controls, np.tile([0.3, 0.26], (4, 1)))
    assert s.truth_poses.shape == (5, 3)
    np.testing.assert_allclose(s.robot.control_cov, np.diag([0.01 ** 2, 0.02 ** 2]))


BROKEN = [
    # (what, file, edit (old, new) or None to delete the file, message pattern)
    ("no sequence.toml", "sequence.toml", None, r"sequence\.toml: file not found"),
    ("no odometry", "odometry.csv", None, r"odometry\.csv: file not found"),
    ("no truth file", "truth.csv", None, r"poses = 'truth\.csv'.*not found"),
    ("missing column", "odometry.csv", ("steer_rad,", "steering,"), r"odometry\.csv row 1: missing column steer_rad"),
    ("non-numeric", "odometry.csv", ("2,0.4,0.3,", "2,0.4,fast,"),
     r"odometry\.csv row 4: v_mps 'fast' is not a number"),
    ("infinite", "odometry.csv", ("1,0.2,0.3,", "1,0.2,inf,"), r"odometry\.csv row 3: v_mps 'inf' is not finite"),
    ("step gap", "odometry.csv", ("\n2,", "\n5,"), r"odometry\.csv row 4: step 5, expected 2"),
    ("step not integer", "odometry.csv", ("\n1,", "\n1.5,"), r"odometry\.csv row 3: step '1\.5' is not an integer"),
    ("time backwards", "odometry.csv", ("3,0.6000000000000001,", "3,0.1,"),
     r"odometry\.csv row 5: t_s 0\.1 is not after the previous row's 0\.4"),
    ("time repeated", "odometry.csv", ("3,0.6000000000000001,", "3,0.4,"), r"odometry\.csv row 5: t_s 0\.4 is not after"),
    ("time nan", "odometry.csv", ("1,0.2,", "1,nan,"), r"odometry\.csv row 3: t_s 'nan' is not finite"),
    ("speed", "odometry.csv", ("2,0.4,0.3,", "2,0.4,1e6,"),
     r"odometry\.csv row 4: v_mps 1e\+06 beyond max_speed_mps = 2 m/s"),
    ("reverse speed", "odometry.csv", ("2,0.4,0.3,", "2,0.4,-2.5,"), r"odometry\.csv row 4: v_mps -2\.5 beyond"),
    ("steer pi/2", "odometry.csv", ("1,0.2,0.3,0.26", "1,0.2,0.3,1.5707963267948966"),
     r"odometry\.csv row 3: steer_rad 1\.5708 is not within \(-pi/2, pi/2\)"),
    ("time jump", "odometry.csv", ("3,0.6000000000000001,", "3,1.5,"),
     r"odometry\.csv row 5: t_s 1\.5 is 1\.1 s after the previous row's, beyond max_dt_s = 1 s"),
    ("image absolute", "odometry.csv", ("images/0002.png", "/etc/passwd"),
     r"odometry\.csv row 4: image '/etc/passwd' is an absolute path"),
    ("image outside", "odometry.csv", ("images/0002.png", "images/../../../x.png"),
     r"odometry\.csv row 4: image 'images/\.\./\.\./\.\./x\.png' resolves to .*, outside the sequence folder"),
    ("max steer", "sequence.toml", ("wheelbase_m = 0.4", "wheelbase_m = 0.4\nmax_steer_rad = 0.2"),
     r"odometry\.csv row 2: steer_rad 0\.26 beyond max_steer_rad = 0\.2 rad"),
    ("max steer > pi/2", "sequence.toml", ("wheelbase_m = 0.4", "wheelbase_m = 0.4\nmax_steer_rad = 2.0"),
     r"\[robot\]: max_steer_rad = 2\.0 must be <= pi/2"),
    ("max speed", "sequence.toml", ("wheelbase_m = 0.4", "wheelbase_m = 0.4\nmax_speed_mps = 0.2"),
     r"odometry\.csv row 2: v_mps 0\.3 beyond max_speed_mps = 0\.2"),
    ("image missing", "odometry.csv", ("images/0002.png", "images/0003.png"),
     r"odometry\.csv row 4: image 'images/0003\.png' not found"),
    ("short row", "odometry.csv", (",images/0002.png", ""), r"odometry\.csv row 4: expected 5 fields"),
    ("unknown robot", "sequence.toml", ('model = "tricycle"', 'model = "unicycle"'),
     r"sequence\.toml \[robot\]: model 'unicycle' unknown"),
    ("negative wheelbase", "sequence.toml", ("wheelbase_m = 0.4", "wheelbase_m = -0.4"),
     r"sequence\.toml \[robot\]: wheelbase_m = -0\.4 must be > 0"),
    ("zero period", "sequence.toml", ("ts_s = 0.2", "ts_s = 0"), r"\[robot\]: ts_s = 0 must be > 0"),
    ("string sigma", "sequence.toml", ("sigma_v_mps = 0.01", 'sigma_v_mps = "0.01"'),
     r"\[robot\]: sigma_v_mps = '0\.01' must be a finite number"),
    ("negative sigma", "sequence.toml", ("sigma_steer_rad = 0.02", "sigma_steer_rad = -0.02"),
     r"\[robot\]: sigma_steer_rad = -0\.02 must be >= 0"),
    ("no baseline", "sequence.toml", ("baseline_m = 0.22", "base = 0.22"), r"\[camera\]: missing baseline_m"),
    ("no robot table", "sequence.toml", ("[robot]", "[robots]"), r"sequence\.toml: missing \[robot\]"),
    ("bad toml", "sequence.toml", ("[camera]", "[camera"), r"sequence\.toml: not valid TOML"),
    ("truth too short", "truth.csv", ("\n4,", "\n#4,"), r"truth\.csv row 6: step '#4' is not an integer"),
    ("truth bad column", "truth.csv", ("heading_rad", "yaw"), r"truth\.csv row 1: missing column heading_rad"),
    ("truth value", "truth.csv", ("\n3,0.0,", "\n3,x,"), r"truth\.csv row 5: x_m 'x' is not a number"),
]


@pytest.mark.parametrize("what, name, edit, pattern", BROKEN, ids=[b[0] for b in BROKEN])
def test_read_sequence_rejects(tmp_path, what, name, edit, pattern):
    folder = _write_seq(tmp_path / "s")
    if edit is None:
        (folder / name).unlink()
    else:
        _edit(folder / name, *edit)
    with pytest.raises(CalibkitError, match=pattern) as e:
        read_sequence(folder)
    assert "\n" not in str(e.value)


def test_read_sequence_refuses_an_image_symlinked_outside(tmp_path):
    folder = _write_seq(tmp_path / "s")
    (tmp_path / "elsewhere.png").write_bytes((folder / "images/0002.png").read_bytes())
    (folder / "images/0002.png").unlink()
    (folder / "images/0002.png").symlink_to(tmp_path / "elsewhere.png")
    with pytest.raises(CalibkitError, match=r"odometry\.csv row 4: image 'images/0002\.png' resolves to "
                                            r".*elsewhere\.png, outside the sequence folder"):
        read_sequence(folder)
    # a symlink that stays inside the folder is fine
    (folder / "images/0002.png").unlink()
    (folder / "images/0002.png").symlink_to(folder / "images/0000.png")
    assert read_sequence(folder).images[2] == folder / "images/0002.png"


def test_slam_run_refuses_odometry_beyond_the_limits(tmp_path, capsys):
    folder = _write_seq(tmp_path / "s")
    _edit(folder / "odometry.csv", "2,0.4,0.3,", "2,0.4,1000000.0,")
    assert main(["slam", "run", str(folder), "--model", str(folder / "nope.json")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "odometry.csv row 4: v_mps 1e+06 beyond max_speed_mps" in err


def _drop_ts(folder):
    text = (folder / "sequence.toml").read_text()
    (folder / "sequence.toml").write_text("\n".join(l for l in text.splitlines() if not l.startswith("ts_s")) + "\n")


def test_read_sequence_without_ts_s(tmp_path):
    folder = _write_seq(tmp_path / "s")
    _drop_ts(folder)
    s = read_sequence(folder)
    assert s.robot.ts_s is None and s.warnings == ()
    np.testing.assert_allclose(s.dt_s, [0.2] * 4)  # the last step: the previous one's period
    # one row and no ts_s: nothing gives the step's period
    lines = (folder / "odometry.csv").read_text().splitlines()
    (folder / "odometry.csv").write_text("\n".join(lines[:2]) + "\n")
    (folder / "sequence.toml").write_text((folder / "sequence.toml").read_text().split("[truth]")[0])
    with pytest.raises(CalibkitError, match=r"odometry\.csv: one row and no \[robot\] ts_s"):
        read_sequence(folder)


IRREGULAR_T = (0.0, 0.2, 0.5, 0.6)


def _irregular(folder):
    text = (folder / "odometry.csv").read_text().splitlines()
    rows = [text[0]] + [",".join([r.split(",")[0], repr(t)] + r.split(",")[2:]) for r, t in zip(text[1:], IRREGULAR_T)]
    (folder / "odometry.csv").write_text("\n".join(rows) + "\n")


def test_irregular_periods_are_used_as_they_are(tmp_path):
    from calibkit.slam.filter import Slam, SlamConfig
    from calibkit.slam.run import odometry_path
    folder = _write_seq(tmp_path / "s")
    _drop_ts(folder)
    _irregular(folder)
    s = read_sequence(folder)
    np.testing.assert_allclose(s.dt_s, [0.2, 0.3, 0.1, 0.1])
    # dead reckoning and both filters integrate each step over its own period
    path = odometry_path(s, np.zeros(3))
    p = np.zeros(3)
    for k in range(4):
        p = _tricycle_np(p, s.controls[k], s.dt_s[k], 0.4)
        np.testing.assert_allclose(path[k + 1], p, atol=1e-12)
    for f in ("ekf", "ukf"):
        slam = Slam(SlamConfig(filter=f, ts_s=0.2, wheelbase_m=0.4, sigma_v_mps=1e-3, sigma_steer_rad=1e-3),
                    np.zeros(3), np.eye(3) * 1e-8)
        for k in range(4):
            slam.predict(s.controls[k], s.dt_s[k])
        np.testing.assert_allclose(slam.pose, path[-1], atol=1e-6)
    with pytest.raises(CalibkitError, match="dt_s"):
        slam.predict(s.controls[0], 0.0)


def test_ts_s_disagreeing_with_t_s_is_a_warning(tmp_path):
    folder = _write_seq(tmp_path / "s")
    _irregular(folder)  # ts_s = 0.2 in sequence.toml; periods 0.2, 0.3, 0.1
    s = read_sequence(folder)
    np.testing.assert_allclose(s.dt_s, [0.2, 0.3, 0.1, 0.2])  # the last step: ts_s
    assert len(s.warnings) == 1 and "\n" not in s.warnings[0]
    assert "odometry.csv: 2 of 3 periods from t_s differ from [robot] ts_s = 0.2 s by more than 10 %" in s.warnings[0]
    assert "t_s used" in s.warnings[0]


def test_read_sequence_truth_row_count(tmp_path):
    folder = _write_seq(tmp_path / "s")
    lines = (folder / "truth.csv").read_text().splitlines()
    (folder / "truth.csv").write_text("\n".join(lines[:-1]) + "\n")  # poses 0..3 for 4 steps: one short
    with pytest.raises(CalibkitError, match=r"truth\.csv: 4 poses, expected 5"):
        read_sequence(folder)


def test_read_sequence_truth_room(tmp_path):
    folder = _write_seq(tmp_path / "s")
    with open(folder / "sequence.toml", "a") as f:
        f.write('room = "truth.json"\n')
    with pytest.raises(CalibkitError, match=r"room = 'truth\.json'.*not found"):
        read_sequence(folder)
    (folder / "truth.json").write_text(json.dumps({"room": {}, "ceiling_corners_world_m": [[0, 0, 3]] * 3}))
    with pytest.raises(CalibkitError, match=r"truth\.json: ceiling_corners_world_m must be 4 corners"):
        read_sequence(folder)
    (folder / "truth.json").write_text("{")
    with pytest.raises(CalibkitError, match=r"truth\.json: not valid JSON"):
        read_sequence(folder)


def test_read_sequence_not_a_folder(tmp_path):
    with pytest.raises(CalibkitError, match="not a folder"):
        read_sequence(tmp_path / "nothing")


# ---- one photo's measurements ------------------------------------------------------------

def _robot_frame_truth(seq, rec):
    """The true ceiling corners in the robot frame, from the world corners and the true
    pose (not from the renderer's camera-frame record)."""
    x, y, h = seq.truth_poses[rec["step"]]
    Cw = np.array(seq.truth_room["ceiling_corners_world_m"])[:, :2] - [x, y]
    c, s = math.cos(h), math.sin(h)
    return Cw @ np.array([[c, -s], [s, c]])  # rows: Rz(-h) (p - t)


def _check_corners(m, truth_xy, rec):
    assert m.corners
    for pc in m.corners:
        d = np.linalg.norm(truth_xy - pc.xy_m, axis=1)
        i = int(np.argmin(d))
        e = truth_xy[i] - pc.xy_m
        maha = math.sqrt(e @ np.linalg.solve(pc.cov_m2, e))
        # 4 of its own sigmas (tests/test_ceiling.py's bound), and a few cm absolute
        assert maha < 4.0 and d[i] < 0.03, (i, d[i], maha)
        # the camera-frame corner turned by the yaw offset is the same point
        c, s = math.cos(YAW_OFFSET), math.sin(YAW_OFFSET)
        np.testing.assert_allclose(pc.xy_m, np.array([[c, -s], [s, c]]) @ np.array(pc.xyz_cam_m[:2]), atol=1e-12)
        assert np.allclose(pc.cov_m2, pc.cov_m2.T) and np.all(np.linalg.eigvalsh(pc.cov_m2) > 0)
    # every corner the renderer says is visible was found
    found = {int(np.argmin(np.linalg.norm(truth_xy - pc.xy_m, axis=1))) for pc in m.corners}
    assert {c["index"] for c in rec["corners"] if c["visible"]} <= found


def _image(seq, rec):
    return cv2.imread(str(seq.path / rec["image"]))


def test_measure_photo_height_and_corners(seq, model):
    rec = seq.truth_room["photos"][0]
    m = measure_photo(_image(seq, rec), model, seq.camera.rig(), None, seq.camera.yaw_offset_rad)
    assert m.status == "ok" and m.reason == ""
    # the laser's height within 4 of its sigmas (plus 1 mm: the dot's rendered centre)
    assert abs(m.height_m - 3.0) < 4 * m.sigma_height_m + 1e-3 and 0 < m.sigma_height_m < 0.05
    assert m.laser_height_m == m.height_m and m.ceiling is not None and m.dot.ok
    _check_corners(m, _robot_frame_truth(seq, rec), rec)
    assert len(m.corners) >= 2


def test_measure_photo_with_prior(seq, model):
    rec = seq.truth_room["photos"][1]
    prior = (3.0, 0.01)
    m = measure_photo(_image(seq, rec), model, seq.camera.rig(), prior, seq.camera.yaw_offset_rad)
    assert m.status == "ok"
    _check_corners(m, _robot_frame_truth(seq, rec), rec)
    fused = measure_photo(_image(seq, rec), model, seq.camera.rig(), prior, seq.camera.yaw_offset_rad,
                          fuse_prior=True)
    assert (fused.height_m, fused.sigma_height_m) == pytest.approx(fuse_height(prior, m.laser_height_m,
                                                                               m.laser_sigma_m))


def test_under_the_table_photo_is_rejected(seq, model):
    rec = next(r for r in seq.truth_room["photos"] if r["under_table"])
    img = _image(seq, rec)
    m = measure_photo(img, model, seq.camera.rig(), (3.0, 0.01), seq.camera.yaw_offset_rad)
    assert m.status == "rejected" and not m.corners and m.ceiling is None and not m.ok
    assert abs(m.laser_height_m - 0.41) < 0.02
    assert "the beam hit something below the ceiling: 0.41 m vs 3.00 m" in m.reason and "3.000" in m.reason
    # without a prior: 0.41 m is below any plausible ceiling (photo.MIN_CEILING_M), an obstacle
    m0 = measure_photo(img, model, seq.camera.rig(), None, seq.camera.yaw_offset_rad)
    assert m0.status == "rejected" and not m0.corners and "obstacle" in m0.reason
    assert abs(m0.laser_height_m - 0.41) < 0.02


def test_no_dot_uses_the_prior_or_gives_no_height(seq, model):
    rec = seq.truth_room["photos"][0]
    room = Room.from_dict(seq.truth_room["room"])
    img, _ = render_room(model, room, CameraPose.from_dict(rec["camera"]), laser=Laser(on=False),
                         rng=np.random.default_rng(5))
    m = measure_photo(img, model, seq.camera.rig(), (3.0, 0.004), seq.camera.yaw_offset_rad)
    assert m.status == "prior" and "no laser dot" in m.reason and not m.dot.ok
    assert (m.height_m, m.sigma_height_m) == (3.0, 0.004) and m.laser_height_m is None
    _check_corners(m, _robot_frame_truth(seq, rec), rec)
    m = measure_photo(img, model, seq.camera.rig(), None)
    assert m.status == "no_height" and not m.corners and m.height_m is None


def test_measure_photo_bad_input(model):
    with pytest.raises(CalibkitError):
        measure_photo(np.zeros((10, 10, 3), np.uint8), model)
    with pytest.raises(CalibkitError, match="height prior"):
        measure_photo(np.zeros((480, 640, 3), np.uint8), model, None, (-1.0, 0.1))


# ---- the height estimate -----------------------------------------------------------------

def test_fuse_height():
    assert fuse_height(None, 3.0, 0.02) == (3.0, 0.02)
    m, s = fuse_height((3.0, 0.02), 3.1, 0.02)
    assert m == pytest.approx(3.05) and s == pytest.approx(0.02 / math.sqrt(2))
    m, s = fuse_height((3.0, 0.01), 3.3, 0.03)  # weights 1/0.01^2 : 1/0.03^2 = 9 : 1
    assert m == pytest.approx(3.03) and s == pytest.approx(1 / math.sqrt(1e4 + 1e4 / 9))
    # sequential fusion is the batch inverse-variance mean, in any order
    rng = np.random.default_rng(1)
    h, sig = rng.normal(3.0, 0.01, 8), rng.uniform(0.002, 0.02, 8)
    w = 1 / sig ** 2
    for order in (range(8), reversed(range(8))):
        est = None
        for k in order:
            est = fuse_height(est, h[k], sig[k])
        assert est[0] == pytest.approx((w * h).sum() / w.sum(), abs=1e-12)
        assert est[1] == pytest.approx(1 / math.sqrt(w.sum()), rel=1e-12)
    assert fuse_height((3.0, 0.0), 3.2, 0.01) == (3.0, 0.0)
    assert fuse_height((3.0, 0.01), 3.2, 0.0) == (3.2, 0.0)
    with pytest.raises(CalibkitError):
        fuse_height((3.0, 0.01), float("nan"), 0.01)
    with pytest.raises(CalibkitError):
        fuse_height((3.0, -0.01), 3.0, 0.01)


def test_height_gate():
    s = math.sqrt(0.01 ** 2 + 0.02 ** 2 + P.HEIGHT_FLOOR_M ** 2)
    assert height_gate((3.0, 0.01), 3.0 + 2.99 * s, 0.02)[0]
    ok, d = height_gate((3.0, 0.01), 3.0 - 3.01 * s, 0.02)
    assert not ok and d == pytest.approx(3.01)
    assert not height_gate((3.0, 0.001), 0.41, 0.0001)[0]


def test_ceiling_height_is_the_largest_consistent_cluster():
    from calibkit.slam.photo import ceiling_height
    rng = np.random.default_rng(4)
    good = list(3.0 + rng.normal(0, 0.01, 14))
    sig = [0.01] * 15
    # a photo under the table first, then 14 of the ceiling: the table is outvoted
    e = ceiling_height([0.41] + good, sig)
    assert e.outliers == (0,) and e.members == tuple(range(1, 15))
    # the fused sigma, 0.01 / sqrt(14), floored at a ceiling's flatness over a room
    assert abs(e.mean_m - np.mean(good)) < 1e-12 and e.sigma_m == pytest.approx(max(0.01 / math.sqrt(14), 0.01))
    # a photo from a room 0.5 m higher first
    e = ceiling_height([3.5] + good, sig)
    assert e.outliers == (0,) and abs(e.mean_m - 3.0) < 0.01
    # a tie goes to the higher height: what blocks a beam is below the ceiling
    e = ceiling_height([2.6, 2.6, 3.0, 3.0], [0.01] * 4)
    assert e.mean_m == 3.0 and e.outliers == (0, 1)
    # one photo's height never becomes the ceiling; a table top is an obstacle; a zero sigma is floored
    assert "one photo's height is not the ceiling's" in ceiling_height([0.41, 3.0], [0.01, 0.01])
    assert "obstacles" in ceiling_height([0.55], [0.0])
    assert "obstacles" in ceiling_height([0.55, 0.551], [0.0, 0.0])
    e = ceiling_height([2.6, 2.6], [0.0, 0.0])
    assert e.mean_m == 2.6 and e.sigma_m == 0.01
    assert ceiling_height([], []) == "no photo has a laser dot"
    with pytest.raises(CalibkitError):
        ceiling_height([3.0, float("nan")], [0.01, 0.01])


def test_a_sequence_with_a_camera_appearance_draws_it_per_photo(tmp_path):
    # the appearance is drawn per photo after the default draws: the default sequence is unchanged
    from calibkit.synth.sequence import render_sequence
    out = render_sequence(tmp_path / "red", steps=12, photo_every=6, table=False, progress=False, appearance="red")
    doc = json.loads((out / "truth.json").read_text())
    assert [p["appearance"]["class"] for p in doc["photos"]] == ["red", "red"]
    assert doc["photos"][0]["appearance"] != doc["photos"][1]["appearance"]  # drawn, not fixed
    with pytest.raises(CalibkitError, match="appearance class"):
        render_sequence(tmp_path / "x", steps=12, photo_every=6, table=False, progress=False, appearance="sepia")
    assert not (tmp_path / "x").exists()
