"""Laser-dot candidates of every appearance, and the evidence for and against each.

A candidate is any spot near the laser's curve that adds light: a red-excess peak of any
size (a faint unsaturated dot of sigma 0.7 px, a JPEG dot whose redness 4:2:0 chroma
subsampling smeared over 2 x 2 blocks, a red-saturated blooming disc) or a bright core
(a core clipped to white, at whatever level the camera clips: 240-255). Nothing is
refused for its size: a real dot's size depends on the beam, the distance, the exposure
and the optics, and says nothing about whether a spot is a glint.

Each candidate is measured in a window about it (:func:`measure`): the light it adds over
the local background (per channel, the median of an annulus outside its footprint), its
footprint (where that light stays above the noise), its centre (:mod:`calibkit.laser.centre`)
and its colour. The evidence, in order (:func:`verdict`):

1. geometry: the calibrated rig puts the dot on its curve (calibkit.laser.curve), within
   the band of the model's and the rig's uncertainty, at a height in the searched range;
2. colour: a red laser is nearly monochromatic. Over the footprint's pixels that no channel
   clips, the light added in G and in B is a small fraction of the light added in R (650 nm
   through a Bayer sensor's green and blue filters: a few per cent raw, less after colour
   correction; bloom and the optics' glare keep the ratio, they are the same light). A
   lamp's specular glint is the lamp's colour (white or warm white: G / R 0.75-1.05 after
   white balance). A core clipped to white must show that red in its unclipped surround;
   where every pixel round it clips, its colour is not seen and it is refused;
3. shape, not size: a beam's footprint is compact; a red region that runs out of the
   window or is a thin line is a lamp's red rim or a red object;
4. (in :mod:`calibkit.laser.find`) what the photos say together, and a laser-off photo.

Images are (H, W, 3) uint8 BGR; pixels (x = column, y = row), 0-based; the region's
coordinates are relative to its top-left pixel.
"""

import math

import cv2
import numpy as np
from scipy import ndimage
from skimage.feature import peak_local_max

from ..errorstats import MAD_NORMAL, robust_sigma
from .centre import centroid, core_centre
from .curve import curve_distance

WIN_PX = 22  # half-size of a candidate's window: a blooming disc with its halo (radius <= ~15 px) and a ring
# the detection maps are smoothed at these sigmas (px): 1.0 matches a dot of sigma 0.7-1.6 px and JPEG's 2 x 2
# chroma blocks (the redness a 4:2:0 file keeps is the block's mean); 2.5 and 5 match halos and blooming discs
DETECT_SIGMAS_PX = (1.0, 2.5, 5.0)
DETECT_SNR = 5.0  # a peak of a smoothed map above 5 of its own noise sigmas: 3e-7 false alarms per pixel (Gaussian)
SETTLE_STEPS = 5  # a spot's measurement moves its centre by < 1 px within 2-3 steps; one still moving after 5 is no spot
MERGE_PX = 3.0  # peaks of two maps closer than this are one spot (the smoothing moves a peak by < 1 px)
BG_MEDIAN_PX = 31  # the detection maps' background: a running median wider than a disc with its halo
# footprint: where the added light (the largest channel's, radially averaged) stays above FOOT_SNR noise
# sigmas of a ring's mean and above FOOT_FRAC of the peak (the beam's glow, not the background's slope)
FOOT_SNR = 3.0
FOOT_FRAC = 0.05
SIGNIF_FRAC = 0.2  # the colour's pixels: where the spot adds a fifth of its strongest light or more
HALO_MIN_RISE = 4.0  # grey levels: a ring's red rise that JPEG's chroma error (+-2 levels at quality 75) cannot make
RING_PX = 4  # width of the background annulus just outside the footprint
# colour: the redness of the light the spot adds over its unclipped footprint, (R - max(G, B)) / (|R| + |G| + |B|)
# of the added light summed. A red laser through a Bayer sensor adds G / R and B / R of at most 0.3 (raw a few
# per cent; colour correction pulls G and B down, even below the ceiling; JPEG's chroma error and bloom add a
# little): redness >= (1 - 0.3) / 1.6 = 0.44. A white lamp's glint gives 0; a warm-white one seen under a
# daylight white balance (G / R 0.65, B / R 0.45) 0.17. Between the two:
MIN_REDNESS = 0.3
# ... or a red with a magenta cast: G below both R and B. A broadband lamp's spectrum is smooth across the three
# bands, so after white balance its G lies between its R and its B (a white lamp stays within +-0.006 Duv of the
# Planckian locus, ANSI C78.377: a shift of G of a few per cent of its light). A red laser that clips the raw red
# channel turns pink in the file: G and B leak alike through their filters and white balance multiplies B by its
# gain, above G's 1 for any lamp warmer than ~7000 K (every real dot in ../shared/rooms/laser-real: B / R 0.09-0.66,
# G / R 0.0-0.42). Seen when B - G is at least MAGENTA_FRAC of R (room for JPEG's chroma error and a lamp's few per
# cent) and RED_SNR noise sigmas of its sum, with R still dominant by MIN_MAGENTA_REDNESS (a pinkish white, R - B
# a tenth of the light, is no laser's)
MAGENTA_FRAC = 0.1
MIN_MAGENTA_REDNESS = 0.1
RED_SNR = 5.0  # the red excess summed over the footprint, above 5 noise sigmas of that sum: seen, not noise
MIN_COLOUR_PX = 4  # unclipped footprint pixels needed to see a colour at all (a 2 x 2 JPEG chroma block)
CLIP_MARGIN = 3  # a channel within 3 levels of the window's own maximum, when that is >= CLIP_LOW, clips
CLIP_ABOVE_BG = 10  # ... and 10 grey levels (5-20 noise sigmas) above the spot's background
CLIP_LOW = 235  # cameras clip at 240-255 (per-channel white balance after the clip lowers it: 240-248 seen)
# the ring just outside the spot clips (some channel) over more than a quarter of it: a lamp or a window borders
# the spot, which may hide part of it (a beam on a lamp's rim) and leaves the background unmeasured on that side:
# the centre is not known. A spot's own light ends inside its footprint, so a clean one's ring does not clip
MAX_RING_CLIPPED = 0.25
LINE_AXIS_RATIO = 0.35  # minor / major axis of the red region below this: a line (a lamp's rim), not a beam


