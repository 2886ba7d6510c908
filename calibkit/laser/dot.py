"""Laser dot candidates: each bright blob near the laser's curve measured in a window,
its credibility gates, its score, and what :func:`calibkit.laser.find.find_dot`
returns.

Each local maximum of the white top-hat near the curve is measured in a 31 x 31 px
window (:func:`measure`): its half-maximum core (area, roundness; touching the window:
an extended bright structure, a lamp, window or edge), its red dominance
R - max(G, B) above the local background, the red region (red dominance above
RED_LEVEL, the white core filled in: a laser's saturated core, red rim and glow make
a round disk of radius >= 6 px; a red glint or an indicator LED gives a small one, a
lamp's red rim a line running out of the window), the red halo just outside the
core, how much of the background ring is saturated (a lamp beside it) and the blob's
point asymmetry about its centroid (a glint or edge overlapping the dot, or a
background a plane does not follow, would bias the centre). Other bright spots in the
measuring window farther than OTHER_MIN_PX are masked out (with their point
reflections); a nearer one overlaps the dot's glow and the blob is refused. A blob is
credible only if it passes every gate (:func:`gates`).

Images are (H, W, 3) uint8 BGR; pixels (x = column, y = row), 0-based; a window's
coordinates are relative to its top-left pixel, a region's to the region's.
"""

import math
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from scipy import ndimage
from skimage.measure import label
from skimage.morphology import disk

from ..errors import CalibkitError
from ..errorstats import MAD_NORMAL, robust_sigma
from .centre import SAT, centroid

TOPHAT_RADIUS_PX = 7  # white top-hat disk: larger than a laser dot with its glow
WIN_PX = 15  # half-size of a candidate's measuring window
OVERLAP_MIN_PX = 3  # another bright peak this far or more from a candidate, but ...
OTHER_MIN_PX = 10  # ... closer than this, overlaps its glow (refused); farther ones are masked out of
OTHER_MASK_PX = 5.5  # its window by a disk of this radius (and its point reflection)
_TOPHAT_KERNEL = disk(TOPHAT_RADIUS_PX).astype(np.uint8)

# credibility gates of a candidate (grey levels of an 8-bit image, px). Set on rendered
# rooms (laser dots, red glints, red lamp rims, lamps, windows; benchmarks/bench_laser.py
# measures them on other seeds): a laser dot's half-maximum core is 25-52 px, round, its
# red glow (radius of the red region) 5.6-8.3 px (5.6-6.0 px: a weak beam through a strong
# colour correction, the red class); a single glint's 1.5-4.8 px, but two glints 2 px apart
# merge into one blob of 5.5 px (seed 777's impostors): the limit stays above that, and
# red-class dots of 5.6-6.0 px are refused.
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
MIN_RED_RISE = 8.0  # the red channel's rise in the core over the halo just outside it (a clipped R stays flat)
# two red glints ~2 px apart merge into one elongated core (axis ratio 0.63-0.68) with a red region of a
# glint pair's size (radius 6.1-6.5 px, seed 777's impostors); a laser dot's core elongated as much (motion
# blur) has its glow smeared too (red radius >= 7.6 px), a round one (>= 0.86) may have a small glow (the
# red class, 6.0-6.8 px):
MERGED_AXIS_RATIO = 0.76
MERGED_RED_RADIUS = 7.1
MAX_RING_SATURATED = 0.5  # fraction of saturated pixels in the background ring (a lamp beside it)
# a dim dot (a weak beam, a far or dark ceiling): its core unsaturated, as small as a red
# glint's (7-9 px at half maximum, red region radius 1.9-3.5 px), told from a glint by the
# two things a point's image lacks (glow_profile, the red dominance's radial profile; on
# rendered rooms of seeds 2027 and 5151, every appearance class, glints beside and where
# the dot would be): the beam's footprint is wider than the optics' blur of a point
# (fitted core sigma 1.15-1.45 px on the dim dots, 0.90-1.05 px on unsaturated glints) and
# it carries the beam's glow (glow / core amplitude 0.015-0.12 on the dim dots, the glow
# seen at >= 2.5 standard errors on 33 of 35; clean glints' <= 0.018)
DIM_MAX_SAT_PX = 3  # saturated red pixels in its core at most (a saturated core clips the profile)
DIM_MIN_AREA_PX = 6
DIM_CORE_SIGMA_PX = (1.12, 1.6)  # its core's fitted sigma: wider than a point's image, not a smear
DIM_GLOW_FRAC = (0.03, 0.2)  # glow / core amplitude: the beam's (more is someone else's red round a glint)
DIM_GLOW_SNR = 2.5  # the glow's amplitude over its standard error: seen, not noise
DIM_MAX_ASYMMETRY = 0.13  # a dim dot's point asymmetry is mostly noise (0.06-0.12 on rendered dim dots)


