"""Calibration against ground truth: corners made by projecting a known model
with known Gaussian noise (numbers only, so the noise level is exact), the
bundled rendered session (pixels through detection), and the real session."""

import numpy as np
import pytest

from calibkit.boards import Board
from calibkit.calibration import solve
from calibkit.calibration.uncertainty import projection_sigma
from calibkit.errors import CalibkitError
from calibkit.crosscheck import projection_diff_px as projection_error
from calibkit.synth import default_true_model, noisy_corners

from .conftest import real_session

BOARD = Board(9, 6, 0.04)
# One draw's model error is dominated by a few modes correlated over the whole
# image, so its z RMS scatters like |N(0, 1)|: 3 bounds it at 99.7 %. Over 20 draws
# the RMS ratio is 0.97 (benchmarks/uncertainty_mc.py).
Z_ONE_DRAW = 3.0


def synthetic_corners(model, n_views=14, noise_px=0.1, seed=11):
    return noisy_corners(model, BOARD, n_views, noise_px, seed)


@pytest.fixture(scope="module")
def truth():
    return default_true_model()


@pytest.fixture(scope="module")
def noisy(truth):
    return synthetic_corners(truth)


def test_recovers_the_true_model_at_the_noise_level(truth, noisy):
    q, _ = noisy
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)
    st = cal.stats()
    # with sigma = 0.1 px per coordinate the Euclidean RMS is sigma sqrt(2 (1 - p/m)) ~ 0.139 px
    assert 0.125 < st["rms_px"] < 0.150
    assert abs(cal.sigma_px - 0.1) < 0.01  # the residual level the covariance uses
    # the difference from the truth is the sampling error the covariance predicts:
    # E[err^2] = trace(C) = sigma^2, so z = err / sigma has RMS ~ 1 (measured 0.69)
    z, err = z_scores(cal, truth, q)
    assert 0.3 < np.sqrt(np.mean(z ** 2)) < Z_ONE_DRAW and z.max() < 5.0
    assert err.max() < 0.3  # and in pixels: well below one
    # centre within 4 of its own standard deviations, and that deviation is sub-pixel
    sd = dict(zip(cal.model.params_info, cal.model.stdev))
    assert sd["cx"] < 0.5 and sd["cy"] < 0.5
    assert abs(cal.model.center[0] - truth.center[0]) < 4 * sd["cx"]
    assert abs(cal.model.center[1] - truth.center[1]) < 4 * sd["cy"]
    assert not cal.outliers and not cal.rejected


def z_scores(cal, truth, q):
    """Error against the truth over the 1-sigma projection uncertainty the
    calibration itself predicts, per observed corner; RMS ~ 1 if it is honest."""
    err = projection_error(cal.model, truth, q)
    return err / projection_sigma(cal.model, cal.cov_intrinsics, truth.cam2world(q.reshape(-1, 2))), err


@pytest.mark.parametrize("order", [3, 5])
def test_other_orders_on_order4_data(truth, noisy, order):
    q, _ = noisy
    names = [f"v{i}" for i in range(len(q))]
    ref = solve(q, names, BOARD, truth.image_size, order=4, warp=False, robust=False)
    cal = solve(q, names, BOARD, truth.image_size, order=order, warp=False, robust=False)
    z, err = z_scores(cal, truth, q)
    if order == 5:  # the truth is inside the family: no model error, only sampling error
        assert np.sqrt(np.mean(z ** 2)) < Z_ONE_DRAW and err.max() < 0.3
        assert cal.stats()["rms_px"] < ref.stats()["rms_px"] * 1.01
    else:  # order 3 cannot follow this 190-degree lens: model error, far above the noise,
        # and beyond what the covariance (sampling error only) can explain
        assert cal.stats()["rms_px"] > 5 * ref.stats()["rms_px"]
        assert np.sqrt(np.mean(z ** 2)) > 2.0


