"""Corner detection: synthetic fisheye boards with known truth, bad files, the cache, real sessions."""

import json
import os
import stat
from pathlib import Path

import cv2
import numpy as np
import pytest

from calibkit import detect
from calibkit.boards import Board
from calibkit.session_folder import read_session

from .agree import assert_agree

SHARED = Path(__file__).resolve().parents[2] / "shared" / "sessions"
REAL = SHARED / "ocam-fisheye1"
ASYM = Board(9, 6, 0.03)   # 10 x 7 squares: a 180-degree turn swaps the colours
# Near-ish, yawed and rolled so one image holds squares from ~8 px (far
# edge, rim of the fisheye) to ~83 px (near, defocused); chosen from a sweep
# of random poses by "both ends of that size range present".
POSE = (26.09, -17.72, -24.13, 4.18, -0.44, 0.18)


# ------------------------------------------------------------- renderer

def _rot(axis, deg):
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    r = np.eye(3)
    r[i, i], r[i, j], r[j, i], r[j, j] = c, -s, s, c
    return r


def render_board(cols, rows, *, size=(800, 600), f=250.0, pose=POSE, ss=4, margin=0.7,
                 defocus=6.0, gain=1.35, noise=2.0, seed=0):
    """Checkerboard through an equidistant fisheye (r = f theta), with truth.

    pose = (yaw, pitch, roll in degrees, distance, x and y offset of the board
    centre as fractions of the distance); board units are squares. Board
    frame as calibkit's: origin at the first inner corner, x along a row,
    z = x cross y away from the camera, the square with corners 0, 1, cols,
    cols+1 dark. Each pixel is traced back to the board analytically
    (ray-plane intersection) at ss x ss sub-samples (anti-aliasing). The
    lens is focused far: Gaussian defocus sigma = defocus / depth px, so the
    near, large squares are the blurry ones, as in the real sessions; then
    over-exposure (gain, clip: white bleeds into black so neighbouring black
    squares no longer touch), gamma, and Gaussian noise of `noise` levels.

    Returns (H, W) uint8 image and (N, 2) true corner px in board order.
    """
    w, h = size
    ctr = np.array([(w - 1) / 2, (h - 1) / 2])
    yaw, pitch, roll, dist, ox, oy = pose
    R = _rot("z", roll) @ _rot("y", yaw) @ _rot("x", pitch)
    t = np.array([ox * dist, oy * dist, dist]) - R @ np.array([(cols - 1) / 2, (rows - 1) / 2, 0])
    n = R[:, 2]

    def trace(x, y):
        d = np.stack([x - ctr[0], y - ctr[1]], -1)
        theta = np.hypot(d[..., 0], d[..., 1]) / f
        phi = np.arctan2(d[..., 1], d[..., 0])
        ray = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1)
        den = ray @ n
        depth = (n @ t) / np.where(np.abs(den) < 1e-12, 1e-12, den)
        uv = (depth[..., None] * ray - t) @ R
        return uv[..., 0], uv[..., 1], depth

    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    acc = np.zeros((h, w))
    offsets = (np.arange(ss) + 0.5) / ss - 0.5
    for dy in offsets:
        for dx in offsets:
            u, v, depth = trace(xs + dx, ys + dy)
            squares = (u >= -1) & (u < cols) & (v >= -1) & (v < rows)
            dark = squares & ((np.floor(u) + np.floor(v)) % 2 == 0)
            paper = (u >= -1 - margin) & (u < cols + margin) & (v >= -1 - margin) & (v < rows + margin) & (depth > 0)
            acc += np.where(paper, np.where(dark, 0.04, 1.0), 0.3)
    lin = acc / ss**2
    depth = trace(xs, ys)[2]
    sigma = np.clip(defocus / np.where(depth > 0, depth, np.inf), 0.3, 4.0)
    levels = np.array([0.3, 0.6, 1.0, 1.5, 2.0, 2.7, 3.4, 4.0])
    stack = np.stack([cv2.GaussianBlur(lin, (0, 0), s) for s in levels])
    k = np.clip(np.searchsorted(levels, sigma) - 1, 0, len(levels) - 2)
    a = (sigma - levels[k]) / (levels[k + 1] - levels[k])
    lin = (1 - a) * np.take_along_axis(stack, k[None], 0)[0] + a * np.take_along_axis(stack, k[None] + 1, 0)[0]
    img = 255 * np.clip(gain * lin, 0, 1) ** (1 / 2.2) + np.random.default_rng(seed).normal(0, noise, lin.shape)
    img = np.clip(np.rint(img), 0, 255).astype(np.uint8)

    i, j = np.meshgrid(np.arange(cols), np.arange(rows))
    P = np.stack([i.ravel(), j.ravel(), np.zeros(i.size)], 1) @ R.T + t
    theta = np.arctan2(np.hypot(P[:, 0], P[:, 1]), P[:, 2])
    phi = np.arctan2(P[:, 1], P[:, 0])
    return img, ctr + f * theta[:, None] * np.stack([np.cos(phi), np.sin(phi)], 1)


