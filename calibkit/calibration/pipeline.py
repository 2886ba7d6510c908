"""From corners to a calibrated model: centre search, linear initialisation,
robust LM refinement, outlier and image rejection, parameter uncertainty."""

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..boards import Board, board_points
from ..errors import CalibkitError
from ..errorstats import error_stats, robust_sigma
from ..lens import gauge, layout
from ..lens.model import CameraModel, image_rho, make_model
from ..poses import rvec_of
from . import refine
from .center import find_center, gross_views
from .modelerror import residual_split
from .trusted import DEFAULT_THRESHOLD_PX

# 2-dof chi-square at 99.99 %: a corner whose error exceeds sqrt(18.42) sigma is
# an outlier with probability 1e-4 under Gaussian noise
OUTLIER_SIGMAS = math.sqrt(18.42)
# ... and beyond this: below a quarter pixel, the tail of a detector's sub-pixel
# error is no gross error, and dropping it would only flatter the RMS
OUTLIER_FLOOR_PX = 0.25
HUBER_SIGMAS = 2.0
OUTLIER_WARN_FRACTION = 0.02
MIN_VIEWS = 3
# The centre fixes the optical axis: near it a ray's off-axis angle is rho / a0, so a centre
# uncertain by sigma px leaves the axis uncertain by sigma / a0 rad. Beyond a degree the
# central rays are off by more than a typical lens's whole distortion near the axis, and the
# polynomial and the poses are trading the centre between them.
CENTRE_WARN_DEG = 1.0