def clip_levels(win):
    """Per channel, the grey level at and above which the window's pixels count as clipped (256: none)."""
    mx = win.reshape(-1, 3).max(axis=0).astype(int)
    return np.where(mx >= CLIP_LOW, mx - CLIP_MARGIN, 256)


def detect(roi, qroi, reach_px, sigma_n):
    """Spots near the curve qroi (M, 2) (region pixels): peaks of the red excess
    R - max(G, B) and of the added brightness mean(B, G, R) over their running medians,
    each smoothed at DETECT_SIGMAS_PX and kept above DETECT_SNR of the smoothed map's noise,
    within reach_px of the curve. Returns (N, 2) region pixels (x, y), merged within MERGE_PX."""
    f = roi.astype(np.float32)
    bg = cv2.medianBlur(roi, BG_MEDIAN_PX).astype(np.float32)
    d = f - bg
    e = d[:, :, 2] - np.maximum(d[:, :, 0], d[:, :, 1])
    a = d.mean(axis=2)
    pts = []
    for m in (e, a):
        for s in DETECT_SIGMAS_PX:
            sm = cv2.GaussianBlur(m, (0, 0), s)
            # the smoothed map's own noise (normal-scaled MAD over the region: JPEG's smoothing and block
            # error, a sensor's noise, whatever the file holds), floored at 8-bit quantisation's 0.29 / (2 sqrt(pi) s)
            noise = max(robust_sigma(sm.ravel()), 0.29 / (2.0 * math.sqrt(math.pi) * s))
            pk = peak_local_max(sm, min_distance=max(2, int(s)), threshold_abs=DETECT_SNR * noise,
                                exclude_border=False)
            if len(pk):
                pts.append(pk[:, ::-1].astype(float))
    if not pts:
        return np.zeros((0, 2))
    p = np.concatenate(pts)
    dist, _ = curve_distance(qroi, p)
    p = p[dist <= reach_px]
    out = []
    for q in p:
        if all(math.hypot(*(q - u)) > MERGE_PX for u in out):
            out.append(q)
    return np.array(out).reshape(-1, 2)


