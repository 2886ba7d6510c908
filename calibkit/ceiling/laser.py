"""Ceiling height from a laser dot: find the dot of a laser pointer mounted beside an
upward-looking fisheye camera and triangulate the ceiling's height above the camera.

Geometry (camera frame as everywhere in calibkit: x right, y down, z forward, and here
the optical axis points up at the ceiling; metres, radians inside, degrees only in the
rig's ``*_deg`` fields): the beam starts at ``rig.origin`` ((baseline_m, 0, 0) unless
``offset_m`` is given) and runs along ``rig.direction`` = normalise((tan tilt, tan
side_tilt, 1)): ``tilt_deg`` leans it towards camera +x (about camera y; for no side
tilt the direction is (sin tilt, 0, cos tilt), as :class:`calibkit.synth.room.Laser`
has it), ``side_tilt_deg`` towards camera +y. The ceiling is the plane z = H (a level
camera); the dot is where the beam meets it, o + t d with o_z + t d_z = H. As H runs
over ``heights`` (0.8 .. 8 m) the dot's image traces a short curve (for a laser parallel
to the optical axis at baseline b: the image of (b, 0, H), a segment of the line
through the distortion centre towards the laser). Only blobs within ``band_px`` of that
curve are candidates; the height is the triangulation of the dot's ray against the beam
line: the point of the beam whose direction from the camera is closest in angle to the
ray (the ray projected into the plane of the camera centre and the beam, intersected
with the beam there; see :func:`triangulate`), H = o_z + t d_z. For the parallel laser
this is H = b / tan(theta), theta the ray's angle from the axis. The camera is taken
as level (the ceiling parallel to the camera's xy plane) and the height is measured
from the camera centre.

Detection (a region of interest around the curve only): the white top-hat of the mean
of B, G, R (scikit-image, a disk larger than the dot) finds small bright blobs; each
local maximum near the curve is measured in a 31 x 31 px window: its half-maximum core
(area, roundness; touching the window: an extended bright structure, a lamp, window or
edge), its red dominance R - max(G, B) above the local background, the red region (red
dominance above RED_LEVEL, the white core filled in: a laser's saturated core, red rim
and glow make a round disk of radius >= 6 px; a red glint or an indicator LED gives a
small one, a lamp's red rim a line running out of the window), the red halo just
outside the core, how much of the background ring is saturated (a lamp beside it) and
the blob's point asymmetry about its centroid (a glint or edge overlapping the dot, or a
background a plane does not follow, would bias the centre). A blob is credible only
if it passes every gate; the best credible blob is the dot, and if a second credible
blob scores above AMBIGUOUS_RATIO of it the result is refused as ambiguous (a wrong dot
is worse than none). The centre: an intensity-weighted centroid (R + G + B above a plane
fitted to the background ring) under a Gaussian window re-centred until it stops moving,
then refined to the centre of point symmetry of the blob's unsaturated flanks (a dot on
a sloping bright ceiling saturates further out on the bright side, which pulls a plain
centroid 0.1-0.15 px towards the dark side; about 1.5 cm at 2.7 m). Other bright spots
in the measuring window farther than OTHER_MIN_PX are masked out (with their point
reflections); a nearer one overlaps the dot's glow and the blob is refused.

In a lamp's glow that saturates the red channel round the dot, no blob can look red:
then (and only where the red is saturated round it) :func:`_white_core` accepts the one
compact, round bump of mean(G, B) on the curve, placed on the curve at its centroid's
position along it, with a low confidence (WHITE_CONFIDENCE) and WHITE_FLOOR_PX of centre
error in its sigma. A dot in a glow steep enough to make it lopsided, or too faint, is
refused: its centre would be off by pixels (tens of centimetres).

Uncertainty (sigma_m, 1 sigma): the centre's pixel noise (the measurement repeated on
the window with NOISE_DRAWS draws of the measured noise level added to its unsaturated
samples; seeded) plus a floor and a part growing with the measured asymmetry
(CENTROID_FLOOR_PX, ASYM_GAIN; set on rendered rooms, see _sigma_px), pushed through
the exact Jacobian of the triangulated height with respect to the pixel (jax); the model's parameter standard
deviations (``model.stdev``; None: no model term, said in the result) as a DIAGONAL
covariance over the optimised intrinsics (a0, a2..aN, cx, cy, c, e; d moves with e as
calibkit's gauge ties them), which ignores the correlations between parameters (a model
file stores no covariance); and the rig's calibrated direction uncertainty
(tilt_sigma_deg, side_tilt_sigma_deg). sigma_H ~ (H^2 / b) sigma_theta: at 2.7 m and
b = 0.22 m, 1 mrad is 3.3 cm, and on the 170-degree 640x480 lens (272 px/rad) one pixel
is 12 cm: the sub-pixel centroid matters.
"""

import csv
import math
import time
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from .. import atomic
from ..errors import CalibkitError
from ..images import read_image

RIG_FORMAT = "calibkit-laser-rig"
RIG_VERSION = 1
HEIGHTS_M = (0.8, 8.0)  # the search range of the ceiling height above the camera, m
BAND_PX = 4.0  # half-width of the search band about the curve, px (plus 3 sigma of the model and the rig)
OUTER_BAND_PX = 15.0  # blobs up to here are measured and reported (as off the curve), never chosen
TOPHAT_RADIUS_PX = 7  # white top-hat disk: larger than a laser dot with its glow
ROI_MARGIN_PX = 26  # region of interest: the curve's bounding box plus this
WIN_PX = 15  # half-size of a candidate's measuring window
OVERLAP_MIN_PX = 3  # another bright peak this far or more from a candidate, but ...
OTHER_MIN_PX = 10  # ... closer than this, overlaps its glow (refused); farther ones are masked out of
OTHER_MASK_PX = 5.5  # its window by a disk of this radius (and its point reflection)
CENTROID_FLOOR_PX = 0.02  # systematic floor of the centre's error, px (see _sigma_px)
ASYM_GAIN = 0.3  # px of systematic error of the centre per unit of asymmetry (see _sigma_px)
SAT = 250  # grey level counted as saturated
SYMFIT = True  # refine the centroid to the symmetric centre of the unsaturated flanks
NOISE_DRAWS = 12  # noise draws for the centroid's noise sigma

# credibility gates of a candidate (grey levels of an 8-bit image, px). Set on rendered
# rooms (laser dots, red glints, red lamp rims, lamps, windows; benchmarks/bench_laser.py
# measures them on other seeds): a laser dot's half-maximum core is 25-52 px, round, its
# red glow (radius of the red region) 6.4-8.3 px; a glint's glow 2.2-5 px.
MIN_PEAK = 10.0  # white top-hat of the mean of B, G, R at the blob, above its surroundings
MAX_AREA_PX = 160  # half-maximum region of that top-hat: a dot is small
MIN_AREA_PX = 12
MIN_AXIS_RATIO = 0.55  # minor / major axis of that region: a dot is round
MIN_RED = 15.0  # red dominance R - max(G, B) above the background, at its strongest in or just round the blob
RED_LEVEL = 10.0  # red dominance above the background that counts as red (for the red region)
MIN_RED_RADIUS = 6.0  # px: equivalent radius of the red region (the core filled in): a laser's glow
MIN_RED_AXIS_RATIO = 0.5  # the red region is round too (a lamp's red rim is a line)
MIN_HALO = 8.0  # mean red dominance above the background in the ring just outside the core
MAX_ASYMMETRY = 0.09  # point asymmetry of the background-subtracted blob about its centroid (clean dots < 0.06)
MAX_RING_SATURATED = 0.5  # fraction of saturated pixels in the background ring (a lamp beside it)
AMBIGUOUS_RATIO = 0.5  # a second credible blob scoring above this fraction of the best: refuse


# ---- the rig ------------------------------------------------------------------------------

