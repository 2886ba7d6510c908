"""The refinement's shortcuts change no result: the lazy Jacobian is the eager one, and
the LM's Newton-decrement stop (refine.RTOL) ends where jaxopt's criteria alone end,
far within the parameters' uncertainty."""

import numpy as np
import pytest

from calibkit.calibration import refine
from calibkit.calibration import residuals as res
from calibkit.lens import layout

from .test_residuals import problem


def test_lazy_jacobian_is_the_eager_one():
    order = 4
    x, P, extent, rb = problem(order, seed=5)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    q = res.project(x, P, extent, order, V, rb) + np.random.default_rng(0).normal(0, 0.3, (V, P.shape[0], 2))
    w = np.sqrt(np.random.default_rng(1).uniform(0.2, 1.0, q.shape[:2]))
    r, Jg, Jp = res.residuals(x, P, q, w, order, V, extent, rb, jacobian=True)
    r2, blocks = res.residuals(x, P, q, w, order, V, extent, rb, jacobian="lazy")
    Jg2, Jp2 = blocks()
    assert np.array_equal(r, r2) and np.array_equal(Jg, Jg2) and np.array_equal(Jp, Jp2)


@pytest.mark.parametrize("order", [3, 4, 6])
def test_decrement_stop_ends_at_the_same_minimum(order, monkeypatch):
    """Against the LM with the decrement stop off (RTOL = 0: jaxopt's gradient and step
    tolerances alone). The stop leaves at most RTOL of the loss to gain, which bounds
    the parameters' distance from the minimum by sqrt(2 RTOL loss) / sigma ~ sqrt(RTOL m)
    standard deviations (m residuals); the test allows 10 times that."""
    x, P, extent, rb = problem(order, seed=7)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    q = res.project(x, P, extent, order, V, rb) + np.random.default_rng(1).normal(0, 0.1, (V, P.shape[0], 2))
    w = np.ones(q.shape[:2])
    x0 = x.copy()
    x0[0] *= 1.02
    x0[order:order + 2] += [3.0, -2.0]
    x0[layout.n_intrinsics(order):-2] += 0.01
    free = np.ones(x.size, bool)
    fast, it_fast = refine.solve(x0, P, q, w, order, free, extent, rb)
    monkeypatch.setattr(refine, "RTOL", 0.0)
    full, it_full = refine.solve(x0, P, q, w, order, free, extent, rb)
    cov, _ = refine.covariance(full, P, q, w, order, free, extent, rb)
    sd = np.sqrt(np.diag(cov))
    m = 2 * q.shape[0] * q.shape[1]
    assert np.max(np.abs(fast - full) / sd) < 10 * np.sqrt(1e-14 * m)
    assert it_fast <= it_full
