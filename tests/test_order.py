"""--order auto and the model-error warning, on corners from a known lens.

The truth is calibkit's 190-degree order-4 lens; the corners carry 0.1 px of
Gaussian noise per coordinate. An order-2 polynomial cannot follow that lens
(its error is pixels, not tenths), so held-out views must show it; order 4 fits
the truth exactly and is chosen.
"""

import numpy as np
import pytest

from calibkit.boards import Board
from calibkit.calibration import solve
from calibkit.calibration.order import TOLERANCE, _folds, select_order
from calibkit.synth import default_true_model, noisy_corners

BOARD = Board(9, 6, 0.04)


def test_folds_partition_the_views_and_are_seeded():
    f = _folds(11, 3, seed=4)
    assert sorted(np.concatenate(f).tolist()) == list(range(11))
    assert all(len(x) >= 3 for x in f)
    assert [x.tolist() for x in f] == [x.tolist() for x in _folds(11, 3, seed=4)]


@pytest.mark.slow
def test_order_auto_rejects_an_order_that_cannot_follow_the_lens():
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 9, 0.1, 5)
    names = [f"v{i}" for i in range(len(q))]
    chosen, cal, rows = select_order(q, names, BOARD, truth.image_size, orders=(2, 4), warp=False)
    by = {r["order"]: r for r in rows}
    best = min(r["heldout_rms_px"] for r in rows)
    # order 2 predicts new views far worse than the noise (0.14 px Euclidean RMS)
    assert by[2]["heldout_rms_px"] > 3 * best
    assert chosen == 4 and by[chosen]["heldout_rms_px"] <= best * (1 + TOLERANCE)
    assert sum(r["chosen"] for r in rows) == 1 and cal.model.order == chosen
    # held-out views are scored on poses fitted alone: near the noise level, not below it
    assert 0.10 < by[chosen]["heldout_rms_px"] < 0.25


def test_warning_when_the_gate_rejects_many_corners():
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 8, 0.1, 2)
    cal = solve(q, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)
    assert cal.warnings() == []  # noise only: the gate rejects (almost) nothing
    # 6 % of the corners moved by 3 px: the gate rejects them, and the warning says so
    bad = q.copy()
    rng = np.random.default_rng(0)
    k = rng.choice(bad.shape[0] * bad.shape[1], int(0.06 * bad.shape[0] * bad.shape[1]), replace=False)
    flat = bad.reshape(-1, 2)
    flat[k] += 3.0
    cal2 = solve(bad, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size, order=4, warp=False)
    w = cal2.warnings()
    assert len(w) == 1 and "model error" in w[0] and "--order 5" in w[0]
    assert "--order auto tells which" in w[0]


def _moved_corners(q, fraction, px, seed):
    """q with a seeded fraction of its corners moved by px in x and y: bad corners."""
    bad = q.copy()
    flat = bad.reshape(-1, 2)
    k = np.random.default_rng(seed).choice(len(flat), int(fraction * len(flat)), replace=False)
    flat[k] += px
    return bad


@pytest.mark.slow
def test_order_auto_calls_corners_every_order_rejects_bad_corners():
    # 6 % of the corners moved by 3 px (30x the noise) on the order-4 truth, which orders 4-6 all
    # follow: every order's gate rejects them, so the warning names bad corners, no higher order
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 9, 0.1, 5)
    bad = _moved_corners(q, 0.06, 3.0, 1)
    chosen, cal, rows = select_order(bad, [f"v{i}" for i in range(len(q))], BOARD, truth.image_size,
                                     orders=(4, 5, 6), warp=False)
    cal.order_selection = rows
    w = [x for x in cal.warnings() if "outliers" in x]
    assert len(w) == 1 and "bad corners" in w[0] and "--order" not in w[0].split(":")[-1], w
    by = {r["order"]: r for r in rows}
    assert by[chosen]["outliers_at_every_order"] >= 0.9 * by[chosen]["outliers"]


def test_a_weakly_held_centre_is_warned_with_what_would_fix_it():
    from calibkit.boards import board_points
    from calibkit.lens import make_model
    from calibkit.poses import matrix_of
    from calibkit.synth.session import random_poses
    # a 600 px lens seen in 3 far, nearly frontal views: the centre trades against the poses
    narrow = make_model("ocam2", np.array([600.0, -2.0e-4, 400.5, 300.5, 1.003, 0.002, -0.001]), (800, 600))
    rng = np.random.default_rng(2)
    poses = random_poses(narrow, BOARD, 3, rng, distance=(2.0, 3.0), max_tilt_deg=10)
    P = board_points(BOARD)
    q = np.stack([narrow.world2cam(P @ matrix_of(r).T + t, exact=True) for r, t in poses])
    q = q + rng.normal(0, 0.2, q.shape)
    cal = solve(q, ["a", "b", "c"], BOARD, narrow.image_size, order=4)
    w = [x for x in cal.warnings() if "centre" in x]
    assert len(w) == 1 and "weakly held" in w[0] and "edges" in w[0]
    # the axis' uncertainty the warning states is the centre's sigma over a0
    sig = cal.model.center_sigma
    assert np.degrees(np.max(sig) / cal.model.params[0]) > 1.0
    # 14 views spread over the image: held to a fraction of a pixel, no warning
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 14, 0.1, 3)
    cal = solve(q, [f"v{i}" for i in range(14)], BOARD, truth.image_size, order=4)
    assert not [x for x in cal.warnings() if "centre" in x] and np.max(cal.model.center_sigma) < 1.0