@dataclass
class Calibration:
    """What a calibration produced. Pixel arrays are (V, N, 2) over the views used,
    NaN where a corner was not observed; errors (V, N) are Euclidean, px."""

    model: CameraModel
    images: list
    rvecs: np.ndarray
    tvecs: np.ndarray
    warp_m: np.ndarray | None
    observed: np.ndarray
    predicted: np.ndarray
    inlier: np.ndarray
    outliers: list = field(default_factory=list)
    rejected: list = field(default_factory=list)
    sigma_px: float = float("nan")
    iterations: int = 0
    seconds: float = 0.0
    cov_intrinsics: np.ndarray | None = None  # (n, n) over a0, a2..aN, cx, cy, c, e (d = e)
    # per image of the session (set by calibration.session.calibrate): status, method
    # ("classic" | "sb" | "rectified"), corners_used, dropped, dropped_corners, reason
    detections: dict = field(default_factory=dict)
    order_selection: list | None = None  # the table --order auto chose from (calibration.order)
    # the rectified second pass (calibration.session.redetect_missed): searched, skipped, found, seconds
    second_pass: dict | None = None
    # calibration.modelerror.residual_split of the inliers: the residual's noise and systematic
    # (model error) parts, px; None without neighbouring inlier corners
    model_error: dict | None = None
    # (V, 2) which of the bow's two terms bend each view (residuals.view_basis): 0 where a partial
    # checkerboard view's column (row) numbers on the board are unknown; None: every view, both
    bow: np.ndarray | None = None
    # corners whose rays lie beyond the valid region of the model's polynomial (calibration.fieldfit
    # leaves them out: no field reaches past the radial profile the polynomial carries)
    beyond_valid: int = 0

    def warnings(self) -> list:
        """What a user should know before trusting the figures, in words.

        An image that repeats another (identical content) was used once. A centre whose
        sigma leaves the optical axis uncertain by more than CENTRE_WARN_DEG, or that moves
        with the order (--order auto's fits), is weakly held. More than
        OUTLIER_WARN_FRACTION of the corners rejected by the gate is model error when a
        higher order would keep them, bad corners when every order rejects the same ones
        (--order auto tells which); the inlier RMS hides either.
        A systematic residual (calibration.modelerror) above the trusted region's accuracy
        (calibration.trusted.DEFAULT_THRESHOLD_PX) is model error whatever the outlier count:
        the warning gives its size and, where calibration.session measured it at the highest
        order (highest_order_systematic_px), whether a higher order removes it."""
        st = self.stats()
        total = st["corners_used"] + st["outliers"]
        out = [f"{r['image']} is {r['reason'][len('duplicate: '):]}" for r in self.rejected
               if r["reason"].startswith("duplicate: ")]
        out += self._centre_warnings()
        if self.beyond_valid:
            m = self.model
            higher = ("calibrate with a higher --order (the polynomial carries the radial profile; the field only "
                      "bends it)" if m.order < max(layout.ORDERS) else "no order reaches them")
            out.append(f"{self.beyond_valid} corner(s) lie beyond the order-{m.order} polynomial's valid region "
                       f"({math.degrees(m.theta_max):.1f} deg off axis), where the model projects nothing, and were "
                       f"left out of the fit: {higher}")
        if total and st["outliers"] > OUTLIER_WARN_FRACTION * total:
            head = (f"{st['outliers']} of {total} corners ({100 * st['outliers'] / total:.1f}%) were rejected as "
                    f"outliers: the RMS over all corners is {st['rms_all_px']:.3f} px against {st['rms_px']:.3f} px "
                    "over inliers")
            out.append(head + self._outlier_cause())
        me = self.model_error
        if me is not None and me["systematic_px"] > DEFAULT_THRESHOLD_PX:
            top = me.get("highest_order_systematic_px")
            if top is not None and top > DEFAULT_THRESHOLD_PX:
                why = (f"at order {max(layout.ORDERS)} it is still {top:.2f} px, so no polynomial order removes it: "
                       "the lens is outside what the OCam model (radially symmetric about one centre) can "
                       "express, as a decentred catadioptric camera (a mirror off the camera's axis) is; "
                       f"calibrate with --field {field_advice(self.model.image_size, int(self.inlier.sum()))} "
                       "(a smooth sensor field "
                       "added to the OCam model) to follow it, and `calibkit crosscheck` fits models that can "
                       "(OpenCV's Mei with its decentring terms, mrcal's splined one) to the same corners")
            else:
                why = "a higher order may remove it (--order auto)"
            out.append(f"the model cannot follow this lens: neighbouring corners share {me['systematic_px']:.2f} px "
                       f"RMS of their residuals (model error; corner noise is {me['noise_px']:.2f} px), "
                       f"{me['tangential_px']:.2f} px tangential and {me['radial_px']:.2f} px radial, {why}; above "
                       f"the {DEFAULT_THRESHOLD_PX:g} px the trusted region stands for, so no direction is trusted "
                       "(calibration.trusted)")
        return out

    def _outlier_cause(self) -> str:
        order = self.model.order
        rows = [r for r in (self.order_selection or []) if "failed" not in r]
        top = (self.model_error or {}).get("highest_order_systematic_px")
        if top is not None and top > DEFAULT_THRESHOLD_PX:
            return "; the model error below, which no order removes, is their likely cause"
        if not rows:
            higher = f", which --order {order + 1} would keep" if order < max(layout.ORDERS) else ""
            if self.model.field_shape is not None:  # the field, not the polynomial, is what bends most
                nx, ny = self.model.field_shape
                higher = f", which a denser --field than {nx}x{ny} would keep"
            return (f"; above {100 * OUTLIER_WARN_FRACTION:.0f}% this is model error{higher}, or bad corners, which "
                    "every order rejects: --order auto tells which")
        chosen = next(r for r in rows if r["chosen"])
        shared = chosen.get("outliers_at_every_order", 0)
        span = f"every order from {rows[0]['order']} to {rows[-1]['order']}"
        if shared >= 0.9 * chosen["outliers"]:
            return f"; {span} rejects these same corners: they are bad corners (detection), not model error (outlier_list)"
        # the chosen order predicts held-out views best: a higher one would not keep them
        return (f"; --order auto chose order {order} by held-out error, so a higher order would not keep them: "
                f"{shared} are rejected at {span} (bad corners, outlier_list), the others lie near the gate, "
                "which follows each order's noise level")

    def _centre_warnings(self) -> list:
        out = []
        m = self.model
        a0 = float(layout.a0(m.params))
        sig = m.center_sigma
        advice = "more views, with the board near the image's edges and corners and tilted"
        if sig is not None and a0 > 0 and np.all(np.isfinite(sig)):
            deg = math.degrees(float(np.max(sig)) / a0)
            if deg > CENTRE_WARN_DEG:
                out.append(f"the distortion centre is weakly held: sigma ({sig[0]:.1f}, {sig[1]:.1f}) px, the optical "
                           f"axis uncertain by {deg:.1f} deg (> {CENTRE_WARN_DEG:g}); {advice} would fix it")
        rows = [r for r in (self.order_selection or []) if "failed" not in r and r.get("center_px")]
        if len(rows) > 1 and sig is not None:
            c = np.array([r["center_px"] for r in rows])
            move = float(np.max(np.linalg.norm(c - np.asarray(m.center), axis=1)))
            # beyond 3 sigma the orders disagree about the centre more than its noise allows
            if move > 3 * float(np.max(sig)) and math.degrees(move / a0) > CENTRE_WARN_DEG:
                out.append(f"the distortion centre moves with the order: up to {move:.1f} px between orders "
                           f"{rows[0]['order']} and {rows[-1]['order']} (its sigma {float(np.max(sig)):.1f} px); "
                           f"{advice} would fix it")
        return out

    @property
    def errors(self):
        return np.linalg.norm(self.predicted - self.observed, axis=-1)

    def stats(self) -> dict:
        """RMS, mean, median, worst Euclidean error over inlier corners, px;
        rms_all_px counts the outliers too."""
        st = error_stats(self.errors, self.inlier)
        return {"rms_px": st["rms_px"], "rms_all_px": st["rms_all_px"], "mean_px": st["mean_px"],
                "median_px": st["median_px"], "max_px": st["max_px"],
                "corners_used": st["n"], "outliers": len(self.outliers)}

    def per_image(self) -> list:
        """Per-image figures over inliers, worst first (mean error decides); method and
        dropped (corners the detection dropped) where `detections` knows the image, and for a
        partial checkerboard view (method "partial") its lattice (size, places, place_known)."""
        rows = []
        for i, name in enumerate(self.images):
            e = self.errors[i][self.inlier[i]]
            det = self.detections.get(name, {})
            rows.append({"image": name, "method": det.get("method"), "dropped": det.get("dropped", 0),
                         "n": int(e.size), "mean_px": float(np.mean(e)),
                         "std_px": float(np.std(e)), "rms_px": float(np.sqrt(np.mean(e * e))),
                         "max_px": float(np.max(e)),
                         "outliers": int(np.sum(~self.inlier[i] & np.isfinite(self.observed[i, :, 0])))})
            if "lattice" in det:
                rows[-1]["lattice"] = det["lattice"]
        return sorted(rows, key=lambda r: -r["mean_px"])