def _rms(a, b):
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _nearest_truth(corners, truth):
    return np.argmin(np.linalg.norm(corners[:, None] - truth[None], axis=2), axis=1)


@pytest.fixture(scope="module")
def synth():
    return render_board(ASYM.cols, ASYM.rows)


@pytest.fixture(scope="module")
def synth_sym():
    return render_board(8, 6, size=(640, 480), f=200.0, ss=2)


def _transformed(img, truth, how):
    """Image and true corners after a flip/turn of the image (not of the board)."""
    h, w = img.shape
    x, y = truth[:, 0], truth[:, 1]
    out = {"rot90": (np.rot90(img, 1), np.stack([y, w - 1 - x], 1)),
           "rot180": (np.rot90(img, 2), np.stack([w - 1 - x, h - 1 - y], 1)),
           "rot270": (np.rot90(img, 3), np.stack([h - 1 - y, x], 1)),
           "fliplr": (img[:, ::-1], np.stack([w - 1 - x, y], 1)),
           "flipud": (img[::-1], np.stack([x, h - 1 - y], 1))}[how]
    return np.ascontiguousarray(out[0]), out[1]


# ------------------------------------------------------------ synthetic

def test_synthetic_found_in_truth_order_and_subpixel(synth):
    img, truth = synth
    sizes = detect.local_square_px(truth, ASYM)
    assert sizes.min() < 15 and sizes.max() > 60  # the image really spans both scales
    r = detect.detect_image("synth.png", ASYM, image=img)
    assert (r.status, r.detector, r.image_size) == ("found", "classic", (800, 600))
    assert r.corners.shape == (ASYM.n_corners, 2) and r.corners.dtype == np.float64
    np.testing.assert_array_equal(_nearest_truth(r.corners, truth), np.arange(ASYM.n_corners))
    # Measured 0.069-0.076 px over noise seeds 0-7, and 0.072 px with no noise
    # at all: the error is the estimator's bias on blurred, bled, curved
    # corners; sigma = 2 levels of noise adds < 0.01 px. 0.12 px leaves ~60 %
    # margin while a refinement regression (fixed 5 px: 0.13-0.18; detector
    # output: 0.87) fails it.
    assert _rms(r.corners, truth) < 0.12
    assert np.linalg.norm(r.corners - truth, axis=1).max() < 0.5


def test_adaptive_window_beats_fixed_windows(synth):
    img, truth = synth
    ok, raw = cv2.findChessboardCorners(img, ASYM.pattern_size, flags=detect.CLASSIC_FLAGS)
    assert ok
    raw, _ = detect.canonical_order(img, raw.reshape(-1, 2), ASYM)
    adaptive, moved = detect.refine_corners(img, raw, ASYM)
    assert moved.shape == (ASYM.n_corners,)
    np.testing.assert_allclose(moved, np.linalg.norm(adaptive - raw, axis=1))

    def fixed(half):
        pts = raw.astype(np.float32).reshape(-1, 1, 2)
        return cv2.cornerSubPix(img, pts, (half, half), (-1, -1), detect.SUBPIX_CRITERIA).reshape(-1, 2)

    e_raw, e_ad = _rms(raw, truth), _rms(adaptive, truth)
    e5, e11 = _rms(fixed(5), truth), _rms(fixed(11), truth)
    # Measured: detector 0.87, winSize 5 (11x11 px) 0.13, winSize 11 2.5 (it
    # spans small squares), adaptive 0.07 px.
    assert e_ad < 0.5 * e_raw, (e_ad, e_raw)
    assert e_ad < 0.8 * e5, (e_ad, e5)
    assert e_ad < 0.2 * e11, (e_ad, e11)