def _plane(win, mask, xx, yy):
    """The background of a window (h, w, 3): per channel, a plane fitted to its pixels in
    mask (a spot beside a lamp or a bright window sits on a slope, which a constant would
    add to the spot's light, or take from it), robust to a few outliers by one refit
    without the residuals beyond 3 normal-scaled MADs."""
    A = np.column_stack([np.ones(int(mask.sum())), xx[mask], yy[mask]]).astype(np.float64)
    v = win[mask].astype(np.float64)
    coef, *_ = np.linalg.lstsq(A, v, rcond=None)
    r = v - A @ coef
    keep = np.all(np.abs(r - np.median(r, axis=0)) <= 3.0 * np.maximum(np.median(np.abs(r - np.median(r, axis=0)), axis=0) / MAD_NORMAL, 0.5), axis=1)
    if keep.sum() >= 8:
        coef, *_ = np.linalg.lstsq(A[keep], v[keep], rcond=None)
    return (coef[0] + xx[..., None] * coef[1] + yy[..., None] * coef[2]).astype(np.float32)


def _radial(vals, rr, rmax):
    """Mean of vals over integer rings 0..rmax of the distance rr: (rmax + 1,), and the pixel counts."""
    k = np.minimum(np.rint(rr).astype(int), rmax + 1).ravel()
    n = np.bincount(k, minlength=rmax + 2)[:rmax + 1]
    s = np.bincount(k, weights=vals.ravel(), minlength=rmax + 2)[:rmax + 1]
    return s / np.maximum(n, 1), n


def _redness(add):
    """(R - max(G, B)) / (|R| + |G| + |B|) of added light add (B, G, R): 1 pure red, 0 white."""
    tot = float(np.abs(add).sum())
    return round(float((add[2] - max(add[0], add[1])) / tot), 3) if tot > 0 else 0.0


def _magenta(add, npx, sig_gb):
    """Added light add (B, G, R) summed over npx pixels is red with a magenta cast (see MAGENTA_FRAC): B - G
    above MAGENTA_FRAC of R and RED_SNR sigmas of its sum (sig_gb per pixel, four pixels per JPEG chroma block),
    and R above B by MIN_MAGENTA_REDNESS of the light."""
    b, g, r = (float(v) for v in add)
    return bool(r > 0 and b - g >= MAGENTA_FRAC * r and b - g >= RED_SNR * 2.0 * math.sqrt(max(npx, 1)) * sig_gb
                and _redness(add) >= MIN_MAGENTA_REDNESS)


def _axis_ratio(mask):
    ys, xs = np.nonzero(mask)
    if len(xs) < 3:
        return 1.0
    ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(float)) + 1e-9 * np.eye(2))
    return float(math.sqrt(max(ev[0], 0.0) / ev[1]))


def _red_footprint(exc, rr, rmax, sigma_n):
    """The footprint's radius from the red excess's radial profile (the first ring beyond the excess's
    strongest ring below FOOT_SNR noise sigmas of a ring's mean of the excess, and below FOOT_FRAC of
    that peak), or None when no excess is seen (a glint). The strongest ring need not be the centre: a
    core where G and B rise towards their clip too looks whiter than its red rim."""
    pe, n = _radial(exc, rr, rmax)
    k = int(np.argmax(pe))
    peak = float(pe[k])
    # the excess R - max(G, B) of two noisy channels: its noise sigma ~ sqrt(2) sigma_n per pixel
    lim = np.maximum(FOOT_SNR * math.sqrt(2.0) * sigma_n / np.sqrt(np.maximum(n, 1)), FOOT_FRAC * peak)
    if peak <= lim[k]:
        return None
    below = np.nonzero(pe[k:] < lim[k:])[0]
    return k + int(below[0]) if len(below) else None