def field_advice(image_size, n_corners) -> str:
    """The --field shape the model-error warning suggests: as many coefficients across as the
    cross-check gives mrcal's splined model knots (lens.field.knots_across), and down the image
    enough for the same knot spacing (a cubic's nx coefficients span nx - 3 intervals), as that
    model's Ny is chosen."""
    from ..lens.field import knots_across
    w, h = image_size
    nx = knots_across(n_corners)
    return f"{nx}x{max(4, min(64, math.ceil((nx - 3) * h / w) + 3))}"


def _robust_sigma(r):
    """Per-coordinate noise sigma, px, from the median absolute residual (about 0: a
    reprojection residual's expectation is zero, so its median is not estimated)."""
    return robust_sigma(r, center=0.0)


def _check_diversity(rvecs, tvecs, images):
    """Refuse a set of views that all show the board from nearly the same pose."""
    from ..poses import matrix_of
    normals = np.array([matrix_of(r)[:, 2] for r in rvecs])
    spread_deg = np.degrees(np.arccos(np.clip(normals @ normals.mean(0) / np.linalg.norm(normals.mean(0)), -1, 1)))
    dist = np.linalg.norm(tvecs, axis=1)
    dirs = tvecs / dist[:, None]
    dir_spread = np.degrees(np.arccos(np.clip(dirs @ dirs.mean(0) / np.linalg.norm(dirs.mean(0)), -1, 1)))
    if spread_deg.max() < 3.0 and dir_spread.max() < 3.0 and np.ptp(dist) < 0.05 * dist.mean():
        raise CalibkitError(f"degenerate views: all {len(images)} show the board from nearly the same pose "
                            f"(tilts within {spread_deg.max():.1f} deg, directions within {dir_spread.max():.1f} deg); "
                            "move or tilt the board between photos")