def test_outliers_are_found_and_harmless(truth, noisy):
    q, _ = noisy
    q = q.copy()
    bad = [(2, 5), (7, 30), (9, 0)]
    for i, j in bad:
        q[i, j] += [4.0, -3.0]
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)
    found = {(int(o["image"][1:]), o["corner"]) for o in cal.outliers}
    assert set(bad) <= found and len(found) <= len(bad) + 2
    z, _ = z_scores(cal, truth, q)
    assert np.sqrt(np.mean(z ** 2)) < Z_ONE_DRAW


def test_a_wrong_detection_rejects_its_image(truth, noisy):
    q, _ = noisy
    q = q.copy()
    q[4] = q[4][np.random.default_rng(0).permutation(q.shape[1])]  # corners assigned to the wrong board points
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)
    assert [r["image"] for r in cal.rejected] == ["v4"]
    assert "outliers" in cal.rejected[0]["reason"]
    assert cal.stats()["rms_px"] < 0.16


def test_refuses_too_few_and_degenerate_views(truth, noisy):
    q, _ = noisy
    with pytest.raises(CalibkitError, match="at least 3"):
        solve(q[:2], ["a", "b"], BOARD, truth.image_size)
    same = np.repeat(q[:1], 5, axis=0) + np.random.default_rng(1).normal(0, 0.05, (5,) + q.shape[1:])
    with pytest.raises(CalibkitError, match="degenerate"):
        solve(same, list("abcde"), BOARD, truth.image_size)


def test_deterministic(truth, noisy):
    q, _ = noisy
    a = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size)
    b = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size)
    assert np.array_equal(a.model.params, b.model.params)


def test_bundled_rendered_session(truth, tmp_path):
    """Pixels through the whole chain: render -> detect -> calibrate, against truth.json."""
    import json
    from pathlib import Path

    from calibkit.calibration.session import calibrate
    session = Path(__file__).resolve().parents[1] / "sessions" / "synth-fisheye"
    cal = calibrate(session)
    doc = json.loads((session / "truth.json").read_text())
    assert len(cal.images) == len(doc["views"]) and not cal.rejected
    q_true = np.array([v["corners_px"] for v in doc["views"]])
    z, err = z_scores(cal, truth, q_true)
    st = cal.stats()
    # noise of 2 grey levels and a 0.7 px blur leave the detected corners a few
    # hundredths of a pixel off; the fit must be at that level
    assert st["rms_px"] < 0.1
    # the rendering's own biases (anti-aliasing, vignetting) are not in the covariance: allow 3 sigma
    assert np.sqrt(np.mean(z ** 2)) < 3.0 and err.max() < 0.2
    sd = dict(zip(cal.model.params_info, cal.model.stdev))
    assert abs(cal.model.center[0] - truth.center[0]) < max(4 * sd["cx"], 0.1)
    assert abs(cal.model.center[1] - truth.center[1]) < max(4 * sd["cy"], 0.1)


@pytest.mark.real
def test_real_fisheye1():
    cal = __import__("calibkit").calibrate(real_session("ocam-fisheye1"))
    st = cal.stats()
    assert len(cal.images) == 15 and not cal.rejected
    assert st["rms_px"] <= 0.40
    # fitted to photos of a fisheye whose image circle is centred in the frame
    assert abs(cal.model.center[0] - 516) < 40 and abs(cal.model.center[1] - 389) < 30
    assert cal.model.fov_deg > 180


@pytest.mark.parametrize("seed", [2, 8, 23, 41])
def test_views_behind_the_centre_plane(truth, seed):
    """These draws hold boards seen beyond 90 degrees (t3 < 0); the linear start
    once refused them and the refinement fell into a wrong minimum (13 and 5.6 px)."""
    q, poses = noisy_corners(truth, BOARD, 14, 0.1, seed)
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, warp=False, robust=False)
    assert cal.stats()["rms_px"] < 0.16  # noise 0.1 px per coordinate: ~0.135 Euclidean
    z, _ = z_scores(cal, truth, q)
    assert np.sqrt(np.mean(z ** 2)) < Z_ONE_DRAW
