"""The vectorised linear initialisation (calibration.linear.linear_init_batch) and the
centre search on it (calibration.center): the batch gives each centre's own solution,
the block solve is the dense one, the pattern search finds what Nelder-Mead finds on
the same cost, and a wrong detection is singled out instead of deciding the centre."""

import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.calibration import center, linear
from calibkit.synth import default_true_model, noisy_corners

from .nelder_mead import nelder_mead

BOARD = Board(9, 6, 0.04)


@pytest.fixture(scope="module")
def truth():
    return default_true_model()


def corners(truth, seed):
    return noisy_corners(truth, BOARD, 14, 0.1, seed)[0]


def test_batch_is_each_centre_alone(truth):
    q = corners(truth, 11)
    P = board_points(BOARD)
    C = truth.center + np.random.default_rng(0).normal(0, 40, (7, 2))
    poly, R, t, ok = linear.linear_init_batch(P, q, C, 4)
    cost = linear.ray_error_batch(P, q, C, poly, R, t)
    for k, c in enumerate(C):
        one = linear.linear_init(P, q, c, 4)
        assert ok[k] == (one is not None)
        # the same arithmetic per centre; 1e-12 relative leaves room for BLAS's blocking only
        assert np.allclose(poly[k], one[0], rtol=1e-12, atol=0)
        assert np.allclose(R[k], one[1], rtol=0, atol=1e-12) and np.allclose(t[k], one[2], rtol=1e-12, atol=1e-15)
        assert abs(cost[k] - linear.ray_error(P, q, c, *one)) <= 1e-12 * cost[k]


def test_block_solve_is_the_dense_solve():
    """_lstsq_views solves the normal equations of the stacked [design | t3 per view]
    system without building it: the dense _lstsq_scaled on the assembled matrix agrees.
    Columns span 1e8 in scale (rho^4 vs 1), as the real system's do; 1e-9 relative is
    the normal equations' rounding at that conditioning (measured 1e-11)."""
    rng = np.random.default_rng(2)
    K, V, m, n = 3, 5, 40, 4
    rho = rng.uniform(10, 400, (K, V, m))
    design = np.stack([np.ones_like(rho), rho**2, rho**3, rho**4], -1) * rng.normal(1, 0.1, (K, V, m, 1))
    t3col, rhs = rng.normal(size=(K, V, m)) * 300, rng.normal(size=(K, V, m)) * 300
    got = linear._lstsq_views(design, t3col, rhs)
    for k in range(K):
        dense = np.concatenate([design[k], t3col[k][..., None] * np.eye(V)[:, None, :]], -1).reshape(V * m, n + V)
        ref = linear._lstsq_scaled(dense, rhs[k].ravel())
        assert np.allclose(got[k], ref, rtol=1e-9, atol=0)


def _nelder_mead_center(P, q, size, order):
    """The search calibkit used before: the same 5 x 5 grid, then Nelder-Mead (xatol 0.5 px)."""
    w, h = size
    c0, half = np.array([(w - 1) / 2, (h - 1) / 2]), 0.2 * np.array(size)
    gx, gy = np.meshgrid(*(np.linspace(c - d, c + d, 5) for c, d in zip(c0, half)), indexing="ij")
    C = np.column_stack([gx.ravel(), gy.ravel()])
    best = C[int(np.argmin(center._costs(P, q, C, order)[0]))]
    step = half / 2
    simplex = np.array([best, best + [step[0], 0], best + [0, step[1]]])
    x = nelder_mead(lambda c: center._costs(P, q, c[None], order)[0][0], simplex, 0.5, 1e-9, 200)
    return x, center._costs(P, q, x[None], order)[0][0]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("order", [3, 4])
def test_pattern_search_finds_what_nelder_mead_finds(truth, seed, order):
    """On the same cost, within a pixel of the Nelder-Mead centre and at most 2 % above its
    cost: both stop at a 0.5 px step on a cost that is rough at that scale (measured on the
    real sessions: 0.5 px, 0.2 %). The refinement moves the centre the rest of the way."""
    q = corners(truth, seed)
    P = board_points(BOARD)
    x, sol, cost = center.find_center(P, q, truth.image_size, order)
    x_nm, cost_nm = _nelder_mead_center(P, q, truth.image_size, order)
    assert np.max(np.abs(x - x_nm)) < 1.0
    assert cost <= 1.02 * cost_nm
    poly, R, t = sol  # the solution returned is the one at x
    assert np.isclose(cost, center._costs(P, q, x[None], order)[0][0], rtol=1e-12)
    assert poly.shape == (order,) and R.shape == (14, 3, 3) and t.shape == (14, 3)


def test_a_wrong_detection_is_singled_out(truth):
    """Corners on the wrong board points (a permuted view) miss by a radian where good views
    miss by a milliradian: that view alone is gross, and the centre is found as without it
    (within 1 px: the two searches see the other 13 views alike)."""
    q = corners(truth, 11).copy()
    q[4] = q[4][np.random.default_rng(0).permutation(q.shape[1])]
    P = board_points(BOARD)
    x, sol, _ = center.find_center(P, q, truth.image_size, 4)
    gross = center.gross_views(P, q, x, sol)
    assert list(np.nonzero(gross)[0]) == [4]
    x_clean, _, _ = center.find_center(P, np.delete(q, 4, axis=0), truth.image_size, 4)
    assert np.max(np.abs(x - x_clean)) < 1.0


def test_clean_views_are_not_gross(truth):
    P = board_points(BOARD)
    for seed in range(3):
        q = corners(truth, seed)
        x, sol, _ = center.find_center(P, q, truth.image_size, 4)
        assert not np.any(center.gross_views(P, q, x, sol))



@pytest.mark.parametrize("seed", [1, 5, 9])
def test_a_permuted_view_does_not_spoil_the_calibration(truth, seed):
    """Corners of one view on the wrong board points: only that view is rejected and the
    fit is the one without it (RMS within 1 % of the clean fit's: they share 13 views and
    their noise). Before the gross view was kept out of the start, seeds 1 and 5 ended at
    3.75 and 29 px RMS (the permuted view decided the centre and bent the first passes)."""
    from calibkit.calibration import solve
    q = noisy_corners(truth, BOARD, 14, 0.3, seed)[0].copy()
    bad = seed % 14
    q[bad] = q[bad][np.random.default_rng(seed).permutation(q.shape[1])]
    names = [f"v{i}" for i in range(14)]
    cal = solve(q, names, BOARD, truth.image_size, order=4, warp=False)
    clean = solve(np.delete(q, bad, axis=0), names[:bad] + names[bad + 1:], BOARD, truth.image_size, order=4,
                  warp=False)
    assert [r["image"] for r in cal.rejected] == [f"v{bad}"]
    assert abs(cal.stats()["rms_px"] / clean.stats()["rms_px"] - 1) < 0.01