def solve(corners, images, board: Board, image_size, order=4, warp=True, robust=True,
          provenance=None, log=None, bow=None) -> Calibration:
    """Calibrate an ocam`order` model from corners (V, N, 2) px (NaN = unobserved).

    images : V names.  warp : also estimate the board's bow (2 parameters).
    bow : (V, 2) or None: which of the bow's terms bend each view (residuals.view_basis).
    robust : Huber-weighted refinement, then reject corners beyond 4.3 sigma and
    images whose corners mostly fail. log : optional callable(str) for progress.
    """
    t0 = time.perf_counter()
    say = log or (lambda s: None)
    if order not in layout.ORDERS:
        raise CalibkitError(f"order {order} unsupported (2..6)")
    q = np.asarray(corners, dtype=np.float64)
    images = list(images)
    bow = None if bow is None or np.all(bow) else np.asarray(bow, np.float64)
    rejected = []
    if q.shape[0] < MIN_VIEWS:
        raise CalibkitError(f"only {q.shape[0]} usable view(s); calibration needs at least {MIN_VIEWS}")
    P = board_points(board)
    extent = np.ptp(P[:, :2], axis=0)  # the corner grid's span (AprilGrid: tags and gaps), m
    say("centre search and linear initialisation")
    x, rho_bracket, gross = _linear_start(P, q, image_size, order, images)
    ni = layout.n_intrinsics(order)
    iters = 0

    def lm(x, weights, free, q):
        nonlocal iters
        x, it = refine.solve(x, P, q, weights, order, free, extent, rho_bracket, bow=bow)
        iters += it
        return x

    say("Levenberg-Marquardt refinement")
    observed = np.isfinite(q[..., 0])
    # robust: a view the linear start found grossly wrong (a wrong detection: center.gross_views)
    # is left out until the Huber stage, so that it cannot bend the model the others give;
    # that stage and the outlier gate then judge it like any other view
    first = observed & ~gross[:, None] if robust else observed
    # rigid board first: the bow is a small correction, estimated from a converged start
    x = lm(x, first.astype(float), _free(x.size, False), q)
    free = _free(x.size, warp)
    if warp:
        x = lm(x, first.astype(float), free, q)
    inlier = observed
    if robust:
        for _ in range(3):
            res = _residuals(x, P, q, order, extent, rho_bracket, bow)
            e = np.linalg.norm(res, axis=-1)
            sigma = _robust_sigma(res[inlier])
            huber = np.where(e <= HUBER_SIGMAS * sigma, 1.0, HUBER_SIGMAS * sigma / np.maximum(e, 1e-12))
            x = lm(x, np.where(inlier, huber, 0.0), free, q)
        res = _residuals(x, P, q, order, extent, rho_bracket, bow)
        sigma = _robust_sigma(res[inlier])
        gate = max(OUTLIER_SIGMAS * sigma, OUTLIER_FLOOR_PX)
        inlier = inlier & (np.linalg.norm(res, axis=-1) <= gate)
        bad, reasons = _bad_images(inlier, observed, gate, sigma)
        if bad.size and q.shape[0] - bad.size >= MIN_VIEWS:
            rejected += [{"image": images[i], "reason": r} for i, r in zip(bad, reasons)]
            keep = np.setdiff1d(np.arange(q.shape[0]), bad)
            xi, poses, w = refine.unpack(x, order, q.shape[0])
            x = refine.pack(xi, poses[keep, :3], poses[keep, 3:], w)
            q, inlier, observed, images = q[keep], inlier[keep], observed[keep], [images[i] for i in keep]
            bow = None if bow is None else bow[keep]
            free = _free(x.size, warp)
        x = lm(x, inlier.astype(float), free, q)
    res = _residuals(x, P, q, order, extent, rho_bracket, bow)
    e = np.linalg.norm(res, axis=-1)
    outliers = outlier_list(e, observed & ~inlier, images)
    say(f"{iters} LM iterations; RMS {np.sqrt(np.nanmean(e[inlier] ** 2)):.3f} px over {int(inlier.sum())} corners"
        "; uncertainty")
    cov, sigma2 = refine.covariance(x, P, q, inlier.astype(float), order, free, extent, rho_bracket, bow)
    sd = np.sqrt(np.maximum(np.diag(cov)[:ni], 0.0))
    stdev = np.asarray(gauge.full_params(sd, order))
    xi, poses, w = refine.unpack(x, order, q.shape[0])
    params = np.asarray(gauge.full_params(xi, order))
    try:
        model = make_model(layout.lensmodel_name(order), params, image_size, stdev=stdev, provenance=provenance)
    except ValueError as err:
        raise CalibkitError(f"the refinement ended on an invalid lens ({err}); try a lower --order") from None
    return Calibration(model=model, images=images, rvecs=poses[:, :3], tvecs=poses[:, 3:],
                       warp_m=w if warp else None, observed=q, predicted=q + res,
                       inlier=inlier, outliers=outliers, rejected=rejected, sigma_px=math.sqrt(sigma2),
                       iterations=iters, seconds=time.perf_counter() - t0, cov_intrinsics=cov[:ni, :ni],
                       model_error=residual_split(model, q, q + res, inlier, board.cols), bow=bow)


