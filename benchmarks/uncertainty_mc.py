"""Monte Carlo check of the projection uncertainty: does the 1-sigma that
calibkit predicts from one calibration (calibration.uncertainty.projection_sigma,
the map in the report) match the actual error of the recovered model against
the truth over repeated noise draws?

Set-up: the truth is calibkit.synth.default_true_model() (an exact ocam4 190-degree
fisheye); draw k takes its corners from noisy_corners(truth, Board(9, 6, 0.04), 14,
0.1 px, seed=k) (with --fixed-poses: the poses of seed 0 every time, only the
noise redrawn) and calibrates with solve(..., warp=False). On a grid of pixels the
error is the truth's ray through the pixel projected by the recovered model,
minus the pixel; the prediction is projection_sigma over the same pixels.
Both are pooled over draws per region, as RMS: observed/predicted =
sqrt(sum |err|^2 / sum sigma^2). "covered" pixels lie inside the image of some
board (calibkit.crosscheck.covered_region); "centre" and "edge" split them at 45 deg off
axis; "extrapolated" is the rest of the image. The interval is a bootstrap over
draws (90 %).

Two ways to compare:

* fixed rays: the error as is. projection_sigma propagates the marginal
  covariance of the intrinsics with rays fixed in the camera frame: it
  predicts exactly this error (to first order), including the part that a
  small rotation of the camera frame would absorb.
* rotation fitted: first the rotation R that best aligns the truth's rays with
  the recovered model over the covered pixels (a frame rotation the board poses
  absorb in the fit, as mrcal's projection_uncertainty accounts for), then the
  error. Its prediction ("rotation-compensated sigma", computed here only)
  propagates the same covariance through the error left after that best
  rotation: J_res = J - K (Kc^T Kc)^-1 Kc^T Jc, where J is d(pixel)/d(intrinsics),
  K is d(pixel)/d(rotation), and Kc, Jc are their rows at the covered pixels.
  projection_sigma itself is compared with this error too, to show how far off
  it is for a user who aligns the camera by its own extrinsic calibration.

Results (`python benchmarks/uncertainty_mc.py`, 20 draws;
18 calibrated, see below; ~2 min on 2 cores), observed/predicted [bootstrap 90 % interval]:

    fixed rays, projection_sigma:       0.97 [0.87, 1.06] covered (centre 0.97, edge 0.97),
                                        0.95 [0.85, 1.05] extrapolated (beyond the boards)
    rotation fitted, compensated sigma: 1.01 [0.79, 1.23] covered (centre 1.10, edge 0.98)
    rotation fitted, projection_sigma:  0.65 [0.51, 0.79] covered (centre 0.56, edge 0.71)

With --fixed-poses (the geometry of seed 0, 20 noise draws): 0.90 [0.78, 1.02]
fixed rays; 0.88 [0.73, 1.05] rotation-compensated; 0.50 [0.41, 0.60] for
projection_sigma against the rotation-fitted error.

So projection_sigma predicts the error it is meant to predict (rays fixed in
the camera frame) to within the Monte Carlo's own spread (+-10-15 % with 20
draws), near the data and where it extrapolates alike. It is not the error a
user sees after re-estimating the camera's orientation: 55-70 % of the error
variance near the data (65-80 % at the centre) is a common rotation of the
camera frame, which the board poses absorb in the fit (the centre trades
against the poses' rotations); after the best rotation the actual error is
0.5-0.65 of projection_sigma (0.4-0.56 at the centre), and the
rotation-compensated sigma computed here predicts it (0.88-1.01). That is the
part mrcal's projection_uncertainty removes; the report's map is the fixed-ray
figure, conservative by 1.5-2.5x for such a user.

Failed draws: with seeds 2 and 8, solve() ends in a wrong minimum (fit RMS 13.0
and 5.6 px against the 0.14 px the noise gives; a0 204 and 398 against the
truth's 362; one image rejected each). Those are failures of the
initialisation on these synthetic geometries, not of the uncertainty; their
covariance describes the wrong minimum, so they are listed and excluded from
the ratios (a fit whose RMS exceeds 3x the noise's counts as failed).
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

REGIONS = ("covered", "centre", "edge", "extrapolated")
CENTRE_DEG = 45.0
FAILED_RMS = 3.0  # a fit whose RMS exceeds 3x the noise's (sqrt(2) sigma) did not find the truth's minimum


def jacobians(model, rays):
    """J (M, 2, n) = d pixel / d (optimised intrinsics) and K (M, 2, 3) = d pixel / d
    (camera-frame rotation vector at 0) of world2cam(rays), exact path."""
    from calibkit._jax import jax, jnp
    from calibkit.lens import gauge
    from calibkit.lens import ocam
    from tests.poses_jax import rotation_matrix
    order = model.order
    xi = jnp.asarray(gauge.reduced_params(model.params, order))
    v = jnp.asarray(rays)

    def by_xi(xi):
        return ocam.world2cam(gauge.full_params(xi, order), order, v, model.rho_max, model.theta_max)[0]

    def by_rot(r):
        return ocam.world2cam(jnp.asarray(model.params), order, v @ rotation_matrix(r).T, model.rho_max,
                              model.theta_max)[0]
    J = np.asarray(jax.jacfwd(by_xi)(xi))
    K = np.asarray(jax.jacfwd(by_rot)(jnp.zeros(3)))
    return J, K


def fit_rotation(model, rays, q, mask, iters=3):
    """Rotation vector r minimising sum |world2cam(R(r) rays) - q|^2 over mask
    (Gauss-Newton), and the error (M, 2) after it."""
    from calibkit.poses import matrix_of
    r = np.zeros(3)
    for _ in range(iters):
        v = rays @ matrix_of(r).T
        e = model.world2cam(v, exact=True) - q
        _, K = jacobians(model, v[mask])
        Kc = K.reshape(-1, 3)
        ok = np.isfinite(e[mask].ravel())
        r = r - np.linalg.lstsq(Kc[ok], e[mask].ravel()[ok], rcond=None)[0]
    return r, model.world2cam(rays @ matrix_of(r).T, exact=True) - q


def compensated_sigma(J, K, C, mask):
    """(M,) 1-sigma of the error left after the best rotation over mask, to first order."""
    mask = mask & np.all(np.isfinite(J), axis=(1, 2)) & np.all(np.isfinite(K), axis=(1, 2))
    Jc = J[mask].reshape(-1, J.shape[2])
    Kc = K[mask].reshape(-1, 3)
    A = np.linalg.lstsq(Kc, Jc, rcond=None)[0]  # (3, n): the rotation that follows a change of intrinsics
    Jr = J - np.einsum("mij,jk->mik", K, A)
    return np.sqrt(np.einsum("mij,jk,mik->m", Jr, C, Jr))


def ratio(obs, pred, idx=None):
    """sqrt(sum obs / sum pred) over the draws idx (all by default)."""
    obs, pred = np.asarray(obs), np.asarray(pred)
    if idx is not None:
        obs, pred = obs[idx], pred[idx]
    return float(np.sqrt(obs.sum() / pred.sum())) if pred.sum() > 0 else float("nan")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--views", type=int, default=14)
    ap.add_argument("--noise", type=float, default=0.1, help="px per coordinate")
    ap.add_argument("--fixed-poses", action="store_true", help="the poses of seed 0 every draw; only noise redrawn")
    a = ap.parse_args(argv)

    from calibkit.boards import Board
    from calibkit.calibration import solve
    from calibkit.errors import CalibkitError
    from calibkit.calibration.uncertainty import projection_sigma
    from calibkit.crosscheck import covered_region
    from calibkit.report import cell_centre_grid
    from calibkit.synth import default_true_model, noisy_corners

    truth = default_true_model()
    board = Board(9, 6, 0.04)
    gx, gy = cell_centre_grid(truth.image_size, (86, 65))
    X, Y = np.meshgrid(gx, gy)
    G = np.column_stack([X.ravel(), Y.ravel()])
    v_true = truth.cam2world(G)
    theta = np.degrees(np.arccos(np.clip(v_true[:, 2], -1, 1)))
    names = [f"v{i}" for i in range(a.views)]
    q0 = noisy_corners(truth, board, a.views, 0.0, seed=0)[0] if a.fixed_poses else None
    # per draw, per region: sums of |err|^2 and sigma^2 for the three comparisons
    keys = ("fixed", "rot_comp", "rot_marg")
    sums = {k: {r: ([], []) for r in REGIONS} for k in keys}
    counts = {r: [] for r in REGIONS}
    failed = []
    t0 = time.perf_counter()
    print(f"truth {truth.lensmodel} {truth.fov_deg:.0f} deg; {a.views} views of a 9x6 board; noise {a.noise} px; "
          f"{'fixed poses (seed 0)' if a.fixed_poses else 'poses and noise from seed k'}; {a.draws} draws; "
          f"{len(G)} grid pixels", flush=True)
    for k in range(a.draws):
        if a.fixed_poses:
            q = q0 + np.random.default_rng(1000 + k).normal(0.0, a.noise, q0.shape)
        else:
            q = noisy_corners(truth, board, a.views, a.noise, seed=k)[0]
        try:
            cal = solve(q, names, board, truth.image_size, order=4, warp=False)
        except CalibkitError as e:
            failed.append((k, f"solve refused: {e}"))
            print(f"draw {k + 1:2d}/{a.draws}  FAILED: {e}; excluded", flush=True)
            continue
        m, C = cal.model, cal.cov_intrinsics
        rms = cal.stats()["rms_px"]
        if rms > FAILED_RMS * a.noise * np.sqrt(2):
            # a wrong local minimum: its covariance describes that minimum, not the error to the truth
            failed.append((k, f"fit RMS {rms:.2f} px (expected ~{a.noise * np.sqrt(2):.2f}), a0 {m.params[0]:.1f} "
                              f"(truth {truth.params[0]:.1f}), {len(cal.rejected)} image(s) rejected"))
            print(f"draw {k + 1:2d}/{a.draws}  FAILED: {failed[-1][1]}: the solver ended in a wrong minimum; "
                  "excluded", flush=True)
            continue
        cov = covered_region(cal, gx, gy).ravel()
        ok = np.all(np.isfinite(v_true), axis=1) & np.all(np.isfinite(m.world2cam(v_true, exact=True)), axis=1)
        region = {"covered": cov & ok, "centre": cov & ok & (theta < CENTRE_DEG),
                  "edge": cov & ok & (theta >= CENTRE_DEG), "extrapolated": ~cov & ok}
        err = np.sum((m.world2cam(v_true, exact=True) - G) ** 2, axis=1)
        rays_hat = m.cam2world(G)
        sig = np.full(len(G), np.nan)
        fin = np.all(np.isfinite(rays_hat), axis=1)
        sig[fin] = projection_sigma(m, C, rays_hat[fin])
        # the Jacobians at the model's rays, as projection_sigma takes them (K for the rotation)
        J = np.full((len(G), 2, C.shape[0]), np.nan)
        K = np.full((len(G), 2, 3), np.nan)
        J[fin], K[fin] = jacobians(m, rays_hat[fin])
        sig_check = np.sqrt(np.einsum("mij,jk,mik->m", J, C, J))
        assert np.allclose(sig_check[fin], sig[fin], rtol=1e-6, equal_nan=True), "J differs from projection_sigma's"
        r_fit, e_rot = fit_rotation(m, v_true, G, region["covered"])
        err_rot = np.sum(e_rot ** 2, axis=1)
        sig_comp = compensated_sigma(J, K, C, region["covered"])
        for name, mask in region.items():
            counts[name].append(int(mask.sum()))
            for key, o, p in (("fixed", err, sig ** 2), ("rot_comp", err_rot, sig_comp ** 2),
                              ("rot_marg", err_rot, sig ** 2)):
                sums[key][name][0].append(float(np.nansum(o[mask])))
                sums[key][name][1].append(float(np.nansum(p[mask])))
        c = region["covered"]
        print(f"draw {k + 1:2d}/{a.draws}  fit RMS {cal.stats()['rms_px']:.3f} px  covered {100 * c.mean():.0f}%  "
              f"| fixed rays: error {np.sqrt(np.mean(err[c])):.3f} vs sigma {np.sqrt(np.mean(sig[c] ** 2)):.3f} px"
              f"  | rotation {np.degrees(np.linalg.norm(r_fit)) * 3600:5.1f}\" fitted: error "
              f"{np.sqrt(np.mean(err_rot[c])):.3f} vs compensated sigma {np.sqrt(np.mean(sig_comp[c] ** 2)):.3f} px"
              f"  ({time.perf_counter() - t0:.0f} s)", flush=True)

    n_ok = len(counts["covered"])
    if failed:
        print(f"\n{len(failed)} of {a.draws} draws FAILED to calibrate and are excluded from the ratios:")
        for k, why in failed:
            print(f"  seed {k}: {why}")
    if n_ok == 0:
        print("no draw calibrated: nothing to compare")
        return 1
    rng = np.random.default_rng(0)
    boots = [rng.integers(0, n_ok, n_ok) for _ in range(2000)]
    print()
    print("observed/predicted = RMS of the actual error / RMS of the predicted 1-sigma over the region's pixels,")
    print(f"pooled over the {n_ok} calibrated draws; [bootstrap 90% interval over draws]")
    labels = {"fixed": "fixed rays,      projection_sigma  ",
              "rot_comp": "rotation fitted, compensated sigma",
              "rot_marg": "rotation fitted, projection_sigma "}
    for key in keys:
        for region in REGIONS:
            if key != "fixed" and region == "extrapolated":
                continue  # the rotation is fitted over the covered region; beyond it see the fixed-ray line
            o, p = sums[key][region]
            n = np.asarray(counts[region])
            r = ratio(o, p)
            lo, hi = np.percentile([ratio(o, p, b) for b in boots], [5, 95])
            print(f"  {labels[key]}  {region:12s}: observed/predicted = {r:.2f}  [{lo:.2f}, {hi:.2f}]"
                  f"   (error RMS {np.sqrt(np.sum(o) / n.sum()):.4f} px, predicted {np.sqrt(np.sum(p) / n.sum()):.4f} px)")
    print(f"\n{a.draws} draws in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
