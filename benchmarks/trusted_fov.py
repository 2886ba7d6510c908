"""The trusted field of view (calibkit.lens.trusted, calibration.trusted): what it is on real
sessions, and on synthetic ones with a known lens, whether the model is accurate inside it
and not outside (what justifies the 1 px threshold and the coverage rule).

1. Real sessions (../shared/sessions/*; skipped when absent): each is calibrated as
   `calibkit calibrate` does (the corner cache makes later runs fast) and the table gives the
   field of view the corners reached, the trusted one (twice the largest trusted off-axis
   angle), the cone trusted in every direction, the blind centre (catadioptric lenses), and the
   extrapolated limit (the polynomial's valid region to the image corners: what `calibkit info`
   printed as "field of view" before). Beside it the time to compute the region (numpy,
   analytic Jacobian) against the report's uncertainty map (jax, `report.uncertainty`, a
   64 x 48 grid) on the same calibration: the peer.
2. Ground truth. (a) the bundled rendered session sessions/synth-fisheye (14 views through
   default_true_model, detected from the images); (b) corners only, the same lens, 10 views
   whose corners all lie within 65 deg of the axis, N(0, 0.3 px) noise, seed 7 (an
   under-covered calibration: the rim is extrapolated). For every pixel of a 4 px grid in the
   image: the truth's ray through it, projected by the calibrated model (exact world2cam);
   the error is the distance to the pixel, px ("fixed rays": the quantity the projection
   uncertainty predicts, benchmarks/uncertainty_mc.py). Pooled inside the trusted region and
   outside it by how far beyond the region's edge (in off-axis angle, the sector's limit):
   RMS and worst error, RMS predicted 1 sigma, and their ratio.

    PYTHONPATH=. .venv/bin/python benchmarks/trusted_fov.py [--sessions DIR] [--no-real]
"""

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BANDS_DEG = [(0.0, 5.0), (5.0, 10.0), (10.0, 20.0), (20.0, 180.0)]


def real_sessions(folder):
    from calibkit.calibration.session import calibrate
    from calibkit.session_folder import read_session
    from calibkit.calibration.trusted import calibration_region, coverage_limits
    from calibkit.report.uncertainty import cell_centre_grid
    from tests.uncertainty_jax import projection_sigma as jax_sigma

    def jax_map(cal):  # the report's 64 x 48 map computed with jax's jacfwd, as the report did before
        gx, gy = cell_centre_grid(cal.model.image_size)
        X, Y = np.meshgrid(gx, gy)
        rays = cal.model.cam2world(np.column_stack([X.ravel(), Y.ravel()]))
        ok = np.all(np.isfinite(rays), axis=1)
        return jax_sigma(cal.model, np.asarray(cal.cov_intrinsics), rays[ok])
    rows = []
    for d in sorted(p for p in Path(folder).iterdir() if (p / "session.toml").is_file()):
        cal = calibrate(d, progress=False)
        m, r = cal.model, cal.model.trusted
        cols = read_session(d).board.cols
        t0 = time.perf_counter()
        calibration_region(cal, cols)
        t_np = time.perf_counter() - t0
        jax_map(cal)  # compile once: the peer's steady state
        t0 = time.perf_counter()
        jax_map(cal)
        t_jax = time.perf_counter() - t0
        _, cov_hi = coverage_limits(m, cal.observed, cal.inlier & np.isfinite(cal.observed[..., 0]), r.margin_rad,
                                    r.n_sectors)
        by_sigma = int(np.sum(np.isfinite(cov_hi) & ~(r.theta_hi >= cov_hi - 1e-12)))
        rows.append((d.name, len(cal.images), cal.stats()["rms_px"], m.provenance["observed_fov_deg"], r.fov_deg,
                     r.cone_deg, r.blind_theta_deg, m.fov_deg, math.degrees(r.margin_rad), by_sigma, t_np, t_jax))
    print("real sessions: fields of view, deg (trusted = 2 x largest trusted off-axis angle; cone = trusted in "
          "every direction; blind = smallest trusted angle; extrapolated = the polynomial's limit in the image)")
    print(f"{'session':15s} {'views':>5s} {'rms px':>7s} {'corners':>8s} {'trusted':>8s} {'cone':>6s} "
          f"{'blind':>6s} {'extrap.':>8s} {'margin':>7s} {'by sig':>6s} {'region s':>9s} {'jax map s':>9s} {'ratio':>6s}")
    for n, v, rms, obs, tr, cone, blind, ex, mg, bs, tn, tj in rows:
        print(f"{n:15s} {v:5d} {rms:7.3f} {obs:8.1f} {tr:8.1f} {cone:6.1f} {blind:6.1f} {ex:8.1f} {mg:7.2f} {bs:6d} "
              f"{tn:9.3f} {tj:9.3f} {tj / tn:6.1f}")
    print("(margin: how far past the corners the region reaches, deg; by sig: sectors of 36 the uncertainty "
          "threshold cut short of the corners' coverage; region s: calibration.trusted in numpy; jax map s: the "
          "report's 64 x 48 uncertainty map by jax's jacfwd (tests/uncertainty_jax.py), compiled, the peer; "
          "ratio = jax / region)")
    print()


