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
