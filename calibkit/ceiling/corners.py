"""Ceiling corners from one upward fisheye image: the ceiling-wall edges as great
circles, the room's corners on the ceiling plane, with covariances.

Geometry (camera frame of the README: x right, y down in the image, z along the
optical axis, which here points UP at the ceiling; the camera is level, so the
ceiling is the plane z = H, H the ceiling height above the camera centre):

- A straight 3D line images onto a great circle of the unit sphere: the rays r
  with n . r = 0. No undistorted image is made; edge pixels are unprojected
  through the lens model and great circles are fitted to the rays.
- A ceiling-wall edge {a . p = c, z = H} (a a unit 2D vector pointing from the
  camera's vertical axis to the wall, c > 0 the wall's distance) has the circle
  normal n ~ (a, -c/H): a fitted circle *is* a line on the ceiling, in units of
  the height (s = c / H). Everything below works at unit height and scales by H
  at the end, so the height's error moves every position by the same factor.
- Vertical 3D lines (door and window jambs, wall-wall edges) image as circles
  through the zenith: n_z = 0. They are dropped by s < MIN_S.

Steps (:func:`find_ceiling`):

1. The ceiling region: a flood from the zenith pixel over unsaturated pixels above
   a low threshold (between Otsu's classes), stopped by Canny's stronger edges (so
   a wall lit as brightly as the ceiling stays out), with the lamps (saturated
   holes it encloses) filled in. Saturated areas it does not enclose (windows up
   to the ceiling line, lamps cut by the image border) stay outside.
2. Edges: scikit-image's Canny (use_quantiles=True), kept within a few pixels of
   the region's boundary and away from saturation (bloom shifts edges), each moved
   to the sub-pixel position of a blurred step with its own linear shading on either
   side (the walls brighten away from the ceiling; a gradient maximum would be
   pulled towards the ceiling by up to half a pixel), unprojected to rays.
3. Great circles by sequential RANSAC (skimage.measure.ransac with
   :class:`GreatCircleModel`; residual = the pixel distance, n . r / |J^T n| with
   J = dr/dq), refined on all inliers; an edge that runs along two parallel
   structures (a shelf's top just inside the ceiling's edge) keeps the outer one.
4. Each circle is checked against the region along its support: the ceiling on its
   zenith side up to it, not beyond it, and mostly a wall (not a saturated lamp or
   window) beyond it. Circles off the right-angle grid of the strongest are dropped.
5. The room: at most one circle per wall direction, the combination with the most
   edge support among the consistent ones: no chosen edge running on past a
   neighbour's line, and nowhere along a chosen edge (between its neighbours) the
   ceiling continuing across it without an edge. A wall chosen over a better
   supported parallel edge is a guess between two boundaries and is not used. This
   keeps a cabinet's or a lamp's edge from standing in for a wall.
6. A joint fit of the chosen walls with right angles (yaw plus one offset per wall:
   the room's rectangle has 5 dof), robust (Huber), in pixels, each wall weighted by
   its own residual level; a wall the right-angled room fits much worse than a
   circle of its own is dropped. Corners are the neighbouring walls' intersections
   at z = H. A corner outside the image, or without edge support near it (hidden by
   furniture), is flagged ``extrapolated``.

Covariances: EDGE_CORRELATION (J^T W J)^-1 (the residuals' level per wall, inflated
because Canny's smoothing correlates neighbouring edge points), plus a systematic
shift of each wall's edge (SYSTEMATIC_FLOOR_PX, or SYSTEMATIC_FRACTION of its
residual level) pushed through the fit, plus the lens centre's sigma when the model
has one (model.stdev: a tilt of the optical axis, which for a calibrated lens is the
largest term), plus the height's sigma (positions scale with H: sigma_xy = |xy| / H
* sigma_H). On rendered rooms with the true lens the errors are well inside them
(benchmarks/bench_ceiling.py: error / sigma RMS ~0.3, worst ~2). They do NOT include
the lens polynomial's uncertainty, a tilted camera (the ceiling is taken as
perpendicular to the optical axis), or a room that is not a box.

Not told apart in one image: a cabinet flush with the ceiling whose front spans all
of a wall's visible edge (its ends and the wall beyond them hidden or out of view)
looks like that wall, and its front is reported as the wall.
"""

import math
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ..errors import CalibkitError
from ..images import read_image

# ---- settings (the defaults are what the tests and the benchmark use) ---------------------

MIN_RAY_Z = 0.05           # rays closer than ~3 deg to the horizon are not used
SATURATED = 250            # grey level at and above which a pixel is saturated (lamps, windows)
REGION_LEVEL = 0.15         # the region's threshold, from the darker Otsu class's mean towards the brighter's
BARRIER_FRACTION = 0.06    # a barrier edge's gradient (grey/px) at least this times the ceiling-rest contrast
MIN_CONTRAST = 12.0        # grey levels between the ceiling and the rest, else "no ceiling region"
BOUNDARY_BAND_PX = 3       # edges farther than this from the region's boundary are ignored
CANNY_SIGMA = 1.2
CANNY_QUANTILES = (0.80, 0.92)
RANSAC_THRESHOLD_PX = 1.0  # inlier distance from a great circle
RANSAC_TRIALS = 400
CHUNK, SPLIT_PX = 15, 0.6  # an edge whose runs of CHUNK points split into groups this far apart is two
MIN_INLIERS = 60           # edge points a wall needs
MIN_EXTENT_DEG = 10.0       # arc a wall's support must span
MAX_WALL_RMS_PX = 0.4      # an edge's RMS about its circle: walls 0.11 median, 0.17 at 99%, 0.33 worst (bench)
MIN_S = 0.05               # walls closer to the camera axis than 5% of the height look vertical
SATURATION_MARGIN_PX = 8    # edge points nearer a saturated pixel are not used
MAX_SATURATED_BEYOND = 0.5  # a wall with more of its edge against saturation (a lamp?) is not trusted
GRID_TOL_DEG = 2.5         # walls off the right-angle grid by more are not walls of the box
BAND_PX = (2.0, 6.0)       # the band beyond a circle (px) that must not be ceiling
INNER_BAND_PX = (1.0, 4.0)  # the band on its zenith side that must be (the region ends within a pixel of an edge)
VIOLATION_BAND_PX = (1.5, 4.0)  # the ceiling here beyond an edge, where it has no support: not the boundary
BIN_DEG = 1.0              # bins along a circle for the side checks
BEYOND_PX, MAX_BEYOND = 3.0, 6   # an edge with this many points this far past another is not its neighbour
CORNER_SUPPORT_PX = 12.0   # a corner is observed when both edges have points this close
EDGE_CORRELATION = 3.0     # variance inflation for correlated edge points (see the docstring)
SYSTEMATIC_FLOOR_PX = 0.03  # per-wall systematic edge shift, px, at least ...
SYSTEMATIC_FRACTION = 0.5   # ... or this fraction of the wall's residual level
MAX_SIGMA_M = 0.25         # corners less certain than this (horizontal RMS) are not reported