def _linear_start(P, q, image_size, order, images):
    """The LM's start x (intrinsics with d = e, every view's pose, no bow) from the centre
    search and Scaramuzza's linear fit, the radius bracketing the exact root, px, and
    the views (V,) that fit grossly worse than the others (center.gross_views)."""
    found = find_center(P, q, image_size, order)
    if found is None:
        raise CalibkitError("the linear initialisation found no forward-looking solution: "
                            "check the board size and that the images show one board each")
    center, (poly, R, tvecs), _ = found
    gross = gross_views(P, q, center, (poly, R, tvecs))
    rvecs = np.array([rvec_of(r) for r in R])
    _check_diversity(rvecs, tvecs, images)
    rho_bracket = 1.05 * image_rho(np.concatenate([poly, center, [1.0, 0.0, 0.0]]), order, image_size)
    x = refine.pack(np.concatenate([poly, center, [1.0, 0.0]]), rvecs, tvecs, np.zeros(refine.N_WARP))
    return x, rho_bracket, gross


def outlier_list(e, rejected, images):
    """[{image, corner, error_px, reason}] of the corners the gate rejected ((V, N) mask)."""
    return [{"image": images[i], "corner": int(j), "error_px": float(e[i, j]),
             "reason": f"error {e[i, j]:.2f} px > {OUTLIER_SIGMAS:.1f} sigma and > {OUTLIER_FLOOR_PX} px"}
            for i, j in zip(*np.nonzero(rejected))]


def _bad_images(inlier, observed, gate, sigma):
    """Views whose corners mostly fail the outlier gate: a wrong detection, not noise."""
    frac = inlier.sum(1) / np.maximum(observed.sum(1), 1)
    bad = np.nonzero(frac < 0.5)[0]
    return bad, [f"{100 * (1 - frac[i]):.0f}% of its corners are outliers (error > {gate:.2f} px: "
                 f"{OUTLIER_SIGMAS:.1f} sigma, sigma = {sigma:.3f} px)" for i in bad]


def _free(n, warp):
    """Which of n unknowns the LM moves: all, or all but the board's bow."""
    return np.arange(n) < (n if warp else n - refine.N_WARP)


def _residuals(x, P, q, order, extent, rho_bracket, bow=None):
    """(V, N, 2) model - observed, px; NaN where unobserved."""
    return refine.project(x, P, extent, order, q.shape[0], rho_bracket, bow=bow) - q