@dataclass
class Candidate:
    """One blob near the laser's curve, as measured: px (full-image pixels; the sub-pixel
    centroid when it could be measured), dist_px from the curve, the height its ray
    gives (None if it does not meet the beam), score, credible, reject (why not
    credible; '' if credible) and the features (see measure)."""
    px: list
    dist_px: float
    height_m: float | None
    score: float
    credible: bool
    reject: str
    features: dict = field(default_factory=dict)


@dataclass
class DotResult:
    """What :func:`calibkit.laser.find.find_dot` found. ok False: no credible dot
    (reason says why), and dot_px, height_m, sigma_m are None: never a made-up height."""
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


def tophat(img):
    """The white top-hat of img (h, w) float32 with a disk of TOPHAT_RADIUS_PX: img minus its
    grey opening, the borders reflected; OpenCV's erode and dilate, equal to
    skimage.morphology.white_tophat(img, disk(TOPHAT_RADIUS_PX)) (its default mode 'reflect'
    is OpenCV's BORDER_REFLECT) and some 20x faster."""
    img = np.ascontiguousarray(img, np.float32)
    ero = cv2.erode(img, _TOPHAT_KERNEL, borderType=cv2.BORDER_REFLECT)
    return img - cv2.dilate(ero, _TOPHAT_KERNEL, borderType=cv2.BORDER_REFLECT)


def as_bgr8(image, model):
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


def noise_sigma(ch, sat_mask):
    """Robust noise level of one channel: the normal-scaled MAD of horizontal neighbour
    differences / sqrt 2, over unsaturated pixel pairs (at least 0.5 grey levels)."""
    dx = np.diff(ch, axis=1)
    ok = ~(sat_mask[:, 1:] | sat_mask[:, :-1])
    v = dx[ok]
    if v.size < 50:
        return 2.0
    if v.min() >= -255 and v.max() <= 255 and np.array_equal(v, np.rint(v)):  # an 8-bit image's steps
        med = _median_of_ints(v.astype(np.int64) + 255) - 255.0
        mad = _median_of_ints(np.rint(2.0 * np.abs(v - med)).astype(np.int64)) / 2.0
        return max(mad / MAD_NORMAL / math.sqrt(2), 0.5)  # = robust_sigma(v), by counting
    return max(robust_sigma(v) / math.sqrt(2), 0.5)


