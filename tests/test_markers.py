"""Marker boards (ChArUco, AprilGrid): rendered through the 190-degree truth lens, detected
(calibkit.detect.markers), checked against the renderer's truth; partial views calibrated."""

import json

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibkit.boards import Board, board_points, make_board

from calibkit.session_folder import read_session
from calibkit.calibration.pipeline import solve
from calibkit.calibration.uncertainty import projection_sigma
from calibkit.detect import detect_image
from calibkit.detect import markers as M
from calibkit.detect.cache import cache_header
from calibkit.errors import CalibkitError
from calibkit.synth import default_true_model, render_session, render_view
from calibkit.synth.session import pose_for_board, printed_side, random_poses, truth_corners

BOARDS = {"charuco": make_board("charuco", (10, 7), 0.04, 0.03, "5x5_100"),
          "aprilgrid": make_board("aprilgrid", (6, 4), 0.045, spacing_ratio=0.3)}


@pytest.fixture(scope="module")
def model():
    return default_true_model()


def _pose_towards(model, board, px, distance, tilt_deg=0.0):
    """T_cam_board with the board's corner-grid middle on the ray of pixel px at distance m,
    its printed side facing the camera, tilted by tilt_deg about the camera's x axis."""
    ray = model.cam2world(np.array([px], float))[0]
    R_view = Rotation.align_vectors([ray], [[0.0, 0.0, 1.0]])[0].as_matrix()  # board z along the ray
    R = Rotation.from_euler("x", tilt_deg, degrees=True).as_matrix() @ R_view
    chk = Board(9, 6, 0.04)  # printed -z: the same place for either kind through pose_for_board
    centre = np.array([4, 2.5, 0.0]) * 0.04
    t = distance * ray - R @ centre
    return pose_for_board(Rotation.from_matrix(R).as_rotvec(), t, chk, board)


def _render(model, board, pose, seed=0, **kw):
    return render_view(model, board, *pose, rng=np.random.default_rng(seed), **kw)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["charuco", "aprilgrid"])
def test_a_close_board_is_found_whole_at_the_truth(model, kind):
    b = BOARDS[kind]
    pose = _pose_towards(model, b, (521, 385), 0.35, tilt_deg=20)
    truth = truth_corners(model, b, *pose)
    r = detect_image("v", b, image=_render(model, b, pose))
    assert r.status == "found" and r.detector == "markers"
    e = np.linalg.norm(r.corners - truth, axis=1)
    ok = np.isfinite(e)
    # every corner of the board faces the camera 0.35 m away, squares of 25-60 px
    assert ok.sum() >= 0.95 * b.n_corners
    # noise of 2 grey levels on a 190-level contrast moves a corner refined over a window of
    # >= 5 px by a few hundredths of a pixel (measured 0.04-0.05 px RMS on 40-50 px squares);
    # 0.15 px leaves room for the lens's curvature inside the window. A wrong id would put a
    # corner a whole corner spacing (>= 4 px here, the AprilGrid gap) away: max < 0.5 px.
    assert np.sqrt(np.mean(e[ok] ** 2)) < 0.15
    assert e[ok].max() < 0.5


@pytest.mark.parametrize("kind", ["charuco", "aprilgrid"])
def test_a_board_cut_by_the_image_edge_gives_its_visible_corners(model, kind):
    b = BOARDS[kind]
    pose = _pose_towards(model, b, (1000, 385), 0.3)  # centre near the right edge (about 93 deg off-axis)
    truth = truth_corners(model, b, *pose)
    visible = np.isfinite(truth[:, 0])
    assert 0.2 * b.n_corners < visible.sum() < b.n_corners  # the pose does cut the board
    r = detect_image("v", b, image=_render(model, b, pose))
    assert r.status == "found"
    got = np.isfinite(r.corners[:, 0])
    assert not (got & ~visible).any()  # nothing reported where the truth is outside the image
    w, h = model.image_size
    assert (r.corners[got] >= 0).all() and (r.corners[got, 0] <= w - 1).all() and (r.corners[got, 1] <= h - 1).all()
    e = np.linalg.norm(r.corners[got] - truth[got], axis=1)
    # corners at 80-95 deg off-axis, squares foreshortened to 10-25 px: the same noise, a
    # clear radius of 1.5-3 px (measured 0.1-0.3 px RMS there); every id right (max < 1 px,
    # against a spacing of >= 4 px), and at least half of what is visible is used
    assert got.sum() >= 0.5 * visible.sum()
    assert np.sqrt(np.mean(e ** 2)) < 0.35 and e.max() < 1.0