@pytest.mark.parametrize("how", ["rot90", "rot180", "rot270"])
def test_turned_image_keeps_board_order(synth, how):
    img, truth = _transformed(*synth, how)
    r = detect.detect_image("t.png", ASYM, image=img)
    assert r.status == "found"
    np.testing.assert_array_equal(_nearest_truth(r.corners, truth), np.arange(ASYM.n_corners))
    assert _rms(r.corners, truth) < 0.12


@pytest.mark.parametrize("how", ["fliplr", "flipud"])
def test_mirrored_image_gets_positive_orientation_and_dark_first_square(synth, how):
    # A mirror image is a mirror-printed board: the z axis must still point
    # away, so rows swap; then the first square must be dark. For 9x6 that is
    # the truth grid with its row order reversed.
    img, truth = _transformed(*synth, how)
    r = detect.detect_image("m.png", ASYM, image=img)
    assert r.status == "found"
    expected = np.arange(ASYM.n_corners).reshape(ASYM.rows, ASYM.cols)[::-1].ravel()
    np.testing.assert_array_equal(_nearest_truth(r.corners, truth), expected)
    assert detect.grid_orientation(r.corners, ASYM) > 0


@pytest.mark.parametrize("perm, note", [
    (lambda g: g[:, ::-1], "mirrored"),
    (lambda g: g[::-1], "mirrored; turned 180"),
    (lambda g: g[::-1, ::-1], "turned 180"),
])
def test_canonical_order_undoes_every_start(synth, perm, note):
    img, truth = synth
    shuffled = perm(truth.reshape(ASYM.rows, ASYM.cols, 2)).reshape(-1, 2)
    out, got = detect.canonical_order(img, shuffled, ASYM)
    np.testing.assert_array_equal(out, truth)
    assert got.startswith("reordered: " + note)
    same, none = detect.canonical_order(img, truth, ASYM)
    np.testing.assert_array_equal(same, truth)
    assert none == ""


def test_colour_decides_the_180_degree_turn(synth):
    # Inverting the image makes the truth's first square light: the turned
    # order must win, proving the choice is photometric, not positional.
    img, truth = synth
    out, note = detect.canonical_order(255 - img, truth, ASYM)
    np.testing.assert_array_equal(out, truth[::-1])
    assert "turned 180 (first square dark)" in note


def test_symmetric_board_order_is_positional_and_deterministic(synth_sym):
    img, truth = synth_sym
    board = Board(8, 6, 0.03)
    a, note_a = detect.canonical_order(img, truth, board)
    b, note_b = detect.canonical_order(img, truth[::-1], board)
    np.testing.assert_array_equal(a, b)
    assert a[0].sum() < a[-1].sum()  # corner 0 nearest the image's top-left
    assert sorted([note_a, note_b])[0] == ""
    assert "turned 180 (symmetric board" in sorted([note_a, note_b])[1]


def _runaway(moves):
    """A refinement that leaves corners where they are, but moves the given input
    corners by the given vectors (px)."""
    real = detect.finish.refine_corners

    def refine(gray, corners, board, smooth=None):
        out, _ = real(gray, corners, board, smooth)
        start = np.asarray(corners, np.float64).reshape(-1, 2)
        for k, v in moves.items():
            if k < len(start):  # a partial lattice (detect.partial) has fewer corners
                out[k] = start[k] + v
        return out, np.linalg.norm(out - start, axis=1)
    return refine


