"""The numpy residuals and their analytic Jacobian (calibration.residuals) against the
jax reference (tests/refine_jax.py: jax's world2cam, jax.jacfwd), and the numpy
LM and covariance (calibration.refine) against the jaxopt ones they replace.

Lenses of every order 2..6 seeing 240 degrees, boards out to 110 degrees off
axis (behind the camera's centre plane), a bowed board, weights, and an affine
that is no identity (c != 1, d = e != 0)."""

import numpy as np
import pytest

from calibkit.boards import Board, board_points
from calibkit.calibration import refine

from . import refine_jax
from calibkit.calibration import residuals as res
from calibkit.lens import gauge, layout, ocam_np
from calibkit.poses import rvec_of

BOARD = Board(9, 6, 0.04)
SIZE = (640, 480)
HIGHER = [2e-8, -3e-11, 2e-14, -1e-17]  # a3..a6: small, theta(rho) stays increasing


def lens(order):
    """A 240-degree lens (g crosses zero at rho = 289 px) with a stretched, sheared affine."""
    params = np.array([250.0, -3e-3, *HIGHER[:order - 2], 320.2, 240.7, 1.02, 0.01, 0.01])
    rho_max, theta_max = ocam_np.valid_region(params, order, SIZE)
    return params, rho_max, theta_max


def views(theta_max, n=6, seed=3):
    """(V, 6) poses of boards centred at off-axis angles 0..min(110 deg, 25 deg inside
    the FOV's edge), 0.4 m away, every corner inside the field of view."""
    rng = np.random.default_rng(seed)
    centre = board_points(BOARD).mean(0)
    out = []
    for th in np.linspace(0.0, min(np.radians(110), theta_max - np.radians(25)), n):
        ph = rng.uniform(0, 2 * np.pi)
        d = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
        z = -d + 0.3 * rng.normal(size=3)
        z /= np.linalg.norm(z)
        x = np.cross([0.3, 1.0, 0.1], z)
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(z, x), z])
        out.append(np.concatenate([rvec_of(R), 0.4 * d - R @ centre]))
    return np.array(out)


def problem(order, seed=3):
    params, rho_max, theta_max = lens(order)
    poses = views(theta_max, seed=seed)
    x = res.pack(gauge.reduced_params(params, order), poses[:, :3], poses[:, 3:], np.array([2e-3, -1.5e-3]))
    P = board_points(BOARD)
    extent = np.array([(BOARD.cols - 1) * BOARD.square_m, (BOARD.rows - 1) * BOARD.square_m])
    V = len(poses)
    pc = np.stack([res.warped_board(P, x[-2:], extent) @ res.rodrigues(poses[:, :3])[0][v].T + poses[v, 3:]
                   for v in range(V)])
    theta = np.arctan2(np.hypot(pc[..., 0], pc[..., 1]), pc[..., 2])
    assert theta.max() < theta_max and theta.max() > np.radians(100)  # inside the FOV, behind the centre plane
    return x, P, extent, 1.05 * rho_max


@pytest.mark.parametrize("order", [2, 3, 4, 5, 6])
def test_residuals_and_jacobian_match_jax(order):
    from calibkit._jax import jax, jnp
    x, P, extent, rb = problem(order)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    rng = np.random.default_rng(order)
    q = res.project(x, P, extent, order, V, rb) + rng.normal(0, 0.5, (V, P.shape[0], 2))
    sqrt_w = np.sqrt(rng.uniform(0.0, 1.0, q.shape[:2]))
    r, Jg, Jp = res.residuals(x, P, q, sqrt_w, order, V, extent, rb, jacobian=True)
    J = res.dense_jacobian(Jg, Jp, order)
    args = (jnp.asarray(x), jnp.asarray(P), jnp.asarray(q), jnp.asarray(sqrt_w), order, V, jnp.asarray(extent), rb)
    # jitted: the same jax.jacfwd, compiled once instead of dispatched op by op (5x quicker cold)
    r_ref = np.asarray(jax.jit(refine_jax.residuals, static_argnums=(4, 5))(*args))
    J_ref = np.asarray(refine_jax.jacobian_jit(*args))
    assert np.all(np.isfinite(r)) and np.max(np.abs(r - r_ref)) < 1e-9  # px
    # relative to each column's largest entry: columns differ in scale by 1e15 (a0 vs a6)
    scale = np.max(np.abs(J_ref), axis=0)
    assert np.all(scale > 0)
    assert np.max(np.abs(J - J_ref) / scale) < 1e-7


def test_jacobian_matches_finite_differences():
    """Independent of jax: central differences on the numpy residuals, each step moving a pixel by ~1e-4 px."""
    order = 4
    x, P, extent, rb = problem(order, seed=5)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    q = res.project(x, P, extent, order, V, rb)
    w = np.ones(q.shape[:2])
    _, Jg, Jp = res.residuals(x, P, q, w, order, V, extent, rb, jacobian=True)
    J = res.dense_jacobian(Jg, Jp, order)
    h = 1e-4 / np.max(np.abs(J), axis=0)
    fd = np.column_stack([(res.residuals(x + hk, P, q, w, order, V, extent, rb)
                           - res.residuals(x - hk, P, q, w, order, V, extent, rb)) / (2 * hk.sum())
                          for hk in np.diag(h)])
    assert np.max(np.abs(J - fd) / np.max(np.abs(J), axis=0)) < 1e-5


