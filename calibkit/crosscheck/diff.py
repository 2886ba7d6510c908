"""The projection difference between two lens models, and the region the corners cover.

:func:`projection_diff` ("A vs B"), as mrcal-show-projection-diff does: a grid of
pixels q is unprojected by A; the rotation R (p_B = R p_A) minimising
sum |B(R A^-1(q)) - q|^2 over the well-covered grid pixels is fitted by least
squares; the map is |B(R A^-1(q)) - q| over the whole grid, px, NaN where either
model cannot unproject or project. :func:`projection_diff_px` is the same
difference at given pixels with no rotation (the identity): what a user of either
model in the same camera frame sees.

:func:`covered_region`: the union over views of the convex hull of each view's
inlier corners, the region the corners constrain; beyond it every model extrapolates.

Verdict threshold (:func:`default_threshold`): max(0.2 px, sigma_px), sigma_px being
calibkit's per-coordinate corner noise. Two models closer than one corner's noise
cannot be told apart by these corners; below 0.2 px a difference matters for few uses.
"agrees" = within the threshold over >= 90% of the covered region, "mostly agrees"
>= 50%, else "disagrees".

Pixels: x = column, y = row, 0-based, integer = pixel centre; grids (W',) along x,
(H',) along y, maps (H', W').
"""

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .peer import ocam_callables, safe_call, unit

GRID = (40, 30)
THRESHOLD_FLOOR_PX = 0.2


@dataclass
class ProjectionDiff:
    """One "A vs B" difference over a grid: diff_px and covered (H', W'); rotation_rad the
    fitted R (p_B = R p_A) as an axis-angle vector; the summary over the covered region."""

    name: str
    grid_x: np.ndarray
    grid_y: np.ndarray
    diff_px: np.ndarray
    covered: np.ndarray
    rotation_rad: np.ndarray
    threshold_px: float
    agree_fraction: float
    median_px: float
    p95_px: float
    verdict: str


def covered_region(cal, grid_x, grid_y) -> np.ndarray:
    """(H', W') bool: grid pixels inside the convex hull of at least one view's inlier corners.

    The hull of a view's corners is the image of the board's corner grid (its outer
    half square excluded); the union over views is the region the corners constrain.
    Beyond it every model is extrapolated. Rasterised at pixel resolution; grid pixels
    outside the image take the nearest image pixel's value.
    """
    import cv2
    w, h = cal.model.image_size
    mask = np.zeros((h, w), np.uint8)
    for qv, inl in zip(cal.observed, cal.inlier):
        pts = qv[inl & np.isfinite(qv[:, 0])]
        if len(pts) >= 3:
            hull = cv2.convexHull(np.round(pts * 16).astype(np.int32).reshape(-1, 1, 2))
            cv2.fillConvexPoly(mask, hull, 1, lineType=cv2.LINE_8, shift=4)
    gx = np.clip(np.round(np.asarray(grid_x)).astype(int), 0, w - 1)
    gy = np.clip(np.round(np.asarray(grid_y)).astype(int), 0, h - 1)
    return mask[np.ix_(gy, gx)].astype(bool)


def corner_to_corner_grid(image_size, grid=GRID):
    """(grid_x (W',), grid_y (H',)): a regular grid from the first to the last pixel centre, so the
    image's edges are sampled (calibration.uncertainty.cell_centre_grid samples cell centres)."""
    w, h = image_size
    return np.linspace(0.0, w - 1.0, int(grid[0])), np.linspace(0.0, h - 1.0, int(grid[1]))


def _moved(project_b, rays_a, rvec):
    """(N, 2) px: B's projection of A's rays (N, 3) turned by rvec (p_B = R p_A); NaN rows
    where a ray is NaN or B cannot project it."""
    R = Rotation.from_rotvec(rvec).as_matrix()
    return safe_call(project_b, rays_a @ R.T, 2)