def test_implausible_refinement_drops_that_corner_and_keeps_the_view(synth, monkeypatch):
    img, truth = synth
    clean = detect.detect_image("s.png", ASYM, image=img)
    assert clean.status == "found" and clean.dropped == () and clean.n_used == ASYM.n_corners
    # the detector's 8th corner (input order) jumps 1000 px; which canonical index that is
    # follows from where it sits: the clean corner nearest the detector's raw corner 7
    ok, raw = cv2.findChessboardCorners(img, ASYM.pattern_size, flags=detect.CLASSIC_FLAGS)
    k = int(np.argmin(np.linalg.norm(clean.corners - raw.reshape(-1, 2)[7], axis=1)))
    monkeypatch.setattr(detect.finish, "refine_corners", _runaway({7: (1000.0, 0.0)}))
    r = detect.detect_image("s.png", ASYM, image=img)
    assert r.status == "found" and r.detector == "classic" and r.image_size == (800, 600)
    assert [d["corner"] for d in r.dropped] == [k] and "refinement moved it 1000.0 px" in r.dropped[0]["reason"]
    assert np.isnan(r.corners[k]).all() and r.n_used == ASYM.n_corners - 1
    others = np.arange(ASYM.n_corners) != k
    np.testing.assert_array_equal(r.corners[others], clean.corners[others])  # same order, same corners
    assert "1 corner(s) dropped" in r.reason


def test_corner_collapsed_onto_its_neighbour_is_dropped(synth, monkeypatch):
    img, _ = synth
    ok, raw = cv2.findChessboardCorners(img, ASYM.pattern_size, flags=detect.CLASSIC_FLAGS)
    from calibkit.detect.refine import refine_corners
    raw = raw.reshape(-1, 2).astype(np.float64)
    refined, _ = refine_corners(img, raw, ASYM)  # the others where refinement puts them: on their X-junctions
    step = refined[11] - refined[10]  # corner 10 slides onto 11 (a short way when the square is small)
    bad = detect.corner_checks(img, raw, np.where(np.arange(len(raw))[:, None] == 10, refined + 0.95 * step, refined),
                               ASYM)
    assert 10 in bad and set(bad) <= {10, 11}