def measure(roi, x0, y0, sigma_n, clip=None, jpeg=False, _foot=None):
    """Measure the spot at region pixel (x0, y0) (rounded): a dict of features and the centre
    context for calibkit.laser.centre (or None when nothing rises above the background).

    Features: kind ('white' for a core that clips in every channel, else 'red' or 'bright'),
    foot_px (the footprint's radius), added_bgr (the light added over the unclipped
    footprint, summed), chroma (max(G, B) / R of it), red_snr, colour_px (unclipped
    footprint pixels), clipped_px (pixels clipped in every channel), red_edge (the red
    region reaches the window's border), red_axis_ratio."""
    H, W = roi.shape[:2]
    x0, y0 = int(round(x0)), int(round(y0))
    xa, xb = max(x0 - WIN_PX, 0), min(x0 + WIN_PX + 1, W)
    ya, yb = max(y0 - WIN_PX, 0), min(y0 + WIN_PX + 1, H)
    win = roi[ya:yb, xa:xb].astype(np.float32)
    cx, cy = x0 - xa, y0 - ya
    yy, xx = np.mgrid[0:win.shape[0], 0:win.shape[1]]
    rmax = min(cx, cy, win.shape[1] - 1 - cx, win.shape[0] - 1 - cy)
    if rmax < 6:
        return None, None
    # a first background from the window's outer ring, the footprint from the radial profile of the added light
    rr = np.hypot(xx - cx, yy - cy)
    outer = (rr >= rmax - RING_PX) & (rr <= rmax)
    bg = _plane(win, outer, xx, yy)
    clip = clip_levels(roi[ya:yb, xa:xb]) if clip is None else clip
    # a channel clips where the spot raised it to the clip level (a ceiling near the clip level is only bright)
    clipped = (win >= clip[None, None, :]) & (win >= bg + CLIP_ABOVE_BG)
    any_clip = clipped.any(axis=2)
    # the colour's pixels: those where neither G nor B clips. Where only R clips, the light it adds is at least
    # clip - background, so the redness read there is a lower bound of the light's (a red-saturated disc round
    # a laser's core counts as red, never more than it is); a clipped G or B would overstate it
    seen = ~(clipped[:, :, 0] | clipped[:, :, 1])
    white = clipped.all(axis=2)
    profs = [_radial(win[:, :, k] - bg[:, :, k], rr, rmax) for k in range(3)]
    n = profs[0][1]
    prof = np.max(np.abs([p for p, _ in profs]), axis=0)  # rings first, then channels: no bias from max of noise
    peak = float(prof[:2].max())
    if peak <= 0:
        return None, None
    lim = np.maximum(FOOT_SNR * sigma_n / np.sqrt(np.maximum(n, 1)), FOOT_FRAC * peak)
    below = np.nonzero(prof < lim)[0]
    foot = int(below[0]) if len(below) else rmax - RING_PX - 1
    foot = max(1, min(foot, rmax - RING_PX - 1))
    if _foot is not None:
        foot = _foot
    ring_all = (rr >= foot + 1) & (rr <= foot + 1 + RING_PX)
    ring = ring_all & ~any_clip
    if ring.sum() < 8:
        return None, None
    bg = _plane(win, ring, xx, yy)
    d = win - bg
    inside = rr <= foot + 0.5
    # the colour is read where the spot's light is seen: the added light (smoothed over JPEG's 2 x 2 chroma
    # blocks) above 3 noise sigmas and above SIGNIF_FRAC of its strongest, on pixels no channel clips
    ds = cv2.GaussianBlur(np.abs(d).max(axis=2), (0, 0), 1.0)
    strong = float(ds[inside].max()) if inside.any() else 0.0
    use = inside & seen & (ds >= max(3.0 * sigma_n, SIGNIF_FRAC * strong))
    add = d[use].sum(axis=0)  # B, G, R
    npx = int(use.sum())
    exc = d[:, :, 2] - np.maximum(d[:, :, 0], d[:, :, 1])
    # the red excess's own noise, from the window outside the spot (JPEG's chroma error is larger than the
    # sensor's noise and correlated over 2 x 2 blocks: the sum's sigma counts four pixels per block)
    outside = (rr > foot + 1) & ~any_clip
    sig_e = max(robust_sigma(exc[outside]) if outside.sum() > 30 else math.sqrt(2) * sigma_n, 0.5)
    red_sum = float(exc[use].sum())
    f = {"ring_clipped": round(float(any_clip[ring_all].mean()), 3), "foot_px": foot, "added_bgr": [round(float(v), 1) for v in add], "colour_px": npx,
         "clipped_px": int((white & inside).sum()), "peak": round(peak, 1)}
    f["redness"] = _redness(add)
    # the halo, ring by ring: a glint is the lamp's colour at every radius; a laser's core may look white (G and
    # B leak through their filters and clip too) but where its light falls off, its colour is the beam's red.
    # The reddest ring whose red rise is seen (HALO_MIN_RISE grey levels and 3 noise sigmas of the ring's mean)
    live = seen
    hr = []
    for r in range(0, foot + 4):
        m = live & (rr >= r - 0.5) & (rr < r + 0.5)
        k = int(m.sum())
        if k < MIN_COLOUR_PX:
            continue
        a3 = d[m].sum(axis=0)
        if a3[2] / k >= max(HALO_MIN_RISE, 3.0 * sigma_n / math.sqrt(k)):
            hr.append((_redness(a3), a3, k))
    halo, halo_add, halo_px = max(hr, key=lambda t: t[0]) if hr else (f["redness"], add, npx)
    f["halo_redness"] = halo
    # the magenta cast (see MAGENTA_FRAC) of the light the colour is read on: the whole unclipped footprint, and
    # for a core clipped to white its reddest halo ring; B - G's noise, like the red excess's, from outside the spot
    gb = d[:, :, 0] - d[:, :, 1]
    sig_gb = max(robust_sigma(gb[outside]) if outside.sum() > 30 else math.sqrt(2) * sigma_n, 0.5)
    f["magenta"] = any(_magenta(a, k, sig_gb) for a, k in ((add, npx), (halo_add, halo_px)))
    f["red_gain"] = round(float(add[2] / (math.sqrt(max(npx, 1)) * 2.0 * sig_e)), 1)
    f["red_snr"] = round(red_sum / (2.0 * math.sqrt(max(npx, 1)) * sig_e), 1)
    # the red region: red excess above 3 of its noise sigmas (lightly smoothed), the part at the spot, clipped core
    exs = cv2.GaussianBlur(exc, (0, 0), 1.0)
    lab, _ = ndimage.label((exs > 3.0 * sig_e) | white)
    hit = np.unique(lab[inside & (lab > 0)])
    red = np.isin(lab, hit) & (lab > 0)
    f["red_edge"] = bool(red[0].any() or red[-1].any() or red[:, 0].any() or red[:, -1].any())
    f["red_axis_ratio"] = round(_axis_ratio(red), 3)
    core = white & (rr <= foot + 0.5)
    if core.sum() >= 1:
        f["kind"] = "white"
    else:
        f["kind"] = "red" if f["redness"] >= MIN_REDNESS else "bright"
    if _foot is None and not white.any():
        # A spot with no clipped core: where its light ends is where its red excess ends. The laser adds red;
        # a lamp's glow, a wall's edge and the ceiling's shading beside it are broadband (they raise or lower R,
        # G and B alike) and leave R - max(G, B) flat, but they bend the channels' background away from any
        # plane, so the channels' profile can stay above FOOT_FRAC of a faint spot's peak out to the window's
        # edge: the footprint then takes in the glow, and the centre's window (sig_w, foot + 1) with it (a dot
        # 18 px beside a wall's edge and a lamp was centred 7.7 px towards the lamp). A spot whose excess ends
        # sooner is measured again on that footprint. A glint adds no excess (no red footprint: unchanged); a
        # JPEG dot's excess is smeared over its 2 x 2 chroma blocks, so its red footprint holds them
        exc0 = (win - _plane(win, outer, xx, yy))
        exc0 = exc0[:, :, 2] - np.maximum(exc0[:, :, 0], exc0[:, :, 1])
        fe = _red_footprint(exc0, rr, rmax, sigma_n)
        if fe is not None and max(fe, 1) < foot:
            return measure(roi, x0, y0, sigma_n, clip=clip, jpeg=jpeg, _foot=max(fe, 1))
    # the centre. A clipped core: the centre of its clipped plateau (calibkit.laser.centre.core_centre; the
    # halo, often lopsided in real photos, only confirms the colour). Else the centroid of the red excess (the
    # beam's colour), or in a JPEG file of the luma change (4:2:0 keeps the chroma at half resolution, aligned
    # to 2 x 2 blocks; the luma is whole: a red dot darkens it, a bright one raises it), refined later by the
    # symmetric fit (calibkit.laser.centre.refine_centre)
    ringu = (rr >= foot + 1) & (rr <= foot + 1 + RING_PX) & ~any_clip
    if f["kind"] == "white":
        got = core_centre(win, clip, core, ringu, sigma_n, (cx, cy))
        if got is None:
            return f, None
        c, f["core_noise_px"], f["core_lopsided_px"] = got[0], round(got[1], 4), round(got[2], 4)
        ctx = None
    else:
        if jpeg:
            # the luma change, where the chroma says the light is red: 4:2:0 keeps the luma whole but the chroma
            # at half resolution, so the chroma tells which 2 x 2 blocks the red light fell on (the red region:
            # the smoothed excess over 3 of its noise sigmas, the part at the spot) and the luma where in them.
            # Outside it the luma change is a lamp's glow, an edge, the shading: light, but not the laser's
            dy = d @ np.array([0.114, 0.587, 0.299], np.float32)
            sgn = 1.0 if float(dy[inside].sum()) >= 0 else -1.0
            # (grown by 2 px: a block-aligned region cuts a dot's luma unevenly; its chroma block reaches 1 px
            # past the luma's pixel, the 1 px smoothing one more)
            near = ndimage.binary_dilation(red, iterations=2)
            sig_in = np.clip(128.0 + sgn * np.where(near, dy, 0.0), 0, 249).astype(np.float32)[:, :, None]
        else:
            sig_in = np.clip(0.5 * (exc + 255.0), 0, 249).astype(np.float32)[:, :, None]
        sig_w = foot + 1.0
        got = centroid(sig_in, ringu, (cx, cy), sig_w)
        if got is None:
            return f, None
        c = got[0]
        ctx = {"win": sig_in, "ring": ringu, "c": c, "sig_w": sig_w, "radius": float(foot + 1),
               "symmetric": False, "excl": np.zeros(ringu.shape, bool), "offset": (xa, ya)}
    f["centre"] = (float(c[0] + xa), float(c[1] + ya))
    return f, ctx


