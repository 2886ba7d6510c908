"""The capture plan: the information-matrix prediction against calibrating again with the
view added, the advice against random views, and the command."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.calibration.pipeline import solve
from calibkit.calibration.plan import (DISTANCE_FACTORS, candidate_poses, capture_plan, predicted_sigma,
                                       view_information, worst_sigma)
from calibkit.lens.presets import upward_fisheye_model
from calibkit.poses import matrix_of
from calibkit.synth.corners import noisy_corners

ROOT = Path(__file__).resolve().parents[1]
BOARD = Board(9, 6, 0.04)
NOISE_PX = 0.3


def corners_of(truth, rvec, tvec, rng):
    P = board_points(BOARD)
    return truth.world2cam(P @ matrix_of(rvec).T + tvec, exact=True) + rng.normal(0, NOISE_PX, (len(P), 2))


def fit(truth, qs):
    return solve(np.stack(qs), [f"v{i}" for i in range(len(qs))], BOARD, truth.image_size, warp=False, robust=False)


@pytest.fixture(scope="module")
def start():
    truth = upward_fisheye_model()
    q, _ = noisy_corners(truth, BOARD, 5, NOISE_PX, seed=11)
    return truth, list(q), fit(truth, list(q))


def test_prediction_matches_calibrating_again(start):
    # the predicted map with the advised view added, against the map of the calibration solved
    # again with that view's (noisy, true) corners. What differs: sigma^2 is re-estimated from
    # ~650 residuals (its sd ~3%, sigma's ~1.5%), the linearisation point moves by the new
    # estimate's change (< 1 sigma), and the prediction ignores the board's bow (warp=False here,
    # so nothing). 15% is several times those; a wrong Schur complement (the pose's information
    # not removed) or a wrong sigma^2 scale would be off by 2x or more.
    truth, qs, cal = start
    plan = capture_plan(cal, BOARD, n_next=1)
    p = plan.next[0]
    pred = predicted_sigma(cal, BOARD, p.rvec[None], p.tvec[None])
    again = fit(truth, qs + [corners_of(truth, p.rvec, p.tvec, np.random.default_rng(5))])
    from calibkit.report.uncertainty import uncertainty_map
    _, _, actual = uncertainty_map(again, (32, 24))
    ok = np.isfinite(pred) & np.isfinite(actual)
    ratio = pred[ok] / actual[ok]
    assert 0.85 < np.median(ratio) < 1.15, np.median(ratio)
    assert 0.85 < np.nanmax(pred) / np.nanmax(actual) < 1.15
    assert p.worst_px == pytest.approx(float(np.nanmax(pred)), rel=1e-6)
    assert p.worst_px < plan.worst_px  # the view helps where it is worst


def test_greedy_placements_never_raise_the_worst(start):
    # information only adds (each dI is positive semidefinite), so each predicted worst is at most the one before
    _, _, cal = start
    plan = capture_plan(cal, BOARD, n_next=4)
    worst = [plan.worst_px] + [p.worst_px for p in plan.next]
    assert len(plan.next) == 4
    assert all(b <= a * (1 + 1e-9) for a, b in zip(worst, worst[1:])), worst
    for p in plan.next:  # every suggestion shows the whole board in the image
        assert np.all(np.isfinite(p.corners_px))
        w, h = cal.model.image_size
        assert np.all((p.corners_px >= 0) & (p.corners_px <= [w - 1, h - 1]))


@pytest.mark.slow
def test_advice_beats_random_views(start):
    # a short run of benchmarks/coverage_advice.py: 3 views added by the advice and by a random
    # choice among the same candidates, from the same start, 2 noise seeds each. In the benchmark
    # (10 repeats) the advice's worst is about half random's after 3 views; asserting only "below"
    # leaves room for an unlucky draw without letting a plan that is no better than chance pass
    # both seeds.
    truth, q0, _ = start
    for seed in (0, 1):
        out = {}
        for policy in ("advice", "random"):
            rng = np.random.default_rng([seed, policy == "advice"])
            qs = list(q0)
            cal = fit(truth, qs)
            for _ in range(3):
                if policy == "advice":
                    p = capture_plan(cal, BOARD, n_next=1).next[0]
                    rv, tv = p.rvec, p.tvec
                else:
                    d = np.median(np.linalg.norm(cal.tvecs, axis=1)) * np.array(DISTANCE_FACTORS)
                    R, T, *_ = candidate_poses(cal.model, BOARD, d)
                    ok = np.flatnonzero(view_information(cal.model, BOARD, R, T, cal.sigma_px)[2])
                    i = rng.choice(ok)
                    rv, tv = R[i], T[i]
                qs.append(corners_of(truth, rv, tv, rng))
                cal = fit(truth, qs)
            out[policy] = worst_sigma(cal)
        assert out["advice"] < out["random"], (seed, out)


def cli(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "calibkit.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env, timeout=600)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    from calibkit.synth import render_session
    return render_session(tmp_path_factory.mktemp("plan") / "s", upward_fisheye_model(), board=BOARD, views=6,
                          seed=2, progress=False)


@pytest.mark.slow
def test_cli_capture_plan(session, tmp_path):
    r = cli("capture-plan", session, "--json", "--next", "2", "--figure", tmp_path / "plan.png")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert len(d["next"]) == 2 and d["next"][1]["worst_px_after"] <= d["next"][0]["worst_px_after"] <= d["worst_px"]
    assert 0 < d["cells_covered"] <= d["cells_in_lens"] <= 48
    assert sum(b["corners"] for b in d["bands"]) == sum(c for row in d["cells"] for c in row if c > 0)
    assert (tmp_path / "plan.png").stat().st_size > 10_000
    r = cli("capture-plan", session)
    assert r.returncode == 0 and "next" in r.stdout and "1. board centre at pixel" in r.stdout, r.stderr


def test_cli_capture_plan_bad_input(tmp_path):
    r = cli("capture-plan", tmp_path / "nothing")
    assert r.returncode == 2 and "no such session folder or model file" in r.stderr and "Traceback" not in r.stderr
    from calibkit.lens.files import save_model
    save_model(upward_fisheye_model(), tmp_path / "m.json")  # its provenance names no session
    r = cli("capture-plan", tmp_path / "m.json")
    assert r.returncode == 2 and "names no session" in r.stderr and "Traceback" not in r.stderr
    r = cli("capture-plan", tmp_path / "m.json", "--next", "-1")
    assert r.returncode == 2 and "--next" in r.stderr


@pytest.mark.slow
def test_plan_map_is_the_reports_map(start):
    # the plan's numpy Jacobians (calibration.uncertainty) against jax's jacfwd (the tests' reference,
    # tests/uncertainty_jax.py): both exact derivatives in float64, so 1e-9 relative
    from .uncertainty_jax import projection_sigma
    _, _, cal = start
    plan = capture_plan(cal, BOARD, n_next=0)
    X, Y = np.meshgrid(plan.grid_x, plan.grid_y)
    ok = np.isfinite(plan.sigma_px.ravel())
    rays = cal.model.cam2world(np.column_stack([X.ravel(), Y.ravel()])[ok])
    ref = projection_sigma(cal.model, np.asarray(cal.cov_intrinsics), rays)
    np.testing.assert_allclose(plan.sigma_px.ravel()[ok], ref, rtol=1e-9)


def test_rotation_compensated_plan(start):
    # after the rotation the corners fix, the uncertainty near the axis (surrounded by corners) is
    # smaller than with rays fixed; the greedy placements still never raise the worst
    from calibkit.errors import CalibkitError
    _, _, cal = start
    fixed = capture_plan(cal, BOARD, n_next=0)
    comp = capture_plan(cal, BOARD, n_next=3, rotation="compensated")
    X, Y = np.meshgrid(fixed.grid_x, fixed.grid_y)
    near = np.hypot(X - cal.model.center[0], Y - cal.model.center[1]) < 40
    assert np.nanmax(comp.sigma_px[near]) < np.nanmax(fixed.sigma_px[near])
    worst = [comp.worst_px] + [p.worst_px for p in comp.next]
    assert all(b <= a * (1 + 1e-9) for a, b in zip(worst, worst[1:])), worst
    assert comp.to_dict()["rotation"] == "compensated"
    with pytest.raises(CalibkitError, match="rotation"):
        capture_plan(cal, BOARD, rotation="sideways")


def _marker_board(kind):
    from calibkit.boards import make_board
    return (make_board("charuco", (7, 5), 0.05, 0.037, "4x4_50") if kind == "charuco"
            else make_board("aprilgrid", (4, 3), 0.06, dictionary="36h11", spacing_ratio=0.3))


@pytest.mark.parametrize("kind", ["checkerboard", "charuco", "aprilgrid"])
def test_a_boards_own_size_reads_back_as_the_board(tmp_path, kind):
    """Board.size is the --board / session.toml size of its kind (inner corners, squares,
    tags): a session read with it as the override has the same board. (Passing the inner
    corner grid read a ChArUco board as one square smaller, an AprilGrid as twice the tags.)"""
    from calibkit.boards import board_toml
    from calibkit.session_folder import read_session
    board = Board(9, 6, 0.04) if kind == "checkerboard" else _marker_board(kind)
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "a.png").write_bytes(b"")
    (tmp_path / "session.toml").write_text(board_toml(board))
    assert read_session(tmp_path, board.size, board.square_m).board == board


@pytest.mark.slow
def test_a_marker_boards_model_file_is_calibrated_again_with_its_board(tmp_path):
    """capture-plan MODEL and report MODEL calibrate the model's session again
    (recalibrate_model_session): with its board, to the same model."""
    from calibkit.calibration.session import calibrate
    from calibkit.calibration.session import recalibrate_model_session
    from calibkit.lens.files import load_model, save_model
    from calibkit.synth import default_true_model, render_session
    board = _marker_board("charuco")
    s = render_session(tmp_path / "s", default_true_model(), board=board, views=5, seed=2, progress=False)
    # cached: the second calibration reads the corners back only where it asks for the same board
    # (the cache is keyed by the board; a wrong one detects again and finds no board)
    cal = calibrate(s)
    # the second pass searched only views that lacked a corner their pose puts in the image:
    # none found whole by the first pass, and it says what it did
    sp = cal.second_pass
    whole = {k for k, d in cal.detections.items() if d["method"] != "rectified" and d["corners_used"] == board.n_corners}
    assert not whole & set(sp["searched"]) and sp["skipped"] >= len(whole) > 0
    assert set(sp["found"]) <= set(sp["searched"]) and sp["seconds"] >= 0
    save_model(cal.model, tmp_path / "m.json")
    again, b, note = recalibrate_model_session(load_model(tmp_path / "m.json"), cal.model.provenance["session"],
                                         progress=False, log=lambda *_: None, command="test")
    assert b == board and note is None
    assert np.array_equal(again.model.params, cal.model.params)