def test_too_few_good_corners_make_the_view_not_found(synth, monkeypatch):
    img, _ = synth
    moves = {k: (500.0, 500.0) for k in range(ASYM.n_corners // 2 + 1)}
    monkeypatch.setattr(detect.finish, "refine_corners", _runaway(moves))
    r = detect.detect_image("s.png", ASYM, image=img)
    assert (r.status, r.corners, r.detector) == ("not_found", None, None)
    assert f"only {ASYM.n_corners - len(moves)} of {ASYM.n_corners} corners passed" in r.reason


@pytest.mark.slow
def test_dropped_corners_survive_the_cache(tmp_path, synth, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    sess = tmp_path / "s"
    (sess / "images").mkdir(parents=True)
    (sess / "session.toml").write_text("[board]\ninner_corners = [9, 6]\nsquare_m = 0.03\n")
    cv2.imwrite(str(sess / "images" / "a.png"), synth[0])
    monkeypatch.setattr(detect.finish, "refine_corners", _runaway({3: (0.0, 900.0)}))
    first = detect.detect_session(read_session(sess), progress=False)[0]
    monkeypatch.setattr(detect.session, "image_corners", lambda *a: pytest.fail("cache not used"))
    again = detect.detect_session(read_session(sess), progress=False)[0]
    assert again.dropped == first.dropped and len(first.dropped) == 1
    np.testing.assert_array_equal(again.corners, first.corners)
    doc = json.loads(detect.cache_path(read_session(sess)).read_text())
    assert doc["images"][0]["corners"].count(None) == 1  # strict JSON: null, not NaN


@pytest.mark.slow
def test_matching_board_sizes_finds_the_board():
    # A milder pose: FAST_CHECK (which this uses for speed) rejects boards
    # whose squares span 8-83 px like `synth`; detect_image does not need it.
    img, _ = render_board(9, 6, pose=(20, 10, 10, 5, -0.1, 0), ss=2)
    assert detect.matching_board_sizes(img) == [(9, 6)]  # its parts are not reported
    assert detect.matching_board_sizes(img, candidates=[(6, 9), (10, 7), (5, 4)]) == [(9, 6)]
    assert detect.matching_board_sizes(img, candidates=[(10, 7), (10, 6), (9, 7)]) == []


def test_matching_board_sizes_of_a_file_follow_the_file(tmp_path):
    # a file is answered from memory the second time, and anew once it changes
    f = tmp_path / "b.png"
    for cols, rows in ((9, 6), (7, 5)):  # a flat printed board, 40 px squares, a white margin round it
        y, x = np.mgrid[0:(rows + 1) * 40, 0:(cols + 1) * 40] // 40
        cv2.imwrite(str(f), np.pad(((x + y) % 2 * 255).astype(np.uint8), 60, constant_values=255))
        assert detect.matching_board_sizes(f) == detect.matching_board_sizes(f) == [(cols, rows)]


# ------------------------------------------------------------ bad input

def test_bad_files_are_unreadable_not_exceptions(tmp_path, synth):
    rng = np.random.default_rng(3)
    (tmp_path / "corrupt.jpg").write_bytes(rng.integers(0, 256, 5000, dtype=np.uint8).tobytes())
    jpeg = cv2.imencode(".jpg", synth[0])[1].tobytes()
    (tmp_path / "truncated.jpg").write_bytes(jpeg[: len(jpeg) // 2])
    (tmp_path / "empty.png").write_bytes(b"")
    for name in ("corrupt.jpg", "truncated.jpg", "empty.png", "missing.png"):
        r = detect.detect_image(tmp_path / name, ASYM)
        assert (r.image, r.status, r.corners, r.image_size, r.detector) == (name, "unreadable", None, None, None)
        assert r.reason
    assert "truncated" in detect.detect_image(tmp_path / "truncated.jpg", ASYM).reason
    assert detect.matching_board_sizes(tmp_path / "corrupt.jpg") == []


def test_image_without_board_is_not_found(tmp_path):
    y, x = np.mgrid[0:240, 0:320]
    img = (60 + 0.4 * x + 0.3 * y).astype(np.uint8)
    cv2.circle(img, (160, 120), 40, 200, -1)
    cv2.imwrite(str(tmp_path / "scene.png"), img)
    r = detect.detect_image(tmp_path / "scene.png", ASYM)
    assert (r.status, r.corners, r.image_size) == ("not_found", None, (320, 240))
    assert "classic" in r.reason and "sb" in r.reason


# ----------------------------------------------------------------- cache

def _make_session(root: Path, synth) -> Path:
    img, _ = synth
    (root / "images").mkdir(parents=True)
    (root / "session.toml").write_text("[board]\ninner_corners = [9, 6]\nsquare_m = 0.03\n")
    cv2.imwrite(str(root / "images" / "a.png"), img)
    cv2.imwrite(str(root / "images" / "b.png"), _transformed(img, synth[1], "rot180")[0])
    (root / "images" / "c.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    return root


def _count_detector_calls(monkeypatch):
    calls = []
    for name in ("findChessboardCorners", "findChessboardCornersSB"):
        real = getattr(cv2, name)

        def counted(*a, _real=real, **k):
            calls.append(1)
            return _real(*a, **k)
        monkeypatch.setattr(cv2, name, counted)
    return calls


@pytest.mark.slow
def test_session_cache_hits_and_redetects_only_changed_images(tmp_path, synth, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    session = read_session(_make_session(tmp_path / "s", synth))
    assert detect.cache_path(session) == session.path / ".calibkit" / "corners.json"

    first = detect.detect_session(session, workers=2, progress=False)
    assert [(r.image, r.status) for r in first] == [("a.png", "found"), ("b.png", "found"), ("c.jpg", "unreadable")]
    doc = json.loads((session.path / ".calibkit" / "corners.json").read_text())
    assert doc["board"] == session.board.spec() and doc["detector_version"] == detect.DETECTOR_VERSION

    calls = _count_detector_calls(monkeypatch)
    second = detect.detect_session(session, progress=False)
    assert calls == []
    for a, b in zip(first, second):
        assert (a.image, a.status, a.image_size, a.detector, a.reason) == (b.image, b.status, b.image_size, b.detector, b.reason)
        if a.corners is not None:
            np.testing.assert_array_equal(a.corners, b.corners)

    cv2.imwrite(str(session.path / "images" / "b.png"), np.zeros((60, 80), np.uint8))
    third = detect.detect_session(session, progress=False)
    assert [r.status for r in third] == ["found", "not_found", "unreadable"]
    assert len(calls) == 2  # classic then SB, on b.png only

    calls.clear()
    other = read_session(session.path, board=(8, 6))  # another board: a miss
    detect.detect_session(other, progress=False)
    assert len(calls) >= 3  # a.png (8x6 may be found inside 9x6), b.png twice


@pytest.mark.slow
def test_cache_is_deterministic(tmp_path, synth, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    session = read_session(_make_session(tmp_path / "s", synth))
    detect.detect_session(session, progress=False)
    path = detect.cache_path(session)
    once = path.read_bytes()
    path.unlink()
    detect.detect_session(session, workers=1, progress=False)
    # one thread against a pool of them: the same file to tests/agree.py's tolerance
    assert_agree(json.loads(path.read_bytes()), json.loads(once))


def test_read_only_session_caches_under_xdg(tmp_path, synth, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    session = read_session(_make_session(tmp_path / "s", synth))
    mode = session.path.stat().st_mode
    os.chmod(session.path, stat.S_IRUSR | stat.S_IXUSR | stat.S_IRGRP | stat.S_IXGRP)
    try:
        path = detect.cache_path(session)
        assert path.parent == tmp_path / "xdg" / "calibkit" / "corners"
        detect.detect_session(session, progress=False)
        assert path.is_file()
        assert not (session.path / ".calibkit").exists()
    finally:
        os.chmod(session.path, mode)


# ------------------------------------------------------------- real data

def _real_session():
    if not REAL.is_dir():
        pytest.skip("../shared/sessions not found: real-data tests need the shared sessions")
    return read_session(REAL)


@pytest.fixture
def real(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    return _real_session()


@pytest.mark.real
def test_real_session_all_found_by_classic_and_cached(real, monkeypatch):
    first = detect.detect_session(real, progress=False)
    assert len(first) == 15
    assert all(r.status == "found" and r.detector == "classic" for r in first), [(r.image, r.reason) for r in first]
    assert {r.image_size for r in first} == {(1032, 778)}
    # ../shared is read-only (by its mode bits, even for root): cache goes to XDG.
    assert detect.cache_path(real).is_relative_to(Path(os.environ["XDG_CACHE_HOME"]))
    assert not (real.path / ".calibkit").exists()

    calls = _count_detector_calls(monkeypatch)
    second = detect.detect_session(real, progress=False)
    assert calls == []
    for a, b in zip(first, second):
        np.testing.assert_array_equal(a.corners, b.corners)


@pytest.mark.real
def test_real_session_orientation_consistent(real):
    results = detect.detect_session(real, progress=False, use_cache=False)
    board = real.board
    assert board.symmetric
    for r in results:
        c = r.corners
        assert detect.grid_orientation(c, board) > 0, r.image
        assert c[0].sum() < c[-1].sum(), r.image  # symmetric board: start nearest top-left
        gray = cv2.imread(str(real.path / "images" / r.image), cv2.IMREAD_GRAYSCALE)
        g = c.reshape(board.rows, board.cols, 2)
        for shuffled in (g[:, ::-1], g[::-1], g[::-1, ::-1]):
            out, _ = detect.canonical_order(gray, shuffled.reshape(-1, 2), board)
            np.testing.assert_array_equal(out, c)


@pytest.mark.real
def test_real_matching_board_sizes():
    session = _real_session()
    sizes = detect.matching_board_sizes(session.images[0])
    assert sizes == [(8, 6)]


# Far board at the rim: squares 6.6-8.9 px, below refine.SADDLE_BELOW_PX, where the
# adaptive cornerSubPix window (clamped at 11 x 11 px) spans the squares.
SMALL_POSE = (40, -25, -15, 22.0, 0.6, -0.4)


def test_small_squares_located_by_saddle_fit():
    """Corner accuracy against truth on a board of small squares.

    Tolerance from the render: noise sigma_n = 2 levels, smoothed by the fit's
    Gaussian (sigma_f = 2 px) to sigma_n / (2 sqrt(pi) sigma_f) = 0.28 levels; the
    corner's saddle curvature for contrast C ~ 190 levels under a total blur
    s = sqrt(0.7^2 (defocus here < 0.3) + 2^2) ~ 2.1 px is f_xy = C / (pi s^2) ~ 13
    levels/px^2, and the 5 x 5 fit's slope has sigma 0.28 / sqrt(50) = 0.04
    levels/px, so noise moves a corner by ~0.04 / 13 = 0.003 px (measured: the
    same figures for noise seeds 0-2). What remains is the fit's bias on
    foreshortened, curved, pixel-integrated corners: measured RMS 0.035-0.037 px,
    worst 0.06 px. Tolerance 0.08 / 0.15 px: above the bias with margin, below
    what the cornerSubPix window gives on these squares (RMS 0.17, worst 0.72-0.77 px).
    """
    img, truth = render_board(9, 6, pose=SMALL_POSE, seed=1)
    sizes = detect.local_square_px(truth, ASYM)
    assert sizes.max() < detect.refine.SADDLE_BELOW_PX  # every corner takes the small-square rule
    r = detect.detect_image("small.png", ASYM, image=img)
    assert r.status == "found" and not r.dropped
    np.testing.assert_array_equal(_nearest_truth(r.corners, truth), np.arange(ASYM.n_corners))
    err = np.linalg.norm(r.corners - truth, axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.08 and err.max() < 0.15, (np.sqrt(np.mean(err ** 2)), err.max())


def test_no_saddle_drops_the_corner_with_its_reason():
    """A small-square corner whose patch holds no saddle (here a bright blob) is NaN, then dropped with the reason."""
    img, truth = render_board(9, 6, pose=SMALL_POSE, seed=1)
    blob = img.astype(np.float64)
    x, y = np.round(truth[20]).astype(int)
    yy, xx = np.mgrid[-10:11, -10:11]
    blob[y - 10:y + 11, x - 10:x + 11] = 100 + 120 * np.exp(-(xx ** 2 + yy ** 2) / 18.0)
    blob = blob.astype(np.uint8)
    assert np.isnan(detect.refine.saddle_points(blob, truth[20:21])).all()
    assert np.isfinite(detect.refine.saddle_points(img, truth[20:21])).all()
    refined, _ = detect.refine_corners(blob, truth, ASYM)
    assert np.isnan(refined[20]).all() and np.isfinite(refined).all(axis=1).sum() > ASYM.n_corners // 2
    bad = detect.corner_checks(blob, truth, refined, ASYM)
    assert "no saddle point" in bad[20], bad


@pytest.mark.slow
def test_rendered_session_small_squares_accuracy(tmp_path):
    """Every corner kept on a rendered 190-degree session (seed 11, not used to tune) is
    within the first-pass accuracy of before the small-square rule: before, on the views
    it kept, RMS 0.05-0.06 px and worst 0.25 px (seeds 3, 7); render noise 2 levels and
    blur 0.7 px as above, so the bound is the estimators' bias; 0.07 / 0.3 px."""
    from calibkit.synth import render_session
    out = render_session(tmp_path / "s", views=15, seed=11, progress=False)
    truth = {v["image"]: np.array(v["corners_px"]) for v in json.loads((out / "truth.json").read_text())["views"]}
    board = read_session(out).board
    errs, small = [], 0
    for name, t in truth.items():
        r = detect.detect_image(out / "images" / name, board)
        if r.corners is None:
            continue
        e = np.linalg.norm(r.corners - t, axis=1)
        errs.append(e[np.isfinite(e)])
        small += int((detect.local_square_px(t, board) < detect.refine.SADDLE_BELOW_PX).sum())
    e = np.concatenate(errs)
    assert small > 50  # the session really has small squares
    assert np.sqrt(np.mean(e ** 2)) < 0.07 and e.max() < 0.3, (np.sqrt(np.mean(e ** 2)), e.max())


# ---- corners that slide along an edge ------------------------------------------------------

PINHOLE_POSES = [(0.8, 31.5, -21.4, 15.7, -0.1, 0.0), (-20.8, -16.6, 15.0, 12.4, 0.0, 0.1),
                 (32.3, 15.7, 2.5, 12.4, -0.1, 0.1)]


def _pinhole_board(pose, seed):
    # a 640x480 view of a 9x6 board filling much of it, a narrow white margin (0.15 square) on a
    # dark background: OpenCV's pinhole sample's look (f = 700 px: under 0.5 % from a pinhole
    # over this field)
    return render_board(9, 6, size=(640, 480), f=700.0, pose=pose, ss=2, margin=0.15, defocus=4.0, seed=seed)


@pytest.mark.parametrize("k", range(len(PINHOLE_POSES)))
def test_a_rendered_pinhole_board_keeps_no_corner_half_a_pixel_off(k):
    img, truth = _pinhole_board(PINHOLE_POSES[k], k)
    r = detect.detect_image("p.png", Board(9, 6, 1.0), image=img)
    assert r.status == "found"
    kept = np.isfinite(r.corners[:, 0])
    assert kept.sum() >= 50
    assert np.max(np.linalg.norm(r.corners[kept] - truth[kept], axis=1)) < 0.5


def test_a_corner_slid_along_an_edge_is_dropped():
    """A refined corner moved along its grid row, as a cornerSubPix window reaching the board's
    border pulls it, passes the move and grid checks; it is no X-junction, and is dropped."""
    from calibkit.detect.corners import corner_checks
    board = Board(9, 6, 1.0)
    img, truth = _pinhole_board(PINHOLE_POSES[1], 1)
    c = detect.detect_image("p.png", board, image=img).corners
    assert corner_checks(img, c, c, board) == {}  # the detection's own corners all pass
    g = c.reshape(board.rows, board.cols, 2)
    for k in (0, 8, 45, 53):  # the four outer corners
        i, j = divmod(k, board.cols)
        along = g[i, j + 1] - g[i, j] if j < board.cols - 1 else g[i, j - 1] - g[i, j]
        for frac in (0.1, 0.2, 0.35):  # 4-25 px: within the move limit of half a square
            slid = c.copy()
            slid[k] += frac * along
            assert "X-junction" in corner_checks(img, c, slid, board).get(k, ""), (k, frac)


def test_square_contrast_over_the_centres_box_equals_the_whole_images_blur():
    """The contrast read through a blur of the squares' box only is the one read through the
    whole image's blur, boards at the image's edges and beyond them included: the blurred values
    are the same (integer sums), the bilinear weights of the shifted points differ by rounding
    (1e-9 grey levels is far below the MIN_CONTRAST the sign is judged against)."""
    import cv2
    from calibkit.boards import Board
    from calibkit.detect.order import _square_contrast, bilinear
    rng = np.random.default_rng(4)
    g = rng.integers(0, 256, (120, 160)).astype(np.uint8)
    board = Board(5, 4, 0.03)
    smooth = cv2.blur(g.astype(np.float32), (3, 3))
    for _ in range(200):
        origin, step = rng.uniform(-20, 170, 2), rng.uniform(3, 30, 2)
        c = np.array([origin + step * (i, j) for j in range(4) for i in range(5)])
        cg = c.reshape(4, 5, 2)
        centres = 0.25 * (cg[:-1, :-1] + cg[:-1, 1:] + cg[1:, :-1] + cg[1:, 1:])
        r, k = np.indices(centres.shape[:2])
        grey = bilinear(smooth, centres.reshape(-1, 2))
        odd = ((r + k) % 2 == 1).ravel()
        assert abs(_square_contrast(g, c, board) - float(np.median(grey[odd]) - np.median(grey[~odd]))) < 1e-9
