"""Edge pixels to rays: the per-model ray maps, Canny's edges, their sub-pixel positions.

Edges: OpenCV's Canny with thresholds at quantiles of the gradient magnitude, inside the
lens's valid field (calibkit.ceiling.canny), kept within a few pixels of the
ceiling region's boundary and away from saturation (bloom shifts edges), each moved to
the sub-pixel position of a blurred step with its own linear shading on either side
(the walls brighten away from the ceiling; a gradient maximum would be pulled towards
the ceiling by up to half a pixel), unprojected to rays through the lens model.

Pixels (x = column, y = row), 0-based, integer = pixel centre; rays are unit vectors
in the camera frame (x right, y down, z along the optical axis, here up at the
ceiling); P = r_xy / r_z are points of the ceiling at unit height.
"""

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.special import ndtr

from ..errors import CalibkitError
from ..lens.ocam_np import cam2world as cam2world_np
from .canny import canny, gaussian_ksize, mask_parts

MIN_RAY_Z = 0.05           # rays closer than ~3 deg to the horizon are not used
SATURATED = 250            # grey level at and above which a pixel is saturated (lamps, windows)
BOUNDARY_BAND_PX = 3       # edges farther than this from the region's boundary are ignored
CANNY_SIGMA = 1.2
CANNY_QUANTILES = (0.80, 0.92)
SATURATION_MARGIN_PX = 8    # edge points nearer a saturated pixel are not used


@dataclass(frozen=True, eq=False)
class Geometry:
    """Per-pixel maps of one lens model (cached by :func:`geometry`)."""
    rays: np.ndarray      # (h, w, 3) float32 unit rays of pixel centres (NaN outside the lens)
    J_ray: np.ndarray     # (h, w, 2, 3) float32 d ray / dx, d ray / dy
    P: np.ndarray         # (h, w, 2) float32 unit-height ceiling coordinates r_xy / r_z
    J_P: np.ndarray       # (h, w, 2, 2) float32 d P / d (x, y)
    valid: np.ndarray     # (h, w) bool: ray finite and r_z > MIN_RAY_Z
    stretch: np.ndarray   # (h, w) float32: the largest singular value of J_P (unit height per px)
    zenith_px: np.ndarray  # (2,)
    derived: dict = field(default_factory=dict, repr=False)  # what later steps derive from the maps, once


_geometry_cache = {}


def geometry(model) -> Geometry:
    """The ray maps of the model's image, computed once per model (the last one is cached)."""
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max)
    g = _geometry_cache.get(key)
    if g is not None:
        return g
    w, h = model.image_size
    yy, xx = np.mgrid[0:h, 0:w]
    q = np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float64)
    rays = model.cam2world(q).reshape(h, w, 3)
    finite = np.all(np.isfinite(rays), axis=2)
    valid = finite & (np.nan_to_num(rays[..., 2], nan=-1.0) > MIN_RAY_Z)
    with np.errstate(invalid="ignore", divide="ignore"):
        P = np.where(valid[..., None], rays[..., :2] / rays[..., 2:3], np.nan)
    # the float64 gradients go straight into their slots (no stacked copies: 0.7 -> 0.3 s at 1280x720)
    J_ray = np.empty((h, w, 2, 3), np.float32)
    J_ray[:, :, 0], J_ray[:, :, 1] = np.gradient(rays, axis=(1, 0))
    J_P = np.empty((h, w, 2, 2))
    for k in range(2):
        J_P[:, :, k, 0], J_P[:, :, k, 1] = np.gradient(P[..., k], axis=(1, 0))
    stretch = np.nan_to_num(np.linalg.norm(J_P, axis=(2, 3)), nan=0.0)  # Frobenius >= the largest singular value
    z = model.world2cam(np.array([[0.0, 0.0, 1.0]]), exact=True)[0]
    g = Geometry(rays.astype(np.float32), J_ray, P.astype(np.float32), J_P.astype(np.float32),
                  valid, stretch.astype(np.float32), np.asarray(z, float))
    _geometry_cache.clear()
    _geometry_cache[key] = g
    return g