def accuracy(label, cal, truth, cols):
    """The error-vs-truth table of one calibration, inside and outside its region."""
    from scipy.spatial.transform import Rotation
    from calibkit.calibration.trusted import calibration_region, projection_sigma, rotation_compensated_sigma
    from calibkit.lens import ocam_np, trusted
    m = cal.model
    r = m.trusted if m.trusted is not None else calibration_region(cal, cols)
    w, h = m.image_size
    xs, ys = np.arange(0, w, 4.0), np.arange(0, h, 4.0)
    q = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    v, ok = ocam_np.cam2world(truth.params, truth.order, q, truth.rho_max)
    q, v = q[ok], v[ok]
    # the rotation a pose estimated with the model absorbs: truth's rays onto the model's at the corners
    qc = cal.observed[cal.inlier]
    vm, okm = ocam_np.cam2world(m.params, m.order, qc, m.rho_max)
    vt, okt = ocam_np.cam2world(truth.params, truth.order, qc, truth.rho_max)
    R, _ = Rotation.align_vectors(vm[okm & okt], vt[okm & okt])
    covered = vm[okm]
    out = {}
    for name, rays in (("aligned", R.apply(v)), ("fixed", v)):
        p, ok = ocam_np.world2cam(m.params, m.order, rays, m.rho_max, m.theta_max)
        out[name] = (ok, np.where(ok, np.linalg.norm(np.nan_to_num(p) - q, axis=1), np.nan), p)
    ok = out["aligned"][0] & out["fixed"][0]
    q, v = q[ok], v[ok]
    ea, ef, p = out["aligned"][1][ok], out["fixed"][1][ok], out["fixed"][2][ok]
    sa = rotation_compensated_sigma(m, cal.cov_intrinsics, R.apply(v), covered)
    sf = projection_sigma(m, cal.cov_intrinsics, v)
    inside = trusted.trusted_pixels(r, v, p, m.image_size)
    th, phi = trusted.ray_angles(v)
    hi = r.theta_hi[trusted.sector_of(phi, r.n_sectors)]
    lo = r.theta_lo[trusted.sector_of(phi, r.n_sectors)]
    beyond = np.degrees(th - np.nan_to_num(hi, nan=0.0))
    print(f"{label}: trusted {r.fov_deg:.1f} deg (cone {r.cone_deg:.1f}), corners reached "
          f"{m.provenance.get('observed_fov_deg', float('nan')):.1f}, extrapolated {m.fov_deg:.1f}; "
          f"noise sigma {cal.sigma_px:.3f} px, rms {cal.stats()['rms_px']:.3f} px")
    print(f"  {'':30s} {'':>7s} {'after the best rotation':^44s} {'rays fixed':^17s}")
    print(f"  {'region':30s} {'pixels':>7s} {'rms err':>8s} {'p95 err':>8s} {'max err':>8s} {'rms 1sig':>8s} {'err/sig':>8s}"
          f" {'rms err':>8s} {'rms 1sig':>8s}")

    def row(name, sel):
        if not sel.any():
            print(f"  {name:30s} {0:7d}")
            return
        rms = lambda x: float(np.sqrt(np.mean(x[sel] ** 2)))  # noqa: E731
        print(f"  {name:30s} {int(sel.sum()):7d} {rms(ea):8.3f} {np.percentile(ea[sel], 95):8.3f} "
              f"{ea[sel].max():8.3f} {rms(sa):8.3f} "
              f"{rms(ea) / rms(sa):8.2f} {rms(ef):8.3f} {rms(sf):8.3f}")
    row("inside the trusted region", inside)
    for a, b in BANDS_DEG:
        row(f"outside, {a:g}-{b:g} deg beyond" if b < 180 else f"outside, > {a:g} deg beyond",
            ~inside & (beyond > a) & (beyond <= b))
    with np.errstate(invalid="ignore"):
        row("outside, nearer the axis", ~inside & (th < lo))
    row("outside, other (image edge)", ~inside & (beyond <= 0) & ~(th < np.nan_to_num(lo, nan=-1)))
    print()