def verdict(f, dist, band, hq, heights):
    """Why the spot with features f, dist px from the curve and giving the height hq, is not
    the laser's dot ('' when every piece of evidence says it can be)."""
    if dist > band:
        return f"{dist:.1f} px off the laser's curve (band {band:.1f} px)"
    if hq is None or not heights[0] <= hq <= heights[1]:
        return "its ray does not meet the beam within the height range"
    if f["red_edge"]:
        return "its red region runs out of the window: a red line or area (a lamp's rim?), not a dot"
    if f["red_axis_ratio"] < LINE_AXIS_RATIO:
        return f"its red region is a line (axis ratio {f['red_axis_ratio']:.2f}): a lamp's rim, not a beam"
    if f["ring_clipped"] > MAX_RING_CLIPPED:
        return (f"{100 * f['ring_clipped']:.0f}% of the ring round it clips: it borders a lamp or a window, which "
                "may hide part of it; its centre cannot be measured")
    if f["colour_px"] < MIN_COLOUR_PX:
        return ("clipped in every channel with no unclipped surround: its colour cannot be seen, "
                "a glint and the laser look alike")
    red = f["halo_redness"] if f["kind"] == "white" else f["redness"]
    if red < MIN_REDNESS and not f["magenta"]:
        if f["kind"] == "white":
            return (f"a white core without a red surround (redness of the added light {red:.2f} < {MIN_REDNESS}, "
                    "no magenta cast): a lamp's glint, or a laser that clips its halo too; its colour cannot tell "
                    "them apart, a laser-off photo (--off) or more photos can")
        return (f"not the laser's colour: broadband light (redness of the added light {red:.2f} < "
                f"{MIN_REDNESS}, no magenta cast): a lamp's glint")
    if f["red_gain"] < -3.0:
        return "it darkens the red channel: a dark spot, not light added by a laser"
    if f["red_snr"] < RED_SNR:
        return f"its red is not above the noise ({f['red_snr']:.1f} < {RED_SNR:.0f} sigma)"
    return ""


def spots(roi, qroi, reach_px, sigma_n, jpeg=False):
    """Every spot near the curve, measured about its own centre: [(features, centre context)],
    one per spot (a spot found by several maps, or measured from several peaks, is kept once:
    the measurement with the strongest red evidence)."""
    out = []
    for p in detect(roi, qroi, reach_px, sigma_n):
        at, settled = p, None
        for _ in range(SETTLE_STEPS):  # measure about the centre found, until it stays within a pixel
            f, ctx = measure(roi, at[0], at[1], sigma_n, jpeg=jpeg)
            if f is None or "centre" not in f:
                break
            c = np.array(f["centre"])
            done = math.hypot(*(c - at)) < 1.0
            at = c
            if done:
                settled = (f, ctx)
                break
        if settled is not None:  # a measurement that never settles is of no spot (a peak on a slope's noise)
            out.append(settled)
    out.sort(key=lambda t: -t[0]["red_snr"])
    uniq = []
    for f, ctx in out:
        if all(math.hypot(f["centre"][0] - u[0]["centre"][0], f["centre"][1] - u[0]["centre"][1]) > MERGE_PX
               for u in uniq):
            uniq.append((f, ctx))
    return uniq