def as_grey(image, model):
    """Check an image against the model; (h, w) float32 grey levels of an 8-bit image."""
    if not isinstance(image, np.ndarray):
        raise CalibkitError("the image must be a numpy array (H, W) or (H, W, 3)")
    w, h = model.image_size
    if image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise CalibkitError(f"image of shape {image.shape}: expected (H, W) grey or (H, W, 3) BGR")
    if image.shape[:2] != (h, w):
        raise CalibkitError(f"image is {image.shape[1]}x{image.shape[0]} px but the model is for {w}x{h} px "
                            "(use the model calibrated at this image size)")
    img = image
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img // 257).astype(np.uint8)
        else:
            raise CalibkitError(f"image of type {img.dtype}: expected 8-bit (or 16-bit)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    return img.reshape(h, w).astype(np.float32)


def _canny_parts(geo):
    """Per model: Canny's mask (the valid field eroded by 7x7) and its mask_parts."""
    got = geo.derived.get("canny")
    if got is None:
        inner_valid = cv2.erode(geo.valid.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        got = geo.derived["canny"] = (inner_valid, mask_parts(inner_valid, CANNY_SIGMA))
    return got


def detect_edges(grey, geo):
    """Canny's edges (quantile thresholds) inside the lens's valid field: ((h, w) bool, their
    flat indices ascending): calibkit.ceiling.canny (cv2.Canny), the mask's part once per model."""
    inner_valid, parts = _canny_parts(geo)
    return canny(grey, CANNY_SIGMA, CANNY_QUANTILES[0], CANNY_QUANTILES[1], inner_valid, parts, with_index=True)


def edges_and_gradient(grey, geo):
    """(detect_edges(grey, geo), smoothed_gradient(grey)), equal to the bit, with one Gaussian
    blur of the image where Canny's mask is all of it (a lens whose field fills the image):
    the two blurs (the same kernel) differ only in their border rule, so Canny's is taken and
    its border strips redone (:func:`_with_reflected_border`), where this OpenCV is checked
    to give the same floats so (:func:`_shared_blur_ok`, once per image size)."""
    inner_valid, parts = _canny_parts(geo)
    share = parts[2] and _shared_blur_ok(grey.shape)
    *edges, blurred = canny(grey, CANNY_SIGMA, CANNY_QUANTILES[0], CANNY_QUANTILES[1], inner_valid, parts,
                            with_index=True, with_blur=share)
    sm = _with_reflected_border(grey, blurred) if share else None
    return tuple(edges), smoothed_gradient(grey, sm)


BLUR_LANES = 64  # the right strip keeps the image's width modulo this: OpenCV's SIMD lanes fall alike


def _with_reflected_border(grey, blurred):
    """cv2.GaussianBlur(grey, (0, 0), CANNY_SIGMA) (border BORDER_REFLECT_101) from `blurred`,
    the same blur with a zero border, which it overwrites: only the strips within the kernel's
    radius r of the border differ, and each is redone on a band of the image 3r deep (the right
    one as wide as the image modulo BLUR_LANES, at least 3r)."""
    h, w = grey.shape
    r = gaussian_ksize(CANNY_SIGMA) // 2
    if h < 3 * r or w < 3 * r:
        return cv2.GaussianBlur(grey, (0, 0), CANNY_SIGMA)
    d = 3 * r
    wr = w % BLUR_LANES
    while wr < d:
        wr += BLUR_LANES
    wr = min(wr, w)
    blurred[:r] = cv2.GaussianBlur(grey[:d], (0, 0), CANNY_SIGMA)[:r]
    blurred[h - r:] = cv2.GaussianBlur(grey[h - d:], (0, 0), CANNY_SIGMA)[d - r:]
    blurred[:, :r] = cv2.GaussianBlur(grey[:, :d], (0, 0), CANNY_SIGMA)[:, :r]
    blurred[:, w - r:] = cv2.GaussianBlur(grey[:, w - wr:], (0, 0), CANNY_SIGMA)[:, wr - r:]
    return blurred


_blur_checked = {}


def _shared_blur_ok(shape):
    """Whether :func:`_with_reflected_border` of Canny's blur is cv2.GaussianBlur(grey, (0, 0),
    CANNY_SIGMA) to the bit for images of this shape, with this OpenCV (a linear filter's floats
    do not depend on the pixels' values): tried once on random whole grey levels."""
    ok = _blur_checked.get(shape)
    if ok is None:
        g = np.random.default_rng(0).integers(0, 256, shape).astype(np.float32)
        k = gaussian_ksize(CANNY_SIGMA)
        a = cv2.GaussianBlur(g, (k, k), CANNY_SIGMA, borderType=cv2.BORDER_CONSTANT)
        ok = _blur_checked[shape] = bool(np.array_equal(_with_reflected_border(g, a),
                                                        cv2.GaussianBlur(g, (0, 0), CANNY_SIGMA)))
    return ok


PROFILE_OFFSETS = np.arange(-3.0, 3.01, 0.5)   # samples across an edge, px
STEP_GRID = np.arange(-1.5, 1.501, 0.1)         # candidate edge positions, px
BLUR_GRID = (0.6, 0.8, 1.0, 1.3)                 # candidate blur sigmas of the optics, px
_step_cache = {}


def _step_projectors(blur):
    """For each candidate position x0: the residual projector of the profile model
    b + A Phi(z) + m1 (x - x0) + (m2 - m1) sigma (z Phi(z) + phi(z)), z = (x - x0) / sigma:
    a blurred step with a different linear trend on each side (kinked at the edge)."""
    if blur not in _step_cache:
        Q = []
        for x0 in STEP_GRID:
            z = (PROFILE_OFFSETS - x0) / blur
            phi = np.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
            D = np.stack([np.ones_like(z), ndtr(z), PROFILE_OFFSETS - x0, blur * (z * ndtr(z) + phi)], axis=1)
            Q.append(np.eye(len(z)) - D @ np.linalg.pinv(D))
        _step_cache[blur] = np.stack(Q).astype(np.float32)  # (G, S, S)
    return _step_cache[blur]


def _step_offsets(grey, xs, ys, ux, uy):
    """Sub-pixel position of each edge along its normal (px from the pixel centre): the
    least-squares fit of a blurred step with a linear trend on either side, kinked at the
    edge. The gradient's maximum is pulled towards the ceiling by the walls' shading (a wall
    lit by the lamps brightens away from the ceiling): the fitted trends absorb that. The
    blur is chosen per image from BLUR_GRID (the best median fit)."""
    sx = (xs[:, None] + PROFILE_OFFSETS[None] * ux[:, None]).astype(np.float32)
    sy = (ys[:, None] + PROFILE_OFFSETS[None] * uy[:, None]).astype(np.float32)
    V = cv2.remap(grey, sx, sy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)  # (N, S) float32
    S = len(PROFILE_OFFSETS)

    def costs(blur, rows):
        Q = _step_projectors(blur)  # (G, S, S)
        R = (V[rows] @ Q.reshape(-1, S).T).reshape(len(rows), len(STEP_GRID), S)
        return np.einsum("ngs,ngs->ng", R, R)

    sub = np.arange(0, len(V), max(1, len(V) // 400))
    blur = min(BLUR_GRID, key=lambda b: float(np.median(costs(b, sub).min(axis=1))))
    cost = costs(blur, np.arange(len(V))).astype(np.float64)
    g = np.clip(np.argmin(cost, axis=1), 1, len(STEP_GRID) - 2)
    rows = np.arange(len(g))
    cm, c0, cp = cost[rows, g - 1], cost[rows, g], cost[rows, g + 1]
    den = cm - 2 * c0 + cp
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(den > 0, 0.5 * (cm - cp) / den, 0.0)
    step = STEP_GRID[1] - STEP_GRID[0]
    return STEP_GRID[g] + np.clip(np.nan_to_num(frac), -1.0, 1.0) * step


def smoothed_gradient(grey, smoothed=None):
    """(gx, gy) (h, w) float32: the 3x3 Sobel of the image smoothed at Canny's scale (8x
    the grey-level gradient per px). smoothed: that smoothing, cv2.GaussianBlur(grey, (0, 0),
    CANNY_SIGMA), if made already."""
    sm = cv2.GaussianBlur(grey, (0, 0), CANNY_SIGMA) if smoothed is None else smoothed
    return cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)


def _ellipse_rects(m):
    """cv2.getStructuringElement(MORPH_ELLIPSE, (m, m)) as rectangles (dy0, dy1, dx0, dx1), offsets
    from its centre, inclusive: its rows' runs, equal neighbouring rows merged (cached)."""
    got = _rect_cache.get(m)
    if got is None:
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (m, m))
        c = m // 2
        runs = []
        for i, row in enumerate(ker):
            cols = np.flatnonzero(row)
            assert len(cols) == cols[-1] - cols[0] + 1  # one run a row
            run = (int(cols[0]) - c, int(cols[-1]) - c)
            if runs and runs[-1][1] == i - 1 - c and runs[-1][2:] == run:
                runs[-1] = (runs[-1][0], i - c) + run
            else:
                runs.append((i - c, i - c) + run)
        got = _rect_cache[m] = runs
    return got


_rect_cache = {}


def near_saturation(sat, flat):
    """For the pixels `flat` (flat indices): is a saturated pixel within the ellipse of
    2 SATURATION_MARGIN_PX + 1 px round each, i.e. cv2.dilate(sat, that ellipse) at them,
    the image's border adding nothing. Counted in sat's integral image over the ellipse's
    rectangles, at these pixels only, not by dilating the whole image."""
    h, w = sat.shape
    integ = cv2.integral(sat.view(np.uint8), sdepth=cv2.CV_32S).ravel()  # (h + 1) x (w + 1)
    ys, xs = np.divmod(np.asarray(flat, np.intp), w)
    rects = _ellipse_rects(2 * SATURATION_MARGIN_PX + 1)
    d = np.array(rects, np.intp)
    # the rectangles' corners for all the pixels at once: rows (R, N) times the stride, columns (R, N)
    y0 = np.clip(ys[None] + d[:, :1], 0, h) * (w + 1)
    y1 = np.clip(ys[None] + d[:, 1:2] + 1, 0, h) * (w + 1)
    x0 = np.clip(xs[None] + d[:, 2:3], 0, w)
    x1 = np.clip(xs[None] + d[:, 3:4] + 1, 0, w)
    count = integ[y1 + x1] - integ[y0 + x1] - integ[y1 + x0] + integ[y0 + x0]
    return np.any(count > 0, axis=0)


def edge_points(grey, edges, region, sat, grad=None):
    """Sub-pixel edge points near the region's boundary and away from saturation (bloom
    shifts the edges beside a window or a lamp): (q (N, 2), integer pixels (N, 2)).
    edges: :func:`detect_edges`'s (edges, flat indices). grad: :func:`smoothed_gradient`
    of grey, if made already."""
    _, e = edges
    k = 2 * BOUNDARY_BAND_PX + 1
    ker = np.ones((k, k), np.uint8)
    r8 = region.view(np.uint8)
    e = e[(cv2.dilate(r8, ker).ravel()[e] > 0) & (cv2.erode(r8, ker).ravel()[e] == 0)]  # the band
    if len(e) and sat.any():
        e = e[~near_saturation(sat, e)]
    ys, xs = np.divmod(e, grey.shape[1])
    if len(xs) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2), int)
    # the direction from Canny's scale; the position from a model of the profile across the edge
    gx, gy = smoothed_gradient(grey) if grad is None else grad
    ux, uy = gx[ys, xs], gy[ys, xs]
    nrm = np.maximum(np.hypot(ux, uy), 1e-9)
    ux, uy = ux / nrm, uy / nrm
    off = _step_offsets(grey, xs, ys, ux, uy)
    pts = np.stack([xs, ys], axis=1).astype(np.float64)
    q = pts + off[:, None] * np.stack([ux, uy], axis=1)
    return q.astype(np.float64), np.stack([xs, ys], axis=1)


def edge_data(model, geo, q, qi):
    """The edge points as rays for the great-circle fits: (data (M, 9) rows (r, dr/dx,
    dr/dy), unit-height ceiling points Pq (M, 2), their Jacobians JPq (M, 2, 2) d P / d
    (x, y), q (M, 2), qi (M, 2)), keeping the points whose rays are above MIN_RAY_Z."""
    rays, _ = cam2world_np(np.asarray(model.params, np.float64), model.order, q, model.rho_max)
    good = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > MIN_RAY_Z)
    q, qi, rays = q[good], qi[good], rays[good]
    Jr = geo.J_ray[qi[:, 1], qi[:, 0]].reshape(-1, 6).astype(np.float64)  # dr/dx, dr/dy
    data = np.concatenate([rays, Jr], axis=1)
    Pq = rays[:, :2] / rays[:, 2:3]
    JPq = geo.J_P[qi[:, 1], qi[:, 0]].astype(np.float64)
    return data, Pq, JPq, q, qi