@pytest.mark.slow
def test_lm_and_covariance_match_jaxopt():
    order = 4
    x, P, extent, rb = problem(order, seed=7)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    rng = np.random.default_rng(1)
    q = res.project(x, P, extent, order, V, rb) + rng.normal(0, 0.1, (V, P.shape[0], 2))
    q[1, 4] = np.nan  # an unobserved corner
    w = np.ones(q.shape[:2])
    x0 = x.copy()
    x0[0] *= 1.02
    x0[order:order + 2] += [3.0, -2.0]
    x0[layout.n_intrinsics(order):-2] += 0.01
    for free in (np.ones(x.size, bool), np.arange(x.size) < x.size - res.N_WARP):
        xn, _ = refine.solve(x0, P, q, w, order, free, extent, rb)
        xj, _ = refine_jax.solve(x0, P, q, w, order, free, extent, rb)
        cn, s2n = refine.covariance(xn, P, q, w, order, free, extent, rb)
        cj, s2j = refine_jax.covariance(xj, P, q, w, order, free, extent, rb)
        sd = np.sqrt(np.diag(cj))
        assert np.max(np.abs(xn - xj)[free] / sd) < 1e-4  # the same minimum, far within its uncertainty
        assert abs(s2n / s2j - 1) < 1e-8
        assert np.max(np.abs(cn - cj) / np.outer(sd, sd)) < 1e-6
        assert not np.any(xn[~free] != x0[~free])  # fixed unknowns stay put


def test_nelder_mead_is_scipys():
    from scipy.optimize import minimize

    from .nelder_mead import nelder_mead

    def f(c):
        return (1 - c[0]) ** 2 + 100 * (c[1] - c[0] ** 2) ** 2 + (np.inf if c[0] > 3 else 0.0)

    simplex = np.array([[-1.2, 1.0], [-0.7, 1.0], [-1.2, 1.4]])
    for xatol, fatol, maxiter in [(0.5, 1e-9, 200), (1e-8, 1e-12, 200), (1e-8, 1e-12, 17)]:
        ref = minimize(f, simplex[0], method="Nelder-Mead",
                       options={"initial_simplex": simplex, "xatol": xatol, "fatol": fatol, "maxiter": maxiter})
        assert np.array_equal(nelder_mead(f, simplex, xatol, fatol, maxiter), ref.x)


def test_a_calibration_imports_neither_jax_nor_scipy(tmp_path):
    """jax's tracing and compiling (seconds on a first run of every new shape) and
    scipy's import are no part of `calibkit calibrate`."""
    import subprocess
    import sys
    from pathlib import Path

    from calibkit.synth import default_true_model, noisy_corners
    truth = default_true_model()
    q, _ = noisy_corners(truth, BOARD, 8, 0.1, 2)
    np.save(tmp_path / "q.npy", q)
    code = ("import sys, numpy as np\n"
            "from calibkit.boards import Board\n"
            "from calibkit.calibration import solve\n"
            f"q = np.load({str(tmp_path / 'q.npy')!r})\n"
            f"cal = solve(q, [f'v{{i}}' for i in range(len(q))], Board(9, 6, 0.04), {tuple(truth.image_size)})\n"
            "assert cal.stats()['rms_px'] < 0.2\n"
            "print(sorted(m for m in ('jax', 'jaxopt', 'scipy') if m in sys.modules))\n")
    root = Path(__file__).resolve().parents[1]
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert out.stdout.strip() == "[]"


def test_a_view_left_out_of_a_bow_term_is_not_bent_by_it():
    """bow (V, 2): a view whose x (y) term is 0 projects as if that warp term were 0 for it alone,
    the other views as before; the Jacobian with the mask against central differences."""
    order = 4
    x, P, extent, rb = problem(order, seed=5)
    V = (len(x) - layout.n_intrinsics(order) - res.N_WARP) // 6
    bow = np.ones((V, 2))
    bow[1] = 0.0   # place on the board unknown: no bow
    bow[2, 1] = 0.0  # column known, row not: the x term only
    q = res.project(x, P, extent, order, V, rb, bow=bow)
    full = res.project(x, P, extent, order, V, rb)
    keep = [v for v in range(V) if v not in (1, 2)]
    assert np.array_equal(q[keep], full[keep])
    flat, xonly = x.copy(), x.copy()
    flat[-2:] = 0.0
    xonly[-1] = 0.0
    assert np.allclose(q[1], res.project(flat, P, extent, order, V, rb)[1], atol=1e-9)
    assert np.allclose(q[2], res.project(xonly, P, extent, order, V, rb)[2], atol=1e-9)
    w = np.ones(q.shape[:2])
    _, Jg, Jp = res.residuals(x, P, q, w, order, V, extent, rb, jacobian=True, bow=bow)
    J = res.dense_jacobian(Jg, Jp, order)
    h = 1e-4 / np.max(np.abs(J), axis=0)
    fd = np.column_stack([(res.residuals(x + hk, P, q, w, order, V, extent, rb, bow=bow)
                           - res.residuals(x - hk, P, q, w, order, V, extent, rb, bow=bow)) / (2 * hk.sum())
                          for hk in np.diag(h)])
    assert np.max(np.abs(J - fd) / np.max(np.abs(J), axis=0)) < 1e-5
    # view 1's rows have no warp column, view 2's no y-term column
    Jw = Jg[..., -2:].reshape(V, -1, 2)
    assert not Jw[1].any() and not Jw[2, :, 1].any() and Jw[2, :, 0].any()