@dataclass(frozen=True)
class LaserRig:
    """Where the laser is and where it points, in the camera frame (module docstring).

    baseline_m : the origin's distance along camera +x (used when offset_m is None).
    tilt_deg : lean towards camera +x (about camera y); side_tilt_deg : towards +y.
    offset_m : the beam's origin (x, y, z), m, replacing (baseline_m, 0, 0).
    tilt_sigma_deg, side_tilt_sigma_deg : 1-sigma uncertainty of a calibrated direction
    (0 for a nominal rig). calibration : what :func:`calibrate_rig` measured (or None).
    """
    baseline_m: float = 0.22
    tilt_deg: float = 0.0
    side_tilt_deg: float = 0.0
    offset_m: tuple | None = None
    tilt_sigma_deg: float = 0.0
    side_tilt_sigma_deg: float = 0.0
    calibration: dict | None = field(default=None, compare=False, hash=False)

    def __post_init__(self):
        if self.offset_m is not None:
            off = tuple(float(v) for v in self.offset_m)
            if len(off) != 3 or not all(math.isfinite(v) for v in off):
                raise CalibkitError(f"laser offset {self.offset_m}: need three finite numbers (x, y, z), m")
            object.__setattr__(self, "offset_m", off)
        vals = {"baseline_m": self.baseline_m, "tilt_deg": self.tilt_deg, "side_tilt_deg": self.side_tilt_deg,
                "tilt_sigma_deg": self.tilt_sigma_deg, "side_tilt_sigma_deg": self.side_tilt_sigma_deg}
        for k, v in vals.items():
            try:
                fv = float(v)
            except (TypeError, ValueError):
                fv = float("nan")
            if isinstance(v, (bool, str)) or not math.isfinite(fv):
                raise CalibkitError(f"laser {k} = {v!r}: must be a finite number")
            object.__setattr__(self, k, fv)
        if abs(self.tilt_deg) >= 30 or abs(self.side_tilt_deg) >= 30:
            raise CalibkitError(f"laser tilt {self.tilt_deg:g}, {self.side_tilt_deg:g} deg: "
                                "more than 30 degrees off the optical axis is not a height laser")
        if self.tilt_sigma_deg < 0 or self.side_tilt_sigma_deg < 0:
            raise CalibkitError("laser tilt sigmas must be >= 0")
        o = self.origin
        if math.hypot(o[0], o[1]) < 0.005:
            raise CalibkitError(f"laser origin ({o[0]:g}, {o[1]:g}, {o[2]:g}) m: it must be at least 5 mm beside "
                                "the optical axis (the baseline gives the height)")

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.offset_m if self.offset_m is not None else (self.baseline_m, 0.0, 0.0), float)

    @property
    def direction(self) -> np.ndarray:
        d = np.array([math.tan(math.radians(self.tilt_deg)), math.tan(math.radians(self.side_tilt_deg)), 1.0])
        return d / np.linalg.norm(d)

    @property
    def baseline(self) -> float:
        """The origin's distance from the optical axis, m."""
        o = self.origin
        return float(math.hypot(o[0], o[1]))

    def to_dict(self) -> dict:
        return {"format": RIG_FORMAT, "version": RIG_VERSION,
                "frame": "camera: x right, y down, z along the optical axis (up); metres; degrees in *_deg",
                "baseline_m": self.baseline_m, "tilt_deg": self.tilt_deg, "side_tilt_deg": self.side_tilt_deg,
                "offset_m": None if self.offset_m is None else list(self.offset_m),
                "tilt_sigma_deg": self.tilt_sigma_deg, "side_tilt_sigma_deg": self.side_tilt_sigma_deg,
                "origin_m": [float(v) for v in self.origin], "direction": [float(v) for v in self.direction],
                "calibration": self.calibration}

    @classmethod
    def from_dict(cls, d, where="rig") -> "LaserRig":
        if not isinstance(d, dict) or d.get("format") != RIG_FORMAT:
            raise CalibkitError(f"{where}: not a calibkit laser rig file (format is not {RIG_FORMAT!r})")
        if d.get("version") != RIG_VERSION:
            raise CalibkitError(f"{where}: laser rig version {d.get('version')!r} unknown (this calibkit reads "
                                f"version {RIG_VERSION})")
        try:
            return cls(d["baseline_m"], d.get("tilt_deg", 0.0), d.get("side_tilt_deg", 0.0), d.get("offset_m"),
                       d.get("tilt_sigma_deg", 0.0), d.get("side_tilt_sigma_deg", 0.0), d.get("calibration"))
        except KeyError as e:
            raise CalibkitError(f"{where}: missing field {e.args[0]!r}") from None
        except CalibkitError as e:
            raise CalibkitError(f"{where}: {e}") from None


def save_rig(rig: LaserRig, path) -> Path:
    """Write the rig as JSON, atomically."""
    return atomic.write_json(path, rig.to_dict())


def load_rig(path) -> LaserRig:
    import json
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibkitError(f"{path}: no such laser rig file") from None
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise CalibkitError(f"{path}: cannot read the laser rig file ({e.__class__.__name__})") from None
    return LaserRig.from_dict(doc, str(path))


# ---- geometry ------------------------------------------------------------------------------

def triangulate(rays, origin, direction):
    """The point of the beam line origin + t direction that camera rays (N, 3) (from the
    camera centre) see best: the ray is projected into the plane through the camera
    centre and the beam, and intersected with the beam there. That point is the one whose
    direction from the camera is closest in angle to the ray (the maximum-likelihood
    point for an isotropic angular error); where the ray meets the beam it is the
    intersection, and for a beam parallel to the axis at baseline b it gives
    H = b / tan(theta) whatever the ray's error across the plane (the 3D closest point
    of the two lines, at these near-parallel angles, would move about 1 cm in height
    per cm of miss). Returns (height_m (N,) = z of that point, miss_m (N,) = its distance
    from the ray, t (N,) along the beam, s (N,) its range along the ray). NaN where the
    ray is parallel to the beam or NaN."""
    r = np.asarray(rays, float).reshape(-1, 3)
    o = np.asarray(origin, float)
    d = np.asarray(direction, float)
    d = d / np.linalg.norm(d)
    n = np.cross(o, d)
    n = n / np.linalg.norm(n)  # the plane's normal (the rig keeps the beam off the camera centre)
    with np.errstate(invalid="ignore", divide="ignore"):
        rn = r / np.linalg.norm(r, axis=1, keepdims=True)
        rp = rn - (rn @ n)[:, None] * n
        rp = rp / np.linalg.norm(rp, axis=1, keepdims=True)
        b = rp @ d
        den = 1.0 - b * b
        ro, do = rp @ o, float(d @ o)
        s = (ro - b * do) / den
        t = (b * ro - do) / den
        P = o + t[:, None] * d
        miss = np.linalg.norm(P - np.einsum("ij,ij->i", P, rn)[:, None] * rn, axis=1)
        h = o[2] + t * d[2]
    bad = ~(den > 1e-12)
    h[bad] = miss[bad] = t[bad] = s[bad] = np.nan
    return h, miss, t, s


def _height_fn(order):
    """jax: H(q (2,), xi (reduced intrinsics), base params, tilts (2,), origin, rho_max), the
    triangulated height as a differentiable function of the pixel, the optimised
    intrinsics and the rig's two tilt angles (radians)."""
    from .._jax import jax, jnp
    from ..lens import ocam

    def height(q, dxi, params, ang, origin, rho_max):
        # dxi perturbs (a0, a2..aN, cx, cy, c, e); e's perturbation moves d too (calibkit's gauge d = e)
        dp = jnp.concatenate([dxi[:order + 3], dxi[order + 3:order + 4], dxi[order + 3:order + 4]])
        v, _ = ocam.cam2world(params + dp, order, q[None, :], rho_max)
        r = v[0]
        d = jnp.stack([jnp.tan(ang[0]), jnp.tan(ang[1]), 1.0])
        d = d / jnp.linalg.norm(d)
        n = jnp.cross(origin, d)
        n = n / jnp.linalg.norm(n)
        rp = r - (r @ n) * n  # into the plane of the camera centre and the beam (as triangulate)
        rp = rp / jnp.linalg.norm(rp)
        b = rp @ d
        ro, do = rp @ origin, d @ origin
        t = (b * ro - do) / (1.0 - b * b)
        return origin[2] + t * d[2]

    grad = jax.jit(jax.grad(height, argnums=(0, 1, 3)))
    return jax.jit(height), grad


@lru_cache(maxsize=8)
def _height_fns(order):
    return _height_fn(order)