def _median_of_ints(k):
    """np.median of the non-negative integers k, from their counts (no sort)."""
    cum = np.cumsum(np.bincount(k))
    n = int(cum[-1])
    at = np.searchsorted(cum, [(n - 1) // 2, n // 2], side="right")
    return float(at[0]) if n % 2 else (float(at[0]) + float(at[1])) / 2.0


def _others_mask(shape, others, x0, y0, xa, ya, xx, yy):
    """The pixels of a window (top-left at region pixel (xa, ya)) masked out for the other
    bright peaks, and the distance of the nearest one that overlaps the blob's glow (None).
    Peaks OTHER_MIN_PX .. 2 WIN_PX away are masked by a disk of OTHER_MASK_PX and its
    point reflection about the peak (x0, y0), so the centre stays unbiased."""
    excl = np.zeros(shape, bool)
    overlap = None
    for ox, oy in others:
        dd = math.hypot(ox - x0, oy - y0)
        if OVERLAP_MIN_PX <= dd < OTHER_MIN_PX and overlap is None:
            overlap = dd
        if OTHER_MIN_PX <= dd <= 2 * WIN_PX:
            excl |= (xx - (ox - xa)) ** 2 + (yy - (oy - ya)) ** 2 <= OTHER_MASK_PX ** 2
    if excl.any():  # and the point reflections about the peak
        cx, cy = x0 - xa, y0 - ya
        ey, ex = np.nonzero(excl)
        rx_, ry_ = 2 * cx - ex, 2 * cy - ey
        ok_ = (rx_ >= 0) & (rx_ < shape[1]) & (ry_ >= 0) & (ry_ < shape[0])
        excl[ry_[ok_], rx_[ok_]] = True
    return excl, overlap


def _axis_ratio(mx, my):
    """Minor over major axis of a point set (x (n,), y (n,)), from its covariance."""
    ev = np.linalg.eigvalsh(np.cov(np.stack([mx, my])) + 1e-9 * np.eye(2))
    return float(math.sqrt(max(ev[0], 0) / ev[1]))


def _red_region(f, de, excl, m, rr, r_eq, xx, yy):
    """The red region's features into f (red_area_px, red_radius, red_axis_ratio,
    red_edge): red dominance above RED_LEVEL (lightly smoothed), the parts touching the
    blob, its white core m filled in. A laser's red rim and glow make a large round
    disk; a glint's is small, a lamp's red rim is a line running out of the window."""
    des = np.where(excl, 0.0, cv2.GaussianBlur(de, (0, 0), 0.7))
    lr, _ = ndimage.label(des > RED_LEVEL, structure=np.ones((3, 3)))
    touch = np.unique(lr[(rr <= r_eq + 2) & (lr > 0)])
    red = ndimage.binary_fill_holes(np.isin(lr, touch) & (lr > 0) | m)
    f["red_area_px"] = int(red.sum())
    f["red_radius"] = round(math.sqrt(f["red_area_px"] / math.pi), 2)
    ry, rx = yy[red].astype(float), xx[red].astype(float)
    f["red_axis_ratio"] = _axis_ratio(rx, ry) if len(rx) > 2 else 0.0
    f["red_edge"] = bool(red[0, :].any() or red[-1, :].any() or red[:, 0].any() or red[:, -1].any())


def _red_rise(R, core, halo):
    """How far the red channel R rises in the core over the halo just outside it (grey
    levels; SAT if it saturates there): a channel clipped below 255 (white balance applied
    after the clip) stays flat across the dot."""
    if not core.any() or not halo.any():
        return 0.0
    if R[core].max() >= SAT:
        return float(SAT)
    return float(np.mean(R[core]) - np.mean(R[halo]))


def _asymmetry(wgt, c, xx, yy, excl, red_radius):
    """Point asymmetry of the background-subtracted blob wgt about its centre c: a clean
    dot is symmetric; a glint or an edge overlapping it, or a background the plane does
    not follow, is not. 0 (symmetric) .. 1."""
    M = np.array([[-1.0, 0.0, 2 * c[0]], [0.0, -1.0, 2 * c[1]]])
    rot = cv2.warpAffine(wgt.astype(np.float32), M, (wgt.shape[1], wgt.shape[0]), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    inside = (np.hypot(xx - c[0], yy - c[1]) <= min(WIN_PX - 1, red_radius + 2)) & ~excl
    return round(float(np.sum(np.abs(wgt - rot)[inside]) / max(np.sum((wgt + rot)[inside]), 1e-9)), 4)


GLOW_SIGMA_PX = 3.0  # the beam's glow: a Gaussian of this sigma round its core (the optics' blur small beside it)
PROFILE_R_PX = 8.0  # the radial profile is fitted out to here


def glow_profile(de, c, excl, sat):
    """The red dominance de (background-subtracted, window) about the centre c, fitted by
    a core Gaussian (its sigma the best of a grid) plus the beam's glow (a Gaussian of
    GLOW_SIGMA_PX) plus a constant, over unmasked, unsaturated pixels within PROFILE_R_PX:
    {'core_sigma', 'glow_frac' (glow amplitude / core amplitude), 'glow_snr' (the glow
    amplitude over its standard error, from the fit's residuals)}. A glint is one small
    Gaussian (glow_frac ~ 0); a laser dot carries its glow."""
    yy, xx = np.mgrid[0:de.shape[0], 0:de.shape[1]]
    r2 = (xx - c[0]) ** 2 + (yy - c[1]) ** 2
    use = (r2 <= PROFILE_R_PX ** 2) & ~excl & ~sat
    y = de[use].astype(float)
    out = {"core_sigma": 0.0, "glow_frac": 0.0, "glow_snr": 0.0}
    if y.size < 30:
        return out
    g = np.exp(-r2[use] / (2 * GLOW_SIGMA_PX ** 2))
    scs = np.arange(0.7, 2.201, 0.025)
    # the grid's fits at once by their normal equations (the residual sums to pick the
    # best core sigma), the best one then solved as a least-squares fit
    cores = np.exp(-r2[use][None, :] / (2 * scs[:, None] ** 2))  # (S, n)
    As = np.stack([cores, np.broadcast_to(g, cores.shape), np.ones_like(cores)], axis=2)  # (S, n, 3)
    AtA, Aty = np.einsum("snk,snl->skl", As, As), np.einsum("snk,n->sk", As, y)
    coefs = np.einsum("skl,sl->sk", np.linalg.pinv(AtA), Aty)
    rss_grid = np.sum((np.einsum("snk,sk->sn", As, coefs) - y) ** 2, axis=1)
    sc = scs[int(np.argmin(rss_grid))]
    A = np.column_stack([np.exp(-r2[use] / (2 * sc ** 2)), g, np.ones_like(g)])
    coef, res, *_ = np.linalg.lstsq(A, y, rcond=None)
    rss = float(res[0]) if len(res) else float(np.sum((A @ coef - y) ** 2))
    s2 = rss / max(y.size - 3, 1)
    cov = s2 * np.linalg.pinv(A.T @ A)
    out["core_sigma"] = round(float(sc), 2)
    out["glow_frac"] = round(float(coef[1] / coef[0]), 4) if coef[0] > 0 else 0.0
    out["glow_snr"] = round(float(coef[1] / math.sqrt(max(cov[1, 1], 1e-12))), 2)
    return out


def measure(roi, tI, e, x0, y0, others=(), kind="white"):
    """Measure the blob at region pixel (x0, y0): a dict of features, the sub-pixel centre
    (x, y, context for its noise; region coordinates) or None, and a reject reason ('' if
    none). tI : white top-hat of the mean of the three channels (kind 'white'), or of the
    red dominance (kind 'red': a red dot whose G and B fall below the ceiling); e : red
    dominance R - max(G, B); others : the other bright peaks (x, y) of the region: those
    at least OTHER_MIN_PX away are masked out of the window (a disk of OTHER_MASK_PX and
    its point reflection, so the centre stays unbiased). The centre of a white blob is
    that of R + G + B; of a red one, that of the red dominance (shifted to 0..255 as
    (e + 255) / 2: one channel, never saturated)."""
    Hh, Ww = tI.shape
    xa, xb = max(x0 - WIN_PX, 0), min(x0 + WIN_PX + 1, Ww)
    ya, yb = max(y0 - WIN_PX, 0), min(y0 + WIN_PX + 1, Hh)
    t = tI[ya:yb, xa:xb]
    ee = e[ya:yb, xa:xb]
    win = roi[ya:yb, xa:xb].astype(np.float32)
    cx, cy = x0 - xa, y0 - ya
    yy, xx = np.mgrid[0:t.shape[0], 0:t.shape[1]]
    peak = float(t[cy, cx])
    excl, overlap = _others_mask(t.shape, others, x0, y0, xa, ya, xx, yy)
    t = np.where(excl, 0.0, t)
    f = {"kind": kind, "peak": peak, "area_px": 0, "axis_ratio": 0.0, "red": 0.0, "halo": 0.0, "red_area_px": 0,
         "red_radius": 0.0, "red_axis_ratio": 0.0, "red_edge": False, "ring_saturated": 0.0, "asymmetry": None,
         "red_rise": 0.0}
    # the half-maximum core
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
    # the background ring, the red dominance above it, the red region and halo
    rr = np.hypot(xx - mcx, yy - mcy)
    ring = (rr >= WIN_PX - 4) & (rr <= WIN_PX) & ~excl
    sat = np.max(win, axis=2) >= SAT
    win_sat = win[:, :, 2] >= SAT
    f["ring_saturated"] = float(sat[ring].mean()) if ring.any() else 1.0
    bg_e = float(np.median(ee[ring])) if ring.any() else 0.0
    de = ee - bg_e
    near = rr <= r_eq + 3
    f["red"] = float(np.max(de[near])) if near.any() else 0.0
    f["core_sat_px"] = int((win[:, :, 2][m] >= SAT).sum())
    _red_region(f, de, excl, m, rr, r_eq, xx, yy)
    halo = (rr >= r_eq + 1) & (rr <= r_eq + 4) & ~excl
    f["halo"] = float(np.mean(de[halo])) if halo.any() else 0.0
    f["red_rise"] = _red_rise(win[:, :, 2], m, halo)
    if edge:
        return f, None, "extended bright structure (a lamp, window or edge), not a dot"
    if overlap is not None:
        return f, None, f"another bright spot {overlap:.0f} px away overlaps its glow: its centre would be biased"
    ringu = ring & ~sat
    if ringu.sum() < 10:
        return f, None, "no unsaturated background around it"
    # the centre and the blob's symmetry about it
    sig_w = r_eq + 2.0
    if kind == "red":
        win = (0.5 * (ee + 255.0)).astype(np.float32)[:, :, None]
    got = centroid(win, ringu, (mcx, mcy), sig_w, excl)
    if got is None:
        return f, None, "no signal above the background"
    c, wgt = got
    f["asymmetry"] = _asymmetry(wgt, c, xx, yy, excl, f["red_radius"])
    f.update(glow_profile(de, c, excl, win_sat))
    ctx = {"win": win, "ring": ringu, "c": c, "sig_w": sig_w, "radius": min(WIN_PX - 2, f["red_radius"] + 2),
           "symmetric": False, "excl": excl, "offset": (xa, ya)}
    return f, (c[0] + xa, c[1] + ya, ctx), ""


def is_dim(f):
    """A dim dot's features: a core all but unsaturated, wider than a point's image, with the
    beam's glow round it (DIM_*, glow_profile): the size, red-region, halo and asymmetry
    gates are relaxed for it."""
    return bool(f.get("core_sat_px", 99) <= DIM_MAX_SAT_PX and f["area_px"] >= DIM_MIN_AREA_PX
                and DIM_CORE_SIGMA_PX[0] <= f.get("core_sigma", 0.0) <= DIM_CORE_SIGMA_PX[1]
                and DIM_GLOW_FRAC[0] <= f.get("glow_frac", 0.0) <= DIM_GLOW_FRAC[1]
                and f.get("glow_snr", 0.0) >= DIM_GLOW_SNR)


def gates(f, dist, band):
    """Why the blob with features f, dist px off the curve, is not the dot ('' if credible)."""
    dim = is_dim(f)
    if dist > band:
        return f"{dist:.1f} px off the laser's curve (band {band:.1f} px)"
    if f["peak"] < MIN_PEAK:
        return f"too faint (peak {f['peak']:.0f} < {MIN_PEAK:.0f})"
    if f["area_px"] > MAX_AREA_PX:
        return f"too large ({f['area_px']} px > {MAX_AREA_PX})"
    if f["area_px"] < MIN_AREA_PX and not dim:
        return f"too small ({f['area_px']} px < {MIN_AREA_PX})"
    if f["axis_ratio"] < MIN_AXIS_RATIO:
        return f"elongated (axis ratio {f['axis_ratio']:.2f} < {MIN_AXIS_RATIO})"
    if f["ring_saturated"] > MAX_RING_SATURATED:
        return f"beside a saturated area ({100 * f['ring_saturated']:.0f}% of its ring)"
    if f["red"] < MIN_RED:
        return f"not red (red dominance {f['red']:.0f} < {MIN_RED:.0f})"
    if f["red_radius"] < MIN_RED_RADIUS and not dim:
        return (f"its red glow is too small (radius {f['red_radius']:.1f} < {MIN_RED_RADIUS:.1f} px): "
                "a glint, not the laser")
    if f["red_rise"] < MIN_RED_RISE:
        return (f"its red channel does not rise over the ceiling's (by {f['red_rise']:.0f} < {MIN_RED_RISE:.0f}): "
                "clipped below 255 (white balance after clipping), its colour and centre cannot be seen")
    if f["area_px"] >= MIN_AREA_PX and f["axis_ratio"] < MERGED_AXIS_RATIO and f["red_radius"] < MERGED_RED_RADIUS:
        return (f"an elongated core (axis ratio {f['axis_ratio']:.2f}) with a glint-sized red glow (radius "
                f"{f['red_radius']:.1f} px): two glints merged, not the laser")
    if f["red_edge"]:
        return "its red region runs out of the window: a red line or area (a lamp's rim?), not a dot"
    if f["red_axis_ratio"] < MIN_RED_AXIS_RATIO:
        return f"its red region is elongated (axis ratio {f['red_axis_ratio']:.2f} < {MIN_RED_AXIS_RATIO})"
    if f["halo"] < MIN_HALO and not dim:
        return f"no red glow around it (halo {f['halo']:.0f} < {MIN_HALO:.0f}): a glint, not the laser"
    max_asym = DIM_MAX_ASYMMETRY if dim else MAX_ASYMMETRY
    if f["asymmetry"] is not None and f["asymmetry"] > max_asym:
        return (f"lopsided (asymmetry {f['asymmetry']:.2f} > {max_asym}): something overlaps the dot or the "
                "background is not flat (a lamp beside it); its centre would be biased")
    return ""


def score(f, dist, band):
    """Larger is more dot-like: red halo and red dominance, damped off the curve."""
    return float((f["halo"] + 0.25 * f["red"]) * max(0.0, 1.0 - 0.5 * (dist / band) ** 2))


def confidence(c, ratio, band):
    """0..1: the smallest margin above the gates (1 at twice a threshold, or at a quarter
    of the asymmetry limit), times how alone the dot is (1 - score ratio of the second
    credible blob) and how close it is to the curve."""
    f = c.features
    margins = [f["halo"] / (2 * MIN_HALO), f["red"] / (2 * MIN_RED), f["peak"] / (2 * MIN_PEAK),
               (f["red_radius"] - MIN_RED_RADIUS) / 2.0 + 0.5,
               (MAX_ASYMMETRY - (f["asymmetry"] or 0.0)) / (0.75 * MAX_ASYMMETRY)]
    margin = max(0.0, min(1.0, *margins))
    return float(round(margin * (1.0 - ratio) * (1.0 - 0.5 * (c.dist_px / band) ** 2), 3))