# ---- results ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Corner:
    """A ceiling corner. pixel: (x, y) exact projection of xyz_m (None outside the image);
    xyz_m: camera frame, metres (z = the height); extrapolated: not observed in the image
    (outside it, or no edge support near it); sigma_m: RMS horizontal error,
    sqrt(cov_xx + cov_yy); cov_m2: (3, 3) covariance of xyz_m; walls: the two wall indices
    (into CeilingResult.lines) that meet here."""
    pixel: tuple | None
    xyz_m: tuple
    extrapolated: bool
    sigma_m: float
    cov_m2: tuple
    walls: tuple

    def to_dict(self):
        return {"pixel": None if self.pixel is None else [float(v) for v in self.pixel],
                "xyz_m": [float(v) for v in self.xyz_m], "extrapolated": bool(self.extrapolated),
                "sigma_m": float(self.sigma_m), "cov_m2": [[float(v) for v in row] for row in self.cov_m2],
                "walls": list(self.walls)}


@dataclass(frozen=True)
class Line:
    """A ceiling-wall edge (a wall) or a rejected candidate. normal: the great circle's unit
    normal in the camera frame (n . ray = 0, n_z < 0: the ceiling is on the side n . ray < 0);
    direction_rad: angle of the wall's outward normal a in the camera's x-y plane (from camera
    x towards camera y); distance_m: the wall's horizontal distance from the camera centre
    (s * H), sigma_distance_m; inliers: edge points on it; rms_px: their RMS distance;
    arc_deg: the span of its support along the circle; wall: True for a wall of the result;
    reason: why a candidate is not a wall ('' for walls)."""
    normal: tuple
    direction_rad: float
    distance_m: float
    sigma_distance_m: float
    inliers: int
    rms_px: float
    arc_deg: float
    wall: bool
    reason: str = ""

    def to_dict(self):
        sd = float(self.sigma_distance_m)
        return {"normal": [float(v) for v in self.normal], "direction_rad": float(self.direction_rad),
                "direction_deg": math.degrees(self.direction_rad), "distance_m": float(self.distance_m),
                "sigma_distance_m": sd if math.isfinite(sd) else None, "inliers": int(self.inliers),
                "rms_px": float(self.rms_px), "arc_deg": float(self.arc_deg), "wall": bool(self.wall),
                "reason": self.reason}


@dataclass
class CeilingResult:
    """What :func:`find_ceiling` found. corners: [Corner], counter-clockwise seen from below
    the ceiling... i.e. in the order of the walls' directions; lines: the walls first, then the
    rejected candidates; room: {width_m (the shorter side), length_m, area_m2, their sigmas,
    width_direction_rad} when all four walls are seen, else None; camera_in_room: the camera's
    horizontal position and yaw in the frame of one corner (see :func:`find_ceiling`) when two
    perpendicular walls are seen, else None; seconds; reason: why nothing (or less) was found,
    '' when all went well; height_m, sigma_height_m: the height used."""
    corners: list
    lines: list
    room: dict | None
    camera_in_room: dict | None
    seconds: float
    reason: str
    height_m: float
    sigma_height_m: float
    debug: dict | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        return bool(self.corners)

    def to_dict(self):
        return {"corners": [c.to_dict() for c in self.corners], "lines": [ln.to_dict() for ln in self.lines],
                "room": self.room, "camera_in_room": self.camera_in_room, "seconds": float(self.seconds),
                "reason": self.reason, "height_m": float(self.height_m),
                "sigma_height_m": float(self.sigma_height_m)}


# ---- per-model geometry (cached) -------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class _Geometry:
    rays: np.ndarray      # (h, w, 3) float32 unit rays of pixel centres (NaN outside the lens)
    J_ray: np.ndarray     # (h, w, 2, 3) float32 d ray / dx, d ray / dy
    P: np.ndarray         # (h, w, 2) float32 unit-height ceiling coordinates r_xy / r_z
    J_P: np.ndarray       # (h, w, 2, 2) float32 d P / d (x, y)
    valid: np.ndarray     # (h, w) bool: ray finite and r_z > MIN_RAY_Z
    stretch: np.ndarray   # (h, w) float32: the largest singular value of J_P (unit height per px)
    zenith_px: np.ndarray  # (2,)


_geometry_cache = {}


def _geometry(model) -> _Geometry:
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
    J_ray = np.stack(np.gradient(rays, axis=(1, 0)), axis=2)  # (h, w, 2, 3)
    J_P = np.stack([np.stack(np.gradient(P[..., k], axis=(1, 0)), axis=-1) for k in range(2)], axis=2)
    stretch = np.nan_to_num(np.linalg.norm(J_P, axis=(2, 3)), nan=0.0)  # Frobenius >= the largest singular value
    z = model.world2cam(np.tile([0.0, 0.0, 1.0], (64, 1)), exact=True)[0]
    g = _Geometry(rays.astype(np.float32), J_ray.astype(np.float32), P.astype(np.float32), J_P.astype(np.float32),
                  valid, stretch.astype(np.float32), np.asarray(z, float))
    _geometry_cache.clear()
    _geometry_cache[key] = g
    return g


def _padded(n, lo=256):
    return max(lo, 1 << (max(n, 1) - 1).bit_length())


def _cam2world(model, q):
    """Exact rays of (N, 2) pixels, padded to a power of two (jax compiles few shapes)."""
    n = len(q)
    m = _padded(n)
    pad = np.empty((m, 2))
    pad[:n] = q
    pad[n:] = model.center
    return model.cam2world(pad)[:n]


def _world2cam(model, p):
    n = len(p)
    m = _padded(n)
    pad = np.tile([0.0, 0.0, 1.0], (m, 1))
    pad[:n] = p
    return model.world2cam(pad, exact=True)[:n]


# ---- the great-circle model for skimage.measure.ransac ---------------------------------------

class GreatCircleModel:
    """A great circle n . r = 0 of the unit sphere, for skimage.measure.ransac.

    data : (N, 9) rows (r, d r / dx, d r / dy): a unit ray and its derivatives along the
    pixel axes (px^-1), so that residuals are pixel distances. A falsy
    instance means the estimate failed (degenerate sample)."""

    def __init__(self, normal=None, reason=""):
        self.normal = None if normal is None else np.asarray(normal, float)
        self.reason = reason

    def __bool__(self):
        return self.normal is not None

    @classmethod
    def from_estimate(cls, data):
        r = np.asarray(data, float)[:, :3]
        if len(r) < 2:
            return cls(reason="fewer than 2 rays")
        if len(r) == 2:
            (a0, a1, a2), (b0, b1, b2) = r
            n = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])
            nn = math.sqrt(n @ n)
            if nn < 1e-4:
                return cls(reason="the two rays are (nearly) the same")
            return cls(n / nn)
        return cls(_fit_circle(np.asarray(data, float)))

    def residuals(self, data):
        return _circle_residuals_px(self.normal, np.asarray(data, float))


def _circle_residuals_px(n, data):
    v = data[:, :9].reshape(-1, 3, 3) @ n  # (n . r, n . dr/dx, n . dr/dy)
    return v[:, 0] / np.maximum(np.sqrt(v[:, 1] ** 2 + v[:, 2] ** 2), 1e-12)


def _fit_circle(data, iterations=2):
    """Least-squares great circle: smallest eigenvector of the weighted scatter, weights
    1 / |J^T n|^2 (pixel distances) re-evaluated."""
    r = data[:, :3]
    wgt = np.ones(len(r))
    n = None
    for _ in range(iterations):
        S = (r * wgt[:, None]).T @ r
        _, V = np.linalg.eigh(S)
        n = V[:, 0]
        v = data[:, 3:9].reshape(-1, 2, 3) @ n
        wgt = 1.0 / np.maximum(v[:, 0] ** 2 + v[:, 1] ** 2, 1e-24)
    return n


# ---- the steps --------------------------------------------------------------------------------

def _grey(image, model):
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