def height_sigma(model, rig: LaserRig, px, sigma_px):
    """1-sigma height uncertainty (m) of a dot at pixel px (2,) with isotropic centroid
    uncertainty sigma_px, and its parts: {'pixel_m', 'model_m' (None when the model has
    no stdev), 'rig_m', 'dH_dpx' (m/px, (2,))}. The model term is a diagonal covariance
    over the optimised intrinsics from model.stdev: it ignores their correlations."""
    from .._jax import jnp
    from ..calibration import refine
    order = model.order
    _, grad = _height_fns(order)
    ang = np.radians([rig.tilt_deg, rig.side_tilt_deg])
    nred = order + 4
    gq, gxi, gang = (np.asarray(g) for g in grad(jnp.asarray(px, float), jnp.zeros(nred), jnp.asarray(model.params),
                                                  jnp.asarray(ang), jnp.asarray(rig.origin), model.rho_max))
    pixel = float(np.linalg.norm(gq) * sigma_px)
    model_m = None
    if model.stdev is not None:
        sd = refine.reduced_params(model.stdev, order)
        model_m = float(np.sqrt(np.sum((gxi * sd) ** 2)))
    rig_m = float(np.sqrt((gang[0] * math.radians(rig.tilt_sigma_deg)) ** 2
                          + (gang[1] * math.radians(rig.side_tilt_sigma_deg)) ** 2))
    total = math.sqrt(pixel ** 2 + (model_m or 0.0) ** 2 + rig_m ** 2)
    return total, {"pixel_m": pixel, "model_m": model_m, "rig_m": rig_m, "dH_dpx": [float(v) for v in gq]}


_curve_cache = {}


def laser_curve(model, rig: LaserRig, heights=HEIGHTS_M, n=400):
    """The image of the dot as the ceiling height runs over heights (geometric steps):
    (H (M,), px (M, 2)), only the points that project inside the image."""
    key = (model.lensmodel, np.asarray(model.params).tobytes(), tuple(model.image_size), model.rho_max,
           model.theta_max, rig.origin.tobytes(), rig.direction.tobytes(), tuple(heights), n)
    if key in _curve_cache:
        return _curve_cache[key]
    lo, hi = (float(v) for v in heights)
    if not 0 < lo < hi:
        raise CalibkitError(f"heights {heights}: need 0 < low < high, m")
    H = np.geomspace(lo, hi, n)
    o, d = rig.origin, rig.direction
    if d[2] <= 1e-6:
        raise CalibkitError("the laser does not point up")
    t = (H - o[2]) / d[2]
    pts = o + t[:, None] * d
    q = _project(model, pts)
    w, h = model.image_size
    ok = np.all(np.isfinite(q), axis=1) & (q[:, 0] >= 0) & (q[:, 0] <= w - 1) & (q[:, 1] >= 0) & (q[:, 1] <= h - 1)
    ok &= t > 0
    out = (H[ok], q[ok])
    if len(_curve_cache) > 16:
        _curve_cache.clear()
    _curve_cache[key] = out
    return out