@pytest.mark.parametrize("kind", ["charuco", "aprilgrid"])
def test_jpeg_and_gamma_keep_the_corners(model, kind):
    """A real-ish camera: gamma 2.2 on the rendered levels, then JPEG at quality 80."""
    b = BOARDS[kind]
    pose = _pose_towards(model, b, (400, 300), 0.4, tilt_deg=-25)
    img = _render(model, b, pose)
    lut = (255.0 * (np.arange(256) / 255.0) ** (1 / 2.2)).round().astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", lut[img], [cv2.IMWRITE_JPEG_QUALITY, 80])
    jpg = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
    truth = truth_corners(model, b, *pose)
    r = detect_image("v", b, image=jpg)
    assert r.status == "found"
    got = np.isfinite(r.corners[:, 0])
    e = np.linalg.norm(r.corners[got] - truth[got], axis=1)
    # JPEG's 8x8 blocks at quality 80 add about 1-2 levels of error near edges and gamma
    # lowers the dark side's contrast: twice the bound of the clean close view
    assert got.sum() >= 0.9 * b.n_corners
    assert np.sqrt(np.mean(e ** 2)) < 0.3 and e.max() < 1.0


def test_aprilgrid_is_seen_from_its_printed_side(model):
    """Kalibr's frame has y up the page, so z points out of the print towards the camera."""
    b = BOARDS["aprilgrid"]
    assert printed_side(b) == 1 and printed_side(BOARDS["charuco"]) == -1
    rvec, tvec = _pose_towards(model, b, (521, 385), 0.35)
    R = Rotation.from_rotvec(rvec).as_matrix()
    assert R[:, 2] @ tvec < 0
    px, ids = M.find_markers(_render(model, b, (rvec, tvec)), b)
    assert sorted(ids) == list(range(24))  # a mirrored render would decode nothing


def test_a_view_needs_corners_spanning_two_dimensions():
    b = BOARDS["aprilgrid"]
    c = np.full((b.n_corners, 2), np.nan)
    c[:12] = 1.0  # one full row of corners: enough of them, along a line
    ok, why = M.spans_two_dimensions(c, b)
    assert not ok and "line" in why
    c[12:24] = 1.0  # the tags' upper corners too: a tag side apart, 0.5 tag sides RMS across
    assert M.spans_two_dimensions(c, b)[0]
    c[:] = np.nan
    c[[0, 1, 9, 10]] = 1.0
    ok, why = M.spans_two_dimensions(c, b)
    assert not ok and f"needs {M.MIN_CORNERS}" in why


def test_no_markers_is_not_found_with_the_reason():
    b = BOARDS["aprilgrid"]
    r = detect_image("blank", b, image=np.full((200, 300), 128, np.uint8))
    assert r.status == "not_found" and "no aprilgrid markers" in r.reason


def test_marker_boards_have_their_own_cache_version():
    assert cache_header(BOARDS["charuco"])["detector_version"] == M.MARKER_DETECTOR_VERSION
    assert cache_header(Board(9, 6, 0.04))["detector_version"] != M.MARKER_DETECTOR_VERSION
    assert cache_header(BOARDS["charuco"])["board"] != cache_header(BOARDS["aprilgrid"])["board"]


@pytest.mark.parametrize("kind", ["charuco", "aprilgrid"])
def test_calibration_from_partial_views(model, kind):
    """Noisy corners of views cut at random (half to all corners of each view missing in a
    band, as an image edge does): linear start, centre search and refinement take them."""
    b = BOARDS[kind]
    rng = np.random.default_rng(7)
    poses = random_poses(model, b, 12, rng)
    P = board_points(b)
    q = np.stack([model.world2cam(P @ Rotation.from_rotvec(r).as_matrix().T + t, exact=True) for r, t in poses])
    sigma = 0.1
    q = q + rng.normal(0, sigma, q.shape)
    for v in range(len(q)):  # keep the corners on one side of a random line through the board
        d = rng.normal(size=2)
        s = (P[:, :2] - P[:, :2].mean(0)) @ d
        q[v, s > np.quantile(s, rng.uniform(0.4, 0.9))] = np.nan
    assert np.isnan(q[..., 0]).mean() > 0.1
    cal = solve(q, [f"v{i}" for i in range(len(q))], b, model.image_size, order=4)
    # projection against the truth, 5-75 deg off-axis, within 3 sigma of the calibration's own
    # projection uncertainty (its sampling error under 0.1 px noise: 0.2-0.5 px here, mostly
    # the centre; measured 0.86-1.43 sigma at worst over the four runs with and without cuts)
    theta = np.radians(np.arange(5, 80, 5))
    rays = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], 1)
    err = np.linalg.norm(cal.model.world2cam(rays, exact=True) - model.world2cam(rays, exact=True), axis=1)
    sig = projection_sigma(cal.model, cal.cov_intrinsics, rays)
    assert (err < 3 * sig).all() and err.max() < 1.0
    assert cal.stats()["rms_px"] < 2 * sigma * np.sqrt(2)  # Euclidean RMS of 2-D noise sigma is 1.41 sigma


