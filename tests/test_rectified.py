"""Rectified re-detection: boards found in perspective views through a model, mapped back
to the fisheye image exactly; the two-pass calibration; the real sessions' image counts."""

import json

import cv2
import numpy as np
import pytest

from calibkit import detect
from calibkit.boards import Board
from calibkit.session_folder import read_session
from calibkit.detect import rectified, second_pass
from calibkit.synth import default_true_model, render_session

from .conftest import real_session

BOARD = Board(9, 6, 0.04)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """A 6-view session through the 190-degree default lens, with its truth."""
    out = render_session(tmp_path_factory.mktemp("rect") / "s", board=BOARD, views=6, seed=5, progress=False)
    truth = {v["image"]: np.array(v["corners_px"]) for v in json.loads((out / "truth.json").read_text())["views"]}
    return out, truth


def _rms(a, b):
    e = np.linalg.norm(a - b, axis=1)
    return float(np.sqrt(np.nanmean(e ** 2))), float(np.nanmax(e))


def test_remap_tables_and_corner_mapping_agree():
    model = default_true_model()
    cam = rectified.virtual_cameras(model, (np.radians(60), np.radians(60)), 70.0)[1]
    mx, my = rectified.remap_tables(model, cam, step=1)
    # the exact table at an integer virtual pixel is that pixel's fisheye position: no half-pixel slip
    uv = np.array([[0, 0], [cam.size[0] - 1, 3], [cam.size[0] // 2, cam.size[1] // 2]])
    q = model.world2cam(cam.rays(uv))
    np.testing.assert_allclose(np.column_stack([mx[uv[:, 1], uv[:, 0]], my[uv[:, 1], uv[:, 0]]]), q, atol=1e-3)
    # the virtual view's optical axis is the camera's direction
    c = (np.array(cam.size) - 1) / 2
    d = cam.rays(c[None])[0]
    np.testing.assert_allclose(d / np.linalg.norm(d), cam.R[:, 2], atol=1e-12)


def test_interpolated_remap_tables_follow_the_exact_ones():
    """The tables projected every TABLE_STEP_PX pixels and interpolated: within 0.1 px of the exact ones (a
    view is only for OpenCV's detectors; its corners are mapped back exactly), unseen pixels only at the rim."""
    model = default_true_model()
    cams = rectified.rectified_cameras(model)
    for cam in cams[::9] + [cams[-1]]:
        ex, ap = rectified.remap_tables(model, cam, 1), rectified.remap_tables(model, cam)
        both = (ex[0] >= 0) & (ap[0] >= 0)
        assert np.hypot(ex[0] - ap[0], ex[1] - ap[1])[both].max() < 0.1
        assert ((ex[0] >= 0) != (ap[0] >= 0)).mean() < 0.01  # cells the field of view's edge crosses


def test_views_tile_the_field_of_view():
    model = default_true_model()
    cams = rectified.virtual_cameras(model, (0.0, np.radians(95)), 70.0)
    dirs = np.array([c.R[:, 2] for c in cams])
    # any direction up to 95 deg off-axis is within 20 deg of some view's axis
    rng = np.random.default_rng(1)
    th, ph = np.radians(rng.uniform(0, 95, 500)), rng.uniform(0, 2 * np.pi, 500)
    v = np.column_stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
    assert np.degrees(np.arccos(np.clip(v @ dirs.T, -1, 1)).min(axis=1)).max() < 20.0


def test_a_view_holds_rays_all_inside_it_and_sees_any():
    cam = rectified.virtual_cameras(default_true_model(), (0.0, 0.0), 70.0)[0]  # 70 degrees across, on axis
    deg = np.radians
    ray = lambda th, ph=0.0: [np.sin(deg(th)) * np.cos(deg(ph)), np.sin(deg(th)) * np.sin(deg(ph)), np.cos(deg(th))]  # noqa: E731
    inside = np.array([ray(5), ray(20, 90), ray(33, 180)])  # its half-width along x and y is 35 degrees
    assert rectified.holds(cam, inside) and rectified.sees(cam, inside)
    one_out = np.vstack([inside, [ray(50)]])
    assert not rectified.holds(cam, one_out) and rectified.sees(cam, one_out)
    assert not rectified.holds(cam, np.vstack([inside, [[np.nan] * 3]]))  # beyond the lens: no view holds it
    assert not rectified.holds(cam, [ray(170)]) and not rectified.holds(cam, np.zeros((0, 3)))


@pytest.mark.slow
def test_rectified_finds_the_board_at_the_truth_in_board_order(rendered, monkeypatch):
    out, truth = rendered
    model = default_true_model()
    s = read_session(out)
    starts = []
    real_finish = rectified.finish_corners
    monkeypatch.setattr(rectified, "finish_corners", lambda g, start, b: (starts.append(start), real_finish(g, start, b))[1])
    views = rectified.rectified_views(model, (0.0, np.radians(100)))
    for p in s.images[:2]:
        gray = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        first = detect.detect_image(p, s.board)
        r = rectified.detect_rectified(gray, s.board, model, p.name, cameras=views)
        assert r.status == "found" and r.detector == "rectified", r.reason
        rms, worst = _rms(r.corners, truth[p.name])
        # as accurate as the first pass on the same image (render noise 2 levels, blur 0.7 px:
        # first-pass corners sit ~0.05 px RMS from the truth); a one-square order slip is >= 6 px
        rms1, worst1 = _rms(first.corners, truth[p.name])
        assert rms <= max(1.5 * rms1, 0.1) and worst <= max(1.5 * worst1, 0.4)
        # the mapped-back detector corners, before any refinement in the fisheye image, are
        # already at the truth: the virtual -> fisheye mapping has no offset
        s0 = starts[-1]
        near = np.linalg.norm(s0[:, None] - truth[p.name][None], axis=-1).min(axis=1)
        assert np.median(near) < 0.5


@pytest.mark.slow
def test_wrong_corner_order_is_refused(rendered):
    out, truth = rendered
    model = default_true_model()
    cam = rectified.virtual_cameras(model, (0.0, 0.0), 100.0)[0]
    c = truth[sorted(truth)[0]]
    assert rectified._check(model, cam, c, BOARD, 0) == ""
    slipped = np.roll(c.reshape(BOARD.rows, BOARD.cols, 2), 1, axis=1).reshape(-1, 2)
    assert "fit one board pose" in rectified._check(model, cam, slipped, BOARD, 0)
    mirrored = c.reshape(BOARD.rows, BOARD.cols, 2)[:, ::-1].reshape(-1, 2)
    fit = rectified.pose_fit(model, cam, c, BOARD)
    assert "face the other way" in rectified._check(model, cam, mirrored, BOARD, fit[1])


@pytest.mark.slow
def test_two_pass_calibration_recovers_a_missed_board(rendered, monkeypatch):
    from calibkit.calibration.session import calibrate
    out, truth = rendered
    missed = "view_02.png"
    real = detect.corners._detect_gray
    calls = {"n": 0}

    def blind(gray, board, partial=True):  # the first pass misses one board; the rectified views are other sizes
        if gray.shape == (778, 1032) and calls.setdefault("seen", 0) is not None:
            calls["n"] += 1
            if calls["n"] == 1 + sorted(truth).index(missed):
                return "not_found", None, None, "classic: no 9x6 board; sb: no 9x6 board", (), None
        return real(gray, board, partial)
    monkeypatch.setattr(detect.corners, "_detect_gray", blind)
    monkeypatch.setattr(detect.session, "ThreadPoolExecutor", _Serial)
    cal = calibrate(out, use_cache=False)
    d = cal.detections[missed]
    assert d["status"] == "found" and d["method"] == "rectified", d["reason"]
    assert missed in cal.images and len(cal.images) == 6
    i = cal.images.index(missed)
    rms, worst = _rms(cal.observed[i], truth[missed])
    assert rms < 0.1 and worst < 0.4
    rows = {r["image"]: r for r in cal.per_image()}
    assert rows[missed]["method"] == "rectified" and rows["view_00.png"]["method"] in ("classic", "sb")


class _Serial:
    """ThreadPoolExecutor stand-in running tasks in submission order (deterministic call count)."""

    def __init__(self, max_workers=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False

    def submit(self, fn, *a):
        from concurrent.futures import Future
        f = Future()
        f.set_result(fn(*a))
        return f


# Images used by the code at f99afba and found by OpenCV's bare classic detector
BEFORE = {"ocam-fisheye1": 15, "ocam-miniomni": 13, "ocam-ladybug": 9, "ocam-vmrimage": 10}
CLASSIC = {"ocam-fisheye1": 15, "ocam-miniomni": 10, "ocam-ladybug": 9, "ocam-vmrimage": 10}


@pytest.mark.real
@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(BEFORE))
def test_real_sessions_use_no_fewer_images(name):
    from calibkit.calibration.session import calibrate
    cal = calibrate(real_session(name), use_cache=False)
    assert len(cal.images) >= max(BEFORE[name], CLASSIC[name])
    assert cal.stats()["rms_px"] < 0.5


@pytest.mark.slow
def test_the_rectified_pass_is_cached(rendered, monkeypatch, tmp_path):
    # the same images and the same first model: the second calibration reads the search back
    import shutil
    from calibkit.calibration.session import calibrate
    out, truth = rendered
    sess = tmp_path / "s"
    shutil.copytree(out, sess, ignore=shutil.ignore_patterns(".calibkit"))
    real = detect.corners._detect_gray

    def blind(gray, board, partial=True):
        if gray.shape == (778, 1032) and np.array_equal(gray, blind.missed):
            return "not_found", None, None, "classic: no 9x6 board; sb: no 9x6 board", (), None
        return real(gray, board, partial)
    blind.missed = cv2.imread(str(sess / "images" / "view_02.png"), cv2.IMREAD_GRAYSCALE)
    monkeypatch.setattr(detect.corners, "_detect_gray", blind)
    first = calibrate(sess)
    assert first.detections["view_02.png"]["method"] == "rectified"

    def searched_again(*a, **k):
        raise AssertionError("the rectified search ran again")
    monkeypatch.setattr(second_pass, "detect_rectified", searched_again)
    second = calibrate(sess)
    assert second.detections["view_02.png"] == first.detections["view_02.png"]
    assert np.array_equal(second.model.params, first.model.params)


def _blind_to(monkeypatch, image):
    """The first pass misses the board in `image` (an image file); every other image as it is."""
    real = detect.corners._detect_gray
    missed = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)

    def blind(gray, board, partial=True):
        if gray.shape == missed.shape and np.array_equal(gray, missed):
            return "not_found", None, None, "classic: no 9x6 board; sb: no 9x6 board", (), None
        return real(gray, board, partial)
    monkeypatch.setattr(detect.corners, "_detect_gray", blind)


@pytest.mark.slow
def test_detect_with_a_model_runs_the_second_pass(rendered, monkeypatch, tmp_path, capsys):
    # `detect --model` and calibrate's second pass are one function (detect.second_pass.search_missed):
    # through the true model, the board the first pass missed is found, at the truth
    from calibkit.calibration.session import detection_summary
    from calibkit.cli import main
    from calibkit.lens.files import save_model
    out, truth = rendered
    _blind_to(monkeypatch, out / "images" / "view_02.png")
    model_path = save_model(default_true_model(), tmp_path / "true.json")
    assert main(["detect", str(out), "--json", "--model", str(model_path)]) == 0
    doc = {d["image"]: d for d in json.loads(capsys.readouterr().out)["images"]}
    s = read_session(out)
    first = detect.detect_session(s, progress=False)  # the command's first pass, from the corner cache
    assert {r.image: r.status for r in first}["view_02.png"] == "not_found"
    assert doc["view_02.png"]["status"] == "found" and doc["view_02.png"]["detector"] == "rectified"
    assert all(doc[r.image] == {"image": r.image, **detection_summary(r), "detector": r.detector}
               for r in first if r.image != "view_02.png")  # the found views as they were

    def searched_again(*a, **k):
        raise AssertionError("the rectified search ran again")
    monkeypatch.setattr(second_pass, "detect_rectified", searched_again)
    record = {}  # the library's pass with the command's settings: the command's search, read back
    got = second_pass.search_missed(default_true_model(), first, s, record=record)
    assert set(got) == {"view_02.png"} and record["searched"] == ["view_02.png"]
    rms, worst = _rms(got["view_02.png"].corners, truth["view_02.png"])
    assert rms < 0.1 and worst < 0.4  # the bounds of the two-pass calibration above: the same pass


def test_views_beyond_the_field_of_view_warn_nothing():
    """Directions the lens does not see, or sees without their neighbours, get no local
    scale (NaN) and no numpy warning leaks to the user."""
    import warnings
    model = default_true_model()
    edge = model.theta_max
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(rectified._local_scale(model, np.array([np.sin(edge + 0.1), 0.0, np.cos(edge + 0.1)])))
        # 1e-9 rad inside the edge, both neighbours beyond it: NaN, no warning
        th, ph = edge - 1e-9, 4.974188368183839
        d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        assert np.isfinite(model.world2cam(d[None])).all() and np.isnan(rectified._local_scale(model, d))
        cams = rectified.virtual_cameras(model, (edge - 0.3, edge + 0.2), 70.0)
    assert cams


@pytest.mark.slow
def test_the_second_pass_on_threads_gives_what_it_gives_on_one(rendered, monkeypatch):
    """Images are searched a thread each (OpenCV releases the GIL): the results, and their order,
    are those of one thread, to the bit."""
    out, truth = rendered
    s = read_session(out)
    missed = ["view_01.png", "view_02.png"]
    real = detect.corners._detect_gray
    blinded = [cv2.imread(str(out / "images" / m), cv2.IMREAD_GRAYSCALE) for m in missed]

    def blind(gray, board, partial=True):
        if any(gray.shape == b.shape and np.array_equal(gray, b) for b in blinded):
            return "not_found", None, None, "classic: no 9x6 board; sb: no 9x6 board", (), None
        return real(gray, board, partial)
    monkeypatch.setattr(detect.corners, "_detect_gray", blind)
    first = detect.detect_session(s, progress=False, use_cache=False)
    model = default_true_model()
    rays = [model.cam2world(truth[m]) for m in missed]
    every = second_pass.rectified_cameras
    monkeypatch.setattr(second_pass, "rectified_cameras", lambda *a: [  # the views that hold a board, for time
        c for c in every(*a) if any(rectified.holds(c, r) for r in rays)])
    runs = []
    for cores in (1, 2):
        monkeypatch.setattr("calibkit.pool.os.cpu_count", lambda c=cores: c)
        record = {}
        runs.append((second_pass.search_missed(model, first, s, use_cache=False, record=record),
                     record))
    (one, rec1), (two, rec2) = runs
    assert list(one) == list(two) == [r.image for r in first if r.image in missed]
    assert rec1["found"] == rec2["found"] == sorted(missed)  # both boards found, the test means something
    for m in missed:
        a, b = one[m], two[m]
        assert (a.status, a.detector, a.reason, a.dropped) == (b.status, b.detector, b.reason, b.dropped)
        assert np.array_equal(a.corners, b.corners, equal_nan=True)


def test_first_in_order_yields_the_serial_loops_results_and_stops_at_the_first_success():
    """The views searched on threads give what the loop over them gave: every result before
    the first success, in order, then that success, and no item after it is yielded."""
    import time
    from calibkit.pool import first_in_order
    rng = np.random.default_rng(6)
    for workers in (1, 2, 3):
        for _ in range(20):
            n = int(rng.integers(1, 12))
            hits = set(rng.choice(n, size=int(rng.integers(0, 3)), replace=False).tolist()) if n > 1 else set()
            delays = rng.uniform(0, 0.003, n)  # later items may finish first

            def fn(i):
                time.sleep(delays[i])
                return i

            got = list(first_in_order(fn, range(n), workers, lambda r: r in hits))
            serial = []
            for i in range(n):
                serial.append(i)
                if i in hits:
                    break
            assert got == serial, (workers, n, hits)


@pytest.mark.slow
def test_lazy_tables_give_the_eager_result_and_stop_at_the_found_view(rendered):
    """A search given LazyTables finds what it finds with every view's tables built first (the
    same view, the same corners, to the bit), and builds no table beyond the views its threads
    reach: the found view and at most one view ahead per thread."""
    out, _ = rendered
    model = default_true_model()
    s = read_session(out)
    eager = rectified.rectified_views(model, (0.0, np.radians(100)))
    lazy = [(c, rectified.LazyTables(model, c)) for c, _ in eager]
    gray = cv2.imread(str(s.images[0]), cv2.IMREAD_GRAYSCALE)
    a = rectified.detect_rectified(gray, s.board, model, "v", cameras=eager)
    b = rectified.detect_rectified(gray, s.board, model, "v", cameras=lazy)
    assert a.status == b.status == "found" and a.reason == b.reason
    np.testing.assert_array_equal(a.corners, b.corners)
    k = int(a.reason.split("rectified view ")[1].split()[0])
    built = [i for i, (_, t) in enumerate(lazy) if t.built]
    from calibkit.pool import thread_count
    assert k in built and max(built) < k + thread_count(len(lazy)) and len(built) < len(lazy)
    for i in built:  # the tables a search built are the eager ones
        assert all(np.array_equal(x, y) for x, y in zip(lazy[i][1].get(), eager[i][1]))