def synthetic_rendered():
    from calibkit.session_folder import read_session
    from calibkit.calibration.session import calibrate
    from calibkit.lens.files import load_model
    d = ROOT / "sessions" / "synth-fisheye"
    cal = calibrate(d, progress=False)
    accuracy("synthetic, rendered (sessions/synth-fisheye, 14 views, detected)", cal,
             load_model(d / "truth_model.json"), read_session(d).board.cols)


def equisolid_ocam6(f=350.0):
    """A truth that is no ocam4: the equisolid fisheye rho = 2 f sin(theta / 2) (f px) fitted by
    ocam6 out to the farthest corner of default_true_model's image (its centre and affine)."""
    from calibkit.lens.model import make_model
    from calibkit.synth import default_true_model
    base = default_true_model()
    rho = np.linspace(1.0, 660.0, 2000)
    theta = 2 * np.arcsin(np.clip(rho / (2 * f), 0, 1))
    g = rho / np.tan(theta)
    X = np.stack([np.ones_like(rho)] + [rho ** k for k in range(2, 7)], 1)
    scale = np.array([1.0] + [660.0 ** -k for k in range(2, 7)])
    a = np.linalg.lstsq(X * scale, g, rcond=None)[0] * scale
    return make_model("ocam6", np.concatenate([a, base.params[4:]]), base.image_size)


def synthetic_undercovered(truth, label, max_theta_deg=65.0, views=10, noise_px=0.3, seed=7):
    """Corners of `views` views whose corners all lie within max_theta_deg of the axis, noise
    N(0, noise_px^2), calibrated ocam4 (pipeline.solve), against `truth`."""
    from calibkit.boards import Board, board_points
    from calibkit.calibration.pipeline import solve
    from calibkit.calibration.session import observed_theta_max
    from calibkit.lens import ocam_np
    from calibkit.poses import matrix_of
    from calibkit.synth.session import random_poses
    board = Board(9, 6, 0.04)
    rng = np.random.default_rng(seed)
    P = board_points(board)
    kept = []
    for rv, t in random_poses(truth, board, 120, rng, distance=(0.25, 0.8)):
        pc = P @ matrix_of(rv).T + t
        th = np.arctan2(np.hypot(pc[:, 0], pc[:, 1]), pc[:, 2])
        if th.max() <= math.radians(max_theta_deg):
            kept.append(ocam_np.world2cam(truth.params, truth.order, pc, truth.rho_max, truth.theta_max)[0])
        if len(kept) == views:
            break
    q = np.stack(kept) + rng.normal(0.0, noise_px, (len(kept), P.shape[0], 2))
    cal = solve(q, [f"v{i}" for i in range(len(kept))], board, truth.image_size, order=4)
    cal.model = cal.model.with_provenance(observed_fov_deg=math.degrees(2 * observed_theta_max(cal)))
    accuracy(f"synthetic, {label}, ocam4 fitted to corners only, {len(kept)} views within {max_theta_deg:g} deg, "
             f"{noise_px:g} px noise, seed {seed}", cal, truth, board.cols)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", default=str(ROOT.parent / "shared" / "sessions"))
    ap.add_argument("--no-real", action="store_true")
    a = ap.parse_args(argv)
    if not a.no_real:
        if Path(a.sessions).is_dir():
            real_sessions(a.sessions)
        else:
            print(f"real sessions skipped: {a.sessions} is absent\n")
    from calibkit.synth import default_true_model
    synthetic_rendered()
    synthetic_undercovered(default_true_model(), "truth default_true_model (an ocam4)")
    synthetic_undercovered(equisolid_ocam6(), "truth equisolid f = 350 px as ocam6 (no ocam4)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