def _canny(grey, geo):
    from skimage.feature import canny
    inner_valid = cv2.erode(geo.valid.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    return canny(grey, sigma=CANNY_SIGMA, low_threshold=CANNY_QUANTILES[0], high_threshold=CANNY_QUANTILES[1],
                 use_quantiles=True, mask=inner_valid)


def _segment(grey, geo, edges):
    """(region, saturated, reason): the ceiling region around the zenith with the lamps it
    encloses. The flood from the zenith runs over unsaturated pixels brighter than a low
    threshold (between Otsu's two classes, nearer the darker: the ceiling's shading and
    vignetting make its far parts dim) and stops at Canny's edges (so a wall lit as brightly
    as the ceiling stays out)."""
    from skimage.filters import threshold_otsu
    v = geo.valid
    sat = grey >= SATURATED
    vals = grey[v & ~sat]
    if vals.size < 0.02 * max(v.sum(), 1):
        return None, sat, "the image is saturated: no ceiling region"
    p2, p98 = np.percentile(vals, [2, 98])
    if p98 - p2 < MIN_CONTRAST:
        return None, sat, f"the image is flat (grey levels {p2:.0f}..{p98:.0f}): no ceiling region"
    T = float(threshold_otsu(vals))
    lo_mean, hi_mean = float(vals[vals <= T].mean()), float(vals[vals > T].mean())
    t_low = lo_mean + REGION_LEVEL * (hi_mean - lo_mean)
    # barriers: Canny's edges that are steps of some size (its quantile thresholds also keep the
    # faint iso-contours of a lamp's glow, which would cut the dim ceiling off)
    sm = cv2.GaussianBlur(grey, (0, 0), CANNY_SIGMA)
    mag = np.hypot(cv2.Sobel(sm, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(sm, cv2.CV_32F, 0, 1, ksize=3)) / 8.0
    strong = edges & (mag >= BARRIER_FRACTION * (hi_mean - lo_mean))
    barrier = cv2.dilate(strong.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    allowed = (grey > t_low) & v & ~sat & ~barrier
    n, lab = cv2.connectedComponents(allowed.astype(np.uint8), connectivity=4)
    h, w = grey.shape
    zx, zy = geo.zenith_px
    # the component nearest the zenith (the zenith ray meets the ceiling, maybe on a lamp):
    # the one with the most pixels in the smallest disc around it that holds enough of any
    yy, xx = np.ogrid[0:h, 0:w]
    r2 = (xx - zx) ** 2 + (yy - zy) ** 2
    counts = None
    for rad in np.arange(4.0, 0.3 * min(w, h), 4.0):
        disc = r2 <= rad * rad
        counts = np.bincount(lab[disc].ravel(), minlength=n)
        counts[0] = 0
        if counts.max() >= min(60, 0.2 * disc.sum()):
            break
    if n < 2 or counts.max() < 20:
        return None, sat, "no bright region around the zenith: the ceiling is not seen"
    ceil = lab == int(np.argmax(counts))
    # back over the barrier's width, then fill the holes (lamps): what a flood from the border misses
    ceil = cv2.dilate(ceil.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    inv = np.pad((~ceil).astype(np.uint8), 1, constant_values=1)
    cv2.floodFill(inv, None, (0, 0), 2)
    region = (inv[1:-1, 1:-1] != 2)
    rest = v & ~region & ~sat
    if rest.sum() < 0.01 * v.sum():
        return region, sat, ""  # the ceiling fills the view: no walls to find (said later)
    if np.median(grey[ceil & ~sat]) - np.median(grey[rest]) < MIN_CONTRAST:
        return None, sat, "the bright region around the zenith does not stand out: no ceiling region"
    return region, sat, ""


PROFILE_OFFSETS = np.arange(-3.0, 3.01, 0.5)   # samples across an edge, px
STEP_GRID = np.arange(-1.5, 1.501, 0.1)         # candidate edge positions, px
BLUR_GRID = (0.6, 0.8, 1.0, 1.3)                 # candidate blur sigmas of the optics, px
_step_cache = {}


def _step_projectors(blur):
    """For each candidate position x0: the residual projector of the profile model
    b + A Phi(z) + m1 (x - x0) + (m2 - m1) sigma (z Phi(z) + phi(z)), z = (x - x0) / sigma:
    a blurred step with a different linear trend on each side (kinked at the edge)."""
    from scipy.special import ndtr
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


def _edges(grey, edges, region, sat):
    """Sub-pixel edge points near the region's boundary and away from saturation (bloom
    shifts the edges beside a window or a lamp): (q (N, 2), integer pixels (N, 2))."""
    k = 2 * BOUNDARY_BAND_PX + 1
    ker = np.ones((k, k), np.uint8)
    r8 = region.astype(np.uint8)
    band = (cv2.dilate(r8, ker) > 0) & ~(cv2.erode(r8, ker) > 0)
    e = edges & band
    if sat.any():
        m = 2 * SATURATION_MARGIN_PX + 1
        e &= ~(cv2.dilate(sat.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (m, m))) > 0)
    ys, xs = np.nonzero(e)
    if len(xs) == 0:
        return np.zeros((0, 2)), np.zeros((0, 2), int)
    # the direction from Canny's scale; the position from a model of the profile across the edge
    smc = cv2.GaussianBlur(grey, (0, 0), CANNY_SIGMA)
    ux = cv2.Sobel(smc, cv2.CV_32F, 1, 0, ksize=3)[ys, xs]
    uy = cv2.Sobel(smc, cv2.CV_32F, 0, 1, ksize=3)[ys, xs]
    nrm = np.maximum(np.hypot(ux, uy), 1e-9)
    ux, uy = ux / nrm, uy / nrm
    off = _step_offsets(grey, xs, ys, ux, uy)
    pts = np.stack([xs, ys], axis=1).astype(np.float64)
    q = pts + off[:, None] * np.stack([ux, uy], axis=1)
    return q.astype(np.float64), np.stack([xs, ys], axis=1)


@dataclass(eq=False)
class _Cand:
    n: np.ndarray          # circle normal, n_z < 0
    a: np.ndarray          # (2,) outward unit normal on the ceiling
    s: float               # distance / H
    idx: np.ndarray        # indices of inliers into the edge points
    rms_px: float
    psi: np.ndarray        # the inliers' positions along the circle, rad
    prof: dict = None      # binned side statistics
    reason: str = ""
    k: int = -1            # wall direction 0..3 on the grid


def _circle_to_line(n):
    n = np.asarray(n, float)
    if n[2] > 0:
        n = -n
    nxy = math.hypot(n[0], n[1])
    if nxy < 1e-9:
        return n, np.array([1.0, 0.0]), math.inf
    return n, n[:2] / nxy, -n[2] / nxy


def _psi(a, s, P):
    """Position along the circle of the line (a, s), rad, of unit-height points P (..., 2)."""
    ap = np.array([-a[1], a[0]])
    return np.arctan((P @ ap) / math.sqrt(1.0 + s * s))


def _ransac(data, rng):
    from skimage.measure import ransac
    remaining = np.arange(len(data))
    found = []
    for _ in range(12):
        if len(remaining) < MIN_INLIERS:
            break
        model, inl = ransac(data[remaining], GreatCircleModel, min_samples=2,
                            residual_threshold=RANSAC_THRESHOLD_PX, max_trials=RANSAC_TRIALS,
                            stop_probability=0.999, rng=rng)
        if model is None or inl is None or not model or inl.sum() < MIN_INLIERS:
            break
        n = model.normal
        # refine on all points (not only the remaining ones), twice
        for _ in range(2):
            res = np.abs(_circle_residuals_px(n, data))
            sel = res < RANSAC_THRESHOLD_PX
            if sel.sum() < 3:
                break
            n = _fit_circle(data[sel])
        res = np.abs(_circle_residuals_px(n, data))
        sel = np.flatnonzero(res < RANSAC_THRESHOLD_PX)
        found.append((n, sel))
        remaining = remaining[~inl]
    return found


def _outer_part(n, idx, data, Pq):
    """Drop the inner part of an edge that runs along two parallel structures a pixel or two
    apart: a shelf or cabinet whose top edge, seen from below, lies just inside the
    ceiling's edge takes over along its length. Along the circle, the median offsets of
    runs of CHUNK inliers jump by more than SPLIT_PX where the structures meet; each side is
    fitted alone, and the outer one (away from the zenith: occluders are inside the room)
    is the wall's. Returns (n, idx), refitted; unchanged when the edge is one structure."""
    for _ in range(3):
        if len(idx) < 4 * CHUNK:
            break
        n, a, s = _circle_to_line(n)
        res = _circle_residuals_px(n, data[idx])
        order = np.argsort(_psi(a, s, Pq[idx]))
        chunks = np.array_split(order, len(idx) // CHUNK)
        med = np.array([np.median(res[c]) for c in chunks])
        jumps = np.abs(np.diff(med))
        jumps[:1] = jumps[-1:] = 0.0  # a side needs two runs at least
        g = int(np.argmax(jumps))
        if jumps[g] < SPLIT_PX:
            break
        A = idx[np.concatenate(chunks[:g + 1])]
        B = idx[np.concatenate(chunks[g + 1:])]
        nA, _, _ = _circle_to_line(_fit_circle(data[A]))
        # B inside A's line (on the zenith side): keep A; else keep B
        keep = A if np.median(_circle_residuals_px(nA, data[B])) < 0 else B
        n, _, _ = _circle_to_line(_fit_circle(data[keep]))
        idx = idx[np.abs(_circle_residuals_px(n, data[idx])) < RANSAC_THRESHOLD_PX]
    return n, idx


def _runs(psi, gap):
    """Split sorted positions into runs separated by more than gap; returns a mask of the
    points in runs long enough to count (the others are stray points of the circle)."""
    order = np.argsort(psi)
    ps = psi[order]
    keep = np.zeros(len(psi), bool)
    start = 0
    for i in range(1, len(ps) + 1):
        if i == len(ps) or ps[i] - ps[i - 1] > gap:
            if i - start >= 12:
                keep[order[start:i]] = True
            start = i
    return keep


def _profile(c, geo, region, sat):
    """Binned side statistics of a candidate along its circle: pixel counts of the inner and
    outer bands (BAND_PX from the circle), of the ceiling region and of saturation in them,
    and of its edge points, per BIN_DEG of the circle."""
    a, s = c.a, c.s
    lo, hi = BAND_PX
    P = geo.P
    d = P[..., 0] * np.float32(a[0]) + P[..., 1] * np.float32(a[1]) - np.float32(s)
    reach = np.float32(max(hi, INNER_BAND_PX[1], VIOLATION_BAND_PX[1]))
    with np.errstate(invalid="ignore"):
        near = np.abs(d) <= reach * geo.stretch  # only here can a pixel be within reach px of the circle
    ys, xs = np.nonzero(near & geo.valid)
    J = geo.J_P[ys, xs].astype(np.float64)
    ga = np.hypot(J[:, 0, 0] * a[0] + J[:, 1, 0] * a[1], J[:, 0, 1] * a[0] + J[:, 1, 1] * a[1])
    dpx = d[ys, xs] / np.maximum(ga, 1e-12)
    inner = (dpx <= -INNER_BAND_PX[0]) & (dpx >= -INNER_BAND_PX[1])
    outer = (dpx >= lo) & (dpx <= hi)
    close = (dpx >= VIOLATION_BAND_PX[0]) & (dpx <= VIOLATION_BAND_PX[1])
    nb = int(round(180.0 / BIN_DEG))
    edges_ = np.linspace(-math.pi / 2, math.pi / 2, nb + 1)
    ps = _psi(a, s, P[ys, xs].astype(np.float64))
    b = np.clip(np.searchsorted(edges_, ps) - 1, 0, nb - 1)
    inR = region[ys, xs]
    isat = sat[ys, xs]

    def hist(mask):
        return np.bincount(b[mask], minlength=nb).astype(float)

    return {"edges": edges_, "in": hist(inner), "in_R": hist(inner & inR), "out": hist(outer),
            "out_R": hist(outer & inR), "out_sat": hist(outer & isat),
            "close": hist(close), "close_R": hist(close & inR),
            "sup": np.histogram(c.psi, bins=edges_)[0].astype(float)}


def _check_candidate(c):
    """The candidate's own side tests along its supported bins; sets c.reason."""
    p = c.prof
    supp = p["sup"] > 0
    if c.s < MIN_S:
        return "vertical line (circle through the zenith)"
    arc = math.degrees(np.ptp(c.psi)) if len(c.psi) else 0.0
    if len(c.idx) < MIN_INLIERS or arc < MIN_EXTENT_DEG:
        return f"too little support ({len(c.idx)} points over {arc:.1f} deg)"
    if c.rms_px > MAX_WALL_RMS_PX:
        return (f"its points scatter {c.rms_px:.2f} px RMS about the circle (> {MAX_WALL_RMS_PX}): two edges "
                "mixed (a cabinet's top beside the wall's?), not one straight edge")
    n_in, n_out = p["in"][supp].sum(), p["out"][supp].sum()
    if n_in < 20 or n_out < 20:
        return "too little of it inside the image"
    f_in = p["in_R"][supp].sum() / n_in
    f_out = p["out_R"][supp].sum() / n_out
    f_sat = p["out_sat"][supp].sum() / n_out
    if f_in < 0.6:
        return f"the ceiling is not on its zenith side ({100 * f_in:.0f}%)"
    if f_out > 0.25:
        return f"the ceiling is on both sides ({100 * f_out:.0f}% beyond it): not a boundary"
    if f_sat > MAX_SATURATED_BEYOND:
        return f"a saturated area (lamp or window) beyond {100 * f_sat:.0f}% of it: not taken as a wall"
    return ""


def _violations(c, t_lo, t_hi):
    """Bins between t_lo and t_hi (positions along the line, unit height) where the ceiling
    continues across the candidate without edge support (the ceiling on its zenith side and
    within VIOLATION_BAND_PX beyond it): the line is not the boundary there."""
    p = c.prof
    den = math.sqrt(1.0 + c.s * c.s)
    lo = -math.pi / 2 if t_lo == -math.inf else math.atan(t_lo / den)
    hi = math.pi / 2 if t_hi == math.inf else math.atan(t_hi / den)
    trim = math.radians(2.0)
    centres = 0.5 * (p["edges"][1:] + p["edges"][:-1])
    inside = (centres > lo + trim) & (centres < hi - trim)
    ok_out = p["close"] >= 4
    ok_in = p["in"] >= 6
    with np.errstate(invalid="ignore", divide="ignore"):
        bad = (inside & ok_out & ok_in & (p["close_R"] > 0.3 * p["close"]) & (p["in_R"] > 0.5 * p["in"])
               & (p["sup"] == 0))
    # two neighbouring bad bins make a violation (one can be noise at a lamp's halo)
    return int(np.sum(bad[1:] & bad[:-1]))


def _beyond(c_pts, Pq, JPq, other):
    """How many of one candidate's points lie beyond another's line by more than BEYOND_PX:
    the first edge goes on past where the second would end it, so they are not two walls
    meeting at a corner (a cabinet's front taken for a wall leaves the true wall's edge
    running past the false corner)."""
    a, s = other.a, other.s
    d = Pq[c_pts] @ a - s
    g = np.linalg.norm(np.einsum("k,nkj->nj", a, JPq[c_pts]), axis=1)
    return int(np.sum(d / np.maximum(g, 1e-12) > BEYOND_PX)) if len(c_pts) else 0


def _choose_walls(cands, Pq, JPq):
    """At most one candidate per direction 0..3: the consistent combination with the most support."""
    import itertools
    per = [[c for c in cands if c.k == k] for k in range(4)]
    per = [sorted(lst, key=lambda c: -len(c.idx))[:3] for lst in per]
    options = [[None] + lst for lst in per]
    pair_ok = {}

    def consistent(ci, cj):
        key = (id(ci), id(cj))
        if key not in pair_ok:
            pair_ok[key] = (_beyond(ci.idx, Pq, JPq, cj) < MAX_BEYOND
                            and _beyond(cj.idx, Pq, JPq, ci) < MAX_BEYOND)
        return pair_ok[key]

    best, best_score = (None,) * 4, -1
    for combo in itertools.product(*options):
        chosen = [c for c in combo if c is not None]
        score = sum(len(c.idx) for c in chosen)
        if score <= best_score:
            continue
        if not all(consistent(ci, cj) for ci, cj in itertools.combinations(chosen, 2)):
            continue
        ok = True
        for k, c in enumerate(combo):
            if c is None:
                continue
            prev, nxt = combo[(k - 1) % 4], combo[(k + 1) % 4]
            t_lo = -prev.s if prev is not None else -math.inf
            t_hi = nxt.s if nxt is not None else math.inf
            if _violations(c, t_lo, t_hi):
                ok = False
                break
        if ok:
            best, best_score = combo, score
    return list(best)


def _wall_normal(phi, k, s):
    ang = phi + k * math.pi / 2
    return np.array([math.cos(ang), math.sin(ang), -s]) / math.sqrt(1.0 + s * s)


def _joint_fit(walls, data, Pq, phi0):
    """Right-angled fit of the chosen walls: x = (phi, s_k for the walls present), residuals in
    pixels, each wall weighted by its own robust residual level. Returns (ks, x, cov, sigma_k,
    inlier index per wall, rms per wall). cov = the random part (EDGE_CORRELATION (J^T W J)^-1)
    plus a per-wall systematic shift of the edge (max(SYSTEMATIC_FLOOR_PX, SYSTEMATIC_FRACTION
    sigma_k) px: blur, bloom near saturated areas) pushed through the fit."""
    from scipy.optimize import least_squares
    ks = [k for k in range(4) if walls[k] is not None]
    # points per wall: its inliers inside the box's extent (not beyond a corner)
    sets = []
    for k in ks:
        c = walls[k]
        idx = c.idx
        ap = np.array([-c.a[1], c.a[0]])
        t = Pq[idx] @ ap
        prev, nxt = walls[(k - 1) % 4], walls[(k + 1) % 4]
        keep = np.ones(len(idx), bool)
        if prev is not None:
            keep &= t > -prev.s
        if nxt is not None:
            keep &= t < nxt.s
        sets.append(idx[keep])
    x0 = np.array([phi0] + [walls[k].s for k in ks])
    scale = np.ones(len(ks))

    def resid(x):
        return np.concatenate([_circle_residuals_px(_wall_normal(x[0], k, x[1 + j]), data[sets[j]]) / scale[j]
                               for j, k in enumerate(ks)])

    sol = least_squares(resid, x0, loss="huber", f_scale=0.5)
    r = resid(sol.x)
    pos = np.cumsum([0] + [len(st) for st in sets])
    for j in range(len(ks)):
        rj = r[pos[j]:pos[j + 1]]
        scale[j] = max(1.4826 * float(np.median(np.abs(rj - np.median(rj)))), 0.03) if len(rj) else 1.0
    sol = least_squares(resid, sol.x, loss="huber", f_scale=2.0)
    x = sol.x
    r = resid(x)
    # Jacobian of the whitened residuals by central differences (x has at most 5 entries)
    J = np.empty((len(r), len(x)))
    for i in range(len(x)):
        hstep = 1e-6
        xp, xm = x.copy(), x.copy()
        xp[i] += hstep
        xm[i] -= hstep
        J[:, i] = (resid(xp) - resid(xm)) / (2 * hstep)
    wgt = np.where(np.abs(r) <= 2.0, 1.0, 2.0 / np.maximum(np.abs(r), 1e-12))  # Huber weights
    JW = J * wgt[:, None]
    Ainv = np.linalg.pinv(JW.T @ J)
    cov = EDGE_CORRELATION * Ainv
    for j in range(len(ks)):
        b = np.zeros(len(r))
        b[pos[j]:pos[j + 1]] = 1.0 / scale[j]  # a 1 px shift of wall j's edge points
        gj = Ainv @ (JW.T @ b)
        cov += max(SYSTEMATIC_FLOOR_PX, SYSTEMATIC_FRACTION * scale[j]) ** 2 * np.outer(gj, gj)
    rms = [float(np.sqrt(np.mean((r[pos[j]:pos[j + 1]] * scale[j]) ** 2))) if len(sets[j]) else float("nan")
           for j in range(len(ks))]
    return ks, x, cov, scale.copy(), sets, rms


def _centre_covariance(model, phi, ks, x):
    """The lens centre's uncertainty (model.stdev's cx, cy) as a tilt of the optical axis,
    pushed to the fitted (phi, s_k): a centre off by dc px turns every ray by about dc / a0
    rad, and a wall at s_k moves by (1 + s_k^2) times the tilt's component along its normal.
    Zero when the model has no stdev. The polynomial's uncertainty is not included."""
    if model.stdev is None:
        return np.zeros((len(x), len(x)))
    o = model.order
    a0 = float(model.params[0])
    sig = np.array([model.stdev[o], model.stdev[o + 1]], float) / a0  # rad, about camera y and x
    J = np.zeros((len(x), 2))
    for j, k in enumerate(ks):
        ang = phi + k * math.pi / 2
        J[1 + j] = (1.0 + x[1 + j] ** 2) * np.array([math.cos(ang), math.sin(ang)])
    return J @ np.diag(sig ** 2) @ J.T


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def _empty(t0, height_m, sigma_h, reason, lines=(), debug=None):
    return CeilingResult([], list(lines), None, None, time.perf_counter() - t0, reason, float(height_m),
                         float(sigma_h), debug)


def find_ceiling(image_bgr, model, height_m, sigma_height_m=0.0, *, debug=False, rng=0) -> CeilingResult:
    """The ceiling's corners in one image of an upward-looking, level camera.

    image_bgr : (H, W, 3) uint8 BGR (or (H, W) grey), the size of model.image_size.
    model : a CameraModel. height_m : the ceiling's height above the camera centre, m
    (from a tape, or the laser: calibkit.ceiling.laser); sigma_height_m : its 1-sigma error.
    debug : keep the intermediate masks and points in result.debug (for :func:`draw_debug`).
    rng : seed of RANSAC's sampling (the result is deterministic per seed).

    Returns a :class:`CeilingResult`. Corners are in the camera frame (x right and y down
    in the image, z up along the optical axis; z = height_m), ordered by wall direction;
    ``extrapolated`` ones are outside the image or hidden. Walls are mutually
    perpendicular by construction (a joint fit of yaw and one offset per wall).

    camera_in_room (two perpendicular walls seen): the frame of corner ``corner`` (an
    index into corners): origin at that corner (on the floor below it, say), x along
    one of its walls into the room, y along the other (x, y, z up right-handed, as the
    synthetic rooms' world frame); x_m, y_m: the camera centre's horizontal position in
    it (its distances to the two walls), yaw_rad: the angle of camera x (the robot's
    forward) from the room's x, counter-clockwise seen from above, and their sigmas.

    Bad input (size, type, height) raises CalibkitError; an image without a ceiling or
    without walls gives a result with no corners and the ``reason``.
    """
    t0 = time.perf_counter()
    h_m = float(height_m)
    sig_h = float(sigma_height_m)
    if not (math.isfinite(h_m) and h_m > 0):
        raise CalibkitError(f"height {height_m} m: the ceiling's height above the camera must be > 0")
    if not (math.isfinite(sig_h) and sig_h >= 0):
        raise CalibkitError(f"height sigma {sigma_height_m} m: must be >= 0")
    grey = _grey(image_bgr, model)
    geo = _geometry(model)
    dbg = {} if debug else None
    canny_edges = _canny(grey, geo)
    region, sat, reason = _segment(grey, geo, canny_edges)
    if dbg is not None:
        dbg.update(region=region, saturated=sat)
    if region is None:
        return _empty(t0, h_m, sig_h, reason, debug=dbg)
    q, qi = _edges(grey, canny_edges, region, sat)
    if dbg is not None:
        dbg["edges_px"] = q
    if len(q) < MIN_INLIERS:
        return _empty(t0, h_m, sig_h, "no ceiling-wall edge in view (the ceiling fills the view, or its "
                      "boundary shows no edges)", debug=dbg)
    rays = _cam2world(model, q)
    good = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > MIN_RAY_Z)
    q, qi, rays = q[good], qi[good], rays[good]
    Jr = geo.J_ray[qi[:, 1], qi[:, 0]].reshape(-1, 6).astype(np.float64)  # dr/dx, dr/dy
    data = np.concatenate([rays, Jr], axis=1)
    Pq = rays[:, :2] / rays[:, 2:3]
    JPq = geo.J_P[qi[:, 1], qi[:, 0]].astype(np.float64)
    found = _ransac(data, np.random.default_rng(rng))
    cands = []
    for n, idx in found:
        n, a, s = _circle_to_line(n)
        if not math.isfinite(s):
            continue
        n, idx = _outer_part(n, idx, data, Pq)
        n, a, s = _circle_to_line(n)
        psi = _psi(a, s, Pq[idx])
        keep = _runs(psi, math.radians(4.0))
        idx, psi = idx[keep], psi[keep]
        res = _circle_residuals_px(n, data[idx]) if len(idx) else np.zeros(0)
        c = _Cand(n, a, s, idx, float(np.sqrt(np.mean(res ** 2))) if len(res) else float("nan"), psi)
        c.prof = _profile(c, geo, region, sat)
        c.reason = _check_candidate(c)
        cands.append(c)
    ok = [c for c in cands if not c.reason]
    # the right-angle grid of the best supported candidate
    if ok:
        ref = max(ok, key=lambda c: len(c.idx))
        phi0 = math.atan2(ref.a[1], ref.a[0])
        for c in ok:
            d = _wrap(math.atan2(c.a[1], c.a[0]) - phi0)
            k = int(round(d / (math.pi / 2))) % 4
            off = _wrap(d - k * math.pi / 2)
            if abs(off) > math.radians(GRID_TOL_DEG):
                c.reason = f"not at a right angle to the strongest wall ({math.degrees(off):+.1f} deg off)"
            else:
                c.k = k
    ok = [c for c in cands if not c.reason]
    walls = _choose_walls(ok, Pq, JPq) if ok else [None] * 4
    for c in ok:
        if c not in walls:
            c.reason = "not the ceiling's boundary (another edge in its direction is consistent with the room)"
    # a wall chosen over a better supported parallel edge is a guess between two boundaries (a
    # cabinet's front and the wall's edge past its end, or the wall and a lit cabinet face that
    # the region took for ceiling): neither is used
    for k, w in enumerate(walls):
        if w is not None and any(c.k == k and c is not w and len(c.idx) > len(w.idx) for c in ok):
            w.reason = "ambiguous: a parallel edge in its direction has more support"
            walls[k] = None
    if dbg is not None:
        dbg.update(cands=cands, walls=walls, Pq=Pq, q=q)
    present = [k for k in range(4) if walls[k] is not None]
    if not present:
        lines = [_line_of(c, h_m) for c in cands]
        return _empty(t0, h_m, sig_h, "no ceiling-wall edge found" if not cands else
                      "no candidate edge passed the checks: " + "; ".join(sorted({c.reason for c in cands})),
                      lines, dbg)
    while True:
        ks, x, cov, sigma_px, sets, rms = _joint_fit(walls, data, Pq, phi0)
        # a wall whose edge the right-angled room fits much worse than a circle of its own is
        # bent or shifted (bloom beside a large window, a cabinet's edge): it is not used
        worst = max(ks, key=lambda k: rms[ks.index(k)] / max(walls[k].rms_px, 0.05))
        r_joint, r_own = rms[ks.index(worst)], walls[worst].rms_px
        if len(ks) < 2 or r_joint <= max(2.0 * r_own, r_own + 0.3):
            break
        walls[worst].reason = (f"does not fit the right-angled room ({r_joint:.2f} px RMS in the joint fit, "
                               f"{r_own:.2f} px alone)")
        walls[worst] = None
        phi0 = x[0]
    phi = x[0]
    s_of = {k: x[1 + j] for j, k in enumerate(ks)}
    col = {k: 1 + j for j, k in enumerate(ks)}
    cov = cov + _centre_covariance(model, phi, ks, x)
    wall_line_index = {}
    lines = []
    for j, k in enumerate(ks):
        c = walls[k]
        var_s = cov[col[k], col[k]]
        sd = math.sqrt(h_m ** 2 * var_s + s_of[k] ** 2 * sig_h ** 2)
        n = _wall_normal(phi, k, s_of[k])
        wall_line_index[k] = len(lines)
        lines.append(Line(tuple(n), _wrap(phi + k * math.pi / 2), s_of[k] * h_m, sd, len(sets[j]), rms[j],
                          math.degrees(np.ptp(c.psi)), True, ""))
    for c in cands:
        if c not in walls:
            lines.append(_line_of(c, h_m))

    corners = []
    dropped = []
    corner_px = {}
    for k in ks:
        k2 = (k + 1) % 4
        if k2 not in s_of:
            continue
        a1 = np.array([math.cos(phi + k * math.pi / 2), math.sin(phi + k * math.pi / 2)])
        a2 = np.array([-a1[1], a1[0]])
        s1, s2 = s_of[k], s_of[k2]
        Pc = s1 * a1 + s2 * a2
        # d Pc / d (phi, s1, s2)
        Jt = np.zeros((2, len(x)))
        Jt[:, 0] = s1 * a2 - s2 * a1
        Jt[:, col[k]] = a1
        Jt[:, col[k2]] = a2
        cxy = h_m ** 2 * Jt @ cov @ Jt.T
        pz = np.append(Pc, 1.0)
        C3 = np.zeros((3, 3))
        C3[:2, :2] = cxy
        C3 += np.outer(pz, pz) * sig_h ** 2
        xyz = h_m * pz
        sigma_m = math.sqrt(C3[0, 0] + C3[1, 1])
        px = _world2cam(model, xyz[None])[0]
        w, hh = model.image_size
        inside = bool(np.all(np.isfinite(px)) and -0.5 <= px[0] <= w - 0.5 and -0.5 <= px[1] <= hh - 0.5)
        observed = False
        if inside:
            d1 = np.min(np.linalg.norm(q[sets[ks.index(k)]] - px, axis=1)) if len(sets[ks.index(k)]) else np.inf
            d2 = np.min(np.linalg.norm(q[sets[ks.index(k2)]] - px, axis=1)) if len(sets[ks.index(k2)]) else np.inf
            observed = max(d1, d2) <= CORNER_SUPPORT_PX
        if sigma_m > MAX_SIGMA_M:
            dropped.append(f"the corner of walls {wall_line_index[k]} and {wall_line_index[k2]} is too uncertain "
                           f"({100 * sigma_m:.0f} cm)")
            continue
        corner_px[k] = len(corners)
        corners.append(Corner(tuple(px) if inside else None, tuple(xyz), not observed, sigma_m,
                              tuple(map(tuple, C3)), (wall_line_index[k], wall_line_index[k2])))

    room = None
    if len(ks) == 4:
        dims = []
        for k in (0, 1):
            span = s_of[k] + s_of[k + 2]
            var = cov[col[k], col[k]] + cov[col[k + 2], col[k + 2]] + 2 * cov[col[k], col[k + 2]]
            dims.append((span * h_m, math.sqrt(h_m ** 2 * var + span ** 2 * sig_h ** 2), k))
        (wd, swd, kw), (ln, sln, _) = sorted(dims)
        g = np.zeros(len(x))
        # area = H^2 (s0 + s2)(s1 + s3): its gradient in the fitted parameters
        sp = (s_of[0] + s_of[2], s_of[1] + s_of[3])
        for k in range(4):
            g[col[k]] = h_m ** 2 * sp[1 - k % 2]
        var_a = g @ cov @ g + (2 * wd * ln / h_m) ** 2 * sig_h ** 2
        room = {"width_m": wd, "length_m": ln, "area_m2": wd * ln, "sigma_width_m": swd, "sigma_length_m": sln,
                "sigma_area_m2": math.sqrt(var_a), "width_direction_rad": _wrap(phi + kw * math.pi / 2)}

    camera = None
    if corners:
        # the frame of the first observed corner (else the first): walls k (x axis along -a_k) and k+1
        pick = next((k for k in corner_px if not corners[corner_px[k]].extrapolated), next(iter(corner_px)))
        k, k2 = pick, (pick + 1) % 4
        yaw = _wrap(-(phi + k * math.pi / 2 + math.pi))
        sx = math.sqrt(h_m ** 2 * cov[col[k], col[k]] + s_of[k] ** 2 * sig_h ** 2)
        sy = math.sqrt(h_m ** 2 * cov[col[k2], col[k2]] + s_of[k2] ** 2 * sig_h ** 2)
        camera = {"corner": corner_px[k], "x_m": s_of[k] * h_m, "y_m": s_of[k2] * h_m, "yaw_rad": yaw,
                  "yaw_deg": math.degrees(yaw), "sigma_x_m": sx, "sigma_y_m": sy,
                  "sigma_yaw_rad": math.sqrt(cov[0, 0])}
    reason = "; ".join(dropped)
    if not corners and not reason:
        reason = ("only one wall seen: no corner" if len(ks) == 1 else
                  "only two opposite walls seen: no corner")
    if dbg is not None:
        dbg.update(sets=sets, ks=ks, x=x, cov=cov, sigma_px=sigma_px)
    return CeilingResult(corners, lines, room, camera, time.perf_counter() - t0, reason, h_m, sig_h, dbg)


def _line_of(c, h_m):
    """A rejected candidate as a Line (no sigma: it was not fitted as a wall)."""
    return Line(tuple(c.n), math.atan2(c.a[1], c.a[0]), c.s * h_m, float("nan"), len(c.idx), c.rms_px,
                math.degrees(np.ptp(c.psi)) if len(c.psi) else 0.0, False, c.reason)


# ---- the debug picture ----------------------------------------------------------------------

def _circle_pixels(model, n, n_samples=721):
    """Pixels of the upper half of the great circle n (NaN where not in the image)."""
    n = np.asarray(n, float)
    n = n / np.linalg.norm(n)
    n, a, s = _circle_to_line(n)
    if math.isfinite(s):
        f = np.array([s * a[0], s * a[1], 1.0]) / math.sqrt(1 + s * s)
    else:
        f = np.array([0.0, 0.0, 1.0])
    u = np.cross(n, f)
    psi = np.linspace(-math.pi / 2, math.pi / 2, n_samples)
    r = np.cos(psi)[:, None] * f + np.sin(psi)[:, None] * u
    r[r[:, 2] < MIN_RAY_Z] = np.nan
    return model.world2cam(np.nan_to_num(r, nan=0.0) + np.where(np.isnan(r), np.nan, 0.0))


def draw_debug(image, model, result) -> np.ndarray:
    """A BGR picture of what :func:`find_ceiling` saw: the ceiling region's outline (blue),
    the edge points used (yellow), the walls' great circles (green), the rejected candidates
    (red, thin), the corners (green disc: observed; orange ring: extrapolated, with its
    label) and the room's size. result should come from find_ceiling(..., debug=True) for
    the region and the points; without them only the lines and corners are drawn."""
    img = image.copy()
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    img = (img.astype(np.float32) * 0.75).astype(np.uint8)
    dbg = result.debug or {}
    if dbg.get("region") is not None:
        cs, _ = cv2.findContours(dbg["region"].astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, cs, -1, (255, 120, 0), 1, cv2.LINE_AA)
    if dbg.get("edges_px") is not None:
        for x, y in np.rint(dbg["edges_px"]).astype(int):
            if 0 <= y < img.shape[0] and 0 <= x < img.shape[1]:
                img[y, x] = (0, 220, 255)

    def poly(n, colour, thick):
        px = _circle_pixels(model, n)
        ok = np.all(np.isfinite(px), axis=1)
        seg = []
        for good, p in zip(ok, px):
            if good:
                seg.append(p)
            elif seg:
                if len(seg) > 1:
                    cv2.polylines(img, [np.rint(np.array(seg) * 16).astype(np.int32)], False, colour, thick,
                                  cv2.LINE_AA, shift=4)
                seg = []
        if len(seg) > 1:
            cv2.polylines(img, [np.rint(np.array(seg) * 16).astype(np.int32)], False, colour, thick, cv2.LINE_AA,
                          shift=4)

    for ln in result.lines:
        if not ln.wall:
            poly(ln.normal, (60, 60, 230), 1)
    for i, ln in enumerate(result.lines):
        if ln.wall:
            poly(ln.normal, (80, 230, 80), 2)
    for i, c in enumerate(result.corners):
        label = f"{i}: ({c.xyz_m[0]:.2f}, {c.xyz_m[1]:.2f}) m +-{100 * c.sigma_m:.1f} cm"
        if c.pixel is None:
            continue
        p = (int(round(c.pixel[0])), int(round(c.pixel[1])))
        if c.extrapolated:
            cv2.circle(img, p, 7, (0, 160, 255), 2, cv2.LINE_AA)
        else:
            cv2.circle(img, p, 5, (80, 230, 80), -1, cv2.LINE_AA)
        cv2.putText(img, label, (p[0] + 8, p[1] - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    lines = [f"H = {result.height_m:.3f} m, {len(result.corners)} corner(s), "
             f"{sum(ln.wall for ln in result.lines)} wall(s), {1000 * result.seconds:.0f} ms"]
    if result.room:
        r = result.room
        lines.append(f"room {r['width_m']:.2f} x {r['length_m']:.2f} m = {r['area_m2']:.2f} m2")
    for c in result.corners:
        if c.pixel is None:
            lines.append(f"outside: ({c.xyz_m[0]:.2f}, {c.xyz_m[1]:.2f}) m +-{100 * c.sigma_m:.1f} cm")
    if result.reason:
        lines.append(result.reason[:90])
    y = img.shape[0] - 8 - 16 * (len(lines) - 1)  # the summary at the bottom left, on a dark band
    width = max(cv2.getTextSize(t, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)[0][0] for t in lines)
    band = img[y - 14:, :width + 12]
    band[:] = (band.astype(np.float32) * 0.35).astype(np.uint8)
    for t in lines:
        cv2.putText(img, t, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        y += 16
    return img


# ---- the command --------------------------------------------------------------------------------

def _laser_height(image, model, baseline_m):
    """(height_m, sigma_m, reason) from the laser stage (calibkit.ceiling.laser), imported here."""
    try:
        from .laser import LaserRig, find_dot
    except ImportError as e:
        raise CalibkitError(f"--baseline needs the laser stage (calibkit.ceiling.laser), which is not available "
                            f"({e}); give the height with --height") from None
    dot = find_dot(image, model, LaserRig(baseline_m=float(baseline_m)))
    if not dot.ok:
        return None, None, "laser dot not found" + (f": {dot.reason}" if getattr(dot, "reason", "") else "")
    return float(dot.height_m), float(dot.sigma_m), ""


def cmd_ceiling(image_path, model_path, height_m=None, baseline_m=None, as_json=False, debug_image=None,
                sigma_height_m=0.0) -> int:
    """`calibkit ceiling IMAGE --model M (--height H | --baseline B) [--json] [--debug-image OUT]`.

    height_m: the ceiling's height above the camera centre (m; sigma_height_m its 1-sigma
    error, default 0: taken as exact); baseline_m instead: measure it with the laser dot
    (calibkit.ceiling.laser, its sigma included). Prints the corners (camera frame, metres),
    the walls, the room and the camera's place in it, or one JSON object (as_json).
    debug_image: also write :func:`draw_debug`'s picture there.

    Returns 0 when corners were found, 1 when honestly none (the output says why: no ceiling,
    no walls, one wall, no laser dot; the JSON then has empty corners and the reason). Bad
    input (no such image or model, an image of another size than the model's, no or both
    heights, a non-positive height) raises CalibkitError (the CLI: one line, exit 2).
    """
    import json
    from pathlib import Path
    from ..lens.files import load_model
    from .. import atomic
    if (height_m is None) == (baseline_m is None):
        raise CalibkitError("give the ceiling's height above the camera (--height METRES) or the laser's "
                            "baseline (--baseline METRES), one of them")
    if baseline_m is not None and not (math.isfinite(float(baseline_m)) and float(baseline_m) > 0):
        raise CalibkitError(f"--baseline {baseline_m}: the laser's distance from the camera must be > 0 m")
    if debug_image is not None:
        ext = Path(debug_image).suffix.lower()
        if not ext or not cv2.haveImageWriter(f"x{ext}"):
            raise CalibkitError(f"{debug_image}: cannot write images of type {ext or '(no extension)'!r} "
                                "(use .png, .jpg, .tif, .bmp)")
    model = load_model(model_path)
    image = read_image(image_path)
    t0 = time.perf_counter()
    source = "given"
    laser_reason = ""
    if baseline_m is not None:
        _grey(image, model)  # the size check first: the laser stage need not say it
        height_m, sigma_height_m, laser_reason = _laser_height(image, model, baseline_m)
        source = "laser"
    if laser_reason:
        res = CeilingResult([], [], None, None, time.perf_counter() - t0, laser_reason, float("nan"), float("nan"))
    else:
        try:
            res = find_ceiling(image, model, height_m, sigma_height_m, debug=debug_image is not None)
        except CalibkitError as e:
            raise CalibkitError(f"{image_path}: {e}") from None
    seconds = time.perf_counter() - t0
    if debug_image is not None:
        pic = draw_debug(image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), model, res) \
            if not laser_reason else image
        ok, enc = cv2.imencode(Path(debug_image).suffix.lower(), pic)
        if not ok:
            raise CalibkitError(f"{debug_image}: OpenCV could not encode the picture")
        atomic.write_bytes(debug_image, enc.tobytes())
    doc = res.to_dict()
    doc.update(image=str(image_path), model=str(model_path), height_source=source, seconds=seconds)
    if source == "laser":
        doc["baseline_m"] = float(baseline_m)
    if not math.isfinite(doc["height_m"]):
        doc["height_m"] = doc["sigma_height_m"] = None
    code = 0 if res.corners else 1
    if as_json:
        print(json.dumps(doc))
        return code
    name = Path(image_path).name
    if res.corners or any(ln.wall for ln in res.lines):
        sig = f", +- {100 * res.sigma_height_m:.1f} cm" if res.sigma_height_m else ""
        print(f"{name}: {len(res.corners)} corner(s), {sum(ln.wall for ln in res.lines)} wall(s); ceiling "
              f"{res.height_m:.3f} m above the camera ({source}{sig}); {1000 * seconds:.0f} ms")
    else:
        print(f"{name}: nothing found: {res.reason}")
        return code
    if res.corners:
        print("corner  pixel (x, y)        x m      y m      z m   sigma cm")
        for i, c in enumerate(res.corners):
            px = "outside the image  " if c.pixel is None else f"({c.pixel[0]:6.1f}, {c.pixel[1]:6.1f})   "
            print(f"{i:6d}  {px}{c.xyz_m[0]:7.3f}  {c.xyz_m[1]:7.3f}  {c.xyz_m[2]:7.3f}  {100 * c.sigma_m:8.2f}"
                  + ("  extrapolated" if c.extrapolated else ""))
    print("wall  direction deg  distance m  sigma cm  points  rms px")
    for i, ln in enumerate(res.lines):
        if ln.wall:
            print(f"{i:4d}  {math.degrees(ln.direction_rad):13.1f}  {ln.distance_m:10.3f}  "
                  f"{100 * ln.sigma_distance_m:8.2f}  {ln.inliers:6d}  {ln.rms_px:6.2f}")
    if res.room:
        r = res.room
        print(f"room    {r['width_m']:.3f} x {r['length_m']:.3f} m (+- {100 * r['sigma_width_m']:.1f}, "
              f"{100 * r['sigma_length_m']:.1f} cm), area {r['area_m2']:.2f} m2 (+- {r['sigma_area_m2']:.2f})")
    if res.camera_in_room:
        c = res.camera_in_room
        print(f"camera  at ({c['x_m']:.3f}, {c['y_m']:.3f}) m, yaw {c['yaw_deg']:.2f} deg in corner {c['corner']}'s "
              f"frame (x along one wall into the room, y along the other, z up)")
    if res.reason:
        print(f"note    {res.reason}")
    return code
