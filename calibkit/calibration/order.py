"""Choosing the polynomial order by error on held-out views (``--order auto``).

For each candidate order the views are split into seeded folds. Each fold is
held out in turn: the intrinsics and the board's bow are fitted on the other
views, then each held-out view gets only its pose fitted (intrinsics fixed),
and its error over every observed corner, outliers included, is what counts. A
higher order that fits the training views better but predicts new views worse
is overfitting; one that predicts them better was needed (a lens the lower
polynomial cannot follow shows as outliers the gate would otherwise reject).

The chosen order is the lowest whose held-out RMS is within ``TOLERANCE`` of
the best: a gain smaller than that is not worth the extra parameters.
"""

import numpy as np

from ..errors import CalibkitError
from ..errorstats import error_stats
from ..lens import gauge, layout
from . import refine
from .pipeline import MIN_VIEWS, solve

ORDERS = (2, 3, 4, 5, 6)
FOLDS = 3
TOLERANCE = 0.01  # 1 % of held-out RMS


def _folds(n_views, k, seed):
    """k disjoint lists of view indices covering range(n_views), seeded."""
    perm = np.random.default_rng(seed).permutation(n_views)
    return [np.sort(perm[i::k]) for i in range(k)]


def heldout_errors(train, q_test, P, board, rvecs0, tvecs0, bow=None):
    """(V_test, N) pixel errors of held-out views under a training calibration.

    Each held-out pose starts from (rvecs0, tvecs0) (V_test, 3) and is refined with
    the intrinsics and the bow fixed; NaN where a corner is unobserved. bow : (V_test, 2)
    the bow's terms that bend each held-out view (residuals.view_basis), None: both."""
    m = train.model
    order = m.order
    xi = gauge.reduced_params(m.params, order)
    warp = np.zeros(refine.N_WARP) if train.warp_m is None else np.asarray(train.warp_m)
    x0 = refine.pack(xi, rvecs0, tvecs0, warp)
    free = np.zeros(x0.size, bool)
    ni = layout.n_intrinsics(order)
    free[ni:ni + 6 * len(q_test)] = True
    extent = np.ptp(P[:, :2], axis=0)  # the corner grid's span (AprilGrid: tags and gaps), m
    rho_bracket = 1.05 * m.rho_max
    observed = np.isfinite(q_test[..., 0]).astype(float)
    x, _ = refine.solve(x0, P, q_test, observed, order, free, extent, rho_bracket, bow=bow)
    pred = refine.project(x, P, extent, order, len(q_test), rho_bracket, bow=bow)
    return np.linalg.norm(pred - q_test, axis=-1)


def select_order(q, images, board, image_size, *, orders=ORDERS, folds=FOLDS, seed=0, warp=True, robust=True,
                 provenance=None, log=None, bow=None):
    """Calibrate at each order, score it on held-out views, pick one.

    q : (V, N, 2) corners px (NaN = unobserved); bow : (V, 2) or None, as for `pipeline.solve`.
    Returns (chosen order, the calibration at that order on all views, table rows: order,
    params, rms_px and rms_all_px in-sample, heldout_rms_px, heldout_median_px, chosen)."""
    from ..boards import board_points
    say = log or (lambda s: None)
    q = np.asarray(q, np.float64)
    if q.shape[0] < MIN_VIEWS + 1:
        raise CalibkitError(f"--order auto needs at least {MIN_VIEWS + 1} views to hold some out; "
                            f"{q.shape[0]} found")
    k = min(folds, q.shape[0] // MIN_VIEWS) if q.shape[0] >= 2 * MIN_VIEWS else 2
    P = board_points(board)
    bow = np.ones((q.shape[0], 2)) if bow is None else np.asarray(bow, np.float64)
    rows, fits = [], {}
    for order in orders:
        say(f"order {order}: calibrating on all {q.shape[0]} views, then {k} folds held out")
        try:
            full = solve(q, images, board, image_size, order=order, warp=warp, robust=robust,
                         provenance=provenance, bow=bow)
        except CalibkitError as e:
            rows.append({"order": order, "params": layout.n_params(order), "failed": str(e)})
            continue
        idx = {name: i for i, name in enumerate(full.images)}
        errs = []
        for test in _folds(q.shape[0], k, seed):
            train_ids = np.setdiff1d(np.arange(q.shape[0]), test)
            test = [i for i in test if images[i] in idx]  # views the full fit kept
            if not test:
                continue
            try:
                train = solve(q[train_ids], [images[i] for i in train_ids], board, image_size, order=order,
                              warp=warp, robust=robust, bow=bow[train_ids])
            except CalibkitError:
                errs.append(np.full((len(test), q.shape[1]), np.inf))
                continue
            j = [idx[images[i]] for i in test]
            errs.append(heldout_errors(train, q[test], P, board, full.rvecs[j], full.tvecs[j], bow[test]))
        st_in = full.stats()
        held = error_stats(np.concatenate([e.ravel() for e in errs])) if errs else error_stats([])
        fits[order] = full
        rows.append({"order": order, "params": layout.n_params(order), "rms_px": st_in["rms_px"],
                     "rms_all_px": st_in["rms_all_px"], "outliers": st_in["outliers"],
                     "heldout_rms_px": held["rms_all_px"], "heldout_median_px": held["median_px"],
                     "center_px": [float(v) for v in full.model.center]})
    scored = [r for r in rows if "failed" not in r and np.isfinite(r["heldout_rms_px"])]
    if not scored:
        raise CalibkitError("no order could be calibrated and scored on held-out views")
    best = min(r["heldout_rms_px"] for r in scored)
    chosen = min(r["order"] for r in scored if r["heldout_rms_px"] <= best * (1 + TOLERANCE))
    # the corners every fitted order rejects: bad corners, which no order can keep
    every = set.intersection(*({(o["image"], o["corner"]) for o in f.outliers} for f in fits.values()))
    for r in rows:
        r["chosen"] = r["order"] == chosen
        if r["order"] in fits:
            r["outliers_at_every_order"] = sum((o["image"], o["corner"]) in every for o in fits[r["order"]].outliers)
    return chosen, fits[chosen], rows