def test_rendered_session_round_trips_board_and_truth(model, tmp_path):
    b = BOARDS["aprilgrid"]
    out = render_session(tmp_path / "s", model, board=b, views=2, seed=1, cut=True, progress=False)
    s = read_session(out)
    assert s.board == b
    doc = json.loads((out / "truth.json").read_text())
    assert doc["board"]["kind"] == "aprilgrid" and doc["cut"] is True
    for v in doc["views"]:
        c = np.array(v["corners_px"], dtype=object)
        nulls = [x is None for x in v["corners_px"]]
        assert any(nulls) and not all(nulls)  # cut: some corners outside the image, null in the file
        truth = truth_corners(model, b, np.array(v["rvec"]), np.array(v["tvec"]))
        assert np.array_equal(np.isnan(truth[:, 0]), np.array(nulls)) and len(c) == b.n_corners


def test_synth_cli_refuses_flags_of_another_kind(tmp_path, capsys):
    from calibkit import cli
    rc = cli.main(["synth", "session", str(tmp_path / "x"), "--kind", "aprilgrid", "--marker", "0.03"])
    assert rc == 2
    assert "--marker is for charuco boards" in capsys.readouterr().err
    # the one board grammar: the kind in --board; --kind is its older spelling, and the two must agree
    rc = cli.main(["synth", "session", str(tmp_path / "y"), "--board", "aprilgrid:6x4", "--marker", "30mm"])
    assert rc == 2 and "--marker is for charuco boards, not aprilgrid" in capsys.readouterr().err
    rc = cli.main(["synth", "session", str(tmp_path / "z"), "--board", "charuco:10x7", "--kind", "aprilgrid"])
    assert rc == 2 and "is a charuco board, --kind says aprilgrid" in capsys.readouterr().err
    assert not any((tmp_path / n).exists() for n in "xyz")
    with pytest.raises(CalibkitError):
        make_board("charuco", (10, 7), 0.04, 0.05)


@pytest.mark.slow
def test_a_cut_aprilgrid_session_calibrates_near_the_truth(model, tmp_path):
    """Render (8 views, every board cut by the image edge), detect, rectified pass, solve."""
    from calibkit.calibration.session import calibrate
    b = BOARDS["aprilgrid"]
    out = render_session(tmp_path / "s", model, board=b, views=8, seed=4, cut=True, progress=False)
    cal = calibrate(out, use_cache=False)
    doc = json.loads((out / "truth.json").read_text())
    truth = {v["image"]: np.array([[np.nan, np.nan] if c is None else c for c in v["corners_px"]])
             for v in doc["views"]}
    q = np.stack([truth[i] for i in cal.images])
    assert len(cal.images) >= 5
    assert not (np.isfinite(cal.observed[..., 0]) & ~np.isfinite(q[..., 0])).any()
    e = np.linalg.norm(cal.observed - q, axis=-1)[cal.inlier]
    assert np.sqrt(np.mean(e ** 2)) < 0.2  # the detection bounds above, inliers over all squares
    theta = np.radians(np.arange(5, 80, 5))
    rays = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], 1)
    err = np.linalg.norm(cal.model.world2cam(rays, exact=True) - model.world2cam(rays, exact=True), axis=1)
    sig = projection_sigma(cal.model, cal.cov_intrinsics, rays)
    # the calibration's own uncertainty plus a detector bias common to many corners, which
    # sigma does not measure (a tenth of a pixel at most on these renders)
    assert (err < 3 * sig + 0.1).all()


def test_pose_for_board_keeps_the_grid_middle_and_the_printed_side(model):
    chk = Board(9, 6, 0.04)
    rvec, tvec = random_poses(model, chk, 1, np.random.default_rng(3))[0]
    R = Rotation.from_rotvec(rvec).as_matrix()
    mid = R @ (board_points(chk).min(0) + board_points(chk).max(0)) / 2 + tvec
    for b in BOARDS.values():
        r2, t2 = pose_for_board(rvec, tvec, chk, b)
        R2 = Rotation.from_rotvec(r2).as_matrix()
        P = board_points(b)
        assert np.allclose(R2 @ (P.min(0) + P.max(0)) / 2 + t2, mid, atol=1e-12)
        assert np.allclose(R2[:, 0], R[:, 0])  # board x the same way
        assert printed_side(b) * (R2[:, 2] @ t2) < 0  # printed side towards the camera


def test_synth_cli_renders_a_cut_charuco_session(tmp_path, capsys):
    from calibkit import cli
    out = tmp_path / "c"
    rc = cli.main(["synth", "session", str(out), "--kind", "charuco", "--board", "6x5", "--square", "0.05",
                   "--dictionary", "4x4_50", "--views", "3", "--cut"])
    assert rc == 0
    s = read_session(out)
    b = s.board
    assert (b.kind, b.squares, b.square_m, b.dictionary) == ("charuco", (6, 5), 0.05, "4x4_50")
    assert b.marker_m == pytest.approx(0.75 * 0.05) and len(s.images) == 3  # --marker's default
    assert json.loads((out / "truth.json").read_text())["cut"] is True
