"""calibkit.synth: the true model, poses, rendering and the session folder."""

import json
import tomllib

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calibkit.boards import Board, board_points

from calibkit.session_folder import read_session
from calibkit.errors import CalibkitError
from calibkit.lens import load_model
from calibkit.synth import default_true_model, random_poses, render_session, render_view
from calibkit.synth import session as synth_session

BOARD = Board(9, 6, 0.04)


@pytest.fixture(scope="module")
def model():
    return default_true_model()


@pytest.fixture(scope="module")
def poses(model):
    return random_poses(model, BOARD, 14, np.random.default_rng(2026))


def _project(model, board, rvec, tvec, pts=None):
    pts = board_points(board) if pts is None else pts
    p = pts @ Rotation.from_rotvec(rvec).as_matrix().T + tvec
    return model.world2cam(p, exact=True), p


def _off_axis_deg(p):
    return np.degrees(np.arctan2(np.linalg.norm(p[:, :2], axis=1), p[:, 2]))


def test_default_true_model_is_a_190_degree_ocam4(model):
    assert model.lensmodel == "ocam4"
    assert tuple(model.image_size) == (1032, 778)
    np.testing.assert_array_equal(model.params, synth_session.DEFAULT_PARAMS)
    cx, cy = model.center
    left, right = model.cam2world(np.array([[-0.5, cy], [1031.5, cy]]))
    hfov = np.degrees(np.arccos(left[2]) + np.arccos(right[2]))
    assert 185 < hfov < 195
    assert np.all(np.isfinite(model.cam2world(np.array([[0.0, 0.0], [1031.0, 777.0]]))))  # valid to the corners
    assert model.fast_error_px < 0.01


def test_render_is_deterministic(model, poses):
    rvec, tvec = poses[0]
    a = render_view(model, BOARD, rvec, tvec, rng=np.random.default_rng(1))
    b = render_view(model, BOARD, rvec, tvec, rng=np.random.default_rng(1))
    c = render_view(model, BOARD, rvec, tvec, rng=np.random.default_rng(2))
    assert a.shape == (778, 1032) and a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    assert np.any(a != c)
    p1 = random_poses(model, BOARD, 4, np.random.default_rng(7))
    p2 = random_poses(model, BOARD, 4, np.random.default_rng(7))
    p3 = random_poses(model, BOARD, 4, np.random.default_rng(8))
    np.testing.assert_array_equal(np.concatenate([np.r_[r, t] for r, t in p1]),
                                  np.concatenate([np.r_[r, t] for r, t in p2]))
    assert not np.allclose(np.concatenate([np.r_[r, t] for r, t in p1]),
                           np.concatenate([np.r_[r, t] for r, t in p3]))


def _near_and_far_views(model, poses):
    """Index of the view with the smallest and the largest corner off-axis angle."""
    worst = [_off_axis_deg(_project(model, BOARD, r, t)[1]).max() for r, t in poses]
    return int(np.argmin(worst)), int(np.argmax(worst))


def test_true_corners_are_saddles_with_the_documented_colours(model, poses):
    s = BOARD.square_m
    quadrant = np.array([[1, 1], [-1, 1], [1, -1], [-1, -1]]) * 0.3 * s  # +x+y, -x+y, +x-y, -x-y
    for v in _near_and_far_views(model, poses):
        rvec, tvec = poses[v]
        img = render_view(model, BOARD, rvec, tvec, rng=np.random.default_rng(v)).astype(float)
        for k in (0, 1, BOARD.cols, BOARD.cols + 4, BOARD.n_corners - 1):
            i, j = k % BOARD.cols, k // BOARD.cols
            pts = np.c_[np.array([i, j]) * s + quadrant, np.zeros(4)]
            q, _ = _project(model, BOARD, rvec, tvec, pts)
            means = [img[int(round(y)) - 1:int(round(y)) + 2, int(round(x)) - 1:int(round(x)) + 2].mean()
                     for x, y in q]
            dark_pp = (i + j) % 2 == 0  # square (i, j), towards +x +y of corner k, is black for k = 0
            expect_dark = np.array([dark_pp, not dark_pp, not dark_pp, dark_pp])
            m = np.array(means)
            assert m[expect_dark].max() < 80 and m[~expect_dark].min() > 140, (v, k, means)


def test_rendered_corners_sit_at_the_truth_to_a_fraction_of_a_pixel(model, poses):
    # cv2.cornerSubPix is only a probe of the image here: a half-pixel convention slip shows as ~0.5 px
    near, far = _near_and_far_views(model, poses)
    errs = []
    for v in (near, far):
        rvec, tvec = poses[v]
        img = render_view(model, BOARD, rvec, tvec, noise_sigma=0.0, vignetting=0.0, rng=np.random.default_rng(0))
        q = _project(model, BOARD, rvec, tvec)[0].astype(np.float32)
        start = q + np.random.default_rng(v).uniform(-0.6, 0.6, q.shape).astype(np.float32)
        crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
        r = cv2.cornerSubPix(img, start.reshape(-1, 1, 2), (3, 3), (-1, -1), crit).reshape(-1, 2)
        errs.append(r - q)
    e = np.concatenate(errs)
    assert np.median(np.linalg.norm(e, axis=1)) < 0.12
    assert np.all(np.abs(e.mean(axis=0)) < 0.05)