def projection_diff_px(model, reference, q) -> np.ndarray:
    """(N,) px between two CameraModels at pixels q (N, 2): the reference's rays through q,
    projected by `model` (exact path), no rotation fitted (:func:`projection_diff`'s
    difference with R the identity). NaN where either model cannot."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 2)
    project, _ = ocam_callables(model, exact=True)
    _, unproject = ocam_callables(reference)
    return np.linalg.norm(_moved(project, safe_call(unproject, q, 3), np.zeros(3)) - q, axis=1)


def _best_rotation(project_b, unproject_b, va, q, sel):
    """The rotation vector minimising sum |B(R va) - q|^2 over the rows sel, by scipy's least
    squares started from the rotation that best aligns A's rays va with B's rays through q."""
    from scipy.optimize import least_squares
    rvec = np.zeros(3)
    vb = safe_call(unproject_b, q[sel], 3)
    both = np.all(np.isfinite(vb), axis=1)
    if both.sum() >= 3:
        # R minimising sum |R a - b|^2, a A's rays and b B's rays: align_vectors(b, a)
        R, _ = Rotation.align_vectors(unit(vb[both]), unit(va[sel][both]))
        rvec = R.as_rotvec()

    def resid(r):
        d = _moved(project_b, va[sel], r) - q[sel]
        return np.where(np.isfinite(d), d, 10.0).ravel()  # a ray that leaves B's field costs 10 px

    return least_squares(resid, rvec, method="lm", x_scale=1e-3, xtol=1e-12, ftol=1e-12).x


def projection_diff(name, project_a, unproject_a, project_b, unproject_b, image_size, covered,
                    grid=GRID, threshold_px=None) -> ProjectionDiff:
    """The pixel difference between models A and B over a grid, after the best rotation.

    Grid pixels q are unprojected by A to rays v; the rotation R (p_B = R p_A, axis-angle)
    minimising sum |project_b(R v) - q|^2 over the covered grid pixels is fitted by
    scipy's least squares (started from the rotation that best aligns A's rays with B's
    rays through the same pixels); diff_px = |project_b(R v) - q|, NaN where either model
    cannot unproject or project. covered : (H', W') bool, or a callable(grid_x, grid_y).
    threshold_px : the verdict's tolerance (default THRESHOLD_FLOOR_PX). Covered pixels
    where either model gives NaN count as not agreeing.
    """
    gx, gy = corner_to_corner_grid(image_size, grid)
    cov = covered(gx, gy) if callable(covered) else np.asarray(covered, bool)
    if cov.shape != (len(gy), len(gx)):
        raise ValueError(f"covered mask has shape {cov.shape}, grid is {(len(gy), len(gx))}")
    X, Y = np.meshgrid(gx, gy)
    q = np.column_stack([X.ravel(), Y.ravel()])
    va = safe_call(unproject_a, q, 3)
    sel = cov.ravel() & np.all(np.isfinite(va), axis=1)
    thr = float(THRESHOLD_FLOOR_PX if threshold_px is None else threshold_px)
    rvec = _best_rotation(project_b, unproject_b, va, q, sel) if sel.sum() >= 3 else np.zeros(3)
    diff = np.linalg.norm(_moved(project_b, va, rvec) - q, axis=1).reshape(cov.shape)
    d_cov = diff[cov]
    fin = d_cov[np.isfinite(d_cov)]
    frac = float(np.mean(np.isfinite(d_cov) & (d_cov <= thr))) if d_cov.size else float("nan")
    med = float(np.median(fin)) if fin.size else float("nan")
    p95 = float(np.percentile(fin, 95)) if fin.size else float("nan")
    a, _, b = name.partition(" vs ")
    verdict = _verdict(a or name, b or "?", frac, thr, med, p95, np.linalg.norm(rvec), d_cov.size)
    return ProjectionDiff(name, gx, gy, diff, cov, np.asarray(rvec, dtype=np.float64), thr, frac, med, p95, verdict)


def _verdict(a, b, frac, thr, med, p95, angle, n_cov):
    if n_cov == 0:
        return f"{a} vs {b}: no covered region to compare over"
    if not np.isfinite(frac):
        return f"{a} vs {b}: cannot be compared"
    word = "agrees" if frac >= 0.9 else ("mostly agrees" if frac >= 0.5 else "disagrees")
    return (f"{a} {word} with {b} within {thr:.2f} px over {100 * frac:.0f}% of the observed region "
            f"(median {med:.3f} px, 95% {p95:.3f} px, rotation {math.degrees(angle):.3f} deg)")


def default_threshold(cal) -> float:
    """max(THRESHOLD_FLOOR_PX, sigma_px): see the module docstring."""
    s = float(cal.sigma_px)
    return max(THRESHOLD_FLOOR_PX, s) if np.isfinite(s) else THRESHOLD_FLOOR_PX