def _project(model, pts):
    """Exact world2cam of (N, 3) points, padded to a multiple of 64 rows (few jax shapes)."""
    pts = np.asarray(pts, float).reshape(-1, 3)
    n = len(pts)
    m = max(64, -(-n // 64) * 64)
    pad = np.concatenate([pts, np.tile([0.0, 0.0, 1.0], (m - n, 1))])
    return model.world2cam(pad, exact=True)[:n]


def _model_band_sigma(model, rig, heights):
    """The model's 1-sigma uncertainty (px) of where the dot lands, at the middle of the
    laser's curve: the model term of :func:`height_sigma` there (diagonal covariance from
    model.stdev, correlations ignored) over the height's sensitivity to the pixel, i.e.
    the along-curve part, taken as isotropic; 0 without stdev."""
    if model.stdev is None:
        return 0.0
    key = ("band", model.lensmodel, np.asarray(model.params).tobytes(), np.asarray(model.stdev).tobytes(),
           rig.origin.tobytes(), rig.direction.tobytes(), tuple(heights))
    if key not in _curve_cache:
        H = math.sqrt(heights[0] * heights[1])
        o, d = rig.origin, rig.direction
        q = _project(model, o + (H - o[2]) / d[2] * d)[0]
        sig = 0.0
        if np.all(np.isfinite(q)):
            _, parts = height_sigma(model, rig, q, 0.0)
            g = float(np.hypot(*parts["dH_dpx"]))
            sig = parts["model_m"] / g if g > 0 and parts["model_m"] is not None else 0.0
        _curve_cache[key] = sig if math.isfinite(sig) else 0.0
    return _curve_cache[key]


def _curve_distance(curve_px, p):
    """Distance (px) of points p (N, 2) to the polyline curve_px (M, 2) and the index
    (fractional) of the closest point along it."""
    a, b = curve_px[:-1], curve_px[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    p = np.asarray(p, float).reshape(-1, 2)
    u = np.clip(np.einsum("nmk,mk->nm", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    c = a[None] + u[..., None] * ab[None]
    dist = np.linalg.norm(p[:, None, :] - c, axis=2)
    j = np.argmin(dist, axis=1)
    return dist[np.arange(len(p)), j], j + u[np.arange(len(p)), j]


# ---- detection -----------------------------------------------------------------------------

@dataclass
class Candidate:
    """One blob near the laser's curve, as measured: px (full-image pixels; the sub-pixel
    centroid when it could be measured), dist_px from the curve, the height its ray
    gives (None if it does not meet the beam), score, credible, reject (why not
    credible; '' if credible) and the features (see _measure)."""
    px: list
    dist_px: float
    height_m: float | None
    score: float
    credible: bool
    reject: str
    features: dict = field(default_factory=dict)


@dataclass
class DotResult:
    """What :func:`find_dot` found. ok False: no credible dot (reason says why), and
    dot_px, height_m, sigma_m are None: never a made-up height."""
    ok: bool
    reason: str
    dot_px: list | None = None
    height_m: float | None = None
    sigma_m: float | None = None
    confidence: float = 0.0
    sigma_px: float | None = None
    sigma_parts: dict | None = None
    miss_m: float | None = None
    candidates: list = field(default_factory=list)
    seconds: float = 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["candidates"] = [asdict(c) if not isinstance(c, dict) else c for c in self.candidates]
        return d


def _as_bgr8(image, model):
    """Check an image against the model and return it as (H, W, 3) uint8 BGR."""
    if not isinstance(image, np.ndarray):
        raise CalibkitError(f"the image must be a numpy array, not {type(image).__name__}")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        raise CalibkitError("a grey-level image: the laser dot is found by its red colour, it needs a colour image")
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise CalibkitError(f"image of shape {image.shape}: need (H, W, 3) BGR")
    w, h = model.image_size
    if image.shape[:2] != (h, w):
        raise CalibkitError(f"the image is {image.shape[1]}x{image.shape[0]} px but the model is for {w}x{h}: "
                            "use the model calibrated for this camera and resolution")
    image = image[:, :, :3]
    if image.dtype == np.uint16:
        image = (image.astype(np.float32) / 257.0 + 0.5).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise CalibkitError(f"image of type {image.dtype}: need 8- or 16-bit")
    return image


def _noise_sigma(ch, sat_mask):
    """Robust noise level of one channel: MAD of horizontal neighbour differences / sqrt 2,
    over unsaturated pixel pairs."""
    dx = np.diff(ch, axis=1)
    ok = ~(sat_mask[:, 1:] | sat_mask[:, :-1])
    v = dx[ok]
    if v.size < 50:
        return 2.0
    return max(float(1.4826 * np.median(np.abs(v - np.median(v))) / math.sqrt(2)), 0.5)


def _measure(roi, tI, e, x0, y0, others=()):
    """Measure the blob at ROI pixel (x0, y0): a dict of features, the sub-pixel centre
    (x, y, context for its noise; ROI coordinates) or None, and a reject reason ('' if
    none). tI : white top-hat of the mean of the three channels; e : red dominance
    R - max(G, B); others : the other bright peaks (x, y) of the region: those at least
    OTHER_MIN_PX away are masked out of the window (a disk of OTHER_MASK_PX and its
    point reflection, so the centre stays unbiased)."""
    from skimage.measure import label
    Hh, Ww = tI.shape
    xa, xb = max(x0 - WIN_PX, 0), min(x0 + WIN_PX + 1, Ww)
    ya, yb = max(y0 - WIN_PX, 0), min(y0 + WIN_PX + 1, Hh)
    t = tI[ya:yb, xa:xb]
    ee = e[ya:yb, xa:xb]
    win = roi[ya:yb, xa:xb].astype(np.float32)
    cx, cy = x0 - xa, y0 - ya
    yy, xx = np.mgrid[0:t.shape[0], 0:t.shape[1]]
    peak = float(t[cy, cx])
    excl = np.zeros(t.shape, bool)
    overlap = None
    for ox, oy in others:
        dd = math.hypot(ox - x0, oy - y0)
        if OVERLAP_MIN_PX <= dd < OTHER_MIN_PX and overlap is None:
            overlap = dd
        if OTHER_MIN_PX <= dd <= 2 * WIN_PX:
            excl |= (xx - (ox - xa)) ** 2 + (yy - (oy - ya)) ** 2 <= OTHER_MASK_PX ** 2
    if excl.any():  # and the point reflections about the peak
        ey, ex = np.nonzero(excl)
        rx_, ry_ = 2 * cx - ex, 2 * cy - ey
        ok_ = (rx_ >= 0) & (rx_ < t.shape[1]) & (ry_ >= 0) & (ry_ < t.shape[0])
        excl[ry_[ok_], rx_[ok_]] = True
    t = np.where(excl, 0.0, t)
    f = {"peak": peak, "area_px": 0, "axis_ratio": 0.0, "red": 0.0, "halo": 0.0, "red_area_px": 0,
         "red_radius": 0.0, "red_axis_ratio": 0.0, "red_edge": False, "ring_saturated": 0.0, "asymmetry": None}
    lab = label(t > 0.5 * peak, connectivity=2)
    m = lab == lab[cy, cx]
    area = int(m.sum())
    f["area_px"] = area
    edge = m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any()
    my, mx = yy[m].astype(float), xx[m].astype(float)
    cov = np.cov(np.stack([mx, my])) if area > 2 else np.eye(2)
    ev = np.linalg.eigvalsh(cov + 1e-9 * np.eye(2))
    f["axis_ratio"] = float(math.sqrt(max(ev[0], 0) / ev[1])) if ev[1] > 0 else 1.0
    r_eq = math.sqrt(area / math.pi)
    mcx, mcy = (float(mx.mean()), float(my.mean())) if area else (float(cx), float(cy))
    rr = np.hypot(xx - mcx, yy - mcy)
    ring = (rr >= WIN_PX - 4) & (rr <= WIN_PX) & ~excl
    sat = np.max(win, axis=2) >= SAT
    f["ring_saturated"] = float(sat[ring].mean()) if ring.any() else 1.0
    bg_e = float(np.median(ee[ring])) if ring.any() else 0.0
    de = ee - bg_e
    near = rr <= r_eq + 3
    f["red"] = float(np.max(de[near])) if near.any() else 0.0
    # the red region: red dominance above RED_LEVEL (lightly smoothed), the parts touching
    # the blob, its white core filled in. A laser's red rim and glow make a large round
    # disk; a glint's is small, a lamp's red rim is a line running out of the window.
    from scipy import ndimage
    des = np.where(excl, 0.0, cv2.GaussianBlur(de, (0, 0), 0.7))
    lr, _ = ndimage.label(des > RED_LEVEL, structure=np.ones((3, 3)))
    touch = np.unique(lr[(rr <= r_eq + 2) & (lr > 0)])
    red = ndimage.binary_fill_holes(np.isin(lr, touch) & (lr > 0) | m)
    f["red_area_px"] = int(red.sum())
    f["red_radius"] = round(math.sqrt(f["red_area_px"] / math.pi), 2)
    ry, rx = yy[red].astype(float), xx[red].astype(float)
    if len(rx) > 2:
        ev = np.linalg.eigvalsh(np.cov(np.stack([rx, ry])) + 1e-9 * np.eye(2))
        f["red_axis_ratio"] = float(math.sqrt(max(ev[0], 0) / ev[1]))
        red_c = np.array([rx.mean(), ry.mean()])
    else:
        f["red_axis_ratio"], red_c = 0.0, np.array([mcx, mcy])
    f["red_edge"] = bool(red[0, :].any() or red[-1, :].any() or red[:, 0].any() or red[:, -1].any())
    halo = (rr >= r_eq + 1) & (rr <= r_eq + 4) & ~excl
    f["halo"] = float(np.mean(de[halo])) if halo.any() else 0.0
    if edge:
        return f, None, "extended bright structure (a lamp, window or edge), not a dot"
    if overlap is not None:
        return f, None, f"another bright spot {overlap:.0f} px away overlaps its glow: its centre would be biased"
    ringu = ring & ~sat
    if ringu.sum() < 10:
        return f, None, "no unsaturated background around it"
    sig_w = r_eq + 2.0
    got = _centroid(win, ringu, (mcx, mcy), sig_w, excl)
    if got is None:
        return f, None, "no signal above the background"
    c, wgt = got
    # point symmetry about the centroid: a clean dot is symmetric; a glint or an edge
    # overlapping it, or a background the plane does not follow, is not
    M = np.array([[-1.0, 0.0, 2 * c[0]], [0.0, -1.0, 2 * c[1]]])
    rot = cv2.warpAffine(wgt.astype(np.float32), M, (wgt.shape[1], wgt.shape[0]), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    inside = (np.hypot(xx - c[0], yy - c[1]) <= min(WIN_PX - 1, f["red_radius"] + 2)) & ~excl
    f["asymmetry"] = round(float(np.sum(np.abs(wgt - rot)[inside]) / max(np.sum((wgt + rot)[inside]), 1e-9)), 4)
    ctx = {"win": win, "ring": ringu, "c": c, "sig_w": sig_w, "radius": min(WIN_PX - 2, f["red_radius"] + 2),
           "symmetric": False, "excl": excl, "offset": (xa, ya)}
    return f, (c[0] + xa, c[1] + ya, ctx), ""


def _refine(ctx):
    """The candidate's centre refined by :func:`_symmetric_centre` (in place in ctx);
    returns it in ROI coordinates."""
    if SYMFIT and not ctx["symmetric"]:
        cs = _symmetric_centre(ctx["win"], ctx["ring"], ctx["c"], ctx["radius"], excl=ctx["excl"])
        if cs is not None:
            ctx["c"], ctx["symmetric"] = cs, True
    return ctx["c"][0] + ctx["offset"][0], ctx["c"][1] + ctx["offset"][1]


def _centroid(win, ring, c0, sig_w, excl=None):
    """Sub-pixel centre of the blob in a window (h, w, 3) float: R + G + B above a plane
    fitted to the background ring (a quadric was tried: it extrapolates worse beside a
    lamp's glow), weighted by a Gaussian window (sigma sig_w) re-centred until it
    settles. Returns (centre (2,), weights) or None when nothing is above the plane."""
    I = win.sum(axis=2)
    yy, xx = np.mgrid[0:I.shape[0], 0:I.shape[1]]
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]]).astype(float)
    coef, *_ = np.linalg.lstsq(A, I[ring].astype(float), rcond=None)
    wgt = np.maximum(I - (coef[0] + coef[1] * xx + coef[2] * yy), 0.0)
    if excl is not None:
        wgt[excl] = 0.0
    c = np.array(c0, float)
    for _ in range(30):
        ww = wgt * np.exp(-((xx - c[0]) ** 2 + (yy - c[1]) ** 2) / (2 * sig_w ** 2))
        s = ww.sum()
        if s <= 0:
            return None
        cn = np.array([(ww * xx).sum() / s, (ww * yy).sum() / s])
        done = np.hypot(*(cn - c)) < 1e-4
        c = cn
        if done:
            break
    return c, wgt


def _symmetric_centre(win, ring, c0, radius, iters=2, excl=None):
    """Refine the centre as the point of symmetry of the blob's unsaturated flanks.

    A dot on a sloping background saturates further out on the bright side, which pulls
    a plain centroid towards the dark side (0.1-0.15 px on bright ceilings). Per channel,
    with a plane fitted to the background ring subtracted, the centre c minimises the sum
    over the disk of (J(x) - J(2c - x))^2 over the pixel pairs where neither sample is
    saturated (the pairs chosen at the current centre, twice). Returns c (2,) or None."""
    from scipy.ndimage import map_coordinates
    from scipy.optimize import least_squares
    h, w = win.shape[:2]
    yy, xx = np.mgrid[0:h, 0:w]
    A = np.column_stack([np.ones(int(ring.sum())), xx[ring], yy[ring]]).astype(float)
    chans = []
    for k in range(3):
        ch = win[:, :, k].astype(np.float64)
        coef, *_ = np.linalg.lstsq(A, ch[ring], rcond=None)
        chans.append((ch - (coef[0] + coef[1] * xx + coef[2] * yy), (ch < SAT) if excl is None else (ch < SAT) & ~excl))
    c = np.array(c0, float)
    for _ in range(iters):
        sel = np.hypot(xx - c[0], yy - c[1]) <= radius
        pairs = []
        for J, live in chans:
            ok = sel & live
            rx, ry = 2 * c[0] - xx, 2 * c[1] - yy
            inside = (rx >= 0) & (rx <= w - 1) & (ry >= 0) & (ry <= h - 1)
            lv = map_coordinates(live.astype(float), [np.clip(ry, 0, h - 1), np.clip(rx, 0, w - 1)], order=1)
            ok &= inside & (lv > 0.999)  # all four neighbours of the reflected sample unsaturated
            if ok.sum() >= 8:
                pairs.append((J, xx[ok].astype(float), yy[ok].astype(float), J[ok]))
        if not pairs:
            return None

        def res(p):
            out = []
            for J, px, py, Jv in pairs:
                out.append(Jv - map_coordinates(J, [2 * p[1] - py, 2 * p[0] - px], order=1, mode="nearest"))
            return np.concatenate(out)

        sol = least_squares(res, c, diff_step=1e-3)
        if not sol.success or np.hypot(*(sol.x - c0)) > 1.5:
            return None
        c = sol.x
    return c


def _centroid_noise(ctx, sigma_n, n=NOISE_DRAWS, seed=0):
    """1-sigma (per axis, px) of the centre from the image noise: the measurement
    (background planes, the symmetric centre from the found one, one pass) repeated on the
    window with n draws of Gaussian noise of the measured level added to its unsaturated
    samples (saturated ones carry no noise), rounded and clipped as the camera would.
    Seeded: the same image gives the same sigma."""
    rng = np.random.default_rng(seed)
    win = ctx["win"]
    live = win < SAT
    cs = []
    for _ in range(n):
        noisy = np.where(live, np.clip(np.rint(win + rng.normal(0.0, sigma_n, win.shape)), 0, 255), win)
        if ctx["symmetric"]:
            c = _symmetric_centre(noisy, ctx["ring"], ctx["c"], ctx["radius"], iters=1, excl=ctx["excl"])
        else:
            got = _centroid(noisy, ctx["ring"], ctx["c"], ctx["sig_w"], ctx["excl"])
            c = None if got is None else got[0]
        if c is not None:
            cs.append(c)
    if len(cs) < n // 2:
        return float("inf")
    cs = np.array(cs)
    return float(np.sqrt(np.mean(np.sum((cs - ctx["c"]) ** 2, axis=1)) / 2))


def _gates(f, dist, band):
    if dist > band:
        return f"{dist:.1f} px off the laser's curve (band {band:.1f} px)"
    if f["peak"] < MIN_PEAK:
        return f"too faint (peak {f['peak']:.0f} < {MIN_PEAK:.0f})"
    if f["area_px"] > MAX_AREA_PX:
        return f"too large ({f['area_px']} px > {MAX_AREA_PX})"
    if f["area_px"] < MIN_AREA_PX:
        return f"too small ({f['area_px']} px < {MIN_AREA_PX})"
    if f["axis_ratio"] < MIN_AXIS_RATIO:
        return f"elongated (axis ratio {f['axis_ratio']:.2f} < {MIN_AXIS_RATIO})"
    if f["ring_saturated"] > MAX_RING_SATURATED:
        return f"beside a saturated area ({100 * f['ring_saturated']:.0f}% of its ring)"
    if f["red"] < MIN_RED:
        return f"not red (red dominance {f['red']:.0f} < {MIN_RED:.0f})"
    if f["red_radius"] < MIN_RED_RADIUS:
        return (f"its red glow is too small (radius {f['red_radius']:.1f} < {MIN_RED_RADIUS:.1f} px): "
                "a glint, not the laser")
    if f["red_edge"]:
        return "its red region runs out of the window: a red line or area (a lamp's rim?), not a dot"
    if f["red_axis_ratio"] < MIN_RED_AXIS_RATIO:
        return f"its red region is elongated (axis ratio {f['red_axis_ratio']:.2f} < {MIN_RED_AXIS_RATIO})"
    if f["halo"] < MIN_HALO:
        return f"no red glow around it (halo {f['halo']:.0f} < {MIN_HALO:.0f}): a glint, not the laser"
    if f["asymmetry"] is not None and f["asymmetry"] > MAX_ASYMMETRY:
        return (f"lopsided (asymmetry {f['asymmetry']:.2f} > {MAX_ASYMMETRY}): something overlaps the dot or the "
                "background is not flat (a lamp beside it); its centre would be biased")
    return ""


def _score(f, dist, band):
    """Larger is more dot-like: red halo and red dominance, damped off the curve."""
    return float((f["halo"] + 0.25 * f["red"]) * max(0.0, 1.0 - 0.5 * (dist / band) ** 2))


def find_dot(image_bgr, model, rig: LaserRig | None = None, *, band_px=None, heights=HEIGHTS_M) -> DotResult:
    """Find the laser dot near its curve in a BGR image and triangulate the height.

    image_bgr : (H, W, 3) uint8 (or uint16) BGR at the model's image size (else
    CalibkitError, as for a grey image). band_px : half-width of the search band, px
    (None: BAND_PX plus 3 sigma of the model's projection at the curve and of the rig's
    calibrated direction, in pixels). heights : the range searched, m above the camera
    (a level camera: the ceiling is the plane z = H of the camera frame).
    Returns a :class:`DotResult`; ok False with the reason when no credible dot is found.
    """
    from skimage.feature import peak_local_max
    from skimage.morphology import disk, white_tophat
    t0 = time.perf_counter()
    rig = LaserRig() if rig is None else rig
    img = _as_bgr8(image_bgr, model)

    def fail(reason, cands=()):
        return DotResult(False, reason, candidates=list(cands), seconds=time.perf_counter() - t0)

    _, qc = laser_curve(model, rig, heights)
    if len(qc) < 2:
        return fail("the laser's curve (heights %g..%g m) falls outside the image" % tuple(heights))
    if band_px is None:
        band = BAND_PX + 3.0 * _model_band_sigma(model, rig, heights)
        if rig.tilt_sigma_deg or rig.side_tilt_sigma_deg:
            # a beam direction off by delta (rad) moves the dot by about H delta across a
            # ceiling H away: delta as seen from the camera, f_px delta on the image
            f_px = _px_per_rad(model, qc)
            band += 3.0 * f_px * math.radians(math.hypot(rig.tilt_sigma_deg, rig.side_tilt_sigma_deg))
    else:
        band = float(band_px)
    outer = max(OUTER_BAND_PX, band + 5.0)
    h, w = img.shape[:2]
    xa = max(int(math.floor(qc[:, 0].min() - ROI_MARGIN_PX)), 0)
    xb = min(int(math.ceil(qc[:, 0].max() + ROI_MARGIN_PX)) + 1, w)
    ya = max(int(math.floor(qc[:, 1].min() - ROI_MARGIN_PX)), 0)
    yb = min(int(math.ceil(qc[:, 1].max() + ROI_MARGIN_PX)) + 1, h)
    roi = img[ya:yb, xa:xb]
    B, G, R = (roi[:, :, k].astype(np.float32) for k in range(3))
    gray_max = int(roi.max())
    sat_all = np.min(roi, axis=2) >= SAT
    if gray_max < 25:
        return fail(f"the image is black around the laser's curve (brightest grey level {gray_max}): "
                    "under-exposed, or the lens is covered")
    if sat_all.mean() > 0.9:
        return fail("the image is saturated around the laser's curve: over-exposed")
    sigma_n = max(_noise_sigma(ch, ch >= SAT) for ch in (B, G, R))
    tI = white_tophat((B + G + R) / 3.0, disk(TOPHAT_RADIUS_PX))
    e = R - np.maximum(G, B)
    sm = cv2.GaussianBlur(tI, (0, 0), 1.0)
    thr = max(MIN_PEAK * 0.75, 5.0 * sigma_n)
    peaks = peak_local_max(sm, min_distance=3, threshold_abs=thr, exclude_border=False)
    qroi = qc - np.array([xa, ya])
    cands = []
    if len(peaks):
        dpk, _ = _curve_distance(qroi, peaks[:, ::-1].astype(float))
        others = [(int(x), int(y)) for y, x in peaks]
        for (py, px_), dk in zip(peaks, dpk):
            if dk > outer + 3:
                continue
            feats, cen, why = _measure(roi, tI, e, int(px_), int(py), others)
            if cen is None:
                q = np.array([px_ + xa, py + ya], float)
                dist = float(dk)
                sc = 0.0
            else:
                q = np.array([cen[0] + xa, cen[1] + ya])
                dist = float(_curve_distance(qc, q[None])[0][0])
                if dist > outer:
                    continue
                why = _gates(feats, dist, band)
                if not why:  # worth the finer centre (symmetric flanks)
                    rx, ry = _refine(cen[2])
                    q = np.array([rx + xa, ry + ya])
                    dist = float(_curve_distance(qc, q[None])[0][0])
                    why = _gates(feats, dist, band)
                sc = _score(feats, dist, band)
            hq = None
            ray = model.cam2world(q[None])
            if np.all(np.isfinite(ray)):
                hh, miss, tt, ss = triangulate(ray, rig.origin, rig.direction)
                if np.isfinite(hh[0]) and tt[0] > 0 and ss[0] > 0:
                    hq = float(hh[0])
            if not why and (hq is None or not heights[0] <= hq <= heights[1]):
                why = "its ray does not meet the beam within the height range"
            feats = {k: (round(v, 3) if isinstance(v, float) else v) for k, v in feats.items()}
            cands.append((Candidate([float(q[0]), float(q[1])], round(dist, 3), hq, round(sc, 2), not why, why,
                                    feats), cen))
    cands.sort(key=lambda c: (not c[0].credible, -c[0].score))
    uniq = []
    for c in cands:  # peaks of one blob converge to one centroid: keep its best measurement
        if all(math.hypot(c[0].px[0] - u[0].px[0], c[0].px[1] - u[0].px[1]) > 2.0 for u in uniq):
            uniq.append(c)
    cands = uniq
    shown = [c for c, _ in cands[:8]]
    good = [(c, cen) for c, cen in cands if c.credible]
    if not good:
        yy, xx = np.mgrid[0:roi.shape[0], 0:roi.shape[1]]
        near = np.zeros(roi.shape[:2], bool)
        for q in qroi[::4]:
            near |= (xx - q[0]) ** 2 + (yy - q[1]) ** 2 <= 36.0
        red_sat = float((R[near] >= SAT).mean())
        why = ""
        if red_sat > 0.5:
            why = (f"; the red channel is saturated over {100 * red_sat:.0f}% of the curve's surroundings "
                   "(over-exposed or a lamp's glow): a dot's colour cannot be seen there")
        if True:
            got = _white_core(roi, qroi, qc, band, sigma_n, (xa, ya), model, rig, heights)
            if isinstance(got, DotResult):
                return replace(got, seconds=time.perf_counter() - t0)
            why += f"; no colourless dot either: {got}"
        if not cands:
            return fail("no bright blob near the laser's curve (laser off, blocked, or outside the image)" + why)
        best = cands[0][0]
        return fail(f"no credible laser dot near its curve; best blob at ({best.px[0]:.1f}, {best.px[1]:.1f}): "
                    f"{best.reject}" + why, shown)
    (c1, cen1) = good[0]
    ratio = good[1][0].score / c1.score if len(good) > 1 and c1.score > 0 else 0.0
    if ratio > AMBIGUOUS_RATIO:
        c2 = good[1][0]
        return fail(f"ambiguous: two dot-like blobs on the laser's curve, at ({c1.px[0]:.1f}, {c1.px[1]:.1f}) "
                    f"and ({c2.px[0]:.1f}, {c2.px[1]:.1f})", shown)
    sigma_px = _sigma_px(_centroid_noise(cen1[2], sigma_n), c1.features["asymmetry"])
    sigma_m, parts = height_sigma(model, rig, c1.px, sigma_px)
    ray = model.cam2world(np.array([c1.px]))
    hh, miss, _, _ = triangulate(ray, rig.origin, rig.direction)
    conf = _confidence(c1, ratio, band)
    return DotResult(True, "", [round(v, 4) for v in c1.px], float(hh[0]), float(sigma_m), conf, sigma_px,
                     parts, float(miss[0]), shown, time.perf_counter() - t0)


WHITE_MIN_PEAK = 6.0   # white core in a red-saturated glow: top-hat of mean(G, B) above its surroundings
WHITE_AREA_PX = (6, 100)  # its half-maximum region (a laser core clipped at white; a glint's is smaller)
WHITE_FLOOR_PX = 0.6  # centre error of a core clipped at white on a sloping glow, px (0.1-0.75 px seen)
WHITE_CONFIDENCE = 0.3  # at most: identified by position, size and shape, not by colour


def _white_core(roi, qroi, qc, band, sigma_n, off, model, rig, heights):
    """The dot where a lamp's glow saturates the red channel round the laser's curve:
    there the dot cannot look red, only as a small white core on the glow's green and
    blue. Credible only if it is the one compact, round bump of mean(G, B) within the
    band, its ring's G and B unsaturated, and its ray meets the beam within ``heights``.
    Returns a DotResult (ok) or the reason (str) there is none."""
    from skimage.feature import peak_local_max
    from skimage.measure import label
    from skimage.morphology import disk, white_tophat
    J = roi[:, :, :2].astype(np.float32).mean(axis=2)
    t = cv2.GaussianBlur(white_tophat(J, disk(TOPHAT_RADIUS_PX)), (0, 0), 1.0)
    thr = max(WHITE_MIN_PEAK, 5.0 * sigma_n / math.sqrt(2))
    peaks = peak_local_max(t, min_distance=3, threshold_abs=thr, exclude_border=False)
    if not len(peaks):
        return "no white bump on the curve"
    d, _ = _curve_distance(qroi, peaks[:, ::-1].astype(float))
    near = peaks[d <= band + 3.0]
    if len(near) == 0:
        return "no white bump on the curve"
    if len(near) > 1:
        return f"{len(near)} white bumps on the curve: ambiguous"
    y0, x0 = (int(v) for v in near[0])
    Hh, Ww = t.shape
    xa, xb, ya, yb = max(x0 - WIN_PX, 0), min(x0 + WIN_PX + 1, Ww), max(y0 - WIN_PX, 0), min(y0 + WIN_PX + 1, Hh)
    tw = t[ya:yb, xa:xb]
    win = roi[ya:yb, xa:xb].astype(np.float32)
    lab = label(tw > 0.5 * tw[y0 - ya, x0 - xa], connectivity=2)
    m = lab == lab[y0 - ya, x0 - xa]
    area = int(m.sum())
    yy, xx = np.mgrid[0:tw.shape[0], 0:tw.shape[1]]
    if m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any():
        return "the white bump is an extended structure"
    if not WHITE_AREA_PX[0] <= area <= WHITE_AREA_PX[1]:
        return f"the white bump's core is {area} px (a laser's: {WHITE_AREA_PX[0]}..{WHITE_AREA_PX[1]})"
    ev = np.linalg.eigvalsh(np.cov(np.stack([xx[m], yy[m]]).astype(float)) + 1e-9 * np.eye(2))
    if math.sqrt(max(ev[0], 0) / ev[1]) < MIN_AXIS_RATIO:
        return "the white bump is elongated"
    c0 = (float(xx[m].mean()), float(yy[m].mean()))
    rr = np.hypot(xx - c0[0], yy - c0[1])
    ring_all = (rr >= WIN_PX - 4) & (rr <= WIN_PX)
    red_sat = float((win[:, :, 2][(rr >= 5) & (rr <= 9)] >= SAT).mean())
    if red_sat < 0.5:  # where the red can be seen, a dot must look red (the gates of _gates)
        return "not in a red-saturated glow, and not red"
    ring = ring_all & (np.max(win[:, :, :2], axis=2) < SAT)
    if ring.sum() < 10:
        return "no unsaturated green and blue round the white bump"
    r_eq = math.sqrt(area / math.pi)
    got = _centroid(win, ring, c0, r_eq + 2.0)
    if got is None:
        return "no signal above the background"
    c = got[0]
    ctx = {"win": win, "ring": ring, "c": c, "sig_w": r_eq + 2.0, "radius": r_eq + 2, "symmetric": False,
           "excl": None, "offset": (xa, ya)}
    q = np.array([c[0] + xa + off[0], c[1] + ya + off[1]])
    dist, fi = (float(v[0]) for v in _curve_distance(qc, q[None]))
    if dist > band:
        return f"the white bump is {dist:.1f} px off the curve (band {band:.1f} px)"
    # a core clipped at white on the glow's slope is biased towards the slope's foot,
    # across the curve as much as along it; the beam fixes the across part: the dot is
    # taken on the curve, at the centre's position along it
    j = min(int(fi), len(qc) - 2)
    q = qc[j] + (fi - j) * (qc[j + 1] - qc[j])
    hh, miss, tt, ss = triangulate(model.cam2world(q[None]), rig.origin, rig.direction)
    if not (np.isfinite(hh[0]) and tt[0] > 0 and ss[0] > 0 and heights[0] <= hh[0] <= heights[1]):
        return "the white bump's ray does not meet the beam within the height range"
    sigma_px = math.hypot(_sigma_px(_centroid_noise(ctx, sigma_n), None), WHITE_FLOOR_PX)
    sigma_m, parts = height_sigma(model, rig, q, sigma_px)
    feats = {"peak": round(float(tw[y0 - ya, x0 - xa]), 2), "area_px": area, "white_core": True}
    cand = Candidate([float(q[0]), float(q[1])], round(dist, 3), float(hh[0]), 0.0, True, "", feats)
    conf = round(WHITE_CONFIDENCE * (1.0 - 0.5 * (dist / band) ** 2), 3)
    return DotResult(True, "", [round(float(v), 4) for v in q], float(hh[0]), float(sigma_m), conf, sigma_px,
                     parts, float(miss[0]), [cand], 0.0)


def _sigma_px(noise_px, asymmetry):
    """The centre's 1-sigma pixel uncertainty (per axis): its noise (:func:`_centroid_noise`),
    a floor CENTROID_FLOOR_PX and a systematic part ASYM_GAIN x the blob's measured
    asymmetry, in quadrature. The two constants were set on rendered rooms (other seeds
    than benchmarks/bench_laser.py's, with glints beside the dot and lamps near it) so
    that error / sigma has an RMS of about 0.7 there and stays below 2."""
    return float(math.sqrt(noise_px ** 2 + CENTROID_FLOOR_PX ** 2 + (ASYM_GAIN * (asymmetry or 0.0)) ** 2))


def _px_per_rad(model, qc):
    """The lens's local scale near the curve, px per radian (for turning angles into a band)."""
    mid = qc[len(qc) // 2]
    v = model.cam2world(np.array([mid, mid + [1.0, 0.0], mid + [0.0, 1.0]]))
    a1 = math.acos(min(1.0, float(v[0] @ v[1])))
    a2 = math.acos(min(1.0, float(v[0] @ v[2])))
    return 2.0 / max(a1 + a2, 1e-9)


def _confidence(c, ratio, band):
    """0..1: the smallest margin above the gates (1 at twice a threshold, or at a quarter
    of the asymmetry limit), times how alone the dot is (1 - score ratio of the second
    credible blob) and how close it is to the curve."""
    f = c.features
    margins = [f["halo"] / (2 * MIN_HALO), f["red"] / (2 * MIN_RED), f["peak"] / (2 * MIN_PEAK),
               (f["red_radius"] - MIN_RED_RADIUS) / 2.0 + 0.5,
               (MAX_ASYMMETRY - (f["asymmetry"] or 0.0)) / (0.75 * MAX_ASYMMETRY)]
    margin = max(0.0, min(1.0, *margins))
    return float(round(margin * (1.0 - ratio) * (1.0 - 0.5 * (c.dist_px / band) ** 2), 3))


# ---- calibration of the rig ------------------------------------------------------------------

CAL_BAND_PX = 12.0  # calibration shots: a wider band, since the side tilt is not known yet
FITS = ("direction", "tilt", "line")


def _rig_from(x, fit, baseline_m, base_sigma=(0.0, 0.0), calibration=None):
    if fit == "tilt":
        return LaserRig(baseline_m, math.degrees(x[0]), 0.0, None, *base_sigma, calibration=calibration)
    if fit == "direction":
        return LaserRig(baseline_m, math.degrees(x[0]), math.degrees(x[1]), None, *base_sigma,
                        calibration=calibration)
    return LaserRig(float(math.hypot(x[2], x[3])), math.degrees(x[0]), math.degrees(x[1]),
                    (float(x[2]), float(x[3]), 0.0), *base_sigma, calibration=calibration)


def calibrate_rig(shots, model, baseline_m=0.22, fit="direction", heights=HEIGHTS_M):
    """Calibrate the laser's direction from shots at known ceiling heights.

    shots : [(image, height_m)], image a BGR array or an image path, height_m the ceiling
    above the camera centre (level camera). fit : 'direction' (default: origin fixed at
    (baseline_m, 0, 0), tilt and side tilt fitted; >= 1 shot, 3 recommended), 'tilt'
    (the tilt only), 'line' (origin x, y in the camera's z = 0 plane as well; >= 2
    shots at heights at least 0.3 m apart). Each shot's dot is found with the nominal rig
    (no tilt) in a wider band (CAL_BAND_PX) and must be unambiguous. The known height
    puts the dot at P = ray H / ray_z; the fit minimises the distances of the P to the
    beam line (scipy least_squares). Returns (LaserRig with tilt_sigma_deg /
    side_tilt_sigma_deg from the fit's covariance (the larger of the a-priori one from
    the dots' pixel uncertainties and the a-posteriori one from the residuals when there
    are more residuals than parameters), residuals: one dict per shot (image, height_m,
    height_fit_m, residual_m, miss_m, dot_px, sigma_m)). CalibkitError on bad input.
    """
    from scipy.optimize import least_squares
    if fit not in FITS:
        raise CalibkitError(f"fit {fit!r} unknown: use one of {', '.join(FITS)}")
    shots = list(shots)
    need = {"tilt": 1, "direction": 1, "line": 2}[fit]
    if len(shots) < need:
        raise CalibkitError(f"fit {fit!r} needs at least {need} shot(s) at known heights, got {len(shots)}")
    nominal = LaserRig(baseline_m)
    P, names, dots, sig_lat = [], [], [], []
    for i, shot in enumerate(shots):
        try:
            image, H = shot
        except (TypeError, ValueError):
            raise CalibkitError(f"shot {i}: need (image, height_m)") from None
        name = str(image) if not isinstance(image, np.ndarray) else f"shot {i}"
        if not isinstance(image, np.ndarray):
            image = read_image(image)
        try:
            H = float(H)
        except (TypeError, ValueError):
            raise CalibkitError(f"{name}: height {H!r} is not a number") from None
        if not heights[0] <= H <= heights[1]:
            raise CalibkitError(f"{name}: height {H:g} m is outside {heights[0]:g}..{heights[1]:g} m")
        try:
            r = find_dot(image, model, nominal, band_px=CAL_BAND_PX, heights=heights)
        except CalibkitError as e:
            raise CalibkitError(f"{name}: {e}") from None
        if not r.ok:
            raise CalibkitError(f"{name}: no credible laser dot for the calibration ({r.reason})")
        ray = model.cam2world(np.array([r.dot_px]))[0]
        P.append(ray * H / ray[2])
        names.append(name)
        dots.append((r.dot_px, r.sigma_px, H))
        # lateral uncertainty of P from the dot's pixel uncertainty: H sigma_theta
        sig_lat.append(H * r.sigma_px / _px_per_rad(model, np.array([r.dot_px, r.dot_px])))
    P = np.array(P)
    Hs = P[:, 2]
    if fit == "line" and np.ptp(Hs) < 0.3:
        raise CalibkitError(f"fit 'line' needs heights at least 0.3 m apart (got {Hs.min():g}..{Hs.max():g} m)")
    wts = 1.0 / np.maximum(np.array(sig_lat), 1e-6)

    def beam(x):
        if fit == "tilt":
            ang, o = (x[0], 0.0), np.array([baseline_m, 0.0, 0.0])
        elif fit == "direction":
            ang, o = (x[0], x[1]), np.array([baseline_m, 0.0, 0.0])
        else:
            ang, o = (x[0], x[1]), np.array([x[2], x[3], 0.0])
        d = np.array([math.tan(ang[0]), math.tan(ang[1]), 1.0])
        return o, d / np.linalg.norm(d)

    def resid(x):
        o, d = beam(x)
        v = P - o
        perp = v - (v @ d)[:, None] * d
        return (perp * wts[:, None]).ravel()

    x0 = {"tilt": [0.0], "direction": [0.0, 0.0], "line": [0.0, 0.0, baseline_m, 0.0]}[fit]
    sol = least_squares(resid, x0, method="lm" if 3 * len(P) >= len(x0) else "trf", x_scale="jac")
    J = sol.jac
    k = len(x0)
    dof = 2 * len(P) - k  # each point-line distance has 2 degrees of freedom
    try:
        cov = np.linalg.inv(J.T @ J)  # a priori: residuals weighted by their predicted sigma
    except np.linalg.LinAlgError:
        raise CalibkitError("the shots do not determine the laser's direction (degenerate geometry)") from None
    chi2 = float(np.sum(sol.fun ** 2))
    if dof > 0:
        cov = cov * max(1.0, chi2 / dof)
    sd = np.sqrt(np.diag(cov))
    sig = (math.degrees(sd[0]), math.degrees(sd[1]) if fit != "tilt" else 0.0)
    o, d = beam(sol.x)
    hfit, miss, _, _ = triangulate(P, o, d)
    res = [{"image": n, "height_m": float(Hk), "height_fit_m": float(hf), "residual_m": float(hf - Hk),
            "miss_m": float(ms), "dot_px": dp[0], "sigma_px": dp[1]}
           for n, Hk, hf, ms, dp in zip(names, Hs, hfit, miss, dots)]
    rms = float(np.sqrt(np.mean([r["residual_m"] ** 2 for r in res])))
    from ..lens.files import now_iso
    cal = {"date": now_iso(), "fit": fit, "shots": len(res), "height_rms_m": rms,
           "chi2_per_dof": None if dof <= 0 else chi2 / dof, "residuals": res,
           "note": "heights are the ceiling above the camera centre, camera level; the fit minimises the "
                   "distances of the dots' ceiling points to the beam line"}
    rig = _rig_from(sol.x, fit, baseline_m, sig, cal)
    return rig, res


# ---- commands ------------------------------------------------------------------------------------

def _result_doc(r: DotResult, image_path, model_path, rig, model) -> dict:
    doc = {"ok": r.ok, "reason": r.reason or None, "height_m": r.height_m, "sigma_m": r.sigma_m,
           "dot_px": r.dot_px, "confidence": r.confidence, "sigma_px": r.sigma_px, "sigma_parts": r.sigma_parts,
           "miss_m": r.miss_m, "image": str(image_path), "model": str(model_path),
           "rig": {k: v for k, v in rig.to_dict().items() if k not in ("calibration", "format", "version")},
           "candidates": [{"px": c.px, "dist_px": c.dist_px, "height_m": c.height_m, "score": c.score,
                           "credible": c.credible, "reject": c.reject or None} for c in r.candidates],
           "seconds": r.seconds,
           "conventions": "pixels (x = column, y = row), 0-based; camera frame x right, y down, z up the optical "
                          "axis; height_m = ceiling above the camera centre (level camera); sigma 1-sigma"}
    notes = []
    if r.ok and model.stdev is None:
        notes.append("the model file has no parameter stdev: sigma_m holds no model term")
    elif r.ok:
        notes.append("the model term uses the parameters' standard deviations as a diagonal covariance "
                     "(correlations ignored)")
    doc["notes"] = notes
    return doc


def cmd_laser(image_path, model_path, baseline_m=0.22, tilt_deg=0.0, as_json=False, rig_path=None,
              band_px=None) -> int:
    """`calibkit laser IMAGE --model M [--baseline 0.22] [--tilt DEG] [--rig RIG.json] [--json]`.

    rig_path (a file from `calibkit laser calibrate`) replaces baseline_m and tilt_deg.
    Prints the height, its 1-sigma uncertainty, the dot pixel and the confidence (or one
    JSON object: ok, reason, height_m, sigma_m, dot_px, confidence, sigma_px,
    sigma_parts, miss_m, image, model, rig, candidates, seconds, notes). Returns 0 when
    a dot is found, 1 when there is no credible dot (ok false and the reason; no height);
    bad input (unreadable image or model, grey image, an image size other than the
    model's) raises CalibkitError (the CLI prints it and exits 2).
    """
    import json
    from ..lens.files import load_model
    model = load_model(model_path)
    rig = load_rig(rig_path) if rig_path else LaserRig(baseline_m, tilt_deg)
    image = read_image(image_path)
    try:
        r = find_dot(image, model, rig, band_px=band_px)
    except CalibkitError as e:
        raise CalibkitError(f"{image_path}: {e}") from None
    doc = _result_doc(r, image_path, model_path, rig, model)
    if as_json:
        print(json.dumps(doc))
        return 0 if r.ok else 1
    if not r.ok:
        print(f"{image_path}: no laser dot: {r.reason}")
        return 1
    p = r.sigma_parts
    model_part = "no stdev in the model" if p["model_m"] is None else f"model {100 * p['model_m']:.1f} cm"
    print(f"{image_path}: ceiling {r.height_m:.3f} m +- {r.sigma_m:.3f} m (1 sigma) above the camera; "
          f"dot ({r.dot_px[0]:.2f}, {r.dot_px[1]:.2f}) px +- {r.sigma_px:.2f} px; confidence {r.confidence:.2f}")
    print(f"  sigma: pixel {100 * p['pixel_m']:.1f} cm, {model_part}, rig {100 * p['rig_m']:.1f} cm; "
          f"the ray misses the beam by {1000 * r.miss_m:.1f} mm; {1000 * r.seconds:.0f} ms")
    return 0


def read_shots(shots):
    """Calibration shots: a CSV file path (lines ``image,height_m``; a header line, blank
    lines and ``#`` comments allowed; image paths relative to the CSV's folder) or a list
    of ``IMAGE=HEIGHT`` strings (or (image, height) pairs). Returns [(path, height_m)]."""
    if isinstance(shots, (str, Path)) and not str(shots).count("="):
        path = Path(shots)
        if not path.is_file():
            raise CalibkitError(f"{path}: no such shots file (CSV: image,height_m per line)")
        out, first = [], True
        with open(path, newline="") as fh:
            for n, row in enumerate(csv.reader(fh), 1):
                if not row or not "".join(row).strip() or row[0].lstrip().startswith("#"):
                    continue
                if len(row) < 2:
                    raise CalibkitError(f"{path}:{n}: need image,height_m")
                img, h = row[0].strip(), row[1].strip()
                try:
                    hv = float(h)
                except ValueError:
                    if first:
                        first = False
                        continue  # a header line
                    raise CalibkitError(f"{path}:{n}: height {h!r} is not a number") from None
                first = False
                p = Path(img)
                out.append((p if p.is_absolute() else path.parent / p, hv))
        if not out:
            raise CalibkitError(f"{path}: no shots (lines image,height_m)")
        return out
    out = []
    for s in ([shots] if isinstance(shots, (str, Path)) else shots):
        if isinstance(s, (tuple, list)) and len(s) == 2:
            out.append((s[0], float(s[1])))
            continue
        img, sep, h = str(s).rpartition("=")
        if not sep or not img:
            raise CalibkitError(f"shot {s!r}: write IMAGE=HEIGHT_M")
        try:
            out.append((Path(img), float(h)))
        except ValueError:
            raise CalibkitError(f"shot {s!r}: height {h!r} is not a number") from None
    return out


def cmd_laser_calibrate(shots, model_path, baseline_m, out_path, fit="direction", as_json=False) -> int:
    """`calibkit laser calibrate (SHOTS.csv | IMAGE=HEIGHT ...) --model M --baseline 0.22 -o RIG.json
    [--fit direction|tilt|line] [--json]`: fit the laser's direction from shots at known ceiling
    heights (see :func:`read_shots` for the input, :func:`calibrate_rig` for the fit) and
    write the rig as JSON, atomically. Prints the tilts and the per-shot residuals (or one
    JSON object: rig, residuals, height_rms_m, rig_path). Returns 0; bad input or a shot
    without a credible dot raises CalibkitError (exit 2), nothing written."""
    import json
    from ..lens.files import load_model
    model = load_model(model_path)
    rig, res = calibrate_rig(read_shots(shots), model, baseline_m, fit)
    path = save_rig(rig, out_path)
    rms = rig.calibration["height_rms_m"]
    if as_json:
        print(json.dumps({"rig": rig.to_dict(), "residuals": res, "height_rms_m": rms, "rig_path": str(path)}))
        return 0
    w = max(len(Path(r["image"]).name) for r in res)
    print(f"{'shot':{w}s}  height m  fitted m  residual cm  miss mm")
    for r in res:
        print(f"{Path(r['image']).name:{w}s}  {r['height_m']:8.3f}  {r['height_fit_m']:8.3f}  "
              f"{100 * r['residual_m']:11.2f}  {1000 * r['miss_m']:7.1f}")
    o = rig.origin
    print(f"laser: origin ({o[0]:.3f}, {o[1]:.3f}, {o[2]:.3f}) m, tilt {rig.tilt_deg:.3f} +- {rig.tilt_sigma_deg:.3f} deg,"
          f" side tilt {rig.side_tilt_deg:.3f} +- {rig.side_tilt_sigma_deg:.3f} deg; height RMS {100 * rms:.2f} cm"
          f" over {len(res)} shot(s)")
    print(f"rig    {path}")
    return 0