def test_poses_cover_the_field_of_view(model, poses):
    w, h = model.image_size
    worst, best = [], []
    for rvec, tvec in poses:
        q, p = _project(model, BOARD, rvec, tvec)
        assert np.all(np.isfinite(q))
        assert np.all((q >= 8) & (q <= np.array([w - 9, h - 9])))
        grid = q.reshape(BOARD.rows, BOARD.cols, 2)
        assert min(np.linalg.norm(np.diff(grid, axis=0), axis=-1).min(),
                   np.linalg.norm(np.diff(grid, axis=1), axis=-1).min()) >= 8.0
        n = Rotation.from_rotvec(rvec).as_matrix()[:, 2]
        c = p.mean(axis=0)
        assert n @ tvec > 0  # faces the camera
        assert np.degrees(np.arccos(n @ c / np.linalg.norm(c))) <= 50.5
        assert 0.15 < np.linalg.norm(c) < 1.1
        theta = _off_axis_deg(p)
        worst.append(theta.max())
        best.append(theta.min())
    assert sum(t > 60 for t in worst) >= 3  # the fisheye's periphery
    assert max(worst) > 80
    assert sum(t < 15 for t in best) >= 1  # and the centre
    centres = np.array([t for _, t in poses])
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1) + np.eye(len(poses))
    assert d.min() > 1e-3  # no repeated pose


@pytest.fixture(scope="module")
def session_dir(model, tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "sess"
    return render_session(out, model, board=BOARD, views=3, seed=11, progress=False)


def test_session_files_and_truth(model, session_dir):
    out = session_dir
    assert sorted(p.name for p in out.iterdir()) == ["images", "session.toml", "truth.json", "truth_model.json"]
    assert sorted(p.name for p in (out / "images").iterdir()) == ["view_00.png", "view_01.png", "view_02.png"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary left behind
    meta = tomllib.loads((out / "session.toml").read_text())
    assert meta["synthetic"]["seed"] == 11 and meta["synthetic"]["views"] == 3
    sess = read_session(out)
    assert sess.board == BOARD and len(sess.images) == 3 and sess.name == "sess"
    truth = json.loads((out / "truth.json").read_text())
    assert truth["board"]["inner_corners"] == [9, 6] and truth["noise_sigma"] == 2.0
    tm = load_model(out / "truth_model.json")
    np.testing.assert_array_equal(tm.params, model.params)
    np.testing.assert_array_equal(truth["model"]["params"], model.params)
    w, h = model.image_size
    for view, path in zip(truth["views"], sess.images):
        assert view["image"] == path.name
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        assert img.shape == (h, w) and img.dtype == np.uint8
        q, _ = _project(model, BOARD, np.array(view["rvec"]), np.array(view["tvec"]))
        c = np.array(view["corners_px"])
        assert c.shape == (BOARD.n_corners, 2)
        np.testing.assert_allclose(c, q, rtol=0, atol=1e-9)
        assert np.all((c >= 0) & (c <= np.array([w - 1, h - 1])))


def test_same_seed_same_bytes(model, session_dir, tmp_path):
    again = render_session(tmp_path / "again", model, board=BOARD, views=3, seed=11, progress=False)
    for name in ("images/view_00.png", "images/view_02.png", "truth.json"):
        assert (again / name).read_bytes() == (session_dir / name).read_bytes()
    other = render_session(tmp_path / "other", model, board=BOARD, views=1, seed=12, progress=False)
    assert (other / "images/view_00.png").read_bytes() != (session_dir / "images/view_00.png").read_bytes()


def test_refuses_a_non_empty_folder_and_overwrites_only_when_asked(model, tmp_path):
    out = tmp_path / "s"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(CalibkitError, match="not empty"):
        render_session(out, model, board=BOARD, views=1, progress=False)
    assert (out / "keep.txt").exists()
    render_session(out, model, board=BOARD, views=1, progress=False, overwrite=True)
    assert not (out / "keep.txt").exists() and (out / "truth.json").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    assert (render_session(empty, model, board=BOARD, views=1, progress=False) / "images/view_00.png").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "s"]


def test_a_failed_render_leaves_nothing_half_written(model, tmp_path, monkeypatch):
    real = synth_session.render_view
    calls = []

    def flaky(*a, **kw):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("disk on fire")
        return real(*a, **kw)

    monkeypatch.setattr(synth_session, "render_view", flaky)
    out = tmp_path / "s"
    with pytest.raises(RuntimeError, match="disk on fire"):
        render_session(out, model, board=BOARD, views=4, progress=False)
    assert len(calls) == 3
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []
    # with overwrite, a failure keeps the old session untouched
    out.mkdir()
    (out / "old.txt").write_text("old")
    calls.clear()
    with pytest.raises(RuntimeError):
        render_session(out, model, board=BOARD, views=4, progress=False, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["s"]
