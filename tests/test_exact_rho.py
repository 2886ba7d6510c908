"""lens.ocam_np.exact_rho (bracketed Newton) against the bisection it replaced
(ocam_np._bisect_rho) and against theta(rho) itself, on every contract lens, inside
and beyond the valid region, at the edges (0, theta_max, NaN, out of range), and on
a lens that folds back inside the search range (the bisection fallback)."""

import numpy as np

from calibkit.lens import ocam_np


def _thetas(theta_max, n=5000, seed=0):
    rng = np.random.default_rng(seed)
    return np.concatenate([rng.uniform(0.0, theta_max, n), np.linspace(0.0, theta_max, 101)])


def test_same_root_as_the_bisection(lens):
    """Both converge to the root to machine precision: the roots differ by rounding only.
    1e-9 px is 1e4 times the largest difference measured (2.3e-13 px on radii of 300-700 px)."""
    p, o = lens.params, lens.order
    for rho_max in (lens.rho_max, 1.05 * ocam_np.image_rho(p, o, lens.image_size)):  # the LM's bracket too
        th = _thetas(float(ocam_np.theta_of_rho(p, o, rho_max)))
        new, old = ocam_np.exact_rho(p, o, th, rho_max), ocam_np._bisect_rho(p, o, th, rho_max)
        assert np.max(np.abs(new - old)) < 1e-9
        # and it is a root: theta(rho) = theta to 1e-12 rad (the float64 floor of atan2 here is ~1e-16)
        assert np.max(np.abs(ocam_np.theta_of_rho(p, o, new) - th)) < 1e-12
        assert np.all((new >= 0) & (new <= rho_max))


def test_edges_behave_as_the_bisection(lens):
    """0 at and below theta = 0, rho_max at and beyond theta(rho_max), NaN for NaN."""
    p, o, rm = lens.params, lens.order, lens.rho_max
    th = np.array([0.0, -0.3, lens.theta_max, lens.theta_max + 0.2, 10.0, np.nan])
    new, old = ocam_np.exact_rho(p, o, th, rm), ocam_np._bisect_rho(p, o, th, rm)
    assert np.array_equal(np.isnan(new), np.isnan(old)) and np.isnan(new[-1])
    assert np.allclose(new[:-1], old[:-1], rtol=0, atol=1e-9)
    assert new[0] == 0.0 and new[1] == 0.0
    assert abs(new[2] - rm) < 1e-9 and new[3] == rm and new[4] == rm


def test_inputs_of_any_shape_and_not_mutated(lens):
    th = np.linspace(0.0, lens.theta_max, 12).reshape(3, 4)
    keep = th.copy()
    r = ocam_np.exact_rho(lens.params, lens.order, th, lens.rho_max)
    assert r.shape == (3, 4) and np.array_equal(th, keep)
    assert np.allclose(r.ravel(), ocam_np.exact_rho(lens.params, lens.order, th.ravel(), lens.rho_max), atol=0)


def test_a_lens_folding_back_falls_back_to_bisection():
    """theta(rho) rises, then falls inside [0, rho_max]: the table does not increase, so
    exact_rho must give the bisection's root (any root would satisfy theta = theta, but
    the LM's residuals must not change with the method)."""
    params = np.array([300.0, 0.0, 0.0, 2e-8, 320.0, 240.0, 1.0, 0.0, 0.0])  # ocam4: g rises again as rho^4
    o = 4
    rho = np.linspace(0, 600, 2001)
    # the premise: not monotonic on [0, 600], and the table exact_rho brackets with sees it
    assert np.any(np.diff(ocam_np.theta_of_rho(params, o, np.linspace(0, 600, ocam_np.EXACT_TABLE + 1))) <= 0)
    th = _thetas(float(np.max(ocam_np.theta_of_rho(params, o, rho))), n=500)
    assert np.array_equal(ocam_np.exact_rho(params, o, th, 600.0), ocam_np._bisect_rho(params, o, th, 600.0))


def test_fit_inverse_measures_what_inverse_error_px_measures(lens):
    """fit_inverse finds the dense grid's exact roots once; its error figure is the one
    inverse_error_px (the public check lens.files runs on load) computes afresh."""
    coef, err = ocam_np.fit_inverse(lens.params, lens.order, lens.rho_max, lens.theta_max)
    assert err == ocam_np.inverse_error_px(lens.params, lens.order, lens.rho_max, lens.theta_max, coef)
    assert err < ocam_np.FAST_PATH_TARGET_PX
